//! The configuration file (`checkup.toml`): every hyperparameter of the detector, each with a
//! default, so a run is fully described by one small file plus the `--set section.key=value`
//! overrides given on the command line.
//!
//! **One key, one declaration.** Every key is declared once, in the `settings!` block below:
//! its section, name, type, default, doc text, range rule and (where the tuner searches it) its
//! search-space alias. Everything else is derived from that one list: the section structs and
//! their `Default`, TOML parsing, `--set`, unknown-key, type and range errors, the commented
//! `checkup.toml` ([`example_toml`]; a test checks the shipped file equals it), the key list of
//! `--help` ([`keys_help`]) and the tuner's parameter mapping ([`Config::set_param`], typed
//! values, no text round trip). Adding a key is one entry in that block plus its use.
//!
//! **Validate once, hand checked types down** (the `ParamGuard` pattern): [`Config`] is the
//! unchecked, serialisable form; [`Config::check`] runs every range rule and returns a
//! [`Checked`] configuration, the only way to the typed parameters the pipeline takes
//! ([`Checked::train_options`], [`Checked::score_params`], [`Checked::model_shape`]). The modules
//! that train, score and threshold take those types and never see this module.
//!
//! Layering: defaults <- the file <- the overrides, then one check of the result. Checking only
//! after merging lets an override repair a file value; the errors still name where the offending
//! value came from (file and line, or the override text). An unknown section or key is an error
//! (a typo must not silently fall back to the default), a value of the wrong type names the key
//! and the expected type, and every range is checked (`train.lr must be > 0, got -1`).
//!
//! **Resource limits.** Every size that allocates (window, hop, hidden, latent, layers, batch,
//! threads, k, epochs) has an upper bound, written in its doc line, so an absurd value is an
//! error naming the key rather than an allocation.

use std::collections::BTreeMap;
use std::ops::Deref;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use thiserror::Error;
use toml::Value;

use crate::fsutil::write_bytes_atomic;
use crate::model::{GruVaeConfig, MAX_HIDDEN, MAX_LATENT, MAX_LAYERS};

pub use crate::calibration::Calibration;
pub use crate::model::precision::Precision;
pub use crate::scaler::ScalerFit;
pub use crate::score::{ExpectedError, ScoreParams};
pub use crate::statistics::{StatisticsBalance, StatisticsSpread};
pub use crate::threshold::{Midpoint, ThresholdRule};
pub use crate::train::{Strategy, TrainOptions};
pub use crate::windows::Mode;

/// The example configuration shipped at the repository root; a test asserts it equals
/// [`example_toml`], so it never goes stale.
pub const EXAMPLE_TOML: &str = include_str!("../checkup.toml");

/// The longest window (stateless) or TBPTT chunk (stateful), in time steps.
pub const MAX_WINDOW: usize = 10_000;
/// The largest mini-batch, in windows.
pub const MAX_BATCH: usize = 65_536;
/// The most worker threads.
pub const MAX_THREADS: usize = 1024;
/// The most neighbours of the KNN.
pub const MAX_K: usize = 100_000;
/// The most epochs of one training phase.
pub const MAX_EPOCHS: usize = 100_000;

/// The largest configuration file read (1 MiB; the full example is a few KiB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The text of a configuration file: a regular file of at most [`MAX_CONFIG_BYTES`].
pub fn read_config_text(path: &Path) -> Result<String, ConfigError> {
    crate::fsutil::read_regular_string(path, MAX_CONFIG_BYTES)
        .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })
}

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
    #[error("{origin}: unknown section or top-level key `{section}` (known sections: {})", section_list())]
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
    #[error("search space parameter `{name}` maps to no config key (use an alias such as `window`, or section.key)")]
    UnknownParam { name: String },
    #[error("unknown preset `{name}` (presets: {})", PRESETS.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", "))]
    UnknownPreset { name: String },
}

/// Named configurations shipped with checkup (`--preset NAME`), each also a file under
/// `presets/`: `paper` is the paper's tuned model (W = 100, H = 512, beta = 0.372,
/// lr = 2.508e-5, batch 128, latent 3, stateless, ps scaler, ft strategy, the KNN expected error
/// and the uncalibrated score).
pub const PRESETS: &[(&str, &str)] = &[("paper", include_str!("../presets/paper.toml"))];

/// The TOML text of preset `name`.
pub fn preset_text(name: &str) -> Result<&'static str, ConfigError> {
    PRESETS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .ok_or_else(|| ConfigError::UnknownPreset { name: name.to_string() })
}

fn prefix(origin: &str) -> String {
    if origin.is_empty() { String::new() } else { format!("{origin}: ") }
}

fn section_list() -> String {
    let mut v: Vec<String> = Vec::new();
    for k in KEYS {
        let s = format!("[{}]", k.section);
        if !v.contains(&s) {
            v.push(s);
        }
    }
    v.join(", ")
}

/// What is wrong with one value, before the key's origin is attached.
enum Problem {
    UnknownKey,
    Type(String),
    Invalid(String),
}

/// How a key's Rust type reads from and writes to TOML.
trait Setting: Sized {
    fn from_toml(v: &Value) -> Result<Self, Problem>;
    /// `None` for an unset optional value (written commented out).
    fn to_toml(&self) -> Option<Value>;
    /// The value as an error message shows it (`got 0`, `got NaN`).
    fn shown(&self) -> String;
}

/// Keys whose value is a non-negative integer of the field's type.
macro_rules! count_setting {
    ($($t:ty),+) => {$(
        impl Setting for $t {
            fn from_toml(v: &Value) -> Result<Self, Problem> {
                count(v)
            }
            fn to_toml(&self) -> Option<Value> {
                Some(Value::Integer(i64::try_from(*self).unwrap_or(i64::MAX)))
            }
            fn shown(&self) -> String {
                self.to_string()
            }
        }
    )+};
}
count_setting!(usize, u64);

impl Setting for f64 {
    fn from_toml(v: &Value) -> Result<Self, Problem> {
        number(v)
    }
    fn to_toml(&self) -> Option<Value> {
        Some(Value::Float(*self))
    }
    fn shown(&self) -> String {
        self.to_string()
    }
}

impl Setting for Option<f64> {
    fn from_toml(v: &Value) -> Result<Self, Problem> {
        number(v).map(Some)
    }
    fn to_toml(&self) -> Option<Value> {
        self.map(Value::Float)
    }
    fn shown(&self) -> String {
        self.map(|v| v.to_string()).unwrap_or_else(|| "unset".into())
    }
}

impl Setting for bool {
    fn from_toml(v: &Value) -> Result<Self, Problem> {
        v.as_bool().ok_or_else(|| Problem::Type("true or false".into()))
    }
    fn to_toml(&self) -> Option<Value> {
        Some(Value::Boolean(*self))
    }
    fn shown(&self) -> String {
        self.to_string()
    }
}

impl Setting for Vec<String> {
    fn from_toml(v: &Value) -> Result<Self, Problem> {
        let err = || Problem::Type("an array of strings".into());
        let Value::Array(items) = v else {
            return Err(err());
        };
        items.iter().map(|x| x.as_str().map(str::to_string)).collect::<Option<Vec<_>>>().ok_or_else(err)
    }
    fn to_toml(&self) -> Option<Value> {
        Some(Value::Array(self.iter().cloned().map(Value::String).collect()))
    }
    fn shown(&self) -> String {
        format!("{self:?}")
    }
}

/// Keys whose value is one of a set of spellings ([`FromStr`] lists them in its error).
macro_rules! spelled_setting {
    ($($t:ty),+) => {$(
        impl Setting for $t {
            fn from_toml(v: &Value) -> Result<Self, Problem> {
                match v {
                    Value::String(s) => s.parse().map_err(Problem::Invalid),
                    // No spelling is empty, so parsing "" yields the list of accepted spellings.
                    _ => Err(Problem::Type(<$t>::from_str("").err().unwrap_or_else(|| "a string".into()))),
                }
            }
            fn to_toml(&self) -> Option<Value> {
                Some(Value::String(self.to_string()))
            }
            fn shown(&self) -> String {
                self.to_string()
            }
        }
    )+};
}
spelled_setting!(
    Mode,
    Strategy,
    ScalerFit,
    ExpectedError,
    ThresholdRule,
    Calibration,
    Precision,
    StatisticsBalance,
    StatisticsSpread,
    Midpoint
);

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

// Range rules: each returns the requirement text when the value breaks it.

fn within(min: usize, max: usize) -> impl Fn(&usize) -> Result<(), String> {
    move |v| if (min..=max).contains(v) { Ok(()) } else { Err(format!("in {min}..={max}")) }
}

fn float_rule(ok: fn(f64) -> bool, requirement: &'static str) -> impl Fn(&f64) -> Result<(), String> {
    move |v| if v.is_finite() && ok(*v) { Ok(()) } else { Err(requirement.to_string()) }
}

fn positive() -> impl Fn(&f64) -> Result<(), String> {
    float_rule(|v| v > 0.0, "> 0")
}

fn non_negative() -> impl Fn(&f64) -> Result<(), String> {
    float_rule(|v| v >= 0.0, ">= 0")
}

fn channel_names(v: &[String]) -> Result<(), String> {
    for (i, c) in v.iter().enumerate() {
        if c.trim().is_empty() {
            return Err("a list of non-empty names".into());
        }
        if v[..i].contains(c) {
            return Err(format!("a list without duplicates ({c:?} twice)"));
        }
    }
    Ok(())
}

fn rate(v: &Option<f64>) -> Result<(), String> {
    match v {
        Some(hz) if !(hz.is_finite() && *hz > 0.0) => Err("> 0 (or absent: taken from the data)".into()),
        _ => Ok(()),
    }
}

fn threshold_rule(v: &ThresholdRule) -> Result<(), String> {
    match v {
        ThresholdRule::Fpr(a) if !(0.0..=1.0).contains(a) => Err(crate::threshold::THRESHOLD_SPELLING.into()),
        _ => Ok(()),
    }
}

/// One declared key, as the derived parts (help, example file, tuner) see it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeySpec {
    pub section: &'static str,
    pub key: &'static str,
    /// The doc text, one line per `\n`.
    pub doc: &'static str,
    /// The search-space name the tuner uses for this key (`window` for `model.window`).
    pub tune: Option<&'static str>,
    /// The value shown, commented out, in `checkup.toml` for a key whose default is unset.
    pub example: Option<&'static str>,
}

impl KeySpec {
    /// `section.key`.
    pub fn full(&self) -> String {
        format!("{}.{}", self.section, self.key)
    }
}

macro_rules! opt_literal {
    () => {
        None
    };
    ($x:literal) => {
        Some($x)
    };
}

macro_rules! check_value {
    ($v:expr) => {{
        let _ = $v;
        Ok(())
    }};
    ($v:expr, $check:expr) => {{
        let v = $v;
        ($check)(v).map_err(|requirement| (requirement, Setting::shown(v)))
    }};
}

/// Declares every section and key (see the module docs): the one place a key is written.
macro_rules! settings {
    ($(
        $(#[doc = $sdoc:literal])*
        [$section:ident] $Sect:ident {
            $(
                $(#[doc = $doc:literal])*
                $key:ident: $ty:ty = $default:expr
                    $(; check $check:expr)?
                    $(; tune $alias:literal)?
                    $(; example $example:literal)?
                ,
            )+
        }
    )+) => {
        $(
            $(#[doc = $sdoc])*
            #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
            #[serde(default, deny_unknown_fields)]
            pub struct $Sect {
                $( $(#[doc = $doc])* pub $key: $ty, )+
            }

            impl Default for $Sect {
                fn default() -> Self {
                    $Sect { $($key: $default,)+ }
                }
            }
        )+

        /// The whole configuration, unchecked: read it with [`Config::from_sources`] (or build it in
        /// code) and [`Config::check`] it before use.
        #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
        #[serde(default, deny_unknown_fields)]
        pub struct Config {
            $(pub $section: $Sect,)+
        }

        /// Every key in file order: what the parser, the overrides, the checks, the example file,
        /// `--help` and the tuner walk.
        pub static KEYS: &[KeySpec] = &[$($(
            KeySpec {
                section: stringify!($section),
                key: stringify!($key),
                doc: concat!($($doc, "\n",)*),
                tune: opt_literal!($($alias)?),
                example: opt_literal!($($example)?),
            },
        )+)+];

        impl Config {
            /// Converts `v` to the key's type and stores it; ranges are checked by `check`.
            fn set_value(&mut self, section: &str, key: &str, v: &Value) -> Result<(), Problem> {
                match (section, key) {
                    $($((stringify!($section), stringify!($key)) => self.$section.$key = Setting::from_toml(v)?,)+)+
                    _ => return Err(Problem::UnknownKey),
                }
                Ok(())
            }

            /// The key's value as TOML (`None`: unset optional, or an unknown key).
            fn value_of(&self, section: &str, key: &str) -> Option<Value> {
                match (section, key) {
                    $($((stringify!($section), stringify!($key)) => Setting::to_toml(&self.$section.$key),)+)+
                    _ => None,
                }
            }

            /// The range rule of one key on the typed value: `Err((requirement, got))`.
            fn check_key(&self, section: &str, key: &str) -> Result<(), (String, String)> {
                match (section, key) {
                    $($((stringify!($section), stringify!($key)) => check_value!(&self.$section.$key $(, $check)?),)+)+
                    _ => Ok(()),
                }
            }
        }
    };
}

settings! {
    /// `[data]`: which columns of the run files are the channels.
    [data] DataSection {
        /// Channels (column names) to use, in this order; [] = every non-time column in file order.
        channels: Vec<String> = Vec::new(); check channel_names,
        /// Sample rate in Hz, > 0, and the grid resampled runs are brought onto; leave unset to
        /// take it from the training data (an MDF4 run: its fastest channel group).
        sample_rate_hz: Option<f64> = None; check rate; example "100.0",
        /// Resample CSV and Parquet runs onto a grid of sample_rate_hz too, bridging dropped rows
        /// and empty cells (linear, or as channels.csv's `interpolation` says); MDF4 runs, whose
        /// channel groups have rates of their own, are always resampled.
        resample: bool = false,
        /// Longest stretch in seconds (> 0) a channel may go without a valid sample when a run is
        /// resampled; a longer one is an error naming the channel and the time.
        max_gap_s: f64 = crate::data::DEFAULT_MAX_GAP_S; check positive(),
    }

    /// `[model]`: the GRU-VAE's shape (paper section 2.1).
    [model] ModelSection {
        /// "stateless": independent windows, hidden state reset per window; "stateful": whole runs,
        /// hidden state carried across truncated-BPTT chunks of `window` steps.
        mode: Mode = Mode::Stateless,
        /// Window length in time steps (stateless), or TBPTT chunk length (stateful); 1..=10000.
        window: usize = 20; check within(1, MAX_WINDOW); tune "window",
        /// Step between the starts of consecutive stateless windows, 1..=window.
        hop: usize = 1; check within(1, MAX_WINDOW); tune "hop",
        /// GRU hidden size, 1..=4096.
        hidden: usize = 128; check within(1, MAX_HIDDEN); tune "hidden",
        /// Latent dimension L, 1..=16 (paper: 3).
        latent: usize = 3; check within(1, MAX_LATENT); tune "latent",
        /// GRU depth, 1..=8 (the paper does not say).
        layers: usize = 1; check within(1, MAX_LAYERS); tune "layers",
        /// Models trained with seeds train.seed, train.seed + 1, ... into one bundle, 1..=16; the
        /// run score is the mean of theirs (checkup's own; the paper trains one). 3 had the best
        /// mean validation AUROC for its cost (README, "Detection quality"); each adds a model's
        /// training and scoring time.
        ensemble: usize = 3; check within(1, crate::model::MAX_MEMBERS); tune "ensemble",
        /// Arithmetic of stateless inference's per-step products: "fp32"; "bf16" (bf16 operands,
        /// fp32 sums, on CPUs with AMX-BF16; fp32 with a warning elsewhere); "auto" (bf16 where
        /// the CPU has AMX-BF16, else fp32). Training and the stateful pass are always fp32
        /// (README, "bf16 on AMX").
        precision: Precision = Precision::Auto,
    }

    /// `[train]`: optimisation and early stopping (paper section 5).
    [train] TrainSection {
        /// "std": train on labelled normal runs; "pt": on unlabelled runs only;
        /// "ft": pre-train on unlabelled runs, then fine-tune on labelled normal runs.
        strategy: Strategy = Strategy::Std,
        /// Fit the per-channel standardisation on the "train" runs or on the "pretrain" runs.
        scaler: ScalerFit = ScalerFit::Train,
        /// Windows per mini-batch, 1..=65536 (paper: 128).
        batch: usize = 128; check within(1, MAX_BATCH); tune "batch",
        /// Adam learning rate, > 0.
        lr: f64 = 1e-3; check positive(); tune "lr",
        /// Adam learning rate of the fine-tuning phase (strategy "ft"), >= 0; 0 = `lr`, as in the
        /// paper, which fine-tunes with the hyper-parameters of its standard model. On the simulator,
        /// 1e-4 under an `lr` of 1e-3 raised the val AUROC of `ft`, though not above `std`'s (README,
        /// "Trained towards convergence").
        finetune_lr: f64 = 0.0; check non_negative(),
        /// Maximum number of epochs of the fine-tuning phase (strategy "ft"), 0..=100000; 0 =
        /// `max_epochs`.
        finetune_max_epochs: usize = 0; check within(0, MAX_EPOCHS),
        /// Share of each fine-tuning epoch's windows drawn from the pretrain runs (strategy "ft",
        /// stateless), in [0, 1): fine-tuning rehearses what pre-training saw, so the model does
        /// not forget the robots and conditions the labelled normal runs lack. 0 = none, as in the
        /// paper (`--preset paper`). Stateful fine-tuning, which trains on whole runs, and a data
        /// set without a pretrain split fine-tune on the labelled runs alone. 0.25 had the best
        /// validation AUROC of `stl_ps_ft` on the simulator, the only development data with a
        /// pretrain split (checkup's own; README, "Rehearsing the pretrain runs while
        /// fine-tuning").
        finetune_rehearsal: f64 = 0.25; check float_rule(|v| (0.0..1.0).contains(&v), "in [0, 1)"),
        /// Weight of the KL divergence in the loss, >= 0.
        kl_weight: f64 = 0.1; check non_negative(); tune "kl_weight",
        /// Maximum number of epochs, 1..=100000 (paper: 50).
        max_epochs: usize = 50; check within(1, MAX_EPOCHS),
        /// Epochs without enough hold-out improvement before early stopping, 1..=100000 (paper: 5).
        patience: usize = 5; check within(1, MAX_EPOCHS),
        /// Relative improvement of the hold-out loss that counts as progress, >= 0.
        min_delta: f64 = 1e-4; check non_negative(),
        /// Fraction of whole training runs held out for early stopping, in [0, 1); at least 1 run
        /// when > 0 and there are two or more runs; 0 = no hold-out (the training loss decides).
        holdout_fraction: f64 = 0.2; check float_rule(|v| (0.0..1.0).contains(&v), "in [0, 1)"),
        /// Cap on the windows drawn per epoch (a fresh random subset each epoch); 0 = no cap. Hop-1
        /// windows overlap almost entirely; the cap bounds an epoch's time on large sets (README).
        max_windows_per_epoch: usize = 20_000; tune "max_windows_per_epoch",
        /// Seed of every random choice: same seed + same data = same model.
        seed: u64 = 0,
        /// Worker threads, 0..=1024; 0 = all cores.
        threads: usize = 0; check within(0, MAX_THREADS),
    }

    /// `[score]`: expected error, anomaly score and threshold (paper sections 2.2-2.3).
    [score] ScoreSection {
        /// Neighbours averaged by the KNN for the expected error (paper eq. 2, which does not give
        /// k), 1..=100000; 100 had the best mean validation AUROC over the development data (README).
        k: usize = 100; check within(1, MAX_K); tune "k",
        /// Fraction of time steps (highest error ratios) averaged per channel, in (0, 1] (paper: 0.5).
        top_time_fraction: f64 = 0.5; check float_rule(|v| v > 0.0 && v <= 1.0, "in (0, 1]"),
        /// Number of channels (highest channel scores) averaged into the run score (paper: 3).
        top_channels: usize = 3; check within(1, usize::MAX),
        /// Threshold rule: "max_f1" (best F1 on labelled runs) or `"fpr:<alpha>"` (false-positive rate
        /// at most alpha on the normal runs, e.g. "fpr:0.05").
        threshold: ThresholdRule = ThresholdRule::MaxF1; check threshold_rule,
        /// Where the threshold lies between the two val scores it separates: "geometric" (the
        /// midpoint of ln s where both are positive, so the verdicts do not depend on the score's
        /// scale or power) or "arithmetic" ((a + b) / 2); the paper does not say. Geometric was
        /// level on the real development sets and higher on the simulator's in leave-one-out
        /// F1 on val (README, "The threshold's midpoint").
        threshold_midpoint: Midpoint = Midpoint::Geometric,
        /// "knn": expected error from the KNN (the paper's full model, eq. 2); "none": e_exp = 1, the
        /// raw error (checkup's own variant); "channel": e_exp = each channel's mean error over the
        /// KNN set (the KNN with k = all). The KNN set is stored in every model, so
        /// `--set score.expected_error=knn` switches without retraining (README, "Choosing the defaults").
        expected_error: ExpectedError = ExpectedError::None,
        /// Lower clamp of the expected error before dividing (scaled units, so a tenth of a
        /// channel's variance is 0.1), > 0; applies with the KNN only (at most 1 leaves the
        /// no-KNN score unchanged). The default only guards against zero: larger floors raised
        /// validation AUROC with the train-fitted scaler but collapsed it with the pretrain-fitted
        /// one, whose units differ (README, "Choosing the defaults").
        error_floor: f64 = 1e-12; check positive(),
        /// Lower clamp of the KNN's expected error as a fraction of the channel's mean error over
        /// the whole KNN set (the "channel" expected error), in [0, 1]; 0 = none, eq. 2 as in the
        /// paper (`--preset paper`). Free of the scaler's units, unlike `error_floor`: a step whose
        /// neighbours are reconstructed almost perfectly cannot turn a small error into a large
        /// ratio. 1 had the best family-averaged validation AUROC of the KNN score, with the
        /// train- and the pretrain-fitted scaler (README, "Choosing the defaults").
        relative_error_floor: f64 = 1.0; check float_rule(|v| (0.0..=1.0).contains(&v), "in [0, 1]"),
        /// "reference": rank channels by |ln s_f - its median over the reference runs (knn split +
        /// hold-out training runs)|, so a channel that goes quiet counts and each channel is
        /// measured against its own normal level; "both": the mean of that and the same distance
        /// of the lowest half of the steps' ratios; "none": the paper's raw s_f (README,
        /// "Detection quality").
        calibration: Calibration = Calibration::Reference,
        /// Weight λ of the whole-run statistics (each channel's mean, spread, minimum, maximum and
        /// roughness against the train and knn runs') in the run score s = s_seq * s_stat^p, in
        /// [0, 10]; 0 = the sequence model's score alone, as in the paper (README, "Detection
        /// quality").
        statistics_weight: f64 = 1.0; check float_rule(|v| (0.0..=10.0).contains(&v), "in [0, 10]"),
        /// The power p: "spread": λ times the sequence score's spread over its normal reference
        /// runs divided by the statistics score's (both scores then count in units of their own
        /// normal variation); "fixed": p = λ (README, "Detection quality").
        statistics_balance: StatisticsBalance = StatisticsBalance::Spread,
        /// The spread each whole-run statistic's evidence is measured in: "mad" (1.4826 MAD over
        /// the train and knn runs, shrunk and floored) or "tail" (at least their central 95 %
        /// interval over 3.92, so a statistic with rare normal excursions, such as a maximum set
        /// by a start-up transient, is not measured against its mode alone) (README, "Detection
        /// quality").
        statistics_spread: StatisticsSpread = StatisticsSpread::Tail,
        /// With a calibrated score: a channel that holds one exact value for longer than the train
        /// and knn runs do (a frozen or dead sensor) counts as that channel's evidence (README,
        /// "Detection quality").
        stuck_sensor: bool = true,
    }
}

/// A configuration whose every key passed its check ([`Config::check`]): the only way to the
/// typed parameters the training, scoring and threshold code take, which trust them.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
#[serde(transparent)]
pub struct Checked(Config);

impl Deref for Checked {
    type Target = Config;
    fn deref(&self) -> &Config {
        &self.0
    }
}

impl Checked {
    /// The plain configuration, to change and check again.
    pub fn into_inner(self) -> Config {
        self.0
    }

    /// The training loop's options.
    pub fn train_options(&self) -> TrainOptions {
        let (m, t) = (&self.model, &self.train);
        TrainOptions {
            mode: m.mode,
            window: m.window,
            hop: m.hop,
            batch: t.batch,
            lr: t.lr,
            kl_weight: t.kl_weight,
            max_epochs: t.max_epochs,
            patience: t.patience,
            min_delta: t.min_delta,
            holdout_fraction: t.holdout_fraction,
            max_windows_per_epoch: (t.max_windows_per_epoch > 0).then_some(t.max_windows_per_epoch),
            seed: t.seed,
            threads: t.threads,
        }
    }

    /// The score's parameters.
    pub fn score_params(&self) -> ScoreParams {
        let s = &self.score;
        ScoreParams {
            top_time_fraction: s.top_time_fraction,
            top_channels: s.top_channels,
            error_floor: s.error_floor,
            relative_error_floor: s.relative_error_floor,
            expected_error: s.expected_error,
            k: s.k,
        }
    }

    /// What the runs of a data set trained with this configuration must satisfy (`[data]`): in
    /// stateless mode, at least one window of time steps each (every run of every split, so a
    /// run that could not be scored is found before training, not after it).
    pub fn read_options(&self) -> crate::data::ReadOptions {
        crate::data::ReadOptions {
            channels: (!self.data.channels.is_empty()).then(|| self.data.channels.clone()),
            sample_rate_hz: self.data.sample_rate_hz,
            min_len: (self.model.mode == Mode::Stateless).then_some(self.model.window),
            resample: self.data.resample,
            max_gap_s: Some(self.data.max_gap_s),
            interpolation: Vec::new(),
        }
    }

    /// The GRU-VAE shape for `features` channels.
    pub fn model_shape(&self, features: usize) -> GruVaeConfig {
        let m = &self.model;
        GruVaeConfig { features, hidden: m.hidden, latent: m.latent, layers: m.layers }
    }
}

/// Where each key's current value came from (`"model.window"` -> `"checkup.toml line 3"`).
type Origins = BTreeMap<String, String>;

impl Config {
    /// Defaults <- the TOML text `s`, checked. `source_name` (usually the file name) names the
    /// source in error messages.
    pub fn from_toml_str(s: &str, source_name: &str) -> Result<Checked, ConfigError> {
        let mut cfg = Config::default();
        let mut origins = Origins::new();
        cfg.merge_toml(s, source_name, &mut origins)?;
        cfg.check_with(&origins)
    }

    /// Defaults <- the file at `path`, checked.
    pub fn load(path: &Path) -> Result<Checked, ConfigError> {
        Config::from_sources(Some(path), &[] as &[&str])
    }

    /// The CLI's full layering: defaults <- the file (if any) <- the `section.key=value`
    /// overrides in order, checked once at the end, so an override may repair a file value.
    pub fn from_sources<S: AsRef<str>>(path: Option<&Path>, overrides: &[S]) -> Result<Checked, ConfigError> {
        Config::from_layers(None, path, overrides)
    }

    /// [`Config::from_sources`] on top of a named preset ([`PRESETS`]): defaults <- the preset
    /// <- the file <- the overrides.
    pub fn from_layers<S: AsRef<str>>(
        preset: Option<&str>,
        path: Option<&Path>,
        overrides: &[S],
    ) -> Result<Checked, ConfigError> {
        let mut cfg = Config::default();
        let mut origins = Origins::new();
        if let Some(name) = preset {
            cfg.merge_toml(preset_text(name)?, &format!("preset {name}"), &mut origins)?;
        }
        if let Some(path) = path {
            let text = read_config_text(path)?;
            cfg.merge_toml(&text, &path.display().to_string(), &mut origins)?;
        }
        cfg.merge_overrides(overrides, &mut origins)?;
        cfg.check_with(&origins)
    }

    /// This configuration with `--set section.key=value` overrides applied in order, checked.
    /// The value is read as a TOML value (`50`, `1e-3`, `["a", "b"]`) and, if it is not one,
    /// taken as a plain string (`stateful`, `fpr:0.05`).
    pub fn with_overrides<S: AsRef<str>>(mut self, overrides: &[S]) -> Result<Checked, ConfigError> {
        let mut origins = Origins::new();
        self.merge_overrides(overrides, &mut origins)?;
        self.check_with(&origins)
    }

    /// Sets the key a search-space parameter names (its alias, e.g. `window`, or `section.key`)
    /// to a typed value. Not checked: [`Config::check`] the result.
    /// The value of the key a name maps to (an alias such as `window`, or `section.key`) as TOML;
    /// `None` for an unset optional key. [`Config::set_param`] takes it back.
    pub fn param_value(&self, name: &str) -> Result<Option<Value>, ConfigError> {
        let spec = param_key(name)?;
        Ok(self.value_of(spec.section, spec.key))
    }

    pub fn set_param(&mut self, name: &str, value: Value) -> Result<&'static KeySpec, ConfigError> {
        let spec = param_key(name)?;
        let origin = format!("search space parameter `{name}`");
        self.set_reporting(spec.section, spec.key, &value, &origin)?;
        Ok(spec)
    }

    /// The configuration as TOML; [`Config::from_toml_str`] reads it back to an equal value.
    pub fn to_toml_string(&self) -> String {
        let mut out = String::new();
        let mut section = "";
        for k in KEYS {
            if k.section != section {
                section = k.section;
                out += &format!("{}[{section}]\n", if out.is_empty() { "" } else { "\n" });
            }
            if let Some(v) = self.value_of(k.section, k.key) {
                out += &format!("{} = {}\n", k.key, toml_text(&v));
            }
        }
        out
    }

    /// The keys of the `sections` (e.g. `"model"`) whose values differ between `self` and
    /// `other`, as `section.key = ours / theirs`, leaving out the keys named in `except`
    /// (`section.key`). Unset optional keys show as `unset`.
    pub fn differing_keys(&self, other: &Config, sections: &[&str], except: &[&str]) -> Vec<String> {
        let text = |v: Option<Value>| v.map(|v| toml_text(&v)).unwrap_or_else(|| "unset".into());
        KEYS.iter()
            .filter(|k| sections.contains(&k.section) && !except.contains(&k.full().as_str()))
            .filter_map(|k| {
                let (a, b) = (self.value_of(k.section, k.key), other.value_of(k.section, k.key));
                (a != b).then(|| format!("{} = {} / {}", k.full(), text(a), text(b)))
            })
            .collect()
    }

    /// Writes [`Config::to_toml_string`] to `path` atomically.
    pub fn save(&self, path: &Path) -> Result<(), ConfigError> {
        write_bytes_atomic(path, self.to_toml_string().as_bytes())
            .map_err(|source| ConfigError::Write { path: path.to_path_buf(), source })
    }

    /// Checks every range and the cross-key rules (`model.hop <= model.window` in stateless
    /// mode): the one place they are checked.
    pub fn check(self) -> Result<Checked, ConfigError> {
        self.check_with(&Origins::new())
    }

    fn check_with(self, origins: &Origins) -> Result<Checked, ConfigError> {
        let origin = |key: &str| origins.get(key).cloned().unwrap_or_default();
        for k in KEYS {
            if let Err((requirement, got)) = self.check_key(k.section, k.key) {
                let full = k.full();
                return Err(ConfigError::Invalid { origin: origin(&full), key: full, requirement, got });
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
        Ok(Checked(self))
    }

    /// Merges the TOML document `s` into `self`, recording each key's origin.
    fn merge_toml(&mut self, s: &str, source_name: &str, origins: &mut Origins) -> Result<(), ConfigError> {
        let table: toml::Table = s.parse().map_err(|e: toml::de::Error| ConfigError::Syntax {
            origin: source_name.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let lines = key_lines(s);
        let origin_of = |section: &str, key: Option<&str>| -> String {
            match lines.get(&(section.to_string(), key.unwrap_or("").to_string())) {
                Some(line) => format!("{source_name} line {line}"),
                None => source_name.to_string(),
            }
        };
        for (section, value) in &table {
            if !KEYS.iter().any(|k| k.section == section) {
                return Err(ConfigError::UnknownSection { origin: origin_of(section, None), section: section.clone() });
            }
            let Value::Table(entries) = value else {
                return Err(ConfigError::NotATable {
                    origin: origin_of(section, None),
                    section: section.clone(),
                    got: describe(value),
                });
            };
            for (key, v) in entries {
                let origin = origin_of(section, Some(key));
                self.set_reporting(section, key, v, &origin)?;
                origins.insert(format!("{section}.{key}"), origin);
            }
        }
        Ok(())
    }

    fn merge_overrides<S: AsRef<str>>(&mut self, overrides: &[S], origins: &mut Origins) -> Result<(), ConfigError> {
        for text in overrides {
            let text = text.as_ref();
            let (section, key, value) = parse_override(text)?;
            let origin = format!("--set {text}");
            if !KEYS.iter().any(|k| k.section == section) {
                return Err(ConfigError::UnknownSection { origin, section: section.to_string() });
            }
            self.set_reporting(section, key, &value, &origin)?;
            origins.insert(format!("{section}.{key}"), origin);
        }
        Ok(())
    }

    fn set_reporting(&mut self, section: &str, key: &str, v: &Value, origin: &str) -> Result<(), ConfigError> {
        self.set_value(section, key, v).map_err(|p| match p {
            Problem::UnknownKey => ConfigError::UnknownKey {
                origin: origin.to_string(),
                section: section.to_string(),
                key: key.to_string(),
                known: KEYS.iter().filter(|k| k.section == section).map(|k| k.key).collect::<Vec<_>>().join(", "),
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
}

/// The key a search-space parameter names: a declared alias (`window`) or `section.key`.
pub fn param_key(name: &str) -> Result<&'static KeySpec, ConfigError> {
    KEYS.iter()
        .find(|k| k.tune == Some(name) || k.full() == name)
        .ok_or_else(|| ConfigError::UnknownParam { name: name.to_string() })
}

/// The `section.key` an override names, without applying it (`--set model.hidden=16` ->
/// `model.hidden`): how `tune` learns which keys the user fixed.
pub fn override_key(text: &str) -> Result<String, ConfigError> {
    let (section, key, _) = parse_override(text)?;
    Ok(format!("{section}.{key}"))
}

fn parse_override(text: &str) -> Result<(&str, &str, Value), ConfigError> {
    let malformed =
        |reason: &str| ConfigError::MalformedOverride { text: text.to_string(), reason: reason.to_string() };
    let (path, raw) = text.split_once('=').ok_or_else(|| malformed("no `=`"))?;
    let (section, key) = path.trim().split_once('.').ok_or_else(|| malformed("the key must be section.key"))?;
    if section.is_empty() || key.is_empty() || key.contains('.') {
        return Err(malformed("the key must be section.key"));
    }
    Ok((section, key, override_value(raw.trim())))
}

/// The commented `checkup.toml`: every key with its default, derived from the declarations.
pub fn example_toml() -> String {
    let defaults = Config::default();
    let mut out = String::from(
        "# checkup configuration: every key with its default. Keys left out keep these defaults;\n\
         # `checkup ... --set section.key=value` overrides any of them on the command line.\n\
         # Defaults marked (paper) are those of Meyer et al.; the others were chosen on validation data\n\
         # (README, \"Choosing the defaults\"). Generated from src/config.rs (`KEYS`); a test keeps it equal.\n",
    );
    let mut section = "";
    for k in KEYS {
        if k.section != section {
            section = k.section;
            out += &format!("\n[{section}]\n");
        }
        for line in k.doc.lines() {
            out += &format!("#{}\n", line.trim_end());
        }
        match defaults.value_of(k.section, k.key) {
            Some(v) => out += &format!("{} = {}\n", k.key, toml_text(&v)),
            None => out += &format!("# {} = {}\n", k.key, k.example.unwrap_or("...")),
        }
    }
    out
}

/// One line per key (`section.key = default   first doc line`), for `--help`.
pub fn keys_help() -> String {
    let defaults = Config::default();
    KEYS.iter()
        .map(|k| {
            let v = defaults.value_of(k.section, k.key).map(|v| toml_text(&v)).unwrap_or_else(|| "(unset)".into());
            let first = k.doc.lines().next().unwrap_or("").trim();
            format!("  {:<32} {first}", format!("{} = {v}", k.full()))
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// A value as TOML text; small and large floats in exponent form (`1e-12`, not `0.000000000001`).
fn toml_text(v: &Value) -> String {
    match v {
        Value::Float(f) if *f != 0.0 && f.is_finite() && !(1e-3..1e6).contains(&f.abs()) => format!("{f:e}"),
        Value::Float(f) if f.is_finite() && f.fract() == 0.0 => format!("{f:.1}"),
        _ => v.to_string(),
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
    fn the_paper_preset_is_the_papers_model_and_layers_under_file_and_overrides() {
        let p = Config::from_layers(Some("paper"), None, &[] as &[&str]).unwrap();
        assert_eq!((p.model.window, p.model.hidden, p.model.latent, p.model.mode), (100, 512, 3, Mode::Stateless));
        assert_eq!((p.train.batch, p.train.lr, p.train.kl_weight), (128, 2.508e-5, 0.372));
        assert_eq!((p.train.strategy, p.train.scaler), (Strategy::Ft, ScalerFit::Pretrain));
        assert_eq!((p.score.expected_error, p.score.calibration), (ExpectedError::Knn, Calibration::None));
        let q = Config::from_layers(Some("paper"), None, &["model.hidden=8"]).unwrap();
        assert_eq!((q.model.hidden, q.model.window), (8, 100), "--set overrides one key of the preset");
        let e = Config::from_layers(Some("papr"), None, &[] as &[&str]).unwrap_err().to_string();
        assert!(e.contains("unknown preset `papr`") && e.contains("paper"), "{e}");
        // The embedded text is the shipped file's.
        let file = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/presets/paper.toml")).unwrap();
        assert_eq!(preset_text("paper").unwrap(), file);
    }

    #[test]
    fn example_file_is_generated_from_the_declarations() {
        let generated = example_toml();
        if std::env::var_os("CHECKUP_BLESS").is_some() {
            std::fs::write(concat!(env!("CARGO_MANIFEST_DIR"), "/checkup.toml"), &generated).unwrap();
        }
        assert_eq!(
            EXAMPLE_TOML, generated,
            "checkup.toml differs from the declarations in src/config.rs; regenerate it with \
             `CHECKUP_BLESS=1 cargo test --lib config::tests::example_file`"
        );
    }

    #[test]
    fn example_file_equals_defaults_and_documents_every_key() {
        let cfg = Config::from_toml_str(EXAMPLE_TOML, "checkup.toml").unwrap();
        assert_eq!(*cfg, Config::default());
        // Every key appears, set or (for an unset Option) commented out, with a comment line
        // directly above it.
        let lines: Vec<&str> = EXAMPLE_TOML.lines().collect();
        for spec in KEYS {
            let (section, key) = (spec.section, spec.key);
            assert!(lines.contains(&format!("[{section}]").as_str()), "[{section}] missing");
            {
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
        c.check().unwrap();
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
        assert_eq!(*Config::from_toml_str(&def.to_toml_string(), "rt").unwrap(), def);
        // The serde path (used to embed the config in a bundle) agrees too.
        let json = serde_json::to_string(&c).unwrap();
        assert_eq!(serde_json::from_str::<Config>(&json).unwrap(), *c);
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
            ("[model]\nwindow = 0", "model.window must be in 1..=10000, got 0"),
            ("[model]\nlatent = 17", "model.latent must be in 1..=16, got 17"),
            ("[model]\nhidden = 100000", "model.hidden must be in 1..=4096"),
            ("[train]\nthreads = 1125899906842624", "train.threads must be in 0..=1024"),
            ("[train]\nbatch = 4611686018427387904", "train.batch must be in 1..=65536"),
            ("[score]\nk = 1000000000", "score.k must be in 1..=100000"),
            ("[train]\nholdout_fraction = 1.0", "train.holdout_fraction must be in [0, 1)"),
            ("[train]\nkl_weight = nan", "train.kl_weight must be >= 0, got NaN"),
            ("[score]\ntop_time_fraction = 0", "score.top_time_fraction must be in (0, 1]"),
            ("[score]\nerror_floor = 0.0", "score.error_floor must be > 0"),
            ("[score]\nrelative_error_floor = 1.5", "score.relative_error_floor must be in [0, 1]"),
            ("[score]\nrelative_error_floor = nan", "score.relative_error_floor must be in [0, 1]"),
            ("[score]\nthreshold = \"fpr:1.5\"", "score.threshold must be"),
            (
                "[score]\nthreshold_midpoint = \"median\"",
                "score.threshold_midpoint must be one of \"geometric\", \"arithmetic\"",
            ),
            ("[score]\nk = 0", "score.k must be in 1..=100000"),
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
        assert_eq!(c.check().unwrap_err().to_string(), "train.batch must be in 1..=65536, got 0");
    }

    #[test]
    fn overrides_parse_toml_or_fall_back_to_string() {
        let c = Config::default()
            .with_overrides(&[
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

        let c = Config::default();
        let e = c.clone().with_overrides(&["model.windw=5"]).unwrap_err().to_string();
        assert!(e.contains("--set model.windw=5: unknown key model.windw"), "{e}");
        let e = c.clone().with_overrides(&["modl.window=5"]).unwrap_err().to_string();
        assert!(e.contains("`modl`"), "{e}");
        for bad in ["model.window", "window=5", "model.=5", "a.b.c=1"] {
            let e = c.clone().with_overrides(&[bad]).unwrap_err();
            assert!(matches!(e, ConfigError::MalformedOverride { .. }), "{bad}: {e}");
            assert!(e.to_string().contains(bad), "{e}");
        }
        let e = c.clone().with_overrides(&["model.window=abc"]).unwrap_err().to_string();
        assert_eq!(e, "--set model.window=abc: model.window must be an integer, got string \"abc\"");
        // A value that smuggles a second key is just a (wrongly typed) string.
        let e = c.clone().with_overrides(&["model.window=1\nhop = 2"]).unwrap_err();
        assert!(matches!(e, ConfigError::WrongType { .. }), "{e}");
        let e = c.clone().with_overrides(&["train.lr=-1"]).unwrap_err().to_string();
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
        c.data.sample_rate_hz = Some(100.0);
        c.score.error_floor = 1e-12;
        c.save(&p).unwrap();
        assert_eq!(*Config::load(&p).unwrap(), c);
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

    #[test]
    fn tuner_parameters_set_typed_values_by_alias_or_key() {
        let mut c = Config::default();
        assert_eq!(c.set_param("window", Value::Integer(50)).unwrap().full(), "model.window");
        c.set_param("lr", Value::Float(2.508e-5)).unwrap();
        c.set_param("score.k", Value::Integer(7)).unwrap();
        assert_eq!((c.model.window, c.train.lr, c.score.k), (50, 2.508e-5, 7));
        assert!(matches!(c.set_param("bogus", Value::Integer(1)), Err(ConfigError::UnknownParam { .. })));
        let e = c.set_param("window", Value::String("big".into())).unwrap_err().to_string();
        assert!(e.contains("search space parameter `window`: model.window must be an integer"), "{e}");
        // Out of range is caught by the one check.
        c.set_param("hidden", Value::Integer(0)).unwrap();
        assert!(c.check().unwrap_err().to_string().contains("model.hidden must be in 1..=4096"));
        assert_eq!(override_key(" model.hidden = 16").unwrap(), "model.hidden");
    }

    #[test]
    fn every_key_is_documented_and_listed_in_help() {
        let help = keys_help();
        for k in KEYS {
            assert!(!k.doc.trim().is_empty(), "{} has no doc", k.full());
            assert!(help.contains(&k.full()), "{} not in help", k.full());
        }
        assert!(help.contains("model.window = 20"), "{help}");
    }
}
