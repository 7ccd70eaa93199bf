//! The six robot instances. Each physical robot has its own fixed deviations from the nominal
//! design (mass, tire radii, sensor biases, battery, servos, brakes). They are drawn once from a
//! fixed seed per instance, independent of the dataset seed: instance 3 is the same robot in
//! every dataset, as it would be in the field.

use super::noise::{gauss, stream, uniform};

/// Fixed parameters of one robot instance (deviations from the nominal design).
#[derive(Debug, Clone, PartialEq)]
pub struct InstanceParams {
    pub id: u8,
    /// Extra platform mass (cables, repairs, ballast), kg.
    pub mass_offset_kg: f64,
    /// Centre-of-gravity offset towards the front, m.
    pub cg_offset_m: f64,
    /// Actual rolling radius of each tire `[fl, fr, rl, rr]`, m (nominal 0.045).
    pub tire_radius_m: [f64; 4],
    /// Phase of each tire's residual runout, rad.
    pub runout_phase: [f64; 4],
    /// Tire stiffness scale (compound batch).
    pub tire_stiffness_scale: f64,
    /// Spring and damper scale per corner.
    pub spring_scale: [f64; 4],
    pub damper_scale: [f64; 4],
    /// IMU accelerometer biases x/y/z, m/s^2, and gyro bias, rad/s.
    pub accel_bias: [f64; 3],
    pub gyro_bias: f64,
    /// GPS latency in 10 ms samples.
    pub gps_latency_steps: usize,
    /// Battery: internal resistance scale and capacity, Ah.
    pub battery_r_scale: f64,
    pub battery_capacity_ah: f64,
    /// Steering servo: rate limit (road-wheel deg/s), time constant (s), wheel alignment error
    /// (deg), steering-angle sensor offset (deg), linkage lever (mm: play mm -> angle), base play (mm).
    pub steer_rate_dps: f64,
    pub steer_tau_s: f64,
    pub steer_align_deg: f64,
    pub steer_sensor_offset_deg: f64,
    pub steer_lever_mm: f64,
    pub steer_play_mm: f64,
    /// Brakes: gain scale, dead travel of the master cylinder (%), proportioning ratio rear/front.
    pub brake_gain_scale: f64,
    pub brake_dead_travel_pct: f64,
    pub brake_prop: f64,
    /// Drive motor torque-constant scale, rear left / rear right.
    pub motor_kt_scale: [f64; 2],
    /// Auxiliary electrical load (computer, radios), W.
    pub aux_power_w: f64,
}

/// Parameters of instance `id` (1..=6; other ids are folded into range by the caller's
/// validation, this function itself accepts any id).
pub fn instance(id: u8) -> InstanceParams {
    let mut r = stream(0x1A57_A4CE_0000_0000 ^ id as u64, 0);
    let mut g = |s: f64| s * gauss(&mut r);
    let mass_offset_kg = g(4.0);
    let cg_offset_m = g(0.03);
    let mut tire_radius_m = [0.0; 4];
    for t in &mut tire_radius_m {
        *t = 0.045 * (1.0 + 0.004 * gauss(&mut r));
    }
    let mut runout_phase = [0.0; 4];
    for p in &mut runout_phase {
        *p = uniform(&mut r, 0.0, std::f64::consts::TAU);
    }
    let tire_stiffness_scale = 1.0 + 0.06 * gauss(&mut r);
    let mut spring_scale = [0.0; 4];
    let mut damper_scale = [0.0; 4];
    for i in 0..4 {
        spring_scale[i] = 1.0 + 0.05 * gauss(&mut r);
        damper_scale[i] = 1.0 + 0.08 * gauss(&mut r);
    }
    let accel_bias = [0.04 * gauss(&mut r), 0.04 * gauss(&mut r), 0.05 * gauss(&mut r)];
    let gyro_bias = 0.002 * gauss(&mut r);
    let gps_latency_steps = 5 + (uniform(&mut r, 0.0, 6.0) as usize);
    let battery_r_scale = 1.0 + 0.12 * gauss(&mut r).clamp(-2.0, 2.0);
    let battery_capacity_ah = 60.0 * (1.0 + 0.05 * gauss(&mut r));
    let steer_rate_dps = 40.0 * (1.0 + 0.08 * gauss(&mut r));
    let steer_tau_s = 0.035 * (1.0 + 0.15 * gauss(&mut r).clamp(-2.0, 2.0));
    let steer_align_deg = 0.12 * gauss(&mut r);
    let steer_sensor_offset_deg = 0.08 * gauss(&mut r);
    let steer_lever_mm = 110.0 * (1.0 + 0.05 * gauss(&mut r));
    let steer_play_mm = 0.05 + 0.03 * gauss(&mut r).abs();
    let brake_gain_scale = 1.0 + 0.07 * gauss(&mut r);
    let brake_dead_travel_pct = 8.0 + 1.5 * gauss(&mut r);
    let brake_prop = 0.72 + 0.03 * gauss(&mut r);
    let motor_kt_scale = [1.0 + 0.03 * gauss(&mut r), 1.0 + 0.03 * gauss(&mut r)];
    let aux_power_w = 120.0 + 15.0 * gauss(&mut r);
    InstanceParams {
        id,
        mass_offset_kg,
        cg_offset_m,
        tire_radius_m,
        runout_phase,
        tire_stiffness_scale,
        spring_scale,
        damper_scale,
        accel_bias,
        gyro_bias,
        gps_latency_steps,
        battery_r_scale,
        battery_capacity_ah,
        steer_rate_dps,
        steer_tau_s,
        steer_align_deg,
        steer_sensor_offset_deg,
        steer_lever_mm,
        steer_play_mm,
        brake_gain_scale,
        brake_dead_travel_pct,
        brake_prop,
        motor_kt_scale,
        aux_power_w,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn instances_are_fixed_and_differ() {
        assert_eq!(instance(3), instance(3));
        assert_ne!(instance(2).tire_radius_m, instance(4).tire_radius_m);
        for id in 1..=6 {
            let p = instance(id);
            assert!(p.tire_radius_m.iter().all(|r| (0.043..0.047).contains(r)));
            assert!((5..=10).contains(&p.gps_latency_steps));
            assert!(p.brake_dead_travel_pct > 0.0 && p.steer_tau_s > 0.0);
        }
    }
}
