//! A persistent study: the trials of one hyper-parameter search in a SQLite file.
//!
//! Why SQLite: a study must survive a crash at any point (training one trial takes minutes to
//! hours) and several `checkup tune` processes may share one study file. SQLite gives atomic,
//! durable transactions and file locking, so each change is committed the moment it happens and
//! concurrent writers are serialised. Every write is one `BEGIN IMMEDIATE` transaction (it takes
//! the write lock up front, so two writers never deadlock on a lock upgrade) and waits up to the
//! busy timeout for the lock. The database stays in rollback-journal mode (no `-wal` files to
//! lose when the study file is copied). The atomic-rename rule for checkup's output files does
//! not apply to the study database itself: SQLite's journal is the atomicity mechanism there;
//! exports ([`Study::export_csv`]) do go through [`crate::fsutil::write_atomic`].
//!
//! Trial budget: [`Study::ask`]`(Some(n))` hands out a trial only while fewer than `n` trials
//! are COMPLETE, PRUNED or RUNNING in total, across all processes. FAILED trials do not count,
//! so a failed trial is re-run and a study driven to `n` ends with `n` finished (COMPLETE or
//! PRUNED) trials, which is what `checkup tune --trials N` promises. (Optuna's `n_trials`
//! instead counts the trials a process started, failures included.) Because a failure frees a
//! slot, an objective that always fails would loop forever: [`Study::optimize`] takes a failure
//! limit.
//!
//! Dead workers: on open and on every `ask`, RUNNING trials whose owner process is known to be
//! dead (see [`super::owner`]) are marked FAILED with a message; RUNNING trials of live
//! processes, or of processes on other hosts, are left alone.
//!
//! Layout: table `studies` (name, direction, search space as JSON), `trials` (one row per trial:
//! state, value, attributes as JSON, times, owner, message), `trial_params` (one row per
//! parameter, the value column untyped so integers, reals and text keep their type and floats
//! their exact bits) and `trial_intermediate` (one row per reported step).

use std::collections::BTreeMap;
use std::fmt::Display;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use rusqlite::types::ValueRef;
use rusqlite::{Connection, OptionalExtension, Transaction, TransactionBehavior, params};
use serde_json::Value;

use super::owner::{self, Liveness, ProcessId};
use super::pruner::MedianPruner;
use super::space::{ParamValue, Params, SearchSpace, SpaceError};
use super::tpe::{TpeError, TpeSampler, TpeSettings};
use super::trial::{Direction, Owner, Trial, TrialState, format_unix_utc};

/// Version of the table layout; a file with a newer one is refused rather than misread.
const SCHEMA_VERSION: i64 = 1;

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS checkup_meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS studies (
    study_id     INTEGER PRIMARY KEY,
    name         TEXT NOT NULL UNIQUE,
    direction    TEXT NOT NULL,
    space        TEXT NOT NULL,
    created_unix REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS trials (
    study_id       INTEGER NOT NULL REFERENCES studies(study_id),
    number         INTEGER NOT NULL,
    state          TEXT NOT NULL CHECK (state IN ('RUNNING', 'COMPLETE', 'FAILED', 'PRUNED')),
    value          REAL,
    attrs          TEXT NOT NULL DEFAULT '{}',
    started_unix   REAL NOT NULL,
    finished_unix  REAL,
    duration_s     REAL,
    heartbeat_unix REAL NOT NULL,
    owner_host     TEXT NOT NULL,
    owner_pid      INTEGER NOT NULL,
    owner_token    TEXT NOT NULL,
    message        TEXT,
    PRIMARY KEY (study_id, number)
);
CREATE INDEX IF NOT EXISTS trials_by_state ON trials(study_id, state);
CREATE TABLE IF NOT EXISTS trial_params (
    study_id INTEGER NOT NULL,
    number   INTEGER NOT NULL,
    name     TEXT NOT NULL,
    value    NOT NULL,
    PRIMARY KEY (study_id, number, name),
    FOREIGN KEY (study_id, number) REFERENCES trials(study_id, number)
);
CREATE TABLE IF NOT EXISTS trial_intermediate (
    study_id INTEGER NOT NULL,
    number   INTEGER NOT NULL,
    step     INTEGER NOT NULL,
    value    REAL,
    PRIMARY KEY (study_id, number, step),
    FOREIGN KEY (study_id, number) REFERENCES trials(study_id, number)
);
";

/// Errors of a study. Messages name the study file and, where there is one, the trial.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error("study file {path}: {source}")]
    Sqlite {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error(
        "study '{name}' in {path} was created with a different search space ({diff}); \
         use a new study name or file to search another space"
    )]
    SpaceMismatch { path: PathBuf, name: String, diff: String },
    #[error("study '{name}' in {path} was created to {stored}, not to {given}")]
    DirectionMismatch { path: PathBuf, name: String, stored: Direction, given: Direction },
    #[error("study file {path} has schema version {found}; this checkup reads version {known}")]
    SchemaVersion { path: PathBuf, found: String, known: i64 },
    #[error("study '{name}' in {path} has no trial #{number}")]
    UnknownTrial { path: PathBuf, name: String, number: u64 },
    #[error("trial #{number} of study '{name}' in {path} is {state}, not RUNNING")]
    NotRunning { path: PathBuf, name: String, number: u64, state: TrialState },
    #[error("trial #{number}: attributes must be a JSON object or null, got {found}")]
    AttrsNotObject { number: u64, found: String },
    #[error("study file {path}: trial #{number}: corrupt {what}: {detail}")]
    Corrupt { path: PathBuf, number: i64, what: &'static str, detail: String },
    #[error("{0}")]
    Space(#[from] SpaceError),
    #[error("{0}")]
    Tpe(#[from] TpeError),
    #[error("writing {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("study '{name}': {failures} trials failed in this run (limit {limit}); last error: {last}")]
    TooManyFailures { name: String, failures: usize, limit: usize, last: String },
}

type Result<T, E = StudyError> = std::result::Result<T, E>;

/// Attaches the study file to SQLite errors.
trait AtPath<T> {
    fn at(self, path: &Path) -> Result<T>;
}

impl<T> AtPath<T> for rusqlite::Result<T> {
    fn at(self, path: &Path) -> Result<T> {
        self.map_err(|source| StudyError::Sqlite { path: path.to_owned(), source })
    }
}

fn now_unix() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// Trial numbers are `u64` in the API and `INTEGER` (i64) in SQLite; no study gets near 2^63.
fn sql_num(n: u64) -> i64 {
    i64::try_from(n).unwrap_or(i64::MAX)
}

/// How many trials are in each state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StateCounts {
    pub running: usize,
    pub complete: usize,
    pub failed: usize,
    pub pruned: usize,
}

impl StateCounts {
    /// COMPLETE + PRUNED: the trials that count as done.
    pub fn finished(&self) -> usize {
        self.complete + self.pruned
    }
}

/// What an objective run by [`Study::optimize`] ended with (an `Err` from the objective is the
/// third outcome: the trial is marked FAILED with its message).
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Finished with an objective value and user attributes (a JSON object, or null).
    Complete { value: f64, attrs: Value },
    /// Stopped early, typically after [`Study::should_prune`] said so.
    Pruned,
    /// The user interrupted it: the trial is marked FAILED with this message and
    /// [`Study::optimize`] returns (a rerun resumes the study).
    Interrupted(String),
}

/// The trials one [`Study::optimize`] call ran, by how they ended.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OptimizeSummary {
    pub complete: usize,
    pub pruned: usize,
    pub failed: usize,
    /// The loop ended because a trial was interrupted.
    pub interrupted: bool,
}

/// An open study. One per thread: it holds its own SQLite connection; any number of `Study`
/// values, in any number of threads or processes, may work on one file at once.
pub struct Study {
    conn: Connection,
    path: PathBuf,
    name: String,
    study_id: i64,
    space: SearchSpace,
    direction: Direction,
    sampler: TpeSampler,
    me: ProcessId,
}

impl std::fmt::Debug for Study {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Study")
            .field("path", &self.path)
            .field("name", &self.name)
            .field("direction", &self.direction)
            .finish_non_exhaustive()
    }
}

impl Study {
    /// Opens (creating if needed) the study `name` in the SQLite file `path`.
    ///
    /// A new study stores `space` and `direction`; an existing one must have been created with
    /// the same ones (else [`StudyError::SpaceMismatch`] / [`StudyError::DirectionMismatch`]).
    /// The sampler settings are not stored: they may change between runs (e.g. another seed).
    /// RUNNING trials of dead owner processes are marked FAILED.
    pub fn open(
        path: &Path,
        name: &str,
        space: &SearchSpace,
        direction: Direction,
        sampler: TpeSettings,
    ) -> Result<Study> {
        space.validate()?;
        let sampler = TpeSampler::new(sampler)?;
        // SQLite would block opening a FIFO, or write into a device: only a regular file or a
        // new name is a study file.
        crate::fsutil::check_writable_target(path)
            .map_err(|source| StudyError::Io { path: path.to_owned(), source })?;
        let conn = Connection::open(path).at(path)?;
        conn.busy_timeout(Duration::from_secs(60)).at(path)?;
        conn.pragma_update(None, "foreign_keys", true).at(path)?;
        let space_json = serde_json::to_string(space).unwrap_or_default();
        let mut study = Study {
            conn,
            path: path.to_owned(),
            name: name.to_owned(),
            study_id: 0,
            space: space.clone(),
            direction,
            sampler,
            me: owner::current(),
        };
        study.study_id = study.write(|s, tx| {
            tx.execute_batch(SCHEMA).at(&s.path)?;
            tx.execute(
                "INSERT OR IGNORE INTO checkup_meta (key, value) VALUES ('schema_version', ?1)",
                [SCHEMA_VERSION.to_string()],
            )
            .at(&s.path)?;
            let version: String = tx
                .query_row("SELECT value FROM checkup_meta WHERE key = 'schema_version'", [], |r| r.get(0))
                .at(&s.path)?;
            if version != SCHEMA_VERSION.to_string() {
                return Err(StudyError::SchemaVersion { path: s.path.clone(), found: version, known: SCHEMA_VERSION });
            }
            let existing: Option<(i64, String, String)> = tx
                .query_row("SELECT study_id, direction, space FROM studies WHERE name = ?1", [name], |r| {
                    Ok((r.get(0)?, r.get(1)?, r.get(2)?))
                })
                .optional()
                .at(&s.path)?;
            let id = match existing {
                Some((id, dir, stored_space)) => {
                    s.check_same(&dir, &stored_space, &space_json)?;
                    id
                }
                None => {
                    tx.execute(
                        "INSERT INTO studies (name, direction, space, created_unix)
                         VALUES (?1, ?2, ?3, ?4)",
                        params![name, direction.as_str(), space_json, now_unix()],
                    )
                    .at(&s.path)?;
                    tx.last_insert_rowid()
                }
            };
            Ok(id)
        })?;
        study.write(|s, tx| s.reap_dead(tx))?;
        Ok(study)
    }

    /// Compares the stored direction and space with the ones given to `open`.
    fn check_same(&self, stored_dir: &str, stored_space: &str, given_space: &str) -> Result<()> {
        let corrupt = |what, detail: String| StudyError::Corrupt { path: self.path.clone(), number: -1, what, detail };
        let stored: Direction = stored_dir.parse().map_err(|e| corrupt("study direction", format!("{e}")))?;
        if stored != self.direction {
            return Err(StudyError::DirectionMismatch {
                path: self.path.clone(),
                name: self.name.clone(),
                stored,
                given: self.direction,
            });
        }
        if stored_space == given_space {
            return Ok(());
        }
        // Not byte-identical: parse, in case only the formatting differs.
        let parsed: SearchSpace =
            serde_json::from_str(stored_space).map_err(|e| corrupt("search space", e.to_string()))?;
        if parsed == self.space {
            return Ok(());
        }
        Err(StudyError::SpaceMismatch {
            path: self.path.clone(),
            name: self.name.clone(),
            diff: parsed.diff(&self.space),
        })
    }

    /// Runs `f` in one `BEGIN IMMEDIATE` transaction, committed if `f` succeeds.
    fn write<T>(&self, f: impl FnOnce(&Study, &Transaction<'_>) -> Result<T>) -> Result<T> {
        let tx = Transaction::new_unchecked(&self.conn, TransactionBehavior::Immediate).at(&self.path)?;
        let out = f(self, &tx)?;
        tx.commit().at(&self.path)?;
        Ok(out)
    }

    /// Runs `f` in one read transaction, so it sees one consistent state of the file.
    fn read<T>(&self, f: impl FnOnce(&Study, &Transaction<'_>) -> Result<T>) -> Result<T> {
        let tx = Transaction::new_unchecked(&self.conn, TransactionBehavior::Deferred).at(&self.path)?;
        let out = f(self, &tx)?;
        tx.commit().at(&self.path)?;
        Ok(out)
    }

    /// Marks FAILED the RUNNING trials whose owner process is dead; returns their numbers.
    fn reap_dead(&self, tx: &Transaction<'_>) -> Result<Vec<u64>> {
        let running: Vec<(i64, String, i64, String, f64)> = {
            let mut st = tx
                .prepare_cached(
                    "SELECT number, owner_host, owner_pid, owner_token, started_unix FROM trials
                     WHERE study_id = ?1 AND state = 'RUNNING' ORDER BY number",
                )
                .at(&self.path)?;
            st.query_map([self.study_id], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?)))
                .at(&self.path)?
                .collect::<rusqlite::Result<_>>()
                .at(&self.path)?
        };
        let mut reaped = Vec::new();
        let now = now_unix();
        for (number, host, pid, token, started) in running {
            let pid_u32 = u32::try_from(pid).unwrap_or(u32::MAX);
            if owner::liveness(&self.me, &host, pid_u32, &token) != Liveness::Dead {
                continue;
            }
            let msg = format!(
                "owner process {pid} on {host} is gone; marked FAILED by process {} at {}",
                self.me.pid,
                format_unix_utc(now)
            );
            tracing::warn!(study = %self.name, trial = number, "{msg}");
            tx.execute(
                "UPDATE trials SET state = 'FAILED', finished_unix = ?3, duration_s = ?4,
                 message = ?5 WHERE study_id = ?1 AND number = ?2 AND state = 'RUNNING'",
                params![self.study_id, number, now, now - started, msg],
            )
            .at(&self.path)?;
            reaped.push(number as u64);
        }
        Ok(reaped)
    }

    /// Starts a new trial: atomically checks the budget (fewer than `max_trials` trials
    /// COMPLETE, PRUNED or RUNNING; `None` = no limit), samples its parameters from the
    /// finished trials and records it as RUNNING, owned by this process. `Ok(None)` when the
    /// budget is used up.
    pub fn ask(&self, max_trials: Option<usize>) -> Result<Option<Trial>> {
        self.write(|s, tx| {
            s.reap_dead(tx)?;
            if let Some(max) = max_trials {
                let used: i64 = tx
                    .query_row(
                        "SELECT COUNT(*) FROM trials WHERE study_id = ?1
                         AND state IN ('RUNNING', 'COMPLETE', 'PRUNED')",
                        [s.study_id],
                        |r| r.get(0),
                    )
                    .at(&s.path)?;
                if used as u64 >= max as u64 {
                    return Ok(None);
                }
            }
            let next: i64 = tx
                .query_row("SELECT COALESCE(MAX(number) + 1, 0) FROM trials WHERE study_id = ?1", [s.study_id], |r| {
                    r.get(0)
                })
                .at(&s.path)?;
            let number = next as u64;
            let history = s.load(tx, None, false)?;
            let params = s.sampler.sample(&s.space, &history, number, s.direction)?;
            let now = now_unix();
            tx.execute(
                "INSERT INTO trials (study_id, number, state, started_unix, heartbeat_unix,
                                     owner_host, owner_pid, owner_token)
                 VALUES (?1, ?2, 'RUNNING', ?3, ?3, ?4, ?5, ?6)",
                params![s.study_id, next, now, s.me.host, i64::from(s.me.pid), s.me.token],
            )
            .at(&s.path)?;
            for (name, v) in &params {
                let value: rusqlite::types::Value = match v {
                    ParamValue::Int(i) => (*i).into(),
                    ParamValue::Float(f) => (*f).into(),
                    ParamValue::Str(t) => t.clone().into(),
                };
                tx.execute(
                    "INSERT INTO trial_params (study_id, number, name, value)
                     VALUES (?1, ?2, ?3, ?4)",
                    params![s.study_id, next, name, value],
                )
                .at(&s.path)?;
            }
            Ok(Some(Trial {
                number,
                state: TrialState::Running,
                params,
                value: None,
                attrs: Value::Object(Default::default()),
                intermediate: BTreeMap::new(),
                started_unix: now,
                finished_unix: None,
                duration_s: None,
                owner: Owner { host: s.me.host.clone(), pid: s.me.pid },
                message: None,
            }))
        })
    }

    /// The state, start time and attributes of a trial that must be RUNNING.
    fn running(&self, tx: &Transaction<'_>, number: u64) -> Result<(f64, Value)> {
        let (state, started, attrs) = self.state_of(tx, number)?;
        if state != TrialState::Running {
            return Err(StudyError::NotRunning { path: self.path.clone(), name: self.name.clone(), number, state });
        }
        Ok((started, attrs))
    }

    fn state_of(&self, tx: &Transaction<'_>, number: u64) -> Result<(TrialState, f64, Value)> {
        let row: Option<(String, f64, String)> = tx
            .query_row(
                "SELECT state, started_unix, attrs FROM trials WHERE study_id = ?1 AND number = ?2",
                params![self.study_id, sql_num(number)],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .optional()
            .at(&self.path)?;
        let Some((state, started, attrs)) = row else {
            return Err(StudyError::UnknownTrial { path: self.path.clone(), name: self.name.clone(), number });
        };
        let corrupt = |what, detail: String| StudyError::Corrupt {
            path: self.path.clone(),
            number: sql_num(number),
            what,
            detail,
        };
        let state = state.parse().map_err(|e| corrupt("state", format!("{e}")))?;
        let attrs = serde_json::from_str(&attrs).map_err(|e| corrupt("attrs", e.to_string()))?;
        Ok((state, started, attrs))
    }

    /// Merges the keys of `new` (an object, or null for none) into `old`.
    fn merge_attrs(number: u64, old: Value, new: Value) -> Result<String> {
        let mut old = match old {
            Value::Object(m) => m,
            _ => Default::default(),
        };
        match new {
            Value::Null => {}
            Value::Object(m) => old.extend(m),
            other => {
                return Err(StudyError::AttrsNotObject { number, found: other.to_string() });
            }
        }
        Ok(Value::Object(old).to_string())
    }

    /// Ends a RUNNING trial with its objective `value` and merges `attrs` (a JSON object such
    /// as `{"epochs": 23}`, or null) into its attributes. A non-finite value (NaN AUROC from a
    /// diverged model) marks the trial FAILED instead, so it never ranks; the returned state
    /// says which.
    pub fn tell(&self, number: u64, value: f64, attrs: Value) -> Result<TrialState> {
        self.write(|s, tx| {
            let (started, old) = s.running(tx, number)?;
            let attrs = Self::merge_attrs(number, old, attrs)?;
            let now = now_unix();
            let (state, val, msg) = if value.is_finite() {
                (TrialState::Complete, Some(value), None)
            } else {
                (TrialState::Failed, None, Some(format!("objective value {value} is not finite")))
            };
            tx.execute(
                "UPDATE trials SET state = ?3, value = ?4, attrs = ?5, finished_unix = ?6,
                 duration_s = ?7, heartbeat_unix = ?6, message = ?8
                 WHERE study_id = ?1 AND number = ?2",
                params![s.study_id, sql_num(number), state.as_str(), val, attrs, now, now - started, msg],
            )
            .at(&s.path)?;
            Ok(state)
        })
    }

    /// Ends a RUNNING trial as FAILED with `message` (why: an error, a crash, out of memory).
    pub fn fail(&self, number: u64, message: &str) -> Result<()> {
        self.finish_without_value(number, TrialState::Failed, Some(message))
    }

    /// Ends a RUNNING trial as PRUNED; its value becomes its last reported intermediate value.
    pub fn prune(&self, number: u64) -> Result<()> {
        self.finish_without_value(number, TrialState::Pruned, None)
    }

    fn finish_without_value(&self, number: u64, state: TrialState, msg: Option<&str>) -> Result<()> {
        self.write(|s, tx| {
            let (started, _) = s.running(tx, number)?;
            let last: Option<f64> = if state == TrialState::Pruned {
                tx.query_row(
                    "SELECT value FROM trial_intermediate WHERE study_id = ?1 AND number = ?2
                     ORDER BY step DESC LIMIT 1",
                    params![s.study_id, sql_num(number)],
                    |r| r.get::<_, Option<f64>>(0),
                )
                .optional()
                .at(&s.path)?
                .flatten()
            } else {
                None
            };
            let now = now_unix();
            tx.execute(
                "UPDATE trials SET state = ?3, value = ?4, finished_unix = ?5, duration_s = ?6,
                 heartbeat_unix = ?5, message = ?7 WHERE study_id = ?1 AND number = ?2",
                params![s.study_id, sql_num(number), state.as_str(), last, now, now - started, msg],
            )
            .at(&s.path)?;
            Ok(())
        })
    }

    /// Records the intermediate value of a RUNNING trial at `step` (e.g. the validation loss
    /// after an epoch), replacing an earlier report of the same step; also refreshes the
    /// trial's heartbeat. NaN is stored as NULL and read back as NaN.
    pub fn report(&self, number: u64, step: u64, value: f64) -> Result<()> {
        self.write(|s, tx| {
            s.running(tx, number)?;
            let v = (!value.is_nan()).then_some(value);
            tx.execute(
                "INSERT OR REPLACE INTO trial_intermediate (study_id, number, step, value)
                 VALUES (?1, ?2, ?3, ?4)",
                params![s.study_id, sql_num(number), sql_num(step), v],
            )
            .at(&s.path)?;
            s.touch(tx, number)
        })
    }

    fn touch(&self, tx: &Transaction<'_>, number: u64) -> Result<()> {
        tx.execute(
            "UPDATE trials SET heartbeat_unix = ?3 WHERE study_id = ?1 AND number = ?2",
            params![self.study_id, sql_num(number), now_unix()],
        )
        .at(&self.path)?;
        Ok(())
    }

    /// Refreshes the heartbeat of a RUNNING trial (for long steps without a `report`), which
    /// [`Study::fail_stale`] looks at.
    pub fn heartbeat(&self, number: u64) -> Result<()> {
        self.write(|s, tx| {
            s.running(tx, number)?;
            s.touch(tx, number)
        })
    }

    /// Marks FAILED every RUNNING trial (any host) whose heartbeat is older than `older_than`:
    /// the manual cure for trials of a worker on another machine that died. Returns their
    /// numbers.
    pub fn fail_stale(&self, older_than: Duration) -> Result<Vec<u64>> {
        self.write(|s, tx| {
            let now = now_unix();
            let limit = now - older_than.as_secs_f64();
            let stale: Vec<(i64, f64, String, i64)> = {
                let mut st = tx
                    .prepare(
                        "SELECT number, started_unix, owner_host, owner_pid FROM trials
                         WHERE study_id = ?1 AND state = 'RUNNING' AND heartbeat_unix < ?2",
                    )
                    .at(&s.path)?;
                st.query_map(params![s.study_id, limit], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)))
                    .at(&s.path)?
                    .collect::<rusqlite::Result<_>>()
                    .at(&s.path)?
            };
            for (number, started, host, pid) in &stale {
                let msg =
                    format!("no heartbeat from process {pid} on {host} for over {:.0} s", older_than.as_secs_f64());
                tx.execute(
                    "UPDATE trials SET state = 'FAILED', finished_unix = ?3, duration_s = ?4,
                     message = ?5 WHERE study_id = ?1 AND number = ?2",
                    params![s.study_id, number, now, now - started, msg],
                )
                .at(&s.path)?;
            }
            Ok(stale.into_iter().map(|t| t.0 as u64).collect())
        })
    }

    /// Whether `pruner` would prune trial `number` at its last reported step, judged against
    /// the COMPLETE trials of this study.
    pub fn should_prune(&self, number: u64, pruner: &MedianPruner) -> Result<bool> {
        self.read(|s, tx| {
            let all = s.load(tx, Some(&[TrialState::Complete]), true)?;
            let current = s.load_intermediate(tx, Some(number))?;
            let current = current.get(&number).cloned().unwrap_or_default();
            let completed: Vec<&BTreeMap<u64, f64>> =
                all.iter().filter(|t| t.number != number).map(|t| &t.intermediate).collect();
            Ok(pruner.should_prune(s.direction, &current, &completed))
        })
    }

    /// Every trial, in number order, with its intermediate values.
    pub fn trials(&self) -> Result<Vec<Trial>> {
        self.read(|s, tx| s.load(tx, None, true))
    }

    /// One trial.
    pub fn trial(&self, number: u64) -> Result<Trial> {
        self.trials()?.into_iter().find(|t| t.number == number).ok_or_else(|| StudyError::UnknownTrial {
            path: self.path.clone(),
            name: self.name.clone(),
            number,
        })
    }

    /// The best COMPLETE trial (the earliest among equals), if any.
    pub fn best(&self) -> Result<Option<Trial>> {
        let trials = self.read(|s, tx| s.load(tx, Some(&[TrialState::Complete]), true))?;
        let mut best: Option<Trial> = None;
        for t in trials {
            let Some(v) = t.value else { continue };
            if best.as_ref().is_none_or(|b| b.value.is_none_or(|bv| self.direction.better(v, bv))) {
                best = Some(t);
            }
        }
        Ok(best)
    }

    /// Trials per state.
    pub fn counts(&self) -> Result<StateCounts> {
        self.read(|s, tx| {
            let mut st =
                tx.prepare("SELECT state, COUNT(*) FROM trials WHERE study_id = ?1 GROUP BY state").at(&s.path)?;
            let rows: Vec<(String, i64)> = st
                .query_map([s.study_id], |r| Ok((r.get(0)?, r.get(1)?)))
                .at(&s.path)?
                .collect::<rusqlite::Result<_>>()
                .at(&s.path)?;
            let mut c = StateCounts::default();
            for (state, n) in rows {
                let n = n as usize;
                match state.parse() {
                    Ok(TrialState::Running) => c.running = n,
                    Ok(TrialState::Complete) => c.complete = n,
                    Ok(TrialState::Failed) => c.failed = n,
                    Ok(TrialState::Pruned) => c.pruned = n,
                    Err(e) => {
                        return Err(StudyError::Corrupt {
                            path: s.path.clone(),
                            number: -1,
                            what: "state",
                            detail: e.to_string(),
                        });
                    }
                }
            }
            Ok(c)
        })
    }

    /// Loads the trials (all, or those in `states`) in number order.
    fn load(&self, tx: &Transaction<'_>, states: Option<&[TrialState]>, with_intermediate: bool) -> Result<Vec<Trial>> {
        let path = &self.path;
        let corrupt =
            |number: i64, what, detail: String| StudyError::Corrupt { path: path.clone(), number, what, detail };
        type Row = (i64, String, Option<f64>, String, f64, Option<f64>, Option<f64>, String, i64, Option<String>);
        let rows: Vec<Row> = {
            let mut st = tx
                .prepare_cached(
                    "SELECT number, state, value, attrs, started_unix, finished_unix, duration_s,
                            owner_host, owner_pid, message
                     FROM trials WHERE study_id = ?1 ORDER BY number",
                )
                .at(path)?;
            st.query_map([self.study_id], |r| {
                Ok((
                    r.get(0)?,
                    r.get(1)?,
                    r.get(2)?,
                    r.get(3)?,
                    r.get(4)?,
                    r.get(5)?,
                    r.get(6)?,
                    r.get(7)?,
                    r.get(8)?,
                    r.get(9)?,
                ))
            })
            .at(path)?
            .collect::<rusqlite::Result<_>>()
            .at(path)?
        };
        let mut params = self.load_params(tx)?;
        let mut inter = if with_intermediate { self.load_intermediate(tx, None)? } else { BTreeMap::new() };
        let mut out = Vec::with_capacity(rows.len());
        for (number, state, value, attrs, started, finished, duration, host, pid, message) in rows {
            let state: TrialState = state.parse().map_err(|e| corrupt(number, "state", format!("{e}")))?;
            if states.is_some_and(|s| !s.contains(&state)) {
                continue;
            }
            let attrs: Value = serde_json::from_str(&attrs).map_err(|e| corrupt(number, "attrs", e.to_string()))?;
            let n = number as u64;
            out.push(Trial {
                number: n,
                state,
                params: params.remove(&n).unwrap_or_default(),
                value,
                attrs,
                intermediate: inter.remove(&n).unwrap_or_default(),
                started_unix: started,
                finished_unix: finished,
                duration_s: duration,
                owner: Owner { host, pid: u32::try_from(pid).unwrap_or(u32::MAX) },
                message,
            });
        }
        Ok(out)
    }

    fn load_params(&self, tx: &Transaction<'_>) -> Result<BTreeMap<u64, Params>> {
        let mut st = tx
            .prepare_cached(
                "SELECT number, name, value FROM trial_params WHERE study_id = ?1
                 ORDER BY number, name",
            )
            .at(&self.path)?;
        let mut rows = st.query([self.study_id]).at(&self.path)?;
        let mut out: BTreeMap<u64, Params> = BTreeMap::new();
        while let Some(r) = rows.next().at(&self.path)? {
            let number: i64 = r.get(0).at(&self.path)?;
            let name: String = r.get(1).at(&self.path)?;
            let v = match r.get_ref(2).at(&self.path)? {
                ValueRef::Integer(i) => ParamValue::Int(i),
                ValueRef::Real(f) => ParamValue::Float(f),
                ValueRef::Text(t) => ParamValue::Str(String::from_utf8_lossy(t).into_owned()),
                other => {
                    return Err(StudyError::Corrupt {
                        path: self.path.clone(),
                        number,
                        what: "parameter",
                        detail: format!("'{name}' has SQL type {:?}", other.data_type()),
                    });
                }
            };
            out.entry(number as u64).or_default().insert(name, v);
        }
        Ok(out)
    }

    fn load_intermediate(&self, tx: &Transaction<'_>, only: Option<u64>) -> Result<BTreeMap<u64, BTreeMap<u64, f64>>> {
        let mut st = tx
            .prepare_cached(
                "SELECT number, step, value FROM trial_intermediate
                 WHERE study_id = ?1 AND (?2 IS NULL OR number = ?2) ORDER BY number, step",
            )
            .at(&self.path)?;
        let rows: Vec<(i64, i64, Option<f64>)> = st
            .query_map(params![self.study_id, only.map(sql_num)], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
            .at(&self.path)?
            .collect::<rusqlite::Result<_>>()
            .at(&self.path)?;
        let mut out: BTreeMap<u64, BTreeMap<u64, f64>> = BTreeMap::new();
        for (number, step, v) in rows {
            out.entry(number as u64).or_default().insert(step as u64, v.unwrap_or(f64::NAN));
        }
        Ok(out)
    }

    /// Runs trials until the study has `max_trials` trials COMPLETE, PRUNED or RUNNING (see
    /// the module docs): asks, calls `objective(study, trial)`, records its outcome and calls
    /// `ended` with the trial in its final state. An `Err` marks the trial FAILED with the
    /// error's message and the loop goes on, up to `max_failures` failures in this call
    /// ([`StudyError::TooManyFailures`] after that); [`Outcome::Interrupted`] marks it FAILED and
    /// ends the loop. The one optimisation loop of checkup (`checkup tune` and `experiment`).
    ///
    /// The objective may call [`Study::report`], [`Study::should_prune`] and
    /// [`Study::heartbeat`] on the study it is given, and returns [`Outcome::Pruned`] to prune;
    /// it must not end the trial itself.
    pub fn optimize<F, E>(
        &self,
        max_trials: usize,
        max_failures: usize,
        mut objective: F,
        ended: &mut dyn FnMut(&Trial),
    ) -> Result<OptimizeSummary>
    where
        F: FnMut(&Study, &Trial) -> Result<Outcome, E>,
        E: Display,
    {
        let mut sum = OptimizeSummary::default();
        while let Some(trial) = self.ask(Some(max_trials))? {
            let mut failed = None;
            match objective(self, &trial) {
                Ok(Outcome::Complete { value, attrs }) => match self.tell(trial.number, value, attrs)? {
                    TrialState::Complete => sum.complete += 1,
                    _ => sum.failed += 1,
                },
                Ok(Outcome::Pruned) => {
                    self.prune(trial.number)?;
                    sum.pruned += 1;
                }
                Ok(Outcome::Interrupted(msg)) => {
                    self.fail(trial.number, &msg)?;
                    sum.failed += 1;
                    sum.interrupted = true;
                }
                Err(e) => {
                    let msg = e.to_string();
                    self.fail(trial.number, &msg)?;
                    sum.failed += 1;
                    tracing::warn!(study = %self.name, trial = trial.number, "trial failed: {msg}");
                    failed = Some(msg);
                }
            }
            let t = self.trial(trial.number)?;
            tracing::info!("{}", t.summary_line());
            ended(&t);
            if sum.interrupted {
                break;
            }
            if let Some(last) = failed
                && sum.failed > max_failures
            {
                return Err(StudyError::TooManyFailures {
                    name: self.name.clone(),
                    failures: sum.failed,
                    limit: max_failures,
                    last,
                });
            }
        }
        Ok(sum)
    }

    /// Writes every trial as CSV (one row per trial, one column per parameter) through an
    /// atomic rename, for spreadsheets and plots.
    pub fn export_csv(&self, path: &Path) -> Result<()> {
        let trials = self.trials()?;
        let names: Vec<&str> = self.space.iter().map(|(n, _)| n).collect();
        let io_err = |source| StudyError::Io { path: path.to_owned(), source };
        crate::fsutil::write_atomic(path, |w| {
            let mut csv = csv::Writer::from_writer(w);
            let mut header: Vec<String> = ["number", "state", "value"].map(String::from).to_vec();
            header.extend(names.iter().map(|n| format!("param_{n}")));
            header.extend(
                ["steps", "started_utc", "duration_s", "owner_host", "owner_pid", "message", "attrs"].map(String::from),
            );
            csv.write_record(&header)?;
            for t in &trials {
                let mut row =
                    vec![t.number.to_string(), t.state.to_string(), t.value.map(|v| v.to_string()).unwrap_or_default()];
                row.extend(names.iter().map(|n| t.params.get(*n).map(|v| v.to_string()).unwrap_or_default()));
                row.push(t.intermediate.len().to_string());
                row.push(format_unix_utc(t.started_unix));
                row.push(t.duration_s.map(|d| format!("{d:.3}")).unwrap_or_default());
                row.push(t.owner.host.clone());
                row.push(t.owner.pid.to_string());
                row.push(t.message.clone().unwrap_or_default());
                row.push(t.attrs.to_string());
                csv.write_record(&row)?;
            }
            csv.flush()
        })
        .map_err(io_err)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn space(&self) -> &SearchSpace {
        &self.space
    }
    pub fn direction(&self) -> Direction {
        self.direction
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tune::ParamsExt;
    use serde_json::json;

    fn objective(p: &Params) -> f64 {
        // Any deterministic function of all four paper parameters.
        p.get_f64("kl_weight").unwrap() - 0.1 * (p.get_f64("lr").unwrap().log10() + 4.0).abs()
            + p.get_f64("window").unwrap() / 1000.0
            + p.get_f64("hidden").unwrap() / 10_000.0
    }

    fn open(path: &Path) -> Study {
        Study::open(path, "s", &SearchSpace::paper(), Direction::Maximize, TpeSettings::with_seed(11)).unwrap()
    }

    #[test]
    fn trials_survive_reopen_and_numbering_continues() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("study.sqlite");
        let (a, b, c) = {
            let s = open(&path);
            let a = s.ask(None).unwrap().unwrap();
            let b = s.ask(None).unwrap().unwrap();
            let c = s.ask(None).unwrap().unwrap();
            s.report(a.number, 0, 0.5).unwrap();
            s.report(a.number, 1, 0.75).unwrap();
            assert_eq!(s.tell(a.number, 0.8, json!({"epochs": 2})).unwrap(), TrialState::Complete);
            s.fail(b.number, "out of memory").unwrap();
            (a, b, c)
        };
        assert_eq!((a.number, b.number, c.number), (0, 1, 2));
        let s = open(&path);
        let t = s.trials().unwrap();
        assert_eq!(t.len(), 3);
        assert_eq!(t[0].state, TrialState::Complete);
        assert_eq!(t[0].value, Some(0.8));
        assert_eq!(t[0].params, a.params);
        assert_eq!(t[0].attrs, json!({"epochs": 2}));
        assert_eq!(t[0].intermediate, [(0, 0.5), (1, 0.75)].into_iter().collect());
        assert!(t[0].duration_s.unwrap() >= 0.0 && t[0].finished_unix.is_some());
        assert_eq!(t[1].state, TrialState::Failed);
        assert_eq!(t[1].message.as_deref(), Some("out of memory"));
        // Ours, and we are alive: still RUNNING after the reopen.
        assert_eq!(t[2].state, TrialState::Running);
        assert_eq!(t[2].owner.pid, std::process::id());
        assert_eq!(s.ask(None).unwrap().unwrap().number, 3);
        assert_eq!(s.best().unwrap().unwrap().number, 0);
        assert_eq!(s.counts().unwrap(), StateCounts { running: 2, complete: 1, failed: 1, pruned: 0 });
    }

    #[test]
    fn study_run_equals_in_memory_run_bit_for_bit() {
        // The history read back from SQLite must be exactly what was sampled, or a resumed
        // study would drift from an uninterrupted one.
        let space = SearchSpace::new()
            .categorical("c", [ParamValue::Float(5.0), ParamValue::Int(5), "5".into()])
            .unwrap()
            .float("lr", 1e-6, 1e-1, true)
            .unwrap()
            .int("n", 1, 9, false)
            .unwrap();
        let f = |p: &Params| {
            let c = match &p["c"] {
                ParamValue::Float(_) => 0.0,
                ParamValue::Int(_) => 1.0,
                ParamValue::Str(_) => 2.0,
            };
            c + (p.get_f64("lr").unwrap().log10() + 3.0).powi(2) + p.get_f64("n").unwrap() / 10.0
        };
        let mem = crate::tune::tpe::tests::run(&space, TpeSettings::with_seed(4), Direction::Minimize, 16, f);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.db");
        let mut seen = Vec::new();
        for _ in 0..16 {
            // Reopen every trial: resuming must not change the sequence.
            let s = Study::open(&path, "x", &space, Direction::Minimize, TpeSettings::with_seed(4)).unwrap();
            let t = s.ask(None).unwrap().unwrap();
            s.tell(t.number, f(&t.params), Value::Null).unwrap();
            seen.push(t.params);
        }
        let mem_params: Vec<Params> = mem.into_iter().map(|t| t.params).collect();
        assert_eq!(seen, mem_params);
        let s = Study::open(&path, "x", &space, Direction::Minimize, TpeSettings::default()).unwrap();
        let stored: Vec<Params> = s.trials().unwrap().into_iter().map(|t| t.params).collect();
        assert_eq!(stored, mem_params);
        assert!(stored.iter().any(|p| p["c"] == ParamValue::Float(5.0)));
    }

    #[test]
    fn running_trials_of_dead_owners_fail_on_open_live_ones_stay() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("study.sqlite");
        let s = open(&path);
        for _ in 0..4 {
            s.ask(None).unwrap().unwrap();
        }
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead_pid = child.id();
        child.wait().unwrap();
        let me = owner::current();
        let (boot, rest) = me.token.split_once('/').unwrap();
        let (ns, start) = rest.split_once('/').unwrap();
        let start: u64 = start.parse().unwrap();
        let set_owner = |number: i64, host: &str, pid: u32, token: String| {
            s.conn
                .execute(
                    "UPDATE trials SET owner_host = ?2, owner_pid = ?3, owner_token = ?4
                     WHERE number = ?1",
                    params![number, host, i64::from(pid), token],
                )
                .unwrap();
        };
        // #0: a process that has exited. #1: our pid, but another start time (pid reuse).
        // #2: a process on another host. #3: this live process.
        set_owner(0, &me.host, dead_pid, format!("{boot}/{ns}/{start}"));
        set_owner(1, &me.host, me.pid, format!("{boot}/{ns}/{}", start + 7));
        set_owner(2, "other-host", dead_pid, format!("{boot}/{ns}/{start}"));
        drop(s);
        let s = open(&path);
        let t = s.trials().unwrap();
        let states: Vec<TrialState> = t.iter().map(|t| t.state).collect();
        use TrialState::*;
        assert_eq!(states, [Failed, Failed, Running, Running]);
        let msg = t[0].message.as_deref().unwrap();
        assert!(msg.contains(&format!("owner process {dead_pid}")) && msg.contains("gone"), "{msg}");
        assert!(t[0].finished_unix.is_some());
        // The other host's trial can still be cleared by its missing heartbeat.
        s.conn.execute("UPDATE trials SET heartbeat_unix = heartbeat_unix - 3600 WHERE number IN (2, 3)", []).unwrap();
        s.heartbeat(3).unwrap();
        assert_eq!(s.fail_stale(Duration::from_secs(600)).unwrap(), [2]);
        assert_eq!(s.trial(2).unwrap().state, Failed);
        assert_eq!(s.trial(3).unwrap().state, Running);
    }

    #[test]
    fn space_or_direction_mismatch_is_refused_with_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("study.sqlite");
        open(&path);
        let other = SearchSpace::paper().float("dropout", 0.0, 0.5, false).unwrap();
        let e = Study::open(&path, "s", &other, Direction::Maximize, TpeSettings::default()).unwrap_err();
        assert!(matches!(e, StudyError::SpaceMismatch { .. }), "{e}");
        let msg = e.to_string();
        assert!(msg.contains("'dropout' only in the given space") && msg.contains("study.sqlite"), "{msg}");
        let e =
            Study::open(&path, "s", &SearchSpace::paper(), Direction::Minimize, TpeSettings::default()).unwrap_err();
        assert!(matches!(e, StudyError::DirectionMismatch { .. }), "{e}");
        // Another study name in the same file may use another space; sampler settings may change.
        Study::open(&path, "t", &other, Direction::Minimize, TpeSettings::default()).unwrap();
        Study::open(&path, "s", &SearchSpace::paper(), Direction::Maximize, TpeSettings::with_seed(99)).unwrap();
        let e = Study::open(
            &dir.path().join("no/such/dir.sqlite"),
            "s",
            &SearchSpace::paper(),
            Direction::Maximize,
            TpeSettings::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("no/such/dir.sqlite"), "{e}");
    }

    #[test]
    fn foreign_files_and_newer_schemas_are_errors_not_panics() {
        let dir = tempfile::tempdir().unwrap();
        let junk = dir.path().join("notes.txt");
        std::fs::write(&junk, "window,hidden\n".repeat(200)).unwrap();
        let e =
            Study::open(&junk, "s", &SearchSpace::paper(), Direction::Maximize, TpeSettings::default()).unwrap_err();
        assert!(matches!(e, StudyError::Sqlite { .. }) && e.to_string().contains("notes.txt"), "{e}");
        let e = Study::open(
            Path::new("/dev/null"),
            "s",
            &SearchSpace::paper(),
            Direction::Maximize,
            TpeSettings::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("/dev/null") && e.to_string().contains("character device"), "{e}");

        let path = dir.path().join("s.db");
        let s = open(&path);
        s.conn.execute("UPDATE checkup_meta SET value = '2' WHERE key = 'schema_version'", []).unwrap();
        drop(s);
        let e =
            Study::open(&path, "s", &SearchSpace::paper(), Direction::Maximize, TpeSettings::default()).unwrap_err();
        assert!(matches!(e, StudyError::SchemaVersion { .. }), "{e}");
        assert!(e.to_string().contains("schema version 2"), "{e}");
    }

    #[test]
    fn state_transitions_are_checked() {
        let dir = tempfile::tempdir().unwrap();
        let s = open(&dir.path().join("s.db"));
        let a = s.ask(None).unwrap().unwrap();
        s.tell(a.number, 0.5, Value::Null).unwrap();
        let e = s.tell(a.number, 0.6, Value::Null).unwrap_err();
        assert!(matches!(e, StudyError::NotRunning { number: 0, state: TrialState::Complete, .. }), "{e}");
        assert!(matches!(s.report(a.number, 3, 0.1), Err(StudyError::NotRunning { .. })));
        assert!(matches!(s.fail(a.number, "x"), Err(StudyError::NotRunning { .. })));
        assert!(matches!(s.tell(42, 0.1, Value::Null), Err(StudyError::UnknownTrial { number: 42, .. })));

        let b = s.ask(None).unwrap().unwrap();
        assert_eq!(s.tell(b.number, f64::NAN, Value::Null).unwrap(), TrialState::Failed);
        let tb = s.trial(b.number).unwrap();
        assert_eq!(tb.value, None);
        assert!(tb.message.unwrap().contains("not finite"));

        let c = s.ask(None).unwrap().unwrap();
        s.report(c.number, 0, 0.3).unwrap();
        s.report(c.number, 1, f64::NAN).unwrap();
        s.report(c.number, 1, 0.4).unwrap(); // replaces step 1
        s.report(c.number, 2, f64::NAN).unwrap();
        s.prune(c.number).unwrap();
        let tc = s.trial(c.number).unwrap();
        assert_eq!(tc.state, TrialState::Pruned);
        assert_eq!(tc.value, None, "last step was NaN");
        assert_eq!(tc.intermediate[&1], 0.4);
        assert!(tc.intermediate[&2].is_nan());
        let d = s.ask(None).unwrap().unwrap();
        s.report(d.number, 4, 0.25).unwrap();
        s.prune(d.number).unwrap();
        assert_eq!(s.trial(d.number).unwrap().value, Some(0.25));
    }

    #[test]
    fn budget_counts_running_complete_pruned_but_not_failed() {
        let dir = tempfile::tempdir().unwrap();
        let s = open(&dir.path().join("s.db"));
        let a = s.ask(Some(3)).unwrap().unwrap();
        let b = s.ask(Some(3)).unwrap().unwrap();
        let c = s.ask(Some(3)).unwrap().unwrap();
        assert!(s.ask(Some(3)).unwrap().is_none(), "3 RUNNING use the budget");
        s.tell(a.number, 0.1, Value::Null).unwrap();
        s.prune(b.number).unwrap();
        assert!(s.ask(Some(3)).unwrap().is_none(), "COMPLETE and PRUNED still count");
        s.fail(c.number, "boom").unwrap();
        let d = s.ask(Some(3)).unwrap().expect("a failed trial frees its slot");
        assert_eq!(d.number, 3);
        assert!(s.ask(Some(3)).unwrap().is_none());
        assert!(s.ask(Some(5)).unwrap().is_some(), "a larger budget goes on");
        assert!(s.ask(Some(0)).unwrap().is_none());
    }

    #[test]
    fn threads_with_their_own_study_share_one_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("study.sqlite");
        const N: usize = 24;
        let handles: Vec<_> = (0..4)
            .map(|_| {
                let path = path.clone();
                std::thread::spawn(move || {
                    let s = open(&path);
                    let mut mine = Vec::new();
                    while let Some(t) = s.ask(Some(N)).unwrap() {
                        s.report(t.number, 0, 0.0).unwrap();
                        s.tell(t.number, objective(&t.params), Value::Null).unwrap();
                        mine.push(t.number);
                    }
                    mine
                })
            })
            .collect();
        let mut all: Vec<u64> = handles.into_iter().flat_map(|h| h.join().unwrap()).collect();
        all.sort_unstable();
        assert_eq!(all, (0..N as u64).collect::<Vec<_>>());
        let s = open(&path);
        assert_eq!(s.counts().unwrap().complete, N);
        assert_eq!(s.trials().unwrap().len(), N);
    }

    /// Entry point of the worker processes of `processes_share_one_file`; does nothing unless
    /// that test started it.
    #[test]
    #[ignore = "worker process for processes_share_one_file"]
    fn worker_process() {
        let Ok(db) = std::env::var("CHECKUP_TUNE_WORKER_DB") else {
            return;
        };
        let n: usize = std::env::var("CHECKUP_TUNE_WORKER_N").unwrap().parse().unwrap();
        let s = open(Path::new(&db));
        if std::env::var_os("CHECKUP_TUNE_WORKER_CRASH").is_some() {
            // Take a trial and die without a word, like a killed trainer.
            s.ask(Some(n)).unwrap().unwrap();
            std::process::exit(0);
        }
        while let Some(t) = s.ask(Some(n)).unwrap() {
            s.tell(t.number, objective(&t.params), json!({"pid": std::process::id()})).unwrap();
        }
    }

    #[test]
    fn processes_share_one_file_and_a_dead_workers_trial_is_rerun() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("study.sqlite");
        const N: usize = 20;
        let exe = std::env::current_exe().unwrap();
        let worker = |crash: bool| {
            let mut cmd = std::process::Command::new(&exe);
            cmd.args(["--exact", "tune::study::tests::worker_process", "--ignored", "--test-threads=1"])
                .env("CHECKUP_TUNE_WORKER_DB", &path)
                .env("CHECKUP_TUNE_WORKER_N", N.to_string())
                .stdout(std::process::Stdio::null());
            if crash {
                cmd.env("CHECKUP_TUNE_WORKER_CRASH", "1");
            }
            cmd.spawn().unwrap()
        };
        let status = worker(true).wait().unwrap();
        assert!(status.success());
        let children: Vec<_> = (0..3).map(|_| worker(false)).collect();
        for mut c in children {
            assert!(c.wait().unwrap().success());
        }
        let s = open(&path);
        let t = s.trials().unwrap();
        let c = s.counts().unwrap();
        assert_eq!((c.complete, c.failed, c.running), (N, 1, 0), "{c:?}");
        assert_eq!(t.len(), N + 1);
        assert!(t.iter().enumerate().all(|(i, t)| t.number == i as u64));
        assert_eq!(t[0].state, TrialState::Failed, "the crashed worker's trial");
        assert!(t[0].message.as_deref().unwrap().contains("gone"));
        let pids: std::collections::BTreeSet<u64> = t[1..].iter().map(|t| t.attrs["pid"].as_u64().unwrap()).collect();
        assert!(!pids.is_empty() && pids.len() <= 3);
    }

    #[test]
    fn should_prune_compares_with_completed_trials() {
        let dir = tempfile::tempdir().unwrap();
        let s = open(&dir.path().join("s.db"));
        for end in [0.5, 0.6, 0.7, 0.8, 0.9] {
            let t = s.ask(None).unwrap().unwrap();
            s.report(t.number, 0, end / 2.0).unwrap();
            s.report(t.number, 1, end).unwrap();
            s.tell(t.number, end, Value::Null).unwrap();
        }
        // A pruned trial with a high curve is not a reference (only COMPLETE ones are).
        let p = s.ask(None).unwrap().unwrap();
        s.report(p.number, 1, 5.0).unwrap();
        s.prune(p.number).unwrap();
        let pruner = MedianPruner::default();
        let t = s.ask(None).unwrap().unwrap();
        assert!(!s.should_prune(t.number, &pruner).unwrap(), "nothing reported yet");
        s.report(t.number, 0, 0.4).unwrap(); // median at step 0 is 0.35
        assert!(!s.should_prune(t.number, &pruner).unwrap());
        s.report(t.number, 1, 0.65).unwrap(); // best so far 0.65 < median 0.7
        assert!(s.should_prune(t.number, &pruner).unwrap());
    }

    #[test]
    fn optimize_reruns_failures_prunes_and_stops_at_the_failure_limit() {
        let dir = tempfile::tempdir().unwrap();
        let s = open(&dir.path().join("s.db"));
        let mut calls = 0;
        let mut ended = Vec::new();
        let sum = s
            .optimize(
                6,
                3,
                |study, trial| {
                    calls += 1;
                    study.report(trial.number, 0, 0.1).unwrap();
                    match calls {
                        2 | 4 => Err(format!("crash {calls}")),
                        3 => Ok(Outcome::Pruned),
                        _ => Ok(Outcome::Complete { value: objective(&trial.params), attrs: json!({"call": calls}) }),
                    }
                },
                &mut |t| ended.push((t.number, t.state)),
            )
            .unwrap();
        assert_eq!(sum, OptimizeSummary { complete: 5, pruned: 1, failed: 2, interrupted: false });
        assert_eq!(ended.len(), 8, "every trial is reported once, in its final state");
        assert_eq!(ended[2], (2, TrialState::Pruned));
        assert_eq!(s.counts().unwrap().finished(), 6);
        assert_eq!(s.trial(1).unwrap().message.as_deref(), Some("crash 2"));

        let s2 = Study::open(
            &dir.path().join("s.db"),
            "other",
            &SearchSpace::paper(),
            Direction::Maximize,
            TpeSettings::default(),
        )
        .unwrap();
        let e = s2.optimize(10, 2, |_, _| Err::<Outcome, _>("always"), &mut |_| {}).unwrap_err();
        assert!(matches!(e, StudyError::TooManyFailures { failures: 3, limit: 2, .. }), "{e}");
        assert_eq!(s2.counts().unwrap().failed, 3);
        assert_eq!(s2.counts().unwrap().running, 0);
        // An interrupted trial is FAILED with its message and ends the loop at once.
        let sum = s2
            .optimize(
                10,
                5,
                |_, _| Ok::<_, String>(Outcome::Interrupted("interrupted by the user".into())),
                &mut |_| {},
            )
            .unwrap();
        assert_eq!((sum.failed, sum.interrupted), (1, true));
        assert_eq!(s2.trials().unwrap().last().unwrap().message.as_deref(), Some("interrupted by the user"));
    }

    #[test]
    fn best_follows_direction_and_exports_are_complete() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.db");
        let s = Study::open(&path, "m", &SearchSpace::paper(), Direction::Minimize, TpeSettings::default()).unwrap();
        assert!(s.best().unwrap().is_none());
        for v in [0.3, 0.1, 0.2, 0.1] {
            let t = s.ask(None).unwrap().unwrap();
            s.tell(t.number, v, Value::Null).unwrap();
        }
        let failed = s.ask(None).unwrap().unwrap();
        s.fail(failed.number, "a, \"quoted\" message").unwrap();
        assert_eq!(s.best().unwrap().unwrap().number, 1, "earliest of the tied best");

        let lines: Vec<String> = s.trials().unwrap().iter().map(Trial::summary_line).collect();
        assert_eq!(lines.len(), 5);
        assert!(lines[1].starts_with("#1 COMPLETE value=0.100000 hidden="), "{}", lines[1]);
        assert!(lines[4].contains("FAILED") && lines[4].contains("quoted"));

        let csv_path = dir.path().join("trials.csv");
        s.export_csv(&csv_path).unwrap();
        let mut r = csv::Reader::from_path(&csv_path).unwrap();
        let header = r.headers().unwrap().clone();
        assert_eq!(&header[3], "param_hidden");
        let rows: Vec<csv::StringRecord> = r.records().map(|x| x.unwrap()).collect();
        assert_eq!(rows.len(), 5);
        assert_eq!(&rows[1][2], "0.1");
        let msg_col = header.iter().position(|h| h == "message").unwrap();
        assert_eq!(&rows[4][msg_col], "a, \"quoted\" message");
        let lr_col = header.iter().position(|h| h == "param_lr").unwrap();
        let lr: f64 = rows[0][lr_col].parse().unwrap();
        assert_eq!(ParamValue::Float(lr), s.trial(0).unwrap().params["lr"]);
    }
}
