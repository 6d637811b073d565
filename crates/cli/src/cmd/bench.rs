//! `milsd bench`.

use super::detect::{Detector, lsd_segments};
use super::{collect_images, model_bytes, parse_model};
use anyhow::Result;
use milsd_core::DecodeOptions;
use milsd_data::preprocess::{load_image, to_frame, to_gray};
use std::path::PathBuf;
use std::time::Instant;

/// Per-stage host timings of detection (resize, int8 inference, decode) beside the
/// Rust LSD on the same images, in one run; prints the ratio. JPEG decoding is excluded.
///
/// Examples:
///   milsd bench ../shared/data/photos
///   milsd bench photo.jpg --iters 50 --tta
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Images or directories.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// A .milsd model (default: the embedded model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Repetitions per image.
    #[arg(long, default_value_t = 20)]
    iters: usize,
    /// Time the four-view TTA pipeline.
    #[arg(long)]
    tta: bool,
}

/// Run `milsd bench`.
pub fn run(a: Args) -> Result<()> {
    let images = collect_images(&a.inputs)?;
    let bytes = model_bytes(a.model.as_deref())?;
    let model = parse_model(&bytes, a.model.as_deref())?;
    let mut det = Detector::new(&model, a.tta, DecodeOptions { threshold: 0.25, ..Default::default() });
    let iters = a.iters.max(1);
    let (mut pre, mut inf, mut dec, mut lsd, mut n) = (0.0, 0.0, 0.0, 0.0, 0usize);
    for p in &images {
        let gray = to_gray(&load_image(p)?);
        for _ in 0..iters {
            let t0 = Instant::now();
            let frame = to_frame(&gray);
            pre += t0.elapsed().as_secs_f64() * 1e3;
            let (_, i, d) = det.run(&frame)?;
            inf += i;
            dec += d;
            let t1 = Instant::now();
            std::hint::black_box(lsd_segments(&gray)?);
            lsd += t1.elapsed().as_secs_f64() * 1e3;
            n += 1;
        }
    }
    let n = n as f64;
    let total = (pre + inf + dec) / n;
    println!(
        "{} ({}), {} images x {iters}",
        model.name(),
        if a.tta { "TTA x4" } else { "one view" },
        images.len()
    );
    println!("resize to 256x256 {:>8.2} ms", pre / n);
    println!(
        "int8 inference    {:>8.2} ms  ({:.2} GMAC/s)",
        inf / n,
        model.macs() as f64 * if a.tta { 4.0 } else { 1.0 } / (inf / n) / 1e6
    );
    println!("decode            {:>8.2} ms", dec / n);
    println!("milsd total       {:>8.2} ms/frame ({:.1} frames/s)", total, 1e3 / total);
    println!("lsdetect (LSD)    {:>8.2} ms/frame on the full-resolution image", lsd / n);
    println!("ratio lsd/milsd = {:.2}", (lsd / n) / total);
    Ok(())
}
