//! Dataset layout: a folder with `manifest.csv` (`path,split,label` plus any extra columns such
//! as `group`, `instance`, `defect`, kept as metadata) and the run files it names, with paths
//! relative to the folder. A path that is absolute or climbs out of the folder (`../x.csv`) is an
//! error naming its manifest line, and so is one file listed twice under any spelling
//! (`runs/a.csv` and `./runs/a.csv`), since it would be one run in two places (train and test).
//!
//! [`Dataset::load`] validates every run and reports *all* bad files at once: a user fixing a
//! folder of logs should not have to rerun once per broken file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::channel_info::{self, ChannelInfoError, ChannelTable};
use crate::data::{self, DataError, ReadOptions, Run};

/// File name of the manifest inside a dataset folder.
pub const MANIFEST: &str = "manifest.csv";

crate::string_enum!(
    /// Which part of the paper's protocol a run belongs to.
    Split {
        /// Unlabeled runs of any trajectory, for pre-training and the `ps` scaler.
        Pretrain => "pretrain",
        /// Known-normal runs for standard training and fine-tuning.
        Train => "train",
        /// Known-normal runs of other robot instances: the KNN reference set.
        Knn => "knn",
        /// Labeled runs for hyper-parameter search and threshold selection.
        Val => "val",
        /// Labeled runs for the final metrics.
        Test => "test",
    }
);

crate::string_enum!(
    /// Ground truth of a run, where known.
    Label {
        Normal => "normal",
        Anomalous => "anomalous",
        Unknown => "unknown",
    }
);

impl Label {
    /// `Some(true)` for anomalous, `Some(false)` for normal, `None` when unknown.
    pub fn is_anomalous(self) -> Option<bool> {
        match self {
            Label::Normal => Some(false),
            Label::Anomalous => Some(true),
            Label::Unknown => None,
        }
    }
}

/// One row of the manifest.
#[derive(Debug, Clone, PartialEq)]
pub struct ManifestEntry {
    /// Path of the run file as written in the manifest (relative to the dataset folder).
    pub path: String,
    pub split: Split,
    pub label: Label,
    /// Every extra column, by header name (e.g. `group`, `instance`, `defect`).
    pub meta: BTreeMap<String, String>,
    /// 1-based line in the manifest (for messages).
    pub line: u64,
}

impl ManifestEntry {
    /// An extra column's value, `None` when the column is absent or the cell empty.
    pub fn meta(&self, key: &str) -> Option<&str> {
        self.meta.get(key).map(String::as_str).filter(|v| !v.is_empty())
    }
    /// The group a report puts this run in: the `group` column, else `defect`, else none.
    pub fn group(&self) -> Option<&str> {
        self.meta("group").or_else(|| self.meta("defect"))
    }
    /// The run's name: its file name without extension.
    pub fn name(&self) -> String {
        Path::new(&self.path).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
    }
}

/// Problems with a dataset as a whole.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{dir}: not a dataset folder (no {MANIFEST})")]
    NoManifest { dir: PathBuf },
    #[error("{path}: cannot read: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}, line {line}: {message}")]
    Manifest { path: PathBuf, line: u64, message: String },
    #[error("{path}: the manifest lists no runs{}", .filter.as_deref().map(|f| format!(" in {f}")).unwrap_or_default())]
    NoRuns { path: PathBuf, filter: Option<String> },
    #[error("{dir}: {} bad run file(s):\n{}", .errors.len(), list(.errors))]
    BadRuns { dir: PathBuf, errors: Vec<DataError> },
    #[error(transparent)]
    ChannelInfo(#[from] ChannelInfoError),
    #[error(
        "{path}: the run has {len} time step(s), too few to tell the sample rate every run must share (set data.sample_rate_hz, or put a longer run first)"
    )]
    NoSampleRate { path: PathBuf, len: usize },
}

fn list(errors: &[DataError]) -> String {
    errors.iter().map(|e| format!("  - {e}")).collect::<Vec<_>>().join("\n")
}

/// The manifest of a dataset folder.
#[derive(Debug, Clone, PartialEq)]
pub struct Manifest {
    pub dir: PathBuf,
    pub entries: Vec<ManifestEntry>,
    /// Names of the extra columns, in file order.
    pub extra_columns: Vec<String>,
    /// The manifest file's bytes, for provenance hashes.
    pub raw: Vec<u8>,
}

impl Manifest {
    /// Reads and validates `DIR/manifest.csv`.
    pub fn read(dir: &Path) -> Result<Manifest, DatasetError> {
        let path = dir.join(MANIFEST);
        if !path.is_file() {
            return Err(DatasetError::NoManifest { dir: dir.to_path_buf() });
        }
        let raw = crate::fsutil::read_regular(&path, MAX_MANIFEST_BYTES)
            .map_err(|source| DatasetError::Io { path: path.clone(), source })?;
        let bad = |line: u64, message: String| DatasetError::Manifest { path: path.clone(), line, message };
        let mut rdr = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(raw.as_slice());
        let header: Vec<String> = rdr
            .headers()
            .map_err(|e| bad(1, e.to_string()))?
            .iter()
            .map(|h| h.trim_start_matches('\u{feff}').to_string())
            .collect();
        let col = |name: &str| {
            header
                .iter()
                .position(|h| h == name)
                .ok_or_else(|| bad(1, format!("missing column `{name}` (the header must have path, split, label)")))
        };
        let (pc, sc, lc) = (col("path")?, col("split")?, col("label")?);
        let extra: Vec<(usize, String)> =
            header.iter().enumerate().filter(|(i, _)| ![pc, sc, lc].contains(i)).map(|(i, h)| (i, h.clone())).collect();
        let mut entries = Vec::new();
        let mut seen = BTreeMap::new();
        for rec in rdr.records() {
            let rec = rec.map_err(|e| {
                let line = e.position().map(|p| p.line()).unwrap_or(0);
                bad(line, e.to_string())
            })?;
            let line = rec.position().map(|p| p.line()).unwrap_or(0);
            let field = |i: usize| rec.get(i).unwrap_or("");
            let p = field(pc).to_string();
            if p.is_empty() {
                return Err(bad(line, "column `path` is empty".into()));
            }
            let inside = inside_path(&p).ok_or_else(|| {
                bad(
                    line,
                    format!(
                        "run `{p}` is not inside the dataset folder (paths are relative to it, without `..` above it)"
                    ),
                )
            })?;
            // The same file under two spellings (`runs/a.csv`, `./runs/a.csv`, a link) is one run.
            let key = std::fs::canonicalize(dir.join(&inside)).unwrap_or_else(|_| dir.join(&inside));
            if let Some((prev, prev_path)) = seen.insert(key, (line, p.clone())) {
                return Err(bad(
                    line,
                    format!(
                        "run `{p}` is listed twice (also on line {prev}, as `{prev_path}`): one file cannot be two runs"
                    ),
                ));
            }
            let split = field(sc)
                .parse()
                .map_err(|m| bad(line, format!("column `split`: unknown split `{}`, expected {m}", field(sc))))?;
            let label = field(lc)
                .parse()
                .map_err(|m| bad(line, format!("column `label`: unknown label `{}`, expected {m}", field(lc))))?;
            let meta = extra.iter().map(|(i, h)| (h.clone(), field(*i).to_string())).collect();
            entries.push(ManifestEntry { path: p, split, label, meta, line });
        }
        if entries.is_empty() {
            return Err(DatasetError::NoRuns { path, filter: None });
        }
        Ok(Manifest {
            dir: dir.to_path_buf(),
            entries,
            extra_columns: extra.into_iter().map(|(_, h)| h).collect(),
            raw,
        })
    }

    /// Absolute path of an entry's run file.
    pub fn run_path(&self, e: &ManifestEntry) -> PathBuf {
        self.dir.join(&e.path)
    }

    /// Number of runs per (split, label).
    pub fn counts(&self) -> BTreeMap<(Split, Label), usize> {
        let mut m = BTreeMap::new();
        for e in &self.entries {
            *m.entry((e.split, e.label)).or_insert(0) += 1;
        }
        m
    }

    pub fn has_split(&self, s: Split) -> bool {
        self.entries.iter().any(|e| e.split == s)
    }
}

/// A manifest path as a normal relative path inside the dataset folder (`.` removed, `..`
/// resolved); `None` when it is absolute or climbs above the folder. Symbolic links inside the
/// folder are followed: they are the folder owner's choice, while a manifest line is just text.
fn inside_path(p: &str) -> Option<PathBuf> {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in Path::new(p).components() {
        match c {
            Component::Normal(n) => out.push(n),
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    return None;
                }
            }
            Component::RootDir | Component::Prefix(_) => return None,
        }
    }
    (!out.as_os_str().is_empty()).then_some(out)
}

/// The largest manifest read (64 MiB: about a million runs).
pub const MAX_MANIFEST_BYTES: u64 = crate::fsutil::MAX_TABLE_BYTES;

/// What [`Dataset::load`] checks every run against.
#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// What every run must satisfy. Unset channels: those of the first run loaded (training
    /// runs first), in file order; unset rate: that run's rate.
    pub read: ReadOptions,
    /// Load only these splits; `None`: all.
    pub splits: Option<Vec<Split>>,
}

/// A loaded, validated dataset: the manifest entries and their runs, in the same order.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub manifest: Manifest,
    /// The loaded entries (the manifest's, filtered by split).
    pub entries: Vec<ManifestEntry>,
    /// `runs[i]` belongs to `entries[i]`.
    pub runs: Vec<Run>,
    pub channels: Vec<String>,
    /// The sample rate every run shares: finite and > 0.
    pub sample_rate_hz: f64,
    /// Unit, subsystem and description of `channels` from the folder's `channels.csv`; empty
    /// without one.
    pub channel_info: ChannelTable,
}

impl Dataset {
    /// Reads the manifest and every run it lists (of the chosen splits), in parallel, and checks
    /// each against `opts`. All bad files are reported together in [`DatasetError::BadRuns`].
    pub fn load(dir: &Path, opts: &LoadOptions) -> Result<Dataset, DatasetError> {
        let manifest = Manifest::read(dir)?;
        let entries: Vec<ManifestEntry> = manifest
            .entries
            .iter()
            .filter(|e| opts.splits.as_ref().is_none_or(|s| s.contains(&e.split)))
            .cloned()
            .collect();
        if entries.is_empty() {
            let filter = opts.splits.as_ref().map(|s| s.iter().map(|x| x.as_str()).collect::<Vec<_>>().join("/"));
            return Err(DatasetError::NoRuns { path: dir.join(MANIFEST), filter });
        }
        // The first run fixes channels and rate unless the caller did: prefer a training run,
        // since that is what a model is fitted on.
        let first = (0..entries.len())
            .min_by_key(|&i| match entries[i].split {
                Split::Train => 0,
                Split::Pretrain => 1,
                _ => 2,
            })
            .unwrap_or(0);
        let mut base = opts.read.clone();
        let first_run = match data::read_run(&manifest.run_path(&entries[first]), &base) {
            Ok(r) => r,
            Err(_) => {
                // Without a readable reference run, report every run's own problems.
                let errors = load_parallel(&manifest, &entries, &base).into_iter().filter_map(Result::err).collect();
                return Err(DatasetError::BadRuns { dir: dir.to_path_buf(), errors });
            }
        };
        let channels = first_run.channels.clone();
        // Without a rate every run's rate check would be off: a rate that cannot be told from the
        // reference run (one time step) is an error, not NaN.
        let rate = match opts.read.sample_rate_hz.or_else(|| first_run.sample_rate_hz()) {
            Some(r) if r.is_finite() && r > 0.0 => r,
            _ => return Err(DatasetError::NoSampleRate { path: first_run.source.clone(), len: first_run.len() }),
        };
        // channels.csv may describe columns a channel selection leaves out: its names are checked
        // against all columns of the reference run.
        let channel_info = channel_info::load_for(dir, &channels, || match opts.read.channels {
            None => Ok(channels.iter().cloned().chain([data::TIME_COLUMN.to_string()]).collect()),
            Some(_) => data::read_columns(&first_run.source),
        })?;
        base.channels = Some(channels.clone());
        base.sample_rate_hz = Some(rate);
        for (c, i) in channel_info.interpolations() {
            if !base.interpolation.iter().any(|(k, _)| *k == c) {
                base.interpolation.push((c, i));
            }
        }
        let results = load_parallel(&manifest, &entries, &base);
        let mut runs = Vec::with_capacity(entries.len());
        let mut errors = Vec::new();
        for r in results {
            match r {
                Ok(run) => runs.push(run),
                Err(e) => errors.push(e),
            }
        }
        if !errors.is_empty() {
            return Err(DatasetError::BadRuns { dir: dir.to_path_buf(), errors });
        }
        Ok(Dataset { manifest, entries, runs, channels, sample_rate_hz: rate, channel_info })
    }

    /// Checks that every run has at least `min` time steps (a stateless model's window),
    /// reporting every shorter run at once, so training finds them before its first epoch.
    pub fn check_min_len(&self, min: usize) -> Result<(), DatasetError> {
        let errors: Vec<DataError> = self
            .runs
            .iter()
            .filter(|r| r.len() < min)
            .map(|r| DataError::TooShort { path: r.source.clone(), len: r.len(), needed: min })
            .collect();
        if errors.is_empty() { Ok(()) } else { Err(DatasetError::BadRuns { dir: self.manifest.dir.clone(), errors }) }
    }

    /// Indices (into `entries`/`runs`) of one split, in manifest order.
    pub fn indices(&self, split: Split) -> Vec<usize> {
        (0..self.entries.len()).filter(|&i| self.entries[i].split == split).collect()
    }

    /// The runs of one split, in manifest order.
    pub fn runs_of(&self, split: Split) -> Vec<&Run> {
        self.indices(split).into_iter().map(|i| &self.runs[i]).collect()
    }

    pub fn has_split(&self, split: Split) -> bool {
        self.entries.iter().any(|e| e.split == split)
    }
}

/// Reads every entry's run with up to `available_parallelism` threads; results in entry order.
fn load_parallel(manifest: &Manifest, entries: &[ManifestEntry], opts: &ReadOptions) -> Vec<Result<Run, DataError>> {
    let n = entries.len();
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1).min(n).max(1);
    let mut slots: Vec<Option<Result<Run, DataError>>> = (0..n).map(|_| None).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let done = std::sync::Mutex::new(Vec::with_capacity(n));
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= n {
                        break;
                    }
                    let r = data::read_run(&manifest.run_path(&entries[i]), opts);
                    done.lock().unwrap_or_else(|p| p.into_inner()).push((i, r));
                }
            });
        }
    });
    for (i, r) in done.into_inner().unwrap_or_else(|p| p.into_inner()) {
        slots[i] = Some(r);
    }
    slots.into_iter().map(|s| s.expect("every index is loaded exactly once")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manifest_paths_stay_inside_the_folder() {
        assert_eq!(inside_path("runs/a.csv"), Some(PathBuf::from("runs/a.csv")));
        assert_eq!(inside_path("./runs/./a.csv"), Some(PathBuf::from("runs/a.csv")));
        assert_eq!(inside_path("runs/../b.csv"), Some(PathBuf::from("b.csv")));
        for escape in ["../x.csv", "../../x.csv", "runs/../../x.csv", "/etc/passwd", ".", "runs/.."] {
            assert_eq!(inside_path(escape), None, "{escape}");
        }
    }
}
