//! `checkup tune --data DIR --study FILE --trials N [--config FILE] [--set key=value]...`

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use checkup::dataset::{Dataset, LoadOptions};
use checkup::detector::FitObserver;
use checkup::experiment::{self, TuneObserver, apply_params};
use checkup::tune::{Direction, MedianPruner, Study, TpeSettings, Trial};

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
    pub fn space(&self) -> Result<checkup::tune::SearchSpace> {
        let pair = |v: &Option<Vec<f64>>| v.as_ref().map(|v| (v[0], v[1]));
        Ok(experiment::space(self.window.as_deref(), self.hidden.as_deref(), pair(&self.kl_weight), pair(&self.lr))?)
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long)]
    pub data: PathBuf,
    /// Study file (SQLite). Rerunning with the same file resumes; several processes may share it.
    #[arg(long)]
    pub study: PathBuf,
    /// Total finished trials the study should reach (paper: 50).
    #[arg(long, default_value_t = 50)]
    pub trials: usize,
    /// Study name inside the file.
    #[arg(long, default_value = "checkup")]
    pub name: String,
    #[command(flatten)]
    pub cfg: ConfigArgs,
    #[command(flatten)]
    pub space: SpaceArgs,
    /// Seed of the sampler (default: train.seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Prune hopeless trials with a median pruner on per-epoch val AUROC (off in the paper).
    #[arg(long)]
    pub prune: bool,
    /// Write the best configuration here (default: STUDY.best.toml).
    #[arg(long)]
    pub out_config: Option<PathBuf>,
    /// Stop after this many failed trials.
    #[arg(long, default_value_t = 5)]
    pub max_failures: usize,
    #[arg(long, short)]
    pub quiet: bool,
}

pub struct TuneProgress {
    pub fit: Progress,
}

impl TuneObserver for TuneProgress {
    fn trial_start(&self, study: &str, t: &Trial) {
        let p: Vec<String> = t.params.iter().map(|(k, v)| format!("{k}={v}")).collect();
        eprintln!("{study} trial #{} starts: {}", t.number, p.join(" "));
    }
    fn trial_end(&self, study: &str, t: &Trial) {
        println!("{study} {}", t.summary_line());
    }
    fn fit(&self) -> &dyn FitObserver {
        &self.fit
    }
}

pub fn run(a: Args) -> Result<ExitCode> {
    let base = a.cfg.load()?;
    if a.trials == 0 {
        bail!("--trials must be at least 1");
    }
    let space = a.space.space()?;
    let ds = Dataset::load(
        &a.data,
        &LoadOptions {
            channels: (!base.data.channels.is_empty()).then(|| base.data.channels.clone()),
            sample_rate_hz: base.data.sample_rate_hz,
            ..Default::default()
        },
    )?;
    let seed = a.seed.unwrap_or(base.train.seed);
    let study = Study::open(&a.study, &a.name, &space, Direction::Maximize, TpeSettings::with_seed(seed))?;
    let c = study.counts()?;
    if c.finished() + c.failed > 0 {
        eprintln!(
            "resuming study `{}` in {}: {} finished, {} failed, {} running elsewhere",
            a.name,
            a.study.display(),
            c.finished(),
            c.failed,
            c.running
        );
    }
    let obs = TuneProgress { fit: Progress::new(a.quiet) };
    let pruner = a.prune.then(MedianPruner::default);
    let best =
        experiment::tune(&ds, &base, &study, a.trials, pruner.as_ref(), a.max_failures, &obs, common::cancel_flag())?;
    let c = study.counts()?;
    println!("study `{}`: {} finished ({} pruned), {} failed", a.name, c.finished(), c.pruned, c.failed);
    match best {
        Some(t) => {
            println!("best: {}", t.summary_line());
            let cfg = apply_params(&base, &t.params)?;
            let path = a.out_config.unwrap_or_else(|| common::sibling(&a.study, ".best.toml"));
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
