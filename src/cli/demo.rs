//! `checkup demo [--out DIR]`: simulate the small preset, train the default detector (standard
//! training, stateless; one model and fewer windows per epoch than the default, to finish in a
//! few minutes), evaluate it (threshold from val, metrics on test), write the reports;
//! each step says how long it took.
//!
//! `checkup demo --full`: simulate the paper preset and run the paper's protocol on it
//! (`checkup experiment`, [`FULL_TRIALS`] trials per tuned configuration), saying up front how
//! long that is estimated to take.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use checkup::config::Config;
use checkup::dataset::{Dataset, LoadOptions, Split};
use checkup::detector::Detector;
use checkup::evaluate;
use checkup::report;
use checkup::sim::Preset;

use super::common::{self, ConfigArgs, Progress};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Folder for the simulated data, the model and the reports.
    #[arg(long, default_value = "checkup-demo")]
    pub out: PathBuf,
    /// Seed of the simulation and the training.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The paper's protocol on the paper preset instead (hours on two cores; the estimate is
    /// printed before it starts, and a rerun resumes).
    #[arg(long)]
    pub full: bool,
    /// With --full: simulate and print the estimate, do not run the protocol.
    #[arg(long, requires = "full")]
    pub estimate_only: bool,
    #[command(flatten)]
    pub cfg: ConfigArgs,
}

/// Trials per tuned configuration in `demo --full` (the paper: 50).
pub const FULL_TRIALS: usize = 10;

/// `demo --full`: the paper preset and `checkup experiment` on it, with the experiment's own
/// estimate printed first.
fn full(a: Args) -> Result<ExitCode> {
    let t0 = Instant::now();
    let data = a.out.join("data-paper");
    eprintln!("1/2 simulating the paper preset into {}", data.display());
    let s = super::simulate::simulate(Preset::Paper, a.seed, &data, false)?;
    eprintln!("    {} runs in {}", s.runs, secs(t0));
    eprintln!(
        "2/2 the paper's protocol: {FULL_TRIALS} trials per tuned configuration (the paper: 50), then the pt and \
         ft models; the estimate follows"
    );
    let mut cfg = a.cfg;
    if !cfg.sets("train.seed") {
        cfg.set.push(format!("train.seed={}", a.seed));
    }
    super::experiment::run(super::experiment::Args {
        data,
        out: a.out.join("experiment"),
        trials: FULL_TRIALS,
        max_epochs: None,
        max_windows: None,
        cfg,
        space: Default::default(),
        prune: false,
        estimate_only: a.estimate_only,
        quiet: false,
    })
}

/// Seconds since `t`, for the step lines.
fn secs(t: Instant) -> String {
    format!("{:.1} s", t.elapsed().as_secs_f64())
}

/// Windows drawn per training epoch in the demo: at the 50-epoch cap, 150 000 windows, about
/// 220 s at the 700-800 windows/s of a slow 2-core guest, where the whole demo took 257 s (with
/// 4 000, 328 s from a fresh clone; with 8 000, 442 s; README, "The simulator").
const DEMO_WINDOWS_PER_EPOCH: usize = 3000;

/// Models trained in the demo (the default trains an ensemble of three).
const DEMO_ENSEMBLE: usize = 1;

pub fn run(a: Args) -> Result<ExitCode> {
    if a.full {
        return full(a);
    }
    let t0 = Instant::now();
    let data = a.out.join("data");
    eprintln!("1/4 simulating the small preset into {}", data.display());
    let s = super::simulate::simulate(Preset::Small, a.seed, &data, false)?;
    eprintln!("    {} runs in {}", s.runs, secs(t0));
    let t1 = Instant::now();
    let mut cfg: Config = a.cfg.load()?.into_inner();
    if !a.cfg.sets("train.seed") {
        cfg.train.seed = a.seed;
    }
    // The demo must finish within 5 minutes on a 2-core laptop: 15 % of the default's windows
    // per epoch (measured on the small preset, seeds 0-2: test AUROC 0.879-0.939, README "The
    // simulator"). A config file or --set overrides it.
    if a.cfg.config.is_none() && !a.cfg.sets("train.max_windows_per_epoch") {
        cfg.train.max_windows_per_epoch = DEMO_WINDOWS_PER_EPOCH;
        eprintln!(
            "    demo: {DEMO_WINDOWS_PER_EPOCH} windows per epoch (default config: {})",
            Config::default().train.max_windows_per_epoch
        );
    }
    // One model instead of the default's three: a third of the training time, and on the small
    // preset no worse (measured, simulator and training seed 0: test AUROC 0.854 with one model,
    // 0.857 with three; README "The simulator").
    if a.cfg.config.is_none() && !a.cfg.sets("model.ensemble") {
        cfg.model.ensemble = DEMO_ENSEMBLE;
        eprintln!(
            "    demo: {DEMO_ENSEMBLE} model (default config: an ensemble of {})",
            Config::default().model.ensemble
        );
    }
    eprintln!(
        "2/4 training the default detector ({} {}, window {}, hidden {})",
        cfg.model.mode, cfg.train.strategy, cfg.model.window, cfg.model.hidden
    );
    let cfg = cfg.check()?;
    let ds = Dataset::load(&data, &LoadOptions::default())?;
    let (det, _) = Detector::fit(&ds, &cfg, &Progress::new(false))?;
    let model = a.out.join("model.checkup");
    det.save(&model)?;
    let curve = report::build::training_curve(&det.bundle.header.phases);
    report::write_losses_csv(&common::sibling(&model, ".losses.csv"), &curve)?;
    eprintln!("    trained in {}", secs(t1));
    eprintln!("3/4 evaluating on val and test");
    let t2 = Instant::now();
    let runs = det.score_dataset(&ds, &[Split::Val, Split::Test], &|_, _| {})?;
    let eval = evaluate::evaluate_scores(runs, det.threshold().map(|t| t.value));
    eprintln!("    scored {} runs in {}", eval.runs.len(), secs(t2));
    eprintln!("4/4 writing reports");
    let t3 = Instant::now();
    let rdir = a.out.join("report");
    common::report_dir(&rdir)?;
    let train_rep = report::write_training_report(&rdir, &curve)?;
    let test: Vec<_> = eval.runs.iter().filter(|r| r.split == Split::Test).cloned().collect();
    let eval_rep = report::write_eval_report(
        &rdir,
        &report::EvalReport::from_runs(
            "checkup demo: test set",
            "test",
            report::build::scored_runs(&test),
            eval.threshold.unwrap_or(f64::NAN),
        ),
    )?;
    // The run report of the test run with a tire defect that scores highest (the paper's Fig. 3
    // case), else the highest-scoring anomalous run.
    let pick = test.iter().filter(|r| r.anomalous == Some(true)).max_by(|x, y| {
        (x.group.as_deref() == Some("tire"), x.score)
            .partial_cmp(&(y.group.as_deref() == Some("tire"), y.score))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let mut run_rep = None;
    if let Some(p) = pick {
        let i = ds
            .entries
            .iter()
            .position(|e| e.name() == p.name && e.split == Split::Test)
            .expect("scored run is in the dataset");
        let an = det.analyze(&ds.runs[i])?;
        let rr = report::build::run_report(&det, &model.display().to_string(), &ds.runs[i], &an);
        let d = rdir.join(format!("run_{}", p.name));
        common::report_dir(&d)?;
        run_rep = Some(report::write_run_report(&d, &rr)?);
    }
    eprintln!("    written in {}", secs(t3));
    println!("\ncheckup demo: small simulated fleet, default detector\n");
    print!("{}", evaluate::format_table(&eval));
    println!("\nmodel:             {}", model.display());
    println!("training report:   {}", train_rep.display());
    println!("evaluation report: {}", eval_rep.display());
    if let Some(r) = run_rep {
        println!("run report:        {}", r.display());
    }
    println!("total time:        {:.0} s", t0.elapsed().as_secs_f64());
    Ok(ExitCode::SUCCESS)
}
