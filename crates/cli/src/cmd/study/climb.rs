//! `milsd study climb`: the paper's climb figure on the study's data at W=1 under one
//! budget, then our steps after it. Every step is the int8 engine on the held-out images;
//! each changes one thing from the step before:
//!
//! 1. v1 heatmap, 2. v2 endpoints, 3. v6 F-Clip with centre-cell decoding: the float
//!    models of `study quant` (reused when it ran), int8 by PTQ;
//! 4. the shipped recipe's int8 QAT over the last tenth of the same samples;
//! 5. the long schedule: twice the samples;
//! 6. sub-pixel decoding; 7. four-view TTA; 8. the LoI verifier, trained on the model's
//!    own candidates on the training images;
//! 9. the long-lines model (dilated backbone `d321`, piece targets and linking) through
//!    the same pipeline.
//!
//! The paper's grid-alignment and data + flips steps are built into every step here (the
//! 128² grid is aligned with the labels at 256² input, and every model trains with
//! flips on all the study's data), and the photos step is left out: pseudo-labelled
//! photos do not yet help (docs/data.md).

use super::quant::REPRS;
use super::table::{Table, saps};
use super::{Pipeline, Study, Trained, train_verifier_frames, write};
use crate::cmd::train_verifier::with_verifier;
use crate::plot::save;
use anyhow::Result;
use milsd_data::draw::{Pen, Series, plot};
use milsd_export::network::Arch;
use milsd_train::model::{NetConfig, ReprName};
use milsd_train::verifier::VerifierConfig;

/// The model with an LoI verifier, trained once and kept beside the model's run.
fn verified(study: &Study, t: &Trained, bytes: &[u8]) -> Result<Vec<u8>> {
    let path = t.dir.join("with-verifier.milsd");
    if let Ok(b) = std::fs::read(&path) {
        return Ok(b);
    }
    let model = milsd_core::Model::parse(bytes)?;
    let out =
        with_verifier(&model, &train_verifier_frames(study), &VerifierConfig::for_width(model.width()))?;
    write(&path, &out)?;
    Ok(out)
}

/// Run the study.
pub fn run(study: &Study) -> Result<()> {
    let mut table = Table::new(&["step", "change", "model", "samples", "sAP5 / 10 / 15 (int8 engine)"]);
    let mut sap10 = Vec::new();
    let mut step = |change: &str, t: &Trained, bytes: &[u8], p: Pipeline| -> Result<()> {
        let s = study.engine_summary_of(bytes, p)?;
        let name = t.dir.file_name().map_or(String::new(), |n| n.to_string_lossy().into_owned());
        sap10.push(s.sap10);
        table.row(vec![sap10.len().to_string(), change.into(), name, t.samples().to_string(), saps(&s)]);
        Ok(())
    };
    let centre = Pipeline { centre_cell: true, ..Pipeline::default() };
    for repr in REPRS {
        let net = NetConfig::paper(1, repr);
        let name = format!("float-{}", repr.repr().name());
        let t = study.model(&name, study.recipe(net))?;
        let change = match repr {
            ReprName::V1 => "v1 heatmap (int8 PTQ)",
            ReprName::V2 => "v2 center + endpoint displacements",
            ReprName::V6 => "v6 F-Clip, centre-cell decode",
        };
        step(change, &t, &study.int8(&t)?, centre)?;
    }
    let v6 = NetConfig::paper(1, ReprName::V6);
    let qat = study.model("climb-v6-qat", study.shipped_recipe(v6, 1))?;
    step("int8 QAT over the last tenth", &qat, &study.int8(&qat)?, centre)?;
    let long = study.model("climb-v6-long", study.shipped_recipe(v6, 2))?;
    let bytes = study.int8(&long)?;
    step("long schedule: twice the samples", &long, &bytes, centre)?;
    step("sub-pixel decode", &long, &bytes, Pipeline::default())?;
    step("four-view TTA", &long, &bytes, Pipeline { tta: true, ..Pipeline::default() })?;
    let full = Pipeline { tta: true, verify: true, ..Pipeline::default() };
    step("LoI verifier", &long, &verified(study, &long, &bytes)?, full)?;
    let lines = NetConfig { arch: Arch::D321, pieces: true, ..v6 };
    let ll = study.model("climb-long-lines", study.shipped_recipe(lines, 2))?;
    let ll_bytes = study.int8(&ll)?;
    step("long lines: d321 with piece targets and linking", &ll, &verified(study, &ll, &ll_bytes)?, full)?;
    let points: Vec<(f64, f64)> = sap10.iter().enumerate().map(|(i, &v)| ((i + 1) as f64, v)).collect();
    let top = sap10.iter().copied().fold(1.0f64, f64::max);
    let series = [
        Series { points: points.clone(), pen: Pen::solid([30, 80, 220]), dots: false },
        Series { points, pen: Pen::solid([30, 80, 220]), dots: true },
    ];
    let n = sap10.len() as f64;
    save(&study.path("climb.png"), &plot((640, 400), (0.5, n + 0.5), (0.0, top * 1.1), &[], &series))?;
    let md = format!(
        "# The climb\n\n\
         sAP on {} held-out images, the int8 engine at every step; each step changes one thing \
         from the one before (W=1 throughout). The paper's grid-alignment and data + flips \
         steps are part of every step here (the output grid is aligned with the labels at \
         256² input and every model trains with flips on all the data); the photos step is \
         left out.\n\n{}\n`climb.png`: sAP10 per step, left to right.\n",
        study.eval.len(),
        table.save_csv(&study.path(""), "climb")?,
    );
    write(&study.path("climb.md"), md)?;
    eprintln!("wrote {}", study.path("climb.md").display());
    Ok(())
}
