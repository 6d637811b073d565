//! One module per subcommand, plus what several share.

pub mod bench;
pub mod detect;
pub mod eval;
pub mod export;
pub mod frame;
pub mod memory;
pub mod pseudo_label;
pub mod report;
#[cfg(feature = "train")]
pub mod score;
#[cfg(feature = "train")]
pub mod study;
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
pub const TRAIN_COMMANDS: [&str; 4] = ["train", "train-verifier", "score-run", "study"];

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

/// The config of the training run in `dir` (its `config.json`).
#[cfg(feature = "train")]
pub fn run_config(dir: &Path) -> Result<milsd_train::training::TrainConfig> {
    let p = dir.join("config.json");
    let text = std::fs::read_to_string(&p).with_context(|| format!("{}: not a training run", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: invalid", p.display()))
}

/// Parse model bytes, naming the file on error.
pub fn parse_model<'a>(bytes: &'a [u8], path: Option<&Path>) -> Result<milsd_core::Model<'a>> {
    let name = path.map_or("embedded default model".to_string(), |p| p.display().to_string());
    milsd_core::Model::parse(bytes).map_err(|e| anyhow::anyhow!("{name}: {e}"))
}

/// Expand files and directories into image paths. Directories are walked recursively
/// in sorted order, following symbolic links with loop detection (a link back to an
/// ancestor is skipped, not walked again).
pub fn collect_images(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let before = out.len();
            let walk = walkdir::WalkDir::new(input).follow_links(true).sort_by_file_name();
            for entry in walk {
                let entry = match entry {
                    Ok(e) => e,
                    // A symbolic-link loop: its target is already being walked.
                    Err(e) if e.loop_ancestor().is_some() => continue,
                    Err(e) => bail!("{}: cannot read directory: {e}", input.display()),
                };
                if entry.file_type().is_file() && milsd_data::labels::is_image(entry.path()) {
                    out.push(entry.into_path());
                }
            }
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

/// A photo and its name in a dataset made of several inputs.
pub struct NamedPhoto {
    /// The file.
    pub path: PathBuf,
    /// Unique among the photos of the inputs ([`named_photos`]).
    pub name: String,
}

/// Every photo with a name unique in the dataset: the path below its input directory
/// (prefixed by that directory's name) with `/` as `__`; a file given alone keeps its
/// file name.
pub fn named_photos(inputs: &[PathBuf]) -> Result<Vec<NamedPhoto>> {
    let mut out: Vec<NamedPhoto> = Vec::new();
    for input in inputs {
        let prefix = input.file_name().and_then(|n| n.to_str()).unwrap_or("photos");
        for path in collect_images(std::slice::from_ref(input))? {
            let name = match path.strip_prefix(input) {
                Ok(rel) if input.is_dir() => {
                    let rel: Vec<String> = rel.iter().map(|c| c.to_string_lossy().into_owned()).collect();
                    format!("{prefix}__{}", rel.join("__"))
                }
                _ => path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            };
            out.push(NamedPhoto { path, name });
        }
    }
    let mut seen = std::collections::HashMap::new();
    for p in &out {
        if let Some(first) = seen.insert(p.name.clone(), &p.path) {
            bail!(
                "{} and {}: both would be named {} in the dataset",
                first.display(),
                p.path.display(),
                p.name
            );
        }
    }
    Ok(out)
}

use milsd_core::decode::MAX_TOP_K;

/// `--top-k`: a count from 1 to [`MAX_TOP_K`].
pub fn parse_top_k(s: &str) -> std::result::Result<usize, String> {
    let n: usize = s.parse().map_err(|_| format!("{s:?} is not a count"))?;
    if !(1..=MAX_TOP_K).contains(&n) {
        return Err(format!("must be from 1 to {MAX_TOP_K} (the cells of the 128x128 grid), not {n}"));
    }
    Ok(n)
}

/// Append a formatted line to a `String` of output (writing to a `String` cannot fail).
macro_rules! outln {
    ($out:expr, $($arg:tt)*) => {{
        use std::fmt::Write as _;
        let _ = writeln!($out, $($arg)*);
    }};
}
pub(crate) use outln;

/// Write `text` to stdout, quietly stopping at a closed pipe.
pub fn emit(text: &str) -> Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes()).and_then(|()| out.flush()).or_else(quiet_on_closed_pipe)
}

/// A write to stdout failed: a closed pipe (`milsd … | head`) ends the run quietly and
/// successfully, anything else is an error.
pub fn quiet_on_closed_pipe(e: std::io::Error) -> Result<()> {
    if e.kind() == std::io::ErrorKind::BrokenPipe {
        return Ok(());
    }
    Err(anyhow::Error::new(e).context("cannot write output"))
}

/// Refuse to overwrite an existing file unless `force`.
pub fn check_writable(path: &Path, force: bool) -> Result<()> {
    if path.exists() && !force {
        bail!("{}: already exists (use --force to overwrite)", path.display());
    }
    Ok(())
}
