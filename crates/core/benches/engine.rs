//! Int8 engine throughput at 256x256 for W=1 and W=4, next to the float reference
//! (the same network in f32) and the reference kernels, measured in one run.
//! Prints frames/s, effective GMAC/s and ratios against the float reference.

use criterion::{Criterion, criterion_group, criterion_main};
use milsd_core::{Engine, KernelSet, Model, Plan, Representation};
use milsd_export::network::Arch;
use milsd_export::{FloatNetwork, quantize, write_model};
use std::time::{Duration, Instant};

fn frame() -> Vec<u8> {
    (0..256 * 256).map(|i| ((i % 256 + i / 256) / 2 % 256) as u8).collect()
}

fn model_bytes(width: u8) -> Vec<u8> {
    let net = FloatNetwork::milsd_random(width, Representation::FClip, Arch::Paper, 11);
    write_model(&quantize(&net, &[frame()], "bench").unwrap()).unwrap()
}

fn time_per_frame(mut f: impl FnMut(), min: Duration) -> f64 {
    f();
    let start = Instant::now();
    let mut n = 0;
    while start.elapsed() < min {
        f();
        n += 1;
    }
    start.elapsed().as_secs_f64() / n as f64
}

fn bench(c: &mut Criterion) {
    let pixels = frame();
    for width in [1u8, 4] {
        let bytes = model_bytes(width);
        let model = Model::parse(&bytes).unwrap();
        let macs = model.macs() as f64;
        let mut arena = vec![0u32; Plan::plain(&model).arena_bytes().div_ceil(4)];
        let mut run = |set: KernelSet| {
            let mut engine =
                Engine::new(&model, bytemuck::cast_slice_mut(&mut arena)).unwrap().with_kernels(set);
            engine.load_frame(&pixels).unwrap();
            std::hint::black_box(engine.run().unwrap().data[0]);
        };
        let mut group = c.benchmark_group(format!("engine_w{width}_256"));
        group.sample_size(10);
        group.bench_function("int8_optimized", |b| b.iter(|| run(KernelSet::Optimized)));
        group.finish();

        // Same-process comparison (printed as ratios).
        let t_opt = time_per_frame(|| run(KernelSet::Optimized), Duration::from_secs(2));
        let t_ref = time_per_frame(|| run(KernelSet::Reference), Duration::from_secs(2));
        let float = FloatNetwork::from_model(&model);
        let t_f32 = time_per_frame(
            || drop(std::hint::black_box(float.forward_frame(&pixels))),
            Duration::from_secs(2),
        );
        println!(
            "W={width}: int8 optimized {:.2} ms/frame ({:.1} fps, {:.2} GMAC/s) | int8 reference {:.2} ms | float reference {:.2} ms | speed-up vs float {:.1}x, vs reference kernels {:.1}x",
            t_opt * 1e3,
            1.0 / t_opt,
            macs / t_opt / 1e9,
            t_ref * 1e3,
            t_f32 * 1e3,
            t_f32 / t_opt,
            t_ref / t_opt
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
