//! Inference: the reconstruction and latent mean (z = mu, deterministic) of every scored step of
//! a run.
//!
//! * **Stateless**: every hop-1 window of the run; the evaluated step of a window is its last,
//!   so steps `W-1 .. T-1` are scored. Windows are processed in chunks of consecutive starts that
//!   stay in cache, one step at a time through all layers, so only `[chunk, H]` states are live.
//!   The encoder's input projection of a time step is the same in every window containing it: it
//!   is computed once per step (`[T, 3H]`), and a chunk's rows at step `t` are one contiguous
//!   slice of it. Chunks are spread over threads; each chunk's result is independent of which
//!   thread ran it, so scores do not depend on the thread count.
//! * **Stateful**: one pass over the whole run (every step scored), layer by layer: one GEMM for
//!   each layer's input projection over all steps, then the recurrence as a matrix-vector product
//!   per step, split by hidden units across threads (each thread keeps its share of `W_hh` in
//!   its own cache), synchronised once per step.

use std::sync::atomic::{AtomicUsize, Ordering};

use super::GruVae;
use super::amx::{self, PackedBf16};
use super::gru::GruParams;
use super::kernels::{self, Mat, Par};
use super::packed::{PackedB, gemm_packed};
use super::precision::Arithmetic;

/// Reconstruction and latent mean of the scored steps.
#[derive(Debug, Clone, PartialEq)]
pub struct Inference {
    /// First scored time step (`W - 1` stateless, 0 stateful); scored steps are `first..T`.
    pub first: usize,
    /// `[N, F]`: reconstruction of scored step `first + i`, scaled units.
    pub recon: Vec<f32>,
    /// `[N, L]`: latent mean of that step (the KNN's query).
    pub mu: Vec<f32>,
}

impl Inference {
    pub fn n_steps(&self, features: usize) -> usize {
        self.recon.len() / features
    }
}

/// Windows per chunk: large enough for efficient GEMMs, small enough that the chunk's states
/// and gate buffers stay in L2.
pub const DEFAULT_CHUNK: usize = 192;

fn threads_or_all(threads: usize) -> usize {
    if threads == 0 { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) } else { threads }
}

/// The weights of the per-step products of one model in one arithmetic, packed once and shared
/// by all threads: by [`stateless_chunked`] per call, or kept by a caller that scores the same
/// model many times in small pieces (`watch`: one window per new row, where packing a
/// W = 100, H = 512 model's weights cost more than evaluating the window).
pub struct PackedWeights {
    arith: Arithmetic,
    /// The shape of the model packed (checked against the model it is used with).
    shape: super::GruVaeConfig,
    /// `W_hhᵀ [H, 3H]` per layer: encoder layers, then decoder layers (empty with bf16).
    whh: Vec<PackedB>,
    /// `W_ihᵀ` per layer (index 0 of the encoder unused: its projection is precomputed; with
    /// bf16 only the decoder's first layer, whose input z stays fp32).
    wih: Vec<PackedB>,
    /// `[mu | logvar] weightᵀ [H, 2L]`.
    head: PackedB,
    /// With bf16 arithmetic: `W_hhᵀ` per layer, and `W_ihᵀ` of the layers whose input is a
    /// hidden state (encoder layers after the first, decoder layers after the first), in AMX
    /// tile order; empty with fp32.
    bf16: Vec<Bf16Layer>,
}

/// One layer's weights for the bf16 products.
struct Bf16Layer {
    whh: PackedBf16,
    /// `None` for the two layers whose input is not a hidden state (encoder 0: precomputed;
    /// decoder 0: z, `L` wide, stays fp32).
    wih: Option<PackedBf16>,
}

impl PackedWeights {
    /// Packs `m`'s weights for `arith` ([`Arithmetic::Bf16`] needs [`amx::available`]).
    pub fn new(m: &GruVae, arith: Arithmetic) -> Self {
        assert!(arith == Arithmetic::Fp32 || amx::available(), "bf16 inference without AMX");
        let lay = &m.layout;
        let (h, l, layers) = (m.config.hidden, m.config.latent, m.config.layers);
        let all: Vec<GruParams> = lay.enc.iter().chain(&lay.dec).map(|g| GruParams::from_flat(&m.params, g)).collect();
        let bf16 = match arith {
            Arithmetic::Fp32 => Vec::new(),
            Arithmetic::Bf16 => all
                .iter()
                .enumerate()
                .map(|(k, p)| Bf16Layer {
                    whh: PackedBf16::new(p.w_hh, h, 3 * h, 1, h),
                    wih: (k != 0 && k != layers).then(|| PackedBf16::new(p.w_ih, p.input, 3 * h, 1, p.input)),
                })
                .collect(),
        };
        // Only what the arithmetic uses is packed: packing is per call, and `watch` calls once
        // per new batch of rows, often a single window.
        let fp32 = arith == Arithmetic::Fp32;
        PackedWeights {
            arith,
            shape: m.config,
            whh: all
                .iter()
                .map(|p| if fp32 { PackedB::new(Mat::dense(p.w_hh, 3 * h, h).t()) } else { PackedB::default() })
                .collect(),
            wih: all
                .iter()
                .enumerate()
                .map(|(k, p)| {
                    if fp32 || k == layers {
                        PackedB::new(Mat::dense(p.w_ih, 3 * h, p.input).t())
                    } else {
                        PackedB::default()
                    }
                })
                .collect(),
            head: PackedB::new(Mat::dense(&m.params[lay.head_w..lay.head_w + 2 * l * h], 2 * l, h).t()),
            bf16,
        }
    }
}

/// Per-thread buffers of the stateless pass.
struct ChunkScratch {
    apack: Vec<f32>,
    h: Vec<Vec<f32>>,
    h2: Vec<f32>,
    gi: Vec<f32>,
    gh: Vec<f32>,
    ml: Vec<f32>,
    /// bf16 arithmetic only: each layer's state rounded to bf16, `[rows_pad, k_pad]` with zero
    /// padding, the next step's tile operand.
    hb: Vec<Vec<u16>>,
    /// bf16 arithmetic only: one row block's tile product `[32, n_pad]`, compacted to
    /// `[32, 3H]` in `gh` when `n_pad != 3H`.
    tile_out: Vec<f32>,
}

impl ChunkScratch {
    fn new(chunk: usize, h: usize, l: usize, layers: usize, pw: &PackedWeights) -> Self {
        let rows_pad = chunk.div_ceil(amx::BLOCK) * amx::BLOCK;
        let (k_pad, n_pad) = pw.bf16.first().map(|b| (b.whh.k_pad, b.whh.n_pad)).unwrap_or((0, 0));
        let bf16 = pw.arith == Arithmetic::Bf16;
        ChunkScratch {
            apack: Vec::new(),
            h: vec![vec![0f32; chunk * h]; 2 * layers],
            h2: vec![0f32; chunk * h],
            gi: vec![0f32; if bf16 { rows_pad * n_pad } else { chunk * 3 * h }],
            gh: vec![0f32; chunk * 3 * h],
            ml: vec![0f32; chunk * 2 * l],
            hb: if bf16 { vec![vec![0u16; rows_pad * k_pad]; 2 * layers] } else { Vec::new() },
            tile_out: if bf16 { vec![0f32; amx::BLOCK * n_pad] } else { Vec::new() },
        }
    }
}

/// Stateless inference over a scaled run `x [T, F]` with windows of length `window` (hop 1).
/// Returns `T - W + 1` scored steps. `threads` 0 = all cores. `arith` is the arithmetic of the
/// per-step products ([`super::precision`]); [`Arithmetic::Bf16`] needs
/// [`amx::available`] (callers get it from [`super::precision::Precision::resolve`]).
pub fn stateless(m: &GruVae, x: &[f32], window: usize, threads: usize, arith: Arithmetic) -> Inference {
    stateless_chunked(m, x, window, threads, DEFAULT_CHUNK, arith)
}

/// [`stateless`] with an explicit chunk size (for benchmarks).
pub fn stateless_chunked(
    m: &GruVae,
    x: &[f32],
    window: usize,
    threads: usize,
    chunk: usize,
    arith: Arithmetic,
) -> Inference {
    stateless_packed(m, &PackedWeights::new(m, arith), x, window, threads, chunk)
}

/// [`stateless_chunked`] with weights packed by the caller ([`PackedWeights::new`] of the same
/// model), in the arithmetic they were packed for.
pub fn stateless_packed(
    m: &GruVae,
    pw: &PackedWeights,
    x: &[f32],
    window: usize,
    threads: usize,
    chunk: usize,
) -> Inference {
    let c = m.config;
    let (f, h, l, layers) = (c.features, c.hidden, c.latent, c.layers);
    assert_eq!(x.len() % f, 0);
    let t_len = x.len() / f;
    assert!(window >= 1 && t_len >= window, "run shorter than the window");
    let n_win = t_len - window + 1;
    let threads = threads_or_all(threads).min(n_win.div_ceil(chunk.max(1))).max(1);
    // Shared input projection of the first encoder layer: [T, 3H].
    let p0 = GruParams::from_flat(&m.params, &m.layout.enc[0]);
    let mut gi0 = vec![0f32; t_len * 3 * h];
    kernels::linear(
        &mut gi0,
        3 * h,
        Mat::dense(x, t_len, f),
        p0.w_ih,
        3 * h,
        Some(p0.b_ih),
        false,
        Par::Threads(threads),
    );
    let mut recon = vec![0f32; n_win * f];
    let mut mu = vec![0f32; n_win * l];
    let n_chunks = n_win.div_ceil(chunk);
    let next = AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::with_capacity(n_chunks));
    assert_eq!(pw.shape, c, "weights packed for a model of another shape");
    let work = || {
        let mut s = ChunkScratch::new(chunk, h, l, layers, pw);
        loop {
            let k = next.fetch_add(1, Ordering::Relaxed);
            if k >= n_chunks {
                break;
            }
            let s0 = k * chunk;
            let cn = chunk.min(n_win - s0);
            let (rc, mc) = run_chunk(m, pw, &gi0, s0, cn, window, &mut s);
            results.lock().unwrap_or_else(|p| p.into_inner()).push((s0, rc, mc));
        }
    };
    if threads == 1 {
        work();
    } else {
        std::thread::scope(|sc| {
            for _ in 0..threads {
                sc.spawn(work);
            }
        });
    }
    for (s0, rc, mc) in results.into_inner().unwrap_or_else(|p| p.into_inner()) {
        let cn = mc.len() / l;
        recon[s0 * f..(s0 + cn) * f].copy_from_slice(&rc);
        mu[s0 * l..(s0 + cn) * l].copy_from_slice(&mc);
    }
    Inference { first: window - 1, recon, mu }
}

/// One GRU step for `cn` rows: `h_out = GRU(gi, h_in)`.
#[allow(clippy::too_many_arguments)]
fn step(
    p: &GruParams,
    whh: &PackedB,
    gi: &[f32],
    gi_ld: usize,
    h_in: &[f32],
    h_out: &mut [f32],
    gh: &mut [f32],
    cn: usize,
    apack: &mut Vec<f32>,
) {
    let h = p.hidden;
    gemm_packed(&mut gh[..cn * 3 * h], 3 * h, Mat::dense(&h_in[..cn * h], cn, h), whh, false, apack);
    kernels::gates_fwd(cn, h, gi, gi_ld, &gh[..cn * 3 * h], p.b_hh, &h_in[..cn * h], &mut h_out[..cn * h], None);
}

/// `dst [cn, N] = x · packed + bias`.
fn project(dst: &mut [f32], x: Mat, w: &PackedB, bias: &[f32], apack: &mut Vec<f32>) {
    let n = w.n;
    for i in 0..x.rows {
        dst[i * n..(i + 1) * n].copy_from_slice(bias);
    }
    gemm_packed(dst, n, x, w, true, apack);
}

/// The windows starting at `s0 .. s0 + cn`, all layers, one step at a time. Returns the last
/// step's reconstruction `[cn, F]` and latent mean `[cn, L]`.
#[allow(clippy::too_many_arguments)]
fn run_chunk(
    m: &GruVae,
    pw: &PackedWeights,
    gi0: &[f32],
    s0: usize,
    cn: usize,
    window: usize,
    s: &mut ChunkScratch,
) -> (Vec<f32>, Vec<f32>) {
    let c = m.config;
    let (f, h, l, layers) = (c.features, c.hidden, c.latent, c.layers);
    let lay = &m.layout;
    for v in s.h.iter_mut() {
        v[..cn * h].fill(0.0);
    }
    for v in s.hb.iter_mut() {
        v.fill(0);
    }
    let all: Vec<GruParams> = lay.enc.iter().chain(&lay.dec).map(|g| GruParams::from_flat(&m.params, g)).collect();
    let head_b = &m.params[lay.head_b..lay.head_b + 2 * l];
    let bf16 = pw.arith == Arithmetic::Bf16;
    let rows_pad = cn.div_ceil(amx::BLOCK) * amx::BLOCK;
    for t in 0..window {
        for (k, p) in all.iter().enumerate() {
            let mut gi_ld = 3 * h;
            let gi: &[f32] = if k == 0 {
                // Encoder layer 0 reads its rows straight from the shared projection.
                &gi0[(s0 + t) * 3 * h..(s0 + t + cn) * 3 * h]
            } else if k == layers {
                // Decoder input z = mu: the first L columns of each head row (fp32: L is tiny).
                project(&mut s.gi[..cn * 3 * h], Mat::new(&s.ml, cn, l, 2 * l), &pw.wih[k], p.b_ih, &mut s.apack);
                &s.gi
            } else if let Some(w) = pw.bf16.get(k).and_then(|b| b.wih.as_ref()) {
                // A deeper layer's input, the layer below's state: one more tile product.
                gi_ld = w.n_pad;
                for i in 0..rows_pad {
                    s.gi[i * gi_ld..i * gi_ld + 3 * h].copy_from_slice(p.b_ih);
                }
                amx::gemm_bf16(&mut s.gi, gi_ld, &s.hb[k - 1], w.k_pad, cn, w, true);
                &s.gi
            } else {
                project(
                    &mut s.gi[..cn * 3 * h],
                    Mat::dense(&s.h[k - 1][..cn * h], cn, h),
                    &pw.wih[k],
                    p.b_ih,
                    &mut s.apack,
                );
                &s.gi
            };
            if bf16 {
                // One block of rows at a time, product then gates, so the block's `[32, 3H]`
                // product is still in L2 when the gates read it. Each block's product reads only
                // its own rows of the bf16 state, so its new state can replace them at once.
                let w = &pw.bf16[k].whh;
                for r0 in (0..cn).step_by(amx::BLOCK) {
                    let rows = amx::BLOCK.min(cn - r0);
                    amx::gemm_bf16(&mut s.tile_out, w.n_pad, &s.hb[k][r0 * w.k_pad..], w.k_pad, rows, w, false);
                    let gh: &[f32] = if w.n_pad == 3 * h {
                        &s.tile_out
                    } else {
                        for i in 0..rows {
                            s.gh[i * 3 * h..(i + 1) * 3 * h]
                                .copy_from_slice(&s.tile_out[i * w.n_pad..i * w.n_pad + 3 * h]);
                        }
                        &s.gh
                    };
                    let span = r0 * h..(r0 + rows) * h;
                    kernels::gates_fwd(
                        rows,
                        h,
                        &gi[r0 * gi_ld..],
                        gi_ld,
                        gh,
                        p.b_hh,
                        &s.h[k][span.clone()],
                        &mut s.h2[span.clone()],
                        None,
                    );
                    amx::to_bf16_rows(&s.h2[span], h, rows, h, &mut s.hb[k][r0 * w.k_pad..], w.k_pad);
                }
            } else {
                step(p, &pw.whh[k], gi, gi_ld, &s.h[k], &mut s.h2, &mut s.gh, cn, &mut s.apack);
            }
            std::mem::swap(&mut s.h[k], &mut s.h2);
            if k == layers - 1 {
                project(&mut s.ml[..cn * 2 * l], Mat::dense(&s.h[k][..cn * h], cn, h), &pw.head, head_b, &mut s.apack);
            }
        }
    }
    let mut recon = vec![0f32; cn * f];
    kernels::linear(
        &mut recon,
        f,
        Mat::dense(&s.h[2 * layers - 1][..cn * h], cn, h),
        &m.params[lay.out_w..lay.out_w + f * h],
        f,
        Some(&m.params[lay.out_b..lay.out_b + f]),
        false,
        Par::Seq,
    );
    let mut mu = vec![0f32; cn * l];
    for i in 0..cn {
        mu[i * l..(i + 1) * l].copy_from_slice(&s.ml[i * 2 * l..i * 2 * l + l]);
    }
    (recon, mu)
}

/// A raw pointer that may cross threads; every use writes disjoint ranges between barriers.
#[derive(Clone, Copy)]
struct SharedMut(*mut f32);
// SAFETY: only used inside `recurrence`, where threads write disjoint index ranges and a barrier
// orders every write before any read of the next step.
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

/// A spinning barrier for a handful of threads that meet once per time step (a futex-based
/// barrier costs more than the step itself).
struct SpinBarrier {
    n: usize,
    count: AtomicUsize,
    generation: AtomicUsize,
}

impl SpinBarrier {
    fn new(n: usize) -> Self {
        SpinBarrier { n, count: AtomicUsize::new(0), generation: AtomicUsize::new(0) }
    }
    fn wait(&self) {
        let generation = self.generation.load(Ordering::Acquire);
        if self.count.fetch_add(1, Ordering::AcqRel) + 1 == self.n {
            self.count.store(0, Ordering::Relaxed);
            self.generation.store(generation + 1, Ordering::Release);
        } else {
            let mut spins = 0u32;
            while self.generation.load(Ordering::Acquire) == generation {
                spins += 1;
                if spins < 1 << 14 {
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
        }
    }
}

/// The recurrence of one layer over `T` steps, from zero state. `gi [T, 3H]` holds the input
/// projection (with `b_ih`); returns the outputs `[T, H]`.
fn recurrence(p: &GruParams, gi: &[f32], t_len: usize, threads: usize) -> Vec<f32> {
    let h = p.hidden;
    let mut out = vec![0f32; t_len * h];
    let zeros = vec![0f32; h];
    // Split the hidden units into contiguous ranges, a multiple of 16 wide where possible.
    let threads = threads.clamp(1, (h / 32).max(1));
    let per = (h.div_ceil(threads)).div_ceil(16) * 16;
    let ranges: Vec<(usize, usize)> =
        (0..threads).map(|k| (k * per).min(h)).map(|a| (a, (a + per).min(h))).filter(|(a, b)| b > a).collect();
    let barrier = SpinBarrier::new(ranges.len());
    let outp = SharedMut(out.as_mut_ptr());
    let body = |(a, b): (usize, usize)| {
        let n = b - a;
        // This thread's rows of W_hh for the three gates, packed contiguously: [3n, H].
        let mut w = Vec::with_capacity(3 * n * h);
        for g in 0..3 {
            w.extend_from_slice(&p.w_hh[(g * h + a) * h..(g * h + b) * h]);
        }
        let bh = [&p.b_hh[a..b], &p.b_hh[h + a..h + b], &p.b_hh[2 * h + a..2 * h + b]];
        let mut gh = vec![0f32; 3 * n];
        let mut hn = vec![0f32; n];
        let op = outp;
        for t in 0..t_len {
            // SAFETY: step t-1's row was completed by all threads before the barrier below.
            let hp: &[f32] =
                if t == 0 { &zeros } else { unsafe { std::slice::from_raw_parts(op.0.add((t - 1) * h), h) } };
            kernels::gemv(&w, h, hp, &mut gh);
            let g = &gi[t * 3 * h..(t + 1) * 3 * h];
            kernels::gates_fwd_part(
                [&g[a..b], &g[h + a..h + b], &g[2 * h + a..2 * h + b]],
                [&gh[..n], &gh[n..2 * n], &gh[2 * n..]],
                bh,
                &hp[a..b],
                &mut hn,
            );
            // SAFETY: this thread alone writes columns a..b of row t.
            unsafe { std::ptr::copy_nonoverlapping(hn.as_ptr(), op.0.add(t * h + a), n) };
            if ranges.len() > 1 {
                barrier.wait();
            }
        }
    };
    if ranges.len() == 1 {
        body(ranges[0]);
    } else {
        std::thread::scope(|s| {
            for &r in &ranges[1..] {
                s.spawn(move || body(r));
            }
            body(ranges[0]);
        });
    }
    out
}

/// Stateful inference over a whole scaled run `x [T, F]` from zero state: every step scored.
pub fn stateful(m: &GruVae, x: &[f32], threads: usize) -> Inference {
    let c = m.config;
    let (f, h, l, layers) = (c.features, c.hidden, c.latent, c.layers);
    assert_eq!(x.len() % f, 0);
    let t_len = x.len() / f;
    let threads = threads_or_all(threads);
    let lay = &m.layout;
    let mut gi = vec![0f32; t_len * 3 * h];
    let mut seq: Vec<f32> = x.to_vec();
    let mut input = f;
    for g in &lay.enc {
        let p = GruParams::from_flat(&m.params, g);
        kernels::linear(
            &mut gi,
            3 * h,
            Mat::dense(&seq, t_len, input),
            p.w_ih,
            3 * h,
            Some(p.b_ih),
            false,
            Par::Threads(threads),
        );
        seq = recurrence(&p, &gi, t_len, threads);
        input = h;
    }
    let mut ml = vec![0f32; t_len * 2 * l];
    kernels::linear(
        &mut ml,
        2 * l,
        Mat::dense(&seq, t_len, h),
        &m.params[lay.head_w..lay.head_w + 2 * l * h],
        2 * l,
        Some(&m.params[lay.head_b..lay.head_b + 2 * l]),
        false,
        Par::Threads(threads),
    );
    let mut mu = vec![0f32; t_len * l];
    for t in 0..t_len {
        mu[t * l..(t + 1) * l].copy_from_slice(&ml[t * 2 * l..t * 2 * l + l]);
    }
    seq = mu.clone();
    input = l;
    for g in &lay.dec {
        let p = GruParams::from_flat(&m.params, g);
        kernels::linear(
            &mut gi,
            3 * h,
            Mat::dense(&seq, t_len, input),
            p.w_ih,
            3 * h,
            Some(p.b_ih),
            false,
            Par::Threads(threads),
        );
        seq = recurrence(&p, &gi, t_len, threads);
        input = h;
    }
    let mut recon = vec![0f32; t_len * f];
    kernels::linear(
        &mut recon,
        f,
        Mat::dense(&seq, t_len, h),
        &m.params[lay.out_w..lay.out_w + f * h],
        f,
        Some(&m.params[lay.out_b..lay.out_b + f]),
        false,
        Par::Threads(threads),
    );
    let _ = layers;
    Inference { first: 0, recon, mu }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::GruVaeConfig;
    use crate::model::vae::{Block, Packs, Workspace};

    fn model(layers: usize) -> GruVae {
        GruVae::new(GruVaeConfig { features: 4, hidden: 40, latent: 3, layers }, 9).unwrap()
    }

    fn run(t: usize, f: usize) -> Vec<f32> {
        (0..t * f).map(|i| ((i as f32) * 0.37).sin() * 1.3).collect()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    /// The chunked, shared-projection stateless pass equals running each window through the
    /// training forward (z = mu) and taking its last step — for any chunk size and thread count.
    #[test]
    fn stateless_equals_per_window_forward() {
        for layers in [1, 2] {
            let m = model(layers);
            let (t, w, f, l) = (37, 6, 4, 3);
            let x = run(t, f);
            let n = t - w + 1;
            let mut ws = Workspace::new();
            let mut want_r = Vec::new();
            let mut want_m = Vec::new();
            for s in 0..n {
                let blk = Block { x: &x[s * f..(s + w) * f], b: 1, w, eps: None, h0: None };
                ws.forward(&m, &Packs::new(&m), &blk);
                let r = ws.recon(1, w, f);
                want_r.extend_from_slice(&r[(w - 1) * f..]);
                let (mu, _) = ws.mu_logvar(1, w, l);
                want_m.extend_from_slice(&mu[(w - 1) * l..]);
            }
            let base = stateless_chunked(&m, &x, w, 1, 7, Arithmetic::Fp32);
            assert_eq!(base.first, w - 1);
            assert!(max_diff(&base.recon, &want_r) < 1e-5, "layers {layers}: {}", max_diff(&base.recon, &want_r));
            assert!(max_diff(&base.mu, &want_m) < 1e-5);
            for (threads, chunk) in [(2, 7), (3, 5), (2, 64)] {
                let o = stateless_chunked(&m, &x, w, threads, chunk, Arithmetic::Fp32);
                if chunk == 7 {
                    assert_eq!(o, base, "thread count must not change results");
                }
                assert!(max_diff(&o.recon, &want_r) < 1e-5);
            }
        }
    }

    /// bf16 inference (AMX) against fp32 on the same model: every output within bf16's rounding
    /// (operands rounded to 8 significant bits, sums in fp32), for one and two layers, a hidden
    /// size that is not a multiple of the tiles (40: padded K, and N = 120 compacted) and one
    /// that is (64); and, like fp32, independent of chunk size and thread count. Skipped (with
    /// a note) where the CPU has no AMX-BF16.
    #[test]
    fn bf16_stateless_tracks_fp32_and_ignores_chunking() {
        if !amx::available() {
            eprintln!("SKIPPED: this CPU (or CHECKUP_NO_AMX) has no AMX-BF16");
            return;
        }
        for (layers, hidden) in [(1, 40), (2, 40), (1, 64), (2, 64)] {
            let m = GruVae::new(GruVaeConfig { features: 4, hidden, latent: 3, layers }, 9).unwrap();
            let (t, w, f) = (70, 12, 4);
            let x = run(t, f);
            let want = stateless_chunked(&m, &x, w, 1, 7, Arithmetic::Fp32);
            let got = stateless_chunked(&m, &x, w, 1, 7, Arithmetic::Bf16);
            let scale = want.recon.iter().fold(0f32, |a, v| a.max(v.abs()));
            let (dr, dm) = (max_diff(&got.recon, &want.recon), max_diff(&got.mu, &want.mu));
            assert!(dr < 0.02 * scale && dm < 0.02, "layers {layers} H {hidden}: recon {dr} (scale {scale}), mu {dm}");
            assert!(dr > 0.0, "bf16 must differ from fp32 somewhere (else the fp32 path ran)");
            for (threads, chunk) in [(2, 7), (3, 33), (2, 64)] {
                assert_eq!(stateless_chunked(&m, &x, w, threads, chunk, Arithmetic::Bf16), got, "{threads} {chunk}");
            }
        }
    }

    /// The stateful pass equals one forward over the whole run as a single window, on any
    /// number of threads.
    #[test]
    fn stateful_equals_whole_run_forward() {
        for layers in [1, 2] {
            let m = model(layers);
            let (t, f, l) = (29, 4, 3);
            let x = run(t, f);
            let mut ws = Workspace::new();
            ws.forward(&m, &Packs::new(&m), &Block { x: &x, b: 1, w: t, eps: None, h0: None });
            let want_r = ws.recon(1, t, f);
            let (want_m, _) = ws.mu_logvar(1, t, l);
            let one = stateful(&m, &x, 1);
            assert!(max_diff(&one.recon, &want_r) < 1e-5);
            assert!(max_diff(&one.mu, &want_m) < 1e-5);
            let two = stateful(&m, &x, 2);
            assert!(max_diff(&two.recon, &want_r) < 1e-5);
            assert_eq!(one.first, 0);
        }
    }
}
