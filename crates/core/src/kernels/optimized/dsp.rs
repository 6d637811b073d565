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

#[inline(always)]
fn ssub16(a: u32, b: u32) -> u32 {
    let r: u32;
    // SAFETY: a register-only instruction of ARMv7E-M.
    unsafe {
        asm!("ssub16 {r}, {a}, {b}", a = in(reg) a, b = in(reg) b, r = lateout(reg) r, options(pure, nomem, nostack))
    };
    r
}

/// Store `src − zp` as i16 in the SMLAD order (`[p0, p2, p1, p3]` per four): one word
/// load, two SXTB16 and two SSUB16 per four elements. `dst` is word-aligned.
#[inline(always)]
pub(super) fn widen_minus_zp(dst: &mut [i16], src: &[i8], zp: i16) {
    let zz = (zp as u16 as u32) * 0x0001_0001;
    let Ok(words) = bytemuck::try_cast_slice_mut::<i16, u32>(dst) else {
        return widen_minus_zp_scalar(dst, src, zp);
    };
    for (d, s) in words.chunks_exact_mut(2).zip(src.chunks_exact(4)) {
        let x = word(s);
        d[0] = ssub16(sxtb16(x), zz);
        d[1] = ssub16(sxtb16_ror8(x), zz);
    }
}

/// [`widen_minus_zp`] for a destination without word alignment.
fn widen_minus_zp_scalar(dst: &mut [i16], src: &[i8], zp: i16) {
    for (d, s) in dst.chunks_exact_mut(4).zip(src.chunks_exact(4)) {
        d[0] = s[0] as i16 - zp;
        d[1] = s[2] as i16 - zp;
        d[2] = s[1] as i16 - zp;
        d[3] = s[3] as i16 - zp;
    }
}

/// Put a patch written in natural order into the SMLAD order, group by group of four
/// (what [`widen_minus_zp`] does per tap when a tap's channels come in fours).
#[inline(always)]
pub(super) fn order_for_smlad(patch: &mut [i16]) {
    for g in patch.chunks_exact_mut(4) {
        g.swap(1, 2);
    }
}

/// One step of [`dot4`]'s loop: four patch elements (one LDRD of two words) against the
/// same four elements of the four weight rows. The offset loads come first; the last
/// two post-increment the row pointers.
macro_rules! dot4_step {
    () => {
        concat!(
            "ldrd {a}, {b}, [{q}], #8\n",
            "ldr {w}, [{p0}, {kc}, lsl #1]\n",
            "sxtb16 {t}, {w}\n",
            "smlad {a2}, {a}, {t}, {a2}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a2}, {b}, {w}, {a2}\n",
            "ldr {w}, [{p1}, {kc}, lsl #1]\n",
            "sxtb16 {t}, {w}\n",
            "smlad {a3}, {a}, {t}, {a3}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a3}, {b}, {w}, {a3}\n",
            "ldr {w}, [{p0}], #4\n",
            "sxtb16 {t}, {w}\n",
            "smlad {a0}, {a}, {t}, {a0}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a0}, {b}, {w}, {a0}\n",
            "ldr {w}, [{p1}], #4\n",
            "sxtb16 {t}, {w}\n",
            "smlad {a1}, {a}, {t}, {a1}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a1}, {b}, {w}, {a1}\n",
        )
    };
}

/// Four dot products of the patch with four consecutive weight rows of `kc` int8 each
/// (`w` holds at least `4 · kc`). The patch is in SMLAD order up to `kc & !3`, natural
/// after; `words` is it as u32.
///
/// The first `kc & !7` elements run in one assembly loop that keeps all four
/// accumulators, both patch words and the three row pointers in registers (twelve, all
/// that `asm!` may use on Thumb-2; LLVM's own loop spilled two accumulators). The
/// rows sit `kc` apart, so rows 1..3 are reached with register offsets (`[p1]`,
/// `[p0, kc, lsl #1]`, `[p1, kc, lsl #1]`, `p1 = p0 + kc`) and the loop end lives in a
/// stack slot (an FPU register would need double-precision VFP, which the F746 lacks). Per four elements and four channels: 1 LDRD, 4 LDR, 8 SXTB16 and
/// 8 SMLAD; the loop test (3 instructions) comes every 16 elements when `kc` allows,
/// else every 8: 1.36 or 1.41 instructions per MAC.
#[inline(always)]
pub(super) fn dot4(patch: &[i16], words: &[u32], w: &[i8], kc: usize) -> [i32; 4] {
    let mut acc = [0i32; 4];
    let k8 = kc & !7;
    if k8 > 0 && words.len() >= k8 / 2 && w.len() >= 4 * kc {
        let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
        let q = words.as_ptr();
        // SAFETY: the loop reads words[..k8 / 2] through `q` (k8 / 2 ≥ 4 words, a multiple
        // of the words per iteration, ending exactly at `end`) and, through p0/p1 with
        // offsets, bytes `r·kc + j` for rows r < 4 and j < k8 of `w` (checked: 4·kc ≤
        // w.len()). Word loads from `w` may be unaligned, which ARMv7E-M allows for LDR
        // (not LDRD, which reads only the aligned patch). The one stack slot (8 bytes, to
        // keep SP 8-aligned) is popped before the block ends.
        unsafe {
            let end = q.add(k8 / 2) as u32;
            macro_rules! run {
                ($($step:expr),+) => {
                    asm!(
                        "str {t}, [sp, #-8]!",
                        "2:",
                        $($step,)+
                        "ldr {t}, [sp]",
                        "cmp {q}, {t}",
                        "bne 2b",
                        "add sp, sp, #8",
                        a0 = inout(reg) a0,
                        a1 = inout(reg) a1,
                        a2 = inout(reg) a2,
                        a3 = inout(reg) a3,
                        q = inout(reg) q => _,
                        p0 = inout(reg) w.as_ptr() => _,
                        p1 = inout(reg) w.as_ptr().add(kc) => _,
                        kc = in(reg) kc,
                        a = out(reg) _,
                        b = out(reg) _,
                        w = out(reg) _,
                        t = inout(reg) end => _,
                        options(pure, readonly),
                    )
                };
            }
            if k8.is_multiple_of(16) {
                run!(dot4_step!(), dot4_step!(), dot4_step!(), dot4_step!());
            } else {
                run!(dot4_step!(), dot4_step!());
            }
        }
        acc = [a0, a1, a2, a3];
    }
    if k8 < kc {
        for (a, row) in acc.iter_mut().zip(w.chunks_exact(kc)) {
            *a = a.wrapping_add(dot_tail(patch, words, row, k8));
        }
    }
    acc
}

/// The dot product of a nine-element patch (a 3x3 kernel over one input channel, the
/// first layer): its first eight elements as SMLAD-ordered `words`, the ninth `p8`. With
/// the length fixed, no loop and no bounds checks remain: 12 instructions per channel.
#[inline(always)]
pub(super) fn dot9(words: &[u32; 4], p8: i16, w: &[i8; 9]) -> i32 {
    let (x0, x1) = (word(&w[0..4]), word(&w[4..8]));
    mac4(words[0], words[1], x0, mac4(words[2], words[3], x1, p8 as i32 * w[8] as i32))
}

/// One dot product (the remainder of the output channels).
#[inline(always)]
pub(super) fn dot1(patch: &[i16], words: &[u32], w: &[i8]) -> i32 {
    dot_tail(patch, words, w, 0)
}

/// The dot product of elements `from..` (`from` a multiple of four): whole SMLAD-ordered
/// groups of four, then the natural-order rest.
#[inline(always)]
fn dot_tail(patch: &[i16], words: &[u32], w: &[i8], from: usize) -> i32 {
    let k4 = w.len() & !3;
    let groups = words.get(from / 2..k4 / 2).unwrap_or(&[]);
    let acc = groups
        .chunks_exact(2)
        .zip(w[from.min(k4)..k4].chunks_exact(4))
        .fold(0i32, |acc, (ab, x)| mac4(ab[0], ab[1], word(x), acc));
    patch.iter().zip(w).skip(k4.max(from)).fold(acc, |acc, (&a, &b)| acc.wrapping_add(a as i32 * b as i32))
}
