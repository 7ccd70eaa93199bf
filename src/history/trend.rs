//! Trend statistics of a robot's scores over time: the Theil–Sen slope (a robust slope: the
//! median of all pairwise slopes, unmoved by a few outlying runs) and the Mann–Kendall test (is
//! there a monotonic trend at all, whatever its shape), both distribution-free and small enough
//! to write out here. Checked against SciPy (`tools/trend_reference.py`, values in the tests).

/// A trend estimate over `(x, y)` points (x: days, y: a score).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trend {
    /// Points used.
    pub n: usize,
    /// Theil–Sen slope: the median of `(y_j - y_i) / (x_j - x_i)` over pairs with `x_i != x_j`
    /// (y per unit of x).
    pub slope: f64,
    /// `median(y) - slope * median(x)` (SciPy's `theilslopes` intercept).
    pub intercept: f64,
    /// Mann–Kendall statistic `S = Σ_{i<j} sign(x_j - x_i) sign(y_j - y_i)`.
    pub s: f64,
    /// Variance of `S` under no trend, corrected for ties in `y`.
    pub var_s: f64,
    /// `(S - sign S) / sqrt(Var S)` (with the continuity correction).
    pub z: f64,
    /// One-sided p-value of a rising trend, `P(Z >= z)`.
    pub p_rising: f64,
    /// Two-sided p-value.
    pub p_two_sided: f64,
}

/// The Theil–Sen slope and the Mann–Kendall test of `y` over `x`; `None` for fewer than 3
/// points or when all `x` are equal.
pub fn trend(x: &[f64], y: &[f64]) -> Option<Trend> {
    let n = x.len().min(y.len());
    if n < 3 {
        return None;
    }
    let mut slopes = Vec::with_capacity(n * (n - 1) / 2);
    let mut s = 0f64;
    for i in 0..n {
        for j in i + 1..n {
            let dx = x[j] - x[i];
            if dx != 0.0 {
                slopes.push((y[j] - y[i]) / dx);
            }
            s += sign(dx) * sign(y[j] - y[i]);
        }
    }
    if slopes.is_empty() {
        return None;
    }
    let slope = median(&mut slopes);
    let intercept = median(&mut y[..n].to_vec()) - slope * median(&mut x[..n].to_vec());
    let nf = n as f64;
    let mut ys = y[..n].to_vec();
    ys.sort_by(f64::total_cmp);
    let mut ties = 0f64;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && ys[j + 1] == ys[i] {
            j += 1;
        }
        let t = (j - i + 1) as f64;
        ties += t * (t - 1.0) * (2.0 * t + 5.0);
        i = j + 1;
    }
    let var_s = (nf * (nf - 1.0) * (2.0 * nf + 5.0) - ties) / 18.0;
    let z = if var_s > 0.0 { (s - sign(s)) / var_s.sqrt() } else { 0.0 };
    Some(Trend {
        n,
        slope,
        intercept,
        s,
        var_s,
        z,
        p_rising: normal_sf(z),
        p_two_sided: (2.0 * normal_sf(z.abs())).min(1.0),
    })
}

fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The median (mean of the middle two for an even count); `v` non-empty.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// `P(Z >= z)` for a standard normal `Z`.
pub fn normal_sf(z: f64) -> f64 {
    let x = z / std::f64::consts::SQRT_2;
    if x >= 0.0 { 0.5 * erfc(x) } else { 1.0 - 0.5 * erfc(-x) }
}

/// `erfc(x)` for `x >= 0`: the Maclaurin series of erf below 2.5 (cancellation costs at most
/// about 4 of the 16 digits there), the continued fraction of erfc above (Laplace's, evaluated
/// backwards over a fixed number of terms: converged to double precision from x = 2.5).
fn erfc(x: f64) -> f64 {
    if x < 2.5 {
        let mut term = x;
        let mut sum = x;
        let x2 = x * x;
        for k in 1..200 {
            term *= -x2 / k as f64;
            let add = term / (2 * k + 1) as f64;
            sum += add;
            if add.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        1.0 - 2.0 / std::f64::consts::PI.sqrt() * sum
    } else {
        let mut k = x;
        for i in (1..=120).rev() {
            k = x + (i as f64 / 2.0) / k;
        }
        (-x * x).exp() / (std::f64::consts::PI.sqrt() * k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1e-300)
    }

    /// Values from `python3 tools/trend_reference.py` (SciPy 1.17: `theilslopes`, the
    /// Mann–Kendall S and variance as in `kendalltau`, `norm.sf`).
    #[test]
    fn matches_scipy() {
        let x = [0.0, 1.0, 3.0, 4.0, 7.0, 8.0, 10.0, 14.0, 15.0, 17.0, 21.0, 22.0];
        let y = [0.51, 0.48, 0.55, 0.55, 0.61, 0.47, 0.66, 0.70, 0.62, 0.70, 0.81, 0.79];
        let t = trend(&x, &y).unwrap();
        assert!(close(t.slope, 0.013636363636363634, 1e-12), "{t:?}");
        assert!(close(t.intercept, 0.4922727272727273, 1e-12));
        assert_eq!(t.s, 46.0);
        assert!(close(t.var_s, 210.66666666666666, 1e-12), "ties: 0.55 and 0.70 twice each");
        assert!(close(t.z, 3.100377682178721, 1e-12));
        assert!(close(t.p_rising, 0.0009663701159141672, 1e-9), "{}", t.p_rising);
        assert!(close(t.p_two_sided, 0.0019327402318283344, 1e-9));

        let y = [1.2, 0.9, 1.1, 1.0, 1.3, 0.8, 1.0, 1.1, 0.9, 1.2, 1.0, 1.0, 0.95, 1.05, 1.1];
        let x: Vec<f64> = (0..15).map(f64::from).collect();
        let t = trend(&x, &y).unwrap();
        assert_eq!((t.slope, t.intercept, t.s), (0.0, 1.0, -2.0));
        assert!(close(t.var_s, 394.0, 1e-12));
        assert!(close(t.z, -0.05037927218598784, 1e-12));
        assert!(close(t.p_rising, 0.5200899230961729, 1e-9));
        assert!(close(t.p_two_sided, 0.9598201538076542, 1e-9));

        let t = trend(&[0.0, 2.0, 4.0, 6.0, 8.0, 10.0], &[3.0, 2.9, 2.5, 2.6, 2.0, 1.7]).unwrap();
        assert!(close(t.slope, -0.13, 1e-12) && close(t.intercept, 3.1999999999999997, 1e-12));
        assert_eq!(t.s, -13.0);
        assert!(close(t.var_s, 28.333333333333332, 1e-12));
        assert!(close(t.z, -2.2544074479065386, 1e-12));
        assert!(close(t.p_rising, 0.9879147264127274, 1e-9));
        assert!(close(t.p_two_sided, 0.024170547174545247, 1e-9));
    }

    #[test]
    fn normal_tail_and_degenerate_inputs() {
        // scipy.stats.norm.sf(4.0), norm.sf(1.0), norm.sf(-2.0)
        assert!(close(normal_sf(4.0), 3.167124183311986e-05, 1e-9), "{}", normal_sf(4.0));
        assert!(close(normal_sf(1.0), 0.15865525393145707, 1e-9));
        assert!(close(normal_sf(-2.0), 0.9772498680518208, 1e-9));
        assert!(close(normal_sf(3.5355339059327378), 0.0002034760087224789, 1e-9), "x = 2.5 boundary");
        assert_eq!(normal_sf(0.0), 0.5);
        assert!(trend(&[1.0, 2.0], &[1.0, 2.0]).is_none());
        assert!(trend(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).is_none());
        let t = trend(&[0.0, 1.0, 2.0], &[5.0, 5.0, 5.0]).unwrap();
        assert_eq!((t.slope, t.s, t.var_s, t.z), (0.0, 0.0, 0.0, 0.0));
    }
}
