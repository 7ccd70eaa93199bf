#!/usr/bin/env bash
# Times `checkup bench` against the PyTorch reference `tools/torch_ref.py bench` (same workloads,
# shapes and thread count) on this machine, alternating the two workload by workload so that drift
# on a shared machine hits both, and prints per workload the median over rounds, the fastest
# repetition, and checkup/PyTorch for each.
#
#   tools/bench_compare.sh [ROUNDS]      ROUNDS default 2; one round took about 8 min on a shared 2-core VM
#
# Environment:
#   VENV=../.venv-ref     Python venv with torch and numpy, outside the repository; created with
#                         `python3 -m venv` and `pip install torch numpy` when it has no torch
#   TORCH_PIP_ARGS=...    extra pip arguments for that install (e.g. `--index-url URL` of a
#                         CPU-only torch wheel index, which is much smaller)
#   THREADS=2             threads for both (torch.set_num_threads, checkup bench --threads)
#   REPS=5                timed repetitions per workload and round (the training step: >= 10)
#   PRECISIONS="fp32 bf16"  the PyTorch precisions to time (bf16 = CPU autocast)
#   WORKLOADS="infer_stateless_small infer_stateless infer_stateful train_step"  what to time
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS=${1:-2}
VENV=${VENV:-../.venv-ref}
THREADS=${THREADS:-2}
REPS=${REPS:-5}
PRECISIONS=${PRECISIONS:-fp32 bf16}
if ! "$VENV/bin/python" -c 'import torch, numpy' 2>/dev/null; then
  echo "creating the PyTorch venv at $VENV (torch, numpy; a few GB)" >&2
  python3 -m venv "$VENV"
  # shellcheck disable=SC2086 # TORCH_PIP_ARGS is a list of arguments
  "$VENV/bin/pip" install -q ${TORCH_PIP_ARGS:-} torch numpy
fi
cargo build --release -q
CHECKUP=${CARGO_TARGET_DIR:-target}/release/checkup
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
load_before=$(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null || echo "?")
# One workload at a time, checkup then each PyTorch precision, so that each pair of timings is
# taken minutes apart at most, not a whole suite apart.
WORKLOADS=${WORKLOADS:-infer_stateless_small infer_stateless infer_stateful train_step}
for r in $(seq "$ROUNDS"); do
  for w in $WORKLOADS; do
    echo "round $r of $ROUNDS: $w: checkup" >&2
    "$CHECKUP" bench --reps "$REPS" --threads "$THREADS" --only "$w" --json >"$out/checkup.$r.$w.json"
    for p in $PRECISIONS; do
      echo "round $r of $ROUNDS: $w: torch $p" >&2
      "$VENV/bin/python" tools/torch_ref.py bench --reps "$REPS" --threads "$THREADS" --precision "$p" --only "$w" \
        --json >"$out/torch-$p.$r.$w.json"
    done
  done
done
load_after=$(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null || echo "?")
python3 - "$out" "$ROUNDS" "$PRECISIONS" "$load_before" "$load_after" "$WORKLOADS" <<'PY'
import json, statistics, sys
out, rounds, precisions = sys.argv[1], int(sys.argv[2]), sys.argv[3].split()
workloads = sys.argv[6].split()
def load(stem):
    """Per workload: (label, median over rounds of the per-round medians, fastest repetition)."""
    stats, engine = {}, None
    for w in workloads:
        same = []
        for r in range(1, rounds + 1):
            run = json.load(open(f"{out}/{stem}.{r}.{w}.json"))
            engine = run["engine"]
            same += run["results"]
        stats[w] = (same[0]["label"], statistics.median(x["median_s"] for x in same), min(x["min_s"] for x in same))
    return engine, stats
ck_engine, ck = load("checkup")
torch = {p: load(f"torch-{p}") for p in precisions}
print(ck_engine)
for p in precisions:
    print(torch[p][0])
print(f"load average before {sys.argv[4]}, after {sys.argv[5]} (other jobs on the machine skew both sides)")
for what, i in (("median", 1), ("fastest repetition", 2)):
    print(f"\n{what} of {rounds} round(s); times in seconds; ratio = checkup / torch")
    head = f"{'workload':<44}{'checkup':>9}"
    for p in precisions:
        head += f"{'torch ' + p:>12}{'ratio':>7}"
    print(head)
    for name, c in ck.items():
        row = f"{c[0]:<44}{c[i]:>9.3f}"
        for p in precisions:
            t = torch[p][1].get(name)
            row += f"{t[i]:>12.3f}{c[i] / t[i]:>7.2f}" if t else f"{'-':>12}{'-':>7}"
        print(row)
PY
