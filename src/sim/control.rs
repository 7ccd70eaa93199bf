//! The robot's own software: speed controller, path follower and the state estimate they use.
//!
//! The controllers see only what the robot measures (GPS, IMU, wheel speeds) and know only the
//! nominal design parameters, so instance deviations, a missing target or a defect show up in
//! how hard they have to work (currents, pressures, steering corrections).

use super::brakes::BrakeParams;
use super::trajectory::{Path, Projection};

/// Nominal parameters the controllers are configured with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlParams {
    /// Nominal mass (with target), kg, wheelbase, m, tire radius, m.
    pub mass: f64,
    pub wheelbase: f64,
    pub radius: f64,
    /// Speed PI gains, N per m/s and N per m.
    pub kp: f64,
    pub ki: f64,
    /// Drag and rolling-resistance feed-forward: N per (m/s)^2 and N.
    pub drag: f64,
    pub rolling: f64,
    /// Regeneration force the allocator counts on at speed, N.
    pub regen_force: f64,
    /// Nominal brake map and gains (the real ones differ per instance).
    pub brake: BrakeParams,
    /// Brake stroke held at standstill, %.
    pub hold_stroke: f64,
    /// Pure-pursuit lookahead: `clamp(la_time * v + la_min, la_min, la_max)`, m.
    pub la_time: f64,
    pub la_min: f64,
    pub la_max: f64,
    /// Steering command limit, rad.
    pub steer_max: f64,
}

/// Speed controller output.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SpeedOut {
    /// Total wheel torque demanded, N m (negative = braking).
    pub torque_total: f64,
    /// Motor torque command per rear wheel, N m.
    pub motor: f64,
    /// Brake servo command, %.
    pub brake: f64,
}

/// PI speed controller with feed-forward, a motor/brake allocator, traction control (drive
/// torque cut when a rear wheel spins) and an anti-lock function (brake pressure released when a
/// wheel's slip goes below -15 %). Both act on the robot's own slip estimate, so in heavy rain
/// they work visibly, and a faulty wheel-speed sensor can trigger them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedController {
    integ: f64,
    tcs: f64,
    abs: f64,
}

impl Default for SpeedController {
    fn default() -> Self {
        SpeedController { integ: 0.0, tcs: 1.0, abs: 1.0 }
    }
}

impl SpeedController {
    /// One control step of `dt` seconds.
    pub fn update(
        &mut self,
        p: &ControlParams,
        dt: f64,
        v_ref: f64,
        a_ref: f64,
        v_est: f64,
        slip: &[f64; 4],
    ) -> SpeedOut {
        let rear = slip[2].max(slip[3]);
        let tcs_target = if rear > 0.08 { (1.0 - 8.0 * (rear - 0.08)).max(0.3) } else { 1.0 };
        self.tcs = tcs_target.min(self.tcs + 0.01);
        let worst = slip.iter().cloned().fold(0.0, f64::min);
        let abs_target = if worst < -0.15 && v_est > 2.0 { (1.0 - 5.0 * (-0.15 - worst)).max(0.3) } else { 1.0 };
        self.abs = abs_target.min(self.abs + 0.02);
        if v_ref <= 0.0 && v_est < 0.6 {
            // Standstill: hold the brake, release the integrator.
            self.integ = 0.0;
            return SpeedOut { torque_total: 0.0, motor: 0.0, brake: p.hold_stroke };
        }
        let e = v_ref - v_est;
        let ff = p.mass * a_ref + p.drag * v_ref * v_ref + p.rolling * (v_ref / 0.5).min(1.0);
        let unsat = ff + p.kp * e + self.integ;
        let limit = 4.0 * p.mass;
        // Conditional integration (anti-windup).
        if unsat.abs() < limit || unsat.signum() != e.signum() {
            self.integ = (self.integ + p.ki * e * dt).clamp(-0.3 * limit, 0.3 * limit);
        }
        let force = unsat.clamp(-limit, limit);
        let regen = p.regen_force * (v_est / 3.0).clamp(0.0, 1.0);
        let (motor_force, brake_force) = if force >= -regen {
            (if force > 0.0 { force * self.tcs } else { force }, 0.0)
        } else {
            (-regen, -force - regen)
        };
        let brake = if brake_force > 0.0 {
            let gain = 2.0 * (p.brake.gain_front + p.brake.gain_rear * p.brake.prop);
            p.brake.stroke_for(self.abs * brake_force * p.radius / gain)
        } else {
            0.0
        };
        SpeedOut { torque_total: force * p.radius, motor: 0.5 * motor_force * p.radius, brake }
    }
}

/// Path follower output.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SteerOut {
    /// Steering command, rad (road wheel).
    pub cmd: f64,
    /// Demanded curvature, 1/m.
    pub kappa: f64,
    /// Lateral deviation, m, and heading error, rad.
    pub lateral: f64,
    pub heading_err: f64,
}

/// Pure-pursuit path follower.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PathFollower {
    hint: usize,
    last_cmd: f64,
}

impl PathFollower {
    /// Steering for the estimated pose `[x, y, psi]` at speed `v`; holds the last command when
    /// not `moving`.
    pub fn update(&mut self, p: &ControlParams, path: &Path, pose: [f64; 3], v: f64, moving: bool) -> SteerOut {
        let [x, y, psi] = pose;
        let pr: Projection = path.project(x, y, self.hint);
        self.hint = pr.seg;
        let heading_err = wrap(psi - pr.psi);
        if !moving {
            return SteerOut { cmd: self.last_cmd, kappa: 0.0, lateral: pr.lateral, heading_err };
        }
        let la = (p.la_time * v + p.la_min).clamp(p.la_min, p.la_max);
        let tgt = path.at(pr.s + la);
        let (dx, dy) = (tgt.x - x, tgt.y - y);
        let dist = dx.hypot(dy).max(0.5);
        let eta = wrap(dy.atan2(dx) - psi);
        let kappa = 2.0 * eta.sin() / dist;
        let cmd = (p.wheelbase * kappa).atan().clamp(-p.steer_max, p.steer_max);
        self.last_cmd = cmd;
        SteerOut { cmd, kappa, lateral: pr.lateral, heading_err }
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut a = a.rem_euclid(t);
    if a > std::f64::consts::PI {
        a -= t;
    }
    a
}

/// The robot's speed estimate: IMU acceleration integrated every sample, corrected by each GPS
/// velocity against the estimate of the time the fix was taken (the configured GPS latency), and
/// zero when all wheels stand still. A latency that differs from the configured one (it does, per
/// instance) leaves a small lag, as on the real robots.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SpeedEstimator {
    pub v: f64,
    hist: Vec<f64>,
    k: usize,
}

/// GPS latency the estimator is configured with, samples.
pub const GPS_LATENCY_CFG: usize = 8;

impl SpeedEstimator {
    /// Updates with measured longitudinal specific force, an optional new GPS speed, and
    /// whether the wheels report standstill.
    pub fn update(&mut self, dt: f64, accel_x: f64, gps: Option<f64>, standstill: bool) -> f64 {
        if self.hist.is_empty() {
            self.hist = vec![0.0; GPS_LATENCY_CFG + 1];
        }
        let len = self.hist.len();
        self.v += accel_x * dt;
        if let Some(g) = gps {
            let then = if self.k >= GPS_LATENCY_CFG { self.hist[(self.k - GPS_LATENCY_CFG) % len] } else { 0.0 };
            self.v += 0.35 * (g - then);
        }
        if standstill {
            self.v = 0.0;
        }
        self.v = self.v.max(0.0);
        self.hist[self.k % len] = self.v;
        self.k += 1;
        self.v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cp() -> ControlParams {
        ControlParams {
            mass: 374.0,
            wheelbase: 1.9,
            radius: 0.045,
            kp: 500.0,
            ki: 150.0,
            drag: 0.6,
            rolling: 55.0,
            regen_force: 500.0,
            brake: BrakeParams {
                servo_tau: 0.03,
                servo_rate: 400.0,
                dead_travel: 8.0,
                p_max: 60.0,
                exponent: 1.4,
                tau_hyd: 0.02,
                prop: 0.72,
                gain_front: 0.7,
                gain_rear: 0.6,
            },
            hold_stroke: 40.0,
            la_time: 0.8,
            la_min: 3.0,
            la_max: 25.0,
            steer_max: 0.4,
        }
    }

    #[test]
    fn allocator_uses_motor_then_regen_then_brake() {
        let p = cp();
        let mut c = SpeedController::default();
        let drive = c.update(&p, 0.01, 10.0, 2.0, 10.0, &[0.0; 4]);
        assert!(drive.motor > 0.0 && drive.brake == 0.0);
        let mut c = SpeedController::default();
        let soft = c.update(&p, 0.01, 10.0, -1.0, 10.0, &[0.0; 4]);
        assert!(soft.motor < 0.0 && soft.brake == 0.0, "{soft:?}");
        let mut c = SpeedController::default();
        let firm = c.update(&p, 0.01, 10.0, -5.0, 10.0, &[0.0; 4]);
        assert!(firm.brake > p.brake.dead_travel && firm.motor < 0.0, "{firm:?}");
        let hold = c.update(&p, 0.01, 0.0, 0.0, 0.1, &[0.0; 4]);
        assert_eq!(hold.brake, p.hold_stroke);
    }

    #[test]
    fn traction_control_and_anti_lock_reduce_their_actuator() {
        let p = cp();
        let free = SpeedController::default().update(&p, 0.01, 10.0, 2.0, 8.0, &[0.0; 4]);
        let mut c = SpeedController::default();
        let spin = c.update(&p, 0.01, 10.0, 2.0, 8.0, &[0.0, 0.0, 0.3, 0.1]);
        assert!(spin.motor < 0.5 * free.motor, "{spin:?} {free:?}");
        let firm = SpeedController::default().update(&p, 0.01, 10.0, -5.0, 10.0, &[0.0; 4]);
        let mut c = SpeedController::default();
        let locked = c.update(&p, 0.01, 10.0, -5.0, 10.0, &[-0.4, 0.0, 0.0, 0.0]);
        assert!(locked.brake < firm.brake, "{locked:?} {firm:?}");
    }

    #[test]
    fn pure_pursuit_steers_back_to_the_path() {
        let path = super::super::trajectory::plan(
            &super::super::spec::Trajectory::Straight { v_max_kmh: 30.0 },
            1000,
            &mut super::super::noise::stream(1, 1),
        )
        .path;
        let mut f = PathFollower::default();
        let right_of_path = f.update(&cp(), &path, [10.0, -0.5, 0.0], 8.0, true);
        assert!(right_of_path.cmd > 0.0 && right_of_path.lateral < 0.0);
        let mut f = PathFollower::default();
        let left = f.update(&cp(), &path, [10.0, 0.5, 0.0], 8.0, true);
        assert!(left.cmd < 0.0);
        assert!((wrap(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
    }
}
