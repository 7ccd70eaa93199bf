//! Several models on one run (the paper's Fig. 3): each model analyses the run, one channel is
//! chosen (the user's, or the one whose `s_f` differs most between the models), and its signal,
//! each model's reconstruction and per-step ratio, `s_f` and verdict fill a
//! [`crate::report::CompareReport`].
//!
//! [`representative_runs`] picks the runs `checkup experiment` draws this page for: a typical
//! normal run, and the most and the least clearly detected defect.

use std::path::Path;

use crate::data::Run;
use crate::detector::{Detector, DetectorError};
use crate::evaluate::ScoredRun;
use crate::report::{CompareReport, ModelTrace, build::channel_info};

/// Why a comparison could not be made.
#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error(transparent)]
    Detector(#[from] DetectorError),
    #[error("{path}: {source}")]
    Data { path: String, source: crate::data::DataError },
    #[error("no models to compare")]
    NoModels,
    #[error("channel `{channel}` is not a channel of model {model} (its channels: {known})")]
    UnknownChannel { channel: String, model: String, known: String },
    #[error("the models share no channel: nothing to compare")]
    NoCommonChannel,
    #[error("{run}: model {model} read {got} time steps, model {first} {want}: the models must read the same run")]
    Length { run: String, model: String, got: usize, first: String, want: usize },
}

/// One model of a comparison: its name (shown in the legend) and its detector.
pub type Named<'a> = (String, &'a Detector);

/// Compares `models` on the run file `path`, each model reading it with its own channels.
pub fn compare_file(models: &[Named<'_>], path: &Path, channel: Option<&str>) -> Result<CompareReport, CompareError> {
    let runs = models
        .iter()
        .map(|(_, d)| {
            d.read_run(path).map_err(|source| CompareError::Data { path: path.display().to_string(), source })
        })
        .collect::<Result<Vec<Run>, _>>()?;
    compare(models, &runs, channel)
}

/// Compares `models` on one run, `runs[i]` being the run as model `i` reads it (with its
/// channels): every model analyses it; the channel shown is `channel`, else the one whose
/// `s_f` differs most between the models (largest max/min ratio; with one model, its highest
/// `s_f`).
pub fn compare(models: &[Named<'_>], runs: &[Run], channel: Option<&str>) -> Result<CompareReport, CompareError> {
    if models.is_empty() || runs.len() != models.len() {
        return Err(CompareError::NoModels);
    }
    let analyses =
        models.iter().zip(runs).map(|((_, d), r)| d.analyze(r)).collect::<Result<Vec<_>, DetectorError>>()?;
    let (first_name, first_run) = (&models[0].0, &runs[0]);
    for ((name, _), r) in models.iter().zip(runs) {
        if r.len() != first_run.len() {
            return Err(CompareError::Length {
                run: r.source.display().to_string(),
                model: name.clone(),
                got: r.len(),
                first: first_name.clone(),
                want: first_run.len(),
            });
        }
    }
    let index = |r: &Run, name: &str| r.channels.iter().position(|c| c == name);
    let s_f = |i: usize, name: &str| index(&runs[i], name).map(|c| analyses[i].score.s_f[c]);
    let (channel, why) = match channel {
        Some(c) => {
            for ((model, _), r) in models.iter().zip(runs) {
                if index(r, c).is_none() {
                    return Err(CompareError::UnknownChannel {
                        channel: c.to_string(),
                        model: model.clone(),
                        known: r.channels.join(", "),
                    });
                }
            }
            (c.to_string(), "channel chosen by the user".to_string())
        }
        None => {
            let common: Vec<&String> =
                first_run.channels.iter().filter(|c| runs.iter().all(|r| index(r, c).is_some())).collect();
            let spread = |c: &str| -> f64 {
                let v: Vec<f64> = (0..models.len()).filter_map(|i| s_f(i, c)).collect();
                if models.len() == 1 {
                    return v[0];
                }
                let ok = v.iter().all(|x| x.is_finite() && *x > 0.0);
                let (lo, hi) = v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
                if ok { (hi / lo).ln() } else { f64::NEG_INFINITY }
            };
            // The first of equal spreads wins; NaN counts as lowest.
            let key = |c: &str| {
                let v = spread(c);
                if v.is_nan() { f64::NEG_INFINITY } else { v }
            };
            let best = common
                .iter()
                .map(|c| (c.as_str(), key(c)))
                .reduce(|best, cur| if cur.1 > best.1 { cur } else { best })
                .ok_or(CompareError::NoCommonChannel)?;
            let why = if models.len() == 1 {
                "the model's highest s_f".to_string()
            } else {
                format!(
                    "the channel whose s_f differs most between the models ({:.2}× from lowest to highest)",
                    best.1.exp()
                )
            };
            (best.0.to_string(), why)
        }
    };
    let t = first_run.len();
    let traces = models
        .iter()
        .zip(runs)
        .zip(&analyses)
        .map(|(((name, det), r), a)| {
            let f = r.n_channels();
            let c = index(r, &channel).expect("checked above");
            let mut recon = vec![f32::NAN; t];
            let mut ratio = vec![f32::NAN; t];
            for i in 0..a.recon.len() / f {
                recon[a.first + i] = a.recon[i * f + c];
                ratio[a.first + i] = a.score.ratio[i * f + c];
            }
            let mine = a.score.s_f[c];
            // Rank by s_f, NaN last: 1 + the channels scoring higher.
            let rank = 1 + a.score.s_f.iter().filter(|&&x| x > mine || (mine.is_nan() && !x.is_nan())).count();
            ModelTrace {
                model: name.clone(),
                recon,
                ratio,
                s_f: mine,
                rank,
                s_sample: a.score.s_sample,
                threshold: det.threshold().map(|t| t.value).unwrap_or(f64::NAN),
                anomalous: det.is_anomalous(a.score.s_sample),
            }
        })
        .collect();
    let c0 = index(first_run, &channel).expect("checked above");
    Ok(CompareReport {
        run: first_run.source.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
        about: None,
        unit: channel_info(models[0].1, &channel).1,
        channel,
        why_channel: why,
        time_s: first_run.time.clone(),
        signal: first_run.column(c0),
        models: traces,
        trajectory: None,
    })
}

/// Which representative run a comparison page shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pick {
    /// The normal run with the median score.
    Normal,
    /// The anomalous run scored highest over the threshold.
    ClearestDefect,
    /// The anomalous run scored lowest against the threshold (perhaps missed).
    FaintestDefect,
}

impl Pick {
    /// A short name for folders and headings: `normal`, `clearest-defect`, `faintest-defect`.
    pub fn as_str(self) -> &'static str {
        match self {
            Pick::Normal => "normal",
            Pick::ClearestDefect => "clearest-defect",
            Pick::FaintestDefect => "faintest-defect",
        }
    }
}

/// The representative runs among `runs` (scored with one model at `threshold`): indices of a
/// typical normal run (median score; the lower middle of an even count), the most clearly
/// detected defect (highest score) and the least clearly detected one (lowest score), each
/// present when the runs have its class. Runs with a non-finite score are not picked; ties go
/// to the earlier run.
pub fn representative_runs(runs: &[ScoredRun]) -> Vec<(Pick, usize)> {
    let of = |label: bool| {
        let mut v: Vec<usize> =
            (0..runs.len()).filter(|&i| runs[i].anomalous == Some(label) && runs[i].score.is_finite()).collect();
        v.sort_by(|&a, &b| runs[a].score.total_cmp(&runs[b].score).then(a.cmp(&b)));
        v
    };
    let (normal, anomalous) = (of(false), of(true));
    let mut out = Vec::new();
    if !normal.is_empty() {
        out.push((Pick::Normal, normal[(normal.len() - 1) / 2]));
    }
    if let (Some(&lo), Some(&hi)) = (anomalous.first(), anomalous.last()) {
        // The highest of equal top scores is the earliest run among them.
        let hi = anomalous.iter().copied().find(|&i| runs[i].score == runs[hi].score).unwrap_or(hi);
        out.push((Pick::ClearestDefect, hi));
        if lo != hi {
            out.push((Pick::FaintestDefect, lo));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Split;

    fn run(a: Option<bool>, score: f64) -> ScoredRun {
        ScoredRun {
            name: format!("r{score}"),
            split: Split::Test,
            anomalous: a,
            group: None,
            severity: None,
            score,
            columns: Default::default(),
        }
    }

    #[test]
    fn representative_runs_are_the_median_normal_and_the_extreme_defects() {
        let runs = vec![
            run(Some(false), 1.0),
            run(Some(true), 5.0),
            run(Some(false), 3.0),
            run(Some(true), 0.5),
            run(Some(false), 2.0),
            run(None, 99.0),
            run(Some(true), f64::NAN),
            run(Some(true), 2.5),
        ];
        let p = representative_runs(&runs);
        assert_eq!(p, [(Pick::Normal, 4), (Pick::ClearestDefect, 1), (Pick::FaintestDefect, 3)]);
        // One anomalous run is both extremes: one page; no normal run: none.
        let p = representative_runs(&[run(Some(true), 2.0)]);
        assert_eq!(p, [(Pick::ClearestDefect, 0)]);
        assert!(representative_runs(&[run(None, 1.0)]).is_empty());
    }
}
