//! The precision/recall plot of `milsd eval --report`: recall on x, precision on y,
//! sAP5 blue, sAP10 green, sAP15 red, on a light grid (tenths). No text (no font ships
//! offline); the CSV files hold the numbers.

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use milsd_data::draw::{Pen, line};
use milsd_eval::Curve;
use std::path::Path;

/// Draw the curves to a PNG.
pub fn pr_plot(path: &Path, curves: &[Curve]) -> Result<()> {
    let (w, h, m) = (640u32, 640u32, 20.0f32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let px = |r: f64| m + r as f32 * (w as f32 - 2.0 * m);
    let py = |p: f64| h as f32 - m - p as f32 * (h as f32 - 2.0 * m);
    for k in 0..=10 {
        let t = k as f64 / 10.0;
        let grid = Pen::solid([225, 225, 225]);
        line(&mut img, (px(t), py(0.0)), (px(t), py(1.0)), grid);
        line(&mut img, (px(0.0), py(t)), (px(1.0), py(t)), grid);
    }
    let colours = [[30, 80, 220], [20, 160, 60], [220, 40, 40]];
    for (c, colour) in curves.iter().zip(colours) {
        let pts: Vec<(f32, f32)> = c.recall.iter().zip(&c.precision).map(|(&r, &p)| (px(r), py(p))).collect();
        for seg in pts.windows(2) {
            line(&mut img, seg[0], seg[1], Pen::solid(colour));
        }
    }
    img.save(path).with_context(|| format!("{}: cannot write", path.display()))
}
