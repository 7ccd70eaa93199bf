//! The shared backend: a PostgreSQL server, through the synchronous `postgres` client.
//!
//! Placeholders `?N` are renumbered `$N`; statements are prepared once per connection and
//! cached. Writers serialise with transaction-level advisory locks ([`Tx::lock`]) under READ
//! COMMITTED, so each statement after the lock sees every transaction committed before it;
//! readers get one REPEATABLE READ, READ ONLY snapshot.

use std::collections::HashMap;
use std::error::Error as _;
use std::time::Duration;

use postgres::types::{IsNull, ToSql, Type, to_sql_checked};
use postgres::{Client, IsolationLevel, NoTls, Statement};

use super::{DbError, Dialect, Mode, PgTarget, RetryPolicy, Row, Store, Tx, Val};

/// A one-line message for a client error: the server's own message and code where there is
/// one, else the client's with its cause (e.g. "connection refused").
pub(crate) fn describe(e: &postgres::Error) -> String {
    if let Some(db) = e.as_db_error() {
        let mut s = format!("{} ({}): {}", db.severity(), db.code().code(), db.message());
        if let Some(d) = db.detail() {
            s.push_str(&format!("; {d}"));
        }
        return s;
    }
    match e.source() {
        Some(cause) => format!("{e}: {cause}"),
        None => e.to_string(),
    }
}

/// Whether the error means the connection (or the server) went away, so a new connection
/// may succeed; also serialisation failures and deadlocks, which a rerun resolves.
fn is_transient(e: &postgres::Error) -> bool {
    if e.is_closed() {
        return true;
    }
    if let Some(code) = e.code() {
        let c = code.code();
        // 08: connection exception; 57P01-57P03: admin/crash shutdown, cannot connect now;
        // 40001 / 40P01: serialization failure / deadlock.
        return c.starts_with("08") || matches!(c, "57P01" | "57P02" | "57P03" | "40001" | "40P01");
    }
    let shown = e.to_string();
    matches!(
        shown.as_str(),
        "error communicating with the server" | "error connecting to server" | "timeout waiting for server"
    ) || e.source().is_some_and(|s| s.downcast_ref::<std::io::Error>().is_some())
}

fn classify(e: postgres::Error) -> DbError {
    if is_transient(&e) { DbError::Connection(describe(&e)) } else { DbError::Postgres(e) }
}

impl ToSql for Val {
    fn to_sql(&self, ty: &Type, out: &mut bytes::BytesMut) -> Result<IsNull, Box<dyn std::error::Error + Sync + Send>> {
        let mismatch = || -> Box<dyn std::error::Error + Sync + Send> {
            format!("cannot bind a {} value to a {ty} parameter", self.kind()).into()
        };
        match (self, ty) {
            (Val::Null, _) => Ok(IsNull::Yes),
            (Val::Int(v), &Type::INT8) => v.to_sql(ty, out),
            (Val::Int(v), &Type::INT4) => i32::try_from(*v).map_err(|_| mismatch())?.to_sql(ty, out),
            (Val::Int(v), &Type::INT2) => i16::try_from(*v).map_err(|_| mismatch())?.to_sql(ty, out),
            (Val::Int(v), &Type::BOOL) => (*v != 0).to_sql(ty, out),
            (Val::Int(v), &Type::FLOAT8) => (*v as f64).to_sql(ty, out),
            (Val::Real(v), &Type::FLOAT8) => v.to_sql(ty, out),
            (Val::Real(v), &Type::FLOAT4) => (*v as f32).to_sql(ty, out),
            (Val::Text(v), &Type::TEXT | &Type::VARCHAR | &Type::NAME | &Type::BPCHAR) => v.as_str().to_sql(ty, out),
            _ => Err(mismatch()),
        }
    }
    fn accepts(_: &Type) -> bool {
        true
    }
    to_sql_checked!();
}

fn read_row(r: &postgres::Row) -> Result<Row, DbError> {
    let mut out = Vec::with_capacity(r.len());
    for (i, col) in r.columns().iter().enumerate() {
        let ty = col.type_();
        let v = match *ty {
            Type::INT8 => r.try_get::<_, Option<i64>>(i)?.map(Val::Int),
            Type::INT4 => r.try_get::<_, Option<i32>>(i)?.map(|v| Val::Int(v.into())),
            Type::INT2 => r.try_get::<_, Option<i16>>(i)?.map(|v| Val::Int(v.into())),
            Type::BOOL => r.try_get::<_, Option<bool>>(i)?.map(|v| Val::Int(v.into())),
            Type::FLOAT8 => r.try_get::<_, Option<f64>>(i)?.map(Val::Real),
            Type::FLOAT4 => r.try_get::<_, Option<f32>>(i)?.map(|v| Val::Real(v.into())),
            Type::TEXT | Type::VARCHAR | Type::NAME | Type::BPCHAR => r.try_get::<_, Option<String>>(i)?.map(Val::Text),
            // `pg_advisory_xact_lock` and friends return `void`.
            Type::VOID => None,
            _ => {
                return Err(DbError::Type {
                    column: i,
                    expected: "a bigint, double, boolean or text column",
                    found: "another type",
                });
            }
        };
        out.push(v.unwrap_or(Val::Null));
    }
    Ok(Row(out))
}

/// `?N` placeholders as PostgreSQL's `$N`. checkup's statements have no `?` inside literals.
fn renumber(sql: &str) -> String {
    let b = sql.as_bytes();
    let mut out = String::with_capacity(sql.len());
    for (i, c) in sql.char_indices() {
        if c == '?' && b.get(i + 1).is_some_and(u8::is_ascii_digit) {
            out.push('$');
        } else {
            out.push(c);
        }
    }
    out
}

/// A connection to a PostgreSQL database.
pub struct PgStore {
    target: PgTarget,
    client: Client,
    statements: HashMap<String, Statement>,
    retry: RetryPolicy,
}

impl PgStore {
    /// Connects once: a server that is down or refuses us is an error now.
    pub fn connect(target: &PgTarget, retry: RetryPolicy) -> Result<PgStore, DbError> {
        let client = open_client(target)?;
        Ok(PgStore { target: target.clone(), client, statements: HashMap::new(), retry })
    }
}

/// A client with time limits where the URL sets none: 10 s to connect (a host that does not
/// answer would otherwise hold `connect` for minutes), TCP keepalives and a 30 s limit on
/// unacknowledged data, so a network that goes away mid-statement is noticed and retried
/// instead of hanging.
fn open_client(target: &PgTarget) -> Result<Client, postgres::Error> {
    let mut c: postgres::Config = target.url.parse()?;
    if c.get_connect_timeout().is_none() {
        c.connect_timeout(Duration::from_secs(10));
    }
    if c.get_application_name().is_none() {
        c.application_name("checkup");
    }
    c.keepalives(true).keepalives_idle(Duration::from_secs(30));
    if c.get_tcp_user_timeout().is_none() {
        c.tcp_user_timeout(Duration::from_secs(30));
    }
    c.connect(NoTls)
}

struct PgTx<'a> {
    tx: postgres::Transaction<'a>,
    statements: &'a mut HashMap<String, Statement>,
    retry: bool,
    /// The first transient error of this attempt: the attempt fails with it.
    broken: Option<String>,
}

impl PgTx<'_> {
    fn statement(&mut self, sql: &str) -> Result<Statement, DbError> {
        if let Some(s) = self.statements.get(sql) {
            return Ok(s.clone());
        }
        let s = self.tx.prepare(&renumber(sql)).map_err(|e| self.note(e))?;
        self.statements.insert(sql.to_owned(), s.clone());
        Ok(s)
    }
    fn note(&mut self, e: postgres::Error) -> DbError {
        let e = classify(e);
        if let DbError::Connection(m) = &e {
            self.broken.get_or_insert_with(|| m.clone());
        }
        e
    }
    fn args(args: &[Val]) -> Vec<&(dyn ToSql + Sync)> {
        args.iter().map(|v| v as &(dyn ToSql + Sync)).collect()
    }
}

impl Tx for PgTx<'_> {
    fn dialect(&self) -> Dialect {
        Dialect::Postgres
    }
    fn exec(&mut self, sql: &str, args: &[Val]) -> Result<u64, DbError> {
        let st = self.statement(sql)?;
        self.tx.execute(&st, &Self::args(args)).map_err(|e| self.note(e))
    }
    fn query(&mut self, sql: &str, args: &[Val]) -> Result<Vec<Row>, DbError> {
        let st = self.statement(sql)?;
        let rows = self.tx.query(&st, &Self::args(args)).map_err(|e| self.note(e))?;
        rows.iter().map(read_row).collect()
    }
    fn lock(&mut self, class: i32, id: i32) -> Result<(), DbError> {
        self.query(
            "SELECT pg_advisory_xact_lock(?1::INTEGER, ?2::INTEGER)",
            &[Val::Int(class.into()), Val::Int(id.into())],
        )?;
        Ok(())
    }
    fn is_retry(&self) -> bool {
        self.retry
    }
}

impl Store for PgStore {
    fn dialect(&self) -> Dialect {
        Dialect::Postgres
    }
    fn describe(&self) -> String {
        self.target.shown().to_owned()
    }
    fn attempt(
        &mut self,
        mode: Mode,
        retry: bool,
        f: &mut dyn FnMut(&mut dyn Tx) -> Result<(), DbError>,
    ) -> Result<(), DbError> {
        let builder = match mode {
            Mode::Read => {
                self.client.build_transaction().isolation_level(IsolationLevel::RepeatableRead).read_only(true)
            }
            Mode::Write => self.client.build_transaction().isolation_level(IsolationLevel::ReadCommitted),
        };
        let tx = builder.start().map_err(classify)?;
        let mut t = PgTx { tx, statements: &mut self.statements, retry, broken: None };
        let r = f(&mut t);
        let PgTx { tx, broken, .. } = t;
        let r = match r {
            Ok(()) => tx.commit().map_err(classify),
            Err(e) => {
                // Dropping the transaction rolls it back.
                drop(tx);
                Err(e)
            }
        };
        match (broken, r) {
            (Some(m), _) => Err(DbError::Connection(m)),
            (None, r) => r,
        }
    }
    fn reconnect(&mut self) -> Result<(), DbError> {
        self.statements.clear();
        self.client = open_client(&self.target).map_err(classify)?;
        Ok(())
    }
    fn retry_policy(&self) -> RetryPolicy {
        self.retry
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placeholders_are_renumbered() {
        assert_eq!(renumber("SELECT ?1, ?12 WHERE a = '?' AND b = ?2"), "SELECT $1, $12 WHERE a = '?' AND b = $2");
    }
}
