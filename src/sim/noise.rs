//! Random streams and the small stochastic processes the models share.
//!
//! Every consumer of randomness gets its own stream derived from the run seed and a fixed tag,
//! so that switching a defect on does not shift the noise of unrelated sensors: with the same
//! seed, a defective run and its healthy twin differ only where the defect acts.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// SplitMix64 finaliser: a cheap bijective mix so that nearby seeds give unrelated streams.
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Independent stream `tag` of the run with `seed`.
pub(crate) fn stream(seed: u64, tag: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix64(seed ^ mix64(tag.wrapping_mul(0xA24B_AED4_963E_E407))))
}

/// A standard normal draw.
pub(crate) fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(StandardNormal)
}

/// Uniform draw in `[lo, hi)`.
pub(crate) fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// Ornstein-Uhlenbeck process (first-order Gauss-Markov): slowly wandering errors such as GPS
/// position error, wind gusts or drift, with stationary standard deviation `sigma` and
/// correlation time `tau`. Discretised exactly, so it is stable for any step.
#[derive(Debug, Clone)]
pub(crate) struct Ou {
    pub x: f64,
    a: f64,
    b: f64,
}

impl Ou {
    pub fn new(sigma: f64, tau: f64, dt: f64, rng: &mut ChaCha8Rng) -> Self {
        let a = (-dt / tau.max(1e-9)).exp();
        let b = sigma * (1.0 - a * a).max(0.0).sqrt();
        Ou { x: sigma * gauss(rng), a, b }
    }
    pub fn step(&mut self, rng: &mut ChaCha8Rng) -> f64 {
        self.x = self.a * self.x + self.b * gauss(rng);
        self.x
    }
}

/// Rounds `v` to `decimals` places (half away from zero), the resolution a channel is kept at.
pub(crate) fn round_to(v: f64, decimals: u8) -> f64 {
    let p = POW10[decimals as usize];
    (v * p).round() / p
}

pub(crate) const POW10: [f64; 10] = [1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| stream(7, 1).random()).collect();
        let mut s = stream(7, 1);
        let b: Vec<u64> = (0..4).map(|_| s.random()).collect();
        assert_eq!(a[0], b[0]);
        let mut t = stream(7, 2);
        let mut u = stream(8, 1);
        assert_ne!(t.random::<u64>(), b[0]);
        assert_ne!(u.random::<u64>(), b[0]);
    }

    #[test]
    fn ou_has_the_requested_spread() {
        let mut rng = stream(1, 1);
        let mut p = Ou::new(2.0, 0.05, 0.01, &mut rng);
        let n = 40_000;
        let var: f64 = (0..n).map(|_| p.step(&mut rng).powi(2)).sum::<f64>() / n as f64;
        assert!((var.sqrt() - 2.0).abs() < 0.15, "{}", var.sqrt());
    }
}
