//! Stride-1 convolutions without a patch matrix, one image at a time.
//!
//! On the input zero-padded to `H_p × W_p` planes, output `(oy, ox)` reads tap `(ky, kx)` at
//! padded position `(oy + ky)·W_p + ox + kx`. Computing the outputs at all `W_p` columns of
//! each row (the last `k − 1` fall off the image and are dropped) makes output pixel `j` of
//! that wider grid read padded element `j + ky·W_p + kx`: for each tap, the patch rows are
//! the padded planes themselves, shifted — a strided view that the GEMM reads directly.
//! Gradients laid out on the wider grid carry zeros in the dropped columns, so those
//! contribute nothing to the input and weight gradients.

use super::{ConvShape, matmul};

/// The padded layout of one image for a stride-1 convolution.
struct Grid {
    /// Padded width `W + 2p`.
    wp: usize,
    /// Padded plane `(H + 2p)·W_p`.
    plane: usize,
    /// Output pixels on the wider grid: `H_o · W_p`.
    n: usize,
}

impl Grid {
    fn new(s: &ConvShape) -> Grid {
        let wp = s.w + 2 * s.pad;
        Grid { wp, plane: (s.h + 2 * s.pad) * wp, n: s.ho() * wp }
    }

    /// Where the shifted view of tap `t` (`t = ky·k + kx`) starts.
    fn offset(&self, s: &ConvShape, t: usize) -> usize {
        t / s.k * self.wp + t % s.k
    }

    /// Floats of `s.cin` padded planes: the last tap's view runs `k − 2` past the last
    /// plane (into columns that are dropped).
    fn padded_len(&self, s: &ConvShape) -> usize {
        s.cin * self.plane + s.k
    }

    /// `xp` (a reused buffer) becomes the zero-padded planes of image `x`; each element is
    /// written once.
    fn pad(&self, s: &ConvShape, x: &[f32], xp: &mut Vec<f32>) {
        let (p, w) = (s.pad, s.w);
        xp.resize(self.padded_len(s), 0.0);
        let (planes, slack) = xp.split_at_mut(s.cin * self.plane);
        for (plane, out) in x.chunks_exact(s.h * w).zip(planes.chunks_exact_mut(self.plane)) {
            let (top, rest) = out.split_at_mut(p * self.wp);
            let (rows, bottom) = rest.split_at_mut(s.h * self.wp);
            top.fill(0.0);
            bottom.fill(0.0);
            for (line, row) in plane.chunks_exact(w).zip(rows.chunks_exact_mut(self.wp)) {
                row[..p].fill(0.0);
                row[p..p + w].copy_from_slice(line);
                row[p + w..].fill(0.0);
            }
        }
        slack.fill(0.0);
    }

    /// `wide` (a reused buffer) becomes the output gradient `dy` of one image on the wider
    /// grid, zero in the dropped columns.
    fn widen(&self, s: &ConvShape, dy: &[f32], wide: &mut Vec<f32>) {
        let wo = s.wo();
        wide.resize(s.cout * self.n, 0.0);
        for (line, row) in dy.chunks_exact(wo).zip(wide.chunks_exact_mut(self.wp)) {
            row[..wo].copy_from_slice(line);
            row[wo..].fill(0.0);
        }
    }
}

/// `y` (one image, `[C_out, H_o, W_o]`) of input `x`: `y_wide = Σ_taps W_tap · view_tap`.
pub(super) fn forward(
    s: &ConvShape,
    x: &[f32],
    w: &[f32],
    y: &mut [f32],
    (xp, wide): &mut (Vec<f32>, Vec<f32>),
) {
    let (g, kk, taps, wo) = (Grid::new(s), s.patch(), s.k * s.k, s.wo());
    g.pad(s, x, xp);
    wide.resize(s.cout * g.n, 0.0);
    for t in 0..taps {
        let view = &xp[g.offset(s, t)..];
        matmul((s.cout, g.n, s.cin), (wide, g.n, 1, t > 0), (&w[t..], kk, taps), (view, g.plane, 1));
    }
    for (row, out) in y.chunks_exact_mut(wo).enumerate() {
        let at = row / s.ho() * g.n + row % s.ho() * g.wp;
        out.copy_from_slice(&wide[at..at + wo]);
    }
}

/// `dx` (one image, `[C_in, H, W]`) of output gradient `dy`: each tap's `W_tapᵀ · dy_wide`
/// added onto its shifted view of the padded input gradient, whose interior is `dx`.
pub(super) fn input_grad(
    s: &ConvShape,
    w: &[f32],
    dy: &[f32],
    dx: &mut [f32],
    (dxp, wide): &mut (Vec<f32>, Vec<f32>),
) {
    let (g, kk, taps) = (Grid::new(s), s.patch(), s.k * s.k);
    g.widen(s, dy, wide);
    dxp.clear();
    dxp.resize(g.padded_len(s), 0.0);
    for t in 0..taps {
        let view = &mut dxp[g.offset(s, t)..];
        matmul((s.cin, g.n, s.cout), (view, g.plane, 1, true), (&w[t..], taps, kk), (wide, g.n, 1));
    }
    for (c, plane) in dx.chunks_exact_mut(s.h * s.w).enumerate() {
        for (y, line) in plane.chunks_exact_mut(s.w).enumerate() {
            let at = c * g.plane + (y + s.pad) * g.wp + s.pad;
            line.copy_from_slice(&dxp[at..at + s.w]);
        }
    }
}

/// One image's part of `dw` (`[C_out, C_in, k, k]`): tap `t`'s column is `dy_wide · view_tᵀ`.
pub(super) fn weight_grad(
    s: &ConvShape,
    x: &[f32],
    dy: &[f32],
    dw: &mut [f32],
    (xp, wide): &mut (Vec<f32>, Vec<f32>),
) {
    let (g, kk, taps) = (Grid::new(s), s.patch(), s.k * s.k);
    g.pad(s, x, xp);
    g.widen(s, dy, wide);
    for t in 0..taps {
        let view = &xp[g.offset(s, t)..];
        matmul((s.cout, s.cin, g.n), (&mut dw[t..], kk, taps, false), (wide, g.n, 1), (view, 1, g.plane));
    }
}
