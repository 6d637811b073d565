//! `milsd bench`.

use super::detect::{Detector, lsd_segments};
use super::{collect_images, emit, model_bytes, outln, parse_model};
use anyhow::Result;
use milsd_core::stream::{StreamConfig, StreamEngine, StreamPlan};
use milsd_core::{DecodeOptions, Segment};
use milsd_data::preprocess::{load_image, to_frame, to_gray};
use std::path::PathBuf;
use std::time::Instant;

/// Per-stage host timings of detection (image file decode and grayscale, resize, int8
/// inference, decode), the end-to-end total from the file, the Rust LSD on the same
/// images (on the decoded grayscale image, and end to end from the file), and the
/// row-band streamed pipeline (inference and decode interleaved), in one run; prints
/// the ratios.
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
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..))]
    band: u16,
}

/// Run `milsd bench`.
pub fn run(a: Args) -> Result<()> {
    let images = collect_images(&a.inputs)?;
    let bytes = model_bytes(a.model.as_deref())?;
    let model = parse_model(&bytes, a.model.as_deref())?;
    let opts = DecodeOptions { threshold: 0.25, ..DecodeOptions::for_model(&model) };
    let mut det = Detector::new(model.clone(), a.tta, opts);
    let iters = a.iters.max(1);
    let config = StreamConfig { band_rows: a.band as usize, tta: a.tta, top_k: opts.top_k, verify: false };
    let mut stream_arena = vec![0u32; StreamPlan::new(&model, config).arena_bytes().div_ceil(4)];
    let mut streamer = StreamEngine::new(&model, bytemuck::cast_slice_mut(&mut stream_arena), config)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let head = model.head();
    let mut linker = vec![0u16; 2 * head.out_h * head.out_w];
    let mut segs = vec![Segment::default(); opts.peaks()];
    let (mut pre, mut inf, mut dec, mut lsd, mut stream, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
    let mut file = 0.0;
    for p in &images {
        for _ in 0..iters {
            let tf = Instant::now();
            let gray = to_gray(&load_image(p)?);
            file += tf.elapsed().as_secs_f64() * 1e3;
            let t0 = Instant::now();
            let frame = to_frame(&gray);
            pre += t0.elapsed().as_secs_f64() * 1e3;
            let found = det.run(&frame)?;
            inf += found.inference_ms;
            dec += found.decode_ms;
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
    let (file, total) = (file / n, (pre + inf + dec) / n);
    let mut s = String::new();
    outln!(
        s,
        "{} ({}), {} images x {iters}",
        model.name(),
        if a.tta { "TTA x4" } else { "one view" },
        images.len()
    );
    outln!(s, "image file decode + gray {:>8.2} ms", file);
    outln!(s, "resize to 256x256 {:>15.2} ms", pre / n);
    outln!(
        s,
        "int8 inference    {:>15.2} ms  ({:.2} GMAC/s)",
        inf / n,
        model.macs() as f64 * if a.tta { 4.0 } else { 1.0 } / (inf / n) / 1e6
    );
    outln!(s, "decode            {:>15.2} ms", dec / n);
    outln!(s, "milsd from the gray image  {:>6.2} ms/frame ({:.1} frames/s)", total, 1e3 / total);
    outln!(s, "milsd end to end, from the file {:>6.2} ms/frame", file + total);
    outln!(
        s,
        "streamed, band {:<3} {:>14.2} ms inference + decode (ratio streamed/plain = {:.2})",
        config.band_rows,
        stream / n,
        (stream / n) / ((inf + dec) / n)
    );
    outln!(s, "lsdetect (LSD) on the gray image {:>6.2} ms/frame (full resolution)", lsd / n);
    outln!(s, "lsdetect end to end, from the file {:>6.2} ms/frame", file + lsd / n);
    outln!(s, "ratio lsd/milsd from the gray image = {:.2}", (lsd / n) / total);
    outln!(s, "ratio lsd/milsd end to end = {:.2}", (file + lsd / n) / (file + total));
    emit(&s)
}
