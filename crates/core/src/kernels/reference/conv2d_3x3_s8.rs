use crate::format::{Layer, LayerParams};
use crate::kernels::requant_channel;

/// Reference 3x3 convolution, stride 1 or 2, dilation `d` (taps `d` pixels apart,
/// padding `d`), optional fused ReLU. With `upsample` the input is read as if
/// nearest-upsampled x2 (input pixel `(y/2, x/2)` for virtual pixel `(y, x)`). (Slices
/// are read with `get`, an element out of range as 0: the parser proved the shapes, and
/// the core has no panic path. A file's bias may be any i32: the sum wraps, as the
/// optimised kernels' does.)
pub fn conv2d_3x3_s8(layer: &Layer, p: &LayerParams<'_>, input: &[i8], output: &mut [i8]) {
    let at = |s: &[i8], i: usize| s.get(i).map_or(0, |&v| v as i32);
    let spec = &layer.spec;
    let d = spec.dilation as isize;
    let up = if spec.upsample { 2 } else { 1 };
    let (vh, vw) = (layer.in_h * up, layer.in_w * up);
    for oy in 0..layer.out_h {
        for ox in 0..layer.out_w {
            for oc in 0..spec.out_c {
                let mut acc = p.bias.get(oc);
                for ky in 0..3isize {
                    for kx in 0..3isize {
                        let iy = (oy * spec.stride) as isize + (ky - 1) * d;
                        let ix = (ox * spec.stride) as isize + (kx - 1) * d;
                        if iy < 0 || ix < 0 || iy >= vh as isize || ix >= vw as isize {
                            continue; // padding is real zero: (x - zp) = 0
                        }
                        let (sy, sx) = (iy as usize / up, ix as usize / up);
                        for ic in 0..spec.in_c {
                            let x = at(input, (sy * layer.in_w + sx) * spec.in_c + ic);
                            let w =
                                at(p.weights, ((oc * 3 + ky as usize) * 3 + kx as usize) * spec.in_c + ic);
                            acc = acc.wrapping_add((x - layer.in_zp) * w);
                        }
                    }
                }
                if let Some(o) = output.get_mut((oy * layer.out_w + ox) * spec.out_c + oc) {
                    *o = requant_channel(layer, p, oc, acc);
                }
            }
        }
    }
}
