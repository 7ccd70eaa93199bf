//! One GRU layer over a whole window, forward with caches and backward through time.
//!
//! Everything is **time-major**: a sequence of `W` steps for `b` rows is a `[W * b, ·]` matrix
//! whose row `t * b + i` is step `t` of row `i`, so one step is a contiguous `[b, ·]` block and
//! the per-sequence work (input projection, weight gradients) is one large GEMM each.

use super::GruLayout;
use super::kernels::{self, GateCache, Mat, Par};
use super::packed::{PackedB, gemm_packed};

/// A layer's parameters, borrowed from the flat buffer.
#[derive(Clone, Copy)]
pub struct GruParams<'a> {
    /// `[3H, I]`
    pub w_ih: &'a [f32],
    /// `[3H, H]`
    pub w_hh: &'a [f32],
    /// `[3H]`
    pub b_ih: &'a [f32],
    /// `[3H]`
    pub b_hh: &'a [f32],
    pub input: usize,
    pub hidden: usize,
}

impl<'a> GruParams<'a> {
    pub fn from_flat(p: &'a [f32], l: &GruLayout) -> Self {
        let h3 = 3 * l.hidden;
        GruParams {
            w_ih: &p[l.w_ih..l.w_ih + h3 * l.input],
            w_hh: &p[l.w_hh..l.w_hh + h3 * l.hidden],
            b_ih: &p[l.b_ih..l.b_ih + h3],
            b_hh: &p[l.b_hh..l.b_hh + h3],
            input: l.input,
            hidden: l.hidden,
        }
    }
}

/// A layer's gradient, borrowed mutably from the flat gradient buffer (same layout).
pub struct GruGrads<'a> {
    pub w_ih: &'a mut [f32],
    pub w_hh: &'a mut [f32],
    pub b_ih: &'a mut [f32],
    pub b_hh: &'a mut [f32],
}

impl<'a> GruGrads<'a> {
    /// Splits the layer's range of the flat gradient (its four tensors are contiguous, in order).
    pub fn from_flat(g: &'a mut [f32], l: &GruLayout) -> Self {
        let h3 = 3 * l.hidden;
        let layer = &mut g[l.range()];
        let (w_ih, rest) = layer.split_at_mut(h3 * l.input);
        let (w_hh, rest) = rest.split_at_mut(h3 * l.hidden);
        let (b_ih, b_hh) = rest.split_at_mut(h3);
        GruGrads { w_ih, w_hh, b_ih, b_hh }
    }
}

/// Forward caches of one layer for one block: everything the backward pass needs.
#[derive(Default)]
pub struct LayerCache {
    /// Hidden states including the initial one: `[(W + 1) * b, H]`, step `t`'s output at
    /// block `t + 1`.
    pub hs: Vec<f32>,
    /// Gate activations, `[W * b, H]` each.
    pub r: Vec<f32>,
    pub z: Vec<f32>,
    pub n: Vec<f32>,
    /// `W_hn h + b_hn`, `[W * b, H]`.
    pub hn: Vec<f32>,
    /// Scratch: the input projection `[W * b, 3H]`, then reused.
    pub gi: Vec<f32>,
    /// Scratch: one step's `W_hh h`, `[b, 3H]`.
    pub gh: Vec<f32>,
    /// Scratch: the packed left operand of the step products.
    pub apack: Vec<f32>,
}

impl LayerCache {
    /// The layer's output sequence `[W * b, H]` (time-major).
    pub fn outputs(&self, b: usize, h: usize) -> &[f32] {
        &self.hs[b * h..]
    }
    /// The final hidden state `[b, H]`.
    pub fn last(&self, w: usize, b: usize, h: usize) -> &[f32] {
        &self.hs[w * b * h..(w + 1) * b * h]
    }
}

fn resize(v: &mut Vec<f32>, n: usize) {
    if v.len() != n {
        v.resize(n, 0.0);
    }
}

/// Runs the layer over `x [W * b, I]` (time-major) from `h0 [b, H]` (zeros when `None`), filling
/// `cache`. `whh_t` is `W_hhᵀ [H, 3H]`, packed once for all steps.
#[allow(clippy::too_many_arguments)]
pub fn forward(
    p: &GruParams,
    whh_t: &PackedB,
    x: &[f32],
    w: usize,
    b: usize,
    h0: Option<&[f32]>,
    cache: &mut LayerCache,
) {
    let (h, i) = (p.hidden, p.input);
    let rows = w * b;
    assert_eq!(x.len(), rows * i, "gru forward: input shape");
    resize(&mut cache.hs, (w + 1) * b * h);
    for v in [&mut cache.r, &mut cache.z, &mut cache.n, &mut cache.hn] {
        resize(v, rows * h);
    }
    resize(&mut cache.gi, rows * 3 * h);
    resize(&mut cache.gh, b * 3 * h);
    match h0 {
        Some(h0) => cache.hs[..b * h].copy_from_slice(h0),
        None => cache.hs[..b * h].fill(0.0),
    }
    // Input projection of every step at once: gi = x W_ihᵀ + b_ih.
    kernels::linear(&mut cache.gi, 3 * h, Mat::dense(x, rows, i), p.w_ih, 3 * h, Some(p.b_ih), false, Par::Seq);
    for t in 0..w {
        let (prev, next) = cache.hs.split_at_mut((t + 1) * b * h);
        let hp = &prev[t * b * h..];
        gemm_packed(&mut cache.gh, 3 * h, Mat::dense(hp, b, h), whh_t, false, &mut cache.apack);
        let s = t * b * h..(t + 1) * b * h;
        kernels::gates_fwd(
            b,
            h,
            &cache.gi[t * b * 3 * h..(t + 1) * b * 3 * h],
            3 * h,
            &cache.gh,
            p.b_hh,
            hp,
            &mut next[..b * h],
            Some(GateCache {
                r: &mut cache.r[s.clone()],
                z: &mut cache.z[s.clone()],
                n: &mut cache.n[s.clone()],
                hn: &mut cache.hn[s],
            }),
        );
    }
}

/// Scratch for the backward pass, shared by all layers of a block.
#[derive(Default)]
pub struct BackwardScratch {
    /// `[W * b, 3H]`: gradient w.r.t. the input projection (incl. `b_ih`), every step.
    pub dgi: Vec<f32>,
    /// `[W * b, 3H]`: gradient w.r.t. the hidden projection (incl. `b_hh`), every step.
    pub dgh: Vec<f32>,
    /// `[b, H]` carried gradient and `[b, H]` next carried gradient.
    pub dh: Vec<f32>,
    pub dh_next: Vec<f32>,
    pub apack: Vec<f32>,
}

/// Backpropagation through the window. `dout [W * b, H]`: gradient of the loss w.r.t. the layer's
/// outputs (from the layer above or the head). The gradient into `h0` is dropped (the initial
/// state is either zero or carried over, detached, from the previous window: truncated BPTT).
/// Accumulates parameter gradients into `g`; writes the input gradient `[W * b, I]` to `dx` when
/// given. `whh` is `W_hh [3H, H]`, packed once for all steps.
#[allow(clippy::too_many_arguments)]
pub fn backward(
    p: &GruParams,
    whh: &PackedB,
    x: &[f32],
    w: usize,
    b: usize,
    cache: &LayerCache,
    dout: &[f32],
    s: &mut BackwardScratch,
    g: &mut GruGrads,
    dx: Option<&mut [f32]>,
    par: Par,
) {
    let (h, i) = (p.hidden, p.input);
    let rows = w * b;
    assert_eq!(dout.len(), rows * h, "gru backward: output-gradient shape");
    resize(&mut s.dgi, rows * 3 * h);
    resize(&mut s.dgh, rows * 3 * h);
    resize(&mut s.dh, b * h);
    resize(&mut s.dh_next, b * h);
    s.dh.fill(0.0);
    for t in (0..w).rev() {
        let st = t * b * h..(t + 1) * b * h;
        kernels::add_assign(&mut s.dh, &dout[st.clone()]);
        let g3 = t * b * 3 * h..(t + 1) * b * 3 * h;
        kernels::gates_bwd(
            b,
            h,
            &s.dh,
            &cache.hs[st.clone()],
            &cache.r[st.clone()],
            &cache.z[st.clone()],
            &cache.n[st.clone()],
            &cache.hn[st],
            &mut s.dgi[g3.clone()],
            &mut s.dgh[g3.clone()],
            &mut s.dh_next,
        );
        if t > 0 {
            // dh_{t-1} = dh_t ⊙ z + dgh_t W_hh
            gemm_packed(&mut s.dh_next, h, Mat::dense(&s.dgh[g3], b, 3 * h), whh, true, &mut s.apack);
        }
        std::mem::swap(&mut s.dh, &mut s.dh_next);
    }
    // Weight gradients over the whole window at once.
    // dW_hh += dghᵀ [3H, W b] · h_prev [W b, H]  (h_prev of step t is hs block t)
    kernels::gemm(
        g.w_hh,
        h,
        Mat::dense(&s.dgh, rows, 3 * h).t(),
        Mat::dense(&cache.hs[..rows * h], rows, h),
        true,
        par,
    );
    // dW_ih += dgiᵀ [3H, W b] · x [W b, I]
    kernels::gemm(g.w_ih, i, Mat::dense(&s.dgi, rows, 3 * h).t(), Mat::dense(x, rows, i), true, par);
    kernels::col_sum(g.b_ih, &s.dgi, rows, 3 * h, 3 * h);
    kernels::col_sum(g.b_hh, &s.dgh, rows, 3 * h, 3 * h);
    if let Some(dx) = dx {
        // dx = dgi [W b, 3H] · W_ih [3H, I]
        kernels::gemm(dx, i, Mat::dense(&s.dgi, rows, 3 * h), Mat::dense(p.w_ih, 3 * h, i), false, par);
    }
}
