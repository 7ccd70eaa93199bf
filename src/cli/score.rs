//! `checkup score --model MODEL RUN... [--json] [--report DIR]`
//!
//! Every run is scored even when some cannot be (each failure is reported on stderr with its
//! file). Exit code: 2 when any run failed (or the model could not be loaded), else 1 when any
//! run is anomalous, else 0 — so a robot's maintenance script can branch on it: an error is never
//! mistaken for a verdict.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use checkup::detector::Detector;
use checkup::report;
use checkup::score::top_mean;
use serde::Serialize;

use super::common;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model bundle written by `checkup train`.
    #[arg(long)]
    pub model: PathBuf,
    /// Run files (.csv, .parquet or .mf4) with the model's channels.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Number of channels to list per run (the root-cause hint).
    #[arg(long, default_value_t = 5)]
    pub top: usize,
    /// Write an HTML report per run into this folder (one sub-folder per run when several).
    #[arg(long)]
    pub report: Option<PathBuf>,
    #[command(flatten)]
    pub history: super::history_args::HistoryArgs,
    #[command(flatten)]
    pub motion: super::motion_args::MotionArgs,
}

/// One top channel in `score --json` and `watch --json` lines.
#[derive(Serialize)]
pub(super) struct ChannelOut {
    pub(super) channel: String,
    pub(super) subsystem: String,
    pub(super) s_f: f64,
    /// Calibrated evidence `z_f` (absent when the score is not calibrated).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) z_f: Option<f64>,
    /// The channel's largest whole-run statistics evidence `u_f` (absent when the score has no
    /// statistics). Channels are listed as the score ranks them: by their share in it, `ln
    /// max(z_f, 1) + p ln max(u_f, 1)`, where both are there, else by `z_f`, else by `s_f`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) u_f: Option<f64>,
}

#[derive(Serialize)]
struct RunOut {
    run: String,
    s_sample: f64,
    /// The whole-run statistics score `s_stat` when the run score includes it
    /// (`score.statistics_weight > 0`).
    #[serde(skip_serializing_if = "Option::is_none")]
    statistics: Option<f64>,
    threshold: Option<f64>,
    /// `null` without a threshold.
    anomalous: Option<bool>,
    top_channels: Vec<ChannelOut>,
    scored_steps: usize,
    report: Option<String>,
    /// Where the run was recorded (with `--history`).
    #[serde(skip_serializing_if = "Option::is_none")]
    history: Option<String>,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let det = Detector::load(&a.model)?;
    let mut recorder = a.history.open(&a.model)?;
    let mut outs = Vec::new();
    let mut failed = 0usize;
    for (i, path) in a.runs.iter().enumerate() {
        match score_one(&det, &a, i, path, recorder.as_mut()) {
            Ok(o) => outs.push(o),
            Err(e) => {
                failed += 1;
                // Every failure names its run, whether or not the library's error does.
                let text = super::error_text(&e);
                let shown = path.display().to_string();
                if text.contains(&shown) {
                    eprintln!("error: {text}");
                } else {
                    eprintln!("error: {shown}: {text}");
                }
            }
        }
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&outs)?);
    } else {
        for o in &outs {
            let verdict = match o.anomalous {
                Some(true) => "ANOMALOUS",
                Some(false) => "normal",
                None => "no verdict (model has no threshold)",
            };
            let thr = o.threshold.map(|t| format!(" (threshold {})", common::num(t))).unwrap_or_default();
            println!("{}: {verdict}, score {}{thr}", o.run, common::num(o.s_sample));
            for c in &o.top_channels {
                let z = c.z_f.map(|z| format!("  z {}", common::num(z))).unwrap_or_default();
                let u = c.u_f.map(|u| format!("  u {}", common::num(u))).unwrap_or_default();
                println!("    {:<32} {:>10}{z}{u}  {}", c.channel, common::num(c.s_f), c.subsystem);
            }
            if let Some(r) = &o.report {
                println!("    report: {r}");
            }
            if let Some(h) = &o.history {
                println!("    history: {h}");
            }
        }
    }
    if failed > 0 {
        eprintln!("{failed} of {} runs could not be scored", a.runs.len());
        return Ok(ExitCode::from(super::EXIT_ERROR));
    }
    let any = outs.iter().any(|o| o.anomalous == Some(true));
    Ok(if any { ExitCode::from(1) } else { ExitCode::SUCCESS })
}

fn score_one(
    det: &Detector,
    a: &Args,
    i: usize,
    path: &std::path::Path,
    recorder: Option<&mut super::history_args::Recorder>,
) -> Result<RunOut> {
    let f = det.channels().len();
    let run = det.read_run(path)?;
    let an = det.analyze(&run)?;
    let top_channels = top_channels_out(det, &an.score, a.top);
    let report_path = match &a.report {
        Some(dir) => {
            let d = if a.runs.len() > 1 { dir.join(format!("{:02}_{}", i, run_stem(path))) } else { dir.clone() };
            common::report_dir(&d)?;
            let mut rr = report::build::run_report(det, &a.model.display().to_string(), &run, &an);
            rr.trajectory = a.motion.plot(&run, det.is_anomalous(an.score.s_sample), &|p| Ok(det.read_run(p)?))?;
            Some(report::write_run_report(&d, &rr)?.display().to_string())
        }
        None => None,
    };
    let history = match recorder {
        Some(r) => Some(r.record_score(det, path, run.time.first().copied(), &an.score, an.recon.len() / f)?),
        None => None,
    };
    Ok(RunOut {
        history,
        run: path.display().to_string(),
        s_sample: an.score.s_sample,
        statistics: an.score.statistics,
        threshold: det.threshold().map(|t| t.value),
        anomalous: det.is_anomalous(an.score.s_sample),
        top_channels,
        scored_steps: an.recon.len() / f,
        report: report_path,
    })
}

fn run_stem(p: &std::path::Path) -> String {
    p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "run".into())
}

/// The `n` top channels of `score` in the score's own ranking ([`checkup::score::RunScore::ranking`]:
/// each channel's share in the score where it includes the whole-run statistics, else the
/// calibrated evidence, else `s_f`), with their subsystems.
pub(super) fn top_channels_out(det: &Detector, score: &checkup::score::RunScore, n: usize) -> Vec<ChannelOut> {
    let (_, order) = top_mean(score.ranking(), n);
    order
        .iter()
        .map(|&c| ChannelOut {
            channel: det.channels()[c].clone(),
            subsystem: report::build::channel_info(det, &det.channels()[c]).0,
            s_f: score.s_f[c],
            z_f: score.evidence.as_ref().map(|z| z[c]),
            u_f: score.channel_statistics.as_ref().map(|u| u[c]),
        })
        .collect()
}
