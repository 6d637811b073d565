//! Convolutions without a patch matrix, one image at a time.
//!
//! Stride 1: on the input zero-padded to `H_p × W_p` planes, output `(oy, ox)` reads tap
//! `(ky, kx)` at padded position `(oy + ky·d)·W_p + ox + kx·d` (`d` the dilation; below,
//! `ky`, `kx` stand for the tap's offsets `ky·d`, `kx·d`). Computing the outputs at all
//! `W_p` columns of each row (the last `k − 1` fall off the image and are dropped) makes
//! output pixel `j` of that wider grid read padded element `j + ky·W_p + kx`: for each tap,
//! the patch rows are the padded planes themselves, shifted — a strided view that the GEMM
//! reads directly. Gradients laid out on the wider grid carry zeros in the dropped columns,
//! so those contribute nothing to the input and weight gradients.
//!
//! Stride `s`: the padded planes are split into `s²` phases (padded rows `≡ φy`, columns
//! `≡ φx` mod `s`), each a `⌈H_p/s⌉ × ⌈W_p/s⌉` plane. Tap `(ky, kx)` reads phase
//! `(ky mod s, kx mod s)` at `(oy + ky/s, ox + kx/s)`: the same shifted views, on phase
//! planes of width `W_q = ⌈W_p/s⌉`.

use super::{ConvShape, Scratch, matmul};

/// The padded, phase-split layout of one image: `[phase][channel][row][column]`.
struct Grid {
    /// Phase plane width `⌈W_p/s⌉` (the wider grid's width).
    qw: usize,
    /// Phase plane `⌈H_p/s⌉ · W_q`.
    qplane: usize,
    /// One phase's planes: `C_in · qplane`.
    block: usize,
    /// Output pixels on the wider grid: `H_o · W_q`.
    n: usize,
}

impl Grid {
    fn new(s: &ConvShape) -> Grid {
        let (hp, wp) = (s.h + 2 * s.pad, s.w + 2 * s.pad);
        let qw = wp.div_ceil(s.stride);
        let qplane = hp.div_ceil(s.stride) * qw;
        Grid { qw, qplane, block: s.cin * qplane, n: s.ho() * qw }
    }

    /// Where padded element `(py, px)` of channel `c` lies.
    fn at(&self, s: &ConvShape, c: usize, py: usize, px: usize) -> usize {
        let phase = py % s.stride * s.stride + px % s.stride;
        phase * self.block + c * self.qplane + py / s.stride * self.qw + px / s.stride
    }

    /// Where the shifted view of tap `t` (`t = ky·k + kx`) starts: the position of padded
    /// element `(ky·d, kx·d)`.
    fn offset(&self, s: &ConvShape, t: usize) -> usize {
        self.at(s, 0, s.tap(t / s.k), s.tap(t % s.k))
    }

    /// Floats of the phase planes: the last tap's view runs up to `d·(k − 1) / s + 1`
    /// past the last plane (into columns that are dropped).
    fn padded_len(&self, s: &ConvShape) -> usize {
        s.stride * s.stride * self.block + s.span()
    }

    /// `xp` (a reused buffer) becomes the zero-padded, phase-split planes of image `x`.
    fn pad(&self, s: &ConvShape, x: &[f32], xp: &mut Vec<f32>) {
        if s.stride == 1 {
            return self.pad_plain(s, x, xp);
        }
        xp.clear();
        xp.resize(self.padded_len(s), 0.0);
        for (c, plane) in x.chunks_exact(s.h * s.w).enumerate() {
            for (y, line) in plane.chunks_exact(s.w).enumerate() {
                // Columns x0, x0 + s, …: one phase, consecutive in it.
                for x0 in 0..s.stride.min(s.w) {
                    let at = self.at(s, c, y + s.pad, x0 + s.pad);
                    xp[at..].iter_mut().zip(line[x0..].iter().step_by(s.stride)).for_each(|(d, v)| *d = *v);
                }
            }
        }
    }

    /// [`Grid::pad`] at stride 1, each element written once.
    fn pad_plain(&self, s: &ConvShape, x: &[f32], xp: &mut Vec<f32>) {
        let (p, w) = (s.pad, s.w);
        xp.resize(self.padded_len(s), 0.0);
        let (planes, slack) = xp.split_at_mut(self.block);
        for (plane, out) in x.chunks_exact(s.h * w).zip(planes.chunks_exact_mut(self.qplane)) {
            let (top, rest) = out.split_at_mut(p * self.qw);
            let (rows, bottom) = rest.split_at_mut(s.h * self.qw);
            top.fill(0.0);
            bottom.fill(0.0);
            for (line, row) in plane.chunks_exact(w).zip(rows.chunks_exact_mut(self.qw)) {
                row[..p].fill(0.0);
                row[p..p + w].copy_from_slice(line);
                row[p + w..].fill(0.0);
            }
        }
        slack.fill(0.0);
    }

    /// `dx` (one image) becomes the interior of the padded, phase-split planes `dxp`: the
    /// inverse of [`Grid::pad`].
    fn unpad(&self, s: &ConvShape, dxp: &[f32], dx: &mut [f32]) {
        for (c, plane) in dx.chunks_exact_mut(s.h * s.w).enumerate() {
            for (y, line) in plane.chunks_exact_mut(s.w).enumerate() {
                for x0 in 0..s.stride.min(s.w) {
                    let at = self.at(s, c, y + s.pad, x0 + s.pad);
                    if s.stride == 1 {
                        line.copy_from_slice(&dxp[at..at + s.w]);
                    } else {
                        line[x0..].iter_mut().step_by(s.stride).zip(&dxp[at..]).for_each(|(d, v)| *d = *v);
                    }
                }
            }
        }
    }

    /// `wide` (a reused buffer) becomes the output gradient `dy` of one image on the wider
    /// grid, zero in the dropped columns.
    fn widen(&self, s: &ConvShape, dy: &[f32], wide: &mut Vec<f32>) {
        let wo = s.wo();
        wide.resize(s.cout * self.n, 0.0);
        for (line, row) in dy.chunks_exact(wo).zip(wide.chunks_exact_mut(self.qw)) {
            row[..wo].copy_from_slice(line);
            row[wo..].fill(0.0);
        }
    }
}

/// `y` (one image, `[C_out, H_o, W_o]`) of input `x`: `y_wide = Σ_taps W_tap · view_tap`.
pub(super) fn forward(s: &ConvShape, x: &[f32], w: &[f32], y: &mut [f32], (xp, wide, _): &mut Scratch) {
    let (g, kk, taps, wo) = (Grid::new(s), s.patch(), s.k * s.k, s.wo());
    g.pad(s, x, xp);
    wide.resize(s.cout * g.n, 0.0);
    for t in 0..taps {
        let view = &xp[g.offset(s, t)..];
        matmul((s.cout, g.n, s.cin), (wide, g.n, 1, t > 0), (&w[t..], kk, taps), (view, g.qplane, 1));
    }
    for (out, row) in y.chunks_exact_mut(wo).zip(wide.chunks_exact(g.qw)) {
        out.copy_from_slice(&row[..wo]);
    }
}

/// `dx` (one image, `[C_in, H, W]`) of output gradient `dy`: each tap's `W_tapᵀ · dy_wide`
/// added onto its shifted view of the padded input gradient, whose interior is `dx`.
pub(super) fn input_grad(s: &ConvShape, w: &[f32], dy: &[f32], dx: &mut [f32], (dxp, wide, _): &mut Scratch) {
    let (g, kk, taps) = (Grid::new(s), s.patch(), s.k * s.k);
    g.widen(s, dy, wide);
    dxp.clear();
    dxp.resize(g.padded_len(s), 0.0);
    for t in 0..taps {
        let view = &mut dxp[g.offset(s, t)..];
        matmul((s.cin, g.n, s.cout), (view, g.qplane, 1, true), (&w[t..], taps, kk), (wide, g.n, 1));
    }
    g.unpad(s, dxp, dx);
}

/// One image's part of `dw` (`[C_out, C_in, k, k]`): tap `t`'s column is `dy_wide · view_tᵀ`.
pub(super) fn weight_grad(s: &ConvShape, x: &[f32], dy: &[f32], dw: &mut [f32], (xp, wide, _): &mut Scratch) {
    let (g, kk, taps) = (Grid::new(s), s.patch(), s.k * s.k);
    g.pad(s, x, xp);
    g.widen(s, dy, wide);
    for t in 0..taps {
        let view = &xp[g.offset(s, t)..];
        matmul((s.cout, s.cin, g.n), (&mut dw[t..], kk, taps, false), (wide, g.n, 1), (view, 1, g.qplane));
    }
}
