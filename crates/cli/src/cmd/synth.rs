//! `milsd synth`.

use anyhow::{Context, Result, bail};
use milsd_data::labels::LcnnEntry;
use milsd_data::synth::scene;
use std::path::PathBuf;

/// Render procedural scenes with exact segment labels, as an L-CNN dataset
/// (images/ + train.json) that `milsd train --lcnn` reads.
///
/// Examples:
///   milsd synth --out synth/ --count 1000
///   milsd synth --out synth/ --count 200 --seed 7 --size 512
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Output directory (must not exist, unless --force).
    #[arg(long)]
    out: PathBuf,
    /// Number of scenes.
    #[arg(long, default_value_t = 100)]
    count: u64,
    /// Seed (the same seed gives the same scenes).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Image side in pixels.
    #[arg(long, default_value_t = 256)]
    size: usize,
    /// Write into an existing directory, overwriting its files.
    #[arg(long)]
    force: bool,
}

/// Run `milsd synth`.
pub fn run(a: Args) -> Result<()> {
    if a.out.exists() && !a.force {
        bail!("{}: already exists (use --force to write into it)", a.out.display());
    }
    if !(32..=2048).contains(&a.size) {
        bail!("--size must be between 32 and 2048");
    }
    let images = a.out.join("images");
    std::fs::create_dir_all(&images).with_context(|| format!("{}: cannot create", images.display()))?;
    let bar = indicatif::ProgressBar::new(a.count);
    let mut entries = Vec::new();
    for i in 0..a.count {
        let sc = scene(a.seed, i, a.size);
        let name = format!("synth_{:06}.png", i);
        let img =
            image::GrayImage::from_raw(a.size as u32, a.size as u32, sc.pixels).context("scene size")?;
        let p = images.join(&name);
        img.save(&p).with_context(|| format!("{}: cannot write", p.display()))?;
        entries.push(LcnnEntry {
            filename: name,
            lines: sc.lines.iter().map(|l| l.map(|v| v as f64)).collect(),
            width: a.size as u32,
            height: a.size as u32,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    let p = a.out.join("train.json");
    std::fs::write(&p, serde_json::to_vec(&entries)?)
        .with_context(|| format!("{}: cannot write", p.display()))?;
    eprintln!("wrote {} scenes to {}", a.count, a.out.display());
    Ok(())
}
