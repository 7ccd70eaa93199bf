//! Scoring a run while it is recorded (`checkup watch`): the verdict is ready the moment the
//! checkup run ends.
//!
//! A [`source::Source`] delivers bytes as the robot's logger writes them (a followed file, or
//! standard input); [`crate::data::CsvRows`] turns each completed line into a row with the checks
//! of the file reader; [`IncrementalScore`] does the model work step by step:
//!
//! * **stateless**: each window is evaluated once, as soon as its last step has arrived (the
//!   windows that became complete since the last read are one batch);
//! * **stateful**: the hidden state of every layer is carried from one read to the next
//!   ([`crate::model::stream::StatefulStream`]).
//!
//! An ensemble's members each do this work; the score averages theirs as `checkup score` does.
//!
//! The per-step errors (and expected errors) are kept; the run score's reduction — the top 50 % of
//! steps per channel, then the top channels — is recomputed from them whenever a score is asked
//! for, which is cheap next to the model. The final score therefore equals `checkup score` on
//! the complete file (the same model outputs, reduced the same way; tested to 1e-6 relative).
//!
//! The *running* score during the run is the same statistic over the steps scored so far: it is
//! not a prediction of the final score (a defect that shows late in the run raises it late), but
//! once it exceeds the threshold early, the operator hears it early ([`Event::Warning`]).
//!
//! A malformed line or a time stamp that does not increase ends the watch with an error naming
//! the line; what was scored before it is reported with it ([`Outcome::error`]).

pub mod source;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};

use crate::data::{CsvRows, DataError};
use crate::detector::{Detector, DetectorError};
use crate::model::infer::{self, PackedWeights};
use crate::model::precision::Arithmetic;
use crate::model::stream::StatefulStream;
use crate::score::RunScore;
use crate::statistics::RunMoments;
use crate::windows::Mode;
use source::{Chunk, Source};

/// What can stop a watch before it scores anything, or end it with an error.
#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Detector(#[from] DetectorError),
    #[error("{}: cannot read: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: no data arrived within {waited:.1} s", path.display())]
    NoData { path: PathBuf, waited: f64 },
}

/// The model work of one run, done as its steps arrive.
pub struct IncrementalScore<'d> {
    det: &'d Detector,
    f: usize,
    window: usize,
    threads: usize,
    arith: Arithmetic,
    /// Scaled rows received so far, `[T, F]`.
    x: Vec<f32>,
    /// Moments of the raw rows received so far, for the whole-run statistics.
    moments: RunMoments,
    /// First step that has a score (stateless: `W - 1`).
    first: usize,
    /// Each ensemble member's work so far.
    members: Vec<MemberWork>,
    model_time: Duration,
}

/// One ensemble member's part of an [`IncrementalScore`].
struct MemberWork {
    state: Option<StatefulStream>,
    /// Stateless: the member's weights, packed at the first window and kept (packing a large
    /// model's weights costs more than evaluating the one window a new row completes).
    packed: Option<PackedWeights>,
    /// Squared reconstruction errors of the scored steps, `[n, F]`.
    e_rec: Vec<f32>,
    /// Expected errors of the scored steps, `[n, F]` (`None` without an expected error).
    e_exp: Option<Vec<f32>>,
}

impl<'d> IncrementalScore<'d> {
    /// An empty run for `det`.
    pub fn new(det: &'d Detector) -> Self {
        let c = det.config();
        let mode = c.model.mode;
        IncrementalScore {
            det,
            f: det.channels().len(),
            window: c.model.window,
            threads: c.train.threads,
            arith: c.model.precision.resolve(),
            x: Vec::new(),
            moments: RunMoments::new(det.channels().len()),
            first: if mode == Mode::Stateless { c.model.window - 1 } else { 0 },
            members: det
                .bundle
                .members()
                .iter()
                .map(|m| MemberWork {
                    state: (mode == Mode::Stateful).then(|| StatefulStream::new(m.model)),
                    packed: None,
                    e_rec: Vec::new(),
                    e_exp: None,
                })
                .collect(),
            model_time: Duration::ZERO,
        }
    }

    /// Time steps received.
    pub fn steps(&self) -> usize {
        self.x.len() / self.f
    }

    /// Time steps that have a score so far.
    pub fn scored_steps(&self) -> usize {
        self.members[0].e_rec.len() / self.f
    }

    /// Total time spent in the model work (scaling, inference, errors, expected errors).
    pub fn model_time(&self) -> Duration {
        self.model_time
    }

    /// Appends rows `[n, F]` (physical units, the model's channel order) and scores every step
    /// that became scorable.
    pub fn push(&mut self, rows: &[f32]) -> Result<(), DetectorError> {
        if rows.is_empty() {
            return Ok(());
        }
        let t0 = Instant::now();
        let f = self.f;
        let scaled = self.det.bundle.header.scaler.transform(rows)?;
        self.moments.push(rows);
        let from = self.steps();
        self.x.extend_from_slice(&scaled);
        let t_len = self.steps();
        let next = self.scored_steps();
        if self.members[0].state.is_none() && t_len < next + self.window {
            self.model_time += t0.elapsed();
            return Ok(());
        }
        let base = self.first + next;
        for (m, work) in self.det.bundle.members().iter().zip(&mut self.members) {
            let out = match &mut work.state {
                Some(s) => s.advance(m.model, &self.x[from * f..]),
                None => {
                    // Windows start at 0..=T-W; those not yet evaluated start at `next`. A
                    // backlog (the watcher fell behind) is split over the threads even when it
                    // is smaller than the batch scorer's chunk.
                    let n_win = t_len - next - self.window + 1;
                    let threads = match self.threads {
                        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
                        n => n,
                    };
                    let chunk = n_win.div_ceil(threads).clamp(1, infer::DEFAULT_CHUNK);
                    let pw = work.packed.get_or_insert_with(|| PackedWeights::new(m.model, self.arith));
                    infer::stateless_packed(m.model, pw, &self.x[next * f..t_len * f], self.window, threads, chunk)
                }
            };
            let n = out.n_steps(f);
            work.e_rec.reserve(n * f);
            for i in 0..n {
                let xs = &self.x[(base + i) * f..(base + i + 1) * f];
                for (r, x) in out.recon[i * f..(i + 1) * f].iter().zip(xs) {
                    let d = r - x;
                    work.e_rec.push(d * d);
                }
            }
            if let Some(e) = self.det.expected_error_of(m, &out.mu)? {
                work.e_exp.get_or_insert_with(Vec::new).extend_from_slice(&e);
            }
        }
        self.model_time += t0.elapsed();
        Ok(())
    }

    /// The score of the steps scored so far (`None` before the first scored step): at the end of
    /// the run, the run's score.
    pub fn score(&self) -> Result<Option<RunScore>, DetectorError> {
        if self.scored_steps() == 0 {
            return Ok(None);
        }
        let e_rec: Vec<&[f32]> = self.members.iter().map(|m| m.e_rec.as_slice()).collect();
        let e_exp: Vec<Option<&[f32]>> = self.members.iter().map(|m| m.e_exp.as_deref()).collect();
        self.det.score_errors(&e_rec, &e_exp, Some(&self.moments)).map(Some)
    }
}

/// How a watch runs and when it ends.
#[derive(Debug, Clone)]
pub struct WatchOptions {
    /// Report progress every this many seconds of run time (the data's time column).
    pub every_s: f64,
    /// End when no new data arrived for this long (after the first data).
    pub idle: Duration,
    /// Give up when no data at all arrived within this long (the file may not exist yet).
    pub wait: Duration,
    /// End after this many data rows (a checkup run has a known length).
    pub max_steps: Option<usize>,
    /// How long one poll of the source waits for new bytes.
    pub poll: Duration,
}

impl Default for WatchOptions {
    fn default() -> Self {
        WatchOptions {
            every_s: 1.0,
            idle: Duration::from_secs(5),
            wait: Duration::from_secs(600),
            max_steps: None,
            poll: Duration::from_millis(5),
        }
    }
}

/// Why a watch ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// The input ended (end of file of a reader).
    Eof,
    /// No new data for [`WatchOptions::idle`].
    Idle,
    /// [`WatchOptions::max_steps`] rows arrived.
    Steps,
    /// The cancel flag was set (Ctrl-C).
    Interrupted,
    /// Bad input; [`Outcome::error`] says what.
    Error,
}

impl Ending {
    /// The lowercase name used in output.
    pub fn as_str(self) -> &'static str {
        match self {
            Ending::Eof => "eof",
            Ending::Idle => "idle",
            Ending::Steps => "steps",
            Ending::Interrupted => "interrupted",
            Ending::Error => "error",
        }
    }
}

/// Where a watch is: what a progress line shows.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Data rows received.
    pub steps: usize,
    /// Time stamp of the last row (the data's time column, seconds).
    pub time: Option<f64>,
    /// Steps with a score.
    pub scored_steps: usize,
    /// The score of the steps so far (`None` before the first scored step).
    pub score: Option<RunScore>,
    /// Wall time since the watch started.
    pub elapsed: Duration,
}

/// What the watcher tells its caller while the run is recorded.
#[derive(Debug, Clone, Copy)]
pub enum Event<'a> {
    /// The periodic progress report.
    Progress(&'a Snapshot),
    /// The running score exceeded the threshold for the first time (said once).
    Warning(&'a Snapshot),
}

/// The end of a watch.
#[derive(Debug)]
pub struct Outcome {
    /// Rows received, scored steps, the final (or, after an error, partial) score.
    pub last: Snapshot,
    pub ending: Ending,
    /// Bad input mid-stream (or a whole-run check that failed at the end): the score in `last`
    /// covers the rows before it.
    pub error: Option<WatchError>,
    /// Time in the model work over all rows.
    pub model_time: Duration,
    /// From the arrival of the last data to the final score.
    pub latency: Duration,
    /// SHA-256 of every byte consumed (the file's hash when it was read to its end).
    pub sha256: String,
    /// Time stamp of the first row.
    pub first_time: Option<f64>,
    /// The clock (Unix seconds) when the first data arrived.
    pub first_data_unix: Option<f64>,
    /// Whether the verdict's score is of the complete, valid run (not interrupted, no error).
    pub complete: bool,
}

/// Follows `source` with `det` until the run ends, reporting to `on_event`; stops early when
/// `cancel` is set. Errors only when nothing could be scored at all (no data arrived); bad input
/// mid-stream is reported in the [`Outcome`] together with what was scored before it.
pub fn watch(
    det: &Detector,
    source: &mut dyn Source,
    opts: &WatchOptions,
    cancel: &AtomicBool,
    on_event: &mut dyn FnMut(Event<'_>),
) -> Result<Outcome, WatchError> {
    let start = Instant::now();
    let path = source.name().to_path_buf();
    let mut rows = CsvRows::new(&path, Some(det.channels().to_vec()));
    let mut scorer = IncrementalScore::new(det);
    let mut hash = Sha256::new();
    let mut values = Vec::new();
    let mut last_data: Option<Instant> = None;
    let mut first_data_unix: Option<f64> = None;
    let mut next_report: Option<f64> = None;
    let mut warned = false;
    let threshold = det.threshold().map(|t| t.value);
    let snapshot = |scorer: &IncrementalScore<'_>, rows: &CsvRows, score: Option<RunScore>| Snapshot {
        steps: scorer.steps(),
        time: rows.time().last().copied(),
        scored_steps: scorer.scored_steps(),
        score,
        elapsed: start.elapsed(),
    };
    let fail = |scorer: &IncrementalScore<'_>,
                rows: &CsvRows,
                err: WatchError,
                hash: Sha256,
                last: Option<Instant>,
                first_data_unix: Option<f64>|
     -> Result<Outcome, WatchError> {
        let score = scorer.score()?;
        Ok(Outcome {
            last: snapshot(scorer, rows, score),
            ending: Ending::Error,
            error: Some(err),
            model_time: scorer.model_time(),
            latency: last.map(|t| t.elapsed()).unwrap_or_default(),
            sha256: hex(hash),
            first_time: rows.time().first().copied(),
            first_data_unix,
            complete: false,
        })
    };
    let ending = loop {
        if cancel.load(Ordering::Relaxed) {
            break Ending::Interrupted;
        }
        let chunk = match source.poll(opts.poll) {
            Ok(c) => c,
            Err(source) => {
                return fail(&scorer, &rows, WatchError::Io { path, source }, hash, last_data, first_data_unix);
            }
        };
        match chunk {
            Chunk::End => break Ending::Eof,
            Chunk::Nothing => match last_data {
                Some(t) if t.elapsed() >= opts.idle => break Ending::Idle,
                None if start.elapsed() >= opts.wait => {
                    return Err(WatchError::NoData { path, waited: start.elapsed().as_secs_f64() });
                }
                _ => continue,
            },
            Chunk::Data(bytes) => {
                last_data = Some(Instant::now());
                first_data_unix.get_or_insert_with(unix_now);
                values.clear();
                let left = opts.max_steps.map(|m| m.saturating_sub(scorer.steps()));
                let (used, fed) = feed_limited(&mut rows, &bytes, &mut values, left);
                // Bytes after the last wanted row are not consumed (nor hashed).
                hash.update(&bytes[..used]);
                scorer.push(&values)?;
                if let Err(e) = fed {
                    return fail(&scorer, &rows, e.into(), hash, last_data, first_data_unix);
                }
            }
        }
        let (Some(&t0), Some(&t)) = (rows.time().first(), rows.time().last()) else { continue };
        let due = *next_report.get_or_insert(t0 + opts.every_s);
        if t >= due {
            let s = snapshot(&scorer, &rows, scorer.score()?);
            on_event(Event::Progress(&s));
            // The next multiple of the interval after `t`.
            next_report = Some(t0 + opts.every_s * (((t - t0) / opts.every_s).floor() + 1.0));
            if let (Some(thr), Some(sc)) = (threshold, &s.score)
                && !warned
                && sc.s_sample > thr
            {
                warned = true;
                on_event(Event::Warning(&s));
            }
        }
        if opts.max_steps.is_some_and(|m| scorer.steps() >= m) {
            break Ending::Steps;
        }
    };
    if ending != Ending::Interrupted && ending != Ending::Steps {
        values.clear();
        let fed = rows.finish(&mut values);
        scorer.push(&values)?;
        if let Err(e) = fed {
            return fail(&scorer, &rows, e.into(), hash, last_data, first_data_unix);
        }
    }
    let mut error = None;
    if ending != Ending::Interrupted {
        let r = det.read_options();
        if let Err(e) = rows.check_complete(r.sample_rate_hz, r.min_len) {
            error = Some(WatchError::from(e));
        }
    }
    let score = scorer.score()?;
    let complete = error.is_none() && ending != Ending::Interrupted;
    Ok(Outcome {
        last: snapshot(&scorer, &rows, score),
        ending: if error.is_some() { Ending::Error } else { ending },
        error,
        model_time: scorer.model_time(),
        latency: last_data.map(|t| t.elapsed()).unwrap_or_default(),
        sha256: hex(hash),
        first_time: rows.time().first().copied(),
        first_data_unix,
        complete,
    })
}

/// Feeds `bytes` to `rows`; with `rows_left`, line by line, stopping after the line that
/// completes that many rows. Returns how many bytes were consumed and the feed's result.
fn feed_limited(
    rows: &mut CsvRows,
    bytes: &[u8],
    values: &mut Vec<f32>,
    rows_left: Option<usize>,
) -> (usize, Result<(), DataError>) {
    let Some(left) = rows_left else {
        return (bytes.len(), rows.feed(bytes, values).map(|_| ()));
    };
    let target = rows.time().len() + left;
    let mut used = 0;
    while used < bytes.len() && rows.time().len() < target {
        let end = bytes[used..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |i| used + i + 1);
        if let Err(e) = rows.feed(&bytes[used..end], values) {
            return (end, Err(e));
        }
        used = end;
    }
    (used, Ok(()))
}

fn unix_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

fn hex(h: Sha256) -> String {
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}
