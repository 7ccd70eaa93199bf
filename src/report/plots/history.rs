//! The score-over-time chart of one robot on the history page.

use plotters::prelude::*;

use super::super::ReportError;
use super::super::types::RobotHistory;
use super::{
    ANOMALOUS, Axis, BEST, HOLDOUT, Mark, Mesh, NORMAL, OTHER, REFERENCE, UNLABELLED, WIDE, chart, draw_lines, hline,
    render,
};
use crate::history::date::format_date;

const DAY: f64 = 86_400.0;

/// Scores over time (days), the threshold, the trend line and the flagged runs.
pub(crate) fn history_svg(h: &RobotHistory) -> Result<String, ReportError> {
    let days: Vec<f64> = h.points.iter().map(|p| p.started_unix / DAY).collect();
    let (lo, hi) = days.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &d| (a.min(d), b.max(d)));
    let pad = ((hi - lo) * 0.03).max(1.0);
    let x = Axis::linear(lo - pad, hi + pad);
    let mut values: Vec<f64> = h.points.iter().map(|p| p.score).collect();
    values.extend(h.threshold);
    values.push(0.0);
    let y = Axis::auto(values, f64::INFINITY, true);
    let mut legend =
        vec![(Mark::Dot(NORMAL), "normal run".to_string()), (Mark::Dot(ANOMALOUS), "anomalous run".to_string())];
    if let Some(t) = h.threshold {
        legend.push((Mark::Dashed(REFERENCE), format!("threshold {}", super::fmt_score(t))));
    }
    if h.trend_line.is_some() {
        legend.push((Mark::Line(BEST, 2), "trend (Theil–Sen, recent runs)".to_string()));
    }
    if h.points.iter().any(|p| p.flagged) {
        legend.push((Mark::Ring(HOLDOUT), "flagged rising".to_string()));
    }
    let x_fmt = |v: &f64| format_date(*v * DAY);
    let title = format!("Robot {}: score per run", h.robot);
    render("history", WIDE, 320, &title, &legend, |body| {
        let mesh = Mesh {
            x_fmt: &x_fmt,
            x_desc: Some("run start (UTC)"),
            y_desc: Some("score"),
            ..Mesh::ticks((52, 80), 8, 6)
        };
        let mut ch = chart(body, &x, &y, &mesh)?;
        let line: Vec<Option<(f64, f64)>> = days.iter().zip(&h.points).map(|(&d, p)| Some((d, p.score))).collect();
        draw_lines(&mut ch, &super::segments(&line), OTHER, 1)?;
        if let Some(t) = h.threshold {
            hline(&mut ch, t, &x, REFERENCE, 2)?;
        }
        if let Some(((x0, y0), (x1, y1))) = h.trend_line {
            ch.draw_series(std::iter::once(PathElement::new(
                vec![(x0 / DAY, y0), (x1 / DAY, y1)],
                BEST.stroke_width(2),
            )))?;
        }
        for (&d, p) in days.iter().zip(&h.points) {
            let c = match p.anomalous {
                Some(true) => ANOMALOUS,
                Some(false) => NORMAL,
                None => UNLABELLED,
            };
            ch.draw_series(std::iter::once(Circle::new((d, p.score), 4, c.filled())))?;
            if p.flagged {
                ch.draw_series(std::iter::once(Circle::new((d, p.score), 7, HOLDOUT.stroke_width(2))))?;
            }
        }
        Ok(())
    })
}
