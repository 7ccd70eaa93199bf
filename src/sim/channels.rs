//! The 34 logged channels: names, units, subsystems and the resolution they are written with.
//!
//! The order here is the column order of every run file (after `time`) and of the `[T, 34]`
//! value arrays of [`SimRun`](super::SimRun).

/// One logged channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Channel {
    /// Column name in run files (snake_case, unit as suffix where natural).
    pub name: &'static str,
    /// Physical unit (`-` for dimensionless).
    pub unit: &'static str,
    /// Short human word for the subsystem, shown by reports next to a channel's score.
    pub subsystem: &'static str,
    /// What the channel is and how the robot obtains it.
    pub description: &'static str,
    /// Decimal places the value is rounded to in memory and on disk; chosen at or below the
    /// sensor's resolution/noise so that files stay small without losing information.
    pub decimals: u8,
}

/// Number of channels.
pub const N_CHANNELS: usize = 34;

macro_rules! channels {
    ($( $idx:ident = $name:literal, $unit:literal, $sub:literal, $dec:literal, $desc:literal; )*) => {
        /// Column indices of the channels in [`CHANNELS`], for code that picks channels by meaning.
        #[allow(missing_docs)]
        pub mod idx {
            channels!(@idx 0usize; $($idx)*);
        }
        /// The channels in file order.
        pub const CHANNELS: [Channel; N_CHANNELS] = [
            $( Channel { name: $name, unit: $unit, subsystem: $sub, description: $desc, decimals: $dec }, )*
        ];
    };
    (@idx $n:expr; $first:ident $($rest:ident)*) => {
        pub const $first: usize = $n;
        channels!(@idx $n + 1usize; $($rest)*);
    };
    (@idx $n:expr;) => {};
}

channels! {
    WHEEL_SPEED_FL = "wheel_speed_fl_mps", "m/s", "wheel FL", 3, "front-left wheel speed: encoder counts per 10 ms times the configured tire radius";
    WHEEL_SPEED_FR = "wheel_speed_fr_mps", "m/s", "wheel FR", 3, "front-right wheel speed (encoder)";
    WHEEL_SPEED_RL = "wheel_speed_rl_mps", "m/s", "wheel RL", 3, "rear-left wheel speed (motor encoder)";
    WHEEL_SPEED_RR = "wheel_speed_rr_mps", "m/s", "wheel RR", 3, "rear-right wheel speed (motor encoder)";
    SLIP_FL = "slip_fl", "-", "wheel FL", 3, "front-left longitudinal slip as the robot derives it: (wheel speed - kinematic reference) / max(reference, 1 m/s)";
    SLIP_FR = "slip_fr", "-", "wheel FR", 3, "front-right slip (derived)";
    SLIP_RL = "slip_rl", "-", "wheel RL", 3, "rear-left slip (derived)";
    SLIP_RR = "slip_rr", "-", "wheel RR", 3, "rear-right slip (derived)";
    GPS_VEL_LON = "gps_velocity_lon_mps", "m/s", "GPS", 3, "GPS velocity along the vehicle axis (10 Hz, latency, held between fixes)";
    GPS_VEL_LAT = "gps_velocity_lat_mps", "m/s", "GPS", 3, "GPS velocity across the vehicle axis, at the antenna";
    GPS_ACC_LON = "gps_accel_lon_mps2", "m/s^2", "GPS", 2, "acceleration from differenced GPS velocity, vehicle frame, longitudinal";
    GPS_ACC_LAT = "gps_accel_lat_mps2", "m/s^2", "GPS", 2, "acceleration from differenced GPS velocity, vehicle frame, lateral";
    ACCEL_X = "accel_x_mps2", "m/s^2", "IMU", 2, "IMU specific force, longitudinal (includes grade and pitch)";
    ACCEL_Y = "accel_y_mps2", "m/s^2", "IMU", 2, "IMU specific force, lateral (includes crossfall and roll)";
    ACCEL_Z = "accel_z_mps2", "m/s^2", "IMU", 2, "IMU specific force, vertical (about +9.81 at rest)";
    YAW_RATE = "yaw_rate_radps", "rad/s", "IMU", 4, "IMU yaw rate";
    BRAKE_P_FRONT = "brake_pressure_front_bar", "bar", "brakes", 1, "hydraulic pressure, front circuit";
    BRAKE_P_REAR = "brake_pressure_rear_bar", "bar", "brakes", 1, "hydraulic pressure, rear circuit (after the proportioning valve)";
    BRAKE_SERVO_POS = "brake_servo_pos_pct", "%", "brakes", 1, "brake servo position (0 released, 100 full stroke)";
    BRAKE_SERVO_CMD = "brake_servo_cmd_pct", "%", "brakes", 1, "brake servo command from the speed controller";
    BATTERY_V = "battery_voltage_v", "V", "battery", 2, "pack terminal voltage (13 Li-ion cells in series)";
    BATTERY_I = "battery_current_a", "A", "battery", 1, "pack current, positive when discharging";
    BATTERY_T = "battery_temp_c", "degC", "battery", 1, "pack temperature";
    MOTOR_I_RL = "motor_current_rl_a", "A", "drive", 1, "rear-left drive torque current (negative when regenerating)";
    MOTOR_I_RR = "motor_current_rr_a", "A", "drive", 1, "rear-right drive torque current";
    STEER_ANGLE = "steering_angle_deg", "deg", "steering", 3, "road-wheel steering angle, sensor at the knuckle";
    STEER_SERVO_POS = "steering_servo_pos_deg", "deg", "steering", 3, "steering servo position, in road-wheel degrees through the nominal linkage ratio";
    STEER_SERVO_CMD = "steering_servo_cmd_deg", "deg", "steering", 3, "steering servo command from the path follower (road-wheel degrees)";
    STEER_SERVO_I = "steering_servo_current_a", "A", "steering", 2, "steering servo motor current (signed, follows the load torque)";
    DESIRED_VEL = "desired_velocity_mps", "m/s", "control", 3, "speed set-point of the trajectory";
    DESIRED_CURV = "desired_curvature_1pm", "1/m", "control", 5, "curvature demanded by the path follower (pure pursuit)";
    PATH_DEV = "path_deviation_m", "m", "control", 3, "lateral deviation from the planned path (positive = left of it), from the GPS position";
    HEADING_ERR = "heading_error_deg", "deg", "control", 2, "heading minus path heading";
    DRIVE_TORQUE_CMD = "drive_torque_cmd_nm", "N*m", "control", 1, "total wheel torque demanded by the speed controller (negative = braking)";
}

/// Index of the channel called `name`, if there is one.
pub fn channel_index(name: &str) -> Option<usize> {
    CHANNELS.iter().position(|c| c.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_unique_snake_case_and_indices_match() {
        for (i, c) in CHANNELS.iter().enumerate() {
            assert_eq!(channel_index(c.name), Some(i), "{}", c.name);
            assert!(c.name.chars().all(|ch| ch.is_ascii_lowercase() || ch.is_ascii_digit() || ch == '_'), "{}", c.name);
            assert!(c.decimals <= 6);
        }
        assert_eq!(CHANNELS[idx::DRIVE_TORQUE_CMD].name, "drive_torque_cmd_nm");
        assert_eq!(CHANNELS[idx::SLIP_RR].name, "slip_rr");
        assert_eq!(idx::DRIVE_TORQUE_CMD, N_CHANNELS - 1);
    }
}
