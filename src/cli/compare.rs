//! `checkup compare --models A B C --run RUN [--channel NAME] --report DIR [--json]`: one channel
//! of one run reconstructed by several models, each model's `s_f` and verdict (the paper's
//! Fig. 3).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use checkup::compare;
use checkup::detector::Detector;
use checkup::report;

use super::common;
use super::motion_args::MotionArgs;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model bundles to compare (each named by its file stem in the page).
    #[arg(long, required = true, num_args = 1..)]
    pub models: Vec<PathBuf>,
    /// The run file (.csv or .parquet).
    #[arg(long)]
    pub run: PathBuf,
    /// Channel to show [default: the channel whose s_f differs most between the models].
    #[arg(long)]
    pub channel: Option<String>,
    /// Write the page (compare.html) into this folder.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Print JSON (the page's data without the traces) instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub motion: MotionArgs,
}

#[derive(serde::Serialize)]
struct ModelOut<'a> {
    model: &'a str,
    s_f: f64,
    rank: usize,
    s_sample: f64,
    threshold: Option<f64>,
    anomalous: Option<bool>,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let dets = a.models.iter().map(|p| Detector::load(p)).collect::<Result<Vec<_>, _>>()?;
    let named: Vec<compare::Named<'_>> = a
        .models
        .iter()
        .zip(&dets)
        .map(|(p, d)| (p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(), d))
        .collect();
    let mut rep = compare::compare_file(&named, &a.run, a.channel.as_deref())?;
    let report_path = match &a.report {
        Some(dir) => {
            let first = &dets[0];
            let run = first.read_run(&a.run)?;
            let verdict = rep.models[0].anomalous;
            rep.trajectory = a.motion.plot(&run, verdict, &|p| Ok(first.read_run(p)?))?;
            common::report_dir(dir)?;
            Some(report::write_compare_report(dir, &rep)?)
        }
        None => None,
    };
    if a.json {
        let models: Vec<ModelOut<'_>> = rep
            .models
            .iter()
            .map(|m| ModelOut {
                model: &m.model,
                s_f: m.s_f,
                rank: m.rank,
                s_sample: m.s_sample,
                threshold: m.threshold.is_finite().then_some(m.threshold),
                anomalous: m.anomalous,
            })
            .collect();
        let out = serde_json::json!({
            "run": a.run.display().to_string(),
            "channel": rep.channel,
            "why_channel": rep.why_channel,
            "models": models,
            "report": report_path.as_ref().map(|p| p.display().to_string()),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!("{}: channel {} ({})", a.run.display(), rep.channel, rep.why_channel);
        println!("  {:<24}{:>10}{:>6}{:>11}{:>11}  verdict", "model", "s_f", "rank", "s_sample", "threshold");
        for m in &rep.models {
            let verdict = match m.anomalous {
                Some(true) => "ANOMALOUS",
                Some(false) => "normal",
                None => "no threshold",
            };
            println!(
                "  {:<24}{:>10}{:>6}{:>11}{:>11}  {verdict}",
                m.model,
                common::num(m.s_f),
                m.rank,
                common::num(m.s_sample),
                common::num(m.threshold)
            );
        }
        if let Some(p) = &report_path {
            println!("  report: {}", p.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
