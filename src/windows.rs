//! Windows over runs, and batches of windows.
//!
//! * **Stateless** (the paper's `stl`): overlapping windows of length `W` with hop `h` (paper:
//!   1); a run of length `T` has `(T - W) / h + 1` of them. The hidden state lives only inside
//!   a window.
//! * **Stateful** (`stf`, TBPTT): non-overlapping windows of length `W` in order; the hidden state
//!   is carried from one window to the next of the same run and reset at the first window of each
//!   run. A trailing piece shorter than `W` is not trained on (scoring still covers it: stateful
//!   inference runs over the whole run).
//!
//! A window is only an index ([`WindowRef`], 8 bytes), never a copy: the paper's pre-training set
//! has 250 runs x 2 400 windows x 100 steps x 34 channels, 8 GB if materialised. Batches are
//! filled into one reused `[B, W, F]` buffer.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

crate::string_enum!(
    /// How the GRU-VAE sees a run (paper section 5, "state management").
    Mode {
        /// Independent windows of `model.window` steps, the hidden state reset for each.
        Stateless => "stateless",
        /// The whole run in order, the hidden state carried across truncated-BPTT chunks of
        /// `model.window` steps.
        Stateful => "stateful",
    }
);

/// One window: run index and first time step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct WindowRef {
    pub run: u32,
    pub start: u32,
}

/// Number of stateless windows of length `window` with hop `hop` in a run of `len` steps.
pub fn stateless_count(len: usize, window: usize, hop: usize) -> usize {
    if window == 0 || hop == 0 || len < window { 0 } else { (len - window) / hop + 1 }
}

/// Every stateless window of every run, run by run, in time order. `lens[i]` is run `i`'s length.
pub fn stateless_windows(lens: &[usize], window: usize, hop: usize) -> Vec<WindowRef> {
    let mut out = Vec::with_capacity(lens.iter().map(|&l| stateless_count(l, window, hop)).sum());
    for (r, &len) in lens.iter().enumerate() {
        for k in 0..stateless_count(len, window, hop) {
            out.push(WindowRef { run: r as u32, start: (k * hop) as u32 });
        }
    }
    out
}

/// One stateful window; `first` marks the first window of its run (reset the hidden state).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StatefulWindow {
    pub run: u32,
    pub start: u32,
    pub first: bool,
}

/// The non-overlapping windows of every run, in order (`len / window` per run).
pub fn stateful_windows(lens: &[usize], window: usize) -> Vec<StatefulWindow> {
    let mut out = Vec::new();
    if window == 0 {
        return out;
    }
    for (r, &len) in lens.iter().enumerate() {
        for k in 0..len / window {
            out.push(StatefulWindow { run: r as u32, start: (k * window) as u32, first: k == 0 });
        }
    }
    out
}

/// The RNG for an epoch's shuffle: a function of (seed, epoch) only, so an epoch's order does
/// not depend on how many random numbers earlier epochs drew.
pub fn epoch_rng(seed: u64, epoch: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(epoch.wrapping_add(1));
    rng
}

/// The windows of one epoch in shuffled order; with `cap`, a random subset of at most `cap`
/// windows (a different subset every epoch). Deterministic in `(seed, epoch)`.
pub fn epoch_order(windows: &[WindowRef], seed: u64, epoch: u64, cap: Option<usize>) -> Vec<WindowRef> {
    let mut v = windows.to_vec();
    let mut rng = epoch_rng(seed, epoch);
    v.shuffle(&mut rng);
    if let Some(c) = cap {
        v.truncate(c);
    }
    v
}

/// Copies the windows `refs` of `runs` (each `[T, F]`, already scaled) into `out` as
/// `[refs.len(), window, F]`, batch-major. `out` is resized as needed and reused across batches.
pub fn fill_batch(runs: &[&[f32]], f: usize, window: usize, refs: &[WindowRef], out: &mut Vec<f32>) {
    out.resize(refs.len() * window * f, 0.0);
    for (b, w) in refs.iter().enumerate() {
        let s = w.start as usize * f;
        out[b * window * f..(b + 1) * window * f].copy_from_slice(&runs[w.run as usize][s..s + window * f]);
    }
}

/// One lane's window in a stateful step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LaneWindow {
    pub run: u32,
    pub start: u32,
    /// The lane starts a new run here: its hidden state must be reset (zero).
    pub reset: bool,
}

/// The TBPTT schedule of one epoch: `lanes` parallel lanes, each working through whole runs in
/// order, window by window; when a lane's run ends it takes the next unassigned run (and resets).
/// Runs of different lengths therefore share a batch. Lanes with no run left are `None`.
///
/// `steps()[s][lane]` is what lane `lane` processes at step `s`.
#[derive(Debug, Clone)]
pub struct LaneSchedule {
    steps: Vec<Vec<Option<LaneWindow>>>,
}

impl LaneSchedule {
    /// `order`: the runs in the order lanes take them (shuffle it per epoch for training);
    /// `lens[r]`: run `r`'s length. Runs shorter than one window are skipped.
    pub fn new(order: &[usize], lens: &[usize], window: usize, lanes: usize) -> Self {
        let mut queue = order.iter().copied().filter(|&r| window > 0 && lens[r] >= window);
        let lanes = lanes.max(1);
        // (run, next window index, windows in run) per lane.
        let mut cur: Vec<Option<(usize, usize, usize)>> = vec![None; lanes];
        let mut steps = Vec::new();
        loop {
            let mut row = Vec::with_capacity(lanes);
            for slot in cur.iter_mut() {
                let mut reset = false;
                if slot.is_none_or(|(_, k, n)| k >= n) {
                    *slot = queue.next().map(|r| (r, 0, lens[r] / window));
                    reset = true;
                }
                row.push(slot.as_mut().map(|(r, k, _)| {
                    let w = LaneWindow { run: *r as u32, start: (*k * window) as u32, reset };
                    *k += 1;
                    w
                }));
            }
            if row.iter().all(Option::is_none) {
                break;
            }
            steps.push(row);
        }
        LaneSchedule { steps }
    }

    pub fn steps(&self) -> &[Vec<Option<LaneWindow>>] {
        &self.steps
    }

    /// Total number of windows scheduled.
    pub fn n_windows(&self) -> usize {
        self.steps.iter().map(|s| s.iter().flatten().count()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn stateless_counts_and_order() {
        assert_eq!(stateless_count(2500, 100, 1), 2401);
        assert_eq!(stateless_count(100, 100, 1), 1);
        assert_eq!(stateless_count(99, 100, 1), 0);
        assert_eq!(stateless_count(10, 3, 2), 4); // starts 0, 2, 4, 6
        let w = stateless_windows(&[5, 3, 2], 3, 1);
        assert_eq!(w.iter().map(|w| (w.run, w.start)).collect::<Vec<_>>(), vec![(0, 0), (0, 1), (0, 2), (1, 0)]);
    }

    #[test]
    fn stateful_windows_non_overlapping_with_reset_flags() {
        let w = stateful_windows(&[7, 3, 6], 3);
        let got: Vec<_> = w.iter().map(|w| (w.run, w.start, w.first)).collect();
        assert_eq!(got, vec![(0, 0, true), (0, 3, false), (1, 0, true), (2, 0, true), (2, 3, false)]);
    }

    #[test]
    fn epoch_order_is_a_deterministic_permutation() {
        let w = stateless_windows(&[50, 40], 5, 1);
        let a = epoch_order(&w, 7, 0, None);
        let b = epoch_order(&w, 7, 0, None);
        let c = epoch_order(&w, 7, 1, None);
        assert_eq!(a, b);
        assert_ne!(a, c);
        let mut sorted = a.clone();
        sorted.sort();
        assert_eq!(sorted, w, "every window exactly once");
        let capped = epoch_order(&w, 7, 0, Some(10));
        assert_eq!(capped.len(), 10);
        assert_eq!(capped.iter().collect::<HashSet<_>>().len(), 10);
    }

    #[test]
    fn batches_cover_every_window_once_and_copy_the_right_samples() {
        let f = 2;
        let runs: Vec<Vec<f32>> = vec![(0..20).map(|x| x as f32).collect(), (100..112).map(|x| x as f32).collect()];
        let refs: Vec<&[f32]> = runs.iter().map(|r| r.as_slice()).collect();
        let lens = [10, 6];
        let w = stateless_windows(&lens, 4, 1);
        let order = epoch_order(&w, 1, 0, None);
        let mut seen = HashSet::new();
        let mut buf = Vec::new();
        for chunk in order.chunks(3) {
            fill_batch(&refs, f, 4, chunk, &mut buf);
            assert_eq!(buf.len(), chunk.len() * 4 * f);
            for (b, wr) in chunk.iter().enumerate() {
                assert!(seen.insert(*wr));
                // first sample of the window, channel 0
                let expect = runs[wr.run as usize][wr.start as usize * f];
                assert_eq!(buf[b * 4 * f], expect);
                let last = runs[wr.run as usize][(wr.start as usize + 3) * f + 1];
                assert_eq!(buf[b * 4 * f + 3 * f + 1], last);
            }
        }
        assert_eq!(seen.len(), w.len());
    }

    #[test]
    fn lane_schedule_carries_and_resets() {
        // Runs of 3, 1, 2 windows (window 10) on 2 lanes.
        let lens = [30, 15, 20, 5];
        let s = LaneSchedule::new(&[0, 1, 2, 3], &lens, 10, 2);
        let lane = |l: usize| -> Vec<Option<(u32, u32, bool)>> {
            s.steps().iter().map(|row| row[l].map(|w| (w.run, w.start, w.reset))).collect()
        };
        assert_eq!(lane(0), vec![Some((0, 0, true)), Some((0, 10, false)), Some((0, 20, false))]);
        assert_eq!(lane(1), vec![Some((1, 0, true)), Some((2, 0, true)), Some((2, 10, false))]);
        assert_eq!(s.n_windows(), 6, "run 3 is shorter than a window and skipped");
        // Every stateful window exactly once.
        let all: HashSet<_> = s.steps().iter().flatten().flatten().map(|w| (w.run, w.start)).collect();
        let expect: HashSet<_> = stateful_windows(&lens, 10).iter().map(|w| (w.run, w.start)).collect();
        assert_eq!(all, expect);
    }
}
