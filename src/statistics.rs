//! Whole-run statistics as a second piece of evidence beside the sequence model's (checkup's own;
//! the paper scores the reconstruction alone).
//!
//! Why: the GRU-VAE's evidence is how well it reconstructs a run; a run whose channels sit at an
//! unusual level or spread for the whole run can still be reconstructed well (a calmer activity,
//! an offset the model follows). Per-channel mean, spread, minimum and maximum see exactly that,
//! and the stats-kNN baseline ([`crate::baseline`]) shows how much they carry on some data sets.
//! Measured on the development data (README, "Detection quality"), the product of the sequence
//! score and a small power of this one had the best family-averaged validation AUROC.
//!
//! How:
//! - **Reference runs**: the `train` and `knn` splits, all known-normal. No model is fitted to
//!   these statistics, so the training runs are as honest a reference as the knn runs here.
//! - **Standardisation**: each channel by the mean and standard deviation of all the reference
//!   runs' samples (a constant channel gets scale 1), as the baseline does.
//! - **Statistics** `x[f, j]` of a run (`[F, 5]`): mean, `ln(sd + 1e-3)`, minimum, maximum and
//!   roughness `ln(mean |x[t+1] - x[t]| + 1e-3)` of each channel's standardised values (`sd` the
//!   population standard deviation). The roughness says how much of a channel's movement is fast
//!   (vibration, noise, a sensor's jitter) whatever its level and spread: a worn tire or a loose
//!   damper shakes more at the same speed, a calmer activity less. Bundles written before it have
//!   the first four ([`StatisticsReference::per_channel`]).
//! - **Centre and spread** of each `x[f, j]` over the `R` reference runs: the median `c` and
//!   `d = 1.4826 · MAD`, shrunk towards the median `p_j` of `d` over the channels of the same
//!   statistic with the weight of `3` pseudo-runs, `d' = sqrt((R d² + 3 p_j²) / (R + 3))`, and
//!   floored at `0.05 · p_j` (with four reference runs a spread alone is mostly noise). With
//!   `score.statistics_spread = "tail"` (the default) the spread is also at least `(q97.5 - q2.5) / 3.92` of the
//!   reference runs' values ([`StatisticsSpread::Tail`]).
//! - **Evidence** `z[f, j] = |x[f, j] - c| / d'` (two-sided), and the statistics score
//!   `s_stat` = the mean of the `top_channels` largest `z` (eq. 5's reduction).
//! - **Run score** `s = max(s_seq, 1e-6) · max(s_stat, 1e-6)^p` ([`combine`]). With
//!   `score.statistics_balance = "spread"` (the default) the power is `p = λ · b / d`,
//!   `λ = score.statistics_weight`: `b` is the spread (1.4826 MAD) of `ln s_seq` over the sequence
//!   model's reference runs ([`crate::calibration::ReferenceScores::score_spread`]; each member of
//!   an ensemble has its own `b` and power, and the ensemble's score is the mean of the members'
//!   combined scores) and `d` that of `ln s_stat` over the train and knn runs
//!   ([`StatisticsReference::score_spread`]). Then `ln s` is, up to a constant, `b` times the sum
//!   of the two scores' robust z-scores against their normal runs: each piece of evidence counts
//!   in units of its own normal variation, whatever the data set, so a statistics score that
//!   varies a lot between normal runs (many conditions) weighs less than one that is tight.
//!   `"fixed"`: `p = λ`. `λ = 0` is the sequence model's score alone.
//!
//! **Stuck sensors** (`score.stuck_sensor`): a sensor frozen at its last reading or dead at zero
//! logs one value over and over, which the model reconstructs about as well as the noise it
//! replaced, so neither `s_f` nor the statistics above move much. Each run's `h_f` is the longest
//! stretch of exactly repeated consecutive values of channel `f`, as a fraction of the run; its
//! evidence is `u_f = max(0, h_f - c_f) / max(1.4826 · MAD_f, 0.05)` against the reference runs'
//! median `c_f` (one-sided: only holding still for longer counts), and the calibrated channel
//! evidence becomes `max(z_f, ln(1 + u_f))` ([`crate::calibration::with_stuck_evidence`]), so the
//! stuck channel is named among the top channels.
//!
//! The run's moments are accumulated row by row ([`RunMoments`], Welford's update), so
//! [`crate::watch`] keeps them while the run is recorded and its final score equals the batch one.

use serde::{Deserialize, Serialize};

use crate::calibration::{log_spread, median, median_and_spread};
use crate::scaler::merge_moments;
use crate::score::top_mean;

/// Statistics per channel: mean, ln(sd + [`SD_OFFSET`]), minimum, maximum, ln(roughness +
/// [`SD_OFFSET`]).
pub const N_STATS: usize = 5;
/// Statistics per channel in bundles written before the roughness.
pub const N_STATS_WITHOUT_ROUGHNESS: usize = 4;
/// Added to a run's standardised standard deviation before the logarithm (a constant channel).
pub const SD_OFFSET: f64 = 1e-3;
/// Pseudo-runs of the pooled spread in each statistic's spread.
pub const SHRINK_RUNS: f64 = 3.0;
/// A spread is at least this fraction of its statistic's pooled spread.
pub const SPREAD_FLOOR: f64 = 0.05;
/// Both scores are clamped to at least this before [`combine`] multiplies them.
pub use crate::calibration::SCORE_FLOOR;
/// The spread of the stuck-sensor fraction `h_f` is at least this (5 % of a run).
pub const STUCK_SPREAD_FLOOR: f64 = 0.05;
/// Smallest spread at all (a statistic that no reference run varies in).
const MIN_SPREAD: f64 = 1e-12;
/// The balanced power's ratio `b / d` is kept within `[1 / MAX_BALANCE, MAX_BALANCE]` (a score
/// that hardly varies over the normal runs must not take the whole weight).
pub const MAX_BALANCE: f64 = 100.0;

crate::string_enum!(
    /// How the spread of each statistic over the reference runs is measured (module docs).
    StatisticsSpread {
        /// `1.4826 · MAD`, shrunk and floored.
        Mad => "mad",
        /// At least the width of the reference runs' central 95 % interval over that of a normal
        /// distribution (`(q97.5 - q2.5) / 3.92`): a statistic whose normal runs mostly sit at one
        /// value and sometimes far from it (a maximum set by a rare start-up transient) is
        /// measured against its whole normal range, not its mode's narrow MAD alone.
        Tail => "tail",
    }
);

/// Half the width of a normal distribution's central 95 % interval, in standard deviations.
const Z_975: f64 = 1.959_963_984_540_054;

/// The `q`-quantile (0..=1) of sorted `v` (non-empty), linear between order statistics (NumPy's
/// default, "type 7").
fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    let h = (v.len() - 1) as f64 * q;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    v[lo] + (h - lo as f64) * (v[hi] - v[lo])
}

crate::string_enum!(
    /// How the power of the statistics score in the run score is set (module docs).
    StatisticsBalance {
        /// `p = λ · b / d`: both scores in units of their spread over the normal runs.
        Spread => "spread",
        /// `p = λ`.
        Fixed => "fixed",
    }
);

/// The power `p` of the statistics score (module docs): `weight · b / d` with the sequence
/// score's spread `b` and the statistics score's `d` where both are known and positive (the
/// ratio kept within [`MAX_BALANCE`]), else `weight`.
pub fn balanced_power(weight: f64, seq_spread: Option<f64>, stat_spread: Option<f64>) -> f64 {
    match (seq_spread, stat_spread) {
        (Some(b), Some(d)) if b > 0.0 && d > 0.0 && b.is_finite() && d.is_finite() => {
            weight * (b / d).clamp(1.0 / MAX_BALANCE, MAX_BALANCE)
        }
        _ => weight,
    }
}

/// The run score from the sequence model's score and the statistics score (module docs).
pub fn combine(s_seq: f64, s_stat: f64, weight: f64) -> f64 {
    if weight == 0.0 {
        return s_seq;
    }
    s_seq.max(SCORE_FLOOR) * s_stat.max(SCORE_FLOOR).powf(weight)
}

/// Per-channel count, mean, sum of squared deviations, minimum, maximum and sum of absolute
/// steps of a run's raw values, and its longest stretch of repeated values, updated row by row.
#[derive(Debug, Clone, PartialEq)]
pub struct RunMoments {
    n: usize,
    mean: Vec<f64>,
    m2: Vec<f64>,
    min: Vec<f64>,
    max: Vec<f64>,
    /// Sum over consecutive rows of `|x[t+1] - x[t]|`.
    abs_step: Vec<f64>,
    /// The last row's values.
    last: Vec<f32>,
    /// Rows in the current stretch of values equal to `last`, and the longest such stretch.
    stretch: Vec<usize>,
    longest: Vec<usize>,
}

impl RunMoments {
    /// No rows yet, `f` channels.
    pub fn new(f: usize) -> RunMoments {
        RunMoments {
            n: 0,
            mean: vec![0.0; f],
            m2: vec![0.0; f],
            min: vec![f64::INFINITY; f],
            max: vec![f64::NEG_INFINITY; f],
            abs_step: vec![0.0; f],
            last: vec![0.0; f],
            stretch: vec![0; f],
            longest: vec![0; f],
        }
    }

    /// The moments of `values` `[T, F]` (physical units), `f` channels.
    pub fn of(values: &[f32], f: usize) -> RunMoments {
        let mut m = RunMoments::new(f);
        m.push(values);
        m
    }

    /// Adds rows `[n, F]`; a trailing partial row is ignored.
    pub fn push(&mut self, rows: &[f32]) {
        let f = self.mean.len();
        if f == 0 {
            return;
        }
        for row in rows.chunks_exact(f) {
            self.n += 1;
            let n = self.n as f64;
            for (c, &v) in row.iter().enumerate() {
                let v = v as f64;
                let d = v - self.mean[c];
                self.mean[c] += d / n;
                self.m2[c] += d * (v - self.mean[c]);
                self.min[c] = self.min[c].min(v);
                self.max[c] = self.max[c].max(v);
            }
            for (c, &v) in row.iter().enumerate() {
                if self.n > 1 {
                    self.abs_step[c] += (v as f64 - self.last[c] as f64).abs();
                }
                self.stretch[c] = if self.n > 1 && v == self.last[c] { self.stretch[c] + 1 } else { 1 };
                self.longest[c] = self.longest[c].max(self.stretch[c]);
                self.last[c] = v;
            }
        }
    }

    /// `h_f`: channel `c`'s longest stretch of exactly repeated consecutive values, as a
    /// fraction of the rows (0 without rows).
    pub fn held_fraction(&self, c: usize) -> f64 {
        if self.n == 0 { 0.0 } else { self.longest[c] as f64 / self.n as f64 }
    }

    /// Mean absolute step `|x[t+1] - x[t]|` of channel `c` in its raw units (0 with fewer than two
    /// rows).
    pub fn roughness(&self, c: usize) -> f64 {
        if self.n < 2 { 0.0 } else { self.abs_step[c] / (self.n - 1) as f64 }
    }

    /// Rows added.
    pub fn rows(&self) -> usize {
        self.n
    }

    /// Channels.
    pub fn channels(&self) -> usize {
        self.mean.len()
    }

    /// Population standard deviation of channel `c`.
    fn sd(&self, c: usize) -> f64 {
        if self.n == 0 { 0.0 } else { (self.m2[c] / self.n as f64).max(0.0).sqrt() }
    }

    /// The moments of the rows of `self` and `other` together (Chan et al.'s pairwise update);
    /// the held stretches and steps are left as they are (the merged moments serve the
    /// standardisation).
    fn merge(&mut self, other: &RunMoments) {
        if other.n == 0 {
            return;
        }
        merge_moments(&mut self.mean, &mut self.m2, self.n as f64, &other.mean, &other.m2, other.n as f64);
        for c in 0..self.mean.len() {
            self.min[c] = self.min[c].min(other.min[c]);
            self.max[c] = self.max[c].max(other.max[c]);
        }
        self.n += other.n;
    }
}

/// The reference runs' statistics: the standardisation and each statistic's centre and spread
/// (module docs). Stored in the model bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatisticsReference {
    /// Number of reference runs.
    pub runs: usize,
    /// `[F]` mean of the reference runs' samples.
    pub mean: Vec<f64>,
    /// `[F]` their standard deviation (1 for a constant channel).
    pub scale: Vec<f64>,
    /// Statistics per channel: [`N_STATS`]; [`N_STATS_WITHOUT_ROUGHNESS`] in bundles written
    /// before the roughness (they score with the first four).
    #[serde(default = "without_roughness")]
    pub per_channel: usize,
    /// `[F, S]` median of each statistic over the reference runs, row-major (`S = per_channel`).
    pub centre: Vec<f64>,
    /// `[F, S]` shrunk, floored spread of each statistic, row-major.
    pub spread: Vec<f64>,
    /// `[R, F, S]` every reference run's statistics, row-major, for the spread of their
    /// statistics scores ([`StatisticsReference::score_spread`]); empty in bundles written before
    /// it (their power stays `score.statistics_weight`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub reference: Vec<f64>,
    /// `[F]` median over the reference runs of the held fraction `h_f` (stuck sensors).
    pub held_centre: Vec<f64>,
    /// `[F]` its spread, `max(1.4826 MAD, 0.05)`.
    pub held_spread: Vec<f64>,
}

fn without_roughness() -> usize {
    N_STATS_WITHOUT_ROUGHNESS
}

impl StatisticsReference {
    /// From the reference runs' moments (all with the same channel count). `None` without runs,
    /// without channels, with a run without rows, or where a value comes out not finite.
    pub fn fit(runs: &[RunMoments], how: StatisticsSpread) -> Option<StatisticsReference> {
        let f = runs.first()?.channels();
        if f == 0 || runs.iter().any(|m| m.channels() != f || m.rows() == 0) {
            return None;
        }
        let mut all = RunMoments::new(f);
        for m in runs {
            all.merge(m);
        }
        let scale = (0..f).map(|c| all.sd(c)).map(|s| if s > 1e-9 { s } else { 1.0 }).collect();
        let mut me = StatisticsReference {
            runs: runs.len(),
            mean: all.mean.clone(),
            scale,
            per_channel: N_STATS,
            centre: vec![0.0; f * N_STATS],
            spread: vec![0.0; f * N_STATS],
            reference: Vec::new(),
            held_centre: vec![0.0; f],
            held_spread: vec![0.0; f],
        };
        for c in 0..f {
            let mut h: Vec<f64> = runs.iter().map(|m| m.held_fraction(c)).collect();
            let (centre, spread) = median_and_spread(&mut h);
            me.held_centre[c] = centre;
            me.held_spread[c] = spread.max(STUCK_SPREAD_FLOOR);
        }
        let x: Vec<Vec<f64>> = runs.iter().map(|m| me.features(m)).collect();
        let r = runs.len() as f64;
        for j in 0..N_STATS {
            let mut mad = vec![0.0; f];
            let mut tail = vec![0.0; f];
            for c in 0..f {
                let mut col: Vec<f64> = x.iter().map(|row| row[c * N_STATS + j]).collect();
                let (centre, spread) = median_and_spread(&mut col);
                mad[c] = spread;
                me.centre[c * N_STATS + j] = centre;
                if how == StatisticsSpread::Tail {
                    // `median_and_spread` left `col` sorted.
                    tail[c] = (quantile_sorted(&col, 0.975) - quantile_sorted(&col, 0.025)) / (2.0 * Z_975);
                }
            }
            let pooled = median(&mut mad.clone());
            for (c, d) in mad.iter().enumerate() {
                let shrunk = ((r * d * d + SHRINK_RUNS * pooled * pooled) / (r + SHRINK_RUNS)).sqrt();
                me.spread[c * N_STATS + j] =
                    shrunk.max(SPREAD_FLOOR * pooled.max(MIN_SPREAD)).max(tail[c]).max(MIN_SPREAD);
            }
        }
        me.reference = x.concat();
        me.is_consistent(f).then_some(me)
    }

    /// Whether every length agrees with `f` channels and every value is usable (a bundle's
    /// statistics are outside input).
    pub fn is_consistent(&self, f: usize) -> bool {
        let cells = f.checked_mul(self.per_channel);
        f > 0
            && (self.per_channel == N_STATS || self.per_channel == N_STATS_WITHOUT_ROUGHNESS)
            && self.runs > 0
            && self.mean.len() == f
            && self.scale.len() == f
            && Some(self.centre.len()) == cells
            && Some(self.spread.len()) == cells
            && self.held_centre.len() == f
            && self.held_spread.len() == f
            && (self.reference.is_empty() || cells.and_then(|c| c.checked_mul(self.runs)) == Some(self.reference.len()))
            && self
                .mean
                .iter()
                .chain(&self.centre)
                .chain(&self.held_centre)
                .chain(&self.reference)
                .all(|v| v.is_finite())
            && self.scale.iter().chain(&self.spread).chain(&self.held_spread).all(|v| v.is_finite() && *v > 0.0)
    }

    /// Channels.
    pub fn channels(&self) -> usize {
        self.mean.len()
    }

    /// The statistics `x` `[F, S]` of a run's moments (module docs); zeros for a run without rows.
    pub fn features(&self, m: &RunMoments) -> Vec<f64> {
        let (f, k) = (self.channels(), self.per_channel);
        let mut x = vec![0.0; f * k];
        if m.rows() == 0 || m.channels() != f {
            return x;
        }
        for c in 0..f {
            let (mu, s) = (self.mean[c], self.scale[c]);
            let all = [
                (m.mean[c] - mu) / s,
                (m.sd(c) / s + SD_OFFSET).ln(),
                (m.min[c] - mu) / s,
                (m.max[c] - mu) / s,
                (m.roughness(c) / s + SD_OFFSET).ln(),
            ];
            x[c * k..(c + 1) * k].copy_from_slice(&all[..k]);
        }
        x
    }

    /// The evidence `z` `[F, S]` of a run's moments.
    pub fn evidence(&self, m: &RunMoments) -> Vec<f64> {
        self.evidence_of(&self.features(m))
    }

    fn evidence_of(&self, x: &[f64]) -> Vec<f64> {
        x.iter().zip(self.centre.iter().zip(&self.spread)).map(|(x, (c, d))| (x - c).abs() / d).collect()
    }

    /// `d`: the spread (1.4826 MAD) of `ln s_stat` over the reference runs, each scored with the
    /// mean of its `top` largest evidence values as [`StatisticsReference::score`] does (module
    /// docs); `None` without the reference runs' statistics (an older bundle) or with fewer than two.
    pub fn score_spread(&self, top: usize) -> Option<f64> {
        let cells = self.centre.len();
        if self.reference.is_empty() || cells == 0 {
            return None;
        }
        log_spread(self.reference.chunks_exact(cells).map(|x| top_mean(&self.evidence_of(x), top).0))
    }

    /// The stuck-sensor evidence `u` `[F]` of a run's moments (module docs); `None` for a run
    /// without rows or of another channel count.
    pub fn stuck_evidence(&self, m: &RunMoments) -> Option<Vec<f64>> {
        (m.rows() > 0 && m.channels() == self.channels()).then(|| {
            (0..self.channels())
                .map(|c| (m.held_fraction(c) - self.held_centre[c]).max(0.0) / self.held_spread[c])
                .collect()
        })
    }

    /// The statistics score `s_stat`: the mean of the `top` largest evidence values; `None` for
    /// a run without rows or of another channel count.
    pub fn score(&self, m: &RunMoments, top: usize) -> Option<f64> {
        self.score_and_channels(m, top).map(|(s, _)| s)
    }

    /// [`StatisticsReference::score`] and, per channel, its largest evidence value `u_f` `[F]`
    /// (over the channel's statistics): what [`attribution`] ranks the channels with.
    pub fn score_and_channels(&self, m: &RunMoments, top: usize) -> Option<(f64, Vec<f64>)> {
        (m.rows() > 0 && m.channels() == self.channels()).then(|| {
            let z = self.evidence(m);
            let u = z.chunks_exact(self.per_channel).map(|c| c.iter().copied().fold(0.0, f64::max)).collect();
            (top_mean(&z, top).0, u)
        })
    }
}

/// Per channel, its share in how far a run score `s_seq · s_stat^p` lies above a normal run's:
/// `ln max(z_f, 1) + p · ln max(u_f, 1)`, with `z_f` the channel's calibrated sequence evidence
/// and `u_f` its largest whole-run statistics evidence (both in units of the channel's own
/// spread over normal runs, so up to 1 is normal and counts as nothing). A run whose verdict
/// comes from its statistics (a worn tire's wheel shaking more, a frozen sensor's flat line)
/// then names the channels that gave it, not the sequence model's best-reconstructed ones.
pub fn attribution(z: &[f64], u: &[f64], p: f64) -> Vec<f64> {
    z.iter().zip(u).map(|(&z, &u)| z.max(1.0).ln() + p * u.max(1.0).ln()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const F: usize = 3;

    /// `tools/statistics_fixture.py`'s "evidence [F,5]" of the query against the reference runs.
    const NUMPY_EVIDENCE: [f64; F * N_STATS] = [
        0.0039152793178837625,
        1.2594215211315667,
        0.1892482986672363,
        0.4232364225220733,
        1.5128728660588098,
        75.44342950955271,
        15.333844621336217,
        112.44423963836185,
        119.51669180781887,
        11.026279495478805,
        3.2568108082536966,
        0.42630733060119924,
        3.8441115852508756,
        3.6014918387907744,
        1.5095706891010183,
    ];

    /// The input of `tools/statistics_fixture.py`.
    fn run(r: usize, t_len: usize) -> Vec<f32> {
        let mut v = Vec::with_capacity(t_len * F);
        for t in 0..t_len {
            for c in 0..F {
                let (t, r, c) = (t as f64, r as f64, c as f64);
                v.push(((0.7 * t + 1.3 * r + c).sin() * (1.0 + 0.5 * c) + 0.1 * r * c + 10.0 * c) as f32);
            }
        }
        v
    }

    fn reference() -> StatisticsReference {
        let runs: Vec<RunMoments> = (0..6).map(|r| RunMoments::of(&run(r, 7 + r), F)).collect();
        StatisticsReference::fit(&runs, StatisticsSpread::Mad).unwrap()
    }

    fn query() -> RunMoments {
        let mut q = run(9, 12);
        for row in q.chunks_exact_mut(F) {
            row[1] *= 3.0;
            row[2] += 0.4;
        }
        RunMoments::of(&q, F)
    }

    #[test]
    fn matches_the_numpy_reference() {
        // `python3 tools/statistics_fixture.py`: numpy, two-pass moments in float64 on the same
        // f32 inputs, against the one-pass update here (hence not bit equality).
        let feats = [
            -0.07532517475628125,
            -0.053014028222517204,
            -1.4457677957965234,
            1.3100939525698971,
            -0.40388398673495546,
            20.975163286858432,
            1.0421008504567728,
            16.45327759395912,
            24.414102818925212,
            0.5709220923224719,
            1.3789578114139849,
            -0.042570387781872714,
            -0.23781134186009945,
            2.4042175220303856,
            -0.6207388463605069,
        ];
        let z = NUMPY_EVIDENCE;
        let r = reference();
        let q = query();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1e-2);
        for (i, (a, b)) in r.features(&q).iter().zip(feats).enumerate() {
            assert!(close(*a, b), "feature {i}: {a} vs numpy {b}");
        }
        for (i, (a, b)) in r.evidence(&q).iter().zip(z).enumerate() {
            assert!(close(*a, b), "evidence {i}: {a} vs numpy {b}");
        }
        let s = r.score(&q, 3).unwrap();
        assert!(close(s, 102.4681203185778), "score {s}");
        let d = r.score_spread(3).unwrap();
        assert!(close(d, 0.6258283069846269), "score spread {d}");
    }

    /// `score.statistics_spread = "tail"` against `tools/statistics_fixture.py` ("spiked"): with
    /// one reference run's start-up spike in channel 0, that channel's maximum is measured in the
    /// reference runs' central 95 % interval (8.4 times its MAD spread); where the interval is
    /// narrower than the MAD spread, nothing changes.
    #[test]
    fn the_tail_spread_matches_the_numpy_reference() {
        let mut runs: Vec<Vec<f32>> = (0..6).map(|r| run(r, 7 + r)).collect();
        runs[5][2 * F] += 4.0;
        let m: Vec<RunMoments> = runs.iter().map(|v| RunMoments::of(v, F)).collect();
        let mad = StatisticsReference::fit(&m, StatisticsSpread::Mad).unwrap();
        let tail = StatisticsReference::fit(&m, StatisticsSpread::Tail).unwrap();
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1e-2);
        let max_spread = |r: &StatisticsReference, c: usize| r.spread[c * N_STATS + 3];
        let numpy_mad = [0.11284515162890717, 0.19338722904632957, 0.3125046725336553];
        let numpy_tail = [0.9501947076566664, 0.19338722904632957, 0.3125046725336553];
        for c in 0..F {
            assert!(close(max_spread(&mad, c), numpy_mad[c]), "mad {c}: {}", max_spread(&mad, c));
            assert!(close(max_spread(&tail, c), numpy_tail[c]), "tail {c}: {}", max_spread(&tail, c));
        }
        // Channel 0's five statistics from numpy; the spike leaves channels 1 and 2 as they were.
        let mut z = NUMPY_EVIDENCE;
        z[..N_STATS].copy_from_slice(&[
            0.003097999624779837,
            0.27196106715735036,
            0.1411157678485198,
            0.03747048163112865,
            0.26315608200020074,
        ]);
        for (i, (a, b)) in tail.evidence(&query()).iter().zip(z).enumerate() {
            assert!(close(*a, b), "evidence {i}: {a} vs numpy {b}");
        }
        // Every spread is at least the MAD one; the centres are the same.
        assert!(tail.spread.iter().zip(&mad.spread).all(|(t, m)| t >= m));
        assert_eq!(tail.centre, mad.centre);
        assert_eq!(quantile_sorted(&[1.0, 2.0, 4.0], 0.75), 3.0);
    }

    #[test]
    fn the_balanced_power_puts_both_scores_in_units_of_their_normal_spread() {
        assert_eq!(balanced_power(1.0, Some(0.2), Some(0.8)), 0.25);
        assert_eq!(balanced_power(0.5, Some(0.9), Some(0.3)), 1.5);
        assert_eq!(balanced_power(1.0, Some(1.0), Some(1e-9)), MAX_BALANCE, "a tight score is capped");
        assert_eq!(balanced_power(1.0, Some(1e-9), Some(1.0)), 1.0 / MAX_BALANCE);
        for (b, d) in [(None, Some(1.0)), (Some(1.0), None), (Some(0.0), Some(1.0)), (Some(f64::NAN), Some(1.0))] {
            assert_eq!(balanced_power(0.7, b, d), 0.7, "unknown or degenerate spreads: the weight itself");
        }
        assert_eq!(log_spread([2.0]), None, "one run has no spread");
        let e = std::f64::consts::E;
        assert!((log_spread([1.0, e, e * e]).unwrap() - 1.4826).abs() < 1e-12);
        // An older bundle: four statistics, no reference runs' statistics, so no spread.
        let mut old = reference();
        old.per_channel = N_STATS_WITHOUT_ROUGHNESS;
        old.centre = old.centre.chunks_exact(N_STATS).flat_map(|c| c[..4].to_vec()).collect();
        old.spread = old.spread.chunks_exact(N_STATS).flat_map(|c| c[..4].to_vec()).collect();
        assert!(!old.is_consistent(F), "the reference runs' statistics have five per channel");
        old.reference.clear();
        assert!(old.is_consistent(F));
        assert_eq!(old.score_spread(3), None);
        let full = reference();
        let (a, b) = (old.evidence(&query()), full.evidence(&query()));
        assert_eq!(a.len(), 4 * F);
        for c in 0..F {
            assert_eq!(&a[c * 4..c * 4 + 4], &b[c * N_STATS..c * N_STATS + 4], "the first four as before");
        }
    }

    #[test]
    fn roughness_is_the_mean_absolute_step_row_by_row() {
        let v: Vec<f32> = vec![0.0, 10.0, 1.0, 10.0, 3.0, 10.0, 2.0, 10.0];
        let m = RunMoments::of(&v, 2);
        assert_eq!(m.roughness(0), (1.0 + 2.0 + 1.0) / 3.0);
        assert_eq!(m.roughness(1), 0.0);
        let mut rows = RunMoments::new(2);
        rows.push(&v[..2]);
        assert_eq!(rows.roughness(0), 0.0, "one row has no step");
        rows.push(&v[2..6]);
        rows.push(&v[6..]);
        assert_eq!(rows, m);
    }

    #[test]
    fn a_held_channel_is_stuck_evidence_against_the_numpy_reference() {
        // `python3 tools/statistics_fixture.py`, last two lines: no reference run repeats a value
        // (h = 1 / T, median 0.1056), so the spread is the 0.05 floor.
        let r = reference();
        for c in 0..F {
            assert!((r.held_centre[c] - 0.10555555555555556).abs() < 1e-15);
            assert_eq!(r.held_spread[c], STUCK_SPREAD_FLOOR);
        }
        let mut v = run(9, 12);
        let held = v[5 * F];
        for row in v.chunks_exact_mut(F).skip(6) {
            row[0] = held;
        }
        let m = RunMoments::of(&v, F);
        assert_eq!(m.held_fraction(0), 7.0 / 12.0, "rows 5..12 hold one value");
        let u = r.stuck_evidence(&m).unwrap();
        assert!((u[0] - 9.555555555555555).abs() < 1e-12, "{u:?}");
        assert_eq!(&u[1..], &[0.0, 0.0], "one-sided: the moving channels give none");
        // Row by row, with the stretch split over pushes, the same.
        let mut rows = RunMoments::new(F);
        for chunk in v.chunks(5 * F) {
            rows.push(chunk);
        }
        assert_eq!(rows.held_fraction(0), m.held_fraction(0));
        assert_eq!(r.stuck_evidence(&RunMoments::new(F)), None);
    }

    #[test]
    fn moments_row_by_row_equal_the_whole_run_and_merge_equals_concatenation() {
        let v = run(2, 40);
        let whole = RunMoments::of(&v, F);
        let mut rows = RunMoments::new(F);
        for chunk in v.chunks(F * 3) {
            rows.push(chunk);
        }
        assert_eq!(rows, whole, "the same updates in the same order");
        let (a, b) = v.split_at(F * 13);
        let mut m = RunMoments::of(a, F);
        m.merge(&RunMoments::of(b, F));
        for c in 0..F {
            assert!((m.mean[c] - whole.mean[c]).abs() < 1e-12 && (m.m2[c] - whole.m2[c]).abs() < 1e-9);
            assert_eq!((m.min[c], m.max[c]), (whole.min[c], whole.max[c]));
        }
    }

    #[test]
    fn a_reference_run_scores_low_and_combine_weights_the_statistics() {
        let r = reference();
        let own = r.score(&RunMoments::of(&run(2, 9), F), 3).unwrap();
        let far = r.score(&query(), 3).unwrap();
        assert!(own < 3.0 && far > 30.0 * own, "{own} vs {far}");
        assert_eq!(combine(2.0, far, 0.0), 2.0, "w = 0 is the sequence score, unchanged");
        assert!((combine(2.0, 16.0, 0.5) - 8.0).abs() < 1e-12);
        assert!((combine(0.0, 16.0, 0.5) - SCORE_FLOOR * 4.0).abs() < 1e-18, "both floored");
        assert_eq!(r.score(&RunMoments::new(F), 3), None, "no rows, no score");
        assert_eq!(r.score(&RunMoments::of(&[1.0, 2.0], 2), 3), None, "other channels");
    }

    #[test]
    fn fit_refuses_what_it_cannot_use_and_consistency_guards_bundles() {
        assert!(StatisticsReference::fit(&[], StatisticsSpread::Mad).is_none());
        assert!(StatisticsReference::fit(&[RunMoments::new(F)], StatisticsSpread::Mad).is_none(), "a run without rows");
        let two = [RunMoments::of(&run(0, 5), F), RunMoments::of(&[1.0, 2.0], 2)];
        assert!(StatisticsReference::fit(&two, StatisticsSpread::Mad).is_none(), "channel counts differ");
        // One constant channel in every run: scale 1, a spread > 0, finite evidence.
        let flat: Vec<RunMoments> = (0..4).map(|_| RunMoments::of(&[5.0; 12], F)).collect();
        let r = StatisticsReference::fit(&flat, StatisticsSpread::Mad).unwrap();
        assert!(r.is_consistent(F) && r.scale == vec![1.0; F]);
        assert!(r.evidence(&RunMoments::of(&[5.0, 5.0, 6.0], F)).iter().all(|z| z.is_finite()));
        let mut bad = reference();
        assert!(bad.is_consistent(F) && !bad.is_consistent(F + 1));
        bad.spread[4] = 0.0;
        assert!(!bad.is_consistent(F));
        let mut bad = reference();
        bad.centre[0] = f64::NAN;
        assert!(!bad.is_consistent(F));
        let mut bad = reference();
        bad.runs = 0;
        assert!(!bad.is_consistent(F));
        let mut bad = reference();
        bad.held_spread.pop();
        assert!(!bad.is_consistent(F));
    }
}
