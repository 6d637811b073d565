//! The host detector's views for other runtimes: every layer's int8 output, and the
//! decoding of head maps computed elsewhere, against the engine's own run.

use milsd_core::{DecodeOptions, Model};
use milsd_data::detector::{Detector, MapsError};
use milsd_data::preprocess::load_frame;

const MODELS: [&[u8]; 2] = [
    include_bytes!("../../../models/milsd-w1-v6.milsd"),
    include_bytes!("../../../models/milsd-w1-v6-long.milsd"),
];

fn photo_frame() -> Vec<u8> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/photos/home.jpg");
    load_frame(std::path::Path::new(path)).unwrap().0
}

#[test]
fn layer_outputs_end_in_the_engines_maps_and_decode_to_its_segments() {
    let frame = photo_frame();
    for bytes in MODELS {
        let model = Model::parse(bytes).unwrap();
        let opts =
            DecodeOptions { threshold: 0.01, link: model.links_pieces(), ..DecodeOptions::for_model(&model) };
        let mut det = Detector::new(model.clone(), false, opts);
        let layers = det.layer_outputs(&frame).unwrap();
        assert_eq!(layers.len(), model.layer_count());
        for (out, layer) in layers.iter().zip(model.layers()) {
            assert_eq!(out.len(), layer.output_bytes());
        }
        let want = det.run(&frame).unwrap().segments;
        assert!(want.len() > 50, "{} segments", want.len());
        let got = det.decode_real(&det.head_maps_real(&frame).unwrap()).unwrap();
        assert_eq!(got, want);
    }
}

#[test]
fn maps_of_the_wrong_size_or_with_nan_are_refused() {
    let model = Model::parse(MODELS[0]).unwrap();
    let mut det = Detector::new(model, false, DecodeOptions::default());
    let err = det.decode_real(&[0.0; 10]).unwrap_err();
    assert_eq!(err, MapsError::Size { expected: 4 * 128 * 128, found: 10, maps: 4, height: 128, width: 128 });
    let mut maps = vec![0.0f32; 4 * 128 * 128];
    maps[2 * 128 * 128 + 5 * 128 + 7] = f32::NAN;
    assert_eq!(det.decode_real(&maps).unwrap_err(), MapsError::NonFinite { map: 2, y: 5, x: 7 });
    assert!(det.layer_outputs(&[0u8; 100]).is_err());
    let model = Model::parse(MODELS[0]).unwrap();
    let opts =
        milsd_data::detector::decode_options(&model, DecodeOptions::default(), true, 0.25, 300).unwrap();
    let mut verifying = Detector::new(model, false, opts);
    assert_eq!(verifying.decode_real(&vec![0.0; 4 * 128 * 128]).unwrap_err(), MapsError::Verifier);
}

/// A model of another input size (160 rows, 192 columns): the host detector makes its
/// frame at that size and scales its head's grid (80x96) back to the image's pixels.
#[test]
fn a_model_of_another_input_size_detects_in_image_pixels() {
    use milsd_export::network::Arch;
    use milsd_export::{FloatNetwork, quantize, write_model};
    let mut net = FloatNetwork::milsd_random(1, milsd_core::Representation::FClip, Arch::Paper, 5);
    net.input = (160, 192);
    let calibration: Vec<u8> = (0..160 * 192).map(|i| (i * 7 % 251) as u8).collect();
    let bytes = write_model(&quantize(&net, &[calibration], "160x192").unwrap()).unwrap();
    let model = Model::parse(&bytes).unwrap();
    assert_eq!((model.head().out_h, model.head().out_w), (80, 96));
    let opts = DecodeOptions { threshold: 0.0, ..DecodeOptions::for_model(&model) };
    let mut det = Detector::new(model, false, opts).keep(0.0, 100);
    let gray = image::GrayImage::from_fn(400, 300, |x, y| image::Luma([((x / 31 + y / 23) % 2 * 200) as u8]));
    let frame = det.frame(&gray);
    assert_eq!(frame.len(), 160 * 192);
    let on_grid = det.run(&frame).unwrap().segments;
    let found = det.detect_gray(&gray).unwrap().segments;
    assert!(!found.is_empty());
    assert_eq!(found.len(), on_grid.len());
    let (sx, sy) = (400.0f32 / 96.0, 300.0f32 / 80.0);
    for (f, g) in found.iter().zip(&on_grid) {
        assert_eq!(*f, [g.x1 * sx, g.y1 * sy, g.x2 * sx, g.y2 * sy, g.score]);
        assert!(f[..4].iter().all(|v| (-1.0..=401.0).contains(v)), "{f:?}");
    }
}

/// The host detector gives the decoder room for every peak it ranks: for a model that
/// links pieces, a third more than the segments kept, so its list of linked lines is
/// fuller than the one a buffer of `top_k` gives; a model that does not link ranks
/// `top_k` peaks. With the verifier too, which keeps at most its candidates.
#[test]
fn a_piece_linking_model_fills_its_list_from_more_peaks() {
    use milsd_core::pipeline::detect;
    use milsd_core::{Engine, Plan, Segment};
    let frame = photo_frame();
    for verify in [false, true] {
        for (bytes, linking) in MODELS.into_iter().zip([false, true]) {
            let model = Model::parse(bytes).unwrap();
            let base = DecodeOptions::for_model(&model);
            let opts = milsd_data::detector::decode_options(&model, base, verify, 0.01, 300).unwrap();
            assert_eq!(opts.peaks(), if linking { 400 } else { 300 });
            let found =
                Detector::new(model.clone(), false, opts).keep(0.0, 1000).run(&frame).unwrap().segments;
            // The same pipeline with a buffer of only 300 segments.
            let mut arena = vec![0u32; Plan::plain(&model).arena_bytes().div_ceil(4)];
            let mut engine = Engine::new(&model, bytemuck::cast_slice_mut(&mut arena)).unwrap();
            let mut short = vec![Segment::default(); 300];
            let n = detect(&mut engine, &frame, &opts, &mut [], &mut [], &mut short).unwrap();
            assert!(found.len() <= 300);
            if linking {
                assert!(found.len() > n, "{} lines from 400 peaks, {n} from 300", found.len());
            } else {
                assert_eq!(found, short[..n], "verify {verify}");
            }
        }
    }
}
