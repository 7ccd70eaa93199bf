//! `--history DB --robot ID [--started DATE] [--manifest FILE]`: what `score` and `watch` need to
//! record each run in the run history.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use checkup::bundle::sha256_hex;
use checkup::detector::Detector;
use checkup::history::{self, History, RunMeta, date};
use checkup::score::RunScore;
use checkup::store::{Location, RetryPolicy};
use checkup::watch::Outcome;

#[derive(clap::Args, Debug, Clone, Default)]
pub struct HistoryArgs {
    /// Record every scored run in this run history: a SQLite file (created when missing) or a
    /// PostgreSQL database, `postgres://user@host/db` (see `checkup history`).
    #[arg(long, value_name = "DB")]
    pub history: Option<Location>,
    /// The robot the runs come from (with --history; or give it per run with --manifest).
    #[arg(long, value_name = "ID")]
    pub robot: Option<String>,
    /// Start of the run, `YYYY-MM-DD[THH:MM[:SS]][Z]` (UTC). Default: the data's first time
    /// stamp when the time column holds Unix seconds; else the file's modification time
    /// (`score`) or the clock when the first data arrived (`watch`).
    #[arg(long, value_name = "DATE")]
    pub started: Option<String>,
    /// A CSV with a `path` column (relative to the CSV's folder) and a `robot` (or `instance`)
    /// column, optionally `started`: each run's robot and start time.
    #[arg(long, value_name = "FILE")]
    pub manifest: Option<PathBuf>,
}

/// An open history and what every record shares.
pub struct Recorder {
    db: History,
    robot: Option<String>,
    started: Option<f64>,
    model: String,
    model_sha256: String,
    /// Canonical run path -> (robot, start).
    manifest: HashMap<PathBuf, (String, Option<f64>)>,
}

impl HistoryArgs {
    /// The recorder, when `--history` is given (the model file is hashed for its identity).
    pub fn open(&self, model: &Path) -> Result<Option<Recorder>> {
        let Some(path) = &self.history else {
            if self.robot.is_some() || self.started.is_some() || self.manifest.is_some() {
                bail!("--robot, --started and --manifest only apply with --history DB");
            }
            return Ok(None);
        };
        if self.robot.is_none() && self.manifest.is_none() {
            bail!("--history needs the robot: --robot ID, or --manifest FILE with a robot column");
        }
        let started = match &self.started {
            Some(s) => Some(
                date::parse_datetime(s)
                    .with_context(|| format!("--started {s:?}: expected YYYY-MM-DD[THH:MM[:SS]][Z]"))?,
            ),
            None => None,
        };
        let bytes = std::fs::read(model).with_context(|| format!("{}: cannot read the model", model.display()))?;
        let manifest = match &self.manifest {
            Some(m) => read_manifest(m)?,
            None => HashMap::new(),
        };
        Ok(Some(Recorder {
            db: History::open_at(path, RetryPolicy::default())?,
            robot: self.robot.clone(),
            started,
            model: model.display().to_string(),
            model_sha256: sha256_hex(&bytes),
            manifest,
        }))
    }
}

fn read_manifest(path: &Path) -> Result<HashMap<PathBuf, (String, Option<f64>)>> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .with_context(|| format!("{}: cannot read the manifest", path.display()))?;
    let header = rdr.headers().with_context(|| format!("{}: no header", path.display()))?.clone();
    let col = |n: &str| header.iter().position(|h| h == n);
    let p = col("path").with_context(|| format!("{}: no `path` column", path.display()))?;
    let r = col("robot")
        .or_else(|| col("instance"))
        .with_context(|| format!("{}: no `robot` or `instance` column", path.display()))?;
    let s = col("started");
    let mut out = HashMap::new();
    for (i, rec) in rdr.records().enumerate() {
        let line = i + 2;
        let rec = rec.with_context(|| format!("{}, line {line}", path.display()))?;
        let file = dir.join(rec.get(p).unwrap_or_default());
        let robot = rec.get(r).unwrap_or_default().to_string();
        if robot.is_empty() {
            bail!("{}, line {line}: empty robot", path.display());
        }
        let started = match s.and_then(|s| rec.get(s)).filter(|v| !v.is_empty()) {
            Some(v) => Some(date::parse_datetime(v).with_context(|| {
                format!("{}, line {line}: started {v:?} is not YYYY-MM-DD[THH:MM[:SS]][Z]", path.display())
            })?),
            None => None,
        };
        out.insert(std::fs::canonicalize(&file).unwrap_or(file), (robot, started));
    }
    Ok(out)
}

fn mtime(path: &Path) -> Option<f64> {
    let m = std::fs::metadata(path).ok()?.modified().ok()?;
    m.duration_since(std::time::UNIX_EPOCH).ok().map(|d| d.as_secs_f64())
}

impl Recorder {
    /// The robot and manifest start of a run file.
    fn robot_of(&self, file: &Path) -> Result<(String, Option<f64>)> {
        let key = std::fs::canonicalize(file).unwrap_or_else(|_| file.to_path_buf());
        if let Some((robot, started)) = self.manifest.get(&key) {
            return Ok((self.robot.clone().unwrap_or_else(|| robot.clone()), self.started.or(*started)));
        }
        match &self.robot {
            Some(r) => Ok((r.clone(), self.started)),
            None => bail!("{}: not in the --manifest, and no --robot given", file.display()),
        }
    }

    fn save(&mut self, det: &Detector, score: &RunScore, steps: usize, meta: RunMeta) -> Result<String> {
        let rec = history::record_of(det, score, steps, meta);
        let r = self.db.record(&rec)?;
        let db = self.db.location();
        Ok(if r.new {
            format!("recorded as run {} of robot {} in {db}", r.id, rec.robot)
        } else {
            format!("already recorded as run {} of robot {} in {db} (updated)", r.id, rec.robot)
        })
    }

    /// Records a run scored by `checkup score`.
    pub fn record_score(
        &mut self,
        det: &Detector,
        file: &Path,
        first_time: Option<f64>,
        score: &RunScore,
        steps: usize,
    ) -> Result<String> {
        let (robot, started) = self.robot_of(file)?;
        let bytes = std::fs::read(file).with_context(|| format!("{}: cannot read", file.display()))?;
        let (started_unix, start_source) = history::start_time(started, first_time, mtime(file));
        let meta = RunMeta {
            robot,
            started_unix,
            start_source,
            file: file.display().to_string(),
            file_sha256: sha256_hex(&bytes),
            model: self.model.clone(),
            model_sha256: self.model_sha256.clone(),
            recorded_by: "score".into(),
        };
        self.save(det, score, steps, meta)
    }

    /// Records a run scored by `checkup watch` (the bytes it consumed are the file's identity).
    pub fn record_watch(
        &mut self,
        det: &Detector,
        input: &Path,
        stdin: bool,
        out: &Outcome,
        score: &RunScore,
    ) -> Result<String> {
        let (robot, started) = if stdin {
            (self.robot.clone().context("--robot is needed to record standard input")?, self.started)
        } else {
            self.robot_of(input)?
        };
        let (mut started_unix, start_source) = history::start_time(started, out.first_time, None);
        if start_source == history::StartSource::Clock
            && let Some(t) = out.first_data_unix
        {
            started_unix = t;
        }
        let meta = RunMeta {
            robot,
            started_unix,
            start_source,
            file: input.display().to_string(),
            file_sha256: out.sha256.clone(),
            model: self.model.clone(),
            model_sha256: self.model_sha256.clone(),
            recorded_by: "watch".into(),
        };
        self.save(det, score, out.last.scored_steps, meta)
    }
}
