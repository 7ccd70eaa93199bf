//! The run's motion over time (the paper's Fig. 2): position along the path above, speed below,
//! on one time axis, normal reference runs in grey behind the run.

use plotters::prelude::*;

use super::super::ReportError;
use super::super::types::{Motion, TrajectoryPlot};
use super::{ANOMALOUS, Axis, MAX_BUCKETS, Mark, Mesh, NORMAL, WIDE, chart, decimate, draw_lines, render, segments};

/// Grey of the reference runs: light enough to stay behind the run.
const GREY: RGBColor = RGBColor(185, 185, 185);

fn lines(t: &[f64], y: &[f64]) -> Vec<Vec<(f64, f64)>> {
    segments(&decimate(t, y, MAX_BUCKETS))
}

/// Position and speed of `p.run` over time, its references in grey behind it.
pub(crate) fn trajectory_svg(p: &TrajectoryPlot) -> Result<String, ReportError> {
    for m in std::iter::once(&p.run).chain(&p.references) {
        let n = m.time_s.len();
        if m.position_m.len() != n || m.speed_mps.len() != n {
            return Err(ReportError::Trace {
                channel: "trajectory".into(),
                what: format!(
                    "run {}: {} positions and {} speeds for {n} time steps",
                    m.run,
                    m.position_m.len(),
                    m.speed_mps.len()
                ),
            });
        }
    }
    let all = || std::iter::once(&p.run).chain(&p.references);
    let x = Axis::auto(all().flat_map(|m| m.time_s.iter().copied()), f64::INFINITY, false);
    let yp = Axis::auto(all().flat_map(|m| m.position_m.iter().copied()), f64::INFINITY, true);
    let yv = Axis::auto(all().flat_map(|m| m.speed_mps.iter().copied()), f64::INFINITY, true);
    let color = if p.anomalous == Some(true) { ANOMALOUS } else { NORMAL };
    let word = match p.anomalous {
        Some(true) => " (anomalous)",
        Some(false) => " (normal)",
        None => "",
    };
    let mut legend = vec![(Mark::Line(color, 3), format!("run {}{word}", p.run.run))];
    if !p.references.is_empty() {
        legend.push((Mark::Line(GREY, 2), format!("{} normal reference run(s)", p.references.len())));
    }
    let title = format!("Trajectory of run {}: position and speed over time", p.run.run);
    let (upper_h, lower_h) = (230, 210);
    render("trajectory", WIDE, upper_h + lower_h, &title, &legend, |body| {
        let (upper, lower) = body.split_vertically(upper_h);
        let no_labels = |_: &f64| String::new();
        let mesh = Mesh { x_fmt: &no_labels, y_desc: Some("position [m]"), ..Mesh::ticks((8, 92), 12, 6) };
        let mut c1 = chart(&upper, &x, &yp, &mesh)?;
        let draw = |c: &mut super::Chart<'_, '_>, f: &dyn Fn(&Motion) -> &[f64]| -> super::DrawResult {
            for r in &p.references {
                draw_lines(c, &lines(&r.time_s, f(r)), GREY, 1)?;
            }
            draw_lines(c, &lines(&p.run.time_s, f(&p.run)), color, 2)
        };
        draw(&mut c1, &|m| &m.position_m)?;
        let mesh = Mesh { x_desc: Some("time [s]"), y_desc: Some("speed [m/s]"), ..Mesh::ticks((48, 92), 12, 5) };
        let mut c2 = chart(&lower, &x, &yv, &mesh)?;
        draw(&mut c2, &|m| &m.speed_mps)?;
        Ok(())
    })
}
