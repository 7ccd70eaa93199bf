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
//! `m_f = median_r ln max(s_f[r], floor)`, and their low-side scores `l_f` (the mean of the
//! *lowest* half of the ratios over time, [`RunScore::s_low`]) a centre `n_f` likewise. A run's
//! evidence is `z_f = |ln s_f - m_f|` (`"reference"`, the default) or
//! `z_f = (|ln s_f - m_f| + |ln l_f - n_f|) / 2` (`"both"`), and its score is the mean of the
//! `top_channels` largest `z_f` (eq. 5 on `z` instead of `s_f`). The low side is meant for a
//! sensor that is stuck for most of the run: eq. 4's top half of the steps then still holds the
//! healthy part, and `s_f` barely moves. Measured, it is not the default: with ensembles of 3 it
//! raised validation AUROC on TEP (0.964 to 0.982), BasicMotions (0.963 to 0.987) and Epilepsy
//! (0.955 to 0.971) but lowered it on SKAB (0.964 to 0.953) and on the paper preset (0.982 to
//! 0.924), 0.970 against 0.971 on average, and it did not catch the paper preset's most severe
//! stuck sensor either (README, "Detection quality").
//! No spread is divided out: measured, dividing by a robust per-channel spread (MAD, shrunk
//! towards the pooled one) lowered mean validation AUROC (SKAB most), and with as few as four
//! reference runs (UEA BasicMotions) a spread is mostly noise.

use serde::{Deserialize, Serialize};

use crate::score::{RunScore, top_mean};

/// Scores below this are clamped before the logarithm (`s_f` is a mean of squared errors or of
/// ratios, `>= 0`; an exactly reconstructed constant channel would be `ln 0`).
pub const LOG_FLOOR: f64 = 1e-12;
/// Run scores are clamped to at least this before their logarithm is spread
/// ([`ReferenceScores::score_spread`]) or they are multiplied ([`crate::statistics::combine`]).
pub const SCORE_FLOOR: f64 = 1e-6;
/// The MAD of a normal sample times this is its standard deviation.
const MAD_TO_SD: f64 = 1.4826;

crate::string_enum!(
    /// Whether the run score is calibrated against the reference runs.
    Calibration {
        /// Eq. 5 on the raw channel scores `s_f`, as in the paper.
        None => "none",
        /// Eq. 5 on `z_f = |ln s_f - median over reference runs of ln s_f|` (module docs).
        Reference => "reference",
        /// Eq. 5 on the mean of that and the low-side evidence (module docs).
        Both => "both",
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
    /// `[R, F]` low-side scores `l_f` of the reference runs (empty in bundles written before
    /// the low side existed: their evidence is the upper side alone).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub s_low: Vec<f64>,
    /// `[F]` centres `n_f` of the low side (empty with `s_low`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub low_centre: Vec<f64>,
}

impl ReferenceScores {
    /// From the reference runs' channel scores `rows` and low-side scores `low` (`rows[r]` and
    /// `low[r]` are run `r`'s `[F]` vectors). `None` without runs, or when the rows' lengths
    /// differ.
    pub fn new(runs: Vec<String>, rows: &[Vec<f64>], low: &[Vec<f64>]) -> Option<ReferenceScores> {
        let f = rows.first()?.len();
        if f == 0 || rows.iter().chain(low).any(|r| r.len() != f) || runs.len() != rows.len() || low.len() != rows.len()
        {
            return None;
        }
        Some(ReferenceScores {
            runs,
            s_f: rows.concat(),
            centre: centres(rows, f),
            s_low: low.concat(),
            low_centre: centres(low, f),
        })
    }

    /// Whether every length agrees with `f` channels (a bundle's calibration is outside input).
    pub fn is_consistent(&self, f: usize) -> bool {
        let cells = self.runs.len().checked_mul(f);
        self.centre.len() == f
            && cells == Some(self.s_f.len())
            && (self.s_low.is_empty() && self.low_centre.is_empty()
                || cells == Some(self.s_low.len()) && self.low_centre.len() == f)
    }

    /// Channels of the reference.
    pub fn channels(&self) -> usize {
        self.centre.len()
    }

    /// `z_f = |ln max(s_f, floor) - m_f|` for a run's channel scores.
    pub fn evidence(&self, s_f: &[f64]) -> Vec<f64> {
        s_f.iter().zip(&self.centre).map(|(&s, &m)| (ln(s) - m).abs()).collect()
    }

    /// `z_f = (|ln s_f - m_f| + |ln l_f - n_f|) / 2`, or the upper side alone where this
    /// reference or the score has no low side.
    pub fn evidence_both(&self, s_f: &[f64], s_low: &[f64]) -> Vec<f64> {
        let upper = self.evidence(s_f);
        if self.low_centre.is_empty() || s_low.len() != upper.len() {
            return upper;
        }
        upper
            .iter()
            .zip(s_low.iter().zip(&self.low_centre))
            .map(|(u, (&l, &n))| 0.5 * (u + (ln(l) - n).abs()))
            .collect()
    }

    /// `score` with its run score and top channels taken from the calibrated evidence of
    /// `calibration` (`Reference`: the upper side; `Both`: both sides; `None`: unchanged).
    pub fn calibrate_with(&self, score: RunScore, top_channels: usize, calibration: Calibration) -> RunScore {
        match calibration {
            Calibration::None => score,
            Calibration::Reference => self.calibrate(score, top_channels),
            Calibration::Both => {
                let z = self.evidence_both(&score.s_f, &score.s_low);
                with_evidence(score, z, top_channels)
            }
        }
    }

    /// `score` with its run score and top channels taken from the upper-side evidence.
    pub fn calibrate(&self, score: RunScore, top_channels: usize) -> RunScore {
        let z = self.evidence(&score.s_f);
        with_evidence(score, z, top_channels)
    }

    /// `b`: the spread (1.4826 MAD) of `ln s_seq` over the reference runs, each scored from its
    /// stored `s_f` (and `l_f`) with `calibration` and the mean of the `top_channels` largest
    /// values (without stuck-sensor evidence, which a normal run does not have); the sequence
    /// model's half of the balanced statistics power ([`crate::statistics`]). `None` with fewer
    /// than two reference runs.
    pub fn score_spread(&self, top_channels: usize, calibration: Calibration) -> Option<f64> {
        let f = self.channels();
        if f == 0 {
            return None;
        }
        let low: Vec<&[f64]> =
            if self.s_low.is_empty() { vec![&[]; self.runs.len()] } else { self.s_low.chunks_exact(f).collect() };
        let scores = self.s_f.chunks_exact(f).zip(low).map(|(s_f, s_low)| {
            let z = match calibration {
                Calibration::None => s_f.to_vec(),
                Calibration::Reference => self.evidence(s_f),
                Calibration::Both => self.evidence_both(s_f, s_low),
            };
            top_mean(&z, top_channels).0
        });
        log_spread(scores)
    }
}

/// `score` (calibrated: it has evidence) with each channel's evidence raised to
/// `ln(1 + u_f)` where the stuck-sensor evidence `u` ([`crate::statistics`]) is larger, and the
/// run score and top channels taken from the result. An uncalibrated score, or `u` of another
/// length, is returned unchanged.
pub fn with_stuck_evidence(score: RunScore, u: &[f64], top_channels: usize) -> RunScore {
    let Some(z) = score.evidence.as_ref().filter(|z| z.len() == u.len()) else {
        return score;
    };
    let z: Vec<f64> = z.iter().zip(u).map(|(&z, &u)| z.max(u.ln_1p())).collect();
    with_evidence(score, z, top_channels)
}

fn with_evidence(mut score: RunScore, z: Vec<f64>, top_channels: usize) -> RunScore {
    let (s_sample, order) = top_mean(&z, top_channels);
    score.s_sample = s_sample;
    score.top_channels = order;
    score.evidence = Some(z);
    score
}

/// Per channel, the median over rows of `ln max(row[c], floor)`.
fn centres(rows: &[Vec<f64>], f: usize) -> Vec<f64> {
    (0..f)
        .map(|c| {
            let mut v: Vec<f64> = rows.iter().map(|r| ln(r[c])).collect();
            median(&mut v)
        })
        .collect()
}

fn ln(s: f64) -> f64 {
    s.max(LOG_FLOOR).ln()
}

/// `1.4826 · MAD` of `ln max(s, SCORE_FLOOR)` over `scores` (the spread of a score's logarithm
/// over normal runs); `None` for fewer than two.
pub(crate) fn log_spread(scores: impl IntoIterator<Item = f64>) -> Option<f64> {
    let mut l: Vec<f64> = scores.into_iter().map(|s| s.max(SCORE_FLOOR).ln()).collect();
    (l.len() >= 2).then(|| median_and_spread(&mut l).1)
}

/// The median of `v` and its robust spread `1.4826 · MAD` (the median absolute deviation from
/// it); `v` non-empty, sorted in place.
pub(crate) fn median_and_spread(v: &mut [f64]) -> (f64, f64) {
    let centre = median(v);
    let mut dev: Vec<f64> = v.iter().map(|x| (x - centre).abs()).collect();
    (centre, MAD_TO_SD * median(&mut dev))
}

/// The median (mean of the two middle values for an even count); `v` non-empty.
pub(crate) fn median(v: &mut [f64]) -> f64 {
    v.sort_unstable_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_low_side_sees_a_channel_that_went_quiet_for_part_of_the_run() {
        let e = std::f64::consts::E;
        let names: Vec<String> = (0..3).map(|i| format!("r{i}")).collect();
        // Every reference run: upper score 1, low-side score 1 on both channels.
        let ones = vec![vec![1.0, 1.0]; 3];
        let r = ReferenceScores::new(names, &ones, &ones).unwrap();
        assert!(r.is_consistent(2) && !r.is_consistent(3));
        // Channel 1's upper score is normal, its low side fell to e^-4 (quiet half the run).
        let mut s = score(vec![1.0, 1.0]);
        s.s_low = vec![1.0, e.powf(-4.0)];
        let both = r.calibrate_with(s.clone(), 1, Calibration::Both);
        assert_eq!(both.top_channels, vec![1]);
        assert!((both.s_sample - 2.0).abs() < 1e-12, "(0 + 4) / 2: {}", both.s_sample);
        let upper = r.calibrate_with(s.clone(), 1, Calibration::Reference);
        assert!(upper.s_sample.abs() < 1e-12, "the upper side alone misses it");
        assert_eq!(r.calibrate_with(s.clone(), 1, Calibration::None).s_sample, s.s_sample);
        // A reference without a low side (an older bundle) scores the upper side.
        let old = ReferenceScores { s_low: vec![], low_centre: vec![], ..r.clone() };
        assert!(old.is_consistent(2));
        assert_eq!(old.calibrate_with(s, 1, Calibration::Both).s_sample, upper.s_sample);
    }

    fn score(s_f: Vec<f64>) -> RunScore {
        RunScore {
            s_sample: 0.0,
            s_f,
            s_low: vec![],
            top_channels: vec![],
            evidence: None,
            statistics: None,
            channel_statistics: None,
            attribution: None,
            ratio: vec![],
        }
    }

    #[test]
    fn centres_are_medians_of_logs_and_evidence_is_two_sided() {
        let e = std::f64::consts::E;
        let rows = vec![vec![1.0, e], vec![e, e * e], vec![e * e, 1.0], vec![1.0, 0.0]];
        let names = (0..4).map(|i| format!("r{i}")).collect();
        let r = ReferenceScores::new(names, &rows, &rows).unwrap();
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
        assert!(ReferenceScores::new(vec![], &[], &[]).is_none());
        let ragged = [vec![1.0], vec![1.0, 2.0]];
        assert!(ReferenceScores::new(vec!["a".into(), "b".into()], &ragged, &ragged).is_none());
        assert!(ReferenceScores::new(vec!["a".into()], &[vec![1.0], vec![1.0]], &[vec![1.0], vec![1.0]]).is_none());
        let two = [vec![1.0], vec![2.0]];
        assert!(ReferenceScores::new(vec!["a".into(), "b".into()], &two, &two[..1]).is_none(), "low rows missing");
    }
}
