#!/usr/bin/env python3
"""bf16 against fp32 inference on whole data sets: the same trained model scored both ways.

    python3 tools/precision_compare.py CHECKUP OUT.json MODEL=DATA [MODEL=DATA ...]

For each MODEL=DATA pair, runs `CHECKUP evaluate --model MODEL --data DATA --json --set
model.precision=P` for P = fp32 and bf16 (both re-calibrate on the reference runs and re-choose
the threshold on val, so each is what a bundle trained with that precision would give), then
prints per pair: val and test AUROC for each precision, and the relative difference
|s_bf16 - s_fp32| / s_fp32 of every run's score (median, 95th percentile, max), and whether any
run's verdict changed. Writes every figure to OUT.json. Standard library only.
"""
import json
import os
import statistics
import subprocess
import sys
import time


def evaluate(checkup, model, data, precision):
    t0 = time.time()
    out = subprocess.run(
        [checkup, "evaluate", "--model", model, "--data", data, "--json", "--set", f"model.precision={precision}"],
        capture_output=True, text=True, check=True)
    return json.loads(out.stdout), time.time() - t0


def auroc(d, split):
    return (d.get(split) or {}).get("auroc")


def main():
    checkup, out_path, pairs = sys.argv[1], sys.argv[2], sys.argv[3:]
    rows = []
    for pair in pairs:
        model, data = pair.split("=", 1)
        fp, t_fp = evaluate(checkup, model, data, "fp32")
        bf, t_bf = evaluate(checkup, model, data, "bf16")
        a = {(r["split"], r["name"]): r for r in fp["runs"]}
        b = {(r["split"], r["name"]): r for r in bf["runs"]}
        rel = [abs(b[k]["score"] - a[k]["score"]) / abs(a[k]["score"]) for k in a if a[k]["score"] != 0]
        flips = sum(1 for k in a if a[k].get("anomalous") != b[k].get("anomalous"))
        q = statistics.quantiles(rel, n=20) if len(rel) >= 2 else [0.0] * 19
        row = {"model": model, "data": data, "runs": len(rel),
               "val_fp32": auroc(fp, "val"), "val_bf16": auroc(bf, "val"),
               "test_fp32": auroc(fp, "test"), "test_bf16": auroc(bf, "test"),
               "rel_median": statistics.median(rel), "rel_p95": q[18], "rel_max": max(rel),
               "verdicts_changed": flips, "seconds_fp32": t_fp, "seconds_bf16": t_bf}
        rows.append(row)
        f = lambda v: "-" if v is None else f"{v:.3f}"
        print(f"{model}: val {f(row['val_fp32'])} / {f(row['val_bf16'])}  test {f(row['test_fp32'])} / {f(row['test_bf16'])}"
              f"  rel diff median {row['rel_median']:.2e} p95 {row['rel_p95']:.2e} max {row['rel_max']:.2e}"
              f"  verdicts changed {flips} of {len(rel)}  ({t_fp:.1f} s / {t_bf:.1f} s)", flush=True)
    with open(out_path + ".tmp", "w") as fh:
        json.dump(rows, fh, indent=1)
    os.replace(out_path + ".tmp", out_path)


if __name__ == "__main__":
    main()
