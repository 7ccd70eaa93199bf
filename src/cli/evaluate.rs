//! `checkup evaluate --model MODEL --data DIR [--json] [--report DIR] [--group-by COLUMN] [--knn | --no-knn] [--set score.key=value]...`
//! `checkup evaluate --baseline stats-knn --data DIR [--json] [--group-by COLUMN]`

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use checkup::config::ExpectedError;
use checkup::dataset::{Dataset, LoadOptions, Manifest, Split};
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
    /// Print JSON: {"val": {...}, "test": {...}, "groups": {...}, "breakdown": {"column": c, "groups": {...}},
    /// "instances": {split: {instance: {...}}}, "threshold": x, "statistics_powers": [p per member], "runs":
    /// [{name, split, anomalous, group, severity, score, columns}, ...]}.
    #[arg(long)]
    pub json: bool,
    /// Score without the KNN (e_exp = 1): checkup's own variant. Same as --set score.expected_error=none.
    #[arg(long, conflicts_with = "knn")]
    pub no_knn: bool,
    /// Score with the KNN expected error (eq. 2, clamped at score.relative_error_floor; 0 is
    /// the paper's full model). The default config scores without it, see checkup.toml. Same
    /// as --set score.expected_error=knn.
    #[arg(long)]
    pub knn: bool,
    /// Override a [score] key or model.precision without retraining (e.g. score.k=20,
    /// model.precision=bf16); the calibration and the threshold are then re-chosen on the
    /// reference runs and val.
    #[arg(long = "set", value_name = "score.KEY=VALUE")]
    pub set: Vec<String>,
    /// Write the score-distribution and ROC report (HTML) into this folder.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Break the evaluation down by this manifest column (e.g. group, weather, instance, defect,
    /// label): detections and false alarms per value, in the report, the JSON ("breakdown") and
    /// the table. Default: the manifest's `group` column where it has one (JSON and report only).
    #[arg(long, value_name = "COLUMN")]
    pub group_by: Option<String>,
}

/// The column `evaluate` breaks its results down by without `--group-by`.
const DEFAULT_GROUP_BY: &str = "group";

pub fn run(a: Args) -> Result<ExitCode> {
    // The column is checked before any run is scored.
    let manifest = Manifest::read(&a.data)?;
    let column = match &a.group_by {
        Some(c) if !evaluate::has_column(&manifest, c) => bail!(
            "--group-by {c}: {} has no column `{c}` (its columns: split, label{})",
            a.data.join(checkup::dataset::MANIFEST).display(),
            manifest.extra_columns.iter().map(|c| format!(", {c}")).collect::<String>()
        ),
        Some(c) => Some(c.as_str()),
        None => evaluate::has_column(&manifest, DEFAULT_GROUP_BY).then_some(DEFAULT_GROUP_BY),
    };
    let (eval, label) = match (&a.model, a.baseline) {
        (_, Some(Baseline::StatsKnn)) => {
            if a.no_knn || a.knn || !a.set.is_empty() {
                bail!("--knn, --no-knn and --set apply to a model, not to --baseline");
            }
            let ds = Dataset::load(&a.data, &LoadOptions::default())?;
            // The default config's threshold rule and midpoint, as a model's would be.
            let d = checkup::config::Config::default().score;
            let (e, note) = evaluate::stats_knn(&ds, evaluate::BASELINE_K, &d.threshold, d.threshold_midpoint)?;
            if let Some(n) = note {
                eprintln!("note: {n}");
            }
            (e, "stats-knn baseline".to_string())
        }
        (Some(model), None) => (evaluate_model(model, &a)?, model.display().to_string()),
        (None, None) => bail!("give --model MODEL or --baseline stats-knn"),
    };
    let eval = match column {
        Some(c) => eval.with_breakdown(c),
        None => eval,
    };
    if let Some(dir) = &a.report {
        common::report_dir(dir)?;
        let split = if eval.test.is_some() { Split::Test } else { Split::Val };
        let t0 = std::time::Instant::now();
        let rep = report::build::eval_report(format!("{label} on {}", a.data.display()), &eval, split);
        let p = report::write_eval_report(dir, &rep)?;
        eprintln!("evaluation report: {} ({:.2} s)", p.display(), t0.elapsed().as_secs_f64());
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&eval)?);
    } else {
        println!("{label} on {}\n", a.data.display());
        // The default breakdown (one line per group of runs, a hundred on a paper-size test set)
        // is for the report and the JSON; the table shows one the user asked for.
        let shown = if a.group_by.is_some() { eval } else { Evaluation { breakdown: None, ..eval } };
        print!("{}", evaluate::format_table(&shown));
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
