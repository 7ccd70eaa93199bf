//! Evaluation of scored runs: metrics on `val` and `test` at the model's threshold, per-group
//! detection counts, and the stats-kNN baseline the deep model has to beat.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::baseline::StatsKnn;
use crate::dataset::{Dataset, ManifestEntry, Split};
use crate::metrics::BinaryMetrics;
use crate::threshold::{ThresholdRule, choose_on_val};

/// Neighbours of the stats-kNN baseline (`checkup evaluate --baseline stats-knn`).
pub const BASELINE_K: usize = 5;

/// One scored run of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoredRun {
    pub name: String,
    pub split: Split,
    /// `Some(true)` anomalous, `Some(false)` normal, `None` unknown.
    pub anomalous: Option<bool>,
    pub group: Option<String>,
    /// Defect severity from the manifest's `severity` column, where it has a number (simulated
    /// data sets do): lets the evaluation say whether the most severe case of each defect was
    /// caught, which recall over a range of severities hides.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub severity: Option<f64>,
    pub score: f64,
}

impl ScoredRun {
    /// The scored run of manifest entry `e`: its group is the `defect` column, else `group`.
    pub fn of_entry(e: &ManifestEntry, score: f64) -> Self {
        ScoredRun {
            name: e.name(),
            split: e.split,
            anomalous: e.label.is_anomalous(),
            group: e.meta("defect").or_else(|| e.meta("group")).map(str::to_string),
            severity: e.meta("severity").and_then(|v| v.parse::<f64>().ok()).filter(|v| v.is_finite()),
            score,
        }
    }
}

/// The labelled runs' scores and labels (`true` = anomalous).
pub fn labelled(runs: &[ScoredRun]) -> (Vec<f64>, Vec<bool>) {
    runs.iter().filter_map(|r| r.anomalous.map(|a| (r.score, a))).unzip()
}

/// AUROC of scored runs' labelled members.
pub fn auroc_of(runs: &[ScoredRun]) -> Option<f64> {
    let (s, l) = labelled(runs);
    crate::metrics::auroc(&s, &l)
}

/// Metrics of one split plus per-group detection counts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupStats {
    pub n: usize,
    pub anomalous: usize,
    /// Anomalous runs scored above the threshold.
    pub detected: usize,
    /// `detected / anomalous`; `None` for a group without anomalous runs.
    pub recall: Option<f64>,
    /// Normal runs scored above the threshold.
    pub false_positives: usize,
    /// Highest severity among the group's anomalous runs (`None` without severities).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_severity: Option<f64>,
    /// Anomalous runs at that highest severity, and how many of them were detected.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub at_max_severity: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detected_at_max_severity: Option<usize>,
}

/// Per-group counts (group = the manifest's `defect` column, else `group`) at `threshold`.
pub fn group_stats(runs: &[ScoredRun], threshold: f64) -> BTreeMap<String, GroupStats> {
    let mut m = BTreeMap::new();
    for r in runs {
        let Some(g) = &r.group else { continue };
        let Some(a) = r.anomalous else { continue };
        let e = m.entry(g.clone()).or_insert(GroupStats {
            n: 0,
            anomalous: 0,
            detected: 0,
            recall: None,
            false_positives: 0,
            max_severity: None,
            at_max_severity: None,
            detected_at_max_severity: None,
        });
        e.n += 1;
        let flagged = r.score > threshold;
        if a {
            e.anomalous += 1;
            e.detected += usize::from(flagged);
            // Running maximum: a more severe run restarts the counts, an equal one adds to them.
            if let Some(sev) = r.severity {
                match e.max_severity {
                    Some(max) if sev < max => {}
                    Some(max) if sev == max => {
                        *e.at_max_severity.get_or_insert(0) += 1;
                        *e.detected_at_max_severity.get_or_insert(0) += usize::from(flagged);
                    }
                    _ => {
                        e.max_severity = Some(sev);
                        e.at_max_severity = Some(1);
                        e.detected_at_max_severity = Some(usize::from(flagged));
                    }
                }
            }
        } else {
            e.false_positives += usize::from(flagged);
        }
    }
    for g in m.values_mut() {
        g.recall = (g.anomalous > 0).then(|| g.detected as f64 / g.anomalous as f64);
    }
    m
}

/// `BinaryMetrics` of the labelled runs of one split (`None` when the split has none).
pub fn split_metrics(runs: &[ScoredRun], split: Split, threshold: f64) -> Option<BinaryMetrics> {
    let sub: Vec<ScoredRun> = runs.iter().filter(|r| r.split == split).cloned().collect();
    let (s, l) = labelled(&sub);
    (!s.is_empty()).then(|| BinaryMetrics::compute(&s, &l, threshold))
}

/// What `checkup evaluate` reports; splits absent from the data set are absent here.
#[derive(Debug, Clone, Serialize)]
pub struct Evaluation {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub val: Option<BinaryMetrics>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test: Option<BinaryMetrics>,
    /// Per split, per group (the manifest's `defect` column, else `group`).
    pub groups: BTreeMap<String, BTreeMap<String, GroupStats>>,
    /// The threshold used (`None`: the model has none; metrics then count every run as normal).
    pub threshold: Option<f64>,
    /// Every scored val/test run, in dataset order, so a user can see which runs were flagged.
    pub runs: Vec<ScoredRun>,
}

/// Metrics of scored val/test runs at `threshold`.
pub fn evaluate_scores(runs: Vec<ScoredRun>, threshold: Option<f64>) -> Evaluation {
    let thr = threshold.unwrap_or(f64::INFINITY);
    let mut groups = BTreeMap::new();
    for split in [Split::Val, Split::Test] {
        let sub: Vec<ScoredRun> = runs.iter().filter(|r| r.split == split).cloned().collect();
        let g = group_stats(&sub, thr);
        if !g.is_empty() {
            groups.insert(split.to_string(), g);
        }
    }
    Evaluation {
        val: split_metrics(&runs, Split::Val, thr),
        test: split_metrics(&runs, Split::Test, thr),
        groups,
        threshold,
        runs,
    }
}

/// The stats-kNN baseline on a dataset: per-channel mean/std/min/max of each run after a scaler
/// fit on train+knn, anomaly score = mean distance to the `k` nearest train+knn runs; threshold
/// chosen on val by `rule` (with the detector's fallbacks). Returns the evaluation and a note
/// when a fallback was taken.
pub fn stats_knn(
    ds: &Dataset,
    k: usize,
    rule: &ThresholdRule,
) -> Result<(Evaluation, Option<String>), crate::baseline::BaselineError> {
    let f = ds.channels.len();
    let refs: Vec<&[f32]> = ds
        .entries
        .iter()
        .zip(&ds.runs)
        .filter(|(e, _)| matches!(e.split, Split::Train | Split::Knn))
        .map(|(_, r)| r.values.as_slice())
        .collect();
    let model = StatsKnn::fit(&refs, f, k)?;
    let mut runs = Vec::new();
    for (e, r) in ds.entries.iter().zip(&ds.runs) {
        if !matches!(e.split, Split::Val | Split::Test) {
            continue;
        }
        runs.push(ScoredRun::of_entry(e, model.score(&r.values)?));
    }
    let val: Vec<ScoredRun> = runs.iter().filter(|r| r.split == Split::Val).cloned().collect();
    let (s, l) = labelled(&val);
    let (t, note) = choose_on_val(rule, &s, &l);
    Ok((evaluate_scores(runs, t.map(|t| t.value)), note))
}

/// A plain-text table of an evaluation (what the CLI prints).
pub fn format_table(e: &Evaluation) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<6}{:>8}{:>8}{:>8}{:>8}{:>11}{:>6}   threshold",
        "split", "AUROC", "F1", "TPR", "FPR", "precision", "n"
    );
    for (name, m) in [("val", &e.val), ("test", &e.test)] {
        if let Some(m) = m {
            let au = m.auroc.map(|a| format!("{a:.3}")).unwrap_or_else(|| "-".into());
            let thr = e.threshold.map(|t| format!("{t:.4}")).unwrap_or_else(|| "none".into());
            let _ = writeln!(
                s,
                "{name:<6}{au:>8}{:>8.3}{:>8.3}{:>8.3}{:>11.3}{:>6}   {thr}",
                m.f1, m.tpr, m.fpr, m.precision, m.n
            );
        }
    }
    for (split, groups) in &e.groups {
        let with_severity = groups.values().any(|g| g.max_severity.is_some());
        let _ = write!(s, "\n{split} by group: detected/anomalous, false positives/normal");
        let _ = writeln!(s, "{}", if with_severity { ", detected at the highest severity" } else { "" });
        for (g, st) in groups {
            let normal = st.n - st.anomalous;
            let det = if st.anomalous > 0 { format!("{}/{}", st.detected, st.anomalous) } else { "-".into() };
            let fp = if normal > 0 { format!("{}/{}", st.false_positives, normal) } else { "-".into() };
            let worst = match (st.max_severity, st.at_max_severity, st.detected_at_max_severity) {
                (Some(sev), Some(n), Some(d)) => format!("{d}/{n} at {sev}"),
                _ if with_severity => "-".into(),
                _ => String::new(),
            };
            let _ = writeln!(s, "  {g:<28}{det:>8}{fp:>10}{worst:>16}");
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(split: Split, a: Option<bool>, g: &str, s: f64) -> ScoredRun {
        ScoredRun { name: format!("{g}{s}"), split, anomalous: a, group: Some(g.into()), severity: None, score: s }
    }

    #[test]
    fn metrics_and_groups_per_split() {
        let runs = vec![
            r(Split::Val, Some(false), "none", 1.0),
            r(Split::Val, Some(true), "tire", 3.0),
            r(Split::Test, Some(false), "none", 1.5),
            r(Split::Test, Some(false), "none", 2.5),
            r(Split::Test, Some(true), "tire", 3.0),
            r(Split::Test, Some(true), "battery", 1.2),
            r(Split::Test, None, "unknown", 9.0),
        ];
        let e = evaluate_scores(runs, Some(2.0));
        let t = e.test.as_ref().unwrap();
        assert_eq!(t.n, 4, "unlabelled runs are not counted");
        assert_eq!((t.confusion.tp, t.confusion.fp, t.confusion.tn, t.confusion.fn_), (1, 1, 1, 1));
        assert_eq!(e.val.as_ref().unwrap().auroc, Some(1.0));
        let g = &e.groups["test"];
        assert_eq!(g["tire"].recall, Some(1.0));
        assert_eq!(g["battery"].recall, Some(0.0));
        assert_eq!(g["none"].false_positives, 1);
        assert_eq!(g["none"].recall, None);
        let json = serde_json::to_value(&e).unwrap();
        assert!(
            json["test"]["auroc"].is_number() && json["val"]["f1"].is_number() && json["groups"]["test"].is_object()
        );
        assert_eq!(json["runs"].as_array().map(|a| a.len()), Some(7), "every run, unlabelled included");
        assert_eq!(json["runs"][4]["group"], "tire");
        assert_eq!(json["runs"][4]["score"], 3.0);
        let table = format_table(&e);
        assert!(table.contains("test") && table.contains("tire") && table.contains("1/1"), "{table}");
        // No val split: no "val" key.
        let e = evaluate_scores(
            vec![r(Split::Test, Some(true), "x", 1.0), r(Split::Test, Some(false), "y", 0.0)],
            Some(0.5),
        );
        assert!(serde_json::to_value(&e).unwrap().get("val").is_none());
    }

    #[test]
    fn groups_report_detection_at_the_highest_severity() {
        let sev = |s: f64, score: f64| ScoredRun { severity: Some(s), ..r(Split::Test, Some(true), "damper", score) };
        // Recall 2/3, but the most severe damper run is missed: the table must say so.
        let runs = vec![
            sev(0.5, 3.0),
            sev(0.7, 2.5),
            sev(0.95, 1.0),
            ScoredRun { severity: Some(1.6), ..r(Split::Test, Some(true), "tire", 4.0) },
            ScoredRun { severity: Some(1.6), ..r(Split::Test, Some(true), "tire", 1.5) },
            // A milder run after the most severe ones leaves their counts alone.
            ScoredRun { severity: Some(1.0), ..r(Split::Test, Some(true), "tire", 5.0) },
            r(Split::Test, Some(false), "none", 0.5),
        ];
        let e = evaluate_scores(runs, Some(2.0));
        let g = &e.groups["test"];
        assert_eq!((g["damper"].detected, g["damper"].max_severity), (2, Some(0.95)));
        assert_eq!((g["damper"].at_max_severity, g["damper"].detected_at_max_severity), (Some(1), Some(0)));
        assert_eq!((g["tire"].at_max_severity, g["tire"].detected_at_max_severity), (Some(2), Some(1)));
        assert_eq!(g["none"].max_severity, None);
        let table = format_table(&e);
        assert!(table.contains("detected at the highest severity"), "{table}");
        assert!(table.contains("0/1 at 0.95") && table.contains("1/2 at 1.6"), "{table}");
        let json = serde_json::to_value(&e).unwrap();
        assert_eq!(json["groups"]["test"]["damper"]["detected_at_max_severity"], 0);
        assert_eq!(json["runs"][2]["severity"], 0.95);
        // Without severities the table keeps its old columns.
        let plain = format_table(&evaluate_scores(vec![r(Split::Test, Some(true), "x", 3.0)], Some(2.0)));
        assert!(!plain.contains("highest severity"), "{plain}");
    }
}
