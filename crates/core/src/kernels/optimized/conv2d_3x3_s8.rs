#[cfg(all(feature = "dsp", target_arch = "arm"))]
use super::widen_natural;
use super::{channels_from_patch, widen_minus_zp};
use crate::format::{Layer, LayerParams};
use crate::kernels::source_rows;

/// Optimised 3x3 convolution, stride 1/2, any dilation (padding equal to it), fused ReLU
/// and fused nearest x2 upsampling of the input, over whole tensors. `scratch` holds at least `9 · in_c`
/// elements. Computed row by row with [`conv2d_3x3_s8_row`], the kernel the streamed
/// engine runs, so both executions share one arithmetic.
pub fn conv2d_3x3_s8(
    layer: &Layer,
    p: &LayerParams<'_>,
    input: &[i8],
    output: &mut [i8],
    scratch: &mut [i16],
) {
    let (in_row, out_row) = (layer.in_w * layer.spec.in_c, layer.out_w * layer.spec.out_c);
    for (oy, out) in output.chunks_exact_mut(out_row.max(1)).take(layer.out_h).enumerate() {
        let rows = source_rows(layer, oy).map(|r| r.and_then(|r| input.get(r * in_row..(r + 1) * in_row)));
        conv2d_3x3_s8_row(layer, p, rows, 0, out, scratch);
    }
}

/// Output pixels `first_col..` of one row of the 3x3 convolution, as many as `out`
/// holds (`out_c` bytes each). `rows[ky]` is the stored input row that kernel row `ky`
/// reads (see [`source_rows`]), `None` in the padding.
// Same code compiled per ISA level; the dispatcher the macro generates is the only
// `unsafe` here (calling a `target_feature` function after detecting the feature).
#[cfg_attr(feature = "std", allow(unsafe_code))]
#[cfg_attr(
    feature = "std",
    multiversion::multiversion(targets(
        "x86_64+avx512f+avx512bw+avx512vl+avx2+fma",
        "x86_64+avx2+fma",
        "x86_64+sse4.1"
    ))
)]
pub fn conv2d_3x3_s8_row<'a>(
    layer: &Layer,
    p: &LayerParams<'a>,
    rows: [Option<&[i8]>; 3],
    first_col: usize,
    out: &mut [i8],
    scratch: &mut [i16],
) {
    let c = layer.spec.in_c;
    let kc = 9 * c;
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if let Some(patch) = super::vnni_patch(layer, scratch, kc) {
        return each_pixel(layer, rows, first_col, out, patch, super::vnni::widen, |patch, o| {
            // SAFETY: `vnni_patch` checked the CPU features.
            unsafe { super::vnni::channels(layer, p, patch, o) }
        });
    }
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    if c == 1 && layer.spec.dilation == 1 {
        return super::cortex_m7::first_layer_row(layer, p, rows, first_col, out);
    }
    let Some(patch) = scratch.get_mut(..kc) else {
        debug_assert!(false, "the plan sizes the scratch patch for every layer");
        return;
    };
    let zp = layer.in_zp as i16;
    let channels = |patch: &mut [i16], o: &mut [i8]| channels_from_patch(layer, p, patch, o);
    // On the Cortex-M7, runs of whole taps are converted in the dot products' order only
    // when a tap's channels come in fours; otherwise every run stays in natural order (a
    // run of two taps can be a multiple of four when one tap is not) and the whole patch
    // is put in that order at once by `channels_from_patch`. Elsewhere every conversion
    // is in natural order, and one instantiation keeps the x86 code as fast as it was.
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    if !c.is_multiple_of(4) {
        return each_pixel(layer, rows, first_col, out, patch, |d, s| widen_natural(d, s, zp), channels);
    }
    each_pixel(layer, rows, first_col, out, patch, |d, s| widen_minus_zp(d, s, zp), channels);
}

/// For each output pixel from `first_col` (as many as `out` holds): fill its im2col
/// `patch` (`widen` converts an input run, padding stays zero) and compute its
/// channels with `channels`.
#[inline(always)]
fn each_pixel<T: Copy + Default>(
    layer: &Layer,
    rows: [Option<&[i8]>; 3],
    first_col: usize,
    out: &mut [i8],
    patch: &mut [T],
    widen: impl Fn(&mut [T], &[i8]),
    mut channels: impl FnMut(&mut [T], &mut [i8]),
) {
    let spec = &layer.spec;
    let (c, d) = (spec.in_c, spec.dilation);
    let shift = spec.upsample as usize;
    let vw = layer.in_w << shift;
    let cols = layer.out_w.saturating_sub(first_col);
    for (ox, o) in out.chunks_exact_mut(spec.out_c.max(1)).take(cols).enumerate() {
        let ox = first_col + ox;
        // Inside the image (no upsample, no dilation), a kernel row's three taps are one
        // contiguous run of the input row and of the patch: one conversion instead of three.
        let ix0 = (ox * spec.stride).wrapping_sub(1);
        if shift == 0 && d == 1 && ix0.saturating_add(3) <= layer.in_w {
            for (ky, row) in rows.iter().enumerate() {
                let Some(dst) = patch.get_mut(ky * 3 * c..(ky + 1) * 3 * c) else { return };
                match row.and_then(|r| r.get(ix0 * c..(ix0 + 3) * c)) {
                    Some(src) => widen(dst, src),
                    None => dst.fill(T::default()),
                }
            }
            channels(patch, o);
            continue;
        }
        // With the fused x2 upsample (stride 1), a kernel row's three virtual columns are
        // two stored pixels a, a + 1, as [a, a+1, a+1] (even ox) or [a, a, a+1] (odd ox):
        // convert the two once and copy the repeated one.
        let a = ox.wrapping_sub(1) >> 1;
        if shift == 1 && spec.stride == 1 && d == 1 && ox >= 1 && a + 2 <= layer.in_w {
            // (where the pair goes, where the copy of the middle column goes)
            let (conv, dup) = if ox.is_multiple_of(2) { (0, 2 * c) } else { (c, 0) };
            for (ky, row) in rows.iter().enumerate() {
                let Some(dst) = patch.get_mut(ky * 3 * c..(ky + 1) * 3 * c) else { return };
                match row.and_then(|r| r.get(a * c..(a + 2) * c)) {
                    Some(src) => {
                        if let Some(pair) = dst.get_mut(conv..conv + 2 * c) {
                            widen(pair, src);
                        }
                        // The middle column again, at the free end (dst is 3c long).
                        let (lo, hi) = dst.split_at_mut(c.min(dst.len()));
                        let (middle, last) = hi.split_at_mut(c.min(hi.len()));
                        let to = if dup == 0 { lo } else { last };
                        to.iter_mut().zip(&*middle).for_each(|(t, &f)| *t = f);
                    }
                    None => dst.fill(T::default()),
                }
            }
            channels(patch, o);
            continue;
        }
        for (ky, row) in rows.iter().enumerate() {
            for kx in 0..3 {
                let ix = (ox * spec.stride + kx * d).wrapping_sub(d);
                let Some(dst) = patch.get_mut((ky * 3 + kx) * c..(ky * 3 + kx + 1) * c) else { return };
                // wrapping_sub turns −d into a huge value, so one compare covers both edges
                // (and keeps the multiplication below from overflowing).
                let at = (ix < vw).then(|| (ix >> shift) * c);
                match at.zip(*row).and_then(|(at, r)| r.get(at..at + c)) {
                    Some(src) => widen(dst, src),
                    None => dst.fill(T::default()),
                }
            }
        }
        channels(patch, o);
    }
}
