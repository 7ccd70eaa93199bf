//! The comparison page (`checkup compare`, and three of them beside `checkup experiment`'s
//! results): one channel of one run reconstructed by several models, each model's `s_f` and
//! verdict: the paper's Fig. 3, which shows why pre-training and fine-tuning help.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::html::{Cell, escape, figure, page, table};
use super::{ReportError, num, plots, write_page};

pub use super::types::{CompareReport, ModelTrace};

/// File name of the comparison page inside its folder.
pub const COMPARE_REPORT_FILE: &str = "compare.html";

/// The comparison page as HTML text.
pub fn render_compare_report(r: &CompareReport) -> Result<String, ReportError> {
    let mut b = String::new();
    let _ = writeln!(b, "<h1>Run {}: {} models</h1>", escape(&r.run), r.models.len());
    let about = r.about.as_deref().map(|a| format!("{} · ", escape(a))).unwrap_or_default();
    let _ = writeln!(b, "<p class=\"meta\">{about}channel {} · {}</p>", escape(&r.channel), escape(&r.why_channel));
    let rows: Vec<(bool, Vec<Cell>)> = r
        .models
        .iter()
        .map(|m| {
            let verdict = match m.anomalous {
                Some(true) => "ANOMALOUS",
                Some(false) => "normal",
                None => "no threshold",
            };
            let times = if m.threshold > 0.0 && m.s_sample.is_finite() {
                format!("{:.2}", m.s_sample / m.threshold)
            } else {
                "-".to_string()
            };
            (
                m.anomalous == Some(true),
                vec![
                    Cell::Text(m.model.clone()),
                    Cell::Num(num(m.s_f)),
                    Cell::Num(m.rank.to_string()),
                    Cell::Num(num(m.s_sample)),
                    Cell::Num(num(m.threshold)),
                    Cell::Num(times),
                    Cell::Text(verdict.to_string()),
                ],
            )
        })
        .collect();
    b.push_str("<h2>Scores</h2>\n");
    b.push_str(&table(
        &[
            "model",
            &format!("s_f of {}", r.channel),
            "rank of the channel",
            "s_sample",
            "threshold τ",
            "s_sample / τ",
            "verdict",
        ],
        &rows,
    ));
    b.push_str(
        "<p class=\"note\">A model that reconstructs normal runs well but not a defect shows its \
         defect as a gap between signal and reconstruction, and as a high s_f; a model that \
         reconstructs the defect too (it learnt it) hides it. Flagged runs highlighted.</p>\n",
    );
    b.push_str("<h2>Reconstructions</h2>\n");
    b.push_str(&figure(
        &plots::compare::compare_svg(r)?,
        &format!(
            "{}: the measured signal and each model's reconstruction (top), each model's per-step error ratio (bottom; gaps are steps without a score); s_f in the legend.",
            r.channel
        ),
    ));
    if let Some(t) = &r.trajectory {
        b.push_str("<h2>Trajectory</h2>\n");
        b.push_str(&super::trajectory_figure(t)?);
    }
    Ok(page(&format!("checkup: run {} under {} models", r.run, r.models.len()), &b))
}

/// Writes the comparison page to `dir/compare.html` and returns its path.
pub fn write_compare_report(dir: &Path, r: &CompareReport) -> Result<PathBuf, ReportError> {
    let html = render_compare_report(r)?;
    write_page(dir, COMPARE_REPORT_FILE, &html)
}
