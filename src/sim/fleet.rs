//! A simulated fleet over months (`checkup simulate --preset fleet`): several robots, each driving
//! its checkup run twice a week through the seasons, one of which develops a defect gradually
//! (steering linkage play that grows week by week from an onset date), the others staying normal.
//! It is the data the run history ([`crate::history`]) is shown and measured on.
//!
//! * Robots: instances 1..=`robots` of the simulator (`robot-1`, ...), dates from
//!   [`FleetOptions::start_unix`], two runs a week at a random hour of the working day; the
//!   season follows the calendar month, the weather is dry or wet (wet more often in autumn and
//!   winter), one of the site's three checkup tracks (those of the presets' training runs), and
//!   the wear of a robot just maintained (0-0.05): a checkup run follows maintenance.
//! * The degrading robot: from `onset_week` on, steering play `max_severity * (w - onset) /
//!   (weeks - onset)` mm in week `w`; its runs are labelled anomalous from the onset.
//!
//! Written with [`super::write_runs`] (`manifest.csv` with the `instance`, `defect` and
//! `severity` columns, split `test`) plus `fleet.csv`: `path,robot,started,defect,severity`, the
//! manifest that `checkup score --history DB --manifest fleet.csv` reads robots and start times
//! from.

use std::path::Path;

use rand::Rng;

use super::noise::{mix64, stream, uniform};
use super::spec::{CHECKUP_DURATION_S, Corner, Defect, DefectKind, Label, RunSpec, Season, Split};
use super::{SimError, Summary, Trajectory, Weather, write_runs};
use crate::fsutil::write_atomic;
use crate::history::date::{civil_from_days, format_datetime};

/// Track positions the fleet's checkup runs use: the site's first three, where the presets'
/// training runs are recorded too.
const HOME_TRACKS: u8 = 3;

/// The fleet's size and the developing defect.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetOptions {
    /// Robots (simulator instances 1..=robots, at most 6).
    pub robots: u8,
    pub weeks: usize,
    pub runs_per_week: usize,
    /// Monday of the first week, Unix seconds (UTC).
    pub start_unix: f64,
    /// The robot that degrades (an instance number).
    pub degrading: u8,
    pub defect: DefectKind,
    /// First week with the defect (severity grows from 0 there).
    pub onset_week: usize,
    /// Severity in the last week.
    pub max_severity: f64,
}

impl Default for FleetOptions {
    fn default() -> Self {
        FleetOptions {
            robots: 5,
            weeks: 26,
            runs_per_week: 2,
            // 2024-01-01, a Monday.
            start_unix: 1_704_067_200.0,
            degrading: 3,
            defect: DefectKind::Steering,
            onset_week: 8,
            max_severity: 2.0,
        }
    }
}

/// One run of the fleet: its spec, robot and start.
#[derive(Debug, Clone)]
pub struct FleetRun {
    pub spec: RunSpec,
    pub robot: String,
    pub started_unix: f64,
}

fn season_of(unix: f64) -> Season {
    let (_, m, _) = civil_from_days((unix / 86_400.0).floor() as i64);
    match m {
        12 | 1 | 2 => Season::Winter,
        3..=5 => Season::Spring,
        6..=8 => Season::Summer,
        _ => Season::Autumn,
    }
}

/// The fleet's runs in time order (by start, then robot). Deterministic in `seed`.
pub fn fleet_runs(opts: &FleetOptions, seed: u64) -> Result<Vec<FleetRun>, SimError> {
    if !(1..=6).contains(&opts.robots) || !(1..=opts.robots).contains(&opts.degrading) {
        return Err(SimError::InvalidSpec {
            field: "fleet",
            reason: format!("{} robots (1..=6), degrading robot {} must be one of them", opts.robots, opts.degrading),
        });
    }
    if opts.weeks == 0 || opts.runs_per_week == 0 || opts.onset_week >= opts.weeks {
        return Err(SimError::InvalidSpec {
            field: "fleet",
            reason: format!("{} weeks, {} runs a week, onset week {}", opts.weeks, opts.runs_per_week, opts.onset_week),
        });
    }
    let mut out = Vec::new();
    for robot in 1..=opts.robots {
        let mut rng = stream(seed, 0xF1EE7 + robot as u64);
        let corner = Corner::Fl;
        for week in 0..opts.weeks {
            for k in 0..opts.runs_per_week {
                let day = (k * 7 / opts.runs_per_week + rng.random_range(0..2usize)) as f64;
                let hour = uniform(&mut rng, 8.0, 17.0);
                let started = (opts.start_unix + (week as f64 * 7.0 + day) * 86_400.0 + hour * 3600.0).round();
                let season = season_of(started);
                let wet = match season {
                    Season::Autumn | Season::Winter => 0.45,
                    _ => 0.25,
                };
                let weather = if uniform(&mut rng, 0.0, 1.0) < wet { Weather::Wet } else { Weather::Dry };
                let wear = uniform(&mut rng, 0.0, 0.05);
                let defect = (robot == opts.degrading && week >= opts.onset_week).then(|| Defect {
                    kind: opts.defect,
                    severity: opts.max_severity * (week - opts.onset_week) as f64
                        / (opts.weeks - 1 - opts.onset_week).max(1) as f64,
                    corner,
                });
                let n = out.len() as u64;
                out.push(FleetRun {
                    spec: RunSpec {
                        split: Split::Test,
                        label: if defect.is_some() { Label::Anomalous } else { Label::Normal },
                        instance: robot,
                        trajectory: Trajectory::Checkup,
                        duration_s: CHECKUP_DURATION_S,
                        weather,
                        season,
                        target: true,
                        wear,
                        track: rng.random_range(0..HOME_TRACKS),
                        defect,
                        group: format!("robot-{robot}"),
                        seed: mix64(seed ^ mix64(0xF1_0000 + n)),
                    },
                    robot: format!("robot-{robot}"),
                    started_unix: started,
                });
            }
        }
    }
    out.sort_by(|a, b| a.started_unix.total_cmp(&b.started_unix).then(a.robot.cmp(&b.robot)));
    Ok(out)
}

/// Simulates the fleet and writes it to `out` (see the module docs for the files).
pub fn write_fleet(
    opts: &FleetOptions,
    seed: u64,
    out: &Path,
    progress: &dyn Fn(usize, usize),
) -> Result<Summary, SimError> {
    let runs = fleet_runs(opts, seed)?;
    let specs: Vec<RunSpec> = runs.iter().map(|r| r.spec.clone()).collect();
    let summary = write_runs(&specs, out, progress)?;
    let mut text = String::from("path,robot,started,defect,severity\n");
    for (i, r) in runs.iter().enumerate() {
        let (d, s) = match &r.spec.defect {
            Some(d) => (d.kind.as_str(), format!("{:.3}", d.severity)),
            None => ("", String::new()),
        };
        text += &format!("runs/test_{i:03}.csv,{},{},{d},{s}\n", r.robot, format_datetime(r.started_unix));
    }
    let path = out.join("fleet.csv");
    write_atomic(&path, |w| std::io::Write::write_all(w, text.as_bytes()))
        .map_err(|source| SimError::Io { path: path.clone(), source })?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_robot_degrades_gradually_the_others_stay_normal() {
        let o = FleetOptions::default();
        let runs = fleet_runs(&o, 0).unwrap();
        assert_eq!(runs.len(), 5 * 26 * 2);
        assert!(runs.windows(2).all(|w| w[0].started_unix <= w[1].started_unix));
        let sick: Vec<&FleetRun> = runs.iter().filter(|r| r.robot == "robot-3").collect();
        let sev: Vec<f64> = sick.iter().map(|r| r.spec.defect.map_or(0.0, |d| d.severity)).collect();
        assert!(sev.windows(2).all(|w| w[1] >= w[0]), "severity never decreases");
        assert_eq!(sev[..16].iter().sum::<f64>(), 0.0, "no defect before week 8");
        assert!((sev.last().unwrap() - 2.0).abs() < 1e-12);
        assert!(runs.iter().filter(|r| r.robot != "robot-3").all(|r| r.spec.defect.is_none()));
        // Half a year from January: winter, spring and summer runs.
        for s in [Season::Winter, Season::Spring, Season::Summer] {
            assert!(runs.iter().any(|r| r.spec.season == s), "{s}");
        }
        for r in &runs {
            r.spec.validate().unwrap();
        }
        assert_eq!(fleet_runs(&o, 0).unwrap().len(), runs.len());
        assert!(fleet_runs(&FleetOptions { degrading: 9, ..o }, 0).is_err());
    }
}
