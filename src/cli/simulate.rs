//! `checkup simulate --preset paper|small --seed N --out DIR`

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use checkup::sim::{self, Preset};

use super::common;

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum PresetArg {
    /// The paper's data sets: 250 pretrain, 66 train, 20 knn, 30 val, 100 test runs.
    Paper,
    /// The same structure scaled down (tests and the demo).
    Small,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long, value_enum, default_value_t = PresetArg::Paper)]
    pub preset: PresetArg,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (created; an existing checkup dataset there is replaced).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn simulate(preset: Preset, seed: u64, out: &std::path::Path, quiet: bool) -> Result<sim::Summary> {
    let pb = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        common::bar(0, "simulating [{bar:30}] {pos}/{len} runs ({elapsed}, eta {eta})")
    };
    let s = sim::write_dataset(preset, seed, out, &|d, t| {
        pb.set_length(t as u64);
        pb.set_position(d as u64);
    })?;
    pb.finish_and_clear();
    Ok(s)
}

pub fn run(a: Args) -> Result<ExitCode> {
    let preset = match a.preset {
        PresetArg::Paper => Preset::Paper,
        PresetArg::Small => Preset::Small,
    };
    let s = simulate(preset, a.seed, &a.out, false)?;
    let splits: Vec<String> = s.per_split.iter().map(|(sp, n)| format!("{} {n}", sp.as_str())).collect();
    println!(
        "wrote {} runs ({}) to {}, {:.1} MB; manifest {}",
        s.runs,
        splits.join(", "),
        a.out.display(),
        s.bytes as f64 / 1e6,
        s.manifest.display()
    );
    Ok(ExitCode::SUCCESS)
}
