//! Hyper-parameter search on the detector and the paper's eight-configuration protocol
//! (its Table 3), on any data set in checkup's layout.
//!
//! * A **trial** trains the full detector (scaler, GRU-VAE with early stopping, KNN reference
//!   set) with the trial's parameters and returns its validation AUROC. With pruning on (off by
//!   default, as in the paper), the detector is also assembled after every epoch and its val AUROC
//!   reported, and the median pruner may stop the trial.
//! * The **protocol** tunes the four standard configurations `stl_ts_std`, `stl_ps_std`,
//!   `stf_ts_std`, `stf_ps_std` (each its own study in one SQLite file), trains each with its best
//!   parameters, trains the pre-trained (`pt`) and fine-tuned (`ft`) counterparts of the `ps`
//!   ones with those parameters, and evaluates all on val and test (threshold from val). A data
//!   set without a `pretrain` split has the four `std` rows (its `ps` scaler is fit on train + knn). Every finished piece is on disk
//!   (study file, model bundles, per-model evaluation JSON), so a rerun resumes.

use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::config::{Config, Mode, ScalerFit, Strategy};
use crate::dataset::{Dataset, Split};
use crate::detector::{Detector, DetectorError, FitObserver, auroc_of};
use crate::evaluate::{Evaluation, evaluate_scores};
use crate::metrics::BinaryMetrics;
use crate::train::{EpochRecord, TrainObserver};
use crate::tune::{
    Direction, MedianPruner, Outcome, ParamValue, Params, SearchSpace, Study, StudyError, TpeSettings, Trial,
};

/// Errors of tuning and of the protocol.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error(transparent)]
    Detector(#[from] DetectorError),
    #[error(transparent)]
    Study(#[from] StudyError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{0}")]
    Invalid(String),
}

/// The config with a trial's parameters applied. Known names map to their keys (`window` →
/// `model.window`, `hidden` → `model.hidden`, `kl_weight` → `train.kl_weight`, `lr` →
/// `train.lr`, `latent`, `layers`, `batch`, `k` → `score.k`); a name with a dot is a key itself.
pub fn apply_params(base: &Config, params: &Params) -> Result<Config, ExperimentError> {
    let mut sets = Vec::new();
    for (name, v) in params {
        let key = match name.as_str() {
            "window" | "hidden" | "latent" | "layers" | "hop" => format!("model.{name}"),
            "kl_weight" | "lr" | "batch" | "max_windows_per_epoch" => format!("train.{name}"),
            "k" => "score.k".to_string(),
            other if other.contains('.') => other.to_string(),
            other => {
                return Err(ExperimentError::Invalid(format!(
                    "search space parameter `{other}` maps to no config key (use section.key)"
                )));
            }
        };
        let val = match v {
            ParamValue::Int(i) => i.to_string(),
            ParamValue::Float(f) => format!("{f:e}"),
            ParamValue::Str(s) => format!("\"{s}\""),
        };
        sets.push(format!("{key}={val}"));
    }
    let mut c = base.clone();
    c.apply_overrides(&sets)?;
    Ok(c)
}

/// Reports per-epoch val AUROC to the study and asks the median pruner.
struct PruneObserver<'a> {
    inner: &'a dyn FitObserver,
    ds: &'a Dataset,
    config: &'a Config,
    scaler: crate::scaler::StandardScaler,
    study: &'a Study,
    trial: u64,
    pruner: MedianPruner,
    /// Only the final phase is judged (a pre-training phase has no comparable AUROC).
    judge: Cell<bool>,
}

struct Quiet;
impl TrainObserver for Quiet {}
impl FitObserver for Quiet {}

impl TrainObserver for PruneObserver<'_> {
    fn epoch_start(&self, e: usize, b: usize) {
        self.inner.epoch_start(e, b)
    }
    fn batch(&self, d: usize, l: f64) {
        self.inner.batch(d, l)
    }
    fn epoch_end(&self, r: &EpochRecord, i: bool) {
        self.inner.epoch_end(r, i)
    }
    fn keep_going(&self, model: &crate::model::GruVae, rec: &EpochRecord) -> bool {
        if !self.judge.get() {
            return true;
        }
        let Ok((_, val, _)) = Detector::assemble(self.ds, self.config, self.scaler.clone(), model.clone(), &Quiet)
        else {
            return true;
        };
        let auroc = auroc_of(&val).unwrap_or(f64::NAN);
        if self.study.report(self.trial, rec.epoch as u64, auroc).is_err() {
            return true;
        }
        !self.study.should_prune(self.trial, &self.pruner).unwrap_or(false)
    }
}

impl FitObserver for PruneObserver<'_> {
    fn phase(&self, name: &str, runs: usize) {
        // Judge only the phase that trains on the train split (or the only phase).
        let last = match self.config.train.strategy {
            Strategy::Std => "train",
            Strategy::Pt => "pretrain",
            Strategy::Ft => "finetune",
        };
        if name == last {
            self.judge.set(true);
        } else if name == "reference" {
            self.judge.set(false);
        }
        self.inner.phase(name, runs)
    }
    fn note(&self, m: &str) {
        self.inner.note(m)
    }
    fn run_done(&self, d: usize, t: usize) {
        self.inner.run_done(d, t)
    }
}

/// Runs one trial: fit with the trial's parameters, return val AUROC (or pruned).
pub fn run_trial(
    ds: &Dataset,
    base: &Config,
    study: &Study,
    trial: &Trial,
    pruner: Option<&MedianPruner>,
    obs: &dyn FitObserver,
    cancel: &AtomicBool,
) -> Result<Outcome, ExperimentError> {
    let cfg = apply_params(base, &trial.params)?;
    let t0 = Instant::now();
    let (det, rep) = match pruner {
        None => Detector::fit(ds, &cfg, obs, cancel)?,
        Some(p) => {
            let po = PruneObserver {
                inner: obs,
                ds,
                config: &cfg,
                scaler: Detector::fit_scaler(ds, &cfg)?,
                study,
                trial: trial.number,
                pruner: *p,
                judge: Cell::new(false),
            };
            Detector::fit(ds, &cfg, &po, cancel)?
        }
    };
    if det.bundle.header.provenance.interrupted {
        return Err(ExperimentError::Invalid("interrupted by the user".into()));
    }
    if rep.stopped_by_observer {
        return Ok(Outcome::Pruned);
    }
    let value = rep.val_auroc.ok_or_else(|| {
        ExperimentError::Invalid("validation AUROC is undefined: the val split needs normal and anomalous runs".into())
    })?;
    let epochs: usize = det.bundle.header.phases.iter().map(|p| p.history.len()).sum();
    Ok(Outcome::Complete {
        value,
        attrs: serde_json::json!({ "epochs": epochs, "train_seconds": t0.elapsed().as_secs_f64() }),
    })
}

/// Progress of a tuning run.
pub trait TuneObserver {
    fn trial_start(&self, _study: &str, _trial: &Trial) {}
    fn trial_end(&self, _study: &str, _trial: &Trial) {}
    /// The observer for the trial's training.
    fn fit(&self) -> &dyn FitObserver;
}

/// Tunes `base` on `ds` until the study has `trials` finished trials; returns the best trial.
#[allow(clippy::too_many_arguments)]
pub fn tune(
    ds: &Dataset,
    base: &Config,
    study: &Study,
    trials: usize,
    pruner: Option<&MedianPruner>,
    max_failures: usize,
    obs: &dyn TuneObserver,
    cancel: &AtomicBool,
) -> Result<Option<Trial>, ExperimentError> {
    let mut failures = 0;
    while let Some(trial) = study.ask(Some(trials))? {
        if cancel.load(std::sync::atomic::Ordering::Relaxed) {
            study.fail(trial.number, "interrupted by the user before it started")?;
            break;
        }
        obs.trial_start(study.name(), &trial);
        match run_trial(ds, base, study, &trial, pruner, obs.fit(), cancel) {
            Ok(Outcome::Complete { value, attrs }) => {
                study.tell(trial.number, value, attrs)?;
            }
            Ok(Outcome::Pruned) => study.prune(trial.number)?,
            Err(e) => {
                study.fail(trial.number, &e.to_string())?;
                failures += 1;
                if cancel.load(std::sync::atomic::Ordering::Relaxed) {
                    obs.trial_end(study.name(), &study.trial(trial.number)?);
                    break;
                }
                if failures > max_failures {
                    return Err(ExperimentError::Invalid(format!("{failures} trials failed; the last: {e}")));
                }
            }
        }
        obs.trial_end(study.name(), &study.trial(trial.number)?);
    }
    Ok(study.best()?)
}

/// The search space of `checkup tune` / `experiment`: the paper's, optionally narrowed.
pub fn space(
    windows: Option<&[i64]>,
    hidden: Option<&[i64]>,
    kl: Option<(f64, f64)>,
    lr: Option<(f64, f64)>,
) -> Result<SearchSpace, ExperimentError> {
    use crate::tune::Distribution;
    let p = SearchSpace::paper();
    let ints = |v: &[i64]| Distribution::Categorical { choices: v.iter().map(|&x| ParamValue::Int(x)).collect() };
    let pick = |name: &str| p.iter().find(|(n, _)| *n == name).map(|(_, d)| d.clone()).expect("paper space has it");
    let s = SearchSpace::new()
        .add("window", windows.map(ints).unwrap_or_else(|| pick("window")))
        .and_then(|s| s.add("hidden", hidden.map(ints).unwrap_or_else(|| pick("hidden"))))
        .and_then(|s| {
            s.add(
                "kl_weight",
                kl.map(|(low, high)| Distribution::Float { low, high, log: false })
                    .unwrap_or_else(|| pick("kl_weight")),
            )
        })
        .and_then(|s| {
            s.add(
                "lr",
                lr.map(|(low, high)| Distribution::Float { low, high, log: true }).unwrap_or_else(|| pick("lr")),
            )
        })
        .map_err(|e| ExperimentError::Invalid(e.to_string()))?;
    Ok(s)
}

/// One of the paper's eight configurations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Variant {
    pub mode: Mode,
    pub scaler: ScalerFit,
    pub strategy: Strategy,
}

impl Variant {
    /// The paper's name, e.g. `stl_ps_ft`.
    pub fn name(&self) -> String {
        let m = match self.mode {
            Mode::Stateless => "stl",
            Mode::Stateful => "stf",
        };
        let s = match self.scaler {
            ScalerFit::Train => "ts",
            ScalerFit::Pretrain => "ps",
        };
        format!("{m}_{s}_{}", self.strategy)
    }
    pub fn apply(&self, c: &Config) -> Config {
        let mut c = c.clone();
        c.model.mode = self.mode;
        c.train.scaler = self.scaler;
        c.train.strategy = self.strategy;
        c
    }
    /// The tuned standard variant whose parameters this one uses.
    pub fn tuned_from(&self) -> Variant {
        Variant { strategy: Strategy::Std, ..*self }
    }
}

/// The variants of the protocol in table order; `pt` and `ft` only with a pretrain split (the
/// `ps` scaler then falls back to train + knn, see [`Detector::fit_scaler`]).
pub fn variants(has_pretrain: bool) -> Vec<Variant> {
    let mut v = Vec::new();
    for mode in [Mode::Stateless, Mode::Stateful] {
        v.push(Variant { mode, scaler: ScalerFit::Train, strategy: Strategy::Std });
        v.push(Variant { mode, scaler: ScalerFit::Pretrain, strategy: Strategy::Std });
        if has_pretrain {
            for strategy in [Strategy::Pt, Strategy::Ft] {
                v.push(Variant { mode, scaler: ScalerFit::Pretrain, strategy });
            }
        }
    }
    v
}

/// One row pair of the results table.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ResultRow {
    pub model: String,
    pub params: Params,
    pub val: Option<BinaryMetrics>,
    pub test: Option<BinaryMetrics>,
    pub train_seconds: f64,
}

/// Budget and settings of the protocol.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    pub trials: usize,
    pub space: SearchSpace,
    pub seed: u64,
    pub pruner: Option<MedianPruner>,
    pub max_failures: usize,
}

/// Progress of the protocol.
pub trait ExperimentObserver: TuneObserver {
    fn stage(&self, _message: &str) {}
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ExperimentError + '_ {
    move |source| ExperimentError::Io { path: path.to_path_buf(), source }
}

/// Runs (or resumes) the protocol on `ds` into `out`; returns the table rows.
pub fn run_protocol(
    ds: &Dataset,
    base: &Config,
    out: &Path,
    opts: &ExperimentOptions,
    obs: &dyn ExperimentObserver,
    cancel: &AtomicBool,
) -> Result<Vec<ResultRow>, ExperimentError> {
    std::fs::create_dir_all(out.join("models")).map_err(io(out))?;
    let has_pt = ds.has_split(Split::Pretrain);
    if !has_pt {
        obs.stage("the data set has no pretrain split: pt and ft are skipped, and the ps scaler is fit on train + knn");
    }
    let study_path = out.join("study.sqlite");
    let mut rows = Vec::new();
    let mut best_params = std::collections::BTreeMap::new();
    for v in variants(has_pt) {
        let name = v.name();
        let tuned = v.tuned_from();
        if v.strategy == Strategy::Std {
            obs.stage(&format!("tuning {name}: {} trials", opts.trials));
            let study =
                Study::open(&study_path, &name, &opts.space, Direction::Maximize, TpeSettings::with_seed(opts.seed))?;
            let best =
                tune(ds, &v.apply(base), &study, opts.trials, opts.pruner.as_ref(), opts.max_failures, obs, cancel)?;
            if cancel.load(std::sync::atomic::Ordering::Relaxed) {
                return Err(ExperimentError::Invalid("interrupted: rerun the same command to resume".into()));
            }
            let best = best.ok_or_else(|| ExperimentError::Invalid(format!("{name}: no trial completed")))?;
            let cfg = apply_params(&v.apply(base), &best.params)?;
            cfg.save(&out.join(format!("{name}.best.toml")))?;
            best_params.insert(tuned.name(), best.params.clone());
        }
        let params = best_params.get(&tuned.name()).cloned().expect("std variant tuned before its pt/ft");
        let cfg = apply_params(&v.apply(base), &params)?;
        let row_path = out.join("models").join(format!("{name}.json"));
        let model_path = out.join("models").join(format!("{name}.checkup"));
        if let Ok(bytes) = std::fs::read(&row_path)
            && let Ok(row) = serde_json::from_slice::<ResultRow>(&bytes)
            && model_path.exists()
        {
            obs.stage(&format!("{name}: done earlier, kept"));
            rows.push(row);
            continue;
        }
        obs.stage(&format!("training {name} with the tuned parameters of {}", tuned.name()));
        let t0 = Instant::now();
        let (det, _) = Detector::fit(ds, &cfg, obs.fit(), cancel)?;
        if det.bundle.header.provenance.interrupted {
            return Err(ExperimentError::Invalid("interrupted: rerun the same command to resume".into()));
        }
        let train_seconds = t0.elapsed().as_secs_f64();
        det.save(&model_path)?;
        let scored = det.score_dataset(ds, &[Split::Val, Split::Test], &|_, _| {})?;
        let e: Evaluation = evaluate_scores(scored, det.threshold().map(|t| t.value));
        let row = ResultRow { model: name.clone(), params, val: e.val, test: e.test, train_seconds };
        let json = serde_json::to_vec_pretty(&row).expect("plain data");
        crate::fsutil::write_bytes_atomic(&row_path, &json).map_err(io(&row_path))?;
        rows.push(row);
    }
    let md = results_markdown(&rows, &ds.manifest.dir.display().to_string());
    crate::fsutil::write_bytes_atomic(&out.join("results.md"), md.as_bytes()).map_err(io(out))?;
    let csv = results_csv(&rows);
    crate::fsutil::write_bytes_atomic(&out.join("results.csv"), csv.as_bytes()).map_err(io(out))?;
    Ok(rows)
}

fn cell(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.3}")).unwrap_or_else(|| "-".into())
}

/// The results as a Markdown table in the paper's layout (model, data, AUROC, F1, TPR, FPR).
pub fn results_markdown(rows: &[ResultRow], data: &str) -> String {
    let mut s = format!(
        "Results on `{data}` (threshold for test chosen on val)\n\n| Model | Data | AUROC | F1 | TPR | FPR |\n|---|---|---|---|---|---|\n"
    );
    for r in rows {
        for (label, m) in [("Val.", &r.val), ("Test", &r.test)] {
            let name = if label == "Val." { r.model.as_str() } else { "" };
            match m {
                Some(m) => {
                    s += &format!(
                        "| {name} | {label} | {} | {:.3} | {:.3} | {:.3} |\n",
                        cell(m.auroc),
                        m.f1,
                        m.tpr,
                        m.fpr
                    )
                }
                None => s += &format!("| {name} | {label} | - | - | - | - |\n"),
            }
        }
    }
    s
}

/// The results as CSV, one line per (model, split), with the tuned parameters.
pub fn results_csv(rows: &[ResultRow]) -> String {
    let mut s =
        String::from("model,data,auroc,f1,tpr,fpr,precision,threshold,window,hidden,kl_weight,lr,train_seconds\n");
    for r in rows {
        let p = |k: &str| {
            r.params
                .get(k)
                .map(|v| match v {
                    ParamValue::Int(i) => i.to_string(),
                    ParamValue::Float(f) => format!("{f}"),
                    ParamValue::Str(s) => s.clone(),
                })
                .unwrap_or_default()
        };
        for (label, m) in [("val", &r.val), ("test", &r.test)] {
            if let Some(m) = m {
                s += &format!(
                    "{},{label},{},{:.4},{:.4},{:.4},{:.4},{},{},{},{},{},{:.1}\n",
                    r.model,
                    cell(m.auroc),
                    m.f1,
                    m.tpr,
                    m.fpr,
                    m.precision,
                    m.threshold,
                    p("window"),
                    p("hidden"),
                    p("kl_weight"),
                    p("lr"),
                    r.train_seconds
                );
            }
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_map_to_config_keys() {
        let mut p = Params::new();
        p.insert("window".into(), ParamValue::Int(50));
        p.insert("hidden".into(), ParamValue::Int(256));
        p.insert("kl_weight".into(), ParamValue::Float(0.372));
        p.insert("lr".into(), ParamValue::Float(2.508e-5));
        p.insert("score.k".into(), ParamValue::Int(7));
        let c = apply_params(&Config::default(), &p).unwrap();
        assert_eq!((c.model.window, c.model.hidden, c.score.k), (50, 256, 7));
        assert_eq!(c.train.kl_weight, 0.372);
        assert_eq!(c.train.lr, 2.508e-5);
        p.insert("bogus".into(), ParamValue::Int(1));
        assert!(apply_params(&Config::default(), &p).is_err());
    }

    #[test]
    fn variants_and_names() {
        let all: Vec<String> = variants(true).iter().map(Variant::name).collect();
        assert_eq!(
            all,
            [
                "stl_ts_std",
                "stl_ps_std",
                "stl_ps_pt",
                "stl_ps_ft",
                "stf_ts_std",
                "stf_ps_std",
                "stf_ps_pt",
                "stf_ps_ft"
            ]
        );
        assert_eq!(
            variants(false).iter().map(Variant::name).collect::<Vec<_>>(),
            ["stl_ts_std", "stl_ps_std", "stf_ts_std", "stf_ps_std"]
        );
        let v = Variant { mode: Mode::Stateful, scaler: ScalerFit::Pretrain, strategy: Strategy::Ft };
        assert_eq!(v.tuned_from().name(), "stf_ps_std");
    }

    #[test]
    fn narrowed_space() {
        let s = space(Some(&[4, 8]), Some(&[8]), None, Some((1e-4, 1e-2))).unwrap();
        assert_eq!(s.iter().count(), 4);
        assert!(space(Some(&[]), None, None, None).is_err());
    }
}
