//! The closed loop of one run: plant, sensors, the robot's estimator and controllers, at 100 Hz
//! with 10 plant sub-steps per sample.

use super::SimError;
use super::SimRun;
use super::brakes::run_dead_travel;
use super::channels::{CHANNELS, N_CHANNELS, idx};
use super::conditions::{RoadProfile, environment};
use super::control::{ControlParams, PathFollower, SpeedController, SpeedEstimator};
use super::defects::{Effects, Freeze, SensorFault};
use super::instance::instance;
use super::noise::{Ou, gauss, round_to, stream, uniform};
use super::sensors::{Gps, Imu, WheelEncoder};
use super::spec::{RunSpec, SAMPLE_DT};
use super::trajectory::plan;
use super::vehicle::{Inputs, Plant, PlantParams, R_NOMINAL, TRACK, WHEELBASE};

/// Plant sub-steps per output sample.
pub const SUBSTEPS: usize = 10;

// Independent random streams (see `noise`): a defect never shifts another stream.
const S_ENV: u64 = 1;
const S_PLAN: u64 = 2;
const S_INIT: u64 = 3;
const S_ENC: u64 = 10;
const S_GPS: u64 = 11;
const S_IMU: u64 = 12;
const S_BRAKE: u64 = 13;
const S_BATT: u64 = 14;
const S_MOTOR: u64 = 15;
const S_STEER: u64 = 16;
const S_FAULT: u64 = 17;
const S_WIND: u64 = 18;
const S_ROAD_T: u64 = 19;
const S_POSE: u64 = 20;
const S_RIG: u64 = 21;

/// Simulates `spec`; see [`super::simulate`].
pub fn run(spec: &RunSpec) -> Result<SimRun, SimError> {
    spec.validate()?;
    let n = spec.n_steps();
    let inst = instance(spec.instance);
    let env = environment(spec, &mut stream(spec.seed, S_ENV));
    let plan = plan(&spec.trajectory, n, &mut stream(spec.seed, S_PLAN));
    let length: f64 = plan.v_ref.iter().sum::<f64>() * SAMPLE_DT * 1.3 + 20.0;
    let road = RoadProfile::generate(&env.track, spec.track, length, spec.seed);
    let effects = Effects::new(spec);
    let mut pp = PlantParams::new(&inst, &env, spec, &effects);
    pp.brake.dead_travel = run_dead_travel(pp.brake.dead_travel, &mut stream(spec.seed, S_RIG));

    let mut init = stream(spec.seed, S_INIT);
    let y0 = 0.03 * gauss(&mut init);
    let psi0 = 0.003 * gauss(&mut init);
    let mut plant = Plant::new(&pp, &env, y0, psi0);
    for th in &mut plant.theta {
        *th = uniform(&mut init, 0.0, std::f64::consts::TAU);
    }
    let ctl_var = 1.0 + 0.03 * gauss(&mut init);
    let cp = ControlParams {
        mass: M_NOMINAL,
        wheelbase: WHEELBASE,
        radius: R_NOMINAL,
        kp: 550.0 * ctl_var,
        ki: 160.0 * ctl_var,
        drag: 0.5 * 1.2 * 1.07,
        rolling: 0.014 * M_NOMINAL * 9.81,
        regen_force: 2.0 * 9.0 / R_NOMINAL,
        brake: super::brakes::BrakeParams {
            servo_tau: 0.03,
            servo_rate: 350.0,
            dead_travel: 8.0,
            p_max: 60.0,
            exponent: 1.4,
            tau_hyd: 0.025,
            prop: 0.72,
            gain_front: 0.75,
            gain_rear: 0.65,
        },
        hold_stroke: 40.0,
        la_time: 0.75,
        la_min: 3.0,
        la_max: 25.0,
        steer_max: 25f64.to_radians(),
    };

    let mut enc: Vec<WheelEncoder> = (0..4).map(|i| WheelEncoder::new(2000.0, R_NOMINAL, plant.theta[i])).collect();
    let mut r_enc = stream(spec.seed, S_ENC);
    let mut r_gps = stream(spec.seed, S_GPS);
    let mut gps = Gps::new(10, (uniform(&mut r_gps, 0.0, 10.0)) as usize, inst.gps_latency_steps, env.gps_vel_noise);
    let mut r_imu = stream(spec.seed, S_IMU);
    let temp_drift = 0.002 * (env.ambient_c - 20.0);
    let mut imu = Imu::new(
        [
            inst.accel_bias[0] + temp_drift,
            inst.accel_bias[1] - temp_drift,
            inst.accel_bias[2] + temp_drift,
            inst.gyro_bias,
        ],
        [0.025, 0.025, 0.04, 0.0015],
        35.0,
    );
    let mut r_brake = stream(spec.seed, S_BRAKE);
    let mut r_batt = stream(spec.seed, S_BATT);
    let mut r_motor = stream(spec.seed, S_MOTOR);
    let mut r_steer = stream(spec.seed, S_STEER);
    let mut r_fault = stream(spec.seed, S_FAULT);
    let mut fault = SensorFault::new(spec, &mut r_fault);
    let mut freeze = Freeze::new(spec, n, &mut r_fault);
    let mut r_wind = stream(spec.seed, S_WIND);
    let mut gust = [
        Ou::new(env.gust_sigma, 2.0, SAMPLE_DT, &mut r_wind),
        Ou::new(0.6 * env.gust_sigma, 2.0, SAMPLE_DT, &mut r_wind),
    ];
    let mut r_road = stream(spec.seed, S_ROAD_T);
    let rough = (env.track.roughness_gd / 16e-6).sqrt();
    let mut kick = Ou::new(1.0, 0.04, SAMPLE_DT, &mut r_road);
    let mut r_pose = stream(spec.seed, S_POSE);
    let mut pose_err = [
        Ou::new(env.gps_pos_noise, 3.0, SAMPLE_DT, &mut r_pose),
        Ou::new(env.gps_pos_noise, 3.0, SAMPLE_DT, &mut r_pose),
        Ou::new(0.15f64.to_radians(), 5.0, SAMPLE_DT, &mut r_pose),
    ];

    imu.integrate(dt_init(), plant.imu_truth());
    let mut est = SpeedEstimator::default();
    let mut speed_ctl = SpeedController::default();
    let mut follower = PathFollower::default();
    let mut inputs = Inputs::default();
    let mut values = Vec::with_capacity(n * N_CHANNELS);
    let mut time = Vec::with_capacity(n);
    let dt = SAMPLE_DT / SUBSTEPS as f64;
    let mut row = [0.0f64; N_CHANNELS];
    let wind_dir = env.wind_xy[1].atan2(env.wind_xy[0]);
    const X_ANT: f64 = 0.4;

    for k in 0..n {
        let t = k as f64 * SAMPLE_DT;
        // --- Sensors -------------------------------------------------------------------
        let (sp, cp_) = plant.psi.sin_cos();
        let vya = plant.vy + plant.r * X_ANT;
        let ve = plant.vx * cp_ - vya * sp;
        let vn = plant.vx * sp + vya * cp_;
        let g = gps.step(k, ve, vn, plant.psi + pose_err[2].x, &mut r_gps);
        let imu_s = imu.sample(&mut r_imu);
        let mut ws = [0.0; 4];
        for i in 0..4 {
            ws[i] = enc[i].measure(plant.theta[i], SAMPLE_DT);
            if ws[i] != 0.0 {
                ws[i] += 0.004 * gauss(&mut r_enc);
            }
        }
        let raw_standstill = ws.iter().all(|w| *w == 0.0);
        if let Some(f) = fault.as_mut() {
            let vib = [plant.qc[0].a_u, plant.qc[1].a_u, plant.qc[2].a_u, plant.qc[3].a_u];
            f.apply(t, &mut ws, &vib, plant.vx, &mut r_fault);
        }
        let steer_meas =
            plant.steer.wheel + inst.steer_sensor_offset_deg.to_radians() + 0.01f64.to_radians() * gauss(&mut r_steer);
        let servo_meas = plant.steer.servo + 0.004f64.to_radians() * gauss(&mut r_steer);
        let servo_i = plant.steer.current + 0.04 * gauss(&mut r_steer);

        // --- Robot software ------------------------------------------------------------
        let v_est = est.update(SAMPLE_DT, imu_s[0], g.fresh.then_some(g.v_lon), raw_standstill && plan.v_ref[k] <= 0.0);
        for e in &mut pose_err {
            e.step(&mut r_pose);
        }
        let moving = v_est > 0.3 || plan.v_ref[k] > 0.0;
        let st = follower.update(
            &cp,
            &plan.path,
            [plant.x + pose_err[0].x, plant.y + pose_err[1].x, plant.psi + pose_err[2].x],
            v_est,
            moving,
        );
        // Slip as the robot derives it: wheel speed against the kinematic reference of that
        // wheel from the speed estimate, the measured yaw rate and steering angle.
        let r_m = imu_s[3];
        let wx = [WHEELBASE / 2.0, WHEELBASE / 2.0, -WHEELBASE / 2.0, -WHEELBASE / 2.0];
        let wy = [TRACK / 2.0, -TRACK / 2.0, TRACK / 2.0, -TRACK / 2.0];
        let mut slip = [0.0; 4];
        for i in 0..4 {
            let vx_i = v_est - r_m * wy[i];
            let v_ref_i = if i < 2 { vx_i * steer_meas.cos() + r_m * wx[i] * steer_meas.sin() } else { vx_i };
            slip[i] = if v_est > 0.05 || ws[i] != 0.0 {
                ((ws[i] - v_ref_i) / v_ref_i.abs().max(1.0)).clamp(-1.0, 1.0)
            } else {
                0.0
            };
        }

        let so = speed_ctl.update(&cp, SAMPLE_DT, plan.v_ref[k], plan.a_ref[k], v_est, &slip);

        // --- Log ------------------------------------------------------------------------
        row[idx::WHEEL_SPEED_FL..=idx::WHEEL_SPEED_RR].copy_from_slice(&ws);
        row[idx::SLIP_FL..=idx::SLIP_RR].copy_from_slice(&slip);
        row[idx::GPS_VEL_LON] = g.v_lon;
        row[idx::GPS_VEL_LAT] = g.v_lat;
        row[idx::GPS_ACC_LON] = g.a_lon;
        row[idx::GPS_ACC_LAT] = g.a_lat;
        row[idx::ACCEL_X..=idx::YAW_RATE].copy_from_slice(&imu_s);
        row[idx::BRAKE_P_FRONT] = plant.brakes.p_front + 0.04 * gauss(&mut r_brake);
        row[idx::BRAKE_P_REAR] = plant.brakes.p_rear + 0.04 * gauss(&mut r_brake);
        row[idx::BRAKE_SERVO_POS] = plant.brakes.pos + 0.03 * gauss(&mut r_brake);
        row[idx::BRAKE_SERVO_CMD] = so.brake;
        row[idx::BATTERY_V] = plant.battery.voltage + 0.015 * gauss(&mut r_batt);
        row[idx::BATTERY_I] = plant.battery.current + 0.25 * gauss(&mut r_batt);
        row[idx::BATTERY_T] = plant.battery.temp_c + 0.03 * gauss(&mut r_batt);
        row[idx::MOTOR_I_RL] = plant.motors[0].current + 0.2 * gauss(&mut r_motor);
        row[idx::MOTOR_I_RR] = plant.motors[1].current + 0.2 * gauss(&mut r_motor);
        row[idx::STEER_ANGLE] = steer_meas.to_degrees();
        row[idx::STEER_SERVO_POS] = servo_meas.to_degrees();
        row[idx::STEER_SERVO_CMD] = st.cmd.to_degrees();
        row[idx::STEER_SERVO_I] = servo_i;
        row[idx::DESIRED_VEL] = plan.v_ref[k];
        row[idx::DESIRED_CURV] = st.kappa;
        row[idx::PATH_DEV] = st.lateral;
        row[idx::HEADING_ERR] = st.heading_err.to_degrees();
        row[idx::DRIVE_TORQUE_CMD] = so.torque_total;
        if let Some(fz) = &mut freeze {
            fz.apply(k, &mut row);
        }
        for (c, v) in row.iter().enumerate() {
            if !v.is_finite() {
                return Err(SimError::NonFinite {
                    instance: spec.instance,
                    seed: spec.seed,
                    channel: CHANNELS[c].name,
                    time_s: t,
                });
            }
            values.push(round_to(*v, CHANNELS[c].decimals) as f32);
        }
        time.push(k as f64 / 100.0);
        if k + 1 == n {
            break;
        }

        // --- Actuate and integrate ----------------------------------------------------
        let gx = gust[0].step(&mut r_wind);
        let gy = gust[1].step(&mut r_wind);
        let (sw, cw) = wind_dir.sin_cos();
        inputs.wind_xy = [env.wind_xy[0] + gx * cw - gy * sw, env.wind_xy[1] + gx * sw + gy * cw];
        inputs.steer_cmd = st.cmd;
        inputs.steer_dist = 0.9 * rough * (plant.vx / 8.0).clamp(0.0, 1.5) * kick.step(&mut r_road);
        inputs.brake_cmd = so.brake;
        inputs.motor_cmd = [so.motor, so.motor];
        for _ in 0..SUBSTEPS {
            plant.step(&pp, &road, &inputs, dt);
            imu.integrate(dt, plant.imu_truth());
        }
    }
    Ok(SimRun { time, values })
}

/// Mass the controllers are configured with (platform + target), kg.
const M_NOMINAL: f64 = 374.0;

fn dt_init() -> f64 {
    SAMPLE_DT / SUBSTEPS as f64
}
