//! `checkup evaluate --model MODEL --data DIR [--json] [--report DIR] [--knn | --no-knn] [--set score.key=value]...`
//! `checkup evaluate --baseline stats-knn --data DIR [--json]`

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use checkup::config::ExpectedError;
use checkup::dataset::{Dataset, LoadOptions, Split};
use checkup::detector::Detector;
use checkup::evaluate::{self, Evaluation};
use checkup::report;

use super::common;

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum Baseline {
    /// Per-channel mean/std/min/max features, mean distance to the 5 nearest train+knn runs
    /// (`evaluate::BASELINE_K`).
    StatsKnn,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model bundle written by `checkup train`.
    #[arg(long, required_unless_present = "baseline", conflicts_with = "baseline")]
    pub model: Option<PathBuf>,
    /// Evaluate a simple baseline instead of a model.
    #[arg(long, value_enum)]
    pub baseline: Option<Baseline>,
    /// Dataset folder with val and/or test splits.
    #[arg(long)]
    pub data: PathBuf,
    /// Print JSON: {"val": {...}, "test": {...}, "groups": {...}, "threshold": x, "runs": [{name, split, anomalous, group, severity, score}, ...]}.
    #[arg(long)]
    pub json: bool,
    /// Score without the KNN (e_exp = 1): checkup's own variant. Same as --set score.expected_error=none.
    #[arg(long, conflicts_with = "knn")]
    pub no_knn: bool,
    /// Score with the KNN expected error: the paper's full model (the default config scores
    /// without it, see checkup.toml). Same as --set score.expected_error=knn.
    #[arg(long)]
    pub knn: bool,
    /// Override a [score] key without retraining (e.g. score.k=20); the threshold is then
    /// re-chosen on val.
    #[arg(long = "set", value_name = "score.KEY=VALUE")]
    pub set: Vec<String>,
    /// Write the score-distribution and ROC report (HTML) into this folder.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let (eval, label) = match (&a.model, a.baseline) {
        (_, Some(Baseline::StatsKnn)) => {
            if a.no_knn || a.knn || !a.set.is_empty() {
                bail!("--knn, --no-knn and --set apply to a model, not to --baseline");
            }
            let ds = Dataset::load(&a.data, &LoadOptions::default())?;
            let (e, note) = evaluate::stats_knn(&ds, evaluate::BASELINE_K, &checkup::config::ThresholdRule::MaxF1)?;
            if let Some(n) = note {
                eprintln!("note: {n}");
            }
            (e, "stats-knn baseline".to_string())
        }
        (Some(model), None) => (evaluate_model(model, &a)?, model.display().to_string()),
        (None, None) => bail!("give --model MODEL or --baseline stats-knn"),
    };
    if let Some(dir) = &a.report {
        common::report_dir(dir)?;
        let split = if eval.test.is_some() { Split::Test } else { Split::Val };
        let runs: Vec<_> = eval.runs.iter().filter(|r| r.split == split).cloned().collect();
        let rep = report::EvalReport::from_runs(
            format!("{label} on {}", a.data.display()),
            split.to_string(),
            report::build::scored_runs(&runs),
            eval.threshold.unwrap_or(f64::NAN),
        );
        let p = report::write_eval_report(dir, &rep)?;
        eprintln!("evaluation report: {}", p.display());
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&eval)?);
    } else {
        println!("{label} on {}\n", a.data.display());
        print!("{}", evaluate::format_table(&eval));
    }
    Ok(ExitCode::SUCCESS)
}

fn evaluate_model(path: &std::path::Path, a: &Args) -> Result<Evaluation> {
    let mut det = Detector::load(path)?;
    let mut sets = a.set.clone();
    if a.no_knn {
        sets.push("score.expected_error=none".into());
    }
    if a.knn {
        sets.push("score.expected_error=knn".into());
    }
    let changed = !sets.is_empty();
    if changed {
        det.set_score_overrides(&sets)?;
        if det.score_params().expected_error == ExpectedError::None {
            eprintln!("note: scoring without the KNN (e_exp = 1)");
        }
    }
    // Changed [score] settings re-calibrate on the reference runs (knn + hold-out train runs).
    let splits =
        if changed { vec![Split::Train, Split::Knn, Split::Val, Split::Test] } else { vec![Split::Val, Split::Test] };
    let ds = det.load_dataset(&a.data, Some(splits))?;
    let pb = common::bar(ds.runs.len() as u64, "scoring [{bar:30}] {pos}/{len} runs ({elapsed}, eta {eta})");
    let (eval, notes) = det.evaluate(&ds, changed, &|d, _| pb.set_position(d as u64))?;
    pb.finish_and_clear();
    for n in notes {
        eprintln!("note: {n}");
    }
    Ok(eval)
}
