//! `milsd frame`.

use super::check_writable;
use anyhow::{Context, Result};
use milsd_data::preprocess::load_frame;
use std::path::PathBuf;

/// Write the 256x256 grayscale frame the engine sees for an image (raw u8, row-major),
/// exactly as `milsd detect` preprocesses it. The firmware embeds such frames.
///
/// Example:
///   milsd frame ../shared/data/photos/home.jpg --out home.raw
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// The image.
    image: PathBuf,
    /// Output file (65,536 bytes).
    #[arg(long)]
    out: PathBuf,
    /// Overwrite an existing file.
    #[arg(long)]
    force: bool,
}

/// Run `milsd frame`.
pub fn run(a: Args) -> Result<()> {
    check_writable(&a.out, a.force)?;
    let (frame, _, _) = load_frame(&a.image)?;
    std::fs::write(&a.out, frame).with_context(|| format!("{}: cannot write", a.out.display()))
}
