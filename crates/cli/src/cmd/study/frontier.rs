//! `milsd study frontier`: accuracy against peak SRAM and compute, for every model the
//! studies in the same `--out` trained that the int8 engine runs (the int8 per-channel
//! ones), one view and with four-view TTA. It trains nothing: run the other studies
//! first.

use super::table::{Table, saps};
use super::{Study, write};
use crate::cmd::memory::report;
use crate::plot::save;
use anyhow::{Result, bail};
use milsd_core::Model;
use milsd_data::draw::Pen;
use milsd_data::plot::{Plot, Series};

/// The F746's SRAM, the line on the memory plot.
const F746: f64 = 320.0 * 1024.0;
const BLUE: [u8; 3] = [30, 80, 220];
const RED: [u8; 3] = [220, 40, 40];

/// Run the study.
pub fn run(study: &Study) -> Result<()> {
    let models = study.finished()?;
    if models.is_empty() {
        bail!(
            "{}: no finished int8 per-channel models here: run `milsd study quant` or `capacity` first",
            study.path("models").display()
        );
    }
    let mut table = Table::new(&[
        "model",
        "parameters",
        "pipeline",
        "sAP5 / 10 / 15 (int8 engine)",
        "MACs per frame",
        "plain peak bytes",
        "streamed peak bytes (1 head row per band)",
    ]);
    // (sAP10, streamed peak, MACs) per pipeline: one view, TTA.
    let mut points = [Vec::new(), Vec::new()];
    for (name, t) in &models {
        let bytes = study.int8(t)?;
        let model = Model::parse(&bytes)?;
        let r = report(&model, 300, 1);
        for (k, tta) in [false, true].into_iter().enumerate() {
            let s = study.engine_summary_of(&bytes, super::Pipeline { tta, ..Default::default() })?;
            let macs = model.macs() * if tta { 4 } else { 1 };
            let (plain, streamed) = if tta {
                (r.plain_peak_tta_bytes, r.streamed_peak_tta_bytes)
            } else {
                (r.plain_peak_bytes, r.streamed_peak_bytes)
            };
            table.row(vec![
                name.clone(),
                model.parameters().to_string(),
                if tta { "four-view TTA" } else { "one view" }.into(),
                saps(&s),
                macs.to_string(),
                plain.to_string(),
                streamed.to_string(),
            ]);
            points[k].push((s.sap10, streamed as f64, macs as f64));
        }
    }
    let all = || points.iter().flatten();
    let range = |v: Vec<f64>| v.iter().fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    let (x0, x1) = range(all().map(|p| p.0).collect());
    let (b0, b1) = range(all().map(|p| p.1).chain([F746]).collect());
    let (m0, m1) = range(all().map(|p| p.2).collect());
    let pad = |(a, b): (f64, f64)| (a - 0.05 * (b - a).max(1e-9), b + 0.05 * (b - a).max(1e-9));
    let dots = |k: usize, pick: fn(&(f64, f64, f64)) -> f64| {
        let points = points[k].iter().map(|p| (p.0, pick(p))).collect();
        Series::dots(["one view", "four-view TTA"][k], points, Pen::solid([BLUE, RED][k]))
    };
    let mut sram = Plot::new(
        "Accuracy and memory",
        "sAP10",
        "streamed peak SRAM, bytes",
        pad((x0, x1)),
        pad((0.0, b1.max(b0))),
    );
    sram.series = vec![dots(0, |p| p.1), dots(1, |p| p.1)];
    sram.marks = vec![(F746, "F746: 320 KB".into())];
    save(&study.path("frontier-sram.png"), &sram.render((640, 480)))?;
    let mut compute =
        Plot::new("Accuracy and compute", "sAP10", "MACs per frame", pad((x0, x1)), pad((0.0, m1.max(m0))));
    compute.series = vec![dots(0, |p| p.2), dots(1, |p| p.2)];
    save(&study.path("frontier-macs.png"), &compute.render((640, 480)))?;
    let md = format!(
        "# Frontier\n\n\
         Every int8 per-channel model the studies in this directory trained, scored by the int8 \
         engine on {} held-out images (sub-pixel decoding), one view and with four-view TTA. \
         Compute is the engine's multiply-accumulates per frame (TTA: four views), not \
         instructions: the Cortex-M7 instruction counts come from the firmware under QEMU \
         (`firmware/run.sh`). Peaks are the exact plans of `milsd memory` (arena, frame, \
         decode state for 300 segments; the stack is measured on the target).\n\n{}\n\
         `frontier-sram.png`: sAP10 (x) against the streamed peak in bytes (y), one view blue, \
         TTA red, the dashed line at the F746's 320 KB. `frontier-macs.png`: sAP10 against \
         MACs per frame, same colours.\n",
        study.eval.len(),
        table.save_csv(&study.path(""), "frontier")?,
    );
    write(&study.path("frontier.md"), md)?;
    eprintln!("wrote {}", study.path("frontier.md").display());
    Ok(())
}
