//! Choosing the decision threshold on run scores.
//!
//! Convention of [`crate::metrics`]: a run is anomalous iff `score > threshold`.
//!
//! Only cut points *between* observed scores are considered, so the threshold sits as far as
//! possible from the runs it separates (a new run scoring slightly off a fitted one is classified
//! alike). Where between two consecutive distinct scores `a < b` the cut lies is the
//! [`Midpoint`] (`score.threshold_midpoint`; the paper, which places its threshold on validation,
//! does not say):
//!
//! * [`Midpoint::Geometric`] (the default): `sqrt(a · b)` where both are positive, else
//!   `(a + b) / 2`. checkup's run score is a product of powers (`s_seq · s_stat^p`,
//!   [`crate::statistics`]) whose normal runs spread over decades, and its calibration measures
//!   them in `ln s`: the geometric midpoint is the midpoint of `ln s`, so the verdicts do not
//!   change when the score is rescaled or raised to a power (`c · s^p`, `c, p > 0`), where the
//!   arithmetic one moves towards the upper score of a wide gap. Measured by leave-one-out on the
//!   validation runs (README, "The threshold's midpoint"): level with the arithmetic midpoint on
//!   every real development set, higher on the simulator's.
//! * [`Midpoint::Arithmetic`]: `(a + b) / 2`.
//!
//! The cut below the lowest score and the one above the highest extend past it by half the
//! neighbouring gap (in `ln s` with the geometric midpoint and positive scores; by half the
//! score's magnitude, or 0.5 at zero, when all scores are equal); this "margin" is the distance
//! from the cut to the nearest score.
//!
//! * [`ThresholdRule::MaxF1`]: the cut with the highest F1 on the fit set. Ties in F1 go to the
//!   lower false-positive rate, then the larger margin (a safeguard for a total order: two
//!   distinct cuts with equal F1 and FPR would have equal confusion counts, which distinct cuts
//!   cannot). F1 is compared exactly on the counts, not as rounded floats. Needs at least one
//!   anomalous and one normal run.
//! * [`ThresholdRule::Fpr`]`(alpha)`: from the normal runs only, the smallest threshold with at
//!   most `floor(alpha * n_normal)` normal scores above it, moved up to the midpoint towards the
//!   next higher normal score. Needs at least one normal run; anomalous runs, if any, only enter
//!   the reported F1.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};
use thiserror::Error;

use crate::metrics::Confusion;

/// How the decision threshold on `s_sample` is chosen from labelled scores.
/// Written `"max_f1"` or `"fpr:<alpha>"` in the file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ThresholdRule {
    /// The cut that maximises F1 on the fit set (needs normal and anomalous runs).
    MaxF1,
    /// The lowest cut that keeps the false-positive rate on the normal runs at most `alpha`
    /// (`0 <= alpha <= 1`); needs only normal runs.
    Fpr(f64),
}

crate::string_enum!(
    /// Where the cut between two consecutive distinct scores `a < b` lies (module docs).
    Midpoint {
        /// `sqrt(a · b)` where `a` and `b` are positive, else `(a + b) / 2`: the midpoint of `ln s`.
        Geometric => "geometric",
        /// `(a + b) / 2`.
        Arithmetic => "arithmetic",
    }
);

impl Midpoint {
    /// The cut strictly between `a < b` (at `a` where no float lies between them).
    fn between(self, a: f64, b: f64) -> f64 {
        let t = match self {
            Midpoint::Geometric if a > 0.0 && b > 0.0 => a.sqrt() * b.sqrt(),
            _ => a.midpoint(b),
        };
        // For adjacent floats the midpoint rounds to a or b; only a keeps "score > t" right.
        if t > a && t < b { t } else { a }
    }

    /// `x` moved away from its neighbour `y` by half their gap (in `ln s` where geometric and
    /// both are positive).
    fn beyond(self, x: f64, y: f64) -> f64 {
        match self {
            Midpoint::Geometric if x > 0.0 && y > 0.0 => x * (x / y).sqrt(),
            _ => x + (x - y) / 2.0,
        }
    }
}

/// The false-positive rate of the fallback rule, used when `val` has no anomalous run so
/// `max_f1` cannot be fitted: at most 5 % of the normal validation runs above the threshold.
pub const FALLBACK_FPR: f64 = 0.05;

impl fmt::Display for ThresholdRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ThresholdRule::MaxF1 => f.write_str("max_f1"),
            // `{}` of an f64 is the shortest text that parses back to the same value.
            ThresholdRule::Fpr(a) => write!(f, "fpr:{a}"),
        }
    }
}

/// The accepted spellings of a [`ThresholdRule`], for error messages.
pub const THRESHOLD_SPELLING: &str = "\"max_f1\" or \"fpr:<alpha>\" with 0 <= alpha <= 1";

impl FromStr for ThresholdRule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "max_f1" {
            return Ok(ThresholdRule::MaxF1);
        }
        let alpha = s
            .strip_prefix("fpr:")
            .and_then(|a| a.trim().parse::<f64>().ok())
            .ok_or_else(|| THRESHOLD_SPELLING.to_string())?;
        if (0.0..=1.0).contains(&alpha) { Ok(ThresholdRule::Fpr(alpha)) } else { Err(THRESHOLD_SPELLING.to_string()) }
    }
}

impl Serialize for ThresholdRule {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for ThresholdRule {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(|e: String| serde::de::Error::custom(format!("threshold must be {e}")))
    }
}

/// A fitted threshold and how it did on the runs it was fitted on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Threshold {
    /// Runs scoring strictly above this are anomalous.
    pub value: f64,
    pub rule: ThresholdRule,
    /// F1 on the fit set; `None` when it has no anomalous run (only possible with `Fpr`).
    pub f1_on_fit: Option<f64>,
    /// False-positive rate on the fit set's normal runs.
    pub fpr_on_fit: f64,
}

/// Why no threshold could be fitted.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ThresholdError {
    #[error("threshold: {scores} scores but {labels} labels")]
    LengthMismatch { scores: usize, labels: usize },
    #[error("threshold: no scores to fit on")]
    Empty,
    #[error("threshold: score {index} is {value}, not finite")]
    NotFinite { index: usize, value: f64 },
    #[error(
        "threshold rule max_f1 needs at least one anomalous and one normal run, got {n_anomalous} anomalous and {n_normal} normal"
    )]
    NeedBothClasses { n_anomalous: usize, n_normal: usize },
    #[error("threshold rule fpr:{alpha} needs at least one normal run, got none")]
    NoNormalRuns { alpha: f64 },
    #[error("threshold rule fpr:{0}: alpha must be in [0, 1]")]
    BadAlpha(f64),
}

/// Chooses a threshold on validation scores: by `rule`; when `rule` is `max_f1` and val has no
/// anomalous run, by `fpr:`[`FALLBACK_FPR`] on its normal runs; without labelled runs, none.
/// Returns the threshold (if any) and a note when a fallback was taken.
pub fn choose_on_val(
    rule: &ThresholdRule,
    midpoint: Midpoint,
    scores: &[f64],
    labels: &[bool],
) -> (Option<Threshold>, Option<String>) {
    if scores.is_empty() {
        return (None, Some("no labelled val runs: no threshold, scores are given without a verdict".into()));
    }
    match choose_threshold(rule, midpoint, scores, labels) {
        Ok(t) => (Some(t), None),
        Err(ThresholdError::NeedBothClasses { n_normal, .. }) if n_normal > 0 => {
            let fallback = ThresholdRule::Fpr(FALLBACK_FPR);
            let t = choose_threshold(&fallback, midpoint, scores, labels).ok();
            (
                t,
                Some(format!(
                    "val has no anomalous run: threshold chosen by {fallback} on its {n_normal} normal runs instead of {rule}"
                )),
            )
        }
        Err(e) => (None, Some(format!("no threshold: {e}"))),
    }
}

/// Fits a threshold to run `scores` with `labels` (`true` = anomalous) by `rule`, each cut
/// between two scores at their `midpoint`.
pub fn choose_threshold(
    rule: &ThresholdRule,
    midpoint: Midpoint,
    scores: &[f64],
    labels: &[bool],
) -> Result<Threshold, ThresholdError> {
    if scores.len() != labels.len() {
        return Err(ThresholdError::LengthMismatch { scores: scores.len(), labels: labels.len() });
    }
    if scores.is_empty() {
        return Err(ThresholdError::Empty);
    }
    if let Some(index) = scores.iter().position(|s| !s.is_finite()) {
        return Err(ThresholdError::NotFinite { index, value: scores[index] });
    }
    let n_anomalous = labels.iter().filter(|&&l| l).count();
    let n_normal = labels.len() - n_anomalous;
    let value = match *rule {
        ThresholdRule::MaxF1 => {
            if n_anomalous == 0 || n_normal == 0 {
                return Err(ThresholdError::NeedBothClasses { n_anomalous, n_normal });
            }
            max_f1_cut(scores, labels, n_anomalous, midpoint)
        }
        ThresholdRule::Fpr(alpha) => {
            if !(0.0..=1.0).contains(&alpha) {
                return Err(ThresholdError::BadAlpha(alpha));
            }
            if n_normal == 0 {
                return Err(ThresholdError::NoNormalRuns { alpha });
            }
            let normal: Vec<f64> = scores.iter().zip(labels).filter(|(_, l)| !**l).map(|(s, _)| *s).collect();
            fpr_cut(&normal, alpha, midpoint)
        }
    };
    let c = Confusion::at_threshold(scores, labels, value);
    Ok(Threshold { value, rule: *rule, f1_on_fit: (n_anomalous > 0).then(|| c.f1()), fpr_on_fit: c.fpr() })
}

/// Distinct values of `v` ascending, with how many of `v` equal each.
fn distinct_counts(v: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let mut sorted = v.to_vec();
    sorted.sort_by(f64::total_cmp);
    let (mut values, mut counts) = (Vec::new(), Vec::new());
    for s in sorted {
        if values.last() == Some(&s) {
            if let Some(c) = counts.last_mut() {
                *c += 1;
            }
        } else {
            values.push(s);
            counts.push(1);
        }
    }
    (values, counts)
}

/// The `m + 1` cut points for `m >= 1` ascending distinct values `d`, as `(value, margin)`:
/// cut `i` lies between `d[i-1]` and `d[i]` (where `midpoint` says), cut 0 below `d[0]`, cut `m`
/// above `d[m-1]`, so "score > cut i" selects exactly the scores equal to `d[i..]`.
fn cuts(d: &[f64], midpoint: Midpoint) -> Vec<(f64, f64)> {
    let m = d.len();
    let lone = |x: f64| if x == 0.0 { 0.5 } else { x.abs() / 2.0 };
    let (below, above) = if m >= 2 {
        (midpoint.beyond(d[0], d[1]), midpoint.beyond(d[m - 1], d[m - 2]))
    } else {
        (d[0] - lone(d[0]), d[0] + lone(d[0]))
    };
    let mut out = Vec::with_capacity(m + 1);
    // Below the minimum: it must stay strictly below d[0] even where the half-gap rounds away.
    let below = if below < d[0] && below.is_finite() { below } else { d[0].next_down() };
    out.push((below, d[0] - below));
    for w in d.windows(2) {
        let (a, b) = (w[0], w[1]);
        let t = midpoint.between(a, b);
        out.push((t, (t - a).min(b - t)));
    }
    // Above the maximum: any value >= d[m-1] is right; stay finite for serialisation.
    let above = if above.is_finite() && above >= d[m - 1] { above } else { d[m - 1] };
    out.push((above, above - d[m - 1]));
    out
}

fn max_f1_cut(scores: &[f64], labels: &[bool], n_pos: usize, midpoint: Midpoint) -> f64 {
    let (d, _) = distinct_counts(scores);
    let m = d.len();
    // Positives and negatives at each distinct value, then "at or above cut i" by suffix sums.
    let (mut pos, mut neg) = (vec![0u64; m + 1], vec![0u64; m + 1]);
    for (s, &l) in scores.iter().zip(labels) {
        let i = d.partition_point(|x| x < s);
        if l {
            pos[i] += 1;
        } else {
            neg[i] += 1;
        }
    }
    for i in (0..m).rev() {
        pos[i] += pos[i + 1];
        neg[i] += neg[i + 1];
    }
    let p = n_pos as u128;
    let cuts = cuts(&d, midpoint);
    let mut best = 0usize;
    for i in 1..cuts.len() {
        let (tp_b, fp_b) = (pos[best] as u128, neg[best] as u128);
        let (tp, fp) = (pos[i] as u128, neg[i] as u128);
        // F1 = 2 TP / (TP + FP + P); compare tp/(tp+fp+p) against tp_b/(tp_b+fp_b+p) exactly.
        let lhs = tp * (tp_b + fp_b + p);
        let rhs = tp_b * (tp + fp + p);
        let better = lhs > rhs || (lhs == rhs && (fp < fp_b || (fp == fp_b && cuts[i].1 > cuts[best].1)));
        if better {
            best = i;
        }
    }
    cuts[best].0
}

fn fpr_cut(normal: &[f64], alpha: f64, midpoint: Midpoint) -> f64 {
    let n = normal.len();
    // The epsilon keeps e.g. 0.29 * 100 = 28.999999999999996 from flooring to 28.
    let allowed = ((alpha * n as f64 + 1e-9).floor() as usize).min(n);
    let (d, counts) = distinct_counts(normal);
    let cuts = cuts(&d, midpoint);
    // Normals above cut i = those at d[i..]; the first cut with few enough is the smallest.
    let mut above = n;
    for (i, cut) in cuts.iter().enumerate() {
        if above <= allowed {
            return cut.0;
        }
        above -= counts.get(i).copied().unwrap_or(0);
    }
    cuts[d.len()].0
}

#[cfg(test)]
mod tests {
    use super::*;

    const A: bool = true;
    const N: bool = false;

    /// With the arithmetic midpoint, whose cuts the hand-computed values below are.
    fn fit(rule: ThresholdRule, s: &[f64], l: &[bool]) -> Threshold {
        choose_threshold(&rule, Midpoint::Arithmetic, s, l).unwrap()
    }

    fn fit_geometric(rule: ThresholdRule, s: &[f64], l: &[bool]) -> Threshold {
        choose_threshold(&rule, Midpoint::Geometric, s, l).unwrap()
    }

    #[test]
    fn geometric_midpoint_is_the_midpoint_of_the_log_scores() {
        // Normal 10 and 40, anomalous 1000: the cut is sqrt(40 * 1000) = 200 (arithmetic: 520).
        let (s, l) = ([10.0, 40.0, 1000.0], [N, N, A]);
        let t = fit_geometric(ThresholdRule::MaxF1, &s, &l);
        assert!((t.value - 200.0).abs() < 1e-12, "{}", t.value);
        assert_eq!(fit(ThresholdRule::MaxF1, &s, &l).value, 520.0);
        // Rescaled and raised to a power, the scores keep their verdicts: c * s^p with c = 3,
        // p = 2.5 puts the cut at c * 200^p, the same place among the runs.
        let (c, p) = (3.0, 2.5);
        let sp: Vec<f64> = s.iter().map(|x: &f64| c * x.powf(p)).collect();
        let tp = fit_geometric(ThresholdRule::MaxF1, &sp, &l);
        assert!((tp.value / (c * 200f64.powf(p)) - 1.0).abs() < 1e-12, "{}", tp.value);
        // Edge cuts: half the log gap beyond the extreme scores (fpr 0: above 40 by sqrt(40/10)).
        let t = fit_geometric(ThresholdRule::Fpr(0.0), &[10.0, 40.0], &[N, N]);
        assert!((t.value - 80.0).abs() < 1e-12, "{}", t.value);
        let t = fit_geometric(ThresholdRule::Fpr(1.0), &[10.0, 40.0], &[N, N]);
        assert!((t.value - 5.0).abs() < 1e-12, "{}", t.value);
        // A gap that touches zero or a negative score falls back to the arithmetic midpoint.
        let t = fit_geometric(ThresholdRule::MaxF1, &[-1.0, 0.0, 3.0], &[N, N, A]);
        assert_eq!(t.value, 1.5);
        let t = fit_geometric(ThresholdRule::MaxF1, &[-4.0, -1.0], &[N, A]);
        assert_eq!(t.value, -2.5);
        // Adjacent floats and huge scores stay strictly between and finite.
        let a = 1.0f64;
        let t = fit_geometric(ThresholdRule::MaxF1, &[a, a.next_up()], &[N, A]);
        assert!(a <= t.value && t.value < a.next_up());
        let t = fit_geometric(ThresholdRule::Fpr(0.0), &[1.0, f64::MAX], &[N, N]);
        assert_eq!(t.value, f64::MAX);
        let t = fit_geometric(ThresholdRule::MaxF1, &[f64::MIN_POSITIVE, 1.0], &[A, N]);
        assert!(t.value < f64::MIN_POSITIVE && t.value >= 0.0, "{}", t.value);
    }

    #[test]
    fn max_f1_separable_and_overlapping() {
        let t = fit(ThresholdRule::MaxF1, &[0.1, 0.2, 0.8, 0.9], &[N, N, A, A]);
        assert_eq!(t.value, 0.5);
        assert_eq!((t.f1_on_fit, t.fpr_on_fit), (Some(1.0), 0.0));
        assert_eq!(t.rule, ThresholdRule::MaxF1);
        // Cuts: 0.5 -> F1 4/6, 1.5 -> 4/5, 2.5 -> 2/4, 3.5 -> 2/3, 4.5 -> 0.
        let t = fit(ThresholdRule::MaxF1, &[1.0, 2.0, 3.0, 4.0], &[N, A, N, A]);
        assert_eq!(t.value, 1.5);
        assert_eq!((t.f1_on_fit, t.fpr_on_fit), (Some(0.8), 0.5));
    }

    #[test]
    fn max_f1_tie_goes_to_lower_fpr() {
        // Cut 4.5: TP 1, FP 0 -> F1 2/3. Cut 1.5: TP 2, FP 2 -> F1 4/6 = 2/3 too, FPR 2/3.
        // Every other cut is worse (3.5: 1/2, 2.5: 2/5, 0.5: 4/7, 5.5: 0).
        let t = fit(ThresholdRule::MaxF1, &[5.0, 4.0, 3.0, 2.0, 1.0], &[A, N, N, A, N]);
        assert_eq!(t.value, 4.5);
        assert_eq!(t.fpr_on_fit, 0.0);
        assert!((t.f1_on_fit.unwrap() - 2.0 / 3.0).abs() < 1e-15);
    }

    #[test]
    fn max_f1_with_duplicates_can_cut_below_the_minimum() {
        // Distinct 1, 2, 3. Below 1 (at 0.5): TP 3 FP 2 -> 6/8; 1.5: TP 2 FP 1 -> 4/6;
        // 2.5: TP 1 FP 0 -> 2/4. The cut below the minimum mirrors the first gap: 1 - 0.5.
        let t = fit(ThresholdRule::MaxF1, &[1.0, 1.0, 2.0, 2.0, 3.0], &[N, A, N, A, A]);
        assert_eq!(t.value, 0.5);
        assert_eq!((t.f1_on_fit, t.fpr_on_fit), (Some(0.75), 1.0));
        // All scores equal: the only useful cut is below them, by half their magnitude.
        let t = fit(ThresholdRule::MaxF1, &[2.0, 2.0, 2.0], &[N, A, A]);
        assert_eq!(t.value, 1.0);
        assert_eq!(t.f1_on_fit, Some(0.8));
    }

    #[test]
    fn cuts_stay_correct_for_adjacent_and_huge_scores() {
        let a = 1.0f64;
        let b = a.next_up();
        let t = fit(ThresholdRule::MaxF1, &[a, b], &[N, A]);
        assert!(a <= t.value && t.value < b, "{}", t.value);
        assert_eq!(t.f1_on_fit, Some(1.0));
        // Half the gap (1) vanishes next to 1e16 (ulp 2): the cut must still be below 1e16.
        let t = fit(ThresholdRule::MaxF1, &[1e16, 1e16, 1e16 + 2.0], &[A, A, N]);
        assert!(t.value < 1e16);
        assert_eq!(t.f1_on_fit, Some(0.8));
        // Above the maximum next to f64::MAX stays finite.
        let t = fit(ThresholdRule::Fpr(0.0), &[1.0, f64::MAX], &[N, N]);
        assert_eq!(t.value, f64::MAX);
        assert_eq!(t.fpr_on_fit, 0.0);
    }

    #[test]
    fn fpr_rule_on_normal_scores() {
        let s: Vec<f64> = (1..=10).map(f64::from).collect();
        let l = vec![N; 10];
        let at = |alpha: f64| fit(ThresholdRule::Fpr(alpha), &s, &l);
        // floor(0.1 * 10) = 1 normal may be above: between 9 and 10.
        assert_eq!(at(0.1).value, 9.5);
        assert_eq!(at(0.1).fpr_on_fit, 0.1);
        assert_eq!(at(0.1).f1_on_fit, None);
        // floor(2.5) = 2.
        assert_eq!(at(0.25).value, 8.5);
        // None above: past the maximum by half the last gap.
        assert_eq!(at(0.0).value, 10.5);
        assert_eq!(at(0.0).fpr_on_fit, 0.0);
        // All may be above: below the minimum.
        assert_eq!(at(1.0).value, 0.5);
        assert_eq!(at(1.0).fpr_on_fit, 1.0);
        // 0.29 * 100 is 28.999999999999996 in f64; 29 normals may be above: 71.5, not 72.5.
        let s: Vec<f64> = (1..=100).map(f64::from).collect();
        let t = fit(ThresholdRule::Fpr(0.29), &s, &[N; 100]);
        assert_eq!(t.value, 71.5);
        assert_eq!(t.fpr_on_fit, 0.29);
    }

    #[test]
    fn fpr_rule_with_ties_and_anomalies() {
        let s = [1.0, 2.0, 2.0, 2.0, 3.0];
        let l = [N; 5];
        assert_eq!(fit(ThresholdRule::Fpr(0.2), &s, &l).value, 2.5);
        // Two may be above, but the three tied at 2 go together: still 2.5 (FPR 0.2).
        let t = fit(ThresholdRule::Fpr(0.4), &s, &l);
        assert_eq!((t.value, t.fpr_on_fit), (2.5, 0.2));
        // Four may be above: between 1 and 2.
        assert_eq!(fit(ThresholdRule::Fpr(0.8), &s, &l).value, 1.5);
        // Anomalous runs do not move the cut but give an F1: TP 2 (9.7, 20), FP 1 (10).
        let mut s: Vec<f64> = (1..=10).map(f64::from).collect();
        let mut l = vec![N; 10];
        s.extend([9.7, 20.0]);
        l.extend([A, A]);
        let t = fit(ThresholdRule::Fpr(0.1), &s, &l);
        assert_eq!(t.value, 9.5);
        assert_eq!(t.f1_on_fit, Some(0.8));
        // One normal run only, alpha 0: above it by half its magnitude.
        assert_eq!(fit(ThresholdRule::Fpr(0.0), &[4.0], &[N]).value, 6.0);
        assert_eq!(fit(ThresholdRule::Fpr(0.0), &[0.0], &[N]).value, 0.5);
    }

    #[test]
    fn errors_say_what_is_missing() {
        let e = choose_threshold(&ThresholdRule::MaxF1, Midpoint::Arithmetic, &[1.0, 2.0], &[N, N]).unwrap_err();
        assert_eq!(e, ThresholdError::NeedBothClasses { n_anomalous: 0, n_normal: 2 });
        assert!(e.to_string().contains("at least one anomalous and one normal"));
        assert!(matches!(
            choose_threshold(&ThresholdRule::MaxF1, Midpoint::Arithmetic, &[1.0], &[A]),
            Err(ThresholdError::NeedBothClasses { n_anomalous: 1, n_normal: 0 })
        ));
        assert_eq!(
            choose_threshold(&ThresholdRule::Fpr(0.05), Midpoint::Arithmetic, &[1.0], &[A]).unwrap_err(),
            ThresholdError::NoNormalRuns { alpha: 0.05 }
        );
        assert_eq!(
            choose_threshold(&ThresholdRule::Fpr(1.5), Midpoint::Arithmetic, &[1.0], &[N]).unwrap_err(),
            ThresholdError::BadAlpha(1.5)
        );
        assert_eq!(
            choose_threshold(&ThresholdRule::MaxF1, Midpoint::Arithmetic, &[], &[]).unwrap_err(),
            ThresholdError::Empty
        );
        assert!(matches!(
            choose_threshold(&ThresholdRule::MaxF1, Midpoint::Arithmetic, &[1.0, f64::NAN], &[N, A]),
            Err(ThresholdError::NotFinite { index: 1, .. })
        ));
        assert!(matches!(
            choose_threshold(&ThresholdRule::MaxF1, Midpoint::Arithmetic, &[1.0], &[N, A]),
            Err(ThresholdError::LengthMismatch { scores: 1, labels: 2 })
        ));
    }

    #[test]
    fn max_f1_matches_exhaustive_search_on_random_sets() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let n = rng.random_range(2..30);
            // Scores on a coarse grid: many ties.
            let s: Vec<f64> = (0..n).map(|_| rng.random_range(0..8) as f64 / 4.0).collect();
            let mut l: Vec<bool> = (0..n).map(|_| rng.random_bool(0.4)).collect();
            l[0] = true;
            l[1] = false;
            let t = fit(ThresholdRule::MaxF1, &s, &l);
            assert_eq!(fit_geometric(ThresholdRule::MaxF1, &s, &l).f1_on_fit, t.f1_on_fit, "{s:?} {l:?}");
            // No threshold at all (tried at every score and just below the minimum) beats it.
            let mut candidates = s.clone();
            candidates.push(s.iter().cloned().fold(f64::INFINITY, f64::min) - 1.0);
            let best = candidates.iter().map(|&c| Confusion::at_threshold(&s, &l, c).f1()).fold(0.0, f64::max);
            assert_eq!(t.f1_on_fit, Some(best), "{s:?} {l:?}");
        }
    }
}
