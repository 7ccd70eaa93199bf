//! Hyper-parameter search: a tree-structured Parzen estimator (TPE) sampler and a persistent,
//! multi-process study, as the paper tunes its GRU-VAE (Optuna-style TPE, 50 trials, maximising
//! validation AUROC).
//!
//! The machinery is generic over the objective: [`Study::ask`] hands out a [`Trial`] with
//! parameters drawn from a [`SearchSpace`], the caller trains and evaluates, and reports back
//! with [`Study::tell`], [`Study::fail`] or [`Study::prune`] (or lets [`Study::optimize`] run
//! that loop). Every change is committed to a SQLite file at once, so a study survives crashes
//! and several processes can work on one file.
//!
//! ```no_run
//! use checkup::tune::{Direction, Outcome, ParamsExt, SearchSpace, Study, TpeSettings};
//! # fn train(window: i64, lr: f64) -> Result<f64, String> { Ok(0.9) }
//! let study = Study::open(
//!     "study.sqlite".as_ref(),
//!     "stl_ts_std",
//!     &SearchSpace::paper(),
//!     Direction::Maximize,
//!     TpeSettings::with_seed(42),
//! )?;
//! study.optimize(50, 10, |_study, trial| {
//!     let p = &trial.params;
//!     let auroc = train(p.get_i64("window").unwrap(), p.get_f64("lr").unwrap())?;
//!     Ok::<_, String>(Outcome::Complete { value: auroc, attrs: serde_json::json!({}) })
//! }, &mut |t| println!("{}", t.summary_line()))?;
//! println!("{}", study.best()?.unwrap().summary_line());
//! # Ok::<(), checkup::tune::StudyError>(())
//! ```

#[cfg(test)]
mod outage_tests;
mod owner;
mod parzen;
pub mod pruner;
mod schema;
pub mod space;
pub mod study;
pub mod tpe;
pub mod trial;

pub use pruner::MedianPruner;
pub use space::{Distribution, ParamError, ParamValue, Params, ParamsExt, SearchSpace, SpaceError};
pub use study::{OptimizeSummary, Outcome, StateCounts, Study, StudyError, StudyOptions, StudyStatus, studies_at};
pub use tpe::{TpeError, TpeSampler, TpeSettings, gamma, observation_weights};
pub use trial::{Direction, Owner, ParseNameError, Trial, TrialState, format_unix_utc};
