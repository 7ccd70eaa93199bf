//! `checkup history DB [--robot ID] [--since DATE] [--json] [--report DIR]`
//!
//! Per robot: its runs over time with their verdicts, the trend of its score (Theil–Sen slope,
//! Mann–Kendall test over the recent runs), whether it is rising, and the channels that drive
//! the rise. Exit code 0; 1 when any robot is rising or its newest run is anomalous; 2 on error.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use checkup::history::{self, History, RobotSummary, TrendOptions, date};
use checkup::report::{self, Driver, HistoryPoint, HistoryReport, RobotHistory};
use checkup::store::{Location, RetryPolicy};
use serde::Serialize;

use super::common;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The run history written by `score --history` / `watch --history`: a SQLite file or a
    /// PostgreSQL database (`postgres://user@host/db`).
    pub db: Location,
    /// Only this robot.
    #[arg(long, value_name = "ID")]
    pub robot: Option<String>,
    /// Only runs that started on or after this date (YYYY-MM-DD[THH:MM[:SS]][Z], UTC).
    #[arg(long, value_name = "DATE")]
    pub since: Option<String>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write the HTML history page into this folder.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// The trend looks at each robot's last this many runs.
    #[arg(long, default_value_t = TrendOptions::default().window)]
    pub window: usize,
    /// Significance level of the one-sided Mann–Kendall test for "rising".
    #[arg(long, default_value_t = TrendOptions::default().alpha)]
    pub alpha: f64,
    /// No "rising" flag on fewer runs than this.
    #[arg(long, default_value_t = TrendOptions::default().min_runs)]
    pub min_runs: usize,
    /// Fleet baseline: the trend is taken on each run's score minus the median score of the
    /// other robots' runs of the DAYS days up to it, so a change all robots share (the season)
    /// cancels.
    #[arg(long, value_name = "DAYS")]
    pub fleet_days: Option<f64>,
    /// Print every run, not only each robot's summary.
    #[arg(long)]
    pub runs: bool,
}

#[derive(Serialize)]
struct RobotOut<'a> {
    status: &'static str,
    #[serde(flatten)]
    summary: &'a RobotSummary,
}

#[derive(Serialize)]
struct Out<'a> {
    db: String,
    options: TrendOptions,
    robots: Vec<RobotOut<'a>>,
}

fn method(o: &TrendOptions) -> String {
    let of = match o.fleet_days {
        Some(d) => format!(
            "each robot's score minus the fleet's level (the median score of the other robots' runs of the {d} days up to each run; a change all robots share cancels)"
        ),
        None => "each robot's score".to_string(),
    };
    format!(
        "Trend of {of} over its last {} runs against time: Theil–Sen slope (the median of all pairwise slopes) and the one-sided Mann–Kendall test; \"rising\" = positive slope with p < {} over at least {} runs. A flag on a run means the robot was rising on the history up to that run. Channels driving the rise: channels whose own evidence rises at the same level.",
        o.window, o.alpha, o.min_runs
    )
}

pub fn run(a: Args) -> Result<ExitCode> {
    anyhow::ensure!(a.window >= 3, "--window must be at least 3, got {}", a.window);
    anyhow::ensure!(a.alpha > 0.0 && a.alpha < 1.0, "--alpha must be in (0, 1), got {}", a.alpha);
    if let Some(path) = a.db.path() {
        anyhow::ensure!(path.exists(), "{}: no such history file", path.display());
    }
    let since = match &a.since {
        Some(s) => Some(date::parse_datetime(s).with_context(|| format!("--since {s:?}: expected YYYY-MM-DD"))?),
        None => None,
    };
    if let Some(d) = a.fleet_days {
        anyhow::ensure!(d.is_finite() && d > 0.0 && d <= 3650.0, "--fleet-days must be in (0, 3650], got {d}");
    }
    let opts = TrendOptions { window: a.window, alpha: a.alpha, min_runs: a.min_runs, fleet_days: a.fleet_days };
    let db = History::open_at(&a.db, RetryPolicy::default())?;
    let summaries = history::summarize(db.runs(a.robot.as_deref(), since)?, &opts);
    if let Some(dir) = &a.report {
        common::report_dir(dir)?;
        let page = HistoryReport {
            source: a.db.to_string(),
            method: method(&opts),
            robots: summaries.iter().map(|s| robot_page(s, &opts)).collect(),
        };
        let p = report::write_history_report(dir, &page)?;
        if !a.json {
            println!("report: {}", p.display());
        }
    }
    if a.json {
        let out = Out {
            db: a.db.to_string(),
            options: opts,
            robots: summaries.iter().map(|s| RobotOut { status: s.status(&opts), summary: s }).collect(),
        };
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        if summaries.is_empty() {
            println!("{}: no runs recorded{}", a.db, if a.robot.is_some() { " for that robot" } else { "" });
        }
        for s in &summaries {
            print_robot(s, &opts, a.runs);
        }
    }
    let alert = summaries.iter().any(|s| matches!(s.status(&opts), "rising" | "anomalous"));
    Ok(if alert { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

fn trend_text(s: &RobotSummary, opts: &TrendOptions) -> String {
    match &s.trend {
        Some(t) => format!(
            "slope {:+.4} per day{} over the last {} runs (Mann–Kendall S = {}, p(rising) = {:.2e})",
            t.slope,
            if opts.fleet_days.is_some() { " above the fleet" } else { "" },
            t.n,
            t.s,
            t.p_rising
        ),
        None => format!("too few runs for a trend ({}; at least {} for a flag)", s.runs.len(), opts.min_runs),
    }
}

fn print_robot(s: &RobotSummary, opts: &TrendOptions, all_runs: bool) {
    let (first, last) = match (s.runs.first(), s.runs.last()) {
        (Some(f), Some(l)) => (date::format_date(f.run.started_unix), date::format_date(l.run.started_unix)),
        _ => return,
    };
    let anomalous = s.runs.iter().filter(|r| r.run.anomalous == Some(true)).count();
    println!(
        "robot {}: {} — {} runs {first} .. {last}, {anomalous} anomalous; {}",
        s.robot,
        s.status(opts).to_uppercase(),
        s.runs.len(),
        trend_text(s, opts)
    );
    let at = |i: usize| format!("run {} ({})", i + 1, date::format_date(s.runs[i].run.started_unix));
    match (s.first_flag, s.first_anomalous) {
        (Some(f), Some(c)) if f < c => {
            println!("    first flagged rising at {}, {} runs before the first anomalous {}", at(f), c - f, at(c))
        }
        (Some(f), Some(c)) => println!("    first anomalous at {}, first flagged rising at {}", at(c), at(f)),
        (Some(f), None) => println!("    first flagged rising at {}; no run above the threshold yet", at(f)),
        (None, Some(c)) => println!("    first anomalous at {} (never flagged rising)", at(c)),
        (None, None) => {}
    }
    if !s.drivers.is_empty() {
        let d: Vec<String> = s
            .drivers
            .iter()
            .take(5)
            .map(|d| {
                format!(
                    "{} ({}) {:+.4}/day",
                    d.name,
                    if d.subsystem.is_empty() { "-" } else { &d.subsystem },
                    d.trend.slope
                )
            })
            .collect();
        println!("    rising channels: {}", d.join(", "));
    }
    if all_runs {
        for (i, r) in s.runs.iter().enumerate() {
            let verdict = match r.run.anomalous {
                Some(true) => "ANOMALOUS",
                Some(false) => "normal",
                None => "-",
            };
            println!(
                "    {:>4}  {}  {:>9}  {:<9}{}  top: {}",
                i + 1,
                date::format_datetime(r.run.started_unix),
                common::num(r.run.score),
                verdict,
                if s.flags[i] { "  rising" } else { "        " },
                r.run.top_channels.join(", ")
            );
        }
    }
}

fn robot_page(s: &RobotSummary, opts: &TrendOptions) -> RobotHistory {
    let points = s
        .runs
        .iter()
        .zip(&s.flags)
        .map(|(r, &flagged)| HistoryPoint {
            started_unix: r.run.started_unix,
            score: r.run.score,
            anomalous: r.run.anomalous,
            flagged,
        })
        .collect();
    // The chart shows scores; a fleet-relative trend is on another scale, so it has no line.
    let trend_line = s.trend.as_ref().filter(|_| opts.fleet_days.is_none()).and_then(|t| {
        let from = s.runs.len().checked_sub(t.n)?;
        let (x0, x1) = (s.runs[from].run.started_unix, s.runs.last()?.run.started_unix);
        let at = |x: f64| t.intercept + t.slope * x / 86_400.0;
        Some(((x0, at(x0)), (x1, at(x1))))
    });
    RobotHistory {
        robot: s.robot.clone(),
        status: s.status(opts).to_string(),
        points,
        threshold: s.runs.last().and_then(|r| r.run.threshold),
        trend_line,
        trend_text: trend_text(s, opts),
        drivers: s
            .drivers
            .iter()
            .map(|d| Driver {
                channel: d.name.clone(),
                subsystem: d.subsystem.clone(),
                slope_per_day: d.trend.slope,
                p_rising: d.trend.p_rising,
            })
            .collect(),
    }
}
