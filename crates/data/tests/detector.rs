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
