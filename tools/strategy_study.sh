#!/usr/bin/env bash
# Do the paper's training strategies separate on the simulator once each is trained to early
# stopping? For each simulator SEED: simulate the paper preset, then train stl_ts_std,
# stl_ps_pt and stl_ps_ft (`--preset paper`: the paper's full KNN score, no calibration, no
# whole-run statistics) at the size and learning rate given, to early stopping (patience 5) with
# WINDOWS windows per epoch (0 = full passes), and evaluate each on val and test. One line per
# model goes to OUT/results.tsv: seed, strategy, epochs, training seconds, val and test AUROC
# and F1, test TPR / FPR, and per test defect group detected/anomalous (+: its most severe run
# detected). stl_ps_ft fine-tunes the stl_ps_pt model (`train --pretrained`): its epochs are the
# fine-tuning's, its time the pre-training's and the fine-tuning's.
#
#   tools/strategy_study.sh OUT "SEEDS" WINDOWS [--set k=v ...]
#   tools/strategy_study.sh /tmp/ss "0 1" 20000 --set model.window=20 --set model.hidden=128 --set train.lr=1e-3
#
# A rerun skips the models already in OUT (delete a model's folder to retrain it).
set -euo pipefail
[ $# -ge 3 ] || { echo "usage: $0 OUT \"SEEDS\" WINDOWS [--set k=v ...]" >&2; exit 2; }
here=$(cd "$(dirname "$0")/.." && pwd)
checkup=${CHECKUP:-$here/target/release/checkup}
out=$1 seeds=$2 windows=$3
shift 3
mkdir -p "$out"
[ -f "$out/results.tsv" ] || printf 'seed\tmodel\tepochs\ttrain_s\tval_auroc\ttest_auroc\tval_f1\ttest_f1\ttest_tpr\ttest_fpr\ttest_groups\n' >"$out/results.tsv"
for seed in $seeds; do
    data=$out/sim-paper-$seed
    # Simulated into a temporary folder and renamed when complete, so an interrupted run leaves
    # no half data set; one left by an older version of this script (no manifest.csv) is redone.
    if [ ! -f "$data/manifest.csv" ]; then
        rm -rf "$data.tmp"
        "$checkup" simulate --preset paper --seed "$seed" --out "$data.tmp" >/dev/null
        rm -rf "$data"
        mv "$data.tmp" "$data"
    fi
    for cfg in ts:std ps:pt ps:ft; do
        scaler=${cfg%%:*} strategy=${cfg#*:}
        name=stl_${scaler}_${strategy}
        m=$out/$seed-$name
        [ -f "$m/model.checkup" ] && continue
        mkdir -p "$m"
        sc=train
        [ "$scaler" = ps ] && sc=pretrain
        # ft fine-tunes the pt model (trained just before with the same settings): its
        # pre-training would be the same. Its time is the pt model's plus the fine-tuning.
        pre=() pre_s=0
        if [ "$strategy" = ft ]; then
            pre=(--pretrained "$out/$seed-stl_ps_pt/model.checkup")
            pre_s=$(awk -F'\t' -v s="$seed" '$1 == s && $2 == "stl_ps_pt" { print $4 }' "$out/results.tsv" | tail -1)
        fi
        start=$(date +%s)
        "$checkup" train --data "$data" --preset paper --set train.strategy="$strategy" --set train.scaler="$sc" \
            --set train.max_windows_per_epoch="$windows" --set train.seed="$seed" "$@" "${pre[@]}" \
            --out "$m/model.checkup.tmp" >"$m/train.log" 2>&1 ||
            { echo "$seed $name: training failed, see $m/train.log" >&2; exit 2; }
        secs=$(( $(date +%s) - start + ${pre_s:-0} ))
        "$checkup" evaluate --model "$m/model.checkup.tmp" --data "$data" --json >"$m/eval.json" 2>"$m/eval.err" ||
            { echo "$seed $name: evaluation failed, see $m/eval.err" >&2; exit 2; }
        mv "$m/model.checkup.tmp" "$m/model.checkup"
        python3 - "$seed" "$name" "$secs" "$m" >>"$out/results.tsv" <<'EOF'
import json, re, sys
seed, name, secs, m = sys.argv[1:]
d = json.load(open(f"{m}/eval.json"))
epochs = len(re.findall(r"epoch\s+\d+:", open(f"{m}/train.log").read()))
v, t = d["val"], d["test"]
groups = d["groups"]["test"]
# Per defect group: detected/anomalous, and "+" where its most severe run is detected.
rec = [f"{g} {x['detected']}/{x['anomalous']}{'+' if x.get('detected_at_max_severity') else ''}"
       for g, x in sorted(groups.items()) if x["anomalous"]]
print("\t".join(map(str, [seed, name, epochs, secs, f"{v['auroc']:.3f}", f"{t['auroc']:.3f}", f"{v['f1']:.3f}",
                          f"{t['f1']:.3f}", f"{t['tpr']:.3f}", f"{t['fpr']:.3f}", ", ".join(rec)])))
EOF
    done
done
cat "$out/results.tsv"
