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
//!   (weeks - 1 - onset)` mm in week `w`; its runs are labelled anomalous from the onset.
//! * Commissioning: every robot's runs of the first [`FleetOptions::commissioning_weeks`] weeks
//!   (all before the onset, so all normal) form the training data a fleet operator has when the
//!   robots go into service: of each robot's commissioning runs, in time order, two of every
//!   four are `train`, one `knn` (the reference runs) and one `val` (the threshold). Every later
//!   run is `test`: what is scored into the history. `checkup train --data FLEET` therefore
//!   trains on the fleet's own commissioning period (and the maker's runs), nothing after it.
//! * The maker's reference runs ([`maker_specs`], [`FleetOptions::maker_runs`]): `train` runs
//!   of instance [`MAKER_INSTANCE`] over every season, written first. A fleet commissioned in
//!   winter has no summer run of its own (measured: without them, every healthy robot's score
//!   rose with the season and was flagged).
//!
//! Written with [`super::write_runs`] (`manifest.csv` with the `instance`, `defect` and
//! `severity` columns) plus `fleet.csv`: `path,robot,started,split,defect,severity` for every
//! fleet run, the manifest that `checkup score --history DB --manifest fleet.csv` reads robots and
//! start times from.

use std::path::Path;

use rand::Rng;

use super::noise::{mix64, stream, uniform};
use super::spec::{CHECKUP_DURATION_S, Corner, Defect, DefectKind, Label, RunSpec, Season, Split};
use super::write::run_names;
use super::{RunFormat, SimError, Summary, Trajectory, Weather, write_runs};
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
    /// Weeks 0..this are the commissioning period: the `train`, `knn` and `val` runs (at most
    /// `onset_week`, at least 1).
    pub commissioning_weeks: usize,
    /// The maker's reference runs shipped with the robots ([`maker_specs`]): runs of instance
    /// [`MAKER_INSTANCE`] spread over every season and dry and wet roads.
    pub maker_runs: usize,
    /// Where the maker's runs go: all `train` (`false`), or, like the commissioning runs, also
    /// the `knn` reference and the `val` threshold (`true`; [`maker_split`]), so that the
    /// reference and the threshold see every season too.
    pub maker_reference: bool,
}

/// The maker's own robot, not one of the fleet's (at most 5 robots then).
pub const MAKER_INSTANCE: u8 = 6;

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
            commissioning_weeks: 4,
            maker_runs: 16,
            maker_reference: false,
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

impl FleetOptions {
    /// Checks the options against each other; the error's `field` names the option at fault
    /// (`robots`, `weeks`, `runs_per_week`, `onset_week`, `commissioning_weeks`), so the CLI can
    /// name its flag.
    pub fn check(&self) -> Result<(), SimError> {
        let bad = |field, reason: String| Err(SimError::InvalidSpec { field, reason });
        let most = if self.maker_runs > 0 { MAKER_INSTANCE - 1 } else { 6 };
        if !(1..=most).contains(&self.robots) || !(1..=self.robots).contains(&self.degrading) {
            return bad(
                "robots",
                format!(
                    "{} robots (1..={most}{}), degrading robot {} must be one of them",
                    self.robots,
                    if self.maker_runs > 0 { "; instance 6 is the maker's" } else { "" },
                    self.degrading
                ),
            );
        }
        if self.weeks == 0 {
            return bad("weeks", format!("{}: must be at least 1", self.weeks));
        }
        if self.runs_per_week == 0 {
            return bad("runs_per_week", format!("{}: must be at least 1", self.runs_per_week));
        }
        if self.onset_week >= self.weeks {
            return bad("onset_week", format!("{}: must be below the weeks ({})", self.onset_week, self.weeks));
        }
        if self.commissioning_weeks == 0 || self.commissioning_weeks > self.onset_week {
            return bad(
                "commissioning_weeks",
                format!(
                    "{}: must be 1 to the onset week ({}), the commissioning runs are the normal training data",
                    self.commissioning_weeks, self.onset_week
                ),
            );
        }
        Ok(())
    }
}

/// The fleet's runs in time order (by start, then robot). Deterministic in `seed`.
pub fn fleet_runs(opts: &FleetOptions, seed: u64) -> Result<Vec<FleetRun>, SimError> {
    opts.check()?;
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
                let split = if week < opts.commissioning_weeks {
                    commissioning_split(week * opts.runs_per_week + k)
                } else {
                    Split::Test
                };
                out.push(FleetRun {
                    spec: RunSpec {
                        split,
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

/// The split of a robot's `j`-th commissioning run (0-based, time order): two of every four
/// `train`, then one `knn`, one `val`, so each split spans the whole commissioning period.
fn commissioning_split(j: usize) -> Split {
    match j % 4 {
        0 | 1 => Split::Train,
        2 => Split::Knn,
        _ => Split::Val,
    }
}

/// The split of the maker's `i`-th run with [`FleetOptions::maker_reference`]: its round of
/// the four seasons (`i / 4`) and that round's dry or wet twin form a pair (`i / 8`), split as
/// the commissioning runs (`commissioning_split`: two pairs `train`, one `knn`, one `val`), so
/// each split that gets a pair has every season on a dry and a wet road.
pub fn maker_split(i: usize, reference: bool) -> Split {
    if reference { commissioning_split(i / (2 * Season::ALL.len())) } else { Split::Train }
}

/// The maker's reference runs: `n` normal checkup runs of instance [`MAKER_INSTANCE`], the
/// seasons and dry/wet roads in turn, on the fleet's tracks, wear of a robot just maintained;
/// group `maker`, split `train` or, with `reference`, [`maker_split`]. A fleet commissioned in
/// winter has seen no summer: these runs are what tells the model that a warm battery and
/// grippier tires are normal.
pub fn maker_specs(n: usize, seed: u64, reference: bool) -> Vec<RunSpec> {
    let mut rng = stream(seed, 0x3A6E_0000);
    (0..n)
        .map(|i| {
            let season = Season::ALL[i % Season::ALL.len()];
            let weather = if (i / Season::ALL.len()).is_multiple_of(2) { Weather::Dry } else { Weather::Wet };
            RunSpec {
                split: maker_split(i, reference),
                label: Label::Normal,
                instance: MAKER_INSTANCE,
                trajectory: Trajectory::Checkup,
                duration_s: CHECKUP_DURATION_S,
                weather,
                season,
                target: true,
                wear: uniform(&mut rng, 0.0, 0.05),
                track: rng.random_range(0..HOME_TRACKS),
                defect: None,
                group: "maker".into(),
                seed: mix64(seed ^ mix64(0x3A6E_0000 + i as u64)),
            }
        })
        .collect()
}

/// Simulates the fleet and writes it to `out` (see the module docs for the files).
pub fn write_fleet(
    opts: &FleetOptions,
    seed: u64,
    out: &Path,
    progress: &dyn Fn(usize, usize),
) -> Result<Summary, SimError> {
    let runs = fleet_runs(opts, seed)?;
    let mut specs = maker_specs(opts.maker_runs, seed, opts.maker_reference);
    let maker = specs.len();
    specs.extend(runs.iter().map(|r| r.spec.clone()));
    let summary = write_runs(&specs, out, progress)?;
    let mut text = String::from("path,robot,started,split,defect,severity\n");
    for (r, name) in runs.iter().zip(run_names(&specs, RunFormat::Csv).into_iter().skip(maker)) {
        let (d, s) = match &r.spec.defect {
            Some(d) => (d.kind.as_str(), format!("{:.3}", d.severity)),
            None => ("", String::new()),
        };
        text += &format!("{name},{},{},{},{d},{s}\n", r.robot, format_datetime(r.started_unix), r.spec.split);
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
        assert!(fleet_runs(&FleetOptions { degrading: 9, ..o.clone() }, 0).is_err());
        assert!(fleet_runs(&FleetOptions { commissioning_weeks: 0, ..o.clone() }, 0).is_err());
        assert!(fleet_runs(&FleetOptions { commissioning_weeks: 9, ..o }, 0).is_err(), "past the onset");
    }

    /// The commissioning period is the fleet's training data: every robot in train, knn and
    /// val, none of them defective, all before the onset and before every test run.
    #[test]
    fn commissioning_splits_are_normal_and_precede_the_scored_runs() {
        let o = FleetOptions::default();
        let runs = fleet_runs(&o, 3).unwrap();
        let onset = o.start_unix + (o.onset_week * 7 * 86_400) as f64;
        let commissioning_end = o.start_unix + (o.commissioning_weeks * 7 * 86_400) as f64;
        let (fit, test): (Vec<&FleetRun>, Vec<&FleetRun>) = runs.iter().partition(|r| r.spec.split != Split::Test);
        assert_eq!(fit.len(), o.robots as usize * o.commissioning_weeks * o.runs_per_week);
        for r in &fit {
            assert!(r.spec.defect.is_none() && r.spec.label == Label::Normal, "{r:?}");
            assert!(r.started_unix < commissioning_end && r.started_unix < onset);
        }
        assert!(test.iter().all(|r| r.started_unix >= commissioning_end));
        for split in [Split::Train, Split::Knn, Split::Val] {
            for robot in 1..=o.robots {
                let n = fit.iter().filter(|r| r.spec.split == split && r.spec.instance == robot).count();
                assert!(n >= 1, "robot {robot} has no {split} run");
            }
        }
        assert!(test.iter().any(|r| r.spec.defect.is_some()), "the defect is in the scored runs");
    }

    /// A fleet in its second year: with a year of commissioning (the walk-through's `--weeks 78
    /// --onset-week 60 --commissioning-weeks 52`) every robot has `train`, `knn` and `val` runs
    /// in every season, so the reference and the threshold have seen each unit in each season;
    /// the scored half year after it keeps eight weeks without the defect and then the same rise
    /// to the full severity.
    #[test]
    fn a_year_of_commissioning_covers_every_robot_in_every_season() {
        let o = FleetOptions { weeks: 78, onset_week: 60, commissioning_weeks: 52, ..Default::default() };
        let runs = fleet_runs(&o, 1).unwrap();
        assert_eq!(runs.len(), 5 * 78 * 2);
        for split in [Split::Train, Split::Knn, Split::Val] {
            for robot in 1..=o.robots {
                for season in Season::ALL {
                    assert!(
                        runs.iter()
                            .any(|r| r.spec.split == split && r.spec.instance == robot && r.spec.season == *season),
                        "robot {robot} has no {season} {split} run"
                    );
                }
            }
        }
        let sick: Vec<&FleetRun> =
            runs.iter().filter(|r| r.robot == "robot-3" && r.spec.split == Split::Test).collect();
        assert_eq!(sick.len(), 26 * 2);
        let sev: Vec<f64> = sick.iter().map(|r| r.spec.defect.map_or(0.0, |d| d.severity)).collect();
        assert_eq!(sev[..16].iter().sum::<f64>(), 0.0, "eight scored weeks before the onset");
        assert!(sev.windows(2).all(|w| w[1] >= w[0]) && (sev.last().unwrap() - 2.0).abs() < 1e-12);
        assert!(runs.iter().filter(|r| r.spec.split != Split::Test).all(|r| r.spec.defect.is_none()));
    }

    /// With `maker_reference`, the maker's runs are in `train`, `knn` and `val` at 2:1:1, and
    /// each of `knn` and `val` has every season on a dry and on a wet road; without, all `train`.
    #[test]
    fn maker_reference_puts_every_season_into_knn_and_val() {
        let specs = maker_specs(32, 4, true);
        for (split, n) in [(Split::Train, 16), (Split::Knn, 8), (Split::Val, 8)] {
            let of: Vec<&RunSpec> = specs.iter().filter(|s| s.split == split).collect();
            assert_eq!(of.len(), n, "{split}");
            for season in Season::ALL {
                for weather in [Weather::Dry, Weather::Wet] {
                    assert!(
                        of.iter().any(|s| s.season == *season && s.weather == weather),
                        "{split} has no {season} {weather:?} run"
                    );
                }
            }
        }
        assert!(maker_specs(32, 4, false).iter().all(|s| s.split == Split::Train));
        // The runs themselves do not depend on where they go.
        let strip = |v: Vec<RunSpec>| v.into_iter().map(|s| RunSpec { split: Split::Train, ..s }).collect::<Vec<_>>();
        assert_eq!(strip(maker_specs(32, 4, true)), strip(maker_specs(32, 4, false)));
    }

    /// On disk: `manifest.csv` has the splits `train` needs (the maker's runs among `train`),
    /// and `fleet.csv` names every fleet run of the manifest with its robot and split.
    #[test]
    fn written_fleet_is_a_training_set_and_a_history_manifest() {
        let o = FleetOptions {
            robots: 2,
            weeks: 3,
            onset_week: 2,
            commissioning_weeks: 2,
            degrading: 2,
            maker_runs: 2,
            ..Default::default()
        };
        let d = tempfile::tempdir().unwrap();
        write_fleet(&o, 1, d.path(), &|_, _| {}).unwrap();
        let m = crate::dataset::Manifest::read(d.path()).unwrap();
        for s in [Split::Train, Split::Knn, Split::Val, Split::Test] {
            assert!(m.has_split(s), "{s}");
        }
        assert!(m.entries.iter().filter(|e| e.split != Split::Test).all(|e| e.label == Label::Normal));
        let maker: Vec<_> = m.entries.iter().filter(|e| e.meta("group") == Some("maker")).collect();
        assert_eq!(maker.len(), 2);
        assert!(maker.iter().all(|e| e.split == Split::Train && e.meta("instance") == Some("6")));
        let fleet = std::fs::read_to_string(d.path().join("fleet.csv")).unwrap();
        let mut lines = fleet.lines();
        assert_eq!(lines.next(), Some("path,robot,started,split,defect,severity"));
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), m.entries.len() - maker.len());
        for row in &rows {
            let e =
                m.entries.iter().find(|e| e.path == row[0]).unwrap_or_else(|| panic!("{row:?} not in the manifest"));
            assert_eq!(e.split.as_str(), row[3]);
            assert_eq!(Some(row[1]), e.meta("group"), "robot = the manifest's group");
            assert!(d.path().join(row[0]).is_file());
        }
    }
}
