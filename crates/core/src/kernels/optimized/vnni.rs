//! x86-64 AVX-512 VNNI inner loop (`vpdpbusd`: u8 × i8 products, four per i32 lane,
//! added exactly) for layers whose input zero point is −128 — every MiLSD layer: the
//! frame is stored as `p − 128` and every later input follows a ReLU. Then `x − zp` is
//! `x` with its top bit flipped, read as u8, and the patch is u8 instead of i16. The
//! sums are the same integers as the portable loop's (|acc| < 2^31 for any valid
//! layer: at most 9 · 512 products of 255 · 128), so results are bit-identical.
#![allow(unsafe_code)] // target-feature intrinsics, called only after run-time detection

use crate::format::{Layer, LayerParams};
use crate::kernels::requant_channel;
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

/// Every output channel of one pixel from its u8 patch, four channels at a time.
///
/// # Safety
/// The CPU must support AVX-512 F, BW and VNNI ([`available`]).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub(super) unsafe fn channels(layer: &Layer, p: &LayerParams<'_>, patch: &[u8], out: &mut [i8]) {
    let kc = patch.len();
    let full = out.len() / 4 * 4;
    let (head, tail) = out.split_at_mut(full);
    for (b, (o4, w4)) in head.chunks_exact_mut(4).zip(p.weights.chunks_exact(4 * kc)).enumerate() {
        for (k, (o, acc)) in o4.iter_mut().zip(dot4(patch, w4)).enumerate() {
            let oc = 4 * b + k;
            *o = requant_channel(layer, p, oc, p.bias.get(oc).wrapping_add(acc));
        }
    }
    for (k, (o, w)) in tail.iter_mut().zip(p.weights.get(full * kc..).unwrap_or(&[]).chunks_exact(kc)).enumerate() {
        let oc = full + k;
        *o = requant_channel(layer, p, oc, p.bias.get(oc).wrapping_add(dot(patch, w)));
    }
}
