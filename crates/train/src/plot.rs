//! The loss plot written after every epoch: train loss blue, held-out loss red, against
//! the epoch; the numbers are also in metrics.csv.

use milsd_data::draw::Pen;
use milsd_data::plot::{Plot, Series, padded_range};
use std::path::Path;

/// Train and held-out loss per epoch as a PNG.
pub fn loss_plot(path: &Path, history: &[(usize, f64, f64)]) -> Result<(), String> {
    let max_e = history.iter().map(|h| h.0).max().unwrap_or(1).max(1) as f64;
    let range = padded_range(history.iter().flat_map(|h| [h.1, h.2]));
    let series = |name, pick: fn(&(usize, f64, f64)) -> f64, colour| {
        Series::line(name, history.iter().map(|h| (h.0 as f64, pick(h))).collect(), Pen::solid(colour))
    };
    let mut plot = Plot::new("Training loss", "epoch", "loss", (0.0, max_e), range);
    plot.series = vec![series("train", |h| h.1, [30, 80, 220]), series("held out", |h| h.2, [220, 40, 40])];
    plot.render((800, 480)).save(path).map_err(|e| e.to_string())
}
