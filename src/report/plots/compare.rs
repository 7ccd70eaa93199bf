//! One channel of one run under several models (the paper's Fig. 3): the signal and each
//! model's reconstruction above, each model's per-step error ratio below, `s_f` in the legend.

use super::super::ReportError;
use super::super::types::CompareReport;
use super::{
    Axis, LOG_SPAN, MAX_BUCKETS, Mark, Mesh, REFERENCE, SIGNAL, WIDE, chart, decimate, draw_lines, fmt_score, hline,
    render, segments,
};
use plotters::style::RGBColor;

/// Colours of the models' reconstructions, in model order (the signal keeps its blue).
const MODEL_COLORS: [RGBColor; 6] = [
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

/// The colour of model `i`.
pub(crate) fn model_color(i: usize) -> RGBColor {
    MODEL_COLORS[i % MODEL_COLORS.len()]
}

/// Signal and reconstructions of the compared channel, error ratios below.
pub(crate) fn compare_svg(r: &CompareReport) -> Result<String, ReportError> {
    let n = r.time_s.len();
    let bad = |what: String| ReportError::Trace { channel: r.channel.clone(), what };
    if r.signal.len() != n {
        return Err(bad(format!("signal has {} steps but time_s has {n}", r.signal.len())));
    }
    for m in &r.models {
        if m.recon.len() != n || m.ratio.len() != n {
            return Err(bad(format!(
                "model {}: {} reconstruction and {} ratio steps but time_s has {n}",
                m.model,
                m.recon.len(),
                m.ratio.len()
            )));
        }
    }
    let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    let signal = f64s(&r.signal);
    let recons: Vec<Vec<f64>> = r.models.iter().map(|m| f64s(&m.recon)).collect();
    let ratios: Vec<Vec<f64>> = r.models.iter().map(|m| f64s(&m.ratio)).collect();
    let x = Axis::auto(r.time_s.iter().copied(), f64::INFINITY, false);
    let y = Axis::auto(signal.iter().chain(recons.iter().flatten()).copied(), f64::INFINITY, false);
    let yr = Axis::auto(
        ratios.iter().flatten().map(|&v| if v.is_finite() { v.max(0.01) } else { v }).chain([1.0]),
        LOG_SPAN,
        true,
    );
    let unit = r.unit.as_deref().filter(|u| !u.is_empty());
    let short = if r.channel.chars().count() <= 28 { r.channel.as_str() } else { "value" };
    let y_desc = match unit {
        Some(u) => format!("{short} [{u}]"),
        None => short.to_string(),
    };
    let mut legend = vec![(Mark::Line(SIGNAL, 3), "signal".to_string())];
    for (i, m) in r.models.iter().enumerate() {
        legend.push((Mark::Line(model_color(i), 2), format!("{} (s_f = {})", m.model, fmt_score(m.s_f))));
    }
    legend.push((Mark::Dashed(REFERENCE), "r = 1 (error as expected)".to_string()));
    let title = format!("{}: signal and each model's reconstruction", r.channel);
    let (upper_h, lower_h) = (280, 190);
    render("compare", WIDE, upper_h + lower_h, &title, &legend, |body| {
        let (upper, lower) = body.split_vertically(upper_h);
        let no_labels = |_: &f64| String::new();
        let mesh = Mesh { x_fmt: &no_labels, y_desc: Some(y_desc.as_str()), ..Mesh::ticks((8, 92), 12, 6) };
        let mut c1 = chart(&upper, &x, &y, &mesh)?;
        draw_lines(&mut c1, &segments(&decimate(&r.time_s, &signal, MAX_BUCKETS)), SIGNAL, 3)?;
        for (i, rec) in recons.iter().enumerate() {
            draw_lines(&mut c1, &segments(&decimate(&r.time_s, rec, MAX_BUCKETS)), model_color(i), 2)?;
        }
        let y_desc = if yr.is_log() { "ratio r (log)" } else { "ratio r" };
        let mesh = Mesh { x_desc: Some("time [s]"), y_desc: Some(y_desc), ..Mesh::ticks((48, 92), 12, 5) };
        let mut c2 = chart(&lower, &x, &yr, &mesh)?;
        for (i, rat) in ratios.iter().enumerate() {
            let segs: Vec<Vec<(f64, f64)>> = segments(&decimate(&r.time_s, rat, MAX_BUCKETS))
                .into_iter()
                .map(|s| s.into_iter().map(|(t, v)| (t, yr.clamp(v))).collect())
                .collect();
            draw_lines(&mut c2, &segs, model_color(i), 1)?;
        }
        hline(&mut c2, 1.0, &x, REFERENCE, 1)?;
        Ok(())
    })
}
