//! Time-axis checks shared by the CSV and Parquet readers.

use std::path::Path;

use super::{DataError, Location};

/// Relative tolerance on the sample rate (1 %): a run off by more is likely resampled or logged
/// with the wrong clock, and a model trained at one rate reads it as a different manoeuvre.
pub const RATE_TOLERANCE: f64 = 0.01;

/// A single step further than this factor from the median step (either way) means dropped or
/// duplicated samples: the window would no longer span a fixed duration.
const IRREGULAR_FACTOR: f64 = 1.5;

/// Sample rate in Hz from the median time step, `None` for fewer than two samples.
pub fn estimate_sample_rate(time: &[f64]) -> Option<f64> {
    let m = median_step(time)?;
    (m > 0.0).then(|| 1.0 / m)
}

fn median_step(time: &[f64]) -> Option<f64> {
    if time.len() < 2 {
        return None;
    }
    let mut d: Vec<f64> = time.windows(2).map(|w| w[1] - w[0]).collect();
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// Checks that time strictly increases, is evenly sampled, and (if given) matches `expected_hz`.
pub(crate) fn check_time_axis(
    path: &Path,
    time: &[f64],
    locate: &dyn Fn(usize) -> Location,
    expected_hz: Option<f64>,
) -> Result<(), DataError> {
    for (i, w) in time.windows(2).enumerate() {
        // Values are finite here (the readers reject NaN/inf), so `<=` also covers equality.
        if w[1] <= w[0] {
            return Err(DataError::TimeNotIncreasing {
                path: path.to_path_buf(),
                at: locate(i + 1),
                time: w[1],
                previous: w[0],
            });
        }
    }
    let Some(median) = median_step(time) else {
        return Ok(());
    };
    for (i, w) in time.windows(2).enumerate() {
        let step = w[1] - w[0];
        if step > median * IRREGULAR_FACTOR || step < median / IRREGULAR_FACTOR {
            return Err(DataError::IrregularSampling { path: path.to_path_buf(), at: locate(i + 1), step, median });
        }
    }
    if let Some(expected) = expected_hz {
        let found = 1.0 / median;
        if ((found - expected) / expected).abs() > RATE_TOLERANCE {
            return Err(DataError::SampleRate { path: path.to_path_buf(), found, expected });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(i: usize) -> Location {
        Location::Line(i as u64 + 2)
    }

    #[test]
    fn rate_from_median_step() {
        let t: Vec<f64> = (0..101).map(|i| i as f64 * 0.01).collect();
        assert!((estimate_sample_rate(&t).unwrap() - 100.0).abs() < 1e-6);
        assert_eq!(estimate_sample_rate(&[1.0]), None);
    }

    #[test]
    fn rejects_repeated_time_with_line() {
        let err = check_time_axis(Path::new("r.csv"), &[0.0, 0.01, 0.01], &line, None).unwrap_err();
        assert!(matches!(err, DataError::TimeNotIncreasing { at: Location::Line(4), .. }), "{err}");
    }

    #[test]
    fn rejects_gap_and_wrong_rate() {
        let mut t: Vec<f64> = (0..50).map(|i| i as f64 * 0.01).collect();
        t.extend((52..80).map(|i| i as f64 * 0.01));
        let err = check_time_axis(Path::new("r.csv"), &t, &line, None).unwrap_err();
        assert!(matches!(err, DataError::IrregularSampling { .. }), "{err}");
        let t: Vec<f64> = (0..50).map(|i| i as f64 * 0.0102).collect();
        let err = check_time_axis(Path::new("r.csv"), &t, &line, Some(100.0)).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("98.0392") && msg.contains("100.0000"), "{msg}");
        // 0.5 % off is accepted.
        let t: Vec<f64> = (0..50).map(|i| i as f64 * 0.01005).collect();
        check_time_axis(Path::new("r.csv"), &t, &line, Some(100.0)).unwrap();
    }
}
