//! The report's charts, each drawn with plotters' SVG backend into a `String` that the HTML
//! embeds inline (no image files, no network, no script).
//!
//! Every chart has a header band with its title and a legend drawn by hand above the plotting
//! area, so the legend never hides data. Text sizes are given in plotters units, which the SVG
//! backend divides by 1.24: 15 here is about 12 px in the browser.

pub(crate) mod compare;
pub(crate) mod history;
pub(crate) mod trajectory;

use std::borrow::Cow;
use std::error::Error;

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::ReportError;
use super::axis::{Axis, LOG_SPAN, fmt_tick};
use super::html::xml_safe;
use super::types::{ChannelTrace, EvalReport, NO_GROUP, RunReport, TrainingCurve};

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;
type DrawResult = Result<(), Box<dyn Error>>;

const FONT: &str = "sans-serif";
const TITLE_SIZE: f64 = 19.0;
const LABEL_SIZE: f64 = 15.0;
const DESC_SIZE: f64 = 16.0;
const LEGEND_SIZE: f64 = 15.0;
/// Browser pixels per character of [`LABEL_SIZE`] text, a little above a typical sans-serif
/// average so that estimated label areas are never too narrow.
const CHAR_PX: f64 = 6.6;

/// Width of the wide charts: fits a laptop screen beside nothing else, and A4 when printed.
pub(crate) const WIDE: u32 = 960;
/// Traces longer than this many buckets are reduced to each bucket's min and max, so a long
/// run (an hour at 100 Hz is 360 000 steps) still gives a small SVG that looks the same.
pub(crate) const MAX_BUCKETS: usize = 1200;

const TOP: RGBColor = RGBColor(214, 39, 40);
const OTHER: RGBColor = RGBColor(150, 168, 196);
const SIGNAL: RGBColor = RGBColor(31, 119, 180);
const RECON: RGBColor = RGBColor(255, 127, 14);
const RATIO: RGBColor = RGBColor(214, 39, 40);
const NORMAL: RGBColor = RGBColor(31, 119, 180);
const ANOMALOUS: RGBColor = RGBColor(214, 39, 40);
const UNLABELLED: RGBColor = RGBColor(127, 127, 127);
const REFERENCE: RGBColor = RGBColor(60, 60, 60);
const BEST: RGBColor = RGBColor(44, 160, 44);
const GRID_BOLD: RGBColor = RGBColor(215, 215, 215);
const GRID_LIGHT: RGBColor = RGBColor(240, 240, 240);
const TRAIN_RECON: RGBColor = RGBColor(120, 170, 210);
const KL: RGBColor = RGBColor(148, 103, 189);
const HOLDOUT: RGBColor = RGBColor(255, 127, 14);

/// How a legend entry is drawn.
#[derive(Clone, Copy)]
enum Mark {
    Line(RGBColor, u32),
    Dashed(RGBColor),
    Square(RGBColor),
    Area(RGBColor),
    Dot(RGBColor),
    Triangle(RGBColor),
    Ring(RGBColor),
}

fn plot_err(plot: &str) -> impl FnOnce(Box<dyn Error>) -> ReportError + '_ {
    move |e| ReportError::Plot { plot: plot.to_string(), message: e.to_string() }
}

/// Draws one chart of `width` pixels and returns its SVG text: a header band with `title` and
/// `legend`, and below it a body `body_height` pixels high that `draw` fills.
///
/// Names in the text (channels, subsystems, units, groups, runs) come from files we did not
/// write; plotters escapes markup in them but passes control characters, which XML 1.0 does
/// not allow: [`xml_safe`] replaces them in the finished SVG, by the rule the HTML's escaping
/// follows.
fn render(
    plot: &str,
    width: u32,
    body_height: u32,
    title: &str,
    legend: &[(Mark, String)],
    draw: impl FnOnce(&Area<'_>) -> DrawResult,
) -> Result<String, ReportError> {
    let head = header_height(legend, width);
    let mut buf = String::new();
    {
        let root = SVGBackend::with_string(&mut buf, (width, head + body_height)).into_drawing_area();
        let run = || -> DrawResult {
            root.fill(&WHITE)?;
            let (top, body) = root.split_vertically(head);
            draw_header(&top, title, legend)?;
            draw(&body)?;
            root.present()?;
            Ok(())
        };
        run().map_err(plot_err(plot))?;
    }
    if let Cow::Owned(clean) = xml_safe(&buf) {
        return Ok(clean);
    }
    Ok(buf)
}

fn text_style(size: f64, color: RGBColor, h: HPos, v: VPos) -> TextStyle<'static> {
    text_style_of((FONT, size).into_font(), color, h, v)
}

fn text_style_of(font: FontDesc<'static>, color: RGBColor, h: HPos, v: VPos) -> TextStyle<'static> {
    TextStyle { font, color: color.to_backend_color(), pos: Pos::new(h, v) }
}

fn text_width(s: &str, size: f64) -> f64 {
    s.chars().count() as f64 * CHAR_PX * size / LABEL_SIZE
}

/// Rows of legend entries that fit `width`, each entry with its x offset.
fn layout_legend(items: &[(Mark, String)], width: u32) -> Vec<Vec<(i32, &(Mark, String))>> {
    let mut rows: Vec<Vec<(i32, &(Mark, String))>> = vec![Vec::new()];
    let mut x = 14.0;
    for item in items {
        let w = 30.0 + text_width(&item.1, LEGEND_SIZE) + 22.0;
        if x + w > width as f64 - 10.0 && !rows.last().is_some_and(|r| r.is_empty()) {
            rows.push(Vec::new());
            x = 14.0;
        }
        if let Some(r) = rows.last_mut() {
            r.push((x as i32, item));
        }
        x += w;
    }
    rows
}

/// Height of the header band for a title and `items` at `width`.
fn header_height(items: &[(Mark, String)], width: u32) -> u32 {
    let rows = if items.is_empty() { 0 } else { layout_legend(items, width).len() as u32 };
    34 + 22 * rows
}

/// Draws the title and the legend into the header band `area`.
fn draw_header(area: &Area<'_>, title: &str, items: &[(Mark, String)]) -> DrawResult {
    let width = area.dim_in_pixel().0;
    area.draw(&Text::new(
        title.to_string(),
        (14, 10),
        text_style_of((FONT, TITLE_SIZE).into_font().style(FontStyle::Bold), BLACK, HPos::Left, VPos::Top),
    ))?;
    for (row, entries) in layout_legend(items, width).into_iter().enumerate() {
        let y = 44 + 22 * row as i32;
        for (x, (mark, label)) in entries {
            draw_mark(area, *mark, x, y)?;
            area.draw(&Text::new(
                label.clone(),
                (x + 30, y),
                text_style(LEGEND_SIZE, BLACK, HPos::Left, VPos::Center),
            ))?;
        }
    }
    Ok(())
}

fn draw_mark(area: &Area<'_>, mark: Mark, x: i32, y: i32) -> DrawResult {
    match mark {
        Mark::Line(c, w) => area.draw(&PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(w)))?,
        Mark::Dashed(c) => area.draw(&DashedPathElement::new(vec![(x, y), (x + 24, y)], 5, 3, c.stroke_width(2)))?,
        Mark::Square(c) => area.draw(&Rectangle::new([(x + 4, y - 7), (x + 18, y + 7)], c.filled()))?,
        Mark::Area(c) => {
            area.draw(&Rectangle::new([(x, y - 7), (x + 24, y + 7)], c.mix(0.3).filled()))?;
            area.draw(&PathElement::new(vec![(x, y - 7), (x + 24, y - 7)], c.stroke_width(1)))?;
        }
        Mark::Dot(c) => area.draw(&Circle::new((x + 12, y), 4, c.filled()))?,
        Mark::Triangle(c) => area.draw(&TriangleMarker::new((x + 12, y), 6, c.filled()))?,
        Mark::Ring(c) => area.draw(&Circle::new((x + 12, y), 7, c.stroke_width(2)))?,
    }
    Ok(())
}

/// Centered grey note inside a chart's drawing area, for "nothing to draw" cases.
fn draw_note(area: &Area<'_>, note: &str) -> DrawResult {
    let (w, h) = area.dim_in_pixel();
    area.draw(&Text::new(
        note.to_string(),
        (w as i32 / 2, h as i32 / 2),
        text_style(DESC_SIZE, UNLABELLED, HPos::Center, VPos::Center),
    ))?;
    Ok(())
}

/// `[n]` points (NaN where absent) reduced to at most `2 * max_buckets`: each bucket of
/// consecutive steps keeps its lowest and highest finite point in time order, so spikes stay
/// visible; a bucket without finite points is a gap (`None`).
pub(crate) fn decimate(t: &[f64], y: &[f64], max_buckets: usize) -> Vec<Option<(f64, f64)>> {
    let n = t.len().min(y.len());
    let ok = |i: usize| t[i].is_finite() && y[i].is_finite();
    if n <= 2 * max_buckets.max(1) {
        return (0..n).map(|i| ok(i).then(|| (t[i], y[i]))).collect();
    }
    let buckets = max_buckets.max(1);
    let mut out = Vec::with_capacity(2 * buckets);
    for b in 0..buckets {
        let (s, e) = (b * n / buckets, (b + 1) * n / buckets);
        let mut lo: Option<usize> = None;
        let mut hi: Option<usize> = None;
        for i in (s..e).filter(|&i| ok(i)) {
            if lo.is_none_or(|j| y[i] < y[j]) {
                lo = Some(i);
            }
            if hi.is_none_or(|j| y[i] > y[j]) {
                hi = Some(i);
            }
        }
        match (lo, hi) {
            (Some(a), Some(b)) if a == b => out.push(Some((t[a], y[a]))),
            (Some(a), Some(b)) => {
                let (first, second) = if a < b { (a, b) } else { (b, a) };
                out.push(Some((t[first], y[first])));
                out.push(Some((t[second], y[second])));
            }
            _ => out.push(None),
        }
    }
    out
}

/// Runs of consecutive present points: each becomes one drawn line (or a dot when alone).
pub(crate) fn segments(points: &[Option<(f64, f64)>]) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for p in points {
        match p {
            Some(p) => cur.push(*p),
            None if !cur.is_empty() => out.push(std::mem::take(&mut cur)),
            None => {}
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<Axis, Axis>>;

/// Draws `segments` as lines, lone points as dots.
fn draw_lines(chart: &mut Chart<'_, '_>, segs: &[Vec<(f64, f64)>], color: RGBColor, width: u32) -> DrawResult {
    for seg in segs {
        if seg.len() == 1 {
            chart.draw_series(std::iter::once(Circle::new(seg[0], 3, color.filled())))?;
        } else {
            chart.draw_series(std::iter::once(PathElement::new(seg.clone(), color.stroke_width(width))))?;
        }
    }
    Ok(())
}

fn vline(chart: &mut Chart<'_, '_>, x: f64, y: &Axis, color: RGBColor) -> DrawResult {
    chart.draw_series(std::iter::once(DashedPathElement::new(
        vec![(x, y.lo()), (x, y.hi())],
        6,
        4,
        color.stroke_width(2),
    )))?;
    Ok(())
}

fn hline(chart: &mut Chart<'_, '_>, y: f64, x: &Axis, color: RGBColor, width: u32) -> DrawResult {
    chart.draw_series(std::iter::once(DashedPathElement::new(
        vec![(x.lo(), y), (x.hi(), y)],
        6,
        4,
        color.stroke_width(width),
    )))?;
    Ok(())
}

fn fmt_score(v: f64) -> String {
    if v.is_finite() {
        if v.abs() >= 1e5 || (v != 0.0 && v.abs() < 1e-3) { format!("{v:.3e}") } else { format!("{v:.4}") }
    } else {
        format!("{v}")
    }
}

fn tick(v: &f64) -> String {
    fmt_tick(*v)
}

/// What differs between the charts' axes; fonts, margins and grid colours are shared.
struct Mesh<'a> {
    /// Height of the x label area and width of the y label area, in pixels.
    label_area: (u32, u32),
    x_labels: usize,
    y_labels: usize,
    x_fmt: &'a dyn Fn(&f64) -> String,
    y_fmt: &'a dyn Fn(&f64) -> String,
    x_desc: Option<&'a str>,
    y_desc: Option<&'a str>,
    /// Grid lines across the y axis (off for charts whose rows are categories).
    y_grid: bool,
}

impl Mesh<'_> {
    /// Numeric ticks on both axes, no axis descriptions.
    fn ticks(label_area: (u32, u32), x_labels: usize, y_labels: usize) -> Self {
        Mesh { label_area, x_labels, y_labels, x_fmt: &tick, y_fmt: &tick, x_desc: None, y_desc: None, y_grid: true }
    }
}

/// A chart on `area` over the axes `x` and `y`, its grid, tick labels and axis descriptions
/// already drawn as `mesh` says.
fn chart<'a, 'b>(area: &'a Area<'b>, x: &Axis, y: &Axis, mesh: &Mesh<'_>) -> Result<Chart<'a, 'b>, Box<dyn Error>> {
    let mut chart = ChartBuilder::on(area)
        .margin_left(8)
        .margin_right(24)
        .margin_top(6)
        .margin_bottom(6)
        .x_label_area_size(mesh.label_area.0)
        .y_label_area_size(mesh.label_area.1)
        .build_cartesian_2d(x.clone(), y.clone())?;
    let mut m = chart.configure_mesh();
    m.x_labels(mesh.x_labels)
        .y_labels(mesh.y_labels)
        .x_label_formatter(mesh.x_fmt)
        .y_label_formatter(mesh.y_fmt)
        .label_style((FONT, LABEL_SIZE))
        .axis_desc_style((FONT, DESC_SIZE))
        .bold_line_style(GRID_BOLD)
        .light_line_style(GRID_LIGHT);
    if !mesh.y_grid {
        m.disable_y_mesh();
    }
    if let Some(d) = mesh.x_desc {
        m.x_desc(d);
    }
    if let Some(d) = mesh.y_desc {
        m.y_desc(d);
    }
    m.draw()?;
    Ok(chart)
}

/// Tick labels of a category axis: row `i` is `labels[i]`, other ticks are blank.
fn category_labels(labels: &[String]) -> impl Fn(&f64) -> String + '_ {
    move |v| {
        let i = v.round();
        if i >= 0.0 { labels.get(i as usize).cloned().unwrap_or_default() } else { String::new() }
    }
}

/// Horizontal bars of every channel's `s_f`, highest first, the run's top channels
/// in red; labelled `name (subsystem)` so that the engineer sees which part to inspect.
pub(crate) fn channel_scores_svg(r: &RunReport) -> Result<String, ReportError> {
    let n = r.channels.len();
    let mut order: Vec<usize> = (0..n).collect();
    let key = |i: usize| {
        let s = r.channels[i].score;
        if s.is_nan() { f64::NEG_INFINITY } else { s }
    };
    order.sort_by(|&a, &b| key(b).total_cmp(&key(a)).then(a.cmp(&b)));
    let labels: Vec<String> = order
        .iter()
        .map(|&i| {
            let c = &r.channels[i];
            if c.subsystem.is_empty() { c.name.clone() } else { format!("{} ({})", c.name, c.subsystem) }
        })
        .collect();
    let label_w = labels.iter().map(|l| text_width(l, LABEL_SIZE)).fold(60.0, f64::max).min(480.0) as u32 + 16;
    let mut legend = vec![
        (Mark::Square(TOP), format!("top {} channels", r.top.len())),
        (Mark::Square(OTHER), "other channels".to_string()),
        (Mark::Dashed(REFERENCE), format!("threshold τ = {}", fmt_score(r.threshold))),
    ];
    if r.s_sample.is_finite() {
        legend.push((Mark::Line(TOP, 2), format!("s_sample = {}", fmt_score(r.s_sample))));
    }
    // Headroom right of the longest bar for its value label.
    let longest = r.channels.iter().map(|c| c.score).filter(|v| v.is_finite()).fold(f64::NAN, f64::max);
    let x =
        Axis::auto(r.channels.iter().map(|c| c.score).chain([r.threshold, r.s_sample, longest * 1.15]), LOG_SPAN, true);
    let y = Axis::categories(n);
    let steps = if r.scoring.top_time_fraction >= 1.0 {
        "all steps".to_string()
    } else {
        format!("the top {} steps", r.scoring.time_percent())
    };
    let x_desc =
        format!("feature score s_f (mean error ratio of {steps}{})", if x.is_log() { "; log scale" } else { "" });
    let ylab = category_labels(&labels);
    let title = format!("Per-channel scores of run {}", r.run);
    render("channel scores", WIDE, 70 + 22 * n.max(4) as u32, &title, &legend, |body| {
        let mesh = Mesh {
            y_fmt: &ylab,
            x_desc: Some(x_desc.as_str()),
            y_grid: false,
            ..Mesh::ticks((52, label_w), 10, n.max(1))
        };
        let mut chart = chart(body, &x, &y, &mesh)?;
        if n == 0 {
            return draw_note(body, "no channel scores");
        }
        // Bars grow from zero, or from the axis floor on a log axis.
        let base = if x.is_log() { x.lo() } else { x.clamp(0.0) };
        for (rank, &i) in order.iter().enumerate() {
            let c = &r.channels[i];
            let color = if r.top.contains(&i) { TOP } else { OTHER };
            let yc = rank as f64;
            if c.score.is_finite() {
                let end = x.clamp(c.score);
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(base, yc - 0.36), (end, yc + 0.36)],
                    color.filled(),
                )))?;
            }
            chart.draw_series(std::iter::once(Text::new(
                format!(" {}", fmt_score(c.score)),
                (if c.score.is_finite() { x.clamp(c.score) } else { x.lo() }, yc),
                text_style(LABEL_SIZE - 1.0, REFERENCE, HPos::Left, VPos::Center),
            )))?;
        }
        if r.threshold.is_finite() {
            vline(&mut chart, r.threshold, &y, REFERENCE)?;
        }
        if r.s_sample.is_finite() {
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(r.s_sample, y.lo()), (r.s_sample, y.hi())],
                TOP.stroke_width(2),
            )))?;
        }
        Ok(())
    })
}

/// One channel over time: signal and reconstruction in physical units above, the per-step
/// error ratio `r_t = e_rec / e_exp` as a shaded area below on the same time axis, with
/// `r = 1` (error as expected from normal runs) marked, so that the steps where the run left
/// normal behaviour stand out.
pub(crate) fn trace_svg(t: &ChannelTrace) -> Result<String, ReportError> {
    let n = t.time_s.len();
    let bad = |what: &str, len: usize| ReportError::Trace {
        channel: t.name.clone(),
        what: format!("{what} has {len} steps but time_s has {n}"),
    };
    if t.signal.len() != n {
        return Err(bad("signal", t.signal.len()));
    }
    if t.recon.len() != n {
        return Err(bad("recon", t.recon.len()));
    }
    if !t.ratio.is_empty() && t.ratio.len() != n {
        return Err(bad("ratio", t.ratio.len()));
    }
    let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    let (signal, recon, ratio) = (f64s(&t.signal), f64s(&t.recon), f64s(&t.ratio));
    let sig = segments(&decimate(&t.time_s, &signal, MAX_BUCKETS));
    let rec = segments(&decimate(&t.time_s, &recon, MAX_BUCKETS));
    let rat = segments(&decimate(&t.time_s, &ratio, MAX_BUCKETS));

    let x = Axis::auto(t.time_s.iter().copied(), f64::INFINITY, false);
    let y = Axis::auto(signal.iter().chain(&recon).copied(), f64::INFINITY, false);
    // Ratios far below 1 all mean "reconstructed as well as normal runs": floor them for the
    // log decision so that only large spikes switch the axis to log.
    let yr =
        Axis::auto(ratio.iter().map(|&r| if r.is_finite() { r.max(0.01) } else { r }).chain([1.0]), LOG_SPAN, true);
    let unit = t.unit.as_deref().filter(|u| !u.is_empty());
    // The y label runs along the 250 px panel: long names stay in the title only.
    let short = if t.name.chars().count() <= 28 { t.name.as_str() } else { "value" };
    let y_desc = match unit {
        Some(u) => format!("{short} [{u}]"),
        None => short.to_string(),
    };
    let legend = vec![
        (Mark::Line(SIGNAL, 2), "signal".to_string()),
        (Mark::Line(RECON, 2), format!("reconstruction (s_f = {})", fmt_score(t.s_f))),
        (Mark::Area(RATIO), "error ratio r = e_rec / e_exp".to_string()),
        (Mark::Dashed(REFERENCE), "r = 1 (error as expected)".to_string()),
    ];
    let (upper_h, lower_h) = (250, 190);
    let y_label_w = 92;
    let unit_txt = unit.map(|u| format!(" [{u}]")).unwrap_or_default();
    let title = format!("{}{}: signal and reconstruction over time", t.name, unit_txt);
    render("trace", WIDE, upper_h + lower_h, &title, &legend, |body| {
        let (upper, lower) = body.split_vertically(upper_h);

        let no_labels = |_: &f64| String::new();
        let mesh = Mesh { x_fmt: &no_labels, y_desc: Some(y_desc.as_str()), ..Mesh::ticks((8, y_label_w), 12, 6) };
        let mut c1 = chart(&upper, &x, &y, &mesh)?;
        if n == 0 {
            draw_note(&upper, "no samples")?;
        }
        draw_lines(&mut c1, &sig, SIGNAL, 2)?;
        draw_lines(&mut c1, &rec, RECON, 2)?;

        let y_desc = if yr.is_log() { "ratio r (log)" } else { "ratio r" };
        let mesh = Mesh { x_desc: Some("time [s]"), y_desc: Some(y_desc), ..Mesh::ticks((48, y_label_w), 12, 5) };
        let mut c2 = chart(&lower, &x, &yr, &mesh)?;
        if t.ratio.is_empty() {
            draw_note(&lower, "no per-step error ratio")?;
        } else if rat.is_empty() {
            draw_note(&lower, "no scored steps (the ratio is NaN everywhere)")?;
        }
        for seg in &rat {
            let base = yr.lo();
            let mut poly: Vec<(f64, f64)> = Vec::with_capacity(seg.len() + 2);
            poly.push((seg[0].0, base));
            poly.extend(seg.iter().map(|&(tt, r)| (tt, yr.clamp(r))));
            poly.push((seg[seg.len() - 1].0, base));
            chart_polygon(&mut c2, poly, RATIO)?;
        }
        let rat_clamped: Vec<Vec<(f64, f64)>> =
            rat.iter().map(|s| s.iter().map(|&(tt, r)| (tt, yr.clamp(r))).collect()).collect();
        draw_lines(&mut c2, &rat_clamped, RATIO, 1)?;
        hline(&mut c2, 1.0, &x, REFERENCE, 1)?;
        Ok(())
    })
}

fn chart_polygon(chart: &mut Chart<'_, '_>, poly: Vec<(f64, f64)>, color: RGBColor) -> DrawResult {
    chart.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.3).filled())))?;
    Ok(())
}

/// Stable, evenly spread vertical offsets for the points of one row, so that runs with equal
/// scores do not hide each other (golden-ratio sequence: deterministic, no RNG).
fn jitter(k: usize) -> f64 {
    ((k as f64 * 0.618_033_988_75).fract() - 0.5) * 0.56
}

/// Groups in order of first appearance, `None` last as [`NO_GROUP`], with the runs of each.
pub(crate) fn groups(r: &EvalReport) -> Vec<(String, Vec<usize>)> {
    let mut out: Vec<(Option<&str>, Vec<usize>)> = Vec::new();
    for (i, run) in r.runs.iter().enumerate() {
        let g = run.group.as_deref();
        match out.iter_mut().find(|(h, _)| *h == g) {
            Some((_, v)) => v.push(i),
            None => out.push((g, vec![i])),
        }
    }
    out.sort_by_key(|(g, _)| g.is_none());
    out.into_iter().map(|(g, v)| (g.unwrap_or(NO_GROUP).to_string(), v)).collect()
}

/// The paper's Fig. 4: one row per manifest group, each run a point at its score, coloured
/// and shaped by label, the threshold as a dashed line; misclassified runs ringed.
pub(crate) fn score_distribution_svg(r: &EvalReport) -> Result<String, ReportError> {
    let groups = groups(r);
    let labels: Vec<String> = groups.iter().map(|(g, v)| format!("{g} ({})", v.len())).collect();
    let label_w = labels.iter().map(|l| text_width(l, LABEL_SIZE)).fold(60.0, f64::max).min(420.0) as u32 + 16;
    let x = Axis::auto(r.runs.iter().map(|s| s.score).chain([r.threshold]), LOG_SPAN, false);
    let has = |l: Option<bool>| r.runs.iter().any(|s| s.anomalous == l);
    let wrong = |s: &super::types::ScoredRun| match s.anomalous {
        Some(l) => s.score.is_finite() && (s.score > r.threshold) != l,
        None => false,
    };
    let mut legend = Vec::new();
    if has(Some(false)) {
        legend.push((Mark::Dot(NORMAL), "normal".to_string()));
    }
    if has(Some(true)) {
        legend.push((Mark::Triangle(ANOMALOUS), "anomalous".to_string()));
    }
    if has(None) {
        legend.push((Mark::Ring(UNLABELLED), "unlabelled".to_string()));
    }
    if r.runs.iter().any(wrong) {
        legend.push((Mark::Ring(BLACK), "misclassified".to_string()));
    }
    legend.push((Mark::Dashed(REFERENCE), format!("threshold τ = {}", fmt_score(r.threshold))));
    let n = groups.len();
    let y = Axis::categories(n);
    let x_desc = if x.is_log() { "anomaly score s_sample (log scale)" } else { "anomaly score s_sample" };
    let ylab = category_labels(&labels);
    let title = format!("Anomaly scores of the {} split by {}", r.split, r.group_by.as_deref().unwrap_or("group"));
    // Rows get narrower when there are many groups (a paper-size test set has about a hundred).
    let row_h = if n > 30 { 18 } else { 30 };
    render("score distribution", WIDE, 70 + row_h * n.max(3) as u32, &title, &legend, |body| {
        let mesh =
            Mesh { y_fmt: &ylab, x_desc: Some(x_desc), y_grid: false, ..Mesh::ticks((52, label_w), 10, n.max(1)) };
        let mut chart = chart(body, &x, &y, &mesh)?;
        if r.runs.is_empty() {
            return draw_note(body, "no runs");
        }
        for gi in 1..n {
            let yy = gi as f64 - 0.5;
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(x.lo(), yy), (x.hi(), yy)],
                GRID_BOLD.stroke_width(1),
            )))?;
        }
        for (gi, (_, members)) in groups.iter().enumerate() {
            for (k, &i) in members.iter().enumerate() {
                let s = &r.runs[i];
                if !s.score.is_finite() || (x.is_log() && s.score <= 0.0) {
                    continue;
                }
                let p = (x.clamp(s.score), gi as f64 + jitter(k));
                match s.anomalous {
                    Some(true) => chart.draw_series(std::iter::once(TriangleMarker::new(p, 6, ANOMALOUS.filled())))?,
                    Some(false) => chart.draw_series(std::iter::once(Circle::new(p, 4, NORMAL.filled())))?,
                    None => chart.draw_series(std::iter::once(Circle::new(p, 4, UNLABELLED.stroke_width(2))))?,
                };
                if wrong(s) {
                    chart.draw_series(std::iter::once(Circle::new(p, 8, BLACK.stroke_width(1))))?;
                }
            }
        }
        if r.threshold.is_finite() {
            vline(&mut chart, r.threshold, &y, REFERENCE)?;
        }
        Ok(())
    })
}

/// ROC of the labelled runs with the AUROC in the title and the threshold's operating point.
pub(crate) fn roc_svg(r: &EvalReport) -> Result<String, ReportError> {
    let auroc = r.auroc.map_or_else(|| "n/a".to_string(), |a| format!("{a:.3}"));
    let op = r.operating_point();
    let mut legend = vec![(Mark::Line(SIGNAL, 2), "ROC".to_string()), (Mark::Dashed(UNLABELLED), "chance".to_string())];
    if op.is_some() {
        legend.push((Mark::Dot(TOP), "at threshold τ".to_string()));
    }
    let (x, y) = (Axis::linear(0.0, 1.0), Axis::linear(0.0, 1.0));
    let title = format!("ROC ({}): AUROC = {auroc}", r.split);
    render("ROC", 500, 480, &title, &legend, |body| {
        let mesh = Mesh {
            x_desc: Some("false-positive rate"),
            y_desc: Some("true-positive rate"),
            ..Mesh::ticks((52, 62), 6, 6)
        };
        let mut chart = chart(body, &x, &y, &mesh)?;
        chart.draw_series(std::iter::once(DashedPathElement::new(
            vec![(0.0, 0.0), (1.0, 1.0)],
            6,
            4,
            UNLABELLED.stroke_width(1),
        )))?;
        let pts: Vec<(f64, f64)> = r
            .roc
            .iter()
            .filter(|p| p.fpr.is_finite() && p.tpr.is_finite())
            .map(|p| (p.fpr.clamp(0.0, 1.0), p.tpr.clamp(0.0, 1.0)))
            .collect();
        if pts.is_empty() {
            draw_note(body, "ROC undefined: needs both anomalous and normal runs")?;
        }
        draw_lines(&mut chart, &[pts], SIGNAL, 2)?;
        if let Some(p) = op {
            chart.draw_series(std::iter::once(Circle::new(p, 5, TOP.filled())))?;
        }
        Ok(())
    })
}

/// Losses per epoch (log axis when they span decades, as the KL term usually does next to
/// the reconstruction term), the best epoch marked.
pub(crate) fn training_loss_svg(c: &TrainingCurve) -> Result<String, ReportError> {
    let has_holdout = c.epochs.iter().any(|e| e.holdout_loss.is_some());
    let values =
        c.epochs.iter().flat_map(|e| [e.train_loss, e.train_recon, e.train_kl, e.holdout_loss.unwrap_or(f64::NAN)]);
    let y = Axis::auto(values, 10.0, false);
    let x = epoch_axis(c);
    let mut legend = vec![
        (Mark::Line(SIGNAL, 3), "train loss".to_string()),
        (Mark::Line(TRAIN_RECON, 1), "train reconstruction (MSE)".to_string()),
        (Mark::Line(KL, 1), "train KL".to_string()),
    ];
    if has_holdout {
        legend.push((Mark::Line(HOLDOUT, 3), "hold-out loss".to_string()));
    }
    if let Some(b) = c.best_epoch {
        legend.push((Mark::Dashed(BEST), format!("best epoch {b}")));
    }
    // `None` is an epoch where the value was not computed: the line goes on across it. A NaN
    // (a diverged loss) or a value a log axis cannot show breaks the line.
    let series = |f: &dyn Fn(&super::types::EpochRecord) -> Option<f64>| {
        let pts: Vec<Option<(f64, f64)>> = c
            .epochs
            .iter()
            .filter_map(|e| f(e).map(|v| (v.is_finite() && (!y.is_log() || v > 0.0)).then_some((e.epoch as f64, v))))
            .collect();
        segments(&pts)
    };
    let train = series(&|e| Some(e.train_loss));
    let recon = series(&|e| Some(e.train_recon));
    let kl = series(&|e| Some(e.train_kl));
    let hold = series(&|e| e.holdout_loss);
    let y_desc = if y.is_log() { "loss per window step (log)" } else { "loss per window step" };
    render("training losses", WIDE, 400, "Training losses per epoch", &legend, |body| {
        let mesh = Mesh { x_desc: Some("epoch"), y_desc: Some(y_desc), ..Mesh::ticks((52, 80), 12, 8) };
        let mut chart = chart(body, &x, &y, &mesh)?;
        if c.epochs.is_empty() {
            return draw_note(body, "no epochs recorded");
        }
        draw_lines(&mut chart, &recon, TRAIN_RECON, 1)?;
        draw_lines(&mut chart, &kl, KL, 1)?;
        draw_lines(&mut chart, &train, SIGNAL, 3)?;
        draw_lines(&mut chart, &hold, HOLDOUT, 3)?;
        if let Some(b) = c.best_epoch {
            vline(&mut chart, b as f64, &y, BEST)?;
        }
        Ok(())
    })
}

fn epoch_axis(c: &TrainingCurve) -> Axis {
    let (lo, hi) = c
        .epochs
        .iter()
        .map(|e| e.epoch as f64)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if lo > hi {
        Axis::linear(0.0, 1.0).with_min_step(1.0)
    } else {
        Axis::linear(lo - 0.5, hi + 0.5).with_min_step(1.0)
    }
}

/// Validation AUROC per epoch, when the trainer recorded it; `None` otherwise.
pub(crate) fn training_auroc_svg(c: &TrainingCurve) -> Option<Result<String, ReportError>> {
    if !c.epochs.iter().any(|e| e.val_auroc.is_some_and(f64::is_finite)) {
        return None;
    }
    let x = epoch_axis(c);
    let y = Axis::linear(0.0, 1.0);
    // Epochs without an evaluation are skipped (the line joins its neighbours), NaN breaks it.
    let pts: Vec<Option<(f64, f64)>> = c
        .epochs
        .iter()
        .filter_map(|e| e.val_auroc.map(|v| v.is_finite().then_some((e.epoch as f64, v.clamp(0.0, 1.0)))))
        .collect();
    let segs = segments(&pts);
    let mut legend = vec![(Mark::Line(TOP, 2), "validation AUROC".to_string())];
    if let Some(b) = c.best_epoch {
        legend.push((Mark::Dashed(BEST), format!("best epoch {b}")));
    }
    Some(render("validation AUROC", WIDE, 260, "Validation AUROC per epoch", &legend, |body| {
        let mesh = Mesh { x_desc: Some("epoch"), y_desc: Some("AUROC"), ..Mesh::ticks((52, 80), 12, 6) };
        let mut chart = chart(body, &x, &y, &mesh)?;
        hline(&mut chart, 0.5, &x, UNLABELLED, 1)?;
        draw_lines(&mut chart, &segs, TOP, 2)?;
        if let Some(b) = c.best_epoch {
            vline(&mut chart, b as f64, &y, BEST)?;
        }
        Ok(())
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimate_keeps_spikes_and_gaps() {
        let n = 10_000;
        let t: Vec<f64> = (0..n).map(|i| i as f64).collect();
        let mut y = vec![0.0; n];
        y[5_003] = 7.0;
        for v in &mut y[8_000..8_100] {
            *v = f64::NAN;
        }
        let d = decimate(&t, &y, 100);
        assert!(d.len() <= 200);
        assert!(d.iter().flatten().any(|&(tt, v)| tt == 5_003.0 && v == 7.0));
        // Bucket 80 (steps 8000..8100) is all NaN: a gap, so the line is split there.
        assert_eq!(segments(&d).len(), 2);
        // Short traces pass through unchanged.
        let d = decimate(&t[..10], &y[..10], 100);
        assert_eq!(d.len(), 10);
    }

    #[test]
    fn segments_split_at_gaps() {
        let p = [Some((0.0, 1.0)), None, None, Some((2.0, 1.0)), Some((3.0, 1.0)), None];
        let s = segments(&p);
        assert_eq!(s, vec![vec![(0.0, 1.0)], vec![(2.0, 1.0), (3.0, 1.0)]]);
        assert!(segments(&[None, None]).is_empty());
    }

    #[test]
    fn legend_wraps_to_width() {
        let items: Vec<(Mark, String)> = (0..12).map(|i| (Mark::Dot(TOP), format!("entry number {i}"))).collect();
        let rows = layout_legend(&items, 500);
        assert!(rows.len() > 1);
        assert_eq!(rows.iter().map(Vec::len).sum::<usize>(), 12);
        for row in &rows {
            let (x, (_, l)) = row[row.len() - 1];
            assert!(x as f64 + 30.0 + text_width(l, LEGEND_SIZE) <= 500.0);
        }
    }

    #[test]
    fn jitter_stays_inside_the_row() {
        assert!((0..1000).map(jitter).all(|j| j.abs() < 0.3));
        assert_ne!(jitter(1), jitter(2));
    }
}
