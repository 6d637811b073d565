use super::*;
use crate::engine::HeadMaps;
use std::vec;
use std::vec::Vec;

const H: usize = 16;
const W: usize = 16;

/// v6 maps with every value at its zero point (real 0) except the center map at −128.
fn blank(repr: Representation) -> Vec<i8> {
    let c = repr.maps();
    let mut v = vec![0i8; H * W * c];
    for px in 0..H * W {
        v[px * c] = -128;
    }
    v
}

fn maps(data: &[i8], repr: Representation) -> HeadMaps<'_> {
    let mut quant = [(0.05f32, 0i32); 8];
    quant[0] = (0.1, 0); // center logits in [−12.8, 12.7]
    HeadMaps { data, rows: H, height: H, width: W, maps: repr.maps(), quant, representation: repr }
}

fn set(d: &mut [i8], repr: Representation, y: usize, x: usize, m: usize, v: i8) {
    d[(y * W + x) * repr.maps() + m] = v;
}

/// A center value `v` at `(y, x)` with a length of 0.8 cells (v6: horizontal), so that
/// its peak decodes to a line, not a point.
fn peak(d: &mut [i8], repr: Representation, y: usize, x: usize, v: i8) {
    set(d, repr, y, x, 0, v);
    set(d, repr, y, x, 1, 1);
}

/// What the streamed row decoder makes of the maps `d`, fed all rows at once, with room
/// for ten entries.
fn row_decoded(d: &[i8], r: Representation, opts: &DecodeOptions) -> Vec<Segment> {
    let (mut out, mut ranks) = ([Segment::default(); 10], [0i32; 10]);
    let mut rows = RowDecoder::new(&maps(d, r), opts, &mut out, &mut ranks);
    rows.rows(&maps(d, r), H);
    let n = rows.finish();
    out[..n].to_vec()
}

fn centre(s: &Segment) -> (f32, f32) {
    ((s.x1 + s.x2) / 2.0, (s.y1 + s.y2) / 2.0)
}

#[test]
fn plateau_of_equal_values_gives_one_peak() {
    let r = Representation::FClip;
    let mut d = blank(r);
    for (y, x) in [(5, 5), (5, 6), (6, 5), (6, 6)] {
        peak(&mut d, r, y, x, 30);
    }
    let mut out = [Segment::default(); 10];
    let n = decode(&maps(&d, r), &DecodeOptions { subpixel: false, ..Default::default() }, &mut out);
    assert_eq!(n, 1);
    // The first cell in raster order wins: (5, 5), centre (5.5, 5.5).
    assert_eq!(centre(&out[0]), (5.5, 5.5));
    assert_eq!(out[0].score, sigmoid(3.0));
}

#[test]
fn fclip_geometry_and_threshold() {
    let r = Representation::FClip;
    let mut d = blank(r);
    // Peak at (8, 4): logit 2.0 → p 0.88; length 0.25·16 = 4 cells; cos 2θ = 0, sin 2θ = 1
    // → θ = 45°: endpoints (4.5, 8.5) ± 2·(0.7071, 0.7071).
    set(&mut d, r, 8, 4, 0, 20);
    set(&mut d, r, 8, 4, 1, 5); // 5 · 0.05 = 0.25
    set(&mut d, r, 8, 4, 3, 20); // 20 · 0.05 = 1.0
    // A weak peak (p = sigmoid(−3) = 0.047) below the 0.06 threshold.
    peak(&mut d, r, 2, 12, -30);
    let mut out = [Segment::default(); 10];
    let n = decode(&maps(&d, r), &DecodeOptions { subpixel: false, ..Default::default() }, &mut out);
    assert_eq!(n, 1);
    let s = out[0];
    let h = 2.0 * libm::cosf(core::f32::consts::FRAC_PI_4);
    assert!((s.x1 - (4.5 - h)).abs() < 1e-5 && (s.y1 - (8.5 - h)).abs() < 1e-5, "{s:?}");
    assert!((s.x2 - (4.5 + h)).abs() < 1e-5 && (s.y2 - (8.5 + h)).abs() < 1e-5, "{s:?}");
    // Lower the threshold: the weak peak appears second.
    let n = decode(&maps(&d, r), &DecodeOptions { threshold: 0.04, ..Default::default() }, &mut out);
    assert_eq!(n, 2);
    assert!(out[0].score > out[1].score);
}

#[test]
fn top_k_keeps_the_best_and_raster_order_among_ties() {
    let r = Representation::FClip;
    let mut d = blank(r);
    // Isolated peaks: values 10, 40, 40, 20 in raster order.
    for (y, x, v) in [(1, 1, 10), (1, 8, 40), (6, 3, 40), (12, 12, 20)] {
        peak(&mut d, r, y, x, v);
    }
    let mut out = [Segment::default(); 3];
    let n = decode(&maps(&d, r), &DecodeOptions { subpixel: false, ..Default::default() }, &mut out);
    assert_eq!(n, 3);
    let centres: Vec<(f32, f32)> = out.iter().map(centre).collect();
    assert_eq!(centres, vec![(8.5, 1.5), (3.5, 6.5), (12.5, 12.5)]);
}

#[test]
fn a_peak_of_zero_length_is_no_segment_and_leaves_its_place_in_either_decoder() {
    let r = Representation::FClip;
    let mut d = blank(r);
    // The strongest peak predicts length 0 (the length map at its zero point); the
    // three weaker ones are lines, and the best two of them fill a list of two.
    set(&mut d, r, 3, 3, 0, 50);
    peak(&mut d, r, 8, 8, 40);
    peak(&mut d, r, 12, 4, 30);
    peak(&mut d, r, 14, 12, 20);
    let opts = DecodeOptions { subpixel: false, top_k: 2, ..Default::default() };
    let mut out = [Segment::default(); 10];
    let n = decode(&maps(&d, r), &opts, &mut out);
    let centres: Vec<(f32, f32)> = out[..n].iter().map(centre).collect();
    assert_eq!(centres, vec![(8.5, 8.5), (4.5, 12.5)]);
    // The streamed row decoder passes it over too.
    assert_eq!(row_decoded(&d, r, &opts), out[..n]);
}

#[test]
fn a_model_that_links_pieces_ranks_a_third_more_peaks_and_returns_at_most_top_k() {
    let r = Representation::FClip;
    let mut d = blank(r);
    // Two collinear, overlapping pieces of 12.8 cells (horizontal) link into one line,
    // so the list of three holds the two short lines after them, not one.
    for (x, v) in [(6, 50), (9, 45)] {
        set(&mut d, r, 4, x, 0, v);
        set(&mut d, r, 4, x, 1, 16);
    }
    peak(&mut d, r, 10, 3, 40);
    peak(&mut d, r, 12, 12, 30);
    let opts = DecodeOptions { subpixel: false, top_k: 3, link: true, ..Default::default() };
    assert_eq!(opts.peaks(), 4);
    assert_eq!(DecodeOptions { link: false, ..opts }.peaks(), 3);
    let mut out = [Segment::default(); 10];
    let n = decode(&maps(&d, r), &opts, &mut out);
    let centres: Vec<(f32, f32)> = out[..n].iter().map(centre).collect();
    assert_eq!(n, 3, "{:?}", &out[..n]);
    assert_eq!(centres[1..], [(3.5, 10.5), (12.5, 12.5)]);
    assert!(out[0].x1 < 0.5 && out[0].x2 > 15.5, "the linked line {:?}", out[0]);
    // Four short lines, none a piece: four peaks ranked, three returned.
    let mut short = blank(r);
    for (y, x, v) in [(2, 2, 50), (6, 8, 40), (10, 3, 30), (13, 13, 20)] {
        peak(&mut short, r, y, x, v);
    }
    assert_eq!(decode(&maps(&short, r), &opts, &mut [Segment::default(); 10]), 3);
    // A buffer of top_k segments ranks only that many peaks: the last short line is lost.
    let mut three = [Segment::default(); 3];
    assert_eq!(decode(&maps(&d, r), &opts, &mut three), 2);
    // The streamed row decoder ranks as many, given the room.
    assert_eq!(row_decoded(&d, r, &opts), out[..n]);
}

#[test]
fn parabolic_refinement() {
    // Samples of −(x − 0.3)² at −1, 0, 1 → the vertex is at +0.3.
    let f = |x: f32| -(x - 0.3) * (x - 0.3);
    assert!((peaks::parabolic(f(-1.0), f(0.0), f(1.0)) - 0.3).abs() < 1e-6);
    assert_eq!(peaks::parabolic(1.0, 0.0, 1.0), 0.0); // a minimum: no shift
    assert_eq!(peaks::parabolic(0.0, 1.0, 1.9), 1.0); // 0.5·1.9/0.1 = 9.5, clipped to 1
}

#[test]
fn segment_nms_drops_near_duplicates_either_order() {
    let a = Segment { x1: 0.0, y1: 0.0, x2: 10.0, y2: 0.0, score: 0.9 };
    let b = Segment { x1: 10.0, y1: 0.5, x2: 0.0, y2: 0.5, score: 0.8 }; // reversed, 0.5 off
    let c = Segment { x1: 0.0, y1: 5.0, x2: 10.0, y2: 5.0, score: 0.7 };
    let mut v = [a, b, c];
    assert_eq!(suppress_duplicates(&mut v, 1.0), 2);
    assert_eq!(v[..2], [a, c]);
}

#[test]
fn tta_of_flipped_copies_equals_the_original() {
    // Four views of one scene: each view's maps are the original maps flipped, with
    // sin 2θ negated for single-axis flips. Un-flipping and averaging must give back
    // the original segments exactly.
    let r = Representation::FClip;
    let mut d = blank(r);
    set(&mut d, r, 3, 9, 0, 25);
    set(&mut d, r, 3, 9, 1, 8);
    set(&mut d, r, 3, 9, 2, 6);
    set(&mut d, r, 3, 9, 3, -12);
    let original = maps(&d, r);
    let mut buf = vec![0i16; TtaAccumulator::len_for(H, W, 4)];
    let mut acc = TtaAccumulator::new(&mut buf, &original).unwrap();
    for view in View::ALL {
        let mut v = vec![0i8; d.len()];
        for y in 0..H {
            for x in 0..W {
                let (sy, sx) = view.source(y, x, H, W);
                for m in 0..4 {
                    let q = original.q(sy, sx, m);
                    let neg = m == 3 && view.flips_x() != view.flips_y();
                    v[(y * W + x) * 4 + m] = if neg { -q } else { q };
                }
            }
        }
        assert!(acc.add(view, &maps(&v, r)));
    }
    let opts = DecodeOptions::default();
    let (mut a, mut b) = ([Segment::default(); 4], [Segment::default(); 4]);
    let na = decode(&acc, &opts, &mut a);
    let nb = decode(&original, &opts, &mut b);
    assert_eq!((na, &a[..na]), (nb, &b[..nb]));
}

/// v2 swaps its endpoints' maps under an x flip, and each head map has its own scale:
/// a view's x2 displacement lands in the original's x1 in x1's scale. Four views of one
/// segment (values that both scales hold exactly) decode to the segment itself.
#[test]
fn v2_tta_adds_a_swapped_map_in_the_scale_it_lands_in() {
    let r = Representation::CenterDisplacement;
    let mut quant = [(0.05f32, 0i32); 8];
    quant[0] = (0.1, 0);
    quant[3] = (0.08, 0);
    quant[4] = (0.02, 0);
    // Center logit 2.5; displacements (x1, y1, x2, y2) / 16 cells.
    let real = [2.5f32, -0.4, 0.2, 0.4, -0.2];
    let at = |v: &mut [i8], y: usize, x: usize, vals: [f32; 5]| {
        for (m, r) in vals.iter().enumerate() {
            v[(y * W + x) * 5 + m] = libm::roundf(r / quant[m].0) as i8;
        }
    };
    fn map(data: &[i8], quant: [(f32, i32); 8]) -> HeadMaps<'_> {
        let representation = Representation::CenterDisplacement;
        HeadMaps { data, rows: H, height: H, width: W, maps: 5, quant, representation }
    }
    let mut d = blank(r);
    at(&mut d, 6, 7, real);
    let mut buf = vec![0i16; TtaAccumulator::len_for(H, W, 5)];
    let mut acc = TtaAccumulator::new(&mut buf, &map(&d, quant)).unwrap();
    for view in View::ALL {
        // The view sees the segment mirrored: each of its maps is the original's map
        // that lands in it, negated as the flip asks.
        let mut vals = [0f32; 5];
        for (m, v) in vals.iter_mut().enumerate() {
            let src = view.map_source(r, m);
            *v = if view.negates(r, m) { -real[src] } else { real[src] };
        }
        let (y, x) = view.source(6, 7, H, W);
        let mut v = blank(r);
        at(&mut v, y, x, vals);
        assert!(acc.add(view, &map(&v, quant)));
    }
    for (m, want) in real.iter().enumerate() {
        assert!((acc.real(6, 7, m) - want).abs() < 1e-6, "map {m}: {} against {want}", acc.real(6, 7, m));
    }
    let opts = DecodeOptions { subpixel: false, ..Default::default() };
    let (mut a, mut b) = ([Segment::default(); 4], [Segment::default(); 4]);
    let na = decode(&acc, &opts, &mut a);
    let nb = decode(&map(&d, quant), &opts, &mut b);
    assert_eq!((na, &a[..na]), (nb, &b[..nb]));
}

/// `HeadMaps`' fields are public: zero points no parsed model has (far outside i8's
/// range) and extreme values accumulate and decode without a panic, in this debug
/// build too.
#[test]
fn tta_of_maps_with_zero_points_out_of_range_does_not_panic() {
    for r in [Representation::FClip, Representation::CenterDisplacement] {
        let c = if r == Representation::FClip { 4 } else { 5 };
        let mut quant = [(0.05f32, 0i32); 8];
        quant[0] = (0.1, i32::MIN);
        quant[1] = (0.05, 32_767);
        quant[2] = (0.05, -32_768);
        quant[3] = (1e-30, i32::MAX);
        let d: Vec<i8> = (0..H * W * c).map(|i| if i % 3 == 0 { i8::MIN } else { i8::MAX }).collect();
        let m = HeadMaps { data: &d, rows: H, height: H, width: W, maps: c, quant, representation: r };
        let mut buf = vec![0i16; TtaAccumulator::len_for(H, W, c)];
        let mut acc = TtaAccumulator::new(&mut buf, &m).unwrap();
        for view in View::ALL {
            assert!(acc.add(view, &m));
        }
        let mut out = [Segment::default(); 8];
        for n in [
            decode(&m, &DecodeOptions::default(), &mut out),
            decode(&acc, &DecodeOptions::default(), &mut out),
        ] {
            assert!(out[..n].iter().all(|s| [s.x1, s.y1, s.x2, s.y2].iter().all(|v| !v.is_nan())), "{r:?}");
        }
        // Cell (0, 1) holds 127 in map 0, whose zero point is i32::MIN.
        assert!(m.real(0, 1, 0).is_finite() && MapSource::real(&m, 0, 1, 0).is_finite());
    }
}

#[test]
fn heatmap_linker_fits_a_line_of_cells() {
    let r = Representation::Heatmap;
    let mut d = vec![-128i8; H * W];
    for x in 2..12 {
        d[5 * W + x] = 50; // a horizontal run of cells in row 5
    }
    let hm = maps(&d, r);
    let mut scratch = vec![0u16; 2 * H * W];
    let mut out = [Segment::default(); 4];
    let opts = DecodeOptions { threshold: 0.5, ..Default::default() };
    let n = decode_heatmap(&hm, &opts, &mut scratch, &mut out);
    assert_eq!(n, 1);
    let s = out[0];
    let (xa, xb) = (s.x1.min(s.x2), s.x1.max(s.x2));
    assert!((xa - 2.0).abs() < 1e-4 && (xb - 12.0).abs() < 1e-4, "{s:?}");
    assert!((s.y1 - 5.5).abs() < 1e-4 && (s.y2 - 5.5).abs() < 1e-4);
    // Too little scratch: nothing decoded, no panic.
    assert_eq!(decode_heatmap(&hm, &opts, &mut scratch[..10], &mut out), 0);
    // Background cells at probability 0.29 are not line cells, whatever the score cut:
    // at sAP's 0.01 the run is still the one segment, not the whole frame.
    let mut d = vec![-9i8; H * W];
    for x in 2..12 {
        d[5 * W + x] = 50;
    }
    let low = DecodeOptions { threshold: 0.01, ..Default::default() };
    assert_eq!(decode_heatmap(&maps(&d, r), &low, &mut scratch, &mut out), 1);
    assert_eq!(out[0], s);
    // The cut drops segments scoring under it (this one scores sigmoid(5.0)).
    let high = DecodeOptions { threshold: 0.999, ..Default::default() };
    assert_eq!(decode_heatmap(&maps(&d, r), &high, &mut scratch, &mut out), 0);
}
