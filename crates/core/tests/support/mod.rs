//! Inputs shared by the whole-network tests.
#![allow(dead_code)] // each test file uses its own part

use milsd_core::Representation;
use milsd_export::network::Arch;
use milsd_export::{FloatLayer, FloatNetwork, quantize, write_model};

/// A deterministic 256² test frame: gradients, a bright box and a few lines.
pub fn frame(seed: u32) -> Vec<u8> {
    (0..256 * 256)
        .map(|i| {
            let (y, x) = ((i / 256) as u32, (i % 256) as u32);
            let boxv = if (60..180).contains(&x) && (80..200).contains(&y) { 90 } else { 0 };
            let line = if (x + 2 * y + seed) % 97 < 3 { 120 } else { 0 };
            ((x + y + seed * 13) / 4 + boxv + line).min(255) as u8
        })
        .collect()
}

/// A randomly initialised MiLSD network, quantized on two frames, as `.milsd` bytes.
pub fn random_model(width: u8, repr: Representation, seed: u64) -> Vec<u8> {
    random_model_of(width, repr, Arch::Paper, seed)
}

/// [`random_model`] of backbone variant `arch`.
pub fn random_model_of(width: u8, repr: Representation, arch: Arch, seed: u64) -> Vec<u8> {
    let mut net = FloatNetwork::milsd_random(width, repr, arch, seed);
    // A random v6 head predicts lengths about zero, and a peak of zero length is no
    // segment: a positive length bias keeps its peaks lines.
    if repr == Representation::FClip
        && let Some(head) = net.layers.last_mut()
    {
        head.bias[1] += 1.0;
    }
    write_model(&quantize(&net, &[frame(0), frame(5)], "random").expect("quantize")).expect("write")
}

/// A fully connected layer as a 1x1 layer with deterministic weights.
pub fn dense(in_c: usize, out_c: usize, relu: bool, seed: &mut u64) -> FloatLayer {
    FloatLayer::dense_from_seed(in_c, out_c, relu, seed)
}
