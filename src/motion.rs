//! The robot's motion during a run, for the trajectory figure (the paper's Fig. 2: position and
//! velocity of the checkup run over time): which channels hold the speed and the position, and
//! the [`Motion`] of a run read from them.
//!
//! Data without a position channel (the simulator logs none: its robot knows only its lateral
//! deviation from the path) gets the position along the path as the speed integrated over time
//! (trapezoid rule), which is what the robot's odometry would report.

use crate::data::Run;
pub use crate::report::{Motion, TrajectoryPlot};

/// The speed channel of the simulator's runs (GPS velocity along the vehicle axis).
pub const SIM_SPEED_CHANNEL: &str = "gps_velocity_lon_mps";

/// Which channels a trajectory is drawn from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MotionChannels {
    /// Speed along the path, m/s.
    pub speed: String,
    /// Position along the path, m; `None`: integrate the speed.
    pub position: Option<String>,
}

impl Default for MotionChannels {
    /// The simulator's names: speed [`SIM_SPEED_CHANNEL`], position integrated from it.
    fn default() -> Self {
        MotionChannels { speed: SIM_SPEED_CHANNEL.to_string(), position: None }
    }
}

impl MotionChannels {
    /// The named channels `channels` lacks (empty: a trajectory can be drawn).
    pub fn missing<'a>(&'a self, channels: &[String]) -> Vec<&'a str> {
        std::iter::once(self.speed.as_str())
            .chain(self.position.as_deref())
            .filter(|n| !channels.iter().any(|c| c == n))
            .collect()
    }

    /// Where the position comes from, in words.
    pub fn position_source(&self) -> String {
        match &self.position {
            Some(p) => p.clone(),
            None => format!("{} integrated over time", self.speed),
        }
    }
}

/// The motion of `run` from the channels `ch` names; `None` when the run lacks one of them.
/// Missing speed samples (NaN) add no distance.
pub fn motion(run: &Run, ch: &MotionChannels) -> Option<Motion> {
    let idx = |name: &str| run.channels.iter().position(|c| c == name);
    let speed: Vec<f64> = run.column(idx(&ch.speed)?).into_iter().map(f64::from).collect();
    let position_m = match &ch.position {
        Some(p) => run.column(idx(p)?).into_iter().map(f64::from).collect(),
        None => integrate(&run.time, &speed),
    };
    Some(Motion {
        run: run.source.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
        time_s: run.time.clone(),
        position_m,
        speed_mps: speed,
    })
}

/// The trajectory figure of `run` with `references` behind it (those lacking a channel are left
/// out); `None` when `run` lacks one of the channels.
pub fn trajectory_plot(
    run: &Run,
    anomalous: Option<bool>,
    references: &[&Run],
    ch: &MotionChannels,
) -> Option<TrajectoryPlot> {
    Some(TrajectoryPlot {
        run: motion(run, ch)?,
        anomalous,
        references: references.iter().filter_map(|r| motion(r, ch)).collect(),
        position_source: ch.position_source(),
        speed_source: ch.speed.clone(),
    })
}

/// `[T]` running integral of `v` over `t` by the trapezoid rule, from 0; an interval with a
/// non-finite end adds nothing.
pub fn integrate(t: &[f64], v: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(t.len());
    let mut acc = 0.0;
    for i in 0..t.len().min(v.len()) {
        if i > 0 {
            let step = 0.5 * (v[i] + v[i - 1]) * (t[i] - t[i - 1]);
            if step.is_finite() {
                acc += step;
            }
        }
        out.push(acc);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrated_position_of_a_constant_and_a_ramp() {
        let t: Vec<f64> = (0..11).map(|i| i as f64 * 0.1).collect();
        let p = integrate(&t, &[2.0; 11]);
        assert!((p[10] - 2.0).abs() < 1e-12 && p[0] == 0.0);
        // v = t: distance t²/2, exact for the trapezoid rule on a linear speed.
        let p = integrate(&t, &t);
        assert!((p[10] - 0.5).abs() < 1e-12, "{}", p[10]);
        let mut v = vec![1.0; 11];
        v[5] = f64::NAN;
        let p = integrate(&t, &v);
        assert!((p[10] - 0.8).abs() < 1e-12, "the two intervals touching the gap add nothing: {}", p[10]);
    }

    #[test]
    fn motion_needs_its_channels() {
        let run = Run {
            source: "runs/test_001.csv".into(),
            channels: vec!["a".into(), SIM_SPEED_CHANNEL.into()],
            time: vec![0.0, 1.0, 2.0],
            values: vec![0.0, 1.0, 0.0, 3.0, 0.0, 5.0],
        };
        let m = motion(&run, &MotionChannels::default()).unwrap();
        assert_eq!(
            (m.run.as_str(), m.speed_mps.clone(), m.position_m.clone()),
            ("test_001", vec![1.0, 3.0, 5.0], vec![0.0, 2.0, 6.0])
        );
        let with_pos = MotionChannels { speed: SIM_SPEED_CHANNEL.into(), position: Some("a".into()) };
        assert_eq!(motion(&run, &with_pos).unwrap().position_m, vec![0.0; 3]);
        let other = MotionChannels { speed: "v".into(), position: Some("x".into()) };
        assert!(motion(&run, &other).is_none());
        assert_eq!(other.missing(&run.channels), ["v", "x"]);
        assert!(MotionChannels::default().missing(&run.channels).is_empty());
    }
}
