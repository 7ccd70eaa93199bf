#!/usr/bin/env bash
# The paper's full score (KNN expected error, no calibration, no whole-run statistics) with the
# KNN's expected error clamped at a fraction of each channel's mean reference error
# (`score.relative_error_floor`), on several data sets. One CSV row per (data set, fraction)
# with val and test AUROC; defaults are picked on val AUROC averaged over data-set families,
# test is recorded only to report.
#
#   tools/relative_floor_sweep.sh OUT DATASET[@MODEL]...
#
# DATASET alone: a single model is trained on it first (seed 0, one ensemble member, one
# thread; extra `--set` for that training in SWEEP_SET), or reused from OUT when there. With
# @MODEL the given bundle is evaluated as it is (e.g. a `tools/strategy_study.sh` model).
# Fractions: SWEEP_FRACTIONS (default "0 0.03 0.1 0.3 1").
set -euo pipefail
[ $# -ge 2 ] || { echo "usage: $0 OUT DATASET[@MODEL]..." >&2; exit 2; }
here=$(cd "$(dirname "$0")/.." && pwd)
B=${CHECKUP:-$here/target/release/checkup}
out=$1
shift
mkdir -p "$out"
csv=$out/relative_floor.csv
[ -f "$csv" ] || echo "dataset,model,fraction,val_auroc,test_auroc,val_f1,test_f1" >"$csv"
# SWEEP_SCORE=paper (default): the paper's score; SWEEP_SCORE=default: checkup's default score
# (calibration, whole-run statistics, stuck sensors) with the KNN's expected error in place of
# e_exp = 1, and one more row per data set, fraction "none", for the default score as it is.
case ${SWEEP_SCORE:-paper} in
paper) score_sets=(--set score.expected_error=knn --set score.calibration=none --set score.statistics_weight=0
    --set score.stuck_sensor=false) ;;
default) score_sets=(--set score.expected_error=knn) ;;
*) echo "SWEEP_SCORE must be paper or default" >&2; exit 2 ;;
esac
for arg in "$@"; do
    ds=${arg%%@*}
    name=$(basename "$ds")
    if [ "$arg" != "$ds" ]; then
        model=${arg#*@}
    else
        model=$out/$name.checkup
        if [ ! -f "$model" ]; then
            sets=(--set train.seed=0 --set model.ensemble=1 --set train.threads=1)
            for s in ${SWEEP_SET:-}; do sets+=(--set "$s"); done
            "$B" train --data "$ds" --out "$model" -q "${sets[@]}" >"$model.log" 2>&1 ||
                { echo "$name: training failed, see $model.log" >&2; exit 2; }
        fi
    fi
    fracs=${SWEEP_FRACTIONS:-0 0.03 0.1 0.3 1}
    [ "${SWEEP_SCORE:-paper}" = default ] && fracs="none $fracs"
    for frac in $fracs; do
        if [ "$frac" = none ]; then
            sets=(--set score.expected_error=none)
        else
            sets=("${score_sets[@]}" --set score.relative_error_floor="$frac")
        fi
        j=$("$B" evaluate --model "$model" --data "$ds" --json "${sets[@]}") ||
            { echo "$name: evaluation failed ($model, fraction $frac)" >&2; exit 2; }
        row=$(echo "$j" | python3 -c '
import json, sys
d = json.load(sys.stdin)
f = lambda s, k: "%.3f" % d[s][k] if d.get(s, {}).get(k) is not None else ""
print(",".join([f("val", "auroc"), f("test", "auroc"), f("val", "f1"), f("test", "f1")]))')
        echo "$name,$model,$frac,$row" | tee -a "$csv"
    done
done
