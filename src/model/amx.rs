//! bf16 matrix products on the AMX tile units of Intel Xeons (Sapphire Rapids and later).
//!
//! One AMX instruction, `TDPBF16PS`, multiplies a `16 x 32` bf16 tile by a `32 x 16` bf16 tile
//! and adds the `16 x 16` product to an fp32 tile: 8 192 multiply-adds, about sixteen times what
//! one AVX-512 FMA does per cycle. checkup uses it for the one product that dominates stateless
//! inference, the per-step recurrent product `gh = h · W_hhᵀ` of every window (and, with more
//! than one layer, the per-step input projection): the operands are rounded to bf16, every sum
//! is accumulated in fp32, and the gate nonlinearities and the recurrent state stay fp32
//! ([`super::infer`]).
//!
//! * [`available`] says whether this process may use the tiles: the CPU reports AMX-BF16 and
//!   AMX-TILE (CPUID leaf 7) and AVX512-BF16 with AVX512-VL, the OS has enabled the tile state
//!   (XCR0 bits 17 and 18), and Linux has granted it (`arch_prctl(ARCH_REQ_XCOMP_PERM,
//!   XTILEDATA)`, asked once per process). Setting `CHECKUP_NO_AMX=1` in the environment makes
//!   it say no, so the fp32 fall-back can be forced and tested on any machine.
//! * [`PackedBf16`] holds a weight `B [K, N]` once, in the tile layout `TDPBF16PS` reads (pairs
//!   of consecutive `k` interleaved, "VNNI" order), zero-padded to `K` a multiple of 32 and `N` a
//!   multiple of 32.
//! * [`to_bf16_rows`] rounds fp32 rows to bf16 (round to nearest even), the activation operand.
//! * [`gemm_bf16`] is the product, in 32 x 32 output blocks of four tiles: the `unsafe` parts are
//!   the tile instructions (inline assembly; Rust has no stable AMX intrinsics), confined to
//!   `tile_kernel`, whose bounds are checked by its safe caller.
//!
//! Checked against fp32 products in the tests below (same result as rounding the operands to
//! bf16 and multiplying in f64) and, through the whole model, against the fp32 path in
//! `infer::tests`.

/// Rows of an AMX tile (M and K-pair rows).
pub const TILE_ROWS: usize = 16;
/// bf16 values per tile row (64 bytes): the K depth of one tile product.
pub const TILE_K: usize = 32;
/// Output rows and columns of one block: two A tiles by two B tiles.
pub const BLOCK: usize = 32;

/// Whether this process can run the AMX bf16 kernels (see the module doc). Asked once.
pub fn available() -> bool {
    static AVAILABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *AVAILABLE.get_or_init(|| {
        if std::env::var_os("CHECKUP_NO_AMX").is_some_and(|v| !v.is_empty() && v != "0") {
            return false;
        }
        detect()
    })
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn detect() -> bool {
    use std::arch::x86_64::{__cpuid, __cpuid_count};
    // CPUID leaf 7 is asked only when leaf 0 lists it.
    if __cpuid(0).eax < 7 {
        return false;
    }
    let (leaf1, leaf7) = (__cpuid(1), __cpuid_count(7, 0));
    let osxsave = leaf1.ecx & (1 << 27) != 0;
    let amx_bf16 = leaf7.edx & (1 << 22) != 0;
    let amx_tile = leaf7.edx & (1 << 24) != 0;
    // The conversion to bf16 uses AVX512-BF16 (std detects it; its AMX detection is unstable).
    let avx512 = std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bf16")
        && std::arch::is_x86_feature_detected!("avx512vl");
    if !(osxsave && amx_bf16 && amx_tile && avx512) {
        return false;
    }
    // SAFETY: OSXSAVE is set, so XGETBV is enabled.
    let xcr0 = unsafe { xgetbv0() };
    if xcr0 & (0b11 << 17) != 0b11 << 17 {
        return false;
    }
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with ARCH_REQ_XCOMP_PERM only changes which XSAVE features this process
    // may use; it reads and writes no memory of ours.
    unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) == 0 }
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[target_feature(enable = "xsave")]
unsafe fn xgetbv0() -> u64 {
    // SAFETY: the caller checked OSXSAVE.
    unsafe { std::arch::x86_64::_xgetbv(0) }
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn detect() -> bool {
    false
}

/// `x` rounded to the nearest bf16 (ties to even), as its 16 bits; the same rounding as
/// `VCVTNEPS2BF16`. NaN stays NaN.
pub fn bf16_bits(x: f32) -> u16 {
    let b = x.to_bits();
    if x.is_nan() {
        return ((b >> 16) | 0x40) as u16;
    }
    (b.wrapping_add(0x7FFF + ((b >> 16) & 1)) >> 16) as u16
}

/// The f32 value of bf16 bits.
pub fn bf16_value(b: u16) -> f32 {
    f32::from_bits((b as u32) << 16)
}

/// The right-hand operand `B [K, N]` in AMX tile order: for each 16-column tile `j` and 32-deep
/// k tile `q`, a contiguous `[16][32]` block whose row `r` holds, for columns `c = 0..16`, the
/// pair `B[32q + 2r, 16j + c], B[32q + 2r + 1, 16j + c]`. Zero beyond `K` and `N`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PackedBf16 {
    /// Rows of `B` (the product's inner dimension).
    pub k: usize,
    /// Columns of `B`.
    pub n: usize,
    /// `k` rounded up to a multiple of [`TILE_K`].
    pub k_pad: usize,
    /// `n` rounded up to a multiple of [`BLOCK`].
    pub n_pad: usize,
    data: Vec<u16>,
}

impl PackedBf16 {
    /// Packs `b`, read as `b[kk * rs + j * cs]` for `kk < k`, `j < n`.
    pub fn new(b: &[f32], k: usize, n: usize, rs: usize, cs: usize) -> PackedBf16 {
        let k_pad = k.div_ceil(TILE_K) * TILE_K;
        let n_pad = n.div_ceil(BLOCK) * BLOCK;
        let (kt, nt) = (k_pad / TILE_K, n_pad / TILE_ROWS);
        let mut data = vec![0u16; kt * nt * TILE_ROWS * TILE_K];
        for j in 0..nt {
            for q in 0..kt {
                let tile = &mut data[(j * kt + q) * TILE_ROWS * TILE_K..][..TILE_ROWS * TILE_K];
                for r in 0..TILE_ROWS {
                    for c in 0..TILE_ROWS {
                        let col = j * TILE_ROWS + c;
                        for p in 0..2 {
                            let kk = q * TILE_K + 2 * r + p;
                            if kk < k && col < n {
                                tile[r * TILE_K + 2 * c + p] = bf16_bits(b[kk * rs + col * cs]);
                            }
                        }
                    }
                }
            }
        }
        PackedBf16 { k, n, k_pad, n_pad, data }
    }

    fn k_tiles(&self) -> usize {
        self.k_pad / TILE_K
    }
}

/// Rounds `rows` rows of `cols` fp32 values (row stride `src_ld`) to bf16 rows of stride
/// `dst_ld >= cols`; the columns `cols..dst_ld` of `dst` are left as they are (zero padding,
/// written once by the caller).
pub fn to_bf16_rows(src: &[f32], src_ld: usize, rows: usize, cols: usize, dst: &mut [u16], dst_ld: usize) {
    assert!(dst_ld >= cols && src_ld >= cols, "to_bf16_rows: strides below the row length");
    if rows == 0 || cols == 0 {
        return;
    }
    assert!((rows - 1) * src_ld + cols <= src.len() && (rows - 1) * dst_ld + cols <= dst.len());
    #[cfg(target_arch = "x86_64")]
    if available() {
        for i in 0..rows {
            // SAFETY: AVX512-BF16 and AVX-512F were detected by `available`; the slices have
            // `cols` elements each.
            unsafe { to_bf16_avx512(&src[i * src_ld..i * src_ld + cols], &mut dst[i * dst_ld..i * dst_ld + cols]) };
        }
        return;
    }
    for i in 0..rows {
        for (d, s) in dst[i * dst_ld..i * dst_ld + cols].iter_mut().zip(&src[i * src_ld..i * src_ld + cols]) {
            *d = bf16_bits(*s);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bf16,avx512vl")]
unsafe fn to_bf16_avx512(src: &[f32], dst: &mut [u16]) {
    use std::arch::x86_64::*;
    let n = src.len().min(dst.len());
    let mut i = 0;
    while i + 16 <= n {
        // SAFETY: i + 16 <= n for both slices.
        unsafe {
            let v = _mm512_loadu_ps(src.as_ptr().add(i));
            let b: __m256i = std::mem::transmute(_mm512_cvtneps_pbh(v));
            _mm256_storeu_si256(dst.as_mut_ptr().add(i) as *mut __m256i, b);
        }
        i += 16;
    }
    for j in i..n {
        dst[j] = bf16_bits(src[j]);
    }
}

/// `dst [m_pad, N] = (accumulate ? dst : 0) + a [m_pad, k_pad] · B`, where `m_pad` is `m`
/// rounded up to a multiple of [`TILE_ROWS`] (32-row blocks, and a 16-row one for a remainder
/// of at most 16 rows: a single stateless window, as `watch` evaluates, fills half the work of
/// a 32-row block; every row's result is the same whichever block it is in): `a` is bf16, row stride `lda >= b.k_pad`, with rows
/// `m..m_pad` and columns `k..k_pad` zero (or any finite values: they only reach the padding of
/// `dst`); `dst` is fp32 with row stride `ld >= b.n_pad` and `m_pad` rows. Columns `n..n_pad`
/// and rows `m..m_pad` of `dst` receive padding values. Panics if [`available`] is false or a
/// buffer is too small.
pub fn gemm_bf16(dst: &mut [f32], ld: usize, a: &[u16], lda: usize, m: usize, b: &PackedBf16, accumulate: bool) {
    assert!(available(), "gemm_bf16 without AMX");
    let m_pad = m.div_ceil(TILE_ROWS) * TILE_ROWS;
    if m_pad == 0 || b.n_pad == 0 {
        return;
    }
    assert!(lda >= b.k_pad && ld >= b.n_pad, "gemm_bf16: strides below the padded sizes");
    assert!(a.len() >= (m_pad - 1) * lda + b.k_pad, "gemm_bf16: lhs buffer too small");
    assert!(dst.len() >= (m_pad - 1) * ld + b.n_pad, "gemm_bf16: dst buffer too small");
    assert_eq!(b.data.len(), b.k_tiles() * (b.n_pad / TILE_ROWS) * TILE_ROWS * TILE_K);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `available` confirmed AMX-BF16 with the kernel's permission; the asserts above
    // bound every tile load and store `tile_kernel` makes (see its doc).
    unsafe {
        tile_kernel(dst.as_mut_ptr(), ld, a.as_ptr(), lda, m_pad / BLOCK, !m_pad.is_multiple_of(BLOCK), b, accumulate)
    };
}

/// The tile configuration `LDTILECFG` reads: palette 1, tiles 0-7 all 16 rows of 64 bytes
/// (tiles 0-3 the fp32 accumulators, 4-5 the A tiles, 6-7 the B tiles).
#[repr(C, align(64))]
struct TileConfig {
    palette: u8,
    start_row: u8,
    reserved: [u8; 14],
    colsb: [u16; 16],
    rows: [u8; 16],
}

const CONFIG: TileConfig = TileConfig {
    palette: 1,
    start_row: 0,
    reserved: [0; 14],
    colsb: [64, 64, 64, 64, 64, 64, 64, 64, 0, 0, 0, 0, 0, 0, 0, 0],
    rows: [16, 16, 16, 16, 16, 16, 16, 16, 0, 0, 0, 0, 0, 0, 0, 0],
};

/// The tile loop: for each 32-row block of `a` (kept in L1 while `B` streams past) and each
/// 32-column panel of `B`, four accumulator tiles over the `k` tiles, then four stores; with
/// `half`, one more 16-row block after the `mb` full ones, on two accumulators. (Rows outer
/// measured 7 % faster than panels outer at 192 x 512 x 1536.) Each accumulator element sums
/// the same products in the same order (k tiles in order, one `TDPBF16PS` each) in either kind
/// of block.
///
/// # Safety
/// AMX must be usable ([`available`]). With `r = mb * 32 + (half ? 16 : 0)`, `a` must hold `r`
/// rows of stride `lda >= b.k_pad` bf16 values and `dst` `r` rows of stride `ld >= b.n_pad`
/// fp32 values: every tile load reads 16 rows of 64 bytes at those strides, every store writes
/// 16 rows of 64 bytes.
#[allow(clippy::too_many_arguments)]
#[cfg(target_arch = "x86_64")]
unsafe fn tile_kernel(
    dst: *mut f32,
    ld: usize,
    a: *const u16,
    lda: usize,
    mb: usize,
    half: bool,
    b: &PackedBf16,
    acc: bool,
) {
    use std::arch::asm;
    let kt = b.k_tiles();
    let panels = b.n_pad / BLOCK;
    let (lda_b, ld_b) = (lda * 2, ld * 4);
    let tile = TILE_ROWS * TILE_K;
    // SAFETY (whole block): the caller's contract bounds every address; the tile registers are
    // not used by compiled code, so the asm blocks need no register clobbers for them.
    unsafe {
        asm!("ldtilecfg [{}]", in(reg) &CONFIG as *const TileConfig, options(nostack, readonly));
        for i in 0..mb {
            for p in 0..panels {
                let b0 = b.data.as_ptr().add((2 * p) * kt * tile);
                let b1 = b.data.as_ptr().add((2 * p + 1) * kt * tile);
                let c = dst.add(i * BLOCK * ld + p * BLOCK);
                let c2 = c.add(TILE_ROWS * ld);
                if acc {
                    asm!(
                        "tileloadd tmm0, [{c} + {s}*1]",
                        "tileloadd tmm1, [{c1} + {s}*1]",
                        "tileloadd tmm2, [{c2} + {s}*1]",
                        "tileloadd tmm3, [{c3} + {s}*1]",
                        c = in(reg) c, c1 = in(reg) c.add(TILE_ROWS), c2 = in(reg) c2,
                        c3 = in(reg) c2.add(TILE_ROWS), s = in(reg) ld_b,
                        options(nostack, readonly),
                    );
                } else {
                    asm!("tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3", options(nostack, nomem));
                }
                let a0 = a.add(i * BLOCK * lda);
                let a1 = a0.add(TILE_ROWS * lda);
                for q in 0..kt {
                    // Tiles are not renamed: each load waits for the products that read its
                    // register before. Issuing each load just before its first product (not
                    // all four first) lets the next step's loads start earlier (+10 % measured).
                    asm!(
                        "tileloadd tmm4, [{a0} + {sa}*1]",
                        "tileloadd tmm6, [{b0} + {sb}*1]",
                        "tdpbf16ps tmm0, tmm4, tmm6",
                        "tileloadd tmm7, [{b1} + {sb}*1]",
                        "tdpbf16ps tmm1, tmm4, tmm7",
                        "tileloadd tmm5, [{a1} + {sa}*1]",
                        "tdpbf16ps tmm2, tmm5, tmm6",
                        "tdpbf16ps tmm3, tmm5, tmm7",
                        a0 = in(reg) a0.add(q * TILE_K), a1 = in(reg) a1.add(q * TILE_K),
                        b0 = in(reg) b0.add(q * tile), b1 = in(reg) b1.add(q * tile),
                        sa = in(reg) lda_b, sb = in(reg) 64usize,
                        options(nostack, readonly),
                    );
                }
                asm!(
                    "tilestored [{c} + {s}*1], tmm0",
                    "tilestored [{c1} + {s}*1], tmm1",
                    "tilestored [{c2} + {s}*1], tmm2",
                    "tilestored [{c3} + {s}*1], tmm3",
                    c = in(reg) c, c1 = in(reg) c.add(TILE_ROWS), c2 = in(reg) c2,
                    c3 = in(reg) c2.add(TILE_ROWS), s = in(reg) ld_b,
                    options(nostack),
                );
            }
        }
        if half {
            let a0 = a.add(mb * BLOCK * lda);
            for p in 0..panels {
                let b0 = b.data.as_ptr().add((2 * p) * kt * tile);
                let b1 = b.data.as_ptr().add((2 * p + 1) * kt * tile);
                let c = dst.add(mb * BLOCK * ld + p * BLOCK);
                if acc {
                    asm!(
                        "tileloadd tmm0, [{c} + {s}*1]",
                        "tileloadd tmm1, [{c1} + {s}*1]",
                        c = in(reg) c, c1 = in(reg) c.add(TILE_ROWS), s = in(reg) ld_b,
                        options(nostack, readonly),
                    );
                } else {
                    asm!("tilezero tmm0", "tilezero tmm1", options(nostack, nomem));
                }
                for q in 0..kt {
                    asm!(
                        "tileloadd tmm4, [{a0} + {sa}*1]",
                        "tileloadd tmm6, [{b0} + {sb}*1]",
                        "tdpbf16ps tmm0, tmm4, tmm6",
                        "tileloadd tmm7, [{b1} + {sb}*1]",
                        "tdpbf16ps tmm1, tmm4, tmm7",
                        a0 = in(reg) a0.add(q * TILE_K),
                        b0 = in(reg) b0.add(q * tile), b1 = in(reg) b1.add(q * tile),
                        sa = in(reg) lda_b, sb = in(reg) 64usize,
                        options(nostack, readonly),
                    );
                }
                asm!(
                    "tilestored [{c} + {s}*1], tmm0",
                    "tilestored [{c1} + {s}*1], tmm1",
                    c = in(reg) c, c1 = in(reg) c.add(TILE_ROWS), s = in(reg) ld_b,
                    options(nostack),
                );
            }
        }
        asm!("tilerelease", options(nostack, nomem));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bf16_rounding_is_nearest_even() {
        assert_eq!(bf16_bits(1.0), 0x3f80);
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties to the even mantissa (1.0).
        assert_eq!(bf16_bits(1.0 + 2f32.powi(-8)), 0x3f80);
        // 1 + 3 * 2^-8 is halfway between 1 + 2^-7 and 1 + 2^-6: ties to even (1 + 2^-6).
        assert_eq!(bf16_value(bf16_bits(1.0 + 3.0 * 2f32.powi(-8))), 1.0 + 2f32.powi(-6));
        assert_eq!(bf16_value(bf16_bits(-2.5)), -2.5);
        assert!(bf16_value(bf16_bits(f32::NAN)).is_nan());
        assert_eq!(bf16_value(bf16_bits(f32::INFINITY)), f32::INFINITY);
        for x in [0.1f32, -3.7, 1e-3, 12345.678] {
            let r = bf16_value(bf16_bits(x));
            assert!(((r - x) / x).abs() <= 2f32.powi(-9), "{x} -> {r}");
        }
    }

    #[test]
    fn vector_and_scalar_rounding_agree() {
        let src: Vec<f32> = (0..3 * 37).map(|i| ((i as f32) * 0.731).sin() * 10f32.powi(i % 5 - 2)).collect();
        let mut dst = vec![0u16; 3 * 40];
        to_bf16_rows(&src, 37, 3, 37, &mut dst, 40);
        for i in 0..3 {
            for j in 0..37 {
                assert_eq!(dst[i * 40 + j], bf16_bits(src[i * 37 + j]));
            }
            assert!(dst[i * 40 + 37..i * 40 + 40].iter().all(|&v| v == 0));
        }
    }

    /// The AMX product equals the f64 product of the bf16-rounded operands (up to fp32
    /// accumulation), for shapes that are not multiples of the tiles, with and without
    /// accumulation. Skipped (with a note) on CPUs without AMX.
    #[test]
    fn amx_product_equals_the_product_of_rounded_operands() {
        if !available() {
            eprintln!("SKIPPED: this CPU (or CHECKUP_NO_AMX) has no AMX-BF16");
            return;
        }
        for (m, k, n) in [(1, 1, 1), (37, 70, 45), (64, 512, 96), (33, 33, 130), (20, 64, 32)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i as f32) * 0.37).sin()).collect();
            // B given transposed (as W_hh is stored): b[j * k + kk].
            let bt: Vec<f32> = (0..n * k).map(|i| ((i as f32) * 0.11).cos()).collect();
            let packed = PackedBf16::new(&bt, k, n, 1, k);
            let m_pad = m.div_ceil(TILE_ROWS) * TILE_ROWS;
            let mut ab = vec![0u16; m_pad * packed.k_pad];
            to_bf16_rows(&a, k, m, k, &mut ab, packed.k_pad);
            let ld = packed.n_pad + 3;
            for accumulate in [false, true] {
                let mut dst = vec![0.5f32; m_pad * ld];
                gemm_bf16(&mut dst, ld, &ab, packed.k_pad, m, &packed, accumulate);
                for i in 0..m {
                    for j in 0..n {
                        let want: f64 = (0..k)
                            .map(|kk| {
                                bf16_value(bf16_bits(a[i * k + kk])) as f64
                                    * bf16_value(bf16_bits(bt[j * k + kk])) as f64
                            })
                            .sum::<f64>()
                            + if accumulate { 0.5 } else { 0.0 };
                        let got = dst[i * ld + j] as f64;
                        assert!(
                            (got - want).abs() <= 1e-5 * (1.0 + want.abs()),
                            "{m}x{k}x{n} [{i},{j}]: {got} vs {want}"
                        );
                    }
                }
            }
            // Every row alone (a 16-row block) gives that row of the whole product bit for bit,
            // as `watch` (one window at a time) and `score` (whole chunks) rely on.
            let mut whole = vec![0f32; m_pad * ld];
            gemm_bf16(&mut whole, ld, &ab, packed.k_pad, m, &packed, false);
            for i in 0..m {
                let mut one = vec![0u16; TILE_ROWS * packed.k_pad];
                one[..packed.k_pad].copy_from_slice(&ab[i * packed.k_pad..(i + 1) * packed.k_pad]);
                let mut out = vec![0f32; TILE_ROWS * ld];
                gemm_bf16(&mut out, ld, &one, packed.k_pad, 1, &packed, false);
                assert_eq!(out[..n], whole[i * ld..i * ld + n], "{m}x{k}x{n} row {i}");
            }
        }
    }
}
