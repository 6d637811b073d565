//! Times MiLSD's training step on this machine: the network at `--width` (default 1),
//! batch `--batch` (16) of 256x256 synthetic frames, forward, loss (BCE on the center
//! plus 2 × L1 on the geometry), backward and an Adam update, on burn's flex CPU
//! backend (the batches' tensors are made before the timed steps).
//! `bench/train_throughput` runs it beside the same step in PyTorch. `--malloc-defaults`
//! leaves glibc's allocator as it is instead of [`milsd_train::keep_freed_memory`], to
//! measure what that setting does; the minor page faults per timed step are printed
//! either way.
//!
//! Usage: cargo run --release -p milsd-train --example train_step -- [--width W] [--batch B] [--steps N] [--malloc-defaults]

use burn::optim::{AdamConfig, GradientsParams};
use milsd_train::data::{render_synth, tensors};
use milsd_train::loss::loss;
use milsd_train::model::{NetConfig, ReprName};
use std::time::Instant;

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() {
    let (width, batch, steps, warmup) =
        (arg("--width", 1), arg("--batch", 16), arg("--steps", 20), arg("--warmup", 3));
    let defaults = std::env::args().any(|a| a == "--malloc-defaults");
    if !defaults {
        milsd_train::keep_freed_memory();
    }
    let device = milsd_train::cpu_device();
    device.seed(42);
    let net = NetConfig::paper(width, ReprName::V6);
    let mut model = net.init(&device);
    let mut optim = AdamConfig::new().init();
    let frames = render_synth(7, batch * 2);
    // Two batches' input and target tensors, made before the timing (as in the PyTorch
    // script, whose tensors are ready before its steps).
    let batches: Vec<_> = frames.chunks(batch).map(|chunk| tensors(chunk, &net, &device)).collect();
    let (mut timed, mut faults) = (0.0, 0);
    for step in 0..warmup + steps {
        let (x, t) = batches[step % 2].clone();
        if step == warmup {
            faults = minor_faults();
        }
        let t0 = Instant::now();
        let parts = loss(model.forward(x), t);
        let grads = GradientsParams::from_grads(parts.total.backward(), &model);
        model = optim.step(1e-3, model, grads);
        if step >= warmup {
            timed += t0.elapsed().as_secs_f64();
        }
    }
    let faults = minor_faults() - faults;
    let allocator = if defaults { "glibc defaults" } else { "keep_freed_memory" };
    println!(
        "milsd (burn 0.22.1 flex + milsd_train::ops): W={width} batch {batch}, {steps} steps, malloc: {allocator}"
    );
    println!("images_per_s={:.2}", (steps * batch) as f64 / timed);
    println!("minor_page_faults_per_step={}", faults / steps.max(1) as i64);
}

/// Minor page faults of this process so far.
#[cfg(unix)]
fn minor_faults() -> i64 {
    // SAFETY: getrusage writes one struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return 0;
    }
    usage.ru_minflt
}

/// Not counted off Unix.
#[cfg(not(unix))]
fn minor_faults() -> i64 {
    0
}
