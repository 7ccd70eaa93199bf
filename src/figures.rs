//! The paper's figures from an experiment's models, written beside its results table
//! (`OUT/figures/`):
//!
//! * `eval_MODEL/eval_report.html` for each compared model: the test scores grouped by the
//!   manifest's `group` column (runs recorded under similar conditions; Fig. 4), detections and
//!   false alarms per group, metrics per robot instance;
//! * `compare_PICK/compare.html` for three representative test runs ([`Pick`]: a typical normal
//!   run, the most and the least clearly detected defect, picked by the last compared model's
//!   scores): one channel reconstructed by every compared model (Fig. 3), with the run's
//!   trajectory against the `knn` split's normal runs (Fig. 2).
//!
//! The compared models are the paper's Fig. 3 trio `stl_ts_std`, `stl_ps_pt`, `stl_ps_ft` when
//! the experiment trained them, else `stl_ts_std` and `stl_ps_std`.

use std::path::{Path, PathBuf};

use crate::compare::{self, Pick};
use crate::dataset::{Dataset, Split};
use crate::detector::Detector;
use crate::evaluate::{Evaluation, evaluate_scores};
use crate::experiment::{ExperimentError, ResultRow};
use crate::motion::{self, MotionChannels};
use crate::report;

/// Folder of the figures inside the experiment's output folder.
pub const FIGURES_DIR: &str = "figures";
/// The manifest column the evaluation pages group runs by.
pub const GROUP_COLUMN: &str = "group";
/// Normal runs drawn behind a compared run's trajectory, at most.
pub const MAX_REFERENCES: usize = 8;

/// The models whose reconstructions are compared, among the experiment's `rows`.
pub fn compared_models(rows: &[ResultRow]) -> Vec<String> {
    let have = |n: &str| rows.iter().any(|r| r.model == n);
    let paper = ["stl_ts_std", "stl_ps_pt", "stl_ps_ft"];
    let names: &[&str] = if paper.iter().all(|n| have(n)) { &paper } else { &["stl_ts_std", "stl_ps_std"] };
    names.iter().filter(|n| have(n)).map(|n| n.to_string()).collect()
}

/// One written figure page: what it shows and where it is.
#[derive(Debug, Clone, PartialEq)]
pub struct FigurePage {
    pub what: String,
    pub path: PathBuf,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ExperimentError + '_ {
    move |source| ExperimentError::Io { path: path.to_path_buf(), source }
}

fn report_err(e: report::ReportError) -> ExperimentError {
    ExperimentError::Invalid(e.to_string())
}

/// Writes the figure pages of the experiment in `out` (its models in `out/models/`) on `ds`'s
/// test split (its val split when it has no test runs); returns the pages written.
pub fn write_experiment_figures(
    ds: &Dataset,
    out: &Path,
    rows: &[ResultRow],
) -> Result<Vec<FigurePage>, ExperimentError> {
    let names = compared_models(rows);
    if names.is_empty() {
        return Ok(Vec::new());
    }
    let dets = names
        .iter()
        .map(|n| Detector::load(&out.join("models").join(format!("{n}.checkup"))))
        .collect::<Result<Vec<_>, _>>()?;
    let split = if ds.has_split(Split::Test) { Split::Test } else { Split::Val };
    let dir = out.join(FIGURES_DIR);
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let grouped = crate::evaluate::has_column(&ds.manifest, GROUP_COLUMN);
    let mut pages = Vec::new();
    let mut last: Option<Evaluation> = None;
    for (name, det) in names.iter().zip(&dets) {
        let scored = det.score_dataset(ds, &[split], &|_, _| {})?;
        let mut e = evaluate_scores(scored, det.threshold().map(|t| t.value));
        if grouped {
            e = e.with_breakdown(GROUP_COLUMN);
        }
        let rep = report::build::eval_report(
            format!("{name} on the {split} split of {}", ds.manifest.dir.display()),
            &e,
            split,
        );
        let d = dir.join(format!("eval_{name}"));
        std::fs::create_dir_all(&d).map_err(io(&d))?;
        let path = report::write_eval_report(&d, &rep).map_err(report_err)?;
        pages.push(FigurePage {
            what: format!("{name}: {split} scores by {}", rep.group_by.as_deref().unwrap_or("group")),
            path,
        });
        last = Some(e);
    }
    let Some(e) = last else { return Ok(pages) };
    let named: Vec<compare::Named<'_>> = names.iter().cloned().zip(&dets).collect();
    let idx = ds.indices(split);
    let ch = MotionChannels::default();
    let refs: Vec<&crate::data::Run> =
        ds.indices(Split::Knn).into_iter().take(MAX_REFERENCES).map(|i| &ds.runs[i]).collect();
    for (pick, k) in compare::representative_runs(&e.runs) {
        let i = idx[k];
        let run = &ds.runs[i];
        let runs = vec![run.clone(); named.len()];
        let mut rep = compare::compare(&named, &runs, None).map_err(|err| ExperimentError::Invalid(err.to_string()))?;
        let s = &e.runs[k];
        rep.about = Some(describe(pick, s, names.last().map(String::as_str).unwrap_or_default(), split));
        rep.trajectory = motion::trajectory_plot(run, s.anomalous, &refs, &ch);
        let d = dir.join(format!("compare_{}", pick.as_str()));
        std::fs::create_dir_all(&d).map_err(io(&d))?;
        let path = report::write_compare_report(&d, &rep).map_err(report_err)?;
        pages.push(FigurePage { what: format!("{}: run {} under {}", pick.as_str(), s.name, names.join(", ")), path });
    }
    Ok(pages)
}

/// What a representative run is, for its page: the pick, its label, group and defect.
fn describe(pick: Pick, s: &crate::evaluate::ScoredRun, by: &str, split: Split) -> String {
    let what = match pick {
        Pick::Normal => format!("the normal {split} run with the median score under {by}"),
        Pick::ClearestDefect => format!("the anomalous {split} run scored highest under {by}"),
        Pick::FaintestDefect => format!("the anomalous {split} run scored lowest under {by}"),
    };
    let mut parts = vec![what];
    if let Some(g) = s.column(GROUP_COLUMN) {
        parts.push(format!("group {g}"));
    }
    if let Some(d) = s.column("defect").filter(|d| *d != "none") {
        match s.severity {
            Some(v) => parts.push(format!("defect {d}, severity {v}")),
            None => parts.push(format!("defect {d}")),
        }
    }
    parts.join(" · ")
}
