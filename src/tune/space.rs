//! The search space: which hyper-parameters a study tunes and over which range.
//!
//! A space is plain data (serde) because a study stores it next to its trials: resuming a study
//! with a different space would mix trials drawn from different distributions into one
//! history, so [`crate::tune::Study::open`] compares the stored space with the given one and
//! refuses a mismatch.

use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Serialize};

/// One sampled value of a hyper-parameter.
///
/// Serialised untagged (`50`, `0.372`, `"adam"`) so stored spaces and exports stay readable;
/// serde_json keeps `1` (an integer) and `1.0` (a float) apart, so the variant survives a round
/// trip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ParamValue {
    Int(i64),
    Float(f64),
    Str(String),
}

impl ParamValue {
    /// The name of the variant, for error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            ParamValue::Int(_) => "int",
            ParamValue::Float(_) => "float",
            ParamValue::Str(_) => "string",
        }
    }
}

impl fmt::Display for ParamValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParamValue::Int(v) => write!(f, "{v}"),
            // `{}` on f64 prints the shortest representation that reads back to the same bits.
            ParamValue::Float(v) => write!(f, "{v}"),
            ParamValue::Str(v) => f.write_str(v),
        }
    }
}

impl From<i64> for ParamValue {
    fn from(v: i64) -> Self {
        ParamValue::Int(v)
    }
}
impl From<f64> for ParamValue {
    fn from(v: f64) -> Self {
        ParamValue::Float(v)
    }
}
impl From<&str> for ParamValue {
    fn from(v: &str) -> Self {
        ParamValue::Str(v.to_owned())
    }
}

/// The parameters of one trial, by name. A `BTreeMap` so iteration (and so sampling and every
/// serialisation) follows one fixed order.
pub type Params = BTreeMap<String, ParamValue>;

/// Why a parameter could not be read from [`Params`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("parameter '{name}' is missing")]
    Missing { name: String },
    #[error("parameter '{name}' is {found} {value}, expected {expected}")]
    WrongType { name: String, expected: &'static str, found: &'static str, value: String },
}

/// Typed access to [`Params`], so the objective reads `params.get_i64("window")?` instead of
/// matching on [`ParamValue`] by hand.
pub trait ParamsExt {
    /// A float or an int parameter as `f64` (ints widen, so a categorical `{20, 50, 100}` reads
    /// as a number too).
    fn get_f64(&self, name: &str) -> Result<f64, ParamError>;
    /// An int parameter (a float is an error, even if integral: the space said float).
    fn get_i64(&self, name: &str) -> Result<i64, ParamError>;
    /// A string parameter.
    fn get_str(&self, name: &str) -> Result<&str, ParamError>;
}

fn lookup<'a>(p: &'a Params, name: &str) -> Result<&'a ParamValue, ParamError> {
    p.get(name).ok_or_else(|| ParamError::Missing { name: name.to_owned() })
}

fn wrong(name: &str, expected: &'static str, v: &ParamValue) -> ParamError {
    ParamError::WrongType { name: name.to_owned(), expected, found: v.kind(), value: v.to_string() }
}

impl ParamsExt for Params {
    fn get_f64(&self, name: &str) -> Result<f64, ParamError> {
        match lookup(self, name)? {
            ParamValue::Float(v) => Ok(*v),
            ParamValue::Int(v) => Ok(*v as f64),
            v => Err(wrong(name, "a number", v)),
        }
    }
    fn get_i64(&self, name: &str) -> Result<i64, ParamError> {
        match lookup(self, name)? {
            ParamValue::Int(v) => Ok(*v),
            v => Err(wrong(name, "int", v)),
        }
    }
    fn get_str(&self, name: &str) -> Result<&str, ParamError> {
        match lookup(self, name)? {
            ParamValue::Str(v) => Ok(v),
            v => Err(wrong(name, "string", v)),
        }
    }
}

/// The distribution one parameter is drawn from.
///
/// `log` means the sampler works on `ln(x)`: a learning rate from 1e-5 to 1e-3 should spend as
/// many trials between 1e-5 and 1e-4 as between 1e-4 and 1e-3.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Distribution {
    /// One of a fixed list of values, unordered (the sampler does not assume 50 is between 20 and
    /// 100).
    Categorical { choices: Vec<ParamValue> },
    /// An integer in `low..=high`.
    Int { low: i64, high: i64, log: bool },
    /// A float in `low..=high`.
    Float { low: f64, high: f64, log: bool },
}

impl Distribution {
    /// Checks the bounds: finite, `low <= high`, `low > 0` for log, categorical choices
    /// non-empty, finite and distinct.
    pub fn validate(&self, name: &str) -> Result<(), SpaceError> {
        let bad = |reason: String| Err(SpaceError::Invalid { name: name.to_owned(), reason });
        match self {
            Distribution::Categorical { choices } => {
                if choices.is_empty() {
                    return bad("categorical with no choices".into());
                }
                for (i, c) in choices.iter().enumerate() {
                    if let ParamValue::Float(v) = c
                        && !v.is_finite()
                    {
                        return bad(format!("choice {v} is not finite"));
                    }
                    if choices[..i].contains(c) {
                        return bad(format!("choice {c} appears twice"));
                    }
                }
            }
            Distribution::Int { low, high, log } => {
                if low > high {
                    return bad(format!("int low {low} > high {high}"));
                }
                if *log && *low < 1 {
                    return bad(format!("log int needs low >= 1, got {low}"));
                }
            }
            Distribution::Float { low, high, log } => {
                if !low.is_finite() || !high.is_finite() {
                    return bad(format!("float bounds {low}..{high} are not finite"));
                }
                if low > high {
                    return bad(format!("float low {low} > high {high}"));
                }
                if *log && *low <= 0.0 {
                    return bad(format!("log float needs low > 0, got {low}"));
                }
            }
        }
        Ok(())
    }

    /// Whether `v` is a value this distribution can produce (right variant, within bounds, one
    /// of the choices). Used to ignore foreign values in a history instead of trusting them.
    pub fn contains(&self, v: &ParamValue) -> bool {
        match (self, v) {
            (Distribution::Categorical { choices }, v) => choices.contains(v),
            (Distribution::Int { low, high, .. }, ParamValue::Int(x)) => low <= x && x <= high,
            (Distribution::Float { low, high, .. }, ParamValue::Float(x)) => *low <= *x && *x <= *high,
            _ => false,
        }
    }
}

impl fmt::Display for Distribution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let log = |l: bool| if l { " (log)" } else { "" };
        match self {
            Distribution::Categorical { choices } => {
                let c: Vec<String> = choices.iter().map(|c| c.to_string()).collect();
                write!(f, "{{{}}}", c.join(", "))
            }
            Distribution::Int { low, high, log: l } => write!(f, "int {low}..={high}{}", log(*l)),
            Distribution::Float { low, high, log: l } => {
                write!(f, "float {low}..={high}{}", log(*l))
            }
        }
    }
}

/// Errors in defining a search space.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpaceError {
    #[error("search space has no parameters")]
    Empty,
    #[error("parameter name must not be empty")]
    EmptyName,
    #[error("parameter '{name}' is defined twice")]
    Duplicate { name: String },
    #[error("parameter '{name}': {reason}")]
    Invalid { name: String, reason: String },
}

/// The parameters of a study and their distributions, in name order.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct SearchSpace {
    params: BTreeMap<String, Distribution>,
}

impl SearchSpace {
    /// An empty space; add parameters with the builder methods.
    pub fn new() -> Self {
        Self::default()
    }

    /// The space of the paper's Table "Hyperparameters for optimization": window {20, 50, 100}
    /// and hidden {128, 256, 384, 512} as categoricals (the paper lists them as sets),
    /// `kl_weight` uniform in 0.01..1.0 and `lr` log-uniform in 1e-5..1e-3.
    pub fn paper() -> Self {
        let ints = |v: &[i64]| v.iter().map(|&x| ParamValue::Int(x)).collect::<Vec<_>>();
        let mut params = BTreeMap::new();
        params.insert("window".to_owned(), Distribution::Categorical { choices: ints(&[20, 50, 100]) });
        params.insert("hidden".to_owned(), Distribution::Categorical { choices: ints(&[128, 256, 384, 512]) });
        params.insert("kl_weight".to_owned(), Distribution::Float { low: 0.01, high: 1.0, log: false });
        params.insert("lr".to_owned(), Distribution::Float { low: 1e-5, high: 1e-3, log: true });
        Self { params }
    }

    /// Adds a parameter after validating it.
    pub fn add(mut self, name: &str, dist: Distribution) -> Result<Self, SpaceError> {
        if name.is_empty() {
            return Err(SpaceError::EmptyName);
        }
        if self.params.contains_key(name) {
            return Err(SpaceError::Duplicate { name: name.to_owned() });
        }
        dist.validate(name)?;
        self.params.insert(name.to_owned(), dist);
        Ok(self)
    }

    /// Adds a categorical parameter.
    pub fn categorical<V: Into<ParamValue>>(
        self,
        name: &str,
        choices: impl IntoIterator<Item = V>,
    ) -> Result<Self, SpaceError> {
        let choices = choices.into_iter().map(Into::into).collect();
        self.add(name, Distribution::Categorical { choices })
    }

    /// Adds an integer parameter in `low..=high`.
    pub fn int(self, name: &str, low: i64, high: i64, log: bool) -> Result<Self, SpaceError> {
        self.add(name, Distribution::Int { low, high, log })
    }

    /// Adds a float parameter in `low..=high`.
    pub fn float(self, name: &str, low: f64, high: f64, log: bool) -> Result<Self, SpaceError> {
        self.add(name, Distribution::Float { low, high, log })
    }

    /// Validates every parameter; needed for spaces that came from serde rather than the builder.
    pub fn validate(&self) -> Result<(), SpaceError> {
        if self.params.is_empty() {
            return Err(SpaceError::Empty);
        }
        for (name, d) in &self.params {
            if name.is_empty() {
                return Err(SpaceError::EmptyName);
            }
            d.validate(name)?;
        }
        Ok(())
    }

    /// The parameters in name order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Distribution)> {
        self.params.iter().map(|(k, v)| (k.as_str(), v))
    }

    /// The distribution of one parameter.
    pub fn get(&self, name: &str) -> Option<&Distribution> {
        self.params.get(name)
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// Whether the space has no parameter.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Whether `p` has exactly this space's parameters, each a value its distribution can
    /// produce.
    pub fn contains(&self, p: &Params) -> bool {
        p.len() == self.params.len() && self.params.iter().all(|(k, d)| p.get(k).is_some_and(|v| d.contains(v)))
    }

    /// A human-readable list of how `other` differs from `self` (for the mismatch error).
    pub fn diff(&self, other: &SearchSpace) -> String {
        let mut out = Vec::new();
        for (k, d) in &self.params {
            match other.params.get(k) {
                None => out.push(format!("'{k}' only in the stored space ({d})")),
                Some(o) if o != d => out.push(format!("'{k}' stored as {d}, given as {o}")),
                Some(_) => {}
            }
        }
        for (k, d) in &other.params {
            if !self.params.contains_key(k) {
                out.push(format!("'{k}' only in the given space ({d})"));
            }
        }
        out.join("; ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_space_matches_table() {
        let s = SearchSpace::paper();
        s.validate().unwrap();
        assert_eq!(s.len(), 4);
        assert_eq!(
            s.get("window"),
            Some(&Distribution::Categorical { choices: vec![20.into(), 50.into(), 100.into()] })
        );
        assert_eq!(s.get("lr"), Some(&Distribution::Float { low: 1e-5, high: 1e-3, log: true }));
        let names: Vec<&str> = s.iter().map(|(n, _)| n).collect();
        assert_eq!(names, ["hidden", "kl_weight", "lr", "window"]);
    }

    #[test]
    fn builder_rejects_bad_definitions() {
        let s = SearchSpace::new();
        assert_eq!(s.clone().float("", 0.0, 1.0, false), Err(SpaceError::EmptyName));
        assert!(matches!(s.clone().float("x", 1.0, 0.0, false), Err(SpaceError::Invalid { .. })));
        assert!(matches!(s.clone().float("x", 0.0, 1.0, true), Err(SpaceError::Invalid { .. })));
        assert!(matches!(s.clone().float("x", 0.0, f64::INFINITY, false), Err(SpaceError::Invalid { .. })));
        assert!(matches!(s.clone().int("n", 0, 10, true), Err(SpaceError::Invalid { .. })));
        assert!(matches!(s.clone().categorical::<i64>("c", []), Err(SpaceError::Invalid { .. })));
        assert!(matches!(s.clone().categorical("c", [1i64, 2, 1]), Err(SpaceError::Invalid { .. })));
        let e = s.clone().int("n", 0, 3, false).unwrap().int("n", 0, 3, false).unwrap_err();
        assert_eq!(e, SpaceError::Duplicate { name: "n".into() });
        assert!(e.to_string().contains("'n'"));
        assert_eq!(SearchSpace::new().validate(), Err(SpaceError::Empty));
    }

    #[test]
    fn serde_round_trip_keeps_int_float_and_string_apart() {
        let s = SearchSpace::new()
            .categorical("c", [ParamValue::Int(1), ParamValue::Float(1.0), "1".into()])
            .unwrap()
            .float("lr", 1e-5, 1e-3, true)
            .unwrap()
            .int("n", -3, 7, false)
            .unwrap();
        let json = serde_json::to_string(&s).unwrap();
        let back: SearchSpace = serde_json::from_str(&json).unwrap();
        assert_eq!(back, s);
        // Serialising is canonical: the same space always gives the same string.
        assert_eq!(serde_json::to_string(&back).unwrap(), json);
        assert!(json.contains(r#""choices":[1,1.0,"1"]"#), "{json}");
    }

    #[test]
    fn params_accessors_convert_or_name_the_problem() {
        let mut p = Params::new();
        p.insert("window".into(), 50.into());
        p.insert("lr".into(), 1e-4.into());
        p.insert("opt".into(), "adam".into());
        assert_eq!(p.get_f64("window"), Ok(50.0));
        assert_eq!(p.get_f64("lr"), Ok(1e-4));
        assert_eq!(p.get_i64("window"), Ok(50));
        assert_eq!(p.get_str("opt"), Ok("adam"));
        let e = p.get_i64("lr").unwrap_err();
        assert!(e.to_string().contains("'lr'") && e.to_string().contains("float"));
        assert!(p.get_f64("opt").is_err());
        assert_eq!(p.get_str("nope"), Err(ParamError::Missing { name: "nope".into() }));
    }

    #[test]
    fn contains_checks_kind_and_bounds() {
        let s = SearchSpace::paper();
        let mut p = Params::new();
        p.insert("window".into(), 50.into());
        p.insert("hidden".into(), 256.into());
        p.insert("kl_weight".into(), 0.5.into());
        p.insert("lr".into(), 1e-4.into());
        assert!(s.contains(&p));
        p.insert("window".into(), 51.into());
        assert!(!s.contains(&p));
        p.insert("window".into(), 50.into());
        p.insert("lr".into(), 1e-2.into());
        assert!(!s.contains(&p));
        p.insert("lr".into(), ParamValue::Int(0));
        assert!(!s.contains(&p));
    }

    #[test]
    fn diff_names_each_difference() {
        let a = SearchSpace::paper();
        let b = SearchSpace::new()
            .categorical("window", [20i64, 50])
            .unwrap()
            .float("lr", 1e-5, 1e-3, true)
            .unwrap()
            .float("dropout", 0.0, 0.5, false)
            .unwrap();
        let d = a.diff(&b);
        assert!(d.contains("'window' stored as {20, 50, 100}, given as {20, 50}"), "{d}");
        assert!(d.contains("'hidden' only in the stored space"), "{d}");
        assert!(d.contains("'dropout' only in the given space"), "{d}");
        assert!(!d.contains("'lr'"), "{d}");
    }
}
