#!/usr/bin/env bash
# Does the model's threshold hold over the seasons on a simulated fleet? For each variant
# NAME:FLAGS (FLAGS: extra `checkup simulate --preset fleet` flags, comma-separated), simulate the
# fleet of SEED, train the default model on it (5 000 windows per epoch, as the README's
# walk-through), score its test runs into a history and print the threshold and the median scores
# of the healthy robots over their first 10 and last 8 runs and of the degrading one over its
# last 8 (README "Fleet history"). Then `tools/fleet_eval.py` gives the trend flags.
#
#   tools/fleet_seasons.sh OUT SEED NAME:FLAGS...     (TRAIN_SET="k=v ..." adds `--set k=v` to train)
#   tools/fleet_seasons.sh /tmp/fs 0 shipped: m32:--maker-runs,32,--maker-reference
set -euo pipefail
[ $# -ge 3 ] || { echo "usage: $0 OUT SEED NAME:FLAGS..." >&2; exit 2; }
here=$(cd "$(dirname "$0")/.." && pwd)
checkup=${CHECKUP:-$here/target/release/checkup}
out=$1 seed=$2
shift 2
mkdir -p "$out"
for v in "$@"; do
    name=${v%%:*} flags=${v#*:}
    d=$out/$name-$seed
    # shellcheck disable=SC2086
    "$checkup" simulate --preset fleet --seed "$seed" --out "$d" ${flags//,/ } >/dev/null
    sets=(--set train.max_windows_per_epoch=5000)
    for kv in ${TRAIN_SET:-}; do sets+=(--set "$kv"); done
    "$checkup" train --data "$d" "${sets[@]}" --out "$d.checkup" >"$d.train.log" 2>&1
    rm -f "$d.db"
    # Exit 1 only says that some run is anomalous.
    rc=0
    "$checkup" score --model "$d.checkup" --history "$d.db" --manifest "$d/fleet.csv" "$d"/runs/test_*.csv >"$d.score.log" 2>&1 || rc=$?
    [ "$rc" -le 1 ] || { echo "$name: checkup score failed ($rc), see $d.score.log" >&2; exit 2; }
    "$checkup" history "$d.db" --json | python3 -c '
import json, statistics as st, sys
name, d = sys.argv[1], json.load(sys.stdin)
thr = d["robots"][0]["runs"][0]["threshold"]
sick = "robot-3"
h = [r["runs"] for r in d["robots"] if r["robot"] != sick]
s = [r["runs"] for r in d["robots"] if r["robot"] == sick][0]
med = lambda xs: st.median(x["score"] for x in xs)
print(f"{name}: threshold {thr:.2f}, healthy first 10 {med([x for r in h for x in r[:10]]):.2f}, "
      f"healthy last 8 {med([x for r in h for x in r[-8:]]):.2f}, {sick} last 8 {med(s[-8:]):.2f}")
' "$name seed $seed"
done
