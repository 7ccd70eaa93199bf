//! The run-level anomaly score (paper section 2.3).
//!
//! A defect shows up in a few channels during part of a run, so the score looks only where the
//! error is worst, relative to what is normal *there*:
//!
//! 1. ratio `r[t,f] = e_rec[t,f] / max(e_exp[t,f], floor)` (eq. 3): the actual squared reconstruction
//!    error over the KNN's expected one, so a manoeuvre the model always reconstructs badly does
//!    not look anomalous (the floor keeps a zero expected error from dividing by zero);
//! 2. channel score `s_f` (eq. 4): the mean of the highest `top_time_fraction` of `r[., f]` over time,
//!    `|T_top| = max(1, round(top_time_fraction * T))` with round-half-to-even as Python's
//!    `round` does in the reference implementation (`T = 5` at 0.5 gives 2 steps);
//! 3. run score `s_sample` (eq. 5): the mean of the `top_channels` highest `s_f` (of all channels
//!    when there are fewer); [`crate::calibration`] replaces `s_f` here by its calibrated evidence.
//!
//! All sums are accumulated in `f64`; the ratio is returned as `f32` for plots.

use serde::{Deserialize, Serialize};
use thiserror::Error;

crate::string_enum!(
    /// Where the denominator `e_exp` of the error ratio comes from.
    ExpectedError {
        /// The KNN over the reference latents (the paper's full model, eq. 2).
        Knn => "knn",
        /// `e_exp = 1`: the score is the raw reconstruction error (checkup's own variant; the
        /// paper always uses the KNN).
        None => "none",
        /// `e_exp[f]` = the reference runs' mean reconstruction error of channel `f`, the same
        /// at every step: the KNN's limit as `k` grows to the whole reference set. Puts channels
        /// that are reconstructed well and noisy channels on one scale without the KNN's
        /// dependence on the latent neighbourhood.
        Channel => "channel",
    }
);

/// Bad parameters or inputs of [`score_run`].
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ScoreError {
    #[error("score needs at least one channel, got F = 0")]
    ZeroChannels,
    #[error("score needs at least one time step, got an empty run")]
    EmptyRun,
    #[error("e_rec has {len} values, not a multiple of F = {f}")]
    RecShape { len: usize, f: usize },
    #[error("e_exp has {len} values, but e_rec has {expected} ([T, F])")]
    ExpShape { len: usize, expected: usize },
    #[error("{which}[t={t}, f={f}] is {value}: errors must be finite and >= 0")]
    BadValue { which: &'static str, t: usize, f: usize, value: f32 },
}

/// The score's parameters: the `[score]` keys of `checkup.toml`, already checked.
///
/// Built by [`crate::config::Checked::score_params`], which checks every range once (the fraction in
/// `(0, 1]`, at least one channel, a positive floor, `k >= 1`); the scoring code trusts them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScoreParams {
    /// Fraction of time steps (highest ratios) averaged per channel (paper eq. 4: 50 %).
    pub top_time_fraction: f64,
    /// Channels (highest `s_f`) averaged into `s_sample` (paper eq. 5: 3).
    pub top_channels: usize,
    /// Lower clamp of `e_exp` before dividing.
    pub error_floor: f64,
    /// Lower clamp of the KNN's `e_exp[t, f]` at this fraction of channel `f`'s mean error over
    /// the KNN set, in `[0, 1]` (0: none, the paper's eq. 2); applied where `e_exp` is computed
    /// ([`crate::knn::KnnReference::expected_error_floored`]).
    #[serde(default)]
    pub relative_error_floor: f64,
    /// Where `e_exp` comes from.
    pub expected_error: ExpectedError,
    /// Neighbours averaged by the KNN (eq. 2) when `expected_error` is `Knn`.
    pub k: usize,
}

impl ScoreParams {
    /// `|T_top|` for a run of `t >= 1` steps: `max(1, round_half_even(fraction * t))`.
    pub fn n_top_time(&self, t: usize) -> usize {
        let n = (self.top_time_fraction * t as f64).round_ties_even() as usize;
        n.clamp(1, t.max(1))
    }
}

/// The score of one run and the pieces it is made of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunScore {
    /// The run's anomaly score `s_sample`.
    pub s_sample: f64,
    /// Channel scores `s_f`, `[F]`.
    pub s_f: Vec<f64>,
    /// The channels that raise `s_sample` most, highest first (ties: lower index first);
    /// `min(top_channels, F)` of them: ranked by [`RunScore::ranking`].
    pub top_channels: Vec<usize>,
    /// Low-side channel scores `l_f` `[F]`: the mean of the *lowest* `top_time_fraction` of the
    /// ratios over time (checkup's own, beside eq. 4's highest): where a channel that goes quiet
    /// (a frozen or dead sensor, reconstructed almost perfectly) shows, which the top of the
    /// ratios hides while less than half the run is quiet. Used by [`crate::calibration`].
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub s_low: Vec<f64>,
    /// Calibrated channel evidence `z_f` `[F]` ([`crate::calibration`]); when present,
    /// `s_sample` is the mean of its `top_channels` largest values instead of `s_f`'s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evidence: Option<Vec<f64>>,
    /// The whole-run statistics score `s_stat` ([`crate::statistics`]) when the run score
    /// includes it: `s_sample` is then the sequence score times `s_stat^w`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub statistics: Option<f64>,
    /// Per channel, its largest whole-run statistics evidence `u_f` `[F]`, when the run score
    /// includes the statistics ([`crate::statistics::StatisticsReference::score_and_channels`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channel_statistics: Option<Vec<f64>>,
    /// Per channel, its share in the run score ([`crate::statistics::attribution`]) `[F]`, when
    /// the score is calibrated and includes the statistics: `top_channels` are then ranked by it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub attribution: Option<Vec<f64>>,
    /// Error ratios `r[t,f]`, `[T, F]` row-major.
    pub ratio: Vec<f32>,
}

impl RunScore {
    /// The per-channel key `[F]` the top channels are ranked by: the [`RunScore::attribution`]
    /// where there is one, else the calibrated `evidence`, else `s_f`.
    pub fn ranking(&self) -> &[f64] {
        self.attribution.as_deref().or(self.evidence.as_deref()).unwrap_or(&self.s_f)
    }
}

/// Scores one run from its squared reconstruction errors `e_rec` `[T, F]` and expected errors
/// `e_exp` `[T, F]` (`None`: `e_exp = 1` everywhere, checkup's own variant without the KNN; the paper always uses it).
///
/// Errors (never panics): `F = 0`, `T = 0`, shapes that do not match, or a value that is NaN,
/// infinite or negative, named by `(t, f)`.
pub fn score_run(e_rec: &[f32], e_exp: Option<&[f32]>, f: usize, params: &ScoreParams) -> Result<RunScore, ScoreError> {
    if f == 0 {
        return Err(ScoreError::ZeroChannels);
    }
    if !e_rec.len().is_multiple_of(f) {
        return Err(ScoreError::RecShape { len: e_rec.len(), f });
    }
    if e_rec.is_empty() {
        return Err(ScoreError::EmptyRun);
    }
    let t_len = e_rec.len() / f;
    check_values("e_rec", e_rec, f)?;
    if let Some(e) = e_exp {
        if e.len() != e_rec.len() {
            return Err(ScoreError::ExpShape { len: e.len(), expected: e_rec.len() });
        }
        check_values("e_exp", e, f)?;
    }

    let floor = params.error_floor;
    let ratio64: Vec<f64> = match e_exp {
        Some(e) => e_rec.iter().zip(e).map(|(&r, &x)| r as f64 / (x as f64).max(floor)).collect(),
        None => {
            let denom = 1f64.max(floor);
            e_rec.iter().map(|&r| r as f64 / denom).collect()
        }
    };

    let n_top = params.n_top_time(t_len);
    let mut column = Vec::with_capacity(t_len);
    let mut s_low = Vec::with_capacity(f);
    let s_f: Vec<f64> = (0..f)
        .map(|c| {
            column.clear();
            column.extend(ratio64.iter().skip(c).step_by(f).copied());
            // Descending; a full sort keeps the summation order, and so the bytes, fixed.
            column.sort_unstable_by(|a, b| b.total_cmp(a));
            s_low.push(column[t_len - n_top..].iter().sum::<f64>() / n_top as f64);
            column[..n_top].iter().sum::<f64>() / n_top as f64
        })
        .collect();

    let (s_sample, order) = top_mean(&s_f, params.top_channels);
    Ok(RunScore {
        s_sample,
        s_f,
        s_low,
        top_channels: order,
        evidence: None,
        statistics: None,
        channel_statistics: None,
        attribution: None,
        ratio: ratio64.iter().map(|&r| r as f32).collect(),
    })
}

/// The mean of the `n` largest `values` (of all, when there are fewer) and their indices,
/// highest first (ties: lower index first): eq. 5's reduction over channels.
pub fn top_mean(values: &[f64], n: usize) -> (f64, Vec<usize>) {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[b].total_cmp(&values[a]).then(a.cmp(&b)));
    order.truncate(n.min(values.len()));
    let mean = order.iter().map(|&c| values[c]).sum::<f64>() / order.len().max(1) as f64;
    (mean, order)
}

fn check_values(which: &'static str, v: &[f32], f: usize) -> Result<(), ScoreError> {
    match v.iter().position(|x| !(x.is_finite() && *x >= 0.0)) {
        Some(i) => Err(ScoreError::BadValue { which, t: i / f, f: i % f, value: v[i] }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(frac: f64, top: usize, floor: f64) -> ScoreParams {
        ScoreParams { top_time_fraction: frac, top_channels: top, error_floor: floor, ..paper() }
    }

    /// The paper's constants (50 %, 3 channels) with a floor that only guards against zero.
    fn paper() -> ScoreParams {
        ScoreParams {
            top_time_fraction: 0.5,
            top_channels: 3,
            error_floor: 1e-12,
            relative_error_floor: 0.0,
            expected_error: ExpectedError::Knn,
            k: 100,
        }
    }

    // T = 4, F = 3, row-major [t][f].
    const REC: [f32; 12] = [
        1.0, 2.0, 0.0, //
        3.0, 4.0, 0.0, //
        5.0, 0.0, 0.0, //
        7.0, 8.0, 9.0,
    ];
    const EXP: [f32; 12] = [
        1.0, 2.0, 1.0, //
        1.0, 1.0, 1.0, //
        2.0, 4.0, 1.0, //
        1.0, 2.0, 3.0,
    ];

    #[test]
    fn hand_computed_example() {
        // Ratios by channel: f0 = 1, 3, 2.5, 7; f1 = 1, 4, 0, 4; f2 = 0, 0, 0, 3.
        // Top 2 of 4 steps: s_0 = (7 + 3) / 2 = 5, s_1 = (4 + 4) / 2 = 4, s_2 = (3 + 0) / 2 = 1.5.
        let s = score_run(&REC, Some(&EXP), 3, &params(0.5, 2, 1e-12)).unwrap();
        assert_eq!(s.s_f, vec![5.0, 4.0, 1.5]);
        assert_eq!(s.top_channels, vec![0, 1]);
        assert_eq!(s.s_sample, 4.5);
        assert_eq!(s.ratio, vec![1.0, 1.0, 0.0, 3.0, 4.0, 0.0, 2.5, 0.0, 0.0, 7.0, 4.0, 3.0]);
        // All three channels: (5 + 4 + 1.5) / 3.
        let s = score_run(&REC, Some(&EXP), 3, &params(0.5, 3, 1e-12)).unwrap();
        assert_eq!(s.s_sample, 3.5);
        assert_eq!(s.top_channels, vec![0, 1, 2]);
        // Every step (fraction 1): s_0 = 13.5 / 4, s_1 = 9 / 4, s_2 = 3 / 4; top 1 = f0.
        let s = score_run(&REC, Some(&EXP), 3, &params(1.0, 1, 1e-12)).unwrap();
        assert_eq!(s.s_f, vec![3.375, 2.25, 0.75]);
        assert_eq!(s.s_sample, 3.375);
    }

    #[test]
    fn ablation_without_expected_error_and_channel_ties() {
        // e_exp = 1: f0 top 2 of 1, 3, 5, 7 = 6; f1 of 2, 4, 0, 8 = 6; f2 of 0, 0, 0, 9 = 4.5.
        let s = score_run(&REC, None, 3, &params(0.5, 1, 1e-12)).unwrap();
        assert_eq!(s.s_f, vec![6.0, 6.0, 4.5]);
        // f0 and f1 tie: the lower index comes first.
        assert_eq!(s.top_channels, vec![0]);
        assert_eq!(s.s_sample, 6.0);
        assert_eq!(s.ratio, REC.to_vec());
        // A floor above 1 still applies to the constant denominator.
        let s = score_run(&REC, None, 3, &params(0.5, 1, 2.0)).unwrap();
        assert_eq!(s.s_sample, 3.0);
    }

    #[test]
    fn floor_clamps_small_expected_errors() {
        // e_exp of 0 and 0.1 are both raised to the floor 0.5.
        let rec = [1.0, 2.0];
        let exp = [0.0, 0.1];
        let s = score_run(&rec, Some(&exp), 1, &params(1.0, 3, 0.5)).unwrap();
        assert_eq!(s.ratio, vec![2.0, 4.0]);
        assert_eq!(s.s_sample, 3.0);
        // With the default tiny floor a zero expected error gives a huge but finite ratio.
        let s = score_run(&[1.0], Some(&[0.0]), 1, &paper()).unwrap();
        assert_eq!(s.s_sample, 1e12);
    }

    #[test]
    fn top_time_count_rounds_half_to_even_and_is_at_least_one() {
        let p = params(0.5, 3, 1e-12);
        assert_eq!(p.n_top_time(1), 1); // round(0.5) = 0 -> 1
        assert_eq!(p.n_top_time(3), 2); // round(1.5) = 2
        assert_eq!(p.n_top_time(5), 2); // round(2.5) = 2, as Python
        assert_eq!(p.n_top_time(7), 4); // round(3.5) = 4
        assert_eq!(params(0.01, 3, 1e-12).n_top_time(10), 1);
        // T = 5, one channel: ratios 5, 4, 3, 2, 1 -> the top 2 only.
        let s = score_run(&[5.0, 4.0, 3.0, 2.0, 1.0], None, 1, &p).unwrap();
        assert_eq!(s.s_sample, 4.5);
        // T = 1.
        let s = score_run(&[0.25, 0.5], Some(&[0.5, 0.25]), 2, &p).unwrap();
        assert_eq!(s.s_f, vec![0.5, 2.0]);
        assert_eq!(s.top_channels, vec![1, 0]);
        assert_eq!(s.s_sample, 1.25);
    }

    #[test]
    fn fewer_channels_than_top_channels_uses_all() {
        let s = score_run(&[1.0, 3.0, 1.0, 3.0], None, 2, &params(0.5, 3, 1e-12)).unwrap();
        assert_eq!(s.top_channels, vec![1, 0]);
        assert_eq!(s.s_sample, 2.0);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let p = paper();
        let e = score_run(&[1.0, f32::NAN, 0.0, 1.0], None, 2, &p).unwrap_err();
        assert!(matches!(e, ScoreError::BadValue { which: "e_rec", t: 0, f: 1, .. }));
        let e = score_run(&[1.0, 1.0], Some(&[1.0, f32::NAN]), 1, &p).unwrap_err();
        assert_eq!(e.to_string(), "e_exp[t=1, f=0] is NaN: errors must be finite and >= 0");
        assert!(matches!(score_run(&[1.0, -1.0], None, 1, &p), Err(ScoreError::BadValue { t: 1, .. })));
        assert!(matches!(score_run(&[1.0, f32::INFINITY], None, 2, &p), Err(ScoreError::BadValue { f: 1, .. })));
        assert_eq!(score_run(&[], None, 2, &p), Err(ScoreError::EmptyRun));
        assert_eq!(score_run(&[1.0], None, 0, &p), Err(ScoreError::ZeroChannels));
        assert_eq!(score_run(&[1.0; 3], None, 2, &p), Err(ScoreError::RecShape { len: 3, f: 2 }));
        assert_eq!(score_run(&[1.0; 4], Some(&[1.0; 2]), 2, &p), Err(ScoreError::ExpShape { len: 2, expected: 4 }));
    }
}
