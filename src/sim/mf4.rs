//! Simulated runs as MDF 4 files, the way a vehicle data logger records them: the channels in
//! groups by sensor, each group at its sensor's rate, records in transposed-deflate DZ blocks.
//!
//! | group          | rate   | channels                                         |
//! |----------------|--------|--------------------------------------------------|
//! | `wheels`       | 100 Hz | wheel speeds, slips, drive motor currents        |
//! | `imu`          | 100 Hz | accelerations, yaw rate                          |
//! | `steering`     | 100 Hz | steering angle, servo position/command/current   |
//! | `brakes`       | 50 Hz  | brake pressures, servo position and command      |
//! | `control`      | 50 Hz  | set-points, path and heading errors, torque cmd  |
//! | `gps`          | 10 Hz  | GPS velocities and accelerations                 |
//! | `battery`      | 10 Hz  | pack voltage and current                         |
//! | `battery_temp` | 1 Hz   | pack temperature                                 |
//!
//! A group at `1/k` of the simulator's 100 Hz keeps every `k`-th sample (from t = 0), so a
//! run's common span ends at the last 1 Hz sample. The data set's `channels.csv` marks the GPS
//! channels (held between fixes by the receiver) and the speed set-point `hold`; everything else
//! is resampled linearly.

use super::SimRun;
use super::channels::{CHANNELS, N_CHANNELS, idx};
use crate::channel_info::{ChannelInfo, ChannelTable};
use crate::data::Interpolation;
use crate::data::mdf4::write::{ChannelData, Compression, GroupData, to_bytes};

/// `(group name, keep every k-th 100 Hz sample, channel indices)`.
pub const GROUPS: [(&str, usize, &[usize]); 8] = [
    (
        "wheels",
        1,
        &[
            idx::WHEEL_SPEED_FL,
            idx::WHEEL_SPEED_FR,
            idx::WHEEL_SPEED_RL,
            idx::WHEEL_SPEED_RR,
            idx::SLIP_FL,
            idx::SLIP_FR,
            idx::SLIP_RL,
            idx::SLIP_RR,
            idx::MOTOR_I_RL,
            idx::MOTOR_I_RR,
        ],
    ),
    ("imu", 1, &[idx::ACCEL_X, idx::ACCEL_Y, idx::ACCEL_Z, idx::YAW_RATE]),
    ("steering", 1, &[idx::STEER_ANGLE, idx::STEER_SERVO_POS, idx::STEER_SERVO_CMD, idx::STEER_SERVO_I]),
    ("brakes", 2, &[idx::BRAKE_P_FRONT, idx::BRAKE_P_REAR, idx::BRAKE_SERVO_POS, idx::BRAKE_SERVO_CMD]),
    ("control", 2, &[idx::DESIRED_VEL, idx::DESIRED_CURV, idx::PATH_DEV, idx::HEADING_ERR, idx::DRIVE_TORQUE_CMD]),
    ("gps", 10, &[idx::GPS_VEL_LON, idx::GPS_VEL_LAT, idx::GPS_ACC_LON, idx::GPS_ACC_LAT]),
    ("battery", 10, &[idx::BATTERY_V, idx::BATTERY_I]),
    ("battery_temp", 100, &[idx::BATTERY_T]),
];

/// Channels resampled with zero-order hold (the rest: linear).
const HELD: [usize; 5] = [idx::GPS_VEL_LON, idx::GPS_VEL_LAT, idx::GPS_ACC_LON, idx::GPS_ACC_LAT, idx::DESIRED_VEL];

/// A run as MDF 4 bytes (groups of [`GROUPS`]).
pub fn format_run(run: &SimRun) -> Vec<u8> {
    let groups: Vec<GroupData<'_>> = GROUPS
        .iter()
        .map(|&(name, every, chans)| {
            let rows: Vec<usize> = (0..run.n_steps()).step_by(every).collect();
            GroupData {
                name,
                time: rows.iter().map(|&k| run.time[k]).collect(),
                channels: chans
                    .iter()
                    .map(|&c| ChannelData {
                        name: CHANNELS[c].name,
                        unit: CHANNELS[c].unit,
                        comment: CHANNELS[c].description,
                        values: rows.iter().map(|&k| run.values[k * N_CHANNELS + c]).collect(),
                    })
                    .collect(),
            }
        })
        .collect();
    to_bytes(&groups, Compression::TransposedDeflate)
}

/// The `channels.csv` text of an MDF 4 data set: [`super::write::channels_text`]'s table with
/// the interpolation column.
pub fn channels_text() -> String {
    let entries = CHANNELS
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let interp = if HELD.contains(&i) { Interpolation::Hold } else { Interpolation::Linear };
            ChannelInfo::new(c.name, c.unit, c.subsystem, c.description).with_interpolation(Some(interp))
        })
        .collect();
    ChannelTable::new(entries).to_csv()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_is_in_one_group() {
        let mut all: Vec<usize> = GROUPS.iter().flat_map(|g| g.2.iter().copied()).collect();
        all.sort_unstable();
        assert_eq!(all, (0..N_CHANNELS).collect::<Vec<_>>());
    }
}
