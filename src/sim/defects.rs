//! How each defect (and normal wear) changes the robot's physical parameters or its sensors.
//!
//! | defect | severity | physical change | channels it shows in |
//! |---|---|---|---|
//! | `steering` | play, mm (0.8 = paper's missed case, 1.6 = severe) | dead band of `play / lever` rad between servo and wheels | steering angle vs servo position, servo current, yaw rate, path deviation, heading error, desired curvature |
//! | `tire` | radius eccentricity, mm | rolling radius `R - 1.25 e + e cos(theta) + 0.25 e cos 2 theta` (wear only removes rubber, so the peak stays at `R`); the axle rises and falls by the same | that wheel's speed and slip (once-per-revolution ripple, and an offset of `1.25 e / R`), accel_z at the wheel frequency |
//! | `damper` | fraction of pressure lost, 0..1 | damping of that corner times `(1 - s)^3` (a damper short of gas pressure aerates and cavitates, so its damping falls faster than the pressure; calibrated so that half the pressure lost shows as much as the mildest worn tire, see `sim::tests`; its wheel hops at ~25-30 Hz, the wheel load varies, and through the loaded rolling radius so do that wheel's speed and slip) | that wheel's speed and slip, accel_z ringing after brake onset and at the stop |
//! | `rear_wss` | gain drift at run end, % | sensor gain `1 + s(t)`, offset `0.01 s(t)` m/s, drifting with a random walk | that rear wheel's speed and slip |
//! | `front_wss` | looseness, 0..1 | lost pulses (reads low), spikes, and above 0.6 dropouts (reads 0); more on rough road and at speed | that front wheel's speed and slip |
//! | `battery` | fraction of a cell's voltage lost, 0..1 | OCV one cell lower, +30 % resistance, superlinear extra sag, self-discharge, heat | battery voltage (offset and sag under load), battery temperature slope |
//! | `frozen` | fraction of the run stuck, 0..1 | none: the sensor's driver stops updating (the logged value holds its last reading) or the sensor dies (logs 0) from `(1 - s)` of the run to its end; the robot's controllers keep their own inputs (a logging-side fault) | one of [`FROZEN_CHANNELS`], drawn per run |
//!
//! Normal wear (`RunSpec::wear` 0..1) moves the same parameters a little (0.25 mm play, 0.12 mm
//! runout, 12 % damper, 5 % brake, 15 % battery resistance at wear 1), which is what separates the
//! paper's "just maintained" training runs from "normal operation" runs.

use super::channels::idx;
use super::noise::{Ou, gauss, uniform};
use super::spec::{DefectKind, RunSpec};
use rand_chacha::ChaCha8Rng;

/// Physical parameter changes from the defect and the wear of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Effects {
    /// Extra steering play, mm.
    pub play_mm: f64,
    /// Tire eccentricity per wheel, mm (on top of the instance's runout), and whether that
    /// wheel's wear is uneven (reduces its mean radius).
    pub ecc_mm: [f64; 4],
    pub uneven: [bool; 4],
    /// Damper factor per corner.
    pub damper: [f64; 4],
    pub brake_gain: f64,
    pub battery_r: f64,
    /// Shorted-cell severity.
    pub short: f64,
}

impl Effects {
    pub fn new(spec: &RunSpec) -> Self {
        let w = spec.wear;
        let mut e = Effects {
            play_mm: 0.25 * w,
            ecc_mm: [0.04 + 0.12 * w; 4],
            uneven: [false; 4],
            damper: [1.0 - 0.12 * w; 4],
            brake_gain: 1.0 - 0.05 * w,
            battery_r: 1.0 + 0.15 * w,
            short: 0.0,
        };
        if let Some(d) = &spec.defect {
            let c = d.corner.index();
            match d.kind {
                DefectKind::Steering => e.play_mm += d.severity,
                DefectKind::Tire => {
                    e.ecc_mm[c] += d.severity;
                    e.uneven[c] = true;
                }
                DefectKind::Damper => e.damper[c] *= (1.0 - d.severity.clamp(0.0, 1.0)).powi(3),
                DefectKind::Battery => e.short = d.severity.clamp(0.0, 1.0),
                DefectKind::RearWss | DefectKind::FrontWss | DefectKind::Frozen => {}
            }
        }
        e
    }
}

/// A faulty wheel-speed sensor, applied to the logged value.
#[derive(Debug, Clone)]
pub(crate) enum SensorFault {
    /// Gain/offset drift of a rear sensor.
    Drift {
        wheel: usize,
        /// Drift at run end as a fraction (severity / 100), with a random sign.
        end: f64,
        walk: Ou,
        duration: f64,
    },
    /// Loose front sensor: dropouts and spikes.
    Loose { wheel: usize, looseness: f64, dropout_left: usize },
}

impl SensorFault {
    /// The fault of `spec`, if it has a sensor defect.
    pub fn new(spec: &RunSpec, rng: &mut ChaCha8Rng) -> Option<Self> {
        let d = spec.defect.as_ref()?;
        match d.kind {
            DefectKind::RearWss => {
                let sign = if uniform(rng, 0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
                Some(SensorFault::Drift {
                    wheel: d.corner.index(),
                    end: sign * d.severity / 100.0,
                    walk: Ou::new(0.15, 4.0, 0.01, rng),
                    duration: spec.duration_s.max(1.0),
                })
            }
            DefectKind::FrontWss => {
                Some(SensorFault::Loose { wheel: d.corner.index(), looseness: d.severity, dropout_left: 0 })
            }
            _ => None,
        }
    }

    /// Applies the fault to the four measured wheel speeds at time `t`, given the vibration
    /// (unsprung acceleration, m/s^2) at each wheel and the vehicle speed.
    pub fn apply(&mut self, t: f64, speeds: &mut [f64; 4], vib: &[f64; 4], v: f64, rng: &mut ChaCha8Rng) {
        match self {
            SensorFault::Drift { wheel, end, walk, duration } => {
                // Drift grows over the run (sensor warming up, magnet gap creeping) with a
                // wandering component; the gain and a proportional offset both move.
                let frac = (t / *duration).clamp(0.0, 1.0);
                let drift = *end * (frac + walk.step(rng) * frac.sqrt());
                let w = *wheel;
                // Offset of 0.02 m/s per % of drift, only while the wheel turns (a pulse
                // sensor reads zero at standstill whatever its gain).
                speeds[w] = speeds[w] * (1.0 + drift) + 2.0 * drift * (v / 2.0).clamp(0.0, 1.0);
            }
            SensorFault::Loose { wheel, looseness, dropout_left } => {
                let w = *wheel;
                let shake = (vib[w].abs() / 15.0 + (v / 14.0).min(1.5)) * *looseness;
                if *dropout_left > 0 {
                    *dropout_left -= 1;
                    speeds[w] = 0.0;
                    return;
                }
                // Looser mounting: the head moves more and more often. A small movement of the
                // head loses part of the pulses of a sample (reads low); only a sensor hanging
                // loose loses the signal entirely (reads 0). The head hitting its bracket gives
                // spikes.
                let l = *looseness;
                let p_event = 0.03 * shake * l;
                let u = uniform(rng, 0.0, 1.0);
                if u < 0.2 * p_event && l > 0.6 {
                    *dropout_left = 1 + (uniform(rng, 0.0, 5.0) * l) as usize;
                    speeds[w] = 0.0;
                } else if u < 0.6 * p_event {
                    speeds[w] *= 1.0 - l * uniform(rng, 0.1, 0.5);
                } else if u < p_event {
                    let sign = if gauss(rng) > 0.0 { 1.0 } else { -1.0 };
                    speeds[w] += sign * l * (0.3 + 0.5 * gauss(rng).abs());
                } else {
                    speeds[w] += 0.03 * shake * gauss(rng);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::noise::stream;
    use crate::sim::spec::{Corner, Defect};

    #[test]
    fn effects_scale_with_severity_and_wear() {
        let mut s = RunSpec::checkup(1, 1);
        s.wear = 0.0;
        let base = Effects::new(&s);
        s.defect = Some(Defect { kind: DefectKind::Damper, severity: 0.9, corner: Corner::Rl });
        let d = Effects::new(&s);
        assert!(d.damper[2] < 0.3 && d.damper[0] == base.damper[0]);
        // Half the pressure lost leaves an eighth of the damping (the cube law).
        s.defect = Some(Defect { kind: DefectKind::Damper, severity: 0.5, corner: Corner::Rl });
        assert!((Effects::new(&s).damper[2] - base.damper[2] / 8.0).abs() < 1e-12);
        s.defect = None;
        s.wear = 1.0;
        let worn = Effects::new(&s);
        assert!(worn.play_mm > base.play_mm && worn.damper[0] < base.damper[0]);
    }

    #[test]
    fn loose_sensor_drops_out_and_spikes_more_when_looser() {
        let count = |looseness: f64| {
            let mut s = RunSpec::checkup(1, 1);
            s.defect = Some(Defect { kind: DefectKind::FrontWss, severity: looseness, corner: Corner::Fr });
            let mut rng = stream(3, 3);
            let mut f = SensorFault::new(&s, &mut rng).unwrap();
            let mut bad = 0;
            for k in 0..5000 {
                let mut v = [10.0; 4];
                f.apply(k as f64 * 0.01, &mut v, &[5.0; 4], 10.0, &mut rng);
                assert_eq!(v[0], 10.0);
                if (v[1] - 10.0).abs() > 0.3 {
                    bad += 1;
                }
            }
            bad
        };
        let (a, b) = (count(0.3), count(1.0));
        assert!(a > 5 && b > 2 * a, "{a} {b}");
    }
}

/// The channels a `frozen` defect can hit, one drawn per run: sensors of every subsystem.
pub const FROZEN_CHANNELS: &[usize] = &[
    idx::YAW_RATE,
    idx::ACCEL_Z,
    idx::WHEEL_SPEED_RL,
    idx::STEER_ANGLE,
    idx::BRAKE_P_FRONT,
    idx::BATTERY_V,
    idx::MOTOR_I_RR,
];

/// A stuck sensor (`frozen` defect), applied to the logged row.
#[derive(Debug, Clone, PartialEq)]
pub struct Freeze {
    /// Index of the stuck channel.
    pub channel: usize,
    /// First time step whose value is stuck.
    pub onset: usize,
    /// Dead (logs 0) rather than frozen at the last reading.
    pub dead: bool,
    held: Option<f64>,
}

impl Freeze {
    /// The stuck sensor of `spec` (`n` time steps), if its defect is `frozen`.
    pub fn new(spec: &RunSpec, n: usize, rng: &mut ChaCha8Rng) -> Option<Self> {
        let d = spec.defect.as_ref()?;
        if d.kind != DefectKind::Frozen {
            return None;
        }
        let pick = ((uniform(rng, 0.0, 1.0) * FROZEN_CHANNELS.len() as f64) as usize).min(FROZEN_CHANNELS.len() - 1);
        let stuck = (d.severity.clamp(0.0, 1.0) * n as f64).round() as usize;
        Some(Freeze {
            channel: FROZEN_CHANNELS[pick],
            onset: n - stuck.min(n),
            dead: uniform(rng, 0.0, 1.0) < 0.5,
            held: None,
        })
    }

    /// Applies the fault to time step `k`'s logged `row`.
    pub fn apply(&mut self, k: usize, row: &mut [f64]) {
        if k < self.onset {
            return;
        }
        let v = if self.dead { 0.0 } else { *self.held.get_or_insert(row[self.channel]) };
        row[self.channel] = v;
    }
}
