//! 3x3 stride-1 convolutions by Winograd's minimal filtering F(2×2, 3×3) (Lavin and
//! Gray, "Fast Algorithms for Convolutional Neural Networks", 2016), one image at a time.
//!
//! The output is cut into 2×2 tiles; tile `t` reads the 4×4 block `d_t` of the padded
//! input at `(2·ty, 2·tx)`. With `g` a 3×3 kernel:
//!
//! - forward: `Y_t = Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d_t B)] A`;
//! - input gradient, the adjoint of each linear step: `dd_t = B [(G g Gᵀ) ⊙ (A dY_t Aᵀ)] Bᵀ`,
//!   added onto the padded input gradient at the tile's block (neighbouring blocks overlap
//!   by two rows or columns);
//! - weight gradient: `dg = Gᵀ [Σ_t (A dY_t Aᵀ) ⊙ (Bᵀ d_t B)] G`.
//!
//! For each of the 16 positions `ξ` of a transformed tile, the element-wise products
//! summed over channels are one GEMM over the tiles (`C_out × C_in` by `C_in × tiles`):
//! `16·C_out·C_in·H_o·W_o/4` multiply-adds against the direct `9·C_out·C_in·H_o·W_o`, 2.25
//! times fewer, for transforms made of additions and halvings. Tiles past the last output
//! row or column read zero padding and are dropped (forward) or carry a zero gradient
//! (backward). The transforms' entries are 0, ±1 and ±½, so on small integer values every
//! intermediate is exact and the result equals the plain-loop reference bit for bit; on
//! other values the two differ by rounding.

use super::{ConvShape, Scratch, matmul};

/// Positions of a transformed 4×4 tile.
const XI: usize = 16;

/// `Bᵀ v`, `Bᵀ = [[1, 0, −1, 0], [0, 1, 1, 0], [0, −1, 1, 0], [0, 1, 0, −1]]`.
fn bt(v: [f32; 4]) -> [f32; 4] {
    [v[0] - v[2], v[1] + v[2], v[2] - v[1], v[1] - v[3]]
}

/// `B v`, the adjoint of [`bt`].
fn b(v: [f32; 4]) -> [f32; 4] {
    [v[0], v[1] - v[2] + v[3], v[1] + v[2] - v[0], -v[3]]
}

/// `Aᵀ v`, `Aᵀ = [[1, 1, 1, 0], [0, 1, −1, −1]]`.
fn at(v: [f32; 4]) -> [f32; 2] {
    [v[0] + v[1] + v[2], v[1] - v[2] - v[3]]
}

/// `A v`, the adjoint of [`at`].
fn a(v: [f32; 2]) -> [f32; 4] {
    [v[0], v[0] + v[1], v[0] - v[1], -v[1]]
}

/// `G v`, `G = [[1, 0, 0], [½, ½, ½], [½, −½, ½], [0, 0, 1]]`.
fn g(v: [f32; 3]) -> [f32; 4] {
    [v[0], (v[0] + v[1] + v[2]) * 0.5, (v[0] - v[1] + v[2]) * 0.5, v[2]]
}

/// `Gᵀ v`, the adjoint of [`g`].
fn gt(v: [f32; 4]) -> [f32; 3] {
    [v[0] + (v[1] + v[2]) * 0.5, (v[1] - v[2]) * 0.5, (v[1] + v[2]) * 0.5 + v[3]]
}

/// `T X Tᵀ` for the 1-D transform `t` (`T` an `M × N` matrix) of an `N × N` block.
fn both<const N: usize, const M: usize>(x: &[[f32; N]; N], t: fn([f32; N]) -> [f32; M]) -> [[f32; M]; M] {
    // tx[j][r] = (T X)[r][j]: `t` down each column of X.
    let tx: [[f32; M]; N] = std::array::from_fn(|j| t(std::array::from_fn(|i| x[i][j])));
    std::array::from_fn(|r| t(std::array::from_fn(|j| tx[j][r])))
}

/// The tiling of one image.
struct Tiles {
    /// Tile rows and columns: `⌈H_o/2⌉`, `⌈W_o/2⌉`.
    th: usize,
    tw: usize,
    /// Padded plane rows and columns, `2·th + 2` and `2·tw + 2`: every tile's block lies
    /// inside, and the padded input (`H + 2·pad = H_o + 2` rows) fits.
    ph: usize,
    pw: usize,
}

impl Tiles {
    fn new(s: &ConvShape) -> Tiles {
        let (th, tw) = (s.ho().div_ceil(2), s.wo().div_ceil(2));
        Tiles { th, tw, ph: 2 * th + 2, pw: 2 * tw + 2 }
    }

    /// Tiles per image.
    fn n(&self) -> usize {
        self.th * self.tw
    }

    fn plane(&self) -> usize {
        self.ph * self.pw
    }

    /// `xp` (a reused buffer) becomes image `x` zero-padded into `ph × pw` planes, its
    /// pixel `(y, x)` at `(y + pad, x + pad)`.
    fn pad(&self, s: &ConvShape, x: &[f32], xp: &mut Vec<f32>) {
        xp.clear();
        xp.resize(s.cin * self.plane(), 0.0);
        for (plane, out) in x.chunks_exact(s.h * s.w).zip(xp.chunks_exact_mut(self.plane())) {
            for (line, row) in plane.chunks_exact(s.w).zip(out[s.pad * self.pw..].chunks_exact_mut(self.pw)) {
                row[s.pad..s.pad + s.w].copy_from_slice(line);
            }
        }
    }

    /// `v` (a reused buffer, `[ξ][channel][tile]`) becomes `Bᵀ d_t B` of every tile of the
    /// padded planes `xp`. Per row of tiles, `Bᵀ` first combines four whole padded rows,
    /// then `B` the columns of each tile: loops over the tiles of a row, which vectorize.
    fn transform_input(&self, cin: usize, xp: &[f32], v: &mut Vec<f32>) {
        let (n, pw, tw) = (self.n(), self.pw, self.tw);
        v.resize(XI * cin * n, 0.0);
        let mut rows = vec![0.0f32; 4 * pw];
        for (c, plane) in xp.chunks_exact(self.plane()).enumerate() {
            for ty in 0..self.th {
                let d = &plane[2 * ty * pw..][..4 * pw];
                let (d0, d1, d2, d3) = (&d[..pw], &d[pw..2 * pw], &d[2 * pw..3 * pw], &d[3 * pw..]);
                let (r0, rest) = rows.split_at_mut(pw);
                let (r1, rest) = rest.split_at_mut(pw);
                let (r2, r3) = rest.split_at_mut(pw);
                for x in 0..pw {
                    [r0[x], r1[x], r2[x], r3[x]] = bt([d0[x], d1[x], d2[x], d3[x]]);
                }
                for (i, row) in rows.chunks_exact(pw).enumerate() {
                    let at = |xi: usize| (xi * cin + c) * n + ty * tw;
                    let pairs = || row.chunks_exact(2).zip(row[2..].chunks_exact(2));
                    let out = |v: &mut Vec<f32>, col: usize, f: fn(&[f32], &[f32]) -> f32| {
                        let start = at(i * 4 + col);
                        v[start..start + tw].iter_mut().zip(pairs()).for_each(|(o, (p, q))| *o = f(p, q));
                    };
                    out(v, 0, |p, q| p[0] - q[0]);
                    out(v, 1, |p, q| p[1] + q[0]);
                    out(v, 2, |p, q| q[0] - p[1]);
                    out(v, 3, |p, q| p[1] - q[1]);
                }
            }
        }
    }

    /// `e` (a reused buffer, `[ξ][channel][tile]`) becomes `A dY_t Aᵀ` of every tile of
    /// the output gradient `dy` (one image, `[C_out, H_o, W_o]`; zero past its edges),
    /// whole rows first as in [`Tiles::transform_input`].
    fn transform_grad(&self, s: &ConvShape, dy: &[f32], e: &mut Vec<f32>) {
        let (n, ho, wo, tw) = (self.n(), s.ho(), s.wo(), self.tw);
        e.resize(XI * s.cout * n, 0.0);
        let w2 = 2 * tw;
        let mut rows = vec![0.0f32; 4 * w2];
        for (c, plane) in dy.chunks_exact(ho * wo).enumerate() {
            for ty in 0..self.th {
                let line = |y: usize| if y < ho { &plane[y * wo..(y + 1) * wo] } else { &plane[..0] };
                let (y0, y1) = (line(2 * ty), line(2 * ty + 1));
                for x in 0..w2 {
                    let (p, q) = (y0.get(x).copied().unwrap_or(0.0), y1.get(x).copied().unwrap_or(0.0));
                    [rows[x], rows[w2 + x], rows[2 * w2 + x], rows[3 * w2 + x]] = a([p, q]);
                }
                for (i, row) in rows.chunks_exact(w2).enumerate() {
                    let at = |xi: usize| (xi * s.cout + c) * n + ty * tw;
                    let out = |e: &mut Vec<f32>, col: usize, f: fn(&[f32]) -> f32| {
                        let start = at(i * 4 + col);
                        e[start..start + tw].iter_mut().zip(row.chunks_exact(2)).for_each(|(o, p)| *o = f(p));
                    };
                    out(e, 0, |p| p[0]);
                    out(e, 1, |p| p[0] + p[1]);
                    out(e, 2, |p| p[0] - p[1]);
                    out(e, 3, |p| -p[1]);
                }
            }
        }
    }
}

/// `U = G g Gᵀ` of every kernel of `w` (`[C_out, C_in, 3, 3]`), laid out `[ξ][C_out][C_in]`:
/// computed once per call, shared by the images.
pub(super) fn kernels(s: &ConvShape, w: &[f32]) -> Vec<f32> {
    let pairs = s.cout * s.cin;
    let mut u = vec![0.0; XI * pairs];
    for (pair, k) in w.chunks_exact(9).enumerate() {
        let kernel = [[k[0], k[1], k[2]], [k[3], k[4], k[5]], [k[6], k[7], k[8]]];
        for (xi, value) in both(&kernel, g).iter().flatten().enumerate() {
            u[xi * pairs + pair] = *value;
        }
    }
    u
}

/// `y` (one image, `[C_out, H_o, W_o]`) of input `x`, with `u` = [`kernels`] of the weights.
pub(super) fn forward(s: &ConvShape, x: &[f32], u: &[f32], y: &mut [f32], (xp, v, m): &mut Scratch) {
    let (tiles, ho, wo) = (Tiles::new(s), s.ho(), s.wo());
    let n = tiles.n();
    tiles.pad(s, x, xp);
    tiles.transform_input(s.cin, xp, v);
    m.resize(XI * s.cout * n, 0.0);
    let (uk, vk, mk) = (s.cout * s.cin, s.cin * n, s.cout * n);
    for xi in 0..XI {
        let (u, v) = (&u[xi * uk..], &v[xi * vk..]);
        matmul((s.cout, n, s.cin), (&mut m[xi * mk..], n, 1, false), (u, s.cin, 1), (v, n, 1));
    }
    // Aᵀ m A per row of tiles: `Aᵀ` over each tile's columns (slices over the row's
    // tiles), then over its rows, then the 2×2 results interleaved into two output rows.
    let tw = tiles.tw;
    let mut half = vec![0.0f32; 8 * tw];
    let mut out = vec![0.0f32; 4 * tw];
    for (c, plane) in y.chunks_exact_mut(ho * wo).enumerate() {
        for ty in 0..tiles.th {
            let slice = |xi: usize| &m[(xi * s.cout + c) * n + ty * tw..][..tw];
            for i in 0..4 {
                let (m0, m1, m2, m3) = (slice(i * 4), slice(i * 4 + 1), slice(i * 4 + 2), slice(i * 4 + 3));
                let (h0, h1) = half[i * 2 * tw..(i + 1) * 2 * tw].split_at_mut(tw);
                for x in 0..tw {
                    [h0[x], h1[x]] = at([m0[x], m1[x], m2[x], m3[x]]);
                }
            }
            for col in 0..2 {
                let h = |i: usize| &half[(i * 2 + col) * tw..][..tw];
                let (h0, h1, h2, h3) = (h(0), h(1), h(2), h(3));
                let (o0, o1) = out[col * 2 * tw..(col + 1) * 2 * tw].split_at_mut(tw);
                for x in 0..tw {
                    [o0[x], o1[x]] = at([h0[x], h1[x], h2[x], h3[x]]);
                }
            }
            // out[(col·2 + r)·tw + tx] is output (2·ty + r, 2·tx + col).
            for r in 0..2 {
                let y = 2 * ty + r;
                if y >= ho {
                    break;
                }
                let line = &mut plane[y * wo..(y + 1) * wo];
                for col in 0..2 {
                    let src = &out[(col * 2 + r) * tw..][..tw];
                    line[col..].iter_mut().step_by(2).zip(src).for_each(|(d, v)| *d = *v);
                }
            }
        }
    }
}

/// `dx` (one image, `[C_in, H, W]`) of output gradient `dy`, with `u` = [`kernels`].
pub(super) fn input_grad(s: &ConvShape, u: &[f32], dy: &[f32], dx: &mut [f32], (dxp, e, dd): &mut Scratch) {
    let tiles = Tiles::new(s);
    let n = tiles.n();
    tiles.transform_grad(s, dy, e);
    dd.resize(XI * s.cin * n, 0.0);
    let (uk, ek, dk) = (s.cout * s.cin, s.cout * n, s.cin * n);
    for xi in 0..XI {
        let (u, e) = (&u[xi * uk..], &e[xi * ek..]);
        matmul((s.cin, n, s.cout), (&mut dd[xi * dk..], n, 1, false), (u, 1, s.cin), (e, n, 1));
    }
    // B X Bᵀ per row of tiles, as the forward's output transform: `B` over each tile's
    // columns, then over its rows, then each of the 4×4 results added onto its padded row
    // at stride 2 (one column of the tiles at a time, so that no two writes meet).
    dxp.clear();
    dxp.resize(s.cin * tiles.plane(), 0.0);
    let (tw, pw) = (tiles.tw, tiles.pw);
    let mut half = vec![0.0f32; 16 * tw];
    let mut out = vec![0.0f32; 16 * tw];
    for (c, plane) in dxp.chunks_exact_mut(tiles.plane()).enumerate() {
        for ty in 0..tiles.th {
            let slice = |xi: usize| &dd[(xi * s.cin + c) * n + ty * tw..][..tw];
            for i in 0..4 {
                let (x0, x1, x2, x3) = (slice(i * 4), slice(i * 4 + 1), slice(i * 4 + 2), slice(i * 4 + 3));
                let h = &mut half[i * 4 * tw..(i + 1) * 4 * tw];
                let (h0, rest) = h.split_at_mut(tw);
                let (h1, rest) = rest.split_at_mut(tw);
                let (h2, h3) = rest.split_at_mut(tw);
                for x in 0..tw {
                    [h0[x], h1[x], h2[x], h3[x]] = b([x0[x], x1[x], x2[x], x3[x]]);
                }
            }
            for col in 0..4 {
                let h = |i: usize| &half[(i * 4 + col) * tw..][..tw];
                let (h0, h1, h2, h3) = (h(0), h(1), h(2), h(3));
                let o = &mut out[col * 4 * tw..(col + 1) * 4 * tw];
                let (o0, rest) = o.split_at_mut(tw);
                let (o1, rest) = rest.split_at_mut(tw);
                let (o2, o3) = rest.split_at_mut(tw);
                for x in 0..tw {
                    [o0[x], o1[x], o2[x], o3[x]] = b([h0[x], h1[x], h2[x], h3[x]]);
                }
            }
            // out[(col·4 + r)·tw + tx] goes to padded (2·ty + r, 2·tx + col).
            for r in 0..4 {
                let line = &mut plane[(2 * ty + r) * pw..][..pw];
                for col in 0..4 {
                    let src = &out[(col * 4 + r) * tw..][..tw];
                    line[col..].iter_mut().step_by(2).zip(src).for_each(|(d, v)| *d += *v);
                }
            }
        }
    }
    for (plane, padded) in dx.chunks_exact_mut(s.h * s.w).zip(dxp.chunks_exact(tiles.plane())) {
        for (line, row) in plane.chunks_exact_mut(s.w).zip(padded[s.pad * tiles.pw..].chunks_exact(tiles.pw))
        {
            line.copy_from_slice(&row[s.pad..s.pad + s.w]);
        }
    }
}

/// One image's part of `dw` (`[C_out, C_in, 3, 3]`).
pub(super) fn weight_grad(s: &ConvShape, x: &[f32], dy: &[f32], dw: &mut [f32], (xp, v, e): &mut Scratch) {
    let tiles = Tiles::new(s);
    let n = tiles.n();
    tiles.pad(s, x, xp);
    tiles.transform_input(s.cin, xp, v);
    tiles.transform_grad(s, dy, e);
    // The padded planes are spent: their buffer holds `Σ_t (A dY_t Aᵀ) ⊙ (Bᵀ d_t B)`,
    // `[ξ][C_out][C_in]`.
    let du = xp;
    du.resize(XI * s.cout * s.cin, 0.0);
    let (uk, ek, vk) = (s.cout * s.cin, s.cout * n, s.cin * n);
    for xi in 0..XI {
        let (e, v) = (&e[xi * ek..], &v[xi * vk..]);
        matmul((s.cout, s.cin, n), (&mut du[xi * uk..], s.cin, 1, false), (e, n, 1), (v, 1, n));
    }
    for (pair, k) in dw.chunks_exact_mut(9).enumerate() {
        let block: [[f32; 4]; 4] =
            std::array::from_fn(|r| std::array::from_fn(|col| du[(r * 4 + col) * uk + pair]));
        for (d, value) in k.iter_mut().zip(both(&block, gt).iter().flatten()) {
            *d = *value;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each 1-D transform and its adjoint: `⟨T u, v⟩ = ⟨u, Tᵀ v⟩` on integer vectors.
    #[test]
    fn transforms_and_their_adjoints() {
        let dot = |p: &[f32], q: &[f32]| p.iter().zip(q).map(|(a, b)| a * b).sum::<f32>();
        let (u4, v4, u2, u3) = ([1.0, -2.0, 3.0, 5.0], [2.0, 7.0, -1.0, 4.0], [3.0, -4.0], [1.0, 6.0, -2.0]);
        assert_eq!(dot(&bt(u4), &v4), dot(&u4, &b(v4)));
        assert_eq!(dot(&at(u4), &u2), dot(&u4, &a(u2)));
        assert_eq!(dot(&g(u3), &v4), dot(&u3, &gt(v4)));
    }

    /// One tile by hand: `Aᵀ[(G g Gᵀ) ⊙ (Bᵀ d B)]A` is the 2×2 correlation of d with g.
    #[test]
    fn one_tile_is_a_correlation() {
        let d: [[f32; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| (r * 4 + c) as f32 - 3.0));
        let k = [[1.0, -1.0, 2.0], [0.0, 3.0, 1.0], [-2.0, 1.0, 1.0]];
        let (u, v) = (both(&k, g), both(&d, bt));
        let m: [[f32; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| u[r][c] * v[r][c]));
        let y = both(&m, at);
        for (oy, line) in y.iter().enumerate() {
            for (ox, value) in line.iter().enumerate() {
                let direct: f32 = (0..9).map(|t| d[oy + t / 3][ox + t % 3] * k[t / 3][t % 3]).sum();
                assert_eq!(*value, direct, "({oy}, {ox})");
            }
        }
    }
}
