//! Input types of the reports. They are plain data, filled by the detector and the trainer (or
//! read back from JSON), so that the report module depends on no model code and can be tested
//! on synthetic inputs alone.

use serde::{Deserialize, Serialize};

use crate::metrics::{BinaryMetrics, Confusion, RocPoint, auroc, roc_curve};

/// The feature-specific anomaly score `s_f` of one channel of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelScore {
    /// Channel (feature) name as in the run's data, e.g. `steering_angle`.
    pub name: String,
    /// The part of the robot the channel belongs to (e.g. `steering`, `battery`), so that an
    /// engineer sees at a glance which subsystem to inspect.
    pub subsystem: String,
    /// Mean error ratio over the channel's worst time steps (the fraction
    /// [`ScoreSettings::top_time_fraction`]).
    pub score: f64,
    /// The channel's calibrated evidence `z_f = |ln s_f - m_f|` when the score is calibrated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evidence: Option<f64>,
    /// The channel's largest whole-run statistics evidence `u_f` when the run score includes
    /// the statistics ([`ScoreSettings::statistics`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub statistics: Option<f64>,
}

/// One channel of a run over time, as the detector saw it.
///
/// All four vectors are per time step and have the same length `[T]`; `ratio` may instead be
/// empty when no per-step ratio is available.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelTrace {
    pub name: String,
    /// Physical unit of `signal` and `recon`, e.g. `deg`; `None` for unitless channels.
    pub unit: Option<String>,
    /// The channel's feature score `s_f`, shown in the legend (as in the paper's Fig. 3).
    pub s_f: f64,
    /// `[T]` time of each step in seconds from the start of the run.
    pub time_s: Vec<f64>,
    /// `[T]` the measured signal, in physical units (already un-scaled).
    pub signal: Vec<f32>,
    /// `[T]` the GRU-VAE reconstruction, in the same physical units.
    pub recon: Vec<f32>,
    /// `[T]` error ratio `r_t = e_rec / e_exp`; NaN where a step has no score (e.g. the first
    /// `W-1` steps in stateless mode). Empty when not available.
    pub ratio: Vec<f32>,
}

/// Everything `checkup score` shows about one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    /// Run name (file stem or manifest name).
    pub run: String,
    /// Model name or path the run was scored with.
    pub model: String,
    /// The verdict, `s_sample > threshold`, as the detector decided it.
    pub anomalous: bool,
    /// Sample score: mean of the [`ScoreSettings::top_channels`] highest `s_f`.
    pub s_sample: f64,
    pub threshold: f64,
    /// All channels' scores, in data order.
    pub channels: Vec<ChannelScore>,
    /// Indices into `channels` of the channels that enter `s_sample`, highest first.
    pub top: Vec<usize>,
    /// Channels drawn over time, in the order they are shown (normally the `top` channels).
    pub traces: Vec<ChannelTrace>,
    /// The settings the scores were computed with; the page explains the score with them.
    #[serde(default)]
    pub scoring: ScoreSettings,
    /// The run's motion (Fig. 2), when its data has the channels for it.
    #[serde(default)]
    pub trajectory: Option<TrajectoryPlot>,
}

/// Where the expected error `e_exp`, the denominator of the error ratio, came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExpectedErrorSource {
    /// The KNN over the latents of similar normal runs (the paper's method).
    Knn,
    /// Each channel's mean error on the normal reference runs, the same at every step.
    Channel,
    /// None: `e_exp = 1`, so `r` is the raw squared error in standardised units.
    None,
}

/// The `[score]` settings a run was scored with, as far as the report explains them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ScoreSettings {
    /// Fraction of time steps, the highest ratios, averaged into each `s_f`
    /// (`score.top_time_fraction`).
    pub top_time_fraction: f64,
    /// Number of the highest `s_f` averaged into `s_sample` (`score.top_channels`).
    pub top_channels: usize,
    /// `score.expected_error`.
    pub expected_error: ExpectedErrorSource,
    /// `score.calibration = "reference"` with the model's reference scores: `s_sample` and the
    /// top channels come from `z_f = |ln s_f - m_f|`, not from `s_f` itself.
    pub calibrated: bool,
    /// The run score includes the whole-run statistics ([`crate::statistics`]): it is the
    /// calibrated score times `s_stat^p`, and the top channels are ranked by their share in both.
    pub statistics: bool,
}

impl Default for ScoreSettings {
    /// The configuration's defaults (the paper's 50 % and 3, without the KNN).
    fn default() -> Self {
        ScoreSettings {
            top_time_fraction: 0.5,
            top_channels: 3,
            expected_error: ExpectedErrorSource::None,
            calibrated: false,
            statistics: false,
        }
    }
}

impl ScoreSettings {
    /// `top_time_fraction` as people read it: `50 %`, `12.5 %`.
    pub fn time_percent(&self) -> String {
        let p = format!("{:.1}", self.top_time_fraction * 100.0);
        format!("{} %", p.strip_suffix(".0").unwrap_or(&p))
    }

    /// The steps each `s_f` averages, for prose: `its 50 % worst time steps`.
    pub(crate) fn steps_phrase(&self) -> String {
        if self.top_time_fraction >= 1.0 {
            "all its time steps".to_string()
        } else {
            format!("its {} worst time steps", self.time_percent())
        }
    }

    /// What `s_sample` averages over `n_channels` channels, for prose: `the mean of the top 3
    /// s_f` (of all of them when there are fewer channels than `top_channels`).
    pub(crate) fn sample_phrase(&self, n_channels: usize) -> String {
        match (self.top_channels, n_channels) {
            (k, 1) if k > 1 => "the s_f of the only channel".to_string(),
            (k, n) if n > 0 && k > n => format!("the mean of all {n} s_f"),
            (1, _) => "the highest s_f".to_string(),
            (k, _) => format!("the mean of the top {k} s_f"),
        }
    }
}

/// One run's score in an evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoredRun {
    pub name: String,
    /// Manifest group (runs recorded under similar conditions); one row of the distribution
    /// plot per group, `None` runs share a row.
    pub group: Option<String>,
    /// Label: `Some(true)` anomalous, `Some(false)` normal, `None` unlabelled.
    pub anomalous: Option<bool>,
    /// `s_sample` of the run.
    pub score: f64,
}

/// The row of runs without a group in the evaluation report's plot and table.
pub const NO_GROUP: &str = "(no group)";

/// One row of a report's metrics table, already formatted so that counts and rates each read
/// naturally.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricRow {
    pub name: String,
    pub value: String,
}

impl MetricRow {
    pub fn new(name: impl Into<String>, value: impl Into<String>) -> Self {
        MetricRow { name: name.into(), value: value.into() }
    }

    /// The rows of the paper's Table 3 (AUROC, F1, TPR, FPR) plus precision, the threshold and
    /// the confusion counts.
    pub fn from_binary_metrics(m: &BinaryMetrics) -> Vec<MetricRow> {
        let rate = |v: f64| format!("{v:.3}");
        vec![
            MetricRow::new("AUROC", m.auroc.map_or_else(|| "n/a".into(), rate)),
            MetricRow::new("F1", rate(m.f1)),
            MetricRow::new("TPR", rate(m.tpr)),
            MetricRow::new("FPR", rate(m.fpr)),
            MetricRow::new("precision", rate(m.precision)),
            MetricRow::new("threshold", format!("{:.4}", m.threshold)),
            MetricRow::new("runs", m.n.to_string()),
            MetricRow::new(
                "TP / FP / TN / FN",
                format!("{} / {} / {} / {}", m.confusion.tp, m.confusion.fp, m.confusion.tn, m.confusion.fn_),
            ),
        ]
    }
}

/// Detection and false alarms of one group of runs, a row of the evaluation report's group table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupRow {
    /// The group: a value of the column the report groups by.
    pub name: String,
    /// Labelled runs of the group.
    pub runs: usize,
    pub anomalous: usize,
    /// Anomalous runs scored above the threshold.
    pub detected: usize,
    /// Normal runs scored above the threshold.
    pub false_alarms: usize,
}

/// The metrics of one robot instance's runs, a row of the evaluation report's instance table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstanceRow {
    pub instance: String,
    pub metrics: BinaryMetrics,
}

/// Everything `checkup evaluate` / `experiment` shows about one split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub title: String,
    /// Split name, e.g. `test`.
    pub split: String,
    /// Runs in manifest order (the order of the groups in the plot follows it).
    pub runs: Vec<ScoredRun>,
    pub threshold: f64,
    /// ROC of the labelled runs, as [`crate::metrics::roc_curve`] gives it; empty when undefined.
    pub roc: Vec<RocPoint>,
    pub auroc: Option<f64>,
    pub metrics: Vec<MetricRow>,
    /// The manifest column the runs' groups are values of (e.g. `group`, `weather`), for the
    /// page's headings; `None`: the groups come from elsewhere and are just "groups".
    #[serde(default)]
    pub group_by: Option<String>,
    /// Metrics per robot instance; empty: not shown (the data has no instance column).
    #[serde(default)]
    pub instance_table: Vec<InstanceRow>,
}

impl EvalReport {
    /// Builds the report from scored runs alone: ROC, AUROC and the metrics table are computed
    /// from the labelled runs with finite scores (unlabelled runs are drawn but not counted),
    /// so callers need not repeat that bookkeeping.
    pub fn from_runs(title: impl Into<String>, split: impl Into<String>, runs: Vec<ScoredRun>, threshold: f64) -> Self {
        let (scores, labels): (Vec<f64>, Vec<bool>) =
            runs.iter().filter(|r| r.score.is_finite()).filter_map(|r| r.anomalous.map(|l| (r.score, l))).unzip();
        let m = BinaryMetrics::compute(&scores, &labels, threshold);
        EvalReport {
            title: title.into(),
            split: split.into(),
            roc: roc_curve(&scores, &labels),
            auroc: auroc(&scores, &labels),
            metrics: MetricRow::from_binary_metrics(&m),
            runs,
            threshold,
            group_by: None,
            instance_table: Vec::new(),
        }
    }

    /// The group table of the report's runs at its threshold: one row per group, in the order
    /// of the plot's rows, counting the labelled runs with finite scores.
    pub fn group_rows(&self) -> Vec<GroupRow> {
        let mut rows: Vec<GroupRow> = Vec::new();
        for r in self.runs.iter().filter(|r| r.score.is_finite()) {
            let Some(a) = r.anomalous else { continue };
            let name = r.group.as_deref().unwrap_or(NO_GROUP);
            let i = match rows.iter().position(|g| g.name == name) {
                Some(i) => i,
                None => {
                    rows.push(GroupRow { name: name.to_string(), runs: 0, anomalous: 0, detected: 0, false_alarms: 0 });
                    rows.len() - 1
                }
            };
            let g = &mut rows[i];
            let flagged = r.score > self.threshold;
            g.runs += 1;
            if a {
                g.anomalous += 1;
                g.detected += usize::from(flagged);
            } else {
                g.false_alarms += usize::from(flagged);
            }
        }
        // As in the plot: runs without a group last.
        rows.sort_by_key(|g| g.name == NO_GROUP);
        rows
    }

    /// The operating point (FPR, TPR) of `threshold` on the labelled runs with finite scores;
    /// `None` when a class is missing.
    pub fn operating_point(&self) -> Option<(f64, f64)> {
        let (scores, labels): (Vec<f64>, Vec<bool>) =
            self.runs.iter().filter(|r| r.score.is_finite()).filter_map(|r| r.anomalous.map(|l| (r.score, l))).unzip();
        let c = Confusion::at_threshold(&scores, &labels, self.threshold);
        (c.tp + c.fn_ > 0 && c.fp + c.tn > 0).then(|| (c.fpr(), c.tpr()))
    }
}

/// Losses and timing of one training epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 1-based epoch number.
    pub epoch: usize,
    /// Mean reconstruction (MSE) term over the training windows.
    pub train_recon: f64,
    /// Mean KL term (unweighted) over the training windows.
    pub train_kl: f64,
    /// The optimised loss, `recon + beta * kl`.
    pub train_loss: f64,
    /// Loss on held-out normal runs, when the trainer keeps some back for early stopping.
    pub holdout_loss: Option<f64>,
    /// AUROC on the validation split, when the trainer evaluates it per epoch.
    pub val_auroc: Option<f64>,
    /// Wall-clock seconds of the epoch.
    pub seconds: f64,
}

/// The loss curves of one training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingCurve {
    pub epochs: Vec<EpochRecord>,
    /// Epoch number (as in [`EpochRecord::epoch`]) whose weights were kept.
    pub best_epoch: Option<usize>,
}

impl TrainingCurve {
    /// A curve whose best epoch is guessed as the lowest hold-out loss (or the lowest training
    /// loss without hold-out losses), for curves read back from `losses.csv`, which does not
    /// record the trainer's choice. NaN losses never win.
    pub fn from_epochs(epochs: Vec<EpochRecord>) -> Self {
        let has_holdout = epochs.iter().any(|e| e.holdout_loss.is_some());
        let key = |e: &EpochRecord| {
            if has_holdout { e.holdout_loss.unwrap_or(f64::NAN) } else { e.train_loss }
        };
        let best_epoch =
            epochs.iter().filter(|e| !key(e).is_nan()).min_by(|a, b| key(a).total_cmp(&key(b))).map(|e| e.epoch);
        TrainingCurve { epochs, best_epoch }
    }
}

// --- the fleet history page (`checkup history --report`) ---

/// One run of a robot on the history chart.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistoryPoint {
    /// Start of the run, Unix seconds (UTC).
    pub started_unix: f64,
    pub score: f64,
    /// Verdict at the threshold of the model it was scored with (`None`: no threshold).
    pub anomalous: Option<bool>,
    /// The robot was flagged rising on the history up to and including this run.
    pub flagged: bool,
}

/// A channel whose rise drives a robot's trend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Driver {
    pub channel: String,
    pub subsystem: String,
    /// Theil–Sen slope of its evidence per day.
    pub slope_per_day: f64,
    /// One-sided Mann–Kendall p-value.
    pub p_rising: f64,
}

/// One robot's section of the page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotHistory {
    pub robot: String,
    /// `anomalous`, `rising`, `stable` or `too few runs`.
    pub status: String,
    /// Oldest first.
    pub points: Vec<HistoryPoint>,
    /// The threshold of the newest run's model.
    pub threshold: Option<f64>,
    /// The trend line over the recent runs: `(start_unix, score)` to `(end_unix, score)`.
    pub trend_line: Option<((f64, f64), (f64, f64))>,
    /// A sentence on the trend (slope, p-value, window).
    pub trend_text: String,
    pub drivers: Vec<Driver>,
}

/// Everything on the history page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistoryReport {
    /// The history file, as named to the command.
    pub source: String,
    /// How "rising" is decided, in words.
    pub method: String,
    pub robots: Vec<RobotHistory>,
}

// --- several models on one run (`checkup compare`, the paper's Fig. 3) ---

/// One model's view of the compared channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelTrace {
    /// Model name (file stem of its bundle, e.g. `stl_ps_ft`).
    pub model: String,
    /// `[T]` the model's reconstruction of the channel in physical units; NaN where it has none
    /// (e.g. the first `W-1` steps of a stateless model).
    pub recon: Vec<f32>,
    /// `[T]` per-step error ratio of the channel; NaN where a step has no score.
    pub ratio: Vec<f32>,
    /// The channel's feature score `s_f` under this model.
    pub s_f: f64,
    /// 1-based rank of the channel among the model's channels by `s_f` (1 = highest).
    pub rank: usize,
    /// The model's sample score of the run, its threshold (NaN: none) and verdict.
    pub s_sample: f64,
    pub threshold: f64,
    pub anomalous: Option<bool>,
}

/// Several models' reconstructions of one channel of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompareReport {
    /// Run name (its file).
    pub run: String,
    /// What the run is, when known (e.g. `normal test run`, `steering defect, severity 1.6`).
    pub about: Option<String>,
    pub channel: String,
    pub unit: Option<String>,
    /// Why this channel is shown (chosen by the user, or the one whose `s_f` differs most).
    pub why_channel: String,
    /// `[T]` time of each step in seconds.
    pub time_s: Vec<f64>,
    /// `[T]` the measured signal in physical units.
    pub signal: Vec<f32>,
    /// One entry per model, in the order given; each trace `[T]` like `time_s`.
    pub models: Vec<ModelTrace>,
    /// The run's motion (Fig. 2), when its data has the channels for it.
    #[serde(default)]
    pub trajectory: Option<TrajectoryPlot>,
}

// --- the run's motion (the paper's Fig. 2) ---

/// Position and speed of one run over time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Motion {
    pub run: String,
    /// `[T]` seconds from the start of the run.
    pub time_s: Vec<f64>,
    /// `[T]` position along the path in metres.
    pub position_m: Vec<f64>,
    /// `[T]` speed in m/s.
    pub speed_mps: Vec<f64>,
}

/// The trajectory figure: the run's position and speed over time, normal reference runs in
/// grey behind it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPlot {
    pub run: Motion,
    /// Whether the run is drawn as anomalous (red) or normal (blue); `None`: not known.
    pub anomalous: Option<bool>,
    pub references: Vec<Motion>,
    /// Where the position comes from, in words (a channel, or the speed integrated over time).
    pub position_source: String,
    /// The speed channel.
    pub speed_source: String,
}
