//! `checkup bench`: the numeric core on the paper's shapes, timed the same way and printed in the
//! same line format as `tools/torch_ref.py bench`, so the two run side by side:
//!
//! ```text
//! infer_stateless W=50 H=256 windows=2451: median 0.412 s (min 0.401 max 0.433)
//! infer_stateless W=100 H=512 windows=2401: median ...
//! infer_stateful T=2500 H=512: median ...
//! train_step B=128 W=100 H=512: median 480 ms (min ... max ...)
//! ```
//!
//! Each workload runs once as warm-up, then `reps` timed repetitions; the median is reported.
//! Inputs are one 25 s, 34-channel run of standard-normal noise, as in the reference.

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use crate::model::precision::{Arithmetic, Precision};
use crate::model::vae::Engine;
use crate::model::{GruVae, GruVaeConfig, infer, kernels};
use crate::train::adam::Adam;

/// One timed workload.
#[derive(Debug, Clone, Serialize)]
pub struct BenchResult {
    pub name: String,
    /// The reference's label, e.g. `infer_stateless W=50 H=256 windows=2451`.
    pub label: String,
    pub median_s: f64,
    pub min_s: f64,
    pub max_s: f64,
    pub reps: usize,
}

impl BenchResult {
    /// The line `torch_ref.py bench` prints for the same workload.
    pub fn line(&self) -> String {
        if self.name == "train_step" {
            format!(
                "{}: median {:.0} ms (min {:.0} max {:.0})",
                self.label,
                self.median_s * 1e3,
                self.min_s * 1e3,
                self.max_s * 1e3
            )
        } else {
            format!("{}: median {:.3} s (min {:.3} max {:.3})", self.label, self.median_s, self.min_s, self.max_s)
        }
    }
}

/// What to time.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub reps: usize,
    /// 0 = all cores.
    pub threads: usize,
    /// Workload names to run (`infer_stateless_small`, `infer_stateless`, `infer_stateful`,
    /// `train_step`); empty = all.
    pub only: Vec<String>,
    /// Arithmetic of the stateless inference workloads (resolved on this CPU).
    pub precision: Precision,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions { reps: 5, threads: 0, only: Vec::new(), precision: Precision::Fp32 }
    }
}

fn time<F: FnMut()>(reps: usize, mut f: F) -> (f64, f64, f64) {
    f();
    let mut ts: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    (ts[ts.len() / 2], ts[0], ts[ts.len() - 1])
}

/// A header line: engine, SIMD level, threads, and the stateless workloads' arithmetic.
pub fn header(opts: &BenchOptions) -> String {
    let threads = opts.threads;
    let t = if threads == 0 { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) } else { threads };
    format!(
        "checkup {} threads {} simd {} stateless {}",
        env!("CARGO_PKG_VERSION"),
        t,
        kernels::simd_level(),
        match opts.precision.resolve() {
            Arithmetic::Fp32 => "fp32",
            Arithmetic::Bf16 => "bf16 (AMX)",
        }
    )
}

/// Runs the selected workloads, calling `report` after each (so the CLI prints as it goes).
pub fn run(opts: &BenchOptions, mut report: impl FnMut(&BenchResult)) -> Vec<BenchResult> {
    const T: usize = 2500;
    const F: usize = 34;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let run: Vec<f32> = (0..T * F).map(|_| StandardNormal.sample(&mut rng)).collect();
    let want = |n: &str| opts.only.is_empty() || opts.only.iter().any(|o| o == n);
    let mut out = Vec::new();
    let mut push = |r: BenchResult, out: &mut Vec<BenchResult>| {
        report(&r);
        out.push(r);
    };
    let arith = opts.precision.resolve();
    let model =
        |h: usize| GruVae::new(GruVaeConfig { features: F, hidden: h, latent: 3, layers: 1 }, 0).expect("valid shape");
    for (name, w, h) in [("infer_stateless_small", 50, 256), ("infer_stateless", 100, 512)] {
        if !want(name) {
            continue;
        }
        let m = model(h);
        let (med, lo, hi) = time(opts.reps, || {
            std::hint::black_box(infer::stateless(&m, &run, w, opts.threads, arith));
        });
        let label = format!("infer_stateless W={w} H={h} windows={}", T - w + 1);
        push(BenchResult { name: name.into(), label, median_s: med, min_s: lo, max_s: hi, reps: opts.reps }, &mut out);
    }
    if want("infer_stateful") {
        let m = model(512);
        let (med, lo, hi) = time(opts.reps, || {
            std::hint::black_box(infer::stateful(&m, &run, opts.threads));
        });
        push(
            BenchResult {
                name: "infer_stateful".into(),
                label: format!("infer_stateful T={T} H=512"),
                median_s: med,
                min_s: lo,
                max_s: hi,
                reps: opts.reps,
            },
            &mut out,
        );
    }
    if want("train_step") {
        let (b, w) = (128, 100);
        let mut m = model(512);
        let mut eng = Engine::new(opts.threads);
        let mut opt = Adam::new(m.n_params(), 1e-4);
        let n = T - w + 1;
        let mut batch = vec![0f32; b * w * F];
        let mut eps = vec![0f32; b * w * 3];
        let mut step = 0usize;
        let (med, lo, hi) = time(opts.reps.max(10), || {
            // The reference's batches: B consecutive windows from a moving start.
            let s = (step * 131) % (n - b);
            step += 1;
            for i in 0..b {
                batch[i * w * F..(i + 1) * w * F].copy_from_slice(&run[(s + i) * F..(s + i + w) * F]);
            }
            for e in eps.iter_mut() {
                *e = StandardNormal.sample(&mut rng);
            }
            eng.step(&m, &batch, b, w, Some(&eps), None, 0.1, true);
            opt.step(&mut m.params, &eng.grads);
        });
        push(
            BenchResult {
                name: "train_step".into(),
                label: format!("train_step B={b} W={w} H=512"),
                median_s: med,
                min_s: lo,
                max_s: hi,
                reps: opts.reps.max(10),
            },
            &mut out,
        );
    }
    out
}
