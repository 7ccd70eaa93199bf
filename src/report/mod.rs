//! Reports for people: self-contained HTML pages with inline SVG charts that show *where* a run
//! went wrong (after `checkup score`), how the scores of normal and anomalous runs are spread
//! (after `evaluate` / `experiment`), and how training went (after `train`).
//!
//! The module takes its own plain input types ([`RunReport`], [`EvalReport`],
//! [`TrainingCurve`]) so that it depends on no model code; the CLI fills them. Every file is
//! written atomically, and the same input gives the same bytes (no timestamps, no randomness).
//!
//! The charts follow the paper: Fig. 3 (signal against reconstruction, `s_f` in the legend)
//! and Fig. 4 (score distribution grouped by recording condition, with the threshold).

mod axis;
pub mod build;
mod compare;
mod history;
mod html;
mod losses;
mod plots;
mod types;

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use crate::fsutil::write_bytes_atomic;

pub use compare::{COMPARE_REPORT_FILE, CompareReport, ModelTrace, render_compare_report, write_compare_report};
pub use history::{
    Driver, HISTORY_REPORT_FILE, HistoryPoint, HistoryReport, RobotHistory, render_history_report, write_history_report,
};
use html::{Cell, escape, figure, page, table};
pub use losses::{LOSSES_HEADER, read_losses_csv, write_losses_csv};
pub use types::{
    ChannelScore, ChannelTrace, EpochRecord, EvalReport, ExpectedErrorSource, GroupRow, InstanceRow, MetricRow, Motion,
    NO_GROUP, RunReport, ScoreSettings, ScoredRun, TrainingCurve, TrajectoryPlot,
};

/// File name of the run report inside its folder.
pub const RUN_REPORT_FILE: &str = "report.html";
/// File name of the evaluation report inside its folder.
pub const EVAL_REPORT_FILE: &str = "eval_report.html";
/// File name of the training report inside its folder.
pub const TRAINING_REPORT_FILE: &str = "training_report.html";

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("drawing the {plot} plot: {message}")]
    Plot { plot: String, message: String },
    #[error("trace of channel {channel:?}: {what}")]
    Trace { channel: String, what: String },
    #[error("run {run:?}: top channel index {index} is out of range ({n} channels)")]
    TopIndex { run: String, index: usize, n: usize },
    #[error("{}: line {line}: {message}", .path.display())]
    Csv { path: PathBuf, line: u64, message: String },
}

fn num(v: f64) -> String {
    if v.is_finite() && (v == 0.0 || (1e-3..1e5).contains(&v.abs())) {
        format!("{v:.4}")
    } else if v.is_finite() {
        format!("{v:.3e}")
    } else {
        format!("{v}")
    }
}

/// Writes `html` as `dir/name`, creating `dir` first.
fn write_page(dir: &Path, name: &str, html: &str) -> Result<PathBuf, ReportError> {
    fs::create_dir_all(dir).map_err(|source| ReportError::Io { path: dir.to_path_buf(), source })?;
    let path = dir.join(name);
    write_bytes_atomic(&path, html.as_bytes()).map_err(|source| ReportError::Io { path: path.clone(), source })?;
    Ok(path)
}

/// The run report as HTML text (what [`write_run_report`] writes).
pub fn render_run_report(r: &RunReport) -> Result<String, ReportError> {
    let n = r.channels.len();
    if let Some(&index) = r.top.iter().find(|&&i| i >= n) {
        return Err(ReportError::TopIndex { run: r.run.clone(), index, n });
    }
    let mut b = String::new();
    let _ = writeln!(b, "<h1>Run {}</h1>", escape(&r.run));
    let _ = writeln!(
        b,
        "<p class=\"meta\">model {} · {} channels · {} shown over time</p>",
        escape(&r.model),
        n,
        r.traces.len()
    );
    let (class, word) = if r.anomalous { ("anomalous", "ANOMALOUS") } else { ("normal", "normal") };
    let cmp = if r.s_sample > r.threshold {
        "&gt;"
    } else if r.s_sample <= r.threshold {
        "≤"
    } else {
        "vs"
    };
    let times = if r.threshold > 0.0 && r.s_sample.is_finite() {
        format!(" ({:.2} × τ)", r.s_sample / r.threshold)
    } else {
        String::new()
    };
    let _ = writeln!(
        b,
        "<p><span class=\"verdict {class}\">{word}</span><span class=\"score\">s_sample = {} {cmp} threshold τ = {}{times}</span></p>",
        num(r.s_sample),
        num(r.threshold)
    );
    b.push_str(&score_note(&r.scoring, n));
    b.push_str("<h2>Top channels</h2>\n");
    // The calibrated evidence z_f and the statistics evidence u_f are what the ranking uses;
    // their columns appear when the top channels have them.
    let has = |f: fn(&ChannelScore) -> Option<f64>| r.top.iter().any(|&i| r.channels.get(i).and_then(f).is_some());
    let (with_z, with_u) = (has(|c| c.evidence), has(|c| c.statistics));
    let opt = |v: Option<f64>| Cell::Num(v.map_or_else(|| "-".to_string(), num));
    let rows: Vec<(bool, Vec<Cell>)> = r
        .top
        .iter()
        .enumerate()
        .filter_map(|(rank, &i)| {
            let c = r.channels.get(i)?;
            let mut cells = vec![
                Cell::Num((rank + 1).to_string()),
                Cell::Text(c.name.clone()),
                Cell::Text(c.subsystem.clone()),
                Cell::Num(num(c.score)),
            ];
            if with_z {
                cells.push(opt(c.evidence));
            }
            if with_u {
                cells.push(opt(c.statistics));
            }
            Some((false, cells))
        })
        .collect();
    let mut head = vec!["rank", "channel", "subsystem", "s_f"];
    if with_z {
        head.push("z_f");
    }
    if with_u {
        head.push("u_f");
    }
    b.push_str(&table(&head, &rows));
    b.push_str("<h2>All channels</h2>\n");
    b.push_str(&figure(
        &plots::channel_scores_svg(r)?,
        "Feature scores s_f of all channels, highest first; red bars are the top channels of the table above.",
    ));
    if !r.traces.is_empty() {
        b.push_str("<h2>Channels over time</h2>\n");
    }
    for t in &r.traces {
        b.push_str(&figure(
            &plots::trace_svg(t)?,
            &format!(
                "{}: measured signal and its reconstruction (top), per-step error ratio (bottom; gaps are steps without a score). s_f = {}.",
                t.name,
                num(t.s_f)
            ),
        ));
    }
    if let Some(t) = &r.trajectory {
        b.push_str("<h2>Trajectory</h2>\n");
        b.push_str(&trajectory_figure(t)?);
    }
    Ok(page(&format!("checkup: run {} ({word})", r.run), &b))
}

/// The trajectory chart with its caption.
fn trajectory_figure(t: &TrajectoryPlot) -> Result<String, ReportError> {
    let refs = if t.references.is_empty() {
        String::new()
    } else {
        format!(" {} normal reference run(s) in grey behind it.", t.references.len())
    };
    Ok(figure(
        &plots::trajectory::trajectory_svg(t)?,
        &format!(
            "Position along the path ({}) and speed ({}) of the run over time.{refs}",
            t.position_source, t.speed_source
        ),
    ))
}

/// The paragraph that says how the run's scores were computed, from the settings used.
fn score_note(s: &ScoreSettings, n_channels: usize) -> String {
    let raw = score_note_raw(s, n_channels);
    if !s.calibrated {
        return raw;
    }
    let n = s.top_channels.min(n_channels);
    let (score, ranking) = if s.statistics {
        (
            format!(
                "the mean of the {n} largest z_f times the whole-run statistics score s_stat to a power p \
                 (s_stat: the mean of the {n} largest deviations of the run's per-channel mean, spread, \
                 minimum, maximum and roughness from the normal runs', each in units of its normal spread)"
            ),
            "by their share in both, ln max(z_f, 1) + p · ln max(u_f, 1), with u_f the channel's largest \
             whole-run statistics deviation",
        )
    } else {
        (format!("the mean of the {n} largest z_f instead"), "by z_f")
    };
    format!(
        "{raw}<p class=\"note\">Calibrated: each channel's s_f is compared with its median m_f over the \
         normal reference runs, z_f = |ln s_f − m_f| (a channel far above or far below its normal level \
         counts); the run score is {score}, and the top channels are ranked {ranking}.</p>\n"
    )
}

fn score_note_raw(s: &ScoreSettings, n_channels: usize) -> String {
    let (steps, sample) = (s.steps_phrase(), s.sample_phrase(n_channels));
    match s.expected_error {
        ExpectedErrorSource::Knn => format!(
            "<p class=\"note\">Each channel's score s_f is its mean error ratio r = e_rec / e_exp \
             (actual reconstruction error over the error expected from similar normal runs) over \
             {steps}; s_sample is {sample}. r ≈ 1 is normal.</p>\n"
        ),
        ExpectedErrorSource::Channel => format!(
            "<p class=\"note\">Each channel's score s_f is its mean error ratio r = e_rec / e_exp \
             (actual reconstruction error over the channel's mean error on the normal reference \
             runs, e_exp the same at every step) over {steps}; s_sample is {sample}. r ≈ 1 is \
             normal.</p>\n"
        ),
        ExpectedErrorSource::None => format!(
            "<p class=\"note\">Each channel's score s_f is its mean squared reconstruction error \
             r = e_rec (standardised units; scored without the KNN, e_exp = 1) over {steps}; \
             s_sample is {sample}.</p>\n"
        ),
    }
}

/// Writes the report of one scored run to `dir/report.html` and returns its path.
pub fn write_run_report(dir: &Path, r: &RunReport) -> Result<PathBuf, ReportError> {
    let html = render_run_report(r)?;
    write_page(dir, RUN_REPORT_FILE, &html)
}

/// The evaluation report as HTML text (what [`write_eval_report`] writes).
pub fn render_eval_report(r: &EvalReport) -> Result<String, ReportError> {
    let count = |l: Option<bool>| r.runs.iter().filter(|s| s.anomalous == l).count();
    let non_finite = r.runs.iter().filter(|s| !s.score.is_finite()).count();
    let mut b = String::new();
    let _ = writeln!(b, "<h1>{}</h1>", escape(&r.title));
    let _ = writeln!(
        b,
        "<p class=\"meta\">split {} · {} runs: {} anomalous, {} normal, {} unlabelled · threshold τ = {}</p>",
        escape(&r.split),
        r.runs.len(),
        count(Some(true)),
        count(Some(false)),
        count(None),
        num(r.threshold)
    );
    // Metrics and ROC side by side: the table is narrow, the ROC square.
    b.push_str("<div class=\"row\">\n<div>\n<h2>Metrics</h2>\n");
    let rows: Vec<(bool, Vec<Cell>)> =
        r.metrics.iter().map(|m| (false, vec![Cell::Text(m.name.clone()), Cell::Num(m.value.clone())])).collect();
    b.push_str(&table(&["metric", "value"], &rows));
    b.push_str("</div>\n<div class=\"narrow\">\n<h2>ROC</h2>\n");
    let auroc = r.auroc.map_or_else(|| "n/a".to_string(), |a| format!("{a:.3}"));
    b.push_str(&figure(
        &plots::roc_svg(r)?,
        &format!("ROC of the labelled runs, AUROC = {auroc}; the dot is the operating point of the threshold."),
    ));
    b.push_str("</div>\n</div>\n<h2>Score distribution</h2>\n");
    let mut cap = match r.group_by.as_deref() {
        Some(c) => format!(
            "Anomaly score of every run, one row per value of the manifest column `{}`; a run is \
             flagged anomalous when its score is above the dashed threshold.",
            escape(c)
        ),
        None => String::from(
            "Anomaly score of every run, one row per group of runs recorded under similar conditions; \
             a run is flagged anomalous when its score is above the dashed threshold.",
        ),
    };
    if non_finite > 0 {
        let _ = write!(cap, " {non_finite} run(s) with a non-finite score are not drawn.");
    }
    b.push_str(&figure(&plots::score_distribution_svg(r)?, &cap));
    b.push_str(&group_section(r));
    b.push_str(&instance_section(r));
    b.push_str("<h2>Runs</h2>\n<p class=\"note\">Highest score first; misclassified runs highlighted.</p>\n");
    let mut order: Vec<usize> = (0..r.runs.len()).collect();
    let key = |i: usize| {
        let s = r.runs[i].score;
        if s.is_nan() { f64::NEG_INFINITY } else { s }
    };
    order.sort_by(|&a, &b| key(b).total_cmp(&key(a)).then(a.cmp(&b)));
    let rows: Vec<(bool, Vec<Cell>)> = order
        .iter()
        .map(|&i| {
            let s = &r.runs[i];
            let predicted = s.score > r.threshold;
            let label = match s.anomalous {
                Some(true) => "anomalous",
                Some(false) => "normal",
                None => "",
            };
            let wrong = s.anomalous.is_some_and(|l| l != predicted) && s.score.is_finite();
            (
                wrong,
                vec![
                    Cell::Text(s.name.clone()),
                    Cell::Text(s.group.clone().unwrap_or_default()),
                    Cell::Text(label.to_string()),
                    Cell::Num(num(s.score)),
                    Cell::Text(if predicted { "anomalous" } else { "normal" }.to_string()),
                ],
            )
        })
        .collect();
    b.push_str(&table(&["run", "group", "label", "score", "predicted"], &rows));
    Ok(page(&r.title, &b))
}

/// The evaluation report's table of detections and false alarms per group (empty without
/// labelled runs).
fn group_section(r: &EvalReport) -> String {
    let groups = r.group_rows();
    if groups.is_empty() {
        return String::new();
    }
    let by = r.group_by.as_deref().map(|c| format!(" by {}", escape(c))).unwrap_or_default();
    let mut b = format!(
        "<h2>Detections and false alarms{by}</h2>\n<p class=\"note\">Labelled runs of each group at \
         τ = {}; groups with a missed defect or a false alarm highlighted.</p>\n",
        num(r.threshold)
    );
    let frac = |k: usize, n: usize| if n == 0 { "-".to_string() } else { format!("{k} / {n}") };
    let rows: Vec<(bool, Vec<Cell>)> = groups
        .iter()
        .map(|g| {
            let normal = g.runs - g.anomalous;
            (
                g.detected < g.anomalous || g.false_alarms > 0,
                vec![
                    Cell::Text(g.name.clone()),
                    Cell::Num(g.runs.to_string()),
                    Cell::Num(frac(g.detected, g.anomalous)),
                    Cell::Num(frac(g.false_alarms, normal)),
                ],
            )
        })
        .collect();
    let head = r.group_by.as_deref().unwrap_or("group");
    b.push_str(&table(&[head, "runs", "detected / anomalous", "false alarms / normal"], &rows));
    b
}

/// The evaluation report's per-instance metrics table (empty without instances).
fn instance_section(r: &EvalReport) -> String {
    if r.instance_table.is_empty() {
        return String::new();
    }
    let mut b = format!(
        "<h2>Per robot instance</h2>\n<p class=\"note\">The metrics of each instance's labelled runs at \
         the same threshold τ = {}: an instance whose false-positive rate stands out is one the model \
         does not generalise to.</p>\n",
        num(r.threshold)
    );
    let rate = |v: f64| format!("{v:.3}");
    let rows: Vec<(bool, Vec<Cell>)> = r
        .instance_table
        .iter()
        .map(|i| {
            let m = &i.metrics;
            let c = &m.confusion;
            (
                c.fp + c.fn_ > 0,
                vec![
                    Cell::Text(i.instance.clone()),
                    Cell::Num(m.n.to_string()),
                    Cell::Num(m.auroc.map_or_else(|| "n/a".into(), rate)),
                    Cell::Num(rate(m.f1)),
                    Cell::Num(rate(m.tpr)),
                    Cell::Num(rate(m.fpr)),
                    Cell::Num(format!("{} / {} / {} / {}", c.tp, c.fp, c.tn, c.fn_)),
                ],
            )
        })
        .collect();
    b.push_str(&table(&["instance", "runs", "AUROC", "F1", "TPR", "FPR", "TP / FP / TN / FN"], &rows));
    b
}

/// Writes the evaluation report to `dir/eval_report.html` and returns its path.
pub fn write_eval_report(dir: &Path, r: &EvalReport) -> Result<PathBuf, ReportError> {
    let html = render_eval_report(r)?;
    write_page(dir, EVAL_REPORT_FILE, &html)
}

/// The training report as HTML text (what [`write_training_report`] writes).
pub fn render_training_report(c: &TrainingCurve) -> Result<String, ReportError> {
    let mut b = String::from("<h1>Training</h1>\n");
    let total: f64 = c.epochs.iter().map(|e| e.seconds).filter(|s| s.is_finite()).sum();
    let best = c.best_epoch.and_then(|k| c.epochs.iter().find(|e| e.epoch == k));
    let _ = write!(b, "<p class=\"meta\">{} epochs · {:.1} s in all", c.epochs.len(), total);
    match (c.best_epoch, best) {
        (Some(k), Some(e)) => {
            let _ = write!(b, " · best epoch {k}: train loss {}", num(e.train_loss));
            if let Some(h) = e.holdout_loss {
                let _ = write!(b, ", hold-out loss {}", num(h));
            }
            if let Some(a) = e.val_auroc {
                let _ = write!(b, ", validation AUROC {a:.3}");
            }
        }
        (Some(k), None) => {
            let _ = write!(b, " · best epoch {k} (not in the record)");
        }
        _ => {}
    }
    b.push_str("</p>\n<h2>Losses</h2>\n");
    b.push_str(&figure(
        &plots::training_loss_svg(c)?,
        "Loss per epoch: the optimised loss (reconstruction + weighted KL), its two terms, and the hold-out loss when there is one; the dashed line marks the epoch whose weights were kept.",
    ));
    if let Some(svg) = plots::training_auroc_svg(c) {
        b.push_str("<h2>Validation AUROC</h2>\n");
        b.push_str(&figure(&svg?, "AUROC on the validation split per epoch; 0.5 is chance."));
    }
    b.push_str("<h2>Epochs</h2>\n");
    let opt = |v: Option<f64>| v.map(num).unwrap_or_default();
    let rows: Vec<(bool, Vec<Cell>)> = c
        .epochs
        .iter()
        .map(|e| {
            (
                Some(e.epoch) == c.best_epoch,
                vec![
                    Cell::Num(e.epoch.to_string()),
                    Cell::Num(num(e.train_loss)),
                    Cell::Num(num(e.train_recon)),
                    Cell::Num(num(e.train_kl)),
                    Cell::Num(opt(e.holdout_loss)),
                    Cell::Num(opt(e.val_auroc)),
                    Cell::Num(format!("{:.2}", e.seconds)),
                ],
            )
        })
        .collect();
    b.push_str(&table(&["epoch", "train loss", "recon", "KL", "hold-out", "val AUROC", "seconds"], &rows));
    Ok(page("checkup: training", &b))
}

/// Writes the training report to `dir/training_report.html` and returns its path.
pub fn write_training_report(dir: &Path, c: &TrainingCurve) -> Result<PathBuf, ReportError> {
    let html = render_training_report(c)?;
    write_page(dir, TRAINING_REPORT_FILE, &html)
}
