//! The tree-structured Parzen estimator (TPE) sampler, as Optuna's `TPESampler` with its
//! defaults (univariate).
//!
//! TPE splits the finished trials into a small *good* set (the best `gamma(n)`) and the rest,
//! fits a Parzen density to each, l(x) on the good and g(x) on the rest, and proposes the point
//! that maximises l(x)/g(x) among `n_ei_candidates` draws from l(x): that ratio is monotone in
//! the expected improvement of Bergstra et al. (2011). Every parameter is modelled and chosen
//! on its own (univariate), which is Optuna's default and works well for a handful of weakly
//! coupled hyper-parameters like checkup's.
//!
//! How trial states enter the history:
//! * COMPLETE trials with a finite value are ranked; the best `gamma(n)` form the good set,
//!   the others the bad set.
//! * PRUNED trials always go to the bad set: they were stopped because they looked worse than
//!   the median, which is evidence against their region but not a value to rank. (Optuna may
//!   promote pruned trials into the good set while fewer COMPLETE trials exist than `gamma(n)`;
//!   here the good set is simply smaller then.)
//! * FAILED trials are ignored: a crash (out of memory, a NaN loss, a killed process) says
//!   nothing reliable about the objective, and failed trials are re-run.
//! * RUNNING trials are ignored, unless `constant_liar` is set: then they join the bad set, so
//!   that parallel workers do not all propose the same point (Optuna's constant liar).
//!
//! `n` (for `gamma(n)` and the start-up phase) counts the COMPLETE and PRUNED trials (plus
//! RUNNING ones under `constant_liar`).
//!
//! Determinism: the parameters of trial `number` are a pure function of (`seed`, `number`,
//! the history), since each parameter draws from its own ChaCha stream keyed by seed, parameter
//! name and trial number, and the history is put in trial-number order before use.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::parzen::{CategoricalParzen, NumericParzen, ParzenSettings};
use super::space::{Distribution, ParamValue, Params, SearchSpace, SpaceError};
use super::trial::{Direction, Trial, TrialState};

/// Errors of the sampler: bad settings or an invalid space.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TpeError {
    #[error("TPE setting {name}: {reason}")]
    InvalidSettings { name: &'static str, reason: String },
    #[error(transparent)]
    Space(#[from] SpaceError),
}

/// Sampler settings; the defaults are Optuna's `TPESampler()` defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TpeSettings {
    /// Seed of every random draw.
    pub seed: u64,
    /// Trials sampled uniformly at random before TPE takes over (10).
    pub n_startup_trials: usize,
    /// Candidates drawn from l(x) per parameter, of which the best l/g is taken (24).
    pub n_ei_candidates: usize,
    /// Weight of the prior kernel relative to one observation (1.0).
    pub prior_weight: f64,
    /// Lower-bound bandwidths at `range / min(100, n + 2)` (true).
    pub consider_magic_clip: bool,
    /// Let the outermost kernels' bandwidth include the gap to the bound (false).
    pub consider_endpoints: bool,
    /// Treat RUNNING trials as bad observations, for parallel workers (false).
    pub constant_liar: bool,
}

impl Default for TpeSettings {
    fn default() -> Self {
        Self {
            seed: 0,
            n_startup_trials: 10,
            n_ei_candidates: 24,
            prior_weight: 1.0,
            consider_magic_clip: true,
            consider_endpoints: false,
            constant_liar: false,
        }
    }
}

impl TpeSettings {
    /// Defaults with the given seed.
    pub fn with_seed(seed: u64) -> Self {
        Self { seed, ..Self::default() }
    }

    /// A pure random search (the start-up phase never ends): the baseline TPE must beat.
    pub fn random(seed: u64) -> Self {
        Self { seed, n_startup_trials: usize::MAX, ..Self::default() }
    }

    fn validate(&self) -> Result<(), TpeError> {
        if !(self.prior_weight.is_finite() && self.prior_weight > 0.0) {
            return Err(TpeError::InvalidSettings {
                name: "prior_weight",
                reason: format!("must be positive and finite, got {}", self.prior_weight),
            });
        }
        if self.n_ei_candidates == 0 {
            return Err(TpeError::InvalidSettings { name: "n_ei_candidates", reason: "must be at least 1".into() });
        }
        Ok(())
    }
}

/// Size of the good set for `n` observations: `min(ceil(0.1 n), 25)` (Optuna's default gamma).
pub fn gamma(n: usize) -> usize {
    n.div_ceil(10).min(25)
}

/// Weights of `n` observations in trial-number order (Optuna's default): all 1 up to 25; beyond,
/// the newest 25 weigh 1 and the older ones ramp linearly from `1/n` up to 1, so a long study
/// slowly forgets its early, random trials.
pub fn observation_weights(n: usize) -> Vec<f64> {
    if n < 25 {
        return vec![1.0; n];
    }
    let ramp = n - 25;
    let start = 1.0 / n as f64;
    let mut w: Vec<f64> = (0..ramp)
        .map(|i| if ramp == 1 { start } else { start + (1.0 - start) * i as f64 / (ramp - 1) as f64 })
        .collect();
    w.extend(std::iter::repeat_n(1.0, 25));
    w
}

/// 64-bit FNV-1a, to give each parameter name its own random stream (std's hasher is not
/// guaranteed stable across releases).
fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The TPE sampler. Stateless apart from its settings: everything it knows comes from the
/// history passed to [`TpeSampler::sample`].
#[derive(Debug, Clone)]
pub struct TpeSampler {
    settings: TpeSettings,
}

impl TpeSampler {
    /// Checks the settings.
    pub fn new(settings: TpeSettings) -> Result<Self, TpeError> {
        settings.validate()?;
        Ok(Self { settings })
    }

    pub fn settings(&self) -> &TpeSettings {
        &self.settings
    }

    fn rng(&self, name: &str, number: u64) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::seed_from_u64(self.settings.seed ^ fnv1a(name));
        rng.set_stream(number);
        rng
    }

    /// Proposes the parameters of trial `number` from `history` (any order; trials with
    /// parameters outside `space` and the trial `number` itself are ignored).
    pub fn sample(
        &self,
        space: &SearchSpace,
        history: &[Trial],
        number: u64,
        direction: Direction,
    ) -> Result<Params, TpeError> {
        space.validate()?;
        let mut considered: Vec<&Trial> = history
            .iter()
            .filter(|t| t.number != number && space.contains(&t.params))
            .filter(|t| match t.state {
                TrialState::Complete => t.value.is_some_and(f64::is_finite),
                TrialState::Pruned => true,
                TrialState::Running => self.settings.constant_liar,
                TrialState::Failed => false,
            })
            .collect();
        considered.sort_by_key(|t| t.number);

        if considered.len() < self.settings.n_startup_trials {
            return Ok(space
                .iter()
                .map(|(name, d)| (name.to_owned(), sample_random(d, &mut self.rng(name, number))))
                .collect());
        }

        let mut complete: Vec<&Trial> =
            considered.iter().copied().filter(|t| t.state == TrialState::Complete).collect();
        complete.sort_by(|a, b| {
            direction
                .cmp_best_first(a.value.unwrap_or(f64::NAN), b.value.unwrap_or(f64::NAN))
                .then(a.number.cmp(&b.number))
        });
        let n_below = gamma(considered.len()).min(complete.len());
        let mut below: Vec<&Trial> = complete[..n_below].to_vec();
        below.sort_by_key(|t| t.number);
        let above: Vec<&Trial> =
            considered.iter().copied().filter(|t| !below.iter().any(|b| b.number == t.number)).collect();

        let ps = ParzenSettings {
            prior_weight: self.settings.prior_weight,
            consider_magic_clip: self.settings.consider_magic_clip,
            consider_endpoints: self.settings.consider_endpoints,
        };
        let mut out = Params::new();
        for (name, d) in space.iter() {
            let mut rng = self.rng(name, number);
            let values = |set: &[&Trial]| -> Vec<ParamValue> { set.iter().map(|t| t.params[name].clone()).collect() };
            let v = sample_tpe(d, &values(&below), &values(&above), self.settings.n_ei_candidates, ps, &mut rng);
            out.insert(name.to_owned(), v);
        }
        Ok(out)
    }
}

/// How a numeric distribution maps onto the estimator's axis.
struct Axis {
    low: f64,
    high: f64,
    log: bool,
    /// Int without log: discrete masses on the stretched axis.
    discrete: bool,
    int: Option<(i64, i64)>,
}

impl Axis {
    fn of(d: &Distribution) -> Option<Axis> {
        match *d {
            Distribution::Categorical { .. } => None,
            Distribution::Float { low, high, log } => Some(Axis {
                low: if log { low.ln() } else { low },
                high: if log { high.ln() } else { high },
                log,
                discrete: false,
                int: None,
            }),
            Distribution::Int { low, high, log } => {
                let (l, h) = (low as f64 - 0.5, high as f64 + 0.5);
                Some(Axis {
                    low: if log { l.ln() } else { l },
                    high: if log { h.ln() } else { h },
                    log,
                    discrete: !log,
                    int: Some((low, high)),
                })
            }
        }
    }

    fn axis_of(&self, v: &ParamValue) -> f64 {
        let x = match v {
            ParamValue::Int(i) => *i as f64,
            ParamValue::Float(f) => *f,
            ParamValue::Str(_) => f64::NAN,
        };
        if self.log { x.ln() } else { x }
    }

    /// Maps an axis point back to a value of the distribution (rounded for ints, clamped so
    /// float rounding in exp/ln never leaves the bounds).
    fn value_at(&self, y: f64, d: &Distribution) -> ParamValue {
        let x = if self.log { y.exp() } else { y };
        match (self.int, d) {
            (Some((lo, hi)), _) => ParamValue::Int((x.round() as i64).clamp(lo, hi)),
            (None, Distribution::Float { low, high, .. }) => ParamValue::Float(x.clamp(*low, *high)),
            _ => ParamValue::Float(x),
        }
    }
}

/// The only value of a distribution with a single point, if so.
fn single_value(d: &Distribution) -> Option<ParamValue> {
    match d {
        Distribution::Categorical { choices } if choices.len() == 1 => Some(choices[0].clone()),
        Distribution::Int { low, high, .. } if low == high => Some(ParamValue::Int(*low)),
        Distribution::Float { low, high, .. } if low == high => Some(ParamValue::Float(*low)),
        _ => None,
    }
}

/// A uniform draw (log-uniform for log parameters), as Optuna's `RandomSampler`.
fn sample_random(d: &Distribution, rng: &mut ChaCha8Rng) -> ParamValue {
    if let Some(v) = single_value(d) {
        return v;
    }
    match d {
        Distribution::Categorical { choices } => choices[rng.random_range(0..choices.len())].clone(),
        Distribution::Int { low, high, log: false } => ParamValue::Int(rng.random_range(*low..=*high)),
        _ => {
            let axis = Axis::of(d).expect("numeric distribution");
            let y = rng.random_range(axis.low..=axis.high);
            axis.value_at(y, d)
        }
    }
}

/// Draws `n_cand` candidates from l (fitted on `below`) and returns the one with the largest
/// log l - log g (g fitted on `above`); the first wins a tie.
fn sample_tpe(
    d: &Distribution,
    below: &[ParamValue],
    above: &[ParamValue],
    n_cand: usize,
    ps: ParzenSettings,
    rng: &mut ChaCha8Rng,
) -> ParamValue {
    if let Some(v) = single_value(d) {
        return v;
    }
    let wb = observation_weights(below.len());
    let wa = observation_weights(above.len());
    match d {
        Distribution::Categorical { choices } => {
            let idx = |vals: &[ParamValue]| -> Vec<usize> {
                vals.iter().map(|v| choices.iter().position(|c| c == v).unwrap_or(0)).collect()
            };
            let l = CategoricalParzen::new(&idx(below), &wb, choices.len(), ps);
            let g = CategoricalParzen::new(&idx(above), &wa, choices.len(), ps);
            let best = best_of(n_cand, rng, |r| {
                let i = l.sample(r);
                (i, l.log_pdf(i) - g.log_pdf(i))
            });
            choices[best].clone()
        }
        _ => {
            let axis = Axis::of(d).expect("numeric distribution");
            let obs = |vals: &[ParamValue]| -> Vec<f64> { vals.iter().map(|v| axis.axis_of(v)).collect() };
            let l = NumericParzen::new(&obs(below), &wb, axis.low, axis.high, axis.discrete, ps);
            let g = NumericParzen::new(&obs(above), &wa, axis.low, axis.high, axis.discrete, ps);
            best_of(n_cand, rng, |r| {
                let v = axis.value_at(l.sample(r), d);
                let y = axis.axis_of(&v);
                let score = l.log_pdf(y) - g.log_pdf(y);
                (v, score)
            })
        }
    }
}

/// Draws `n` candidates with `draw` (value, score) and keeps the first with the highest score.
fn best_of<T, F>(n: usize, rng: &mut ChaCha8Rng, mut draw: F) -> T
where
    F: FnMut(&mut ChaCha8Rng) -> (T, f64),
{
    let (mut best, mut best_score) = draw(rng);
    for _ in 1..n {
        let (v, s) = draw(rng);
        // NaN scores (impossible with finite bounds, kept safe) never win.
        if s > best_score || best_score.is_nan() {
            best = v;
            best_score = s;
        }
    }
    best
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::tune::ParamsExt;
    use crate::tune::trial::Owner;

    /// A finished trial for in-memory histories.
    pub(crate) fn finished(number: u64, params: Params, state: TrialState, value: Option<f64>) -> Trial {
        Trial {
            number,
            state,
            params,
            value,
            attrs: serde_json::json!({}),
            intermediate: Default::default(),
            started_unix: 0.0,
            finished_unix: None,
            duration_s: None,
            owner: Owner { host: "test".into(), pid: 0 },
            message: None,
        }
    }

    /// Runs `budget` trials of `f` with the sampler in memory; returns the history.
    pub(crate) fn run(
        space: &SearchSpace,
        settings: TpeSettings,
        dir: Direction,
        budget: u64,
        f: impl Fn(&Params) -> f64,
    ) -> Vec<Trial> {
        let s = TpeSampler::new(settings).unwrap();
        let mut h = Vec::new();
        for n in 0..budget {
            let p = s.sample(space, &h, n, dir).unwrap();
            assert!(space.contains(&p), "{p:?}");
            let v = f(&p);
            h.push(finished(n, p, TrialState::Complete, Some(v)));
        }
        h
    }

    fn best(h: &[Trial], dir: Direction) -> f64 {
        h.iter().map(|t| t.value.unwrap()).reduce(|a, b| if dir.better(b, a) { b } else { a }).unwrap()
    }

    #[test]
    fn gamma_and_weights_follow_optuna_defaults() {
        assert_eq!([0, 1, 10, 11, 50, 240, 250, 1000].map(gamma), [0, 1, 1, 2, 5, 24, 25, 25]);
        assert_eq!(observation_weights(3), [1.0; 3]);
        let w = observation_weights(30);
        assert_eq!(w.len(), 30);
        assert!((w[0] - 1.0 / 30.0).abs() < 1e-12);
        assert_eq!(w[4], 1.0);
        assert!(w[..5].windows(2).all(|p| p[0] < p[1]));
        assert!(w[5..].iter().all(|&x| x == 1.0));
        assert_eq!(observation_weights(26)[0], 1.0 / 26.0);
    }

    /// Negative Branin on x1 in [-5, 10], x2 in [0, 15]; maximum -0.397887 at three points.
    pub(crate) fn neg_branin(p: &Params) -> f64 {
        use std::f64::consts::PI;
        let x1 = p.get_f64("x1").unwrap();
        let x2 = p.get_f64("x2").unwrap();
        let b = 5.1 / (4.0 * PI * PI);
        let c = 5.0 / PI;
        let t = 1.0 / (8.0 * PI);
        -((x2 - b * x1 * x1 + c * x1 - 6.0).powi(2) + 10.0 * (1.0 - t) * x1.cos() + 10.0)
    }

    /// A shifted, rotated quadratic with a narrow valley: optimum 0 at (1.3, -2.1), the valley
    /// 20 times narrower across than along, at 30 degrees to the axes. Maximised (negated).
    pub(crate) fn neg_narrow_quadratic(p: &Params) -> f64 {
        let (dx, dy) = (p.get_f64("x1").unwrap() - 1.3, p.get_f64("x2").unwrap() + 2.1);
        let (s, c) = 30f64.to_radians().sin_cos();
        let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
        -(u * u + 400.0 * v * v)
    }

    fn square_space() -> SearchSpace {
        SearchSpace::new().float("x1", -5.0, 5.0, false).unwrap().float("x2", -5.0, 5.0, false).unwrap()
    }

    fn branin_space() -> SearchSpace {
        SearchSpace::new().float("x1", -5.0, 10.0, false).unwrap().float("x2", 0.0, 15.0, false).unwrap()
    }

    /// Mean best value of TPE and of random search over `seeds` seeds (40 trials each), and on
    /// how many seeds TPE found the better optimum.
    fn compare(space: &SearchSpace, dir: Direction, f: fn(&Params) -> f64, seeds: u64) -> (f64, f64, usize) {
        let (mut t, mut r, mut wins) = (0.0, 0.0, 0);
        for seed in 0..seeds {
            let a = best(&run(space, TpeSettings::with_seed(seed), dir, 40, f), dir);
            let b = best(&run(space, TpeSettings::random(seed), dir, 40, f), dir);
            t += a;
            r += b;
            wins += usize::from(dir.better(a, b));
        }
        let out = (t / seeds as f64, r / seeds as f64, wins);
        println!("TPE mean best {:.4}, random {:.4}, TPE better in {}/{seeds}", out.0, out.1, out.2);
        out
    }

    // Over 100 seeds (see `tpe_vs_random_over_100_seeds`) TPE wins about 70 % of the seeds on
    // both 2-d functions, as Optuna's univariate TPE does; 20 seeds and a 60 % bar keep the
    // test meaningful without resting on a lucky draw.
    #[test]
    fn tpe_beats_random_search_on_branin() {
        let (tpe, rnd, wins) = compare(&branin_space(), Direction::Maximize, neg_branin, 20);
        assert!(tpe > rnd && wins >= 12, "TPE mean best {tpe:.4}, random {rnd:.4}, TPE better in {wins}/20");
    }

    #[test]
    fn tpe_beats_random_search_on_narrow_rotated_quadratic() {
        let (tpe, rnd, wins) = compare(&square_space(), Direction::Maximize, neg_narrow_quadratic, 20);
        assert!(tpe > rnd && wins >= 12, "TPE mean best {tpe:.4}, random {rnd:.4}, TPE better in {wins}/20");
    }

    /// A mixed space: a categorical (only "b" is good), a log float with its optimum at 1e-3 on
    /// a log scale, and a small int. Minimised.
    fn mixed(p: &Params) -> f64 {
        let cat = match p.get_str("opt").unwrap() {
            "b" => 0.0,
            "a" => 1.0,
            _ => 2.0,
        };
        let lr = (p.get_f64("lr").unwrap().log10() + 3.0).powi(2);
        let n = (p.get_i64("layers").unwrap() - 6) as f64;
        cat + lr + 0.1 * n * n
    }

    fn mixed_space() -> SearchSpace {
        SearchSpace::new()
            .categorical("opt", ["a", "b", "c", "d"])
            .unwrap()
            .float("lr", 1e-6, 1e-1, true)
            .unwrap()
            .int("layers", 1, 12, false)
            .unwrap()
    }

    #[test]
    fn tpe_beats_random_search_on_mixed_categorical_log_int_space() {
        let space = mixed_space();
        let (tpe, rnd, wins) = compare(&space, Direction::Minimize, mixed, 20);
        assert!(tpe < rnd && wins >= 13, "TPE mean best {tpe:.4}, random {rnd:.4}, TPE better in {wins}/20");
        // After start-up, TPE mostly proposes the good category; random would pick "b" a
        // quarter of the time (50 of 200 late trials).
        let mut good_cat = 0;
        for seed in 0..10 {
            let h = run(&space, TpeSettings::with_seed(seed), Direction::Minimize, 40, mixed);
            good_cat += h[20..].iter().filter(|t| t.params.get_str("opt").unwrap() == "b").count();
        }
        assert!(good_cat > 100, "good category in {good_cat}/200 late trials");
    }

    /// The figures behind the two comparisons above, over 100 seeds (run with `--ignored`).
    #[test]
    #[ignore = "statistics over 100 seeds; run by hand"]
    fn tpe_vs_random_over_100_seeds() {
        type Objective = fn(&Params) -> f64;
        let cases: [(&str, SearchSpace, Direction, Objective); 3] = [
            ("neg_branin", branin_space(), Direction::Maximize, neg_branin),
            ("narrow_quadratic", square_space(), Direction::Maximize, neg_narrow_quadratic),
            ("mixed", mixed_space(), Direction::Minimize, mixed),
        ];
        for (name, space, dir, f) in cases {
            for budget in [40, 60] {
                let (mut t, mut r, mut wins) = (0.0, 0.0, 0);
                for seed in 0..100 {
                    let a = best(&run(&space, TpeSettings::with_seed(seed), dir, budget, f), dir);
                    let b = best(&run(&space, TpeSettings::random(seed), dir, budget, f), dir);
                    t += a;
                    r += b;
                    wins += usize::from(dir.better(a, b));
                }
                println!(
                    "{name}: {budget} trials, 100 seeds: TPE mean best {:.4}, random {:.4}, TPE better in {wins}/100",
                    t / 100.0,
                    r / 100.0
                );
            }
        }
    }

    #[test]
    fn same_seed_same_sequence_other_seed_differs() {
        let space = SearchSpace::paper();
        let f = |p: &Params| p.get_f64("kl_weight").unwrap() - p.get_f64("lr").unwrap().log10();
        let a = run(&space, TpeSettings::with_seed(7), Direction::Maximize, 25, f);
        let b = run(&space, TpeSettings::with_seed(7), Direction::Maximize, 25, f);
        let c = run(&space, TpeSettings::with_seed(8), Direction::Maximize, 25, f);
        let params = |h: &[Trial]| h.iter().map(|t| t.params.clone()).collect::<Vec<_>>();
        assert_eq!(params(&a), params(&b));
        assert_ne!(params(&a)[..10], params(&c)[..10]);
        // Start-up trials: all distinct and spread over the categoricals.
        let start = params(&a)[..10].to_vec();
        for i in 0..10 {
            for j in 0..i {
                assert_ne!(start[i], start[j]);
            }
        }
        let windows: std::collections::BTreeSet<i64> = start.iter().map(|p| p.get_i64("window").unwrap()).collect();
        assert!(windows.len() >= 2);
    }

    #[test]
    fn sample_depends_on_history_not_on_its_order_or_failed_trials() {
        let space = branin_space();
        let h = run(&space, TpeSettings::with_seed(1), Direction::Maximize, 15, neg_branin);
        let s = TpeSampler::new(TpeSettings::with_seed(1)).unwrap();
        let p = s.sample(&space, &h, 15, Direction::Maximize).unwrap();
        let mut shuffled = h.clone();
        shuffled.reverse();
        assert_eq!(s.sample(&space, &shuffled, 15, Direction::Maximize).unwrap(), p);
        // A failed trial (even with a value) and a running one change nothing.
        let mut with_failed = h.clone();
        with_failed.push(finished(16, h[0].params.clone(), TrialState::Failed, Some(99.0)));
        with_failed.push(finished(17, h[1].params.clone(), TrialState::Running, None));
        assert_eq!(s.sample(&space, &with_failed, 15, Direction::Maximize).unwrap(), p);
        // ...but a new best complete trial (it enters the good set, so l(x) changes) does.
        let mut more = h.clone();
        more.push(finished(16, h[0].params.clone(), TrialState::Complete, Some(100.0)));
        assert_ne!(s.sample(&space, &more, 15, Direction::Maximize).unwrap(), p);
    }

    #[test]
    fn good_set_excludes_pruned_and_direction_matters() {
        // One parameter; trials near 0.9 are best when maximising x, pruned ones sit at 0.1.
        let space = SearchSpace::new().float("x", 0.0, 1.0, false).unwrap();
        let mut h = Vec::new();
        let p = |x: f64| {
            let mut m = Params::new();
            m.insert("x".into(), ParamValue::Float(x));
            m
        };
        for i in 0..20u64 {
            let x = 0.3 + 0.6 * i as f64 / 19.0;
            h.push(finished(i, p(x), TrialState::Complete, Some(x)));
        }
        for i in 20..30u64 {
            h.push(finished(i, p(0.1), TrialState::Pruned, Some(10.0)));
        }
        let s = TpeSampler::new(TpeSettings::with_seed(3)).unwrap();
        let mean = |dir: Direction| -> f64 {
            (30..60).map(|n| s.sample(&space, &h, n, dir).unwrap().get_f64("x").unwrap()).sum::<f64>() / 30.0
        };
        let up = mean(Direction::Maximize);
        let down = mean(Direction::Minimize);
        // Maximising proposes near the top; the pruned trials' large value did not count.
        assert!(up > 0.75, "maximise mean {up}");
        assert!(down < 0.5, "minimise mean {down}");
    }

    #[test]
    fn degenerate_and_int_log_distributions_stay_in_range() {
        let space = SearchSpace::new()
            .float("fixed", 2.0, 2.0, false)
            .unwrap()
            .int("units", 1, 1000, true)
            .unwrap()
            .categorical("only", ["x"])
            .unwrap();
        let h = run(&space, TpeSettings::with_seed(5), Direction::Maximize, 30, |p| {
            -(p.get_i64("units").unwrap() as f64 / 10.0).ln().abs()
        });
        assert!(h.iter().all(|t| t.params.get_f64("fixed") == Ok(2.0)));
        // The log-int optimum at 10 attracts the later trials.
        let late: Vec<i64> = h[15..].iter().map(|t| t.params.get_i64("units").unwrap()).collect();
        let near = late.iter().filter(|&&u| (3..=30).contains(&u)).count();
        assert!(near >= 8, "{late:?}");
    }

    #[test]
    fn invalid_settings_are_rejected() {
        let bad = TpeSettings { prior_weight: 0.0, ..TpeSettings::default() };
        assert!(matches!(TpeSampler::new(bad), Err(TpeError::InvalidSettings { name: "prior_weight", .. })));
        let bad = TpeSettings { n_ei_candidates: 0, ..TpeSettings::default() };
        assert!(TpeSampler::new(bad).is_err());
        let s = TpeSampler::new(TpeSettings::default()).unwrap();
        assert_eq!(s.sample(&SearchSpace::new(), &[], 0, Direction::Maximize), Err(TpeError::Space(SpaceError::Empty)));
    }
}
