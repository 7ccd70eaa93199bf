#!/usr/bin/env bash
# How checkup's defaults were chosen: trains a few configurations on several data sets and
# evaluates each with several KNN sizes k (and without the KNN), writing one CSV row per
# (data set, configuration, k, error floor) with val and test AUROC. Defaults are picked on val AUROC
# averaged over data sets; test is recorded only to report.
#   tools/defaults_sweep.sh OUT_DIR DATASET_DIR... (each dataset dir in checkup's layout)
# Extra `--set` for every training run: SWEEP_SET="train.max_windows_per_epoch=20000".
set -euo pipefail
out=$1; shift
mkdir -p "$out"
B=${CHECKUP:-target/release/checkup}
csv="$out/sweep.csv"
floors=${SWEEP_FLOORS:-1e-12 1e-3 1e-2 1e-1}
[ -f "$csv" ] || echo "dataset,config,k,floor,val_auroc,test_auroc,epochs,train_s" >"$csv"
configs=(${SWEEP_CONFIGS:-
  "base|"
  "h64|model.hidden=64"
  "h256|model.hidden=256"
  "w50|model.window=50"
  "kl001|train.kl_weight=0.01"
  "kl1|train.kl_weight=1.0"
  "lr3e-4|train.lr=0.0003"
})
for ds in "$@"; do
  name=$(basename "$ds")
  for c in "${configs[@]}"; do
    cname=${c%%|*}; cset=${c#*|}
    model="$out/$name-$cname.checkup"
    sets=()
    [ -n "$cset" ] && sets+=(--set "$cset")
    for s in ${SWEEP_SET:-}; do sets+=(--set "$s"); done
    if [ ! -f "$model" ]; then
      "$B" train --data "$ds" --out "$model" -q "${sets[@]}" >"$model.log" 2>&1 || { echo "train failed: $name $cname" >&2; continue; }
    fi
    epochs=$(grep -o '[0-9]* epochs' "$model.log" | head -1 | cut -d' ' -f1)
    secs=$(grep -o '[0-9.]* s)' "$model.log" | head -1 | cut -d' ' -f1)
    for k in ${SWEEP_K:-5 10 20 50 100 200 none}; do
      for floor in $floors; do
        if [ "$k" = none ]; then
          [ "$floor" = "${floors%% *}" ] || continue # the floor does not apply without the KNN
          extra=(--no-knn)
        else
          extra=(--set "score.k=$k" --set "score.error_floor=$floor")
        fi
        j=$("$B" evaluate --model "$model" --data "$ds" --json "${extra[@]}" 2>/dev/null)
        va=$(echo "$j" | python3 -c 'import json,sys; d=json.load(sys.stdin); print(d.get("val",{}).get("auroc"))')
        te=$(echo "$j" | python3 -c 'import json,sys; d=json.load(sys.stdin); print(d.get("test",{}).get("auroc"))')
        echo "$name,$cname,$k,$floor,$va,$te,$epochs,$secs" | tee -a "$csv"
      done
    done
  done
done
