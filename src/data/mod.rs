//! Run files: one recording of the robot, a `time` column in seconds and one column per channel.
//!
//! [`read_run`] reads CSV (comma, `;` or tab, detected from the header) and Parquet behind one
//! call that picks the format by extension, selects and orders the channels the model expects, and
//! validates everything a model would otherwise silently mis-learn from: missing or duplicate
//! channels, non-numeric or non-finite cells, an empty or truncated file, a time axis that is not
//! strictly increasing or not sampled at the expected rate, and a run shorter than the window.
//! Every error names the file and, where there is one, the line (CSV) or row (Parquet) and column.
//!
//! MDF 4 files (`.mf4`: [`mdf4`]) hold channels at different rates; they are always brought
//! onto one time grid ([`resample`]), and CSV and Parquet runs are too when
//! [`ReadOptions::resample`] is set (dropped rows, empty CSV cells).
//!
//! Only regular files are read (a FIFO or device is an error, not a hang:
//! [`crate::fsutil::open_regular`]), and CSV is streamed with lines of at most [`MAX_LINE_BYTES`].

mod check;
mod csv_io;
pub mod mdf4;
mod parquet_io;
pub mod resample;
mod stream;

use std::path::{Path, PathBuf};

pub use check::{RATE_TOLERANCE, estimate_sample_rate};
pub use csv_io::MAX_LINE_BYTES;
pub use resample::Interpolation;
pub use stream::{CsvRows, Fed};

/// Name of the time column every run file must have (seconds).
pub const TIME_COLUMN: &str = "time";

/// One recording, with its channels in the order the caller asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// The file it was read from (for messages).
    pub source: PathBuf,
    /// Channel names, in column order of `values`.
    pub channels: Vec<String>,
    /// Time stamps in seconds, strictly increasing. `[T]`
    pub time: Vec<f64>,
    /// Samples, row-major. `[T, F]` with `F = channels.len()`.
    pub values: Vec<f32>,
}

impl Run {
    /// Number of time steps `T`.
    pub fn len(&self) -> usize {
        self.time.len()
    }
    /// True when the run has no samples (never true for a run returned by [`read_run`]).
    pub fn is_empty(&self) -> bool {
        self.time.is_empty()
    }
    /// Number of channels `F`.
    pub fn n_channels(&self) -> usize {
        self.channels.len()
    }
    /// The samples of time step `t`. `[F]`
    pub fn row(&self, t: usize) -> &[f32] {
        let f = self.n_channels();
        &self.values[t * f..(t + 1) * f]
    }
    /// Channel `c` over time (copied out of the row-major buffer). `[T]`
    pub fn column(&self, c: usize) -> Vec<f32> {
        let f = self.n_channels();
        self.values.iter().skip(c).step_by(f).copied().collect()
    }
    /// Sample rate estimated from the median time step, in Hz.
    pub fn sample_rate_hz(&self) -> Option<f64> {
        estimate_sample_rate(&self.time)
    }
    /// Duration from the first to the last sample, in seconds.
    pub fn duration_s(&self) -> f64 {
        match (self.time.first(), self.time.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }
}

/// What a caller expects of a run; every field is optional.
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    /// Channels to read, in this order. `None`: every non-time column, in file order.
    pub channels: Option<Vec<String>>,
    /// Expected sample rate; a run whose rate differs by more than [`RATE_TOLERANCE`] is an error.
    pub sample_rate_hz: Option<f64>,
    /// Minimum number of time steps (the model's window).
    pub min_len: Option<usize>,
    /// Resample CSV and Parquet runs too (MDF 4 runs always are) onto a grid of
    /// `sample_rate_hz` (unset: the run's median rate; for MDF 4 the fastest selected group's).
    pub resample: bool,
    /// Longest stretch without a valid sample a channel may have when resampled;
    /// `None`: [`DEFAULT_MAX_GAP_S`].
    pub max_gap_s: Option<f64>,
    /// Interpolation of channels that do not take the reader's default (from the channel
    /// metadata, [`crate::channel_info`]).
    pub interpolation: Vec<(String, Interpolation)>,
}

/// Default of [`ReadOptions::max_gap_s`] (2 s: a 1 Hz channel may miss one sample).
pub const DEFAULT_MAX_GAP_S: f64 = 2.0;

impl ReadOptions {
    fn interpolation_of(&self, channel: &str, default: Interpolation) -> Interpolation {
        self.interpolation.iter().find(|(c, _)| c == channel).map(|&(_, i)| i).unwrap_or(default)
    }
}

/// Where in a file a problem is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    /// 1-based line of a text file (the header is line 1).
    Line(u64),
    /// 0-based data row of a Parquet file.
    Row(u64),
}

impl std::fmt::Display for Location {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Location::Line(l) => write!(f, "line {l}"),
            Location::Row(r) => write!(f, "row {r}"),
        }
    }
}

/// Everything that can be wrong with one run file.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: cannot read: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: unsupported file type (expected .csv, .tsv, .txt, .parquet or .mf4)")]
    UnsupportedFormat { path: PathBuf },
    #[error("{path}: the file is empty")]
    Empty { path: PathBuf },
    #[error("{path}: header has no data rows")]
    NoRows { path: PathBuf },
    #[error("{path}: no `time` column in the header")]
    NoTimeColumn { path: PathBuf },
    #[error("{path}: column `{column}` appears twice (columns {first} and {second})")]
    DuplicateColumn { path: PathBuf, column: String, first: usize, second: usize },
    #[error("{path}: channel `{channel}` is missing (the file has: {available})")]
    MissingChannel { path: PathBuf, channel: String, available: String },
    #[error("{path}: channel `{channel}` is requested twice")]
    DuplicateChannel { path: PathBuf, channel: String },
    #[error("{path}: the run has no channels besides `time`")]
    NoChannels { path: PathBuf },
    #[error("{path}, {at}: expected {expected} fields, found {found} (truncated or malformed row)")]
    FieldCount { path: PathBuf, at: Location, expected: usize, found: usize },
    #[error("{path}, {at}, column `{column}`: `{value}` is not a number")]
    NotNumeric { path: PathBuf, at: Location, column: String, value: String },
    #[error("{path}, {at}, column `{column}`: value {value} is not finite")]
    NonFinite { path: PathBuf, at: Location, column: String, value: String },
    #[error("{path}, {at}, column `{column}`: missing value (null)")]
    Null { path: PathBuf, at: Location, column: String },
    #[error(
        "{path}, {at}: time {time} s does not increase (previous {previous} s); the time axis must be strictly increasing"
    )]
    TimeNotIncreasing { path: PathBuf, at: Location, time: f64, previous: f64 },
    #[error(
        "{path}, {at}: time step {step} s is irregular (the run's median step is {median} s); the run is not evenly sampled"
    )]
    IrregularSampling { path: PathBuf, at: Location, step: f64, median: f64 },
    #[error("{path}: sample rate {found:.4} Hz differs from the expected {expected:.4} Hz by more than 1 %")]
    SampleRate { path: PathBuf, found: f64, expected: f64 },
    #[error("{path}: the run has {len} time steps, shorter than the window of {needed}")]
    TooShort { path: PathBuf, len: usize, needed: usize },
    #[error("{path}, {at}: {message}")]
    Malformed { path: PathBuf, at: Location, message: String },
    #[error("{path}, {at}: the line is longer than the limit of {limit} bytes (not a run file, or a missing line end)")]
    LineTooLong { path: PathBuf, at: Location, limit: usize },
    #[error("{path}: not a readable Parquet file: {message}")]
    Parquet { path: PathBuf, message: String },
    #[error("{path}: column `{column}` has type {dtype}, expected a numeric column")]
    ColumnType { path: PathBuf, column: String, dtype: String },
    #[error("{path}: MDF4 {block} block at offset {offset}: {message}")]
    Mdf4 { path: PathBuf, block: String, offset: u64, message: String },
    #[error("{path}: channel `{channel}` cannot be read as numbers: {reason}")]
    NotNumericChannel { path: PathBuf, channel: String, reason: String },
    #[error("{path}: cannot resample: {source}")]
    Resample { path: PathBuf, source: resample::ResampleError },
}

impl DataError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        use DataError::*;
        match self {
            Io { path, .. }
            | UnsupportedFormat { path }
            | Empty { path }
            | NoRows { path }
            | NoTimeColumn { path }
            | DuplicateColumn { path, .. }
            | MissingChannel { path, .. }
            | DuplicateChannel { path, .. }
            | NoChannels { path }
            | FieldCount { path, .. }
            | NotNumeric { path, .. }
            | NonFinite { path, .. }
            | Null { path, .. }
            | TimeNotIncreasing { path, .. }
            | IrregularSampling { path, .. }
            | SampleRate { path, .. }
            | TooShort { path, .. }
            | Malformed { path, .. }
            | LineTooLong { path, .. }
            | Parquet { path, .. }
            | ColumnType { path, .. }
            | Mdf4 { path, .. }
            | NotNumericChannel { path, .. }
            | Resample { path, .. } => path,
        }
    }
}

/// The on-disk formats [`read_run`] understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Csv,
    Parquet,
    /// ASAM MDF 4 (`.mf4`, `.mdf`).
    Mdf4,
}

impl Format {
    /// Picks the format from the file extension (case-insensitive).
    pub fn from_path(path: &Path) -> Option<Format> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "csv" | "tsv" | "txt" => Some(Format::Csv),
            "parquet" | "pq" => Some(Format::Parquet),
            "mf4" | "mdf" => Some(Format::Mdf4),
            _ => None,
        }
    }
}

/// Raw columns as read from a file, before channel selection and checks.
#[derive(Debug)]
pub(crate) struct RawTable {
    /// All column names in file order, `time` included.
    pub header: Vec<String>,
    /// Columns to extract (indices into `header`), in output order.
    pub selected: Vec<usize>,
    pub time: Vec<f64>,
    /// `[T, selected.len()]`
    pub values: Vec<f32>,
    /// 1-based file line of each data row (CSV); empty for Parquet, where rows are numbered.
    pub row_lines: Vec<u64>,
}

impl RawTable {
    /// Location of data row `i`, for messages from later checks.
    pub fn locate(&self, i: usize) -> Location {
        match self.row_lines.get(i) {
            Some(&l) => Location::Line(l),
            None => Location::Row(i as u64),
        }
    }
}

/// Decides which columns become channels, checking for duplicates and missing names.
pub(crate) fn select_columns(
    path: &Path,
    header: &[String],
    wanted: Option<&[String]>,
) -> Result<(usize, Vec<usize>), DataError> {
    let mut seen = std::collections::HashMap::new();
    for (i, name) in header.iter().enumerate() {
        if let Some(&first) = seen.get(name.as_str()) {
            return Err(DataError::DuplicateColumn {
                path: path.to_path_buf(),
                column: name.clone(),
                first: first + 1,
                second: i + 1,
            });
        }
        seen.insert(name.as_str(), i);
    }
    let time_col = *seen.get(TIME_COLUMN).ok_or_else(|| DataError::NoTimeColumn { path: path.to_path_buf() })?;
    let selected = match wanted {
        None => (0..header.len()).filter(|&i| i != time_col).collect::<Vec<_>>(),
        Some(names) => {
            let mut out = Vec::with_capacity(names.len());
            let mut asked = std::collections::HashSet::new();
            for n in names {
                if !asked.insert(n.as_str()) {
                    return Err(DataError::DuplicateChannel { path: path.to_path_buf(), channel: n.clone() });
                }
                match seen.get(n.as_str()) {
                    Some(&i) if i != time_col => out.push(i),
                    _ => {
                        let available: Vec<&str> =
                            header.iter().filter(|h| *h != TIME_COLUMN).map(String::as_str).collect();
                        return Err(DataError::MissingChannel {
                            path: path.to_path_buf(),
                            channel: n.clone(),
                            available: available.join(", "),
                        });
                    }
                }
            }
            out
        }
    };
    if selected.is_empty() {
        return Err(DataError::NoChannels { path: path.to_path_buf() });
    }
    Ok((time_col, selected))
}

/// Reads one run file (CSV, Parquet or MDF 4, by extension) and validates it against `opts`.
pub fn read_run(path: &Path, opts: &ReadOptions) -> Result<Run, DataError> {
    let wanted = opts.channels.as_deref();
    let raw = match Format::from_path(path) {
        Some(Format::Csv) => csv_io::read_csv(path, wanted, opts.resample)?,
        Some(Format::Parquet) => parquet_io::read_parquet(path, wanted)?,
        Some(Format::Mdf4) => return finish(path, opts, read_mdf4(path, opts)?),
        None => {
            return Err(DataError::UnsupportedFormat { path: path.to_path_buf() });
        }
    };
    if opts.resample {
        return finish(path, opts, resample_table(path, opts, raw)?);
    }
    check::check_time_axis(path, &raw.time, &|i| raw.locate(i), opts.sample_rate_hz)?;
    let channels = raw.selected.iter().map(|&i| raw.header[i].clone()).collect();
    finish(path, opts, Run { source: path.to_path_buf(), channels, time: raw.time, values: raw.values })
}

/// The length check every run passes last.
fn finish(path: &Path, opts: &ReadOptions, run: Run) -> Result<Run, DataError> {
    if let Some(min) = opts.min_len
        && run.time.len() < min
    {
        return Err(DataError::TooShort { path: path.to_path_buf(), len: run.time.len(), needed: min });
    }
    Ok(run)
}

fn resample_err(path: &Path) -> impl Fn(resample::ResampleError) -> DataError + '_ {
    move |source| DataError::Resample { path: path.to_path_buf(), source }
}

/// An MDF 4 run: its selected channels on one grid.
fn read_mdf4(path: &Path, opts: &ReadOptions) -> Result<Run, DataError> {
    let signals = mdf4::read_signals(path, opts.channels.as_deref())?;
    let rate = match opts.sample_rate_hz {
        Some(r) => r,
        None => signals.iter().filter_map(|(_, s, _)| estimate_sample_rate(&finite_times(s))).fold(0.0, f64::max),
    };
    if rate.is_nan() || rate <= 0.0 {
        return Err(DataError::NoRows { path: path.to_path_buf() });
    }
    let series: Vec<resample::Series<'_>> = signals
        .iter()
        .map(|(name, s, default)| resample::Series {
            name,
            time: &s.time,
            values: &s.values,
            interpolation: opts.interpolation_of(name, *default),
        })
        .collect();
    let grid =
        resample::resample(&series, rate, opts.max_gap_s.unwrap_or(DEFAULT_MAX_GAP_S)).map_err(resample_err(path))?;
    let channels = signals.into_iter().map(|(n, _, _)| n).collect();
    Ok(Run { source: path.to_path_buf(), channels, time: grid.time, values: grid.values })
}

/// Time stamps of valid samples, for the rate estimate.
fn finite_times(s: &mdf4::Samples) -> Vec<f64> {
    s.time.iter().zip(&s.values).filter(|(t, v)| !t.is_nan() && !v.is_nan()).map(|(&t, _)| t).collect()
}

/// A CSV or Parquet table onto a grid of `sample_rate_hz` (or its median rate), linear by
/// default.
fn resample_table(path: &Path, opts: &ReadOptions, raw: RawTable) -> Result<Run, DataError> {
    for (i, w) in raw.time.windows(2).enumerate() {
        if w[1] <= w[0] {
            return Err(DataError::TimeNotIncreasing {
                path: path.to_path_buf(),
                at: raw.locate(i + 1),
                time: w[1],
                previous: w[0],
            });
        }
    }
    let rate = opts.sample_rate_hz.or_else(|| estimate_sample_rate(&raw.time)).ok_or_else(|| DataError::TooShort {
        path: path.to_path_buf(),
        len: raw.time.len(),
        needed: 2,
    })?;
    let f = raw.selected.len();
    let names: Vec<String> = raw.selected.iter().map(|&i| raw.header[i].clone()).collect();
    let columns: Vec<Vec<f64>> =
        (0..f).map(|c| raw.values.iter().skip(c).step_by(f).map(|&v| v as f64).collect()).collect();
    let series: Vec<resample::Series<'_>> = names
        .iter()
        .zip(&columns)
        .map(|(name, values)| resample::Series {
            name,
            time: &raw.time,
            values,
            interpolation: opts.interpolation_of(name, Interpolation::Linear),
        })
        .collect();
    let grid =
        resample::resample(&series, rate, opts.max_gap_s.unwrap_or(DEFAULT_MAX_GAP_S)).map_err(resample_err(path))?;
    Ok(Run { source: path.to_path_buf(), channels: names, time: grid.time, values: grid.values })
}

/// Every column name of a run file (`time` included) in file order, from its header alone: the
/// data are neither read nor checked.
pub fn read_columns(path: &Path) -> Result<Vec<String>, DataError> {
    match Format::from_path(path) {
        Some(Format::Csv) => csv_io::read_header(path),
        Some(Format::Parquet) => parquet_io::read_header(path),
        Some(Format::Mdf4) => mdf4::read_header(path),
        None => Err(DataError::UnsupportedFormat { path: path.to_path_buf() }),
    }
}

/// Writes a run as CSV (`.csv`, comma), Parquet (`.parquet`) or MDF 4 (`.mf4`: one group,
/// float32 channels, a transposed-deflate DZ block), atomically. CSV values are written in the
/// shortest form that reads back to the same `f32`.
pub fn write_run(path: &Path, run: &Run) -> Result<(), DataError> {
    match Format::from_path(path) {
        Some(Format::Csv) => csv_io::write_csv(path, run),
        Some(Format::Parquet) => parquet_io::write_parquet(path, run),
        Some(Format::Mdf4) => {
            let group = mdf4::write::GroupData {
                name: "run",
                time: run.time.clone(),
                channels: run
                    .channels
                    .iter()
                    .enumerate()
                    .map(|(c, name)| mdf4::write::ChannelData { name, unit: "", comment: "", values: run.column(c) })
                    .collect(),
            };
            mdf4::write::write_file(path, &[group], mdf4::write::Compression::TransposedDeflate)
                .map_err(|source| DataError::Io { path: path.to_path_buf(), source })
        }
        None => Err(DataError::UnsupportedFormat { path: path.to_path_buf() }),
    }
}
