//! The C interface: the committed header is what cbindgen generates, detection through
//! it equals the streamed and plain engines, and every bad input is a status code.

use milsd::{MilsdConfig, MilsdSegment, MilsdStatus, milsd_default_config, milsd_detect, milsd_init};
use milsd_core::pipeline::detect;
use milsd_core::{DecodeOptions, Engine, Model, Plan, Segment};
use std::path::Path;

fn default_model() -> Vec<u8> {
    std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/milsd-w1-v6.milsd")).unwrap()
}

fn frame() -> Vec<u8> {
    (0..256 * 256u32)
        .map(|i| {
            let (y, x) = (i / 256, i % 256);
            let room = if (40..200).contains(&x) && (60..210).contains(&y) { 80 } else { 20 };
            let edge = if x.abs_diff(y) < 2 || (x + y).abs_diff(300) < 2 { 120 } else { 0 };
            (room + edge + x / 8) as u8
        })
        .collect()
}

fn init(model: &[u8], config: &MilsdConfig) -> (MilsdStatus, usize) {
    let mut bytes = 0usize;
    // SAFETY: valid pointers and lengths.
    let status = unsafe { milsd_init(model.as_ptr(), model.len(), config, &mut bytes) };
    (status, bytes)
}

fn run(model: &[u8], config: &MilsdConfig, arena: &mut [u8], pixels: &[u8], out: &mut [MilsdSegment]) -> i32 {
    // SAFETY: valid pointers and lengths.
    unsafe {
        milsd_detect(
            model.as_ptr(),
            model.len(),
            config,
            arena.as_mut_ptr(),
            arena.len(),
            pixels.as_ptr(),
            pixels.len(),
            out.as_mut_ptr(),
            out.len(),
        )
    }
}

#[test]
fn header_is_what_cbindgen_generates() {
    let dir = env!("CARGO_MANIFEST_DIR");
    let config = cbindgen::Config::from_file(Path::new(dir).join("cbindgen.toml")).unwrap();
    let mut generated = Vec::new();
    cbindgen::Builder::new().with_crate(dir).with_config(config).generate().unwrap().write(&mut generated);
    let path = Path::new(dir).join("include/milsd.h");
    if std::env::var("MILSD_BLESS").is_ok_and(|v| v == "1") {
        std::fs::write(&path, &generated).unwrap();
    }
    let committed = std::fs::read(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "include/milsd.h is stale: regenerate it with MILSD_BLESS=1 cargo test -p milsd-ffi --release"
    );
}

#[test]
fn detect_through_c_equals_the_engines() {
    let model = default_model();
    let config = milsd_default_config();
    let (status, bytes) = init(&model, &config);
    assert_eq!(status, MilsdStatus::Ok);
    assert_eq!(bytes, 23_792, "the streamed W=1 arena of crates/core/tests/streaming.rs");
    let mut arena = vec![0u32; bytes / 4];
    let pixels = frame();
    let mut out = vec![MilsdSegment::default(); 300];
    let n = run(&model, &config, bytemuck::cast_slice_mut(&mut arena), &pixels, &mut out);
    assert!(n > 10, "{n}");
    // The plain engine on the same frame.
    let parsed = Model::parse(&model).unwrap();
    let mut plain_arena = vec![0u32; Plan::plain(&parsed).arena_bytes() / 4];
    let mut engine = Engine::new(&parsed, bytemuck::cast_slice_mut(&mut plain_arena)).unwrap();
    let mut want = vec![Segment::default(); 300];
    let m = detect(&mut engine, &pixels, &DecodeOptions::default(), &mut [], &mut [], &mut want).unwrap();
    assert_eq!(n as usize, m);
    for (a, b) in out.iter().zip(&want[..m]) {
        assert_eq!([a.x1, a.y1, a.x2, a.y2, a.score], [b.x1, b.y1, b.x2, b.y2, b.score]);
    }
    // A smaller output buffer gets the best segments.
    let mut five = [MilsdSegment::default(); 5];
    assert_eq!(run(&model, &config, bytemuck::cast_slice_mut(&mut arena), &pixels, &mut five), 5);
    assert_eq!(five[..], out[..5]);
}

#[test]
fn bad_inputs_are_status_codes() {
    let model = default_model();
    let config = milsd_default_config();
    let (_, bytes) = init(&model, &config);
    let pixels = frame();
    let mut arena = vec![0u32; bytes / 4 + 1];
    let mut out = vec![MilsdSegment::default(); 8];
    let arena_bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut arena);

    let mut tampered = model.clone();
    tampered[200] ^= 1;
    assert_eq!(init(&tampered, &config).0, MilsdStatus::InvalidModel);
    assert_eq!(run(&tampered, &config, arena_bytes, &pixels, &mut out), MilsdStatus::InvalidModel as i32);
    assert_eq!(init(&model[..100], &config).0, MilsdStatus::InvalidModel);
    let short = &mut arena_bytes[..bytes - 4];
    assert_eq!(run(&model, &config, short, &pixels, &mut out), MilsdStatus::ArenaTooSmall as i32);
    let misaligned = &mut arena_bytes[1..];
    assert_eq!(run(&model, &config, misaligned, &pixels, &mut out), MilsdStatus::ArenaMisaligned as i32);
    assert_eq!(run(&model, &config, arena_bytes, &pixels[1..], &mut out), MilsdStatus::FrameSize as i32);
    let nan = MilsdConfig { threshold: f32::NAN, ..config };
    assert_eq!(init(&model, &nan).0, MilsdStatus::InvalidConfig);
    // Counts: none, and more than the head has cells (UINT32_MAX would wrap a 32-bit arena size).
    for top_k in [0, 16_385, u32::MAX] {
        let c = MilsdConfig { top_k, ..config };
        assert_eq!(init(&model, &c).0, MilsdStatus::InvalidConfig, "top_k {top_k}");
        assert_eq!(run(&model, &c, arena_bytes, &pixels, &mut out), MilsdStatus::InvalidConfig as i32);
    }
    // A band taller than the head plans as the head's height.
    let tall = MilsdConfig { band_rows: u32::MAX, ..config };
    let whole = MilsdConfig { band_rows: 128, ..config };
    assert_eq!(init(&model, &tall), init(&model, &whole));
    // SAFETY: null pointers are what is tested; the function checks them first.
    unsafe {
        let mut b = 0;
        assert_eq!(milsd_init(std::ptr::null(), 0, &config, &mut b), MilsdStatus::NullPointer);
        assert_eq!(
            milsd_init(model.as_ptr(), model.len(), std::ptr::null(), &mut b),
            MilsdStatus::NullPointer
        );
        let n = milsd_detect(
            model.as_ptr(),
            model.len(),
            &config,
            std::ptr::null_mut(),
            0,
            pixels.as_ptr(),
            pixels.len(),
            out.as_mut_ptr(),
            out.len(),
        );
        assert_eq!(n, MilsdStatus::NullPointer as i32);
    }
    // Every status has its own message.
    let msg = |s: i32| unsafe { std::ffi::CStr::from_ptr(milsd::milsd_status_message(s)) }.to_str().unwrap();
    let all: Vec<&str> = (-6..=0).map(msg).collect();
    assert!(all.iter().all(|m| !m.is_empty() && *m != "unknown status"));
    assert_eq!(all.iter().collect::<std::collections::HashSet<_>>().len(), 7);
}
