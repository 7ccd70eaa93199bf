//! `checkup watch --model MODEL [PATH | -] [--json] [--every S] [--idle S] [--steps N]`
//!
//! Scores a run while it is written (a file being appended to, or standard input) and prints
//! progress lines, an early warning when the running score passes the threshold, and the final
//! verdict. Exit code as `score`: 0 normal, 1 anomalous, 2 error (bad input mid-stream: the score
//! of the rows before it is still printed).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Result;
use checkup::detector::Detector;
use checkup::score::RunScore;
use checkup::watch::source::{FollowFile, ReaderSource, Source};
use checkup::watch::{self, Event, Outcome, Snapshot, WatchOptions};
use serde::Serialize;

use super::common;
use super::history_args::HistoryArgs;
use super::score::{ChannelOut, top_channels_out};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model bundle written by `checkup train`.
    #[arg(long)]
    pub model: PathBuf,
    /// The run file to follow (it may not exist yet), or `-` for standard input.
    #[arg(default_value = "-")]
    pub input: PathBuf,
    /// Print JSON lines (one object per progress report, warning and the final verdict).
    #[arg(long)]
    pub json: bool,
    /// Report progress every this many seconds of run time (the data's time column).
    #[arg(long, default_value_t = 1.0, value_name = "SECONDS")]
    pub every: f64,
    /// End when no new data arrived for this long (a followed file's end, besides --steps).
    #[arg(long, default_value_t = 5.0, value_name = "SECONDS")]
    pub idle: f64,
    /// Give up when no data at all arrives within this long (the file may not exist yet).
    #[arg(long, default_value_t = 600.0, value_name = "SECONDS")]
    pub wait: f64,
    /// End after this many data rows (a checkup run has a known length: no idle wait then).
    #[arg(long, value_name = "N")]
    pub steps: Option<usize>,
    /// Number of channels listed per line (the root-cause hint).
    #[arg(long, default_value_t = 3)]
    pub top: usize,
    #[command(flatten)]
    pub history: HistoryArgs,
}

#[derive(Serialize)]
struct Line<'a> {
    event: &'a str,
    step: usize,
    time: Option<f64>,
    scored_steps: usize,
    score: Option<f64>,
    threshold: Option<f64>,
    over_threshold: Option<bool>,
    top_channels: Vec<ChannelOut>,
}

#[derive(Serialize)]
struct Final<'a> {
    #[serde(flatten)]
    line: Line<'a>,
    run: String,
    anomalous: Option<bool>,
    complete: bool,
    ended: &'a str,
    error: Option<String>,
    model_ms: f64,
    model_us_per_sample: f64,
    latency_ms: f64,
    sha256: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    history: Option<String>,
}

fn channels(det: &Detector, score: Option<&RunScore>, n: usize) -> Vec<ChannelOut> {
    score.map(|s| top_channels_out(det, s, n)).unwrap_or_default()
}

fn line<'a>(det: &Detector, event: &'a str, s: &Snapshot, top: usize) -> Line<'a> {
    let threshold = det.threshold().map(|t| t.value);
    let score = s.score.as_ref().map(|x| x.s_sample);
    Line {
        event,
        step: s.steps,
        time: s.time,
        scored_steps: s.scored_steps,
        score,
        threshold,
        over_threshold: threshold.zip(score).map(|(t, v)| v > t),
        top_channels: channels(det, s.score.as_ref(), top),
    }
}

fn human(det: &Detector, l: &Line<'_>) -> String {
    let t = l.time.map(|t| format!("{t:8.2} s")).unwrap_or_else(|| "       - s".into());
    let score = match l.score {
        Some(v) => format!("score {}", common::num(v)),
        None => format!("no score yet (the first window ends at step {})", det.min_len()),
    };
    let thr = l.threshold.map(|t| format!(" (threshold {})", common::num(t))).unwrap_or_default();
    let top: Vec<String> =
        l.top_channels.iter().map(|c| format!("{} {}", c.channel, common::num(c.z_f.unwrap_or(c.s_f)))).collect();
    let top = if top.is_empty() { String::new() } else { format!("  top: {}", top.join(", ")) };
    format!("t {t}  step {:>6}  scored {:>6}  {score}{thr}{top}", l.step, l.scored_steps)
}

pub fn run(a: Args) -> Result<ExitCode> {
    let det = Detector::load(&a.model)?;
    let mut recorder = a.history.open(&a.model)?;
    let stdin = a.input == Path::new("-");
    let mut source: Box<dyn Source> =
        if stdin { Box::new(ReaderSource::stdin()) } else { Box::new(FollowFile::new(&a.input)) };
    let secs = |s: f64, what: &str| -> Result<Duration> {
        anyhow::ensure!(s.is_finite() && s >= 0.0, "--{what} must be a non-negative number of seconds, got {s}");
        Ok(Duration::from_secs_f64(s))
    };
    anyhow::ensure!(a.every.is_finite() && a.every > 0.0, "--every must be positive, got {}", a.every);
    let opts = WatchOptions {
        every_s: a.every,
        idle: secs(a.idle, "idle")?,
        wait: secs(a.wait, "wait")?,
        max_steps: a.steps,
        ..WatchOptions::default()
    };
    let mut on_event = |e: Event<'_>| {
        let (name, s) = match e {
            Event::Progress(s) => ("progress", s),
            Event::Warning(s) => ("warning", s),
        };
        let l = line(&det, name, s, a.top);
        if a.json {
            println!("{}", serde_json::to_string(&l).unwrap_or_default());
        } else if name == "warning" {
            println!("WARNING: the running score already exceeds the threshold: {}", human(&det, &l));
        } else {
            println!("{}", human(&det, &l));
        }
    };
    let out = watch::watch(&det, source.as_mut(), &opts, common::cancel_flag(), &mut on_event)?;
    let recorded = match (recorder.as_mut(), out.complete, &out.last.score) {
        (Some(r), true, Some(score)) => Some(r.record_watch(&det, &a.input, stdin, &out, score)?),
        _ => None,
    };
    print_final(&det, &a, &out, recorded)?;
    if out.error.is_some() {
        return Ok(ExitCode::from(super::EXIT_ERROR));
    }
    let anomalous = out.last.score.as_ref().and_then(|s| det.is_anomalous(s.s_sample));
    Ok(if anomalous == Some(true) { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

fn print_final(det: &Detector, a: &Args, out: &Outcome, recorded: Option<String>) -> Result<()> {
    let l = line(det, "final", &out.last, a.top.max(5));
    let anomalous = out.last.score.as_ref().and_then(|s| det.is_anomalous(s.s_sample));
    let model_ms = out.model_time.as_secs_f64() * 1e3;
    let per_sample = if out.last.steps > 0 { model_ms * 1e3 / out.last.steps as f64 } else { 0.0 };
    let latency_ms = out.latency.as_secs_f64() * 1e3;
    let error = out.error.as_ref().map(error_chain);
    if a.json {
        let f = Final {
            line: l,
            run: a.input.display().to_string(),
            anomalous,
            complete: out.complete,
            ended: out.ending.as_str(),
            error: error.clone(),
            model_ms,
            model_us_per_sample: per_sample,
            latency_ms,
            sha256: out.sha256.clone(),
            history: recorded,
        };
        println!("{}", serde_json::to_string(&f)?);
        if let Some(e) = &error {
            eprintln!("error: {e}");
        }
        return Ok(());
    }
    if let Some(e) = &error {
        eprintln!("error: {e}");
        println!("scored before the error:");
    }
    let verdict = match (anomalous, out.complete) {
        (_, false) if out.last.score.is_none() => "no score",
        (Some(true), true) => "ANOMALOUS",
        (Some(false), true) => "normal",
        (Some(true), false) => "ANOMALOUS so far (incomplete run)",
        (Some(false), false) => "normal so far (incomplete run)",
        (None, _) => "no verdict (model has no threshold)",
    };
    let score = l.score.map(|s| format!(", score {}", common::num(s))).unwrap_or_default();
    let thr = l.threshold.map(|t| format!(" (threshold {})", common::num(t))).unwrap_or_default();
    println!("{}: {verdict}{score}{thr}", a.input.display());
    for c in &l.top_channels {
        let z = c.z_f.map(|z| format!("  z {}", common::num(z))).unwrap_or_default();
        println!("    {:<32} {:>10}{z}  {}", c.channel, common::num(c.s_f), c.subsystem);
    }
    println!(
        "    {} steps ({} scored), ended by {}; model work {:.1} ms ({:.0} µs per sample); verdict {:.1} ms after the last data",
        l.step,
        l.scored_steps,
        out.ending.as_str(),
        model_ms,
        per_sample,
        latency_ms
    );
    if let Some(r) = recorded {
        println!("    history: {r}");
    }
    Ok(())
}

/// An error and its causes, each said once (as [`super::error_text`] for `anyhow` errors).
fn error_chain(e: &checkup::watch::WatchError) -> String {
    let mut text = e.to_string();
    let mut cause = std::error::Error::source(e);
    while let Some(c) = cause {
        let c_text = c.to_string();
        if !text.contains(&c_text) {
            text.push_str(": ");
            text.push_str(&c_text);
        }
        cause = c.source();
    }
    text
}
