//! The configuration file (`checkup.toml`): every hyperparameter of the detector, each with a
//! default, so a run is fully described by one small file plus the `--set section.key=value`
//! overrides given on the command line.
//!
//! Layering: defaults (the [`Default`] impls below, the only place a default is written) <- the
//! file <- the overrides, then one validation of the result. Validating only after merging lets an
//! override repair a file value; the errors still name where the offending value came from (file
//! and line, or the override text).
//!
//! Strictness: an unknown section or key is an error (a typo must not silently fall back to the
//! default), a value of the wrong type names the key and the expected type, and every range is
//! checked (`train.lr must be > 0, got -1`).
//!
//! The file is parsed by hand from a [`toml::Table`] rather than through serde so those messages
//! can name the key and line; [`Serialize`]/[`Deserialize`] are still derived (with the same
//! defaults and unknown-field rejection) so a model bundle can embed the configuration it was
//! trained with, e.g. as JSON.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};
use thiserror::Error;
use toml::Value;

use crate::fsutil::write_bytes_atomic;

/// The example configuration shipped at the repository root: every key with its default and a
/// comment. A test asserts it parses to [`Config::default`], so it can be written out as a
/// starting point (e.g. by a CLI `init`) without going stale.
pub const EXAMPLE_TOML: &str = include_str!("../checkup.toml");

/// Every section and its keys, in file order: the one list that the parser, the overrides, the
/// validation and the tests walk.
pub const KEYS: &[(&str, &[&str])] = &[
    ("data", &["channels", "sample_rate_hz"]),
    ("model", &["mode", "window", "hop", "hidden", "latent", "layers"]),
    (
        "train",
        &[
            "strategy",
            "scaler",
            "batch",
            "lr",
            "kl_weight",
            "max_epochs",
            "patience",
            "min_delta",
            "holdout_fraction",
            "max_windows_per_epoch",
            "seed",
            "threads",
        ],
    ),
    ("score", &["k", "top_time_fraction", "top_channels", "threshold", "expected_error", "error_floor"]),
];

/// The largest latent dimension accepted (`model.latent`); the KNN serves `1..=16` with a k-d tree.
pub const MAX_LATENT: usize = 16;

/// Why a configuration could not be loaded or is invalid. `origin` says where the value came
/// from: `checkup.toml line 12`, `--set model.window=0`, or empty for a value set in code.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read config {}: {source}", path.display())]
    Read { path: PathBuf, source: std::io::Error },
    #[error("cannot write config {}: {source}", path.display())]
    Write { path: PathBuf, source: std::io::Error },
    #[error("{origin}: invalid TOML: {message}")]
    Syntax { origin: String, message: String },
    #[error(
        "{origin}: unknown section or top-level key `{section}` (known sections: [data], [model], [train], [score])"
    )]
    UnknownSection { origin: String, section: String },
    #[error("{origin}: `{section}` must be a table ([{section}]), got {got}")]
    NotATable { origin: String, section: String, got: String },
    #[error("{origin}: unknown key {section}.{key} (known keys in [{section}]: {known})")]
    UnknownKey { origin: String, section: String, key: String, known: String },
    #[error("{}{key} must be {expected}, got {got}", prefix(origin))]
    WrongType { origin: String, key: String, expected: String, got: String },
    #[error("{}{key} must be {requirement}, got {got}", prefix(origin))]
    Invalid { origin: String, key: String, requirement: String, got: String },
    #[error("malformed override `{text}`: {reason} (expected section.key=value, e.g. model.window=50)")]
    MalformedOverride { text: String, reason: String },
}

fn prefix(origin: &str) -> String {
    if origin.is_empty() { String::new() } else { format!("{origin}: ") }
}

macro_rules! string_enum {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $var:ident => $s:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        pub enum $name {
            $($(#[$vm])* #[serde(rename = $s)] $var),+
        }

        impl $name {
            /// The spelling used in the configuration file.
            pub fn as_str(self) -> &'static str {
                match self { $($name::$var => $s),+ }
            }
            /// Every accepted spelling, for error messages.
            pub const NAMES: &'static [&'static str] = &[$($s),+];
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl FromStr for $name {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s {
                    $($s => Ok($name::$var),)+
                    _ => Err(one_of(Self::NAMES)),
                }
            }
        }
    };
}

fn one_of(names: &[&str]) -> String {
    let quoted: Vec<String> = names.iter().map(|n| format!("\"{n}\"")).collect();
    format!("one of {}", quoted.join(", "))
}

string_enum!(
    /// How the GRU-VAE sees a run (paper section 3.3).
    Mode {
        /// Independent windows of `model.window` steps, the hidden state reset for each.
        Stateless => "stateless",
        /// The whole run in order, the hidden state carried across truncated-BPTT chunks of
        /// `model.window` steps.
        Stateful => "stateful",
    }
);

string_enum!(
    /// Which data the model is trained on (paper section 3.2).
    Strategy {
        /// Standard: only the labelled normal runs.
        Std => "std",
        /// Pre-training only: only the unlabelled runs.
        Pt => "pt",
        /// Pre-training on unlabelled runs, then fine-tuning on the labelled normal runs.
        Ft => "ft",
    }
);

string_enum!(
    /// Which runs the per-channel standardisation is fitted on.
    ScalerFit {
        /// The runs the (final) model is trained on.
        Train => "train",
        /// The unlabelled pre-training runs (more data; keeps pre-trained weights meaningful
        /// when fine-tuning).
        Pretrain => "pretrain",
    }
);

string_enum!(
    /// Where the denominator of the error ratio comes from.
    ExpectedError {
        /// The KNN over the reference latents (the paper's method).
        Knn => "knn",
        /// `e_exp = 1`: the score is the raw reconstruction error (the paper's ablation).
        None => "none",
        /// `e_exp[f]` = the reference runs' mean reconstruction error of channel `f`, the same
        /// at every step: the KNN's limit as `k` grows to the whole reference set. Puts channels
        /// that are reconstructed well and noisy channels on one scale without the KNN's
        /// dependence on the latent neighbourhood.
        Channel => "channel",
    }
);

/// How the decision threshold on `s_sample` is chosen from labelled scores.
/// Written `"max_f1"` or `"fpr:<alpha>"` in the file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ThresholdRule {
    /// The cut that maximises F1 on the fit set (needs normal and anomalous runs).
    MaxF1,
    /// The lowest cut that keeps the false-positive rate on the normal runs at most `alpha`
    /// (`0 <= alpha <= 1`); needs only normal runs.
    Fpr(f64),
}

impl fmt::Display for ThresholdRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ThresholdRule::MaxF1 => f.write_str("max_f1"),
            // `{}` of an f64 is the shortest text that parses back to the same value.
            ThresholdRule::Fpr(a) => write!(f, "fpr:{a}"),
        }
    }
}

const THRESHOLD_SPELLING: &str = "\"max_f1\" or \"fpr:<alpha>\" with 0 <= alpha <= 1";

impl FromStr for ThresholdRule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "max_f1" {
            return Ok(ThresholdRule::MaxF1);
        }
        let alpha = s
            .strip_prefix("fpr:")
            .and_then(|a| a.trim().parse::<f64>().ok())
            .ok_or_else(|| THRESHOLD_SPELLING.to_string())?;
        if (0.0..=1.0).contains(&alpha) { Ok(ThresholdRule::Fpr(alpha)) } else { Err(THRESHOLD_SPELLING.to_string()) }
    }
}

impl Serialize for ThresholdRule {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for ThresholdRule {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(|e: String| serde::de::Error::custom(format!("threshold must be {e}")))
    }
}

/// `[data]`: which columns of the run files are the channels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DataSection {
    /// Channel names to use, in this order; empty = every non-time column in file order.
    pub channels: Vec<String>,
    /// Sample rate in Hz; `None` = taken from the training data's time column.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sample_rate_hz: Option<f64>,
}

// Written out rather than derived so that every default of the file sits in a `Default` impl.
#[allow(clippy::derivable_impls)]
impl Default for DataSection {
    fn default() -> Self {
        DataSection { channels: Vec::new(), sample_rate_hz: None }
    }
}

/// `[model]`: the GRU-VAE's shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModelSection {
    pub mode: Mode,
    /// Window length in steps (stateless) or truncated-BPTT chunk length (stateful).
    pub window: usize,
    /// Step between the starts of consecutive stateless windows (`1..=window`).
    pub hop: usize,
    /// GRU hidden size.
    pub hidden: usize,
    /// Latent dimension `L` (`1..=16`).
    pub latent: usize,
    /// GRU depth (the paper does not say; 1).
    pub layers: usize,
}

impl Default for ModelSection {
    fn default() -> Self {
        ModelSection { mode: Mode::Stateless, window: 20, hop: 1, hidden: 128, latent: 3, layers: 1 }
    }
}

/// `[train]`: optimisation and early stopping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainSection {
    pub strategy: Strategy,
    pub scaler: ScalerFit,
    /// Windows per mini-batch.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Weight of the KL term of the ELBO.
    pub kl_weight: f64,
    pub max_epochs: usize,
    /// Epochs without sufficient hold-out improvement before stopping.
    pub patience: usize,
    /// Relative improvement of the hold-out loss that counts as progress.
    pub min_delta: f64,
    /// Fraction of whole training runs held out for early stopping (at least 1 run).
    pub holdout_fraction: f64,
    /// Cap on windows drawn per epoch (a fresh random subset each epoch); 0 = no cap.
    /// Default 20 000: hop-1 windows overlap by `W - 1` steps, so an epoch over all of them
    /// mostly repeats itself; the cap bounds an epoch's time on large sets (the simulator's
    /// paper preset: ~130 000 training windows, its pretrain split ~670 000) and leaves small
    /// ones (TEP ~1 100, SKAB ~10 000 after the hold-out) untouched. Measured in the README.
    pub max_windows_per_epoch: usize,
    pub seed: u64,
    /// Worker threads; 0 = all cores.
    pub threads: usize,
}

impl Default for TrainSection {
    fn default() -> Self {
        TrainSection {
            strategy: Strategy::Std,
            scaler: ScalerFit::Train,
            batch: 128,
            lr: 1e-3,
            kl_weight: 0.1,
            max_epochs: 50,
            patience: 5,
            min_delta: 1e-4,
            holdout_fraction: 0.2,
            max_windows_per_epoch: 20_000,
            seed: 0,
            threads: 0,
        }
    }
}

/// `[score]`: expected error, anomaly score and threshold (paper sections 2.2-2.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScoreSection {
    /// Neighbours averaged by the KNN (the paper does not give k). Default 100: the best mean
    /// validation AUROC over TEP, SKAB and both simulator presets among k in 5..200 (README).
    pub k: usize,
    /// Fraction of time steps (the highest ratios) averaged per channel, in `(0, 1]`.
    pub top_time_fraction: f64,
    /// Number of channels (the highest scores) averaged into the run score.
    pub top_channels: usize,
    pub threshold: ThresholdRule,
    /// Where `e_exp` comes from. Default `None` (e_exp = 1, the paper's ablation): averaged
    /// over the data sets we validated on (TEP, SKAB, both simulator presets) it gave a higher
    /// validation AUROC than the KNN at any k (the KNN won only on the paper preset's
    /// validation split, and lost there on test), and it is the only setting that beats the
    /// stats-kNN baseline on both real test sets. `Knn` is the paper's full model; the reference
    /// set is always stored in the bundle, so `--set score.expected_error=knn` switches at
    /// scoring time without retraining.
    pub expected_error: ExpectedError,
    /// Lower clamp of `e_exp` before dividing, `> 0`.
    pub error_floor: f64,
}

impl Default for ScoreSection {
    fn default() -> Self {
        ScoreSection {
            k: 100,
            top_time_fraction: 0.5,
            top_channels: 3,
            threshold: ThresholdRule::MaxF1,
            expected_error: ExpectedError::None,
            error_floor: 1e-12,
        }
    }
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub data: DataSection,
    pub model: ModelSection,
    pub train: TrainSection,
    pub score: ScoreSection,
}

/// What is wrong with one value, before the key's origin is attached.
enum Problem {
    UnknownKey,
    Type(String),
    Invalid(String),
}

/// Where each key's current value came from (`"model.window"` -> `"checkup.toml line 3"`).
type Origins = BTreeMap<String, String>;

impl Config {
    /// Defaults <- the TOML text `s`, validated. `source_name` (usually the file name) names the
    /// source in error messages.
    pub fn from_toml_str(s: &str, source_name: &str) -> Result<Config, ConfigError> {
        let mut cfg = Config::default();
        let mut origins = Origins::new();
        cfg.merge_toml(s, source_name, &mut origins)?;
        cfg.validate_with(&origins)?;
        Ok(cfg)
    }

    /// Defaults <- the file at `path`, validated.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        Config::from_sources(Some(path), &[] as &[&str])
    }

    /// The CLI's full layering: defaults <- the file (if any) <- the `section.key=value`
    /// overrides in order, validated once at the end, so an override may repair a file value.
    pub fn from_sources<S: AsRef<str>>(path: Option<&Path>, overrides: &[S]) -> Result<Config, ConfigError> {
        let mut cfg = Config::default();
        let mut origins = Origins::new();
        if let Some(path) = path {
            let text = std::fs::read_to_string(path)
                .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
            cfg.merge_toml(&text, &path.display().to_string(), &mut origins)?;
        }
        cfg.merge_overrides(overrides, &mut origins)?;
        cfg.validate_with(&origins)?;
        Ok(cfg)
    }

    /// Applies `--set section.key=value` overrides in order, then validates. The value is read
    /// as a TOML value (`50`, `1e-3`, `["a", "b"]`) and, if it is not one, taken as a plain
    /// string (`stateful`, `fpr:0.05`).
    pub fn apply_overrides<S: AsRef<str>>(&mut self, overrides: &[S]) -> Result<(), ConfigError> {
        let mut origins = Origins::new();
        self.merge_overrides(overrides, &mut origins)?;
        self.validate_with(&origins)
    }

    /// The configuration as TOML; [`Config::from_toml_str`] reads it back to an equal value.
    pub fn to_toml_string(&self) -> String {
        // Plain structs of numbers, strings, arrays and skipped `None`s always serialise; a
        // failure here is a bug in this module, not bad input.
        toml::to_string(self).expect("Config is always representable as TOML")
    }

    /// Writes [`Config::to_toml_string`] to `path` atomically.
    pub fn save(&self, path: &Path) -> Result<(), ConfigError> {
        write_bytes_atomic(path, self.to_toml_string().as_bytes())
            .map_err(|source| ConfigError::Write { path: path.to_path_buf(), source })
    }

    /// Checks every range and the cross-key rules (`model.hop <= model.window` in stateless
    /// mode). Needed after changing fields in code; the loaders call it themselves.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_with(&Origins::new())
    }

    fn validate_with(&self, origins: &Origins) -> Result<(), ConfigError> {
        let origin = |key: &str| origins.get(key).cloned().unwrap_or_default();
        for (section, keys) in KEYS {
            for key in *keys {
                let full = format!("{section}.{key}");
                if let Err((requirement, got)) = self.check_key(&full) {
                    return Err(ConfigError::Invalid { origin: origin(&full), key: full, requirement, got });
                }
            }
        }
        if self.model.mode == Mode::Stateless && self.model.hop > self.model.window {
            return Err(ConfigError::Invalid {
                origin: origin("model.hop"),
                key: "model.hop".into(),
                requirement: format!(
                    "<= model.window ({}) in stateless mode, or time steps would be skipped",
                    self.model.window
                ),
                got: self.model.hop.to_string(),
            });
        }
        Ok(())
    }

    /// The range rule of one key on the typed value: `Err((requirement, got))`.
    fn check_key(&self, full: &str) -> Result<(), (String, String)> {
        fn at_least(v: usize, min: usize) -> Result<(), (String, String)> {
            if v >= min { Ok(()) } else { Err((format!(">= {min}"), v.to_string())) }
        }
        fn float(v: f64, ok: bool, requirement: &str) -> Result<(), (String, String)> {
            if ok && v.is_finite() { Ok(()) } else { Err((requirement.to_string(), v.to_string())) }
        }
        let (d, m, t, s) = (&self.data, &self.model, &self.train, &self.score);
        match full {
            "data.channels" => {
                for (i, c) in d.channels.iter().enumerate() {
                    if c.trim().is_empty() {
                        return Err(("a list of non-empty names".into(), format!("{c:?}")));
                    }
                    if d.channels[..i].contains(c) {
                        return Err(("a list without duplicates".into(), format!("{c:?} twice")));
                    }
                }
                Ok(())
            }
            "data.sample_rate_hz" => match d.sample_rate_hz {
                Some(hz) => float(hz, hz > 0.0, "> 0 (or absent: taken from the data)"),
                None => Ok(()),
            },
            "model.window" => at_least(m.window, 1),
            "model.hop" => at_least(m.hop, 1),
            "model.hidden" => at_least(m.hidden, 1),
            "model.latent" => {
                if (1..=MAX_LATENT).contains(&m.latent) {
                    Ok(())
                } else {
                    Err((format!("in 1..={MAX_LATENT}"), m.latent.to_string()))
                }
            }
            "model.layers" => at_least(m.layers, 1),
            "train.batch" => at_least(t.batch, 1),
            "train.lr" => float(t.lr, t.lr > 0.0, "> 0"),
            "train.kl_weight" => float(t.kl_weight, t.kl_weight >= 0.0, ">= 0"),
            "train.max_epochs" => at_least(t.max_epochs, 1),
            "train.patience" => at_least(t.patience, 1),
            "train.min_delta" => float(t.min_delta, t.min_delta >= 0.0, ">= 0"),
            "train.holdout_fraction" => {
                float(t.holdout_fraction, t.holdout_fraction > 0.0 && t.holdout_fraction < 1.0, "in (0, 1)")
            }
            "score.k" => at_least(s.k, 1),
            "score.top_time_fraction" => {
                float(s.top_time_fraction, s.top_time_fraction > 0.0 && s.top_time_fraction <= 1.0, "in (0, 1]")
            }
            "score.top_channels" => at_least(s.top_channels, 1),
            "score.threshold" => match s.threshold {
                ThresholdRule::Fpr(a) if !(0.0..=1.0).contains(&a) => {
                    Err((THRESHOLD_SPELLING.into(), s.threshold.to_string()))
                }
                _ => Ok(()),
            },
            "score.error_floor" => float(s.error_floor, s.error_floor > 0.0, "> 0"),
            // Enums, `seed`, `threads` and `max_windows_per_epoch` have no invalid values.
            _ => Ok(()),
        }
    }

    /// Merges the TOML document `s` into `self`, recording each key's origin.
    fn merge_toml(&mut self, s: &str, source_name: &str, origins: &mut Origins) -> Result<(), ConfigError> {
        let table: toml::Table = s.parse().map_err(|e: toml::de::Error| ConfigError::Syntax {
            origin: source_name.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let lines = key_lines(s);
        let origin_of = |section: &str, key: Option<&str>| -> String {
            let at = match key {
                Some(k) => lines.get(&(section.to_string(), k.to_string())),
                None => lines.get(&(section.to_string(), String::new())),
            };
            match at {
                Some(line) => format!("{source_name} line {line}"),
                None => source_name.to_string(),
            }
        };
        for (section, value) in &table {
            let Some(keys) = section_keys(section) else {
                return Err(ConfigError::UnknownSection { origin: origin_of(section, None), section: section.clone() });
            };
            let Value::Table(entries) = value else {
                return Err(ConfigError::NotATable {
                    origin: origin_of(section, None),
                    section: section.clone(),
                    got: describe(value),
                });
            };
            for (key, v) in entries {
                let origin = origin_of(section, Some(key));
                self.set_reporting(section, key, v, keys, &origin)?;
                origins.insert(format!("{section}.{key}"), origin);
            }
        }
        Ok(())
    }

    fn merge_overrides<S: AsRef<str>>(&mut self, overrides: &[S], origins: &mut Origins) -> Result<(), ConfigError> {
        for text in overrides {
            let text = text.as_ref();
            let malformed =
                |reason: &str| ConfigError::MalformedOverride { text: text.to_string(), reason: reason.to_string() };
            let (path, raw) = text.split_once('=').ok_or_else(|| malformed("no `=`"))?;
            let (section, key) = path.trim().split_once('.').ok_or_else(|| malformed("the key must be section.key"))?;
            if section.is_empty() || key.is_empty() || key.contains('.') {
                return Err(malformed("the key must be section.key"));
            }
            let origin = format!("--set {text}");
            let keys = section_keys(section)
                .ok_or_else(|| ConfigError::UnknownSection { origin: origin.clone(), section: section.to_string() })?;
            let value = override_value(raw.trim());
            self.set_reporting(section, key, &value, keys, &origin)?;
            origins.insert(format!("{section}.{key}"), origin);
        }
        Ok(())
    }

    fn set_reporting(
        &mut self,
        section: &str,
        key: &str,
        v: &Value,
        keys: &[&str],
        origin: &str,
    ) -> Result<(), ConfigError> {
        self.set_value(section, key, v).map_err(|p| match p {
            Problem::UnknownKey => ConfigError::UnknownKey {
                origin: origin.to_string(),
                section: section.to_string(),
                key: key.to_string(),
                known: keys.join(", "),
            },
            Problem::Type(expected) => ConfigError::WrongType {
                origin: origin.to_string(),
                key: format!("{section}.{key}"),
                expected,
                got: describe(v),
            },
            Problem::Invalid(requirement) => ConfigError::Invalid {
                origin: origin.to_string(),
                key: format!("{section}.{key}"),
                requirement,
                got: describe(v),
            },
        })
    }

    /// Converts `v` to the key's type and stores it; ranges are checked later by `validate`.
    fn set_value(&mut self, section: &str, key: &str, v: &Value) -> Result<(), Problem> {
        let (d, m, t, s) = (&mut self.data, &mut self.model, &mut self.train, &mut self.score);
        match (section, key) {
            ("data", "channels") => d.channels = strings(v)?,
            ("data", "sample_rate_hz") => d.sample_rate_hz = Some(number(v)?),
            ("model", "mode") => m.mode = parsed(v)?,
            ("model", "window") => m.window = count(v)?,
            ("model", "hop") => m.hop = count(v)?,
            ("model", "hidden") => m.hidden = count(v)?,
            ("model", "latent") => m.latent = count(v)?,
            ("model", "layers") => m.layers = count(v)?,
            ("train", "strategy") => t.strategy = parsed(v)?,
            ("train", "scaler") => t.scaler = parsed(v)?,
            ("train", "batch") => t.batch = count(v)?,
            ("train", "lr") => t.lr = number(v)?,
            ("train", "kl_weight") => t.kl_weight = number(v)?,
            ("train", "max_epochs") => t.max_epochs = count(v)?,
            ("train", "patience") => t.patience = count(v)?,
            ("train", "min_delta") => t.min_delta = number(v)?,
            ("train", "holdout_fraction") => t.holdout_fraction = number(v)?,
            ("train", "max_windows_per_epoch") => t.max_windows_per_epoch = count(v)?,
            ("train", "seed") => t.seed = count::<u64>(v)?,
            ("train", "threads") => t.threads = count(v)?,
            ("score", "k") => s.k = count(v)?,
            ("score", "top_time_fraction") => s.top_time_fraction = number(v)?,
            ("score", "top_channels") => s.top_channels = count(v)?,
            ("score", "threshold") => s.threshold = parsed(v)?,
            ("score", "expected_error") => s.expected_error = parsed(v)?,
            ("score", "error_floor") => s.error_floor = number(v)?,
            _ => return Err(Problem::UnknownKey),
        }
        Ok(())
    }
}

fn section_keys(section: &str) -> Option<&'static [&'static str]> {
    KEYS.iter().find(|(s, _)| *s == section).map(|(_, k)| *k)
}

/// A non-negative integer of the field's type.
fn count<T: TryFrom<i64>>(v: &Value) -> Result<T, Problem> {
    match v {
        Value::Integer(i) => T::try_from(*i).map_err(|_| Problem::Invalid("a non-negative integer".into())),
        _ => Err(Problem::Type("an integer".into())),
    }
}

/// A number; integers are accepted where a float is expected (`lr = 1`).
fn number(v: &Value) -> Result<f64, Problem> {
    match v {
        Value::Float(f) => Ok(*f),
        Value::Integer(i) => Ok(*i as f64),
        _ => Err(Problem::Type("a number".into())),
    }
}

fn strings(v: &Value) -> Result<Vec<String>, Problem> {
    let err = || Problem::Type("an array of strings".into());
    let Value::Array(items) = v else {
        return Err(err());
    };
    items.iter().map(|x| x.as_str().map(str::to_string)).collect::<Option<Vec<_>>>().ok_or_else(err)
}

/// A string parsed by the key's [`FromStr`], whose error text lists the accepted spellings.
fn parsed<T: FromStr<Err = String>>(v: &Value) -> Result<T, Problem> {
    match v {
        Value::String(s) => s.parse().map_err(Problem::Invalid),
        // No spelling is empty, so parsing "" yields the list of accepted spellings.
        _ => Err(Problem::Type(T::from_str("").err().unwrap_or_else(|| "a string".into()))),
    }
}

/// A short description of a value for error messages: `integer -1`, `string "abc"`.
fn describe(v: &Value) -> String {
    match v {
        Value::String(s) => format!("string {s:?}"),
        Value::Integer(i) => format!("integer {i}"),
        Value::Float(f) => format!("float {f}"),
        Value::Boolean(b) => format!("boolean {b}"),
        Value::Datetime(d) => format!("datetime {d}"),
        Value::Array(a) => format!("array {}", Value::Array(a.clone())),
        Value::Table(_) => "a table".to_string(),
    }
}

/// Reads an override's value as TOML, falling back to the raw text as a string.
fn override_value(raw: &str) -> Value {
    match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) if t.len() == 1 => t.remove("v").unwrap_or_else(|| Value::String(raw.into())),
        _ => Value::String(raw.to_string()),
    }
}

/// 1-based line of every key: `(section, key)`, and `(section, "")` for the section itself.
/// A second, span-keeping parse of the same text; only used to point error messages at a line.
fn key_lines(s: &str) -> BTreeMap<(String, String), usize> {
    let line_of = |byte: usize| s[..byte.min(s.len())].matches('\n').count() + 1;
    let mut out = BTreeMap::new();
    let Ok(doc) = toml::de::DeTable::parse(s) else {
        return out;
    };
    for (section, value) in doc.get_ref().iter() {
        let name = section.get_ref().to_string();
        out.insert((name.clone(), String::new()), line_of(section.span().start));
        if let toml::de::DeValue::Table(entries) = value.get_ref() {
            for (key, _) in entries.iter() {
                out.insert((name.clone(), key.get_ref().to_string()), line_of(key.span().start));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(s: &str) -> String {
        Config::from_toml_str(s, "test.toml").unwrap_err().to_string()
    }

    #[test]
    fn example_file_equals_defaults_and_documents_every_key() {
        let cfg = Config::from_toml_str(EXAMPLE_TOML, "checkup.toml").unwrap();
        assert_eq!(cfg, Config::default());
        // Every key appears, set or (for an unset Option) commented out, with a comment line
        // directly above it.
        let lines: Vec<&str> = EXAMPLE_TOML.lines().collect();
        for (section, keys) in KEYS {
            assert!(lines.contains(&format!("[{section}]").as_str()), "[{section}] missing");
            for key in *keys {
                let pos = lines
                    .iter()
                    .position(|l| {
                        let l = l.trim_start_matches("# ");
                        l.starts_with(&format!("{key} =")) && !l.starts_with(&format!("{key} =="))
                    })
                    .unwrap_or_else(|| panic!("{section}.{key} not in checkup.toml"));
                assert!(pos > 0 && lines[pos - 1].starts_with('#'), "{section}.{key} has no comment above it");
            }
        }
    }

    #[test]
    fn defaults_are_the_papers_where_it_gives_them() {
        let c = Config::default();
        assert_eq!(c.model.latent, 3);
        assert_eq!(c.score.top_time_fraction, 0.5);
        assert_eq!(c.score.top_channels, 3);
        assert_eq!(c.train.max_epochs, 50);
        assert_eq!(c.train.patience, 5);
        // Not the paper's: chosen on validation (see the field's docs).
        assert_eq!(c.score.expected_error, ExpectedError::None);
        c.validate().unwrap();
    }

    #[test]
    fn file_values_override_defaults_and_round_trip() {
        let text = r#"
[data]
channels = ["speed", "yaw_rate"]
sample_rate_hz = 100
[model]
mode = "stateful"
window = 50
[train]
strategy = "ft"
scaler = "pretrain"
lr = 2.5e-5
seed = 42
[score]
threshold = "fpr:0.05"
expected_error = "none"
"#;
        let c = Config::from_toml_str(text, "x.toml").unwrap();
        assert_eq!(c.data.channels, vec!["speed", "yaw_rate"]);
        assert_eq!(c.data.sample_rate_hz, Some(100.0));
        assert_eq!(c.model.mode, Mode::Stateful);
        assert_eq!(c.model.window, 50);
        assert_eq!(c.model.hidden, 128, "untouched keys keep their default");
        assert_eq!(c.train.strategy, Strategy::Ft);
        assert_eq!(c.train.scaler, ScalerFit::Pretrain);
        assert_eq!(c.train.lr, 2.5e-5);
        assert_eq!(c.train.seed, 42);
        assert_eq!(c.score.threshold, ThresholdRule::Fpr(0.05));
        assert_eq!(c.score.expected_error, ExpectedError::None);

        let back = Config::from_toml_str(&c.to_toml_string(), "round-trip").unwrap();
        assert_eq!(back, c);
        let def = Config::default();
        assert_eq!(Config::from_toml_str(&def.to_toml_string(), "rt").unwrap(), def);
        // The serde path (used to embed the config in a bundle) agrees too.
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<Config>(&json).unwrap(), c);
        assert!(json.contains("\"fpr:0.05\""), "{json}");
    }

    #[test]
    fn unknown_sections_and_keys_are_errors_naming_them() {
        let e = err("[model]\nwindow = 20\nwindw = 30\n");
        assert!(e.contains("unknown key model.windw"), "{e}");
        assert!(e.contains("test.toml line 3"), "{e}");
        assert!(e.contains("window, hop"), "lists the known keys: {e}");
        let e = err("[modle]\nwindow = 20\n");
        assert!(e.contains("`modle`") && e.contains("line 1"), "{e}");
        let e = err("window = 20\n");
        assert!(e.contains("`window`"), "{e}");
        let e = err("model = 3\n");
        assert!(e.contains("`model` must be a table"), "{e}");
    }

    #[test]
    fn wrong_types_name_key_and_expected_type() {
        let e = err("[model]\n\nwindow = \"big\"\n");
        assert_eq!(e, "test.toml line 3: model.window must be an integer, got string \"big\"");
        let e = err("[model]\nwindow = 2.5\n");
        assert!(e.contains("model.window must be an integer, got float 2.5"), "{e}");
        let e = err("[train]\nlr = \"fast\"\n");
        assert!(e.contains("train.lr must be a number"), "{e}");
        let e = err("[data]\nchannels = [\"a\", 1]\n");
        assert!(e.contains("data.channels must be an array of strings"), "{e}");
        let e = err("[model]\nmode = \"stateles\"\n");
        assert!(e.contains("model.mode must be one of \"stateless\", \"stateful\""), "{e}");
        let e = err("[model]\nmode = 1\n");
        assert!(e.ends_with("model.mode must be one of \"stateless\", \"stateful\", got integer 1"), "{e}");
        let e = err("[score]\nthreshold = \"fpr:abc\"\n");
        assert!(e.contains("score.threshold must be \"max_f1\" or"), "{e}");
        let e = err("[model]\nwindow = -3\n");
        assert!(e.contains("model.window must be a non-negative integer, got integer -3"), "{e}");
        let e = err("[model\nwindow = 3\n");
        assert!(e.starts_with("test.toml: invalid TOML"), "{e}");
    }

    #[test]
    fn ranges_are_checked_with_origin() {
        assert_eq!(err("[train]\nlr = -1\n"), "test.toml line 2: train.lr must be > 0, got -1");
        for (text, needle) in [
            ("[model]\nwindow = 0", "model.window must be >= 1, got 0"),
            ("[model]\nlatent = 17", "model.latent must be in 1..=16, got 17"),
            ("[train]\nholdout_fraction = 1.0", "train.holdout_fraction must be in (0, 1)"),
            ("[train]\nkl_weight = nan", "train.kl_weight must be >= 0, got NaN"),
            ("[score]\ntop_time_fraction = 0", "score.top_time_fraction must be in (0, 1]"),
            ("[score]\nerror_floor = 0.0", "score.error_floor must be > 0"),
            ("[score]\nthreshold = \"fpr:1.5\"", "score.threshold must be"),
            ("[score]\nk = 0", "score.k must be >= 1"),
            ("[data]\nsample_rate_hz = -5", "data.sample_rate_hz must be > 0"),
            ("[data]\nchannels = [\"a\", \"a\"]", "without duplicates"),
            ("[model]\nwindow = 5\nhop = 6", "model.hop must be <= model.window (5)"),
        ] {
            let e = err(text);
            assert!(e.contains(needle), "{text}: {e}");
        }
        // hop > window is fine when stateful (no hop there).
        Config::from_toml_str("[model]\nmode = \"stateful\"\nwindow = 5\nhop = 6", "t").unwrap();
        // A value set in code is validated without an origin.
        let mut c = Config::default();
        c.train.batch = 0;
        assert_eq!(c.validate().unwrap_err().to_string(), "train.batch must be >= 1, got 0");
    }

    #[test]
    fn overrides_parse_toml_or_fall_back_to_string() {
        let mut c = Config::default();
        c.apply_overrides(&[
            "score.threshold=fpr:0.05",
            "model.window=50",
            "data.channels=[\"a\",\"b\"]",
            "model.mode=stateful",
            "train.lr=1e-2",
            " train.seed = 7 ",
            "data.sample_rate_hz=50",
        ])
        .unwrap();
        assert_eq!(c.score.threshold, ThresholdRule::Fpr(0.05));
        assert_eq!(c.model.window, 50);
        assert_eq!(c.data.channels, vec!["a", "b"]);
        assert_eq!(c.model.mode, Mode::Stateful);
        assert_eq!(c.train.lr, 1e-2);
        assert_eq!(c.train.seed, 7);
        assert_eq!(c.data.sample_rate_hz, Some(50.0));

        let mut c = Config::default();
        let e = c.apply_overrides(&["model.windw=5"]).unwrap_err().to_string();
        assert!(e.contains("--set model.windw=5: unknown key model.windw"), "{e}");
        let e = c.apply_overrides(&["modl.window=5"]).unwrap_err().to_string();
        assert!(e.contains("`modl`"), "{e}");
        for bad in ["model.window", "window=5", "model.=5", "a.b.c=1"] {
            let e = c.apply_overrides(&[bad]).unwrap_err();
            assert!(matches!(e, ConfigError::MalformedOverride { .. }), "{bad}: {e}");
            assert!(e.to_string().contains(bad), "{e}");
        }
        let e = c.apply_overrides(&["model.window=abc"]).unwrap_err().to_string();
        assert_eq!(e, "--set model.window=abc: model.window must be an integer, got string \"abc\"");
        // A value that smuggles a second key is just a (wrongly typed) string.
        let e = c.apply_overrides(&["model.window=1\nhop = 2"]).unwrap_err();
        assert!(matches!(e, ConfigError::WrongType { .. }), "{e}");
        let e = c.apply_overrides(&["train.lr=-1"]).unwrap_err().to_string();
        assert_eq!(e, "--set train.lr=-1: train.lr must be > 0, got -1");
    }

    #[test]
    fn layering_defaults_file_overrides_then_validation() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        // The file alone is invalid (hop > window) but the override repairs it.
        std::fs::write(&p, "[model]\nwindow = 4\nhop = 8\n[train]\nbatch = 16\n").unwrap();
        let c = Config::from_sources(Some(&p), &["model.window=10"]).unwrap();
        assert_eq!((c.model.window, c.model.hop, c.train.batch), (10, 8, 16));
        // Without the repair the error names the file and the line of hop.
        let e = Config::load(&p).unwrap_err().to_string();
        assert!(e.contains("c.toml line 3: model.hop must be <="), "{e}");
        // The override wins over the file.
        let c = Config::from_sources(Some(&p), &["train.batch=32", "model.hop=2"]).unwrap();
        assert_eq!(c.train.batch, 32);
        // No file: defaults <- overrides.
        let c = Config::from_sources(None, &["score.k=5"]).unwrap();
        assert_eq!(c.score.k, 5);
        let e = Config::load(&dir.path().join("missing.toml")).unwrap_err();
        assert!(matches!(e, ConfigError::Read { .. }) && e.to_string().contains("missing.toml"));
    }

    #[test]
    fn save_writes_a_loadable_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.toml");
        let mut c = Config::default();
        c.score.threshold = ThresholdRule::Fpr(0.1);
        c.model.latent = 8;
        c.save(&p).unwrap();
        assert_eq!(Config::load(&p).unwrap(), c);
    }

    #[test]
    fn threshold_rule_spellings() {
        assert_eq!("max_f1".parse::<ThresholdRule>(), Ok(ThresholdRule::MaxF1));
        assert_eq!("fpr:0".parse::<ThresholdRule>(), Ok(ThresholdRule::Fpr(0.0)));
        assert_eq!("fpr:1".parse::<ThresholdRule>(), Ok(ThresholdRule::Fpr(1.0)));
        for bad in ["fpr:", "fpr:-0.1", "fpr:nan", "maxf1", "fpr0.05"] {
            assert!(bad.parse::<ThresholdRule>().is_err(), "{bad}");
        }
        assert_eq!(ThresholdRule::Fpr(0.05).to_string(), "fpr:0.05");
    }
}
