#!/usr/bin/env bash
# Times `checkup bench` against the PyTorch reference `tools/torch_ref.py bench` (same workloads,
# shapes and thread count) on this machine, alternating the two workload by workload so that drift
# on a shared machine hits both, and prints per workload the median over rounds, the fastest
# repetition, and checkup/PyTorch for each. checkup's stateless workloads run once per
# CHECKUP_PRECISIONS (its bf16 path uses the AMX tiles where the CPU has them); the stateful pass
# and the training step are fp32 in checkup whatever the setting, and run once.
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
#   CHECKUP_PRECISIONS="fp32 bf16"  checkup's model.precision for the stateless workloads
#   WORKLOADS="infer_stateless_small infer_stateless infer_stateful train_step"  what to time
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS=${1:-2}
VENV=${VENV:-../.venv-ref}
THREADS=${THREADS:-2}
REPS=${REPS:-5}
PRECISIONS=${PRECISIONS:-fp32 bf16}
CHECKUP_PRECISIONS=${CHECKUP_PRECISIONS:-fp32 bf16}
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
    for cp in $CHECKUP_PRECISIONS; do
      [[ $w == infer_stateless* || $cp == fp32 ]] || continue
      echo "round $r of $ROUNDS: $w: checkup $cp" >&2
      "$CHECKUP" bench --reps "$REPS" --threads "$THREADS" --only "$w" --precision "$cp" --json \
        >"$out/checkup-$cp.$r.$w.json"
    done
    for p in $PRECISIONS; do
      echo "round $r of $ROUNDS: $w: torch $p" >&2
      "$VENV/bin/python" tools/torch_ref.py bench --reps "$REPS" --threads "$THREADS" --precision "$p" --only "$w" \
        --json >"$out/torch-$p.$r.$w.json"
    done
  done
done
load_after=$(cut -d' ' -f1-3 /proc/loadavg 2>/dev/null || echo "?")
python3 - "$out" "$ROUNDS" "$PRECISIONS" "$load_before" "$load_after" "$WORKLOADS" "$CHECKUP_PRECISIONS" <<'PY'
import json, os, statistics, sys
out, rounds, precisions = sys.argv[1], int(sys.argv[2]), sys.argv[3].split()
workloads, ck_precisions = sys.argv[6].split(), sys.argv[7].split()
def load(stem):
    """Per workload that ran: (label, median over rounds of the per-round medians, fastest repetition)."""
    stats, engine = {}, None
    for w in workloads:
        same = []
        for r in range(1, rounds + 1):
            path = f"{out}/{stem}.{r}.{w}.json"
            if os.path.exists(path):
                run = json.load(open(path))
                engine = run["engine"]
                same += run["results"]
        if same:
            stats[w] = (same[0]["label"], statistics.median(x["median_s"] for x in same), min(x["min_s"] for x in same))
    return engine, stats
ck = {p: load(f"checkup-{p}") for p in ck_precisions}
torch = {p: load(f"torch-{p}") for p in precisions}
for p in ck_precisions:
    if ck[p][0]:
        print(ck[p][0])
for p in precisions:
    print(torch[p][0])
print(f"load average before {sys.argv[4]}, after {sys.argv[5]} (other jobs on the machine skew both sides)")
for what, i in (("median", 1), ("fastest repetition", 2)):
    print(f"\n{what} of {rounds} round(s); times in seconds; ratio = checkup / torch")
    head = f"{'workload':<44}{'checkup':>14}{'s':>7}"
    for p in precisions:
        head += f"{'torch ' + p:>12}{'ratio':>7}"
    print(head)
    for name in workloads:
        for cp in ck_precisions:
            c = ck[cp][1].get(name)
            if not c:
                continue
            row = f"{c[0]:<44}{'checkup ' + cp:>14}{c[i]:>7.3f}"
            for p in precisions:
                t = torch[p][1].get(name)
                row += f"{t[i]:>12.3f}{c[i] / t[i]:>7.2f}" if t else f"{'-':>12}{'-':>7}"
            print(row)
PY
