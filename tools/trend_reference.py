#!/usr/bin/env python3
"""Reference values for src/history/trend.rs (Theil-Sen slope, Mann-Kendall test), from SciPy.

Run: python3 tools/trend_reference.py   (needs numpy and scipy; developers only)

Mann-Kendall: S and its tie-corrected variance are Kendall's tau-b numerator and variance for
x = time (no ties) against y; SciPy's kendalltau(method="asymptotic") gives z = S / sqrt(Var S)
without the continuity correction, so the corrected z = (S - sign S) / sqrt(Var S) is computed
from SciPy's pieces here, and its p-values with scipy.stats.norm.
"""
import numpy as np
from scipy import stats

cases = {
    "irregular_with_ties": (
        [0.0, 1.0, 3.0, 4.0, 7.0, 8.0, 10.0, 14.0, 15.0, 17.0, 21.0, 22.0],
        [0.51, 0.48, 0.55, 0.55, 0.61, 0.47, 0.66, 0.70, 0.62, 0.70, 0.81, 0.79],
    ),
    "flat_noise": (
        list(range(15)),
        [1.2, 0.9, 1.1, 1.0, 1.3, 0.8, 1.0, 1.1, 0.9, 1.2, 1.0, 1.0, 0.95, 1.05, 1.1],
    ),
    "falling": ([0.0, 2.0, 4.0, 6.0, 8.0, 10.0], [3.0, 2.9, 2.5, 2.6, 2.0, 1.7]),
}

for name, (x, y) in cases.items():
    x, y = np.array(x), np.array(y)
    n = len(x)
    ts = stats.theilslopes(y, x)
    s = sum(np.sign(x[j] - x[i]) * np.sign(y[j] - y[i]) for i in range(n) for j in range(i + 1, n))
    _, counts = np.unique(y, return_counts=True)
    var = (n * (n - 1) * (2 * n + 5) - sum(t * (t - 1) * (2 * t + 5) for t in counts)) / 18.0
    tau, p_scipy = stats.kendalltau(x, y, method="asymptotic")
    z_uncorrected = s / np.sqrt(var)
    # Consistency with SciPy's own test: its two-sided p is that of the uncorrected z.
    assert abs(2 * stats.norm.sf(abs(z_uncorrected)) - p_scipy) < 1e-12, name
    z = (s - np.sign(s)) / np.sqrt(var)
    print(
        f"{name}: slope {ts.slope!r} intercept {ts.intercept!r} S {s!r} var {var!r} "
        f"z {z!r} p_rising {stats.norm.sf(z)!r} p_two_sided {2 * stats.norm.sf(abs(z))!r}"
    )
