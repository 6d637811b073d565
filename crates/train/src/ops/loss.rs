//! The MiLSD loss of [`crate::loss`] and its gradient with respect to the prediction, in
//! one pass over `[batch, maps, plane]` `f32` slices. burn builds the loss from about twenty
//! whole-tensor operations, each with its own backward pass and temporaries; this is one.
//! Images in parallel, sums in f64 added in image order (reproducible however the threads
//! shared the work).

use super::zeros;
use crate::loss::{GEOMETRY_WEIGHT, pos_weight};
use milsd_data::targets::{IGNORE, MASK_THRESHOLD};
use rayon::prelude::*;

/// The layout of a prediction (and its target): `[batch, maps, plane]`, map 0 the center
/// (or v1 line) logits, maps 1.. the geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Maps {
    /// Images.
    pub batch: usize,
    /// Maps per image.
    pub maps: usize,
    /// Cells per map (`H·W`).
    pub plane: usize,
}

/// The loss terms: `[total, center BCE, geometry L1 summed over the maps]`.
pub type Terms = [f32; 3];

/// `log(1 + e^{−x})` and its derivative `−σ(−x)`, stably.
fn softplus_neg(x: f32) -> (f32, f32) {
    let e = (-x.abs()).exp();
    let value = e.ln_1p() + (-x).max(0.0);
    let slope = if x >= 0.0 { -e / (1.0 + e) } else { -1.0 / (1.0 + e) };
    (value, slope)
}

/// The derivative of `|d|` as burn's autodiff takes it (0 at 0).
fn sign(d: f32) -> f32 {
    if d > 0.0 {
        1.0
    } else if d < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The loss of `pred` against `target` (each `s.batch · s.maps · s.plane` values, laid out
/// as `s`) and `d total / d pred`.
pub fn loss_and_grad(s: &Maps, pred: &[f32], target: &[f32]) -> (Terms, Vec<f32>) {
    let image = s.maps * s.plane;
    let pos: usize =
        target.par_chunks(image).map(|t| t[..s.plane].iter().filter(|&&y| y > MASK_THRESHOLD).count()).sum();
    let (n, pos) = ((s.batch * s.plane) as f32, pos as f32);
    let pw = pos_weight(pos, n);
    let geo_scale = GEOMETRY_WEIGHT / pos.max(1.0);
    let mut grad = zeros(pred.len());
    let sums: Vec<(f64, f64)> = grad
        .par_chunks_mut(image)
        .zip(pred.par_chunks(image).zip(target.par_chunks(image)))
        .map(|(g, (x, t))| {
            let (mut bce, mut l1) = (0.0f64, 0.0f64);
            for ((g, &x), &y) in g[..s.plane].iter_mut().zip(&x[..s.plane]).zip(&t[..s.plane]) {
                if y == IGNORE {
                    continue;
                }
                let (soft, slope) = softplus_neg(x);
                let w = 1.0 + (pw - 1.0) * y;
                bce += ((1.0 - y) * x + w * soft) as f64;
                *g = ((1.0 - y) + w * slope) / n;
            }
            for i in (0..s.plane).filter(|&i| t[i] > MASK_THRESHOLD) {
                for at in (1..s.maps).map(|m| m * s.plane + i) {
                    let d = x[at] - t[at];
                    l1 += d.abs() as f64;
                    g[at] = geo_scale * sign(d);
                }
            }
            (bce, l1)
        })
        .collect();
    let (bce, l1) = sums.iter().fold((0.0, 0.0), |(a, b), &(c, d)| (a + c, b + d));
    let center = (bce / n as f64) as f32;
    let geometry = if s.maps > 1 { (l1 / pos.max(1.0) as f64) as f32 } else { 0.0 };
    ([center + GEOMETRY_WEIGHT * geometry, center, geometry], grad)
}
