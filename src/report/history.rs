//! The fleet history page (`checkup history DB --report DIR`): per robot, its scores over time
//! with the threshold, the trend over the recent runs, the runs at which the robot was flagged
//! "rising", and the channels that drive the rise.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::html::{Cell, escape, figure, page, table};
use super::{ReportError, num, plots, write_page};

/// File name of the history report inside its folder.
pub const HISTORY_REPORT_FILE: &str = "history_report.html";

pub use super::types::{Driver, HistoryPoint, HistoryReport, RobotHistory};

/// The history page as HTML text.
pub fn render_history_report(r: &HistoryReport) -> Result<String, ReportError> {
    let mut b = String::new();
    let _ = writeln!(b, "<h1>Fleet history</h1>");
    let _ = writeln!(b, "<p class=\"meta\">{} · {} robots</p>", escape(&r.source), r.robots.len());
    let _ = writeln!(b, "<p class=\"note\">{}</p>", escape(&r.method));
    let rows: Vec<(bool, Vec<Cell>)> = r
        .robots
        .iter()
        .map(|h| {
            let anomalous = h.points.iter().filter(|p| p.anomalous == Some(true)).count();
            let first_flag = h.points.iter().position(|p| p.flagged).map(|i| (i + 1).to_string()).unwrap_or("-".into());
            let last = h.points.last().map(|p| num(p.score)).unwrap_or_default();
            (
                h.status != "stable" && h.status != "too few runs",
                vec![
                    Cell::Text(h.robot.clone()),
                    Cell::Text(h.status.clone()),
                    Cell::Num(h.points.len().to_string()),
                    Cell::Num(anomalous.to_string()),
                    Cell::Num(first_flag),
                    Cell::Num(last),
                    Cell::Text(h.drivers.iter().take(3).map(|d| d.channel.clone()).collect::<Vec<_>>().join(", ")),
                ],
            )
        })
        .collect();
    b.push_str(&table(
        &["robot", "status", "runs", "anomalous", "first flagged (run)", "latest score", "rising channels"],
        &rows,
    ));
    for h in &r.robots {
        let _ = writeln!(b, "<h2>Robot {} — {}</h2>", escape(&h.robot), escape(&h.status));
        let _ = writeln!(b, "<p class=\"note\">{}</p>", escape(&h.trend_text));
        b.push_str(&figure(
            &plots::history::history_svg(h)?,
            &format!(
                "Robot {}: score of every run over time, the threshold dashed, the Theil–Sen trend over the recent runs; ringed runs were flagged rising at the time.",
                h.robot
            ),
        ));
        if !h.drivers.is_empty() {
            let rows: Vec<(bool, Vec<Cell>)> = h
                .drivers
                .iter()
                .map(|d| {
                    (
                        false,
                        vec![
                            Cell::Text(d.channel.clone()),
                            Cell::Text(d.subsystem.clone()),
                            Cell::Num(format!("{:+.4}", d.slope_per_day)),
                            Cell::Num(format!("{:.2e}", d.p_rising)),
                        ],
                    )
                })
                .collect();
            b.push_str("<p>Channels driving the rise:</p>\n");
            b.push_str(&table(&["channel", "subsystem", "slope per day", "p (rising)"], &rows));
        }
    }
    Ok(page("checkup: fleet history", &b))
}

/// Writes the history page to `dir/history_report.html` and returns its path.
pub fn write_history_report(dir: &Path, r: &HistoryReport) -> Result<PathBuf, ReportError> {
    let html = render_history_report(r)?;
    write_page(dir, HISTORY_REPORT_FILE, &html)
}
