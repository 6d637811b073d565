//! 2-D convolution and its two gradients on NCHW `f32` slices, as GEMMs, one image per
//! rayon task; `reference` holds the plain loops they are tested against.
//!
//! Per image, with `cols[K × P]` the im2col patch matrix (`K = C_in·k²` rows, `P = H_o·W_o`
//! output pixels) and the weights `W[C_out × K]`:
//! - forward: `y = W · cols`
//! - input gradient: `dcols = Wᵀ · dy`, scattered back into `dx` (col2im)
//! - weight gradient: `dW = Σ_images dy · colsᵀ`
//!
//! A convolution of four input channels or more skips the patch matrix: on the zero-padded
//! input (split into `s²` phases at stride `s`), the patch row of tap `(ky, kx)` is a padded
//! plane itself, shifted (module `shifted`), so each of the three products is `k²` GEMMs on
//! strided views. The patch matrix repeats every input `k²` times; copying it in and
//! scattering it back took a quarter of the training step. The wide 3x3 stride-1 layers of
//! the W=4 network, which hold most of its multiply-adds, go through Winograd's
//! F(2×2, 3×3) instead (module `winograd`): 2.25 times fewer multiply-adds; their dilated
//! counterparts in the long-lines network too, each image's phases stacked into one
//! undilated image (module `phases`).

use super::zeros;
use rayon::prelude::*;

mod phases;
mod shifted;
mod winograd;

/// The geometry of one convolution (groups 1, the same stride, dilation and padding on
/// both axes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvShape {
    /// Images in the batch.
    pub batch: usize,
    /// Input channels.
    pub cin: usize,
    /// Input height and width.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel size (square).
    pub k: usize,
    /// Stride (both axes).
    pub stride: usize,
    /// Spacing of the kernel taps (both axes; 1: adjacent).
    pub dilation: usize,
    /// Zero padding (each side, both axes).
    pub pad: usize,
}

impl ConvShape {
    /// Input pixels the kernel spans along an axis: `d·(k − 1) + 1`.
    fn span(&self) -> usize {
        self.dilation * (self.k - 1) + 1
    }
    /// Where tap `t` lies from the kernel's first tap, in input pixels.
    fn tap(&self, t: usize) -> usize {
        t * self.dilation
    }
    /// Output height.
    pub fn ho(&self) -> usize {
        (self.h + 2 * self.pad - self.span()) / self.stride + 1
    }
    /// Output width.
    pub fn wo(&self) -> usize {
        (self.w + 2 * self.pad - self.span()) / self.stride + 1
    }
    /// Rows of the patch matrix: `C_in · k²`.
    fn patch(&self) -> usize {
        self.cin * self.k * self.k
    }
    /// Output pixels per image.
    fn pixels(&self) -> usize {
        self.ho() * self.wo()
    }
    /// Input elements per image.
    fn image(&self) -> usize {
        self.cin * self.h * self.w
    }
    /// A 1x1 stride-1 convolution reads its input as the patch matrix.
    fn pointwise(&self) -> bool {
        self.k == 1 && self.stride == 1 && self.pad == 0
    }
    /// Whether the geometry is one these kernels compute (a kernel no larger than the
    /// padded input, non-zero sizes).
    pub fn valid(&self) -> bool {
        self.batch > 0
            && self.cin > 0
            && self.cout > 0
            && self.k > 0
            && self.stride > 0
            && self.dilation > 0
            && self.h + 2 * self.pad >= self.span()
            && self.w + 2 * self.pad >= self.span()
    }

    /// Output positions `o` (along an axis of `size` inputs and `out` outputs) that read
    /// input `o·stride + t·d − pad` inside `[0, size)` for kernel tap `t`: `[lo, hi)`.
    fn inside(&self, t: usize, size: usize, out: usize) -> (usize, usize) {
        let t = self.tap(t);
        let lo = self.pad.saturating_sub(t).div_ceil(self.stride);
        let hi = if size + self.pad > t { (size + self.pad - t - 1) / self.stride + 1 } else { 0 };
        (lo.min(out), hi.min(out).max(lo.min(out)))
    }
}

/// `dst(i, j) = dst[i·dst_rs + j·dst_cs]`, an `m×n` matrix, is set to (or, with
/// `accumulate`, increased by) `a · b`, where `a(i, l) = a[i·a_rs + l·a_cs]` and
/// `b(l, j) = b[l·b_rs + j·b_cs]`. Operands too small for their strides, or
/// destination strides that would write one element twice, panic (a bug of the caller).
fn matmul(
    (m, n, k): (usize, usize, usize),
    (dst, dst_rs, dst_cs, accumulate): (&mut [f32], usize, usize, bool),
    (a, a_rs, a_cs): (&[f32], usize, usize),
    (b, b_rs, b_cs): (&[f32], usize, usize),
) {
    if m == 0 || n == 0 || k == 0 {
        return; // callers never ask for an empty product
    }
    let last = |rs: usize, cs: usize, r: usize, c: usize| (r - 1) * rs + (c - 1) * cs;
    assert!(
        dst.len() > last(dst_rs, dst_cs, m, n)
            && a.len() > last(a_rs, a_cs, m, k)
            && b.len() > last(b_rs, b_cs, k, n),
        "matmul: operand too small"
    );
    // Distinct (i, j) write distinct elements: one stride steps over a whole line of the
    // other (a row-major or column-major layout, padded or not).
    assert!(
        (dst_cs >= 1 && dst_rs >= n * dst_cs) || (dst_rs >= 1 && dst_cs >= m * dst_rs),
        "matmul: destination strides overlap"
    );
    // SAFETY: every index the product reads or writes is within the slices (asserted above),
    // `dst` does not alias `a` or `b` (a `&mut` and two `&` slices), and its strides keep
    // its elements apart (asserted above).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            dst_cs as isize,
            dst_rs as isize,
            accumulate,
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// How a convolution is computed. Each equals [`reference`] bit for bit on small integer
/// values; [`method`] picks the one the training step uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Through an im2col patch matrix (a 1x1 stride-1 convolution reads its input as one).
    Patches,
    /// `k²` GEMMs on shifted views of the padded, phase-split input (module `shifted`).
    Views,
    /// Winograd's F(2×2, 3×3): 16 GEMMs over 2×2 output tiles (module `winograd`; a
    /// dilated convolution on its stacked phases, module `phases`).
    Winograd,
}

impl Method {
    /// Whether this method computes geometry `s`: views any but a 1x1 stride-1
    /// convolution, Winograd only 3x3 stride-1 ones, undilated or padded by their
    /// dilation.
    pub fn applies(self, s: &ConvShape) -> bool {
        match self {
            Method::Patches => true,
            Method::Views => !s.pointwise(),
            Method::Winograd => s.k == 3 && s.stride == 1 && (s.dilation == 1 || phases::applies(s)),
        }
    }
}

/// The method for `s`: with fewer than 4 input channels (the grayscale input layer) the
/// patch matrix's single `K = k²` GEMM (measured per layer with the `train_ops` example);
/// from 4 on the views, and Winograd where it applies to at least 64 channels in and out
/// (the W=4 network's stride-1 layers). With fewer, its transforms cost more than the
/// multiply-adds it saves (the W=1 layers and the 4-map head; the `train_ops` example).
pub fn method(s: &ConvShape) -> Method {
    if s.pointwise() || s.cin < 4 {
        Method::Patches
    } else if Method::Winograd.applies(s) && s.cin >= 64 && s.cout >= 64 {
        Method::Winograd
    } else {
        Method::Views
    }
}

/// A rayon task's working buffers, kept across its images.
type Scratch = (Vec<f32>, Vec<f32>, Vec<f32>);

/// Output rows per band: the band's patch matrix stays within about 256 KB (in cache).
fn band_rows(s: &ConvShape) -> usize {
    (65_536 / (s.patch() * s.wo()).max(1)).clamp(1, s.ho())
}

/// Output row bands `[r0, r1)` of one image.
fn bands(s: &ConvShape) -> impl Iterator<Item = (usize, usize)> {
    let (ho, step) = (s.ho(), band_rows(s));
    (0..ho).step_by(step).map(move |r0| (r0, (r0 + step).min(ho)))
}

/// The patch matrix of output rows `[r0, r1)`:
/// `cols[(c·k + ky)·k + kx][(oy − r0)·W_o + ox] = x[c][oy·s + ky·d − p][ox·s + kx·d − p]` (0 outside).
fn im2col(s: &ConvShape, x: &[f32], (r0, r1): (usize, usize), cols: &mut [f32]) {
    let (wo, k) = (s.wo(), s.k);
    for (row, out) in cols.chunks_exact_mut((r1 - r0) * wo).enumerate() {
        let (c, ky, kx) = (row / (k * k), row / k % k, row % k);
        let plane = &x[c * s.h * s.w..(c + 1) * s.h * s.w];
        let (y0, y1) = s.inside(ky, s.h, s.ho());
        let (x0, x1) = s.inside(kx, s.w, wo);
        let first = (x0 * s.stride + s.tap(kx)).saturating_sub(s.pad);
        for (oy, o) in (r0..r1).zip(out.chunks_exact_mut(wo)) {
            if oy < y0 || oy >= y1 || x0 == x1 {
                o.fill(0.0);
                continue;
            }
            let line = &plane[(oy * s.stride + s.tap(ky) - s.pad) * s.w..][..s.w];
            o[..x0].fill(0.0);
            o[x1..].fill(0.0);
            if s.stride == 1 {
                o[x0..x1].copy_from_slice(&line[first..first + (x1 - x0)]);
            } else {
                for (d, v) in o[x0..x1].iter_mut().zip(line[first..].iter().step_by(s.stride)) {
                    *d = *v;
                }
            }
        }
    }
}

/// The adjoint of [`im2col`]: adds each patch entry of rows `[r0, r1)` back onto the
/// input pixel it came from.
fn col2im(s: &ConvShape, cols: &[f32], (r0, r1): (usize, usize), dx: &mut [f32]) {
    let (wo, k) = (s.wo(), s.k);
    for (row, col) in cols.chunks_exact((r1 - r0) * wo).enumerate() {
        let (c, ky, kx) = (row / (k * k), row / k % k, row % k);
        let plane = &mut dx[c * s.h * s.w..(c + 1) * s.h * s.w];
        let (y0, y1) = s.inside(ky, s.h, s.ho());
        let (x0, x1) = s.inside(kx, s.w, wo);
        let first = (x0 * s.stride + s.tap(kx)).saturating_sub(s.pad);
        for (oy, src) in (r0..r1).zip(col.chunks_exact(wo)) {
            if oy < y0 || oy >= y1 || x0 == x1 {
                continue;
            }
            let line = &mut plane[(oy * s.stride + s.tap(ky) - s.pad) * s.w..][..s.w];
            let src = &src[x0..x1];
            if s.stride == 1 {
                line[first..first + src.len()].iter_mut().zip(src).for_each(|(d, v)| *d += *v);
            } else {
                line[first..].iter_mut().step_by(s.stride).zip(src).for_each(|(d, v)| *d += *v);
            }
        }
    }
}

/// `y[B, C_out, H_o, W_o] = conv(x[B, C_in, H, W], w[C_out, C_in, k, k])`.
pub fn forward(s: &ConvShape, x: &[f32], w: &[f32]) -> Vec<f32> {
    forward_by(method(s), s, x, w)
}

/// `dx[B, C_in, H, W]` from the output gradient `dy[B, C_out, H_o, W_o]`.
pub fn input_grad(s: &ConvShape, w: &[f32], dy: &[f32]) -> Vec<f32> {
    input_grad_by(method(s), s, w, dy)
}

/// `dw[C_out, C_in, k, k]` from the input `x` and the output gradient `dy`, summed over
/// the batch in image order (each image's part is computed apart, so the sum does not
/// depend on how the threads shared the work: a run is reproducible).
pub fn weight_grad(s: &ConvShape, x: &[f32], dy: &[f32]) -> Vec<f32> {
    weight_grad_by(method(s), s, x, dy)
}

/// The Winograd transforms of the weights when `m` needs them (once per call).
fn winograd_kernels(m: Method, s: &ConvShape, w: &[f32]) -> Vec<f32> {
    assert!(m.applies(s), "{m:?} does not compute {s:?}");
    if m == Method::Winograd { winograd::kernels(s, w) } else { Vec::new() }
}

/// [`forward`] by method `m` (which must apply to `s`).
pub fn forward_by(m: Method, s: &ConvShape, x: &[f32], w: &[f32]) -> Vec<f32> {
    let (kk, p, wo) = (s.patch(), s.pixels(), s.wo());
    let u = winograd_kernels(m, s, w);
    let mut y = zeros(s.batch * s.cout * p);
    y.par_chunks_mut(s.cout * p).zip(x.par_chunks(s.image())).for_each_init(
        Scratch::default,
        |buf, (y, x)| match m {
            Method::Winograd if s.dilation > 1 => phases::forward(s, x, &u, y, buf),
            Method::Winograd => winograd::forward(s, x, &u, y, buf),
            Method::Views => shifted::forward(s, x, w, y, buf),
            Method::Patches if s.pointwise() => {
                matmul((s.cout, p, kk), (y, p, 1, false), (w, kk, 1), (x, p, 1))
            }
            Method::Patches => {
                let buf = &mut buf.0;
                for (r0, r1) in bands(s) {
                    let n = (r1 - r0) * wo;
                    buf.resize(kk * n, 0.0);
                    im2col(s, x, (r0, r1), buf);
                    matmul((s.cout, n, kk), (&mut y[r0 * wo..], p, 1, false), (w, kk, 1), (buf, n, 1));
                }
            }
        },
    );
    y
}

/// [`input_grad`] by method `m` (which must apply to `s`).
pub fn input_grad_by(m: Method, s: &ConvShape, w: &[f32], dy: &[f32]) -> Vec<f32> {
    let (kk, p, wo) = (s.patch(), s.pixels(), s.wo());
    let u = winograd_kernels(m, s, w);
    let mut dx = zeros(s.batch * s.image());
    dx.par_chunks_mut(s.image()).zip(dy.par_chunks(s.cout * p)).for_each_init(
        Scratch::default,
        |buf, (dx, dy)| match m {
            Method::Winograd if s.dilation > 1 => phases::input_grad(s, &u, dy, dx, buf),
            Method::Winograd => winograd::input_grad(s, &u, dy, dx, buf),
            Method::Views => shifted::input_grad(s, w, dy, dx, buf),
            Method::Patches if s.pointwise() => {
                matmul((kk, p, s.cout), (dx, p, 1, false), (w, 1, kk), (dy, p, 1))
            }
            Method::Patches => {
                let buf = &mut buf.0;
                for (r0, r1) in bands(s) {
                    let n = (r1 - r0) * wo;
                    buf.resize(kk * n, 0.0);
                    matmul((kk, n, s.cout), (buf, n, 1, false), (w, 1, kk), (&dy[r0 * wo..], p, 1));
                    col2im(s, buf, (r0, r1), dx);
                }
            }
        },
    );
    dx
}

/// [`weight_grad`] by method `m` (which must apply to `s`).
pub fn weight_grad_by(m: Method, s: &ConvShape, x: &[f32], dy: &[f32]) -> Vec<f32> {
    assert!(m.applies(s), "{m:?} does not compute {s:?}");
    let (kk, p, wo) = (s.patch(), s.pixels(), s.wo());
    let mut parts = zeros(s.batch * s.cout * kk);
    parts
        .par_chunks_mut(s.cout * kk)
        .zip(x.par_chunks(s.image()).zip(dy.par_chunks(s.cout * p)))
        .for_each_init(Scratch::default, |buf, (dw, (x, dy))| match m {
            Method::Winograd if s.dilation > 1 => phases::weight_grad(s, x, dy, dw, buf),
            Method::Winograd => winograd::weight_grad(s, x, dy, dw, buf),
            Method::Views => shifted::weight_grad(s, x, dy, dw, buf),
            Method::Patches if s.pointwise() => {
                matmul((s.cout, kk, p), (dw, kk, 1, false), (dy, p, 1), (x, 1, p))
            }
            Method::Patches => {
                let buf = &mut buf.0;
                for (i, (r0, r1)) in bands(s).enumerate() {
                    let n = (r1 - r0) * wo;
                    buf.resize(kk * n, 0.0);
                    im2col(s, x, (r0, r1), buf);
                    matmul((s.cout, kk, n), (dw, kk, 1, i > 0), (&dy[r0 * wo..], p, 1), (buf, 1, n));
                }
            }
        });
    let mut chunks = parts.chunks_exact(s.cout * kk);
    let mut dw = chunks.next().map(<[f32]>::to_vec).unwrap_or_default();
    for part in chunks {
        dw.iter_mut().zip(part).for_each(|(a, b)| *a += b);
    }
    dw
}

/// The definitions, as plain loops.
pub mod reference {
    use super::ConvShape;

    /// Input index read by output `o` at tap `t`, if inside.
    fn at(s: &ConvShape, o: usize, t: usize, size: usize) -> Option<usize> {
        (o * s.stride + t * s.dilation).checked_sub(s.pad).filter(|&i| i < size)
    }

    /// Calls `f(x index, weight index, y index)` for every multiply of the convolution.
    fn each_tap(s: &ConvShape, mut f: impl FnMut(usize, usize, usize)) {
        let (ho, wo, k) = (s.ho(), s.wo(), s.k);
        for b in 0..s.batch {
            for co in 0..s.cout {
                for ci in 0..s.cin {
                    for ky in 0..k {
                        for kx in 0..k {
                            for oy in 0..ho {
                                let Some(iy) = at(s, oy, ky, s.h) else { continue };
                                for ox in 0..wo {
                                    let Some(ix) = at(s, ox, kx, s.w) else { continue };
                                    let xi = ((b * s.cin + ci) * s.h + iy) * s.w + ix;
                                    let wi = ((co * s.cin + ci) * k + ky) * k + kx;
                                    let yi = ((b * s.cout + co) * ho + oy) * wo + ox;
                                    f(xi, wi, yi);
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// Forward convolution.
    pub fn forward(s: &ConvShape, x: &[f32], w: &[f32]) -> Vec<f32> {
        let mut y = vec![0.0; s.batch * s.cout * s.ho() * s.wo()];
        each_tap(s, |xi, wi, yi| y[yi] += x[xi] * w[wi]);
        y
    }

    /// Input gradient.
    pub fn input_grad(s: &ConvShape, w: &[f32], dy: &[f32]) -> Vec<f32> {
        let mut dx = vec![0.0; s.batch * s.cin * s.h * s.w];
        each_tap(s, |xi, wi, yi| dx[xi] += dy[yi] * w[wi]);
        dx
    }

    /// Weight gradient.
    pub fn weight_grad(s: &ConvShape, x: &[f32], dy: &[f32]) -> Vec<f32> {
        let mut dw = vec![0.0; s.cout * s.cin * s.k * s.k];
        each_tap(s, |xi, wi, yi| dw[wi] += dy[yi] * x[xi]);
        dw
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Small integers: every product and partial sum is exact in f32, so any summation
    /// order gives the same bits and the kernels must equal the reference exactly.
    fn ints(n: usize, seed: u64) -> Vec<f32> {
        let mut z = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                z ^= z << 13;
                z ^= z >> 7;
                z ^= z << 17;
                (z % 9) as f32 - 4.0
            })
            .collect()
    }

    fn shapes() -> impl Strategy<Value = ConvShape> {
        (
            1usize..4,
            1usize..6,
            1usize..12,
            1usize..12,
            1usize..7,
            prop_oneof![Just(1usize), Just(3), Just(5)],
            1usize..4,
            prop_oneof![2 => Just(1usize), 1 => 2usize..5],
            0usize..6,
        )
            .prop_map(|(batch, cin, h, w, cout, k, stride, dilation, pad)| ConvShape {
                batch,
                cin,
                h,
                w,
                cout,
                k,
                stride,
                dilation,
                pad,
            })
            .prop_filter("valid", |s| s.valid())
    }

    proptest! {
        #[test]
        fn kernels_equal_the_reference_bit_for_bit(s in shapes(), seed in any::<u64>()) {
            let x = ints(s.batch * s.image(), seed);
            let w = ints(s.cout * s.patch(), seed ^ 1);
            let dy = ints(s.batch * s.cout * s.pixels(), seed ^ 2);
            for m in [Method::Patches, Method::Views, Method::Winograd].into_iter().filter(|m| m.applies(&s)) {
                prop_assert_eq!(forward_by(m, &s, &x, &w), reference::forward(&s, &x, &w), "{:?}", m);
                prop_assert_eq!(input_grad_by(m, &s, &w, &dy), reference::input_grad(&s, &w, &dy), "{:?}", m);
                prop_assert_eq!(weight_grad_by(m, &s, &x, &dy), reference::weight_grad(&s, &x, &dy), "{:?}", m);
            }
        }

        /// Winograd's geometries at more channels and sizes (odd sizes leave partial
        /// tiles; padding 0 to 2).
        #[test]
        fn winograd_equals_the_reference_bit_for_bit(
            batch in 1usize..3, cin in 1usize..20, cout in 1usize..20, h in 1usize..14, w in 1usize..14,
            pad in 0usize..3, seed in any::<u64>(),
        ) {
            let s = ConvShape { batch, cin, h, w, cout, k: 3, stride: 1, dilation: 1, pad };
            prop_assume!(s.valid());
            let x = ints(s.batch * s.image(), seed);
            let wt = ints(s.cout * s.patch(), seed ^ 1);
            let dy = ints(s.batch * s.cout * s.pixels(), seed ^ 2);
            let m = Method::Winograd;
            prop_assert_eq!(forward_by(m, &s, &x, &wt), reference::forward(&s, &x, &wt));
            prop_assert_eq!(input_grad_by(m, &s, &wt, &dy), reference::input_grad(&s, &wt, &dy));
            prop_assert_eq!(weight_grad_by(m, &s, &x, &dy), reference::weight_grad(&s, &x, &dy));
        }
    }

    proptest! {
        /// Dilated geometries through the stacked phases: dilations 2 to 5, sizes that
        /// are and are not multiples of the dilation (sub-images of unequal sizes).
        #[test]
        fn dilated_winograd_equals_the_reference_bit_for_bit(
            batch in 1usize..3, cin in 1usize..12, cout in 1usize..12, h in 1usize..20, w in 1usize..20,
            dilation in 2usize..6, seed in any::<u64>(),
        ) {
            let s = ConvShape { batch, cin, h, w, cout, k: 3, stride: 1, dilation, pad: dilation };
            let x = ints(s.batch * s.image(), seed);
            let wt = ints(s.cout * s.patch(), seed ^ 1);
            let dy = ints(s.batch * s.cout * s.pixels(), seed ^ 2);
            let m = Method::Winograd;
            prop_assert!(m.applies(&s));
            prop_assert_eq!(forward_by(m, &s, &x, &wt), reference::forward(&s, &x, &wt));
            prop_assert_eq!(input_grad_by(m, &s, &wt, &dy), reference::input_grad(&s, &wt, &dy));
            prop_assert_eq!(weight_grad_by(m, &s, &x, &dy), reference::weight_grad(&s, &x, &dy));
        }
    }

    #[test]
    fn each_layer_of_the_network_takes_its_method() {
        let s = |cin, stride, k, dilation| ConvShape {
            batch: 1,
            cin,
            h: 64,
            w: 64,
            cout: 32,
            k,
            stride,
            dilation,
            pad: dilation * (k / 2),
        };
        assert_eq!(method(&s(1, 2, 3, 1)), Method::Patches);
        assert_eq!(method(&s(8, 2, 3, 1)), Method::Views);
        assert_eq!(method(&s(16, 1, 3, 1)), Method::Views);
        let wide = ConvShape { cout: 128, ..s(128, 1, 3, 1) };
        assert_eq!(method(&wide), Method::Winograd);
        assert_eq!(method(&ConvShape { cout: 4, ..wide }), Method::Views);
        assert_eq!(method(&s(32, 1, 3, 2)), Method::Views);
        // The W=4 long-lines network's dilated layers (padding = dilation), not a 3x3
        // whose padding differs from its dilation.
        assert_eq!(method(&ConvShape { cout: 128, ..s(128, 1, 3, 3) }), Method::Winograd);
        assert_eq!(method(&ConvShape { cout: 128, pad: 1, ..s(128, 1, 3, 3) }), Method::Views);
        assert_eq!(method(&s(32, 1, 1, 1)), Method::Patches);
    }

    /// On random real values Winograd rounds differently from the direct sum, but stays
    /// within a few units of the last place of the values' scale.
    #[test]
    fn winograd_is_close_on_real_values() {
        let s = ConvShape { batch: 2, cin: 32, h: 16, w: 16, cout: 32, k: 3, stride: 1, dilation: 1, pad: 1 };
        let real = |n: usize, seed: u64| {
            ints(n, seed)
                .iter()
                .zip(ints(n, seed ^ 9))
                .map(|(a, b)| a * 0.37 + b * 0.011)
                .collect::<Vec<f32>>()
        };
        let (x, w, dy) = (
            real(s.batch * s.image(), 1),
            real(s.cout * s.patch(), 2),
            real(s.batch * s.cout * s.pixels(), 3),
        );
        let close = |a: Vec<f32>, b: Vec<f32>| {
            let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            a.iter().zip(&b).all(|(p, q)| (p - q).abs() <= 1e-5 * scale)
        };
        assert!(close(forward_by(Method::Winograd, &s, &x, &w), reference::forward(&s, &x, &w)));
        assert!(close(input_grad_by(Method::Winograd, &s, &w, &dy), reference::input_grad(&s, &w, &dy)));
        assert!(close(weight_grad_by(Method::Winograd, &s, &x, &dy), reference::weight_grad(&s, &x, &dy)));
    }

    #[test]
    fn matmul_takes_padded_and_transposed_destinations_and_refuses_overlapping_ones() {
        let (a, b) = ([1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]);
        // Row-major with a padded row (stride 3), then column-major: the same product.
        let mut padded = [0.0f32; 6];
        matmul((2, 2, 2), (&mut padded, 3, 1, false), (&a, 2, 1), (&b, 2, 1));
        assert_eq!(padded, [19.0, 22.0, 0.0, 43.0, 50.0, 0.0]);
        let mut transposed = [0.0f32; 4];
        matmul((2, 2, 2), (&mut transposed, 1, 2, false), (&a, 2, 1), (&b, 2, 1));
        assert_eq!(transposed, [19.0, 43.0, 22.0, 50.0]);
        let overlapping = std::panic::catch_unwind(|| {
            let mut dst = [0.0f32; 4];
            matmul((2, 2, 2), (&mut dst, 1, 1, false), (&a, 2, 1), (&b, 2, 1));
        });
        assert!(overlapping.is_err(), "row stride 1 and column stride 1 write elements twice");
    }

    #[test]
    fn the_networks_layers_equal_the_reference() {
        // The MiLSD layer geometries at a reduced size (stride 2 with odd and even inputs),
        // the dilated stride-1 layers included.
        for (cin, cout, h, stride, k, dilation) in [
            (1, 8, 32, 2, 3, 1),
            (8, 16, 17, 2, 3, 1),
            (16, 32, 16, 1, 3, 1),
            (16, 32, 16, 1, 3, 2),
            (32, 32, 13, 1, 3, 5),
            (32, 8, 16, 1, 1, 1),
        ] {
            let s = ConvShape { batch: 2, cin, h, w: h, cout, k, stride, dilation, pad: dilation * (k / 2) };
            let x = ints(s.batch * s.image(), 7);
            let w = ints(s.cout * s.patch(), 8);
            let dy = ints(s.batch * s.cout * s.pixels(), 9);
            assert_eq!(forward(&s, &x, &w), reference::forward(&s, &x, &w), "{s:?}");
            assert_eq!(input_grad(&s, &w, &dy), reference::input_grad(&s, &w, &dy), "{s:?}");
            assert_eq!(weight_grad(&s, &x, &dy), reference::weight_grad(&s, &x, &dy), "{s:?}");
        }
    }
}
