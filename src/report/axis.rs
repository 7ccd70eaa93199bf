//! A one-dimensional plot axis that is either linear or logarithmic, with tick positions chosen
//! here rather than by plotters, so that every chart uses one code path for both scales, tick
//! labels come out as round numbers (1, 2, 5 × 10^k), and degenerate data (no finite values,
//! a single value, values spanning many decades) still gives a drawable range.

use std::ops::Range;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};

/// Scores whose largest finite value is at least this many times the smallest positive one
/// are drawn on a log axis: two decades, where a linear axis squashes the normal runs into
/// one pixel column next to a far-off anomaly.
pub(crate) const LOG_SPAN: f64 = 100.0;

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Axis {
    lo: f64,
    hi: f64,
    log: bool,
    /// Draw `hi` at the start of the pixel range (top of a y axis) instead of `lo`.
    reversed: bool,
    /// Fixed tick positions (category axes); `None` picks round numbers.
    ticks: Option<Vec<f64>>,
    /// Smallest spacing of linear ticks, e.g. 1 for epoch numbers.
    min_step: f64,
}

impl Axis {
    /// A linear axis over `[lo, hi]`; a non-finite or empty range becomes a drawable one
    /// (`[0, 1]`, or a unit-wide window around a single value).
    pub(crate) fn linear(lo: f64, hi: f64) -> Self {
        let (mut lo, mut hi) = if lo.is_finite() && hi.is_finite() {
            (lo.min(hi), lo.max(hi))
        } else if lo.is_finite() {
            (lo, lo)
        } else if hi.is_finite() {
            (hi, hi)
        } else {
            (0.0, 1.0)
        };
        // Keep hi - lo finite for the tick arithmetic.
        lo = lo.max(-1e300);
        hi = hi.min(1e300);
        if hi - lo <= f64::EPSILON * lo.abs().max(hi.abs()).max(1e-300) {
            let half = (lo.abs() * 0.05).max(0.5);
            lo -= half;
            hi += half;
        }
        Axis { lo, hi, log: false, reversed: false, ticks: None, min_step: 0.0 }
    }

    /// A log axis from the largest 1, 2 or 5 × 10^k at or below `lo` to the smallest at or
    /// above `hi` (both positive; anything else falls back to `[0.1, 10]`): round bounds
    /// without wasting most of a decade on either side.
    pub(crate) fn log(lo: f64, hi: f64) -> Self {
        let (lo, hi) = if lo > 0.0 && hi > 0.0 && lo.is_finite() && hi.is_finite() {
            (lo.min(hi).max(1e-300), lo.max(hi).min(1e300))
        } else {
            (0.1, 10.0)
        };
        let mut a = nice_at_or_below(lo);
        let mut b = nice_at_or_above(hi);
        if b <= a * (1.0 + 1e-9) {
            a = nice_at_or_below(a * 0.99);
            b = nice_at_or_above(b * 1.01);
        }
        Axis { lo: a, hi: b, log: true, reversed: false, ticks: None, min_step: 0.0 }
    }

    /// The axis for `values` (non-finite ones ignored): log when the positive values span at
    /// least `log_span` (pass `f64::INFINITY` to never use log), else linear with 5 % padding,
    /// from zero when `from_zero` and all values are non-negative (bar charts, areas).
    pub(crate) fn auto(values: impl IntoIterator<Item = f64>, log_span: f64, from_zero: bool) -> Self {
        let (mut min, mut max, mut min_pos) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY);
        for v in values.into_iter().filter(|v| v.is_finite()) {
            min = min.min(v);
            max = max.max(v);
            if v > 0.0 {
                min_pos = min_pos.min(v);
            }
        }
        if min > max {
            return Axis::linear(0.0, 1.0);
        }
        if min > 0.0 && max / min_pos >= log_span {
            return Axis::log(min_pos, max);
        }
        let lo = if from_zero && min >= 0.0 { 0.0 } else { min };
        let pad = (max - lo) * 0.05;
        let lo = if from_zero && min >= 0.0 { 0.0 } else { lo - pad };
        Axis::linear(lo, max + pad)
    }

    /// Categories `0..n` at integer positions, the first at the top of a y axis.
    pub(crate) fn categories(n: usize) -> Self {
        Axis {
            lo: -0.5,
            hi: n.max(1) as f64 - 0.5,
            log: false,
            reversed: true,
            ticks: Some((0..n).map(|i| i as f64).collect()),
            min_step: 0.0,
        }
    }

    pub(crate) fn with_min_step(mut self, step: f64) -> Self {
        self.min_step = step;
        self
    }

    pub(crate) fn is_log(&self) -> bool {
        self.log
    }

    pub(crate) fn lo(&self) -> f64 {
        self.lo
    }

    pub(crate) fn hi(&self) -> f64 {
        self.hi
    }

    /// `v` brought into the drawable range: bars and areas start at the axis floor, which on
    /// a log axis is not zero.
    pub(crate) fn clamp(&self, v: f64) -> f64 {
        if v.is_nan() { self.lo } else { v.clamp(self.lo, self.hi) }
    }

    /// Position of `v` as a fraction of the axis length, `lo` at 0.
    fn frac(&self, v: f64) -> f64 {
        let f = if self.log {
            if v > 0.0 { (v.log10() - self.lo.log10()) / (self.hi.log10() - self.lo.log10()) } else { 0.0 }
        } else {
            (v - self.lo) / (self.hi - self.lo)
        };
        if self.reversed { 1.0 - f } else { f }
    }

    fn linear_ticks(&self, max_points: usize, light: bool) -> Vec<f64> {
        let span = self.hi - self.lo;
        let mut step = nice_step(span / max_points.max(1) as f64).max(self.min_step);
        // Round-off can leave one tick too many; a few doublings always end it.
        for _ in 0..8 {
            let n = (self.hi / step).floor() - (self.lo / step).ceil() + 1.0;
            if n <= max_points as f64 {
                break;
            }
            step = nice_step(step * 1.5);
        }
        if light && self.min_step == 0.0 {
            let sub = step / 5.0;
            let n = (self.hi / sub).floor() - (self.lo / sub).ceil() + 1.0;
            if n <= max_points as f64 {
                step = sub;
            }
        }
        let (k0, k1) = ((self.lo / step).ceil() as i64, (self.hi / step).floor() as i64);
        (k0..=k1).map(|k| k as f64 * step).collect()
    }

    fn log_ticks(&self, max_points: usize, light: bool) -> Vec<f64> {
        let (a, b) = (self.lo.log10().floor() as i32, self.hi.log10().ceil() as i32);
        let decades = (self.hi / self.lo).log10();
        let inside = |v: f64| v >= self.lo * (1.0 - 1e-9) && v <= self.hi * (1.0 + 1e-9);
        let pick = |multiples: &[f64], every: usize| -> Vec<f64> {
            let mut out = Vec::new();
            for (i, e) in (a..=b).enumerate() {
                if i % every != 0 {
                    continue;
                }
                out.extend(multiples.iter().map(|m| m * 10f64.powi(e)).filter(|&v| inside(v)));
            }
            out
        };
        let all: &[f64] = &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0];
        let candidates: Vec<Vec<f64>> = if light {
            vec![pick(all, 1), pick(&[1.0], 1)]
        } else if decades <= 2.5 {
            vec![pick(&[1.0, 2.0, 5.0], 1), pick(&[1.0], 1)]
        } else {
            vec![pick(&[1.0], 1)]
        };
        if let Some(t) = candidates.into_iter().find(|t| t.len() <= max_points && !t.is_empty()) {
            return t;
        }
        let n_dec = (b - a).max(1) as usize;
        let every = n_dec.div_ceil(max_points.max(2) - 1).max(1);
        let t = pick(&[1.0], every);
        if t.is_empty() { vec![self.lo, self.hi] } else { t }
    }
}

/// The largest of 1, 2, 5 × 10^k at or below `v > 0`.
fn nice_at_or_below(v: f64) -> f64 {
    let mag = 10f64.powi(v.log10().floor() as i32);
    [5.0, 2.0, 1.0].into_iter().map(|m| m * mag).find(|&c| c <= v * (1.0 + 1e-12)).unwrap_or(mag / 2.0)
}

/// The smallest of 1, 2, 5 × 10^k at or above `v > 0`.
fn nice_at_or_above(v: f64) -> f64 {
    let mag = 10f64.powi(v.log10().floor() as i32);
    [1.0, 2.0, 5.0, 10.0].into_iter().map(|m| m * mag).find(|&c| c >= v * (1.0 - 1e-12)).unwrap_or(10.0 * mag)
}

/// The smallest of 1, 2, 5 × 10^k that is at least `raw`.
fn nice_step(raw: f64) -> f64 {
    if raw.is_nan() || raw <= 0.0 || raw.is_infinite() {
        return 1.0;
    }
    let mag = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * mag >= raw * (1.0 - 1e-9) {
            return m * mag;
        }
    }
    10.0 * mag
}

/// A tick label: a short decimal without trailing zeros, or `1e5` style for very large or
/// small magnitudes.
pub(crate) fn fmt_tick(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.1e}");
        // "1.0e5" -> "1e5"
        return s.replace(".0e", "e");
    }
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.to_string() }
}

impl Ranged for Axis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        let f = self.frac(*v);
        let f = if f.is_finite() { f.clamp(-1.0, 2.0) } else { 0.0 };
        (limit.0 as f64 + (limit.1 - limit.0) as f64 * f).round() as i32
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        let max_points = hint.max_num_points();
        if max_points == 0 {
            return Vec::new();
        }
        let light = hint.weight().allow_light_points();
        match &self.ticks {
            // Categories get no light lines between them.
            Some(_) if light => Vec::new(),
            Some(t) => t.clone(),
            None if self.log => self.log_ticks(max_points, light),
            None => self.linear_ticks(max_points, light),
        }
    }

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::coord::ranged1d::BoldPoints;

    #[test]
    fn auto_picks_log_only_when_values_span_decades() {
        let a = Axis::auto([0.8, 1.1, 2.0], LOG_SPAN, false);
        assert!(!a.is_log());
        assert!(a.lo() < 0.8 && a.hi() > 2.0);
        let b = Axis::auto([0.5, 1.0, 400.0], LOG_SPAN, false);
        assert!(b.is_log());
        assert_eq!((b.lo(), b.hi()), (0.5, 500.0));
        // A non-positive value rules log out: it could not be drawn.
        assert!(!Axis::auto([0.0, 1.0, 400.0], LOG_SPAN, false).is_log());
        // Bars start at zero.
        assert_eq!(Axis::auto([2.0, 3.0], LOG_SPAN, true).lo(), 0.0);
    }

    #[test]
    fn degenerate_ranges_become_drawable() {
        for a in [
            Axis::auto([], LOG_SPAN, false),
            Axis::auto([f64::NAN, f64::INFINITY], LOG_SPAN, false),
            Axis::auto([3.0], LOG_SPAN, false),
            Axis::linear(f64::NAN, f64::NAN),
            Axis::linear(-f64::MAX, f64::MAX),
            Axis::log(5.0, 5.0),
            Axis::log(-1.0, 0.0),
        ] {
            assert!(a.lo() < a.hi() && (a.hi() - a.lo()).is_finite(), "{a:?}");
            let t = a.key_points(BoldPoints(8));
            assert!(!t.is_empty() && t.len() <= 8, "{a:?}: {t:?}");
        }
    }

    #[test]
    fn ticks_are_round_and_inside() {
        let a = Axis::linear(0.0, 0.97);
        let t = a.key_points(BoldPoints(6));
        assert_eq!(t.iter().map(|&v| fmt_tick(v)).collect::<Vec<_>>(), ["0", "0.2", "0.4", "0.6", "0.8"]);
        let l = Axis::log(0.05, 400.0).key_points(BoldPoints(10));
        assert_eq!(l, vec![0.1, 1.0, 10.0, 100.0]);
        // Within two decades the 2 and 5 multiples are labelled too.
        let l = Axis::log(0.6, 40.0).key_points(BoldPoints(10));
        assert_eq!(l, vec![0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0]);
        // Many decades, few labels: every k-th decade.
        let l = Axis::log(1e-10, 1e10).key_points(BoldPoints(5));
        assert!(l.len() <= 5 && l.len() >= 3, "{l:?}");
        let e = Axis::linear(1.0, 3.0).with_min_step(1.0);
        assert_eq!(e.key_points(BoldPoints(10)), vec![1.0, 2.0, 3.0]);
    }

    #[test]
    fn map_reverses_categories_and_handles_log_floor() {
        let c = Axis::categories(3);
        // plotters hands a y axis its pixels as (bottom, top): category 0 must land on top.
        let (bottom, top) = (300, 0);
        assert_eq!(c.map(&0.0, (bottom, top)), 50);
        assert_eq!(c.map(&2.0, (bottom, top)), 250);
        let l = Axis::log(1.0, 100.0);
        assert_eq!((l.lo(), l.hi()), (1.0, 100.0));
        assert_eq!(l.map(&10.0, (0, 200)), 100);
        assert_eq!(l.map(&0.0, (0, 200)), 0);
        assert_eq!(l.map(&f64::NAN, (0, 200)), 0);
    }

    #[test]
    fn tick_labels() {
        assert_eq!(fmt_tick(0.30000000000000004), "0.3");
        assert_eq!(fmt_tick(1000.0), "1000");
        assert_eq!(fmt_tick(100000.0), "1e5");
        assert_eq!(fmt_tick(0.0001), "1e-4");
        assert_eq!(fmt_tick(-2.5), "-2.5");
    }
}
