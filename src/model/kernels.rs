//! The numeric core's small internal interface: GEMM, the fused GRU gate kernels (forward and
//! backward) and reductions. Everything the model computes goes through these few functions, so
//! another backend (CUDA, say) only has to provide them.
//!
//! * GEMMs come from the `gemm-f32` crate (the f32 kernels of `gemm`; AVX-512 kernels enabled through its `x86-v4` feature, with
//!   runtime CPU dispatch, so one binary runs on any x86-64 and on aarch64).
//! * The gate kernels are written once as plain loops over rows and compiled three times, for
//!   AVX-512, AVX2+FMA and baseline, with the best chosen at run time (`is_x86_feature_detected`).
//!   The loops are branch-free so the compiler vectorises them to the full register width.
//! * `exp`, `sigmoid` and `tanh` are fast polynomial approximations (Cephes-style range
//!   reduction). Measured maximum errors over the range that matters (tested in this module):
//!   `exp` relative 2.5e-7, `sigmoid` absolute 1.2e-7, `tanh` relative 5e-7 (absolute 1.2e-7).

use std::sync::OnceLock;

/// How a GEMM may use threads. The model splits work across threads itself (each thread owns a
/// block of rows), so most calls are `Seq`; large one-off products use `Threads`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Par {
    Seq,
    Threads(usize),
}

impl Par {
    fn to_gemm(self) -> gemm_common::Parallelism {
        match self {
            Par::Seq | Par::Threads(0) | Par::Threads(1) => gemm_common::Parallelism::None,
            Par::Threads(n) => gemm_common::Parallelism::Rayon(n),
        }
    }
}

/// A strided matrix view: element `(i, j)` is `data[i * rs + j * cs]`.
#[derive(Debug, Clone, Copy)]
pub struct Mat<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

impl<'a> Mat<'a> {
    /// Row-major `[rows, cols]` with rows `ld` apart.
    pub fn new(data: &'a [f32], rows: usize, cols: usize, ld: usize) -> Self {
        Mat { data, rows, cols, rs: ld, cs: 1 }
    }
    /// Row-major, densely packed.
    pub fn dense(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Mat::new(data, rows, cols, cols)
    }
    /// The transpose (no copy).
    pub fn t(self) -> Self {
        Mat { data: self.data, rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs }
    }
    fn check(&self, what: &str) {
        if self.rows > 0 && self.cols > 0 {
            let last = (self.rows - 1) * self.rs + (self.cols - 1) * self.cs;
            assert!(
                last < self.data.len(),
                "{what}: view [{}x{}] exceeds buffer of {}",
                self.rows,
                self.cols,
                self.data.len()
            );
        }
    }
}

/// `dst[m, n] = (accumulate ? dst : 0) + a[m, k] * b[k, n]`, with `dst` row-major (row stride `ld`).
///
/// Panics if a view exceeds its buffer (a programming error, never a data error).
pub fn gemm(dst: &mut [f32], ld: usize, a: Mat, b: Mat, accumulate: bool, par: Par) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "gemm: inner dimensions differ");
    a.check("gemm lhs");
    b.check("gemm rhs");
    if m == 0 || n == 0 {
        return;
    }
    assert!((m - 1) * ld + n <= dst.len(), "gemm: dst [{m}x{n}] ld {ld} exceeds buffer of {}", dst.len());
    assert!(ld >= n, "gemm: dst row stride {ld} < {n} columns");
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                dst[i * ld..i * ld + n].fill(0.0);
            }
        }
        return;
    }
    // gemm-f32's kernels prefer a column-major destination, so a row-major product
    // C = A·B (row stride ld > 1) is computed as Cᵀ = Bᵀ·Aᵀ: swap the operands and each view's
    // strides, as the `gemm` facade crate does before it dispatches to these kernels.
    let (rows, cols, dst_cs, dst_rs, lhs, lhs_cs, lhs_rs, rhs, rhs_cs, rhs_rs) = if ld > 1 {
        (n, m, ld, 1, b.data, b.rs, b.cs, a.data, a.rs, a.cs)
    } else {
        (m, n, 1, ld, a.data, a.cs, a.rs, b.data, b.cs, b.rs)
    };
    // SAFETY: all three views were bounds-checked above; dst does not alias a or b (it is a
    // distinct &mut borrow); every stride is non-negative.
    unsafe {
        gemm_f32::gemm::f32::get_gemm_fn()(
            rows,
            cols,
            k,
            dst.as_mut_ptr(),
            dst_cs as isize,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr(),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr(),
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            par.to_gemm(),
        );
    }
}

/// Linear layer forward: `dst[m, n] = (acc ? dst : 0) + x[m, k] · w[n, k]ᵀ` (+ `bias[n]` when given).
pub fn linear(dst: &mut [f32], ld: usize, x: Mat, w: &[f32], n: usize, bias: Option<&[f32]>, acc: bool, par: Par) {
    let k = x.cols;
    let m = x.rows;
    let mut acc = acc;
    if let Some(b) = bias {
        assert_eq!(b.len(), n);
        for i in 0..m {
            let row = &mut dst[i * ld..i * ld + n];
            if acc {
                add_assign(row, b);
            } else {
                row.copy_from_slice(b);
            }
        }
        acc = true;
    }
    gemm(dst, ld, x, Mat::dense(w, n, k).t(), acc, par);
}

// ---------------------------------------------------------------------------------------------
// Fast transcendental functions.

const LOG2E: f32 = std::f32::consts::LOG2_E;
#[allow(clippy::excessive_precision)] // exactly 355/512: the high part of ln 2
const LN2_HI: f32 = 0.693_359_375;
#[allow(clippy::excessive_precision)]
const LN2_LO: f32 = -2.121_944_4e-4;

#[allow(clippy::excessive_precision)] // the reference coefficients, as published
/// `e^x` for f32, branch-free: `x = k ln2 + r`, `e^r` by a degree-6 polynomial (Cephes `expf`).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let k = (x * LOG2E + 0.5).floor();
    let r = x - k * LN2_HI - k * LN2_LO;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 5.000_000_1e-1;
    let er = p * r * r + r + 1.0;
    // SAFETY: x is clamped, so k is an integer in [-126, 128]: finite and in range. (A saturating
    // `as` cast here would not vectorise.)
    let ki = unsafe { k.to_int_unchecked::<i32>() };
    er * f32::from_bits(((ki + 127) as u32) << 23)
}

/// Logistic sigmoid `1 / (1 + e^-x)`.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `tanh(x)`: an odd polynomial for |x| < 0.625 (where `1 - 2/(e^2x + 1)` would cancel), the
/// exponential form outside. Both are computed and selected, keeping the loop branch-free.
#[inline(always)]
#[allow(clippy::excessive_precision)] // the reference coefficients, as published
pub fn tanh(x: f32) -> f32 {
    let ax = x.abs();
    let x2 = x * x;
    let mut p = -5.704_988_7e-3f32;
    p = p * x2 + 2.063_908_9e-2;
    p = p * x2 - 5.373_971_6e-2;
    p = p * x2 + 1.333_144_2e-1;
    p = p * x2 - 3.333_328_2e-1;
    let small = x + x * x2 * p;
    let big = 1.0 - 2.0 / (exp(2.0 * ax) + 1.0);
    let big = f32::copysign(big, x);
    if ax < 0.625 { small } else { big }
}

// ---------------------------------------------------------------------------------------------
// Fused GRU gates (PyTorch's equations and gate order r, z, n):
//   r = σ(gi_r + gh_r + b_hr),  z = σ(gi_z + gh_z + b_hz),  hn = gh_n + b_hn
//   n = tanh(gi_n + r ⊙ hn),    h' = (1 - z) ⊙ n + z ⊙ h
// `gi` already holds W_ih x + b_ih; `gh` holds W_hh h (no bias: added here, once).

/// The forward caches of one time step, `[b, H]` each, kept for the backward pass.
pub struct GateCache<'a> {
    pub r: &'a mut [f32],
    pub z: &'a mut [f32],
    pub n: &'a mut [f32],
    pub hn: &'a mut [f32],
}

/// One row of the fused forward on gate slices (`H'` units each; the slices may be a sub-range
/// of the hidden units, which the stateful pass uses to split a step across threads).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gate_row_fwd(
    gi: [&[f32]; 3],
    gh: [&[f32]; 3],
    bh: [&[f32]; 3],
    hp: &[f32],
    ho: &mut [f32],
    cache: Option<[&mut [f32]; 4]>,
) {
    let n = ho.len();
    let (gir, giz, gin) = (&gi[0][..n], &gi[1][..n], &gi[2][..n]);
    let (ghr, ghz, ghn) = (&gh[0][..n], &gh[1][..n], &gh[2][..n]);
    let (bhr, bhz, bhn) = (&bh[0][..n], &bh[1][..n], &bh[2][..n]);
    let hp = &hp[..n];
    match cache {
        Some([rr, zz, nn, hh]) => {
            let (rr, zz, nn, hh) = (&mut rr[..n], &mut zz[..n], &mut nn[..n], &mut hh[..n]);
            for j in 0..n {
                let r = sigmoid(gir[j] + ghr[j] + bhr[j]);
                let z = sigmoid(giz[j] + ghz[j] + bhz[j]);
                let hn = ghn[j] + bhn[j];
                let nv = tanh(gin[j] + r * hn);
                ho[j] = nv + z * (hp[j] - nv);
                rr[j] = r;
                zz[j] = z;
                nn[j] = nv;
                hh[j] = hn;
            }
        }
        None => {
            for j in 0..n {
                let r = sigmoid(gir[j] + ghr[j] + bhr[j]);
                let z = sigmoid(giz[j] + ghz[j] + bhz[j]);
                let nv = tanh(gin[j] + r * (ghn[j] + bhn[j]));
                ho[j] = nv + z * (hp[j] - nv);
            }
        }
    }
}

fn split3(v: &[f32], h: usize) -> [&[f32]; 3] {
    [&v[..h], &v[h..2 * h], &v[2 * h..3 * h]]
}

/// Shapes: `gi [b, 3H]` (row stride `gi_ld`), `gh [b, 3H]`, `b_hh [3H]`, `h_prev [b, H]`,
/// `h_out [b, H]`. With `cache`, stores r, z, n, hn for the backward pass.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gates_fwd_impl(
    b: usize,
    hdim: usize,
    gi: &[f32],
    gi_ld: usize,
    gh: &[f32],
    b_hh: &[f32],
    h_prev: &[f32],
    h_out: &mut [f32],
    mut cache: Option<GateCache>,
) {
    let bh = split3(b_hh, hdim);
    for i in 0..b {
        let s = i * hdim..(i + 1) * hdim;
        let c = cache
            .as_mut()
            .map(|c| [&mut c.r[s.clone()], &mut c.z[s.clone()], &mut c.n[s.clone()], &mut c.hn[s.clone()]]);
        gate_row_fwd(
            split3(&gi[i * gi_ld..i * gi_ld + 3 * hdim], hdim),
            split3(&gh[i * 3 * hdim..(i + 1) * 3 * hdim], hdim),
            bh,
            &h_prev[s.clone()],
            &mut h_out[s],
            c,
        );
    }
}

#[inline(always)]
fn gates_fwd_part_impl(gi: [&[f32]; 3], gh: [&[f32]; 3], bh: [&[f32]; 3], hp: &[f32], ho: &mut [f32]) {
    gate_row_fwd(gi, gh, bh, hp, ho, None)
}

/// `y[j] = Σ_k w[j, k] x[k]` for the rows of `w [rows, k]` (row-major): the stateful pass's
/// matrix-vector product. Portable version (sequential over k).
fn gemv_portable(w: &[f32], k: usize, x: &[f32], y: &mut [f32]) {
    let x = &x[..k];
    for (j, yj) in y.iter_mut().enumerate() {
        let wr = &w[j * k..(j + 1) * k];
        *yj = wr.iter().zip(x).map(|(a, b)| a * b).sum();
    }
}

/// AVX-512 matrix-vector product: 4 rows at a time, two 16-lane accumulators per row, so one load
/// of `x` feeds eight FMAs.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn gemv_avx512(w: &[f32], k: usize, x: &[f32], y: &mut [f32]) {
    use std::arch::x86_64::*;
    let rows = y.len();
    assert!(w.len() >= rows * k && x.len() >= k);
    if rows == 0 {
        return;
    }
    let k32 = k / 32 * 32;
    let tail: u16 = if k.is_multiple_of(16) { 0xFFFF } else { ((1u32 << (k % 16)) - 1) as u16 };
    // SAFETY: every load is within `w[..rows * k]` and `x[..k]` (checked above): row pointers are
    // clamped to the last valid row, and the tail uses masked loads.
    unsafe {
        let xp = x.as_ptr();
        let mut j = 0;
        while j < rows {
            let nr = (rows - j).min(4);
            let wp: [*const f32; 4] = std::array::from_fn(|r| w.as_ptr().add((j + r.min(nr - 1)) * k));
            let mut acc = [[_mm512_setzero_ps(); 2]; 4];
            let mut c = 0;
            while c < k32 {
                let x0 = _mm512_loadu_ps(xp.add(c));
                let x1 = _mm512_loadu_ps(xp.add(c + 16));
                for r in 0..4 {
                    acc[r][0] = _mm512_fmadd_ps(_mm512_loadu_ps(wp[r].add(c)), x0, acc[r][0]);
                    acc[r][1] = _mm512_fmadd_ps(_mm512_loadu_ps(wp[r].add(c + 16)), x1, acc[r][1]);
                }
                c += 32;
            }
            while c < k {
                let m: u16 = if k - c >= 16 { 0xFFFF } else { tail };
                let xv = _mm512_maskz_loadu_ps(m, xp.add(c));
                for r in 0..4 {
                    acc[r][0] = _mm512_fmadd_ps(_mm512_maskz_loadu_ps(m, wp[r].add(c)), xv, acc[r][0]);
                }
                c += 16;
            }
            for r in 0..nr {
                y[j + r] = _mm512_reduce_add_ps(_mm512_add_ps(acc[r][0], acc[r][1]));
            }
            j += 4;
        }
    }
}

/// Matrix-vector product `y = w x`, `w [y.len(), k]` row-major.
pub fn gemv(w: &[f32], k: usize, x: &[f32], y: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if level() == Level::Avx512 {
        // SAFETY: AVX-512F detected at run time.
        return unsafe { gemv_avx512(w, k, x, y) };
    }
    gemv_portable(w, k, x, y)
}

/// Backward of one step. Inputs `dh [b, H]` (gradient w.r.t. h'), `h_prev`, and the step's
/// cache; outputs `dgi [b, 3H]` (w.r.t. W_ih x + b_ih), `dgh [b, 3H]` (w.r.t. W_hh h + b_hh)
/// and `dh_prev [b, H] = dh ⊙ z` (the caller adds `dgh · W_hh`).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn gates_bwd_impl(
    b: usize,
    hdim: usize,
    dh: &[f32],
    h_prev: &[f32],
    r: &[f32],
    z: &[f32],
    n: &[f32],
    hn: &[f32],
    dgi: &mut [f32],
    dgh: &mut [f32],
    dh_prev: &mut [f32],
) {
    for i in 0..b {
        let s = i * hdim..(i + 1) * hdim;
        let (dh, hp, r, z, n, hn) =
            (&dh[s.clone()], &h_prev[s.clone()], &r[s.clone()], &z[s.clone()], &n[s.clone()], &hn[s.clone()]);
        let dhp = &mut dh_prev[s];
        let gi = &mut dgi[i * 3 * hdim..(i + 1) * 3 * hdim];
        let (gir, rest) = gi.split_at_mut(hdim);
        let (giz, gin) = rest.split_at_mut(hdim);
        let gh = &mut dgh[i * 3 * hdim..(i + 1) * 3 * hdim];
        let (ghr, rest) = gh.split_at_mut(hdim);
        let (ghz, ghn) = rest.split_at_mut(hdim);
        for j in 0..hdim {
            let d = dh[j];
            let dn = d * (1.0 - z[j]);
            let dz = d * (hp[j] - n[j]);
            let dan = dn * (1.0 - n[j] * n[j]);
            let dar = dan * hn[j] * r[j] * (1.0 - r[j]);
            let daz = dz * z[j] * (1.0 - z[j]);
            gir[j] = dar;
            giz[j] = daz;
            gin[j] = dan;
            ghr[j] = dar;
            ghz[j] = daz;
            ghn[j] = dan * r[j];
            dhp[j] = d * z[j];
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Level {
    Base,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

fn level() -> Level {
    static L: OnceLock<Level> = OnceLock::new();
    *L.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if std::env::var_os("CHECKUP_NO_AVX512").is_none()
                && is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512vl")
                && is_x86_feature_detected!("avx512dq")
            {
                return Level::Avx512;
            }
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                return Level::Avx2;
            }
        }
        Level::Base
    })
}

/// The SIMD level the gate kernels run at (for `checkup bench`).
pub fn simd_level() -> &'static str {
    match level() {
        Level::Base => "baseline",
        #[cfg(target_arch = "x86_64")]
        Level::Avx2 => "avx2+fma",
        #[cfg(target_arch = "x86_64")]
        Level::Avx512 => "avx512",
    }
}

/// Generates runtime-dispatched wrappers around an `#[inline(always)]` kernel body.
macro_rules! dispatch {
    ($(#[$m:meta])* pub fn $name:ident => $imp:ident ($($a:ident: $t:ty),* $(,)?)) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        pub fn $name($($a: $t),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn v4($($a: $t),*) { $imp($($a),*) }
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn v3($($a: $t),*) { $imp($($a),*) }
                match level() {
                    // SAFETY: the CPU features were detected at run time.
                    Level::Avx512 => return unsafe { v4($($a),*) },
                    Level::Avx2 => return unsafe { v3($($a),*) },
                    Level::Base => {}
                }
            }
            $imp($($a),*)
        }
    };
}

dispatch! {
    /// Fused GRU step forward for `b` rows (see `gates_fwd_impl` for shapes).
    pub fn gates_fwd => gates_fwd_impl(
        b: usize, hdim: usize, gi: &[f32], gi_ld: usize, gh: &[f32], b_hh: &[f32],
        h_prev: &[f32], h_out: &mut [f32], cache: Option<GateCache>,
    )
}

dispatch! {
    /// Fused GRU step backward for `b` rows (see `gates_bwd_impl` for shapes).
    pub fn gates_bwd => gates_bwd_impl(
        b: usize, hdim: usize, dh: &[f32], h_prev: &[f32], r: &[f32], z: &[f32], n: &[f32],
        hn: &[f32], dgi: &mut [f32], dgh: &mut [f32], dh_prev: &mut [f32],
    )
}

dispatch! {
    /// Fused GRU forward of one row on a sub-range of hidden units (three gate slices each).
    pub fn gates_fwd_part => gates_fwd_part_impl(gi: [&[f32]; 3], gh: [&[f32]; 3], bh: [&[f32]; 3], hp: &[f32], ho: &mut [f32])
}

#[inline(always)]
fn add_assign_impl(dst: &mut [f32], src: &[f32]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d += *s;
    }
}

dispatch! {
    /// `dst += src`, elementwise.
    pub fn add_assign => add_assign_impl(dst: &mut [f32], src: &[f32])
}

#[inline(always)]
fn col_sum_impl(dst: &mut [f32], src: &[f32], rows: usize, cols: usize, ld: usize) {
    for i in 0..rows {
        add_assign_impl(&mut dst[..cols], &src[i * ld..i * ld + cols]);
    }
}

dispatch! {
    /// `dst[j] += Σ_i src[i, j]` over `rows` rows of `cols` columns (row stride `ld`): bias gradients.
    pub fn col_sum => col_sum_impl(dst: &mut [f32], src: &[f32], rows: usize, cols: usize, ld: usize)
}

/// `[d0, d1, rest]` → `[d1, d0, rest]` copy: batch-major `[b, W, F]` to time-major `[W, b, F]`
/// (and back, with `b` and `w` swapped).
pub fn swap01(src: &[f32], d0: usize, d1: usize, rest: usize, dst: &mut [f32]) {
    assert_eq!(src.len(), d0 * d1 * rest);
    assert_eq!(dst.len(), src.len());
    for i in 0..d0 {
        for j in 0..d1 {
            let s = (i * d1 + j) * rest;
            let d = (j * d0 + i) * rest;
            dst[d..d + rest].copy_from_slice(&src[s..s + rest]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep() -> impl Iterator<Item = f32> {
        (-200_000..=200_000).map(|i| i as f32 * 1e-4)
    }

    #[test]
    fn exp_relative_error() {
        let mut worst = 0f64;
        for x in sweep().chain((-870..=880).map(|i| i as f32 * 0.1)) {
            let e = exp(x) as f64;
            let t = (x as f64).exp();
            worst = worst.max(((e - t) / t).abs());
        }
        assert!(worst < 2.5e-7, "exp max relative error {worst:e}");
    }

    #[test]
    fn sigmoid_and_tanh_errors() {
        let (mut ws, mut wt_abs, mut wt_rel) = (0f64, 0f64, 0f64);
        for x in sweep() {
            let s = sigmoid(x) as f64;
            let ts = 1.0 / (1.0 + (-(x as f64)).exp());
            ws = ws.max((s - ts).abs());
            let t = tanh(x) as f64;
            let tt = (x as f64).tanh();
            wt_abs = wt_abs.max((t - tt).abs());
            if tt != 0.0 {
                wt_rel = wt_rel.max(((t - tt) / tt).abs());
            }
        }
        assert!(ws < 1.2e-7, "sigmoid max abs error {ws:e}");
        assert!(wt_abs < 1.2e-7, "tanh max abs error {wt_abs:e}");
        assert!(wt_rel < 5e-7, "tanh max relative error {wt_rel:e}");
        // Saturation is exact and finite.
        assert_eq!(sigmoid(1e4), 1.0);
        assert!(sigmoid(-1e4) >= 0.0 && sigmoid(-1e4) < 1e-30);
        assert_eq!(tanh(50.0), 1.0);
        assert_eq!(tanh(-50.0), -1.0);
        assert_eq!(tanh(0.0), 0.0);
    }

    /// Straightforward f64 GEMM for checking the wrapper's strides.
    fn naive(a: Mat, b: Mat) -> Vec<f64> {
        let mut c = vec![0f64; a.rows * b.cols];
        for i in 0..a.rows {
            for j in 0..b.cols {
                for k in 0..a.cols {
                    c[i * b.cols + j] += a.data[i * a.rs + k * a.cs] as f64 * b.data[k * b.rs + j * b.cs] as f64;
                }
            }
        }
        c
    }

    #[test]
    fn gemm_strides_transposes_and_accumulate() {
        let a: Vec<f32> = (0..6 * 5).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
        let b: Vec<f32> = (0..5 * 4).map(|i| ((i * 13) % 7) as f32 - 3.0).collect();
        let am = Mat::dense(&a, 6, 5);
        let bm = Mat::dense(&b, 5, 4);
        let mut c = vec![0f32; 6 * 4];
        gemm(&mut c, 4, am, bm, false, Par::Seq);
        assert_eq!(c.iter().map(|&v| v as f64).collect::<Vec<_>>(), naive(am, bm));
        // Accumulate on top: doubles.
        gemm(&mut c, 4, am, bm, true, Par::Seq);
        assert_eq!(c.iter().map(|&v| v as f64 / 2.0).collect::<Vec<_>>(), naive(am, bm));
        // aᵀ·a via a transposed view, into a strided destination.
        let mut d = vec![7f32; 5 * 8];
        gemm(&mut d, 8, am.t(), am, false, Par::Threads(2));
        let want = naive(am.t(), am);
        for i in 0..5 {
            for j in 0..5 {
                assert_eq!(d[i * 8 + j] as f64, want[i * 5 + j]);
            }
            for j in 5..8 {
                assert_eq!(d[i * 8 + j], 7.0, "padding untouched");
            }
        }
    }

    #[test]
    fn linear_adds_bias() {
        let x = [1.0f32, 2.0, 3.0, 4.0]; // [2, 2]
        let w = [1.0f32, 0.0, 0.0, 1.0, 1.0, 1.0]; // [3, 2]
        let bias = [0.5f32, -1.0, 2.0];
        let mut y = vec![0f32; 6];
        linear(&mut y, 3, Mat::dense(&x, 2, 2), &w, 3, Some(&bias), false, Par::Seq);
        assert_eq!(y, vec![1.5, 1.0, 5.0, 3.5, 3.0, 9.0]);
    }

    /// The fused kernels against the textbook equations in f64, on every dispatch level the
    /// machine has (the dispatched one and the baseline body).
    #[test]
    fn gates_match_reference_equations() {
        let (b, h) = (3, 37); // odd H exercises the vector remainder
        let rnd = |i: usize| (((i * 2654435761) % 1000) as f32 / 500.0 - 1.0) * 2.0;
        let gi: Vec<f32> = (0..b * 3 * h + 5).map(rnd).collect();
        let gh: Vec<f32> = (0..b * 3 * h).map(|i| rnd(i + 7)).collect();
        let bhh: Vec<f32> = (0..3 * h).map(|i| rnd(i + 11) * 0.3).collect();
        let hp: Vec<f32> = (0..b * h).map(|i| rnd(i + 13) * 0.5).collect();
        let dh: Vec<f32> = (0..b * h).map(|i| rnd(i + 17)).collect();
        let s = |x: f64| 1.0 / (1.0 + (-x).exp());
        let mut out = vec![0f32; b * h];
        let (mut r, mut z, mut n, mut hn) =
            (vec![0f32; b * h], vec![0f32; b * h], vec![0f32; b * h], vec![0f32; b * h]);
        gates_fwd(
            b,
            h,
            &gi,
            3 * h,
            &gh,
            &bhh,
            &hp,
            &mut out,
            Some(GateCache { r: &mut r, z: &mut z, n: &mut n, hn: &mut hn }),
        );
        let mut out2 = vec![0f32; b * h];
        gates_fwd_impl(b, h, &gi, 3 * h, &gh, &bhh, &hp, &mut out2, None);
        let (mut dgi, mut dgh, mut dhp) = (vec![0f32; b * 3 * h], vec![0f32; b * 3 * h], vec![0f32; b * h]);
        gates_bwd(b, h, &dh, &hp, &r, &z, &n, &hn, &mut dgi, &mut dgh, &mut dhp);
        for i in 0..b {
            for j in 0..h {
                let g = |k: usize| gi[i * 3 * h + k * h + j] as f64;
                let hh = |k: usize| gh[i * 3 * h + k * h + j] as f64 + bhh[k * h + j] as f64;
                let rr = s(g(0) + hh(0));
                let zz = s(g(1) + hh(1));
                let nn = (g(2) + rr * hh(2)).tanh();
                let hpv = hp[i * h + j] as f64;
                let want = (1.0 - zz) * nn + zz * hpv;
                let k = i * h + j;
                assert!((out[k] as f64 - want).abs() < 1e-6, "h' {} vs {want}", out[k]);
                assert!((out2[k] as f64 - want).abs() < 1e-6);
                // Backward by the chain rule, in f64.
                let d = dh[k] as f64;
                let dan = d * (1.0 - zz) * (1.0 - nn * nn);
                let dar = dan * hh(2) * rr * (1.0 - rr);
                let daz = d * (hpv - nn) * zz * (1.0 - zz);
                let close = |a: f32, b: f64| (a as f64 - b).abs() < 2e-6 * (1.0 + b.abs());
                assert!(close(dgi[i * 3 * h + j], dar));
                assert!(close(dgi[i * 3 * h + h + j], daz));
                assert!(close(dgi[i * 3 * h + 2 * h + j], dan));
                assert!(close(dgh[i * 3 * h + 2 * h + j], dan * rr));
                assert!(close(dhp[k], d * zz));
            }
        }
    }

    #[test]
    fn gemv_matches_naive() {
        for (rows, k) in [(7, 3), (8, 16), (13, 37), (1, 100), (6, 512), (5, 47)] {
            let w: Vec<f32> = (0..rows * k).map(|i| ((i * 31) % 17) as f32 - 8.0).collect();
            let x: Vec<f32> = (0..k).map(|i| ((i * 7) % 5) as f32 - 2.0).collect();
            let mut y = vec![0f32; rows];
            gemv(&w, k, &x, &mut y);
            let mut want = vec![0f32; rows];
            gemv_portable(&w, k, &x, &mut want);
            for j in 0..rows {
                let exact: f64 = (0..k).map(|c| w[j * k + c] as f64 * x[c] as f64).sum();
                // Small integers: every summation order is exact.
                assert_eq!(y[j] as f64, exact, "row {j} of {rows}x{k}");
                assert_eq!(want[j] as f64, exact);
            }
        }
    }

    #[test]
    fn swap01_round_trip() {
        let x: Vec<f32> = (0..2 * 3 * 4).map(|i| i as f32).collect();
        let mut t = vec![0f32; x.len()];
        swap01(&x, 2, 3, 4, &mut t);
        assert_eq!(&t[4..8], &x[12..16]); // [j=0, i=1] in time-major = batch 1, step 0
        let mut back = vec![0f32; x.len()];
        swap01(&t, 3, 2, 4, &mut back);
        assert_eq!(back, x);
    }
}
