//! Bringing channels sampled on their own time axes onto one grid.
//!
//! The grid starts where the last channel starts and ends where the first channel ends (the
//! intersection of the channels' spans, a channel's span running from its first to its last
//! valid sample): `t_k = t_start + k / rate` for `k = 0 ..= floor((t_end - t_start) · rate)`
//! (a tolerance of 1e-9 steps absorbs rounding at the end). Each channel is brought onto it
//! by [`Interpolation`]; missing samples (NaN or infinite: an empty cell, an invalidated MDF
//! sample, a conversion without a finite result) are skipped, and a stretch of more than `max_gap_s` seconds between two valid samples of a
//! channel inside the span is an error naming the channel and the stretch.

use serde::{Deserialize, Serialize};

/// How a channel's value between two samples is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Interpolation {
    /// Linear between the samples before and after (continuous signals).
    Linear,
    /// Zero-order hold: the last sample at or before the grid time (steps, set-points, states).
    Hold,
}

impl Interpolation {
    pub fn as_str(self) -> &'static str {
        match self {
            Interpolation::Linear => "linear",
            Interpolation::Hold => "hold",
        }
    }
    pub fn parse(s: &str) -> Option<Interpolation> {
        match s {
            "linear" => Some(Interpolation::Linear),
            "hold" => Some(Interpolation::Hold),
            _ => None,
        }
    }
}

/// The longest grid built (100 million steps): a rate or span beyond it is a mistake.
pub const MAX_GRID_STEPS: u64 = 100_000_000;

/// One channel on its own time axis. `time` and `values` have equal lengths; `time` increases
/// strictly where values are valid. A non-finite value or time is a missing sample.
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    pub name: &'a str,
    pub time: &'a [f64],
    /// NaN = missing.
    pub values: &'a [f64],
    pub interpolation: Interpolation,
}

/// Why channels cannot be brought onto one grid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResampleError {
    #[error("channel `{channel}` has no valid sample")]
    NoSamples { channel: String },
    #[error("the channels' time spans do not overlap (`{late}` starts at {start} s, after `{early}` ends at {end} s)")]
    NoOverlap { late: String, start: f64, early: String, end: f64 },
    #[error(
        "channel `{channel}` has no valid sample from {from} s to {to} s, a gap of {gap:.6} s, longer than data.max_gap_s = {limit} s"
    )]
    Gap { channel: String, from: f64, to: f64, gap: f64, limit: f64 },
    #[error("channel `{channel}` at {time} s: value {value} is outside the f32 range")]
    OutOfRange { channel: String, time: f64, value: f64 },
    #[error("a grid of {steps} steps at {rate} Hz is longer than the limit of {MAX_GRID_STEPS}")]
    TooLong { steps: f64, rate: f64 },
}

/// The channels on one grid: `time` `[T]`, `values` row-major `[T, series.len()]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    pub time: Vec<f64>,
    pub values: Vec<f32>,
}

/// Resamples `series` onto a grid of `rate_hz` over their common span (module docs).
pub fn resample(series: &[Series<'_>], rate_hz: f64, max_gap_s: f64) -> Result<Grid, ResampleError> {
    let valid: Vec<Vec<(f64, f64)>> = series
        .iter()
        .map(|s| {
            s.time.iter().zip(s.values).filter(|(t, v)| v.is_finite() && t.is_finite()).map(|(&t, &v)| (t, v)).collect()
        })
        .collect();
    let (mut start, mut end) = (f64::NEG_INFINITY, f64::INFINITY);
    let (mut late, mut early) = (0, 0);
    for (i, v) in valid.iter().enumerate() {
        let (Some(first), Some(last)) = (v.first(), v.last()) else {
            return Err(ResampleError::NoSamples { channel: series[i].name.to_string() });
        };
        if first.0 > start {
            (start, late) = (first.0, i);
        }
        if last.0 < end {
            (end, early) = (last.0, i);
        }
    }
    if series.is_empty() {
        return Ok(Grid { time: Vec::new(), values: Vec::new() });
    }
    if end < start {
        return Err(ResampleError::NoOverlap {
            late: series[late].name.to_string(),
            start,
            early: series[early].name.to_string(),
            end,
        });
    }
    for (s, v) in series.iter().zip(&valid) {
        for w in v.windows(2) {
            let gap = w[1].0 - w[0].0;
            if gap > max_gap_s && w[1].0 > start && w[0].0 < end {
                return Err(ResampleError::Gap {
                    channel: s.name.to_string(),
                    from: w[0].0,
                    to: w[1].0,
                    gap,
                    limit: max_gap_s,
                });
            }
        }
    }
    let steps = ((end - start) * rate_hz + 1e-9).floor();
    if steps.is_nan() || steps >= MAX_GRID_STEPS as f64 {
        return Err(ResampleError::TooLong { steps, rate: rate_hz });
    }
    let n = steps as usize + 1;
    let time: Vec<f64> = (0..n).map(|k| start + k as f64 / rate_hz).collect();
    let f = series.len();
    let mut values = vec![0f32; n * f];
    for (c, (s, v)) in series.iter().zip(&valid).enumerate() {
        // j: the last valid sample at or before the grid time.
        let mut j = 0;
        for (k, &t) in time.iter().enumerate() {
            while j + 1 < v.len() && v[j + 1].0 <= t {
                j += 1;
            }
            let (t0, v0) = v[j];
            let x = match (s.interpolation, v.get(j + 1)) {
                (Interpolation::Linear, Some(&(t1, v1))) if t > t0 => v0 + (v1 - v0) * ((t - t0) / (t1 - t0)),
                _ => v0,
            };
            let x32 = x as f32;
            if !x32.is_finite() {
                return Err(ResampleError::OutOfRange { channel: s.name.to_string(), time: t, value: x });
            }
            values[k * f + c] = x32;
        }
    }
    Ok(Grid { time, values })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_rates_meet_on_the_common_span() {
        let fast_t: Vec<f64> = (0..=20).map(|i| 0.05 + i as f64 * 0.01).collect();
        let fast_v: Vec<f64> = fast_t.iter().map(|t| 10.0 * t).collect();
        let slow_t = [0.0, 0.1, 0.2, 0.3];
        let slow_v = [1.0, 2.0, f64::NAN, 4.0];
        let s = [
            Series { name: "fast", time: &fast_t, values: &fast_v, interpolation: Interpolation::Linear },
            Series { name: "slow", time: &slow_t, values: &slow_v, interpolation: Interpolation::Hold },
        ];
        let g = resample(&s, 20.0, 0.5).unwrap();
        // Span [0.05, 0.25]: 5 steps at 20 Hz.
        assert_eq!(g.time.len(), 5);
        assert!((g.time[4] - 0.25).abs() < 1e-12);
        let col = |c: usize| g.values.iter().skip(c).step_by(2).copied().collect::<Vec<f32>>();
        for (a, b) in col(0).iter().zip([0.5f32, 1.0, 1.5, 2.0, 2.5]) {
            assert!((a - b).abs() < 1e-6, "{a} {b}");
        }
        // Hold: 1 until 0.1, then 2 (the NaN at 0.2 is skipped).
        assert_eq!(col(1), vec![1.0, 2.0, 2.0, 2.0, 2.0]);
        let s2 = [Series { interpolation: Interpolation::Linear, ..s[1] }];
        let g = resample(&s2, 10.0, 0.5).unwrap();
        assert_eq!(g.values, vec![1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn csv_runs_with_dropped_rows_and_empty_cells_resample_when_asked() {
        use crate::data::{DataError, ReadOptions, read_run};
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("r.csv");
        // 10 Hz, the row at 0.2 s dropped, an empty cell of `b` at 0.4 s.
        std::fs::write(&p, "time,a,b\n0,0,1\n0.1,1,1\n0.3,3,2\n0.4,4,\n0.5,5,3\n").unwrap();
        let strict = read_run(&p, &ReadOptions::default()).unwrap_err();
        assert!(matches!(strict, DataError::NotNumeric { .. }), "{strict}");
        let opts = ReadOptions {
            resample: true,
            sample_rate_hz: Some(10.0),
            interpolation: vec![("b".into(), Interpolation::Hold)],
            ..Default::default()
        };
        let run = read_run(&p, &opts).unwrap();
        assert_eq!(run.len(), 6);
        let a: Vec<f32> = run.column(0);
        for (x, y) in a.iter().zip([0.0f32, 1.0, 2.0, 3.0, 4.0, 5.0]) {
            assert!((x - y).abs() < 1e-5, "{a:?}");
        }
        assert_eq!(run.column(1), vec![1.0, 1.0, 1.0, 2.0, 2.0, 3.0]);
        let err = read_run(&p, &ReadOptions { max_gap_s: Some(0.15), ..opts }).unwrap_err().to_string();
        assert!(err.contains("r.csv: cannot resample: channel `a` has no valid sample from 0.1 s to 0.3 s"), "{err}");
    }

    #[test]
    fn long_gaps_and_disjoint_spans_are_errors() {
        let t = [0.0, 0.1, 0.9, 1.0];
        let v = [0.0, 0.0, 0.0, 0.0];
        let s = [Series { name: "a", time: &t, values: &v, interpolation: Interpolation::Linear }];
        let e = resample(&s, 10.0, 0.5).unwrap_err();
        assert!(e.to_string().contains("channel `a` has no valid sample from 0.1 s to 0.9 s"), "{e}");
        assert!(resample(&s, 10.0, 1.0).is_ok());
        let t2 = [2.0, 3.0];
        let s = [s[0], Series { name: "b", time: &t2, values: &v[..2], interpolation: Interpolation::Hold }];
        assert!(matches!(resample(&s, 10.0, 1.0), Err(ResampleError::NoOverlap { .. })));
        let nan = [f64::NAN];
        let s = [Series { name: "c", time: &[0.0], values: &nan, interpolation: Interpolation::Hold }];
        assert!(matches!(resample(&s, 10.0, 1.0), Err(ResampleError::NoSamples { .. })));
    }
}
