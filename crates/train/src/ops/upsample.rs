//! Nearest-neighbour x2 upsampling of NCHW `f32` planes and its gradient (each input
//! pixel's gradient is the sum of its 2x2 output block), planes in parallel.

use super::zeros;
use rayon::prelude::*;

/// `[n planes of h × w]` → `[n planes of 2h × 2w]`.
pub fn forward(x: &[f32], h: usize, w: usize) -> Vec<f32> {
    let mut y = zeros(x.len() * 4);
    if h * w == 0 {
        return y;
    }
    y.par_chunks_mut(4 * h * w).zip(x.par_chunks(h * w)).for_each(|(y, x)| {
        for (rows, line) in y.chunks_exact_mut(4 * w).zip(x.chunks_exact(w)) {
            let (top, bottom) = rows.split_at_mut(2 * w);
            for (pair, &v) in top.chunks_exact_mut(2).zip(line) {
                pair.fill(v);
            }
            bottom.copy_from_slice(top);
        }
    });
    y
}

/// The gradient of [`forward`]: `dy` of `[n planes of 2h × 2w]` → `[n planes of h × w]`.
pub fn backward(dy: &[f32], h: usize, w: usize) -> Vec<f32> {
    let mut dx = zeros(dy.len() / 4);
    if h * w == 0 {
        return dx;
    }
    dx.par_chunks_mut(h * w).zip(dy.par_chunks(4 * h * w)).for_each(|(dx, dy)| {
        for (line, rows) in dx.chunks_exact_mut(w).zip(dy.chunks_exact(4 * w)) {
            let (top, bottom) = rows.split_at(2 * w);
            for ((d, t), b) in line.iter_mut().zip(top.chunks_exact(2)).zip(bottom.chunks_exact(2)) {
                *d = (t[0] + t[1]) + (b[0] + b[1]);
            }
        }
    });
    dx
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_and_adjoint() {
        // One 2x2 plane and its 4x4 upsampling.
        let x = [1.0, 2.0, 3.0, 4.0];
        let y = forward(&x, 2, 2);
        #[rustfmt::skip]
        let want = [1.0, 1.0, 2.0, 2.0,  1.0, 1.0, 2.0, 2.0,  3.0, 3.0, 4.0, 4.0,  3.0, 3.0, 4.0, 4.0];
        assert_eq!(y, want);
        // <up(x), g> = <x, up*(g)> for the gradient as the adjoint (exact on integers).
        let g: Vec<f32> = (0..16).map(|i| (i * 7 % 5) as f32 - 2.0).collect();
        let lhs: f32 = y.iter().zip(&g).map(|(a, b)| a * b).sum();
        let rhs: f32 = x.iter().zip(backward(&g, 2, 2)).map(|(a, b)| a * b).sum();
        assert_eq!(lhs, rhs);
        assert_eq!(backward(&g, 2, 2), [-3.0, 3.0, 1.0, -3.0]);
    }
}
