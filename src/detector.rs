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

use std::ops::ControlFlow;
use std::path::Path;
use std::time::Instant;

use crate::bundle::{Bundle, BundleHeader, Member, MemberHeader, MemberTensors, Provenance, TrainingPhase, sha256_hex};
use crate::calibration::{Calibration, ReferenceScores, with_stuck_evidence};
use crate::config::{Checked, Config, TrainSection};
use crate::data::{DataError, ReadOptions, Run, read_run};
use crate::dataset::{Dataset, DatasetError, LoadOptions, Split};
use crate::evaluate::{Evaluation, ScoredRun, auroc_of, evaluate_scores, labelled};
use crate::knn::KnnReference;
use crate::model::{GruVae, infer};
use crate::progress::{Event, Phase, Sink, Stop};
use crate::scaler::{ScalerFit, StandardScaler};
use crate::score::{ExpectedError, RunScore, ScoreParams, score_run, top_mean};
use crate::statistics::{RunMoments, StatisticsBalance, StatisticsReference, attribution, balanced_power, combine};
use crate::threshold::{Threshold, ThresholdError, choose_on_val};
use crate::train::{self, Strategy};
use crate::windows::Mode;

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

/// What [`Detector::fit`] returns besides the detector.
#[derive(Debug, Clone, Default)]
pub struct FitReport {
    /// Fallbacks taken and other things the user should know.
    pub notes: Vec<String>,
    /// The `val` runs' scores (used for the threshold); empty without a val split.
    pub val: Vec<ScoredRun>,
    /// Validation AUROC (`None` without both classes in val).
    pub val_auroc: Option<f64>,
    /// Why the sink stopped training, if it did (the model then has the best weights so far,
    /// and an interrupted fit is recorded in the bundle's provenance).
    pub stopped: Option<Stop>,
}

/// A fitted detector: the contents of a model bundle, ready to score.
#[derive(Debug)]
pub struct Detector {
    pub bundle: Bundle,
    /// The `[score]` parameters of the bundle's (checked) configuration.
    params: ScoreParams,
    calibration: Calibration,
    /// `score.statistics_weight`: the weight λ of the whole-run statistics score in the run score.
    statistics_weight: f64,
    /// Per member, the power `p` of the statistics score ([`crate::statistics`]): λ, balanced by
    /// the two scores' spreads over the reference runs where `score.statistics_balance = "spread"`.
    statistics_power: Vec<f64>,
    /// `score.stuck_sensor`: whether a held value counts as calibrated channel evidence.
    stuck_sensor: bool,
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

/// Which runs a strategy trains on, in phase order.
pub fn phases(strategy: Strategy) -> &'static [(Phase, Split)] {
    match strategy {
        Strategy::Std => &[(Phase::Train, Split::Train)],
        Strategy::Pt => &[(Phase::Pretrain, Split::Pretrain)],
        Strategy::Ft => &[(Phase::Pretrain, Split::Pretrain), (Phase::Finetune, Split::Train)],
    }
}

/// The model's raw outputs on one run, before the score: what the reference set is built from
/// and what [`Detector::analyze_values`] scores.
struct Outputs {
    /// First scored time step.
    first: usize,
    /// Reconstruction of the scored steps, scaled units, `[n, F]`.
    recon: Vec<f32>,
    /// Squared reconstruction error, scaled units, `[n, F]`.
    e_rec: Vec<f32>,
    /// Latent means, `[n, L]`.
    mu: Vec<f32>,
}

/// Runs the GRU-VAE over one run's scaled values `x` `[T, F]` in the configured mode and
/// returns the scored steps' outputs (stateless: every window's last step; stateful: every step).
fn model_outputs(model: &GruVae, x: &[f32], config: &Config) -> Result<Outputs, DetectorError> {
    let f = model.config.features;
    let t_len = x.len() / f;
    let (window, threads) = (config.model.window, config.train.threads);
    let inf = match config.model.mode {
        Mode::Stateless => {
            if t_len < window {
                return Err(DetectorError::Invalid(format!(
                    "the run has {t_len} time steps, shorter than the window of {window}"
                )));
            }
            infer::stateless(model, x, window, threads, config.model.precision.resolve())
        }
        Mode::Stateful => infer::stateful(model, x, threads),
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
    Ok(Outputs { first: inf.first, recon: inf.recon, e_rec, mu: inf.mu })
}

impl Detector {
    /// Wraps a bundle; its embedded configuration is checked exactly like a configuration file.
    /// A bundle written before `model.precision` existed (no recorded inference arithmetic)
    /// was calibrated in fp32 and is scored in fp32, whatever today's default.
    pub fn from_bundle(mut bundle: Bundle) -> Result<Detector, DetectorError> {
        if bundle.header.provenance.inference_arithmetic.is_none() {
            bundle.header.config.model.precision = crate::model::precision::Precision::Fp32;
        }
        let checked = bundle.header.config.clone().check()?;
        if let Some(note) = checked.model.precision.fallback_note() {
            tracing::warn!("{note}");
        }
        let h = &bundle.header;
        if h.members.len() != bundle.more.len() || h.members.len() >= crate::bundle::MAX_MEMBERS {
            return Err(DetectorError::Invalid(format!(
                "the header lists {} ensemble members and there are tensors for {} (at most {})",
                h.members.len() + 1,
                bundle.more.len() + 1,
                crate::bundle::MAX_MEMBERS
            )));
        }
        for (i, m) in bundle.members().iter().enumerate() {
            if let Some(r) = m.calibration
                && !r.is_consistent(h.channels.len())
            {
                return Err(DetectorError::Invalid(format!(
                    "member {}: the calibration has {} channels, {} values and {} low-side values for {} runs; the model has {} channels",
                    i + 1,
                    r.channels(),
                    r.s_f.len(),
                    r.s_low.len(),
                    r.runs.len(),
                    h.channels.len()
                )));
            }
        }
        if let Some(st) = &h.statistics
            && !st.is_consistent(h.channels.len())
        {
            return Err(DetectorError::Invalid(format!(
                "the whole-run statistics do not fit the model's {} channels",
                h.channels.len()
            )));
        }
        let mut me = Detector {
            params: checked.score_params(),
            calibration: checked.score.calibration,
            statistics_weight: checked.score.statistics_weight,
            statistics_power: Vec::new(),
            stuck_sensor: checked.score.stuck_sensor,
            bundle,
        };
        me.statistics_power = me.balanced_powers();
        Ok(me)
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
    /// The score parameters in use.
    pub fn score_params(&self) -> &ScoreParams {
        &self.params
    }

    /// Applies `--set score.key=value` overrides (k, fractions, expected error) without
    /// retraining; only `[score]` keys and `model.precision` (the arithmetic of inference, not
    /// the model) may change. The stored threshold belongs to the old settings:
    /// [`Detector::evaluate`] re-chooses it on val.
    pub fn set_score_overrides<S: AsRef<str>>(&mut self, sets: &[S]) -> Result<(), DetectorError> {
        if let Some(bad) = sets
            .iter()
            .map(AsRef::as_ref)
            .find(|s| crate::config::override_key(s).is_ok_and(|k| !k.starts_with("score.") && k != "model.precision"))
        {
            return Err(DetectorError::Invalid(format!(
                "--set {bad}: only [score] keys and model.precision can change after training (retrain for the others)"
            )));
        }
        let checked = self.config().clone().with_overrides(sets)?;
        if let Some(note) = checked.model.precision.fallback_note() {
            tracing::warn!("{note}");
        }
        self.params = checked.score_params();
        self.calibration = checked.score.calibration;
        self.statistics_weight = checked.score.statistics_weight;
        self.stuck_sensor = checked.score.stuck_sensor;
        self.bundle.header.config = checked.into_inner();
        self.statistics_power = self.balanced_powers();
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
            resample: self.config().data.resample,
            max_gap_s: Some(self.config().data.max_gap_s),
            interpolation: self.bundle.header.channel_info.interpolations(),
        }
    }

    /// Reads and validates a run file for this model.
    pub fn read_run(&self, path: &Path) -> Result<Run, DataError> {
        read_run(path, &self.read_options())
    }

    /// Loads a dataset's runs for this model (channels, rate and length checked).
    pub fn load_dataset(&self, dir: &Path, splits: Option<Vec<Split>>) -> Result<Dataset, DatasetError> {
        Dataset::load(dir, &LoadOptions { read: self.read_options(), splits })
    }

    /// The verdict for a score: `None` without a threshold.
    pub fn is_anomalous(&self, s_sample: f64) -> Option<bool> {
        self.threshold().map(|t| s_sample > t.value)
    }

    /// Analyses one run's `[T, F]` values (physical units, the model's channel order), with the
    /// calibrated score where `score.calibration` asks for it and the bundle has the reference.
    ///
    /// An ensemble's analysis is the mean over its members ([`crate::bundle::Member`]): `s_sample`
    /// is the mean of the members' run scores, `s_f`, the evidence, the ratios, the
    /// reconstruction and the errors are member means, and the top channels are ranked by the
    /// mean evidence (the mean `s_f` uncalibrated). The latents are the first member's (each
    /// member has its own latent space).
    ///
    /// With `score.statistics_weight > 0` and the bundle's whole-run statistics, each member's
    /// run score is its sequence score times the run's statistics score to the member's power
    /// ([`Detector::statistics_powers`], [`crate::statistics`]) before the mean, and
    /// [`RunScore::statistics`] holds the statistics score. With `score.stuck_sensor`, each
    /// member's calibrated evidence includes the stuck-sensor evidence first.
    pub fn analyze_values(&self, values: &[f32]) -> Result<RunAnalysis, DetectorError> {
        let moments = RunMoments::of(values, self.channels().len());
        self.analyze_with(values, self.calibration, Some(&moments))
    }

    /// [`Detector::analyze_values`] with the paper's score: eq. 5 on raw `s_f`, without the
    /// whole-run statistics.
    pub fn analyze_raw(&self, values: &[f32]) -> Result<RunAnalysis, DetectorError> {
        self.analyze_with(values, Calibration::None, None)
    }

    /// The stuck-sensor evidence of the run with `moments` where `score.stuck_sensor` and a
    /// calibrated score ask for it and the bundle has the reference statistics.
    fn stuck_evidence(&self, calibration: Calibration, moments: Option<&RunMoments>) -> Option<Vec<f64>> {
        if !self.stuck_sensor || calibration == Calibration::None {
            return None;
        }
        self.bundle.header.statistics.as_ref()?.stuck_evidence(moments?)
    }

    /// Per ensemble member, the power `p` of the statistics score in its run score
    /// ([`crate::statistics`]): with `score.statistics_balance = "spread"`, `λ · b / d`, `b` the
    /// spread of `ln s_seq` over the member's reference runs and `d` that of `ln s_stat` over the
    /// train and knn runs; `λ` where either is unknown (a bundle written before the reference
    /// runs' statistics were stored, an uncalibrated member) or with `"fixed"`. Taken member by
    /// member, so an ensemble's score stays the mean of its members' scores.
    pub fn statistics_powers(&self) -> &[f64] {
        &self.statistics_power
    }

    fn balanced_powers(&self) -> Vec<f64> {
        let w = self.statistics_weight;
        let s = &self.config().score;
        let members = self.bundle.members();
        let d = match &self.bundle.header.statistics {
            Some(st) if w > 0.0 && s.statistics_balance == StatisticsBalance::Spread => st.score_spread(s.top_channels),
            _ => None,
        };
        members
            .iter()
            .map(|m| {
                let b = d.and(m.calibration).and_then(|r| r.score_spread(s.top_channels, self.calibration));
                balanced_power(w, b, d)
            })
            .collect()
    }

    /// Whether the run score includes the whole-run statistics: `score.statistics_weight > 0`
    /// and the bundle has them.
    pub fn uses_statistics(&self) -> bool {
        self.statistics_weight > 0.0 && self.bundle.header.statistics.is_some()
    }

    /// The statistics score of the run with `moments` and each channel's largest statistics
    /// evidence, where the run score includes them ([`Detector::uses_statistics`]).
    fn statistics_score(&self, moments: Option<&RunMoments>) -> Option<(f64, Vec<f64>)> {
        if !self.uses_statistics() {
            return None;
        }
        self.bundle.header.statistics.as_ref()?.score_and_channels(moments?, self.params.top_channels)
    }

    /// Member `i`'s (`m`'s) uncalibrated `score` made its run score: calibrated with
    /// `calibration` where the member has a reference, with the stuck-sensor evidence `stuck`,
    /// then combined with the statistics score `s_stat` at the member's power (module docs of
    /// [`crate::statistics`]), the top channels ranked by their share in both
    /// ([`crate::statistics::attribution`]). The one step that [`Detector::analyze_values`] and
    /// [`Detector::score_errors`] share before the members' mean.
    fn member_score(
        &self,
        i: usize,
        m: &Member<'_>,
        mut score: RunScore,
        calibration: Calibration,
        stuck: Option<&[f64]>,
        s_stat: Option<&(f64, Vec<f64>)>,
    ) -> RunScore {
        if let Some(r) = m.calibration {
            score = r.calibrate_with(score, self.params.top_channels, calibration);
            if let Some(u) = stuck {
                score = with_stuck_evidence(score, u, self.params.top_channels);
            }
        }
        if let Some((s, u)) = s_stat {
            let p = self.statistics_power[i];
            score.s_sample = combine(score.s_sample, *s, p);
            score.statistics = Some(*s);
            if let Some(z) = score.evidence.as_ref().filter(|z| z.len() == u.len()) {
                let key = attribution(z, u, p);
                score.top_channels = top_mean(&key, self.params.top_channels).1;
                score.attribution = Some(key);
            }
            score.channel_statistics = Some(u.clone());
        }
        score
    }

    fn analyze_with(
        &self,
        values: &[f32],
        calibration: Calibration,
        moments: Option<&RunMoments>,
    ) -> Result<RunAnalysis, DetectorError> {
        let x = self.bundle.header.scaler.transform(values)?;
        let stuck = self.stuck_evidence(calibration, moments);
        let s_stat = self.statistics_score(moments);
        let mut each = Vec::with_capacity(1 + self.bundle.more.len());
        for (i, m) in self.bundle.members().iter().enumerate() {
            let mut a = self.analyze_member(m, &x)?;
            a.score = self.member_score(i, m, a.score, calibration, stuck.as_deref(), s_stat.as_ref());
            each.push(a);
        }
        let mut a = mean_analysis(each, self.params.top_channels);
        self.bundle.header.scaler.inverse_in_place(&mut a.recon)?;
        Ok(a)
    }

    /// One member's uncalibrated analysis of scaled values `x` `[T, F]`; `recon` stays scaled.
    fn analyze_member(&self, m: &Member<'_>, x: &[f32]) -> Result<RunAnalysis, DetectorError> {
        let h = &self.bundle.header;
        let f = h.channels.len();
        let out = model_outputs(m.model, x, &h.config)?;
        let e_exp = self.expected_error(m, &out.mu)?;
        let score = score_run(&out.e_rec, e_exp.as_deref(), f, &self.params)?;
        Ok(RunAnalysis { first: out.first, score, recon: out.recon, e_rec: out.e_rec, mu: out.mu })
    }

    /// The expected errors `e_exp` `[n, F]` of ensemble member `m`'s `n` scored steps with
    /// latent means `mu` `[n, L]`, as [`Detector::analyze_raw`] computes them (`None` when
    /// `score.expected_error = "none"`). Each step's value depends on its own latent only, so
    /// steps may be passed in any batches: the incremental scorer of [`crate::watch`] does.
    pub fn expected_error_of(&self, m: &Member<'_>, mu: &[f32]) -> Result<Option<Vec<f32>>, DetectorError> {
        Ok(self.expected_error(m, mu)?)
    }

    fn expected_error(&self, m: &Member<'_>, mu: &[f32]) -> Result<Option<Vec<f32>>, crate::knn::KnnError> {
        let h = &self.bundle.header;
        let n = mu.len() / h.model.latent.max(1);
        let p = &self.params;
        Ok(match p.expected_error {
            ExpectedError::Knn => {
                Some(m.reference.expected_error_floored(mu, p.k, h.config.train.threads, p.relative_error_floor)?)
            }
            ExpectedError::Channel => Some(m.reference.channel_mean_error(n)),
            ExpectedError::None => None,
        })
    }

    /// The run score of every member's scored steps' squared errors `e_rec[m]` `[n, F]` and
    /// expected errors `e_exp[m]` (from [`Detector::expected_error_of`]), calibrated and averaged
    /// over the members as [`Detector::analyze_values`] does: the reduction over time, channels
    /// and members alone, without the model. `moments` are the run's raw values' moments for the
    /// whole-run statistics (`None`: the sequence score alone).
    pub fn score_errors(
        &self,
        e_rec: &[&[f32]],
        e_exp: &[Option<&[f32]>],
        moments: Option<&RunMoments>,
    ) -> Result<RunScore, DetectorError> {
        let members = self.bundle.members();
        if e_rec.len() != members.len() || e_exp.len() != members.len() {
            return Err(DetectorError::Invalid(format!(
                "errors of {} members given, the model has {}",
                e_rec.len(),
                members.len()
            )));
        }
        let stuck = self.stuck_evidence(self.calibration, moments);
        let s_stat = self.statistics_score(moments);
        let mut scores = Vec::with_capacity(members.len());
        for (i, ((m, rec), exp)) in members.iter().zip(e_rec).zip(e_exp).enumerate() {
            let score = score_run(rec, *exp, self.channels().len(), &self.params)?;
            scores.push(self.member_score(i, m, score, self.calibration, stuck.as_deref(), s_stat.as_ref()));
        }
        Ok(mean_score(scores, self.params.top_channels))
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
            let a = self.analyze_values(&ds.runs[i].values).map_err(|err| in_run(ds, i, err))?;
            out.push(ScoredRun::of_entry(e, a.score.s_sample));
            progress(k + 1, idx.len());
        }
        Ok(out)
    }

    /// Scores `ds`'s val and test runs and evaluates them at the model's threshold; with
    /// `rechoose_threshold` (after [`Detector::set_score_overrides`]) the calibration is rebuilt
    /// from `ds`'s reference runs (so `ds` must hold its knn and train splits) and the threshold
    /// chosen again on val by the configured rule. Returns the evaluation and notes on fallbacks taken.
    pub fn evaluate(
        &mut self,
        ds: &Dataset,
        rechoose_threshold: bool,
        progress: &dyn Fn(usize, usize),
    ) -> Result<(Evaluation, Vec<String>), DetectorError> {
        let mut notes = Vec::new();
        if rechoose_threshold && (self.calibration != Calibration::None || self.statistics_weight > 0.0) {
            notes.extend(self.calibrate(ds)?);
        }
        let runs = self.score_dataset(ds, &[Split::Val, Split::Test], progress)?;
        if rechoose_threshold {
            let val: Vec<ScoredRun> = runs.iter().filter(|r| r.split == Split::Val).cloned().collect();
            let (s, l) = labelled(&val);
            let (t, note) =
                choose_on_val(&self.config().score.threshold, self.config().score.threshold_midpoint, &s, &l);
            notes.extend(note);
            notes.push("[score] changed: threshold re-chosen on val".into());
            self.set_threshold(t);
        }
        let thr = self.threshold().map(|t| t.value);
        let mut eval = evaluate_scores(runs, thr);
        if self.uses_statistics() {
            eval.statistics_powers = self.statistics_power.clone();
        }
        Ok((eval, notes))
    }

    /// Rebuilds the calibration ([`crate::calibration`]) of every member from `ds`'s reference
    /// runs: the `knn` split and the training runs the member held out for early stopping (the
    /// same runs its training held out: same seed, fraction and window). Returns a note when there
    /// are none (scores then stay uncalibrated). Also rebuilds the whole-run statistics
    /// ([`crate::statistics`]) from the `train` and `knn` runs.
    pub fn calibrate(&mut self, ds: &Dataset) -> Result<Option<String>, DetectorError> {
        let f = self.channels().len();
        let mut stat_idx = ds.indices(Split::Train);
        stat_idx.extend(ds.indices(Split::Knn));
        let moments: Vec<RunMoments> = stat_idx.iter().map(|&i| RunMoments::of(&ds.runs[i].values, f)).collect();
        self.bundle.header.statistics = StatisticsReference::fit(&moments, self.config().score.statistics_spread);
        // A reference run whose own steps are in the KNN reference set (every knn run; the
        // hold-out runs too where the set was built from the training runs) is scored without
        // them, as a new run would be: with them, each of its steps finds itself as nearest
        // neighbour, its expected error contains its own error and its `s_f` comes out far
        // below a new normal run's (paper preset, W = 20: knn runs 2.3-3.5, training runs
        // 2.5-11), which pulls the channel centres `m_f` down.
        let own = own_reference_steps(ds, self.config());
        let mut built = Vec::new();
        for m in self.bundle.members() {
            let mut idx = ds.indices(Split::Knn);
            idx.extend(holdout_runs(ds, self.config(), m.seed));
            let mut names = Vec::with_capacity(idx.len());
            let mut rows = Vec::with_capacity(idx.len());
            let mut low = Vec::with_capacity(idx.len());
            // The ranges index the set only if it is the one these runs built (same data set).
            let own = own.as_ref().filter(|o| o.total == m.reference.len());
            for &i in &idx {
                let x = self.bundle.header.scaler.transform(&ds.runs[i].values)?;
                let loo = own.and_then(|o| o.ranges.get(&i)).and_then(|r| m.reference.without(r.clone()));
                let member = Member { reference: loo.as_ref().unwrap_or(m.reference), ..m };
                let a = self.analyze_member(&member, &x).map_err(|err| in_run(ds, i, err))?;
                names.push(ds.entries[i].name());
                rows.push(a.score.s_f);
                low.push(a.score.s_low);
            }
            built.push(ReferenceScores::new(names, &rows, &low));
        }
        let mut built = built.into_iter();
        self.bundle.header.calibration = built.next().flatten();
        for (m, c) in self.bundle.header.members.iter_mut().zip(built) {
            m.calibration = c;
        }
        self.statistics_power = self.balanced_powers();
        Ok(self.bundle.header.calibration.is_none().then(|| {
            "no knn runs and no hold-out training runs: the score is not calibrated (score.calibration has no effect)"
                .to_string()
        }))
    }

    /// Fits a detector on a dataset with `config` (see the module docs for each stage). The sink
    /// hears every phase, epoch and batch; when it stops training, the best weights so far are
    /// kept and the detector is completed from them (reference set, threshold).
    pub fn fit(ds: &Dataset, config: &Checked, sink: &dyn Sink) -> Result<(Detector, FitReport), DetectorError> {
        Detector::fit_from(ds, config, None, sink)
    }

    /// The `ft` strategy (paper section 5) without repeating its pre-training: fine-tunes each
    /// member of `pretrained`, a detector trained with `train.strategy = "pt"`, on the `train`
    /// split, then completes the detector as [`Detector::fit`] does. `ft`'s pre-training phase
    /// is exactly what `pt` trains (the same runs, options and seed), so on the data set and
    /// configuration `pretrained` was trained with (and the same thread count) the result is the
    /// model `fit` with `ft` trains, bit for bit, in the time of the fine-tuning alone.
    ///
    /// `config` must ask for `ft` and agree with `pretrained`'s configuration on every `[model]`
    /// key (but `model.precision`, which is inference only) and every `[train]` key (but
    /// `train.strategy` and `train.threads`); the error lists the keys that differ. The channels
    /// must be `pretrained`'s, in its order, and the model keeps `pretrained`'s scaler, the units
    /// it was pre-trained in. A `pretrained` that was interrupted, or pre-trained on another
    /// data set (allowed: a fleet's unlabelled runs, one robot's normal runs), is noted.
    /// `provenance.training_seconds` counts the pre-training too.
    pub fn fit_finetuned(
        ds: &Dataset,
        config: &Checked,
        pretrained: &Detector,
        sink: &dyn Sink,
    ) -> Result<(Detector, FitReport), DetectorError> {
        Detector::fit_from(ds, config, Some(pretrained), sink)
    }

    /// [`Detector::fit`] from fresh models, or [`Detector::fit_finetuned`] from `pretrained`'s.
    fn fit_from(
        ds: &Dataset,
        config: &Checked,
        pretrained: Option<&Detector>,
        sink: &dyn Sink,
    ) -> Result<(Detector, FitReport), DetectorError> {
        let t_start = Instant::now();
        let mut notes = Vec::new();
        let mut note = |m: String| {
            let _ = sink.event(&Event::Note(&m));
            notes.push(m);
        };
        // The phases still to train: all of the strategy's, or ft's fine-tuning alone (its
        // pre-training is `pretrained`'s, so its split need not be in `ds`).
        let todo = match pretrained {
            None => phases(config.train.strategy),
            Some(p) => {
                for m in check_pretrained(ds, config, p)? {
                    note(m);
                }
                &phases(Strategy::Ft)[1..]
            }
        };
        for (_, s) in todo {
            need(ds, *s, &format!("train.strategy = \"{}\"", config.train.strategy))?;
        }
        if rehearses(config.model.mode, &config.train) && !ds.has_split(Split::Pretrain) {
            note("no pretrain split: fine-tuning rehearses nothing (train.finetune_rehearsal)".to_string());
        }
        if let Some(min) = config.read_options().min_len {
            ds.check_min_len(min)?;
        }
        let scaler = match pretrained {
            None => {
                if config.train.scaler == ScalerFit::Pretrain && !ds.has_split(Split::Pretrain) {
                    note("no pretrain split: the ps scaler is fit on train + knn".to_string());
                }
                Detector::fit_scaler(ds, config)?
            }
            Some(p) => p.bundle.header.scaler.clone(),
        };
        let scaled: Vec<Vec<f32>> = ds.runs.iter().map(|r| scaler.transform(&r.values)).collect::<Result<_, _>>()?;
        let total = config.model.ensemble;
        let mut trained = Vec::with_capacity(total);
        let mut stopped = None;
        for index in 0..total {
            let seed = member_seed(config, index);
            if total > 1
                && let ControlFlow::Break(stop) = sink.event(&Event::Member { index, total, seed })
            {
                stopped = Some(stop);
            } else {
                let mut topts = config.train_options();
                topts.seed = seed;
                let (start, done) = match pretrained {
                    None => (GruVae::new(config.model_shape(ds.channels.len()), seed)?, Vec::new()),
                    Some(p) => {
                        let m = p.bundle.members()[index];
                        (m.model.clone(), m.phases.to_vec())
                    }
                };
                let (model, history, stop) = train_member(ds, &scaled, start, done, todo, &topts, &config.train, sink)?;
                trained.push((model, history));
                stopped = stop;
            }
            match stopped {
                Some(Stop::Interrupted) => {
                    let kept = if total > 1 {
                        format!(" and {} of {total} ensemble members", trained.len())
                    } else {
                        String::new()
                    };
                    note(format!("training interrupted: the best weights so far{kept} are kept"));
                    break;
                }
                Some(Stop::Pruned) => break,
                None => {}
            }
        }
        if trained.is_empty() {
            // Stopped before the first epoch: the untrained first member, so that the
            // detector is complete (and the stop recorded).
            trained.push((GruVae::new(config.model_shape(ds.channels.len()), config.train.seed)?, Vec::new()));
        }
        let (models, mut histories): (Vec<GruVae>, Vec<Vec<TrainingPhase>>) = trained.into_iter().unzip();
        let topts = config.train_options();
        let (mut det, val, more) = Detector::assemble(ds, config, scaler, models, sink)?;
        notes.extend(more);
        let h = &mut det.bundle.header;
        for (m, hist) in h.members.iter_mut().zip(histories.drain(1..)) {
            m.phases = hist;
        }
        h.phases = histories.pop().unwrap_or_default();
        h.provenance.interrupted = stopped == Some(Stop::Interrupted);
        h.provenance.threads = topts.threads;
        h.provenance.training_seconds =
            t_start.elapsed().as_secs_f64() + pretrained.map_or(0.0, |p| p.bundle.header.provenance.training_seconds);
        h.provenance.trained_at_unix =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        let val_auroc = auroc_of(&val);
        Ok((det, FitReport { notes, val, val_auroc, stopped }))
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

    /// Turns trained models (the ensemble's members, seeds [`member_seed`] in order; one model
    /// without an ensemble) into a detector: builds each member's KNN reference set, then the
    /// detector (complete: no placeholder), calibrates it and chooses the threshold on val.
    /// Returns the detector, the val runs' scores and notes on fallbacks taken. Also used per
    /// epoch by the tuner's pruner, to judge a model mid-training. Stops asked by the sink here
    /// are ignored: a detector is only useful complete.
    pub fn assemble(
        ds: &Dataset,
        config: &Checked,
        scaler: StandardScaler,
        models: Vec<GruVae>,
        sink: &dyn Sink,
    ) -> Result<(Detector, Vec<ScoredRun>, Vec<String>), DetectorError> {
        let mut notes = Vec::new();
        let mut note = |m: String| {
            let _ = sink.event(&Event::Note(&m));
            notes.push(m);
        };
        let f = ds.channels.len();
        let ref_split = reference_split(ds);
        if ref_split == Split::Train {
            note("the dataset has no `knn` split: the KNN reference set is built from the training runs (optimistic expected errors)".into());
        }
        let ref_idx = ds.indices(ref_split);
        let scaled: Vec<Vec<f32>> =
            ref_idx.iter().map(|&i| scaler.transform(&ds.runs[i].values)).collect::<Result<_, _>>()?;
        let mut members = Vec::with_capacity(models.len());
        for model in models {
            let _ = sink.event(&Event::Phase { phase: Phase::Reference, runs: ref_idx.len() });
            let (mut lat, mut err) = (Vec::new(), Vec::new());
            for (k, x) in scaled.iter().enumerate() {
                let out = model_outputs(&model, x, config)?;
                lat.extend_from_slice(&out.mu);
                err.extend_from_slice(&out.e_rec);
                let _ = sink.event(&Event::RunDone { done: k + 1, total: ref_idx.len() });
            }
            let reference = KnnReference::new(lat, err, model.config.latent, f)?;
            members.push(MemberTensors { model, reference });
        }
        let mut members = members.into_iter();
        let MemberTensors { model, reference } =
            members.next().ok_or_else(|| DetectorError::Invalid("an ensemble needs at least one model".into()))?;
        let more: Vec<MemberTensors> = members.collect();
        let shape = model.config;
        let mut det = Detector::from_bundle(Bundle {
            header: BundleHeader {
                config: (**config).clone(),
                model: shape,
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
                    inference_arithmetic: Some(config.model.precision.resolve()),
                },
                channel_info: ds.channel_info.clone(),
                calibration: None,
                statistics: None,
                members: (1..=more.len())
                    .map(|i| MemberHeader { seed: member_seed(config, i), phases: Vec::new(), calibration: None })
                    .collect(),
            },
            model,
            reference,
            more,
        })?;
        if let Some(n) = det.calibrate(ds)? {
            note(n);
        }
        let mut val = Vec::new();
        if ds.has_split(Split::Val) {
            let _ = sink.event(&Event::Phase { phase: Phase::Threshold, runs: ds.indices(Split::Val).len() });
            val = det.score_dataset(ds, &[Split::Val], &|done, total| {
                let _ = sink.event(&Event::RunDone { done, total });
            })?;
            let (s, l) = labelled(&val);
            let (t, n) = choose_on_val(&config.score.threshold, config.score.threshold_midpoint, &s, &l);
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

/// Trains one member through the phases `todo` from `model` (fresh, seeded with `topts.seed`, or
/// pre-trained), after the phases `history` already holds: the model, every phase's history, and
/// why the sink stopped it, if it did.
fn train_member(
    ds: &Dataset,
    scaled: &[Vec<f32>],
    mut model: GruVae,
    mut history: Vec<TrainingPhase>,
    todo: &[(Phase, Split)],
    topts: &train::TrainOptions,
    section: &TrainSection,
    sink: &dyn Sink,
) -> Result<(GruVae, Vec<TrainingPhase>, Option<Stop>), DetectorError> {
    for (phase, split) in todo {
        let runs: Vec<&[f32]> = ds.indices(*split).into_iter().map(|i| scaled[i].as_slice()).collect();
        if let ControlFlow::Break(stop) = sink.event(&Event::Phase { phase: *phase, runs: runs.len() }) {
            return Ok((model, history, Some(stop)));
        }
        // The stateless fine-tuning phase rehearses the pretrain runs where
        // `train.finetune_rehearsal` asks and the data set has them.
        let rehearsed: Vec<&[f32]> = if *phase == Phase::Finetune && rehearses(topts.mode, section) {
            ds.indices(Split::Pretrain).into_iter().map(|i| scaled[i].as_slice()).collect()
        } else {
            Vec::new()
        };
        let rehearsal =
            (!rehearsed.is_empty()).then_some(train::Rehearsal { runs: &rehearsed, share: section.finetune_rehearsal });
        let out = train::train_rehearsing(model, &runs, rehearsal, &phase_options(*phase, topts, section), sink)?;
        model = out.model;
        history.push(TrainingPhase {
            name: phase.to_string(),
            history: out.history,
            best_epoch: out.best_epoch,
            stopped_early: out.stopped_early,
        });
        if out.stopped.is_some() {
            return Ok((model, history, out.stopped));
        }
    }
    Ok((model, history, None))
}

/// Whether fine-tuning rehearses the pretrain runs (`train.finetune_rehearsal`): stateless
/// fine-tuning alone, as stateful training takes whole runs, not windows.
fn rehearses(mode: Mode, train: &TrainSection) -> bool {
    train.strategy == Strategy::Ft && mode == Mode::Stateless && train.finetune_rehearsal > 0.0
}

/// The training options of one phase: `topts`, with `train.finetune_lr` and
/// `train.finetune_max_epochs` in the fine-tuning phase where they are set (> 0).
fn phase_options(phase: Phase, topts: &train::TrainOptions, section: &TrainSection) -> train::TrainOptions {
    let mut o = topts.clone();
    if phase == Phase::Finetune {
        if section.finetune_lr > 0.0 {
            o.lr = section.finetune_lr;
        }
        if section.finetune_max_epochs > 0 {
            o.max_epochs = section.finetune_max_epochs;
        }
    }
    o
}

/// Whether `pretrained` can start `config`'s fine-tuning on `ds` ([`Detector::fit_finetuned`]):
/// an error naming what does not fit, else the notes to give.
fn check_pretrained(ds: &Dataset, config: &Checked, pretrained: &Detector) -> Result<Vec<String>, DetectorError> {
    let theirs = pretrained.config();
    let h = &pretrained.bundle.header;
    if config.train.strategy != Strategy::Ft {
        return Err(DetectorError::Invalid(format!(
            "fine-tuning a pre-trained model needs train.strategy = \"ft\", the configuration has \"{}\"",
            config.train.strategy
        )));
    }
    if theirs.train.strategy != Strategy::Pt {
        return Err(DetectorError::Invalid(format!(
            "the pre-trained model was trained with train.strategy = \"{}\", not \"pt\": only a pre-training is fine-tuned",
            theirs.train.strategy
        )));
    }
    let differ = config.differing_keys(
        theirs,
        &["model", "train"],
        &[
            "model.precision",
            "train.strategy",
            "train.threads",
            "train.finetune_lr",
            "train.finetune_max_epochs",
            "train.finetune_rehearsal",
        ],
    );
    if !differ.is_empty() {
        return Err(DetectorError::Invalid(format!(
            "the configuration differs from the pre-trained model's (this / pre-trained): {}",
            differ.join(", ")
        )));
    }
    if h.channels != ds.channels {
        return Err(DetectorError::Invalid(format!(
            "the data set's {} channels are not the pre-trained model's {} in its order (first difference: {})",
            ds.channels.len(),
            h.channels.len(),
            h.channels
                .iter()
                .zip(&ds.channels)
                .find(|(a, b)| a != b)
                .map(|(a, b)| format!("`{b}` where the model has `{a}`"))
                .unwrap_or_else(|| "one list is longer".into())
        )));
    }
    let have = pretrained.bundle.members().len();
    if have != config.model.ensemble {
        return Err(DetectorError::Invalid(format!(
            "the pre-trained model holds {have} of its {} ensemble members (its training was interrupted): pre-train it again",
            config.model.ensemble
        )));
    }
    let mut notes = Vec::new();
    if h.provenance.interrupted {
        notes.push("the pre-trained model's training was interrupted: fine-tuning its best weights so far".into());
    }
    if h.provenance.manifest_sha256 != sha256_hex(&ds.manifest.raw) {
        notes.push(format!(
            "the model was pre-trained on another data set ({}); its scaler is kept",
            h.provenance.dataset
        ));
    }
    Ok(notes)
}

/// The split whose runs' steps make the KNN reference set: `knn`, or `train` where the data set
/// has no `knn` split.
fn reference_split(ds: &Dataset) -> Split {
    if ds.has_split(Split::Knn) { Split::Knn } else { Split::Train }
}

/// Which steps of the KNN reference set each of its runs contributed.
struct OwnSteps {
    /// Run index in the data set → its range of reference points.
    ranges: std::collections::HashMap<usize, std::ops::Range<usize>>,
    /// Points in the set these runs build.
    total: usize,
}

/// The reference points of each run of [`reference_split`], in the order
/// [`Detector::assemble`] adds them: a run of `T` rows gives `T - W + 1` scored steps in the
/// stateless mode (every window's last step), `T` in the stateful one. `None` where a run is
/// shorter than the window (the set could not have been built from it).
fn own_reference_steps(ds: &Dataset, config: &Config) -> Option<OwnSteps> {
    let mut ranges = std::collections::HashMap::new();
    let mut total = 0;
    for i in ds.indices(reference_split(ds)) {
        let t = ds.runs[i].len();
        let n = match config.model.mode {
            Mode::Stateless => t.checked_sub(config.model.window)? + 1,
            Mode::Stateful => t,
        };
        ranges.insert(i, total..total + n);
        total += n;
    }
    Some(OwnSteps { ranges, total })
}

/// The `train` runs that training with `seed` holds out for early stopping
/// ([`train::holdout_split`] over the runs at least one window long, in manifest order), as
/// dataset indices.
pub fn holdout_runs(ds: &Dataset, config: &Config, seed: u64) -> Vec<usize> {
    let usable: Vec<usize> =
        ds.indices(Split::Train).into_iter().filter(|&i| ds.runs[i].len() >= config.model.window).collect();
    let (_, hold) = train::holdout_split(usable.len(), config.train.holdout_fraction, seed);
    hold.into_iter().map(|k| usable[k]).collect()
}

/// The training seed of ensemble member `index` (0-based): `train.seed + index`, so member 0 is
/// the model `model.ensemble = 1` trains.
pub fn member_seed(config: &Config, index: usize) -> u64 {
    config.train.seed.wrapping_add(index as u64)
}

/// The member-wise mean of analyses of one run (see [`Detector::analyze_values`]).
fn mean_analysis(mut each: Vec<RunAnalysis>, top_channels: usize) -> RunAnalysis {
    if each.len() == 1 {
        return each.pop().expect("one analysis");
    }
    let k = each.len() as f32;
    let mut recon = vec![0f32; each[0].recon.len()];
    let mut e_rec = vec![0f32; each[0].e_rec.len()];
    for a in &each {
        recon.iter_mut().zip(&a.recon).for_each(|(x, y)| *x += y);
        e_rec.iter_mut().zip(&a.e_rec).for_each(|(x, y)| *x += y);
    }
    recon.iter_mut().chain(e_rec.iter_mut()).for_each(|x| *x /= k);
    let first = each[0].first;
    let mu = std::mem::take(&mut each[0].mu);
    let score = mean_score(each.into_iter().map(|a| a.score).collect(), top_channels);
    RunAnalysis { first, score, recon, e_rec, mu }
}

/// The member-wise mean of one run's scores: `s_sample`, `s_f`, `s_low`, the evidence, the
/// attribution and the ratios averaged (the channels' statistics evidence is the same in every
/// member); the top channels ranked by the mean's [`RunScore::ranking`].
fn mean_score(mut each: Vec<RunScore>, top_channels: usize) -> RunScore {
    let n = each.len();
    if n == 1 {
        return each.pop().expect("one score");
    }
    let mut first = each.remove(0);
    let add = |acc: &mut [f64], v: &[f64]| acc.iter_mut().zip(v).for_each(|(a, b)| *a += b);
    for a in &each {
        first.s_sample += a.s_sample;
        add(&mut first.s_f, &a.s_f);
        add(&mut first.s_low, &a.s_low);
        if let (Some(acc), Some(v)) = (first.evidence.as_mut(), a.evidence.as_ref()) {
            add(acc, v);
        }
        if let (Some(acc), Some(v)) = (first.attribution.as_mut(), a.attribution.as_ref()) {
            add(acc, v);
        }
        first.ratio.iter_mut().zip(&a.ratio).for_each(|(x, y)| *x += y);
    }
    let (k64, k32) = (n as f64, n as f32);
    first.s_sample /= k64;
    for v in [&mut first.s_f, &mut first.s_low] {
        v.iter_mut().for_each(|x| *x /= k64);
    }
    for z in [first.evidence.as_mut(), first.attribution.as_mut()].into_iter().flatten() {
        z.iter_mut().for_each(|v| *v /= k64);
    }
    first.ratio.iter_mut().for_each(|x| *x /= k32);
    first.top_channels = top_mean(first.ranking(), top_channels).1;
    first
}

/// `err` with the run file of dataset entry `i` named, where the error does not name it.
fn in_run(ds: &Dataset, i: usize, err: DetectorError) -> DetectorError {
    match err {
        DetectorError::Invalid(m) => {
            DetectorError::Invalid(format!("{}: {m}", ds.manifest.run_path(&ds.entries[i]).display()))
        }
        other => other,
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
