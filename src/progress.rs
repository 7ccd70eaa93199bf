//! The one progress channel of long work (training, fitting, tuning, the experiment protocol).
//!
//! Work reports typed [`Event`]s to a [`Sink`]; the sink's answer is the one way to stop it:
//! [`ControlFlow::Break`] with the reason ([`Stop::Interrupted`] for Ctrl-C, [`Stop::Pruned`] for
//! a pruner judging a trial hopeless). Work that is stopped ends at the next safe point with the
//! best results so far and says so in its outcome (`stopped`), never by an error.
//!
//! Sinks compose without forwarding code: `()` ignores everything, `&S` and `(A, B)` are sinks
//! (a pair sees every event and stops when either says so), and [`Cancel`] turns a flag (set by a
//! Ctrl-C handler) into [`Stop::Interrupted`].

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};

use crate::model::GruVae;
use crate::tune::Trial;

crate::string_enum!(
    /// A phase of fitting a detector, in the order they run.
    Phase {
        /// Training on the unlabelled `pretrain` runs (strategies `pt` and `ft`).
        Pretrain => "pretrain",
        /// Training on the `train` runs (strategy `std`).
        Train => "train",
        /// Continuing a pre-trained model on the `train` runs (strategy `ft`).
        Finetune => "finetune",
        /// Building the KNN reference set from the `knn` runs.
        Reference => "reference",
        /// Scoring the `val` runs to choose the threshold.
        Threshold => "threshold",
    }
);

crate::string_enum!(
    /// Why work stopped before its end.
    Stop {
        /// The user asked (Ctrl-C): keep what is done, resume later.
        Interrupted => "interrupted",
        /// A pruner judged the trial hopeless.
        Pruned => "pruned",
    }
);

/// One epoch's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 1-based.
    pub epoch: usize,
    /// Mean over the epoch's batches of `mse + beta * kl`.
    pub train_loss: f64,
    pub train_recon: f64,
    pub train_kl: f64,
    /// Hold-out loss (`z = mu`); `None` without a hold-out.
    pub holdout_loss: Option<f64>,
    pub windows: usize,
    pub seconds: f64,
}

/// What long work reports.
#[derive(Debug, Clone, Copy)]
pub enum Event<'a> {
    /// A phase of a fit starts over `runs` runs.
    Phase { phase: Phase, runs: usize },
    /// Training of ensemble member `index` (0-based) of `total` starts, with this seed (only
    /// sent when `model.ensemble` > 1).
    Member { index: usize, total: usize, seed: u64 },
    /// Something the user should know (a fallback taken).
    Note(&'a str),
    /// One run of a phase's inference finished.
    RunDone { done: usize, total: usize },
    /// A training epoch starts; it will run `batches` batches.
    EpochStart { epoch: usize, batches: usize },
    /// A training batch finished with this loss.
    Batch { done: usize, loss: f64 },
    /// An epoch finished; `model` holds its weights (a pruner may judge them).
    EpochEnd { record: &'a EpochRecord, improved: bool, model: &'a GruVae },
    /// A stage of the experiment protocol starts.
    Stage(&'a str),
    /// A tuning trial starts.
    TrialStart { study: &'a str, trial: &'a Trial },
    /// A tuning trial ended (its state is final).
    TrialEnd { study: &'a str, trial: &'a Trial },
}

/// Receives [`Event`]s; `Break` stops the work at the next safe point.
pub trait Sink {
    fn event(&self, _event: &Event<'_>) -> ControlFlow<Stop> {
        ControlFlow::Continue(())
    }
}

/// Ignores everything.
impl Sink for () {}

impl<S: Sink + ?Sized> Sink for &S {
    fn event(&self, event: &Event<'_>) -> ControlFlow<Stop> {
        (**self).event(event)
    }
}

/// Both see every event; the first to stop decides the reason.
impl<A: Sink, B: Sink> Sink for (A, B) {
    fn event(&self, event: &Event<'_>) -> ControlFlow<Stop> {
        let a = self.0.event(event);
        let b = self.1.event(event);
        a?;
        b
    }
}

/// Stops with [`Stop::Interrupted`] at the first event after the flag is set.
#[derive(Debug, Clone, Copy)]
pub struct Cancel<'a>(pub &'a AtomicBool);

impl Sink for Cancel<'_> {
    fn event(&self, _event: &Event<'_>) -> ControlFlow<Stop> {
        if self.0.load(Ordering::Relaxed) { ControlFlow::Break(Stop::Interrupted) } else { ControlFlow::Continue(()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    struct Count(Cell<usize>);
    impl Sink for Count {
        fn event(&self, _e: &Event<'_>) -> ControlFlow<Stop> {
            self.0.set(self.0.get() + 1);
            ControlFlow::Continue(())
        }
    }

    #[test]
    fn pairs_see_every_event_and_stop_when_either_stops() {
        let flag = AtomicBool::new(false);
        let count = Count(Cell::new(0));
        let pair = (&count, Cancel(&flag));
        assert_eq!(pair.event(&Event::Note("a")), ControlFlow::Continue(()));
        flag.store(true, Ordering::Relaxed);
        assert_eq!(pair.event(&Event::Note("b")), ControlFlow::Break(Stop::Interrupted));
        assert_eq!(count.0.get(), 2, "the first sink saw both events");
        assert_eq!(().event(&Event::Stage("x")), ControlFlow::Continue(()));
        let dynamic: &dyn Sink = &pair;
        assert_eq!(dynamic.event(&Event::Note("c")), ControlFlow::Break(Stop::Interrupted));
    }
}
