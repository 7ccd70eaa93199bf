//! Training the GRU-VAE: stateless epochs over shuffled overlapping windows, stateful (TBPTT)
//! epochs over lanes of whole runs, Adam, and early stopping on a hold-out of whole runs.
//!
//! * **Hold-out.** `holdout_fraction` of the training runs (at least one run, when there are two
//!   or more), chosen by the seed, are held out *as whole runs*: windows of one run overlap, so a
//!   window-level split would leak. The hold-out loss is the model's loss with `z = mu` (no noise,
//!   so it does not jitter from epoch to epoch), over all hold-out windows (stateless: with the
//!   training hop, at most `max(4096, max_windows_per_epoch / 4)` windows, a fixed subset chosen
//!   once) or runs (stateful).
//! * **Early stopping.** An epoch improves when its hold-out loss is below `best * (1 -
//!   min_delta)`; after `patience` epochs without improvement training stops, and the best
//!   epoch's weights are restored. Without a hold-out (a single training run) the training loss
//!   plays that role.
//! * **Determinism.** The window order, the subset drawn under `max_windows_per_epoch` and the
//!   reparameterisation noise all come from ChaCha8 streams keyed by `(seed, epoch)`, and the
//!   engine's row split is fixed by the thread count: same seed, data and threads, same bytes.
//! * **Rehearsal.** A [`Rehearsal`] mixes windows of other runs into each stateless epoch: the
//!   fine-tuning phase's rehearsal of the pretrain runs (`train.finetune_rehearsal`, checkup's own;
//!   the paper fine-tunes on the labelled normal runs alone). The epoch keeps its size: `share`
//!   of its windows come from the rehearsal runs, drawn afresh each epoch, the rest from the runs
//!   being trained on. Rehearsal runs never enter the hold-out, so early stopping still judges
//!   the labelled normal runs alone.
//! * **Stopping.** The [`Sink`] hears every epoch start, batch and epoch end; when it answers
//!   `Break`, training ends there with the best weights so far and `stopped = Some(reason)`.

pub mod adam;

use std::ops::ControlFlow;
use std::time::Instant;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::model::GruVae;
use crate::model::vae::{Engine, LossSums, Norm};
pub use crate::progress::EpochRecord;
use crate::progress::{Event, Sink, Stop};
use crate::windows::{self, LaneSchedule, Mode, WindowRef};
use adam::Adam;

// Salts of the random streams derived from `train.seed`, one per use, so the streams are
// independent of each other (changing one changes no other, and none changes the model's bytes
// for a given seed).
/// Which runs are held out (`"holdout"` in ASCII).
const SALT_HOLDOUT: u64 = 0x0068_6f6c_646f_7574;
/// Which hold-out windows are kept when they exceed the cap.
const SALT_HOLDOUT_WINDOWS: u64 = 0x5eed;
/// The reparameterisation noise of each epoch.
const SALT_NOISE: u64 = 0xe95;
/// Which rehearsal windows each epoch draws (`"rehearse"` in ASCII).
const SALT_REHEARSAL: u64 = 0x7265_6865_6172_7365;
/// The order of an epoch that mixes rehearsal windows in.
const SALT_REHEARSAL_ORDER: u64 = 0x726d_6978;

crate::string_enum!(
    /// Which data the model is trained on (paper section 5, "training strategy").
    Strategy {
        /// Standard: only the labelled normal runs.
        Std => "std",
        /// Pre-training only: only the unlabelled runs.
        Pt => "pt",
        /// Pre-training on unlabelled runs, then fine-tuning on the labelled normal runs.
        Ft => "ft",
    }
);

/// Everything the training loop needs; built from a checked configuration
/// ([`crate::config::Checked::train_options`]), whose ranges it trusts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    pub mode: Mode,
    pub window: usize,
    pub hop: usize,
    pub batch: usize,
    pub lr: f64,
    pub kl_weight: f64,
    pub max_epochs: usize,
    pub patience: usize,
    pub min_delta: f64,
    pub holdout_fraction: f64,
    /// `None`: every window every epoch.
    pub max_windows_per_epoch: Option<usize>,
    pub seed: u64,
    /// 0 = all cores.
    pub threads: usize,
}

/// Runs rehearsed during training (stateless only; see the module docs): `share` of each epoch's
/// windows are drawn from `runs` (each scaled, `[T, F]`, the trained runs' channels).
#[derive(Debug, Clone, Copy)]
pub struct Rehearsal<'a> {
    pub runs: &'a [&'a [f32]],
    /// In [0, 1); 0 rehearses nothing.
    pub share: f64,
}

/// Invalid training input.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrainError {
    #[error("no training windows: every run is shorter than the window of {window} steps")]
    NoWindows { window: usize },
    #[error("training run {run} has {found} values, not a multiple of {features} channels")]
    Shape { run: usize, found: usize, features: usize },
    #[error("training diverged at epoch {epoch}: the loss is not finite (try a lower train.lr)")]
    Diverged { epoch: usize },
    #[error("rehearsal run {run} has {found} values, not a multiple of {features} channels")]
    RehearsalShape { run: usize, found: usize, features: usize },
    #[error("rehearsal share {share}: expected [0, 1)")]
    RehearsalShare { share: f64 },
    #[error("rehearsal needs stateless training (windows); stateful training trains on whole runs")]
    RehearsalStateful,
}

/// What [`train`] returns.
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The model with the best epoch's weights.
    pub model: GruVae,
    pub history: Vec<EpochRecord>,
    /// 1-based epoch whose weights were kept (0: none finished).
    pub best_epoch: usize,
    pub stopped_early: bool,
    /// Why the sink stopped training before its end, if it did (the best weights are kept).
    pub stopped: Option<Stop>,
    /// Indices (into the runs passed in) used for early stopping.
    pub holdout_runs: Vec<usize>,
}

/// Which runs are held out for early stopping: `round(fraction * n)`, at least 1 when `n >= 2`
/// and `fraction > 0`, never all of them.
pub fn holdout_split(n: usize, fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..n).collect();
    if n < 2 || fraction <= 0.0 {
        return (idx, Vec::new());
    }
    let k = ((fraction * n as f64).round() as usize).clamp(1, n - 1);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ SALT_HOLDOUT);
    idx.shuffle(&mut rng);
    let mut hold = idx.split_off(n - k);
    idx.sort_unstable();
    hold.sort_unstable();
    (idx, hold)
}

fn normals(rng: &mut ChaCha8Rng, out: &mut Vec<f32>, n: usize) {
    out.clear();
    out.extend((0..n).map(|_| -> f32 { StandardNormal.sample(rng) }));
}

/// Trains `model` on `runs` (each scaled, `[T, F]`), starting from its current weights (fresh,
/// or pre-trained for fine-tuning), with a fresh optimiser.
pub fn train(model: GruVae, runs: &[&[f32]], opts: &TrainOptions, sink: &dyn Sink) -> Result<TrainOutcome, TrainError> {
    train_rehearsing(model, runs, None, opts, sink)
}

/// [`train`], rehearsing `rehearsal`'s runs in every epoch when it is given with a share above
/// 0 (stateless only). Without one, or with share 0, it is [`train`], bit for bit.
pub fn train_rehearsing(
    mut model: GruVae,
    runs: &[&[f32]],
    rehearsal: Option<Rehearsal<'_>>,
    opts: &TrainOptions,
    sink: &dyn Sink,
) -> Result<TrainOutcome, TrainError> {
    let f = model.config.features;
    for (i, r) in runs.iter().enumerate() {
        if r.len() % f != 0 {
            return Err(TrainError::Shape { run: i, found: r.len(), features: f });
        }
    }
    let rehearsal = match rehearsal {
        Some(r) if !(0.0..1.0).contains(&r.share) => return Err(TrainError::RehearsalShare { share: r.share }),
        Some(r) if r.share > 0.0 => {
            if opts.mode == Mode::Stateful {
                return Err(TrainError::RehearsalStateful);
            }
            if let Some((i, x)) = r.runs.iter().enumerate().find(|(_, x)| x.len() % f != 0) {
                return Err(TrainError::RehearsalShape { run: i, found: x.len(), features: f });
            }
            let lens: Vec<usize> = r.runs.iter().map(|x| x.len() / f).collect();
            Some(Rehearsed {
                runs: r.runs,
                share: r.share,
                windows: windows::stateless_windows(&lens, opts.window, opts.hop),
            })
        }
        _ => None,
    };
    let lens: Vec<usize> = runs.iter().map(|r| r.len() / f).collect();
    let usable: Vec<usize> = (0..runs.len()).filter(|&i| lens[i] >= opts.window).collect();
    if usable.is_empty() {
        return Err(TrainError::NoWindows { window: opts.window });
    }
    let (fit_pos, hold_pos) = holdout_split(usable.len(), opts.holdout_fraction, opts.seed);
    let fit: Vec<usize> = fit_pos.iter().map(|&i| usable[i]).collect();
    let hold: Vec<usize> = hold_pos.iter().map(|&i| usable[i]).collect();
    let mut eng = Engine::new(opts.threads);
    let mut adam = Adam::new(model.n_params(), opts.lr);
    let mut ctx = Ctx { runs, lens: &lens, f, opts, rehearsal, batch_buf: Vec::new(), eps: Vec::new() };
    // The hold-out windows are fixed once (stateless).
    let hold_windows: Vec<WindowRef> = {
        let sub: Vec<usize> = hold.iter().map(|&r| lens[r]).collect();
        let mut w = windows::stateless_windows(&sub, opts.window, opts.hop);
        for x in w.iter_mut() {
            x.run = hold[x.run as usize] as u32;
        }
        let cap = opts.max_windows_per_epoch.map(|c| (c / 4).max(4096)).unwrap_or(usize::MAX);
        if w.len() > cap {
            w = windows::epoch_order(&w, opts.seed ^ SALT_HOLDOUT_WINDOWS, 0, Some(cap));
        }
        w
    };
    let mut history = Vec::new();
    let mut best = (f64::INFINITY, 0usize, model.params.clone());
    let mut since_best = 0;
    let mut stopped_early = false;
    let mut stopped = None;
    for epoch in 1..=opts.max_epochs {
        let t0 = Instant::now();
        let stats = match opts.mode {
            Mode::Stateless => ctx.stateless_epoch(&mut model, &mut eng, &mut adam, &fit, epoch, sink),
            Mode::Stateful => ctx.stateful_epoch(&mut model, &mut eng, &mut adam, &fit, epoch, sink),
        };
        if stats.batches == 0 {
            stopped = stats.stopped.or(Some(Stop::Interrupted));
            break;
        }
        let train_loss = stats.loss / stats.batches as f64;
        if !train_loss.is_finite() {
            return Err(TrainError::Diverged { epoch });
        }
        let holdout_loss = if hold.is_empty() {
            None
        } else {
            Some(match opts.mode {
                Mode::Stateless => ctx.stateless_loss(&model, &mut eng, &hold_windows),
                Mode::Stateful => ctx.stateful_loss(&model, &mut eng, &hold),
            })
        };
        let rec = EpochRecord {
            epoch,
            train_loss,
            train_recon: stats.recon / stats.batches as f64,
            train_kl: stats.kl / stats.batches as f64,
            holdout_loss,
            windows: stats.windows,
            seconds: t0.elapsed().as_secs_f64(),
        };
        let crit = holdout_loss.unwrap_or(train_loss);
        let improved = crit.is_finite() && crit < best.0 * (1.0 - opts.min_delta);
        if improved {
            best = (crit, epoch, model.params.clone());
            since_best = 0;
        } else {
            since_best += 1;
        }
        let judged = sink.event(&Event::EpochEnd { record: &rec, improved, model: &model });
        history.push(rec);
        if let Some(stop) = stats.stopped.or(judged.break_value()) {
            stopped = Some(stop);
            break;
        }
        if since_best >= opts.patience {
            stopped_early = true;
            break;
        }
    }
    if best.1 > 0 {
        model.params = best.2;
    }
    Ok(TrainOutcome { model, history, best_epoch: best.1, stopped_early, stopped, holdout_runs: hold })
}

#[derive(Default)]
struct EpochStats {
    loss: f64,
    recon: f64,
    kl: f64,
    batches: usize,
    windows: usize,
    /// The sink stopped the epoch after a batch.
    stopped: Option<Stop>,
}

impl EpochStats {
    /// Tells the sink that `epoch` starts with `batches` batches; breaks (and records the stop)
    /// when the sink stops it.
    fn start(&mut self, epoch: usize, batches: usize, sink: &dyn Sink) -> ControlFlow<()> {
        self.stop_on(sink.event(&Event::EpochStart { epoch, batches }))
    }

    /// Adds one batch of `windows` windows, its loss sums normalised by `norm` (the batch's
    /// shape), and tells the sink; breaks (and records the stop) when the sink stops the epoch.
    fn add_batch(&mut self, windows: usize, norm: Norm, sums: &LossSums, sink: &dyn Sink) -> ControlFlow<()> {
        let loss = norm.loss(sums);
        self.loss += loss;
        self.recon += norm.mse(sums);
        self.kl += norm.kl(sums);
        self.batches += 1;
        self.windows += windows;
        self.stop_on(sink.event(&Event::Batch { done: self.batches, loss }))
    }

    fn stop_on(&mut self, flow: ControlFlow<Stop>) -> ControlFlow<()> {
        match flow {
            ControlFlow::Break(stop) => {
                self.stopped = Some(stop);
                ControlFlow::Break(())
            }
            ControlFlow::Continue(()) => ControlFlow::Continue(()),
        }
    }
}

/// A [`Rehearsal`] with every stateless window of its runs.
struct Rehearsed<'a> {
    runs: &'a [&'a [f32]],
    share: f64,
    windows: Vec<WindowRef>,
}

struct Ctx<'a> {
    runs: &'a [&'a [f32]],
    lens: &'a [usize],
    f: usize,
    opts: &'a TrainOptions,
    rehearsal: Option<Rehearsed<'a>>,
    batch_buf: Vec<f32>,
    eps: Vec<f32>,
}

impl Ctx<'_> {
    #[allow(clippy::too_many_arguments)]
    fn stateless_epoch(
        &mut self,
        model: &mut GruVae,
        eng: &mut Engine,
        adam: &mut Adam,
        fit: &[usize],
        epoch: usize,
        sink: &dyn Sink,
    ) -> EpochStats {
        let o = self.opts;
        let sub: Vec<usize> = fit.iter().map(|&r| self.lens[r]).collect();
        let all = windows::stateless_windows(&sub, o.window, o.hop);
        let mut order = windows::epoch_order(&all, o.seed, epoch as u64, o.max_windows_per_epoch);
        let mut fit_runs: Vec<&[f32]> = fit.iter().map(|&r| self.runs[r]).collect();
        if let Some(r) = &self.rehearsal {
            // The epoch keeps its size: `share` of it become windows of the rehearsal runs,
            // which follow the trained runs in `fit_runs`.
            let n = order.len();
            let extra = ((r.share * n as f64).round() as usize).min(r.windows.len()).min(n);
            order.truncate(n - extra);
            let base = fit_runs.len() as u32;
            let drawn = windows::epoch_order(&r.windows, o.seed ^ SALT_REHEARSAL, epoch as u64, Some(extra));
            order.extend(drawn.iter().map(|w| WindowRef { run: base + w.run, start: w.start }));
            fit_runs.extend_from_slice(r.runs);
            order.shuffle(&mut windows::epoch_rng(o.seed ^ SALT_REHEARSAL_ORDER, epoch as u64));
        }
        let mut rng = windows::epoch_rng(o.seed ^ SALT_NOISE, epoch as u64);
        let n_batches = order.len().div_ceil(o.batch);
        let l = model.config.latent;
        let mut st = EpochStats::default();
        if st.start(epoch, n_batches, sink).is_break() {
            return st;
        }
        for chunk in order.chunks(o.batch) {
            let b = chunk.len();
            windows::fill_batch(&fit_runs, self.f, o.window, chunk, &mut self.batch_buf);
            normals(&mut rng, &mut self.eps, b * o.window * l);
            let r = eng.step(model, &self.batch_buf, b, o.window, Some(&self.eps), None, o.kl_weight, true);
            adam.step(&mut model.params, &eng.grads);
            if st.add_batch(b, Norm::new(b, o.window, self.f, o.kl_weight), &r.sums, sink).is_break() {
                break;
            }
        }
        st
    }

    /// Mean loss (z = mu) over fixed hold-out windows, in batches.
    fn stateless_loss(&mut self, model: &GruVae, eng: &mut Engine, wins: &[WindowRef]) -> f64 {
        let o = self.opts;
        let (mut sse, mut kl, mut n) = (0.0, 0.0, 0usize);
        for chunk in wins.chunks(o.batch.max(256)) {
            let b = chunk.len();
            windows::fill_batch(self.runs, self.f, o.window, chunk, &mut self.batch_buf);
            let r = eng.step(model, &self.batch_buf, b, o.window, None, None, o.kl_weight, false);
            sse += r.sums.sse;
            kl += r.sums.kl;
            n += b;
        }
        let norm = Norm::new(n, o.window, self.f, o.kl_weight);
        norm.loss(&LossSums { sse, kl })
    }

    /// One TBPTT epoch: lanes of whole runs (shuffled run order), state carried between windows
    /// of a run (detached), reset where a lane starts its next run.
    #[allow(clippy::too_many_arguments)]
    fn stateful_epoch(
        &mut self,
        model: &mut GruVae,
        eng: &mut Engine,
        adam: &mut Adam,
        fit: &[usize],
        epoch: usize,
        sink: &dyn Sink,
    ) -> EpochStats {
        let o = self.opts;
        let mut order = fit.to_vec();
        order.shuffle(&mut windows::epoch_rng(o.seed, epoch as u64));
        let sched = LaneSchedule::new(&order, self.lens, o.window, o.batch);
        let mut rng = windows::epoch_rng(o.seed ^ SALT_NOISE, epoch as u64);
        let mut st = EpochStats::default();
        if st.start(epoch, sched.steps().len(), sink).is_break() {
            return st;
        }
        let mut carry = LaneCarry::new(model, o.batch);
        for row in sched.steps() {
            let (b, h0) = carry.gather(row, self.runs, self.f, o.window, &mut self.batch_buf);
            normals(&mut rng, &mut self.eps, b * o.window * model.config.latent);
            let r = eng.step(model, &self.batch_buf, b, o.window, Some(&self.eps), Some(&h0), o.kl_weight, true);
            adam.step(&mut model.params, &eng.grads);
            carry.scatter(&r.h_final);
            if st.add_batch(b, Norm::new(b, o.window, self.f, o.kl_weight), &r.sums, sink).is_break() {
                break;
            }
        }
        st
    }

    /// Hold-out loss of the stateful model: the hold-out runs in TBPTT lanes, z = mu.
    fn stateful_loss(&mut self, model: &GruVae, eng: &mut Engine, hold: &[usize]) -> f64 {
        let o = self.opts;
        let sched = LaneSchedule::new(hold, self.lens, o.window, o.batch);
        let mut carry = LaneCarry::new(model, o.batch);
        let (mut sse, mut kl, mut n) = (0.0, 0.0, 0usize);
        for row in sched.steps() {
            let (b, h0) = carry.gather(row, self.runs, self.f, o.window, &mut self.batch_buf);
            let r = eng.step(model, &self.batch_buf, b, o.window, None, Some(&h0), o.kl_weight, false);
            carry.scatter(&r.h_final);
            sse += r.sums.sse;
            kl += r.sums.kl;
            n += b;
        }
        Norm::new(n, o.window, self.f, o.kl_weight).loss(&LossSums { sse, kl })
    }
}

/// Per-lane hidden states of a TBPTT epoch: `[lanes][2 * layers * H]`.
struct LaneCarry {
    state: Vec<Vec<f32>>,
    h: usize,
    groups: usize,
    active: Vec<usize>,
}

impl LaneCarry {
    fn new(m: &GruVae, lanes: usize) -> Self {
        let h = m.config.hidden;
        let groups = 2 * m.config.layers;
        LaneCarry { state: vec![vec![0.0; groups * h]; lanes], h, groups, active: Vec::new() }
    }

    /// Builds the batch of the active lanes and their initial states `[2 * layers, b, H]`
    /// (zero for lanes that reset). Returns `(b, h0)`.
    fn gather(
        &mut self,
        row: &[Option<windows::LaneWindow>],
        runs: &[&[f32]],
        f: usize,
        window: usize,
        buf: &mut Vec<f32>,
    ) -> (usize, Vec<f32>) {
        self.active = row.iter().enumerate().filter(|(_, w)| w.is_some()).map(|(i, _)| i).collect();
        let b = self.active.len();
        let refs: Vec<WindowRef> = self
            .active
            .iter()
            .map(|&i| {
                let w = row[i].expect("active lane");
                WindowRef { run: w.run, start: w.start }
            })
            .collect();
        windows::fill_batch(runs, f, window, &refs, buf);
        let h = self.h;
        let mut h0 = vec![0f32; self.groups * b * h];
        for (k, &lane) in self.active.iter().enumerate() {
            if row[lane].is_some_and(|w| w.reset) {
                continue;
            }
            for g in 0..self.groups {
                h0[(g * b + k) * h..(g * b + k + 1) * h].copy_from_slice(&self.state[lane][g * h..(g + 1) * h]);
            }
        }
        (b, h0)
    }

    /// Stores the final states `[2 * layers, b, H]` of the last gathered lanes (detached carry).
    fn scatter(&mut self, h_final: &[f32]) {
        let b = self.active.len();
        let h = self.h;
        for (k, &lane) in self.active.iter().enumerate() {
            for g in 0..self.groups {
                self.state[lane][g * h..(g + 1) * h].copy_from_slice(&h_final[(g * b + k) * h..(g * b + k + 1) * h]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::GruVaeConfig;

    fn opts(mode: Mode) -> TrainOptions {
        TrainOptions {
            mode,
            window: 8,
            hop: 1,
            batch: 16,
            lr: 5e-3,
            kl_weight: 0.01,
            max_epochs: 12,
            patience: 3,
            min_delta: 0.0,
            holdout_fraction: 0.25,
            max_windows_per_epoch: Some(200),
            seed: 3,
            threads: 2,
        }
    }

    /// Four runs of smooth two-channel signals (a sine and its phase-shifted copy).
    fn data() -> Vec<Vec<f32>> {
        (0..4)
            .map(|r| {
                (0..120)
                    .flat_map(|t| {
                        let x = t as f32 * 0.2 + r as f32;
                        [x.sin(), (x + 1.0).sin() * 0.5]
                    })
                    .collect()
            })
            .collect()
    }

    /// A training context over `runs` (two features each, of lengths `lens`), for measuring losses.
    fn test_ctx<'a>(runs: &'a [&'a [f32]], lens: &'a [usize], opts: &'a TrainOptions) -> Ctx<'a> {
        Ctx { runs, lens, f: 2, opts, rehearsal: None, batch_buf: Vec::new(), eps: Vec::new() }
    }

    fn model() -> GruVae {
        GruVae::new(GruVaeConfig { features: 2, hidden: 16, latent: 2, layers: 1 }, 1).unwrap()
    }

    #[test]
    fn holdout_split_is_whole_runs_and_seeded() {
        let (a, b) = holdout_split(10, 0.2, 1);
        assert_eq!((a.len(), b.len()), (8, 2));
        assert!(a.iter().all(|x| !b.contains(x)));
        assert_eq!(holdout_split(10, 0.2, 1), (a, b));
        assert_eq!(holdout_split(1, 0.5, 0).1.len(), 0, "a single run is never held out");
        assert_eq!(holdout_split(3, 0.01, 0).1.len(), 1, "at least one run");
        assert_eq!(holdout_split(3, 0.99, 0).1.len(), 2, "never all runs");
    }

    #[test]
    fn loss_goes_down_and_training_is_deterministic() {
        let d = data();
        let runs: Vec<&[f32]> = d.iter().map(|r| r.as_slice()).collect();
        for mode in [Mode::Stateless, Mode::Stateful] {
            let o = opts(mode);
            let a = train(model(), &runs, &o, &()).unwrap();
            let first = a.history[0].train_loss;
            let last = a.history.last().unwrap().train_loss;
            assert!(last < 0.7 * first, "{mode:?}: loss {first} -> {last}");
            assert_eq!(a.holdout_runs.len(), 1);
            let b = train(model(), &runs, &o, &()).unwrap();
            assert_eq!(a.model.params, b.model.params, "{mode:?}: same seed, same bytes");
            let c = train(model(), &runs, &TrainOptions { seed: 4, ..o.clone() }, &()).unwrap();
            assert_ne!(a.model.params, c.model.params);
        }
    }

    #[test]
    fn early_stopping_restores_the_best_epoch() {
        let d = data();
        let runs: Vec<&[f32]> = d.iter().map(|r| r.as_slice()).collect();
        // A learning rate high enough that the hold-out loss stops improving early.
        let o = TrainOptions { lr: 0.05, max_epochs: 40, patience: 2, ..opts(Mode::Stateless) };
        let out = train(model(), &runs, &o, &()).unwrap();
        assert!(
            out.stopped_early,
            "expected early stop in 40 epochs: {:?}",
            out.history.iter().map(|h| h.holdout_loss).collect::<Vec<_>>()
        );
        let best = out.history.iter().map(|h| h.holdout_loss.unwrap()).fold(f64::INFINITY, f64::min);
        assert_eq!(out.history[out.best_epoch - 1].holdout_loss.unwrap(), best);
        assert_eq!(out.history.len(), out.best_epoch + o.patience);
        // The restored weights reproduce the best epoch's hold-out loss.
        let mut eng = Engine::new(2);
        let mut ctx = test_ctx(&runs, &[120; 4], &o);
        let hw = windows::stateless_windows(&[120], 8, 1)
            .into_iter()
            .map(|w| WindowRef { run: out.holdout_runs[0] as u32, ..w })
            .collect::<Vec<_>>();
        let again = ctx.stateless_loss(&out.model, &mut eng, &hw);
        assert!((again - best).abs() < 1e-9 * best.max(1.0), "{again} vs {best}");
    }

    #[test]
    fn cancellation_keeps_best_so_far() {
        let d = data();
        let runs: Vec<&[f32]> = d.iter().map(|r| r.as_slice()).collect();
        let flag = std::sync::atomic::AtomicBool::new(true);
        let out = train(model(), &runs, &opts(Mode::Stateless), &crate::progress::Cancel(&flag)).unwrap();
        assert_eq!(out.stopped, Some(Stop::Interrupted));
        assert!(out.history.is_empty());
        assert_eq!(out.model.params, model().params);
        // A sink that stops at the end of epoch 2 (as a pruner does) keeps two epochs.
        struct PruneAt2;
        impl Sink for PruneAt2 {
            fn event(&self, e: &Event<'_>) -> ControlFlow<Stop> {
                match e {
                    Event::EpochEnd { record, .. } if record.epoch == 2 => ControlFlow::Break(Stop::Pruned),
                    _ => ControlFlow::Continue(()),
                }
            }
        }
        let out = train(model(), &runs, &opts(Mode::Stateless), &PruneAt2).unwrap();
        assert_eq!((out.stopped, out.history.len()), (Some(Stop::Pruned), 2));
    }

    #[test]
    fn rehearsal_teaches_the_rehearsed_runs_and_share_zero_is_plain_training() {
        let d = data();
        let runs: Vec<&[f32]> = d.iter().map(|r| r.as_slice()).collect();
        // Rehearsal runs of another shape: a faster, larger wave and its square.
        let other: Vec<Vec<f32>> = (0..3)
            .map(|r| {
                (0..120)
                    .flat_map(|t| {
                        let x = t as f32 * 0.9 + r as f32;
                        [1.5 * x.cos(), x.cos() * x.cos() - 0.5]
                    })
                    .collect()
            })
            .collect();
        let other_runs: Vec<&[f32]> = other.iter().map(|r| r.as_slice()).collect();
        let o = TrainOptions { max_epochs: 20, patience: 20, ..opts(Mode::Stateless) };
        let plain = train(model(), &runs, &o, &()).unwrap();
        let none = Rehearsal { runs: &other_runs, share: 0.0 };
        let zero = train_rehearsing(model(), &runs, Some(none), &o, &()).unwrap();
        assert_eq!(plain.model.params, zero.model.params, "share 0 is plain training, bit for bit");
        let half = Rehearsal { runs: &other_runs, share: 0.5 };
        let a = train_rehearsing(model(), &runs, Some(half), &o, &()).unwrap();
        let b = train_rehearsing(model(), &runs, Some(half), &o, &()).unwrap();
        assert_eq!(a.model.params, b.model.params, "same seed, same bytes");
        assert_eq!(a.holdout_runs, plain.holdout_runs, "the hold-out is the trained runs' alone");
        assert_eq!(a.history[0].windows, plain.history[0].windows, "the epoch keeps its size");
        // The rehearsed model reconstructs the rehearsal runs far better than the plain one.
        let mut eng = Engine::new(2);
        let mut ctx = test_ctx(&other_runs, &[120; 3], &o);
        let wins = windows::stateless_windows(&[120; 3], 8, 1);
        let (with, without) =
            (ctx.stateless_loss(&a.model, &mut eng, &wins), ctx.stateless_loss(&plain.model, &mut eng, &wins));
        assert!(with < 0.5 * without, "rehearsed {with} vs plain {without}");
    }

    #[test]
    fn rehearsal_errors() {
        let d = data();
        let runs: Vec<&[f32]> = d.iter().map(|r| r.as_slice()).collect();
        let odd = vec![0f32; 2 * 20 + 1];
        let bad: Vec<&[f32]> = vec![&odd];
        let r = |runs, share| Some(Rehearsal { runs, share });
        let o = opts(Mode::Stateless);
        let e = train_rehearsing(model(), &runs, r(&runs, 0.3), &opts(Mode::Stateful), &()).unwrap_err();
        assert_eq!(e, TrainError::RehearsalStateful);
        for share in [1.0, -0.1, f64::NAN] {
            let e = train_rehearsing(model(), &runs, r(&runs, share), &o, &()).unwrap_err();
            assert!(matches!(e, TrainError::RehearsalShare { .. }), "{share}: {e}");
        }
        let e = train_rehearsing(model(), &runs, r(&bad, 0.3), &o, &()).unwrap_err();
        assert_eq!(e, TrainError::RehearsalShape { run: 0, found: 41, features: 2 });
    }

    #[test]
    fn errors() {
        let short = vec![0f32; 2 * 5];
        let runs: Vec<&[f32]> = vec![&short];
        let e = train(model(), &runs, &opts(Mode::Stateless), &()).unwrap_err();
        assert_eq!(e, TrainError::NoWindows { window: 8 });
    }
}
