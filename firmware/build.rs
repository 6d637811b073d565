//! Picks the memory profile, embeds the model and the test frame, sizes the static arena
//! from the model's plan, and runs the same model and frame through milsd-core on the
//! host so that the firmware can check its own output against it bit for bit.
//!
//! Inputs (environment): `MILSD_MODEL` (default `../models/milsd-w1-v6.milsd`),
//! `MILSD_FRAME` (a 65,536-byte frame from `milsd frame`; default: a built-in test
//! pattern), `MILSD_PROFILE` (`f746`, `h7`, `large` or `tiny`; default `f746`),
//! `MILSD_TTA` (`1`: four-view flip TTA through the same arena; default off),
//! `MILSD_BAND` (head rows per band: run row-band streamed; default: the plain plan),
//! `MILSD_VERIFY` (`1`: re-score with the model's LoI verifier).
//! The expectation is always the host's plain run, so a streamed firmware proves the
//! streamed execution bit-identical to the plain one.

use milsd_core::decode::TtaAccumulator;
use milsd_core::pipeline::{Maps, decode_maps, infer};
use milsd_core::stream::{StreamConfig, StreamPlan};
use milsd_core::{DecodeOptions, Engine, Model, Plan, Segment};
use std::fmt::Write as _;
use std::path::PathBuf;

/// Segments the firmware returns without the verifier (with it, the verifier's
/// candidates, as `milsd detect --verify` decodes); its buffer holds the peaks ranked for
/// them (`milsd_core::decode::peaks`: a third more for a model that links pieces).
const TOP_K: usize = 300;

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

fn main() {
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    for v in ["MILSD_MODEL", "MILSD_FRAME", "MILSD_PROFILE", "MILSD_TTA", "MILSD_BAND", "MILSD_VERIFY"] {
        println!("cargo:rerun-if-env-changed={v}");
    }
    let profile = std::env::var("MILSD_PROFILE").unwrap_or_else(|_| "f746".into());
    let memory = format!("memory-{profile}.x");
    let text = std::fs::read_to_string(&memory)
        .unwrap_or_else(|_| panic!("unknown MILSD_PROFILE {profile:?} (f746, h7, large)"));
    std::fs::write(out.join("memory.x"), text).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed={memory}");

    let model_path = std::env::var("MILSD_MODEL").unwrap_or_else(|_| "../models/milsd-w1-v6.milsd".into());
    println!("cargo:rerun-if-changed={model_path}");
    let model_bytes = std::fs::read(&model_path).unwrap_or_else(|e| panic!("{model_path}: {e}"));
    let model = Model::parse(&model_bytes).unwrap_or_else(|e| panic!("{model_path}: {e}"));
    let frame = match std::env::var("MILSD_FRAME") {
        Ok(p) => {
            println!("cargo:rerun-if-changed={p}");
            std::fs::read(&p).unwrap_or_else(|e| panic!("{p}: {e}"))
        }
        Err(_) => (0..256 * 256).map(|i| (((i % 256) ^ (i / 256)) & 0xff) as u8).collect(),
    };
    std::fs::copy(&model_path, out.join("model.milsd")).unwrap();
    std::fs::write(out.join("frame.raw"), &frame).unwrap();

    // The host run: same crate, same kernels, same pipeline, same decoder.
    let tta = std::env::var("MILSD_TTA").is_ok_and(|v| v == "1");
    let head = model.head();
    let tta_len = if tta { TtaAccumulator::len_for(head.out_h, head.out_w, head.spec.out_c) } else { 0 };
    let band: usize = match std::env::var("MILSD_BAND") {
        Ok(v) => v.parse().unwrap_or_else(|_| panic!("MILSD_BAND {v:?}: a number of rows")),
        Err(_) => 0,
    };
    let verify = std::env::var("MILSD_VERIFY").is_ok_and(|v| v == "1");
    if verify && model.verifier().is_none() {
        panic!("MILSD_VERIFY=1: {model_path} has no LoI verifier section");
    }
    let top_k = match (verify, model.verifier()) {
        (true, Some(v)) => v.candidates,
        _ => TOP_K,
    };
    let opts = DecodeOptions { top_k, ..DecodeOptions::for_model(&model) };
    let plain_bytes = Plan::plain(&model).arena_bytes();
    let arena_bytes = match band {
        0 => plain_bytes,
        b => StreamPlan::new(&model, StreamConfig { band_rows: b, tta, top_k, verify }).arena_bytes(),
    };
    let mut arena = vec![0u32; plain_bytes.div_ceil(4)];
    let mut tta_buf = vec![0i16; tta_len];
    let mut engine = Engine::new(&model, bytemuck::cast_slice_mut(&mut arena)).unwrap();
    let maps = infer(&mut engine, &frame, &mut tta_buf).unwrap_or_else(|e| panic!("frame: {e}"));
    let mut segs = vec![Segment::default(); opts.peaks()];
    let n = decode_maps(&maps, &opts, &mut [], &mut segs);
    // The hash covers what was decoded: the int8 maps, or the TTA sums.
    let single = match &maps {
        Maps::Single(m) => Some(fnv1a(bytemuck::cast_slice(m.data))),
        Maps::Tta(_) => None,
    };
    // The TTA sums, once the accumulator borrowing them is gone.
    let hash = single.unwrap_or_else(|| fnv1a(bytemuck::cast_slice(&tta_buf)));
    let n = if verify { engine.verify(&mut segs, n) } else { n };

    let mut rs = String::new();
    writeln!(rs, "/// Arena bytes of the model's plan (plain, or streamed).\npub const ARENA_BYTES: usize = {arena_bytes};")
        .unwrap();
    writeln!(rs, "/// Head rows per band (0: the plain plan).\npub const BAND_ROWS: usize = {band};")
        .unwrap();
    // A camera frame lives in SRAM beside the arena when the arena cannot hold it: the
    // streamed run reads it a row at a time, and TTA reads it once per view.
    let frame_sram = if band > 0 || tta { frame.len() } else { 0 };
    writeln!(rs, "/// Bytes of the SRAM frame buffer (0: the frame is loaded into the arena).\npub const FRAME_SRAM: usize = {frame_sram};").unwrap();
    writeln!(rs, "/// Segments returned.\npub const TOP_K: usize = {top_k};").unwrap();
    writeln!(rs, "/// Capacity of the segment buffer: the peaks ranked.\npub const PEAKS: usize = {};", opts.peaks())
        .unwrap();
    writeln!(rs, "/// Memory profile.\npub const PROFILE: &str = {profile:?};").unwrap();
    writeln!(rs, "/// Four-view TTA.\npub const TTA: bool = {tta};").unwrap();
    writeln!(rs, "/// LoI verifier.\npub const VERIFY: bool = {verify};").unwrap();
    // The streamed plan holds the accumulator in its arena; the plain run takes a buffer.
    let static_tta = if band == 0 { tta_len } else { 0 };
    writeln!(
        rs,
        "/// Static TTA accumulator elements (plain TTA only).\npub const TTA_LEN: usize = {static_tta};"
    )
    .unwrap();
    writeln!(rs, "/// FNV-1a 64 of the host's head maps (or TTA sums).\npub const EXPECTED_MAP_HASH: u64 = {hash:#018x};")
        .unwrap();
    writeln!(rs, "/// The host's segments as f32 bits (x1, y1, x2, y2, score).\npub const EXPECTED_SEGMENTS: [[u32; 5]; {n}] = [").unwrap();
    for s in &segs[..n] {
        writeln!(
            rs,
            "    [{:#x}, {:#x}, {:#x}, {:#x}, {:#x}],",
            s.x1.to_bits(),
            s.y1.to_bits(),
            s.x2.to_bits(),
            s.y2.to_bits(),
            s.score.to_bits()
        )
        .unwrap();
    }
    writeln!(rs, "];").unwrap();
    std::fs::write(out.join("config.rs"), rs).unwrap();
    conformance_models(&out.join("conformance.bin"), arena_bytes);
}

/// Random small networks (odd and multiple-of-4 channel counts, both strides, 1x1 and
/// 3x3, the fused upsample) for the on-target check that the optimised (DSP) kernels
/// equal the reference kernels. Written as `[u32 length][model]…`; each one's plain
/// plan fits the firmware's arena, which it reuses after the main run.
fn conformance_models(path: &std::path::Path, arena_bytes: usize) {
    use milsd_core::{LayerKind, LayerSpec, Representation};
    use milsd_export::{FloatLayer, FloatNetwork, quantize, write_model};
    let mut state = 0x4D49_4C53_445F_4B31u64;
    let mut next = move |n: u64| {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 33) % n
    };
    let mut blob = Vec::new();
    let mut made = 0;
    while made < 8 {
        let (h, w) = (8 + next(17) as usize, 8 + next(17) as usize);
        let depth = 2 + next(4) as usize;
        let mut layers: Vec<FloatLayer> = Vec::new();
        let mut c = 1;
        // Output (h, w) of every layer so far, for contexts.
        let mut sizes: Vec<(usize, usize)> = Vec::new();
        let mut hw = (h, w);
        for i in 0..depth {
            let last = i + 1 == depth;
            let kind = if next(10) < 7 || c == 1 { LayerKind::Conv3x3 } else { LayerKind::Conv1x1 };
            let three = kind == LayerKind::Conv3x3;
            let stride = if three && next(3) == 0 { 2 } else { 1 };
            let upsample = three && stride == 1 && next(5) == 0;
            let dilation = if three && next(3) == 0 { 2 + next(3) as usize } else { 1 };
            let out_c = if last { 4 } else { 1 + next(20) as usize };
            // A 1x1 may read an earlier output as a context: one whose size is this
            // input's at 2^shift coarser (after a stride 2 and an upsampling, say).
            let context = (0..sizes.len()).find_map(|k| {
                let shift = (0..4).find(|&s| sizes[k] == (hw.0.div_ceil(1 << s), hw.1.div_ceil(1 << s)))?;
                (next(2) == 0).then(|| (k, shift, layers[k].spec.out_c))
            });
            let spec = match (kind, context) {
                (LayerKind::Conv3x3, _) => {
                    LayerSpec { upsample, ..LayerSpec::conv3x3(c, out_c, stride, !last) }.dilated(dilation)
                }
                (LayerKind::Conv1x1, Some((k, shift, cc))) => {
                    LayerSpec::conv1x1(c, out_c, !last).with_context(k, shift, cc)
                }
                (LayerKind::Conv1x1, None) => LayerSpec::conv1x1(c, out_c, !last),
            };
            hw = spec.out_size(hw);
            sizes.push(hw);
            let fan_in = spec.weights_per_channel();
            let scale = (6.0 / fan_in as f32).sqrt();
            let weights = (0..out_c * fan_in).map(|_| (next(2001) as f32 / 1000.0 - 1.0) * scale).collect();
            let bias = (0..out_c).map(|_| next(201) as f32 / 1000.0 - 0.1).collect();
            layers.push(FloatLayer { spec, weights, bias });
            c = out_c;
        }
        let net = FloatNetwork { input: (h, w), width: 1, representation: Representation::FClip, layers };
        let frames: Vec<Vec<u8>> =
            (0..2u64).map(|k| (0..h * w).map(|_| next(256) as u8 + k as u8).collect()).collect();
        let Ok(bytes) = quantize(&net, &frames, "conformance").and_then(|q| write_model(&q)) else {
            continue;
        };
        let fits = Model::parse(&bytes).is_ok_and(|m| Plan::plain(&m).arena_bytes() <= arena_bytes);
        if fits {
            blob.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
            blob.extend_from_slice(&bytes);
            while blob.len() % 4 != 0 {
                blob.push(0);
            }
            made += 1;
        }
    }
    // And the context network at 32x32: a branch point and a 1x1 reading a context
    // upsampled x4 (random networks rarely hold a coarser earlier map).
    let mut net =
        FloatNetwork::milsd_random(1, Representation::FClip, milsd_export::network::Arch::Context, 5);
    net.input = (32, 32);
    let frames: Vec<Vec<u8>> =
        (0..2u64).map(|k| (0..32 * 32).map(|_| (next(256) as u8) ^ k as u8).collect()).collect();
    let bytes = quantize(&net, &frames, "conformance").and_then(|q| write_model(&q)).unwrap();
    assert!(Model::parse(&bytes).is_ok_and(|m| Plan::plain(&m).arena_bytes() <= arena_bytes));
    blob.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
    blob.extend_from_slice(&bytes);
    std::fs::write(path, blob).unwrap();
}
