//! Writing datasets in checkup's layout: `manifest.csv` plus one CSV per run under `runs/`, and
//! `channels.csv` with the unit, subsystem and description of every channel (from
//! [`CHANNELS`]), so that reports name subsystems from the data set alone.
//!
//! Runs are simulated on all cores (`std::thread::scope`, workers pull run indices); the
//! calling thread writes each finished file (atomically, through `fsutil::write_atomic`) and
//! reports progress, so output does not depend on scheduling. The manifest is written last: a
//! folder with a manifest is a complete dataset.
//!
//! Run files (CSV; MDF 4 with [`RunFormat::Mf4`], [`super::mf4`]): header `time,<34 channel names>`, then one row per 10 ms. Values are written in
//! fixed point at each channel's resolution (`Channel::decimals`) with trailing zeros dropped
//! (`13.5`, `0`, `-0.0123`), exactly the values of [`SimRun::values`](super::SimRun).

use super::channels::{CHANNELS, N_CHANNELS};
use super::noise::POW10;
use super::preset::{Preset, preset_specs};
use super::spec::{RunSpec, Split};
use super::{SimError, SimRun, simulate};
use crate::channel_info::{CHANNELS_FILE, ChannelInfo, ChannelTable};
use crate::fsutil::write_atomic;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

/// What [`write_dataset`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Summary {
    /// Number of run files and their total rows.
    pub runs: usize,
    pub rows: u64,
    /// Total bytes of run files, channel table and manifest.
    pub bytes: u64,
    /// Runs per split, in split order.
    pub per_split: Vec<(Split, usize)>,
    /// Path of the manifest.
    pub manifest: PathBuf,
}

/// Manifest header.
pub const MANIFEST_HEADER: &str =
    "path,split,label,instance,defect,severity,trajectory,weather,season,target,group,corner";

/// The file format of the run files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RunFormat {
    /// CSV at 100 Hz (module docs).
    #[default]
    Csv,
    /// MDF 4 with channel groups at their sensors' rates ([`super::mf4`]).
    Mf4,
}

impl RunFormat {
    fn extension(self) -> &'static str {
        match self {
            RunFormat::Csv => "csv",
            RunFormat::Mf4 => "mf4",
        }
    }
}

/// Simulates `preset` with `seed` and writes it to `out` as CSV. `progress(done, total)` is
/// called from the calling thread after every run file.
pub fn write_dataset(
    preset: Preset,
    seed: u64,
    out: &Path,
    progress: &dyn Fn(usize, usize),
) -> Result<Summary, SimError> {
    write_dataset_as(preset, seed, out, RunFormat::Csv, progress)
}

/// [`write_dataset`] in `format`: the same runs (same seed, same values) in either format.
pub fn write_dataset_as(
    preset: Preset,
    seed: u64,
    out: &Path,
    format: RunFormat,
    progress: &dyn Fn(usize, usize),
) -> Result<Summary, SimError> {
    write_runs_as(&preset_specs(preset, seed), out, format, progress)
}

/// The file names [`write_runs_as`] gives `specs`, relative to the dataset folder:
/// `runs/<split>_<nnn>.<ext>`, numbered per split in list order.
pub fn run_names(specs: &[RunSpec], format: RunFormat) -> Vec<String> {
    let mut counters = [0usize; 5];
    specs
        .iter()
        .map(|s| {
            let i = Split::ALL.iter().position(|x| *x == s.split).unwrap_or(0);
            let n = counters[i];
            counters[i] += 1;
            format!("runs/{}_{n:03}.{}", s.split, format.extension())
        })
        .collect()
}

/// Writes an arbitrary spec list as a CSV dataset (file names `runs/<split>_<nnn>.csv`,
/// numbered per split in list order).
pub fn write_runs(specs: &[RunSpec], out: &Path, progress: &dyn Fn(usize, usize)) -> Result<Summary, SimError> {
    write_runs_as(specs, out, RunFormat::Csv, progress)
}

/// [`write_runs`] in `format` (file names end in `.csv` or `.mf4`).
pub fn write_runs_as(
    specs: &[RunSpec],
    out: &Path,
    format: RunFormat,
    progress: &dyn Fn(usize, usize),
) -> Result<Summary, SimError> {
    for s in specs {
        s.validate()?;
    }
    prepare_dir(out)?;
    let runs_dir = out.join("runs");
    std::fs::create_dir_all(&runs_dir).map_err(|e| io_err(&runs_dir, e))?;
    let names = run_names(specs, format);
    let total = specs.len();
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).min(total.max(1));
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let mut rows = 0u64;
    let mut bytes = 0u64;
    let mut first_err: Option<SimError> = None;
    std::thread::scope(|scope| {
        let (tx, rx) = mpsc::channel::<(usize, Result<(Vec<u8>, usize), SimError>)>();
        for _ in 0..threads {
            let tx = tx.clone();
            let (next, stop) = (&next, &stop);
            scope.spawn(move || {
                loop {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= total {
                        break;
                    }
                    let r = simulate(&specs[i]).map(|run| {
                        let bytes = match format {
                            RunFormat::Csv => format_run(&run),
                            RunFormat::Mf4 => super::mf4::format_run(&run),
                        };
                        (bytes, run.n_steps())
                    });
                    if tx.send((i, r)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut done = 0;
        for (i, r) in rx {
            if first_err.is_some() {
                continue;
            }
            match r {
                Ok((buf, n)) => {
                    let path = out.join(&names[i]);
                    match write_atomic(&path, |w| w.write_all(&buf)) {
                        Ok(()) => {
                            rows += n as u64;
                            bytes += buf.len() as u64;
                            done += 1;
                            progress(done, total);
                        }
                        Err(e) => {
                            first_err = Some(io_err(&path, e));
                            stop.store(true, Ordering::Relaxed);
                        }
                    }
                }
                Err(e) => {
                    first_err = Some(e);
                    stop.store(true, Ordering::Relaxed);
                }
            }
        }
    });
    if let Some(e) = first_err {
        return Err(e);
    }
    let channels = out.join(CHANNELS_FILE);
    let table = match format {
        RunFormat::Csv => channels_text(),
        RunFormat::Mf4 => super::mf4::channels_text(),
    };
    write_atomic(&channels, |w| w.write_all(table.as_bytes())).map_err(|e| io_err(&channels, e))?;
    bytes += table.len() as u64;
    let manifest = out.join("manifest.csv");
    let text = manifest_text(specs, &names);
    write_atomic(&manifest, |w| w.write_all(text.as_bytes())).map_err(|e| io_err(&manifest, e))?;
    bytes += text.len() as u64;
    remove_stale(&runs_dir, &names)?;
    let per_split = Split::ALL
        .iter()
        .map(|s| (*s, specs.iter().filter(|r| r.split == *s).count()))
        .filter(|(_, n)| *n > 0)
        .collect();
    Ok(Summary { runs: total, rows, bytes, per_split, manifest })
}

fn io_err(path: &Path, source: std::io::Error) -> SimError {
    SimError::Io { path: path.to_path_buf(), source }
}

/// Accepts a missing or empty folder, or an earlier dataset (one with a manifest).
fn prepare_dir(out: &Path) -> Result<(), SimError> {
    if out.exists() {
        let mut entries = std::fs::read_dir(out).map_err(|e| io_err(out, e))?;
        let empty = entries.next().is_none();
        if !empty && !out.join("manifest.csv").is_file() {
            return Err(SimError::NotADataset { path: out.to_path_buf() });
        }
    } else {
        std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
    }
    Ok(())
}

/// Removes run files of an earlier, larger dataset in the same folder (only files named like
/// ours), so the folder holds exactly what the manifest lists.
fn remove_stale(runs_dir: &Path, names: &[String]) -> Result<(), SimError> {
    let keep: std::collections::HashSet<&str> = names.iter().filter_map(|n| n.strip_prefix("runs/")).collect();
    for e in std::fs::read_dir(runs_dir).map_err(|e| io_err(runs_dir, e))? {
        let e = e.map_err(|e| io_err(runs_dir, e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        let stem = name.strip_suffix(".csv").or_else(|| name.strip_suffix(".mf4"));
        let ours = stem.is_some()
            && Split::ALL.iter().any(|s| {
                stem.and_then(|n| n.strip_prefix(s.as_str()))
                    .and_then(|r| r.strip_prefix('_'))
                    .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
            });
        if ours && !keep.contains(name.as_str()) {
            std::fs::remove_file(e.path()).map_err(|err| io_err(&e.path(), err))?;
        }
    }
    Ok(())
}

/// The manifest CSV text (group labels and names contain no commas or quotes by construction).
pub fn manifest_text(specs: &[RunSpec], paths: &[String]) -> String {
    let mut s = String::with_capacity(80 * specs.len() + 100);
    s.push_str(MANIFEST_HEADER);
    s.push('\n');
    for (r, p) in specs.iter().zip(paths) {
        let (defect, sev, corner) = match &r.defect {
            Some(d) => {
                let c = if d.kind.corners().len() > 1 { d.corner.as_str() } else { "" };
                (d.kind.as_str(), d.severity, c)
            }
            None => ("none", 0.0, ""),
        };
        s.push_str(&format!(
            "{p},{},{},{},{defect},{sev},{},{},{},{},{},{corner}\n",
            r.split,
            r.label,
            r.instance,
            r.trajectory.name(),
            r.weather,
            r.season,
            r.target,
            csv_safe(&r.group),
        ));
    }
    s
}

/// The `channels.csv` text of the simulator's channels, in file column order.
pub fn channels_text() -> String {
    ChannelTable::new(CHANNELS.iter().map(|c| ChannelInfo::new(c.name, c.unit, c.subsystem, c.description)).collect())
        .to_csv()
}

fn csv_safe(s: &str) -> String {
    s.chars().map(|c| if c == ',' || c == '"' || c == '\n' { '_' } else { c }).collect()
}

/// A run as CSV bytes.
pub fn format_run(run: &SimRun) -> Vec<u8> {
    let mut buf = Vec::with_capacity(run.n_steps() * N_CHANNELS * 7 + 1024);
    buf.extend_from_slice(b"time");
    for c in &CHANNELS {
        buf.push(b',');
        buf.extend_from_slice(c.name.as_bytes());
    }
    buf.push(b'\n');
    for (k, row) in run.values.chunks_exact(N_CHANNELS).enumerate() {
        push_scaled(&mut buf, k as i64, 2);
        for (v, c) in row.iter().zip(&CHANNELS) {
            buf.push(b',');
            push_fixed(&mut buf, *v, c.decimals);
        }
        buf.push(b'\n');
    }
    buf
}

/// Writes `v` with at most `decimals` places, trailing zeros dropped.
fn push_fixed(buf: &mut Vec<u8>, v: f32, decimals: u8) {
    let scaled = (v as f64 * POW10[decimals as usize]).round() as i64;
    push_scaled(buf, scaled, decimals);
}

/// Writes the integer `scaled / 10^decimals` in decimal.
fn push_scaled(buf: &mut Vec<u8>, scaled: i64, decimals: u8) {
    if scaled == 0 {
        buf.push(b'0');
        return;
    }
    if scaled < 0 {
        buf.push(b'-');
    }
    let a = scaled.unsigned_abs();
    let p = POW10[decimals as usize] as u64;
    let (int, mut frac) = (a / p, a % p);
    push_u64(buf, int);
    if frac != 0 {
        let mut d = decimals as usize;
        while frac % 10 == 0 {
            frac /= 10;
            d -= 1;
        }
        buf.push(b'.');
        let mut tmp = [b'0'; 20];
        let mut i = d;
        while i > 0 {
            i -= 1;
            tmp[i] = b'0' + (frac % 10) as u8;
            frac /= 10;
        }
        buf.extend_from_slice(&tmp[..d]);
    }
}

fn push_u64(buf: &mut Vec<u8>, mut n: u64) {
    let mut tmp = [0u8; 20];
    let mut i = tmp.len();
    loop {
        i -= 1;
        tmp[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    buf.extend_from_slice(&tmp[i..]);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fmt(v: f32, d: u8) -> String {
        let mut b = Vec::new();
        push_fixed(&mut b, v, d);
        String::from_utf8(b).unwrap()
    }

    #[test]
    fn fixed_point_is_compact_and_exact() {
        assert_eq!(fmt(0.0, 3), "0");
        assert_eq!(fmt(-0.0, 3), "0");
        assert_eq!(fmt(13.5, 3), "13.5");
        assert_eq!(fmt(-0.0123, 4), "-0.0123");
        assert_eq!(fmt(0.05, 2), "0.05");
        assert_eq!(fmt(51.23, 2), "51.23");
        assert_eq!(fmt(7.0, 1), "7");
        assert_eq!(fmt(-120.4, 1), "-120.4");
        assert_eq!(fmt(0.00012, 5), "0.00012");
        for v in [0.001f32, 9.81, -3.3333, 48.07, 1234.5] {
            let r = (v as f64 * 1e3).round() / 1e3;
            assert_eq!(fmt(r as f32, 3).parse::<f32>().unwrap(), r as f32);
        }
    }

    #[test]
    fn the_dataset_carries_the_channel_table() {
        let dir = tempfile::tempdir().unwrap();
        write_runs(&[RunSpec::checkup(1, 1)], dir.path(), &|_, _| {}).unwrap();
        let text = std::fs::read_to_string(dir.path().join(CHANNELS_FILE)).unwrap();
        assert_eq!(text, channels_text());
        assert_eq!(text.lines().count(), 1 + N_CHANNELS);
        let ds = crate::dataset::Dataset::load(dir.path(), &Default::default()).unwrap();
        let t = &ds.channel_info;
        assert_eq!(t.entries().len(), N_CHANNELS);
        for (e, c) in t.entries().iter().zip(&CHANNELS) {
            assert_eq!(e, &ChannelInfo::new(c.name, c.unit, c.subsystem, c.description));
        }
        // Descriptions with commas are quoted and read back whole.
        assert_eq!(
            t.get("accel_x_mps2").and_then(|e| e.description.as_deref()),
            Some("IMU specific force, longitudinal (includes grade and pitch)")
        );
        assert_eq!(t.subsystem("slip_fr"), Some("wheel FR"));
        // A channel selection keeps the metadata of the selected channels, in their order.
        let opts = crate::dataset::LoadOptions {
            read: crate::data::ReadOptions {
                channels: Some(vec!["battery_voltage_v".into(), "slip_fr".into()]),
                ..Default::default()
            },
            ..Default::default()
        };
        let ds = crate::dataset::Dataset::load(dir.path(), &opts).unwrap();
        let names: Vec<&str> = ds.channel_info.entries().iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["battery_voltage_v", "slip_fr"]);
        assert_eq!(ds.channel_info.unit("battery_voltage_v"), Some("V"));
    }

    #[test]
    fn refuses_a_foreign_non_empty_folder() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("notes.txt"), "mine").unwrap();
        let spec = RunSpec::checkup(1, 1);
        let e = write_runs(&[spec], dir.path(), &|_, _| {}).unwrap_err();
        assert!(matches!(e, SimError::NotADataset { .. }), "{e}");
        assert!(e.to_string().contains("manifest.csv"));
    }
}
