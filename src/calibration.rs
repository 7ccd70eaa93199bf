//! Run-level calibration of the channel scores: every channel in units of its own normal
//! variation, two-sided (checkup's own step between the paper's eq. 4 and eq. 5; the paper ranks
//! raw `s_f`).
//!
//! Why: eq. 5 ranks channels by `s_f` on one scale, so a channel the model always reconstructs
//! well can rise tenfold and stay below a noisy one, and a channel that *goes quiet* (a frozen or
//! dead sensor, a calmer activity) lowers its error and makes the run look more normal than any
//! normal run. Measured on the development data (README, "Detection quality"), raw scores put
//! some one-vs-rest sets far below 0.5 AUROC for exactly that reason.
//!
//! How: the **reference runs** are known-normal runs the model was not fitted on: the `knn`
//! split's runs and the training runs held out for early stopping. Their channel scores `s_f`
//! (eq. 4, with the bundle's own `[score]` settings) give each channel a centre
//! `m_f = median_r ln max(s_f[r], floor)`. A run's evidence is `z_f = |ln max(s_f, floor) - m_f|`
//! and its score is the mean of the `top_channels` largest `z_f` (eq. 5 on `z` instead of `s_f`).
//! No spread is divided out: measured, dividing by a robust per-channel spread (MAD, shrunk
//! towards the pooled one) lowered mean validation AUROC (SKAB most), and with as few as four
//! reference runs (UEA BasicMotions) a spread is mostly noise.

use serde::{Deserialize, Serialize};

use crate::score::{RunScore, top_mean};

/// Scores below this are clamped before the logarithm (`s_f` is a mean of squared errors or of
/// ratios, `>= 0`; an exactly reconstructed constant channel would be `ln 0`).
pub const LOG_FLOOR: f64 = 1e-12;

crate::string_enum!(
    /// Whether the run score is calibrated against the reference runs.
    Calibration {
        /// Eq. 5 on the raw channel scores `s_f`, as in the paper.
        None => "none",
        /// Eq. 5 on `z_f = |ln s_f - median over reference runs of ln s_f|` (module docs).
        Reference => "reference",
    }
);

/// The reference runs' channel scores and the per-channel centres derived from them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceScores {
    /// Names of the reference runs (manifest names), in the order of the rows of `s_f`.
    pub runs: Vec<String>,
    /// `[R, F]` channel scores of the reference runs, row-major.
    pub s_f: Vec<f64>,
    /// `[F]` centres `m_f`.
    pub centre: Vec<f64>,
}

impl ReferenceScores {
    /// From the reference runs' channel scores (`rows[r]` is run `r`'s `[F]` vector). `None`
    /// without runs, or when the rows' lengths differ.
    pub fn new(runs: Vec<String>, rows: &[Vec<f64>]) -> Option<ReferenceScores> {
        let f = rows.first()?.len();
        if f == 0 || rows.iter().any(|r| r.len() != f) || runs.len() != rows.len() {
            return None;
        }
        let centre = (0..f)
            .map(|c| {
                let mut v: Vec<f64> = rows.iter().map(|r| ln(r[c])).collect();
                median(&mut v)
            })
            .collect();
        Some(ReferenceScores { runs, s_f: rows.concat(), centre })
    }

    /// Channels of the reference.
    pub fn channels(&self) -> usize {
        self.centre.len()
    }

    /// `z_f = |ln max(s_f, floor) - m_f|` for a run's channel scores.
    pub fn evidence(&self, s_f: &[f64]) -> Vec<f64> {
        s_f.iter().zip(&self.centre).map(|(&s, &m)| (ln(s) - m).abs()).collect()
    }

    /// `score` with its run score and top channels taken from the calibrated evidence.
    pub fn calibrate(&self, mut score: RunScore, top_channels: usize) -> RunScore {
        let z = self.evidence(&score.s_f);
        let (s_sample, order) = top_mean(&z, top_channels);
        score.s_sample = s_sample;
        score.top_channels = order;
        score.evidence = Some(z);
        score
    }
}

fn ln(s: f64) -> f64 {
    s.max(LOG_FLOOR).ln()
}

/// The median (mean of the two middle values for an even count); `v` non-empty.
fn median(v: &mut [f64]) -> f64 {
    v.sort_unstable_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn score(s_f: Vec<f64>) -> RunScore {
        RunScore { s_sample: 0.0, s_f, top_channels: vec![], evidence: None, ratio: vec![] }
    }

    #[test]
    fn centres_are_medians_of_logs_and_evidence_is_two_sided() {
        let e = std::f64::consts::E;
        let rows = vec![vec![1.0, e], vec![e, e * e], vec![e * e, 1.0], vec![1.0, 0.0]];
        let names = (0..4).map(|i| format!("r{i}")).collect();
        let r = ReferenceScores::new(names, &rows).unwrap();
        // ln: channel 0 {0, 1, 2, 0} -> median 0.5; channel 1 {1, 2, 0, ln 1e-12} -> 0.5.
        assert!((r.centre[0] - 0.5).abs() < 1e-12 && (r.centre[1] - 0.5).abs() < 1e-12, "{:?}", r.centre);
        // A channel that went quiet (s_f far below normal) counts as much as one that rose.
        let z = r.evidence(&[e.powf(3.5), e.powf(-2.5)]);
        assert!((z[0] - 3.0).abs() < 1e-12 && (z[1] - 3.0).abs() < 1e-12, "{z:?}");
        let c = r.calibrate(score(vec![e.powf(0.5), e.powf(-4.5)]), 1);
        assert_eq!(c.top_channels, vec![1], "the quiet channel is the evidence");
        assert!((c.s_sample - 5.0).abs() < 1e-12);
        assert_eq!(c.evidence.as_ref().map(Vec::len), Some(2));
    }

    #[test]
    fn no_reference_or_ragged_rows_give_none() {
        assert!(ReferenceScores::new(vec![], &[]).is_none());
        assert!(ReferenceScores::new(vec!["a".into(), "b".into()], &[vec![1.0], vec![1.0, 2.0]]).is_none());
        assert!(ReferenceScores::new(vec!["a".into()], &[vec![1.0], vec![1.0]]).is_none());
    }
}
