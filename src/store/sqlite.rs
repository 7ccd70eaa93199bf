//! The embedded backend: one SQLite file.

use std::path::{Path, PathBuf};
use std::time::Duration;

use rusqlite::types::ValueRef;
use rusqlite::{Connection, Transaction, TransactionBehavior};

use super::{DbError, Dialect, Mode, RetryPolicy, Row, Store, Tx, Val};

impl rusqlite::ToSql for Val {
    fn to_sql(&self, a: rusqlite::types::Assign) -> rusqlite::Result<()> {
        match self {
            Val::Null => ValueRef::Null.to_sql(a),
            Val::Int(v) => ValueRef::Integer(*v).to_sql(a),
            Val::Real(v) => ValueRef::Real(*v).to_sql(a),
            Val::Text(v) => ValueRef::Text(v.as_bytes()).to_sql(a),
        }
    }
}

/// A SQLite file: rollback or WAL journal as the caller sets it, a busy timeout for writers
/// and foreign keys on. Writes are `BEGIN IMMEDIATE` (the write lock up front, so two writers
/// never deadlock on a lock upgrade).
pub struct SqliteStore {
    conn: Connection,
    path: PathBuf,
}

impl SqliteStore {
    /// Opens (creating when missing) the file at `path`.
    pub fn open(path: &Path, busy: Duration) -> Result<SqliteStore, DbError> {
        let conn = Connection::open(path)?;
        conn.busy_timeout(busy)?;
        conn.pragma_update(None, "foreign_keys", true)?;
        Ok(SqliteStore { conn, path: path.to_owned() })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

struct SqliteTx<'a> {
    tx: Transaction<'a>,
}

fn read_row(r: &rusqlite::Row<'_>, n: usize) -> rusqlite::Result<Row> {
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        out.push(match r.get_ref(i)? {
            ValueRef::Null => Val::Null,
            ValueRef::Integer(v) => Val::Int(v),
            ValueRef::Real(v) => Val::Real(v),
            ValueRef::Text(t) => Val::Text(String::from_utf8_lossy(t).into_owned()),
            ValueRef::Blob(_) => {
                return Err(rusqlite::Error::InvalidColumnType(i, "blob".into(), rusqlite::types::Type::Blob));
            }
        });
    }
    Ok(Row(out))
}

impl Tx for SqliteTx<'_> {
    fn dialect(&self) -> Dialect {
        Dialect::Sqlite
    }
    fn exec(&mut self, sql: &str, args: &[Val]) -> Result<u64, DbError> {
        let mut st = self.tx.prepare_cached(sql)?;
        if st.column_count() > 0 {
            // A statement that returns rows (a PRAGMA): run it to the end.
            let mut rows = st.query(rusqlite::params_from_iter(args))?;
            while rows.next()?.is_some() {}
            return Ok(0);
        }
        Ok(st.execute(rusqlite::params_from_iter(args))? as u64)
    }
    fn query(&mut self, sql: &str, args: &[Val]) -> Result<Vec<Row>, DbError> {
        let mut st = self.tx.prepare_cached(sql)?;
        let n = st.column_count();
        let rows = st.query_map(rusqlite::params_from_iter(args), |r| read_row(r, n))?;
        Ok(rows.collect::<rusqlite::Result<_>>()?)
    }
    fn lock(&mut self, _class: i32, _id: i32) -> Result<(), DbError> {
        Ok(())
    }
    fn is_retry(&self) -> bool {
        false
    }
}

impl Store for SqliteStore {
    fn dialect(&self) -> Dialect {
        Dialect::Sqlite
    }
    fn describe(&self) -> String {
        self.path.display().to_string()
    }
    fn attempt(
        &mut self,
        mode: Mode,
        _retry: bool,
        f: &mut dyn FnMut(&mut dyn Tx) -> Result<(), DbError>,
    ) -> Result<(), DbError> {
        let behavior = match mode {
            Mode::Read => TransactionBehavior::Deferred,
            Mode::Write => TransactionBehavior::Immediate,
        };
        let mut tx = SqliteTx { tx: Transaction::new_unchecked(&self.conn, behavior)? };
        f(&mut tx)?;
        tx.tx.commit()?;
        Ok(())
    }
    fn reconnect(&mut self) -> Result<(), DbError> {
        Ok(())
    }
    fn sqlite_connection(&self) -> Option<&Connection> {
        Some(&self.conn)
    }
    fn retry_policy(&self) -> RetryPolicy {
        // A file has no connection to lose.
        RetryPolicy { retry_for: Duration::ZERO, ..RetryPolicy::default() }
    }
}
