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
//!   ones with those parameters (`ft` fine-tunes the `pt` model, [`Detector::fit_finetuned`]:
//!   its pre-training would be the same), and evaluates all on val and test (threshold from val). A data
//!   set without a `pretrain` split has the four `std` rows (its `ps` scaler is fit on train + knn). Every finished piece is on disk
//!   (study file, model bundles, per-model evaluation JSON), so a rerun resumes.

use std::cell::Cell;
use std::collections::BTreeSet;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::config::{Checked, Config, ScalerFit, Strategy, param_key};
use crate::dataset::{Dataset, Split};
use crate::detector::{Detector, DetectorError, phases};
use crate::evaluate::{Evaluation, auroc_of, evaluate_scores};
use crate::metrics::BinaryMetrics;
use crate::progress::{Event, Phase, Sink, Stop};
use crate::tune::{
    Direction, MedianPruner, Outcome, ParamValue, Params, SearchSpace, Study, StudyError, TpeSettings, Trial,
};
use crate::windows::Mode;

/// The keys of the paper's full model that `checkup experiment` sets unless the user fixed them:
/// the KNN expected error (eq. 2), the uncalibrated score without whole-run statistics, one model
/// (the `paper` preset's values).
pub const PAPER_SCORE_KEYS: &[&str] =
    &["score.expected_error", "score.calibration", "score.statistics_weight", "score.stuck_sensor", "model.ensemble"];

/// Sets [`PAPER_SCORE_KEYS`] to the paper preset's values where `fixed` (the keys the user set)
/// does not name them; returns the keys set. Not checked: check the result.
pub fn use_paper_score(base: &mut Config, fixed: &BTreeSet<String>) -> Vec<&'static str> {
    let paper = Config::from_layers(Some("paper"), None, &[] as &[&str]).expect("the shipped preset is valid");
    let mut set = Vec::new();
    for &key in PAPER_SCORE_KEYS {
        if fixed.contains(key) {
            continue;
        }
        let value = paper.param_value(key).expect("a declared key").expect("the preset sets it");
        base.set_param(key, value).expect("a value of the key's own type");
        set.push(key);
    }
    set
}

/// What a tuning study or the protocol optimises, in words: validation AUROC of which score.
pub fn objective_line(cfg: &Config) -> String {
    let s = &cfg.score;
    let expected = match s.expected_error {
        crate::score::ExpectedError::Knn => format!("the KNN expected error (eq. 2, k = {})", s.k),
        crate::score::ExpectedError::None => "no expected error (e_exp = 1, checkup's own variant)".to_string(),
        crate::score::ExpectedError::Channel => "each channel's mean reference error".to_string(),
    };
    let ranking = match s.calibration {
        crate::calibration::Calibration::None => "raw s_f (eq. 5, as in the paper)",
        crate::calibration::Calibration::Reference => "calibrated z_f (checkup's own)",
        crate::calibration::Calibration::Both => "calibrated z_f, upper and low side (checkup's own)",
    };
    let statistics = if s.statistics_weight == 0.0 {
        "no whole-run statistics (as in the paper)".to_string()
    } else {
        match s.statistics_balance {
            crate::statistics::StatisticsBalance::Spread => format!(
                "times the whole-run statistics score to the power λ·b/d (λ = {}; b, d: the two scores' spreads \
                 over their normal runs; checkup's own)",
                s.statistics_weight
            ),
            crate::statistics::StatisticsBalance::Fixed => {
                format!("times the whole-run statistics score to the power {} (checkup's own)", s.statistics_weight)
            }
        }
    };
    format!(
        "objective: validation AUROC of the score with {expected}, channels ranked by {ranking}, top {} % of steps, \
         top {} channels, mean of {} model(s), {statistics}",
        s.top_time_fraction * 100.0,
        s.top_channels,
        cfg.model.ensemble
    )
}

/// Failed trials after which `checkup tune` / `experiment` give up (`--max-failures`).
pub const DEFAULT_MAX_FAILURES: usize = 5;

/// The message of a trial interrupted by the user (its state is FAILED; a rerun resumes).
const INTERRUPTED: &str = "interrupted by the user";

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
    #[error("interrupted: rerun the same command to resume")]
    Interrupted,
    #[error("{0}")]
    Invalid(String),
}

/// The config with a trial's parameters applied, checked. Each name is a key's search-space
/// alias (`window` → `model.window`, `hidden`, `latent`, `layers`, `hop`, `kl_weight`, `lr`,
/// `batch`, `max_windows_per_epoch`, `k` → `score.k`: declared beside each key in
/// [`crate::config`]) or `section.key`; values are set typed, without a text round trip.
pub fn apply_params(base: &Config, params: &Params) -> Result<Checked, ExperimentError> {
    let mut c = base.clone();
    for (name, v) in params {
        let value = match v {
            ParamValue::Int(i) => toml::Value::Integer(*i),
            ParamValue::Float(f) => toml::Value::Float(*f),
            ParamValue::Str(s) => toml::Value::String(s.clone()),
        };
        c.set_param(name, value)?;
    }
    Ok(c.check()?)
}

/// `space` without the parameters whose keys the user fixed (`--set` or `--config`): a fixed key
/// is not searched. Returns the narrowed space and the names taken out.
pub fn without_fixed(
    space: &SearchSpace,
    fixed: &BTreeSet<String>,
) -> Result<(SearchSpace, Vec<String>), ExperimentError> {
    let mut out = SearchSpace::new();
    let mut removed = Vec::new();
    for (name, dist) in space.iter() {
        if fixed.contains(&param_key(name)?.full()) {
            removed.push(name.to_string());
        } else {
            out = out.add(name, dist.clone()).map_err(|e| ExperimentError::Invalid(e.to_string()))?;
        }
    }
    if out.is_empty() {
        return Err(ExperimentError::Invalid(format!(
            "every search-space parameter is fixed by --set/--config ({}): nothing to search",
            removed.join(", ")
        )));
    }
    Ok((out, removed))
}

/// Reports per-epoch val AUROC to the study and asks the median pruner; beats the trial's
/// heartbeat once per epoch.
struct PruneSink<'a> {
    ds: &'a Dataset,
    config: &'a Checked,
    /// The trial's scaler, to assemble a detector per epoch; fitted only when pruning.
    scaler: Option<crate::scaler::StandardScaler>,
    study: &'a Study,
    trial: u64,
    pruner: Option<MedianPruner>,
    /// The phase whose epochs are judged: the one that trains on the train split (or the only
    /// phase); a pre-training phase has no comparable AUROC.
    judged: Phase,
    judging: Cell<bool>,
    /// Whether the member in training is the ensemble's first.
    first_member: Cell<bool>,
}

impl Sink for PruneSink<'_> {
    fn event(&self, e: &Event<'_>) -> ControlFlow<Stop> {
        match e {
            // Only the first ensemble member's epochs are judged (later members repeat the epoch
            // numbers, and the first member's curve stands for the trial).
            Event::Member { index, .. } => self.first_member.set(*index == 0),
            Event::Phase { phase, .. } => self.judging.set(*phase == self.judged && self.first_member.get()),
            Event::EpochEnd { record, model, .. } => {
                let _ = self.study.heartbeat(self.trial);
                let (Some(pruner), Some(scaler)) = (&self.pruner, &self.scaler) else {
                    return ControlFlow::Continue(());
                };
                if !self.judging.get() {
                    return ControlFlow::Continue(());
                }
                let Ok((_, val, _)) =
                    Detector::assemble(self.ds, self.config, scaler.clone(), vec![(*model).clone()], &())
                else {
                    return ControlFlow::Continue(());
                };
                let auroc = auroc_of(&val).unwrap_or(f64::NAN);
                if self.study.report(self.trial, record.epoch as u64, auroc).is_ok()
                    && self.study.should_prune(self.trial, pruner).unwrap_or(false)
                {
                    return ControlFlow::Break(Stop::Pruned);
                }
            }
            _ => {}
        }
        ControlFlow::Continue(())
    }
}

/// Runs one trial: fit with the trial's parameters, return val AUROC (or pruned, or interrupted).
pub fn run_trial(
    ds: &Dataset,
    base: &Config,
    study: &Study,
    trial: &Trial,
    pruner: Option<&MedianPruner>,
    sink: &dyn Sink,
) -> Result<Outcome, ExperimentError> {
    let cfg = apply_params(base, &trial.params)?;
    let t0 = Instant::now();
    let judge = PruneSink {
        ds,
        config: &cfg,
        scaler: pruner.map(|_| Detector::fit_scaler(ds, &cfg)).transpose()?,
        study,
        trial: trial.number,
        pruner: pruner.copied(),
        judged: phases(cfg.train.strategy).last().map(|(p, _)| *p).unwrap_or(Phase::Train),
        judging: Cell::new(false),
        first_member: Cell::new(true),
    };
    let (det, rep) = Detector::fit(ds, &cfg, &(sink, judge))?;
    match rep.stopped {
        Some(Stop::Interrupted) => return Ok(Outcome::Interrupted(INTERRUPTED.into())),
        Some(Stop::Pruned) => return Ok(Outcome::Pruned),
        None => {}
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

/// How much of a search to run.
#[derive(Debug, Clone, Copy)]
pub struct TuneBudget {
    /// Finished trials the study should reach.
    pub trials: usize,
    /// Failed trials in this call after which tuning gives up.
    pub max_failures: usize,
    pub pruner: Option<MedianPruner>,
}

/// Tunes `base` on `ds` until the study has `budget.trials` finished trials; returns the best
/// trial. The sink hears every trial's start and end and its training; a stop before or during
/// a trial marks it FAILED and ends the search with [`ExperimentError::Interrupted`].
pub fn tune(
    ds: &Dataset,
    base: &Config,
    study: &Study,
    budget: &TuneBudget,
    sink: &dyn Sink,
) -> Result<Option<Trial>, ExperimentError> {
    let name = study.name().to_string();
    let summary = study.optimize(
        budget.trials,
        budget.max_failures,
        |study, trial| {
            if sink.event(&Event::TrialStart { study: &name, trial }).is_break() {
                return Ok(Outcome::Interrupted(format!("{INTERRUPTED} before it started")));
            }
            run_trial(ds, base, study, trial, budget.pruner.as_ref(), sink)
        },
        &mut |trial| {
            let _ = sink.event(&Event::TrialEnd { study: &name, trial });
        },
    )?;
    if summary.interrupted {
        return Err(ExperimentError::Interrupted);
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
    pub budget: TuneBudget,
    pub space: SearchSpace,
    pub seed: u64,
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
    sink: &dyn Sink,
) -> Result<Vec<ResultRow>, ExperimentError> {
    let stage = |m: &str| sink.event(&Event::Stage(m));
    std::fs::create_dir_all(out.join("models")).map_err(io(out))?;
    let has_pt = ds.has_split(Split::Pretrain);
    if !has_pt {
        let _ =
            stage("the data set has no pretrain split: pt and ft are skipped, and the ps scaler is fit on train + knn");
    }
    let study_path = out.join("study.sqlite");
    let mut rows = Vec::new();
    let mut best_params = std::collections::BTreeMap::new();
    for v in variants(has_pt) {
        let name = v.name();
        let tuned = v.tuned_from();
        if v.strategy == Strategy::Std {
            if stage(&format!("tuning {name}: {} trials", opts.budget.trials)).is_break() {
                return Err(ExperimentError::Interrupted);
            }
            let study =
                Study::open(&study_path, &name, &opts.space, Direction::Maximize, TpeSettings::with_seed(opts.seed))?;
            let best = tune(ds, &v.apply(base), &study, &opts.budget, sink)?;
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
            let _ = stage(&format!("{name}: done earlier, kept"));
            rows.push(row);
            continue;
        }
        if stage(&format!("training {name} with the tuned parameters of {}", tuned.name())).is_break() {
            return Err(ExperimentError::Interrupted);
        }
        let t0 = Instant::now();
        // ft's pre-training is pt's model (same runs, parameters and seed, trained just before
        // or kept from an earlier run): fine-tune it instead of pre-training again. The row's
        // time still counts the pre-training.
        let (det, rep, earlier) = if v.strategy == Strategy::Ft {
            let pt = Variant { strategy: Strategy::Pt, ..v };
            let pt = Detector::load(&out.join("models").join(format!("{}.checkup", pt.name())))?;
            let (det, rep) = Detector::fit_finetuned(ds, &cfg, &pt, sink)?;
            (det, rep, pt.bundle.header.provenance.training_seconds)
        } else {
            let (det, rep) = Detector::fit(ds, &cfg, sink)?;
            (det, rep, 0.0)
        };
        if rep.stopped.is_some() {
            return Err(ExperimentError::Interrupted);
        }
        let train_seconds = t0.elapsed().as_secs_f64() + earlier;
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

/// An upper bound of the protocol's time: measures this machine's training throughput once (a
/// few batches at a small shape), scales it by `window * hidden²` to every point of the space
/// (averaging over the choices), and multiplies by windows per epoch, epochs and trials.
pub fn estimate_seconds(ds: &Dataset, base: &Config, space: &SearchSpace, trials: usize) -> f64 {
    use crate::model::vae::Engine;
    use crate::model::{GruVae, GruVaeConfig};
    let f = ds.channels.len();
    let (w0, h0, b) = (20usize, 64usize, 64usize);
    let Ok(m) = GruVae::new(GruVaeConfig { features: f, hidden: h0, latent: 3, layers: 1 }, 0) else {
        return f64::NAN;
    };
    let mut eng = Engine::new(base.train.threads);
    let x = vec![0.1f32; b * w0 * f];
    let eps = vec![0.0f32; b * w0 * 3];
    eng.step(&m, &x, b, w0, Some(&eps), None, 0.1, true);
    let t = Instant::now();
    for _ in 0..4 {
        eng.step(&m, &x, b, w0, Some(&eps), None, 0.1, true);
    }
    let unit = t.elapsed().as_secs_f64() / 4.0 / (b * w0 * (h0 * h0 + h0 * f)) as f64;
    let mean = |name: &str| -> f64 {
        match space.iter().find(|(n, _)| *n == name).map(|(_, d)| d) {
            Some(crate::tune::Distribution::Categorical { choices }) => {
                choices
                    .iter()
                    .filter_map(|c| if let ParamValue::Int(i) = c { Some(*i as f64) } else { None })
                    .sum::<f64>()
                    / choices.len().max(1) as f64
            }
            _ => 0.0,
        }
    };
    let (w, h) = (mean("window").max(1.0), mean("hidden").max(1.0));
    let per_split =
        |s: Split| -> f64 { ds.indices(s).iter().map(|&i| (ds.runs[i].len() as f64 - w + 1.0).max(0.0)).sum() };
    let cap =
        if base.train.max_windows_per_epoch == 0 { f64::INFINITY } else { base.train.max_windows_per_epoch as f64 };
    let train_w = per_split(Split::Train).min(cap);
    let pre_w = per_split(Split::Pretrain).min(cap);
    let infer_w = per_split(Split::Knn).max(per_split(Split::Train)) + per_split(Split::Val) + per_split(Split::Test);
    let step = unit * w * (h * h + h * f as f64);
    let epoch = |n: f64| n * step * base.train.max_epochs as f64;
    // Inference is a third of a training step per window.
    let infer = infer_w * step / 3.0;
    let ts = trials as f64 * (epoch(train_w) + infer);
    // Per mode: ts and ps tuning, each then retrained once.
    let mut total = 2.0 * 2.0 * (ts + epoch(train_w) + infer);
    if ds.has_split(Split::Pretrain) {
        // Per mode: pt (pre-training) and ft (fine-tuning pt's model).
        total += 2.0 * (epoch(pre_w) + epoch(train_w) + 2.0 * infer);
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_protocol_uses_the_papers_score_except_where_the_user_chose() {
        let mut c = Config::default();
        let set = use_paper_score(&mut c, &BTreeSet::new());
        assert_eq!(set, PAPER_SCORE_KEYS);
        assert_eq!(c.score.expected_error, crate::score::ExpectedError::Knn);
        assert_eq!(c.score.calibration, crate::calibration::Calibration::None);
        assert_eq!(c.model.ensemble, 1);
        assert_eq!(c.score.statistics_weight, 0.0);
        assert!(!c.score.stuck_sensor);
        let line = objective_line(&c);
        assert!(
            line.contains("KNN expected error (eq. 2, k = 100)")
                && line.contains("raw s_f")
                && line.contains("1 model")
                && line.contains("no whole-run statistics"),
            "{line}"
        );
        let mut d = Config::default();
        let fixed: BTreeSet<String> = ["score.calibration".to_string()].into();
        assert_eq!(
            use_paper_score(&mut d, &fixed),
            ["score.expected_error", "score.statistics_weight", "score.stuck_sensor", "model.ensemble"]
        );
        assert_eq!(d.score.calibration, Config::default().score.calibration, "the user's choice stays");
        let line = objective_line(&Config::default());
        assert!(
            line.contains("calibrated z_f") && line.contains("statistics score to the power λ·b/d (λ = 1;"),
            "{line}"
        );
    }

    #[test]
    fn params_map_to_config_keys_and_fixed_keys_are_not_searched() {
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
        let fixed: BTreeSet<String> = ["model.hidden".to_string()].into();
        let (narrow, removed) = without_fixed(&SearchSpace::paper(), &fixed).unwrap();
        assert_eq!(removed, ["hidden"]);
        assert!(narrow.get("hidden").is_none() && narrow.get("window").is_some());
        let all: BTreeSet<String> =
            ["model.hidden", "model.window", "train.lr", "train.kl_weight"].map(String::from).into();
        assert!(without_fixed(&SearchSpace::paper(), &all).is_err());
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
