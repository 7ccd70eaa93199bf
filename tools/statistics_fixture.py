#!/usr/bin/env python3
"""Independent reference for `src/statistics.rs`: the whole-run statistics evidence of a small
deterministic input, and the spread of the reference runs' statistics scores, computed with numpy the way tools/score_variants.py's study computed it.
Prints the numbers that `statistics::tests::matches_the_numpy_reference` asserts.

    python3 tools/statistics_fixture.py
"""
import numpy as np

F = 3


def run(r, t_len):
    t = np.arange(t_len)[:, None]
    c = np.arange(F)[None, :]
    # computed in float64 and stored as float32, as the Rust test's runs are
    return (np.sin(0.7 * t + 1.3 * r + c) * (1 + 0.5 * c) + 0.1 * r * c + 10.0 * c).astype(np.float32)


ref = [run(r, 7 + r) for r in range(6)]
query = run(9, 12)
query[:, 1] *= np.float32(3.0)
query[:, 2] += np.float32(0.4)  # float32 arithmetic, as in Rust
ref = [v.astype(np.float64) for v in ref]
query = query.astype(np.float64)

n0 = 3.0


def fit(runs, tail=False):
    """The reference of `runs`: the feature function (standardised on all their samples), the
    statistics X [R, F, 5], their centre and spread [F, 5] (with `tail`, at least the central
    95 % interval, NumPy's default linear quantiles, over 2 * 1.959964 = 2 *
    scipy.stats.norm.ppf(0.975))."""
    allv = np.concatenate(runs)
    mu, sd = allv.mean(0), allv.std(0)
    sd = np.where(sd > 1e-9, sd, 1.0)

    def feats(v):
        z = (v - mu) / sd
        rough = np.log(np.abs(np.diff(z, axis=0)).mean(0) + 1e-3)  # mean absolute step
        return np.stack([z.mean(0), np.log(z.std(0) + 1e-3), z.min(0), z.max(0), rough], 1)  # [F, 5]

    X = np.array([feats(v) for v in runs])  # [R, F, 5]
    n = X.shape[0]
    centre = np.median(X, 0)
    mad = 1.4826 * np.median(np.abs(X - centre), 0)  # [F, 5]
    pooled = np.median(mad, 0)  # [5]: per statistic over channels
    spread = np.sqrt((n * mad**2 + n0 * pooled**2) / (n + n0))
    spread = np.maximum(spread, 0.05 * np.maximum(pooled, 1e-12))
    if tail:
        lo, hi = np.quantile(X, [0.025, 0.975], axis=0)
        spread = np.maximum(spread, (hi - lo) / (2 * 1.959963984540054))
    return feats, X, centre, spread


feats, X, centre, spread = fit(ref)
z = np.abs(feats(query) - centre) / spread
top = np.sort(z.ravel())[::-1][:3].mean()
# Shortest round-trip decimal forms (Python's float repr), as the Rust test writes them.
print("features(query) [F,5] =", [float(v) for v in feats(query).ravel()])
print("evidence [F,5] =", [float(v) for v in z.ravel()])
print("score (top 3) =", float(top))
# The spread d of ln s_stat over the reference runs (each scored against the same centre and
# spread), for the balanced power p = lambda * b / d.
ref_scores = np.array([np.sort((np.abs(x - centre) / spread).ravel())[::-1][:3].mean() for x in X])
lr = np.log(np.maximum(ref_scores, 1e-6))
print("score spread d =", float(1.4826 * np.median(np.abs(lr - np.median(lr)))))

# score.statistics_spread = "tail": the reference runs again, with one start-up spike in the
# last run's channel 0 (its maximum is then one run's excursion, the case the tail spread is for).
spiked = [run(r, 7 + r) for r in range(6)]
spiked[5][2, 0] += np.float32(4.0)
spiked = [v.astype(np.float64) for v in spiked]
_, _, _, mad_t = fit(spiked)
fe, _, c_t, tail_t = fit(spiked, tail=True)
print("spiked: mad spread of the maximum [F] =", [float(v) for v in mad_t[:, 3]])
print("spiked: tail spread of the maximum [F] =", [float(v) for v in tail_t[:, 3]])
print("spiked: tail evidence [F,5] =", [float(v) for v in (np.abs(fe(query) - c_t) / tail_t).ravel()])


# Stuck sensors: the held fraction h_f (longest stretch of exactly repeated values / T), its
# median and spread max(1.4826 MAD, 0.05) over the reference runs, and the one-sided evidence of
# a query whose channel 0 holds its 6th value for the rest of the run.
def held(v):
    same = np.vstack([np.zeros((1, v.shape[1]), bool), v[1:] == v[:-1]])
    out = []
    for f in range(v.shape[1]):
        best = cur = 0
        for s in same[:, f]:
            cur = cur + 1 if s else 0
            best = max(best, cur)
        out.append((best + 1) / len(v))
    return np.array(out)


H = np.array([held(v) for v in ref])
hc = np.median(H, 0)
hs = np.maximum(1.4826 * np.median(np.abs(H - hc), 0), 0.05)
stuck = run(9, 12).astype(np.float64)
stuck[6:, 0] = stuck[5, 0]
print("held centre =", [float(v) for v in hc])
print("stuck evidence =", [float(v) for v in np.maximum(held(stuck) - hc, 0) / hs])
