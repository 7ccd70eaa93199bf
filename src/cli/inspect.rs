//! `checkup inspect DATASET_OR_RUN`

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use checkup::data::{ReadOptions, read_run};
use checkup::dataset::{Dataset, Label, LoadOptions, Split};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// A dataset folder (with manifest.csv) or a single run file (.csv, .parquet or .mf4; an
    /// MDF4 file's groups and channels are listed before the resampled run).
    pub path: PathBuf,
    /// Expected sample rate in Hz (default: taken from the first training run).
    #[arg(long)]
    pub sample_rate: Option<f64>,
    /// Only these channels, comma-separated (default: all non-time columns).
    #[arg(long, value_delimiter = ',')]
    pub channels: Option<Vec<String>>,
    /// Check that every run is at least this many steps long (the model's window).
    #[arg(long)]
    pub window: Option<usize>,
}

pub fn run(a: Args) -> Result<ExitCode> {
    if a.path.is_dir() {
        let ds = Dataset::load(
            &a.path,
            &LoadOptions {
                read: ReadOptions {
                    channels: a.channels,
                    sample_rate_hz: a.sample_rate,
                    min_len: a.window,
                    ..Default::default()
                },
                splits: None,
            },
        )?;
        print!("{}", describe_dataset(&ds));
    } else {
        if checkup::data::Format::from_path(&a.path) == Some(checkup::data::Format::Mdf4) {
            print!("{}", describe_mdf4(&a.path)?);
        }
        let run = read_run(
            &a.path,
            &ReadOptions {
                channels: a.channels,
                sample_rate_hz: a.sample_rate,
                min_len: a.window,
                ..Default::default()
            },
        )?;
        print!("{}", describe_run(&run));
    }
    Ok(ExitCode::SUCCESS)
}

fn describe_dataset(ds: &Dataset) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let counts = ds.manifest.counts();
    let _ = writeln!(
        s,
        "dataset {}: {} runs, {} channels, sample rate {} Hz",
        ds.manifest.dir.display(),
        ds.runs.len(),
        ds.channels.len(),
        fmt_num(ds.sample_rate_hz)
    );
    let _ = writeln!(
        s,
        "\n{:<10}{:>8}{:>11}{:>9}{:>8}   run length (steps) min/median/max",
        "split", "normal", "anomalous", "unknown", "total"
    );
    let mut totals = [0usize; 4];
    for &split in Split::ALL {
        let idx = ds.indices(split);
        if idx.is_empty() {
            continue;
        }
        let c = |l: Label| counts.get(&(split, l)).copied().unwrap_or(0);
        let row = [c(Label::Normal), c(Label::Anomalous), c(Label::Unknown), idx.len()];
        for (t, r) in totals.iter_mut().zip(row) {
            *t += r;
        }
        let mut lens: Vec<usize> = idx.iter().map(|&i| ds.runs[i].len()).collect();
        lens.sort_unstable();
        let _ = writeln!(
            s,
            "{:<10}{:>8}{:>11}{:>9}{:>8}   {}/{}/{}",
            split.as_str(),
            row[0],
            row[1],
            row[2],
            row[3],
            lens[0],
            lens[lens.len() / 2],
            lens[lens.len() - 1]
        );
    }
    let _ = writeln!(s, "{:<10}{:>8}{:>11}{:>9}{:>8}", "all", totals[0], totals[1], totals[2], totals[3]);
    if !ds.manifest.extra_columns.is_empty() {
        let _ = writeln!(s, "\nmetadata columns: {}", ds.manifest.extra_columns.join(", "));
    }
    let _ = writeln!(s, "\nchannels ({}): {}", ds.channels.len(), ds.channels.join(", "));
    s
}

/// The groups of an MDF4 file (name, records, rate, span) and their channels (the name checkup
/// reads them under, unit, data type, conversion, interpolation), and the channels not read.
fn describe_mdf4(path: &std::path::Path) -> Result<String> {
    use checkup::data::mdf4::{Mdf4, read_bytes};
    use std::fmt::Write;
    let bytes = read_bytes(path)?;
    let at = |e| checkup::data::mdf4::located(path, e);
    let m = Mdf4::parse(&bytes).map_err(at)?;
    let times = m.group_times(&bytes).map_err(at)?;
    let signals = m.signals();
    let mut s = String::new();
    let _ = writeln!(
        s,
        "MDF {}.{:02} file {}: {} channel groups\n",
        m.version / 100,
        m.version % 100,
        path.display(),
        m.groups.len()
    );
    for (gi, g) in m.groups.iter().enumerate() {
        let (rate, span) = match &times[gi] {
            Some(t) if !t.is_empty() => {
                let valid: Vec<f64> = t.iter().copied().filter(|x| !x.is_nan()).collect();
                let rate = checkup::data::estimate_sample_rate(&valid).map(fmt_num).unwrap_or_else(|| "-".into());
                (rate, format!("{} to {} s", fmt_num(valid[0]), fmt_num(valid[valid.len() - 1])))
            }
            _ => ("-".into(), "-".into()),
        };
        let _ = writeln!(s, "group {gi} `{}`: {} records, {rate} Hz, {span}", g.label, g.cycles);
        if let Some(why) = &g.master_problem {
            let _ = writeln!(s, "  not read: {why}");
        }
        let w = g.channels.iter().map(|c| c.name.len()).max().unwrap_or(7).max(7) + 2;
        for (ci, c) in g.channels.iter().enumerate() {
            let read_as = signals.iter().find(|x| x.group == gi && x.channel == ci);
            let what = match (read_as, &c.unsupported) {
                (Some(x), _) => format!("as `{}`, {}", x.name, c.default_interpolation().as_str()),
                (None, Some(why)) => format!("not read: {why}"),
                (None, None) => "not read".into(),
            };
            let unit = if c.unit.is_empty() { "-" } else { &c.unit };
            let _ = writeln!(
                s,
                "  {:<w$}{:<8}  {:<16}  {:<40}  {what}",
                c.name,
                unit,
                c.data_type,
                c.conversion.describe()
            );
        }
    }
    s.push('\n');
    Ok(s)
}

fn describe_run(run: &checkup::data::Run) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "run {}: {} steps over {} s, sample rate {} Hz, {} channels\n",
        run.source.display(),
        run.len(),
        fmt_num(run.duration_s()),
        run.sample_rate_hz().map(fmt_num).unwrap_or_else(|| "-".into()),
        run.n_channels()
    );
    let w = run.channels.iter().map(|c| c.len()).max().unwrap_or(7).max(7);
    let _ = writeln!(s, "{:<w$}  {:>12}  {:>12}  {:>12}", "channel", "min", "mean", "max");
    for (c, name) in run.channels.iter().enumerate() {
        let col = run.column(c);
        let (mut lo, mut hi, mut sum) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
        for &v in &col {
            let v = v as f64;
            lo = lo.min(v);
            hi = hi.max(v);
            sum += v;
        }
        let mean = sum / col.len().max(1) as f64;
        let _ = writeln!(s, "{name:<w$}  {:>12}  {:>12}  {:>12}", fmt_num(lo), fmt_num(mean), fmt_num(hi));
    }
    s
}

/// Compact number formatting for tables: 4 significant digits, exponent for extremes.
pub fn fmt_num(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1e5 || v.abs() < 1e-3 {
        format!("{v:.3e}")
    } else {
        let digits = (3 - v.abs().log10().floor() as i32).max(0) as usize;
        format!("{v:.digits$}")
    }
}
