//! The parser never panics: mutated, truncated and extended model files are either
//! rejected with a `ModelError` or run without panicking. Mutations are tried both
//! raw (the CRC catches them) and with the CRC and length re-sealed, so that the
//! structural validation behind the checksum is exercised too. The file carries an LoI
//! verifier section, and accepted files are run plain and streamed with the verifier.

use milsd_core::format::{CRC_LEN, crc32};
use milsd_core::pipeline::detect;
use milsd_core::stream::{StreamConfig, StreamEngine, StreamPlan};
use milsd_core::{DecodeOptions, Engine, Model, Plan, Representation, Segment};
use milsd_export::network::Arch;
use milsd_export::{FloatNetwork, Pooling, quantize, quantize_verifier, write_model};
use support::dense;

mod support;
use proptest::prelude::*;
use std::sync::OnceLock;

fn valid() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        // A small network keeps each accepted run fast: 32x32 input, W=1.
        let mut net = FloatNetwork::milsd_random(1, Representation::FClip, Arch::Paper, 3);
        net.input = (32, 32);
        let frame: Vec<u8> = (0..32 * 32).map(|i| (i * 7 % 256) as u8).collect();
        let mut q = quantize(&net, &[frame], "fuzz").unwrap();
        // A verifier: (8 + 4 maps) · 4 bins + 4 geometry inputs → 6 → 1.
        let mut seed = 3;
        let mlp = [dense(52, 6, true, &mut seed), dense(6, 1, false, &mut seed)];
        let v = quantize_verifier(
            &mlp,
            &[0.02; 52],
            &[(0.0, 4.0), (-3.0, 3.0)],
            Pooling { candidates: 20, samples: 8, bins: 4, source_layer: 5 },
        )
        .unwrap();
        q.verifier = Some(v);
        write_model(&q).unwrap()
    })
}

/// Recompute the length field and the CRC so that only structural checks remain.
fn reseal(mut b: Vec<u8>) -> Vec<u8> {
    if b.len() < 16 + CRC_LEN {
        return b;
    }
    let len = b.len() as u32;
    b[12..16].copy_from_slice(&len.to_le_bytes());
    let body = b.len() - CRC_LEN;
    let crc = crc32(&b[..body]);
    b[body..].copy_from_slice(&crc.to_le_bytes());
    b
}

fn parse_and_maybe_run(bytes: &[u8]) {
    if let Ok(model) = Model::parse(bytes) {
        let need = Plan::plain(&model).arena_bytes();
        if need > 64 << 20 {
            return; // a legal but huge model: parsing it is the point, not running it
        }
        let mut arena = vec![0u32; need.div_ceil(4)];
        let mut engine = Engine::new(&model, bytemuck::cast_slice_mut(&mut arena)).unwrap();
        let (h, w) = model.input_size();
        let pixels: Vec<u8> = (0..h * w).map(|i| (i * 13 % 251) as u8).collect();
        engine.load_frame(&pixels).unwrap();
        let maps = engine.run().unwrap();
        assert_eq!(maps.data.len(), maps.height * maps.width * maps.maps);
        let opts = DecodeOptions { threshold: 0.0, top_k: 30, verify: true, ..Default::default() };
        let mut out = vec![Segment::default(); 30];
        let mut linker = vec![0u16; 2 * maps.height * maps.width];
        let n = detect(&mut engine, &pixels, &opts, &mut [], &mut linker, &mut out).unwrap();
        assert!(n <= 30);
        let config = StreamConfig { top_k: 30, verify: true, ..Default::default() };
        let need = StreamPlan::new(&model, config).arena_bytes();
        let mut arena = vec![0u32; need.div_ceil(4)];
        let mut streamed = StreamEngine::new(&model, bytemuck::cast_slice_mut(&mut arena), config).unwrap();
        let m = streamed.detect(&pixels, &opts, &mut linker, &mut out).unwrap();
        assert!(m <= 30);
    }
}

#[test]
fn valid_file_parses_and_every_truncation_is_rejected() {
    let b = valid();
    assert!(Model::parse(b).is_ok());
    for n in 0..b.len() {
        assert!(Model::parse(&b[..n]).is_err(), "truncated to {n} bytes was accepted");
    }
}

#[test]
fn a_flipped_byte_is_caught_by_the_checksum() {
    let mut b = valid().to_vec();
    b[200] ^= 0x10;
    assert!(matches!(Model::parse(&b), Err(milsd_core::ModelError::ChecksumMismatch { .. })));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    #[test]
    fn mutated_files_never_panic(edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6), sealed in any::<bool>()) {
        let mut b = valid().to_vec();
        for (i, v) in edits {
            let i = i.index(b.len());
            b[i] = v;
        }
        let b = if sealed { reseal(b) } else { b };
        parse_and_maybe_run(&b);
    }

    #[test]
    fn header_and_table_mutations_never_panic(at in 0usize..(64 + 10 * 48), v in any::<u8>()) {
        let mut b = valid().to_vec();
        b[at] = v;
        parse_and_maybe_run(&reseal(b));
    }

    #[test]
    fn truncated_or_extended_files_never_panic(cut in 0usize..4000, extra in proptest::collection::vec(any::<u8>(), 0..64), sealed in any::<bool>()) {
        let mut b = valid().to_vec();
        b.truncate(cut.min(b.len()));
        b.extend(extra);
        let b = if sealed { reseal(b) } else { b };
        parse_and_maybe_run(&b);
    }
}

#[test]
fn the_header_length_and_the_table_offset_are_checked() {
    use milsd_core::ModelError::BadHeader;
    let mut b = valid().to_vec();
    b[10..12].copy_from_slice(&999u16.to_le_bytes());
    assert_eq!(Model::parse(&reseal(b)).err(), Some(BadHeader { header_len: 999, table: 64 }));
    let mut b = valid().to_vec();
    b[36..40].copy_from_slice(&0xdead_beefu32.to_le_bytes());
    assert_eq!(Model::parse(&reseal(b)).err(), Some(BadHeader { header_len: 64, table: 0xdead_beef }));
}

#[test]
fn dilation_is_versioned() {
    use milsd_core::ModelError::{BadShape, UnsupportedVersion};
    let b = valid().to_vec();
    // Layer 0's record: byte 3 is its dilation (1).
    let dilation = 64 + 3;
    assert_eq!(b[dilation], 1);
    // As version 1: every layer record's byte 3 zero (record 7 is the verifier's, whose
    // byte 3 is the sampled layer).
    let mut v1 = b.clone();
    v1[8..10].copy_from_slice(&1u16.to_le_bytes());
    for r in (0..7).chain(8..10) {
        v1[64 + r * 48 + 3] = 0;
    }
    let set = |version: u16, d: u8| {
        let mut b = if version == 1 { v1.clone() } else { b.clone() };
        b[8..10].copy_from_slice(&version.to_le_bytes());
        b[dilation] = d;
        Model::parse(&reseal(b)).map(|m| m.layer(0).unwrap().spec.dilation)
    };
    // Version 1 kept the byte at 0 and meant dilation 1; it loads, and nothing else does.
    assert_eq!(set(1, 0), Ok(1));
    assert_eq!(set(1, 1), Err(BadShape { layer: 0 }));
    assert_eq!(set(2, 3), Ok(3));
    assert_eq!(set(2, 0), Err(BadShape { layer: 0 }));
    assert_eq!(set(2, 9), Err(BadShape { layer: 0 }));
    assert_eq!(set(3, 3), Ok(3));
    assert_eq!(set(4, 1), Err(UnsupportedVersion { found: 4 }));
    // A 1x1 layer (layer 5) cannot be dilated.
    let mut b5 = b.clone();
    b5[64 + 5 * 48 + 3] = 2;
    assert_eq!(Model::parse(&reseal(b5)).err(), Some(BadShape { layer: 5 }));
}

#[test]
fn branches_are_versioned_and_checked() {
    use milsd_core::ModelError::{ArenaMismatch, BadShape, ShapeChain};
    let b = valid().to_vec();
    let set = |version: u16, edits: &[(usize, u8)]| {
        let mut b = b.clone();
        b[8..10].copy_from_slice(&version.to_le_bytes());
        for &(at, v) in edits {
            b[at] = v;
        }
        Model::parse(&reseal(b)).map(|m| m.layer_count())
    };
    let rec = |i: usize, field: usize| 64 + i * 48 + 40 + field;
    // Before version 3 the bytes were reserved.
    assert_eq!(set(2, &[]), Ok(7));
    assert_eq!(set(2, &[(rec(3, 0), 3)]), Err(BadShape { layer: 3 }));
    // Layer 4 (32 channels in) reading layer 2's output (32 channels, 16x16): a branch
    // that skips layer 3. It parses, and the planner now holds buffer 3 for the whole
    // run, so the recorded arena no longer matches.
    assert!(matches!(set(3, &[(rec(4, 0), 3)]), Err(ArenaMismatch { .. })));
    // Reading the layer before it is written as 0, reading a later one is impossible,
    // and layer 3 (32 channels in at 16x16) cannot read layer 0's output (8 at 16x16).
    assert_eq!(set(3, &[(rec(4, 0), 4)]), Err(ShapeChain { layer: 4 }));
    assert_eq!(set(3, &[(rec(4, 0), 9)]), Err(ShapeChain { layer: 4 }));
    assert_eq!(set(3, &[(rec(3, 0), 1)]), Err(ShapeChain { layer: 3 }));
    // Only a 1x1 takes a context, and its channels must leave some for the main input.
    assert_eq!(set(3, &[(rec(3, 1), 2)]), Err(BadShape { layer: 3 }));
    assert_eq!(set(3, &[(rec(5, 1), 3)]), Err(BadShape { layer: 5 }));
    // A shift without a context, and a shift past 3.
    assert_eq!(set(3, &[(rec(5, 2), 1)]), Err(BadShape { layer: 5 }));
    assert_eq!(set(3, &[(rec(5, 1), 3), (rec(5, 2), 4)]), Err(BadShape { layer: 5 }));
    // The head reads the layer before it.
    assert_eq!(set(3, &[(rec(6, 0), 5)]), Err(ShapeChain { layer: 6 }));
}

#[test]
fn the_shipped_models_load() {
    for (name, pieces) in [
        ("milsd-w1-v6.milsd", false),
        ("milsd-w4-v6.milsd", false),
        ("milsd-w1-v6-long.milsd", true),
        ("milsd-w4-v6-long.milsd", true),
    ] {
        let bytes = std::fs::read(format!("{}/../../models/{name}", env!("CARGO_MANIFEST_DIR"))).unwrap();
        let model = Model::parse(&bytes).unwrap();
        assert!(model.layers().all(|l| l.spec.dilation >= 1), "{name}");
        assert_eq!(model.links_pieces(), pieces, "{name}");
        assert!(model.verifier().is_some(), "{name}");
    }
}
