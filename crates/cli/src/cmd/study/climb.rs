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
//!    the same pipeline;
//! 10. with `--pseudo`, real photographs: step 9's model and schedule with pseudo-labelled
//!     photos as a share of its real samples (`--pseudo-fraction`), its verifier trained
//!     as step 9's on the labelled images.
//!
//! Beside sAP, each step's coverage (Q1) and noise suppression (Q2) at `milsd detect`'s
//! default score (`milsd_eval::coverage`): so every representation has them.
//!
//! The paper's grid-alignment and data + flips steps are built into every step here (the
//! 128² grid is aligned with the labels at 256² input, and every model trains with
//! flips on all the study's data).

use super::quant::REPRS;
use super::table::{Table, saps};
use super::{Pipeline, Study, Trained, train_verifier_frames, write};
use crate::cmd::train_verifier::with_verifier;
use crate::plot::save;
use anyhow::Result;
use milsd_data::draw::Pen;
use milsd_data::plot::{Corner, Plot, Series};
use milsd_eval::by_length::DEFAULT_SCORE;
use milsd_eval::coverage::{Coverage, coverage};
use milsd_eval::summary;
use milsd_export::network::Arch;
use milsd_train::model::{NetConfig, ReprName};
use milsd_train::training::TrainConfig;
use milsd_train::verifier::VerifierConfig;

/// The model with an LoI verifier, trained once and kept beside the model's run.
pub fn verified(study: &Study, t: &Trained, bytes: &[u8]) -> Result<Vec<u8>> {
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

/// Step 5's model: v6 at W=1, the shipped recipe on twice the study's samples. Steps 6
/// to 8 run it through more of the pipeline; `study figures` draws step 8.
pub fn long_schedule(study: &Study) -> Result<Trained> {
    study.model("climb-v6-long", study.shipped_recipe(NetConfig::paper(1, ReprName::V6), 2))
}

/// Q1 and Q2 as one cell, in percent; a dash where there is nothing to share out (no
/// ground truth, or nothing detected at the score).
fn q1_q2(c: &Coverage) -> String {
    let pct = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{:.1} %", 100.0 * v));
    format!("{} / {}", pct(c.q1), pct(c.q2))
}

/// Run the study.
pub fn run(study: &Study) -> Result<()> {
    let mut table = Table::new(&[
        "step",
        "change",
        "model",
        "samples",
        "sAP5 / 10 / 15 (int8 engine)",
        &format!("Q1 / Q2 (score >= {DEFAULT_SCORE})"),
    ]);
    // Per step: its short name on the plot, and sAP5, sAP10, sAP15.
    let mut steps: Vec<(&str, [f64; 3])> = Vec::new();
    let mut step =
        |short: &'static str, change: &str, t: &Trained, bytes: &[u8], p: Pipeline| -> Result<()> {
            let images = study.engine_images_of(bytes, p)?;
            let s = summary(&images);
            let name = t.dir.file_name().map_or(String::new(), |n| n.to_string_lossy().into_owned());
            steps.push((short, [s.sap5, s.sap10, s.sap15]));
            let cells = vec![
                steps.len().to_string(),
                change.into(),
                name,
                t.samples().to_string(),
                saps(&s),
                q1_q2(&coverage(&images, DEFAULT_SCORE)),
            ];
            table.row(cells);
            Ok(())
        };
    let centre = Pipeline { centre_cell: true, ..Pipeline::default() };
    for repr in REPRS {
        let net = NetConfig::paper(1, repr);
        let name = format!("float-{}", repr.repr().name());
        let t = study.model(&name, study.recipe(net))?;
        let (short, change) = match repr {
            ReprName::V1 => ("v1", "v1 heatmap (int8 PTQ)"),
            ReprName::V2 => ("v2", "v2 center + endpoint displacements"),
            ReprName::V6 => ("F-Clip", "v6 F-Clip, centre-cell decode"),
        };
        step(short, change, &t, &study.int8(&t)?, centre)?;
    }
    let v6 = NetConfig::paper(1, ReprName::V6);
    let qat = study.model("climb-v6-qat", study.shipped_recipe(v6, 1))?;
    step("QAT", "int8 QAT over the last tenth", &qat, &study.int8(&qat)?, centre)?;
    let long = long_schedule(study)?;
    let bytes = study.int8(&long)?;
    step("long", "long schedule: twice the samples", &long, &bytes, centre)?;
    step("sub-px", "sub-pixel decode", &long, &bytes, Pipeline::default())?;
    step("TTA", "four-view TTA", &long, &bytes, Pipeline { tta: true, ..Pipeline::default() })?;
    let full = Pipeline { tta: true, verify: true, ..Pipeline::default() };
    step("LoI", "LoI verifier", &long, &verified(study, &long, &bytes)?, full)?;
    let lines = NetConfig { arch: Arch::D321, pieces: true, ..v6 };
    let ll = study.model("climb-long-lines", study.shipped_recipe(lines, 2))?;
    let ll_bytes = study.int8(&ll)?;
    step(
        "lines",
        "long lines: d321 with piece targets and linking",
        &ll,
        &verified(study, &ll, &ll_bytes)?,
        full,
    )?;
    let photos = study.with_photos();
    if let Some(photos) = &photos {
        let share = photos.train.pseudo_fraction;
        let recipe = TrainConfig {
            real_fraction: photos.train.real_fraction,
            pseudo_fraction: share,
            ..study.shipped_recipe(lines, 2)
        };
        let ph = photos.model("climb-photos", recipe)?;
        let change = format!("real photographs: pseudo-labelled, {:.0} % of real samples", 100.0 * share);
        step("photos", &change, &ph, &verified(study, &ph, &study.int8(&ph)?)?, full)?;
    }
    let top = steps.iter().flat_map(|s| s.1).fold(1.0f64, f64::max);
    let n = steps.len() as f64;
    let mut plot = Plot::new(
        "The climb (int8 engine, held-out images)",
        "step",
        "sAP",
        (0.5, n + 0.5),
        (0.0, top * 1.1),
    );
    plot.x_ticks = steps.iter().enumerate().map(|(i, s)| ((i + 1) as f64, s.0.to_string())).collect();
    plot.legend = Corner::TopLeft;
    for (k, (name, colour)) in
        [("sAP5", [220, 40, 40]), ("sAP10", [30, 80, 220]), ("sAP15", [20, 160, 60])].into_iter().enumerate()
    {
        let points: Vec<(f64, f64)> =
            steps.iter().enumerate().map(|(i, s)| ((i + 1) as f64, s.1[k])).collect();
        plot.series.push(Series::line(name, points.clone(), Pen::solid(colour)));
        plot.series.push(Series::dots("", points, Pen::solid(colour)));
    }
    save(&study.path("climb.png"), &plot.render((720, 420)))?;
    let photos_note = match &photos {
        Some(_) => {
            "the last step adds the pseudo-labelled photos of `--pseudo` to the long-lines \
                    model's training data"
        }
        None => "without `--pseudo` the photos step is left out",
    };
    let md = format!(
        "# The climb\n\n\
         sAP on {} held-out images, the int8 engine at every step; each step changes one thing \
         from the one before (W=1 throughout). The paper's grid-alignment and data + flips \
         steps are part of every step here (the output grid is aligned with the labels at \
         256² input and every model trains with flips on all the data); {photos_note}. \
         Q1 (coverage): the share of ground-truth line cells of the 128² grid \
         within 1 cell of a detection scored at least {DEFAULT_SCORE}; Q2 (noise \
         suppression): the share of those detections' cells within 1 cell of ground \
         truth.\n\n{}\n`climb.png`: sAP5, sAP10 and sAP15 per step, left to right.\n",
        study.eval.len(),
        table.save_csv(&study.path(""), "climb")?,
    );
    write(&study.path("climb.md"), md)?;
    eprintln!("wrote {}", study.path("climb.md").display());
    Ok(())
}
