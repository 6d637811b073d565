//! Cortex-M7 DSP inner loop (ARMv7E-M SXTB16 + SMLAD): two 16-bit MACs per instruction.
//!
//! Operand layout: the i16 im2col patch stores each group of four channels as
//! `[p0, p2, p1, p3]`, so that its two words are `(p0, p2)` and `(p1, p3)`; a weight word
//! `(w0, w1, w2, w3)` unpacks with `SXTB16` into `(w0, w2)` and with `SXTB16 ROR #8` into
//! `(w1, w3)`, and `SMLAD` adds both products. Four output channels share each pair of
//! patch loads. Integer results are identical to the portable loop (same products, same
//! i32 sum; SMLAD's overflow flag is not used and wrapping matches `wrapping_add`).
#![allow(unsafe_code)] // inline assembly for SXTB16/SMLAD (the core::arch intrinsics are nightly-only)

use core::arch::asm;

#[inline(always)]
fn sxtb16(x: u32) -> u32 {
    let r: u32;
    // SAFETY: a register-only instruction of ARMv7E-M.
    unsafe { asm!("sxtb16 {r}, {x}", x = in(reg) x, r = lateout(reg) r, options(pure, nomem, nostack)) };
    r
}

#[inline(always)]
fn sxtb16_ror8(x: u32) -> u32 {
    let r: u32;
    // SAFETY: a register-only instruction of ARMv7E-M.
    unsafe {
        asm!("sxtb16 {r}, {x}, ror #8", x = in(reg) x, r = lateout(reg) r, options(pure, nomem, nostack))
    };
    r
}

#[inline(always)]
fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    let r: i32;
    // SAFETY: a register-only instruction of ARMv7E-M.
    unsafe {
        asm!("smlad {r}, {a}, {b}, {c}", a = in(reg) a, b = in(reg) b, c = in(reg) acc, r = lateout(reg) r,
             options(pure, nomem, nostack))
    };
    r
}

/// One packed weight word (four int8) from an exact chunk.
#[inline(always)]
fn word(c: &[i8]) -> u32 {
    u32::from_le_bytes([c[0] as u8, c[1] as u8, c[2] as u8, c[3] as u8])
}

/// `a·sxtb16(x) + b·sxtb16(x ror 8) + acc`: four MACs.
#[inline(always)]
fn mac4(a: u32, b: u32, x: u32, acc: i32) -> i32 {
    smlad(b, sxtb16_ror8(x), smlad(a, sxtb16(x), acc))
}

/// Store `src − zp` as i16 in the SMLAD order (`[p0, p2, p1, p3]` per four).
#[inline(always)]
pub(super) fn widen_minus_zp(dst: &mut [i16], src: &[i8], zp: i16) {
    for (d, s) in dst.chunks_exact_mut(4).zip(src.chunks_exact(4)) {
        d[0] = s[0] as i16 - zp;
        d[1] = s[2] as i16 - zp;
        d[2] = s[1] as i16 - zp;
        d[3] = s[3] as i16 - zp;
    }
}

/// Four dot products of the patch (as words) with four consecutive weight rows of
/// `kc` (a multiple of 4) int8 each.
#[inline(always)]
pub(super) fn dot4(words: &[u32], w: &[i8], kc: usize) -> [i32; 4] {
    let (w0, rest) = w.split_at(kc);
    let (w1, rest) = rest.split_at(kc);
    let (w2, w3) = rest.split_at(kc);
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    let rows = w0.chunks_exact(4).zip(w1.chunks_exact(4)).zip(w2.chunks_exact(4)).zip(w3.chunks_exact(4));
    for (ab, (((x0, x1), x2), x3)) in words.chunks_exact(2).zip(rows) {
        let (a, b) = (ab[0], ab[1]);
        a0 = mac4(a, b, word(x0), a0);
        a1 = mac4(a, b, word(x1), a1);
        a2 = mac4(a, b, word(x2), a2);
        a3 = mac4(a, b, word(x3), a3);
    }
    [a0, a1, a2, a3]
}

/// One dot product (the remainder of the output channels).
#[inline(always)]
pub(super) fn dot1(words: &[u32], w: &[i8]) -> i32 {
    words.chunks_exact(2).zip(w.chunks_exact(4)).fold(0i32, |acc, (ab, x)| mac4(ab[0], ab[1], word(x), acc))
}
