//! `milsd train-verifier`.

use super::train::{DataArgs, report_skipped, split_heldout};
use super::{check_writable, model_bytes, parse_model};
use anyhow::{Context, Result, bail};
use milsd_core::Model;
use milsd_train::data::{Frame, load_real, real_frame_sized, render_synth_sized};
use milsd_train::verifier::{
    VerifierConfig, collect, export_with_verifier, feature_scales, quantized, train_mlp,
};
use std::path::PathBuf;
use std::time::Instant;

/// Train the LoI verifier on a frozen backbone and write the model with it.
///
/// The backbone's own int8 candidates on the training images (whole frames and their
/// three flips) and on synthetic scenes are labelled at sAP10 (greedy one-to-one), their
/// features pooled as the device pools them, and an MLP trained on them is quantized
/// int8 into the model file's verifier section. Use it with `milsd detect --verify`.
///
/// Examples:
///   milsd train-verifier --york ../shared/data/york-urban --out models/with-verifier.milsd
///   milsd train-verifier --model my.milsd --folder my_images/ --synth 0 --out my-loi.milsd
///   milsd train-verifier --model runs/w1/model.milsd --york ../shared/data/york-urban --heldout 10 --out v.milsd
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// The backbone .milsd model (default: the embedded model); it is not changed.
    #[arg(long)]
    model: Option<PathBuf>,
    #[command(flatten)]
    data: DataArgs,
    /// Labelled images left out, taken from the end as `milsd train --heldout` takes
    /// them (at most a fifth), so that the backbone's held-out images stay unseen by its
    /// verifier too.
    #[arg(long, default_value_t = 0)]
    heldout: usize,
    /// Synthetic scenes added to the training images.
    #[arg(long, default_value_t = 500)]
    synth: usize,
    /// Candidates re-scored per image (the paper: 150; the decoder's whole top-300 measured
    /// better on York Urban).
    #[arg(long, default_value_t = 300)]
    candidates: usize,
    /// Training epochs over the candidates.
    #[arg(long, default_value_t = 60)]
    epochs: usize,
    /// Seed of the synthetic scenes, initialisation and shuffling.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Write the model with its verifier here.
    #[arg(long)]
    out: PathBuf,
    /// Overwrite --out if it exists.
    #[arg(long)]
    force: bool,
}

/// `model`'s file with a verifier trained on the backbone's own candidates in `frames`
/// (progress on stderr).
pub fn with_verifier(model: &Model<'_>, frames: &[Frame], cfg: &VerifierConfig) -> Result<Vec<u8>> {
    let t0 = Instant::now();
    let set = collect(model, frames, cfg).context("collecting candidates")?;
    eprintln!(
        "{} candidates from {} frames ({:.1} % true at sAP10), {:.1} s",
        set.len(),
        frames.len(),
        100.0 * set.positive_rate(),
        t0.elapsed().as_secs_f64()
    );
    if set.is_empty() {
        bail!("the backbone found no candidates on the training images");
    }
    let scales = feature_scales(&set);
    let x = quantized(&set, &scales);
    let device = milsd_train::cpu_device();
    let t1 = Instant::now();
    let (mlp, losses) = train_mlp(&x, &set.y, set.features, cfg, &device);
    eprintln!(
        "trained {} epochs in {:.1} s: loss {:.4} -> {:.4}",
        cfg.epochs,
        t1.elapsed().as_secs_f64(),
        losses.first().copied().unwrap_or(0.0),
        losses.last().copied().unwrap_or(0.0)
    );
    Ok(export_with_verifier(model, &mlp, &scales, &x, cfg)?)
}

/// Run `milsd train-verifier`.
pub fn run(a: Args) -> Result<()> {
    check_writable(&a.out, a.force)?;
    let bytes = model_bytes(a.model.as_deref())?;
    let model = parse_model(&bytes, a.model.as_deref())?;
    let mut cfg = VerifierConfig::for_width(model.width());
    cfg.candidates = a.candidates.clamp(1, milsd_core::format::MAX_CANDIDATES);
    cfg.epochs = a.epochs.max(1);
    cfg.seed = a.seed;
    let (mut samples, mut skipped) = a.data.samples()?;
    split_heldout(&mut samples, a.heldout);
    let real = load_real(&samples, &mut skipped);
    report_skipped(&skipped);
    if real.is_empty() && a.synth == 0 {
        bail!("no training data: give --york, --lcnn/--images, --folder or --synth N");
    }
    // Frames at the model's input size (square, as the trainer makes them).
    let side = model.input_size().0;
    let mut frames: Vec<Frame> = Vec::new();
    for r in &real {
        let f = real_frame_sized(r, side);
        frames.extend(milsd_train::data::flips(&f));
    }
    frames.extend(render_synth_sized(a.seed, a.synth, side));
    let out = with_verifier(&model, &frames, &cfg)?;
    std::fs::write(&a.out, &out).with_context(|| format!("{}: cannot write", a.out.display()))?;
    println!("wrote {} ({} bytes)", a.out.display(), out.len());
    Ok(())
}
