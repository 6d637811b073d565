//! Encode → decode round trip of each representation on synthetic segments: the sAP10
//! ceiling of the representation itself on the 128 grid (no network involved).
//! The maps pass through int8 (one scale per map, as the engine's head) before decoding.

use milsd_core::decode::link::PIECE_LEN;
use milsd_core::decode::{DecodeOptions, decode_any};
use milsd_core::{HeadMaps, Representation, Segment};
use milsd_data::Line;
use milsd_data::synth::scene;
use milsd_data::targets::{encode, pieces};
use milsd_eval::{ImageEval, sap};

/// Int8 head maps `[y][x][m]` from target maps `[m][y][x]`; the center (map 0) goes to
/// a logit, as the network predicts it.
fn to_int8(t: &[f32], maps: usize) -> (Vec<i8>, [(f32, i32); 8]) {
    let n = 128 * 128;
    let mut quant = [(1.0f32, 0i32); 8];
    let mut out = vec![0i8; n * maps];
    for m in 0..maps {
        let vals: Vec<f32> = t[m * n..(m + 1) * n]
            .iter()
            .map(|&v| {
                if m == 0 { (v.clamp(1e-4, 1.0 - 1e-4) / (1.0 - v.clamp(1e-4, 1.0 - 1e-4))).ln() } else { v }
            })
            .collect();
        let (lo, hi) = vals.iter().fold((0f32, 0f32), |(a, b), &v| (a.min(v), b.max(v)));
        let (s, zp) = milsd_export::asymmetric(lo, hi);
        quant[m] = (s, zp);
        for (i, v) in vals.iter().enumerate() {
            out[i * maps + m] = ((v / s).round() as i32 + zp).clamp(-128, 127) as i8;
        }
    }
    (out, quant)
}

fn round_trip(repr: Representation, scenes: &[Vec<Line>]) -> f64 {
    round_trip_with(repr, scenes, false)
}

/// The round trip; with `pieces`, the targets cut long lines into pieces and decoding
/// links them (the whole GT lines are what is scored).
fn round_trip_with(repr: Representation, scenes: &[Vec<Line>], with_pieces: bool) -> f64 {
    // Top-1000: the dense York labels have ~700 segments per image.
    let opts = DecodeOptions { threshold: 0.5, top_k: 1000, link: with_pieces, ..Default::default() };
    let images: Vec<ImageEval> = scenes
        .iter()
        .map(|gt| {
            let targets = if with_pieces { pieces(gt, PIECE_LEN) } else { gt.clone() };
            let t = encode(repr, &targets, 128);
            let (data, quant) = to_int8(&t.maps, repr.maps());
            let maps = HeadMaps {
                data: &data,
                rows: 128,
                height: 128,
                width: 128,
                maps: repr.maps(),
                quant,
                representation: repr,
            };
            let mut out = vec![Segment::default(); 1000];
            let mut linker = vec![0u16; 2 * 128 * 128];
            let n = decode_any(&maps, &opts, &mut linker, &mut out);
            ImageEval {
                gt: gt.iter().map(|l| l.map(|v| v as f64)).collect(),
                pred: out[..n].iter().map(|s| [s.x1, s.y1, s.x2, s.y2].map(|v| v as f64)).collect(),
                scores: out[..n].iter().map(|s| s.score as f64).collect(),
            }
        })
        .collect();
    sap(&images, 10.0).ap
}

/// Separated segments: a grid of random segments whose midpoints are ≥ 8 cells apart.
fn separated(seed: u64) -> Vec<Line> {
    let mut v = Vec::new();
    let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut next = || {
        x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (x >> 33) as f32 / (1u64 << 31) as f32
    };
    for gy in 0..8 {
        for gx in 0..8 {
            let (cx, cy) = (8.0 + 16.0 * gx as f32 + 4.0 * next(), 8.0 + 16.0 * gy as f32 + 4.0 * next());
            let (len, th) = (4.0 + 10.0 * next(), std::f32::consts::PI * next());
            let (dx, dy) = (0.5 * len * th.cos(), 0.5 * len * th.sin());
            v.push([cx - dx, cy - dy, cx + dx, cy + dy]);
        }
    }
    v
}

#[test]
fn representation_ceilings_on_separated_segments() {
    let scenes: Vec<Vec<Line>> = (0..4).map(separated).collect();
    let v6 = round_trip(Representation::FClip, &scenes);
    let v2 = round_trip(Representation::CenterDisplacement, &scenes);
    let v1 = round_trip(Representation::Heatmap, &scenes);
    eprintln!("separated segments, sAP10 ceiling: v6 {v6:.1}, v2 {v2:.1}, v1 {v1:.1}");
    // Measured 100 / 100 / 100: apart from each other, every representation recovers
    // segments within the sAP10 radius (int8 geometry and the sub-pixel centre cost
    // little; the linker's PCA fit of a lone cell run is exact to half a cell).
    assert!(v6 >= 95.0 && v2 >= 95.0 && v1 >= 95.0, "v6 {v6} v2 {v2} v1 {v1}");
}

#[test]
fn representation_ceilings_on_synthetic_scenes() {
    // Real scene layouts: segments share endpoints and their centres crowd, which costs
    // the center-based representations (two midpoints in one cell keep one segment).
    let scenes: Vec<Vec<Line>> =
        (0..8).map(|i| scene(3, i, 256).lines.iter().map(|l| l.map(|v| v * 0.5)).collect()).collect();
    let v6 = round_trip(Representation::FClip, &scenes);
    let v2 = round_trip(Representation::CenterDisplacement, &scenes);
    let v1 = round_trip(Representation::Heatmap, &scenes);
    eprintln!("synthetic scenes, sAP10 ceiling: v6 {v6:.1}, v2 {v2:.1}, v1 {v1:.1}");
    // Measured 98.7 / 98.7 / 1.6. The heatmap has no notion of a segment: touching
    // segments (every corner of a room) merge into one component that one PCA line
    // cannot fit, which is why v1 scores ~0 in the paper as well.
    assert!(v6 >= 95.0 && v2 >= 95.0, "v6 {v6} v2 {v2}");
    assert!(v1 <= 20.0, "v1 {v1}");
}

#[test]
fn fclip_ceiling_on_york_urban_test_labels() {
    // The real-data ceiling: centres of different segments collide in one cell, and
    // short dense segments crowd each other's 3x3 peak neighbourhoods. Measured: 83.9 on
    // the Manhattan labels, 64.3 on the dense ones (~700 segments per image).
    let out = york_test_ceilings(false);
    eprintln!("York Urban test, v6 sAP10 ceiling: Manhattan GT {:.1}, dense GT {:.1}", out[0], out[1]);
    assert!(out[0] >= 80.0 && out[1] >= 60.0, "{out:?}");
}

/// The v6 sAP10 ceiling on York Urban test's Manhattan and dense labels.
fn york_test_ceilings(with_pieces: bool) -> Vec<f64> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/york-urban");
    ["manhattan", "line-segment"]
        .iter()
        .map(|gt| {
            let (samples, _) = milsd_data::labels::load_york(&root, gt, "test").unwrap();
            let scenes: Vec<Vec<Line>> =
                samples.iter().map(|s| milsd_data::labels::to_grid(&s.lines, s.width, s.height)).collect();
            round_trip_with(Representation::FClip, &scenes, with_pieces)
        })
        .collect()
}

#[test]
fn piece_targets_with_linking_ceiling_on_york_urban_test_labels() {
    // Long lines encoded as overlapping 16-cell pieces, decoded and linked back: what
    // the long-lines model could reach at best, scored against the whole lines. Measured
    // 75.9 (Manhattan) and 58.0 (dense), against 83.9 and 64.3 for whole-line targets:
    // linking joins some neighbouring collinear lines and leaves some chains in two.
    let out = york_test_ceilings(true);
    eprintln!(
        "York Urban test, v6 pieces + linking sAP10 ceiling: Manhattan GT {:.1}, dense GT {:.1}",
        out[0], out[1]
    );
    assert!(out[0] >= 73.0 && out[1] >= 55.0, "{out:?}");
}
