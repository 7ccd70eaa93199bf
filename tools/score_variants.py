#!/usr/bin/env python3
"""Offline comparison of run-level scoring variants on dumped model outputs.

Reads the directories written by `cargo run --release --example dump_outputs` (one per data
set: index.json + raw little-endian f32 arrays) and prints, per scoring variant, validation and
test AUROC per data set, the mean validation AUROC over all sets and the family-weighted mean
(each UEA family counts once).  Variants are chosen on the family-weighted mean *validation*
AUROC only.

    python3 tools/score_variants.py --dumps DUMPS/seed0 [--json out.json] [--sets tep,skab,...]
    python3 tools/score_variants.py --seeds DUMPS/seed0,DUMPS/seed1,... --exact "NAME;NAME" [--ensemble N]

Nothing here reads test labels to make a choice: test AUROC is only reported.
"""
import argparse
import json
import os
import sys

import numpy as np
from sklearn.metrics import roc_auc_score
from sklearn.neighbors import KDTree

# ----------------------------------------------------------------------------------------------
# loading


class Run:
    __slots__ = ("name", "split", "label", "group", "holdout", "values", "e_rec", "mu", "first", "s_sample")


def load_dump(d):
    with open(os.path.join(d, "index.json")) as fh:
        idx = json.load(fh)
    f, l = idx["F"], idx["L"]
    vals = np.fromfile(os.path.join(d, "values.f32"), dtype="<f4")
    erec = np.fromfile(os.path.join(d, "e_rec.f32"), dtype="<f4")
    mu = np.fromfile(os.path.join(d, "mu.f32"), dtype="<f4")
    runs = []
    for r in idx["runs"]:
        x = Run()
        x.name, x.split, x.label, x.group = r["name"], r["split"], r["label"], r["group"]
        x.holdout = r["holdout"]
        x.first = r["first"]
        x.s_sample = r["s_sample"]
        x.values = vals[r["off_values"] : r["off_values"] + r["T"] * f].reshape(r["T"], f).astype(np.float64)
        x.e_rec = erec[r["off_e_rec"] : r["off_e_rec"] + r["n"] * f].reshape(r["n"], f).astype(np.float64)
        x.mu = mu[r["off_mu"] : r["off_mu"] + r["n"] * l].reshape(r["n"], l).astype(np.float64)
        runs.append(x)
    ref_lat = np.fromfile(os.path.join(d, "ref_latents.f32"), dtype="<f4").reshape(-1, l).astype(np.float64)
    ref_err = np.fromfile(os.path.join(d, "ref_errors.f32"), dtype="<f4").reshape(-1, f).astype(np.float64)
    return idx, runs, ref_lat, ref_err


# ----------------------------------------------------------------------------------------------
# building blocks


def n_top(t, frac=0.5):
    return int(min(max(1, round(frac * t)), max(t, 1)))  # round() is half-to-even, as in Rust


def top_mean_time(r, frac=0.5):
    """[T, F] -> [F]: mean of the highest `frac` of each column."""
    k = n_top(r.shape[0], frac)
    s = -np.sort(-r, axis=0)
    return s[:k].mean(axis=0)


def top_mean(v, k=3):
    """[..., F] -> [...]: mean of the k highest entries of the last axis."""
    k = min(k, v.shape[-1])
    s = -np.sort(-v, axis=-1)
    return s[..., :k].mean(axis=-1)


def auroc(scores, labels):
    labels = np.asarray(labels)
    if labels.min() == labels.max():
        return float("nan")
    return float(roc_auc_score(labels, scores))


# ----------------------------------------------------------------------------------------------
# per data set context


class Ctx:
    """Everything the variants need for one dump."""

    def __init__(self, d, reference_from_knn_runs=False):
        """`reference_from_knn_runs`: eq. 2's reference set from the dump's own knn runs instead
        of the one stored in the model (for data whose knn split differs from the model's)."""
        self.idx, self.runs, self.ref_lat, self.ref_err = load_dump(d)
        if reference_from_knn_runs:
            knn = [r for r in self.runs if r.split == "knn"]
            self.ref_lat = np.concatenate([r.mu for r in knn])
            self.ref_err = np.concatenate([r.e_rec for r in knn])
        self.F = self.idx["F"]
        rs = self.runs
        self.split = np.array([r.split for r in rs])
        self.y = np.array([1 if r.label == "anomalous" else 0 for r in rs])
        self.holdout = np.array([r.holdout for r in rs])
        self.is_knn = self.split == "knn"
        self.is_train = self.split == "train"
        # Which reference points belong to which knn run (the reference set is the knn runs'
        # scored steps, in manifest order).
        knn_runs = [i for i, r in enumerate(rs) if r.split == "knn"]
        owner = []
        for i in knn_runs:
            owner.extend([i] * rs[i].e_rec.shape[0])
        self.ref_owner = np.array(owner)
        if len(self.ref_owner) != self.ref_lat.shape[0]:
            raise SystemExit(f"{d}: reference set is not the knn runs' steps ({len(owner)} vs {self.ref_lat.shape[0]})")
        chk = np.concatenate([rs[i].e_rec for i in knn_runs])
        if not np.allclose(chk, self.ref_err, rtol=1e-5, atol=1e-7):
            raise SystemExit(f"{d}: reference errors differ from the knn runs' dumped errors")
        self.tree = KDTree(self.ref_lat)
        self._loo_trees = {}
        self.ref_chan_mean = self.ref_err.mean(axis=0)
        self._cache = {}

    def tree_for(self, i):
        """KD tree (and point indices) excluding run i's own reference points."""
        if not self.is_knn[i]:
            return self.tree, np.arange(self.ref_lat.shape[0])
        if i not in self._loo_trees:
            keep = np.nonzero(self.ref_owner != i)[0]
            self._loo_trees[i] = (KDTree(self.ref_lat[keep]), keep)
        return self._loo_trees[i]

    def neighbours(self, i, k):
        key = ("nb", i, k)
        if key not in self._cache:
            tree, keep = self.tree_for(i)
            k_eff = min(k, len(keep))
            dist, ind = tree.query(self.runs[i].mu, k=k_eff)
            self._cache[key] = (dist, keep[ind])
        return self._cache[key]

    def ref_kdist(self, k):
        """Typical k-NN distance inside the reference set: median over reference points of the
        distance to their k-th nearest point of *other* runs."""
        key = ("refk", k)
        if key not in self._cache:
            ds = []
            for i in np.nonzero(self.is_knn)[0]:
                dist, _ = self.neighbours(i, k)
                ds.append(dist[:, -1])
            self._cache[key] = float(np.median(np.concatenate(ds)))
        return self._cache[key]

    def ref_chan_mean_loo(self, i):
        if not self.is_knn[i]:
            return self.ref_chan_mean
        keep = self.ref_owner != i
        return self.ref_err[keep].mean(axis=0)

    # ---- base channel scores s_f, [n_runs, F] ------------------------------------------------

    def sf(self, base):
        key = ("sf", base)
        if key in self._cache:
            return self._cache[key]
        out = []
        for i, r in enumerate(self.runs):
            e = r.e_rec
            if base == "none":
                ratio = e
            elif base == "channel":
                ratio = e / np.maximum(self.ref_chan_mean_loo(i), 1e-12)
            elif base.startswith("knn") or base.startswith("med") or base.startswith("blend"):
                # knnK: mean of K neighbours' errors; medK: median; blendK: mean blended
                # toward the channel mean as the distance exceeds the reference's own.
                kind = base.rstrip("0123456789")
                k = int(base[len(kind) :])
                dist, ind = self.neighbours(i, k)
                nb = self.ref_err[ind]  # [n, k, F]
                if kind == "knn":
                    ex = nb.mean(axis=1)
                elif kind == "med":
                    ex = np.median(nb, axis=1)
                else:
                    d0 = self.ref_kdist(k)
                    dk = dist[:, -1]
                    w = np.minimum(1.0, (d0 / np.maximum(dk, 1e-12)) ** 2)[:, None]
                    ex = w * nb.mean(axis=1) + (1 - w) * self.ref_chan_mean_loo(i)[None, :]
                ratio = e / np.maximum(ex, 1e-12)
            elif base.startswith("nov"):
                k = int(base[3:])
                dist, _ = self.neighbours(i, k)
                ratio = dist[:, -1:]  # [n, 1]
            else:
                raise ValueError(base)
            out.append(top_mean_time(ratio))
        out = np.array(out)
        self._cache[key] = out
        return out

    # ---- whole-run statistics [n_runs, F, 4] -------------------------------------------------

    def stats(self):
        key = "stats"
        if key not in self._cache:
            st = []
            for r in self.runs:
                v = r.values
                sd = v.std(axis=0)
                st.append(np.stack([v.mean(axis=0), np.log(sd + 1e-6 * (np.abs(v).mean(axis=0) + 1e-12)), v.min(axis=0), v.max(axis=0)], axis=1))
            self._cache[key] = np.array(st)
        return self._cache[key]

    # ---- reference masks -----------------------------------------------------------------------

    def refmask(self, which):
        if which == "knn":
            return self.is_knn
        if which == "knn+ho":
            return self.is_knn | (self.is_train & self.holdout)
        if which == "ho":
            return self.is_train & self.holdout
        if which == "all":
            return self.is_knn | self.is_train
        if which == "train":
            return self.is_train
        raise ValueError(which)


# ----------------------------------------------------------------------------------------------
# calibration


def robust_z(x, ref, n0=3.0, sd_floor=0.05, two_sided=True, robust=True, sd_min=0.0):
    """x [R, ...]; ref bool [R].  z = (x - median_ref) / sd, with sd the MAD-based robust sd per
    entry, shrunk toward the median sd over entries (weight n0 pseudo-runs) and floored."""
    xr = x[ref]
    n = xr.shape[0]
    if robust:
        med = np.median(xr, axis=0)
        sd = 1.4826 * np.median(np.abs(xr - med), axis=0)
    else:
        med = xr.mean(axis=0)
        sd = xr.std(axis=0, ddof=1) if n > 1 else np.zeros_like(med)
    pooled = np.median(sd)
    sd = np.sqrt((n * sd**2 + n0 * pooled**2) / (n + n0))
    sd = np.maximum(sd, sd_floor * max(pooled, 1e-12))
    sd = np.maximum(sd, sd_min)
    z = (x - med) / sd
    return np.abs(z) if two_sided else z


def calib_seq(ctx, base, ref="knn+ho", **kw):
    """[n_runs, F] calibrated channel evidence from a base s_f."""
    lsf = np.log(np.maximum(ctx.sf(base), 1e-12))
    return robust_z(lsf, ctx.refmask(ref), **kw)


def calib_stats(ctx, ref="all", per_type_pool=True, **kw):
    """[n_runs, F*4] calibrated whole-run statistic evidence (train+knn runs are honest here:
    no model is fitted)."""
    st = ctx.stats()  # [R, F, 4]
    m = ctx.refmask(ref)
    if per_type_pool:
        zs = [robust_z(st[:, :, j], m, **kw) for j in range(4)]  # pool sd within stat type
        z = np.stack(zs, axis=2)
    else:
        z = robust_z(st.reshape(len(st), -1), m, **kw).reshape(st.shape)
    return z.reshape(len(st), -1)


def stats_std(ctx):
    """[n_runs, F, 4] mean, ln(sd + 1e-3), min and max of each run's values standardised on the
    train + knn runs (the statistics of src/statistics.rs before the roughness)."""
    return _stats_std5(ctx)[:, :, :4]


def calib_stats_std(ctx):
    """[n_runs, F*4] evidence |x - median| / spread of the standardised statistics against the
    train + knn runs, the spread pooled within each statistic (src/statistics.rs)."""
    st = stats_std(ctx)
    m = ctx.refmask("all")
    return np.stack([robust_z(st[:, :, j], m) for j in range(4)], 2).reshape(len(st), -1)


def held_fraction(v):
    """[T, F] -> [F]: each channel's longest stretch of exactly repeated consecutive values, as a
    fraction of T (src/statistics.rs, RunMoments::held_fraction)."""
    t, f = v.shape
    same = np.vstack([np.zeros((1, f), bool), v[1:] == v[:-1]])
    out = np.zeros(f)
    for c in range(f):
        best = cur = 0
        for s in same[:, c]:
            cur = cur + 1 if s else 0
            best = max(best, cur)
        out[c] = (best + 1) / t if t else 0.0
    return out


def stuck_evidence(ctx, floor=0.05):
    """[n_runs, F] one-sided stuck-sensor evidence against the train + knn runs."""
    key = ("stuck", floor)
    if key not in ctx._cache:
        h = np.array([held_fraction(r.values.astype(np.float32)) for r in ctx.runs])
        m = ctx.refmask("all")
        med = np.median(h[m], axis=0)
        sd = np.maximum(1.4826 * np.median(np.abs(h[m] - med), axis=0), floor)
        ctx._cache[key] = np.maximum(h - med, 0.0) / sd
    return ctx._cache[key]


def stats_knn_baseline(ctx, k=5):
    """Python reimplementation of `checkup evaluate --baseline stats-knn`."""
    key = ("statsknn", k)
    if key not in ctx._cache:
        ctx._cache[key] = _stats_knn_baseline(ctx, k)
    return ctx._cache[key]


def baseline_features(ctx):
    """The stats-kNN baseline's run features: per channel mean, sd, min and max of the values
    standardised on the train + knn runs, [n_runs, F*4]; and the mask of those runs."""
    key = "baseline_features"
    if key not in ctx._cache:
        refm = ctx.is_knn | ctx.is_train
        ref_vals = np.concatenate([ctx.runs[i].values for i in np.nonzero(refm)[0]])
        mean = ref_vals.mean(axis=0)
        var = np.maximum((ref_vals**2).mean(axis=0) - mean**2, 0.0)
        sd = np.sqrt(var)
        sd = np.where(sd > 1e-9, sd, 1.0)

        def feat(v):
            z = (v - mean) / sd
            m = z.mean(axis=0)
            s = np.sqrt(np.maximum((z**2).mean(axis=0) - m**2, 0.0))
            return np.stack([m, s, z.min(axis=0), z.max(axis=0)], axis=1).ravel()

        ctx._cache[key] = (np.array([feat(r.values) for r in ctx.runs]), refm)
    return ctx._cache[key]


def _stats_knn_baseline(ctx, k):
    fs, refm = baseline_features(ctx)
    rf = fs[refm]
    out = np.zeros(len(fs))
    for i in range(len(fs)):
        d = np.sort(np.sqrt(((rf - fs[i]) ** 2).sum(axis=1)))
        out[i] = d[: min(k, len(d))].mean()
    return out


def knn_dist(feat, ref, k=5):
    """Mean distance to the k nearest reference runs after a robust per-feature scaling on the
    reference runs (a reference run's own row is excluded)."""
    fr = feat[ref]
    med = np.median(fr, axis=0)
    sd = 1.4826 * np.median(np.abs(fr - med), axis=0)
    sd = np.maximum(sd, 0.05 * max(np.median(sd), 1e-12))
    return knn_loo((feat - med) / sd, ref, k)


def latent_stats(c):
    return np.array([np.concatenate([r.mu.mean(axis=0), r.mu.std(axis=0)]) for r in c.runs])


# ----------------------------------------------------------------------------------------------
# the variants: name -> function(ctx) -> scores [n_runs]


def seq_stuck(c, floor=0.05):
    """[n_runs]: the default's calibrated sequence score with the stuck-sensor evidence: the mean
    of the 3 largest max(|ln s_f - reference median|, ln(1 + u_f)) (src/calibration.rs)."""
    lsf = np.log(np.maximum(c.sf("none"), 1e-12))
    z = np.abs(lsf - np.median(lsf[c.refmask("knn+ho")], axis=0))
    return top_mean(np.maximum(z, np.log1p(stuck_evidence(c, floor))), 3)


def variants():
    V = {}
    V["baseline stats-knn"] = stats_knn_baseline
    for b in ["none", "knn100", "knn10", "channel", "med100", "med10", "blend100", "blend10", "nov10", "nov1"]:
        V[f"raw {b}"] = lambda c, b=b: top_mean(c.sf(b), 3)
    # run-level per-channel calibration of the sequence model's s_f
    for b in ["none", "knn100", "channel", "blend100", "med100"]:
        for ref in ["knn", "knn+ho", "all"]:
            V[f"cal2 {b} ref={ref}"] = lambda c, b=b, ref=ref: top_mean(calib_seq(c, b, ref), 3)
        V[f"cal1 {b} ref=knn+ho"] = lambda c, b=b: top_mean(calib_seq(c, b, "knn+ho", two_sided=False), 3)
    # shrinkage / floor sensitivity for the main calibrated variant
    for n0 in [0.0, 1.0, 10.0]:
        V[f"cal2 none ref=knn+ho n0={n0:g}"] = lambda c, n0=n0: top_mean(calib_seq(c, "none", "knn+ho", n0=n0), 3)
    V["cal2 none ref=knn+ho meanstd"] = lambda c: top_mean(calib_seq(c, "none", "knn+ho", robust=False), 3)
    V["cal2 nov10 ref=knn+ho"] = lambda c: calib_seq(c, "nov10", "knn+ho")[:, 0]
    # calibrated whole-run statistics alone
    V["stats cal2 top3"] = lambda c: top_mean(calib_stats(c), 3)
    V["stats cal2 top3 nopool"] = lambda c: top_mean(calib_stats(c, per_type_pool=False), 3)
    # combinations of calibrated sequence evidence and calibrated statistics
    for b in ["none", "knn100", "channel"]:
        for ref in ["knn+ho", "all"]:
            tag = f"{b} ref={ref}"
            V[f"comb mean {tag}"] = lambda c, b=b, ref=ref: 0.5 * (
                top_mean(calib_seq(c, b, ref), 3) + top_mean(calib_stats(c), 3)
            )
            V[f"comb max {tag}"] = lambda c, b=b, ref=ref: np.maximum(
                top_mean(calib_seq(c, b, ref), 3), top_mean(calib_stats(c), 3)
            )
            V[f"comb geo {tag}"] = lambda c, b=b, ref=ref: np.log(np.maximum(top_mean(calib_seq(c, b, ref), 3), 1e-6)) + np.log(
                np.maximum(top_mean(calib_stats(c), 3), 1e-6)
            )
            V[f"comb union {tag}"] = lambda c, b=b, ref=ref: top_mean(
                np.concatenate([calib_seq(c, b, ref), calib_stats(c)], axis=1), 3
            )
    # whole-run statistics as one multivariate distance instead of the top-3 features
    V["stats cal2 rms"] = lambda c: np.sqrt((calib_stats(c) ** 2).mean(axis=1))
    V["cal2 none ref=knn+ho rms"] = lambda c: np.sqrt((calib_seq(c, "none", "knn+ho") ** 2).mean(axis=1))
    for b in ["none", "knn100", "channel"]:
        for ref in ["knn+ho", "all"]:
            tag = f"{b} ref={ref}"
            # geometric mean with the stats-kNN distance (scale-free: a constant factor on either
            # part does not change the ranking)
            V[f"comb geo {tag} + statsknn"] = lambda c, b=b, ref=ref: np.log(
                np.maximum(top_mean(calib_seq(c, b, ref), 3), 1e-6)
            ) + np.log(np.maximum(stats_knn_baseline(c), 1e-12))
            V[f"comb geo {tag} + stats rms"] = lambda c, b=b, ref=ref: np.log(
                np.maximum(top_mean(calib_seq(c, b, ref), 3), 1e-6)
            ) + np.log(np.maximum(np.sqrt((calib_stats(c) ** 2).mean(axis=1)), 1e-6))
    # run-level kNN distances in other feature spaces (k = 5 nearest reference runs)
    V["seqknn none ref=knn+ho"] = lambda c: knn_dist(np.log(np.maximum(c.sf("none"), 1e-12)), c.refmask("knn+ho"))
    V["latknn ref=knn+ho"] = lambda c: knn_dist(latent_stats(c), c.refmask("knn+ho"))
    V["comb geo knn100 ref=all + statsknn + latknn"] = lambda c: np.log(
        np.maximum(top_mean(calib_seq(c, "knn100", "all"), 3), 1e-6)
    ) + np.log(np.maximum(stats_knn_baseline(c), 1e-12)) + np.log(np.maximum(knn_dist(latent_stats(c), c.refmask("knn+ho")), 1e-12))
    # absolute floor on the log-scale spread (a channel whose normal s_f hardly varies cannot
    # claim a tiny sd)
    for sdm in [0.25, 0.5, 1.0]:
        for b in ["none", "knn100"]:
            V[f"cal2 {b} ref=knn+ho sdmin={sdm:g}"] = lambda c, b=b, sdm=sdm: top_mean(calib_seq(c, b, "knn+ho", sd_min=sdm), 3)
            V[f"comb geo {b} ref=knn+ho sdmin={sdm:g} + statsknn"] = lambda c, b=b, sdm=sdm: np.log(
                np.maximum(top_mean(calib_seq(c, b, "knn+ho", sd_min=sdm), 3), 1e-6)
            ) + np.log(np.maximum(stats_knn_baseline(c), 1e-12))
    for sdm in [2.0, 1e9]:
        V[f"cal2 none ref=knn+ho sdmin={sdm:g}"] = lambda c, sdm=sdm: top_mean(calib_seq(c, "none", "knn+ho", sd_min=sdm), 3)
    for sdm in [1.0]:
        for b in ["none", "knn100"]:
            t = f"{b} ref=knn+ho sdmin={sdm:g}"
            V[f"comb union {t} + stats"] = lambda c, b=b, sdm=sdm: top_mean(
                np.concatenate([calib_seq(c, b, "knn+ho", sd_min=sdm), calib_stats(c)], axis=1), 3
            )
            V[f"comb union {t} + stats sdmin"] = lambda c, b=b, sdm=sdm: top_mean(
                np.concatenate([calib_seq(c, b, "knn+ho", sd_min=sdm), calib_stats(c, sd_min=sdm)], axis=1), 3
            )
            V[f"comb max {t} + stats"] = lambda c, b=b, sdm=sdm: np.maximum(
                top_mean(calib_seq(c, b, "knn+ho", sd_min=sdm), 3), top_mean(calib_stats(c), 3)
            )
            V[f"comb mean {t} + stats"] = lambda c, b=b, sdm=sdm: 0.5 * (
                top_mean(calib_seq(c, b, "knn+ho", sd_min=sdm), 3) + top_mean(calib_stats(c), 3)
            )
            V[f"comb geo {t} + stats top3"] = lambda c, b=b, sdm=sdm: np.log(
                np.maximum(top_mean(calib_seq(c, b, "knn+ho", sd_min=sdm), 3), 1e-6)
            ) + np.log(np.maximum(top_mean(calib_stats(c), 3), 1e-6))
    # the same written out: two-sided log-ratio of each channel's s_f to its median over the
    # reference runs (no spread estimate at all)
    def logratio(c, base="none", ref="knn+ho", two_sided=True):
        lsf = np.log(np.maximum(c.sf(base), 1e-12))
        z = lsf - np.median(lsf[c.refmask(ref)], axis=0)
        return top_mean(np.abs(z) if two_sided else z, 3)

    for b in ["none", "knn100", "channel"]:
        for ref in ["knn", "knn+ho", "all", "train"]:
            V[f"logratio2 {b} ref={ref}"] = lambda c, b=b, ref=ref: logratio(c, b, ref)
        V[f"logratio1 {b} ref=knn+ho"] = lambda c, b=b: logratio(c, b, "knn+ho", False)
    # both sides of the time distribution: eq. 4's top half and the lowest half of the ratios
    # (checkup's default `score.calibration = "reference"`)
    def bottom_mean_time(r, frac=0.5):
        k = n_top(r.shape[0], frac)
        return np.sort(r, axis=0)[:k].mean(axis=0)

    def logratio_both(c, ref="knn+ho"):
        m = c.refmask(ref)
        lo = np.log(np.maximum(np.array([bottom_mean_time(r.e_rec) for r in c.runs]), 1e-12))
        hi = np.log(np.maximum(c.sf("none"), 1e-12))
        z = 0.5 * (np.abs(hi - np.median(hi[m], axis=0)) + np.abs(lo - np.median(lo[m], axis=0)))
        return top_mean(z, 3)

    V["logratio2 both none ref=knn+ho"] = logratio_both
    V["comb geo logratio2 none ref=knn+ho + stats top3"] = lambda c: np.log(np.maximum(logratio(c), 1e-6)) + np.log(
        np.maximum(top_mean(calib_stats(c), 3), 1e-6)
    )
    V["comb geo logratio2 none ref=knn+ho + statsknn"] = lambda c: np.log(np.maximum(logratio(c), 1e-6)) + np.log(
        np.maximum(stats_knn_baseline(c), 1e-12)
    )
    # raw score (relative to the reference runs' median raw score) with the stats-kNN distance
    V["comb geo raw none + statsknn"] = lambda c: np.log(np.maximum(top_mean(c.sf("none"), 3), 1e-12)) + np.log(
        np.maximum(stats_knn_baseline(c), 1e-12)
    )
    V["comb geo raw none + stats cal2 top3"] = lambda c: np.log(np.maximum(top_mean(c.sf("none"), 3), 1e-12)) + np.log(
        np.maximum(top_mean(calib_stats(c), 3), 1e-6)
    )
    V["comb geo raw none + cal2 none ref=knn+ho + statsknn"] = lambda c: np.log(np.maximum(top_mean(c.sf("none"), 3), 1e-12)) + np.log(
        np.maximum(top_mean(calib_seq(c, "none", "knn+ho"), 3), 1e-6)
    ) + np.log(np.maximum(stats_knn_baseline(c), 1e-12))
    V["comb mean none+nov10 ref=knn+ho"] = lambda c: (
        top_mean(calib_seq(c, "none", "knn+ho"), 3) + top_mean(calib_stats(c), 3) + calib_seq(c, "nov10", "knn+ho")[:, 0]
    ) / 3
    V["comb union none+nov10 ref=knn+ho"] = lambda c: top_mean(
        np.concatenate([calib_seq(c, "none", "knn+ho"), calib_stats(c), calib_seq(c, "nov10", "knn+ho")], axis=1), 3
    )
    # The sequence model's score and the whole-run statistics as two calibrated pieces of
    # evidence: the stats-kNN distance (leave-one-out for the reference runs, so that their own
    # distance is not zero) and the default's score, each as a robust z against the knn +
    # hold-out runs, summed or maxed; and one kNN over the joint run features (the baseline's
    # statistics and each channel's log-ratio to its reference median, in units of its MAD).
    def hybrid_parts(c):
        key = "hybrid"
        if key not in c._cache:
            bf, allm = baseline_features(c)
            ho = c.refmask("knn+ho")
            lsf = np.log(np.maximum(c.sf("none"), 1e-12))
            sz = lsf - np.median(lsf[ho], 0)
            c._cache[key] = (allm, ho, bf, sz, knn_loo(bf, allm), top_mean(np.abs(sz), 3))
        return c._cache[key]

    def rz(x, m):
        med = np.median(x[m])
        return (x - med) / (1.4826 * np.median(np.abs(x[m] - med)) + 1e-12)

    def hybrid(c, how):
        allm, ho, bf, sz, base, seq = hybrid_parts(c)
        zb, zs = rz(np.log(np.maximum(base, 1e-12)), ho), rz(np.log(np.maximum(seq, 1e-12)), ho)
        return zb + zs if how == "sum" else np.maximum(zb, zs)

    def jointknn(c, w, ref):
        allm, ho, bf, sz, _, _ = hybrid_parts(c)
        mad = 1.4826 * np.median(np.abs(sz[ho]), 0)
        mad = np.maximum(mad, 0.05 * np.median(mad) + 1e-12)
        return knn_loo(np.concatenate([bf, w * sz / mad], 1), allm if ref == "all" else ho)

    # The default since `score.statistics_weight` (src/statistics.rs): the calibrated sequence
    # score times the standardised whole-run statistics score to the power w. Linear in the
    # sequence score, so --ensemble's mean over members is the Rust ensemble's mean.
    def fused(c, w):
        seq = logratio(c)
        st = top_mean(calib_stats_std(c), 3)
        return seq if w == 0 else np.maximum(seq, 1e-6) * np.maximum(st, 1e-6) ** w

    for w in [0.1, 0.15, 0.2, 0.25, 0.5, 1.0]:
        V[f"fused w{w:g}"] = lambda c, w=w: fused(c, w)

    # ... and with `score.stuck_sensor` (the default): each channel's calibrated evidence is at
    # least ln(1 + u_f), u_f = the one-sided excess of its longest held-value stretch over the
    # train + knn runs' median, in units of max(1.4826 MAD, floor).
    def fused_stuck(c, w, floor=0.05):
        st = top_mean(calib_stats_std(c), 3)
        return np.maximum(seq_stuck(c, floor), 1e-6) * np.maximum(st, 1e-6) ** w

    for floor in [0.02, 0.05]:
        V[f"fused w0.15 stuck{floor:g}"] = lambda c, floor=floor: fused_stuck(c, 0.15, floor)
    V["stats std top3"] = lambda c: top_mean(calib_stats_std(c), 3)
    # The whole-run statistics as one multivariate distance: the stats-kNN baseline's distance
    # (leave-one-out for the train + knn runs) over its median on those runs, in place of (or
    # beside) the top-3 marginal robust z of `src/statistics.rs`.
    def statsknn_ratio(c, k=5):
        key = ("statsknn_ratio", k)
        if key not in c._cache:
            bf, allm = baseline_features(c)
            d = knn_loo(bf, allm, k)
            c._cache[key] = d / max(np.median(d[allm]), 1e-12)
        return c._cache[key]

    def fused_stuck_with(c, w, st):
        return np.maximum(seq_stuck(c), 1e-6) * np.maximum(st, 1e-6) ** w

    for w in [0.15, 0.25, 0.5, 1.0]:
        V[f"fused knnstat w{w:g} stuck"] = lambda c, w=w: fused_stuck_with(c, w, statsknn_ratio(c))
        V[f"fused maxstat w{w:g} stuck"] = lambda c, w=w: fused_stuck_with(
            c, w, np.maximum(top_mean(calib_stats_std(c), 3), statsknn_ratio(c))
        )
    V["stats knn ratio"] = lambda c: statsknn_ratio(c)

    # A fifth statistic beside the four of the previous `src/statistics.rs`: ln(mean |x[t+1] - x[t]| + 1e-3)
    # of the standardised values, the run's roughness (how much of its spread is fast), which
    # the mean, spread and extremes do not see.
    stats_std5, calib_stats_std5 = _stats_std5, _calib_stats_std5

    for w in [0.15, 0.25, 0.5, 1.0]:
        V[f"fused rough w{w:g} stuck"] = lambda c, w=w: fused_stuck_with(c, w, top_mean(calib_stats_std5(c), 3))
    V["stats std5 top3"] = lambda c: top_mean(calib_stats_std5(c), 3)

    # The two scores as two pieces of evidence on one scale: each one's log as a robust z
    # against its own reference runs (the sequence score: knn + hold-out; the statistics score:
    # train + knn, which it was centred on), then the larger of the two or their sum.
    def rzlog(x, m):
        lx = np.log(np.maximum(x, 1e-6))
        med = np.median(lx[m])
        return (lx - med) / max(1.4826 * np.median(np.abs(lx[m] - med)), 1e-6)

    for tag, stf in [("std", lambda c: top_mean(calib_stats_std(c), 3)), ("std5", lambda c: top_mean(calib_stats_std5(c), 3))]:
        V[f"zmax seq+stats {tag}"] = lambda c, stf=stf: np.maximum(rzlog(seq_stuck(c), c.refmask("knn+ho")), rzlog(stf(c), c.refmask("all")))
        V[f"zsum seq+stats {tag}"] = lambda c, stf=stf: rzlog(seq_stuck(c), c.refmask("knn+ho")) + rzlog(stf(c), c.refmask("all"))
        V[f"zsum seq+stats {tag}+knn"] = lambda c, stf=stf: rzlog(seq_stuck(c), c.refmask("knn+ho")) + rzlog(stf(c), c.refmask("all")) + rzlog(statsknn_ratio(c), c.refmask("all"))
        V[f"zsum seq+stats {tag} half"] = lambda c, stf=stf: rzlog(seq_stuck(c), c.refmask("knn+ho")) + 0.5 * rzlog(stf(c), c.refmask("all"))
    V["hybrid sum z (logratio2 + statsknn)"] = lambda c: hybrid(c, "sum")
    V["hybrid max z (logratio2 + statsknn)"] = lambda c: hybrid(c, "max")
    for w in [0.5, 1.0, 2.0]:
        for ref in ["all", "knn+ho"]:
            V[f"jointknn w{w:g} ref={ref}"] = lambda c, w=w, ref=ref: jointknn(c, w, ref)
    return V


def ensemble_variants():
    """Variants defined on a whole ensemble (the list of its members' dumps of one data set),
    as the Rust detector scores it, not as the mean of per-member variant scores."""
    E = {}

    def spread_log(x, m):
        lx = np.log(np.maximum(x[m], 1e-6))
        return 1.4826 * np.median(np.abs(lx - np.median(lx)))

    def seq_spread(c):
        """1.4826 MAD of ln s_seq over the member's reference runs (their calibrated score
        from the stored s_f, without stuck-sensor evidence: src/calibration.rs)."""
        lsf = np.log(np.maximum(c.sf("none"), 1e-12))
        m = c.refmask("knn+ho")
        z = top_mean(np.abs(lsf - np.median(lsf[m], axis=0)), 3)
        return spread_log(z, m)

    def balanced(cs, lam, stf):
        """`score.statistics_balance = "spread"` (src/detector.rs): each member's sequence score
        times s_stat to the member's power lam * b_m / d, then the mean over the members."""
        st = stf(cs[0])
        d = spread_log(st, cs[0].refmask("all"))
        out = []
        for c in cs:
            w = lam * min(max(seq_spread(c) / max(d, 1e-300), 0.01), 100.0)
            out.append(np.maximum(seq_stuck(c), 1e-6) * np.maximum(st, 1e-6) ** w)
        return np.mean(out, axis=0)

    for q in [0.9, 0.95]:
        E[f"balanced std5 tail{q:g} l1"] = lambda cs, q=q: balanced(cs, 1.0, lambda c: top_mean(_calib_stats_std5(c, tail=q), 3))
    for lam in [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0]:
        E[f"balanced std5 l{lam:g}"] = lambda cs, lam=lam: balanced(cs, lam, lambda c: top_mean(_calib_stats_std5(c), 3))
        E[f"balanced std l{lam:g}"] = lambda cs, lam=lam: balanced(cs, lam, lambda c: top_mean(calib_stats_std(c), 3))
    return E


def _stats_std5(c):
    """[n_runs, F, 5]: the four statistics of stats_std and the roughness ln(mean |x[t+1] - x[t]| +
    1e-3) of the standardised values (src/statistics.rs)."""
    key = "stats_std5"
    if key not in c._cache:
        refm = c.is_knn | c.is_train
        rv = np.concatenate([c.runs[i].values for i in np.nonzero(refm)[0]])
        mu, sd = rv.mean(0), rv.std(0)
        sd = np.where(sd > 1e-9, sd, 1.0)
        out = []
        for r in c.runs:
            z = (r.values - mu) / sd
            rough = np.log(np.abs(np.diff(z, axis=0)).mean(0) + 1e-3)
            out.append(np.stack([z.mean(0), np.log(z.std(0) + 1e-3), z.min(0), z.max(0), rough], 1))
        c._cache[key] = np.array(out)
    return c._cache[key]


def _calib_stats_std5(c, tail=None):
    """With `tail = q`: each entry's spread is at least its reference runs' central q-interval
    width over that of a normal distribution (a tail-aware spread: a statistic whose normal runs
    mostly sit at one value with a tail, such as a maximum set by a rare start-up transient, is
    not measured in units of its mode's narrow MAD alone)."""
    st = _stats_std5(c)
    m = c.refmask("all")
    out = []
    for j in range(st.shape[2]):
        kw = {}
        if tail is not None:
            from scipy.stats import norm

            lo, hi = np.quantile(st[m][:, :, j], [(1 - tail) / 2, (1 + tail) / 2], axis=0)
            kw["sd_min"] = (hi - lo) / (2 * norm.ppf((1 + tail) / 2))
        out.append(robust_z(st[:, :, j], m, **kw))
    return np.stack(out, 2).reshape(len(st), -1)


def knn_loo(x, refm, k=5):
    """Mean distance to the k nearest reference rows, a reference row's own excluded."""
    r = x[refm]
    ridx = np.nonzero(refm)[0]
    out = np.zeros(len(x))
    for i in range(len(x)):
        d = np.sqrt(((r - x[i]) ** 2).sum(1))
        d = np.sort(d[ridx != i])
        out[i] = d[: min(k, len(d))].mean()
    return out



FAMILIES = [
    ("sim-small", ["sim-small"]),
    ("sim-paper", ["sim-paper"]),
    ("tep", ["tep"]),
    ("skab", ["skab"]),
    ("basicmotions", ["uea-basicmotions-" + c for c in ["Badminton", "Running", "Standing", "Walking"]]),
    ("epilepsy", ["uea-epilepsy-" + c for c in ["EPILEPSY", "RUNNING", "SAWING", "WALKING"]]),
]
ALL_SETS = [s for _, ss in FAMILIES for s in ss]


def family_means(res, split):
    out = {}
    for fam, ss in FAMILIES:
        v = [res[s][split] for s in ss if s in res]
        if v:
            out[fam] = float(np.mean(v))
    return out


def seed_table(a):
    """Mean +- sd over seeds of per-family AUROC; with --ensemble N, "seed" s is the ensemble of
    the dumps s .. s+N-1 (its score the mean of theirs), as `model.ensemble = N` with
    `train.seed = s` trains it (members' seeds s, s+1, ...)."""
    V = variants()
    E = ensemble_variants()
    names = [n for n in a.exact.split(";") if n]
    dirs = a.seeds.split(",")
    n_ens = a.ensemble
    groups = [dirs[i : i + n_ens] for i in range(len(dirs) - n_ens + 1)]
    if a.n_seeds:
        groups = groups[: a.n_seeds]
    per = {n: {} for n in names}  # name -> family -> [per seed]
    for group in groups:
        sets = [s for s in a.sets.split(",") if all(os.path.isfile(os.path.join(d, s, "index.json")) for d in group)]
        res = {n: {} for n in names}
        for s in sets:
            ctxs = [Ctx(os.path.join(d, s)) for d in group]
            ctx = ctxs[0]
            for n in names:
                if n in E:
                    sc = np.asarray(E[n](ctxs), dtype=np.float64)
                else:
                    sc = np.mean([np.asarray(V[n](c), dtype=np.float64) for c in ctxs], axis=0)
                res[n][s] = {sp: auroc(sc[ctx.split == sp], ctx.y[ctx.split == sp]) for sp in ["val", "test"]}
        for n in names:
            for split in ["val", "test"]:
                full = {}
                for fam, v in family_means(res[n], split).items():
                    # a family counts for a seed only when all its sets are there
                    if all(s in res[n] for s in dict(FAMILIES)[fam]):
                        per[n].setdefault((fam, split), []).append(v)
                        full[fam] = v
                # the mean over the families, where this seed has all of them
                if len(full) == len(FAMILIES):
                    per[n].setdefault(("~mean over families", split), []).append(float(np.mean(list(full.values()))))
            for s in res[n]:
                per[n].setdefault(("set " + s, "test"), []).append(res[n][s]["test"])
        print(f"# {'+'.join(group)} done", file=sys.stderr)
    keys = sorted({k for n in names for k in per[n]}, key=lambda k: (k[0].startswith("set "), k))
    print("| family/split | " + " | ".join(names) + " |")
    print("|" + "---|" * (len(names) + 1))
    for k in keys:
        cells = []
        for n in names:
            v = per[n].get(k, [])
            cells.append(f"{np.mean(v):.3f} ± {np.std(v, ddof=1) if len(v) > 1 else float('nan'):.3f} (n={len(v)})" if v else "-")
        print(f"| {k[0]} {k[1]} | " + " | ".join(cells) + " |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dumps", help="folder with one dump folder per data set")
    ap.add_argument("--sets", default=",".join(ALL_SETS))
    ap.add_argument("--variants", default="", help="comma-separated substrings: keep matching variants only")
    ap.add_argument("--json", help="write all results here")
    ap.add_argument("--sort", action="store_true", help="sort rows by family-weighted mean val AUROC")
    ap.add_argument(
        "--seeds",
        help="comma-separated dump folders (one per training seed): print mean +- sd over seeds of the "
        "per-family test AUROC for the variants named exactly in --exact",
    )
    ap.add_argument("--exact", default="", help="semicolon-separated exact variant names (with --seeds)")
    ap.add_argument("--ensemble", type=int, default=1, help="with --seeds: score each seed as the ensemble of N consecutive dumps")
    ap.add_argument("--n-seeds", type=int, default=0, help="with --seeds: use only the first K ensembles (0 = all)")
    a = ap.parse_args()
    if a.seeds:
        return seed_table(a)
    sets = [s for s in a.sets.split(",") if os.path.isfile(os.path.join(a.dumps, s, "index.json"))]
    missing = [s for s in a.sets.split(",") if s not in sets]
    if missing:
        print(f"# missing dumps: {', '.join(missing)}", file=sys.stderr)
    V = variants()
    if a.variants:
        keys = [k.strip() for k in a.variants.split(",")]
        V = {n: f for n, f in V.items() if n == "baseline stats-knn" or any(k in n for k in keys)}
    res = {n: {} for n in V}
    for s in sets:
        ctx = Ctx(os.path.join(a.dumps, s))
        for n, fn in V.items():
            sc = np.asarray(fn(ctx), dtype=np.float64)
            rec = {}
            for split in ["val", "test"]:
                m = ctx.split == split
                rec[split] = auroc(sc[m], ctx.y[m])
            res[n][s] = rec
        print(f"# {s} done", file=sys.stderr)

    rows = []
    for n in V:
        fv = family_means(res[n], "val")
        ft = family_means(res[n], "test")
        rows.append(
            {
                "variant": n,
                "per_set": res[n],
                "mean_val_all": float(np.mean([res[n][s]["val"] for s in sets])),
                "mean_test_all": float(np.mean([res[n][s]["test"] for s in sets])),
                "fam_val": fv,
                "fam_test": ft,
                "mean_val_fam": float(np.mean(list(fv.values()))),
                "mean_test_fam": float(np.mean(list(ft.values()))),
                "min_test": float(np.min([res[n][s]["test"] for s in sets])),
            }
        )
    if a.sort:
        rows.sort(key=lambda r: -r["mean_val_fam"])
    short = {s: s.replace("uea-basicmotions-", "BM-").replace("uea-epilepsy-", "EP-") for s in sets}
    hdr = ["variant"] + [f"{short[s]} v/t" for s in sets] + ["meanV all", "meanV fam", "meanT fam", "minT"]
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for r in rows:
        cells = [r["variant"]] + [f"{r['per_set'][s]['val']:.3f}/{r['per_set'][s]['test']:.3f}" for s in sets]
        cells += [f"{r['mean_val_all']:.3f}", f"{r['mean_val_fam']:.3f}", f"{r['mean_test_fam']:.3f}", f"{r['min_test']:.3f}"]
        print("| " + " | ".join(cells) + " |")
    print()
    fams = [f for f, _ in FAMILIES if f in rows[0]["fam_val"]]
    print("| variant | " + " | ".join(f"{f} v/t" for f in fams) + " | meanV fam |")
    print("|" + "---|" * (len(fams) + 2))
    for r in rows:
        print(
            "| "
            + r["variant"]
            + " | "
            + " | ".join(f"{r['fam_val'][f]:.3f}/{r['fam_test'][f]:.3f}" for f in fams)
            + f" | {r['mean_val_fam']:.3f} |"
        )
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
