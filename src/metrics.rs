//! Detection metrics on run-level scores: AUROC (ties handled as half-wins), ROC curve,
//! confusion counts and the rates derived from them.
//!
//! Convention used throughout checkup: a run is predicted **anomalous when its score is strictly
//! greater than the threshold**. Labels are `true` for anomalous.

use serde::{Deserialize, Serialize};

/// Area under the ROC curve, computed as the Mann-Whitney U statistic with mid-ranks, so tied
/// scores between a positive and a negative count one half (as scikit-learn's `roc_auc_score`).
///
/// Returns `None` when either class is absent (the AUROC is undefined), or when a score is NaN.
pub fn auroc(scores: &[f64], labels: &[bool]) -> Option<f64> {
    assert_eq!(scores.len(), labels.len(), "scores and labels differ in length");
    let n_pos = labels.iter().filter(|&&l| l).count();
    let n_neg = labels.len() - n_pos;
    if n_pos == 0 || n_neg == 0 || scores.iter().any(|s| s.is_nan()) {
        return None;
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    // Sum of the (1-based, mid-ranked) ranks of the positives.
    let mut rank_sum_pos = 0.0f64;
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && scores[order[j + 1]] == scores[order[i]] {
            j += 1;
        }
        let mid_rank = (i + j) as f64 / 2.0 + 1.0;
        for &idx in &order[i..=j] {
            if labels[idx] {
                rank_sum_pos += mid_rank;
            }
        }
        i = j + 1;
    }
    let u = rank_sum_pos - (n_pos * (n_pos + 1)) as f64 / 2.0;
    Some(u / (n_pos as f64 * n_neg as f64))
}

/// One point of a ROC curve: predicting anomalous for every score `>= threshold` gives these rates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RocPoint {
    pub threshold: f64,
    pub fpr: f64,
    pub tpr: f64,
}

/// The ROC curve from (0,0) to (1,1), one point per distinct score (descending), as a plot needs it.
/// Empty when either class is absent.
pub fn roc_curve(scores: &[f64], labels: &[bool]) -> Vec<RocPoint> {
    assert_eq!(scores.len(), labels.len(), "scores and labels differ in length");
    let n_pos = labels.iter().filter(|&&l| l).count() as f64;
    let n_neg = labels.len() as f64 - n_pos;
    if n_pos == 0.0 || n_neg == 0.0 {
        return Vec::new();
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let mut pts = vec![RocPoint { threshold: f64::INFINITY, fpr: 0.0, tpr: 0.0 }];
    let (mut tp, mut fp) = (0.0, 0.0);
    let mut i = 0;
    while i < order.len() {
        let s = scores[order[i]];
        while i < order.len() && scores[order[i]] == s {
            if labels[order[i]] {
                tp += 1.0;
            } else {
                fp += 1.0;
            }
            i += 1;
        }
        pts.push(RocPoint { threshold: s, fpr: fp / n_neg, tpr: tp / n_pos });
    }
    pts
}

/// Confusion counts of a thresholded classifier.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Confusion {
    pub tp: usize,
    pub fp: usize,
    pub tn: usize,
    #[serde(rename = "fn")]
    pub fn_: usize,
}

impl Confusion {
    /// Counts for "anomalous iff score > threshold".
    pub fn at_threshold(scores: &[f64], labels: &[bool], threshold: f64) -> Self {
        assert_eq!(scores.len(), labels.len(), "scores and labels differ in length");
        let mut c = Confusion::default();
        for (&s, &l) in scores.iter().zip(labels) {
            match (s > threshold, l) {
                (true, true) => c.tp += 1,
                (true, false) => c.fp += 1,
                (false, false) => c.tn += 1,
                (false, true) => c.fn_ += 1,
            }
        }
        c
    }

    /// True-positive rate (recall); 0 when there are no positives.
    pub fn tpr(&self) -> f64 {
        ratio(self.tp, self.tp + self.fn_)
    }
    /// False-positive rate; 0 when there are no negatives.
    pub fn fpr(&self) -> f64 {
        ratio(self.fp, self.fp + self.tn)
    }
    /// Precision; 0 when nothing is predicted positive.
    pub fn precision(&self) -> f64 {
        ratio(self.tp, self.tp + self.fp)
    }
    /// F1 = 2 TP / (2 TP + FP + FN); 0 when there are no positives and none predicted.
    pub fn f1(&self) -> f64 {
        ratio(2 * self.tp, 2 * self.tp + self.fp + self.fn_)
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// Everything `checkup evaluate` reports for one split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BinaryMetrics {
    /// `None` where the split lacks one of the classes.
    pub auroc: Option<f64>,
    pub f1: f64,
    pub tpr: f64,
    pub fpr: f64,
    pub precision: f64,
    pub threshold: f64,
    pub n: usize,
    #[serde(flatten)]
    pub confusion: Confusion,
}

impl BinaryMetrics {
    pub fn compute(scores: &[f64], labels: &[bool], threshold: f64) -> Self {
        let c = Confusion::at_threshold(scores, labels, threshold);
        BinaryMetrics {
            auroc: auroc(scores, labels),
            f1: c.f1(),
            tpr: c.tpr(),
            fpr: c.fpr(),
            precision: c.precision(),
            threshold,
            n: scores.len(),
            confusion: c,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auroc_perfect_inverse_and_undefined() {
        assert_eq!(auroc(&[0.1, 0.2, 0.8, 0.9], &[false, false, true, true]), Some(1.0));
        assert_eq!(auroc(&[0.9, 0.8, 0.2, 0.1], &[false, false, true, true]), Some(0.0));
        assert_eq!(auroc(&[0.1, 0.2], &[true, true]), None);
        assert_eq!(auroc(&[f64::NAN, 0.2], &[true, false]), None);
    }

    #[test]
    fn auroc_ties_count_half() {
        // One positive tied with one negative, the other pair ordered: (1 + 0.5 + 1 + 1) / 4.
        let s = [0.5, 0.5, 0.1, 0.9];
        let l = [true, false, false, true];
        assert_eq!(auroc(&s, &l), Some(0.875));
        // All tied: exactly one half.
        assert_eq!(auroc(&[1.0; 6], &[true, false, true, false, true, false]), Some(0.5));
    }

    #[test]
    fn confusion_and_rates() {
        let s = [0.1, 0.4, 0.35, 0.8, 0.5];
        let l = [false, false, true, true, true];
        let c = Confusion::at_threshold(&s, &l, 0.36);
        assert_eq!(c, Confusion { tp: 2, fp: 1, tn: 1, fn_: 1 });
        assert!((c.tpr() - 2.0 / 3.0).abs() < 1e-12);
        assert!((c.fpr() - 0.5).abs() < 1e-12);
        assert!((c.precision() - 2.0 / 3.0).abs() < 1e-12);
        assert!((c.f1() - 4.0 / 6.0).abs() < 1e-12);
        // Strictly greater: a score equal to the threshold is normal.
        assert_eq!(Confusion::at_threshold(&[0.5], &[true], 0.5).fn_, 1);
    }

    #[test]
    fn roc_curve_endpoints_and_area() {
        let s = [0.1, 0.4, 0.35, 0.8];
        let l = [false, false, true, true];
        let pts = roc_curve(&s, &l);
        assert_eq!(pts.first().map(|p| (p.fpr, p.tpr)), Some((0.0, 0.0)));
        assert_eq!(pts.last().map(|p| (p.fpr, p.tpr)), Some((1.0, 1.0)));
        let area: f64 = pts.windows(2).map(|w| (w[1].fpr - w[0].fpr) * (w[1].tpr + w[0].tpr) / 2.0).sum();
        assert!((area - auroc(&s, &l).unwrap()).abs() < 1e-12);
    }
}
