//! One module per subcommand, plus what several share.

pub mod bench;
pub mod detect;
pub mod eval;
pub mod export;
pub mod frame;
pub mod memory;
#[cfg(feature = "train")]
pub mod score;
pub mod synth;
#[cfg(feature = "train")]
pub mod train;
#[cfg(feature = "train")]
pub mod train_verifier;

/// How to get the commands that need the training stack (burn), which the default build
/// leaves out.
#[cfg(not(feature = "train"))]
pub const TRAIN_BUILD: &str = "build milsd with `--features train` \
    (cargo run --release -p milsd-cli --features train -- …, or cargo install --path crates/cli --features train)";

/// The subcommands only a build with the training stack has.
#[cfg(not(feature = "train"))]
pub const TRAIN_COMMANDS: [&str; 3] = ["train", "train-verifier", "score-run"];

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// The default model, embedded so that `milsd detect` needs nothing but an image.
pub const DEFAULT_MODEL: &[u8] = include_bytes!("../../../../models/milsd-w1-v6.milsd");

/// Model bytes from `--model` or the embedded default.
pub fn model_bytes(path: Option<&Path>) -> Result<Vec<u8>> {
    match path {
        Some(p) => std::fs::read(p).with_context(|| format!("{}: cannot read model", p.display())),
        None => Ok(DEFAULT_MODEL.to_vec()),
    }
}

/// Parse model bytes, naming the file on error.
pub fn parse_model<'a>(bytes: &'a [u8], path: Option<&Path>) -> Result<milsd_core::Model<'a>> {
    let name = path.map_or("embedded default model".to_string(), |p| p.display().to_string());
    milsd_core::Model::parse(bytes).map_err(|e| anyhow::anyhow!("{name}: {e}"))
}

/// Expand files and directories (walked recursively, sorted) into image paths.
pub fn collect_images(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("{}: cannot read directory", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(&p, out)?;
            } else if milsd_data::labels::is_image(&p) {
                out.push(p);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let before = out.len();
            walk(input, &mut out)?;
            if out.len() == before {
                bail!("{}: no images (jpg, png, bmp, pgm) in directory", input.display());
            }
        } else if input.exists() {
            out.push(input.clone());
        } else {
            bail!("{}: no such file or directory", input.display());
        }
    }
    Ok(out)
}

/// Refuse to overwrite an existing file unless `force`.
pub fn check_writable(path: &Path, force: bool) -> Result<()> {
    if path.exists() && !force {
        bail!("{}: already exists (use --force to overwrite)", path.display());
    }
    Ok(())
}
