use crate::format::{Layer, LayerParams};
use crate::kernels::requant_channel;

/// Reference 1x1 convolution (stride 1), optional fused ReLU.
pub fn conv2d_1x1_s8(layer: &Layer, p: &LayerParams<'_>, input: &[i8], output: &mut [i8]) {
    for px in 0..layer.out_h * layer.out_w {
        for oc in 0..layer.spec.out_c {
            let mut acc = p.bias.get(oc);
            for ic in 0..layer.spec.in_c {
                let x = input[px * layer.spec.in_c + ic] as i32;
                acc += (x - layer.in_zp) * p.weights[oc * layer.spec.in_c + ic] as i32;
            }
            output[px * layer.spec.out_c + oc] = requant_channel(layer, p, oc, acc);
        }
    }
}
