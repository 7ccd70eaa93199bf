#!/usr/bin/env bash
# Runs `checkup bench` and the PyTorch reference (`../shared/bench/torch_ref.py bench`) on the same
# machine, alternating rounds so drift on a shared machine hits both, and prints the ratios.
#   tools/bench_compare.sh [ROUNDS]   (default 2; needs the reference's venv, see its header:
#                                      VENV=../.venv-ref by default)
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS=${1:-2}
VENV=${VENV:-../.venv-ref}
REF=${REF:-../shared/bench/torch_ref.py}
[ -x "$VENV/bin/python" ] || { echo "no PyTorch venv at $VENV (python3 -m venv $VENV && $VENV/bin/pip install torch numpy)" >&2; exit 2; }
cargo build --release -q
out=$(mktemp -d)
for r in $(seq "$ROUNDS"); do
  ./target/release/checkup bench --reps 5 >"$out/checkup.$r"
  "$VENV/bin/python" "$REF" bench --reps 5 >"$out/torch.$r"
done
python3 - "$out" "$ROUNDS" <<'PY'
import re, sys, statistics
out, rounds = sys.argv[1], int(sys.argv[2])
def parse(path):
    d = {}
    for line in open(path):
        m = re.match(r"(\w+ [^:]*): median ([\d.]+) (s|ms)", line)
        if m:
            d[m.group(1)] = float(m.group(2)) / (1000 if m.group(3) == "ms" else 1)
    return d
ck = [parse(f"{out}/checkup.{r}") for r in range(1, rounds + 1)]
tr = [parse(f"{out}/torch.{r}") for r in range(1, rounds + 1)]
print(open(f"{out}/checkup.1").readline().strip(), "|", open(f"{out}/torch.1").readline().strip())
print(f"{'workload':<44}{'checkup':>10}{'torch':>10}{'ratio':>8}")
for k in ck[0]:
    c = statistics.median(d[k] for d in ck); t = statistics.median(d[k] for d in tr)
    print(f"{k:<44}{c:>9.3f}s{t:>9.3f}s{c / t:>8.2f}")
PY
