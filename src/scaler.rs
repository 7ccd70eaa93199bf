//! Per-channel standard scaler, fit on one split (the paper's `ts`: training data, or `ps`:
//! pre-training data) and applied to every run before the model sees it.
//!
//! The fit streams over runs with Welford's update (merged across runs with Chan's formula),
//! so fitting on a large pre-training set never needs a second copy of the data.
//!
//! **Constant channels.** A channel whose standard deviation in the fit data is zero (or below
//! `1e-8 * max(1, |mean|)`, i.e. float noise) gets scale 1, as scikit-learn's `StandardScaler`
//! does: it is centred but not divided, so it stays at 0 while it behaves as in the fit data and
//! any later change shows up in the channel's own units instead of as a division by zero.

use serde::{Deserialize, Serialize};

/// The largest magnitude of a scaled value, in standard deviations of the fit data (`1e6`).
/// [`StandardScaler::transform`] clamps to it, so an extreme but finite sample (`3e38` in a CSV
/// cell) reaches the model as "a million standard deviations off": its reconstruction error and
/// score stay finite and the run is scored (anomalous) instead of failing on an infinite error.
/// Real sensor data never come near it, so ordinary runs are scaled exactly as without it.
pub const MAX_SCALED: f64 = 1e6;

crate::string_enum!(
    /// Which runs the per-channel standardisation is fitted on (paper section 5: `ts` / `ps`).
    ScalerFit {
        /// The runs the (final) model is trained on.
        Train => "train",
        /// The unlabelled pre-training runs (more data; keeps pre-trained weights meaningful
        /// when fine-tuning).
        Pretrain => "pretrain",
    }
);

/// Errors of fitting or applying a scaler.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ScalerError {
    #[error("cannot fit a scaler on no samples")]
    NoSamples,
    #[error("data has {found} values, not a multiple of {channels} channels")]
    Shape { found: usize, channels: usize },
    #[error("scaler has {expected} channels, data has {found}")]
    Channels { expected: usize, found: usize },
}

/// Running mean and sum of squared deviations per channel.
#[derive(Debug, Clone)]
pub struct ScalerFitter {
    n: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl ScalerFitter {
    pub fn new(channels: usize) -> Self {
        ScalerFitter { n: 0, mean: vec![0.0; channels], m2: vec![0.0; channels] }
    }

    /// Adds the samples of one run. `values`: `[T, F]`.
    pub fn update(&mut self, values: &[f32]) -> Result<(), ScalerError> {
        let f = self.mean.len();
        if f == 0 || !values.len().is_multiple_of(f) {
            return Err(ScalerError::Shape { found: values.len(), channels: f });
        }
        // Welford within the run, then Chan's merge: the per-run pass is numerically stable
        // and the merge keeps a long set of runs from accumulating round-off.
        let mut run = ScalerFitter::new(f);
        for row in values.chunks_exact(f) {
            run.n += 1;
            let inv = 1.0 / run.n as f64;
            for ((&v, mean), m2) in row.iter().zip(run.mean.iter_mut()).zip(run.m2.iter_mut()) {
                let x = v as f64;
                let d = x - *mean;
                *mean += d * inv;
                *m2 += d * (x - *mean);
            }
        }
        self.merge(&run);
        Ok(())
    }

    /// Combines the statistics of another fitter (Chan et al.'s parallel update).
    pub fn merge(&mut self, other: &ScalerFitter) {
        if other.n == 0 {
            return;
        }
        merge_moments(&mut self.mean, &mut self.m2, self.n as f64, &other.mean, &other.m2, other.n as f64);
        self.n += other.n;
    }

    /// The fitted scaler (population standard deviation, `ddof = 0`).
    pub fn finish(&self) -> Result<StandardScaler, ScalerError> {
        if self.n == 0 {
            return Err(ScalerError::NoSamples);
        }
        let n = self.n as f64;
        let mut scale = Vec::with_capacity(self.mean.len());
        let mut constant = Vec::with_capacity(self.mean.len());
        for (m, m2) in self.mean.iter().zip(&self.m2) {
            let sd = (m2 / n).max(0.0).sqrt();
            let is_const = sd <= 1e-8 * m.abs().max(1.0);
            constant.push(is_const);
            scale.push(if is_const { 1.0 } else { sd });
        }
        Ok(StandardScaler { mean: self.mean.clone(), scale, constant, n_samples: self.n })
    }
}

/// `x' = (x - mean) / scale`, per channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StandardScaler {
    /// `[F]`
    pub mean: Vec<f64>,
    /// Standard deviation, or 1 for a constant channel. `[F]`
    pub scale: Vec<f64>,
    /// Which channels were constant in the fit data. `[F]`
    pub constant: Vec<bool>,
    /// Number of time steps the scaler was fit on.
    pub n_samples: u64,
}

impl StandardScaler {
    /// Fits on a set of runs, each `[T, F]`.
    pub fn fit<'a>(runs: impl IntoIterator<Item = &'a [f32]>, channels: usize) -> Result<Self, ScalerError> {
        let mut f = ScalerFitter::new(channels);
        for r in runs {
            f.update(r)?;
        }
        f.finish()
    }

    pub fn n_channels(&self) -> usize {
        self.mean.len()
    }

    fn check(&self, values: &[f32]) -> Result<usize, ScalerError> {
        let f = self.n_channels();
        if f == 0 || !values.len().is_multiple_of(f) {
            return Err(ScalerError::Shape { found: values.len(), channels: f });
        }
        Ok(f)
    }

    /// Scales `[T, F]` values in place, clamped to `±`[`MAX_SCALED`].
    pub fn transform_in_place(&self, values: &mut [f32]) -> Result<(), ScalerError> {
        let f = self.check(values)?;
        let inv: Vec<f64> = self.scale.iter().map(|s| 1.0 / s).collect();
        for row in values.chunks_exact_mut(f) {
            for ((v, m), i) in row.iter_mut().zip(&self.mean).zip(&inv) {
                *v = ((*v as f64 - m) * i).clamp(-MAX_SCALED, MAX_SCALED) as f32;
            }
        }
        Ok(())
    }

    /// Scaled copy of `[T, F]` values.
    pub fn transform(&self, values: &[f32]) -> Result<Vec<f32>, ScalerError> {
        let mut v = values.to_vec();
        self.transform_in_place(&mut v)?;
        Ok(v)
    }

    /// Back to physical units, in place: `x = x' * scale + mean`.
    pub fn inverse_in_place(&self, values: &mut [f32]) -> Result<(), ScalerError> {
        let f = self.check(values)?;
        for row in values.chunks_exact_mut(f) {
            for ((v, s), m) in row.iter_mut().zip(&self.scale).zip(&self.mean) {
                *v = (*v as f64 * s + m) as f32;
            }
        }
        Ok(())
    }
}

/// Chan et al.'s pairwise update: the per-channel means and sums of squared deviations of `na`
/// rows (`mean`, `m2`, updated in place) merged with those of `nb` other rows; `na + nb > 0`.
pub(crate) fn merge_moments(mean: &mut [f64], m2: &mut [f64], na: f64, other_mean: &[f64], other_m2: &[f64], nb: f64) {
    let n = na + nb;
    for c in 0..mean.len() {
        let d = other_mean[c] - mean[c];
        mean[c] += d * nb / n;
        m2[c] += other_m2[c] + d * d * na * nb / n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_checked_two_runs() {
        // Channel 0: 1, 2, 3, 4, 5 -> mean 3, population var 2. Channel 1: constant 7.
        let a = [1.0f32, 7.0, 2.0, 7.0];
        let b = [3.0f32, 7.0, 4.0, 7.0, 5.0, 7.0];
        let s = StandardScaler::fit([&a[..], &b[..]], 2).unwrap();
        assert_eq!(s.n_samples, 5);
        assert!((s.mean[0] - 3.0).abs() < 1e-12);
        assert!((s.scale[0] - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(s.constant, vec![false, true]);
        assert_eq!(s.scale[1], 1.0);
        assert_eq!(s.mean[1], 7.0);
        let t = s.transform(&[5.0, 7.0, 1.0, 9.0]).unwrap();
        assert!((t[0] - (2.0 / 2f64.sqrt()) as f32).abs() < 1e-6);
        assert_eq!(t[1], 0.0, "constant channel at its fit value maps to 0");
        assert!((t[2] + (2.0 / 2f64.sqrt()) as f32).abs() < 1e-6);
        assert_eq!(t[3], 2.0, "constant channel deviations stay in units, no division by zero");
        let mut back = t.clone();
        s.inverse_in_place(&mut back).unwrap();
        for (x, y) in back.iter().zip([5.0, 7.0, 1.0, 9.0]) {
            assert!((x - y).abs() < 1e-5);
        }
    }

    #[test]
    fn streaming_equals_one_pass_on_large_offsets() {
        // Large offset + small spread: a naive sum-of-squares would lose the variance.
        let vals: Vec<f32> = (0..10_000).map(|i| 1.0e4 + ((i * 7919) % 101) as f32 * 0.01).collect();
        let whole = StandardScaler::fit([&vals[..]], 1).unwrap();
        let parts = StandardScaler::fit(vals.chunks(333), 1).unwrap();
        let mean: f64 = vals.iter().map(|&v| v as f64).sum::<f64>() / vals.len() as f64;
        let var: f64 = vals.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / vals.len() as f64;
        assert!((whole.mean[0] - mean).abs() < 1e-9);
        assert!((whole.scale[0] - var.sqrt()).abs() < 1e-9);
        assert!((parts.mean[0] - mean).abs() < 1e-9);
        assert!((parts.scale[0] - var.sqrt()).abs() < 1e-9);
    }

    #[test]
    fn errors() {
        assert_eq!(StandardScaler::fit(std::iter::empty(), 3), Err(ScalerError::NoSamples));
        assert!(matches!(StandardScaler::fit([&[1.0f32, 2.0, 3.0][..]], 2), Err(ScalerError::Shape { .. })));
        let s = StandardScaler::fit([&[1.0f32, 2.0][..]], 2).unwrap();
        assert!(s.transform(&[1.0, 2.0, 3.0]).is_err());
    }

    #[test]
    fn extreme_values_are_clamped_not_infinite() {
        let s = StandardScaler::fit([&[0.0f32, 1.0, 2.0, 3.0][..]], 1).unwrap();
        let t = s.transform(&[3e38, -3e38, f32::MAX, 1.5]).unwrap();
        assert_eq!(&t[..3], &[MAX_SCALED as f32, -MAX_SCALED as f32, MAX_SCALED as f32]);
        assert!((t[3] - 0.0).abs() < 1e-6, "ordinary values are scaled as before");
    }

    #[test]
    fn serde_round_trip() {
        let s = StandardScaler::fit([&[1.0f32, 2.0, 3.0, 5.0][..]], 2).unwrap();
        let j = serde_json::to_string(&s).unwrap();
        assert_eq!(serde_json::from_str::<StandardScaler>(&j).unwrap(), s);
    }
}
