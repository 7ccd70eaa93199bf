//! A persistent study: the trials of one hyper-parameter search in a shared store, a SQLite
//! file (the default) or a PostgreSQL database (for workers on several machines; see
//! [`crate::store`]).
//!
//! Why a database: a study must survive a crash at any point (training one trial takes minutes
//! to hours) and several `checkup tune` processes, on one machine or many, may share one
//! study. Each change is one transaction, committed the moment it happens; writers of a study
//! are serialised (SQLite: `BEGIN IMMEDIATE` on the file, with a busy timeout; PostgreSQL: an
//! advisory lock per study), so claiming a trial number, checking the budget and recording the
//! new trial happen as one step for all workers together. A SQLite study stays in
//! rollback-journal mode (no `-wal` files to lose when the study file is copied); the atomic-
//! rename rule for checkup's output files does not apply to the database itself, whose journal
//! is the atomicity mechanism; exports ([`Study::export_csv`]) go through
//! [`crate::fsutil::write_atomic`].
//!
//! Trial budget: [`Study::ask`]`(Some(n))` hands out a trial only while fewer than `n` trials
//! are COMPLETE, PRUNED or RUNNING in total, across all processes. FAILED trials do not count,
//! so a failed trial is re-run and a study driven to `n` ends with `n` finished (COMPLETE or
//! PRUNED) trials, which is what `checkup tune --trials N` promises; numbers have no gaps, and
//! every number beyond the `n` finished ones is a FAILED trial. (Optuna's `n_trials` instead
//! counts the trials a process started, failures included.) Because a failure frees a slot, an
//! objective that always fails would loop forever: [`Study::optimize`] takes a failure limit.
//!
//! Dead workers, two ways (both on open and on every `ask`, under the study's write lock):
//! * RUNNING trials whose owner process is known to be dead (same host; see `tune::owner`)
//!   are marked FAILED at once;
//! * with [`StudyOptions::heartbeat_timeout`], RUNNING trials of any host whose heartbeat is
//!   older than the timeout are marked FAILED, as Optuna's RDB storage does with its heartbeat
//!   grace period: the cure for a worker on another machine that was killed or lost its
//!   network. [`Study::optimize`] then beats each trial's heartbeat from a thread (with its own
//!   connection) every quarter of the timeout, so a long epoch does not look like a death. Hosts
//!   must agree on the time (NTP) to well within the timeout.
//!
//! A lost connection (PostgreSQL) is retried with back-off for [`StudyOptions::retry`]; a
//! transaction is rerun whole, and a rerun that finds its trial already in the state it was
//! writing takes that as done (the first attempt committed, its reply was lost). After the
//! retry time the call fails with [`StudyError::Db`] saying so; a finished trial is never lost,
//! since a trial is only reported finished once its transaction committed.
//!
//! Layout: table `studies` (name, direction, search space as JSON), `trials` (one row per trial:
//! state, value, attributes as JSON, times, heartbeat, owner, message), `trial_params` (one row
//! per parameter) and `trial_intermediate` (one row per reported step); see
//! `tune::schema`.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fmt::Display;
use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use serde_json::Value;

use super::owner::{self, Liveness, ProcessId};
use super::pruner::MedianPruner;
use super::schema::{STUDY_LOCK, STUDY_SCHEMA};
use super::space::{ParamValue, Params, SearchSpace, SpaceError};
use super::tpe::{TpeError, TpeSampler, TpeSettings};
use super::trial::{Direction, Owner, Trial, TrialState, format_unix_utc};
use crate::store::{self, DbError, Dialect, Location, Mode, RetryPolicy, Row, SchemaError, Store, Tx, Val, vals};

/// Errors of a study. Messages name the study's location (file or URL) and, where there is
/// one, the trial.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error("study {at}: {source}")]
    Db {
        at: String,
        #[source]
        source: DbError,
    },
    #[error(
        "study '{name}' in {at} was created with a different search space ({diff}); \
         use a new study name or file to search another space"
    )]
    SpaceMismatch { at: String, name: String, diff: String },
    #[error("study '{name}' in {at} was created to {stored}, not to {given}")]
    DirectionMismatch { at: String, name: String, stored: Direction, given: Direction },
    #[error("study {at} has schema version {found}; this checkup reads version {known}")]
    SchemaVersion { at: String, found: String, known: usize },
    #[error("study '{name}' in {at} has no trial #{number}")]
    UnknownTrial { at: String, name: String, number: u64 },
    #[error("trial #{number} of study '{name}' in {at} is {state}, not RUNNING")]
    NotRunning { at: String, name: String, number: u64, state: TrialState },
    #[error("trial #{number}: attributes must be a JSON object or null, got {found}")]
    AttrsNotObject { number: u64, found: String },
    #[error("study {at}: trial #{number}: corrupt {what}: {detail}")]
    Corrupt { at: String, number: i64, what: &'static str, detail: String },
    #[error("{0}")]
    Space(#[from] SpaceError),
    #[error("{0}")]
    Tpe(#[from] TpeError),
    #[error("writing {}: {source}", path.display())]
    Io {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("study '{name}': {failures} trials failed in this run (limit {limit}); last error: {last}")]
    TooManyFailures { name: String, failures: usize, limit: usize, last: String },
    #[error("study {at}: {what}")]
    Invalid { at: String, what: String },
}

type Result<T, E = StudyError> = std::result::Result<T, E>;

/// A store error inside a transaction, before the location is attached.
enum TxError {
    Db(DbError),
    Study(StudyError),
}

impl From<DbError> for TxError {
    fn from(e: DbError) -> Self {
        TxError::Db(e)
    }
}
impl From<StudyError> for TxError {
    fn from(e: StudyError) -> Self {
        TxError::Study(e)
    }
}
impl From<TpeError> for TxError {
    fn from(e: TpeError) -> Self {
        TxError::Study(e.into())
    }
}

type TxResult<T> = std::result::Result<T, TxError>;

/// Trial numbers are `u64` in the API and 64-bit signed integers in the store; no study gets
/// near 2^63.
fn sql_num(n: u64) -> i64 {
    i64::try_from(n).unwrap_or(i64::MAX)
}

/// How a study connects and watches its workers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StudyOptions {
    /// Mark FAILED a RUNNING trial (of any host) whose heartbeat is older than this; `None`:
    /// only trials of dead processes on this host (and [`Study::fail_stale`] by hand).
    pub heartbeat_timeout: Option<Duration>,
    /// How long a lost database connection is retried before the call fails.
    pub retry: RetryPolicy,
    /// How long a SQLite writer waits for the file's lock.
    pub busy_timeout: Duration,
}

impl Default for StudyOptions {
    fn default() -> Self {
        StudyOptions { heartbeat_timeout: None, retry: RetryPolicy::default(), busy_timeout: Duration::from_secs(60) }
    }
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

/// An open study. One per thread: it holds its own connection; any number of `Study` values,
/// in any number of threads, processes or machines, may work on one study at once.
pub struct Study {
    store: RefCell<Box<dyn Store>>,
    location: Location,
    at: String,
    name: String,
    study_id: i64,
    space: SearchSpace,
    direction: Direction,
    sampler: TpeSampler,
    me: ProcessId,
    options: StudyOptions,
}

impl std::fmt::Debug for Study {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Study")
            .field("location", &self.at)
            .field("name", &self.name)
            .field("direction", &self.direction)
            .finish_non_exhaustive()
    }
}

/// The study's advisory lock id: study ids are small serial numbers.
fn lock_id(study_id: i64) -> i32 {
    (study_id & 0x7fff_ffff) as i32
}

impl Study {
    /// Opens (creating if needed) the study `name` in the SQLite file `path`, with default
    /// [`StudyOptions`]; see [`Study::open_at`].
    pub fn open(
        path: &Path,
        name: &str,
        space: &SearchSpace,
        direction: Direction,
        sampler: TpeSettings,
    ) -> Result<Study> {
        Study::open_at(&Location::from(path), name, space, direction, sampler, StudyOptions::default())
    }

    /// Opens (creating if needed) the study `name` at `location`: a SQLite file or a
    /// PostgreSQL database, whose tables are created or migrated first.
    ///
    /// A new study stores `space` and `direction`; an existing one must have been created with
    /// the same ones (else [`StudyError::SpaceMismatch`] / [`StudyError::DirectionMismatch`]).
    /// The sampler settings are not stored: they may change between runs (e.g. another seed).
    /// RUNNING trials of dead owner processes (and, with a heartbeat timeout, of silent ones)
    /// are marked FAILED. A PostgreSQL server that cannot be reached is an error at once.
    pub fn open_at(
        location: &Location,
        name: &str,
        space: &SearchSpace,
        direction: Direction,
        sampler: TpeSettings,
        options: StudyOptions,
    ) -> Result<Study> {
        space.validate()?;
        let sampler = TpeSampler::new(sampler)?;
        let at = location.to_string();
        if name.is_empty() {
            return Err(StudyError::Invalid { at, what: "a study name must not be empty".into() });
        }
        if let Location::Sqlite(path) = location {
            // SQLite would block opening a FIFO, or write into a device: only a regular file
            // or a new name is a study file.
            crate::fsutil::check_writable_target(path)
                .map_err(|source| StudyError::Io { path: path.to_owned(), source })?;
        }
        let store = store::open(location, options.busy_timeout, options.retry)
            .map_err(|source| StudyError::Db { at: at.clone(), source })?;
        let space_json = serde_json::to_string(space).unwrap_or_default();
        let mut study = Study {
            store: RefCell::new(store),
            location: location.clone(),
            at,
            name: name.to_owned(),
            study_id: 0,
            space: space.clone(),
            direction,
            sampler,
            me: owner::current(),
            options,
        };
        study.study_id = study.transaction(Mode::Write, |s, tx| {
            STUDY_SCHEMA.migrate(tx).map_err(|e| match e {
                SchemaError::Db(e) => TxError::Db(e),
                SchemaError::Newer { found, known } => {
                    TxError::Study(StudyError::SchemaVersion { at: s.at.clone(), found, known })
                }
            })?;
            tx.exec(
                "INSERT INTO studies (name, direction, space, created_unix) VALUES (?1, ?2, ?3, ?4)
                 ON CONFLICT (name) DO NOTHING",
                &vals![name, direction.as_str(), &space_json, store::now_unix()],
            )?;
            let row = tx.query_one("SELECT study_id, direction, space FROM studies WHERE name = ?1", &vals![name])?;
            s.check_same(&row.text(1)?, &row.text(2)?, &space_json)?;
            Ok(row.i64(0)?)
        })?;
        study.write(|s, tx| s.reap(tx))?;
        Ok(study)
    }

    /// Runs `f` as one transaction (rerun on a lost connection; see [`crate::store`]).
    fn transaction<T>(&self, mode: Mode, mut f: impl FnMut(&Study, &mut dyn Tx) -> TxResult<T>) -> Result<T> {
        let mut store = self.store.borrow_mut();
        store::transaction(&mut **store, mode, |tx| f(self, tx)).map_err(|e| match e {
            TxError::Db(source) => StudyError::Db { at: self.at.clone(), source },
            TxError::Study(e) => e,
        })
    }

    /// A write transaction holding the study's lock.
    fn write<T>(&self, mut f: impl FnMut(&Study, &mut dyn Tx) -> TxResult<T>) -> Result<T> {
        self.transaction(Mode::Write, |s, tx| {
            tx.lock(STUDY_LOCK, lock_id(s.study_id))?;
            f(s, tx)
        })
    }

    /// A read transaction: one consistent state of the study.
    fn read<T>(&self, f: impl FnMut(&Study, &mut dyn Tx) -> TxResult<T>) -> Result<T> {
        self.transaction(Mode::Read, f)
    }

    fn corrupt(&self, number: i64, what: &'static str, detail: String) -> StudyError {
        StudyError::Corrupt { at: self.at.clone(), number, what, detail }
    }

    /// Compares the stored direction and space with the ones given to `open`.
    fn check_same(&self, stored_dir: &str, stored_space: &str, given_space: &str) -> Result<()> {
        let stored: Direction = stored_dir.parse().map_err(|e| self.corrupt(-1, "study direction", format!("{e}")))?;
        if stored != self.direction {
            return Err(StudyError::DirectionMismatch {
                at: self.at.clone(),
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
            serde_json::from_str(stored_space).map_err(|e| self.corrupt(-1, "search space", e.to_string()))?;
        if parsed == self.space {
            return Ok(());
        }
        Err(StudyError::SpaceMismatch { at: self.at.clone(), name: self.name.clone(), diff: parsed.diff(&self.space) })
    }

    /// Marks FAILED the RUNNING trials whose owner process is dead or, with a heartbeat
    /// timeout, whose heartbeat is older than it; returns their numbers.
    fn reap(&self, tx: &mut dyn Tx) -> TxResult<Vec<u64>> {
        let running = tx.query(
            "SELECT number, owner_host, owner_pid, owner_token, started_unix, heartbeat_unix FROM trials
             WHERE study_id = ?1 AND state = 'RUNNING' ORDER BY number",
            &vals![self.study_id],
        )?;
        let mut reaped = Vec::new();
        let now = store::now_unix();
        for r in running {
            let (number, host, pid, token) = (r.i64(0)?, r.text(1)?, r.i64(2)?, r.text(3)?);
            let (started, beat) = (r.f64(4)?, r.f64(5)?);
            let pid_u32 = u32::try_from(pid).unwrap_or(u32::MAX);
            let msg = if owner::liveness(&self.me, &host, pid_u32, &token) == Liveness::Dead {
                format!(
                    "owner process {pid} on {host} is gone; marked FAILED by process {} at {}",
                    self.me.pid,
                    format_unix_utc(now)
                )
            } else if let Some(limit) = self.options.heartbeat_timeout
                && now - beat > limit.as_secs_f64()
            {
                format!(
                    "no heartbeat from process {pid} on {host} for {:.0} s (timeout {:.0} s); \
                     marked FAILED by process {} on {} at {}",
                    now - beat,
                    limit.as_secs_f64(),
                    self.me.pid,
                    self.me.host,
                    format_unix_utc(now)
                )
            } else {
                continue;
            };
            tracing::warn!(study = %self.name, trial = number, "{msg}");
            tx.exec(
                "UPDATE trials SET state = 'FAILED', finished_unix = ?3, duration_s = ?4,
                 message = ?5 WHERE study_id = ?1 AND number = ?2 AND state = 'RUNNING'",
                &vals![self.study_id, number, now, now - started, msg],
            )?;
            reaped.push(number as u64);
        }
        Ok(reaped)
    }

    /// Starts a new trial: atomically (one transaction under the study's lock, for all workers
    /// together) fails dead workers' trials, checks the budget (fewer than `max_trials` trials
    /// COMPLETE, PRUNED or RUNNING; `None` = no limit), takes the next number, samples its
    /// parameters from all trials (finished ones, and RUNNING ones for a constant liar) and
    /// records it as RUNNING, owned by this process. `Ok(None)` when the budget is used up.
    pub fn ask(&self, max_trials: Option<usize>) -> Result<Option<Trial>> {
        self.write(|s, tx| {
            s.reap(tx)?;
            if let Some(max) = max_trials {
                let used = tx
                    .query_one(
                        "SELECT COUNT(*) FROM trials WHERE study_id = ?1
                         AND state IN ('RUNNING', 'COMPLETE', 'PRUNED')",
                        &vals![s.study_id],
                    )?
                    .i64(0)?;
                if used as u64 >= max as u64 {
                    return Ok(None);
                }
            }
            let next = tx
                .query_one("SELECT COALESCE(MAX(number) + 1, 0) FROM trials WHERE study_id = ?1", &vals![s.study_id])?
                .i64(0)?;
            let number = next as u64;
            let history = s.load(tx, None, false)?;
            let params = s.sampler.sample(&s.space, &history, number, s.direction)?;
            let now = store::now_unix();
            tx.exec(
                "INSERT INTO trials (study_id, number, state, started_unix, heartbeat_unix,
                                     owner_host, owner_pid, owner_token)
                 VALUES (?1, ?2, 'RUNNING', ?3, ?3, ?4, ?5, ?6)",
                &vals![s.study_id, next, now, &s.me.host, i64::from(s.me.pid), &s.me.token],
            )?;
            for (name, v) in &params {
                let v = match v {
                    ParamValue::Int(i) => Val::Int(*i),
                    ParamValue::Float(f) => Val::Real(*f),
                    ParamValue::Str(t) => Val::Text(t.clone()),
                };
                match tx.dialect() {
                    Dialect::Sqlite => tx.exec(
                        "INSERT INTO trial_params (study_id, number, name, value) VALUES (?1, ?2, ?3, ?4)",
                        &[Val::Int(s.study_id), Val::Int(next), name.into(), v],
                    )?,
                    Dialect::Postgres => {
                        let mut typed = [Val::Null, Val::Null, Val::Null];
                        let k = match v {
                            Val::Int(_) => 0,
                            Val::Real(_) => 1,
                            _ => 2,
                        };
                        typed[k] = v;
                        let [i, f, t] = typed;
                        tx.exec(
                            "INSERT INTO trial_params (study_id, number, name, int_value, float_value, text_value)
                             VALUES (?1, ?2, ?3, ?4::BIGINT, ?5::DOUBLE PRECISION, ?6::TEXT)",
                            &[Val::Int(s.study_id), Val::Int(next), name.into(), i, f, t],
                        )?
                    }
                };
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

    /// The start time and attributes of a trial that must be RUNNING. On a rerun after a lost
    /// connection, a trial found in `done_as` (the state the lost attempt was writing) yields
    /// `None`: that attempt committed.
    fn running(&self, tx: &mut dyn Tx, number: u64, done_as: Option<TrialState>) -> TxResult<Option<(f64, Value)>> {
        let (state, started, attrs) = self.state_of(tx, number)?;
        if state != TrialState::Running {
            if tx.is_retry() && done_as == Some(state) {
                return Ok(None);
            }
            return Err(StudyError::NotRunning { at: self.at.clone(), name: self.name.clone(), number, state }.into());
        }
        Ok(Some((started, attrs)))
    }

    fn state_of(&self, tx: &mut dyn Tx, number: u64) -> TxResult<(TrialState, f64, Value)> {
        let row = tx.query_opt(
            "SELECT state, started_unix, attrs FROM trials WHERE study_id = ?1 AND number = ?2",
            &vals![self.study_id, sql_num(number)],
        )?;
        let Some(row) = row else {
            return Err(StudyError::UnknownTrial { at: self.at.clone(), name: self.name.clone(), number }.into());
        };
        let n = sql_num(number);
        let state = row.text(0)?.parse().map_err(|e| self.corrupt(n, "state", format!("{e}")))?;
        let attrs = serde_json::from_str(&row.text(2)?).map_err(|e| self.corrupt(n, "attrs", e.to_string()))?;
        Ok((state, row.f64(1)?, attrs))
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
        let (state, val, msg) = if value.is_finite() {
            (TrialState::Complete, Some(value), None)
        } else {
            (TrialState::Failed, None, Some(format!("objective value {value} is not finite")))
        };
        self.write(|s, tx| {
            let Some((started, old)) = s.running(tx, number, Some(state))? else {
                return Ok(state);
            };
            let attrs = Self::merge_attrs(number, old, attrs.clone())?;
            let now = store::now_unix();
            tx.exec(
                "UPDATE trials SET state = ?3, value = ?4, attrs = ?5, finished_unix = ?6,
                 duration_s = ?7, heartbeat_unix = ?6, message = ?8
                 WHERE study_id = ?1 AND number = ?2",
                &vals![s.study_id, sql_num(number), state.as_str(), val, attrs, now, now - started, msg.clone()],
            )?;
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
            let Some((started, _)) = s.running(tx, number, Some(state))? else {
                return Ok(());
            };
            let last: Option<f64> = if state == TrialState::Pruned {
                tx.query_opt(
                    "SELECT value FROM trial_intermediate WHERE study_id = ?1 AND number = ?2
                     ORDER BY step DESC LIMIT 1",
                    &vals![s.study_id, sql_num(number)],
                )?
                .map(|r| r.opt_f64(0))
                .transpose()?
                .flatten()
            } else {
                None
            };
            let now = store::now_unix();
            tx.exec(
                "UPDATE trials SET state = ?3, value = ?4, finished_unix = ?5, duration_s = ?6,
                 heartbeat_unix = ?5, message = ?7 WHERE study_id = ?1 AND number = ?2",
                &vals![s.study_id, sql_num(number), state.as_str(), last, now, now - started, msg],
            )?;
            Ok(())
        })
    }

    /// Records the intermediate value of a RUNNING trial at `step` (e.g. the validation loss
    /// after an epoch), replacing an earlier report of the same step; also refreshes the
    /// trial's heartbeat. NaN is stored as NULL and read back as NaN.
    pub fn report(&self, number: u64, step: u64, value: f64) -> Result<()> {
        self.write(|s, tx| {
            s.running(tx, number, None)?;
            let v = (!value.is_nan()).then_some(value);
            tx.exec(
                "INSERT INTO trial_intermediate (study_id, number, step, value) VALUES (?1, ?2, ?3, ?4)
                 ON CONFLICT (study_id, number, step) DO UPDATE SET value = excluded.value",
                &vals![s.study_id, sql_num(number), sql_num(step), v],
            )?;
            s.touch(tx, number)
        })
    }

    fn touch(&self, tx: &mut dyn Tx, number: u64) -> TxResult<()> {
        tx.exec(
            "UPDATE trials SET heartbeat_unix = ?3 WHERE study_id = ?1 AND number = ?2",
            &vals![self.study_id, sql_num(number), store::now_unix()],
        )?;
        Ok(())
    }

    /// Refreshes the heartbeat of a RUNNING trial (for long steps without a `report`), which
    /// the heartbeat timeout and [`Study::fail_stale`] look at.
    pub fn heartbeat(&self, number: u64) -> Result<()> {
        self.write(|s, tx| {
            s.running(tx, number, None)?;
            s.touch(tx, number)
        })
    }

    /// Marks FAILED every RUNNING trial (any host) whose heartbeat is older than `older_than`:
    /// the manual cure for trials of a worker on another machine that died. Returns their
    /// numbers.
    pub fn fail_stale(&self, older_than: Duration) -> Result<Vec<u64>> {
        self.write(|s, tx| {
            let now = store::now_unix();
            let limit = now - older_than.as_secs_f64();
            let stale = tx.query(
                "SELECT number, started_unix, owner_host, owner_pid FROM trials
                 WHERE study_id = ?1 AND state = 'RUNNING' AND heartbeat_unix < ?2 ORDER BY number",
                &vals![s.study_id, limit],
            )?;
            let mut out = Vec::new();
            for r in stale {
                let (number, started, host, pid) = (r.i64(0)?, r.f64(1)?, r.text(2)?, r.i64(3)?);
                let msg =
                    format!("no heartbeat from process {pid} on {host} for over {:.0} s", older_than.as_secs_f64());
                tx.exec(
                    "UPDATE trials SET state = 'FAILED', finished_unix = ?3, duration_s = ?4,
                     message = ?5 WHERE study_id = ?1 AND number = ?2",
                    &vals![s.study_id, number, now, now - started, msg],
                )?;
                out.push(number as u64);
            }
            Ok(out)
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
            at: self.at.clone(),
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
            let rows =
                tx.query("SELECT state, COUNT(*) FROM trials WHERE study_id = ?1 GROUP BY state", &vals![s.study_id])?;
            let mut c = StateCounts::default();
            for r in rows {
                let n = r.i64(1)? as usize;
                match r.text(0)?.parse() {
                    Ok(TrialState::Running) => c.running = n,
                    Ok(TrialState::Complete) => c.complete = n,
                    Ok(TrialState::Failed) => c.failed = n,
                    Ok(TrialState::Pruned) => c.pruned = n,
                    Err(e) => return Err(s.corrupt(-1, "state", e.to_string()).into()),
                }
            }
            Ok(c)
        })
    }

    /// Loads the trials (all, or those in `states`) in number order.
    fn load(&self, tx: &mut dyn Tx, states: Option<&[TrialState]>, with_intermediate: bool) -> TxResult<Vec<Trial>> {
        let rows = tx.query(
            "SELECT number, state, value, attrs, started_unix, finished_unix, duration_s,
                    owner_host, owner_pid, message
             FROM trials WHERE study_id = ?1 ORDER BY number",
            &vals![self.study_id],
        )?;
        let mut params = self.load_params(tx)?;
        let mut inter = if with_intermediate { self.load_intermediate(tx, None)? } else { BTreeMap::new() };
        let mut out = Vec::with_capacity(rows.len());
        for r in rows {
            let number = r.i64(0)?;
            let state: TrialState = r.text(1)?.parse().map_err(|e| self.corrupt(number, "state", format!("{e}")))?;
            if states.is_some_and(|s| !s.contains(&state)) {
                continue;
            }
            let attrs: Value =
                serde_json::from_str(&r.text(3)?).map_err(|e| self.corrupt(number, "attrs", e.to_string()))?;
            let n = number as u64;
            out.push(Trial {
                number: n,
                state,
                params: params.remove(&n).unwrap_or_default(),
                value: r.opt_f64(2)?,
                attrs,
                intermediate: inter.remove(&n).unwrap_or_default(),
                started_unix: r.f64(4)?,
                finished_unix: r.opt_f64(5)?,
                duration_s: r.opt_f64(6)?,
                owner: Owner { host: r.text(7)?, pid: u32::try_from(r.i64(8)?).unwrap_or(u32::MAX) },
                message: r.opt_text(9)?,
            });
        }
        Ok(out)
    }

    fn load_params(&self, tx: &mut dyn Tx) -> TxResult<BTreeMap<u64, Params>> {
        let rows = match tx.dialect() {
            Dialect::Sqlite => tx.query(
                "SELECT number, name, value FROM trial_params WHERE study_id = ?1 ORDER BY number, name",
                &vals![self.study_id],
            )?,
            Dialect::Postgres => tx
                .query(
                    "SELECT number, name, int_value, float_value, text_value FROM trial_params
                     WHERE study_id = ?1 ORDER BY number, name",
                    &vals![self.study_id],
                )?
                .into_iter()
                .map(|Row(mut v)| {
                    let value = v.drain(2..).find(|x| *x != Val::Null).unwrap_or(Val::Null);
                    v.push(value);
                    Row(v)
                })
                .collect(),
        };
        let mut out: BTreeMap<u64, Params> = BTreeMap::new();
        for r in rows {
            let number = r.i64(0)?;
            let name = r.text(1)?;
            let v = match r.val(2)? {
                Val::Int(i) => ParamValue::Int(*i),
                Val::Real(f) => ParamValue::Float(*f),
                Val::Text(t) => ParamValue::Str(t.clone()),
                Val::Null => return Err(self.corrupt(number, "parameter", format!("'{name}' has no value")).into()),
            };
            out.entry(number as u64).or_default().insert(name, v);
        }
        Ok(out)
    }

    fn load_intermediate(&self, tx: &mut dyn Tx, only: Option<u64>) -> TxResult<BTreeMap<u64, BTreeMap<u64, f64>>> {
        let rows = match only {
            Some(n) => tx.query(
                "SELECT number, step, value FROM trial_intermediate
                 WHERE study_id = ?1 AND number = ?2 ORDER BY number, step",
                &vals![self.study_id, sql_num(n)],
            )?,
            None => tx.query(
                "SELECT number, step, value FROM trial_intermediate WHERE study_id = ?1 ORDER BY number, step",
                &vals![self.study_id],
            )?,
        };
        let mut out: BTreeMap<u64, BTreeMap<u64, f64>> = BTreeMap::new();
        for r in rows {
            out.entry(r.i64(0)? as u64).or_default().insert(r.i64(1)? as u64, r.opt_f64(2)?.unwrap_or(f64::NAN));
        }
        Ok(out)
    }

    /// Beats trial `number`'s heartbeat from a thread with its own connection every `every`,
    /// until the returned guard is dropped. Errors are logged, not fatal: a missed beat only
    /// matters once the timeout has passed, and the main connection's retry handles an outage.
    fn beat_in_background(&self, number: u64, every: Duration) -> Beater {
        let (stop, stopped) = mpsc::channel::<()>();
        let (location, options, study_id, name) =
            (self.location.clone(), self.options, self.study_id, self.name.clone());
        let handle = std::thread::spawn(move || {
            let no_retry = RetryPolicy { retry_for: Duration::ZERO, ..options.retry };
            let mut store: Option<Box<dyn Store>> = None;
            loop {
                match stopped.recv_timeout(every) {
                    Err(mpsc::RecvTimeoutError::Timeout) => {}
                    _ => return,
                }
                if store.is_none() {
                    store = store::open(&location, options.busy_timeout, no_retry)
                        .map_err(|e| tracing::warn!(study = %name, trial = number, "heartbeat: {e}"))
                        .ok();
                }
                let Some(s) = store.as_mut() else { continue };
                let r = store::transaction::<_, DbError>(&mut **s, Mode::Write, |tx| {
                    tx.exec(
                        "UPDATE trials SET heartbeat_unix = ?3 WHERE study_id = ?1 AND number = ?2
                         AND state = 'RUNNING'",
                        &vals![study_id, sql_num(number), store::now_unix()],
                    )
                });
                match r {
                    Ok(0) => return, // finished, or failed by another worker
                    Ok(_) => {}
                    Err(e) => {
                        tracing::warn!(study = %name, trial = number, "heartbeat: {e}");
                        if matches!(e, DbError::Connection(_) | DbError::Lost { .. }) {
                            store = None;
                        }
                    }
                }
            }
        });
        Beater { stop: Some(stop), handle: Some(handle) }
    }

    /// Runs trials until the study has `max_trials` trials COMPLETE, PRUNED or RUNNING (see
    /// the module docs): asks, calls `objective(study, trial)`, records its outcome and calls
    /// `ended` with the trial in its final state. An `Err` marks the trial FAILED with the
    /// error's message and the loop goes on, up to `max_failures` failures in this call
    /// ([`StudyError::TooManyFailures`] after that); [`Outcome::Interrupted`] marks it FAILED and
    /// ends the loop. The one optimisation loop of checkup (`checkup tune` and `experiment`).
    /// With a heartbeat timeout, each trial's heartbeat is beaten from a thread meanwhile.
    ///
    /// A trial that another worker marked FAILED meanwhile (its heartbeat was missed, e.g.
    /// while the database was unreachable for longer than the timeout) keeps that state: the
    /// result is dropped with a warning and the loop goes on, as Optuna does. A store error
    /// (e.g. the connection stayed lost past the retry time) ends the loop with that error.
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
            let beater = self
                .options
                .heartbeat_timeout
                .map(|t| self.beat_in_background(trial.number, (t / 4).max(Duration::from_millis(50))));
            let result = objective(self, &trial);
            drop(beater);
            let mut failed = None;
            let recorded = match result {
                Ok(Outcome::Complete { value, attrs }) => self.tell(trial.number, value, attrs).map(|st| match st {
                    TrialState::Complete => sum.complete += 1,
                    _ => sum.failed += 1,
                }),
                Ok(Outcome::Pruned) => self.prune(trial.number).map(|()| sum.pruned += 1),
                Ok(Outcome::Interrupted(msg)) => {
                    sum.interrupted = true;
                    self.fail(trial.number, &msg).map(|()| sum.failed += 1)
                }
                Err(e) => {
                    let msg = e.to_string();
                    tracing::warn!(study = %self.name, trial = trial.number, "trial failed: {msg}");
                    let r = self.fail(trial.number, &msg).map(|()| sum.failed += 1);
                    failed = Some(msg);
                    r
                }
            };
            match recorded {
                Ok(()) => {}
                Err(StudyError::NotRunning { state: TrialState::Failed, .. }) => {
                    tracing::warn!(
                        study = %self.name,
                        trial = trial.number,
                        "trial was marked FAILED by another worker meanwhile (missed heartbeats); its result is dropped"
                    );
                    sum.failed += 1;
                }
                Err(e) => return Err(e),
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

    /// Where the study is stored.
    pub fn location(&self) -> &Location {
        &self.location
    }
    /// The SQLite file, for a study in one.
    pub fn path(&self) -> Option<&Path> {
        self.location.path()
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
    pub fn options(&self) -> &StudyOptions {
        &self.options
    }

    /// Runs one statement on the study's store (tests that forge states: other owners, old
    /// heartbeats, newer schemas).
    #[cfg(test)]
    pub(crate) fn exec_sql(&self, sql: &str, args: &[Val]) -> Result<u64> {
        self.transaction(Mode::Write, |_, tx| Ok(tx.exec(sql, args)?))
    }
}

/// One study's state, as `checkup tune --status` prints it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StudyStatus {
    pub name: String,
    pub direction: Direction,
    #[serde(skip)]
    pub counts: StateCounts,
    /// The best COMPLETE trial's number and value.
    pub best: Option<(u64, f64)>,
    /// The RUNNING trials: number, owner host, owner pid, seconds since their last heartbeat.
    pub running: Vec<(u64, String, u32, f64)>,
}

impl StudyStatus {
    /// A few lines for a terminal.
    pub fn lines(&self) -> Vec<String> {
        let c = &self.counts;
        let mut out = vec![format!(
            "study `{}` ({}): {} complete, {} pruned, {} failed, {} running{}",
            self.name,
            self.direction,
            c.complete,
            c.pruned,
            c.failed,
            c.running,
            self.best.map(|(n, v)| format!("; best #{n} value={v:.6}")).unwrap_or_default()
        )];
        for (n, host, pid, age) in &self.running {
            out.push(format!("  #{n} RUNNING on {host} (pid {pid}), last heartbeat {age:.0} s ago"));
        }
        out
    }
}

/// The state of every study at `location` (none for a store without studies), without opening
/// one: no search space needed, nothing written but the schema of an empty store.
pub fn studies_at(location: &Location, options: StudyOptions) -> Result<Vec<StudyStatus>> {
    let at = location.to_string();
    if let Some(path) = location.path()
        && !path.is_file()
    {
        return Err(StudyError::Invalid { at, what: "no such study file".into() });
    }
    let db = |source| StudyError::Db { at: at.clone(), source };
    let mut store = store::open(location, options.busy_timeout, options.retry).map_err(db)?;
    let schema = |e| match e {
        SchemaError::Db(e) => TxError::Db(e),
        SchemaError::Newer { found, known } => {
            TxError::Study(StudyError::SchemaVersion { at: at.clone(), found, known })
        }
    };
    let lift = |e| match e {
        TxError::Db(source) => StudyError::Db { at: at.clone(), source },
        TxError::Study(e) => e,
    };
    store::transaction(&mut *store, Mode::Write, |tx| STUDY_SCHEMA.migrate(tx).map_err(schema)).map_err(lift)?;
    let now = store::now_unix();
    store::transaction(&mut *store, Mode::Read, |tx| {
        let mut out = Vec::new();
        for st in tx.query("SELECT study_id, name, direction FROM studies ORDER BY name", &[])? {
            let (id, name) = (st.i64(0)?, st.text(1)?);
            let direction: Direction = st.text(2)?.parse().map_err(|e| {
                TxError::Study(StudyError::Corrupt {
                    at: at.clone(),
                    number: -1,
                    what: "direction",
                    detail: format!("{e}"),
                })
            })?;
            let mut counts = StateCounts::default();
            for r in tx.query("SELECT state, COUNT(*) FROM trials WHERE study_id = ?1 GROUP BY state", &vals![id])? {
                let n = r.i64(1)? as usize;
                match r.text(0)?.as_str() {
                    "RUNNING" => counts.running = n,
                    "COMPLETE" => counts.complete = n,
                    "FAILED" => counts.failed = n,
                    _ => counts.pruned = n,
                }
            }
            let order = match direction {
                Direction::Maximize => "DESC",
                Direction::Minimize => "ASC",
            };
            let best = tx
                .query_opt(
                    &format!(
                        "SELECT number, value FROM trials WHERE study_id = ?1 AND state = 'COMPLETE'
                         AND value IS NOT NULL ORDER BY value {order}, number LIMIT 1"
                    ),
                    &vals![id],
                )?
                .map(|r| Ok::<_, DbError>((r.i64(0)? as u64, r.f64(1)?)))
                .transpose()?;
            let running = tx
                .query(
                    "SELECT number, owner_host, owner_pid, heartbeat_unix FROM trials
                     WHERE study_id = ?1 AND state = 'RUNNING' ORDER BY number",
                    &vals![id],
                )?
                .into_iter()
                .map(|r| {
                    Ok((r.i64(0)? as u64, r.text(1)?, u32::try_from(r.i64(2)?).unwrap_or(u32::MAX), now - r.f64(3)?))
                })
                .collect::<Result<Vec<_>, DbError>>()?;
            out.push(StudyStatus { name, direction, counts, best, running });
        }
        Ok(out)
    })
    .map_err(lift)
}

/// Stops the heartbeat thread of [`Study::beat_in_background`] when dropped.
struct Beater {
    stop: Option<mpsc::Sender<()>>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Beater {
    fn drop(&mut self) {
        drop(self.stop.take());
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::testing::{Backend, on_both_backends, store};
    use crate::tune::ParamsExt;
    use serde_json::json;

    fn objective(p: &Params) -> f64 {
        // Any deterministic function of all four paper parameters.
        p.get_f64("kl_weight").unwrap() - 0.1 * (p.get_f64("lr").unwrap().log10() + 4.0).abs()
            + p.get_f64("window").unwrap() / 1000.0
            + p.get_f64("hidden").unwrap() / 10_000.0
    }

    fn open(at: &Location) -> Study {
        open_with(at, StudyOptions::default())
    }

    fn open_with(at: &Location, options: StudyOptions) -> Study {
        Study::open_at(at, "s", &SearchSpace::paper(), Direction::Maximize, TpeSettings::with_seed(11), options)
            .unwrap()
    }

    /// `Study::open` on any location.
    fn open_named(at: &Location, name: &str, space: &SearchSpace, dir: Direction, tpe: TpeSettings) -> Result<Study> {
        Study::open_at(at, name, space, dir, tpe, StudyOptions::default())
    }

    fn trials_survive_reopen_and_numbering_continues(b: Backend) {
        let Some(st) = store(b, "trials_survive_reopen_and_numbering_continues") else { return };
        let path = st.location.clone();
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

    fn study_run_equals_in_memory_run_bit_for_bit(b: Backend) {
        let Some(st) = store(b, "study_run_equals_in_memory_run_bit_for_bit") else { return };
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
        let path = st.location.clone();
        let mut seen = Vec::new();
        for _ in 0..16 {
            // Reopen every trial: resuming must not change the sequence.
            let s = open_named(&path, "x", &space, Direction::Minimize, TpeSettings::with_seed(4)).unwrap();
            let t = s.ask(None).unwrap().unwrap();
            s.tell(t.number, f(&t.params), Value::Null).unwrap();
            seen.push(t.params);
        }
        let mem_params: Vec<Params> = mem.into_iter().map(|t| t.params).collect();
        assert_eq!(seen, mem_params);
        let s = open_named(&path, "x", &space, Direction::Minimize, TpeSettings::default()).unwrap();
        let stored: Vec<Params> = s.trials().unwrap().into_iter().map(|t| t.params).collect();
        assert_eq!(stored, mem_params);
        assert!(stored.iter().any(|p| p["c"] == ParamValue::Float(5.0)));
    }

    fn running_trials_of_dead_owners_fail_on_open_live_ones_stay(b: Backend) {
        let Some(st) = store(b, "running_trials_of_dead_owners_fail_on_open_live_ones_stay") else { return };
        let path = st.location.clone();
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
            s.exec_sql(
                "UPDATE trials SET owner_host = ?2, owner_pid = ?3, owner_token = ?4 WHERE number = ?1",
                &vals![number, host, i64::from(pid), token],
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
        s.exec_sql("UPDATE trials SET heartbeat_unix = heartbeat_unix - 3600 WHERE number IN (2, 3)", &[]).unwrap();
        s.heartbeat(3).unwrap();
        assert_eq!(s.fail_stale(Duration::from_secs(600)).unwrap(), [2]);
        assert_eq!(s.trial(2).unwrap().state, Failed);
        assert_eq!(s.trial(3).unwrap().state, Running);
    }

    fn space_or_direction_mismatch_is_refused_with_a_clear_error(b: Backend) {
        let Some(st) = store(b, "space_or_direction_mismatch_is_refused_with_a_clear_error") else { return };
        let path = st.location.clone();
        open(&path);
        let other = SearchSpace::paper().float("dropout", 0.0, 0.5, false).unwrap();
        let e = open_named(&path, "s", &other, Direction::Maximize, TpeSettings::default()).unwrap_err();
        assert!(matches!(e, StudyError::SpaceMismatch { .. }), "{e}");
        let msg = e.to_string();
        assert!(msg.contains("'dropout' only in the given space") && msg.contains(&path.to_string()), "{msg}");
        let e = open_named(&path, "s", &SearchSpace::paper(), Direction::Minimize, TpeSettings::default()).unwrap_err();
        assert!(matches!(e, StudyError::DirectionMismatch { .. }), "{e}");
        // Another study name in the same file may use another space; sampler settings may change.
        open_named(&path, "t", &other, Direction::Minimize, TpeSettings::default()).unwrap();
        open_named(&path, "s", &SearchSpace::paper(), Direction::Maximize, TpeSettings::with_seed(99)).unwrap();
        if b != Backend::Sqlite {
            return;
        }
        let e = Study::open(
            &st.dir.path().join("no/such/dir.sqlite"),
            "s",
            &SearchSpace::paper(),
            Direction::Maximize,
            TpeSettings::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("no/such/dir.sqlite"), "{e}");
    }

    fn foreign_files_and_newer_schemas_are_errors_not_panics(b: Backend) {
        let Some(st) = store(b, "foreign_files_and_newer_schemas_are_errors_not_panics") else { return };
        let path = st.location.clone();
        let s = open(&path);
        let key = match b {
            Backend::Sqlite => "schema_version",
            Backend::Postgres => "study_schema_version",
        };
        s.exec_sql("UPDATE checkup_meta SET value = '2' WHERE key = ?1", &vals![key]).unwrap();
        drop(s);
        let e = open_named(&path, "s", &SearchSpace::paper(), Direction::Maximize, TpeSettings::default()).unwrap_err();
        assert!(matches!(e, StudyError::SchemaVersion { .. }), "{e}");
        assert!(e.to_string().contains("schema version 2"), "{e}");
        if b != Backend::Sqlite {
            return;
        }
        let junk = st.dir.path().join("notes.txt");
        std::fs::write(&junk, "window,hidden\n".repeat(200)).unwrap();
        let e =
            Study::open(&junk, "s", &SearchSpace::paper(), Direction::Maximize, TpeSettings::default()).unwrap_err();
        assert!(matches!(e, StudyError::Db { .. }) && e.to_string().contains("notes.txt"), "{e}");
        let e = Study::open(
            Path::new("/dev/null"),
            "s",
            &SearchSpace::paper(),
            Direction::Maximize,
            TpeSettings::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("/dev/null") && e.to_string().contains("character device"), "{e}");
    }

    fn state_transitions_are_checked(b: Backend) {
        let Some(st) = store(b, "state_transitions_are_checked") else { return };
        let s = open(&st.location);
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

    fn budget_counts_running_complete_pruned_but_not_failed(b: Backend) {
        let Some(st) = store(b, "budget_counts_running_complete_pruned_but_not_failed") else { return };
        let s = open(&st.location);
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

    fn threads_with_their_own_study_share_one_file(b: Backend) {
        let Some(st) = store(b, "threads_with_their_own_study_share_one_file") else { return };
        let path = st.location.clone();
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
        let ms = |key: &str| std::env::var(key).ok().map(|v| Duration::from_millis(v.parse().unwrap()));
        let options = StudyOptions { heartbeat_timeout: ms("CHECKUP_TUNE_WORKER_HEARTBEAT_MS"), ..Default::default() };
        let s = open_with(&Location::parse(&db).unwrap(), options);
        if std::env::var_os("CHECKUP_TUNE_WORKER_CRASH").is_some() {
            // Take a trial and die without a word, like a killed trainer.
            s.ask(Some(n)).unwrap().unwrap();
            std::process::exit(0);
        }
        let pause = ms("CHECKUP_TUNE_WORKER_TRIAL_MS").unwrap_or_default();
        s.optimize(
            n,
            0,
            |_, t| {
                std::thread::sleep(pause);
                Ok::<_, String>(Outcome::Complete {
                    value: objective(&t.params),
                    attrs: json!({"pid": std::process::id()}),
                })
            },
            &mut |_| {},
        )
        .unwrap();
    }

    fn processes_share_one_file_and_a_dead_workers_trial_is_rerun(b: Backend) {
        let Some(st) = store(b, "processes_share_one_file_and_a_dead_workers_trial_is_rerun") else { return };
        let path = st.location.clone();
        const N: usize = 20;
        let exe = std::env::current_exe().unwrap();
        let worker = |crash: bool| {
            let mut cmd = std::process::Command::new(&exe);
            cmd.args(["--exact", "tune::study::tests::worker_process", "--ignored", "--test-threads=1"])
                .env("CHECKUP_TUNE_WORKER_DB", st.arg())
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

    fn should_prune_compares_with_completed_trials(b: Backend) {
        let Some(st) = store(b, "should_prune_compares_with_completed_trials") else { return };
        let s = open(&st.location);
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

    fn optimize_reruns_failures_prunes_and_stops_at_the_failure_limit(b: Backend) {
        let Some(st) = store(b, "optimize_reruns_failures_prunes_and_stops_at_the_failure_limit") else { return };
        let s = open(&st.location);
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

        let s2 = open_named(&st.location, "other", &SearchSpace::paper(), Direction::Maximize, TpeSettings::default())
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

    fn best_follows_direction_and_exports_are_complete(b: Backend) {
        let Some(st) = store(b, "best_follows_direction_and_exports_are_complete") else { return };
        let path = st.location.clone();
        let s = open_named(&path, "m", &SearchSpace::paper(), Direction::Minimize, TpeSettings::default()).unwrap();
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

        let csv_path = st.dir.path().join("trials.csv");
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

    /// A worker process of the multi-process tests (see `worker_process`).
    fn spawn_worker(st: &crate::store::testing::TestStore, n: usize, env: &[(&str, String)]) -> std::process::Child {
        let mut cmd = std::process::Command::new(std::env::current_exe().unwrap());
        cmd.args(["--exact", "tune::study::tests::worker_process", "--ignored", "--test-threads=1"])
            .env("CHECKUP_TUNE_WORKER_DB", st.arg())
            .env("CHECKUP_TUNE_WORKER_N", n.to_string())
            .stdout(std::process::Stdio::null());
        for (k, v) in env {
            cmd.env(k, v);
        }
        cmd.spawn().unwrap()
    }

    fn wait_for(what: &str, mut cond: impl FnMut() -> bool) {
        let t0 = std::time::Instant::now();
        while !cond() {
            assert!(t0.elapsed() < Duration::from_secs(60), "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn sigkill_of_a_worker_on_another_machine_fails_its_trial_after_the_heartbeat_timeout(b: Backend) {
        let Some(st) = store(b, "sigkill_of_a_worker_on_another_machine_fails_its_trial_after_the_heartbeat_timeout")
        else {
            return;
        };
        const N: usize = 12;
        let beat = ("CHECKUP_TUNE_WORKER_HEARTBEAT_MS", "800".to_owned());
        let quick = ("CHECKUP_TUNE_WORKER_TRIAL_MS", "30".to_owned());
        // A first worker runs part of the study and stops; the study resumes later.
        assert!(spawn_worker(&st, 3, &[beat.clone(), quick.clone()]).wait().unwrap().success());
        // A worker stuck in a long trial is killed with SIGKILL.
        let mut stuck = spawn_worker(&st, N, &[beat.clone(), ("CHECKUP_TUNE_WORKER_TRIAL_MS", "60000".to_owned())]);
        let s = open(&st.location);
        wait_for("the stuck worker's trial", || s.counts().unwrap().running == 1);
        std::thread::sleep(Duration::from_millis(300)); // its heartbeat thread beats at least once
        stuck.kill().unwrap();
        stuck.wait().unwrap();
        // As if it ran on another machine: only the missing heartbeat can tell it is dead.
        s.exec_sql("UPDATE trials SET owner_host = 'another-machine' WHERE state = 'RUNNING'", &[]).unwrap();
        let killed = s.trials().unwrap().into_iter().find(|t| t.state == TrialState::Running).unwrap().number;
        assert_eq!(killed, 3);
        // Not yet timed out: a study opened now leaves it alone.
        assert_eq!(s.trial(killed).unwrap().state, TrialState::Running);
        std::thread::sleep(Duration::from_millis(900));
        let workers: Vec<_> = (0..3).map(|_| spawn_worker(&st, N, &[beat.clone(), quick.clone()])).collect();
        for mut w in workers {
            assert!(w.wait().unwrap().success());
        }
        let t = s.trials().unwrap();
        let c = s.counts().unwrap();
        assert_eq!((c.complete, c.failed, c.running), (N, 1, 0), "{c:?}");
        assert!(t.iter().enumerate().all(|(i, t)| t.number == i as u64), "no gaps, no duplicates");
        let msg = t[killed as usize].message.as_deref().unwrap();
        assert!(msg.contains("no heartbeat from process") && msg.contains("another-machine"), "{msg}");
        assert!(t.iter().filter(|t| t.number != killed).all(|t| t.state == TrialState::Complete));
    }

    fn heartbeats_keep_a_slow_trial_alive_and_silence_fails_it(b: Backend) {
        let Some(st) = store(b, "heartbeats_keep_a_slow_trial_alive_and_silence_fails_it") else { return };
        // A timeout of 1 s, beaten every 250 ms: wide enough that a loaded 2-core machine (the
        // store's server among the busy processes) does not miss four beats in a row; the trial
        // outlasts it, so only the beats keep it alive.
        let options = StudyOptions { heartbeat_timeout: Some(Duration::from_millis(1000)), ..Default::default() };
        let s = open_with(&st.location, options);
        let sum = s
            .optimize(
                1,
                0,
                |_, t| {
                    std::thread::sleep(Duration::from_millis(1500));
                    // Another worker asks meanwhile: the beaten trial is not stale.
                    let other = open_with(&st.location, options);
                    let o = other.ask(None).unwrap().unwrap();
                    assert_eq!(other.trial(t.number).unwrap().state, TrialState::Running);
                    other
                        .exec_sql(
                            "UPDATE trials SET owner_host = 'elsewhere' WHERE number = ?1",
                            &vals![sql_num(o.number)],
                        )
                        .unwrap();
                    Ok::<_, String>(Outcome::Complete { value: 0.5, attrs: Value::Null })
                },
                &mut |_| {},
            )
            .unwrap();
        assert_eq!(sum.complete, 1);
        // Trial #1 (another host's, nobody beats it) times out.
        std::thread::sleep(Duration::from_millis(1100));
        assert_eq!(s.ask(None).unwrap().unwrap().number, 2);
        let t1 = s.trial(1).unwrap();
        assert_eq!(t1.state, TrialState::Failed);
        assert!(t1.message.unwrap().contains("no heartbeat from process"));
        assert_eq!(s.trial(0).unwrap().state, TrialState::Complete);
    }

    fn status_lists_every_study_without_opening_it(b: Backend) {
        let Some(st) = store(b, "status_lists_every_study_without_opening_it") else { return };
        let s = open(&st.location);
        for v in [0.2, 0.7, 0.5] {
            let t = s.ask(None).unwrap().unwrap();
            s.tell(t.number, v, Value::Null).unwrap();
        }
        let f = s.ask(None).unwrap().unwrap();
        s.fail(f.number, "x").unwrap();
        s.ask(None).unwrap().unwrap();
        open_named(&st.location, "m", &SearchSpace::paper(), Direction::Minimize, TpeSettings::default()).unwrap();
        let all = studies_at(&st.location, StudyOptions::default()).unwrap();
        assert_eq!(all.len(), 2);
        assert_eq!((all[0].name.as_str(), all[0].counts, all[0].best), ("m", StateCounts::default(), None));
        let c = StateCounts { running: 1, complete: 3, failed: 1, pruned: 0 };
        assert_eq!((all[1].counts, all[1].best), (c, Some((1, 0.7))));
        let lines = all[1].lines();
        assert_eq!(lines[0], "study `s` (maximize): 3 complete, 0 pruned, 1 failed, 1 running; best #1 value=0.700000");
        assert!(lines[1].starts_with(&format!("  #4 RUNNING on {} (pid {})", s.me.host, s.me.pid)), "{}", lines[1]);
        if b == Backend::Sqlite {
            let e = studies_at(&Location::from(st.dir.path().join("none.db")), StudyOptions::default()).unwrap_err();
            assert!(e.to_string().contains("none.db: no such study file"), "{e}");
        }
    }

    /// Trial-claim latency and the store's overhead per trial, for the README:
    /// `CHECKUP_TEST_PG_URL=... cargo test --lib -- --ignored --nocapture claim_latency`.
    #[test]
    #[ignore = "a measurement, not a check"]
    fn claim_latency() {
        for b in [Backend::Sqlite, Backend::Postgres] {
            let Some(st) = store(b, "claim_latency") else { continue };
            let s = open(&st.location);
            const T: usize = 200;
            let (mut ask, mut rest) = (Vec::new(), Vec::new());
            for _ in 0..T {
                let t0 = std::time::Instant::now();
                let t = s.ask(Some(T)).unwrap().unwrap();
                let t1 = std::time::Instant::now();
                for step in 0..10 {
                    s.report(t.number, step, 0.5).unwrap();
                }
                s.tell(t.number, objective(&t.params), json!({"epochs": 10})).unwrap();
                ask.push((t1 - t0).as_secs_f64() * 1e3);
                rest.push(t1.elapsed().as_secs_f64() * 1e3);
            }
            let med = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                (v[v.len() / 2], v[v.len() * 9 / 10], v.iter().sum::<f64>() / v.len() as f64)
            };
            let (a, r) = (med(&mut ask), med(&mut rest));
            let _ = std::io::Write::write_all(
                &mut std::io::stderr(),
                format!(
                    "{b:?}: ask (claim + TPE over all trials): median {:.2} ms, p90 {:.2} ms, mean {:.2} ms; \
                     10 reports + tell: median {:.2} ms, mean {:.2} ms ({T} trials)\n",
                    a.0, a.1, a.2, r.0, r.2
                )
                .as_bytes(),
            );
        }
    }

    on_both_backends!(
        status_lists_every_study_without_opening_it,
        trials_survive_reopen_and_numbering_continues,
        study_run_equals_in_memory_run_bit_for_bit,
        running_trials_of_dead_owners_fail_on_open_live_ones_stay,
        space_or_direction_mismatch_is_refused_with_a_clear_error,
        foreign_files_and_newer_schemas_are_errors_not_panics,
        state_transitions_are_checked,
        budget_counts_running_complete_pruned_but_not_failed,
        threads_with_their_own_study_share_one_file,
        processes_share_one_file_and_a_dead_workers_trial_is_rerun,
        should_prune_compares_with_completed_trials,
        optimize_reruns_failures_prunes_and_stops_at_the_failure_limit,
        best_follows_direction_and_exports_are_complete,
        sigkill_of_a_worker_on_another_machine_fails_its_trial_after_the_heartbeat_timeout,
        heartbeats_keep_a_slow_trial_alive_and_silence_fails_it,
    );
}
