//! `cargo +nightly fuzz run parse_model`: any bytes either fail to parse with a
//! `ModelError` or give a model that plans and runs without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;
use milsd_core::{Engine, Model, Plan};

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = Model::parse(data) {
        let need = Plan::plain(&model).arena_bytes();
        if need > 16 << 20 {
            return;
        }
        let mut arena = vec![0u32; need.div_ceil(4)];
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut arena);
        if let Ok(mut engine) = Engine::new(&model, bytes) {
            let (h, w) = model.input_size();
            let _ = engine.load_frame(&vec![128u8; h * w]);
            let _ = engine.run();
        }
    }
});
