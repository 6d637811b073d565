//! The precision/recall plot of `milsd eval --report`: recall on x, precision on y,
//! sAP5 blue, sAP10 green, sAP15 red, on a light grid (tenths). No text (no font ships
//! offline); the CSV files hold the numbers.

use anyhow::{Context, Result};
use image::RgbImage;
use milsd_data::draw::{Pen, Series, plot};
use milsd_eval::Curve;
use std::path::Path;

/// Draw the curves to a PNG.
pub fn pr_plot(path: &Path, curves: &[Curve]) -> Result<()> {
    let colours = [[30, 80, 220], [20, 160, 60], [220, 40, 40]];
    let series: Vec<Series> = curves
        .iter()
        .zip(colours)
        .map(|(c, colour)| Series {
            points: c.recall.iter().copied().zip(c.precision.iter().copied()).collect(),
            pen: Pen::solid(colour),
            dots: false,
        })
        .collect();
    save(path, &plot((640, 640), (0.0, 1.0), (0.0, 1.0), &[], &series))
}

/// Write a plot, naming the file on failure.
pub fn save(path: &Path, img: &RgbImage) -> Result<()> {
    img.save(path).with_context(|| format!("{}: cannot write", path.display()))
}
