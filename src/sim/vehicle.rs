//! The plant: planar vehicle dynamics (longitudinal, lateral, yaw) of the flat platform on four
//! tires, with wheel spin dynamics, a quarter-car per corner, the steering, brake and drive
//! subsystems and the battery.
//!
//! Integration is semi-implicit Euler at the sub-step (1 ms). The stiff part, the wheel spin
//! against the tire's slip stiffness (time constants well below 1 ms at low speed), is updated
//! linearly implicitly with the tire's secant stiffness, which is unconditionally stable; the
//! brake is a friction torque that can lock the wheel (static friction at standstill).

use super::brakes::{BrakeParams, Brakes};
use super::conditions::{Environment, RoadProfile};
use super::defects::Effects;
use super::instance::InstanceParams;
use super::powertrain::{Battery, BatteryParams, Motor, MotorParams};
use super::spec::RunSpec;
use super::steering::{Steering, SteeringParams};
use super::suspension::{QuarterCar, QuarterCarParams};
use super::tire::{TireParams, tire_force};

/// Standard gravity, m/s^2.
pub const G: f64 = 9.81;
/// Platform mass and target mass, kg (paper).
pub const M_PLATFORM: f64 = 264.0;
pub const M_TARGET: f64 = 110.0;
/// Wheelbase and track width, m.
pub const WHEELBASE: f64 = 1.9;
pub const TRACK: f64 = 1.25;
/// Nominal tire radius, m (full-rubber wheels inside a 98 mm high platform).
pub const R_NOMINAL: f64 = 0.045;
/// IMU position relative to the platform centre (forward, left), m.
pub const IMU_POS: [f64; 2] = [0.45, 0.25];
/// Change of the effective rolling radius per unit of extra tire deflection (about 1/3 for a
/// solid tire: the contact patch lengthens, the radius to the ground point shortens less).
const LOADED_RADIUS_FACTOR: f64 = 0.33;
/// Mean rolling-radius loss of an unevenly worn tire per unit of its eccentricity `e`. Its
/// radius around the wheel is `R - 1.25 e + e (cos θ + 0.25 cos 2θ)`: wear only removes rubber,
/// so the profile's peak (1.25 e) sits at the new radius `R` and the mean lies 1.25 e below it.
/// The wheel then turns faster than its neighbours by `1.25 e / R` (3.6 % at 1.3 mm on the 45 mm
/// tire), which is the slip the paper finds among a worn tire's most anomalous channels.
pub const UNEVEN_WEAR_MEAN_LOSS: f64 = 1.25;

/// All physical parameters of one run's robot.
#[derive(Debug, Clone)]
pub struct PlantParams {
    pub mass: f64,
    pub iz: f64,
    /// Distances CG to front and rear axle, m, and CG height, m.
    pub a: f64,
    pub b: f64,
    pub h: f64,
    /// Wheel positions relative to the CG, `[fl, fr, rl, rr]`.
    pub wx: [f64; 4],
    pub wy: [f64; 4],
    pub fz_static: [f64; 4],
    pub qc: [QuarterCarParams; 4],
    pub tire: TireParams,
    /// Mean rolling radius, m, eccentricity amplitude, m, and its phase per wheel.
    pub radius: [f64; 4],
    pub ecc: [f64; 4],
    pub ecc_phase: [f64; 4],
    pub inertia: [f64; 4],
    pub f_rr: f64,
    /// Drag area and side-force area (C A), m^2; side-force centre behind the CG, m.
    pub cda: f64,
    pub cya: f64,
    pub cp_behind: f64,
    pub air_density: f64,
    pub steer: SteeringParams,
    /// Wheel alignment error, rad; pneumatic + caster trail, m.
    pub align: f64,
    pub trail: f64,
    pub brake: BrakeParams,
    pub motor: [MotorParams; 2],
    pub battery: BatteryParams,
    pub aux_power: f64,
    pub ambient_c: f64,
    /// Road slope in the site frame (rise per metre along x, y).
    pub slope_xy: [f64; 2],
}

impl PlantParams {
    /// Combines the instance, the conditions, target, wear and defect of `spec`.
    #[allow(clippy::needless_range_loop)]
    pub fn new(inst: &InstanceParams, env: &Environment, spec: &RunSpec, fx: &Effects) -> Self {
        let (m_t, h_t, iz_t) = if spec.target {
            (M_TARGET, 0.55, M_TARGET * (4.2f64.powi(2) + 1.8f64.powi(2)) / 12.0)
        } else {
            (0.0, 0.0, 0.0)
        };
        let m_p = M_PLATFORM + inst.mass_offset_kg;
        let mass = m_p + m_t;
        let h = (m_p * 0.055 + m_t * h_t) / mass;
        let iz = m_p * (2.95f64.powi(2) + 1.69f64.powi(2)) / 12.0 + iz_t;
        // The target sits slightly behind the platform centre.
        let x_cg = inst.cg_offset_m - if spec.target { 0.08 * m_t / mass } else { 0.0 };
        let a = WHEELBASE / 2.0 - x_cg;
        let b = WHEELBASE - a;
        let wx = [a, a, -b, -b];
        let wy = [TRACK / 2.0, -TRACK / 2.0, TRACK / 2.0, -TRACK / 2.0];
        let fz_f = mass * G * b / (2.0 * WHEELBASE);
        let fz_r = mass * G * a / (2.0 * WHEELBASE);
        let fz_static = [fz_f, fz_f, fz_r, fz_r];
        let cold = (20.0 - env.ambient_c).max(0.0);
        let tire_k = inst.tire_stiffness_scale * (1.0 + 0.006 * cold);
        let m_u = [6.0, 6.0, 9.0, 9.0];
        let mut qc = [QuarterCarParams { m_s: 1.0, m_u: 1.0, k_s: 0.0, c_s: 0.0, k_t: 0.0, c_t: 0.0 }; 4];
        for i in 0..4 {
            qc[i] = QuarterCarParams {
                m_s: (fz_static[i] / G - m_u[i]).max(10.0),
                m_u: m_u[i],
                k_s: 55_000.0 * inst.spring_scale[i],
                c_s: 1_300.0 * inst.damper_scale[i] * fx.damper[i],
                k_t: 150_000.0 * tire_k,
                c_t: 60.0,
            };
        }
        let mut radius = [0.0; 4];
        let mut ecc = [0.0; 4];
        for i in 0..4 {
            let e = fx.ecc_mm[i] * 1e-3;
            // Uneven wear only removes rubber: the worn tire's largest radius is at most its
            // new one, so its mean radius drops by the profile's peak, 1.25 e (the peak of
            // `cos + 0.25 cos 2`), below the instance's own radius.
            let wear_loss = if fx.uneven[i] { UNEVEN_WEAR_MEAN_LOSS * e } else { 0.0 };
            radius[i] = inst.tire_radius_m[i] - wear_loss;
            ecc[i] = e;
        }
        let play_mm = inst.steer_play_mm + fx.play_mm;
        let steer = SteeringParams {
            rate: inst.steer_rate_dps.to_radians(),
            tau: inst.steer_tau_s,
            play: play_mm / inst.steer_lever_mm,
            c_free_moving: 30.0,
            c_free_standing: 400.0,
            amps_per_nm: 0.12,
            amps_friction: 0.25,
            amps_per_acc: 0.0015,
            max_current: 8.0,
        };
        let brake = BrakeParams {
            servo_tau: 0.03,
            servo_rate: 350.0,
            dead_travel: inst.brake_dead_travel_pct,
            p_max: 60.0,
            exponent: 1.4,
            tau_hyd: 0.025,
            prop: inst.brake_prop,
            gain_front: 0.75 * inst.brake_gain_scale * fx.brake_gain * env.brake_wet_factor,
            gain_rear: 0.65 * inst.brake_gain_scale * fx.brake_gain * env.brake_wet_factor,
        };
        let motor = |s: f64| MotorParams {
            kt: 0.25 * s,
            t_max: 32.0,
            p_max: 11_000.0,
            t_regen_max: 9.0,
            tau: 0.006,
            r_winding: 0.012,
            efficiency: 0.9,
        };
        let battery = BatteryParams {
            capacity_ah: inst.battery_capacity_ah,
            r0_25: 0.012 * inst.battery_r_scale * fx.battery_r,
            r1: 0.008,
            tau1: 12.0,
            c_th: 16_000.0,
            h_th: 6.0,
            short: fx.short,
        };
        PlantParams {
            mass,
            iz,
            a,
            b,
            h,
            wx,
            wy,
            fz_static,
            qc,
            tire: TireParams { cx: 20.0 * tire_k, cy: 11.0 * tire_k, mu: env.mu },
            radius,
            ecc,
            ecc_phase: inst.runout_phase,
            inertia: [0.004, 0.004, 0.009, 0.009],
            f_rr: 0.014 * (1.0 + 0.01 * cold) + env.water_rr,
            cda: 0.12 + if spec.target { 0.95 } else { 0.0 },
            cya: 0.3 + if spec.target { 4.0 } else { 0.0 },
            cp_behind: if spec.target { 0.15 } else { 0.0 },
            air_density: env.air_density,
            steer,
            align: inst.steer_align_deg.to_radians(),
            trail: 0.022,
            brake,
            motor: [motor(inst.motor_kt_scale[0]), motor(inst.motor_kt_scale[1])],
            battery,
            aux_power: inst.aux_power_w,
            ambient_c: env.ambient_c,
            slope_xy: env.track.slope_xy,
        }
    }
}

/// Commands held over one control period.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Inputs {
    /// Steering servo command, rad.
    pub steer_cmd: f64,
    /// Disturbance torque on the steered wheels (road kicks), N m.
    pub steer_dist: f64,
    /// Brake servo command, %.
    pub brake_cmd: f64,
    /// Motor torque commands, rear left / rear right, N m at the wheel.
    pub motor_cmd: [f64; 2],
    /// Wind in the site frame, m/s.
    pub wind_xy: [f64; 2],
}

/// The plant state.
#[derive(Debug, Clone)]
pub struct Plant {
    pub x: f64,
    pub y: f64,
    pub psi: f64,
    pub vx: f64,
    pub vy: f64,
    pub r: f64,
    /// Non-gravitational acceleration per unit mass in the body frame (what an ideal
    /// accelerometer fixed to the road plane would read), m/s^2.
    pub fx_sp: f64,
    pub fy_sp: f64,
    pub omega: [f64; 4],
    pub theta: [f64; 4],
    pub qc: [QuarterCar; 4],
    pub fz: [f64; 4],
    pub tire_fy: [f64; 4],
    zr_prev: [f64; 4],
    pub steer: Steering,
    pub brakes: Brakes,
    pub motors: [Motor; 2],
    pub battery: Battery,
    /// Distance travelled, m.
    pub dist: f64,
}

impl Plant {
    pub fn new(p: &PlantParams, env: &Environment, y0: f64, psi0: f64) -> Self {
        Plant {
            x: 0.0,
            y: y0,
            psi: psi0,
            vx: 0.0,
            vy: 0.0,
            r: 0.0,
            fx_sp: 0.0,
            fy_sp: 0.0,
            omega: [0.0; 4],
            theta: [0.0; 4],
            qc: [QuarterCar::default(); 4],
            fz: p.fz_static,
            tire_fy: [0.0; 4],
            zr_prev: [f64::NAN; 4],
            steer: Steering::default(),
            brakes: Brakes {
                pos: 40.0,
                p_front: p.brake.pressure_at(40.0),
                p_rear: p.brake.pressure_at(40.0) * p.brake.prop,
            },
            motors: [Motor::default(); 2],
            battery: Battery::new(&p.battery, env.soc0, env.battery_temp0_c),
            dist: 0.0,
        }
    }

    /// Road slope along the heading (grade, rise per metre) and across it (left side up).
    pub fn slope_body(&self, p: &PlantParams) -> (f64, f64) {
        let (s, c) = self.psi.sin_cos();
        let [sx, sy] = p.slope_xy;
        (sx * c + sy * s, -sx * s + sy * c)
    }

    /// Body pitch (nose up) and roll (left side up) from the corner heaves, rad.
    pub fn pitch_roll(&self) -> (f64, f64) {
        let q = &self.qc;
        let pitch = ((q[0].z_s + q[1].z_s) - (q[2].z_s + q[3].z_s)) / (2.0 * WHEELBASE);
        let roll = ((q[0].z_s + q[2].z_s) - (q[1].z_s + q[3].z_s)) / (2.0 * TRACK);
        (pitch, roll)
    }

    /// True IMU quantities where the IMU sits (ahead of and left of the centre, so that it
    /// feels pitch and roll motion, not only heave): specific force x, y, z and yaw rate.
    pub fn imu_truth(&self) -> [f64; 4] {
        let (pitch, roll) = self.pitch_roll();
        // Bilinear interpolation of the corner accelerations at the IMU position.
        let u = 0.5 + IMU_POS[0] / WHEELBASE;
        let v = 0.5 + IMU_POS[1] / TRACK;
        let q = &self.qc;
        let az = u * (v * q[0].a_s + (1.0 - v) * q[1].a_s) + (1.0 - u) * (v * q[2].a_s + (1.0 - v) * q[3].a_s);
        [self.fx_sp + G * pitch, self.fy_sp + G * roll, G + az, self.r]
    }

    /// Rolling radius of wheel `i` at its present rotation angle and load.
    ///
    /// A full-rubber tire deflects several millimetres under its static load, and its effective
    /// rolling radius shrinks by about a third of any extra deflection (and grows when the load
    /// drops). So wheel-load variation shows in that wheel's speed and slip: this is how a corner
    /// with a weak damper, whose wheel hops at ~25-30 Hz, is visible to the wheel encoder.
    fn rolling_radius(&self, p: &PlantParams, i: usize) -> f64 {
        let ph = self.theta[i] + p.ecc_phase[i];
        let extra_deflection = ((self.fz[i] - p.fz_static[i]) / p.qc[i].k_t).clamp(-0.004, 0.004);
        p.radius[i] + p.ecc[i] * (ph.cos() + 0.25 * (2.0 * ph).cos()) - LOADED_RADIUS_FACTOR * extra_deflection
    }

    /// Advances the plant by `dt`.
    // Per-corner physics reads several `[_; 4]` arrays at once; indices say that best.
    #[allow(clippy::needless_range_loop)]
    pub fn step(&mut self, p: &PlantParams, road: &RoadProfile, u: &Inputs, dt: f64) {
        let speed = self.vx.hypot(self.vy);
        // Steering: aligning torque of the front tires plus road kicks act on the wheels.
        let t_align = -p.trail * (self.tire_fy[0] + self.tire_fy[1]);
        self.steer.step(&p.steer, dt, u.steer_cmd, t_align + u.steer_dist, speed);
        let delta = self.steer.wheel + p.align;
        self.brakes.step(&p.brake, dt, u.brake_cmd);
        let mut drive = [0.0; 4];
        let mut p_elec = p.aux_power + 24.0 * self.steer.current.abs();
        for j in 0..2 {
            let mut mp = p.motor[j];
            if let Some(pl) = self.battery.power_limit {
                mp.p_max = mp.p_max.min(0.5 * (pl - p.aux_power).max(0.0) * mp.efficiency);
            }
            let (t, pe) = self.motors[j].step(&mp, dt, u.motor_cmd[j], self.omega[2 + j]);
            drive[2 + j] = t;
            p_elec += pe;
        }
        // Vertical dynamics per corner with load transfer applied to the sprung masses.
        let lon = self.fx_sp * p.mass * p.h / WHEELBASE / 2.0;
        let lat_f = self.fy_sp * p.mass * p.h / TRACK * (p.b / WHEELBASE);
        let lat_r = self.fy_sp * p.mass * p.h / TRACK * (p.a / WHEELBASE);
        // Positive body force lifts a corner: braking (fx < 0) presses the front down.
        let f_body = [lon + lat_f, lon - lat_f, -lon + lat_r, -lon - lat_r];
        for i in 0..4 {
            let ph = self.theta[i] + p.ecc_phase[i];
            let z_r = road.height(p.wy[i] > 0.0, self.dist + p.wx[i]) + p.ecc[i] * (ph.cos() + 0.25 * (2.0 * ph).cos());
            let zr_dot = if self.zr_prev[i].is_nan() { 0.0 } else { (z_r - self.zr_prev[i]) / dt };
            self.zr_prev[i] = z_r;
            self.fz[i] = self.qc[i].step(&p.qc[i], dt, z_r, zr_dot, p.fz_static[i], f_body[i]);
        }
        // Tires and wheel spin.
        let (sd, cd) = delta.sin_cos();
        let mut fx_b = 0.0;
        let mut fy_b = 0.0;
        let mut mz = 0.0;
        for i in 0..4 {
            let vxi = self.vx - self.r * p.wy[i];
            let vyi = self.vy + self.r * p.wx[i];
            let (s, c) = if i < 2 { (sd, cd) } else { (0.0, 1.0) };
            let vxw = vxi * c + vyi * s;
            let vyw = -vxi * s + vyi * c;
            let rr = self.rolling_radius(p, i);
            let tf = tire_force(&p.tire, vxw, vyw, self.omega[i] * rr, self.fz[i]);
            let dfdw = tf.kx_secant * rr / tf.v_den;
            let t_rr = p.f_rr * self.fz[i] * rr * (self.omega[i] * rr / 0.2).tanh();
            let j_eff = p.inertia[i] + dt * rr * dfdw;
            let w_free = self.omega[i] + dt * (drive[i] - rr * tf.fx - t_rr) / j_eff;
            let dw_brake = dt * self.brakes.torque(&p.brake, i) / j_eff;
            let w_new = if w_free > dw_brake {
                w_free - dw_brake
            } else if w_free < -dw_brake {
                w_free + dw_brake
            } else {
                0.0
            };
            // Force consistent with the implicit wheel update.
            let fxw = tf.fx + dfdw * (w_new - self.omega[i]);
            self.omega[i] = w_new;
            self.theta[i] += w_new * dt;
            self.tire_fy[i] = tf.fy;
            let fxi = fxw * c - tf.fy * s;
            let fyi = fxw * s + tf.fy * c;
            fx_b += fxi;
            fy_b += fyi;
            mz += p.wx[i] * fyi - p.wy[i] * fxi;
        }
        // Aerodynamics with wind.
        let (sp, cp) = self.psi.sin_cos();
        let wbx = u.wind_xy[0] * cp + u.wind_xy[1] * sp;
        let wby = -u.wind_xy[0] * sp + u.wind_xy[1] * cp;
        let (ax_air, ay_air) = (self.vx - wbx, self.vy - wby);
        let q = 0.5 * p.air_density;
        let f_drag = -q * p.cda * ax_air * ax_air.abs();
        let f_side = -q * p.cya * ay_air * ay_air.abs();
        fx_b += f_drag;
        fy_b += f_side;
        mz -= p.cp_behind * f_side;
        let (grade, cross) = self.slope_body(p);
        self.fx_sp = fx_b / p.mass;
        self.fy_sp = fy_b / p.mass;
        let ax = self.fx_sp - G * grade;
        let ay = self.fy_sp - G * cross;
        self.vx += dt * (ax + self.vy * self.r);
        self.vy += dt * (ay - self.vx * self.r);
        self.r += dt * mz / p.iz;
        let (sp, cp) = self.psi.sin_cos();
        self.x += dt * (self.vx * cp - self.vy * sp);
        self.y += dt * (self.vx * sp + self.vy * cp);
        self.psi += dt * self.r;
        self.dist += dt * self.vx;
        self.battery.step(&p.battery, dt, p_elec, p.ambient_c);
        let _ = speed;
    }
}
