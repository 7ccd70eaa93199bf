//! Finite-difference checks of the hand-derived backward pass: for random small shapes (1 and 2
//! layers, with and without noise and carried initial state) every parameter tensor's analytic
//! gradient agrees with central differences of the loss.

use checkup::model::vae::{Engine, Norm};
use checkup::model::{GruVae, GruVaeConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Case {
    cfg: GruVaeConfig,
    b: usize,
    w: usize,
    noise: bool,
    carried: bool,
}

fn loss(m: &GruVae, x: &[f32], b: usize, w: usize, eps: Option<&[f32]>, h0: Option<&[f32]>, beta: f64) -> f64 {
    let r = Engine::new(1).step(m, x, b, w, eps, h0, beta, false);
    Norm::new(b, w, m.config.features, beta).loss(&r.sums)
}

fn check(case: &Case, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut m = GruVae::new(case.cfg, seed).unwrap();
    // Larger weights than the default init so every gate is away from its linear regime.
    for p in &mut m.params {
        *p *= 2.5;
    }
    let c = case.cfg;
    let x: Vec<f32> = (0..case.b * case.w * c.features).map(|_| rng.random_range(-1.5..1.5)).collect();
    let eps: Vec<f32> = (0..case.b * case.w * c.latent).map(|_| rng.random_range(-1.0..1.0)).collect();
    let h0: Vec<f32> = (0..2 * c.layers * case.b * c.hidden).map(|_| rng.random_range(-0.8..0.8)).collect();
    let eps = case.noise.then_some(&eps[..]);
    let h0 = case.carried.then_some(&h0[..]);
    let beta = 0.7;
    let mut eng = Engine::new(2);
    eng.step(&m, &x, case.b, case.w, eps, h0, beta, true);
    let grads = eng.grads.clone();
    for t in m.layout.tensors.clone() {
        let r = t.range();
        let gmax = grads[r.clone()].iter().fold(0f32, |a, b| a.max(b.abs())) as f64;
        // The largest-gradient entry plus a few random ones.
        let mut idx: Vec<usize> = (0..4).map(|_| rng.random_range(r.clone())).collect();
        idx.push(
            r.start + grads[r.clone()].iter().enumerate().max_by(|a, b| a.1.abs().total_cmp(&b.1.abs())).unwrap().0,
        );
        for i in idx {
            let orig = m.params[i];
            let h = 2e-3f32;
            m.params[i] = orig + h;
            let lp = loss(&m, &x, case.b, case.w, eps, h0, beta);
            m.params[i] = orig - h;
            let lm = loss(&m, &x, case.b, case.w, eps, h0, beta);
            m.params[i] = orig;
            let fd = (lp - lm) / (2.0 * h as f64);
            let an = grads[i] as f64;
            let tol = 2e-2 * an.abs().max(0.05 * gmax) + 2e-5;
            assert!(
                (fd - an).abs() <= tol,
                "{} [{}] (case F{} H{} L{} layers{} b{} W{} noise {} carried {}): analytic {an:e}, finite difference {fd:e}",
                t.name,
                i - r.start,
                c.features,
                c.hidden,
                c.latent,
                c.layers,
                case.b,
                case.w,
                case.noise,
                case.carried
            );
        }
    }
}

#[test]
fn finite_differences_match_every_parameter() {
    let cases = [
        Case {
            cfg: GruVaeConfig { features: 3, hidden: 5, latent: 2, layers: 1 },
            b: 3,
            w: 4,
            noise: true,
            carried: false,
        },
        Case {
            cfg: GruVaeConfig { features: 2, hidden: 9, latent: 3, layers: 2 },
            b: 2,
            w: 3,
            noise: true,
            carried: true,
        },
        Case {
            cfg: GruVaeConfig { features: 7, hidden: 3, latent: 1, layers: 1 },
            b: 1,
            w: 1,
            noise: false,
            carried: true,
        },
        Case {
            cfg: GruVaeConfig { features: 4, hidden: 6, latent: 3, layers: 2 },
            b: 5,
            w: 5,
            noise: false,
            carried: false,
        },
    ];
    for (k, c) in cases.iter().enumerate() {
        check(c, 100 + k as u64);
    }
}
