//! `cargo +nightly fuzz run parse_model CORPUS`: any bytes either fail to parse with a
//! `ModelError`, or give a model that the plain and the streamed engines run, with and
//! without TTA and the verifier, without panicking.
//!
//! The fuzzer's bytes get their length field and CRC-32 recomputed before parsing, so
//! mutations reach the structural checks and the engines instead of stopping at the
//! checksum; start it from the small seed models of
//! `cargo run --release -p milsd-export --example fuzz_seeds -- CORPUS`. Every 2^16
//! inputs it prints how many were accepted (reached the engines).
#![no_main]

use libfuzzer_sys::fuzz_target;
use milsd_core::decode::peaks;
use milsd_core::pipeline::detect;
use milsd_core::stream::{StreamConfig, StreamEngine, StreamPlan};
use milsd_core::{DecodeOptions, Engine, Model, Plan, Segment};
use std::sync::atomic::{AtomicU64, Ordering};

/// Models of more multiply-accumulates are only parsed: running them would make each
/// input slow. The seeds have 0.01 to 0.8 M: the W=1 seeds of 8x8 input and every
/// narrow seed run, the larger W=1 seeds are only parsed.
const MAX_MACS: u64 = 120_000;
const TOP_K: usize = 30;

static INPUTS: AtomicU64 = AtomicU64::new(0);
static ACCEPTED: AtomicU64 = AtomicU64::new(0);

/// The file with its length field (bytes 12..16) and trailing CRC-32 made consistent.
fn sealed(data: &[u8]) -> Vec<u8> {
    let mut b = data.to_vec();
    if b.len() >= 20 {
        let len = b.len() as u32;
        b[12..16].copy_from_slice(&len.to_le_bytes());
        let body = b.len() - 4;
        let crc = milsd_core::format::crc32(&b[..body]);
        b[body..].copy_from_slice(&crc.to_le_bytes());
    }
    b
}

/// The plain engine with and without TTA and the verifier.
fn run_plain(model: &Model<'_>, pixels: &[u8]) {
    let need = Plan::plain(model).arena_bytes();
    let mut arena = vec![0u32; need.div_ceil(4)];
    let Ok(mut engine) = Engine::new(model, bytemuck::cast_slice_mut(&mut arena)) else { return };
    let head = model.head();
    let cells = head.out_h * head.out_w;
    let mut tta = vec![0i16; milsd_core::decode::TtaAccumulator::len_for(head.out_h, head.out_w, head.spec.out_c)];
    let mut linker = vec![0u16; 2 * cells];
    // Room for every peak the decoder ranks (a model that links pieces ranks more).
    let mut out = vec![Segment::default(); peaks(TOP_K, true)];
    for (verify, with_tta) in [(false, false), (true, true)] {
        let opts = DecodeOptions { threshold: 0.0, top_k: TOP_K, verify, ..DecodeOptions::for_model(model) };
        let tta: &mut [i16] = if with_tta { &mut tta } else { &mut [] };
        let n = detect(&mut engine, pixels, &opts, tta, &mut linker, &mut out);
        assert!(n.is_ok_and(|n| n <= TOP_K));
    }
}

/// The streamed engine at two band heights, with and without TTA and the verifier.
fn run_streamed(model: &Model<'_>, pixels: &[u8]) {
    let head = model.head();
    let mut linker = vec![0u16; 2 * head.out_h * head.out_w];
    let mut out = vec![Segment::default(); peaks(TOP_K, true)];
    for (band_rows, tta, verify) in [(1, true, true), (2, false, false)] {
        let config = StreamConfig { band_rows, tta, top_k: TOP_K, verify };
        let need = StreamPlan::new(model, config).arena_bytes();
        let mut arena = vec![0u32; need.div_ceil(4)];
        let Ok(mut engine) = StreamEngine::new(model, bytemuck::cast_slice_mut(&mut arena), config) else {
            continue;
        };
        let opts = DecodeOptions { threshold: 0.0, top_k: TOP_K, verify, ..DecodeOptions::for_model(model) };
        let n = engine.detect(pixels, &opts, &mut linker, &mut out);
        assert!(n.is_ok_and(|n| n <= TOP_K));
    }
}

fuzz_target!(|data: &[u8]| {
    let inputs = INPUTS.fetch_add(1, Ordering::Relaxed) + 1;
    let bytes = sealed(data);
    if let Ok(model) = Model::parse(&bytes)
        && model.macs() <= MAX_MACS
    {
        ACCEPTED.fetch_add(1, Ordering::Relaxed);
        let (h, w) = model.input_size();
        let pixels: Vec<u8> = (0..h * w).map(|i| (i * 13 % 251) as u8).collect();
        run_plain(&model, &pixels);
        run_streamed(&model, &pixels);
    }
    if inputs.is_multiple_of(1 << 16) {
        eprintln!("milsd: {inputs} inputs, {} reached the engines", ACCEPTED.load(Ordering::Relaxed));
    }
});
