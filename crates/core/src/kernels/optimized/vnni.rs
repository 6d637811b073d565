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

/// Every output channel of one pixel from its u8 patch.
///
/// # Safety
/// The CPU must support AVX-512 F, BW and VNNI ([`available`]).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub(super) unsafe fn channels(layer: &Layer, p: &LayerParams<'_>, patch: &[u8], out: &mut [i8]) {
    for (oc, (o, w)) in out.iter_mut().zip(p.weights.chunks_exact(patch.len())).enumerate() {
        *o = requant_channel(layer, p, oc, p.bias.get(oc).wrapping_add(dot(patch, w)));
    }
}
