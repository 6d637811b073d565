//! Seed models for the `parse_model` fuzz target: small networks (16x16 and 24x20 input,
//! W=1, every head, the paper's and the dilated backbones, with and without an LoI
//! verifier) whose files the fuzzer mutates behind their CRC. Small inputs keep every
//! accepted mutation fast enough to run through all the engines.
//!
//! `cargo run --release -p milsd-export --example fuzz_seeds -- DIR`

use milsd_core::Representation;
use milsd_export::network::Arch;
use milsd_export::{FloatLayer, FloatNetwork, Pooling, quantize, quantize_verifier, write_model};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).ok_or("usage: fuzz_seeds DIR")?);
    std::fs::create_dir_all(&dir)?;
    let reprs = [Representation::FClip, Representation::CenterDisplacement, Representation::Heatmap];
    let mut written = 0;
    for (i, (&repr, arch)) in reprs.iter().flat_map(|r| Arch::ALL.iter().map(move |a| (r, *a))).enumerate() {
        let mut net = FloatNetwork::milsd_random(1, repr, arch, 100 + i as u64);
        net.input = if i % 2 == 0 { (16, 16) } else { (24, 20) };
        let (h, w) = net.input;
        let frame: Vec<u8> = (0..h * w).map(|k| (k * 7 % 256) as u8).collect();
        let mut q = quantize(&net, &[frame], "seed")?;
        std::fs::write(dir.join(format!("seed-{i:02}.milsd")), write_model(&q)?)?;
        // The same backbone with a verifier: (8 features + maps) · 4 bins + 4 inputs → 6 → 1.
        let features = (8 + repr.maps()) * 4 + 4;
        let mut seed = i as u64 + 7;
        let mlp = [
            FloatLayer::dense_from_seed(features, 6, true, &mut seed),
            FloatLayer::dense_from_seed(6, 1, false, &mut seed),
        ];
        let pooling = Pooling { candidates: 20, samples: 8, bins: 4, source_layer: 5 };
        q.verifier =
            Some(quantize_verifier(&mlp, &vec![0.02; features], &[(0.0, 4.0), (-3.0, 3.0)], pooling)?);
        std::fs::write(dir.join(format!("seed-{i:02}-verifier.milsd")), write_model(&q)?)?;
        written += 2;
    }
    eprintln!("wrote {written} seed models to {}", dir.display());
    Ok(())
}
