//! Physically motivated simulator of UFO checkup runs: the stand-in for the private robot logs.
//!
//! The real logs cannot be shipped, so checkup simulates them: the default data of
//! `checkup demo`, of the tests, and of the reproduction of the paper's protocol. A result on
//! this data should mean something, so the simulator models the robot's physics rather than
//! painting signatures onto noise:
//!
//! - **vehicle** ([`vehicle`]): planar dynamics (longitudinal, lateral, yaw) of the 264 kg
//!   platform (+110 kg soft target), four full-rubber tires with a saturating combined-slip
//!   model ([`tire`]) on a road friction coefficient (dry / wet / rain), wheel spin dynamics,
//!   aerodynamic drag and side wind, road slope;
//! - **suspension** ([`suspension`]): a quarter-car per corner over a road-roughness profile
//!   ([`conditions`]), giving vertical acceleration and wheel-load variation;
//! - **actuators**: rear electric drives and a 13-cell Li-ion pack with temperature-dependent
//!   resistance ([`powertrain`]), hydraulic brakes behind a brake servo ([`brakes`]), a
//!   rate-limited steering servo with linkage play ([`steering`]);
//! - **robot software** ([`control`]): PI speed control with feed-forward on motor torque /
//!   regeneration / brake, pure-pursuit path following, a GPS/IMU speed estimate;
//! - **sensors** ([`sensors`]): quantised wheel encoders, GPS at 10 Hz with latency, IMU with
//!   bias, noise and low-pass, pressure / voltage / current sensors;
//! - **defects** ([`defects`]): the paper's six defect classes, each with a physical severity;
//! - **variability**: six robot instances with fixed parameters ([`instance`]), weather, season,
//!   track position, target on/off, state of charge, wear, driver-script jitter.
//!
//! Plant sub-steps are 1 ms, output is 100 Hz. A 25 s run takes a few milliseconds.
//!
//! # Channels
//!
//! | # | name | unit | subsystem | description |
//! |---|---|---|---|---|
//! | 0 | `wheel_speed_fl_mps` | m/s | wheel FL | front-left wheel speed: encoder counts per 10 ms times the configured tire radius |
//! | 1 | `wheel_speed_fr_mps` | m/s | wheel FR | front-right wheel speed (encoder) |
//! | 2 | `wheel_speed_rl_mps` | m/s | wheel RL | rear-left wheel speed (motor encoder) |
//! | 3 | `wheel_speed_rr_mps` | m/s | wheel RR | rear-right wheel speed (motor encoder) |
//! | 4 | `slip_fl` | - | wheel FL | longitudinal slip as the robot derives it: (wheel speed - kinematic reference) / max(reference, 1 m/s) |
//! | 5 | `slip_fr` | - | wheel FR | front-right slip (derived) |
//! | 6 | `slip_rl` | - | wheel RL | rear-left slip (derived) |
//! | 7 | `slip_rr` | - | wheel RR | rear-right slip (derived) |
//! | 8 | `gps_velocity_lon_mps` | m/s | GPS | GPS velocity along the vehicle axis (10 Hz, latency, held between fixes) |
//! | 9 | `gps_velocity_lat_mps` | m/s | GPS | GPS velocity across the vehicle axis, at the antenna |
//! | 10 | `gps_accel_lon_mps2` | m/s^2 | GPS | acceleration from differenced GPS velocity, vehicle frame, longitudinal |
//! | 11 | `gps_accel_lat_mps2` | m/s^2 | GPS | acceleration from differenced GPS velocity, vehicle frame, lateral |
//! | 12 | `accel_x_mps2` | m/s^2 | IMU | IMU specific force, longitudinal (includes grade and pitch) |
//! | 13 | `accel_y_mps2` | m/s^2 | IMU | IMU specific force, lateral (includes crossfall and roll) |
//! | 14 | `accel_z_mps2` | m/s^2 | IMU | IMU specific force, vertical (about +9.81 at rest) |
//! | 15 | `yaw_rate_radps` | rad/s | IMU | IMU yaw rate |
//! | 16 | `brake_pressure_front_bar` | bar | brakes | hydraulic pressure, front circuit |
//! | 17 | `brake_pressure_rear_bar` | bar | brakes | hydraulic pressure, rear circuit (after the proportioning valve) |
//! | 18 | `brake_servo_pos_pct` | % | brakes | brake servo position (0 released, 100 full stroke) |
//! | 19 | `brake_servo_cmd_pct` | % | brakes | brake servo command from the speed controller |
//! | 20 | `battery_voltage_v` | V | battery | pack terminal voltage (13 Li-ion cells in series) |
//! | 21 | `battery_current_a` | A | battery | pack current, positive when discharging |
//! | 22 | `battery_temp_c` | degC | battery | pack temperature |
//! | 23 | `motor_current_rl_a` | A | drive | rear-left drive torque current (negative when regenerating) |
//! | 24 | `motor_current_rr_a` | A | drive | rear-right drive torque current |
//! | 25 | `steering_angle_deg` | deg | steering | road-wheel steering angle, sensor at the knuckle |
//! | 26 | `steering_servo_pos_deg` | deg | steering | steering servo position, in road-wheel degrees through the nominal linkage ratio |
//! | 27 | `steering_servo_cmd_deg` | deg | steering | steering servo command from the path follower (road-wheel degrees) |
//! | 28 | `steering_servo_current_a` | A | steering | steering servo motor current (signed, follows the load torque) |
//! | 29 | `desired_velocity_mps` | m/s | control | speed set-point of the trajectory |
//! | 30 | `desired_curvature_1pm` | 1/m | control | curvature demanded by the path follower (pure pursuit) |
//! | 31 | `path_deviation_m` | m | control | lateral deviation from the planned path (positive = left of it), from the GPS position |
//! | 32 | `heading_error_deg` | deg | control | heading minus path heading |
//! | 33 | `drive_torque_cmd_nm` | N*m | control | total wheel torque demanded by the speed controller (negative = braking) |
//!
//! # Defects
//!
//! See [`defects`] for the table of severities, physical changes and affected channels.
//!
//! # Determinism
//!
//! A run depends only on its [`RunSpec`] (including its seed); every random consumer has its
//! own stream, so the same seed with and without a defect gives the same noise, and
//! [`write_dataset`] gives byte-identical folders for the same preset and seed whatever the
//! number of threads.

pub mod brakes;
pub mod channels;
pub mod conditions;
pub mod control;
pub mod defects;
mod engine;
pub mod fleet;
pub mod instance;
pub mod mf4;
mod noise;
pub mod powertrain;
pub mod preset;
pub mod sensors;
pub mod spec;
pub mod steering;
pub mod suspension;
pub mod tire;
pub mod trajectory;
pub mod vehicle;
pub mod write;

#[cfg(test)]
mod tests;

pub use channels::{CHANNELS, Channel, N_CHANNELS, channel_index, idx};
pub use preset::{Preset, preset_specs};
pub use spec::{
    CHECKUP_DURATION_S, Corner, Defect, DefectKind, Label, N_INSTANCES, N_TRACKS, RunSpec, SAMPLE_DT, Season, Split,
    Trajectory, Weather,
};
pub use write::{RunFormat, Summary, write_dataset, write_dataset_as, write_runs, write_runs_as};

use std::path::PathBuf;

/// Errors of the simulator and the dataset writer.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A spec field is outside what the simulator models.
    #[error("invalid run spec: {field}: {reason}")]
    InvalidSpec { field: &'static str, reason: String },
    /// The physics produced NaN or infinity (a bug: the sweep test guards against it).
    #[error(
        "simulation of instance {instance}, seed {seed} became non-finite in channel {channel} at t = {time_s:.2} s"
    )]
    NonFinite { instance: u8, seed: u64, channel: &'static str, time_s: f64 },
    /// Writing a dataset file failed.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The output folder has other content and no manifest; refusing to write into it.
    #[error(
        "{}: exists, is not empty and has no manifest.csv; refusing to write a dataset into it",
        path.display()
    )]
    NotADataset { path: PathBuf },
}

/// One simulated run in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRun {
    /// `[T]` sample times, s, starting at 0, step 0.01.
    pub time: Vec<f64>,
    /// `[T, 34]` row-major channel values, in [`CHANNELS`] order, already rounded to each
    /// channel's resolution (exactly what the run file holds).
    pub values: Vec<f32>,
}

impl SimRun {
    /// Number of samples `T`.
    pub fn n_steps(&self) -> usize {
        self.time.len()
    }
    /// The `[T]` series of channel `c`.
    pub fn channel(&self, c: usize) -> Vec<f32> {
        self.values.iter().skip(c).step_by(N_CHANNELS).copied().collect()
    }
}

/// Simulates one run. Fails only on an invalid spec (or, as a guard, non-finite physics).
pub fn simulate(spec: &RunSpec) -> Result<SimRun, SimError> {
    engine::run(spec)
}
