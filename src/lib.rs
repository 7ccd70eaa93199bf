//! checkup: a self-diagnosis for mobile robots from their own sensor logs.
//!
//! The method is a GRU variational autoencoder that reconstructs each time step of a run from a
//! per-step latent, a KNN over the latents of known-normal runs that predicts the *expected*
//! per-channel reconstruction error, and a score that averages the ratio of actual to expected
//! error over the worst time steps and the worst channels (Meyer et al., IFAC 2026).
//!
//! One module per concept of the method; the binary `checkup` is a thin CLI over this library.

pub mod baseline;
pub mod bench;
pub mod bundle;
pub mod calibration;
pub mod channel_info;
pub mod compare;
pub mod config;
pub mod data;
pub mod dataset;
pub mod detector;
pub mod evaluate;
pub mod experiment;
pub mod figures;
pub mod fsutil;
pub mod history;
pub mod knn;
pub mod metrics;
pub mod model;
pub mod motion;
pub mod names;
pub mod progress;
pub mod report;
pub mod scaler;
pub mod score;
pub mod sim;
pub mod statistics;
pub mod store;
pub mod threshold;
pub mod train;
pub mod tune;
pub mod watch;
pub mod windows;
