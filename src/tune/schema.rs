//! The tables of a study store, for SQLite and for PostgreSQL (same tables, same columns,
//! except where a parameter's value is kept; see [`STUDY_SCHEMA`]).

use crate::store::Schema;

/// Advisory-lock class of study writers: `(STUDY_LOCK, study_id)` serialises the writes of one
/// study across every worker (PostgreSQL; a SQLite write holds the whole file anyway).
pub(crate) const STUDY_LOCK: i32 = 0x636b_7374; // "ckst"
/// Advisory lock `(SCHEMA_LOCK, 1)` serialises schema creation and migration, and the creation of
/// studies.
pub(crate) const SCHEMA_LOCK: i32 = 0x636b_7363; // "cksc"

/// Version 1. SQLite: `trial_params.value` is untyped, so integers, reals and text keep their
/// type and floats their exact bits. PostgreSQL has no untyped column: one column per kind,
/// exactly one of them set (`DOUBLE PRECISION` travels in binary, so floats keep their bits
/// too). Times are Unix seconds as doubles on both.
pub(crate) static STUDY_SCHEMA: Schema = Schema {
    sqlite_key: Some("schema_version"),
    postgres_key: "study_schema_version",
    lock: (SCHEMA_LOCK, 1),
    sqlite: &["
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
"],
    postgres: &["
CREATE TABLE studies (
    study_id     BIGSERIAL PRIMARY KEY,
    name         TEXT NOT NULL UNIQUE,
    direction    TEXT NOT NULL,
    space        TEXT NOT NULL,
    created_unix DOUBLE PRECISION NOT NULL
);
CREATE TABLE trials (
    study_id       BIGINT NOT NULL REFERENCES studies(study_id),
    number         BIGINT NOT NULL,
    state          TEXT NOT NULL CHECK (state IN ('RUNNING', 'COMPLETE', 'FAILED', 'PRUNED')),
    value          DOUBLE PRECISION,
    attrs          TEXT NOT NULL DEFAULT '{}',
    started_unix   DOUBLE PRECISION NOT NULL,
    finished_unix  DOUBLE PRECISION,
    duration_s     DOUBLE PRECISION,
    heartbeat_unix DOUBLE PRECISION NOT NULL,
    owner_host     TEXT NOT NULL,
    owner_pid      BIGINT NOT NULL,
    owner_token    TEXT NOT NULL,
    message        TEXT,
    PRIMARY KEY (study_id, number)
);
CREATE INDEX trials_by_state ON trials(study_id, state);
CREATE TABLE trial_params (
    study_id    BIGINT NOT NULL,
    number      BIGINT NOT NULL,
    name        TEXT NOT NULL,
    int_value   BIGINT,
    float_value DOUBLE PRECISION,
    text_value  TEXT,
    CHECK (num_nonnulls(int_value, float_value, text_value) = 1),
    PRIMARY KEY (study_id, number, name),
    FOREIGN KEY (study_id, number) REFERENCES trials(study_id, number)
);
CREATE TABLE trial_intermediate (
    study_id BIGINT NOT NULL,
    number   BIGINT NOT NULL,
    step     BIGINT NOT NULL,
    value    DOUBLE PRECISION,
    PRIMARY KEY (study_id, number, step),
    FOREIGN KEY (study_id, number) REFERENCES trials(study_id, number)
);
"],
};
