#!/usr/bin/env python3
"""Where between two validation scores should the threshold lie? Leave-one-out on val.

The threshold is fitted on val (max F1, ties to the lower false-positive rate; src/threshold.rs),
and every cut between two scores gives val the same F1: val alone cannot say where in a gap the
cut belongs. Leaving each val run out in turn, fitting the cut on the rest and classifying the
run that was left out can: a cut too close to one side of the gap misclassifies the run that
defined that side. This prints, per `checkup evaluate --json` file, the leave-one-out F1 on val
of the arithmetic midpoint ((a + b) / 2) and of the geometric one (sqrt(a b) where both are
positive), and, for information only (never for choosing), the test F1 at the cut fitted on all
of val.

    checkup evaluate --model M --data D --json > D.json
    python3 tools/threshold_midpoint_loo.py D.json [...]

Standard library only; an independent re-implementation of the cut rule, not a call into checkup.
"""
import json
import math
import sys


def f1(tp, fp, fn):
    return 0.0 if tp == 0 else 2 * tp / (2 * tp + fp + fn)


def cuts(scores, geometric):
    d = sorted(set(scores))
    if len(d) == 1:
        h = 0.5 if d[0] == 0 else abs(d[0]) / 2
        return [d[0] - h, d[0] + h]

    def between(a, b):
        return math.sqrt(a) * math.sqrt(b) if geometric and a > 0 and b > 0 else (a + b) / 2

    def beyond(x, y):
        return x * math.sqrt(x / y) if geometric and x > 0 and y > 0 else x + (x - y) / 2

    return [beyond(d[0], d[1])] + [between(a, b) for a, b in zip(d, d[1:])] + [beyond(d[-1], d[-2])]


def confusion(runs, cut):
    tp = sum(1 for s, a in runs if a and s > cut)
    fp = sum(1 for s, a in runs if not a and s > cut)
    fn = sum(1 for s, a in runs if a and s <= cut)
    return tp, fp, fn


def fit(runs, geometric):
    n_normal = max(1, sum(1 for _, a in runs if not a))
    best = None
    for c in cuts([s for s, _ in runs], geometric):
        tp, fp, fn = confusion(runs, c)
        key = (f1(tp, fp, fn), -fp / n_normal)
        if best is None or key > best[0]:
            best = (key, c)
    return best[1]


def leave_one_out_f1(val, geometric):
    tp = fp = fn = 0
    for i, (s, a) in enumerate(val):
        rest = val[:i] + val[i + 1:]
        if all(x for _, x in rest) or not any(x for _, x in rest):
            continue
        c = fit(rest, geometric)
        if a and s > c:
            tp += 1
        elif a:
            fn += 1
        elif s > c:
            fp += 1
    return f1(tp, fp, fn)


def main(paths):
    if not paths:
        sys.exit(__doc__)
    print("file\tLOO-F1 arithmetic\tLOO-F1 geometric\ttest F1 arithmetic\ttest F1 geometric")
    for p in paths:
        with open(p) as f:
            runs = json.load(f)["runs"]
        val = [(r["score"], r["anomalous"]) for r in runs if r["split"] == "val"]
        test = [(r["score"], r["anomalous"]) for r in runs if r["split"] == "test"]
        row = [p]
        loo = [f"{leave_one_out_f1(val, g):.3f}" for g in (False, True)]
        t = [f"{f1(*confusion(test, fit(val, g))):.3f}" for g in (False, True)] if test else ["-", "-"]
        print("\t".join(row + loo + t))


if __name__ == "__main__":
    main(sys.argv[1:])
