//! The median pruner: stop a trial early when it is doing worse than the typical finished trial
//! was at the same step (Optuna's `MedianPruner`).
//!
//! Optional in checkup (off by default): training curves of a VAE do not predict the final
//! AUROC well, so pruning trades some risk of killing a late bloomer for shorter studies.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::trial::Direction;

/// Prune at step `s` when the trial's best intermediate value so far is worse than the median
/// of the COMPLETE trials' values at step `s`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct MedianPruner {
    /// No pruning until this many trials are COMPLETE (5): a median of one or two curves is
    /// noise.
    pub n_startup_trials: usize,
    /// No pruning before this step (0): the first epochs of every run look alike.
    pub n_warmup_steps: u64,
    /// No pruning at a step where fewer than this many COMPLETE trials reported a value (1).
    pub n_min_trials: usize,
}

impl Default for MedianPruner {
    fn default() -> Self {
        Self { n_startup_trials: 5, n_warmup_steps: 0, n_min_trials: 1 }
    }
}

/// Median with linear interpolation (the mean of the two middle values for an even count), of
/// a non-empty slice without NaN.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

impl MedianPruner {
    /// Whether to prune the trial with intermediate values `current` (by step), judged at its
    /// last reported step, given the intermediate values of the COMPLETE trials.
    ///
    /// NaN values of other trials are skipped; a trial whose every value so far is NaN is
    /// pruned (its training diverged).
    pub fn should_prune(
        &self,
        direction: Direction,
        current: &BTreeMap<u64, f64>,
        completed: &[&BTreeMap<u64, f64>],
    ) -> bool {
        let Some((&step, _)) = current.iter().next_back() else {
            return false;
        };
        if completed.len() < self.n_startup_trials || step < self.n_warmup_steps {
            return false;
        }
        let finite = current.values().copied().filter(|v| !v.is_nan());
        let best = match direction {
            Direction::Maximize => finite.fold(f64::NAN, f64::max),
            Direction::Minimize => finite.fold(f64::NAN, f64::min),
        };
        if best.is_nan() {
            return true;
        }
        let mut at_step: Vec<f64> =
            completed.iter().filter_map(|c| c.get(&step).copied()).filter(|v| !v.is_nan()).collect();
        if at_step.is_empty() || at_step.len() < self.n_min_trials {
            return false;
        }
        let m = median(&mut at_step);
        direction.better(m, best)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(v: &[f64]) -> BTreeMap<u64, f64> {
        v.iter().enumerate().map(|(i, &x)| (i as u64, x)).collect()
    }

    fn completed() -> Vec<BTreeMap<u64, f64>> {
        // At step 2 the completed values are 0.5, 0.6, 0.7, 0.8, 0.9: median 0.7.
        [0.5, 0.6, 0.7, 0.8, 0.9].iter().map(|&end| curve(&[0.1, end - 0.1, end, end])).collect()
    }

    #[test]
    fn prunes_below_median_keeps_above_when_maximising() {
        let c = completed();
        let refs: Vec<&BTreeMap<u64, f64>> = c.iter().collect();
        let p = MedianPruner::default();
        assert!(p.should_prune(Direction::Maximize, &curve(&[0.2, 0.3, 0.65]), &refs));
        assert!(!p.should_prune(Direction::Maximize, &curve(&[0.2, 0.3, 0.75]), &refs));
        // Best so far counts, not the last value: 0.72 at step 1 keeps it at step 2.
        assert!(!p.should_prune(Direction::Maximize, &curve(&[0.2, 0.72, 0.4]), &refs));
        // Equal to the median is not worse.
        assert!(!p.should_prune(Direction::Maximize, &curve(&[0.2, 0.3, 0.7]), &refs));
    }

    #[test]
    fn minimising_flips_the_comparison_and_even_counts_interpolate() {
        let c: Vec<_> = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0].iter().map(|&x| curve(&[x])).collect();
        let refs: Vec<&BTreeMap<u64, f64>> = c.iter().collect();
        let p = MedianPruner::default();
        // Median of 1..=6 is 3.5.
        assert!(p.should_prune(Direction::Minimize, &curve(&[3.6]), &refs));
        assert!(!p.should_prune(Direction::Minimize, &curve(&[3.4]), &refs));
        assert!(!p.should_prune(Direction::Maximize, &curve(&[3.6]), &refs));
    }

    #[test]
    fn startup_warmup_and_missing_steps_never_prune() {
        let c = completed();
        let refs: Vec<&BTreeMap<u64, f64>> = c.iter().collect();
        let bad = curve(&[0.0, 0.0, 0.0]);
        let p = MedianPruner::default();
        assert!(p.should_prune(Direction::Maximize, &bad, &refs));
        assert!(!p.should_prune(Direction::Maximize, &bad, &refs[..4]), "startup");
        let warm = MedianPruner { n_warmup_steps: 3, ..p };
        assert!(!warm.should_prune(Direction::Maximize, &bad, &refs), "warm-up");
        // No completed trial reached step 9.
        let long = curve(&[0.0; 10]);
        assert!(!p.should_prune(Direction::Maximize, &long, &refs));
        let strict = MedianPruner { n_min_trials: 6, ..p };
        assert!(!strict.should_prune(Direction::Maximize, &bad, &refs));
        assert!(!p.should_prune(Direction::Maximize, &BTreeMap::new(), &refs));
    }

    #[test]
    fn nan_curves_are_pruned_nan_references_skipped() {
        let mut c = completed();
        c.push(curve(&[f64::NAN, f64::NAN, f64::NAN]));
        let refs: Vec<&BTreeMap<u64, f64>> = c.iter().collect();
        let p = MedianPruner::default();
        assert!(p.should_prune(Direction::Maximize, &curve(&[f64::NAN, f64::NAN]), &refs));
        // The NaN reference is skipped: the median at step 2 stays 0.7.
        assert!(!p.should_prune(Direction::Maximize, &curve(&[0.1, f64::NAN, 0.71]), &refs));
        assert!(p.should_prune(Direction::Maximize, &curve(&[0.1, f64::NAN, 0.69]), &refs));
    }
}
