#!/usr/bin/env bash
# The fast models of the README's simulator section ("A worn tire's mean radius, the dead travel
# of each run, and the small preset's val defects"), over simulator and training seeds: for each
# simulator SEED, simulate the paper preset (`PRESET`, default paper), then for each training seed
# T train stl_ps_ft, stl_ts_std, stl_ps_pt and stf_ps_ft (`MODELS`, default "ft std pt stf";
# `psstd` is stl_ps_std) with the paper's full score (`--preset paper`) at W = 20, H = 128, lr
# 1e-3, beta 0.01, 3 000 windows per epoch, one thread, and evaluate each on val and test with the
# paper's score and with checkup's default score (the same weights). One line per model goes to
# OUT/results.tsv; the means over the training seeds are printed at the end, one line per model
# and simulator seed.
#
#   tools/fast_models.sh OUT "SEEDS" "TRAIN_SEEDS" [--set k=v ...]
#   tools/fast_models.sh /tmp/fm "0 1" "0 1 2"
#   MODELS="ft std" tools/fast_models.sh /tmp/fm "0 1" "0" --set train.max_windows_per_epoch=20000
#
# `PRETRAIN_DEFECTS=drop` trains on a copy of each data set whose pretrain split keeps only the
# runs without a defect (the manifest's `defect` column is `none`; the run files are linked, not
# copied), in OUT/sim-PRESET-SEED-clean; its models are named KIND-sSEED-clean-tT:
#
#   PRETRAIN_DEFECTS=drop MODELS="ft pt" tools/fast_models.sh /tmp/fm "0 1" "0" \
#       --set train.max_windows_per_epoch=20000
#
# An `ft` model fine-tunes the `pt` model of its seeds where OUT holds one (`pt-sSEED-tT.checkup`,
# linked from another OUT), so variants of the fine-tuning share one pre-training:
#
#   MODELS="pt" tools/fast_models.sh /tmp/a "0 1" "0 1 2" --set train.max_windows_per_epoch=20000
#   mkdir /tmp/b && ln -s /tmp/a/sim-paper-* /tmp/a/pt-*.checkup /tmp/b/
#   MODELS="ft" tools/fast_models.sh /tmp/b "0 1" "0 1 2" --set train.max_windows_per_epoch=20000 \
#       --set train.finetune_rehearsal=0.25
#
# Extra `--set`s apply to every model (after the fast settings, so they override them). A rerun
# skips the models already in OUT (delete a model's .checkup to retrain it). Two jobs at a time
# (`JOBS`, default 2), each on one thread: on a 2-core AMD EPYC guest with AVX-512 an `ft` model
# trains in ~50 s, `std` in ~30 s.
set -euo pipefail
[ $# -ge 3 ] || { echo "usage: $0 OUT \"SEEDS\" \"TRAIN_SEEDS\" [--set k=v ...]" >&2; exit 2; }
here=$(cd "$(dirname "$0")/.." && pwd)
checkup=${CHECKUP:-$here/target/release/checkup}
[ -x "$checkup" ] || { echo "$checkup: not built (cargo build --release)" >&2; exit 2; }
out=$1 seeds=$2 tseeds=$3
shift 3
preset=${PRESET:-paper}
models=${MODELS:-ft std pt stf}
jobs=${JOBS:-2}
case ${PRETRAIN_DEFECTS:-keep} in
    keep) suffix= ;;
    drop) suffix=-clean ;;
    *) echo "PRETRAIN_DEFECTS=$PRETRAIN_DEFECTS: expected keep or drop" >&2; exit 2 ;;
esac
mkdir -p "$out"
for seed in $seeds; do
    data=$out/sim-$preset-$seed
    # Simulated into a temporary folder and renamed when complete, so an interrupted run leaves
    # no half data set.
    if [ ! -f "$data/manifest.csv" ]; then
        rm -rf "$data.tmp"
        "$checkup" simulate --preset "$preset" --seed "$seed" --out "$data.tmp" >/dev/null
        mv "$data.tmp" "$data"
    fi
    if [ -n "$suffix" ] && [ ! -f "$data$suffix/manifest.csv" ]; then
        rm -rf "$data$suffix.tmp"
        mkdir -p "$data$suffix.tmp"
        cp "$data/channels.csv" "$data$suffix.tmp/"
        ln -s "$(cd "$data" && pwd)/runs" "$data$suffix.tmp/runs"
        # The header, then every row but a pretrain run with a defect (columns: path, split,
        # label, instance, defect, ...; checked on the header first).
        awk -F, 'NR == 1 { if ($2 != "split" || $5 != "defect") exit 1; print; next }
            !($2 == "pretrain" && $5 != "none")' "$data/manifest.csv" >"$data$suffix.tmp/manifest.csv" ||
            { echo "$data/manifest.csv: not the simulator's columns" >&2; exit 2; }
        mv "$data$suffix.tmp" "$data$suffix"
    fi
done

# The settings of one model kind.
kind_sets() {
    case $1 in
        ft) echo "" ;;
        std) echo "--set train.strategy=std --set train.scaler=train" ;;
        psstd) echo "--set train.strategy=std" ;;
        pt) echo "--set train.strategy=pt" ;;
        stf) echo "--set model.mode=stateful" ;;
        *) echo "unknown model kind $1 (ft, std, psstd, pt, stf)" >&2; return 2 ;;
    esac
}

# AUROC of one split from `checkup evaluate`'s table.
auroc() { awk -v s="$2" '$1 == s { print $2; exit }' "$1"; }

one() {
    local seed=$1 t=$2 kind=$3
    local data=$out/sim-$preset-$seed$suffix m=$out/$kind-s$seed$suffix-t$t
    if [ ! -f "$m.checkup" ]; then
        # An `ft` model fine-tunes the `pt` model of the same seeds where OUT holds one: the
        # same model bit for bit, in the time of the fine-tuning alone.
        local from=()
        [ "$kind" = ft ] && [ -f "$out/pt-s$seed$suffix-t$t.checkup" ] &&
            from=(--pretrained "$out/pt-s$seed$suffix-t$t.checkup")
        # shellcheck disable=SC2046
        "$checkup" train --quiet --data "$data" --out "$m.tmp.checkup" --preset paper \
            --set model.window=20 --set model.hidden=128 --set train.lr=1e-3 \
            --set train.kl_weight=0.01 --set train.max_windows_per_epoch=3000 --set train.threads=1 \
            --set train.seed="$t" $(kind_sets "$kind") $EXTRA "${from[@]}" >"$m.train.log" 2>&1
        mv "$m.tmp.checkup.losses.csv" "$m.checkup.losses.csv"
        mv "$m.tmp.checkup" "$m.checkup"
    fi
    "$checkup" evaluate --model "$m.checkup" --data "$data" >"$m.paper.txt"
    "$checkup" evaluate --model "$m.checkup" --data "$data" --set score.expected_error=none \
        --set score.relative_error_floor=1 --set score.calibration=reference \
        --set score.statistics_weight=1 --set score.stuck_sensor=true >"$m.default.txt"
    local secs
    secs=$(awk '/^model .* s\)$/ { print $(NF - 1) }' "$m.train.log" | tail -1)
    printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$seed" "$t" "$kind" "${secs:-}" \
        "$(auroc "$m.paper.txt" val)" "$(auroc "$m.paper.txt" test)" \
        "$(auroc "$m.default.txt" val)" "$(auroc "$m.default.txt" test)" >"$m.tsv"
}
export -f one kind_sets auroc
# The extra `--set k=v` arguments, word-split again in `one` (they hold no spaces).
EXTRA="$*"
export checkup out preset EXTRA suffix

list=()
for seed in $seeds; do
    for t in $tseeds; do
        for kind in $models; do
            kind_sets "$kind" >/dev/null
            list+=("$seed $t $kind")
        done
    done
done
printf '%s\n' "${list[@]}" | xargs -P "$jobs" -L 1 bash -c 'one "$@"' one ||
    { echo "a model failed: see $out/*.train.log" >&2; exit 1; }

{
    printf 'sim_seed\ttrain_seed\tmodel\ttrain_s\tval_auroc_paper\ttest_auroc_paper\tval_auroc_default\ttest_auroc_default\n'
    for seed in $seeds; do for t in $tseeds; do for kind in $models; do
        cat "$out/$kind-s$seed$suffix-t$t.tsv"
    done; done; done
} >"$out/results.tsv"
echo "results: $out/results.tsv"
echo "mean over training seeds ($tseeds): sim seed, model, test AUROC paper's score (val), default score"
awk -F'\t' 'NR > 1 { k = $1 "\t" $3; n[k]++; vp[k] += $5; tp[k] += $6; td[k] += $8 }
    END { for (k in n) printf "%s\t%.3f (%.3f)\t%.3f\n", k, tp[k] / n[k], vp[k] / n[k], td[k] / n[k] }' \
    "$out/results.tsv" | sort
