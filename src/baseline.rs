//! The simple whole-run baseline the detector must beat: per-run summary statistics and a
//! k-nearest-neighbour distance to known-normal reference runs.
//!
//! A per-channel standard scaler is fit on all samples of the reference runs (train + knn);
//! each run becomes the feature vector of per-channel mean, standard deviation, minimum and
//! maximum of its scaled samples (`[4 F]`); its anomaly score is the Euclidean distance to the `k`
//! nearest reference feature vectors, reduced by their mean (default) or taken as the k-th.
//! If a defect is visible here, a sequence model is not needed for it; the simulator is built so
//! that this baseline stays well below the detector.

/// Errors of the baseline.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BaselineError {
    #[error("stats-knn: no reference runs")]
    NoReference,
    #[error("stats-knn: n_channels must be > 0")]
    NoChannels,
    #[error("stats-knn: k must be > 0")]
    ZeroK,
    #[error("stats-knn: {what} has {len} values, not a positive multiple of {n_channels} channels")]
    Shape { what: String, len: usize, n_channels: usize },
    #[error("stats-knn: {what} contains a non-finite value at row {row}, channel {channel}")]
    NonFinite { what: String, row: usize, channel: usize },
}

/// How the distances to the k nearest reference runs become one score.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Reduction {
    /// Mean of the k distances.
    #[default]
    Mean,
    /// The k-th smallest distance.
    Kth,
}

/// A fitted stats-kNN baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct StatsKnn {
    n_channels: usize,
    k: usize,
    reduction: Reduction,
    /// `[F]` scaler mean and standard deviation.
    mean: Vec<f64>,
    std: Vec<f64>,
    /// `[N, 4F]` reference feature vectors.
    features: Vec<f64>,
}

fn check(run: &[f32], n_channels: usize, what: impl Fn() -> String) -> Result<usize, BaselineError> {
    if run.is_empty() || !run.len().is_multiple_of(n_channels) {
        return Err(BaselineError::Shape { what: what(), len: run.len(), n_channels });
    }
    if let Some(i) = run.iter().position(|v| !v.is_finite()) {
        return Err(BaselineError::NonFinite { what: what(), row: i / n_channels, channel: i % n_channels });
    }
    Ok(run.len() / n_channels)
}

impl StatsKnn {
    /// Fits the scaler and stores the reference features. `reference` holds `[T_i, F]` runs.
    /// If `k` exceeds the number of reference runs, all of them are used.
    pub fn fit(reference: &[&[f32]], n_channels: usize, k: usize) -> Result<Self, BaselineError> {
        if n_channels == 0 {
            return Err(BaselineError::NoChannels);
        }
        if k == 0 {
            return Err(BaselineError::ZeroK);
        }
        if reference.is_empty() {
            return Err(BaselineError::NoReference);
        }
        let f = n_channels;
        let mut sum = vec![0.0f64; f];
        let mut sum2 = vec![0.0f64; f];
        let mut count = 0usize;
        for (i, run) in reference.iter().enumerate() {
            count += check(run, f, || format!("reference run {i}"))?;
            for row in run.chunks_exact(f) {
                for c in 0..f {
                    let v = row[c] as f64;
                    sum[c] += v;
                    sum2[c] += v * v;
                }
            }
        }
        let n = count as f64;
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        // A constant channel gets unit scale: it then contributes only its offset.
        let std: Vec<f64> = (0..f)
            .map(|c| {
                let var = (sum2[c] / n - mean[c] * mean[c]).max(0.0);
                let s = var.sqrt();
                if s > 1e-9 { s } else { 1.0 }
            })
            .collect();
        let mut me = StatsKnn {
            n_channels: f,
            k,
            reduction: Reduction::Mean,
            mean,
            std,
            features: Vec::with_capacity(reference.len() * 4 * f),
        };
        for run in reference {
            let feat = me.features_of(run);
            me.features.extend(feat);
        }
        Ok(me)
    }

    /// The same baseline with another reduction.
    pub fn with_reduction(mut self, reduction: Reduction) -> Self {
        self.reduction = reduction;
        self
    }

    /// Number of reference runs.
    pub fn n_reference(&self) -> usize {
        self.features.len() / (4 * self.n_channels)
    }

    /// `[4F]` features of a checked run: per channel mean, std, min, max of the scaled values.
    fn features_of(&self, run: &[f32]) -> Vec<f64> {
        let f = self.n_channels;
        let t = (run.len() / f) as f64;
        let mut out = vec![0.0; 4 * f];
        for c in 0..f {
            let (mut s, mut s2, mut lo, mut hi) = (0.0f64, 0.0f64, f64::MAX, f64::MIN);
            for row in run.chunks_exact(f) {
                let z = (row[c] as f64 - self.mean[c]) / self.std[c];
                s += z;
                s2 += z * z;
                lo = lo.min(z);
                hi = hi.max(z);
            }
            let m = s / t;
            out[4 * c] = m;
            out[4 * c + 1] = (s2 / t - m * m).max(0.0).sqrt();
            out[4 * c + 2] = lo;
            out[4 * c + 3] = hi;
        }
        out
    }

    /// Anomaly score of a `[T, F]` run (larger = more anomalous).
    pub fn score(&self, run: &[f32]) -> Result<f64, BaselineError> {
        check(run, self.n_channels, || "scored run".to_string())?;
        let q = self.features_of(run);
        let dim = q.len();
        let mut d: Vec<f64> = self
            .features
            .chunks_exact(dim)
            .map(|r| r.iter().zip(&q).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt())
            .collect();
        d.sort_by(f64::total_cmp);
        let k = self.k.min(d.len());
        Ok(match self.reduction {
            Reduction::Mean => d[..k].iter().sum::<f64>() / k as f64,
            Reduction::Kth => d[k - 1],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `[T, 2]` run: channel 0 = offset + small ramp, channel 1 = amplitude * alternating.
    fn run(offset: f32, amp: f32) -> Vec<f32> {
        (0..50).flat_map(|t| [offset + 0.01 * t as f32, if t % 2 == 0 { amp } else { -amp }]).collect()
    }

    #[test]
    fn scores_by_distance_to_the_nearest_reference_runs() {
        let refs: Vec<Vec<f32>> = (0..6).map(|i| run(i as f32 * 0.1, 1.0)).collect();
        let r: Vec<&[f32]> = refs.iter().map(|v| v.as_slice()).collect();
        let b = StatsKnn::fit(&r, 2, 3).unwrap();
        assert_eq!(b.n_reference(), 6);
        let normal = b.score(&run(0.25, 1.0)).unwrap();
        let shifted = b.score(&run(3.0, 1.0)).unwrap();
        let noisy = b.score(&run(0.25, 4.0)).unwrap();
        assert!(shifted > 5.0 * normal && noisy > 5.0 * normal, "{normal} {shifted} {noisy}");
        // Kth >= Mean for the same k.
        let kth = b.clone().with_reduction(Reduction::Kth).score(&run(3.0, 1.0)).unwrap();
        assert!(kth >= shifted);
        // k larger than the reference set uses all of it.
        let all = StatsKnn::fit(&r, 2, 100).unwrap();
        assert!(all.score(&run(0.25, 1.0)).unwrap() > normal);
    }

    #[test]
    fn hand_computed_single_reference() {
        // One reference run [[0],[2]]: mean 1, std 1; features (0, 1, -1, 1).
        // Query [[1],[1]] scales to (0,0): features (0, 0, 0, 0) -> distance sqrt(0+1+1+1).
        let b = StatsKnn::fit(&[&[0.0, 2.0]], 1, 5).unwrap();
        let s = b.score(&[1.0, 1.0]).unwrap();
        assert!((s - 3f64.sqrt()).abs() < 1e-12, "{s}");
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        assert_eq!(StatsKnn::fit(&[], 2, 5).unwrap_err(), BaselineError::NoReference);
        assert_eq!(StatsKnn::fit(&[&[1.0]], 0, 5).unwrap_err(), BaselineError::NoChannels);
        assert_eq!(StatsKnn::fit(&[&[1.0]], 1, 0).unwrap_err(), BaselineError::ZeroK);
        assert!(matches!(StatsKnn::fit(&[&[1.0, 2.0, 3.0]], 2, 1), Err(BaselineError::Shape { .. })));
        let b = StatsKnn::fit(&[&[1.0, 2.0]], 2, 1).unwrap();
        let e = b.score(&[1.0, f32::NAN]).unwrap_err();
        assert!(e.to_string().contains("channel 1"), "{e}");
        assert!(b.score(&[]).is_err());
    }
}
