//! Evaluation of scored runs: metrics on `val` and `test` at the model's threshold, per-group
//! detection counts, and the stats-kNN baseline the deep model has to beat.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::baseline::StatsKnn;
use crate::config::ThresholdRule;
use crate::dataset::{Dataset, Split};
use crate::detector::{GroupStats, ScoredRun, group_stats, split_metrics, threshold_on_val};
use crate::metrics::BinaryMetrics;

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
    let (t, note) = threshold_on_val(rule, &val);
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
