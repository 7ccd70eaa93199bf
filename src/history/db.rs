//! The run history's storage: a SQLite file (e.g. `fleet.db`) or a PostgreSQL database
//! (`postgres://user@host/db`), for many robots' laptops writing to one place; see
//! [`crate::store`].
//!
//! * **Schema**: table `runs` (one row per scored run: robot, start time, file and its SHA-256,
//!   model and its SHA-256, score, threshold, verdict, top channels, how it was recorded) and
//!   `channel_scores` (every channel's `s_f` and calibrated evidence `z_f` of a run). The version
//!   is SQLite's `user_version` (PostgreSQL: key `history_schema_version` of `checkup_meta`);
//!   [`History::open_at`] applies the migrations a store lacks in one transaction, and refuses
//!   a store of a newer version.
//! * **Durability and concurrency**: every record is one write transaction (the run and all its
//!   channel rows, or nothing). SQLite: WAL journal (readers never block the writer),
//!   `BEGIN IMMEDIATE`, a busy timeout for concurrent writers; a writer killed at any point
//!   leaves every committed run and no partial one (tested with `kill -9`). PostgreSQL: writers
//!   serialise on an advisory lock, and a lost connection is retried with back-off.
//! * **Idempotent**: a run is identified by (robot, file SHA-256, model SHA-256); recording it
//!   again updates that row instead of adding one.

use std::cell::RefCell;
use std::path::Path;
use std::time::Duration;

use crate::store::{self, DbError, Dialect, Location, Mode, RetryPolicy, Schema, SchemaError, Store, Tx, Val, vals};

/// The newest schema version this checkup writes.
pub const SCHEMA_VERSION: i64 = 1;

/// Advisory lock `(HISTORY_LOCK, 1)` serialises history writers (PostgreSQL).
const HISTORY_LOCK: i32 = 0x636b_6869; // "ckhi"

static HISTORY_SCHEMA: Schema = Schema {
    sqlite_key: None,
    postgres_key: "history_schema_version",
    lock: (HISTORY_LOCK, 0),
    sqlite: &["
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
"],
    // `seq` keeps the channels in the model's order (SQLite uses its rowid).
    postgres: &["
CREATE TABLE runs (
    id BIGSERIAL PRIMARY KEY,
    robot TEXT NOT NULL,
    started_unix DOUBLE PRECISION NOT NULL,
    start_source TEXT NOT NULL,
    file TEXT NOT NULL,
    file_sha256 TEXT NOT NULL,
    model TEXT NOT NULL,
    model_sha256 TEXT NOT NULL,
    score DOUBLE PRECISION NOT NULL,
    threshold DOUBLE PRECISION,
    anomalous BOOLEAN,
    calibrated BOOLEAN NOT NULL,
    scored_steps BIGINT NOT NULL,
    top_channels TEXT NOT NULL,
    recorded_by TEXT NOT NULL,
    recorded_unix DOUBLE PRECISION NOT NULL,
    UNIQUE (robot, file_sha256, model_sha256)
);
CREATE INDEX runs_robot_started ON runs (robot, started_unix);
CREATE TABLE channel_scores (
    seq BIGSERIAL,
    run_id BIGINT NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    channel TEXT NOT NULL,
    subsystem TEXT NOT NULL,
    s_f DOUBLE PRECISION NOT NULL,
    z_f DOUBLE PRECISION,
    PRIMARY KEY (run_id, channel)
);
"],
};

/// Errors of the history; each names its file or server.
#[derive(Debug, thiserror::Error)]
pub enum HistoryError {
    #[error("history {at}: {source}")]
    Db {
        at: String,
        #[source]
        source: DbError,
    },
    #[error("history {at}: schema version {found} is newer than this checkup's ({known}); use a newer checkup")]
    NewerSchema { at: String, found: String, known: usize },
    #[error("history {at}: run {id}: {what}")]
    Corrupt { at: String, id: i64, what: String },
    #[error("{0}")]
    Invalid(String),
}

/// A store error inside a transaction, before the location is attached.
enum TxError {
    Db(DbError),
    History(HistoryError),
}

impl From<DbError> for TxError {
    fn from(e: DbError) -> Self {
        TxError::Db(e)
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

/// An open history.
pub struct History {
    store: RefCell<Box<dyn Store>>,
    location: Location,
    at: String,
}

impl std::fmt::Debug for History {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("History").field("location", &self.at).finish_non_exhaustive()
    }
}

/// How long a writer waits for another's lock on a SQLite history.
const BUSY_TIMEOUT: Duration = Duration::from_secs(30);

impl History {
    /// Opens (creating it when missing) and migrates the history file at `path`.
    pub fn open(path: &Path) -> Result<History, HistoryError> {
        History::open_at(&Location::from(path), RetryPolicy::default())
    }

    /// Opens and migrates the history at `location` (a SQLite file, created when missing, or
    /// a PostgreSQL database, connected to once: a server that is down is an error now; later
    /// lost connections are retried per `retry`).
    pub fn open_at(location: &Location, retry: RetryPolicy) -> Result<History, HistoryError> {
        let at = location.to_string();
        if location.study_name().is_some() {
            return Err(HistoryError::Invalid(format!("history {at}: ?study= names a tuning study, not a history")));
        }
        let db = |source| HistoryError::Db { at: at.clone(), source };
        let store = store::open(location, BUSY_TIMEOUT, retry).map_err(db)?;
        if let Some(conn) = store.sqlite_connection() {
            // Switching a fresh file to WAL needs its exclusive lock, and SQLite answers BUSY at
            // once, without the busy handler (a deadlock guard), while another writer opening
            // the same new file holds its shared lock: retry for as long as the busy timeout.
            let started = std::time::Instant::now();
            let mode: String = loop {
                match conn.pragma_update_and_check(None, "journal_mode", "wal", |r| r.get(0)) {
                    Err(rusqlite::Error::SqliteFailure(e, _))
                        if e.code == rusqlite::ErrorCode::DatabaseBusy && started.elapsed() < BUSY_TIMEOUT =>
                    {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                    r => break r.map_err(|e| db(e.into()))?,
                }
            };
            if !mode.eq_ignore_ascii_case("wal") {
                tracing::warn!("history {at}: journal mode {mode}, not WAL");
            }
            conn.pragma_update(None, "synchronous", "NORMAL").map_err(|e| db(e.into()))?;
        }
        let h = History { store: RefCell::new(store), location: location.clone(), at };
        h.transaction(Mode::Write, |h, tx| {
            HISTORY_SCHEMA.migrate(tx).map_err(|e| match e {
                SchemaError::Db(e) => TxError::Db(e),
                SchemaError::Newer { found, known } => {
                    TxError::History(HistoryError::NewerSchema { at: h.at.clone(), found, known })
                }
            })
        })?;
        Ok(h)
    }

    fn transaction<T>(
        &self,
        mode: Mode,
        mut f: impl FnMut(&History, &mut dyn Tx) -> Result<T, TxError>,
    ) -> Result<T, HistoryError> {
        let mut store = self.store.borrow_mut();
        store::transaction(&mut **store, mode, |tx| f(self, tx)).map_err(|e| match e {
            TxError::Db(source) => HistoryError::Db { at: self.at.clone(), source },
            TxError::History(e) => e,
        })
    }

    /// Where the history is.
    pub fn location(&self) -> &Location {
        &self.location
    }

    /// Records one run (with all its channels) in one transaction; the same run (robot, file
    /// hash, model hash) again updates its row.
    pub fn record(&mut self, r: &RunRecord) -> Result<Recorded, HistoryError> {
        if r.robot.is_empty() {
            return Err(HistoryError::Invalid("a run's robot id must not be empty".into()));
        }
        let top = serde_json::to_string(&r.top_channels).unwrap_or_else(|_| "[]".into());
        self.transaction(Mode::Write, |_, tx| {
            tx.lock(HISTORY_LOCK, 1)?;
            let now = store::now_unix();
            let existing = tx
                .query_opt(
                    "SELECT id FROM runs WHERE robot = ?1 AND file_sha256 = ?2 AND model_sha256 = ?3",
                    &vals![&r.robot, &r.file_sha256, &r.model_sha256],
                )?
                .map(|row| row.i64(0))
                .transpose()?;
            let mut values: Vec<Val> = vals![
                &r.robot,
                r.started_unix,
                r.start_source.as_str(),
                &r.file,
                &r.file_sha256,
                &r.model,
                &r.model_sha256,
                r.score,
                r.threshold,
                r.anomalous,
                r.calibrated,
                r.scored_steps as i64,
                &top,
                &r.recorded_by,
                now
            ]
            .into();
            let id = match existing {
                Some(id) => {
                    values.push(Val::Int(id));
                    tx.exec(
                        "UPDATE runs SET robot = ?1, started_unix = ?2, start_source = ?3, file = ?4, file_sha256 = ?5,
                         model = ?6, model_sha256 = ?7, score = ?8, threshold = ?9, anomalous = ?10, calibrated = ?11,
                         scored_steps = ?12, top_channels = ?13, recorded_by = ?14, recorded_unix = ?15 WHERE id = ?16",
                        &values,
                    )?;
                    tx.exec("DELETE FROM channel_scores WHERE run_id = ?1", &vals![id])?;
                    id
                }
                None => tx
                    .query_one(
                        "INSERT INTO runs (robot, started_unix, start_source, file, file_sha256, model, model_sha256,
                         score, threshold, anomalous, calibrated, scored_steps, top_channels, recorded_by, recorded_unix)
                         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15) RETURNING id",
                        &values,
                    )?
                    .i64(0)?,
            };
            for c in &r.channels {
                tx.exec(
                    "INSERT INTO channel_scores (run_id, channel, subsystem, s_f, z_f) VALUES (?1, ?2, ?3, ?4, ?5)",
                    &vals![id, &c.channel, &c.subsystem, c.s_f, c.z_f],
                )?;
            }
            Ok(Recorded { id, new: existing.is_none() })
        })
    }

    /// The recorded runs, oldest first (by start time), optionally of one robot and from a time on.
    pub fn runs(&self, robot: Option<&str>, since_unix: Option<f64>) -> Result<Vec<StoredRun>, HistoryError> {
        self.transaction(Mode::Read, |h, tx| {
            let mut sql = "SELECT id, robot, started_unix, start_source, file, file_sha256, model, model_sha256, score,
                 threshold, anomalous, calibrated, scored_steps, top_channels, recorded_by, recorded_unix
                 FROM runs WHERE TRUE"
                .to_owned();
            let mut args = Vec::new();
            if let Some(robot) = robot {
                args.push(Val::from(robot));
                sql.push_str(&format!(" AND robot = ?{}", args.len()));
            }
            if let Some(since) = since_unix {
                args.push(Val::Real(since));
                sql.push_str(&format!(" AND started_unix >= ?{}", args.len()));
            }
            sql.push_str(" ORDER BY robot, started_unix, id");
            let rows = tx.query(&sql, &args)?;
            let order = match tx.dialect() {
                Dialect::Sqlite => "rowid",
                Dialect::Postgres => "seq",
            };
            let chan_sql =
                format!("SELECT channel, subsystem, s_f, z_f FROM channel_scores WHERE run_id = ?1 ORDER BY {order}");
            let mut out = Vec::with_capacity(rows.len());
            for row in rows {
                let id = row.i64(0)?;
                let corrupt = |what: String| TxError::History(HistoryError::Corrupt { at: h.at.clone(), id, what });
                let source = row.text(3)?;
                let top = row.text(13)?;
                let channels = tx
                    .query(&chan_sql, &vals![id])?
                    .into_iter()
                    .map(|c| {
                        Ok(ChannelRecord {
                            channel: c.text(0)?,
                            subsystem: c.text(1)?,
                            s_f: c.f64(2)?,
                            z_f: c.opt_f64(3)?,
                        })
                    })
                    .collect::<Result<Vec<_>, DbError>>()?;
                let run = RunRecord {
                    robot: row.text(1)?,
                    started_unix: row.f64(2)?,
                    start_source: StartSource::parse(&source)
                        .ok_or_else(|| corrupt(format!("start source {source:?}")))?,
                    file: row.text(4)?,
                    file_sha256: row.text(5)?,
                    model: row.text(6)?,
                    model_sha256: row.text(7)?,
                    score: row.f64(8)?,
                    threshold: row.opt_f64(9)?,
                    anomalous: row.opt_bool(10)?,
                    calibrated: row.bool(11)?,
                    scored_steps: row.i64(12)? as usize,
                    top_channels: serde_json::from_str(&top)
                        .map_err(|e| corrupt(format!("top channels {top:?}: {e}")))?,
                    channels,
                    recorded_by: row.text(14)?,
                };
                out.push(StoredRun { id, run, recorded_unix: row.f64(15)? });
            }
            Ok(out)
        })
    }

    /// A check of the store's consistency: `"ok"` for a sound one. SQLite: `PRAGMA
    /// integrity_check`; PostgreSQL (which checks its own pages and keys): every run's top
    /// channels are a JSON list of names.
    pub fn integrity_check(&self) -> Result<String, HistoryError> {
        self.transaction(Mode::Read, |_, tx| {
            Ok(match tx.dialect() {
                Dialect::Sqlite => tx.query_one("PRAGMA integrity_check", &[])?.text(0)?,
                Dialect::Postgres => {
                    let mut bad = Vec::new();
                    for r in tx.query("SELECT id, top_channels FROM runs ORDER BY id", &[])? {
                        if serde_json::from_str::<Vec<String>>(&r.text(1)?).is_err() {
                            bad.push(r.i64(0)?);
                        }
                    }
                    if bad.is_empty() {
                        "ok".to_owned()
                    } else {
                        format!("runs {bad:?}: top channels are not a JSON list")
                    }
                }
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::testing::{Backend, on_both_backends, store};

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

    fn sql(h: &History, q: &str) -> String {
        h.transaction(Mode::Write, |_, tx| {
            let rows = tx.query(q, &[])?;
            Ok(rows.first().map(|r| format!("{:?}", r.val(0).unwrap())).unwrap_or_default())
        })
        .unwrap()
    }

    fn records_reads_back_and_is_idempotent(b: Backend) {
        let Some(st) = store(b, "records_reads_back_and_is_idempotent") else { return };
        let p = &st.location;
        let mut h = History::open_at(p, RetryPolicy::default()).unwrap();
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
        assert_eq!(runs[1].run.anomalous, Some(false));
        assert_eq!(h.runs(None, Some(60.0)).unwrap().len(), 1, "only r1/f1 starts at or after 60");
        drop(h);
        // Reopening a current store migrates nothing and keeps everything.
        let h = History::open_at(p, RetryPolicy::default()).unwrap();
        assert_eq!(h.runs(None, None).unwrap().len(), 3);
        assert_eq!(h.integrity_check().unwrap(), "ok");
        if b == Backend::Sqlite {
            assert_eq!(sql(&h, "PRAGMA user_version"), format!("Int({SCHEMA_VERSION})"));
            assert_eq!(sql(&h, "PRAGMA journal_mode"), "Text(\"wal\")");
        } else {
            let v = sql(&h, "SELECT value FROM checkup_meta WHERE key = 'history_schema_version'");
            assert_eq!(v, format!("Text(\"{SCHEMA_VERSION}\")"));
        }
    }

    fn refuses_a_newer_schema_and_an_empty_robot(b: Backend) {
        let Some(st) = store(b, "refuses_a_newer_schema_and_an_empty_robot") else { return };
        let p = &st.location;
        let mut h = History::open_at(p, RetryPolicy::default()).unwrap();
        assert!(matches!(h.record(&record("", "f", 1.0, 0.0)), Err(HistoryError::Invalid(_))));
        match b {
            Backend::Sqlite => sql(&h, "PRAGMA user_version = 99"),
            Backend::Postgres => sql(&h, "UPDATE checkup_meta SET value = '99' WHERE key = 'history_schema_version'"),
        };
        drop(h);
        let e = History::open_at(p, RetryPolicy::default()).unwrap_err();
        assert!(matches!(&e, HistoryError::NewerSchema { found, .. } if found == "99"), "{e}");
    }

    fn concurrent_writers_lose_nothing_and_duplicate_nothing(b: Backend) {
        let Some(st) = store(b, "concurrent_writers_lose_nothing_and_duplicate_nothing") else { return };
        // Four writers, each with its own connection: 20 runs of its own and the same 5 shared
        // runs (recorded by everyone: idempotent), interleaved.
        let handles: Vec<_> = (0..4)
            .map(|w| {
                let loc = st.location.clone();
                std::thread::spawn(move || {
                    let mut h = History::open_at(&loc, RetryPolicy::default()).unwrap();
                    for i in 0..20 {
                        h.record(&record(&format!("robot{w}"), &format!("f{i}"), i as f64, i as f64)).unwrap();
                        if i % 4 == 0 {
                            h.record(&record("shared", &format!("s{}", i / 4), 1.0, 0.0)).unwrap();
                        }
                    }
                })
            })
            .collect();
        for h in handles {
            h.join().unwrap();
        }
        let h = History::open_at(&st.location, RetryPolicy::default()).unwrap();
        let runs = h.runs(None, None).unwrap();
        assert_eq!(runs.len(), 4 * 20 + 5);
        assert!(runs.iter().all(|r| r.run.channels.len() == 2), "every run has all its channels");
        assert_eq!(h.runs(Some("robot2"), None).unwrap().len(), 20);
        assert_eq!(h.integrity_check().unwrap(), "ok");
    }

    on_both_backends!(
        records_reads_back_and_is_idempotent,
        refuses_a_newer_schema_and_an_empty_robot,
        concurrent_writers_lose_nothing_and_duplicate_nothing,
    );
}
