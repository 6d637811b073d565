use crate::format::{Layer, LayerParams};
use crate::kernels::requant_channel;

/// Reference 1x1 convolution (stride 1), optional fused ReLU. (Slices are read with
/// `get`, an element out of range as 0: the parser proved the shapes, and the core has
/// no panic path.)
pub fn conv2d_1x1_s8(layer: &Layer, p: &LayerParams<'_>, input: &[i8], output: &mut [i8]) {
    let at = |s: &[i8], i: usize| s.get(i).map_or(0, |&v| v as i32);
    for px in 0..layer.out_h * layer.out_w {
        for oc in 0..layer.spec.out_c {
            let mut acc = p.bias.get(oc);
            for ic in 0..layer.spec.in_c {
                let x = at(input, px * layer.spec.in_c + ic);
                acc += (x - layer.in_zp) * at(p.weights, oc * layer.spec.in_c + ic);
            }
            if let Some(o) = output.get_mut(px * layer.spec.out_c + oc) {
                *o = requant_channel(layer, p, oc, acc);
            }
        }
    }
}
