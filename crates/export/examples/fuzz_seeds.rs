//! Seed models for the `parse_model` fuzz target: small networks (8x8 to 24x20 input,
//! every head, the paper's, the dilated and the context backbones, with and without an
//! LoI verifier)
//! whose files the fuzzer mutates behind their CRC. Half are the W=1 network, half the
//! same layers with a quarter of its channels, a sixteenth of the multiply-accumulates:
//! the engines' kernels take most of each accepted input's time, so cheap seeds let a
//! run drive many more mutated files through all the engines.
//!
//! `cargo run --release -p milsd-export --example fuzz_seeds -- DIR`

use milsd_core::Representation;
use milsd_export::network::Arch;
use milsd_export::{FloatLayer, FloatNetwork, Pooling, quantize, quantize_verifier, write_model};

/// The same layers with a quarter of the channels (at least 2; the head keeps its maps),
/// weights of about He scale from a small LCG on `seed`.
fn narrow(net: &FloatNetwork, seed: u64) -> FloatNetwork {
    let mut seed = seed;
    let last = net.layers.len() - 1;
    // Output channels of every layer so far: what a later layer (a branch, a context) reads.
    let mut outs: Vec<usize> = Vec::new();
    let mut layers = Vec::new();
    for (i, l) in net.layers.iter().enumerate() {
        let out_c = if i == last { l.spec.out_c } else { (l.spec.out_c / 4).max(2) };
        let main = l.spec.input_buffer(i).checked_sub(1).map_or(1, |k| outs[k]);
        let context = l.spec.context.map(|c| milsd_core::Context::new(c.layer(), c.shift(), outs[c.layer()]));
        let in_c = main + context.map_or(0, |c| c.channels());
        let spec = milsd_core::LayerSpec { in_c, out_c, context, ..l.spec };
        outs.push(out_c);
        let mut dense = FloatLayer::dense_from_seed(spec.weights_per_channel(), out_c, spec.relu, &mut seed);
        dense.spec = spec;
        layers.push(dense);
    }
    FloatNetwork { layers, ..net.clone() }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).ok_or("usage: fuzz_seeds DIR")?);
    std::fs::create_dir_all(&dir)?;
    let reprs = [Representation::FClip, Representation::CenterDisplacement, Representation::Heatmap];
    let mut written = 0;
    for (i, (&repr, arch)) in reprs.iter().flat_map(|r| Arch::ALL.iter().map(move |a| (r, *a))).enumerate() {
        let wide = FloatNetwork::milsd_random(1, repr, arch, 100 + i as u64);
        for (variant, mut net) in [("w1", wide.clone()), ("narrow", narrow(&wide, 200 + i as u64))] {
            net.input = [(16, 16), (24, 20), (8, 8), (16, 8), (8, 12)][(2 * i + written) % 5];
            let (h, w) = net.input;
            let frame: Vec<u8> = (0..h * w).map(|k| (k * 7 % 256) as u8).collect();
            let mut q = quantize(&net, &[frame], "seed")?;
            std::fs::write(dir.join(format!("seed-{i:02}-{variant}.milsd")), write_model(&q)?)?;
            // The same backbone with a verifier: (reduce channels + maps) · 4 bins + 4
            // inputs → 6 → 1.
            let source_layer = net.layers.len() - 2;
            let features = (net.layers[source_layer].spec.out_c + repr.maps()) * 4 + 4;
            let mut seed = i as u64 + 7;
            let mlp = [
                FloatLayer::dense_from_seed(features, 6, true, &mut seed),
                FloatLayer::dense_from_seed(6, 1, false, &mut seed),
            ];
            let pooling = Pooling { candidates: 20, samples: 8, bins: 4, source_layer };
            q.verifier =
                Some(quantize_verifier(&mlp, &vec![0.02; features], &[(0.0, 4.0), (-3.0, 3.0)], pooling)?);
            std::fs::write(dir.join(format!("seed-{i:02}-{variant}-verifier.milsd")), write_model(&q)?)?;
            written += 2;
        }
    }
    eprintln!("wrote {written} seed models to {}", dir.display());
    Ok(())
}
