//! Fills the report inputs from the detector's results (the report module's other files only
//! know their own plain types).

use super::types::{
    ChannelScore, ChannelTrace, EpochRecord, EvalReport, ExpectedErrorSource, InstanceRow, RunReport, ScoreSettings,
    ScoredRun, TrainingCurve,
};
use crate::bundle::TrainingPhase;
use crate::config::ExpectedError;
use crate::data::Run;
use crate::dataset::Split;
use crate::detector::{Detector, RunAnalysis};

/// Subsystem (`-` when unknown) and unit of a channel of `det`'s model, from the channel
/// metadata its bundle stores (the training data's `channels.csv`).
pub fn channel_info(det: &Detector, name: &str) -> (String, Option<String>) {
    let t = &det.bundle.header.channel_info;
    (t.subsystem(name).unwrap_or("-").to_string(), t.unit(name).map(str::to_string))
}

/// The `[score]` settings of `det` as the report explains them.
pub fn score_settings(det: &Detector) -> ScoreSettings {
    let s = &det.config().score;
    ScoreSettings {
        top_time_fraction: s.top_time_fraction,
        top_channels: s.top_channels,
        expected_error: match s.expected_error {
            ExpectedError::Knn => ExpectedErrorSource::Knn,
            ExpectedError::Channel => ExpectedErrorSource::Channel,
            ExpectedError::None => ExpectedErrorSource::None,
        },
        calibrated: s.calibration != crate::calibration::Calibration::None && det.bundle.header.calibration.is_some(),
        statistics: det.uses_statistics(),
    }
}

/// The run report of one analysed run: every channel's `s_f`, and the signal, reconstruction and
/// per-step ratio of the top channels over the whole run (steps without a score are NaN).
pub fn run_report(det: &Detector, model_name: &str, run: &Run, a: &RunAnalysis) -> RunReport {
    let f = run.n_channels();
    let at = |v: &Option<Vec<f64>>, c: usize| v.as_ref().and_then(|v| v.get(c).copied());
    let channels: Vec<ChannelScore> = run
        .channels
        .iter()
        .zip(&a.score.s_f)
        .enumerate()
        .map(|(c, (name, &s))| ChannelScore {
            name: name.clone(),
            subsystem: channel_info(det, name).0,
            score: s,
            evidence: at(&a.score.evidence, c),
            statistics: at(&a.score.channel_statistics, c),
        })
        .collect();
    let t = run.len();
    let traces = a
        .score
        .top_channels
        .iter()
        .map(|&c| {
            let mut recon = vec![f32::NAN; t];
            let mut ratio = vec![f32::NAN; t];
            for i in 0..a.recon.len() / f {
                recon[a.first + i] = a.recon[i * f + c];
                ratio[a.first + i] = a.score.ratio[i * f + c];
            }
            ChannelTrace {
                name: run.channels[c].clone(),
                unit: channel_info(det, &run.channels[c]).1,
                s_f: a.score.s_f[c],
                time_s: run.time.clone(),
                signal: run.column(c),
                recon,
                ratio,
            }
        })
        .collect();
    let s = a.score.s_sample;
    RunReport {
        run: run.source.display().to_string(),
        model: model_name.to_string(),
        anomalous: det.is_anomalous(s).unwrap_or(false),
        s_sample: s,
        threshold: det.threshold().map(|t| t.value).unwrap_or(f64::NAN),
        channels,
        top: a.score.top_channels.clone(),
        scoring: score_settings(det),
        traces,
        trajectory: None,
    }
}

/// Scored dataset runs as the evaluation report draws them.
pub fn scored_runs(runs: &[crate::evaluate::ScoredRun]) -> Vec<ScoredRun> {
    runs.iter()
        .map(|r| ScoredRun { name: r.name.clone(), group: r.group.clone(), anomalous: r.anomalous, score: r.score })
        .collect()
}

/// The evaluation report of one split of `eval`: its runs grouped by the breakdown's column
/// when [`Evaluation::with_breakdown`] set one (else by their `defect`/`group` as scored), and
/// the split's per-instance metrics.
///
/// [`Evaluation::with_breakdown`]: crate::evaluate::Evaluation::with_breakdown
pub fn eval_report(title: impl Into<String>, eval: &crate::evaluate::Evaluation, split: Split) -> EvalReport {
    let column = eval.breakdown.as_ref().map(|b| b.column.as_str());
    let runs: Vec<ScoredRun> = eval
        .runs
        .iter()
        .filter(|r| r.split == split)
        .map(|r| ScoredRun {
            name: r.name.clone(),
            group: match column {
                Some(c) => r.column(c).map(str::to_string),
                None => r.group.clone(),
            },
            anomalous: r.anomalous,
            score: r.score,
        })
        .collect();
    let mut rep = EvalReport::from_runs(title, split.to_string(), runs, eval.threshold.unwrap_or(f64::NAN));
    rep.group_by = column.map(str::to_string);
    rep.instance_table = eval
        .instances
        .get(split.as_str())
        .map(|m| m.iter().map(|(i, m)| InstanceRow { instance: i.clone(), metrics: m.clone() }).collect())
        .unwrap_or_default();
    rep
}

/// The training phases as one curve (epochs numbered on across phases); the best epoch is the
/// final phase's.
pub fn training_curve(phases: &[TrainingPhase]) -> TrainingCurve {
    let mut epochs = Vec::new();
    let mut best = None;
    for p in phases {
        let off = epochs.len();
        for e in &p.history {
            epochs.push(EpochRecord {
                epoch: off + e.epoch,
                train_recon: e.train_recon,
                train_kl: e.train_kl,
                train_loss: e.train_loss,
                holdout_loss: e.holdout_loss,
                val_auroc: None,
                seconds: e.seconds,
            });
        }
        best = (p.best_epoch > 0).then_some(off + p.best_epoch);
    }
    TrainingCurve { epochs, best_epoch: best }
}
