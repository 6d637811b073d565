//! The precision/recall plot of `milsd eval --report`: recall on x, precision on y,
//! one curve per distance threshold (5, 10, 15), named with its AP; the CSV files hold the numbers.

use anyhow::{Context, Result};
use image::RgbImage;
use milsd_data::draw::Pen;
use milsd_data::plot::{Plot, Series};
use milsd_eval::Curve;
use std::path::Path;

/// Draw the curves to a PNG.
pub fn pr_plot(path: &Path, curves: &[Curve]) -> Result<()> {
    let colours = [[30, 80, 220], [20, 160, 60], [220, 40, 40]];
    let mut plot = Plot::new("Precision and recall", "recall", "precision", (0.0, 1.0), (0.0, 1.0));
    plot.series = curves
        .iter()
        .zip(colours)
        .zip([5, 10, 15])
        .map(|((c, colour), t)| {
            let points = c.recall.iter().copied().zip(c.precision.iter().copied()).collect();
            Series::line(&format!("sAP{t} {:.1}", c.ap), points, Pen::solid(colour))
        })
        .collect();
    save(path, &plot.render((640, 640)))
}

/// Write a plot, naming the file on failure.
pub fn save(path: &Path, img: &RgbImage) -> Result<()> {
    img.save(path).with_context(|| format!("{}: cannot write", path.display()))
}
