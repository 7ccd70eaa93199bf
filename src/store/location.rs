//! What `--study` and `--history` name: a SQLite file, or a PostgreSQL server by URL.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// A store's location.
#[derive(Debug, Clone, PartialEq)]
pub enum Location {
    /// A SQLite file (created when missing).
    Sqlite(PathBuf),
    /// A PostgreSQL database.
    Postgres(PgTarget),
}

/// A PostgreSQL database named by a `postgres://` (or `postgresql://`) URL, e.g.
/// `postgres://tuner:secret@db.lab:5432/checkup?study=stl&sslmode=disable`.
///
/// The query key `study` is checkup's (the study's name in the database); every other key goes
/// to the client as a connection parameter (`connect_timeout`, `application_name`, `host` for a
/// Unix socket folder, …; unknown ones are an error when parsing).
#[derive(Clone, PartialEq)]
pub struct PgTarget {
    /// The URL given to the client, without checkup's own keys.
    pub(crate) url: String,
    /// The URL with the password replaced by `***`, for messages.
    shown: String,
    /// `?study=NAME`.
    pub study: Option<String>,
}

impl fmt::Debug for PgTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PgTarget").field("url", &self.shown).field("study", &self.study).finish()
    }
}

/// A malformed location.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{shown}: {why}")]
pub struct LocationError {
    pub shown: String,
    pub why: String,
}

const SCHEMES: [&str; 2] = ["postgres://", "postgresql://"];

/// Decodes `%XX` escapes (URL query values).
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' => {
                let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
                out.push(u8::from_str_radix(hex, 16).ok()?);
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).ok()
}

/// The URL with the password (between `user:` and `@` in the authority) hidden.
fn hide_password(url: &str) -> String {
    let Some(scheme_end) = url.find("://").map(|i| i + 3) else { return url.to_owned() };
    let rest = &url[scheme_end..];
    let auth_end = rest.find(['/', '?']).unwrap_or(rest.len());
    let auth = &rest[..auth_end];
    match auth.rfind('@') {
        Some(at) if auth[..at].contains(':') => {
            let user = &auth[..auth[..at].find(':').unwrap_or(at)];
            format!("{}{user}:***{}", &url[..scheme_end], &rest[at..])
        }
        _ => url.to_owned(),
    }
}

impl Location {
    /// Parses what the user typed: a `postgres://` / `postgresql://` URL, else a file path.
    pub fn parse(s: &str) -> Result<Location, LocationError> {
        let Some(scheme) = SCHEMES.iter().find(|p| s.get(..p.len()).is_some_and(|h| h.eq_ignore_ascii_case(p))) else {
            if s.is_empty() {
                return Err(LocationError { shown: "''".into(), why: "an empty file name".into() });
            }
            return Ok(Location::Sqlite(PathBuf::from(s)));
        };
        // The client reads lower-case schemes only.
        let s = &format!("{scheme}{}", &s[scheme.len()..]);
        let shown = hide_password(s);
        let err = |why: String| LocationError { shown: shown.clone(), why };
        let (base, query) = s.split_once('?').unwrap_or((s, ""));
        let mut study = None;
        let mut kept = Vec::new();
        for pair in query.split('&').filter(|p| !p.is_empty()) {
            let (k, v) = pair.split_once('=').unwrap_or((pair, ""));
            if k == "study" {
                let name =
                    percent_decode(v).ok_or_else(|| err(format!("study name {v:?} is not valid percent-encoding")))?;
                if name.is_empty() {
                    return Err(err("?study= needs a name".into()));
                }
                if study.replace(name).is_some() {
                    return Err(err("?study= given twice".into()));
                }
            } else {
                kept.push(pair);
            }
        }
        let url = if kept.is_empty() { base.to_owned() } else { format!("{base}?{}", kept.join("&")) };
        // Let the client check the rest now, so a typo is an error before any work starts.
        url.parse::<postgres::Config>().map_err(|e| err(format!("not a PostgreSQL connection URL: {e}")))?;
        Ok(Location::Postgres(PgTarget { shown: hide_password(&url), url, study }))
    }

    /// The study name the location carries (`?study=`), if any.
    pub fn study_name(&self) -> Option<&str> {
        match self {
            Location::Sqlite(_) => None,
            Location::Postgres(t) => t.study.as_deref(),
        }
    }

    /// The file, for a SQLite location.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Location::Sqlite(p) => Some(p),
            Location::Postgres(_) => None,
        }
    }
}

impl PgTarget {
    /// The URL as shown in messages (password hidden, `study` key dropped).
    pub fn shown(&self) -> &str {
        &self.shown
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Sqlite(p) => write!(f, "{}", p.display()),
            Location::Postgres(t) => f.write_str(&t.shown),
        }
    }
}

impl FromStr for Location {
    type Err = LocationError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Location::parse(s)
    }
}

impl From<&Path> for Location {
    fn from(p: &Path) -> Self {
        Location::Sqlite(p.to_owned())
    }
}

impl From<PathBuf> for Location {
    fn from(p: PathBuf) -> Self {
        Location::Sqlite(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_stay_paths_and_urls_lose_checkups_keys_and_passwords() {
        assert_eq!(Location::parse("study.db").unwrap(), Location::Sqlite("study.db".into()));
        assert_eq!(Location::parse("./postgres://x").unwrap(), Location::Sqlite("./postgres://x".into()));
        let l =
            Location::parse("postgres://tuner:s3cret@db.lab:5433/checkup?study=stl%20std&connect_timeout=5").unwrap();
        assert_eq!(l.study_name(), Some("stl std"));
        let Location::Postgres(t) = &l else { panic!("{l:?}") };
        assert_eq!(t.url, "postgres://tuner:s3cret@db.lab:5433/checkup?connect_timeout=5");
        assert_eq!(l.to_string(), "postgres://tuner:***@db.lab:5433/checkup?connect_timeout=5");
        assert!(!format!("{l:?}").contains("s3cret"));
        let l = Location::parse("POSTGRESQL://u@h/db").unwrap();
        assert_eq!((l.study_name(), l.to_string().as_str()), (None, "postgresql://u@h/db"));
    }

    #[test]
    fn malformed_urls_are_errors_that_hide_the_password() {
        for (url, why) in [
            ("postgres://u:pw@h/db?study=", "needs a name"),
            ("postgres://u:pw@h/db?study=a&study=b", "given twice"),
            ("postgres://u:pw@h/db?study=%zz", "percent-encoding"),
            ("postgres://u:pw@h/db?frobnicate=1", "not a PostgreSQL connection URL"),
            ("postgres://u:pw@h:notaport/db", "not a PostgreSQL connection URL"),
        ] {
            let e = Location::parse(url).unwrap_err().to_string();
            assert!(e.contains(why), "{url}: {e}");
            assert!(e.starts_with("postgres://u:***@h") && !e.contains("pw@"), "{e}");
        }
        assert!(Location::parse("").is_err());
    }
}
