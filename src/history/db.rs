//! The run history's storage: one SQLite file (e.g. `fleet.db`).
//!
//! * **Schema**: table `runs` (one row per scored run: robot, start time, file and its SHA-256,
//!   model and its SHA-256, score, threshold, verdict, top channels, how it was recorded) and
//!   `channel_scores` (every channel's `s_f` and calibrated evidence `z_f` of a run). The version
//!   is SQLite's `user_version`; [`History::open`] applies the migrations a file lacks, each in
//!   one transaction, and refuses a file of a newer version.
//! * **Durability and concurrency**: WAL journal (readers never block the writer), every record
//!   is one `BEGIN IMMEDIATE` transaction (the run and all its channel rows, or nothing), a busy
//!   timeout for concurrent writers. A writer killed at any point leaves every committed run and
//!   no partial one (tested with `kill -9`).
//! * **Idempotent**: a run is identified by (robot, file SHA-256, model SHA-256); recording it
//!   again updates that row instead of adding one.

use std::path::{Path, PathBuf};
use std::time::Duration;

use rusqlite::{Connection, OptionalExtension, TransactionBehavior, params};

/// The newest schema version this checkup writes (SQLite `user_version`).
pub const SCHEMA_VERSION: i64 = 1;

/// Migration `k` brings a file from version `k` to `k + 1`.
const MIGRATIONS: &[&str] = &["
CREATE TABLE runs (
    id INTEGER PRIMARY KEY,
    robot TEXT NOT NULL,
    started_unix REAL NOT NULL,
    start_source TEXT NOT NULL,
    file TEXT NOT NULL,
    file_sha256 TEXT NOT NULL,
    model TEXT NOT NULL,
    model_sha256 TEXT NOT NULL,
    score REAL NOT NULL,
    threshold REAL,
    anomalous INTEGER,
    calibrated INTEGER NOT NULL,
    scored_steps INTEGER NOT NULL,
    top_channels TEXT NOT NULL,
    recorded_by TEXT NOT NULL,
    recorded_unix REAL NOT NULL,
    UNIQUE (robot, file_sha256, model_sha256)
);
CREATE INDEX runs_robot_started ON runs (robot, started_unix);
CREATE TABLE channel_scores (
    run_id INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    channel TEXT NOT NULL,
    subsystem TEXT NOT NULL,
    s_f REAL NOT NULL,
    z_f REAL,
    PRIMARY KEY (run_id, channel)
);
"];

/// Errors of the history file; each names it.
#[derive(Debug, thiserror::Error)]
pub enum HistoryError {
    #[error("history {}: {source}", path.display())]
    Sqlite {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("history {}: schema version {found} is newer than this checkup's ({known}); use a newer checkup", path.display())]
    NewerSchema { path: PathBuf, found: i64, known: i64 },
    #[error("history {}: run {id}: {what}", path.display())]
    Corrupt { path: PathBuf, id: i64, what: String },
    #[error("{0}")]
    Invalid(String),
}

trait At<T> {
    fn at(self, path: &Path) -> Result<T, HistoryError>;
}

impl<T> At<T> for rusqlite::Result<T> {
    fn at(self, path: &Path) -> Result<T, HistoryError> {
        self.map_err(|source| HistoryError::Sqlite { path: path.to_path_buf(), source })
    }
}

/// One channel of a recorded run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChannelRecord {
    pub channel: String,
    pub subsystem: String,
    pub s_f: f64,
    /// Calibrated evidence (absent when the score was not calibrated).
    pub z_f: Option<f64>,
}

/// Where a run's start time came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum StartSource {
    /// `--started`.
    Flag,
    /// The data: the first time stamp, when the time column holds Unix seconds.
    Data,
    /// The run file's modification time.
    File,
    /// The clock when the first data arrived (`watch` of standard input).
    Clock,
}

impl StartSource {
    pub fn as_str(self) -> &'static str {
        match self {
            StartSource::Flag => "flag",
            StartSource::Data => "data",
            StartSource::File => "file",
            StartSource::Clock => "clock",
        }
    }
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "flag" => StartSource::Flag,
            "data" => StartSource::Data,
            "file" => StartSource::File,
            "clock" => StartSource::Clock,
            _ => return None,
        })
    }
}

/// One scored run, as recorded.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunRecord {
    pub robot: String,
    /// Start of the run, Unix seconds (UTC).
    pub started_unix: f64,
    pub start_source: StartSource,
    pub file: String,
    pub file_sha256: String,
    pub model: String,
    pub model_sha256: String,
    pub score: f64,
    pub threshold: Option<f64>,
    pub anomalous: Option<bool>,
    pub calibrated: bool,
    pub scored_steps: usize,
    /// Names of the channels that make up the score, highest first.
    pub top_channels: Vec<String>,
    /// Every channel, in the model's order.
    pub channels: Vec<ChannelRecord>,
    /// `score` or `watch`.
    pub recorded_by: String,
}

/// A run read back from the history.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StoredRun {
    pub id: i64,
    #[serde(flatten)]
    pub run: RunRecord,
    pub recorded_unix: f64,
}

/// What [`History::record`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recorded {
    pub id: i64,
    /// False when the run was already recorded (its row was updated in place).
    pub new: bool,
}

/// An open history file.
#[derive(Debug)]
pub struct History {
    conn: Connection,
    path: PathBuf,
}

impl History {
    /// Opens (creating it when missing) and migrates the history at `path`.
    pub fn open(path: &Path) -> Result<History, HistoryError> {
        let conn = Connection::open(path).at(path)?;
        conn.busy_timeout(Duration::from_secs(30)).at(path)?;
        let mode: String = conn.pragma_update_and_check(None, "journal_mode", "wal", |r| r.get(0)).at(path)?;
        if !mode.eq_ignore_ascii_case("wal") {
            tracing::warn!("history {}: journal mode {mode}, not WAL", path.display());
        }
        conn.pragma_update(None, "synchronous", "NORMAL").at(path)?;
        conn.pragma_update(None, "foreign_keys", true).at(path)?;
        let mut h = History { conn, path: path.to_path_buf() };
        h.migrate()?;
        Ok(h)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn migrate(&mut self) -> Result<(), HistoryError> {
        let path = self.path.clone();
        let tx = self.conn.transaction_with_behavior(TransactionBehavior::Immediate).at(&path)?;
        let version: i64 = tx.query_row("PRAGMA user_version", [], |r| r.get(0)).at(&path)?;
        if version > SCHEMA_VERSION {
            return Err(HistoryError::NewerSchema { path, found: version, known: SCHEMA_VERSION });
        }
        for (k, sql) in MIGRATIONS.iter().enumerate().skip(version.max(0) as usize) {
            tx.execute_batch(sql).at(&path)?;
            tx.pragma_update(None, "user_version", k as i64 + 1).at(&path)?;
        }
        tx.commit().at(&path)
    }

    /// Records one run (with all its channels) in one transaction; the same run (robot, file
    /// hash, model hash) again updates its row.
    pub fn record(&mut self, r: &RunRecord) -> Result<Recorded, HistoryError> {
        if r.robot.is_empty() {
            return Err(HistoryError::Invalid("a run's robot id must not be empty".into()));
        }
        let path = self.path.clone();
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64());
        let tx = self.conn.transaction_with_behavior(TransactionBehavior::Immediate).at(&path)?;
        let existing: Option<i64> = tx
            .query_row(
                "SELECT id FROM runs WHERE robot = ?1 AND file_sha256 = ?2 AND model_sha256 = ?3",
                params![r.robot, r.file_sha256, r.model_sha256],
                |row| row.get(0),
            )
            .optional()
            .at(&path)?;
        let top = serde_json::to_string(&r.top_channels).unwrap_or_else(|_| "[]".into());
        let values = params![
            r.robot,
            r.started_unix,
            r.start_source.as_str(),
            r.file,
            r.file_sha256,
            r.model,
            r.model_sha256,
            r.score,
            r.threshold,
            r.anomalous,
            r.calibrated,
            r.scored_steps as i64,
            top,
            r.recorded_by,
            now
        ];
        let id = match existing {
            Some(id) => {
                tx.execute(
                    "UPDATE runs SET robot = ?1, started_unix = ?2, start_source = ?3, file = ?4, file_sha256 = ?5,
                     model = ?6, model_sha256 = ?7, score = ?8, threshold = ?9, anomalous = ?10, calibrated = ?11,
                     scored_steps = ?12, top_channels = ?13, recorded_by = ?14, recorded_unix = ?15 WHERE id = ?16",
                    rusqlite::params_from_iter(
                        values.iter().copied().chain(std::iter::once(&id as &dyn rusqlite::ToSql)),
                    ),
                )
                .at(&path)?;
                tx.execute("DELETE FROM channel_scores WHERE run_id = ?1", [id]).at(&path)?;
                id
            }
            None => {
                tx.execute(
                    "INSERT INTO runs (robot, started_unix, start_source, file, file_sha256, model, model_sha256,
                     score, threshold, anomalous, calibrated, scored_steps, top_channels, recorded_by, recorded_unix)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)",
                    values,
                )
                .at(&path)?;
                tx.last_insert_rowid()
            }
        };
        {
            let mut ins = tx
                .prepare(
                    "INSERT INTO channel_scores (run_id, channel, subsystem, s_f, z_f) VALUES (?1, ?2, ?3, ?4, ?5)",
                )
                .at(&path)?;
            for c in &r.channels {
                ins.execute(params![id, c.channel, c.subsystem, c.s_f, c.z_f]).at(&path)?;
            }
        }
        tx.commit().at(&path)?;
        Ok(Recorded { id, new: existing.is_none() })
    }

    /// The recorded runs, oldest first (by start time), optionally of one robot and from a time on.
    pub fn runs(&self, robot: Option<&str>, since_unix: Option<f64>) -> Result<Vec<StoredRun>, HistoryError> {
        let path = &self.path;
        let mut stmt = self
            .conn
            .prepare(
                "SELECT id, robot, started_unix, start_source, file, file_sha256, model, model_sha256, score,
                 threshold, anomalous, calibrated, scored_steps, top_channels, recorded_by, recorded_unix
                 FROM runs WHERE (?1 IS NULL OR robot = ?1) AND (?2 IS NULL OR started_unix >= ?2)
                 ORDER BY robot, started_unix, id",
            )
            .at(path)?;
        let rows = stmt
            .query_map(params![robot, since_unix], |row| {
                Ok((
                    row.get::<_, i64>(0)?,
                    RunRecord {
                        robot: row.get(1)?,
                        started_unix: row.get(2)?,
                        start_source: StartSource::Flag,
                        file: row.get(4)?,
                        file_sha256: row.get(5)?,
                        model: row.get(6)?,
                        model_sha256: row.get(7)?,
                        score: row.get(8)?,
                        threshold: row.get(9)?,
                        anomalous: row.get(10)?,
                        calibrated: row.get(11)?,
                        scored_steps: row.get::<_, i64>(12)? as usize,
                        top_channels: Vec::new(),
                        channels: Vec::new(),
                        recorded_by: row.get(14)?,
                    },
                    row.get::<_, String>(3)?,
                    row.get::<_, String>(13)?,
                    row.get::<_, f64>(15)?,
                ))
            })
            .at(path)?
            .collect::<rusqlite::Result<Vec<_>>>()
            .at(path)?;
        let mut chan = self
            .conn
            .prepare("SELECT channel, subsystem, s_f, z_f FROM channel_scores WHERE run_id = ?1 ORDER BY rowid")
            .at(path)?;
        let mut out = Vec::with_capacity(rows.len());
        for (id, mut run, source, top, recorded_unix) in rows {
            let corrupt = |what: String| HistoryError::Corrupt { path: path.clone(), id, what };
            run.start_source =
                StartSource::parse(&source).ok_or_else(|| corrupt(format!("start source {source:?}")))?;
            run.top_channels = serde_json::from_str(&top).map_err(|e| corrupt(format!("top channels {top:?}: {e}")))?;
            run.channels = chan
                .query_map([id], |r| {
                    Ok(ChannelRecord { channel: r.get(0)?, subsystem: r.get(1)?, s_f: r.get(2)?, z_f: r.get(3)? })
                })
                .at(path)?
                .collect::<rusqlite::Result<Vec<_>>>()
                .at(path)?;
            out.push(StoredRun { id, run, recorded_unix });
        }
        Ok(out)
    }

    /// `PRAGMA integrity_check`: `"ok"` for a sound file.
    pub fn integrity_check(&self) -> Result<String, HistoryError> {
        self.conn.query_row("PRAGMA integrity_check", [], |r| r.get(0)).at(&self.path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn record(robot: &str, file_hash: &str, score: f64, started: f64) -> RunRecord {
        RunRecord {
            robot: robot.into(),
            started_unix: started,
            start_source: StartSource::Data,
            file: format!("{file_hash}.csv"),
            file_sha256: file_hash.into(),
            model: "m.checkup".into(),
            model_sha256: "abc".into(),
            score,
            threshold: Some(2.0),
            anomalous: Some(score > 2.0),
            calibrated: true,
            scored_steps: 100,
            top_channels: vec!["b".into(), "a".into()],
            channels: vec![
                ChannelRecord { channel: "a".into(), subsystem: "x".into(), s_f: 0.5, z_f: Some(1.0) },
                ChannelRecord { channel: "b".into(), subsystem: "".into(), s_f: 0.7, z_f: Some(1.5) },
            ],
            recorded_by: "score".into(),
        }
    }

    #[test]
    fn records_reads_back_and_is_idempotent() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.db");
        let mut h = History::open(&p).unwrap();
        let a = h.record(&record("r1", "f1", 1.0, 100.0)).unwrap();
        assert!(a.new);
        h.record(&record("r1", "f2", 3.0, 50.0)).unwrap();
        h.record(&record("r2", "f1", 1.5, 10.0)).unwrap();
        let again = h.record(&record("r1", "f1", 1.25, 100.0)).unwrap();
        assert_eq!(again, Recorded { id: a.id, new: false });
        let runs = h.runs(Some("r1"), None).unwrap();
        assert_eq!(runs.len(), 2, "re-recording did not add a row");
        assert_eq!(runs[0].run.file_sha256, "f2", "ordered by start time");
        assert_eq!(runs[1].run.score, 1.25, "updated in place");
        assert_eq!(runs[1].run.channels, record("r1", "f1", 1.25, 100.0).channels);
        assert_eq!(runs[1].run.top_channels, vec!["b", "a"]);
        assert_eq!(h.runs(None, Some(60.0)).unwrap().len(), 1, "only r1/f1 starts at or after 60");
        drop(h);
        // Reopening a current file migrates nothing and keeps everything.
        let h = History::open(&p).unwrap();
        assert_eq!(h.runs(None, None).unwrap().len(), 3);
        assert_eq!(h.integrity_check().unwrap(), "ok");
        let v: i64 = h.conn.query_row("PRAGMA user_version", [], |r| r.get(0)).unwrap();
        assert_eq!(v, SCHEMA_VERSION);
        let mode: String = h.conn.query_row("PRAGMA journal_mode", [], |r| r.get(0)).unwrap();
        assert_eq!(mode, "wal");
    }

    #[test]
    fn refuses_a_newer_schema_and_an_empty_robot() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.db");
        let mut h = History::open(&p).unwrap();
        assert!(matches!(h.record(&record("", "f", 1.0, 0.0)), Err(HistoryError::Invalid(_))));
        h.conn.pragma_update(None, "user_version", 99).unwrap();
        drop(h);
        let e = History::open(&p).unwrap_err();
        assert!(matches!(e, HistoryError::NewerSchema { found: 99, .. }), "{e}");
    }
}
