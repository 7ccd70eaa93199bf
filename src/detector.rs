//! The paper's detector end to end: fitting (scaler, GRU-VAE with the std / pt / ft strategy, KNN
//! reference set, threshold) and scoring (inference, expected error, score, verdict), on top of
//! the modules that implement each piece.
//!
//! * **Reference set.** The `knn` split's runs (normal runs of other robot instances, as in the
//!   paper) go through the trained model; every scored step's latent mean and per-channel squared
//!   error (scaled units) becomes one reference point. Without a `knn` split the training runs
//!   are used instead (noted in the fit notes and the bundle's provenance): their errors are
//!   optimistic, since the model was fitted on them.
//! * **Scored steps.** Stateless: the evaluated step of a window is its last, so a run's steps
//!   `0 .. W-2` get no score (there is no full window ending there); steps `W-1 .. T-1` are
//!   scored. Stateful: every step.
//! * **Threshold.** Chosen on the `val` split by `score.threshold` (default: max F1). When `val`
//!   has no anomalous run, `fpr:0.05` on its normal runs is used instead; without a `val` split
//!   there is no threshold and verdicts are not given (both noted).

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::bundle::{Bundle, BundleHeader, Provenance, TrainingPhase, sha256_hex};
use crate::config::{Config, ExpectedError, Mode, ScalerFit, Strategy, ThresholdRule};
use crate::data::{DataError, ReadOptions, Run, read_run};
use crate::dataset::{Dataset, DatasetError, LoadOptions, ManifestEntry, Split};
use crate::knn::KnnReference;
use crate::metrics::BinaryMetrics;
use crate::model::{GruVae, GruVaeConfig, infer};
use crate::scaler::StandardScaler;
use crate::score::{RunScore, ScoreParams, score_run};
use crate::threshold::{Threshold, ThresholdError, choose_threshold};
use crate::train::{self, TrainObserver, TrainOptions};

/// Everything that can go wrong fitting or applying a detector.
#[derive(Debug, thiserror::Error)]
pub enum DetectorError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Bundle(#[from] crate::bundle::BundleError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("{0}")]
    Train(#[from] train::TrainError),
    #[error("{0}")]
    Model(#[from] crate::model::ModelError),
    #[error("{0}")]
    Knn(#[from] crate::knn::KnnError),
    #[error("{0}")]
    Score(#[from] crate::score::ScoreError),
    #[error("{0}")]
    Threshold(#[from] ThresholdError),
    #[error("{0}")]
    Scaler(#[from] crate::scaler::ScalerError),
    #[error("{0}")]
    Invalid(String),
}

/// Progress of a fit: the training callbacks plus phase changes and notes.
pub trait FitObserver: TrainObserver {
    /// A phase starts (`"pretrain"`, `"train"`, `"reference"`, `"threshold"`).
    fn phase(&self, _name: &str, _runs: usize) {}
    /// Something the user should know (a fallback taken).
    fn note(&self, _message: &str) {}
    /// One run of a phase's inference finished.
    fn run_done(&self, _done: usize, _total: usize) {}
}

/// What [`Detector::fit`] returns besides the detector.
#[derive(Debug, Clone, Default)]
pub struct FitReport {
    /// Fallbacks taken and other things the user should know.
    pub notes: Vec<String>,
    /// The `val` runs' scores (used for the threshold); empty without a val split.
    pub val: Vec<ScoredRun>,
    /// Validation AUROC (`None` without both classes in val).
    pub val_auroc: Option<f64>,
    /// Training was stopped by the observer ([`TrainObserver::keep_going`]).
    pub stopped_by_observer: bool,
}

/// An observer that ignores everything.
pub struct SilentFit;
impl TrainObserver for SilentFit {}
impl FitObserver for SilentFit {}

/// A fitted detector: the contents of a model bundle, ready to score.
#[derive(Debug)]
pub struct Detector {
    pub bundle: Bundle,
    params: ScoreParams,
}

/// The analysis of one run: scores and the pieces a report draws.
#[derive(Debug, Clone)]
pub struct RunAnalysis {
    /// First scored time step; scored steps are `first .. first + n`.
    pub first: usize,
    pub score: RunScore,
    /// Reconstruction of the scored steps in the channels' physical units, `[n, F]`.
    pub recon: Vec<f32>,
    /// Squared reconstruction error in scaled units, `[n, F]`.
    pub e_rec: Vec<f32>,
    /// Latent means, `[n, L]`.
    pub mu: Vec<f32>,
}

/// One scored run of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoredRun {
    pub name: String,
    pub split: Split,
    /// `Some(true)` anomalous, `Some(false)` normal, `None` unknown.
    pub anomalous: Option<bool>,
    pub group: Option<String>,
    /// Defect severity from the manifest's `severity` column, where it has a number (simulated
    /// data sets do): lets the evaluation say whether the most severe case of each defect was
    /// caught, which recall over a range of severities hides.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub severity: Option<f64>,
    pub score: f64,
}

impl ScoredRun {
    /// The scored run of manifest entry `e`: its group is the `defect` column, else `group`.
    pub fn of_entry(e: &ManifestEntry, score: f64) -> Self {
        ScoredRun {
            name: e.name(),
            split: e.split,
            anomalous: e.label.is_anomalous(),
            group: e.meta("defect").or_else(|| e.meta("group")).map(str::to_string),
            severity: e.meta("severity").and_then(|v| v.parse::<f64>().ok()).filter(|v| v.is_finite()),
            score,
        }
    }
}

fn labelled(runs: &[ScoredRun]) -> (Vec<f64>, Vec<bool>) {
    runs.iter().filter_map(|r| r.anomalous.map(|a| (r.score, a))).unzip()
}

/// Chooses a threshold on validation scores with the fallbacks described in the module docs.
/// Returns the threshold (if any) and a note when a fallback was taken.
pub fn threshold_on_val(rule: &ThresholdRule, val: &[ScoredRun]) -> (Option<Threshold>, Option<String>) {
    let (s, l) = labelled(val);
    if s.is_empty() {
        return (None, Some("no labelled val runs: no threshold, scores are given without a verdict".into()));
    }
    match choose_threshold(rule, &s, &l) {
        Ok(t) => (Some(t), None),
        Err(ThresholdError::NeedBothClasses { n_normal, .. }) if n_normal > 0 => {
            let fb = ThresholdRule::Fpr(0.05);
            let t = choose_threshold(&fb, &s, &l).ok();
            (
                t,
                Some(format!(
                    "val has no anomalous run: threshold chosen by fpr:0.05 on its {n_normal} normal runs instead of {rule}"
                )),
            )
        }
        Err(e) => (None, Some(format!("no threshold: {e}"))),
    }
}

/// Which runs a strategy trains on, in phase order.
fn phases(strategy: Strategy) -> &'static [(&'static str, Split)] {
    match strategy {
        Strategy::Std => &[("train", Split::Train)],
        Strategy::Pt => &[("pretrain", Split::Pretrain)],
        Strategy::Ft => &[("pretrain", Split::Pretrain), ("finetune", Split::Train)],
    }
}

impl Detector {
    /// Wraps a bundle (validating its score settings).
    pub fn from_bundle(bundle: Bundle) -> Result<Detector, DetectorError> {
        let params = ScoreParams::from_config(&bundle.header.config.score)?;
        Ok(Detector { bundle, params })
    }

    pub fn load(path: &Path) -> Result<Detector, DetectorError> {
        Detector::from_bundle(Bundle::load(path)?)
    }

    pub fn save(&self, path: &Path) -> Result<(), DetectorError> {
        Ok(self.bundle.save(path)?)
    }

    pub fn config(&self) -> &Config {
        &self.bundle.header.config
    }
    pub fn channels(&self) -> &[String] {
        &self.bundle.header.channels
    }
    pub fn threshold(&self) -> Option<&Threshold> {
        self.bundle.header.threshold.as_ref()
    }

    /// Replaces the `[score]` settings (k, fractions, expected error) without retraining; the
    /// stored threshold belongs to the old settings, so callers re-choose it on val.
    pub fn set_score_section(&mut self, s: crate::config::ScoreSection) -> Result<(), DetectorError> {
        self.params = ScoreParams::from_config(&s)?;
        self.bundle.header.config.score = s;
        Ok(())
    }

    pub fn set_threshold(&mut self, t: Option<Threshold>) {
        self.bundle.header.threshold = t;
    }

    /// Minimum run length the model can score.
    pub fn min_len(&self) -> usize {
        match self.config().model.mode {
            Mode::Stateless => self.config().model.window,
            Mode::Stateful => 1,
        }
    }

    /// What every run scored by this model must satisfy.
    pub fn read_options(&self) -> ReadOptions {
        ReadOptions {
            channels: Some(self.channels().to_vec()),
            sample_rate_hz: Some(self.bundle.header.sample_rate_hz),
            min_len: Some(self.min_len()),
        }
    }

    /// Reads and validates a run file for this model.
    pub fn read_run(&self, path: &Path) -> Result<Run, DataError> {
        read_run(path, &self.read_options())
    }

    /// Loads a dataset's runs for this model (channels, rate and length checked).
    pub fn load_dataset(&self, dir: &Path, splits: Option<Vec<Split>>) -> Result<Dataset, DatasetError> {
        let o = self.read_options();
        Dataset::load(
            dir,
            &LoadOptions { channels: o.channels, sample_rate_hz: o.sample_rate_hz, min_len: o.min_len, splits },
        )
    }

    /// The verdict for a score: `None` without a threshold.
    pub fn is_anomalous(&self, s_sample: f64) -> Option<bool> {
        self.threshold().map(|t| s_sample > t.value)
    }

    /// Analyses one run's `[T, F]` values (physical units, the model's channel order).
    pub fn analyze_values(&self, values: &[f32]) -> Result<RunAnalysis, DetectorError> {
        let h = &self.bundle.header;
        let f = h.channels.len();
        let x = h.scaler.transform(values)?;
        let t_len = x.len() / f;
        let cfg = &h.config;
        let threads = cfg.train.threads;
        let inf = match cfg.model.mode {
            Mode::Stateless => {
                if t_len < cfg.model.window {
                    return Err(DetectorError::Invalid(format!(
                        "the run has {t_len} time steps, shorter than the window of {}",
                        cfg.model.window
                    )));
                }
                infer::stateless(&self.bundle.model, &x, cfg.model.window, threads)
            }
            Mode::Stateful => infer::stateful(&self.bundle.model, &x, threads),
        };
        let n = inf.n_steps(f);
        let mut e_rec = vec![0f32; n * f];
        for i in 0..n {
            let xs = &x[(inf.first + i) * f..(inf.first + i + 1) * f];
            for c in 0..f {
                let d = inf.recon[i * f + c] - xs[c];
                e_rec[i * f + c] = d * d;
            }
        }
        let e_exp = match cfg.score.expected_error {
            ExpectedError::Knn => Some(self.bundle.reference.expected_error_threads(&inf.mu, cfg.score.k, threads)?),
            ExpectedError::Channel => Some(self.bundle.reference.channel_mean_error(n)),
            ExpectedError::None => None,
        };
        let score = score_run(&e_rec, e_exp.as_deref(), f, &self.params)?;
        let mut recon = inf.recon;
        h.scaler.inverse_in_place(&mut recon)?;
        Ok(RunAnalysis { first: inf.first, score, recon, e_rec, mu: inf.mu })
    }

    pub fn analyze(&self, run: &Run) -> Result<RunAnalysis, DetectorError> {
        if run.channels != self.channels() {
            return Err(DetectorError::Invalid(format!(
                "{}: channels differ from the model's (read the run with Detector::read_run)",
                run.source.display()
            )));
        }
        self.analyze_values(&run.values)
    }

    /// Scores every run of the given splits of a loaded dataset (in manifest order).
    pub fn score_dataset(
        &self,
        ds: &Dataset,
        splits: &[Split],
        progress: &dyn Fn(usize, usize),
    ) -> Result<Vec<ScoredRun>, DetectorError> {
        let idx: Vec<usize> = (0..ds.entries.len()).filter(|&i| splits.contains(&ds.entries[i].split)).collect();
        let mut out = Vec::with_capacity(idx.len());
        for (k, &i) in idx.iter().enumerate() {
            let e = &ds.entries[i];
            let a = self.analyze_values(&ds.runs[i].values).map_err(|err| match err {
                DetectorError::Invalid(m) => {
                    DetectorError::Invalid(format!("{}: {m}", ds.manifest.run_path(e).display()))
                }
                other => other,
            })?;
            out.push(ScoredRun::of_entry(e, a.score.s_sample));
            progress(k + 1, idx.len());
        }
        Ok(out)
    }

    /// Fits a detector on a dataset with `config` (see the module docs for each stage).
    pub fn fit(
        ds: &Dataset,
        config: &Config,
        obs: &dyn FitObserver,
        cancel: &AtomicBool,
    ) -> Result<(Detector, FitReport), DetectorError> {
        config.validate()?;
        let t_start = Instant::now();
        let mut notes_early = Vec::new();
        for (_, s) in phases(config.train.strategy) {
            need(ds, *s, &format!("train.strategy = \"{}\"", config.train.strategy))?;
        }
        if config.train.scaler == ScalerFit::Pretrain && !ds.has_split(Split::Pretrain) {
            let m = "no pretrain split: the ps scaler is fit on train + knn".to_string();
            obs.note(&m);
            notes_early.push(m);
        }
        let scaler = Detector::fit_scaler(ds, config)?;
        let scaled: Vec<Vec<f32>> = ds.runs.iter().map(|r| scaler.transform(&r.values)).collect::<Result<_, _>>()?;
        let mcfg = model_config(ds, config);
        let mut model = GruVae::new(mcfg, config.train.seed)?;
        let topts = TrainOptions::from_config(config)?;
        let mut history = Vec::new();
        let mut interrupted = false;
        let mut stopped_by_observer = false;
        let mut notes = notes_early;
        for (name, split) in phases(config.train.strategy) {
            let runs: Vec<&[f32]> = ds.indices(*split).into_iter().map(|i| scaled[i].as_slice()).collect();
            obs.phase(name, runs.len());
            let out = train::train(model, &runs, &topts, obs, cancel)?;
            model = out.model;
            interrupted |= out.interrupted;
            stopped_by_observer |= out.stopped_by_observer;
            history.push(TrainingPhase {
                name: name.to_string(),
                history: out.history,
                best_epoch: out.best_epoch,
                stopped_early: out.stopped_early,
            });
            if interrupted {
                let m = format!("training interrupted during {name}: the best weights so far are kept");
                obs.note(&m);
                notes.push(m);
                break;
            }
            if stopped_by_observer {
                break;
            }
        }
        let (mut det, val, more) = Detector::assemble(ds, config, scaler, model, obs)?;
        notes.extend(more);
        let h = &mut det.bundle.header;
        h.phases = history;
        h.provenance.interrupted = interrupted;
        h.provenance.threads = topts.threads;
        h.provenance.training_seconds = t_start.elapsed().as_secs_f64();
        h.provenance.trained_at_unix =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        let (s, l) = labelled(&val);
        let val_auroc = crate::metrics::auroc(&s, &l);
        Ok((det, FitReport { notes, val, val_auroc, stopped_by_observer }))
    }

    /// The scaler `config.train.scaler` asks for: fit on the train split (`ts`), or on the
    /// pretrain split (`ps`). A data set without a pretrain split fits the `ps` scaler on all its
    /// runs outside val and test (train + knn): the broadest data the model may see, which is
    /// what `ps` stands for.
    pub fn fit_scaler(ds: &Dataset, config: &Config) -> Result<StandardScaler, DetectorError> {
        let splits: &[Split] = match config.train.scaler {
            ScalerFit::Train => &[Split::Train],
            ScalerFit::Pretrain if ds.has_split(Split::Pretrain) => &[Split::Pretrain],
            ScalerFit::Pretrain => &[Split::Train, Split::Knn],
        };
        need(ds, splits[0], &format!("train.scaler = \"{}\"", config.train.scaler))?;
        let runs = (0..ds.entries.len())
            .filter(|&i| splits.contains(&ds.entries[i].split))
            .map(|i| ds.runs[i].values.as_slice());
        Ok(StandardScaler::fit(runs, ds.channels.len())?)
    }

    /// Turns a trained model into a detector: builds the KNN reference set and chooses the
    /// threshold on val. Returns the detector, the val runs' scores and notes on fallbacks taken.
    /// Also used per epoch by the tuner's pruner, to judge a model mid-training.
    pub fn assemble(
        ds: &Dataset,
        config: &Config,
        scaler: StandardScaler,
        model: GruVae,
        obs: &dyn FitObserver,
    ) -> Result<(Detector, Vec<ScoredRun>, Vec<String>), DetectorError> {
        let mut notes = Vec::new();
        let mut note = |m: String| {
            obs.note(&m);
            notes.push(m);
        };
        let f = ds.channels.len();
        let mcfg = model.config;
        let ref_split = if ds.has_split(Split::Knn) {
            Split::Knn
        } else {
            note("the dataset has no `knn` split: the KNN reference set is built from the training runs (optimistic expected errors)".into());
            Split::Train
        };
        let mut det = Detector::from_bundle(Bundle {
            header: BundleHeader {
                config: config.clone(),
                model: mcfg,
                channels: ds.channels.clone(),
                sample_rate_hz: ds.sample_rate_hz,
                scaler,
                threshold: None,
                phases: Vec::new(),
                provenance: Provenance {
                    manifest_sha256: sha256_hex(&ds.manifest.raw),
                    dataset: ds.manifest.dir.display().to_string(),
                    seed: config.train.seed,
                    crate_version: env!("CARGO_PKG_VERSION").to_string(),
                    trained_at_unix: 0,
                    training_seconds: 0.0,
                    interrupted: false,
                    reference_split: ref_split.to_string(),
                    threads: config.train.threads,
                },
                channel_info: ds.channel_info.clone(),
            },
            model,
            // Placeholder point, replaced below before the detector is used.
            reference: KnnReference::new(vec![0.0; mcfg.latent], vec![1.0; f], mcfg.latent, f)?,
        })?;
        let ref_idx = ds.indices(ref_split);
        obs.phase("reference", ref_idx.len());
        let (mut lat, mut err) = (Vec::new(), Vec::new());
        let saved = det.bundle.header.config.score.expected_error;
        det.bundle.header.config.score.expected_error = ExpectedError::None;
        for (k, &i) in ref_idx.iter().enumerate() {
            let a = det.analyze_values(&ds.runs[i].values)?;
            lat.extend_from_slice(&a.mu);
            err.extend_from_slice(&a.e_rec);
            obs.run_done(k + 1, ref_idx.len());
        }
        det.bundle.header.config.score.expected_error = saved;
        det.bundle.reference = KnnReference::new(lat, err, mcfg.latent, f)?;
        let mut val = Vec::new();
        if ds.has_split(Split::Val) {
            obs.phase("threshold", ds.indices(Split::Val).len());
            val = det.score_dataset(ds, &[Split::Val], &|d, t| obs.run_done(d, t))?;
            let (t, n) = threshold_on_val(&config.score.threshold, &val);
            det.bundle.header.threshold = t;
            if let Some(n) = n {
                note(n);
            }
        } else {
            note("the dataset has no `val` split: no threshold, scores are given without a verdict".into());
        }
        Ok((det, val, notes))
    }
}

/// The GRU-VAE shape `config` asks for on `ds`'s channels.
pub fn model_config(ds: &Dataset, config: &Config) -> GruVaeConfig {
    GruVaeConfig {
        features: ds.channels.len(),
        hidden: config.model.hidden,
        latent: config.model.latent,
        layers: config.model.layers,
    }
}

fn need(ds: &Dataset, split: Split, why: &str) -> Result<(), DetectorError> {
    if ds.has_split(split) {
        Ok(())
    } else {
        Err(DetectorError::Invalid(format!(
            "{}: {why} needs a `{split}` split, and the dataset has none",
            ds.manifest.dir.display()
        )))
    }
}

/// AUROC of scored runs' labelled members.
pub fn auroc_of(runs: &[ScoredRun]) -> Option<f64> {
    let (s, l) = labelled(runs);
    crate::metrics::auroc(&s, &l)
}

/// Metrics of one split plus per-group detection counts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupStats {
    pub n: usize,
    pub anomalous: usize,
    /// Anomalous runs scored above the threshold.
    pub detected: usize,
    /// `detected / anomalous`; `None` for a group without anomalous runs.
    pub recall: Option<f64>,
    /// Normal runs scored above the threshold.
    pub false_positives: usize,
    /// Highest severity among the group's anomalous runs (`None` without severities).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_severity: Option<f64>,
    /// Anomalous runs at that highest severity, and how many of them were detected.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub at_max_severity: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detected_at_max_severity: Option<usize>,
}

/// Per-group counts (group = the manifest's `defect` column, else `group`) at `threshold`.
pub fn group_stats(runs: &[ScoredRun], threshold: f64) -> std::collections::BTreeMap<String, GroupStats> {
    let mut m = std::collections::BTreeMap::new();
    for r in runs {
        let Some(g) = &r.group else { continue };
        let Some(a) = r.anomalous else { continue };
        let e = m.entry(g.clone()).or_insert(GroupStats {
            n: 0,
            anomalous: 0,
            detected: 0,
            recall: None,
            false_positives: 0,
            max_severity: None,
            at_max_severity: None,
            detected_at_max_severity: None,
        });
        e.n += 1;
        let flagged = r.score > threshold;
        if a {
            e.anomalous += 1;
            e.detected += usize::from(flagged);
            // Running maximum: a more severe run restarts the counts, an equal one adds to them.
            if let Some(sev) = r.severity {
                match e.max_severity {
                    Some(max) if sev < max => {}
                    Some(max) if sev == max => {
                        *e.at_max_severity.get_or_insert(0) += 1;
                        *e.detected_at_max_severity.get_or_insert(0) += usize::from(flagged);
                    }
                    _ => {
                        e.max_severity = Some(sev);
                        e.at_max_severity = Some(1);
                        e.detected_at_max_severity = Some(usize::from(flagged));
                    }
                }
            }
        } else {
            e.false_positives += usize::from(flagged);
        }
    }
    for g in m.values_mut() {
        g.recall = (g.anomalous > 0).then(|| g.detected as f64 / g.anomalous as f64);
    }
    m
}

/// `BinaryMetrics` of the labelled runs of one split (`None` when the split has none).
pub fn split_metrics(runs: &[ScoredRun], split: Split, threshold: f64) -> Option<BinaryMetrics> {
    let sub: Vec<ScoredRun> = runs.iter().filter(|r| r.split == split).cloned().collect();
    let (s, l) = labelled(&sub);
    (!s.is_empty()).then(|| BinaryMetrics::compute(&s, &l, threshold))
}
