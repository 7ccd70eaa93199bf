//! A GEMM for the recurrent step with the weight operand packed once.
//!
//! Every step of a GRU multiplies the states `[b, H]` by the same `W_hhᵀ [H, 3H]` (and, in the
//! backward pass, `[b, 3H]` by `W_hh [3H, H]`). A general GEMM repacks that weight operand on
//! every call: profiling the training step showed 20 % of its time in the `gemm` crate's packing
//! routines. Here the weight is packed **once per forward/backward** into column panels of
//! [`NR`] columns (`[K][NR]` each, zero-padded), the small activation operand is packed per call
//! into row tiles of [`MR`] rows, and an `MR x NR` register-tile kernel (AVX-512 FMA where the CPU
//! has it, a portable version elsewhere) does the rest. Checked against the `gemm` crate in the
//! tests below; every other product in checkup still goes through [`super::kernels::gemm`].

use super::kernels::Mat;

/// Columns per packed panel (three AVX-512 registers; 8 x 48 measured best of 8x32, 12x32, 6x64,
/// 4x96 and 8x48 on an AVX-512 Xeon of the Sapphire Rapids class: ~140 GFLOP/s per core, against
/// ~195 peak).
pub const NR: usize = 48;
/// Rows per register tile.
pub const MR: usize = 8;
/// K block: a `[KC][NR]` panel slice (24 KB) stays in L1 while the row tiles stream past it.
const KC: usize = 128;

/// The right-hand operand `B [K, N]`, packed into `ceil(N / NR)` panels of `[K][NR]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PackedB {
    pub k: usize,
    pub n: usize,
    data: Vec<f32>,
}

impl PackedB {
    pub fn new(b: Mat) -> PackedB {
        let mut p = PackedB::default();
        p.repack(b);
        p
    }

    /// Packs `b` into this buffer (reusing its allocation).
    pub fn repack(&mut self, b: Mat) {
        let (k, n) = (b.rows, b.cols);
        let panels = n.div_ceil(NR);
        self.k = k;
        self.n = n;
        self.data.clear();
        self.data.resize(panels * k * NR, 0.0);
        for p in 0..panels {
            let c0 = p * NR;
            let w = NR.min(n - c0);
            let panel = &mut self.data[p * k * NR..(p + 1) * k * NR];
            for kk in 0..k {
                let row = &mut panel[kk * NR..kk * NR + w];
                for (j, v) in row.iter_mut().enumerate() {
                    *v = b.data[kk * b.rs + (c0 + j) * b.cs];
                }
            }
        }
    }

    fn panel(&self, p: usize) -> &[f32] {
        &self.data[p * self.k * NR..(p + 1) * self.k * NR]
    }
}

/// Packs `a [M, K]` into row tiles of `[K][MR]` (zero-padded rows).
fn pack_a(a: Mat, out: &mut Vec<f32>) {
    let (m, k) = (a.rows, a.cols);
    let tiles = m.div_ceil(MR);
    out.clear();
    out.resize(tiles * k * MR, 0.0);
    for t in 0..tiles {
        let r0 = t * MR;
        let h = MR.min(m - r0);
        let tile = &mut out[t * k * MR..(t + 1) * k * MR];
        for i in 0..h {
            let base = (r0 + i) * a.rs;
            for kk in 0..k {
                tile[kk * MR + i] = a.data[base + kk * a.cs];
            }
        }
    }
}

/// `dst[M, N] = (accumulate ? dst : 0) + a[M, K] · B`, `dst` row-major with row stride `ld`.
/// `scratch` holds the packed `a` between calls (no allocation once it has grown).
pub fn gemm_packed(dst: &mut [f32], ld: usize, a: Mat, b: &PackedB, accumulate: bool, scratch: &mut Vec<f32>) {
    let (m, k, n) = (a.rows, a.cols, b.n);
    assert_eq!(k, b.k, "gemm_packed: inner dimensions differ");
    if m == 0 || n == 0 {
        return;
    }
    assert!(ld >= n && (m - 1) * ld + n <= dst.len(), "gemm_packed: dst too small");
    if k > 0 {
        assert!((m - 1) * a.rs + (k - 1) * a.cs < a.data.len(), "gemm_packed: lhs view exceeds buffer");
    }
    pack_a(a, scratch);
    let tiles = m.div_ceil(MR);
    let panels = n.div_ceil(NR);
    let kern = kernel();
    for p in 0..panels {
        let c0 = p * NR;
        let cols = NR.min(n - c0);
        let bp = b.panel(p);
        let mut k0 = 0;
        loop {
            let kc = KC.min(k - k0);
            let acc = accumulate || k0 > 0;
            for t in 0..tiles {
                let r0 = t * MR;
                let rows = MR.min(m - r0);
                let ap = &scratch[t * k * MR + k0 * MR..t * k * MR + (k0 + kc) * MR];
                let bk = &bp[k0 * NR..(k0 + kc) * NR];
                let c = &mut dst[r0 * ld + c0..];
                kern(kc, ap, bk, c, ld, rows, cols, acc);
            }
            k0 += kc;
            if k0 >= k {
                break;
            }
        }
    }
}

type Kernel = fn(usize, &[f32], &[f32], &mut [f32], usize, usize, usize, bool);

fn kernel() -> Kernel {
    #[cfg(target_arch = "x86_64")]
    {
        if super::kernels::simd_level() == "avx512" {
            return kernel_avx512_entry;
        }
    }
    kernel_portable
}

/// Portable `MR x NR` tile: plain arrays the compiler vectorises on any target.
#[allow(clippy::too_many_arguments)]
fn kernel_portable(k: usize, a: &[f32], b: &[f32], c: &mut [f32], ld: usize, rows: usize, cols: usize, acc: bool) {
    let mut t = [[0f32; NR]; MR];
    for kk in 0..k {
        let bv = &b[kk * NR..kk * NR + NR];
        let av = &a[kk * MR..kk * MR + MR];
        for i in 0..MR {
            for j in 0..NR {
                t[i][j] += av[i] * bv[j];
            }
        }
    }
    store(&t, c, ld, rows, cols, acc);
}

fn store(t: &[[f32; NR]; MR], c: &mut [f32], ld: usize, rows: usize, cols: usize, acc: bool) {
    for (i, ti) in t.iter().enumerate().take(rows) {
        let row = &mut c[i * ld..i * ld + cols];
        if acc {
            for (d, s) in row.iter_mut().zip(ti) {
                *d += *s;
            }
        } else {
            row.copy_from_slice(&ti[..cols]);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
fn kernel_avx512_entry(k: usize, a: &[f32], b: &[f32], c: &mut [f32], ld: usize, rows: usize, cols: usize, acc: bool) {
    assert!(a.len() >= k * MR && b.len() >= k * NR);
    assert!((1..=MR).contains(&rows) && (1..=NR).contains(&cols));
    assert!((rows - 1) * ld + cols <= c.len());
    // SAFETY: AVX-512F was detected at run time (`simd_level`), and the bounds above cover every
    // load and store the kernel makes.
    unsafe { kernel_avx512(k, a.as_ptr(), b.as_ptr(), c.as_mut_ptr(), ld, rows, cols, acc) }
}

/// The AVX-512 tile: 16 accumulators (8 rows x 2 registers); per k, two loads of B, eight
/// broadcasts of A and sixteen FMAs.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn kernel_avx512(
    k: usize,
    a: *const f32,
    b: *const f32,
    c: *mut f32,
    ld: usize,
    rows: usize,
    cols: usize,
    acc: bool,
) {
    use std::arch::x86_64::*;
    unsafe {
        const V: usize = NR / 16;
        let mut t = [[_mm512_setzero_ps(); V]; MR];
        for kk in 0..k {
            let mut bv = [_mm512_setzero_ps(); V];
            for (v, x) in bv.iter_mut().enumerate() {
                *x = _mm512_loadu_ps(b.add(kk * NR + 16 * v));
            }
            let ak = a.add(kk * MR);
            for (i, ti) in t.iter_mut().enumerate() {
                let ai = _mm512_set1_ps(*ak.add(i));
                for v in 0..V {
                    ti[v] = _mm512_fmadd_ps(ai, bv[v], ti[v]);
                }
            }
        }
        let mut masks = [0u16; V];
        for (v, mk) in masks.iter_mut().enumerate() {
            let lo = 16 * v;
            *mk = if cols >= lo + 16 {
                0xFFFF
            } else if cols > lo {
                ((1u32 << (cols - lo)) - 1) as u16
            } else {
                0
            };
        }
        for (i, ti) in t.iter().enumerate().take(rows) {
            let p = c.add(i * ld);
            for v in 0..V {
                let mut x = ti[v];
                if acc {
                    x = _mm512_add_ps(x, _mm512_maskz_loadu_ps(masks[v], p.add(16 * v)));
                }
                _mm512_mask_storeu_ps(p.add(16 * v), masks[v], x);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::kernels::{Par, gemm};

    fn data(n: usize, seed: usize) -> Vec<f32> {
        (0..n).map(|i| (((i + seed) * 2654435761usize) % 2001) as f32 / 1000.0 - 1.0).collect()
    }

    #[test]
    fn matches_gemm_crate_on_edge_shapes() {
        for (m, k, n) in [(1, 1, 1), (7, 5, 33), (8, 256, 32), (9, 257, 31), (64, 512, 96), (13, 600, 70), (3, 3, 48)] {
            let a = data(m * k, 1);
            let bm = data(k * n, 2);
            let prev = data(m * (n + 3), 3);
            for (acc, transpose_b) in [(false, false), (true, false), (false, true)] {
                // B as [k, n] row-major, or as the transpose of an [n, k] matrix (the W_hhᵀ case).
                let bt: Vec<f32>;
                let bview = if transpose_b {
                    bt = (0..n * k).map(|i| bm[(i % k) * n + i / k]).collect();
                    Mat::dense(&bt, n, k).t()
                } else {
                    Mat::dense(&bm, k, n)
                };
                let packed = PackedB::new(bview);
                let mut got = prev.clone();
                let mut scratch = Vec::new();
                gemm_packed(&mut got, n + 3, Mat::dense(&a, m, k), &packed, acc, &mut scratch);
                let mut want = prev.clone();
                gemm(&mut want, n + 3, Mat::dense(&a, m, k), Mat::dense(&bm, k, n), acc, Par::Seq);
                for i in 0..m {
                    for j in 0..n + 3 {
                        let (g, w) = (got[i * (n + 3) + j], want[i * (n + 3) + j]);
                        if j >= n {
                            assert_eq!(g, prev[i * (n + 3) + j], "padding column written");
                        } else {
                            assert!(
                                (g - w).abs() <= 1e-4 * (1.0 + w.abs()),
                                "({m},{k},{n}) acc {acc} [{i},{j}]: {g} vs {w}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn portable_kernel_agrees_with_dispatched() {
        let (k, m, n) = (37, MR, NR);
        let a = data(m * k, 4);
        let bm = data(k * n, 5);
        let packed = PackedB::new(Mat::dense(&bm, k, n));
        let mut ap = Vec::new();
        pack_a(Mat::dense(&a, m, k), &mut ap);
        let mut c1 = vec![0f32; m * n];
        let mut c2 = vec![0f32; m * n];
        kernel_portable(k, &ap, packed.panel(0), &mut c1, n, m, n, false);
        kernel()(k, &ap, packed.panel(0), &mut c2, n, m, n, false);
        for (x, y) in c1.iter().zip(&c2) {
            assert!((x - y).abs() <= 1e-5 * (1.0 + y.abs()));
        }
    }
}
