//! The tree-structured Parzen estimator (TPE) sampler, as Optuna 5's `TPESampler` with its
//! defaults: multivariate, with the constant liar.
//!
//! TPE splits the finished trials into a small *good* set (the best `gamma(n)`) and the rest,
//! fits a Parzen density to each, l(x) on the good and g(x) on the rest, and proposes the point
//! that maximises l(x)/g(x) among `n_ei_candidates` draws from l(x): that ratio is monotone in
//! the expected improvement of Bergstra et al. (2011).
//!
//! Two ways to build l and g ([`TpeSettings::multivariate`]):
//! * **multivariate** (the default, as in Optuna 5): one joint estimator over all parameters,
//!   whose kernels are products over the parameters of one observation's kernels
//!   (`tune::parzen::JointParzen`); candidates are drawn and judged as whole points, so the
//!   sampler can follow a valley that couples parameters (a learning rate that must fall as the
//!   KL weight rises). Bandwidths follow Optuna 5's rule (neighbour gaps among the
//!   observations, the prior not among them).
//! * **univariate** (Optuna's old default): every parameter is modelled and chosen on its own,
//!   with the bandwidth rule of Optuna before version 3.x (the prior among the neighbours).
//!
//! How trial states enter the history (Optuna 5):
//! * COMPLETE trials with a finite value are ranked; the best `gamma(n)` form the good set,
//!   the others the bad set.
//! * PRUNED trials always go to the bad set: they were stopped because they looked worse than
//!   the median, which is evidence against their region but not a value to rank. (Optuna may
//!   promote pruned trials into the good set while fewer COMPLETE trials exist than `gamma(n)`;
//!   here the good set is simply smaller then.)
//! * FAILED trials are ignored: a crash (out of memory, a NaN loss, a killed process) says
//!   nothing reliable about the objective, and failed trials are re-run.
//! * RUNNING trials of other workers join the bad set when `constant_liar` is set (the
//!   default): a point being evaluated elsewhere is treated as if it had turned out badly, so
//!   that parallel workers do not all propose the same point. Without it they are ignored.
//!
//! `n` (for `gamma(n)` and the start-up phase) counts the COMPLETE and PRUNED trials only;
//! RUNNING trials never count (Optuna's rule since its pull request 4073).
//!
//! Determinism: the parameters of trial `number` are a pure function of (`seed`, `number`,
//! the history), since every draw comes from a ChaCha stream keyed by seed, parameter name (or
//! the joint draw's own key) and trial number, and the history is put in trial-number order
//! before use.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::parzen::{CategoricalParzen, DimKernels, JointParzen, NumericParzen, ParzenSettings};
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

/// Sampler settings; the defaults are Optuna 5's `TPESampler()` defaults.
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
    /// Treat other workers' RUNNING trials as bad observations (true).
    pub constant_liar: bool,
    /// One joint estimator over all parameters instead of one per parameter (true).
    pub multivariate: bool,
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
            constant_liar: true,
            multivariate: true,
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

    /// Optuna's old default: one estimator per parameter, no constant liar.
    pub fn univariate(seed: u64) -> Self {
        Self { seed, multivariate: false, constant_liar: false, ..Self::default() }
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
        let n_finished = considered.iter().filter(|t| t.state != TrialState::Running).count();

        if n_finished < self.settings.n_startup_trials {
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
        let n_below = gamma(n_finished).min(complete.len());
        let mut below: Vec<&Trial> = complete[..n_below].to_vec();
        below.sort_by_key(|t| t.number);
        let above: Vec<&Trial> =
            considered.iter().copied().filter(|t| !below.iter().any(|b| b.number == t.number)).collect();

        let ps = ParzenSettings {
            prior_weight: self.settings.prior_weight,
            consider_magic_clip: self.settings.consider_magic_clip,
            consider_endpoints: self.settings.consider_endpoints,
        };
        if self.settings.multivariate {
            return Ok(self.sample_joint(space, &below, &above, number, ps));
        }
        let mut out = Params::new();
        for (name, d) in space.iter() {
            let mut rng = self.rng(name, number);
            let values = |set: &[&Trial]| -> Vec<ParamValue> { set.iter().map(|t| t.params[name].clone()).collect() };
            let v = sample_tpe(d, &values(&below), &values(&above), self.settings.n_ei_candidates, ps, &mut rng);
            out.insert(name.to_owned(), v);
        }
        Ok(out)
    }

    /// The multivariate proposal: l and g as joint estimators over every parameter with more
    /// than one value, candidates drawn from l as whole points, the best joint l/g kept.
    fn sample_joint(
        &self,
        space: &SearchSpace,
        below: &[&Trial],
        above: &[&Trial],
        number: u64,
        ps: ParzenSettings,
    ) -> Params {
        let free: Vec<(&str, &Distribution)> = space.iter().filter(|(_, d)| single_value(d).is_none()).collect();
        let axes: Vec<Option<Axis>> = free.iter().map(|(_, d)| Axis::of(d)).collect();
        let build = |set: &[&Trial]| -> JointParzen {
            let dims = free
                .iter()
                .zip(&axes)
                .map(|((name, d), axis)| match (d, axis) {
                    (Distribution::Categorical { choices }, _) => {
                        let idx: Vec<usize> = set
                            .iter()
                            .map(|t| choices.iter().position(|c| c == &t.params[*name]).unwrap_or(0))
                            .collect();
                        DimKernels::categorical(&idx, choices.len(), ps)
                    }
                    (_, Some(a)) => {
                        let obs: Vec<f64> = set.iter().map(|t| a.axis_of(&t.params[*name])).collect();
                        DimKernels::numeric(&obs, a.low, a.high, a.discrete, ps)
                    }
                    (_, None) => unreachable!("numeric distributions have an axis"),
                })
                .collect();
            JointParzen::new(&observation_weights(set.len()), dims, ps)
        };
        let (l, g) = (build(below), build(above));
        let mut rng = self.rng(JOINT_STREAM, number);
        let best = best_of(self.settings.n_ei_candidates, &mut rng, |r| {
            let raw = l.sample(r);
            let mut values = Vec::with_capacity(free.len());
            let mut y = Vec::with_capacity(free.len());
            for (((_, d), axis), &x) in free.iter().zip(&axes).zip(&raw) {
                match (d, axis) {
                    (Distribution::Categorical { choices }, _) => {
                        values.push(choices[x as usize].clone());
                        y.push(x);
                    }
                    (_, Some(a)) => {
                        // Judge the value actually proposed (ints rounded), as the univariate path.
                        let v = a.value_at(x, d);
                        y.push(a.axis_of(&v));
                        values.push(v);
                    }
                    (_, None) => unreachable!("numeric distributions have an axis"),
                }
            }
            let score = l.log_pdf(&y) - g.log_pdf(&y);
            (values, score)
        });
        let mut out: Params =
            space.iter().filter_map(|(name, d)| single_value(d).map(|v| (name.to_owned(), v))).collect();
        for ((name, _), v) in free.iter().zip(best) {
            out.insert((*name).to_owned(), v);
        }
        out
    }
}

/// Key of the joint draw's random stream (a parameter would need a name starting with a NUL
/// character to share it, and then only its random stream would be shared).
const JOINT_STREAM: &str = "\u{0}tpe-joint";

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

    // ---- the comparison with Optuna (tools/sampler_compare.py runs Optuna on the same
    // functions, spaces and budget) ---------------------------------------------------------

    /// Branin, minimised: optimum 0.397887.
    fn branin(p: &Params) -> f64 {
        -neg_branin(p)
    }

    const HARTMANN_A: [[f64; 6]; 4] = [
        [10.0, 3.0, 17.0, 3.5, 1.7, 8.0],
        [0.05, 10.0, 17.0, 0.1, 8.0, 14.0],
        [3.0, 3.5, 1.7, 10.0, 17.0, 8.0],
        [17.0, 8.0, 0.05, 10.0, 0.1, 14.0],
    ];
    const HARTMANN_P: [[f64; 6]; 4] = [
        [1312.0, 1696.0, 5569.0, 124.0, 8283.0, 5886.0],
        [2329.0, 4135.0, 8307.0, 3736.0, 1004.0, 9991.0],
        [2348.0, 1451.0, 3522.0, 2883.0, 3047.0, 6650.0],
        [4047.0, 8828.0, 8732.0, 5743.0, 1091.0, 381.0],
    ];
    const HARTMANN_ALPHA: [f64; 4] = [1.0, 1.2, 3.0, 3.2];

    /// Hartmann-6 on [0, 1]^6, minimised: optimum -3.32237.
    fn hartmann6(p: &Params) -> f64 {
        let x: Vec<f64> = (0..6).map(|i| p.get_f64(&format!("x{i}")).unwrap()).collect();
        -(0..4)
            .map(|i| {
                let e: f64 = (0..6).map(|j| HARTMANN_A[i][j] * (x[j] - 1e-4 * HARTMANN_P[i][j]).powi(2)).sum();
                HARTMANN_ALPHA[i] * (-e).exp()
            })
            .sum::<f64>()
    }

    fn hartmann_space() -> SearchSpace {
        (0..6).fold(SearchSpace::new(), |s, i| s.float(&format!("x{i}"), 0.0, 1.0, false).unwrap())
    }

    /// checkup's tuning space ([`SearchSpace::paper`]) with a smooth objective whose narrow
    /// valley couples the KL weight and the learning rate (100 times steeper across than
    /// along); optimum 0 at window 50, hidden 384, kl 0.4, lr 1e-4.
    fn paper_objective(p: &Params) -> f64 {
        let window = match p.get_i64("window").unwrap() {
            20 => 4e-3,
            50 => 0.0,
            _ => 2e-3,
        };
        let hidden = match p.get_i64("hidden").unwrap() {
            128 => 6e-3,
            256 => 2e-3,
            384 => 0.0,
            _ => 1e-3,
        };
        let u = p.get_f64("lr").unwrap().log10() + 4.0;
        let v = p.get_f64("kl_weight").unwrap() - 0.4;
        window + hidden + 5e-2 * (u - 1.5 * v).powi(2) + 5e-4 * (u + v).powi(2)
    }

    /// Mean best value (minimised) over `seeds` seeds of `trials` trials.
    fn mean_best(
        space: &SearchSpace,
        f: fn(&Params) -> f64,
        make: fn(u64) -> TpeSettings,
        seeds: u64,
        trials: u64,
    ) -> f64 {
        (0..seeds)
            .map(|seed| best(&run(space, make(seed), Direction::Minimize, trials, f), Direction::Minimize))
            .sum::<f64>()
            / seeds as f64
    }

    /// Optuna 5.1's mean best over 100 seeds x 50 trials on the three objectives
    /// (`python3 tools/sampler_compare.py --seeds 100`): default (multivariate, constant liar)
    /// and univariate. (Over 20 seeds the spread between seed sets is as large as the gaps
    /// between samplers: Optuna's first 20 seeds give 0.536 on Branin, its 100 give 0.632.)
    const OPTUNA_DEFAULT: [f64; 3] = [0.63197, -2.81824, 0.000664588];
    const OPTUNA_UNIVARIATE: [f64; 3] = [0.800592, -2.45831, 0.000596481];

    type Objective = fn(&Params) -> f64;

    fn comparison_cases() -> [(&'static str, SearchSpace, Objective); 3] {
        [
            ("branin", branin_space(), branin),
            ("hartmann6", hartmann_space(), hartmann6),
            ("paper_space", SearchSpace::paper(), paper_objective),
        ]
    }

    /// checkup's default sampler against Optuna's on the same objectives and budget: at least
    /// as good on every one (mean best over 100 seeds, seeded, so the figures are exact and a
    /// change to the sampler that costs quality fails here). The univariate variant and random
    /// search are printed beside it (`cargo test --lib sampler_matches -- --nocapture`).
    #[test]
    fn sampler_matches_or_beats_optuna_default_on_three_objectives() {
        let mut failures = Vec::new();
        for (i, (name, space, f)) in comparison_cases().into_iter().enumerate() {
            let ours = mean_best(&space, f, TpeSettings::with_seed, 100, 50);
            let uni = mean_best(&space, f, TpeSettings::univariate, 100, 50);
            let rnd = mean_best(&space, f, TpeSettings::random, 100, 50);
            println!(
                "{name:12} checkup default {ours:.6} | checkup univariate {uni:.6} | random {rnd:.6} | \
                 Optuna 5.1 default {:.6} | Optuna 5.1 univariate {:.6}",
                OPTUNA_DEFAULT[i], OPTUNA_UNIVARIATE[i]
            );
            if ours > OPTUNA_DEFAULT[i] || ours >= rnd {
                failures
                    .push(format!("{name}: checkup {ours} vs Optuna default {} and random {rnd}", OPTUNA_DEFAULT[i]));
            }
        }
        assert!(failures.is_empty(), "{failures:?}");
    }

    /// Settings scan behind the default (run with `--ignored --nocapture`).
    #[test]
    #[ignore = "statistics over many seeds; run by hand"]
    fn sampler_settings_scan() {
        for seeds in [20u64, 100] {
            for (name, space, f) in comparison_cases() {
                let mut line = format!("{name:12} {seeds:3} seeds:");
                for cand in [24usize, 48, 96, 192] {
                    let mk = |s: u64| TpeSettings { n_ei_candidates: cand, ..TpeSettings::with_seed(s) };
                    let v = (0..seeds)
                        .map(|seed| best(&run(&space, mk(seed), Direction::Minimize, 50, f), Direction::Minimize))
                        .sum::<f64>()
                        / seeds as f64;
                    line += &format!(" cand {cand} {v:.6} |");
                }
                let uni = mean_best(&space, f, TpeSettings::univariate, seeds, 50);
                let rnd = mean_best(&space, f, TpeSettings::random, seeds, 50);
                println!("{line} univariate {uni:.6} | random {rnd:.6}");
            }
        }
    }

    #[test]
    fn joint_estimator_keeps_which_values_were_seen_together() {
        // Observations on the diagonal of [0, 1]^2: the joint density is high on the diagonal
        // and low off it, while per-parameter densities cannot tell (0.2, 0.2) from (0.2, 0.8).
        let obs: Vec<f64> = (0..10).map(|i| 0.05 + 0.1 * i as f64).collect();
        let s = ParzenSettings { prior_weight: 1.0, consider_magic_clip: true, consider_endpoints: false };
        let dims = vec![DimKernels::numeric(&obs, 0.0, 1.0, false, s), DimKernels::numeric(&obs, 0.0, 1.0, false, s)];
        let j = JointParzen::new(&[1.0; 10], dims, s);
        assert!(j.log_pdf(&[0.25, 0.25]) > j.log_pdf(&[0.25, 0.85]) + 1.0);
        // It is a density: it integrates to one over the square (midpoint rule).
        let n = 200;
        let integral: f64 = (0..n * n)
            .map(|k| {
                let (a, b) = ((k / n) as f64 + 0.5, (k % n) as f64 + 0.5);
                j.log_pdf(&[a / n as f64, b / n as f64]).exp()
            })
            .sum::<f64>()
            / (n * n) as f64;
        assert!((integral - 1.0).abs() < 1e-3, "{integral}");
        // Its samples stay inside and follow the diagonal.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let pts: Vec<Vec<f64>> = (0..2000).map(|_| j.sample(&mut rng)).collect();
        assert!(pts.iter().all(|p| p.iter().all(|x| (0.0..=1.0).contains(x))));
        let near = pts.iter().filter(|p| (p[0] - p[1]).abs() < 0.25).count();
        assert!(near > 1400, "{near}/2000 near the diagonal");
    }

    #[test]
    fn constant_liar_steers_away_from_a_point_another_worker_is_trying() {
        let space = branin_space();
        for settings in [TpeSettings::with_seed(2), TpeSettings { multivariate: false, ..TpeSettings::with_seed(2) }] {
            let h = run(&space, settings.clone(), Direction::Minimize, 20, branin);
            let s = TpeSampler::new(settings.clone()).unwrap();
            let p = s.sample(&space, &h, 21, Direction::Minimize).unwrap();
            // Another worker is evaluating exactly that point (trial 20, still RUNNING).
            let mut busy = h.clone();
            busy.push(finished(20, p.clone(), TrialState::Running, None));
            let q = s.sample(&space, &busy, 21, Direction::Minimize).unwrap();
            assert_ne!(p, q, "the liar changed nothing ({settings:?})");
            // Without the liar the running trial is ignored.
            let honest = TpeSampler::new(TpeSettings { constant_liar: false, ..settings.clone() }).unwrap();
            assert_eq!(
                honest.sample(&space, &busy, 21, Direction::Minimize).unwrap(),
                honest.sample(&space, &h, 21, Direction::Minimize).unwrap()
            );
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
        let s = TpeSampler::new(TpeSettings { constant_liar: false, ..TpeSettings::with_seed(1) }).unwrap();
        let p = s.sample(&space, &h, 15, Direction::Maximize).unwrap();
        let mut shuffled = h.clone();
        shuffled.reverse();
        assert_eq!(s.sample(&space, &shuffled, 15, Direction::Maximize).unwrap(), p);
        // A failed trial (even with a value) and, without the constant liar, a running one
        // change nothing.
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
