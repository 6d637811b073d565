use crate::format::{Layer, LayerParams};
use crate::kernels::requant_channel;

/// Reference 1x1 convolution (stride 1), optional fused ReLU. With a context input, the
/// pixel's input vector is its `main_c` channels of `input` followed by the context
/// pixel `(y >> shift, x >> shift)` of `context` (the whole context tensor). (Slices are
/// read with `get`, an element out of range as 0: the parser proved the shapes, and the
/// core has no panic path. A file's bias may be any i32: the sum wraps, as the optimised
/// kernels' does.)
pub fn conv2d_1x1_s8(layer: &Layer, p: &LayerParams<'_>, input: &[i8], context: &[i8], output: &mut [i8]) {
    let at = |s: &[i8], i: usize| s.get(i).map_or(0, |&v| v as i32);
    let spec = &layer.spec;
    let main_c = spec.main_c();
    let (shift, ctx_c) = spec.context.map_or((0, 0), |c| (c.shift(), c.channels()));
    let ctx_w = spec.context.map_or(0, |c| c.coarse(layer.in_w));
    for px in 0..layer.out_h * layer.out_w {
        let (y, x) = (px / layer.out_w.max(1), px % layer.out_w.max(1));
        let ctx_px = (y >> shift) * ctx_w + (x >> shift);
        for oc in 0..spec.out_c {
            let mut acc = p.bias.get(oc);
            for ic in 0..spec.in_c {
                let q = if ic < main_c {
                    at(input, px * main_c + ic)
                } else {
                    at(context, ctx_px * ctx_c + ic - main_c)
                };
                acc = acc.wrapping_add((q - layer.in_zp) * at(p.weights, oc * spec.in_c + ic));
            }
            if let Some(o) = output.get_mut(px * spec.out_c + oc) {
                *o = requant_channel(layer, p, oc, acc);
            }
        }
    }
}
