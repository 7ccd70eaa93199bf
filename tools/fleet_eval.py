#!/usr/bin/env python3
"""Measures `checkup history` on simulated fleets (`checkup simulate --preset fleet`).

    python3 tools/fleet_eval.py CHECKUP DB... [--window N] [--alpha A] [--min-runs M]
                                [--baseline B] [--sick robot-3]

For each history DB (the fleet's `test` runs scored by a model trained on its commissioning
split, README "Walk-through on a simulated fleet"): the degrading robot's first run with the
defect (from `fleet.csv` beside the run files, else week 8 of the default fleet), the run at
which it was first flagged rising (replayed run by run, as `checkup history` shows it), the
play in mm there, its first run above the model's threshold, N = how many runs the flag came
before that crossing, and which healthy robots were ever flagged rising or crossed the
threshold.

`--threshold X` counts a run as above the threshold when its score exceeds X instead of the
threshold the model recorded with it (to measure another threshold rule on the same history,
e.g. the `fpr:0.01` value `checkup evaluate --set score.threshold=fpr:0.01` prints).

`--fleet-days D` is passed to `checkup history` (its fleet baseline: the trend on each run's
score minus the median score of the other robots' runs of the D days up to it).

A flag on the degrading robot while its play is still 0 mm is counted as a false flag (it is
not the defect), and N is taken from its first flag on a run with play.

`--baseline B` measures a per-robot baseline instead of `checkup history`'s own flag: each
channel's ln s_f is compared with its median over the robot's own first B recorded runs,
z = |ln s_f - median|, the run's value is the mean of its 3 largest z (the calibrated score's
rule, with the robot's level in place of the model's reference runs), and the same Theil-Sen /
Mann-Kendall flag is computed on it (`src/history/trend.rs`, written again here). Standard
library only.
"""
import argparse
import csv
import json
import math
import os
import statistics
import subprocess

ONSET = 1708905600.0  # 2024-02-26, week 8 of the default fleet
DAY = 86400.0


def mann_kendall(x, y):
    """Theil-Sen slope and one-sided p(rising) of the Mann-Kendall test (ties in y corrected)."""
    n = len(x)
    slopes, s = [], 0
    sign = lambda v: (v > 0) - (v < 0)
    for i in range(n):
        for j in range(i + 1, n):
            if x[j] != x[i]:
                slopes.append((y[j] - y[i]) / (x[j] - x[i]))
            s += sign(x[j] - x[i]) * sign(y[j] - y[i])
    counts = {}
    for v in y:
        counts[v] = counts.get(v, 0) + 1
    ties = sum(t * (t - 1) * (2 * t + 5) for t in counts.values())
    var = (n * (n - 1) * (2 * n + 5) - ties) / 18
    z = (s - sign(s)) / math.sqrt(var) if var > 0 else 0.0
    return statistics.median(slopes), 0.5 * math.erfc(z / math.sqrt(2))


def replay_flags(t, y, window, alpha, min_runs):
    out = []
    for k in range(len(y)):
        lo = max(0, k + 1 - max(window, 3))
        if k + 1 < min_runs or k + 1 - lo < 3:
            out.append(False)
            continue
        slope, p = mann_kendall(t[lo:k + 1], y[lo:k + 1])
        out.append(slope > 0 and p < alpha)
    return out


def robot_baseline_values(runs, base):
    logs = [[math.log(max(c["s_f"], 1e-30)) for c in r["channels"]] for r in runs]
    med = [statistics.median(col) for col in zip(*logs[:base])]
    return [statistics.fmean(sorted((abs(v - m) for v, m in zip(row, med)), reverse=True)[:3]) for row in logs]


def fleet_rows(runs):
    """fleet.csv of the folder the runs came from: path -> row."""
    for r in runs:
        folder = os.path.dirname(os.path.dirname(r["file"]))
        path = os.path.join(folder, "fleet.csv")
        if os.path.isfile(path):
            with open(path, newline="") as f:
                return {os.path.normpath(os.path.join(folder, row["path"])): row for row in csv.DictReader(f)}
    return {}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("checkup")
    ap.add_argument("dbs", nargs="+")
    ap.add_argument("--window", type=int, default=20)
    ap.add_argument("--alpha", type=float, default=0.01)
    ap.add_argument("--min-runs", type=int, default=10)
    ap.add_argument("--baseline", type=int, default=0)
    ap.add_argument("--fleet-days", type=float, default=0.0)
    ap.add_argument("--sick", default="robot-3")
    ap.add_argument("--threshold", type=float, default=None)
    a = ap.parse_args()
    false_flags, crossed, healthy, ahead = 0, 0, 0, []
    for db in a.dbs:
        cmd = [a.checkup, "history", db, "--json", "--window", str(a.window), "--alpha", str(a.alpha),
               "--min-runs", str(a.min_runs)] + (["--fleet-days", str(a.fleet_days)] if a.fleet_days else [])
        robots = json.loads(subprocess.run(cmd, capture_output=True, text=True).stdout)["robots"]
        line = [db]
        for rob in robots:
            runs = rob["runs"]
            if a.baseline > 0:
                t = [r["started_unix"] / DAY for r in runs]
                flags = replay_flags(t, robot_baseline_values(runs, a.baseline), a.window, a.alpha, a.min_runs)
            else:
                flags = rob["flags"]
            first_flag = next((i for i, f in enumerate(flags) if f), None)
            above = (lambda r: r["score"] > a.threshold) if a.threshold is not None else (lambda r: r["anomalous"])
            first_model = next((i for i, r in enumerate(runs) if above(r)), None)
            fmt = lambda i: "-" if i is None else str(i + 1)
            if rob["robot"] == a.sick:
                rows = fleet_rows(runs)
                row = lambda i: rows.get(os.path.normpath(runs[i]["file"]), {})
                onset = next((i for i in range(len(runs)) if row(i).get("defect")), None)
                if onset is None:
                    onset = next(i for i, r in enumerate(runs) if r["started_unix"] >= ONSET)
                play = lambda i: float(row(i).get("severity") or 0)
                early = next((i for i, f in enumerate(flags) if f and play(i) == 0), None)
                flag = next((i for i, f in enumerate(flags) if f and play(i) > 0), None)
                n = None if flag is None or first_model is None else first_model - flag
                ahead.append(n)
                if early is not None:
                    false_flags += 1
                line.append(
                    f"{a.sick}: onset run {onset + 1}, "
                    + (f"flagged before the defect at run {early + 1}, " if early is not None else "")
                    + f"flagged run {fmt(flag)}{'' if flag is None else f' ({play(flag):.2f} mm)'}, "
                    f"first above the threshold run {fmt(first_model)}"
                    f"{'' if first_model is None else f' ({play(first_model):.2f} mm)'}, N = {'-' if n is None else n}"
                )
            else:
                healthy += 1
                if first_flag is not None:
                    false_flags += 1
                    line.append(f"false flag {rob['robot']} at run {first_flag + 1}")
                if first_model is not None:
                    crossed += 1
                    line.append(f"{rob['robot']} above the threshold at run {first_model + 1}")
        print("; ".join(line))
    setting = f"window {a.window}, alpha {a.alpha}, min runs {a.min_runs}" + (
        f", per-robot baseline of the first {a.baseline} runs" if a.baseline else "") + (
        f", fleet baseline of {a.fleet_days:g} days" if a.fleet_days else "") + (
        f", threshold {a.threshold:g}" if a.threshold is not None else "")
    print(f"N per history: {ahead}; false rising flags (healthy robots, or the degrading one before its "
          f"defect): {false_flags} of {healthy + len(a.dbs)} robots; healthy robots ever above the threshold: "
          f"{crossed} of {healthy} ({setting})")


if __name__ == "__main__":
    main()
