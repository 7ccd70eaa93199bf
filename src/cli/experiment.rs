//! `checkup experiment --data DIR --out DIR [--trials N] [--max-epochs N] [--max-windows N]`
//!
//! After the results table it writes the figure pages ([`checkup::figures`]).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use checkup::dataset::{Dataset, LoadOptions};
use checkup::experiment::{self, DEFAULT_MAX_FAILURES, ExperimentOptions, TuneBudget};
use checkup::tune::MedianPruner;

use super::common::{ConfigArgs, Progress};
use super::tune::SpaceArgs;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder: study.sqlite, models/, results.md, results.csv, figures/ (the paper's Fig. 3
    /// and 4 from the models). Rerun to resume.
    #[arg(long)]
    pub out: PathBuf,
    /// Trials per tuned configuration (paper: 50).
    #[arg(long, default_value_t = 50)]
    pub trials: usize,
    /// Maximum epochs per training (paper: 50); sets train.max_epochs.
    #[arg(long)]
    pub max_epochs: Option<usize>,
    /// Cap on windows per epoch; sets train.max_windows_per_epoch (0 = none).
    #[arg(long)]
    pub max_windows: Option<usize>,
    #[command(flatten)]
    pub cfg: ConfigArgs,
    #[command(flatten)]
    pub space: SpaceArgs,
    /// Prune hopeless trials (median pruner on per-epoch val AUROC; off in the paper).
    #[arg(long)]
    pub prune: bool,
    /// Only print the time estimate, do not run.
    #[arg(long)]
    pub estimate_only: bool,
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut base = a.cfg.load()?.into_inner();
    // The protocol reproduces the paper: its full score unless the user chose the score keys
    // (by --set, --config or --preset).
    let mut fixed = a.cfg.fixed_keys()?;
    if a.cfg.preset.is_some() {
        fixed.extend(experiment::PAPER_SCORE_KEYS.iter().map(|k| k.to_string()));
    }
    let paper = experiment::use_paper_score(&mut base, &fixed);
    if !paper.is_empty() {
        eprintln!("the paper's full model: {} as in the paper (set them to change)", paper.join(", "));
    }
    if let Some(e) = a.max_epochs {
        base.train.max_epochs = e;
    }
    if let Some(w) = a.max_windows {
        base.train.max_windows_per_epoch = w;
    }
    let base = base.check()?;
    eprintln!("{}", experiment::objective_line(&base));
    let space = a.space.space(&a.cfg)?;
    let ds = Dataset::load(&a.data, &LoadOptions { read: base.read_options(), splits: None })?;
    let est = experiment::estimate_seconds(&ds, &base, &space, a.trials);
    eprintln!(
        "budget: {} trials x {} configurations, at most {} epochs of at most {} windows each; estimated at most {} \
         (every trial running all epochs; early stopping makes it shorter)",
        a.trials,
        4,
        base.train.max_epochs,
        if base.train.max_windows_per_epoch == 0 {
            "all".to_string()
        } else {
            base.train.max_windows_per_epoch.to_string()
        },
        human(est)
    );
    if a.estimate_only {
        return Ok(ExitCode::SUCCESS);
    }
    let opts = ExperimentOptions {
        budget: TuneBudget {
            trials: a.trials,
            max_failures: DEFAULT_MAX_FAILURES,
            pruner: a.prune.then(MedianPruner::default),
        },
        space,
        seed: base.train.seed,
    };
    let t0 = Instant::now();
    let rows = experiment::run_protocol(&ds, &base, &a.out, &opts, &Progress::new(a.quiet))?;
    println!("{}", experiment::results_markdown(&rows, &a.data.display().to_string()));
    let t1 = Instant::now();
    let pages = checkup::figures::write_experiment_figures(&ds, &a.out, &rows)?;
    for p in &pages {
        println!("figure: {} ({})", p.path.display(), p.what);
    }
    if !pages.is_empty() {
        eprintln!("figures written in {:.1} s", t1.elapsed().as_secs_f64());
    }
    println!(
        "written: {} and {} ({})",
        a.out.join("results.md").display(),
        a.out.join("results.csv").display(),
        human(t0.elapsed().as_secs_f64())
    );
    Ok(ExitCode::SUCCESS)
}

fn human(s: f64) -> String {
    if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}
