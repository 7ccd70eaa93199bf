//! Evaluation of scored runs: metrics on `val` and `test` at the model's threshold, per-group
//! detection counts, and the stats-kNN baseline the deep model has to beat.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::baseline::StatsKnn;
use crate::dataset::{Dataset, ManifestEntry, Split};
use crate::metrics::BinaryMetrics;
use crate::threshold::{Midpoint, ThresholdRule, choose_on_val};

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
    /// The run's manifest columns other than `path`, `split` and `label` (e.g. `instance`,
    /// `weather`, `group`), so that an evaluation can be broken down by any of them.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub columns: BTreeMap<String, String>,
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
            columns: e.meta.clone(),
        }
    }

    /// The run's value in manifest column `column`: `split` and `label` from the run itself
    /// (`anomalous`, `normal`, `unknown`), any other from [`ScoredRun::columns`]; `None` when the
    /// column is absent or the cell empty.
    pub fn column(&self, column: &str) -> Option<&str> {
        match column {
            "split" => Some(self.split.as_str()),
            "label" => Some(match self.anomalous {
                Some(true) => "anomalous",
                Some(false) => "normal",
                None => "unknown",
            }),
            _ => self.columns.get(column).map(String::as_str).filter(|v| !v.is_empty()),
        }
    }
}

/// The group name of runs without a value in the column an evaluation is broken down by.
pub const NO_VALUE: &str = "(none)";

/// Whether `column` names something [`ScoredRun::column`] can read for runs of manifest `m`.
pub fn has_column(m: &crate::dataset::Manifest, column: &str) -> bool {
    matches!(column, "split" | "label") || m.extra_columns.iter().any(|c| c == column)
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
    stats_by_key(runs, |r| r.group.as_deref(), threshold)
}

/// Per-value counts of manifest column `column` (see [`ScoredRun::column`]) at `threshold`;
/// labelled runs without a value are counted under [`NO_VALUE`].
pub fn group_stats_by(runs: &[ScoredRun], column: &str, threshold: f64) -> BTreeMap<String, GroupStats> {
    stats_by_key(runs, |r| Some(r.column(column).unwrap_or(NO_VALUE)), threshold)
}

/// Counts of the labelled runs per key (runs whose key is `None` are left out).
fn stats_by_key<'a>(
    runs: &'a [ScoredRun],
    key: impl Fn(&'a ScoredRun) -> Option<&'a str>,
    threshold: f64,
) -> BTreeMap<String, GroupStats> {
    let mut m = BTreeMap::new();
    for r in runs {
        let Some(g) = key(r) else { continue };
        let Some(a) = r.anomalous else { continue };
        let e = m.entry(g.to_string()).or_insert(GroupStats {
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

/// The metrics of the labelled runs per value of manifest column `column` (runs without a
/// value under [`NO_VALUE`]): e.g. per robot instance, to see where a model does not generalise.
pub fn metrics_by(runs: &[ScoredRun], column: &str, threshold: f64) -> BTreeMap<String, BinaryMetrics> {
    let mut by: BTreeMap<&str, (Vec<f64>, Vec<bool>)> = BTreeMap::new();
    for r in runs {
        if let Some(a) = r.anomalous {
            let e = by.entry(r.column(column).unwrap_or(NO_VALUE)).or_default();
            e.0.push(r.score);
            e.1.push(a);
        }
    }
    by.into_iter().map(|(k, (s, l))| (k.to_string(), BinaryMetrics::compute(&s, &l, threshold))).collect()
}

/// The manifest column of the robot instance a run was recorded on: with it, an evaluation
/// carries per-instance metrics ([`Evaluation::instances`]).
pub const INSTANCE_COLUMN: &str = "instance";

/// An evaluation broken down by one manifest column (`checkup evaluate --group-by COLUMN`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Breakdown {
    /// The manifest column, e.g. `group`, `weather`, `instance`.
    pub column: String,
    /// Per split, per value of the column: detection and false-alarm counts.
    pub groups: BTreeMap<String, BTreeMap<String, GroupStats>>,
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
    /// The breakdown by a chosen manifest column ([`Evaluation::with_breakdown`]); absent
    /// unless asked for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub breakdown: Option<Breakdown>,
    /// Per split, per robot instance (the manifest's [`INSTANCE_COLUMN`]): the metrics of that
    /// instance's labelled runs at the same threshold. Empty when no run has the column.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub instances: BTreeMap<String, BTreeMap<String, BinaryMetrics>>,
    /// The threshold used (`None`: the model has none; metrics then count every run as normal).
    pub threshold: Option<f64>,
    /// Per ensemble member, the power `p` of the whole-run statistics score in its run score
    /// `s_seq · s_stat^p` ([`crate::detector::Detector::statistics_powers`]). Empty for a
    /// baseline and where the run score has no statistics (`score.statistics_weight = 0`, a
    /// bundle without them).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub statistics_powers: Vec<f64>,
    /// Every scored val/test run, in dataset order, so a user can see which runs were flagged.
    pub runs: Vec<ScoredRun>,
}

/// Metrics of scored val/test runs at `threshold`.
pub fn evaluate_scores(runs: Vec<ScoredRun>, threshold: Option<f64>) -> Evaluation {
    let thr = threshold.unwrap_or(f64::INFINITY);
    let groups = per_split(&runs, |sub| group_stats(sub, thr));
    let with_instance = runs.iter().any(|r| r.columns.contains_key(INSTANCE_COLUMN));
    let instances =
        if with_instance { per_split(&runs, |sub| metrics_by(sub, INSTANCE_COLUMN, thr)) } else { BTreeMap::new() };
    Evaluation {
        val: split_metrics(&runs, Split::Val, thr),
        test: split_metrics(&runs, Split::Test, thr),
        groups,
        breakdown: None,
        instances,
        threshold,
        statistics_powers: Vec::new(),
        runs,
    }
}

/// `f` of the val and of the test runs, by split name; splits where `f` gives nothing are left out.
fn per_split<V>(
    runs: &[ScoredRun],
    f: impl Fn(&[ScoredRun]) -> BTreeMap<String, V>,
) -> BTreeMap<String, BTreeMap<String, V>> {
    let mut out = BTreeMap::new();
    for split in [Split::Val, Split::Test] {
        let sub: Vec<ScoredRun> = runs.iter().filter(|r| r.split == split).cloned().collect();
        let m = f(&sub);
        if !m.is_empty() {
            out.insert(split.to_string(), m);
        }
    }
    out
}

impl Evaluation {
    /// This evaluation with its runs also counted per value of manifest column `column`
    /// ([`Evaluation::breakdown`]), at the same threshold.
    pub fn with_breakdown(mut self, column: &str) -> Self {
        let thr = self.threshold.unwrap_or(f64::INFINITY);
        let groups = per_split(&self.runs, |sub| group_stats_by(sub, column, thr));
        self.breakdown = Some(Breakdown { column: column.to_string(), groups });
        self
    }
}

/// The stats-kNN baseline on a dataset: per-channel mean/std/min/max of each run after a scaler
/// fit on train+knn, anomaly score = mean distance to the `k` nearest train+knn runs; threshold
/// chosen on val by `rule`, each cut at `midpoint` (with the detector's fallbacks). Returns the
/// evaluation and a note when a fallback was taken.
pub fn stats_knn(
    ds: &Dataset,
    k: usize,
    rule: &ThresholdRule,
    midpoint: Midpoint,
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
    let (t, note) = choose_on_val(rule, midpoint, &s, &l);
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
    if !e.statistics_powers.is_empty() {
        let p: Vec<String> = e.statistics_powers.iter().map(|p| format!("{p:.3}")).collect();
        let _ = writeln!(s, "statistics power p (s_seq * s_stat^p), per member: {}", p.join(", "));
    }
    for (split, groups) in &e.groups {
        group_table(&mut s, &format!("{split} by group"), groups);
    }
    if let Some(b) = &e.breakdown {
        for (split, groups) in &b.groups {
            group_table(&mut s, &format!("{split} by {}", b.column), groups);
        }
    }
    for (split, by) in &e.instances {
        let _ = writeln!(s, "\n{split} by {INSTANCE_COLUMN}: metrics of each robot's runs at the same threshold");
        let _ = writeln!(
            s,
            "  {:<28}{:>8}{:>8}{:>8}{:>8}{:>6}{:>12}",
            "instance", "AUROC", "F1", "TPR", "FPR", "n", "TP/FP/TN/FN"
        );
        for (inst, m) in by {
            let au = m.auroc.map(|a| format!("{a:.3}")).unwrap_or_else(|| "-".into());
            let c = &m.confusion;
            let counts = format!("{}/{}/{}/{}", c.tp, c.fp, c.tn, c.fn_);
            let _ = writeln!(s, "  {inst:<28}{au:>8}{:>8.3}{:>8.3}{:>8.3}{:>6}{counts:>12}", m.f1, m.tpr, m.fpr, m.n);
        }
    }
    s
}

/// One per-group table of [`format_table`]: detected/anomalous and false positives/normal per group.
fn group_table(s: &mut String, title: &str, groups: &BTreeMap<String, GroupStats>) {
    use std::fmt::Write;
    let with_severity = groups.values().any(|g| g.max_severity.is_some());
    let _ = write!(s, "\n{title}: detected/anomalous, false positives/normal");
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

#[cfg(test)]
mod tests {
    use super::*;

    fn r(split: Split, a: Option<bool>, g: &str, s: f64) -> ScoredRun {
        ScoredRun {
            name: format!("{g}{s}"),
            split,
            anomalous: a,
            group: Some(g.into()),
            severity: None,
            score: s,
            columns: BTreeMap::new(),
        }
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

    /// A test run with manifest columns `instance`, `weather` and `group`.
    fn rc(a: bool, instance: &str, weather: &str, score: f64) -> ScoredRun {
        let columns: BTreeMap<String, String> = [("instance", instance), ("weather", weather), ("group", "g")]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        ScoredRun { columns, ..r(Split::Test, Some(a), if a { "tire" } else { "none" }, score) }
    }

    #[test]
    fn breakdown_by_any_column_and_per_instance_metrics() {
        // Threshold 2: instance 1 has 2 normal (one false alarm) and 2 anomalous (one missed);
        // instance 2 has 1 normal (quiet) and 1 anomalous (caught); one run has no weather.
        let mut runs = vec![
            rc(false, "1", "rain", 2.5),
            rc(false, "1", "dry", 1.0),
            rc(true, "1", "dry", 3.0),
            rc(true, "1", "rain", 1.5),
            rc(false, "2", "dry", 0.5),
            rc(true, "2", "", 4.0),
        ];
        runs.push(ScoredRun { anomalous: None, ..rc(false, "2", "dry", 9.0) });
        let e = evaluate_scores(runs, Some(2.0)).with_breakdown("weather");
        let b = e.breakdown.as_ref().unwrap();
        assert_eq!(b.column, "weather");
        let w = &b.groups["test"];
        assert_eq!(w.keys().collect::<Vec<_>>(), ["(none)", "dry", "rain"]);
        let counts = |g: &GroupStats| (g.n, g.anomalous, g.detected, g.false_positives);
        assert_eq!(counts(&w["dry"]), (3, 1, 1, 0), "the unlabelled dry run is not counted");
        assert_eq!(counts(&w["rain"]), (2, 1, 0, 1));
        assert_eq!(counts(&w[NO_VALUE]), (1, 1, 1, 0));
        let i = &e.instances["test"];
        let c1 = &i["1"].confusion;
        assert_eq!((c1.tp, c1.fp, c1.tn, c1.fn_), (1, 1, 1, 1));
        assert_eq!((i["1"].n, i["2"].n), (4, 2));
        assert_eq!((i["2"].tpr, i["2"].fpr, i["2"].auroc), (1.0, 0.0, Some(1.0)));
        // `label` and `split` are columns too.
        let by_label = group_stats_by(&e.runs, "label", 2.0);
        assert_eq!(by_label.keys().collect::<Vec<_>>(), ["anomalous", "normal"]);
        assert_eq!((by_label["normal"].n, by_label["normal"].false_positives), (3, 1));
        let json = serde_json::to_value(&e).unwrap();
        assert_eq!(json["breakdown"]["groups"]["test"]["rain"]["false_positives"], 1);
        assert_eq!(json["instances"]["test"]["1"]["fn"], 1);
        assert_eq!(json["runs"][0]["columns"]["weather"], "rain");
        let table = format_table(&e);
        assert!(table.contains("test by weather") && table.contains("test by instance"), "{table}");
        // Without an instance column there is no per-instance table, and no key in the JSON.
        let plain = evaluate_scores(vec![r(Split::Test, Some(true), "x", 3.0)], Some(2.0));
        assert!(plain.instances.is_empty() && serde_json::to_value(&plain).unwrap().get("instances").is_none());
        assert!(!format_table(&plain).contains("by instance"));
    }
}
