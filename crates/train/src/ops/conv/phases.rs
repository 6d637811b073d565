//! Dilated 3x3 stride-1 convolutions through the undilated Winograd kernels.
//!
//! With dilation `d` and padding `d`, output pixel `(py + d·i, px + d·j)` (`py, px < d`)
//! reads only the input pixels of its own phase — rows `≡ py`, columns `≡ px` (mod `d`) —
//! at `(i − 1 + ky, j − 1 + kx)` of that phase's `⌈H/d⌉ × ⌈W/d⌉` sub-image (zero past the
//! image's edge). So the `d²` sub-images of an image, tiled `d × d` into one image with a
//! zero line between neighbours (read as padding by the pixels on both sides of it), make
//! an undilated convolution with padding 1 whose outputs are the dilated one's, plus the
//! lines between the sub-images, which are dropped. The gradients follow: the output
//! gradient is stacked the same way (zero on those lines and past the image's edge), the
//! input gradient unstacked.
//! That costs one copy of the input and one of the output per image, and lets Winograd's
//! F(2×2, 3×3) compute the dilated layers of the long-lines network (`d321`) as it does
//! the undilated ones.

use super::{ConvShape, Scratch, winograd};

/// The stacking of one image's phases: phase `(py, px)`'s sub-image at row
/// `py·(hs + 1)` and column `px·(ws + 1)` of a plane about the image's size (wide rows
/// keep Winograd's transforms, which run along rows of tiles, vectorized).
struct Stack {
    d: usize,
    /// Sub-image rows and columns: `⌈H/d⌉`, `⌈W/d⌉`.
    hs: usize,
    ws: usize,
}

impl Stack {
    fn new(s: &ConvShape) -> Stack {
        let d = s.dilation;
        Stack { d, hs: s.h.div_ceil(d), ws: s.w.div_ceil(d) }
    }

    /// Rows and columns of a stacked plane: `d` sub-images and the `d − 1` zero lines
    /// between them each way.
    fn size(&self) -> (usize, usize) {
        (self.d * (self.hs + 1) - 1, self.d * (self.ws + 1) - 1)
    }

    /// The undilated convolution of one stacked image.
    fn shape(&self, s: &ConvShape) -> ConvShape {
        let (h, w) = self.size();
        ConvShape { batch: 1, h, w, dilation: 1, pad: 1, ..*s }
    }

    /// Calls `f(pixel index, stacked index)` for every pixel of an `H × W` plane.
    fn each(&self, s: &ConvShape, mut f: impl FnMut(usize, usize)) {
        let cols = self.size().1;
        for y in 0..s.h {
            let row = ((y % self.d) * (self.hs + 1) + y / self.d) * cols;
            for px in 0..self.d {
                let start = row + px * (self.ws + 1);
                for (j, x) in (px..s.w).step_by(self.d).enumerate() {
                    f(y * s.w + x, start + j);
                }
            }
        }
    }

    /// `planes` (`[C][H][W]`) stacked: `[C][rows][columns]`, zero between the sub-images
    /// and past the image's edge.
    fn stack(&self, s: &ConvShape, planes: &[f32]) -> Vec<f32> {
        let (plane, (h, w)) = (s.h * s.w, self.size());
        let mut out = vec![0.0; planes.len() / plane * h * w];
        for (src, dst) in planes.chunks_exact(plane).zip(out.chunks_exact_mut(h * w)) {
            self.each(s, |i, o| dst[o] = src[i]);
        }
        out
    }

    /// The inverse of [`Stack::stack`] into `planes`, dropping the lines between the
    /// sub-images and what lies past the image's edge.
    fn unstack(&self, s: &ConvShape, stacked: &[f32], planes: &mut [f32]) {
        let (plane, (h, w)) = (s.h * s.w, self.size());
        for (dst, src) in planes.chunks_exact_mut(plane).zip(stacked.chunks_exact(h * w)) {
            self.each(s, |i, o| dst[i] = src[o]);
        }
    }
}

/// Whether `s` is a dilated convolution these functions compute (3x3, stride 1, padding
/// equal to the dilation, which keeps the output the input's size).
pub(super) fn applies(s: &ConvShape) -> bool {
    s.k == 3 && s.stride == 1 && s.dilation > 1 && s.pad == s.dilation
}

/// [`winograd::forward`] of one image of a dilated convolution (`u`: the Winograd
/// kernels, which do not depend on the dilation).
pub(super) fn forward(s: &ConvShape, x: &[f32], u: &[f32], y: &mut [f32], buf: &mut Scratch) {
    let stack = Stack::new(s);
    let sub = stack.shape(s);
    let mut ys = vec![0.0; sub.cout * sub.pixels()];
    winograd::forward(&sub, &stack.stack(s, x), u, &mut ys, buf);
    stack.unstack(s, &ys, y);
}

/// [`winograd::input_grad`] of one image of a dilated convolution.
pub(super) fn input_grad(s: &ConvShape, u: &[f32], dy: &[f32], dx: &mut [f32], buf: &mut Scratch) {
    let stack = Stack::new(s);
    let sub = stack.shape(s);
    let mut dxs = vec![0.0; sub.image()];
    winograd::input_grad(&sub, u, &stack.stack(s, dy), &mut dxs, buf);
    stack.unstack(s, &dxs, dx);
}

/// [`winograd::weight_grad`] of one image of a dilated convolution.
pub(super) fn weight_grad(s: &ConvShape, x: &[f32], dy: &[f32], dw: &mut [f32], buf: &mut Scratch) {
    let stack = Stack::new(s);
    winograd::weight_grad(&stack.shape(s), &stack.stack(s, x), &stack.stack(s, dy), dw, buf);
}
