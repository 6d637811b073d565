//! `milsd export`.

use super::{check_writable, model_bytes, parse_model};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// Export a trained run to .milsd, or a .milsd model to a C header for firmware.
///
/// Examples:
///   milsd export --run runs/w1 --out my-model.milsd          PTQ/QAT export of the last checkpoint
///   milsd export --model my-model.milsd --c-header model.h   const array + arena size
///   milsd export --c-header default_model.h                   the embedded default model
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// A training run directory (config.json + checkpoint/).
    #[arg(long, conflicts_with = "model")]
    run: Option<PathBuf>,
    /// A .milsd model (default: the embedded model) to turn into a C header.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Write the .milsd file here (with --run).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write a C header here.
    #[arg(long)]
    c_header: Option<PathBuf>,
    /// C symbol of the array.
    #[arg(long, default_value = "milsd_model")]
    symbol: String,
    /// Overwrite existing files.
    #[arg(long)]
    force: bool,
}

/// Run `milsd export`.
pub fn run(a: Args) -> Result<()> {
    if a.out.is_none() && a.c_header.is_none() {
        bail!("nothing to write: give --out and/or --c-header");
    }
    for p in a.out.iter().chain(&a.c_header) {
        check_writable(p, a.force)?;
    }
    let bytes = match &a.run {
        Some(dir) => export_run(dir)?,
        None => model_bytes(a.model.as_deref())?,
    };
    parse_model(&bytes, a.model.as_deref())?;
    if let Some(p) = &a.out {
        std::fs::write(p, &bytes).with_context(|| format!("{}: cannot write", p.display()))?;
        eprintln!("wrote {} ({} bytes)", p.display(), bytes.len());
    }
    if let Some(p) = &a.c_header {
        if !a.symbol.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            || a.symbol.starts_with(|c: char| c.is_ascii_digit())
        {
            bail!("--symbol {:?} is not a C identifier", a.symbol);
        }
        let h = milsd_export::c_header(&bytes, &a.symbol)?;
        std::fs::write(p, h).with_context(|| format!("{}: cannot write", p.display()))?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

/// The `.milsd` bytes of a training run's last checkpoint.
#[cfg(feature = "train")]
fn export_run(dir: &Path) -> Result<Vec<u8>> {
    let p = dir.join("config.json");
    let text = std::fs::read_to_string(&p).with_context(|| format!("{}: not a training run", p.display()))?;
    let config: milsd_train::training::TrainConfig =
        serde_json::from_str(&text).with_context(|| format!("{}: invalid", p.display()))?;
    Ok(milsd_train::training::export_checkpoint(dir, &config)?)
}

/// Without the training stack a run's checkpoint cannot be read.
#[cfg(not(feature = "train"))]
fn export_run(dir: &Path) -> Result<Vec<u8>> {
    bail!("{}: exporting a training run needs the training stack: {}", dir.display(), super::TRAIN_BUILD)
}
