#!/usr/bin/env python3
"""Measures `checkup history` on simulated fleets (`checkup simulate --preset fleet`).

    python3 tools/fleet_eval.py CHECKUP DB... [--window N] [--alpha A] [--sick robot-3]

For each history DB: the run at which the degrading robot was first flagged rising (replayed run
by run, as `checkup history` shows it), the first run above the model's threshold, the first run
above a fleet threshold (the highest score of any robot before the defect's onset date,
2024-02-26 for the default fleet), how many runs the flag came before each crossing, and which
healthy robots were ever flagged. Standard library only.
"""
import argparse
import json
import subprocess

ONSET = 1708905600.0  # 2024-02-26, week 8 of the default fleet


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("checkup")
    ap.add_argument("dbs", nargs="+")
    ap.add_argument("--window", type=int, default=20)
    ap.add_argument("--alpha", type=float, default=0.01)
    ap.add_argument("--sick", default="robot-3")
    a = ap.parse_args()
    false_flags, healthy = 0, 0
    for db in a.dbs:
        cmd = [a.checkup, "history", db, "--json", "--window", str(a.window), "--alpha", str(a.alpha)]
        out = subprocess.run(cmd, capture_output=True, text=True)
        robots = json.loads(out.stdout)["robots"]
        fleet_thr = max(r["run"]["score"] if "run" in r else r["score"]
                        for rob in robots for r in rob["runs"] if r["started_unix"] < ONSET)
        line = [db]
        for rob in robots:
            runs, flags = rob["runs"], rob["flags"]
            first_flag = rob["first_flag"]
            if rob["robot"] == a.sick:
                first_model = next((i for i, r in enumerate(runs) if r["anomalous"]), None)
                first_fleet = next((i for i, r in enumerate(runs) if r["score"] > fleet_thr), None)
                onset = next(i for i, r in enumerate(runs) if r["started_unix"] >= ONSET)
                fmt = lambda i: "-" if i is None else str(i + 1)
                ahead = "-" if first_flag is None or first_fleet is None else str(first_fleet - first_flag)
                line.append(
                    f"{a.sick}: onset run {onset + 1}, flagged run {fmt(first_flag)}, first above model "
                    f"threshold run {fmt(first_model)}, first above fleet threshold {fleet_thr:.3f} run "
                    f"{fmt(first_fleet)} (flag {ahead} runs ahead)"
                )
            else:
                healthy += 1
                if first_flag is not None:
                    false_flags += 1
                    line.append(f"false flag {rob['robot']} at run {first_flag + 1}")
        print("; ".join(line))
    print(f"healthy robots ever flagged: {false_flags} of {healthy} (window {a.window}, alpha {a.alpha})")


if __name__ == "__main__":
    main()
