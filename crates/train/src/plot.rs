//! The loss plot written after every epoch: train loss blue, held-out loss red, on a
//! light grid (one vertical line per tenth of the epochs, one horizontal line per tenth
//! of the loss range). No text: no font ships offline; the numbers are in metrics.csv.

use image::{Rgb, RgbImage};
use milsd_data::draw::{Pen, line};
use std::path::Path;

const W: u32 = 800;
const H: u32 = 480;
const M: f32 = 20.0;

/// Train and held-out loss per epoch as a PNG.
pub fn loss_plot(path: &Path, history: &[(usize, f64, f64)]) -> Result<(), String> {
    let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
    let max_e = history.iter().map(|h| h.0).max().unwrap_or(1).max(1) as f32;
    let vals = history.iter().flat_map(|h| [h.1, h.2]).filter(|v| v.is_finite());
    let (lo, hi) = vals.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = if lo < hi { (lo as f32, hi as f32) } else { (0.0, 1.0) };
    let px = |e: f32| M + e / max_e * (W as f32 - 2.0 * M);
    let py = |v: f32| H as f32 - M - (v - lo) / (hi - lo) * (H as f32 - 2.0 * M);
    let grid = Pen::solid([225, 225, 225]);
    for k in 0..=10 {
        let t = k as f32 / 10.0;
        line(&mut img, (px(t * max_e), M), (px(t * max_e), H as f32 - M), grid);
        line(&mut img, (M, py(lo + t * (hi - lo))), (W as f32 - M, py(lo + t * (hi - lo))), grid);
    }
    for (series, colour) in [(1usize, [30, 80, 220]), (2, [220, 40, 40])] {
        let pts: Vec<(f32, f32)> = history
            .iter()
            .map(|h| (h.0 as f32, if series == 1 { h.1 } else { h.2 } as f32))
            .filter(|p| p.1.is_finite())
            .map(|(e, v)| (px(e), py(v)))
            .collect();
        for w in pts.windows(2) {
            line(&mut img, w[0], w[1], Pen::solid(colour));
        }
    }
    img.save(path).map_err(|e| e.to_string())
}
