#!/usr/bin/env python3
"""Group-by-group run scores of one `checkup evaluate --json` output, and its AUROC with some
runs left out.

    checkup evaluate --model M --data D --json > eval.json
    python3 tools/eval_groups.py eval.json [--split test] [--leave-out KEY=VALUE[:normal]]...

Prints every group of the split (manifest column `group`) with its runs' scores in ascending
order, then the split's AUROC with all runs and with each `--leave-out` applied on its own and
all of them together. `KEY=VALUE` leaves out the runs whose manifest column KEY is VALUE (e.g.
`defect=damper`); `KEY=VALUE:normal` only the normal ones among them (e.g. `instance=5:normal`,
a robot's normal runs, its defects kept). It reports; it chooses nothing. Standard library only.
"""
import argparse
import json
import sys


def auroc(labels, scores):
    """Mann-Whitney AUROC, ties counted half."""
    pos = [s for l, s in zip(labels, scores) if l]
    neg = [s for l, s in zip(labels, scores) if not l]
    if not pos or not neg:
        return float("nan")
    wins = sum((p > n) + 0.5 * (p == n) for p in pos for n in neg)
    return wins / (len(pos) * len(neg))


def parse_leave_out(text):
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--leave-out wants KEY=VALUE[:normal], got {text!r}")
    normal_only = value.endswith(":normal")
    if normal_only:
        value = value[: -len(":normal")]
    return text, key, value, normal_only


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("eval_json")
    ap.add_argument("--split", default="test")
    ap.add_argument("--leave-out", type=parse_leave_out, action="append", default=[])
    a = ap.parse_args()
    try:
        with open(a.eval_json) as fh:
            runs = [r for r in json.load(fh)["runs"] if r["split"] == a.split]
    except (OSError, ValueError, KeyError, TypeError) as e:
        print(f"{a.eval_json}: not a `checkup evaluate --json` output: {e}", file=sys.stderr)
        sys.exit(2)
    if not runs:
        print(f"{a.eval_json}: no runs in split {a.split!r}", file=sys.stderr)
        sys.exit(2)

    groups = {}
    for r in runs:
        groups.setdefault((r["anomalous"], r["columns"].get("group", r["group"])), []).append(r["score"])
    for (anomalous, g), scores in sorted(groups.items()):
        kind = "anomalous" if anomalous else "normal"
        print(f"{kind:9s} {g:28s} " + " ".join(f"{s:8.2f}" for s in sorted(scores)))

    def left(rule, r):
        _, key, value, normal_only = rule
        return r["columns"].get(key) == value and not (normal_only and r["anomalous"])

    def report(name, rules):
        kept = [r for r in runs if not any(left(x, r) for x in rules)]
        au = auroc([r["anomalous"] for r in kept], [r["score"] for r in kept])
        print(f"AUROC {au:.3f}  ({len(kept)} runs)  {name}")

    report("all runs", [])
    for rule in a.leave_out:
        report(f"without {rule[0]}", [rule])
    if len(a.leave_out) > 1:
        report("without all of them", a.leave_out)


if __name__ == "__main__":
    main()
