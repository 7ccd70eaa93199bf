//! One-dimensional Parzen estimators, the densities l(x) and g(x) of TPE.
//!
//! A numeric parameter gets a mixture of truncated normals, one kernel per observation plus a
//! wide *prior* kernel at the middle of the range (so a density built from three points still
//! puts mass everywhere and TPE keeps exploring). Bandwidths follow Optuna's univariate rule:
//! each kernel is as wide as the larger gap to its sorted neighbours (the outermost kernels use
//! their inner gap only), clipped to `[range / min(100, n + 2), range]` ("magic clip") so that
//! kernels neither collapse onto a point nor exceed the range. A categorical parameter gets
//! smoothed counts: each observation is a kernel with mass 1 on its choice plus
//! `prior_weight / (n + 1)` on every choice, and a uniform prior kernel.
//!
//! Everything works on the *transformed* axis (log for log parameters, `low - 0.5 ..
//! high + 0.5` for ints), where the Jacobian of the transform is common to l and g and so drops
//! out of their ratio.

use rand::Rng;
use rand_distr::{Distribution as _, StandardNormal};

const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;
const FRAC_1_SQRT_PI: f64 = 0.564_189_583_547_756_3;

/// erf(x) for |x| < ~3 by the everywhere-positive series
/// `erf(x) = 2/sqrt(pi) * exp(-x^2) * sum_n 2^n x^(2n+1) / (1*3*...*(2n+1))`, which has no
/// cancellation (unlike the alternating Taylor series).
fn erf_series(x: f64) -> f64 {
    let x2 = x * x;
    let mut term = x;
    let mut sum = x;
    let mut n = 0.0;
    while term.abs() > 1e-17 * sum.abs() && n < 200.0 {
        n += 1.0;
        term *= 2.0 * x2 / (2.0 * n + 1.0);
        sum += term;
    }
    2.0 * FRAC_1_SQRT_PI * (-x2).exp() * sum
}

/// `exp(x^2) * erfc(x)` for x >= 2 by the continued fraction
/// `erfc(x) = exp(-x^2)/sqrt(pi) * 1/(x + (1/2)/(x + 1/(x + (3/2)/(x + ...))))`, evaluated
/// backwards from a fixed depth that is ample for x >= 2.
fn erfcx_cf(x: f64) -> f64 {
    let mut t = x;
    for n in (1..=80).rev() {
        t = x + (n as f64 * 0.5) / t;
    }
    FRAC_1_SQRT_PI / t
}

/// The complementary error function, accurate to a few ulps relative even deep in the tail.
pub(crate) fn erfc(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    if x < 0.0 {
        2.0 - erfc(-x)
    } else if x < 2.0 {
        1.0 - erf_series(x)
    } else {
        (-x * x).exp() * erfcx_cf(x)
    }
}

/// ln(erfc(x)) for x >= 0 without underflow (erfc(40) is below the smallest f64).
fn ln_erfc_nonneg(x: f64) -> f64 {
    if x < 2.0 { erfc(x).ln() } else { -x * x + erfcx_cf(x).ln() }
}

/// ln(Phi(z)), Phi the standard normal CDF, accurate in both tails.
pub(crate) fn log_ndtr(z: f64) -> f64 {
    let u = z * std::f64::consts::FRAC_1_SQRT_2;
    if z > 0.0 { (-0.5 * erfc(u)).ln_1p() } else { ln_erfc_nonneg(-u) - std::f64::consts::LN_2 }
}

/// ln(Phi(hi) - Phi(lo)) for lo < hi: the log-probability of a standard normal falling in
/// `[lo, hi]`, computed in the tail where the difference does not cancel.
pub(crate) fn log_diff_ndtr(lo: f64, hi: f64) -> f64 {
    if lo >= hi {
        return f64::NEG_INFINITY;
    }
    if lo >= 0.0 {
        // Mirror into the lower tail, where Phi is small and precise.
        return log_diff_ndtr(-hi, -lo);
    }
    if hi <= 0.0 {
        let a = log_ndtr(hi);
        let b = log_ndtr(lo);
        // a + ln(1 - exp(b - a)); -expm1 keeps precision when b is close to a.
        return a + (-(b - a).exp_m1()).ln();
    }
    let u = std::f64::consts::FRAC_1_SQRT_2;
    (1.0 - 0.5 * erfc(hi * u) - 0.5 * erfc(-lo * u)).ln()
}

/// ln(sum(exp(v))) without overflow.
pub(crate) fn log_sum_exp(v: impl Iterator<Item = f64> + Clone) -> f64 {
    let m = v.clone().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + v.map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Draws an index with probability proportional to `weights` (non-negative, positive sum).
pub(crate) fn weighted_index<R: Rng + ?Sized>(weights: &[f64], rng: &mut R) -> usize {
    let total: f64 = weights.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (i, w) in weights.iter().enumerate() {
        if u < *w {
            return i;
        }
        u -= w;
    }
    // Rounding left u just past the end: the last positive weight.
    weights.iter().rposition(|w| *w > 0.0).unwrap_or(0)
}

/// Settings shared by the estimators, as in Optuna's `TPESampler`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ParzenSettings {
    pub prior_weight: f64,
    pub consider_magic_clip: bool,
    pub consider_endpoints: bool,
}

/// Optuna's neighbour-gap bandwidths for the ascending points `sorted` `[k]` inside
/// `[low, high]`: each point's larger gap to its neighbours, the bounds acting as outer
/// neighbours; unless `consider_endpoints`, the outermost two take their inner gap only. `[k]`
fn gap_bandwidths(sorted: &[f64], low: f64, high: f64, consider_endpoints: bool) -> Vec<f64> {
    let k = sorted.len();
    // 0 = low, 1..=k the sorted points, k + 1 = high.
    let point = |i: usize| -> f64 {
        if i == 0 {
            low
        } else if i == k + 1 {
            high
        } else {
            sorted[i - 1]
        }
    };
    let mut sigmas: Vec<f64> = (1..=k).map(|i| (point(i) - point(i - 1)).max(point(i + 1) - point(i))).collect();
    if !consider_endpoints && k >= 2 {
        sigmas[0] = point(2) - point(1);
        sigmas[k - 1] = point(k) - point(k - 1);
    }
    sigmas
}

/// Bandwidth bounds for `n` observations: `[range / min(100, n + 2), range]` with the magic
/// clip, else `[1e-12, range]`.
fn sigma_bounds(range: f64, n: usize, magic_clip: bool) -> (f64, f64) {
    if magic_clip { (range / (n as f64 + 2.0).min(100.0), range) } else { (1e-12, range) }
}

/// ln of each kernel's mass inside `[low, high]`. `[K]`
fn log_norms(mus: &[f64], sigmas: &[f64], low: f64, high: f64) -> Vec<f64> {
    mus.iter().zip(sigmas).map(|(&m, &sg)| log_diff_ndtr((low - m) / sg, (high - m) / sg)).collect()
}

/// A draw from the normal (`mu`, `sigma`) truncated to `[low, high]`, by rejection. Every mean
/// lies inside the bounds and sigma <= range, so at least a third of the normal's mass is
/// inside: rejection needs about 3 draws at worst (`mu` after 200 misses, never reached).
fn sample_truncated<R: Rng + ?Sized>(mu: f64, sigma: f64, low: f64, high: f64, rng: &mut R) -> f64 {
    for _ in 0..200 {
        let z: f64 = StandardNormal.sample(rng);
        let x = mu + sigma * z;
        if (low..=high).contains(&x) {
            return x;
        }
    }
    mu
}

/// A mixture of normals truncated to `[low, high]` on the transformed axis.
///
/// With `discrete`, the axis is an integer axis stretched by half a unit on each side
/// (`low = int_low - 0.5`), and `log_pdf(x)` is the log *mass* of `[x - 0.5, x + 0.5]`, the
/// probability that sampling and rounding gives `x`.
#[derive(Debug, Clone)]
pub(crate) struct NumericParzen {
    low: f64,
    high: f64,
    discrete: bool,
    /// Normalised mixture weights, `[K]` (observations then prior).
    log_weights: Vec<f64>,
    weights: Vec<f64>,
    mus: Vec<f64>,
    sigmas: Vec<f64>,
    /// ln of each kernel's mass inside `[low, high]`, `[K]`.
    log_norms: Vec<f64>,
}

impl NumericParzen {
    /// Builds the estimator from observations `obs` `[n]` (already transformed, inside the
    /// bounds) and their weights `[n]` (older trials may weigh less). Requires `low < high`.
    pub fn new(obs: &[f64], obs_weights: &[f64], low: f64, high: f64, discrete: bool, s: ParzenSettings) -> Self {
        debug_assert_eq!(obs.len(), obs_weights.len());
        let n = obs.len();
        let range = high - low;
        let prior_mu = 0.5 * (low + high);

        // Bandwidth: larger gap to the sorted neighbours, the bounds acting as outer neighbours.
        let mut with_prior: Vec<(f64, usize)> = obs.iter().copied().zip(0..).collect();
        with_prior.push((prior_mu, n));
        with_prior.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let sorted: Vec<f64> = with_prior.iter().map(|p| p.0).collect();
        let sorted_sigmas = gap_bandwidths(&sorted, low, high, s.consider_endpoints);
        let (min_sigma, max_sigma) = sigma_bounds(range, n, s.consider_magic_clip);
        let mut sigmas = vec![0.0; n];
        for (rank, &(_, idx)) in with_prior.iter().enumerate() {
            if idx < n {
                sigmas[idx] = sorted_sigmas[rank].clamp(min_sigma, max_sigma);
            }
        }
        let mut mus: Vec<f64> = obs.iter().map(|&m| m.clamp(low, high)).collect();
        mus.push(prior_mu);
        sigmas.push(range);

        let mut weights: Vec<f64> = obs_weights.to_vec();
        weights.push(s.prior_weight);
        let total: f64 = weights.iter().sum();
        for w in &mut weights {
            *w /= total;
        }
        let log_weights = weights.iter().map(|w| w.ln()).collect();
        let log_norms = log_norms(&mus, &sigmas, low, high);
        Self { low, high, discrete, log_weights, weights, mus, sigmas, log_norms }
    }

    /// Draws a point of the transformed axis in `[low, high]` (continuous also when discrete:
    /// the caller rounds).
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        let k = weighted_index(&self.weights, rng);
        sample_truncated(self.mus[k], self.sigmas[k], self.low, self.high, rng)
    }

    /// ln density (continuous) or ln mass (discrete) of the mixture at `x`.
    pub fn log_pdf(&self, x: f64) -> f64 {
        let terms = (0..self.mus.len()).map(|k| {
            let (mu, sg) = (self.mus[k], self.sigmas[k]);
            let lp = if self.discrete {
                let lo = (x - 0.5).max(self.low);
                let hi = (x + 0.5).min(self.high);
                log_diff_ndtr((lo - mu) / sg, (hi - mu) / sg)
            } else {
                let z = (x - mu) / sg;
                -0.5 * z * z - sg.ln() - LN_SQRT_2PI
            };
            self.log_weights[k] + lp - self.log_norms[k]
        });
        log_sum_exp(terms)
    }
}

/// Smoothed-count estimator over the indices of a categorical's choices.
#[derive(Debug, Clone)]
pub(crate) struct CategoricalParzen {
    /// Probability of each choice, `[C]`, summing to 1.
    probs: Vec<f64>,
}

impl CategoricalParzen {
    /// `obs` are choice indices `[n]` (each `< n_choices`), `obs_weights` their weights `[n]`.
    pub fn new(obs: &[usize], obs_weights: &[f64], n_choices: usize, s: ParzenSettings) -> Self {
        let n = obs.len();
        let mut weights: Vec<f64> = obs_weights.to_vec();
        weights.push(s.prior_weight);
        let total: f64 = weights.iter().sum();
        let smooth = s.prior_weight / (n as f64 + 1.0);
        let row_total = 1.0 + smooth * n_choices as f64;
        // Mixture of the per-observation kernels and the uniform prior kernel.
        let mut probs = vec![weights[n] / total / n_choices as f64; n_choices];
        for (&o, &w) in obs.iter().zip(obs_weights) {
            let w = w / total;
            for (j, p) in probs.iter_mut().enumerate() {
                let row = if j == o { 1.0 + smooth } else { smooth };
                *p += w * row / row_total;
            }
        }
        Self { probs }
    }

    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> usize {
        weighted_index(&self.probs, rng)
    }

    pub fn log_pdf(&self, i: usize) -> f64 {
        self.probs.get(i).map_or(f64::NEG_INFINITY, |p| p.ln())
    }

    #[cfg(test)]
    pub fn probs(&self) -> &[f64] {
        &self.probs
    }
}

/// One parameter's kernels in a [`JointParzen`]: kernel `k` of every parameter belongs to
/// observation `k`, the last to the prior.
#[derive(Debug, Clone)]
pub(crate) enum DimKernels {
    /// Truncated normals on the transformed axis (see [`NumericParzen`] for `discrete`).
    Numeric { low: f64, high: f64, discrete: bool, mus: Vec<f64>, sigmas: Vec<f64>, log_norms: Vec<f64> },
    /// `probs[k][c]`: probability of choice `c` under kernel `k` (each row sums to 1).
    Categorical { probs: Vec<Vec<f64>> },
}

impl DimKernels {
    /// Kernels of a numeric parameter from observations `obs` `[n]` on the transformed axis,
    /// with Optuna 5's multivariate bandwidths: each kernel as wide as the larger gap to its
    /// sorted neighbours among the *observations* (the bounds as outer neighbours; the prior
    /// takes no part), the outermost ones their inner gap only (unless `consider_endpoints`),
    /// clipped to `[range / min(100, n + 2), range]`. The prior kernel sits at the middle with
    /// the whole range as its width. Requires `low < high`.
    pub fn numeric(obs: &[f64], low: f64, high: f64, discrete: bool, s: ParzenSettings) -> Self {
        let n = obs.len();
        let range = high - low;
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| obs[a].total_cmp(&obs[b]).then(a.cmp(&b)));
        let sorted: Vec<f64> = order.iter().map(|&i| obs[i]).collect();
        let sorted_sigmas = gap_bandwidths(&sorted, low, high, s.consider_endpoints);
        let (min_sigma, max_sigma) = sigma_bounds(range, n, s.consider_magic_clip);
        let mut sigmas = vec![0.0; n];
        for (rank, &idx) in order.iter().enumerate() {
            sigmas[idx] = sorted_sigmas[rank].clamp(min_sigma, max_sigma);
        }
        let mut mus: Vec<f64> = obs.iter().map(|&m| m.clamp(low, high)).collect();
        mus.push(0.5 * (low + high));
        sigmas.push(range);
        let log_norms = log_norms(&mus, &sigmas, low, high);
        DimKernels::Numeric { low, high, discrete, mus, sigmas, log_norms }
    }

    /// Kernels of a categorical parameter from choice indices `obs` `[n]` (each `< n_choices`):
    /// kernel k puts `1 + prior_weight / (n + 1)` on its choice and `prior_weight / (n + 1)` on
    /// every choice, normalised; the prior kernel is uniform.
    pub fn categorical(obs: &[usize], n_choices: usize, s: ParzenSettings) -> Self {
        let smooth = s.prior_weight / (obs.len() as f64 + 1.0);
        let total = 1.0 + smooth * n_choices as f64;
        let mut probs: Vec<Vec<f64>> = obs
            .iter()
            .map(|&o| (0..n_choices).map(|c| if c == o { (1.0 + smooth) / total } else { smooth / total }).collect())
            .collect();
        probs.push(vec![1.0 / n_choices as f64; n_choices]);
        DimKernels::Categorical { probs }
    }

    fn n_kernels(&self) -> usize {
        match self {
            DimKernels::Numeric { mus, .. } => mus.len(),
            DimKernels::Categorical { probs } => probs.len(),
        }
    }

    /// ln density (continuous), ln mass (discrete) or ln probability (categorical; `x` the
    /// choice index) of kernel `k` at `x`.
    fn log_pdf(&self, k: usize, x: f64) -> f64 {
        match self {
            DimKernels::Numeric { low, high, discrete, mus, sigmas, log_norms } => {
                let (mu, sg) = (mus[k], sigmas[k]);
                let lp = if *discrete {
                    log_diff_ndtr(((x - 0.5).max(*low) - mu) / sg, ((x + 0.5).min(*high) - mu) / sg)
                } else {
                    let z = (x - mu) / sg;
                    -0.5 * z * z - sg.ln() - LN_SQRT_2PI
                };
                lp - log_norms[k]
            }
            DimKernels::Categorical { probs } => {
                let row = &probs[k];
                if x >= 0.0 && (x as usize) < row.len() { row[x as usize].ln() } else { f64::NEG_INFINITY }
            }
        }
    }

    /// A draw from kernel `k`: a point of the transformed axis (the caller rounds discrete
    /// ones) or a choice index.
    fn sample<R: Rng + ?Sized>(&self, k: usize, rng: &mut R) -> f64 {
        match self {
            DimKernels::Numeric { low, high, mus, sigmas, .. } => sample_truncated(mus[k], sigmas[k], *low, *high, rng),
            DimKernels::Categorical { probs } => weighted_index(&probs[k], rng) as f64,
        }
    }
}

/// A joint Parzen estimator over several parameters (Optuna's multivariate TPE): a mixture
/// whose kernel `k` is the *product* of observation k's kernels in every parameter, plus a
/// prior kernel. Unlike one estimator per parameter it keeps which values were observed
/// together, so l(x)/g(x) can follow a valley that runs diagonally through the space.
#[derive(Debug, Clone)]
pub(crate) struct JointParzen {
    /// Normalised mixture weights `[K]` (observations then prior).
    weights: Vec<f64>,
    log_weights: Vec<f64>,
    /// One entry per parameter, each with `K` kernels.
    dims: Vec<DimKernels>,
}

impl JointParzen {
    /// `obs_weights` `[n]` weigh the observations (older trials may weigh less); every entry
    /// of `dims` holds their `n` kernels plus the prior's.
    pub fn new(obs_weights: &[f64], dims: Vec<DimKernels>, s: ParzenSettings) -> Self {
        debug_assert!(dims.iter().all(|d| d.n_kernels() == obs_weights.len() + 1));
        let mut weights: Vec<f64> = obs_weights.to_vec();
        weights.push(if obs_weights.is_empty() { 1.0 } else { s.prior_weight });
        let total: f64 = weights.iter().sum();
        for w in &mut weights {
            *w /= total;
        }
        let log_weights = weights.iter().map(|w| w.ln()).collect();
        Self { weights, log_weights, dims }
    }

    /// A joint draw: one kernel by weight, then each parameter from that kernel. `[D]`
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec<f64> {
        let k = weighted_index(&self.weights, rng);
        self.dims.iter().map(|d| d.sample(k, rng)).collect()
    }

    /// ln joint density of the point `x` `[D]`.
    pub fn log_pdf(&self, x: &[f64]) -> f64 {
        let terms = (0..self.weights.len())
            .map(|k| self.log_weights[k] + self.dims.iter().zip(x).map(|(d, &v)| d.log_pdf(k, v)).sum::<f64>());
        log_sum_exp(terms)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const S: ParzenSettings =
        ParzenSettings { prior_weight: 1.0, consider_magic_clip: true, consider_endpoints: false };

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    #[test]
    fn erfc_matches_reference_values() {
        // Reference values from Python's math.erfc (correctly rounded to ~1 ulp).
        let cases = [
            (0.0, 1.0),
            (0.5, 0.479_500_122_186_953_5),
            (1.0, 0.157_299_207_050_285_13),
            (1.999, 0.004_698_443_348_629_488),
            (2.0, 0.004_677_734_981_047_266),
            (3.0, 2.209_049_699_858_544e-5),
            (5.0, 1.537_459_794_428_035e-12),
            (10.0, 2.088_487_583_762_545e-45),
            (-1.0, 1.842_700_792_949_715),
        ];
        for (x, want) in cases {
            assert!(rel(erfc(x), want) < 1e-12, "erfc({x}) = {} != {want}", erfc(x));
        }
    }

    #[test]
    fn log_ndtr_is_accurate_in_both_tails() {
        // ln Phi(-40) = -804.6084420137538 (asymptotic series, 6 terms).
        assert!(rel(log_ndtr(-40.0), -804.608_442_013_754_2) < 1e-12);
        assert!(rel(log_ndtr(0.0), -std::f64::consts::LN_2) < 1e-15);
        // ln Phi(10) = -7.619853024160527e-24
        assert!(rel(log_ndtr(10.0), -7.619_853_024_160_593e-24) < 1e-9);
        // An interval far in the tail still has a finite, correct log-probability:
        // P(40 < Z < 41) ~ P(Z > 40) (the upper piece is negligible).
        let v = log_diff_ndtr(40.0, 41.0);
        assert!(rel(v, -804.608_442_013_754_2) < 1e-6, "{v}");
        assert!(rel(log_diff_ndtr(-1.0, 1.0), 0.682_689_492_137_085_9f64.ln()) < 1e-12);
        assert_eq!(log_diff_ndtr(1.0, 1.0), f64::NEG_INFINITY);
    }

    #[test]
    fn numeric_density_integrates_to_one_and_samples_stay_in_bounds() {
        let obs = [0.1, 0.15, 0.8];
        let p = NumericParzen::new(&obs, &[1.0; 3], 0.0, 1.0, false, S);
        let n = 20_000;
        let integral: f64 = (0..n).map(|i| p.log_pdf((i as f64 + 0.5) / n as f64).exp() / n as f64).sum();
        assert!((integral - 1.0).abs() < 1e-6, "{integral}");
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..2000 {
            let x = p.sample(&mut rng);
            assert!((0.0..=1.0).contains(&x));
        }
        // Mass concentrates near the two close observations.
        assert!(p.log_pdf(0.12) > p.log_pdf(0.5));
    }

    #[test]
    fn bandwidth_follows_neighbour_gaps_and_magic_clip() {
        // Observations 0.2 and 0.3 with the prior at 0.5 in [0, 1]: sorted 0.2, 0.3, 0.5.
        // The first kernel uses its inner gap (0.1), the middle one max(0.1, 0.2) = 0.2;
        // magic clip: min sigma = 1 / min(100, 2 + 2) = 0.25 lifts both to 0.25.
        let p = NumericParzen::new(&[0.2, 0.3], &[1.0, 1.0], 0.0, 1.0, false, S);
        assert_eq!(p.sigmas, [0.25, 0.25, 1.0]);
        assert_eq!(p.mus, [0.2, 0.3, 0.5]);
        let no_clip = ParzenSettings { consider_magic_clip: false, ..S };
        let p = NumericParzen::new(&[0.2, 0.3], &[1.0, 1.0], 0.0, 1.0, false, no_clip);
        assert!((p.sigmas[0] - 0.1).abs() < 1e-12 && (p.sigmas[1] - 0.2).abs() < 1e-12);
        // Weights: observations 1 each, prior 1, normalised.
        assert!(p.weights.iter().all(|w| (w - 1.0 / 3.0).abs() < 1e-12));
    }

    #[test]
    fn discrete_masses_sum_to_one() {
        // Ints 1..=5 on the stretched axis [0.5, 5.5].
        let p = NumericParzen::new(&[2.0, 2.0, 4.0], &[1.0; 3], 0.5, 5.5, true, S);
        let total: f64 = (1..=5).map(|x| p.log_pdf(x as f64).exp()).sum();
        assert!((total - 1.0).abs() < 1e-12, "{total}");
        assert!(p.log_pdf(2.0) > p.log_pdf(5.0));
    }

    #[test]
    fn categorical_smoothed_counts() {
        // Two observations of choice 1 among 3 choices, prior weight 1:
        // kernels (1 + 1/3 at obs, 1/3 elsewhere) / 2, prior uniform; mixture weights 1/3 each.
        let c = CategoricalParzen::new(&[1, 1], &[1.0, 1.0], 3, S);
        let obs_row = [1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0];
        for (j, p) in c.probs().iter().enumerate() {
            let want = 2.0 / 3.0 * obs_row[j] + 1.0 / 9.0;
            assert!((p - want).abs() < 1e-12, "{j}: {p} vs {want}");
        }
        assert!((c.probs().iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let ones = (0..3000).filter(|_| c.sample(&mut rng) == 1).count();
        assert!((ones as f64 / 3000.0 - c.probs()[1]).abs() < 0.03);
    }

    #[test]
    fn weighted_index_never_picks_zero_weight() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..1000 {
            assert_ne!(weighted_index(&[0.5, 0.0, 0.5], &mut rng), 1);
        }
    }
}
