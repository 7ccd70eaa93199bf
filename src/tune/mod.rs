//! Hyper-parameter search: a tree-structured Parzen estimator (TPE) sampler and a persistent,
//! multi-process study, as the paper tunes its GRU-VAE (Optuna-style TPE, 50 trials, maximising
//! validation AUROC).
//!
//! The machinery is generic over the objective: [`Study::ask`] hands out a [`Trial`] with
//! parameters drawn from a [`SearchSpace`], the caller trains and evaluates, and reports back
//! with [`Study::tell`], [`Study::fail`] or [`Study::prune`]. Every change is committed to a
//! SQLite file at once, so a study survives crashes and several processes can work on one file.

mod parzen;
pub mod space;
pub mod tpe;
pub mod trial;

pub use space::{Distribution, ParamError, ParamValue, Params, ParamsExt, SearchSpace, SpaceError};
pub use tpe::{TpeError, TpeSampler, TpeSettings, gamma, observation_weights};
pub use trial::{Direction, Owner, Trial, TrialState, format_unix_utc};
