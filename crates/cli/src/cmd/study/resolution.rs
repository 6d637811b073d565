//! `milsd study resolution`: input size against accuracy and memory. The paper's W=1 v6
//! network at inputs of 128 to 384 px (the head's grid is half the input), each trained
//! on the study's samples with the shipped recipe (the last tenth with int8 QAT) from
//! frames made at its size, scored by the int8 engine in the metric's 128² space, beside
//! the exact peaks of its plain and streamed plans.

use super::table::{Table, saps};
use super::{Pipeline, Study, write};
use crate::cmd::memory::report;
use crate::plot::save;
use anyhow::Result;
use image::{Rgb, RgbImage};
use milsd_core::Model;
use milsd_data::draw::Pen;
use milsd_data::plot::{Corner, Plot, Series};
use milsd_train::model::{NetConfig, ReprName};

/// The input sides compared.
pub const SIDES: [usize; 5] = [128, 192, 256, 320, 384];
/// The F746's SRAM.
const F746: usize = 320 * 1024;

/// One input size on the plot: side, sAP10, plain and streamed peaks in KB.
type Point = (f64, f64, f64, f64);

/// Run the study at input `sides`.
pub fn run(study: &Study, sides: &[usize]) -> Result<()> {
    let mut table = Table::new(&[
        "input",
        "grid",
        "MACs per frame",
        "samples",
        "sAP5 / 10 / 15 (int8 engine)",
        "plain peak bytes",
        "streamed peak bytes",
        "streamed fits the F746",
    ]);
    let mut points: Vec<Point> = Vec::new();
    for &side in sides {
        let sized = study.resized(side);
        let net = NetConfig { input: side, ..NetConfig::paper(1, ReprName::V6) };
        let t = sized.model(&format!("input{side}"), sized.shipped_recipe(net, 1))?;
        let bytes = sized.int8(&t)?;
        let model = Model::parse(&bytes)?;
        let r = report(&model, 300, 1);
        let s = sized.engine_summary_of(&bytes, Pipeline::default())?;
        table.row(vec![
            side.to_string(),
            model.head().out_w.to_string(),
            model.macs().to_string(),
            t.samples().to_string(),
            saps(&s),
            r.plain_peak_bytes.to_string(),
            r.streamed_peak_bytes.to_string(),
            if r.streamed_peak_bytes <= F746 { "yes" } else { "no" }.into(),
        ]);
        let kb = |b: usize| b as f64 / 1024.0;
        points.push((side as f64, s.sap10, kb(r.plain_peak_bytes), kb(r.streamed_peak_bytes)));
    }
    let (lo, hi) = points.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let x = (lo - 32.0, hi + 32.0);
    let line = |name: &str, pick: fn(&Point) -> f64, colour| {
        Series::line(
            name,
            points.iter().map(|p| (p.0, pick(p))).collect(),
            Pen { width: 2, ..Pen::solid(colour) },
        )
    };
    let top_sap = points.iter().map(|p| p.1).fold(1.0f64, f64::max) * 1.1;
    let top_kb = points.iter().map(|p| p.2.max(p.3)).fold(F746 as f64 / 1024.0, f64::max) * 1.1;
    let mut accuracy = Plot::new("Accuracy", "input side, px", "sAP10 (int8 engine)", x, (0.0, top_sap));
    accuracy.series = vec![line("sAP10", |p| p.1, [30, 80, 220])];
    accuracy.legend = Corner::BottomRight;
    let accuracy = accuracy.render((480, 400));
    let mut memory = Plot::new("Peak SRAM", "input side, px", "KB", x, (0.0, top_kb));
    memory.series =
        vec![line("plain plan", |p| p.2, [220, 40, 40]), line("streamed plan", |p| p.3, [20, 160, 60])];
    memory.marks = vec![(F746 as f64 / 1024.0, "F746: 320 KB".into())];
    memory.legend = Corner::TopLeft;
    let memory = memory.render((480, 400));
    let mut both = RgbImage::from_pixel(480 * 2 + 8, 400, Rgb([255, 255, 255]));
    image::imageops::overlay(&mut both, &accuracy, 0, 0);
    image::imageops::overlay(&mut both, &memory, 488, 0);
    save(&study.path("resolution.png"), &both)?;
    let md = format!(
        "# Resolution and memory\n\n\
         The paper's W=1 v6 network at each input size, trained on the same samples from \
         frames made at that size (the shipped recipe: the last tenth with int8 QAT), scored \
         by the int8 engine on {} held-out images in the metric's 128² space. Peaks are the \
         exact plans of `milsd memory` (arena, frame, decode state for 300 segments; streamed: \
         one head row per band; the stack is measured on the target).\n\n{}\n\
         `resolution.png`: left, sAP10 (blue) against the input side; right, the plain (red) \
         and streamed (green) peaks in KB against the input side, the dashed line at the \
         F746's 320 KB.\n",
        study.eval.len(),
        table.save_csv(&study.path(""), "resolution")?,
    );
    write(&study.path("resolution.md"), md)?;
    eprintln!("wrote {}", study.path("resolution.md").display());
    Ok(())
}
