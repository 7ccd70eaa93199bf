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
    /// Half a year of checkup runs of five robots, one developing steering play gradually (for
    /// `checkup history`; the first weeks are the training splits, the rest `test`; `fleet.csv`
    /// names each run's robot and start).
    Fleet,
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
    /// Run file format: csv (100 Hz rows) or mf4 (MDF 4, channel groups at their sensors'
    /// rates: 100, 50, 10 and 1 Hz; not for the fleet preset).
    #[arg(long, value_enum, default_value_t = FormatArg::Csv)]
    pub format: FormatArg,
    /// Fleet preset: weeks of checkup runs from 2024-01-01, 1 to 520. Default: 26.
    #[arg(long, value_name = "WEEKS")]
    pub weeks: Option<usize>,
    /// Fleet preset: the week the degrading robot's defect starts (0 mm there, growing to its
    /// full severity in the last week); below --weeks. Default: 8.
    #[arg(long, value_name = "WEEK")]
    pub onset_week: Option<usize>,
    /// Fleet preset: the first this many weeks are the commissioning period, written as the
    /// `train`, `knn` and `val` splits (the later runs are `test`); 1 to the onset week.
    /// Default: 4.
    #[arg(long, value_name = "WEEKS")]
    pub commissioning_weeks: Option<usize>,
    /// Fleet preset: the maker's reference runs of its own unit, the seasons and dry/wet roads
    /// in turn, 0 to 1000. Default: 16.
    #[arg(long, value_name = "N")]
    pub maker_runs: Option<usize>,
    /// Fleet preset: the maker's runs also form part of the `knn` reference and the `val`
    /// threshold, not only `train` (the runs come in eights, the four seasons dry and wet; of
    /// every four eights two go to `train`, one to `knn`, one to `val`).
    #[arg(long)]
    pub maker_reference: bool,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum FormatArg {
    Csv,
    Mf4,
}

pub fn simulate(preset: Preset, seed: u64, out: &std::path::Path, quiet: bool) -> Result<sim::Summary> {
    simulate_as(preset, seed, out, sim::RunFormat::Csv, quiet)
}

fn simulate_as(
    preset: Preset,
    seed: u64,
    out: &std::path::Path,
    format: sim::RunFormat,
    quiet: bool,
) -> Result<sim::Summary> {
    let pb = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        common::bar(0, "simulating [{bar:30}] {pos}/{len} runs ({elapsed}, eta {eta})")
    };
    let s = sim::write_dataset_as(preset, seed, out, format, &|d, t| {
        pb.set_length(t as u64);
        pb.set_position(d as u64);
    })?;
    pb.finish_and_clear();
    Ok(s)
}

pub fn run(a: Args) -> Result<ExitCode> {
    let format = match a.format {
        FormatArg::Csv => sim::RunFormat::Csv,
        FormatArg::Mf4 => sim::RunFormat::Mf4,
    };
    let s = match a.preset {
        PresetArg::Paper | PresetArg::Small
            if a.weeks.is_some()
                || a.onset_week.is_some()
                || a.commissioning_weeks.is_some()
                || a.maker_runs.is_some()
                || a.maker_reference =>
        {
            eprintln!(
                "error: --weeks, --onset-week, --commissioning-weeks, --maker-runs and --maker-reference apply only to --preset fleet"
            );
            return Ok(ExitCode::from(2));
        }
        PresetArg::Fleet if a.weeks.is_some_and(|w| !(1..=520).contains(&w)) => {
            eprintln!("error: --weeks {}: must be 1 to 520", a.weeks.unwrap_or_default());
            return Ok(ExitCode::from(2));
        }
        PresetArg::Fleet if a.maker_runs.is_some_and(|n| n > 1000) => {
            eprintln!("error: --maker-runs {}: at most 1000", a.maker_runs.unwrap_or_default());
            return Ok(ExitCode::from(2));
        }
        PresetArg::Paper => simulate_as(Preset::Paper, a.seed, &a.out, format, false)?,
        PresetArg::Small => simulate_as(Preset::Small, a.seed, &a.out, format, false)?,
        PresetArg::Fleet if format != sim::RunFormat::Csv => {
            eprintln!("error: --format mf4 is not available for the fleet preset (its runs are CSV)");
            return Ok(ExitCode::from(2));
        }
        PresetArg::Fleet => {
            let defaults = sim::fleet::FleetOptions::default();
            let opts = sim::fleet::FleetOptions {
                weeks: a.weeks.unwrap_or(defaults.weeks),
                onset_week: a.onset_week.unwrap_or(defaults.onset_week),
                commissioning_weeks: a.commissioning_weeks.unwrap_or(defaults.commissioning_weeks),
                maker_runs: a.maker_runs.unwrap_or(defaults.maker_runs),
                maker_reference: a.maker_reference || defaults.maker_reference,
                ..defaults
            };
            // The options' own check, its field named as the flag that sets it.
            if let Err(sim::SimError::InvalidSpec { field, reason }) = opts.check() {
                eprintln!("error: --{} {reason}", field.replace('_', "-"));
                return Ok(ExitCode::from(2));
            }
            let pb = common::bar(0, "simulating [{bar:30}] {pos}/{len} runs ({elapsed}, eta {eta})");
            let s = sim::fleet::write_fleet(&opts, a.seed, &a.out, &|d, t| {
                pb.set_length(t as u64);
                pb.set_position(d as u64);
            })?;
            pb.finish_and_clear();
            s
        }
    };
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
