//! x86-64 AVX-512 VNNI inner loop (`vpdpbusd`: u8 × i8 products, four per i32 lane,
//! added exactly) for layers whose input zero point is −128 — every MiLSD layer: the
//! frame is stored as `p − 128` and every later input follows a ReLU. Then `x − zp` is
//! `x` with its top bit flipped, read as u8, and the patch is u8 instead of i16. The
//! sums are the same integers as the portable loop's (|acc| < 2^31 for any valid
//! layer: at most 9 · 512 products of 255 · 128), so results are bit-identical.
#![allow(unsafe_code)] // target-feature intrinsics, called only after run-time detection

use crate::format::{Layer, LayerParams};
use core::arch::x86_64::*;

/// Whether this CPU runs the VNNI path.
pub(super) fn available() -> bool {
    std::is_x86_feature_detected!("avx512vnni") && std::is_x86_feature_detected!("avx512bw")
}

/// `dst[i] = src[i] − (−128)` as u8.
#[inline(always)]
pub(super) fn widen(dst: &mut [u8], src: &[i8]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = s as u8 ^ 0x80;
    }
}

/// Σ `patch[i] · w[i]` over equal lengths.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn dot(patch: &[u8], w: &[i8]) -> i32 {
    let n = patch.len().min(w.len());
    let (mut acc, mut i) = (_mm512_setzero_si512(), 0);
    while i + 64 <= n {
        // SAFETY: i + 64 ≤ n bytes of both slices are readable.
        let (a, b) = unsafe {
            (_mm512_loadu_si512(patch.as_ptr().add(i).cast()), _mm512_loadu_si512(w.as_ptr().add(i).cast()))
        };
        acc = _mm512_dpbusd_epi32(acc, a, b);
        i += 64;
    }
    if i < n {
        let m: __mmask64 = (1u64 << (n - i)) - 1;
        // SAFETY: the masked loads read only the n − i remaining bytes.
        let (a, b) = unsafe {
            (
                _mm512_maskz_loadu_epi8(m, patch.as_ptr().add(i).cast()),
                _mm512_maskz_loadu_epi8(m, w.as_ptr().add(i)),
            )
        };
        acc = _mm512_dpbusd_epi32(acc, a, b);
    }
    _mm512_reduce_add_epi32(acc)
}

/// The dot products of the patch with four weight rows of `patch.len()` bytes each
/// (`w` holds the four rows back to back): every patch load serves four channels, and
/// the four sums are reduced together (one transpose-and-add, not four reductions).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn dot4(patch: &[u8], w: &[i8]) -> [i32; 4] {
    let n = patch.len();
    if w.len() < 4 * n {
        return [0; 4];
    }
    let mut acc = [_mm512_setzero_si512(); 4];
    let mut i = 0;
    while i < n {
        let m: __mmask64 = if n - i >= 64 { !0 } else { (1u64 << (n - i)) - 1 };
        // SAFETY: the masked loads read only bytes i..min(i + 64, n) of the patch and of
        // each row r (at r·n), all inside `patch` and `w` (4·n ≤ w.len() checked).
        unsafe {
            let x = _mm512_maskz_loadu_epi8(m, patch.as_ptr().add(i).cast());
            for (r, a) in acc.iter_mut().enumerate() {
                *a = _mm512_dpbusd_epi32(*a, x, _mm512_maskz_loadu_epi8(m, w.as_ptr().add(r * n + i)));
            }
        }
        i += 64;
    }
    reduce4(acc)
}

/// The four horizontal sums of four i32 vectors (wrapping adds, like the scalar sums).
#[inline]
#[target_feature(enable = "avx512f")]
fn reduce4([a, b, c, d]: [__m512i; 4]) -> [i32; 4] {
    // Per 128-bit lane: [a0+a2, b0+b2, a1+a3, b1+b3] and the same for c, d; then
    // [Σa, Σb, Σc, Σd] per lane; then the four lanes added.
    let ab = _mm512_add_epi32(_mm512_unpacklo_epi32(a, b), _mm512_unpackhi_epi32(a, b));
    let cd = _mm512_add_epi32(_mm512_unpacklo_epi32(c, d), _mm512_unpackhi_epi32(c, d));
    let s = _mm512_add_epi32(_mm512_unpacklo_epi64(ab, cd), _mm512_unpackhi_epi64(ab, cd));
    let s = _mm512_add_epi32(s, _mm512_shuffle_i32x4::<0b01_00_11_10>(s, s));
    let s = _mm512_add_epi32(s, _mm512_shuffle_i32x4::<0b10_11_00_01>(s, s));
    let mut out = [0i32; 4];
    // SAFETY: an unaligned 16-byte store into a 16-byte array.
    unsafe { _mm_storeu_si128(out.as_mut_ptr().cast(), _mm512_castsi512_si128(s)) };
    out
}

/// Output channels per accumulator array (a stack array of 128 bytes).
const ACC_CHUNK: usize = 32;

/// Every output channel of one pixel from its u8 patch: the dot products four
/// channels at a time into a small array, then the requantization 16 channels per
/// vector ([`requant16`]; the scalar requantization was most of the time).
///
/// # Safety
/// The CPU must support AVX-512 F, BW and VNNI ([`available`]).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub(super) unsafe fn channels(layer: &Layer, p: &LayerParams<'_>, patch: &[u8], out: &mut [i8]) {
    let kc = patch.len();
    let mut acc = [0i32; ACC_CHUNK];
    let chunks = out.chunks_mut(ACC_CHUNK).zip(p.weights.chunks(ACC_CHUNK * kc));
    for (c0, (outs, ws)) in (0..).step_by(ACC_CHUNK).zip(chunks) {
        let acc = &mut acc[..outs.len()];
        let full = acc.len() / 4 * 4;
        let (blocks, rest) = acc.split_at_mut(full);
        for (a4, w4) in blocks.chunks_exact_mut(4).zip(ws.chunks_exact(4 * kc)) {
            a4.copy_from_slice(&dot4(patch, w4));
        }
        for (a, w) in rest.iter_mut().zip(ws.get(full * kc..).unwrap_or(&[]).chunks_exact(kc)) {
            *a = dot(patch, w);
        }
        for (i, (o16, a16)) in outs.chunks_mut(16).zip(acc.chunks(16)).enumerate() {
            requant16(layer, p, c0 + 16 * i, a16, o16);
        }
    }
}

/// Requantize up to 16 accumulators (`acc`, bias not yet added) of output channels
/// `oc..` into `out`: `quant::requantize`'s arithmetic per lane, bit for bit. The Q31
/// high multiply runs in 64-bit lanes (even and odd channels apart); the int8 zero
/// point's saturating add is exact after clamping to ±2^30, since anything beyond
/// saturates to the int8 limits either way.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
fn requant16<'a>(layer: &Layer, p: &LayerParams<'a>, oc: usize, acc: &[i32], out: &mut [i8]) {
    let n = acc.len().min(out.len()).min(16);
    let params = |b: &'a [u8], size: usize| b.get(oc * size..(oc + n) * size);
    let (Some(bias), Some(mult), Some(shift), Some(out_q)) = (
        params(p.bias.bytes(), 4),
        params(p.multiplier.bytes(), 4),
        params(p.shift.bytes(), 4),
        params(p.out_q_bytes(), 8),
    ) else {
        debug_assert!(false, "Model::parse checked every parameter array's length");
        return;
    };
    let m16: __mmask16 = ((1u32 << n) - 1) as u16;
    // SAFETY: masked loads of n ≤ 16 i32 from `acc` and from the n·4-byte parameter
    // slices; the zero points, 8 bytes apart in `out_q` (n·8 bytes), come from two
    // masked loads of n·2 i32 (lanes 0..min(2n, 16) and the rest); the masked store
    // writes n bytes of `out`.
    unsafe {
        let ld = |ptr: *const u8, m: __mmask16| _mm512_maskz_loadu_epi32(m, ptr.cast());
        let x = _mm512_add_epi32(ld(acc.as_ptr().cast(), m16), ld(bias.as_ptr(), m16));
        let (mult, shift) = (ld(mult.as_ptr(), m16), ld(shift.as_ptr(), m16));
        let pairs = |from: usize| (((1u64 << (2 * n).saturating_sub(from).min(16)) - 1) as u16, from * 4);
        let ((ma, oa), (mb, ob)) = (pairs(0), pairs(16));
        let lo = ld(out_q.as_ptr().add(oa), ma);
        let hi = if mb != 0 { ld(out_q.as_ptr().add(ob), mb) } else { _mm512_setzero_si512() };
        let odd = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
        let zp = _mm512_permutex2var_epi32(lo, odd, hi);

        let zero = _mm512_setzero_si512();
        let one = _mm512_set1_epi32(1);
        let left = _mm512_max_epi32(shift, zero);
        let right = _mm512_max_epi32(_mm512_sub_epi32(zero, shift), zero);
        let x = _mm512_sllv_epi32(x, left);
        // (x · m + 2^30) >> 31 in 64 bits, even lanes and odd lanes.
        let nudge = _mm512_set1_epi64(1 << 30);
        let even = _mm512_srai_epi64::<31>(_mm512_add_epi64(_mm512_mul_epi32(x, mult), nudge));
        let odd_x = _mm512_srli_epi64::<32>(x);
        let odd_m = _mm512_srli_epi64::<32>(mult);
        let odd = _mm512_srai_epi64::<31>(_mm512_add_epi64(_mm512_mul_epi32(odd_x, odd_m), nudge));
        let v = _mm512_mask_blend_epi32(0xAAAA, even, _mm512_slli_epi64::<32>(odd));
        let v = _mm512_mask_mov_epi32(
            v,
            _mm512_cmpeq_epi32_mask(v, _mm512_set1_epi32(i32::MIN)),
            _mm512_set1_epi32(i32::MAX),
        );
        // Rounding divide by 2^right: add (mask + [v ≥ 0]) / 2 to the remainder.
        let mask = _mm512_sub_epi32(_mm512_sllv_epi32(one, right), one);
        let nonneg = _mm512_maskz_mov_epi32(_mm512_cmpge_epi32_mask(v, zero), one);
        let half = _mm512_srli_epi32::<1>(_mm512_add_epi32(mask, nonneg));
        let up = _mm512_srlv_epi32(_mm512_add_epi32(_mm512_and_si512(v, mask), half), right);
        let q = _mm512_add_epi32(_mm512_srav_epi32(v, right), up);
        let q =
            _mm512_min_epi32(_mm512_max_epi32(q, _mm512_set1_epi32(-(1 << 30))), _mm512_set1_epi32(1 << 30));
        let q = _mm512_add_epi32(q, zp);
        let q = _mm512_min_epi32(_mm512_max_epi32(q, _mm512_set1_epi32(-128)), _mm512_set1_epi32(127));
        let q = if layer.spec.relu {
            _mm512_max_epi32(q, _mm512_max_epi32(zp, _mm512_set1_epi32(-128)))
        } else {
            q
        };
        _mm512_mask_cvtepi32_storeu_epi8(out.as_mut_ptr().cast(), m16, q);
    }
}
