//! The Cortex-M7 (DSP extension) arrangement of a pixel's work: the dot products of up
//! to [`ACC_CHUNK`] output channels into a small accumulator array, then one
//! requantization run over them, both in the assembly of `dsp.rs`; and the first
//! layer (one input channel), whose nine taps go straight into registers.

use super::dsp;
use crate::format::{Layer, LayerParams};

/// Output channels per accumulator array (a stack array of 128 bytes).
const ACC_CHUNK: usize = 32;

/// Every output channel of one pixel: `dots(ws, acc)` fills `acc` with the dot products
/// of the pixel with the weight rows `ws` (`kc` each) of `acc.len()` channels; each
/// chunk of channels is then requantized into `out`.
#[inline(always)]
pub(super) fn channels<'a>(
    layer: &Layer,
    p: &LayerParams<'a>,
    out: &mut [i8],
    kc: usize,
    mut dots: impl FnMut(&[i8], &mut [i32]),
) {
    let mut acc = [0i32; ACC_CHUNK];
    let chunks = out.chunks_mut(ACC_CHUNK).zip(p.weights.chunks((ACC_CHUNK * kc).max(1)));
    for (c0, (outs, ws)) in (0..).step_by(ACC_CHUNK).zip(chunks) {
        let Some(acc) = acc.get_mut(..outs.len()) else { return };
        dots(ws, acc);
        let params = |b: &'a [u8], size: usize| b.get(c0 * size..).unwrap_or(&[]);
        dsp::requant(
            acc,
            outs,
            params(p.bias.bytes(), 4),
            params(p.multiplier.bytes(), 4),
            params(p.shift.bytes(), 4),
            params(p.out_q_bytes(), 8),
            layer.spec.relu,
        );
    }
}

/// The dot products of one pixel's patch (SMLAD order, `words` as u32) with the weight
/// rows `ws` (`kc` each) of `acc.len()` channels: blocks of four channels in the
/// assembly loop over `kc & !7` elements, the rest of `kc` and of the channels in Rust.
#[inline(always)]
pub(super) fn dots(patch: &[i16], words: &[u32], ws: &[i8], kc: usize, acc: &mut [i32]) {
    let full = acc.len() & !3;
    let (blocks, rest) = acc.split_at_mut(full);
    dsp::dot_blocks(words, ws, kc, blocks);
    if !kc.is_multiple_of(8) {
        for (a, row) in blocks.iter_mut().zip(ws.chunks_exact(kc.max(1))) {
            *a = a.wrapping_add(dsp::dot_tail(patch, words, row, kc & !7));
        }
    }
    for (a, w) in rest.iter_mut().zip(ws.get(full * kc..).unwrap_or(&[]).chunks_exact(kc.max(1))) {
        *a = dsp::dot1(patch, words, w);
    }
}

/// Output pixels `first_col..` of one row of a 3x3 layer over a single input channel
/// (the first layer), as many as `out` holds: per pixel, the nine taps `x − zp` (zero in
/// the padding) are packed into SMLAD-order words in registers (no im2col patch in
/// memory), then nine-tap dots and one requantization run.
pub(super) fn first_layer_row(
    layer: &Layer,
    p: &LayerParams<'_>,
    rows: [Option<&[i8]>; 3],
    first_col: usize,
    out: &mut [i8],
) {
    let shift = layer.spec.upsample as usize;
    let vw = layer.in_w << shift;
    let zp = layer.in_zp as i16;
    let tap = |row: Option<&[i8]>, ix: usize| match row.filter(|_| ix < vw).and_then(|r| r.get(ix >> shift)) {
        Some(&v) => v as i16 - zp,
        None => 0,
    };
    let pack = |lo: i16, hi: i16| lo as u16 as u32 | (hi as u16 as u32) << 16;
    let cols = layer.out_w.saturating_sub(first_col);
    for (ox, o) in out.chunks_exact_mut(layer.spec.out_c.max(1)).take(cols).enumerate() {
        // wrapping: −1 at the left edge becomes usize::MAX, which `tap` reads as padding.
        let ix = ((first_col + ox) * layer.spec.stride).wrapping_sub(1);
        let v: [i16; 9] = if shift == 0 && ix.checked_add(3).is_some_and(|end| end <= layer.in_w) {
            // Inside the image: each kernel row is three consecutive input bytes.
            let run = |row: Option<&[i8]>| match row.and_then(|r| r.get(ix..ix + 3)) {
                Some(&[a, b, c]) => [a as i16 - zp, b as i16 - zp, c as i16 - zp],
                _ => [0; 3],
            };
            let (r0, r1, r2) = (run(rows[0]), run(rows[1]), run(rows[2]));
            [r0[0], r0[1], r0[2], r1[0], r1[1], r1[2], r2[0], r2[1], r2[2]]
        } else {
            core::array::from_fn(|t| tap(rows[t / 3], ix.wrapping_add(t % 3)))
        };
        let words = [pack(v[0], v[2]), pack(v[1], v[3]), pack(v[4], v[6]), pack(v[5], v[7])];
        channels(layer, p, o, 9, |ws, acc| {
            for (a, w) in acc.iter_mut().zip(ws.chunks_exact(9)) {
                *a = <&[i8; 9]>::try_from(w).map_or(0, |w| dsp::dot9(&words, v[8], w));
            }
        });
    }
}
