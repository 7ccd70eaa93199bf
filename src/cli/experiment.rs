//! `checkup experiment --data DIR --out DIR [--trials N] [--max-epochs N] [--max-windows N]`

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use checkup::dataset::{Dataset, LoadOptions, Split};
use checkup::detector::FitObserver;
use checkup::experiment::{self, ExperimentObserver, ExperimentOptions, TuneObserver};
use checkup::tune::{MedianPruner, Trial};

use super::common::{self, ConfigArgs, Progress};
use super::tune::{SpaceArgs, TuneProgress};

#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder: study.sqlite, models/, results.md, results.csv. Rerun to resume.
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

struct ExpProgress(TuneProgress);
impl TuneObserver for ExpProgress {
    fn trial_start(&self, s: &str, t: &Trial) {
        self.0.trial_start(s, t)
    }
    fn trial_end(&self, s: &str, t: &Trial) {
        self.0.trial_end(s, t)
    }
    fn fit(&self) -> &dyn FitObserver {
        self.0.fit()
    }
}
impl ExperimentObserver for ExpProgress {
    fn stage(&self, m: &str) {
        eprintln!("== {m}");
    }
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut base = a.cfg.load()?;
    if let Some(e) = a.max_epochs {
        base.train.max_epochs = e;
    }
    if let Some(w) = a.max_windows {
        base.train.max_windows_per_epoch = w;
    }
    base.validate()?;
    let space = a.space.space()?;
    let ds = Dataset::load(&a.data, &LoadOptions::default())?;
    let est = estimate_seconds(&ds, &base, &space, a.trials);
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
        trials: a.trials,
        space,
        seed: base.train.seed,
        pruner: a.prune.then(MedianPruner::default),
        max_failures: 5,
    };
    let t0 = Instant::now();
    let obs = ExpProgress(TuneProgress { fit: Progress::new(a.quiet) });
    let rows = experiment::run_protocol(&ds, &base, &a.out, &opts, &obs, common::cancel_flag())?;
    println!("{}", experiment::results_markdown(&rows, &a.data.display().to_string()));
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

/// An upper bound of the protocol's time: measures this machine's training throughput once (a
/// few batches at a small shape), scales it by `window * hidden²` to every point of the space
/// (averaging over the choices), and multiplies by windows per epoch, epochs and trials.
fn estimate_seconds(
    ds: &Dataset,
    base: &checkup::config::Config,
    space: &checkup::tune::SearchSpace,
    trials: usize,
) -> f64 {
    use checkup::model::vae::Engine;
    use checkup::model::{GruVae, GruVaeConfig};
    let f = ds.channels.len();
    let (w0, h0, b) = (20usize, 64usize, 64usize);
    let m = GruVae::new(GruVaeConfig { features: f, hidden: h0, latent: 3, layers: 1 }, 0).expect("valid shape");
    let mut eng = Engine::new(base.train.threads);
    let x = vec![0.1f32; b * w0 * f];
    let eps = vec![0.0f32; b * w0 * 3];
    eng.step(&m, &x, b, w0, Some(&eps), None, 0.1, true);
    let t = Instant::now();
    for _ in 0..4 {
        eng.step(&m, &x, b, w0, Some(&eps), None, 0.1, true);
    }
    let unit = t.elapsed().as_secs_f64() / 4.0 / (b * w0 * (h0 * h0 + h0 * f)) as f64;
    let mean = |name: &str| -> f64 {
        match space.iter().find(|(n, _)| *n == name).map(|(_, d)| d) {
            Some(checkup::tune::Distribution::Categorical { choices }) => {
                choices
                    .iter()
                    .filter_map(|c| if let checkup::tune::ParamValue::Int(i) = c { Some(*i as f64) } else { None })
                    .sum::<f64>()
                    / choices.len().max(1) as f64
            }
            _ => 0.0,
        }
    };
    let (w, h) = (mean("window").max(1.0), mean("hidden").max(1.0));
    let per_split =
        |s: Split| -> f64 { ds.indices(s).iter().map(|&i| (ds.runs[i].len() as f64 - w + 1.0).max(0.0)).sum() };
    let cap =
        if base.train.max_windows_per_epoch == 0 { f64::INFINITY } else { base.train.max_windows_per_epoch as f64 };
    let train_w = per_split(Split::Train).min(cap);
    let pre_w = per_split(Split::Pretrain).min(cap);
    let infer_w = per_split(Split::Knn).max(per_split(Split::Train)) + per_split(Split::Val) + per_split(Split::Test);
    let step = unit * w * (h * h + h * f as f64);
    let epoch = |n: f64| n * step * base.train.max_epochs as f64;
    // Inference is a third of a training step per window.
    let infer = infer_w * step / 3.0;
    let ts = trials as f64 * (epoch(train_w) + infer);
    // Per mode: ts and ps tuning, each then retrained once.
    let mut total = 2.0 * 2.0 * (ts + epoch(train_w) + infer);
    if ds.has_split(Split::Pretrain) {
        // Per mode: pt (pre-training) and ft (pre-training + fine-tuning).
        total += 2.0 * (epoch(pre_w) + epoch(pre_w) + epoch(train_w) + 2.0 * infer);
    }
    total
}
