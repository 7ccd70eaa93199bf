#!/usr/bin/env python3
"""Where the paper's score (eq. 2-5) ranks normal runs above defects, group by group.

Reads one directory written by `cargo run --release --example dump_outputs -- MODEL DATA OUT`
(a model trained with `score.expected_error = "knn"`, so the dump holds its KNN reference set)
and the data set's manifest, and scores every run twice with eq. 3-5 (ratio per step and channel,
mean of the top 50 % of steps, mean of the top 3 channels):

* `knn`: the paper's expected error, eq. 2: the mean reference error of the k nearest reference
  latents (Euclidean; a knn run's own steps are left out, as a new run's would be);
* `time`: the knn runs' mean error at the same time step (again without the run's own), an
  expected error that knows the manoeuvre exactly, which a fixed checkup run allows. It shows how
  much of the score's failure is the latent's: where `time` separates and `knn` does not, the
  3-d latent does not tell the KNN which part of the run a step belongs to.

It prints val and test AUROC of both, the latent's spread and how well it locates a step in time
(R² of a 100-NN regression of the step index on the latent, fitted on the other knn runs), and
per manifest group of the val and test splits the median and range of the run scores and the
channels most often among their top three.

    python3 tools/paper_score_groups.py DUMP [--k 100] [--expected knn|time|both] [--data DATASET]
        [--drop SUBSTRING ...] [--reference-from-knn-runs]

`--drop brake_` leaves every channel whose name contains `brake_` out of eq. 4's top three (the
model and its ratios are unchanged). `--reference-from-knn-runs` builds eq. 2's reference set from
the dump's own knn runs instead of the model's stored one: the GRU-VAE's weights do not depend on
the knn split, so a model dumped on a data set whose knn runs were simulated differently is scored
as if it had been trained on that data set.

Needs numpy and scikit-learn, and tools/score_variants.py beside it.
"""
import argparse
import collections
import csv
import os
import sys

import numpy as np
from sklearn.neighbors import KNeighborsRegressor

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from score_variants import Ctx, auroc, top_mean, top_mean_time  # noqa: E402


def channel_scores(c, expected, k):
    """[runs, F]: s_f of eq. 4 for every run, with the expected error `expected`."""
    knn = np.flatnonzero(c.is_knn)
    if expected == "time":
        n = min(r.e_rec.shape[0] for r in c.runs)
        stack = np.array([c.runs[i].e_rec[:n] for i in knn])  # [K, n, F]
    out = []
    for i, r in enumerate(c.runs):
        if expected == "knn":
            _, ind = c.neighbours(i, k)
            e_exp, e = c.ref_err[ind].mean(axis=1), r.e_rec
        else:
            others = [j for j, q in enumerate(knn) if q != i]
            e_exp, e = stack[others].mean(axis=0), r.e_rec[:n]
        out.append(top_mean_time(e / np.maximum(e_exp, 1e-12)))
    return np.array(out)


def latent_report(c):
    knn = np.flatnonzero(c.is_knn)
    mu = np.concatenate([c.runs[i].mu for i in knn])
    r2 = []
    for held in knn[:4]:
        rest = [i for i in knn if i != held]
        x = np.concatenate([c.runs[i].mu for i in rest])
        t = np.concatenate([np.arange(len(c.runs[i].mu)) for i in rest])
        p = KNeighborsRegressor(100).fit(x, t).predict(c.runs[held].mu)
        tt = np.arange(len(p))
        r2.append(1 - ((p - tt) ** 2).sum() / ((tt - tt.mean()) ** 2).sum())
    print(f"latent sd per dimension {np.round(mu.std(axis=0), 3).tolist()}; "
          f"R² of the step index from the latent (100-NN, {len(r2)} knn runs held out): {np.mean(r2):.3f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dump")
    ap.add_argument("--k", type=int, default=100, help="neighbours of eq. 2 (checkup's score.k default)")
    ap.add_argument("--expected", choices=["knn", "time", "both"], default="both")
    ap.add_argument("--data", help="the data set's folder (default: the one the dump names, which "
                    "dump_outputs records as given, so relative to where it ran)")
    ap.add_argument("--drop", nargs="*", default=[], metavar="SUBSTRING",
                    help="leave channels whose name contains any of these out of the top three")
    ap.add_argument("--reference-from-knn-runs", action="store_true",
                    help="eq. 2's reference set from the dump's knn runs, not the model's stored one")
    a = ap.parse_args()
    c = Ctx(a.dump, reference_from_knn_runs=a.reference_from_knn_runs)
    manifest = os.path.join(a.data or c.idx["dataset"], "manifest.csv")
    if not os.path.isfile(manifest):
        sys.exit(f"{manifest}: no manifest; pass the data set's folder with --data")
    # The dump's own group is the defect's name for an anomalous run; the manifest's group also
    # names its conditions (i3-dry-autumn-tire), which is what this table is about.
    with open(manifest) as fh:
        groups = {os.path.splitext(os.path.basename(row["path"]))[0]: row.get("group", "") for row in csv.DictReader(fh)}
    ch = c.idx["channels"]
    dropped = [j for j, name in enumerate(ch) if any(d in name for d in a.drop)]
    if len(ch) - len(dropped) < 3:
        ap.error(f"--drop {' '.join(a.drop)}: leaves {len(ch) - len(dropped)} of {len(ch)} channels, fewer than the top three")
    latent_report(c)
    for expected in (["knn", "time"] if a.expected == "both" else [a.expected]):
        s = channel_scores(c, expected, a.k)
        s[:, dropped] = -np.inf  # never among the top three
        score = top_mean(s, 3)
        aur = " ".join(f"{sp} AUROC {auroc(score[c.split == sp], c.y[c.split == sp]):.3f}" for sp in ["val", "test"])
        print(f"\nexpected error: {expected}; {aur}")
        by = collections.OrderedDict()
        for i, r in enumerate(c.runs):
            if r.split in ("val", "test"):
                by.setdefault((r.split, groups.get(r.name, r.group), r.label), []).append(i)
        print(f"{'split':5s} {'group':30s} {'label':9s} {'median':>8s} {'range':>17s}  top-3 channels (runs)")
        for (sp, grp, lab), ix in by.items():
            top = np.argsort(-s[ix], axis=1)[:, :3].ravel()
            cnt = np.bincount(top, minlength=c.F)
            best = [j for j in np.argsort(-cnt, kind="stable")[:3] if cnt[j] > 0]
            v = score[ix]
            print(f"{sp:5s} {grp:30s} {lab:9s} {np.median(v):8.2f} {v.min():8.2f}-{v.max():<8.2f}  "
                  + ", ".join(f"{ch[j]} ({cnt[j]})" for j in best))


if __name__ == "__main__":
    main()
