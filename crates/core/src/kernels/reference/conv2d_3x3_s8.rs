use crate::format::{Layer, LayerParams};
use crate::kernels::requant_channel;

/// Reference 3x3 convolution, pad 1, stride 1 or 2, optional fused ReLU.
/// With `layer.upsample` the input is read as if nearest-upsampled x2
/// (input pixel `(y/2, x/2)` for virtual pixel `(y, x)`).
pub fn conv2d_3x3_s8(layer: &Layer, p: &LayerParams<'_>, input: &[i8], output: &mut [i8]) {
    let up = if layer.upsample { 2 } else { 1 };
    let (vh, vw) = (layer.in_h * up, layer.in_w * up);
    for oy in 0..layer.out_h {
        for ox in 0..layer.out_w {
            for oc in 0..layer.out_c {
                let mut acc = p.bias.get(oc);
                for ky in 0..3 {
                    for kx in 0..3 {
                        let iy = (oy * layer.stride + ky) as isize - 1;
                        let ix = (ox * layer.stride + kx) as isize - 1;
                        if iy < 0 || ix < 0 || iy >= vh as isize || ix >= vw as isize {
                            continue; // padding is real zero: (x - zp) = 0
                        }
                        let (sy, sx) = (iy as usize / up, ix as usize / up);
                        for ic in 0..layer.in_c {
                            let x = input[(sy * layer.in_w + sx) * layer.in_c + ic] as i32;
                            let w = p.weights[((oc * 3 + ky) * 3 + kx) * layer.in_c + ic] as i32;
                            acc += (x - layer.in_zp) * w;
                        }
                    }
                }
                output[(oy * layer.out_w + ox) * layer.out_c + oc] = requant_channel(layer, p, oc, acc);
            }
        }
    }
}
