//! The whole GRU-VAE on a block of windows: forward with caches, loss, and backward into a flat
//! gradient buffer; and the multi-threaded training step that splits a batch into per-thread
//! blocks of rows (each thread owns its rows from input to gradient, so there is no
//! synchronisation inside a step, and the fixed split keeps results bit-identical run to run).

use super::GruVae;
use super::gru::{self, BackwardScratch, GruGrads, GruParams, LayerCache};
use super::kernels::{self, Mat, Par};
use super::packed::PackedB;

/// One block of windows. Batch-major inputs, as [`crate::windows::fill_batch`] produces them.
#[derive(Clone, Copy)]
pub struct Block<'a> {
    /// `[b, W, F]`
    pub x: &'a [f32],
    pub b: usize,
    pub w: usize,
    /// Reparameterisation noise `[b, W, L]`; `None` uses `z = mu` (inference, hold-out loss).
    pub eps: Option<&'a [f32]>,
    /// Initial hidden states `[2 * layers, b, H]` (encoder layers, then decoder layers), e.g. carried
    /// over from the previous window in TBPTT; `None` for zeros.
    pub h0: Option<&'a [f32]>,
}

/// Unnormalised loss sums of a block.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossSums {
    /// Σ over the block's `b * W * F` elements of `(x' - x)²`.
    pub sse: f64,
    /// Σ over the block's `b * W` steps of `KL(q(z|x) || N(0, I))` (summed over latent dims).
    pub kl: f64,
}

impl LossSums {
    pub fn add(&mut self, o: LossSums) {
        self.sse += o.sse;
        self.kl += o.kl;
    }
}

/// How block sums become the batch loss: `sse / elems + beta * kl / steps`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Norm {
    /// `B * W` of the whole batch.
    pub steps: f64,
    /// `B * W * F` of the whole batch.
    pub elems: f64,
    pub beta: f64,
}

impl Norm {
    pub fn new(batch: usize, window: usize, features: usize, beta: f64) -> Self {
        Norm { steps: (batch * window) as f64, elems: (batch * window * features) as f64, beta }
    }
    pub fn mse(&self, s: &LossSums) -> f64 {
        s.sse / self.elems
    }
    pub fn kl(&self, s: &LossSums) -> f64 {
        s.kl / self.steps
    }
    pub fn loss(&self, s: &LossSums) -> f64 {
        self.mse(s) + self.beta * self.kl(s)
    }
}

/// The recurrent weights packed for the step products, once per training step and shared by
/// every thread: `W_hhᵀ` for the forward and `W_hh` for the backward pass, per GRU layer
/// (encoder layers, then decoder layers).
#[derive(Default)]
pub struct Packs {
    pub fwd: Vec<PackedB>,
    pub bwd: Vec<PackedB>,
}

impl Packs {
    /// (Re)packs the weights of `m` (reusing allocations).
    pub fn update(&mut self, m: &GruVae) {
        let h = m.config.hidden;
        let n = 2 * m.config.layers;
        self.fwd.resize_with(n, PackedB::default);
        self.bwd.resize_with(n, PackedB::default);
        for (k, g) in m.layout.enc.iter().chain(&m.layout.dec).enumerate() {
            let w = &m.params[g.w_hh..g.w_hh + 3 * h * h];
            self.fwd[k].repack(Mat::dense(w, 3 * h, h).t());
            self.bwd[k].repack(Mat::dense(w, 3 * h, h));
        }
    }
    pub fn new(m: &GruVae) -> Self {
        let mut p = Packs::default();
        p.update(m);
        p
    }
}

/// Reusable buffers of one thread (allocation per step would page-fault hundreds of MB).
#[derive(Default)]
pub struct Workspace {
    /// `[W * b, F]`, time-major input.
    xt: Vec<f32>,
    /// `[W * b, L]`, time-major noise.
    eps: Vec<f32>,
    enc: Vec<LayerCache>,
    dec: Vec<LayerCache>,
    /// `[W * b, 2L]`: mu | logvar per row.
    ml: Vec<f32>,
    /// `[W * b, L]`
    z: Vec<f32>,
    /// `[W * b, F]`, reconstruction.
    y: Vec<f32>,
    // backward
    dy: Vec<f32>,
    da: Vec<f32>,
    db: Vec<f32>,
    dml: Vec<f32>,
    scratch: BackwardScratch,
    has_eps: bool,
}

fn resize(v: &mut Vec<f32>, n: usize) {
    if v.len() != n {
        v.resize(n, 0.0);
    }
}

impl Workspace {
    pub fn new() -> Self {
        Self::default()
    }

    /// Forward pass of `blk`, filling the caches; returns the block's loss sums.
    pub fn forward(&mut self, m: &GruVae, packs: &Packs, blk: &Block) -> LossSums {
        let c = m.config;
        let (f, h, l, layers) = (c.features, c.hidden, c.latent, c.layers);
        let (b, w) = (blk.b, blk.w);
        let rows = b * w;
        assert_eq!(blk.x.len(), rows * f, "block input must be [b, W, F]");
        resize(&mut self.xt, rows * f);
        kernels::swap01(blk.x, b, w, f, &mut self.xt);
        self.has_eps = blk.eps.is_some();
        if let Some(e) = blk.eps {
            assert_eq!(e.len(), rows * l, "eps must be [b, W, L]");
            resize(&mut self.eps, rows * l);
            kernels::swap01(e, b, w, l, &mut self.eps);
        }
        if let Some(h0) = blk.h0 {
            assert_eq!(h0.len(), 2 * layers * b * h, "h0 must be [2 * layers, b, H]");
        }
        self.enc.resize_with(layers, LayerCache::default);
        self.dec.resize_with(layers, LayerCache::default);
        let h0_of = |k: usize| blk.h0.map(|h0| &h0[k * b * h..(k + 1) * b * h]);
        // Encoder.
        for k in 0..layers {
            let p = GruParams::from_flat(&m.params, &m.layout.enc[k]);
            let (below, cur) = self.enc.split_at_mut(k);
            let input: &[f32] = if k == 0 { &self.xt } else { below[k - 1].outputs(b, h) };
            gru::forward(&p, &packs.fwd[k], input, w, b, h0_of(k), &mut cur[0]);
        }
        // Heads and reparameterisation.
        let he = self.enc[layers - 1].outputs(b, h);
        resize(&mut self.ml, rows * 2 * l);
        let lay = &m.layout;
        kernels::linear(
            &mut self.ml,
            2 * l,
            Mat::dense(he, rows, h),
            &m.params[lay.head_w..lay.head_w + 2 * l * h],
            2 * l,
            Some(&m.params[lay.head_b..lay.head_b + 2 * l]),
            false,
            Par::Seq,
        );
        resize(&mut self.z, rows * l);
        let mut kl = 0f64;
        for r in 0..rows {
            for j in 0..l {
                let mu = self.ml[r * 2 * l + j];
                let lv = self.ml[r * 2 * l + l + j];
                self.z[r * l + j] = if self.has_eps { mu + (0.5 * lv).exp() * self.eps[r * l + j] } else { mu };
                kl += -0.5 * (1.0 + lv as f64 - (mu as f64).powi(2) - (lv as f64).exp());
            }
        }
        // Decoder.
        for k in 0..layers {
            let p = GruParams::from_flat(&m.params, &m.layout.dec[k]);
            let (below, cur) = self.dec.split_at_mut(k);
            let input: &[f32] = if k == 0 { &self.z } else { below[k - 1].outputs(b, h) };
            gru::forward(&p, &packs.fwd[layers + k], input, w, b, h0_of(layers + k), &mut cur[0]);
        }
        let hd = self.dec[layers - 1].outputs(b, h);
        resize(&mut self.y, rows * f);
        kernels::linear(
            &mut self.y,
            f,
            Mat::dense(hd, rows, h),
            &m.params[lay.out_w..lay.out_w + f * h],
            f,
            Some(&m.params[lay.out_b..lay.out_b + f]),
            false,
            Par::Seq,
        );
        let sse = self.y.iter().zip(&self.xt).map(|(a, b)| ((a - b) as f64).powi(2)).sum();
        LossSums { sse, kl }
    }

    /// Backward pass of the last [`forward`](Self::forward); accumulates into `grad` (the flat
    /// layout of `m.params`).
    pub fn backward(&mut self, m: &GruVae, packs: &Packs, blk: &Block, norm: &Norm, grad: &mut [f32], par: Par) {
        let c = m.config;
        let (f, h, l, layers) = (c.features, c.hidden, c.latent, c.layers);
        let (b, w) = (blk.b, blk.w);
        let rows = b * w;
        assert_eq!(grad.len(), m.layout.total);
        let lay = &m.layout;
        // Output layer: dy = 2 (x' - x) / (B W F).
        resize(&mut self.dy, rows * f);
        let s = (2.0 / norm.elems) as f32;
        for ((d, y), x) in self.dy.iter_mut().zip(&self.y).zip(&self.xt) {
            *d = s * (y - x);
        }
        let hd = self.dec[layers - 1].outputs(b, h);
        kernels::gemm(
            &mut grad[lay.out_w..lay.out_w + f * h],
            h,
            Mat::dense(&self.dy, rows, f).t(),
            Mat::dense(hd, rows, h),
            true,
            par,
        );
        kernels::col_sum(&mut grad[lay.out_b..lay.out_b + f], &self.dy, rows, f, f);
        resize(&mut self.da, rows * h);
        resize(&mut self.db, rows * h);
        kernels::gemm(
            &mut self.da,
            h,
            Mat::dense(&self.dy, rows, f),
            Mat::dense(&m.params[lay.out_w..lay.out_w + f * h], f, h),
            false,
            par,
        );
        // Decoder, top-down; `da` holds the gradient w.r.t. the current layer's outputs.
        for k in (0..layers).rev() {
            let p = GruParams::from_flat(&m.params, &lay.dec[k]);
            let input: &[f32] = if k == 0 { &self.z } else { self.dec[k - 1].outputs(b, h) };
            let mut g = GruGrads::from_flat(grad, &lay.dec[k]);
            let dx_len = rows * p.input;
            gru::backward(
                &p,
                &packs.bwd[layers + k],
                input,
                w,
                b,
                &self.dec[k],
                &self.da,
                &mut self.scratch,
                &mut g,
                Some(&mut self.db[..dx_len]),
                par,
            );
            std::mem::swap(&mut self.da, &mut self.db);
        }
        // `da[..rows * L]` is now dL/dz. Through the reparameterisation and the KL term.
        resize(&mut self.dml, rows * 2 * l);
        let (kb, nrm) = (norm.beta, norm.steps);
        for r in 0..rows {
            for j in 0..l {
                let mu = self.ml[r * 2 * l + j];
                let lv = self.ml[r * 2 * l + l + j];
                let dz = self.da[r * l + j];
                let dmu = dz as f64 + kb * mu as f64 / nrm;
                let mut dlv = kb * 0.5 * ((lv as f64).exp() - 1.0) / nrm;
                if self.has_eps {
                    dlv += (dz * self.eps[r * l + j] * 0.5 * (0.5 * lv).exp()) as f64;
                }
                self.dml[r * 2 * l + j] = dmu as f32;
                self.dml[r * 2 * l + l + j] = dlv as f32;
            }
        }
        let he = self.enc[layers - 1].outputs(b, h);
        kernels::gemm(
            &mut grad[lay.head_w..lay.head_w + 2 * l * h],
            h,
            Mat::dense(&self.dml, rows, 2 * l).t(),
            Mat::dense(he, rows, h),
            true,
            par,
        );
        kernels::col_sum(&mut grad[lay.head_b..lay.head_b + 2 * l], &self.dml, rows, 2 * l, 2 * l);
        resize(&mut self.da, rows * h);
        kernels::gemm(
            &mut self.da,
            h,
            Mat::dense(&self.dml, rows, 2 * l),
            Mat::dense(&m.params[lay.head_w..lay.head_w + 2 * l * h], 2 * l, h),
            false,
            par,
        );
        // Encoder, top-down. The input gradient of layer 0 is not needed.
        for k in (0..layers).rev() {
            let p = GruParams::from_flat(&m.params, &lay.enc[k]);
            let input: &[f32] = if k == 0 { &self.xt } else { self.enc[k - 1].outputs(b, h) };
            let mut g = GruGrads::from_flat(grad, &lay.enc[k]);
            let dx = if k == 0 { None } else { Some(&mut self.db[..rows * h]) };
            gru::backward(&p, &packs.bwd[k], input, w, b, &self.enc[k], &self.da, &mut self.scratch, &mut g, dx, par);
            std::mem::swap(&mut self.da, &mut self.db);
        }
    }

    /// Reconstruction of the last forward pass, batch-major `[b, W, F]`.
    pub fn recon(&self, b: usize, w: usize, f: usize) -> Vec<f32> {
        let mut out = vec![0f32; self.y.len()];
        kernels::swap01(&self.y, w, b, f, &mut out);
        out
    }

    /// `(mu, logvar)` of the last forward pass, each batch-major `[b, W, L]`.
    pub fn mu_logvar(&self, b: usize, w: usize, l: usize) -> (Vec<f32>, Vec<f32>) {
        let rows = b * w;
        let mut mu_t = vec![0f32; rows * l];
        let mut lv_t = vec![0f32; rows * l];
        for r in 0..rows {
            mu_t[r * l..(r + 1) * l].copy_from_slice(&self.ml[r * 2 * l..r * 2 * l + l]);
            lv_t[r * l..(r + 1) * l].copy_from_slice(&self.ml[r * 2 * l + l..(r + 1) * 2 * l]);
        }
        let (mut mu, mut lv) = (vec![0f32; rows * l], vec![0f32; rows * l]);
        kernels::swap01(&mu_t, w, b, l, &mut mu);
        kernels::swap01(&lv_t, w, b, l, &mut lv);
        (mu, lv)
    }

    /// Final hidden states of the last forward pass, `[2 * layers, b, H]` (for TBPTT carry-over).
    pub fn final_states(&self, w: usize, b: usize, h: usize, out: &mut [f32]) {
        let layers = self.enc.len();
        assert_eq!(out.len(), 2 * layers * b * h);
        for (k, c) in self.enc.iter().chain(self.dec.iter()).enumerate() {
            out[k * b * h..(k + 1) * b * h].copy_from_slice(c.last(w, b, h));
        }
    }
}

/// One thread's share of a training step: its workspace and its gradient buffer.
#[derive(Default)]
struct Worker {
    ws: Workspace,
    grad: Vec<f32>,
    h0: Vec<f32>,
    hf: Vec<f32>,
}

/// The result of [`Engine::step`].
#[derive(Debug, Clone)]
pub struct StepResult {
    pub sums: LossSums,
    /// `[2 * layers, B, H]`: every layer's final hidden state (carry it into the next window).
    pub h_final: Vec<f32>,
}

/// Splits `B` rows into `parts` contiguous blocks: `(start, len)` per block, fixed by `(B, parts)`.
pub fn split_rows(batch: usize, parts: usize) -> Vec<(usize, usize)> {
    let parts = parts.clamp(1, batch.max(1));
    let base = batch / parts;
    let extra = batch % parts;
    let mut out = Vec::with_capacity(parts);
    let mut s = 0;
    for k in 0..parts {
        let n = base + usize::from(k < extra);
        out.push((s, n));
        s += n;
    }
    out
}

/// The training engine: per-thread workspaces, the packed recurrent weights and the summed
/// gradient, reused from step to step.
pub struct Engine {
    workers: Vec<Worker>,
    packs: Packs,
    /// The gradient of the last [`step`](Self::step) with `backward`, in the parameters' layout.
    pub grads: Vec<f32>,
}

impl Engine {
    /// An engine for `threads` threads (0 = all cores).
    pub fn new(threads: usize) -> Engine {
        let t = if threads == 0 { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) } else { threads };
        Engine { workers: (0..t).map(|_| Worker::default()).collect(), packs: Packs::default(), grads: Vec::new() }
    }

    pub fn threads(&self) -> usize {
        self.workers.len()
    }

    /// Forward (+ backward) of a whole batch `x [B, W, F]`. With `backward`, [`grads`](Self::grads)
    /// holds the gradient of `mse + beta * kl` (normalised over the whole batch); without, only
    /// the loss is computed (hold-out evaluation).
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        m: &GruVae,
        x: &[f32],
        batch: usize,
        window: usize,
        eps: Option<&[f32]>,
        h0: Option<&[f32]>,
        beta: f64,
        backward: bool,
    ) -> StepResult {
        let c = m.config;
        let (f, h, l, layers) = (c.features, c.hidden, c.latent, c.layers);
        assert_eq!(x.len(), batch * window * f, "batch must be [B, W, F]");
        let norm = Norm::new(batch, window, f, beta);
        self.packs.update(m);
        let packs = &self.packs;
        let blocks = split_rows(batch, self.workers.len());
        let per_row_x = window * f;
        let per_row_e = window * l;
        let run = |wk: &mut Worker, (r0, n): (usize, usize)| -> LossSums {
            if let Some(h0) = h0 {
                resize(&mut wk.h0, 2 * layers * n * h);
                for k in 0..2 * layers {
                    let src = &h0[(k * batch + r0) * h..(k * batch + r0 + n) * h];
                    wk.h0[k * n * h..(k + 1) * n * h].copy_from_slice(src);
                }
            }
            let blk = Block {
                x: &x[r0 * per_row_x..(r0 + n) * per_row_x],
                b: n,
                w: window,
                eps: eps.map(|e| &e[r0 * per_row_e..(r0 + n) * per_row_e]),
                h0: h0.map(|_| &wk.h0[..]),
            };
            let sums = wk.ws.forward(m, packs, &blk);
            if backward {
                resize(&mut wk.grad, m.layout.total);
                wk.grad.fill(0.0);
                wk.ws.backward(m, packs, &blk, &norm, &mut wk.grad, Par::Seq);
            }
            resize(&mut wk.hf, 2 * layers * n * h);
            wk.ws.final_states(window, n, h, &mut wk.hf);
            sums
        };
        let mut results: Vec<LossSums> = vec![LossSums::default(); blocks.len()];
        if blocks.len() == 1 {
            results[0] = run(&mut self.workers[0], blocks[0]);
        } else {
            std::thread::scope(|s| {
                let handles: Vec<_> =
                    self.workers.iter_mut().zip(&blocks).map(|(wk, &blk)| s.spawn(move || run(wk, blk))).collect();
                for (r, hdl) in results.iter_mut().zip(handles) {
                    *r = hdl.join().expect("training worker panicked");
                }
            });
        }
        let mut sums = LossSums::default();
        for r in &results {
            sums.add(*r);
        }
        if backward {
            resize(&mut self.grads, m.layout.total);
            self.grads.copy_from_slice(&self.workers[0].grad);
            for wk in &self.workers[1..blocks.len()] {
                kernels::add_assign(&mut self.grads, &wk.grad);
            }
        }
        let mut h_final = vec![0f32; 2 * layers * batch * h];
        for (wk, &(r0, n)) in self.workers.iter().zip(&blocks) {
            for k in 0..2 * layers {
                h_final[(k * batch + r0) * h..(k * batch + r0 + n) * h]
                    .copy_from_slice(&wk.hf[k * n * h..(k + 1) * n * h]);
            }
        }
        StepResult { sums, h_final }
    }
}
