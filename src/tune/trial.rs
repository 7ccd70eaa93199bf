//! What a trial is: its state machine, its record and a one-line summary for logs and the CLI.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::space::Params;

/// Whether a larger or a smaller objective value is better. checkup maximises validation AUROC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    #[default]
    Maximize,
    Minimize,
}

impl Direction {
    /// Whether `a` is strictly better than `b` in this direction.
    pub fn better(self, a: f64, b: f64) -> bool {
        match self {
            Direction::Maximize => a > b,
            Direction::Minimize => a < b,
        }
    }

    /// Orders values best first (NaN never reaches here: non-finite values fail a trial).
    pub fn cmp_best_first(self, a: f64, b: f64) -> std::cmp::Ordering {
        match self {
            Direction::Maximize => b.total_cmp(&a),
            Direction::Minimize => a.total_cmp(&b),
        }
    }

    /// The name stored in a study file.
    pub fn as_str(self) -> &'static str {
        match self {
            Direction::Maximize => "maximize",
            Direction::Minimize => "minimize",
        }
    }
}

impl fmt::Display for Direction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A string that is not a [`Direction`] or [`TrialState`] name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown {what} '{found}'")]
pub struct ParseNameError {
    pub what: &'static str,
    pub found: String,
}

impl FromStr for Direction {
    type Err = ParseNameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "maximize" => Ok(Direction::Maximize),
            "minimize" => Ok(Direction::Minimize),
            _ => Err(ParseNameError { what: "direction", found: s.to_owned() }),
        }
    }
}

/// Where a trial is in its life: RUNNING from `ask` until exactly one of `tell` (COMPLETE, or
/// FAILED for a non-finite value), `fail` (FAILED) or `prune` (PRUNED); the last three are final.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum TrialState {
    Running,
    Complete,
    Failed,
    Pruned,
}

impl TrialState {
    /// The name stored in a study file.
    pub fn as_str(self) -> &'static str {
        match self {
            TrialState::Running => "RUNNING",
            TrialState::Complete => "COMPLETE",
            TrialState::Failed => "FAILED",
            TrialState::Pruned => "PRUNED",
        }
    }

    /// Whether the trial has ended (any state but RUNNING).
    pub fn is_finished(self) -> bool {
        self != TrialState::Running
    }
}

impl fmt::Display for TrialState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for TrialState {
    type Err = ParseNameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "RUNNING" => Ok(TrialState::Running),
            "COMPLETE" => Ok(TrialState::Complete),
            "FAILED" => Ok(TrialState::Failed),
            "PRUNED" => Ok(TrialState::Pruned),
            _ => Err(ParseNameError { what: "trial state", found: s.to_owned() }),
        }
    }
}

/// The process that asked for a trial; used to tell a trial whose worker died from one that is
/// still being trained.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Owner {
    pub host: String,
    pub pid: u32,
}

/// One trial of a study, as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    /// 0-based, unique within the study, in the order trials were asked for.
    pub number: u64,
    pub state: TrialState,
    pub params: Params,
    /// The objective for COMPLETE; the last intermediate value (if any) for PRUNED; `None`
    /// otherwise.
    pub value: Option<f64>,
    /// User attributes (e.g. `{"epochs": 23}`), always a JSON object.
    pub attrs: serde_json::Value,
    /// Intermediate values by step (e.g. epoch); NaN where a NaN was reported.
    pub intermediate: BTreeMap<u64, f64>,
    /// Unix time in seconds when the trial was asked for.
    pub started_unix: f64,
    /// Unix time in seconds when the trial reached its final state.
    pub finished_unix: Option<f64>,
    /// `finished_unix - started_unix`, in seconds.
    pub duration_s: Option<f64>,
    pub owner: Owner,
    /// Why the trial failed (or was marked failed on reopen).
    pub message: Option<String>,
}

impl Trial {
    /// One line for logs and `checkup tune` output, e.g.
    /// `#12 COMPLETE value=0.9123 hidden=512 kl_weight=0.372 lr=2.508e-5 window=100 12.3s`.
    pub fn summary_line(&self) -> String {
        let mut s = format!("#{} {}", self.number, self.state);
        match self.value {
            Some(v) => s.push_str(&format!(" value={v:.6}")),
            None => s.push_str(" value=-"),
        }
        for (k, v) in &self.params {
            match v {
                super::ParamValue::Float(x) => s.push_str(&format!(" {k}={}", short_float(*x))),
                v => s.push_str(&format!(" {k}={v}")),
            }
        }
        if let Some(last) = self.intermediate.keys().next_back() {
            s.push_str(&format!(" steps={}", last + 1));
        }
        if let Some(d) = self.duration_s {
            s.push_str(&format!(" {d:.1}s"));
        }
        if let Some(m) = &self.message {
            s.push_str(&format!(" ({m})"));
        }
        s
    }
}

/// Four significant digits, plain or scientific, whichever a person reads faster.
fn short_float(x: f64) -> String {
    let a = x.abs();
    if a != 0.0 && !(1e-3..1e4).contains(&a) {
        format!("{x:.3e}")
    } else {
        let s = format!("{x:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_owned()
    }
}

/// Formats unix seconds as `YYYY-MM-DDTHH:MM:SSZ` (UTC) without a date library.
pub fn format_unix_utc(t: f64) -> String {
    if !t.is_finite() {
        return "-".to_owned();
    }
    let secs = t.floor() as i64;
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    // Civil-from-days (proleptic Gregorian), valid for any day count in range.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tune::ParamValue;

    #[test]
    fn names_round_trip() {
        for s in [TrialState::Running, TrialState::Complete, TrialState::Failed, TrialState::Pruned] {
            assert_eq!(s.as_str().parse::<TrialState>(), Ok(s));
        }
        for d in [Direction::Maximize, Direction::Minimize] {
            assert_eq!(d.as_str().parse::<Direction>(), Ok(d));
        }
        assert!("DONE".parse::<TrialState>().is_err());
    }

    #[test]
    fn direction_orders_best_first() {
        let mut v = vec![0.2, 0.9, 0.5];
        v.sort_by(|a, b| Direction::Maximize.cmp_best_first(*a, *b));
        assert_eq!(v, [0.9, 0.5, 0.2]);
        v.sort_by(|a, b| Direction::Minimize.cmp_best_first(*a, *b));
        assert_eq!(v, [0.2, 0.5, 0.9]);
        assert!(Direction::Maximize.better(1.0, 0.5));
        assert!(Direction::Minimize.better(0.5, 1.0));
        assert!(!Direction::Minimize.better(0.5, 0.5));
    }

    #[test]
    fn utc_formatting_known_dates() {
        assert_eq!(format_unix_utc(0.0), "1970-01-01T00:00:00Z");
        assert_eq!(format_unix_utc(951_782_400.5), "2000-02-29T00:00:00Z");
        assert_eq!(format_unix_utc(1_767_225_599.0), "2025-12-31T23:59:59Z");
        assert_eq!(format_unix_utc(-1.0), "1969-12-31T23:59:59Z");
    }

    #[test]
    fn summary_line_shows_state_value_params_and_duration() {
        let mut params = Params::new();
        params.insert("lr".into(), ParamValue::Float(2.508e-5));
        params.insert("kl_weight".into(), ParamValue::Float(0.372));
        params.insert("window".into(), ParamValue::Int(100));
        let t = Trial {
            number: 12,
            state: TrialState::Complete,
            params,
            value: Some(0.9123),
            attrs: serde_json::json!({}),
            intermediate: [(0, 0.5), (1, 0.7)].into_iter().collect(),
            started_unix: 10.0,
            finished_unix: Some(22.34),
            duration_s: Some(12.34),
            owner: Owner { host: "h".into(), pid: 1 },
            message: None,
        };
        assert_eq!(
            t.summary_line(),
            "#12 COMPLETE value=0.912300 kl_weight=0.372 lr=2.508e-5 window=100 steps=2 12.3s"
        );
    }
}
