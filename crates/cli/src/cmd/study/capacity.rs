//! `milsd study capacity`: how accuracy and the held-out loss floor grow with the width
//! multiplier (W = 1, 2, 3, 4: about 25k, 98k, 220k and 390k parameters), each model
//! trained on the same samples with the shipped recipe (the last tenth QAT, int8
//! per-channel), scored by the int8 engine.

use super::table::{Table, saps};
use super::{Pipeline, Study, write};
use crate::plot::save;
use anyhow::Result;
use milsd_data::draw::Pen;
use milsd_data::plot::{Plot, Series, padded_range};
use milsd_train::export::to_float_network;
use milsd_train::model::{NetConfig, ReprName};

/// The widths compared.
pub const WIDTHS: [usize; 4] = [1, 2, 3, 4];
/// One colour per width, in the loss plot (in the order given, repeating after four).
const COLOURS: [[u8; 3]; 4] = [[30, 80, 220], [20, 160, 60], [230, 140, 20], [200, 30, 30]];

/// Parameters of a network: every weight and bias.
pub fn parameters(net: &NetConfig) -> usize {
    net.layers().iter().map(|l| l.out_c * (l.in_c * l.kernel() * l.kernel() + 1)).sum()
}

/// Run the study.
pub fn run(study: &Study, widths: &[usize]) -> Result<()> {
    let mut table = Table::new(&[
        "width",
        "parameters",
        "MACs",
        "samples",
        "training minutes",
        "held-out loss floor (epoch)",
        "final train / held-out loss",
        "sAP5 / 10 / 15 (int8 engine)",
    ]);
    let mut curves = Vec::new();
    let mut epochs = 1.0f64;
    for (i, &width) in widths.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let net = NetConfig::paper(width, ReprName::V6);
        let t = study.model(&format!("width{width}"), study.shipped_recipe(net, 1))?;
        let history = &t.progress.history;
        let floor = history.iter().filter(|h| h.2.is_finite()).min_by(|a, b| a.2.total_cmp(&b.2));
        let last = history.last();
        let s = study.engine_summary_of(&study.int8(&t)?, Pipeline::default())?;
        table.row(vec![
            width.to_string(),
            parameters(&net).to_string(),
            to_float_network(&t.model, &net).macs().to_string(),
            t.samples().to_string(),
            format!("{:.1}", t.progress.seconds / 60.0),
            floor.map_or("-".into(), |h| format!("{:.4} ({})", h.2, h.0)),
            last.map_or("-".into(), |h| format!("{:.4} / {:.4}", h.1, h.2)),
            saps(&s),
        ]);
        epochs = epochs.max(history.len() as f64);
        let points =
            |pick: fn(&(usize, f64, f64)) -> f64| history.iter().map(|h| (h.0 as f64, pick(h))).collect();
        curves.push(Series::line(
            &format!("W={width} train"),
            points(|h| h.1),
            Pen { alpha: 0.45, ..Pen::solid(colour) },
        ));
        curves.push(Series::line(&format!("W={width} held out"), points(|h| h.2), Pen::solid(colour)));
    }
    let range = padded_range(curves.iter().flat_map(|c| c.points.iter().map(|p| p.1)));
    let mut plot = Plot::new("Loss by width", "epoch", "loss", (0.0, epochs), range);
    plot.series = curves;
    save(&study.path("capacity-loss.png"), &plot.render((800, 480)))?;
    let md = format!(
        "# Capacity study\n\n\
         Width multiplier W of the paper's network (v6 head), every model trained on the same \
         samples with the shipped recipe (the last tenth with int8 QAT) and scored by the int8 \
         engine on {} held-out images. The held-out loss is the training loss on the held-out \
         images and up to 32 synthetic scenes, after every epoch; its floor is its lowest value.\n\n{}\n\
         `capacity-loss.png`: loss per epoch, one colour per width in the table's order (blue, \
         green, orange, red), train loss pale, held-out loss solid.\n",
        study.eval.len(),
        table.save_csv(&study.path(""), "capacity")?,
    );
    write(&study.path("capacity.md"), md)?;
    eprintln!("wrote {}", study.path("capacity.md").display());
    Ok(())
}
