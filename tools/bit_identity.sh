#!/usr/bin/env bash
# Usage: tools/bit_identity.sh BINARY OUTDIR
# Trains two small models (TEP stateless, Epilepsy-RUNNING stateful; 2 threads, fixed seed) and
# writes their evaluate/score JSON. Run it with two checkup binaries and `cmp` the JSON files:
# a refactoring that must not change behaviour gives byte-identical files.
set -euo pipefail
B=$1; O=$2; mkdir -p "$O"
cd "$(dirname "$0")/.."
"$B" train --data data/tep --out "$O/tep.checkup" --set train.threads=2 --set train.max_epochs=3 --set model.hidden=32 -q
"$B" evaluate --model "$O/tep.checkup" --data data/tep --json > "$O/eval_tep.json"
"$B" evaluate --model "$O/tep.checkup" --data data/tep --json --knn > "$O/eval_tep_knn.json"
"$B" train --data data/uea-epilepsy-RUNNING --out "$O/ep.checkup" --set train.threads=2 --set train.max_epochs=3 \
  --set model.mode=stateful --set model.hidden=32 -q
"$B" evaluate --model "$O/ep.checkup" --data data/uea-epilepsy-RUNNING --json > "$O/eval_ep.json"
"$B" score --model "$O/tep.checkup" "data/tep/runs/$(ls data/tep/runs | head -1)" --json > "$O/score1.json" || true
echo "written: $O/eval_tep.json $O/eval_tep_knn.json $O/eval_ep.json $O/score1.json"
