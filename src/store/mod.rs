//! Where checkup keeps what many processes share: tuning studies and the run history.
//!
//! Two backends behind one small trait, [`Store`]: an embedded SQLite file (the default, e.g.
//! `study.db`) and a PostgreSQL server (`postgres://user@host/db?study=name`), for workers and
//! robots on several machines. A [`Location`] is parsed from what the user typed: a URL with the
//! `postgres://` or `postgresql://` scheme is a server, anything else is a file path.
//!
//! The domain code (the study in [`crate::tune::study`], the history in [`crate::history::db`])
//! is written once, against [`Tx`]: parameterised SQL (`?1`, `?2`, … placeholders; the
//! PostgreSQL backend renumbers them `$1`, `$2`, …) over four value kinds ([`Val`]), plus
//! [`Tx::lock`] for the few places where the dialects differ in how writers are serialised.
//! The same logic, so the same semantics, runs on both backends.
//!
//! Every unit of work is one transaction run by [`transaction`]: on SQLite a `BEGIN IMMEDIATE`
//! (writes) or deferred (reads) transaction with a busy timeout; on PostgreSQL a READ COMMITTED
//! transaction whose writers take an advisory lock, or a REPEATABLE READ, READ ONLY one for
//! reads. A lost connection (server restarted, network down) is retried, reconnecting with
//! exponential back-off, for [`RetryPolicy::retry_for`]; the whole transaction is rerun, so the
//! closure must be safe to rerun ([`Tx::is_retry`] tells it whether an earlier attempt may have
//! committed without its reply arriving). After that time the error is
//! [`DbError::Lost`], naming the server and how long it was tried.

mod location;
mod pg;
mod sqlite;
#[cfg(test)]
pub(crate) mod testing;

use std::time::{Duration, Instant};

pub use location::{Location, LocationError, PgTarget};
pub use pg::PgStore;
pub use sqlite::SqliteStore;

/// Which SQL dialect a [`Tx`] speaks, for the few statements that differ.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dialect {
    Sqlite,
    Postgres,
}

/// One SQL value, as bound to a placeholder or read from a column.
///
/// `Int` binds to PostgreSQL `BIGINT`, `INTEGER`, `SMALLINT`, `BOOLEAN` (0 or 1) and
/// `DOUBLE PRECISION`; `Real` to `DOUBLE PRECISION` and `REAL`; `Text` to `TEXT`. Reading maps
/// the same types back (`BOOLEAN` to `Int(0 | 1)`).
#[derive(Debug, Clone, PartialEq)]
pub enum Val {
    Null,
    Int(i64),
    Real(f64),
    Text(String),
}

impl From<i64> for Val {
    fn from(v: i64) -> Self {
        Val::Int(v)
    }
}
impl From<f64> for Val {
    fn from(v: f64) -> Self {
        Val::Real(v)
    }
}
impl From<bool> for Val {
    fn from(v: bool) -> Self {
        Val::Int(i64::from(v))
    }
}
impl From<&str> for Val {
    fn from(v: &str) -> Self {
        Val::Text(v.to_owned())
    }
}
impl From<String> for Val {
    fn from(v: String) -> Self {
        Val::Text(v)
    }
}
impl From<&String> for Val {
    fn from(v: &String) -> Self {
        Val::Text(v.clone())
    }
}
impl<T: Into<Val>> From<Option<T>> for Val {
    fn from(v: Option<T>) -> Self {
        v.map_or(Val::Null, Into::into)
    }
}

/// `vals![a, b, c]`: a `[Val; N]` from anything `Into<Val>`.
#[macro_export]
#[doc(hidden)]
macro_rules! vals {
    ($($v:expr),* $(,)?) => { [$($crate::store::Val::from($v)),*] };
}
pub use vals;

impl Val {
    fn kind(&self) -> &'static str {
        match self {
            Val::Null => "NULL",
            Val::Int(_) => "integer",
            Val::Real(_) => "real",
            Val::Text(_) => "text",
        }
    }
}

/// One result row.
#[derive(Debug, Clone, PartialEq)]
pub struct Row(pub Vec<Val>);

impl Row {
    fn at(&self, i: usize) -> Result<&Val, DbError> {
        self.0.get(i).ok_or_else(|| DbError::Type { column: i, expected: "a column", found: "none" })
    }
    fn bad(i: usize, expected: &'static str, v: &Val) -> DbError {
        DbError::Type { column: i, expected, found: v.kind() }
    }
    /// The raw value of column `i`.
    pub fn val(&self, i: usize) -> Result<&Val, DbError> {
        self.at(i)
    }
    pub fn i64(&self, i: usize) -> Result<i64, DbError> {
        self.opt_i64(i)?.ok_or_else(|| Self::bad(i, "integer", &Val::Null))
    }
    pub fn opt_i64(&self, i: usize) -> Result<Option<i64>, DbError> {
        match self.at(i)? {
            Val::Null => Ok(None),
            Val::Int(v) => Ok(Some(*v)),
            v => Err(Self::bad(i, "integer", v)),
        }
    }
    pub fn f64(&self, i: usize) -> Result<f64, DbError> {
        self.opt_f64(i)?.ok_or_else(|| Self::bad(i, "real", &Val::Null))
    }
    /// A real, or an integer read as one (SQLite may hand back a REAL column's whole numbers
    /// as integers).
    pub fn opt_f64(&self, i: usize) -> Result<Option<f64>, DbError> {
        match self.at(i)? {
            Val::Null => Ok(None),
            Val::Real(v) => Ok(Some(*v)),
            Val::Int(v) => Ok(Some(*v as f64)),
            v => Err(Self::bad(i, "real", v)),
        }
    }
    pub fn text(&self, i: usize) -> Result<String, DbError> {
        self.opt_text(i)?.ok_or_else(|| Self::bad(i, "text", &Val::Null))
    }
    pub fn opt_text(&self, i: usize) -> Result<Option<String>, DbError> {
        match self.at(i)? {
            Val::Null => Ok(None),
            Val::Text(v) => Ok(Some(v.clone())),
            v => Err(Self::bad(i, "text", v)),
        }
    }
    pub fn opt_bool(&self, i: usize) -> Result<Option<bool>, DbError> {
        Ok(self.opt_i64(i)?.map(|v| v != 0))
    }
    pub fn bool(&self, i: usize) -> Result<bool, DbError> {
        Ok(self.i64(i)? != 0)
    }
}

/// Errors of a store, without the location (the domain errors add it).
#[derive(Debug, thiserror::Error)]
pub enum DbError {
    #[error("{0}")]
    Sqlite(#[from] rusqlite::Error),
    #[error("{}", pg::describe(.0))]
    Postgres(#[from] postgres::Error),
    /// The connection broke during a transaction (the transaction was rolled back or its
    /// outcome is unknown; [`transaction`] retries it).
    #[error("connection lost: {0}")]
    Connection(String),
    /// The connection stayed lost for the whole retry time.
    #[error("connection lost and not regained in {secs:.0} s of retrying (last error: {last})")]
    Lost { secs: f64, last: String },
    #[error("column {column}: expected {expected}, found {found}")]
    Type { column: usize, expected: &'static str, found: &'static str },
    /// The closure asked for a rollback (its own error is handed back by [`transaction`]).
    #[error("rolled back")]
    Rollback,
}

/// Reads or writes: decides the transaction kind and whether writers are serialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// One consistent snapshot, no writes.
    Read,
    /// Serialised with the other writers of the file (SQLite) or of the same lock (PostgreSQL,
    /// see [`Tx::lock`]).
    Write,
}

/// How long and how fast a lost connection is retried.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetryPolicy {
    /// Give up after trying for this long (0: do not retry).
    pub retry_for: Duration,
    /// First pause; doubles after every failed try up to `max_pause`.
    pub first_pause: Duration,
    pub max_pause: Duration,
}

impl Default for RetryPolicy {
    /// Five minutes of retrying: long enough for a server restart or a short network outage,
    /// short against a training that would be lost otherwise.
    fn default() -> Self {
        RetryPolicy {
            retry_for: Duration::from_secs(300),
            first_pause: Duration::from_millis(100),
            max_pause: Duration::from_secs(5),
        }
    }
}

/// The statements of one transaction attempt.
pub trait Tx {
    fn dialect(&self) -> Dialect;
    /// Runs one statement; returns the rows it changed.
    fn exec(&mut self, sql: &str, args: &[Val]) -> Result<u64, DbError>;
    /// Runs one query; returns its rows.
    fn query(&mut self, sql: &str, args: &[Val]) -> Result<Vec<Row>, DbError>;
    /// Serialises this transaction with every other holding lock `(class, id)` until it ends.
    /// PostgreSQL: a transaction-level advisory lock. SQLite: nothing (a write transaction
    /// already holds the whole file).
    fn lock(&mut self, class: i32, id: i32) -> Result<(), DbError>;
    /// Whether an earlier attempt of this transaction lost its connection: it may have
    /// committed without the reply arriving, so a state it would have written may be found.
    fn is_retry(&self) -> bool;
    /// The first row of a query, if any.
    fn query_opt(&mut self, sql: &str, args: &[Val]) -> Result<Option<Row>, DbError> {
        Ok(self.query(sql, args)?.into_iter().next())
    }
    /// The first row of a query that always returns one.
    fn query_one(&mut self, sql: &str, args: &[Val]) -> Result<Row, DbError> {
        self.query_opt(sql, args)?.ok_or(DbError::Type { column: 0, expected: "a row", found: "none" })
    }
}

/// A connection to a study or history store.
pub trait Store: Send {
    fn dialect(&self) -> Dialect;
    /// The location, for messages (a URL's password is never shown).
    fn describe(&self) -> String;
    /// One attempt of a transaction: begins it, runs `f` and commits when `f` succeeds, rolls
    /// back otherwise. A statement that hits a broken connection makes the attempt return
    /// [`DbError::Connection`], whatever `f` made of it.
    fn attempt(
        &mut self,
        mode: Mode,
        retry: bool,
        f: &mut dyn FnMut(&mut dyn Tx) -> Result<(), DbError>,
    ) -> Result<(), DbError>;
    /// Opens a fresh connection in place of a broken one.
    fn reconnect(&mut self) -> Result<(), DbError>;
    fn retry_policy(&self) -> RetryPolicy;
    /// The SQLite connection, for settings only SQLite has (journal mode, pragmas).
    fn sqlite_connection(&self) -> Option<&rusqlite::Connection> {
        None
    }
}

/// Opens a store at `location`: a SQLite file (created when missing, `busy` = how long a writer
/// waits for the file's lock) or a PostgreSQL connection (one try: a server that is down is an
/// error at once).
pub fn open(location: &Location, busy: Duration, retry: RetryPolicy) -> Result<Box<dyn Store>, DbError> {
    Ok(match location {
        Location::Sqlite(path) => Box::new(SqliteStore::open(path, busy)?),
        Location::Postgres(target) => Box::new(PgStore::connect(target, retry)?),
    })
}

/// Runs `f` as one transaction on `store`, rerunning it on a fresh connection while the
/// connection is lost, for up to the store's retry time. An error of `f` rolls back and is
/// returned as is; a store error becomes `E` through `From`.
pub fn transaction<T, E: From<DbError>>(
    store: &mut dyn Store,
    mode: Mode,
    mut f: impl FnMut(&mut dyn Tx) -> Result<T, E>,
) -> Result<T, E> {
    let policy = store.retry_policy();
    let t0 = Instant::now();
    let mut pause = policy.first_pause;
    let mut retry = false;
    loop {
        let mut slot: Option<Result<T, E>> = None;
        let r = store.attempt(mode, retry, &mut |tx| match f(tx) {
            Ok(v) => {
                slot = Some(Ok(v));
                Ok(())
            }
            Err(e) => {
                slot = Some(Err(e));
                Err(DbError::Rollback)
            }
        });
        match r {
            Ok(()) | Err(DbError::Rollback) => {
                if let Some(out) = slot {
                    return out;
                }
                return Err(E::from(DbError::Rollback));
            }
            Err(DbError::Connection(msg)) => {
                let waited = t0.elapsed();
                if waited + pause > policy.retry_for {
                    return Err(E::from(DbError::Lost { secs: waited.as_secs_f64(), last: msg }));
                }
                tracing::warn!("{}: {msg}; retrying in {:.1} s", store.describe(), pause.as_secs_f64());
                std::thread::sleep(pause);
                pause = (pause * 2).min(policy.max_pause);
                retry = true;
                if let Err(e) = store.reconnect() {
                    tracing::debug!("{}: reconnect failed: {e}", store.describe());
                }
            }
            Err(e) => return Err(E::from(e)),
        }
    }
}

/// The current Unix time in seconds.
pub(crate) fn now_unix() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// A versioned schema: migration `k` brings a store from version `k` to `k + 1`.
pub struct Schema {
    /// Where a SQLite file keeps its version: this key of table `checkup_meta`, or `None` for
    /// SQLite's own `PRAGMA user_version`.
    pub sqlite_key: Option<&'static str>,
    /// The key of table `checkup_meta` that keeps a PostgreSQL database's version (one
    /// database may hold several of checkup's schemas).
    pub postgres_key: &'static str,
    /// The advisory lock that serialises migrations (PostgreSQL).
    pub lock: (i32, i32),
    pub sqlite: &'static [&'static str],
    pub postgres: &'static [&'static str],
}

/// Why a store's schema cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SchemaError {
    #[error(transparent)]
    Db(#[from] DbError),
    #[error("schema version {found} is newer than this checkup's ({known}); use a newer checkup")]
    Newer { found: String, known: usize },
}

impl Schema {
    /// The version this checkup writes.
    pub fn version(&self) -> usize {
        debug_assert_eq!(self.sqlite.len(), self.postgres.len());
        self.sqlite.len()
    }

    /// Creates or migrates the schema in one write transaction: reads the stored version
    /// (none: 0), refuses a newer one, applies the missing migrations and stores the version.
    pub fn migrate(&self, tx: &mut dyn Tx) -> Result<(), SchemaError> {
        tx.lock(self.lock.0, self.lock.1)?;
        let key = match tx.dialect() {
            Dialect::Sqlite => self.sqlite_key,
            Dialect::Postgres => Some(self.postgres_key),
        };
        let found = match key {
            Some(key) => {
                tx.exec("CREATE TABLE IF NOT EXISTS checkup_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)", &[])?;
                tx.query_opt("SELECT value FROM checkup_meta WHERE key = ?1", &vals![key])?
                    .map(|r| r.text(0))
                    .transpose()?
            }
            None => Some(tx.query_one("PRAGMA user_version", &[])?.i64(0)?.to_string()).filter(|v| v != "0"),
        };
        let known = self.version();
        let from = match &found {
            None => 0,
            Some(v) => match v.parse::<usize>() {
                Ok(n) if n <= known => n,
                _ => return Err(SchemaError::Newer { found: v.clone(), known }),
            },
        };
        let steps = match tx.dialect() {
            Dialect::Sqlite => self.sqlite,
            Dialect::Postgres => self.postgres,
        };
        for sql in &steps[from..] {
            for stmt in sql.split(';').map(str::trim).filter(|s| !s.is_empty()) {
                tx.exec(stmt, &[])?;
            }
        }
        if from < known {
            match key {
                Some(key) => {
                    tx.exec(
                        "INSERT INTO checkup_meta (key, value) VALUES (?1, ?2)
                         ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                        &vals![key, known.to_string()],
                    )?;
                }
                // PRAGMA takes no placeholders; `known` is a number.
                None => {
                    tx.exec(&format!("PRAGMA user_version = {known}"), &[])?;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_read_the_kinds_they_hold_and_say_what_they_found() {
        let r = Row(vec![Val::Int(3), Val::Real(0.5), Val::Text("x".into()), Val::Null]);
        assert_eq!(r.i64(0).unwrap(), 3);
        assert_eq!(r.f64(0).unwrap(), 3.0, "integers read as reals");
        assert_eq!(r.f64(1).unwrap(), 0.5);
        assert_eq!(r.text(2).unwrap(), "x");
        assert_eq!(r.opt_f64(3).unwrap(), None);
        assert!(r.bool(0).unwrap());
        let e = r.i64(2).unwrap_err().to_string();
        assert_eq!(e, "column 2: expected integer, found text");
        assert!(r.f64(3).is_err() && r.text(9).is_err());
        assert_eq!(
            vals![1i64, 0.5, "a", None::<f64>, true],
            [Val::Int(1), Val::Real(0.5), "a".into(), Val::Null, Val::Int(1)]
        );
    }

    /// A store whose first `fail` attempts lose the connection.
    struct Flaky {
        fail: usize,
        attempts: Vec<bool>,
        inner: SqliteStore,
        policy: RetryPolicy,
    }

    impl Store for Flaky {
        fn dialect(&self) -> Dialect {
            Dialect::Sqlite
        }
        fn describe(&self) -> String {
            "flaky".into()
        }
        fn attempt(
            &mut self,
            mode: Mode,
            retry: bool,
            f: &mut dyn FnMut(&mut dyn Tx) -> Result<(), DbError>,
        ) -> Result<(), DbError> {
            self.attempts.push(retry);
            if self.attempts.len() <= self.fail {
                return Err(DbError::Connection("server closed the connection".into()));
            }
            self.inner.attempt(mode, retry, f)
        }
        fn reconnect(&mut self) -> Result<(), DbError> {
            Ok(())
        }
        fn retry_policy(&self) -> RetryPolicy {
            self.policy
        }
    }

    #[test]
    fn lost_connections_are_retried_with_back_off_then_reported() {
        let dir = tempfile::tempdir().unwrap();
        let policy = RetryPolicy {
            retry_for: Duration::from_millis(500),
            first_pause: Duration::from_millis(10),
            max_pause: Duration::from_millis(40),
        };
        let inner = SqliteStore::open(&dir.path().join("a.db"), Duration::from_secs(1)).unwrap();
        let mut s = Flaky { fail: 3, attempts: Vec::new(), inner, policy };
        let t0 = Instant::now();
        let v: Result<i64, DbError> = transaction(&mut s, Mode::Read, |tx| tx.query_one("SELECT 40 + 2", &[])?.i64(0));
        assert_eq!(v.unwrap(), 42);
        assert_eq!(s.attempts, [false, true, true, true]);
        assert!(t0.elapsed() >= Duration::from_millis(10 + 20 + 40), "paused 10, 20, 40 ms");

        let inner = SqliteStore::open(&dir.path().join("b.db"), Duration::from_secs(1)).unwrap();
        let mut s = Flaky { fail: usize::MAX, attempts: Vec::new(), inner, policy };
        let e = transaction(&mut s, Mode::Read, |tx| tx.query_one("SELECT 1", &[])?.i64(0)).unwrap_err();
        assert!(matches!(e, DbError::Lost { .. }), "{e}");
        assert!(e.to_string().contains("server closed the connection"), "{e}");
        assert!(s.attempts.len() > 3 && s.attempts.len() < 30, "{}", s.attempts.len());
    }

    #[test]
    fn errors_of_the_closure_roll_back_and_come_back_unchanged() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = SqliteStore::open(&dir.path().join("a.db"), Duration::from_secs(1)).unwrap();
        transaction::<_, DbError>(&mut s, Mode::Write, |tx| tx.exec("CREATE TABLE t (x INTEGER)", &[])).unwrap();
        #[derive(Debug)]
        enum E {
            Mine,
            Db,
        }
        impl From<DbError> for E {
            fn from(_: DbError) -> Self {
                E::Db
            }
        }
        let r: Result<(), E> = transaction(&mut s, Mode::Write, |tx| {
            tx.exec("INSERT INTO t (x) VALUES (?1)", &vals![7i64])?;
            Err(E::Mine)
        });
        assert!(matches!(r, Err(E::Mine)));
        let n: i64 =
            transaction::<_, DbError>(&mut s, Mode::Read, |tx| tx.query_one("SELECT COUNT(*) FROM t", &[])?.i64(0))
                .unwrap();
        assert_eq!(n, 0, "rolled back");
        let r: Result<(), E> = transaction(&mut s, Mode::Write, |tx| {
            tx.exec("INSERT INTO nowhere VALUES (1)", &[])?;
            Ok(())
        });
        assert!(matches!(r, Err(E::Db)));
    }

    #[test]
    fn schemas_migrate_once_and_refuse_newer_versions() {
        static SCHEMA: Schema = Schema {
            sqlite_key: Some("test_schema_version"),
            postgres_key: "test_schema_version",
            lock: (1, 1),
            sqlite: &["CREATE TABLE a (x INTEGER)", "ALTER TABLE a ADD COLUMN y TEXT; CREATE TABLE b (z REAL)"],
            postgres: &["", ""],
        };
        let dir = tempfile::tempdir().unwrap();
        let mut s = SqliteStore::open(&dir.path().join("a.db"), Duration::from_secs(1)).unwrap();
        for _ in 0..2 {
            transaction::<_, SchemaError>(&mut s, Mode::Write, |tx| SCHEMA.migrate(tx)).unwrap();
        }
        transaction::<_, DbError>(&mut s, Mode::Write, |tx| {
            tx.exec("INSERT INTO a (x, y) VALUES (1, 'q')", &[])?;
            tx.exec("INSERT INTO b (z) VALUES (0.5)", &[])?;
            tx.exec("UPDATE checkup_meta SET value = '3' WHERE key = 'test_schema_version'", &[])
        })
        .unwrap();
        let e = transaction::<_, SchemaError>(&mut s, Mode::Write, |tx| SCHEMA.migrate(tx)).unwrap_err();
        assert_eq!(e.to_string(), "schema version 3 is newer than this checkup's (2); use a newer checkup");
    }
}
