//! `milsd score-run`.

use anyhow::Result;
use milsd_core::DecodeOptions;
use milsd_data::labels::{load_lcnn, read_subset};
use milsd_train::data::{load_real, real_frame};
use milsd_train::evaluate::evaluate;
use milsd_train::quant::QuantScheme;
use milsd_train::training::load_checkpoint;
use std::path::PathBuf;

/// sAP of a training run's float model (and its fake-quant twin) on labelled images,
/// decoded by the same core decoder as the int8 engine. Compare with the exported
/// int8 model through `milsd detect --format lcnn` and `milsd eval`.
///
/// Example:
///   milsd score-run --run runs/w1 --gt york/manhattan.json --images york/images --subset york/split.json:test
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Training run directory.
    #[arg(long)]
    run: PathBuf,
    /// Ground truth (L-CNN layout).
    #[arg(long)]
    gt: PathBuf,
    /// Directory of the images.
    #[arg(long)]
    images: PathBuf,
    /// Only these images (JSON list or FILE:KEY).
    #[arg(long)]
    subset: Option<String>,
    /// Most segments per image.
    #[arg(long, default_value_t = 300)]
    top_k: usize,
}

/// Run `milsd score-run`.
pub fn run(a: Args) -> Result<()> {
    let config = super::run_config(&a.run)?;
    let (model, quant) = load_checkpoint(&a.run, &config)?;
    let subset = a.subset.as_deref().map(read_subset).transpose()?;
    let (samples, mut skipped) = load_lcnn(&a.gt, &a.images, subset.as_deref())?;
    let frames: Vec<_> = load_real(&samples, &mut skipped).iter().map(real_frame).collect();
    for s in &skipped {
        eprintln!("skipped {}: {}", s.path, s.reason);
    }
    let opts =
        DecodeOptions { threshold: 0.01, top_k: a.top_k, link: config.net.pieces, ..Default::default() };
    let device = milsd_train::Device::flex();
    let repr = config.net.repr.repr();
    let f = evaluate(&model, &frames, repr, &device, None, &opts);
    println!(
        "fp32        sAP5 {:.1}  sAP10 {:.1}  sAP15 {:.1}  ({} images)",
        f.sap5, f.sap10, f.sap15, f.images
    );
    if let Some(fq) = &quant {
        let q = evaluate(&model, &frames, repr, &device, Some((fq, QuantScheme::DEPLOYED)), &opts);
        println!("fake-quant  sAP5 {:.1}  sAP10 {:.1}  sAP15 {:.1}", q.sap5, q.sap10, q.sap15);
    }
    Ok(())
}
