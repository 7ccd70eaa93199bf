//! Test fixtures: one store per test on either backend, so the same tests run on both.
//!
//! PostgreSQL tests need a server: `CHECKUP_TEST_PG_URL` (`.ci/run` starts one with
//! `tools/pg.sh` and sets it). Without it they print that they were skipped, past the test
//! harness's output capture so it shows, and return.

use std::io::Write;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::Location;

/// Which backend a test runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Backend {
    Sqlite,
    Postgres,
}

/// A fresh, empty store: a SQLite file in a temporary folder, or a schema of its own in the
/// test database (dropped at the end).
pub(crate) struct TestStore {
    pub location: Location,
    pub dir: tempfile::TempDir,
    pg: Option<(String, String)>,
}

/// The test server's URL, if one is configured.
pub(crate) fn pg_url() -> Option<String> {
    std::env::var("CHECKUP_TEST_PG_URL").ok().filter(|s| !s.is_empty())
}

/// Says on the terminal that `test` was skipped.
pub(crate) fn skipped(test: &str) {
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED {test}: no PostgreSQL server (set CHECKUP_TEST_PG_URL, e.g. to the URL `tools/pg.sh start` prints)"
    );
}

/// `base` with one more query key.
pub(crate) fn with_query(base: &str, kv: &str) -> String {
    format!("{base}{}{kv}", if base.contains('?') { '&' } else { '?' })
}

/// A fresh store for `test` on `backend`; `None` (after saying so) when PostgreSQL is wanted
/// but not configured.
pub(crate) fn store(backend: Backend, test: &str) -> Option<TestStore> {
    static N: AtomicUsize = AtomicUsize::new(0);
    let dir = tempfile::tempdir().expect("temporary folder");
    match backend {
        Backend::Sqlite => Some(TestStore { location: Location::Sqlite(dir.path().join("store.db")), dir, pg: None }),
        Backend::Postgres => {
            let Some(url) = pg_url() else {
                skipped(test);
                return None;
            };
            let schema = format!("t_{}_{}", std::process::id(), N.fetch_add(1, Ordering::Relaxed));
            let mut c = postgres::Client::connect(&url, postgres::NoTls).expect("test PostgreSQL server");
            c.batch_execute(&format!("DROP SCHEMA IF EXISTS {schema} CASCADE; CREATE SCHEMA {schema}")).unwrap();
            let location = Location::parse(&with_query(&url, &format!("options=-csearch_path%3D{schema}"))).unwrap();
            Some(TestStore { location, dir, pg: Some((url, schema)) })
        }
    }
}

impl TestStore {
    /// The location as a worker process gets it.
    pub fn arg(&self) -> String {
        match (&self.location, &self.pg) {
            (Location::Sqlite(p), _) => p.display().to_string(),
            (Location::Postgres(t), _) => t.url.clone(),
        }
    }
}

impl Drop for TestStore {
    fn drop(&mut self) {
        if let Some((url, schema)) = &self.pg
            && let Ok(mut c) = postgres::Client::connect(url, postgres::NoTls)
        {
            let _ = c.batch_execute(&format!("DROP SCHEMA IF EXISTS {schema} CASCADE"));
        }
    }
}

/// `on_both_backends!(a, b)`: tests `sqlite::a`, `postgres::a`, … calling `a(Backend)`.
macro_rules! on_both_backends {
    ($($name:ident),* $(,)?) => {
        mod sqlite {
            $( #[test] fn $name() { super::$name($crate::store::testing::Backend::Sqlite) } )*
        }
        mod postgres {
            $( #[test] fn $name() { super::$name($crate::store::testing::Backend::Postgres) } )*
        }
    };
}
pub(crate) use on_both_backends;
