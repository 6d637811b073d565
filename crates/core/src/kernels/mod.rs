//! Int8 kernels. `reference/` holds plain, deliberately unoptimised versions that
//! define the arithmetic; `optimized/` holds versions that must agree with them bit
//! for bit (checked by the conformance tests on random shapes and values).
//!
//! Layouts: activations `[H, W, C]` int8, weights `[out_c][ky][kx][in_c]` int8.
//! Padding is with the input zero point, i.e. real zero, as in TFLite.
//!
//! [`run_layer`] is the one public entry: it checks the layer and parameters it is given
//! (their fields are public) before the kernels, which trust them, run.

pub(crate) mod optimized;
pub(crate) mod reference;

#[cfg(test)]
mod conformance;

use crate::error::EngineError;
use crate::format::{Layer, LayerKind, LayerParams, LayerSpec, shape_ok};
use crate::quant::requantize;

/// Which implementation the engine runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum KernelSet {
    /// Plain reference kernels (slow, the definition of the arithmetic).
    Reference,
    /// Optimised kernels (the default).
    #[default]
    Optimized,
}

/// The context input of a 1x1 layer for the pixels of one output row from `x0`: the
/// context row that row reads (`[ceil(in_w / 2^shift), channels]`; empty without one).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct ContextRow<'c> {
    /// The context row.
    pub data: &'c [i8],
    /// Column of the first output pixel.
    pub x0: usize,
}

/// Scratch elements (i16) the optimised kernel for `layer` needs: one im2col patch.
pub fn scratch_len(layer: &Layer) -> usize {
    scratch_len_of(&layer.spec)
}

/// [`scratch_len`] of a layer description (the writer plans with it before a model exists).
pub const fn scratch_len_of(spec: &LayerSpec) -> usize {
    spec.weights_per_channel()
}

/// Run one layer: `input` is `[in_h, in_w, main_c]`, `context` the whole context
/// tensor of a 1x1 with one (else empty), `output` is `[out_h, out_w, out_c]`, `scratch`
/// at least [`scratch_len`] for the optimised kernels. The engine runs parsed layers on
/// slices its plan sized; a layer or parameters the parser would refuse (fields changed
/// by hand, arrays of another layer) or a slice too small is refused here, once, rather
/// than computed wrong.
pub fn run_layer(
    set: KernelSet,
    layer: &Layer,
    params: &LayerParams<'_>,
    (input, context): (&[i8], &[i8]),
    output: &mut [i8],
    scratch: &mut [i16],
) -> Result<(), EngineError> {
    if !shape_ok(&layer.spec, (layer.in_h, layer.in_w), (layer.out_h, layer.out_w))
        || !(-128..=127).contains(&layer.in_zp)
        || !params.fits(layer)
    {
        return Err(EngineError::InvalidLayer);
    }
    let scratch_need = if set == KernelSet::Optimized { scratch_len(layer) } else { 0 };
    for (what, need, have) in [
        ("input", layer.input_bytes(), input.len()),
        ("context", layer.context_bytes(), context.len()),
        ("output", layer.output_bytes(), output.len()),
        ("scratch", scratch_need, scratch.len()),
    ] {
        if have < need {
            return Err(EngineError::LayerBuffer { what, need, have });
        }
    }
    match (set, layer.spec.kind) {
        (KernelSet::Reference, LayerKind::Conv3x3) => reference::conv2d_3x3_s8(layer, params, input, output),
        (KernelSet::Reference, LayerKind::Conv1x1) => {
            reference::conv2d_1x1_s8(layer, params, input, context, output)
        }
        (KernelSet::Optimized, LayerKind::Conv3x3) => {
            optimized::conv2d_3x3_s8(layer, params, input, output, scratch)
        }
        (KernelSet::Optimized, LayerKind::Conv1x1) => match layer.spec.context {
            None => optimized::conv2d_1x1_s8(layer, params, input, ContextRow::default(), output, scratch),
            // Row by row: each output row reads one context row.
            Some(ctx) => {
                let row_in = (layer.in_w * layer.spec.main_c()).max(1);
                let row_ctx = layer.context_row_bytes().max(1);
                let row_out = (layer.out_w * layer.spec.out_c).max(1);
                for (y, (src, out)) in
                    input.chunks_exact(row_in).zip(output.chunks_exact_mut(row_out)).enumerate()
                {
                    let at = (y >> ctx.shift()) * row_ctx;
                    let data = context.get(at..at + row_ctx).unwrap_or_default();
                    optimized::conv2d_1x1_s8(layer, params, src, ContextRow { data, x0: 0 }, out, scratch);
                }
            }
        },
    }
    Ok(())
}

/// The stored input rows that kernel rows `ky = 0, 1, 2` of output row `oy` read
/// (`None`: the zero padding). Row `oy` covers virtual rows `oy · stride + (ky − 1) · d`
/// at dilation `d`; with the fused upsample, virtual row `v` is stored row `v / 2`. A 1x1
/// layer reads row `oy` as its middle entry.
pub(crate) fn source_rows(layer: &Layer, oy: usize) -> [Option<usize>; 3] {
    let spec = &layer.spec;
    if spec.kind == LayerKind::Conv1x1 {
        return [None, Some(oy).filter(|&r| r < layer.in_h), None];
    }
    let shift = spec.upsample as usize;
    let vh = layer.in_h << shift;
    core::array::from_fn(|ky| {
        // wrapping: rows above the image become huge and fail the bound, as padding.
        let v = (oy * spec.stride + ky * spec.dilation).wrapping_sub(spec.dilation);
        (v < vh).then_some(v >> shift)
    })
}

/// Requantize the accumulator of output channel `c` (bias already added).
#[inline(always)]
pub(crate) fn requant_channel(layer: &Layer, p: &LayerParams<'_>, c: usize, acc: i32) -> i8 {
    let zp = p.out_zp(c);
    let act_min = if layer.spec.relu { zp.max(-128) } else { -128 };
    requantize(acc, p.multiplier.get(c), p.shift.get(c), zp, act_min)
}
