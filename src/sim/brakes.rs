//! Hydraulic brakes actuated by a brake servo.
//!
//! The servo pushes the master cylinder (first-order response with a rate limit); after a dead
//! travel the pressure rises progressively with stroke, the lines add a small hydraulic lag, and
//! a proportioning valve lowers the rear pressure. Each wheel's brake torque capacity is its
//! circuit pressure times a gain (pad friction, piston area, disc radius).

/// Standard deviation (% of stroke) of a run's dead travel around its robot's own
/// (`InstanceParams::brake_dead_travel_pct`, itself 8 ± 1.5 % over the robots). The servo
/// re-homes its rest position at every start-up to within about a percent of its stroke, and the
/// pads' clearance after the last stop (knock-back, the fluid's and the pads' temperature) moves
/// the stroke at which pressure starts by as much again; so one robot's pressure at the 40 %
/// standstill hold varies by 0.5-1 bar (σ) from run to run, and its braking pressure with it.
/// With a fixed dead travel it varied by 0.02 bar (the sensor's noise is 0.05 bar): every robot
/// held one exact pressure of its own (12.4-13.4 bar on the train and knn robots, 14.5 bar on
/// robot 5, a level no training run came near), and the paper's score flagged robot 5's normal
/// runs on it. 1 % left robot 5's runs at 7-10 under `stl_ps_ft`; 2 % brought them to 5-10,
/// level with the upper normal runs of the other robots (README, "The simulator").
pub const DEAD_TRAVEL_RUN_SD: f64 = 2.0;

/// The dead travel (%) of one run of a robot whose own is `instance_pct`: that, moved by
/// [`DEAD_TRAVEL_RUN_SD`] times a draw from `rng`, kept within 1-30 % of the stroke.
pub fn run_dead_travel(instance_pct: f64, rng: &mut rand_chacha::ChaCha8Rng) -> f64 {
    (instance_pct + DEAD_TRAVEL_RUN_SD * super::noise::gauss(rng)).clamp(1.0, 30.0)
}

/// Brake system parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BrakeParams {
    /// Servo time constant, s, and rate limit, %/s.
    pub servo_tau: f64,
    pub servo_rate: f64,
    /// Stroke before pressure builds, %.
    pub dead_travel: f64,
    /// Pressure at full stroke, bar, and the progression exponent of the stroke-pressure map.
    pub p_max: f64,
    pub exponent: f64,
    /// Hydraulic lag, s.
    pub tau_hyd: f64,
    /// Rear / front pressure ratio.
    pub prop: f64,
    /// Brake torque per bar, front and rear wheel, N m/bar.
    pub gain_front: f64,
    pub gain_rear: f64,
}

/// Brake system state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Brakes {
    /// Servo position, % of stroke.
    pub pos: f64,
    pub p_front: f64,
    pub p_rear: f64,
}

impl BrakeParams {
    /// Static front pressure at stroke `pos` (%).
    pub fn pressure_at(&self, pos: f64) -> f64 {
        let u = ((pos - self.dead_travel) / (100.0 - self.dead_travel)).clamp(0.0, 1.0);
        self.p_max * u.powf(self.exponent)
    }
    /// Stroke (%) that gives front pressure `p` (inverse of [`BrakeParams::pressure_at`]).
    pub fn stroke_for(&self, p: f64) -> f64 {
        if p <= 0.0 {
            return 0.0;
        }
        let u = (p / self.p_max).clamp(0.0, 1.0).powf(1.0 / self.exponent);
        self.dead_travel + u * (100.0 - self.dead_travel)
    }
}

impl Brakes {
    /// Advances the servo towards `cmd` (%) and the pressures by `dt`.
    pub fn step(&mut self, p: &BrakeParams, dt: f64, cmd: f64) {
        let cmd = cmd.clamp(0.0, 100.0);
        let rate = ((cmd - self.pos) / p.servo_tau).clamp(-p.servo_rate, p.servo_rate);
        self.pos = (self.pos + rate * dt).clamp(0.0, 100.0);
        let a = (dt / p.tau_hyd).min(1.0);
        let pf = p.pressure_at(self.pos);
        self.p_front += a * (pf - self.p_front);
        self.p_rear += a * (pf * p.prop - self.p_rear);
    }

    /// Brake torque capacity of wheel `i` (`[fl, fr, rl, rr]`), N m.
    pub fn torque(&self, p: &BrakeParams, i: usize) -> f64 {
        if i < 2 { self.p_front.max(0.0) * p.gain_front } else { self.p_rear.max(0.0) * p.gain_rear }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: BrakeParams = BrakeParams {
        servo_tau: 0.03,
        servo_rate: 400.0,
        dead_travel: 8.0,
        p_max: 60.0,
        exponent: 1.4,
        tau_hyd: 0.02,
        prop: 0.72,
        gain_front: 0.7,
        gain_rear: 0.6,
    };

    #[test]
    fn dead_travel_progression_and_inverse() {
        assert_eq!(P.pressure_at(5.0), 0.0);
        assert!((P.pressure_at(100.0) - 60.0).abs() < 1e-9);
        for p in [0.5, 5.0, 20.0, 59.0] {
            assert!((P.pressure_at(P.stroke_for(p)) - p).abs() < 1e-9);
        }
    }

    #[test]
    fn pressure_follows_command_with_lag_and_rear_is_proportioned() {
        let mut b = Brakes::default();
        b.step(&P, 0.001, 50.0);
        assert!(b.p_front < 0.1);
        for _ in 0..1000 {
            b.step(&P, 0.001, 50.0);
        }
        let target = P.pressure_at(50.0);
        assert!((b.p_front - target).abs() < 0.01 * target);
        assert!((b.p_rear / b.p_front - 0.72).abs() < 1e-3);
        assert!(b.torque(&P, 0) > b.torque(&P, 3));
    }
}
