//! `checkup tune --data DIR --study FILE|URL --trials N [--config FILE] [--set key=value]...`,
//! `checkup tune --status --study FILE|URL`

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use checkup::dataset::{Dataset, LoadOptions};
use checkup::experiment::{self, DEFAULT_MAX_FAILURES, TuneBudget, apply_params};
use checkup::store::{Location, RetryPolicy};
use checkup::tune::{Direction, MedianPruner, SearchSpace, Study, StudyOptions, TpeSettings, studies_at};

use super::common::{self, ConfigArgs, Progress};

/// The search space, narrowed from the paper's where given.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct SpaceArgs {
    /// Window sizes to choose from (paper: 20,50,100).
    #[arg(long, value_delimiter = ',')]
    pub window: Option<Vec<i64>>,
    /// Hidden sizes to choose from (paper: 128,256,384,512).
    #[arg(long, value_delimiter = ',')]
    pub hidden: Option<Vec<i64>>,
    /// KL weight range LOW,HIGH (paper: 0.01,1.0).
    #[arg(long, value_delimiter = ',', num_args = 2)]
    pub kl_weight: Option<Vec<f64>>,
    /// Learning-rate range LOW,HIGH, log-uniform (paper: 1e-5,1e-3).
    #[arg(long, value_delimiter = ',', num_args = 2)]
    pub lr: Option<Vec<f64>>,
}

impl SpaceArgs {
    /// The space to search: the paper's, narrowed by these flags, without the keys the user
    /// fixed with `--set` or `--config` (said on stderr).
    pub fn space(&self, cfg: &ConfigArgs) -> Result<SearchSpace> {
        let fixed_keys = cfg.fixed_keys()?;
        for (flag, given, key) in [
            ("--window", self.window.is_some(), "model.window"),
            ("--hidden", self.hidden.is_some(), "model.hidden"),
            ("--kl-weight", self.kl_weight.is_some(), "train.kl_weight"),
            ("--lr", self.lr.is_some(), "train.lr"),
        ] {
            if given && fixed_keys.contains(key) {
                bail!("{key} is fixed by --set/--config and searched by {flag}: give one of them");
            }
        }
        let pair = |v: &Option<Vec<f64>>| v.as_ref().map(|v| (v[0], v[1]));
        let full =
            experiment::space(self.window.as_deref(), self.hidden.as_deref(), pair(&self.kl_weight), pair(&self.lr))?;
        let (space, fixed) = experiment::without_fixed(&full, &fixed_keys)?;
        if !fixed.is_empty() {
            eprintln!("not searched (fixed by --set/--config): {}", fixed.join(", "));
        }
        Ok(space)
    }
}

/// The TPE variant `--sampler` selects.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sampler {
    Multivariate,
    Univariate,
}

impl Sampler {
    fn settings(self, seed: u64) -> TpeSettings {
        match self {
            Sampler::Multivariate => TpeSettings::with_seed(seed),
            Sampler::Univariate => TpeSettings::univariate(seed),
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The data set (not needed with --status).
    #[arg(long, required_unless_present = "status")]
    pub data: Option<PathBuf>,
    /// Where the study lives: a SQLite file, or a PostgreSQL database shared by workers on
    /// several machines, `postgres://user@host/db?study=NAME`. Rerunning resumes; any number
    /// of processes may work on one study at once.
    #[arg(long)]
    pub study: Location,
    /// Total finished trials the study should reach (paper: 50).
    #[arg(long, default_value_t = 50)]
    pub trials: usize,
    /// Study name inside the file or database (default: the URL's `?study=`, else "checkup").
    #[arg(long)]
    pub name: Option<String>,
    /// Print the state of every study in --study (trials per state, best, running trials and
    /// their heartbeats) and exit.
    #[arg(long)]
    pub status: bool,
    /// Mark FAILED a RUNNING trial of any worker, on any machine, whose heartbeat is older than
    /// this many seconds (each worker beats every quarter of it); 0: only trials of dead
    /// processes on this machine.
    #[arg(long, value_name = "SECONDS", default_value_t = 120)]
    pub heartbeat_timeout: u64,
    /// Retry a lost database connection this long (with back-off) before the worker gives up.
    #[arg(long, value_name = "SECONDS", default_value_t = 300)]
    pub retry_for: u64,
    #[command(flatten)]
    pub cfg: ConfigArgs,
    #[command(flatten)]
    pub space: SpaceArgs,
    /// Seed of the sampler (default: train.seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// TPE variant: `multivariate` (one joint estimator over all parameters, with the constant
    /// liar: Optuna 5's default) or `univariate` (one estimator per parameter, no liar:
    /// Optuna's old default).
    #[arg(long, value_enum, default_value_t = Sampler::Multivariate)]
    pub sampler: Sampler,
    /// Prune hopeless trials with a median pruner on per-epoch val AUROC (off in the paper).
    #[arg(long)]
    pub prune: bool,
    /// Write the best configuration here (default: STUDY.best.toml; NAME.best.toml in the
    /// current folder for a PostgreSQL study).
    #[arg(long)]
    pub out_config: Option<PathBuf>,
    /// Stop after this many failed trials.
    #[arg(long, default_value_t = DEFAULT_MAX_FAILURES)]
    pub max_failures: usize,
    /// Also write every trial as CSV (one row per trial, one column per parameter) to this file.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Before tuning, mark FAILED every RUNNING trial whose heartbeat (beaten once per epoch) is
    /// older than this many seconds: the cure for trials of a worker on another machine that died.
    #[arg(long, value_name = "SECONDS")]
    pub fail_stale: Option<u64>,
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let options = StudyOptions {
        heartbeat_timeout: (a.heartbeat_timeout > 0).then(|| std::time::Duration::from_secs(a.heartbeat_timeout)),
        retry: RetryPolicy { retry_for: std::time::Duration::from_secs(a.retry_for), ..RetryPolicy::default() },
        ..StudyOptions::default()
    };
    if a.status {
        for s in studies_at(&a.study, options)? {
            for line in s.lines() {
                println!("{line}");
            }
        }
        return Ok(ExitCode::SUCCESS);
    }
    let name = match (a.study.study_name(), a.name.as_deref()) {
        (Some(u), Some(n)) if u != n => bail!("--study names study `{u}` and --name `{n}`: give one of them"),
        (Some(u), _) => u.to_owned(),
        (None, Some(n)) => n.to_owned(),
        (None, None) => "checkup".to_owned(),
    };
    let data = a.data.as_ref().expect("clap requires --data without --status");
    let base = a.cfg.load()?;
    if a.trials == 0 {
        bail!("--trials must be at least 1");
    }
    let space = a.space.space(&a.cfg)?;
    eprintln!("{}", experiment::objective_line(&base));
    let ds = Dataset::load(data, &LoadOptions { read: base.read_options(), splits: None })?;
    let seed = a.seed.unwrap_or(base.train.seed);
    let study = Study::open_at(&a.study, &name, &space, Direction::Maximize, a.sampler.settings(seed), options)?;
    let c = study.counts()?;
    if c.finished() + c.failed > 0 {
        eprintln!(
            "resuming study `{}` in {}: {} finished, {} failed, {} running elsewhere",
            name,
            a.study,
            c.finished(),
            c.failed,
            c.running
        );
    }
    if let Some(secs) = a.fail_stale {
        let failed = study.fail_stale(std::time::Duration::from_secs(secs))?;
        if !failed.is_empty() {
            eprintln!("marked FAILED (no heartbeat for {secs} s): trials {failed:?}");
        }
    }
    let budget =
        TuneBudget { trials: a.trials, max_failures: a.max_failures, pruner: a.prune.then(MedianPruner::default) };
    let best = experiment::tune(&ds, &base, &study, &budget, &Progress::new(a.quiet))?;
    if let Some(path) = &a.csv {
        study.export_csv(path)?;
        println!("trials written to {}", path.display());
    }
    let c = study.counts()?;
    println!("study `{}`: {} finished ({} pruned), {} failed", name, c.finished(), c.pruned, c.failed);
    match best {
        Some(t) => {
            println!("best: {}", t.summary_line());
            let cfg = apply_params(&base, &t.params)?;
            let path = a.out_config.unwrap_or_else(|| match &a.study {
                Location::Sqlite(file) => common::sibling(file, ".best.toml"),
                Location::Postgres(_) => PathBuf::from(format!("{name}.best.toml")),
            });
            cfg.save(&path)?;
            println!(
                "best configuration written to {} (use: checkup train --config {})",
                path.display(),
                path.display()
            );
        }
        None => println!("no trial completed yet"),
    }
    Ok(ExitCode::SUCCESS)
}
