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
    match c.first_chunk::<4>() {
        Some(&[a, b, c, d]) => u32::from_le_bytes([a as u8, b as u8, c as u8, d as u8]),
        None => 0,
    }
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

/// The dot products of the patch with `acc.len() / 4` blocks of four consecutive weight
/// rows of `kc` int8 each, over the first `kc & !7` elements (the caller adds the rest
/// with [`dot_tail`]), written to `acc`. The patch is in SMLAD order; `words` is it as
/// u32.
///
/// One assembly loop nest for all blocks. The inner loop keeps the four accumulators,
/// both patch words and the row pointers in registers (twelve, all that `asm!` may use
/// on Thumb-2; LLVM's own loop spilled two accumulators): the rows of a block sit `kc`
/// apart, so rows 1..3 are reached with register offsets (`[p1]`, `[p0, kc, lsl #1]`,
/// `[p1, kc, lsl #1]`, `p1 = p0 + kc`). Loop bounds live in a small stack frame. Per
/// four elements and four channels: 1 LDRD, 4 LDR, 8 SXTB16 and 8 SMLAD; the inner
/// loop test (3 instructions) every 16 elements when `kc` allows, else every 8; about
/// 20 instructions per block of four channels, by count of the code above (the README has
/// what QEMU measures).
#[inline(always)]
pub(super) fn dot_blocks(words: &[u32], w: &[i8], kc: usize, acc: &mut [i32]) {
    let k8 = kc & !7;
    let blocks = acc.len() / 4;
    if k8 == 0 || blocks == 0 || words.len() < k8 / 2 || w.len() < 4 * kc * blocks {
        debug_assert!(false, "callers pass kc ≥ 8 and the slices the model's shapes give");
        acc.fill(0);
        return;
    }
    let q = words.as_ptr();
    // SAFETY: per block, the inner loop reads words[..k8 / 2] through `q` (k8 / 2 ≥ 4
    // words, a multiple of the words per iteration, ending exactly at the stored end)
    // and, through p0/p1 with offsets, bytes `r·kc + j` (r < 4, j < k8) of the block's
    // rows; the blocks end within `w` (checked: 4·kc·blocks ≤ w.len()). It writes 4 i32
    // per block to `acc` (blocks = acc.len() / 4). Word loads from `w` may be unaligned,
    // which ARMv7E-M allows for LDR (LDRD reads only the aligned patch; STRD writes the
    // aligned i32 array). The 24-byte stack frame (SP stays 8-aligned) is popped before
    // the block ends.
    unsafe {
        let frame: [u32; 5] =
            [q.add(k8 / 2) as u32, q as u32, blocks as u32, acc.as_mut_ptr() as u32, w.as_ptr() as u32];
        macro_rules! run {
            ($($step:expr),+) => {
                asm!(
                    // frame: [sp] patch end, [sp+4] patch start, [sp+8] blocks left,
                    // [sp+12] acc pointer, [sp+16] block's first row.
                    "sub sp, sp, #24",
                    "ldr {a0}, [{t}]",
                    "str {a0}, [sp]",
                    "ldr {a0}, [{t}, #4]",
                    "str {a0}, [sp, #4]",
                    "ldr {a0}, [{t}, #8]",
                    "str {a0}, [sp, #8]",
                    "ldr {a0}, [{t}, #12]",
                    "str {a0}, [sp, #12]",
                    "ldr {a0}, [{t}, #16]",
                    "str {a0}, [sp, #16]",
                    "3:",
                    "ldr {p0}, [sp, #16]",
                    "add {p1}, {p0}, {kc}",
                    "ldr {q}, [sp, #4]",
                    "movs {a0}, #0",
                    "movs {a1}, #0",
                    "movs {a2}, #0",
                    "movs {a3}, #0",
                    "2:",
                    $($step,)+
                    "ldr {t}, [sp]",
                    "cmp {q}, {t}",
                    "bne 2b",
                    "ldr {t}, [sp, #12]",
                    "strd {a0}, {a1}, [{t}], #8",
                    "strd {a2}, {a3}, [{t}], #8",
                    "str {t}, [sp, #12]",
                    "ldr {p0}, [sp, #16]",
                    "add {p0}, {p0}, {kc}, lsl #2",
                    "str {p0}, [sp, #16]",
                    "ldr {t}, [sp, #8]",
                    "subs {t}, {t}, #1",
                    "str {t}, [sp, #8]",
                    "bne 3b",
                    "add sp, sp, #24",
                    kc = in(reg) kc,
                    t = inout(reg) frame.as_ptr() => _,
                    a0 = out(reg) _,
                    a1 = out(reg) _,
                    a2 = out(reg) _,
                    a3 = out(reg) _,
                    q = out(reg) _,
                    p0 = out(reg) _,
                    p1 = out(reg) _,
                    a = out(reg) _,
                    b = out(reg) _,
                    w = out(reg) _,
                )
            };
        }
        if k8.is_multiple_of(16) {
            run!(dot4_step!(), dot4_step!(), dot4_step!(), dot4_step!());
        } else {
            run!(dot4_step!(), dot4_step!());
        }
    }
}

/// One requantization step: the gemmlowp arithmetic of `quant::requantize` for one
/// channel, with `{x}` the accumulator. Its two shifts come from the one signed `shift`
/// (left = max(shift, 0), right = max(−shift, 0)); the rounding divide adds
/// `(mask + [x ≥ 0]) / 2` to the remainder, as `quant::rounding_divide_by_pot` does.
macro_rules! requant_step {
    ($relu:expr) => {
        concat!(
            "ldr {x}, [{pa}], #4\n",
            "ldr {t}, [{pb}], #4\n",
            "add {x}, {x}, {t}\n",
            "ldr {s}, [{ps}], #4\n",
            "bic {t}, {s}, {s}, asr #31\n",
            "lsl {x}, {x}, {t}\n",
            "ldr {m}, [{pm}], #4\n",
            "mov {lo}, #0x40000000\n",
            "mov {hi}, #0\n",
            "smlal {lo}, {hi}, {x}, {m}\n",
            "lsr {lo}, {lo}, #31\n",
            "orr {x}, {lo}, {hi}, lsl #1\n",
            "cmp {x}, #0x80000000\n",
            "it eq\n",
            "mvneq {x}, #0x80000000\n",
            "rsb {t}, {s}, #0\n",
            "bic {t}, {t}, {t}, asr #31\n",
            "mov {m}, #1\n",
            "lsl {m}, {m}, {t}\n",
            "sub {m}, {m}, #1\n",
            "add {lo}, {m}, #1\n",
            "sub {lo}, {lo}, {x}, lsr #31\n",
            "lsr {lo}, {lo}, #1\n",
            "and {m}, {x}, {m}\n",
            "add {m}, {m}, {lo}\n",
            "lsr {m}, {m}, {t}\n",
            "asr {x}, {x}, {t}\n",
            "add {x}, {x}, {m}\n",
            "ldr {t}, [{pz}], #8\n",
            "qadd {x}, {x}, {t}\n",
            "ssat {x}, #8, {x}\n",
            $relu,
            "strb {x}, [{po}], #1\n",
        )
    };
}

/// Requantize `acc` (bias not yet added) to `out` with the per-channel `bias`,
/// `multiplier`, `shift` (little-endian i32 each) and output zero points (`out_q`:
/// interleaved scale/zero-point pairs, 8 bytes per channel) of the same channels: the
/// arithmetic of `quant::requantize`, bit for bit, in fewer instructions than LLVM's code
/// for the same within the pixel loop (the README's firmware section has both counts).
#[inline(always)]
pub(super) fn requant(
    acc: &[i32],
    out: &mut [i8],
    bias: &[u8],
    multiplier: &[u8],
    shift: &[u8],
    out_q: &[u8],
    relu: bool,
) {
    let n = acc.len();
    if n == 0
        || out.len() < n
        || bias.len() < 4 * n
        || multiplier.len() < 4 * n
        || shift.len() < 4 * n
        || out_q.len() < 8 * n
    {
        debug_assert!(false, "callers pass the slices of one layer's channels");
        return;
    }
    // SAFETY: reads n i32 from acc, and 4n bytes of bias/multiplier/shift, bytes
    // 8k + 4..8k + 8 (k < n) of out_q, writes n bytes of out (all lengths checked).
    // LDR of the parameter arrays may be unaligned (allowed on ARMv7E-M). The 8-byte
    // stack slot holding the count is popped before the block ends.
    unsafe {
        macro_rules! run {
            ($relu:expr) => {
                asm!(
                    "str {x}, [sp, #-8]!",
                    "2:",
                    requant_step!($relu),
                    "ldr {t}, [sp]",
                    "subs {t}, {t}, #1",
                    "str {t}, [sp]",
                    "bne 2b",
                    "add sp, sp, #8",
                    x = inout(reg) n => _,
                    pa = inout(reg) acc.as_ptr() => _,
                    pb = inout(reg) bias.as_ptr() => _,
                    pm = inout(reg) multiplier.as_ptr() => _,
                    ps = inout(reg) shift.as_ptr() => _,
                    pz = inout(reg) out_q.as_ptr().add(4) => _,
                    po = inout(reg) out.as_mut_ptr() => _,
                    t = out(reg) _,
                    s = out(reg) _,
                    m = out(reg) _,
                    lo = out(reg) _,
                    hi = out(reg) _,
                )
            };
        }
        // With ReLU the floor is the zero point (a valid one is ≥ −128, so the
        // int8 saturation already gave the floor −128 otherwise).
        if relu {
            run!("cmp {x}, {t}\nit lt\nmovlt {x}, {t}\n");
        } else {
            run!("");
        }
    }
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
pub(super) fn dot_tail(patch: &[i16], words: &[u32], w: &[i8], from: usize) -> i32 {
    let k4 = w.len() & !3;
    let groups = words.get(from / 2..k4 / 2).unwrap_or(&[]);
    let acc = groups
        .chunks_exact(2)
        .zip(w.get(from.min(k4)..k4).unwrap_or_default().chunks_exact(4))
        .fold(0i32, |acc, (ab, x)| mac4(ab[0], ab[1], word(x), acc));
    patch.iter().zip(w).skip(k4.max(from)).fold(acc, |acc, (&a, &b)| acc.wrapping_add(a as i32 * b as i32))
}
