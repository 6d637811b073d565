//! `milsd bench`.

use super::detect::{Detector, lsd_segments};
use super::{collect_images, model_bytes, parse_model};
use anyhow::Result;
use milsd_core::stream::{StreamConfig, StreamEngine, StreamPlan};
use milsd_core::{DecodeOptions, Segment};
use milsd_data::preprocess::{load_image, to_frame, to_gray};
use std::path::PathBuf;
use std::time::Instant;

/// Per-stage host timings of detection (resize, int8 inference, decode) beside the
/// Rust LSD on the same images, and the row-band streamed pipeline (inference and
/// decode interleaved), in one run; prints the ratios. JPEG decoding is excluded.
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
    /// Head rows per band of the streamed run.
    #[arg(long, default_value_t = 1)]
    band: usize,
}

/// Run `milsd bench`.
pub fn run(a: Args) -> Result<()> {
    let images = collect_images(&a.inputs)?;
    let bytes = model_bytes(a.model.as_deref())?;
    let model = parse_model(&bytes, a.model.as_deref())?;
    let opts = DecodeOptions { threshold: 0.25, ..Default::default() };
    let mut det = Detector::new(&model, a.tta, opts);
    let iters = a.iters.max(1);
    let config = StreamConfig { band_rows: a.band.max(1), tta: a.tta, top_k: opts.top_k, verify: false };
    let mut stream_arena = vec![0u32; StreamPlan::new(&model, config).arena_bytes().div_ceil(4)];
    let mut streamer = StreamEngine::new(&model, bytemuck::cast_slice_mut(&mut stream_arena), config)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let head = model.head();
    let mut linker = vec![0u16; 2 * head.out_h * head.out_w];
    let mut segs = vec![Segment::default(); opts.top_k];
    let (mut pre, mut inf, mut dec, mut lsd, mut stream, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
    for p in &images {
        let gray = to_gray(&load_image(p)?);
        for _ in 0..iters {
            let t0 = Instant::now();
            let frame = to_frame(&gray);
            pre += t0.elapsed().as_secs_f64() * 1e3;
            let (_, i, d) = det.run(&frame)?;
            inf += i;
            dec += d;
            let t2 = Instant::now();
            std::hint::black_box(
                streamer.detect(&frame, &opts, &mut linker, &mut segs).map_err(|e| anyhow::anyhow!("{e}"))?,
            );
            stream += t2.elapsed().as_secs_f64() * 1e3;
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
    println!(
        "streamed, band {:<3} {:>7.2} ms inference + decode (ratio streamed/plain = {:.2})",
        config.band_rows,
        stream / n,
        (stream / n) / ((inf + dec) / n)
    );
    println!("lsdetect (LSD)    {:>8.2} ms/frame on the full-resolution image", lsd / n);
    println!("ratio lsd/milsd = {:.2}", (lsd / n) / total);
    Ok(())
}
