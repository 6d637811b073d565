//! `milsd synth`.

use anyhow::{Context, Result, bail};
use milsd_data::labels::LcnnEntry;
use milsd_data::preprocess::{load_image, to_gray};
use milsd_data::synth::textures::{PATCHES_PER_PHOTO, Textures};
use milsd_data::synth::{scene, textured_scene};
use std::path::PathBuf;

/// Render procedural scenes with exact segment labels, as an L-CNN dataset
/// (images/ + train.json) that `milsd train --lcnn` reads.
///
/// Examples:
///   milsd synth --out synth/ --count 1000
///   milsd synth --out synth/ --count 200 --seed 7 --size 512
///   milsd synth --out textured/ --count 500 --textures ../shared/data/unlabelled/bsds500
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
    /// Photographs (files or directories) whose patches texture the faces: patches
    /// in which LSD finds no segment longer than 6 px (the shortest label), plus soft
    /// shadows, blobs of texture, text-like marks, gamma and JPEG artefacts.
    #[arg(long, num_args = 1..)]
    textures: Vec<PathBuf>,
    /// Texture patches taken from each photo at most.
    #[arg(long, default_value_t = PATCHES_PER_PHOTO)]
    patches_per_photo: usize,
    /// Write into an existing directory, overwriting its files.
    #[arg(long)]
    force: bool,
}

/// Screened texture patches from photos (files or directories); unreadable photos are
/// reported and skipped.
pub fn load_textures(inputs: &[PathBuf], per_photo: usize, seed: u64) -> Result<Textures> {
    let paths = super::collect_images(inputs)?;
    let photos: Vec<image::GrayImage> = paths
        .iter()
        .filter_map(|p| match load_image(p) {
            Ok(img) => Some(to_gray(&img)),
            Err(e) => {
                eprintln!("skipped {e}");
                None
            }
        })
        .collect();
    let t = Textures::from_photos(&photos, per_photo, seed);
    if t.is_empty() {
        bail!("no texture patch without straight edges in {} photos ({} tried)", photos.len(), t.tried);
    }
    eprintln!("{} texture patches from {} photos ({} tried)", t.patches.len(), photos.len(), t.tried);
    Ok(t)
}

/// Run `milsd synth`.
pub fn run(a: Args) -> Result<()> {
    if a.out.exists() && !a.force {
        bail!("{}: already exists (use --force to write into it)", a.out.display());
    }
    if !(32..=2048).contains(&a.size) {
        bail!("--size must be between 32 and 2048");
    }
    let textures = if a.textures.is_empty() {
        None
    } else {
        Some(load_textures(&a.textures, a.patches_per_photo, a.seed)?)
    };
    let images = a.out.join("images");
    std::fs::create_dir_all(&images).with_context(|| format!("{}: cannot create", images.display()))?;
    let bar = indicatif::ProgressBar::new(a.count);
    let mut entries = Vec::new();
    for i in 0..a.count {
        let sc = match &textures {
            Some(t) => textured_scene(a.seed, i, a.size, t),
            None => scene(a.seed, i, a.size),
        };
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
            scores: None,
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
