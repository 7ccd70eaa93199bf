//! `checkup train --data DIR [--config FILE] [--set key=value]... --out MODEL [--report DIR]
//! [--pretrained PT_MODEL]`

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use checkup::dataset::{Dataset, LoadOptions};
use checkup::detector::Detector;
use checkup::fsutil;
use checkup::report;

use super::common::{self, ConfigArgs, Progress};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Dataset folder (manifest.csv + runs).
    #[arg(long)]
    pub data: PathBuf,
    #[command(flatten)]
    pub cfg: ConfigArgs,
    /// Where to write the model bundle. Its per-epoch losses go next to it (MODEL.losses.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write an HTML report of the training curves into this folder.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// With `--set train.strategy=ft`: fine-tune this model, trained with
    /// `train.strategy=pt` and otherwise the same [model] and [train] settings, instead of
    /// pre-training again (on the same data the result is the ft model, bit for bit).
    #[arg(long, value_name = "PT_MODEL")]
    pub pretrained: Option<PathBuf>,
    /// No progress output.
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let cfg = a.cfg.load()?;
    let losses = common::sibling(&a.out, ".losses.csv");
    // Both outputs are checked, and the bundle's lock is held from before training until both
    // are written: a second `train --out` of the same name fails at once instead of mixing its
    // bundle with this one's losses.
    for p in [&a.out, &losses] {
        fsutil::check_writable_target(p).with_context(|| format!("cannot write {}", p.display()))?;
    }
    let _lock = fsutil::OutputLock::acquire(&a.out).with_context(|| format!("cannot write {}", a.out.display()))?;
    let ds = Dataset::load(&a.data, &LoadOptions { read: cfg.read_options(), splits: None })?;
    let progress = Progress::new(a.quiet);
    let (det, _report) = match &a.pretrained {
        None => Detector::fit(&ds, &cfg, &progress)?,
        Some(p) => {
            let pt = Detector::load(p).with_context(|| format!("cannot use the pre-trained model {}", p.display()))?;
            Detector::fit_finetuned(&ds, &cfg, &pt, &progress)
                .with_context(|| format!("cannot fine-tune {}", p.display()))?
        }
    };
    det.save(&a.out)?;
    let h = &det.bundle.header;
    let curve = report::build::training_curve(&h.phases);
    report::write_losses_csv(&losses, &curve)?;
    if let Some(dir) = &a.report {
        common::report_dir(dir)?;
        let p = report::write_training_report(dir, &curve)?;
        eprintln!("training report: {}", p.display());
    }
    let epochs: usize = h.phases.iter().map(|p| p.history.len()).sum();
    println!(
        "model {} ({} channels, {} {} H={} W={}, {} epochs{}, {:.1} s)",
        a.out.display(),
        h.channels.len(),
        h.config.model.mode,
        h.config.train.strategy,
        h.config.model.hidden,
        h.config.model.window,
        epochs,
        if h.provenance.interrupted { ", interrupted" } else { "" },
        h.provenance.training_seconds
    );
    match &h.threshold {
        Some(t) => println!("threshold {} ({})", common::num(t.value), t.rule),
        None => println!("no threshold (no usable val split)"),
    }
    println!("losses {}", losses.display());
    Ok(ExitCode::SUCCESS)
}
