//! Every robot's run history (`checkup score|watch --history DB`, `checkup history DB`): the
//! scored runs of a fleet kept in one SQLite file ([`db`]), and per robot the runs over time, a
//! trend of the score and of each channel and subsystem ([`mod@trend`]), and a flag when a robot's
//! score is **rising** — a defect developing — before it crosses the threshold.
//!
//! The trend of a robot is taken over its last [`TrendOptions::window`] runs (time in days):
//! the Theil–Sen slope and the one-sided Mann–Kendall test. "Rising" means a positive slope with
//! `p_rising < alpha` over at least `min_runs` runs. [`summarize`] also replays the history run
//! by run ([`RobotSummary::flags`]): the flag as it would have been shown after each run, so the
//! first run at which a developing defect was flagged can be compared with the first run whose
//! score crossed the threshold.
//!
//! With a **fleet baseline** ([`TrendOptions::fleet_days`]) the trend is taken on each run's
//! value minus the fleet's level at that time: the median value of the *other* robots' runs
//! that started in the `fleet_days` days up to the run's start (only earlier data, so the replay
//! stays honest). A change every robot shares, such as the season's, cancels; one robot's own
//! rise remains. A run with no other robot's run in that period has no fleet level and is left
//! out of the trend.
//!
//! The channels that drive a rise are those whose own trend (calibrated evidence `z_f` where the
//! score is calibrated, else `ln s_f`) is rising at the same level, steepest first; a subsystem's
//! value per run is its highest channel value.

pub mod date;
pub mod db;
pub mod trend;

use std::collections::BTreeMap;

pub use db::{ChannelRecord, History, HistoryError, RunRecord, StartSource, StoredRun};
use trend::{Trend, trend};

/// Seconds per day: trends are per day.
const DAY: f64 = 86_400.0;

/// How the trend flag is computed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TrendOptions {
    /// The trend looks at a robot's last this many runs.
    pub window: usize,
    /// Significance level of the one-sided Mann–Kendall test.
    pub alpha: f64,
    /// No flag on fewer runs than this.
    pub min_runs: usize,
    /// Fleet baseline: trend on the value minus the other robots' median over this many days
    /// up to each run (module docs); `None`: on the robot's own values.
    pub fleet_days: Option<f64>,
}

impl Default for TrendOptions {
    fn default() -> Self {
        TrendOptions { window: 20, alpha: 0.01, min_runs: 10, fleet_days: None }
    }
}

/// A channel's or subsystem's trend.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct NamedTrend {
    pub name: String,
    /// The channel's subsystem (empty for a subsystem's own trend, or when unknown).
    pub subsystem: String,
    /// Slope per day, test statistics.
    #[serde(flatten)]
    pub trend: Trend,
}

impl serde::Serialize for Trend {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("Trend", 5)?;
        st.serialize_field("n", &self.n)?;
        st.serialize_field("slope_per_day", &self.slope)?;
        st.serialize_field("mann_kendall_s", &self.s)?;
        st.serialize_field("z", &self.z)?;
        st.serialize_field("p_rising", &self.p_rising)?;
        st.end()
    }
}

/// One robot's history and its trend.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RobotSummary {
    pub robot: String,
    /// Its runs, oldest first.
    pub runs: Vec<StoredRun>,
    /// The score's trend over the last `window` runs (`None` with fewer than 3 runs).
    pub trend: Option<Trend>,
    /// The trend is rising now.
    pub rising: bool,
    /// After each run: was the robot flagged rising on the history up to it.
    pub flags: Vec<bool>,
    /// Index of the first run flagged rising.
    pub first_flag: Option<usize>,
    /// Index of the first anomalous run.
    pub first_anomalous: Option<usize>,
    /// Channels rising at the same level, steepest first (empty unless `rising`).
    pub drivers: Vec<NamedTrend>,
    /// Every subsystem's trend over the window, steepest rise first.
    pub subsystems: Vec<NamedTrend>,
}

impl RobotSummary {
    /// The newest run's verdict.
    pub fn latest_anomalous(&self) -> Option<bool> {
        self.runs.last().and_then(|r| r.run.anomalous)
    }
    /// One word for the robot's state: `anomalous` (the newest run), `rising`, `stable`, or
    /// `too few runs`.
    pub fn status(&self, opts: &TrendOptions) -> &'static str {
        if self.latest_anomalous() == Some(true) {
            "anomalous"
        } else if self.rising {
            "rising"
        } else if self.runs.len() < opts.min_runs {
            "too few runs"
        } else {
            "stable"
        }
    }
}

/// The trend of `values` over the runs' start times (days), over the last `window` runs
/// (a value that is not finite, a run without a fleet level, is left out).
fn window_trend(runs: &[StoredRun], values: &[f64], opts: &TrendOptions) -> Option<Trend> {
    let from = runs.len().saturating_sub(opts.window.max(3));
    let (x, y): (Vec<f64>, Vec<f64>) = runs[from..]
        .iter()
        .zip(&values[from..])
        .filter(|(_, v)| v.is_finite())
        .map(|(r, v)| (r.run.started_unix / DAY, *v))
        .unzip();
    trend(&x, &y)
}

/// Every run of the history, for the fleet level: (robot, start, run).
struct Fleet<'a> {
    runs: Vec<&'a StoredRun>,
    days: f64,
}

impl Fleet<'_> {
    /// `value(run)` minus the median of `value` over the other robots' runs that started in the
    /// `days` days up to `run`'s start; NaN when there are none.
    fn relative(&self, run: &StoredRun, value: &dyn Fn(&StoredRun) -> f64) -> f64 {
        let (t, from) = (run.run.started_unix, run.run.started_unix - self.days * DAY);
        let mut peers: Vec<f64> = self
            .runs
            .iter()
            .filter(|p| p.run.robot != run.run.robot && (from..=t).contains(&p.run.started_unix))
            .map(|p| value(p))
            .filter(|v| v.is_finite())
            .collect();
        if peers.is_empty() {
            return f64::NAN;
        }
        peers.sort_by(f64::total_cmp);
        let n = peers.len();
        let median = if n % 2 == 1 { peers[n / 2] } else { 0.5 * (peers[n / 2 - 1] + peers[n / 2]) };
        value(run) - median
    }
}

fn is_rising(t: Option<&Trend>, n_runs: usize, opts: &TrendOptions) -> bool {
    t.is_some_and(|t| n_runs >= opts.min_runs && t.slope > 0.0 && t.p_rising < opts.alpha)
}

/// A channel's value in a run for its trend: calibrated evidence, else `ln s_f`.
fn channel_value(c: &ChannelRecord) -> f64 {
    c.z_f.unwrap_or_else(|| c.s_f.max(crate::calibration::LOG_FLOOR).ln())
}

/// Groups `runs` by robot (sorted by robot, each oldest first) and computes each robot's trend,
/// replayed flags, drivers and subsystem trends.
pub fn summarize(runs: Vec<StoredRun>, opts: &TrendOptions) -> Vec<RobotSummary> {
    let all = runs.clone();
    let fleet = opts.fleet_days.map(|days| Fleet { runs: all.iter().collect(), days });
    let mut by_robot: BTreeMap<String, Vec<StoredRun>> = BTreeMap::new();
    for r in runs {
        by_robot.entry(r.run.robot.clone()).or_default().push(r);
    }
    by_robot
        .into_iter()
        .map(|(robot, mut runs)| robot_summary(robot, std::mem::take(&mut runs), opts, fleet.as_ref()))
        .collect()
}

fn robot_summary(robot: String, mut runs: Vec<StoredRun>, opts: &TrendOptions, fleet: Option<&Fleet>) -> RobotSummary {
    runs.sort_by(|a, b| a.run.started_unix.total_cmp(&b.run.started_unix).then(a.id.cmp(&b.id)));
    // A run's value for the trend: its own, or relative to the fleet's level then.
    let series = |value: &dyn Fn(&StoredRun) -> f64| -> Vec<f64> {
        match fleet {
            Some(f) => runs.iter().map(|r| f.relative(r, value)).collect(),
            None => runs.iter().map(value).collect(),
        }
    };
    let scores = series(&|r| r.run.score);
    let flags: Vec<bool> = (0..runs.len())
        .map(|k| is_rising(window_trend(&runs[..=k], &scores[..=k], opts).as_ref(), k + 1, opts))
        .collect();
    let trend = window_trend(&runs, &scores, opts);
    let rising = flags.last().copied().unwrap_or(false);
    // Channels and subsystems, by name, in the newest run's channel order.
    let names: Vec<(String, String)> = runs
        .last()
        .map(|r| r.run.channels.iter().map(|c| (c.channel.clone(), c.subsystem.clone())).collect())
        .unwrap_or_default();
    let value_of = |run: &StoredRun, name: &str| {
        run.run.channels.iter().find(|c| c.channel == name).map(channel_value).unwrap_or(f64::NAN)
    };
    // A channel missing from some run has no trend of its own values (fleet-relative values
    // without a level are left out point by point).
    let usable = |v: &[f64]| fleet.is_some() || v.iter().all(|x| x.is_finite());
    let mut channel_trends = Vec::new();
    for (name, subsystem) in &names {
        let v = series(&|r| value_of(r, name));
        if usable(&v)
            && let Some(t) = window_trend(&runs, &v, opts)
        {
            channel_trends.push(NamedTrend { name: name.clone(), subsystem: subsystem.clone(), trend: t });
        }
    }
    let mut subsystem_names: Vec<&String> = names.iter().map(|(_, s)| s).filter(|s| !s.is_empty()).collect();
    subsystem_names.sort();
    subsystem_names.dedup();
    let mut subsystems: Vec<NamedTrend> = subsystem_names
        .into_iter()
        .filter_map(|s| {
            let members: Vec<&String> = names.iter().filter(|(_, sub)| sub == s).map(|(n, _)| n).collect();
            let v = series(&|r| members.iter().map(|m| value_of(r, m)).fold(f64::NEG_INFINITY, f64::max));
            if !usable(&v) {
                return None;
            }
            window_trend(&runs, &v, opts).map(|t| NamedTrend { name: s.clone(), subsystem: String::new(), trend: t })
        })
        .collect();
    subsystems.sort_by(|a, b| b.trend.slope.total_cmp(&a.trend.slope));
    let mut drivers: Vec<NamedTrend> = if rising {
        channel_trends.into_iter().filter(|c| is_rising(Some(&c.trend), runs.len(), opts)).collect()
    } else {
        Vec::new()
    };
    drivers.sort_by(|a, b| b.trend.slope.total_cmp(&a.trend.slope));
    RobotSummary {
        first_flag: flags.iter().position(|&f| f),
        first_anomalous: runs.iter().position(|r| r.run.anomalous == Some(true)),
        robot,
        runs,
        trend,
        rising,
        flags,
        drivers,
        subsystems,
    }
}

/// A time stamp at or after this (2001-09-09) is taken as Unix seconds: the data's own start.
pub const UNIX_TIME_FROM: f64 = 1e9;

/// The start of a run: `--started` when given, else the data's first time stamp when it is Unix
/// seconds ([`UNIX_TIME_FROM`]), else the run file's modification time, else the clock.
pub fn start_time(flag: Option<f64>, first_time: Option<f64>, file_mtime: Option<f64>) -> (f64, StartSource) {
    if let Some(t) = flag {
        return (t, StartSource::Flag);
    }
    if let Some(t) = first_time.filter(|t| t.is_finite() && *t >= UNIX_TIME_FROM) {
        return (t, StartSource::Data);
    }
    if let Some(t) = file_mtime {
        return (t, StartSource::File);
    }
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64());
    (now, StartSource::Clock)
}

/// Who and what a record is about, besides its score.
#[derive(Debug, Clone)]
pub struct RunMeta {
    pub robot: String,
    pub started_unix: f64,
    pub start_source: StartSource,
    pub file: String,
    pub file_sha256: String,
    pub model: String,
    pub model_sha256: String,
    /// `score` or `watch`.
    pub recorded_by: String,
}

/// The record of a run scored by `det`: every channel's `s_f` (and `z_f`), the top channels,
/// the verdict at the model's threshold.
pub fn record_of(
    det: &crate::detector::Detector,
    score: &crate::score::RunScore,
    scored_steps: usize,
    meta: RunMeta,
) -> RunRecord {
    let names = det.channels();
    let channels = names
        .iter()
        .enumerate()
        .map(|(c, name)| ChannelRecord {
            channel: name.clone(),
            subsystem: det.bundle.header.channel_info.subsystem(name).unwrap_or_default().to_string(),
            s_f: score.s_f[c],
            z_f: score.evidence.as_ref().map(|z| z[c]),
        })
        .collect();
    RunRecord {
        robot: meta.robot,
        started_unix: meta.started_unix,
        start_source: meta.start_source,
        file: meta.file,
        file_sha256: meta.file_sha256,
        model: meta.model,
        model_sha256: meta.model_sha256,
        score: score.s_sample,
        threshold: det.threshold().map(|t| t.value),
        anomalous: det.is_anomalous(score.s_sample),
        calibrated: score.evidence.is_some(),
        scored_steps,
        top_channels: score.top_channels.iter().map(|&c| names[c].clone()).collect(),
        channels,
        recorded_by: meta.recorded_by,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stored(id: i64, robot: &str, day: f64, score: f64, z: [f64; 2]) -> StoredRun {
        StoredRun {
            id,
            recorded_unix: 0.0,
            run: RunRecord {
                robot: robot.into(),
                started_unix: day * DAY,
                start_source: StartSource::Data,
                file: String::new(),
                file_sha256: format!("{id}"),
                model: String::new(),
                model_sha256: String::new(),
                score,
                threshold: Some(2.0),
                anomalous: Some(score > 2.0),
                calibrated: true,
                scored_steps: 1,
                top_channels: vec![],
                channels: vec![
                    ChannelRecord { channel: "a".into(), subsystem: "wheel".into(), s_f: 1.0, z_f: Some(z[0]) },
                    ChannelRecord { channel: "b".into(), subsystem: "gps".into(), s_f: 1.0, z_f: Some(z[1]) },
                ],
                recorded_by: "score".into(),
            },
        }
    }

    #[test]
    fn start_time_prefers_flag_then_unix_data_then_file() {
        assert_eq!(start_time(Some(5.0), Some(1.7e9), Some(9.0)), (5.0, StartSource::Flag));
        assert_eq!(start_time(None, Some(1.7e9), Some(9.0)), (1.7e9, StartSource::Data));
        assert_eq!(start_time(None, Some(0.0), Some(9.0)), (9.0, StartSource::File), "t = 0 is not a date");
        assert_eq!(start_time(None, None, None).1, StartSource::Clock);
    }

    /// A robot whose score creeps up is flagged before it crosses the threshold, with the
    /// channel that rises named; a flat one never is.
    #[test]
    fn flags_a_creeping_score_before_the_threshold_and_names_the_channel() {
        let noise = |i: usize| ((i * 7919) % 13) as f64 / 13.0 - 0.5;
        let mut runs = Vec::new();
        for i in 0..40 {
            let d = i as f64 * 3.0;
            let creep = if i >= 10 { 0.06 * (i - 10) as f64 } else { 0.0 };
            runs.push(stored(i as i64, "sick", d, 0.8 + creep + 0.1 * noise(i), [0.5 + 2.0 * creep, 0.3]));
            runs.push(stored(100 + i as i64, "well", d, 0.8 + 0.1 * noise(i + 3), [0.5, 0.3]));
        }
        let s = summarize(runs, &TrendOptions::default());
        assert_eq!(s.len(), 2);
        let (sick, well) = (&s[0], &s[1]);
        assert_eq!(sick.robot, "sick");
        let flag = sick.first_flag.expect("the creeping robot is flagged");
        let crossed = sick.first_anomalous.expect("it crosses the threshold in the end");
        assert!(flag < crossed, "flagged at run {flag}, crossed at {crossed}");
        assert!(sick.rising && sick.status(&TrendOptions::default()) == "anomalous");
        assert_eq!(sick.drivers.first().map(|d| d.name.as_str()), Some("a"));
        assert_eq!(sick.subsystems[0].name, "wheel");
        assert_eq!(well.first_flag, None, "{:?}", well.trend);
        assert!(!well.rising && well.drivers.is_empty());
        assert_eq!(well.status(&TrendOptions::default()), "stable");
    }

    /// A rise every robot shares (the season) flags every robot on its own values; against the
    /// fleet baseline only the robot whose score rises beyond the others' is flagged.
    #[test]
    fn fleet_baseline_cancels_a_shared_rise_and_keeps_one_robots_own() {
        let noise = |i: usize| ((i * 7919) % 13) as f64 / 13.0 - 0.5;
        let mut runs = Vec::new();
        for i in 0..40 {
            let season = 0.03 * i as f64;
            for (k, robot) in ["a", "b", "c", "sick"].iter().enumerate() {
                let d = i as f64 * 3.0 + k as f64 * 0.5;
                let own = if *robot == "sick" && i >= 15 { 0.05 * (i - 15) as f64 } else { 0.0 };
                let id = (k * 100 + i) as i64;
                runs.push(stored(id, robot, d, 0.8 + season + own + 0.1 * noise(i + 5 * k), [0.5 + own, 0.3]));
            }
        }
        let own = summarize(runs.clone(), &TrendOptions::default());
        assert!(own.iter().all(|s| s.first_flag.is_some()), "the shared rise flags every robot on its own values");
        let opts = TrendOptions { fleet_days: Some(7.0), ..TrendOptions::default() };
        let s = summarize(runs, &opts);
        for r in &s {
            assert_eq!(r.first_flag.is_some(), r.robot == "sick", "{}: {:?}", r.robot, r.trend);
        }
        let sick = s.iter().find(|r| r.robot == "sick").unwrap();
        assert!(sick.first_flag.unwrap() > 15, "not before its own rise: {:?}", sick.first_flag);
        assert_eq!(sick.drivers.first().map(|d| d.name.as_str()), Some("a"));
        // A robot alone has no fleet level: no trend, no flag.
        let alone: Vec<StoredRun> = (0..20).map(|i| stored(i, "solo", i as f64, 0.1 * i as f64, [0.0, 0.0])).collect();
        let s = summarize(alone, &opts);
        assert!(s[0].trend.is_none() && s[0].first_flag.is_none());
    }
}
