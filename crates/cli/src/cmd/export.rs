//! `milsd export`.

use super::{check_writable, model_bytes, parse_model};
use anyhow::{Context, Result, bail};
use milsd_data::detector::Detector;
use milsd_data::preprocess::{load_image, to_frame, to_gray};
use std::path::{Path, PathBuf};

/// Export a trained run to .milsd, a .milsd model to a C header for firmware, or either
/// to ONNX for other runtimes (docs/onnx.md).
///
/// Examples:
///   milsd export --run runs/w1 --out my-model.milsd          PTQ/QAT export of the last checkpoint
///   milsd export --model my-model.milsd --c-header model.h   const array + arena size
///   milsd export --model my-model.milsd --name kitchen-w1 --out kitchen.milsd
///   milsd export --c-header default_model.h                   the embedded default model
///   milsd export --onnx milsd-qdq.onnx                        the embedded model as QDQ int8 ONNX
///   milsd export --run runs/w1 --onnx w1-float.onnx          the trained float network
///   milsd export --onnx m.onnx --reference photo.jpg --reference-out maps.npy
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// A training run directory (config.json + checkpoint/).
    #[arg(long, conflicts_with = "model")]
    run: Option<PathBuf>,
    /// A .milsd model (default: the embedded model) to turn into a C header, ONNX, or a
    /// renamed copy (--name).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Write the .milsd file here (with --run, or with --model and --name).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write a C header here.
    #[arg(long)]
    c_header: Option<PathBuf>,
    /// Write an ONNX file here (opset 13): the .milsd model as a QDQ int8 graph, or with
    /// --run the trained float network (BN folded). Input `image` [1, 1, H, W]: the
    /// frame's pixels / 255 (256x256 for the shipped models); output `maps`
    /// [1, maps, H/2, W/2].
    #[arg(long)]
    onnx: Option<PathBuf>,
    /// Also compute the head maps the exported model gives for this image's frame (the
    /// int8 engine's, dequantized; with --run the float model's), to check another
    /// runtime against.
    #[arg(long, requires_all = ["reference_out", "onnx"])]
    reference: Option<PathBuf>,
    /// Where --reference writes its maps: a .npy array, f32 [1, maps, H/2, W/2].
    #[arg(long, requires = "reference")]
    reference_out: Option<PathBuf>,
    /// Name the written model (the .milsd file or C header) NAME, at most 23 bytes: with
    /// --run instead of the name made of its network (width, head, architecture), with
    /// --model for a renamed copy. `detect` reports it in its JSON and HTML.
    #[arg(long)]
    name: Option<String>,
    /// C symbol of the array.
    #[arg(long, default_value = "milsd_model")]
    symbol: String,
    /// Overwrite existing files.
    #[arg(long)]
    force: bool,
}

/// Run `milsd export`.
pub fn run(a: Args) -> Result<()> {
    if a.out.is_none() && a.c_header.is_none() && a.onnx.is_none() {
        bail!("nothing to write: give --out, --c-header and/or --onnx");
    }
    if a.name.is_some() && a.out.is_none() && a.c_header.is_none() {
        bail!("--name names a written .milsd file or C header: give --out or --c-header");
    }
    for p in a.out.iter().chain(&a.c_header).chain(&a.onnx).chain(&a.reference_out) {
        check_writable(p, a.force)?;
    }
    let gray = a.reference.as_deref().map(|p| load_image(p).map(|img| to_gray(&img))).transpose()?;
    // The .milsd bytes: a run's export, or the model to convert.
    let bytes = match &a.run {
        Some(dir) if a.out.is_some() || a.c_header.is_some() => Some(export_run(dir)?),
        Some(_) => None,
        None => Some(model_bytes(a.model.as_deref())?),
    };
    let bytes = match (bytes, &a.name) {
        (Some(b), Some(name)) => Some(renamed(&b, name, a.model.as_deref())?),
        (b, _) => b,
    };
    let model = bytes.as_deref().map(|b| parse_model(b, a.model.as_deref())).transpose()?;
    // The ONNX graph and the reference maps: a run's float network, or the model as QDQ.
    let onnx = match (&a.onnx, &a.run, &model) {
        (None, _, _) => None,
        (Some(_), Some(dir), _) => Some(float_onnx(dir, gray.as_ref().map(to_frame).as_deref())?),
        (Some(_), None, Some(m)) => {
            Some((milsd_export::onnx::qdq(m)?, gray.as_ref().map(|g| engine_maps(m, g)).transpose()?))
        }
        // Without --run the model is always read above.
        (Some(_), None, None) => None,
    };
    if let (Some(p), Some(bytes)) = (&a.out, &bytes) {
        std::fs::write(p, bytes).with_context(|| format!("{}: cannot write", p.display()))?;
        eprintln!("wrote {} ({} bytes)", p.display(), bytes.len());
    }
    if let (Some(p), Some(bytes)) = (&a.c_header, &bytes) {
        if !a.symbol.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            || a.symbol.starts_with(|c: char| c.is_ascii_digit())
        {
            bail!("--symbol {:?} is not a C identifier", a.symbol);
        }
        let h = milsd_export::c_header(bytes, &a.symbol)?;
        std::fs::write(p, h).with_context(|| format!("{}: cannot write", p.display()))?;
        eprintln!("wrote {}", p.display());
    }
    if let (Some(p), Some((graph, maps))) = (&a.onnx, onnx) {
        std::fs::write(p, &graph).with_context(|| format!("{}: cannot write", p.display()))?;
        eprintln!("wrote {} ({} bytes)", p.display(), graph.len());
        if let (Some(out), Some((maps, shape))) = (&a.reference_out, maps) {
            write_npy(out, &maps, &shape)?;
            eprintln!("wrote {}", out.display());
        }
    }
    Ok(())
}

/// `bytes` rewritten with the model name `name`; every other value is kept exactly.
fn renamed(bytes: &[u8], name: &str, path: Option<&Path>) -> Result<Vec<u8>> {
    let longest = milsd_core::format::layout::header::NAME_LEN - 1;
    if name.is_empty() || name.len() > longest || name.contains('\0') {
        bail!("--name {name:?}: a model name has 1 to {longest} bytes and no NUL");
    }
    let mut q = milsd_export::QuantizedModel::from_model(&parse_model(bytes, path)?);
    q.name = name.to_string();
    Ok(milsd_export::write_model(&q)?)
}

/// Head maps with their `[1, maps, h, w]` shape.
type RefMaps = (Vec<f32>, [usize; 4]);

/// The int8 engine's head maps for the frame of `gray` (the model's input size),
/// dequantized, `[maps][h][w]`.
fn engine_maps(model: &milsd_core::Model<'_>, gray: &image::GrayImage) -> Result<RefMaps> {
    let det = Detector::new(model.clone(), false, milsd_core::DecodeOptions::for_model(model));
    let head = model.head();
    Ok((det.head_maps_real(&det.frame(gray))?, [1, head.spec.out_c, head.out_h, head.out_w]))
}

/// `values` as a NumPy `.npy` file (format 1.0, little-endian f32, C order).
fn write_npy(path: &Path, values: &[f32], shape: &[usize]) -> Result<()> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({}), }}", dims.join(", "));
    // Magic (6) + version (2) + length (2) + header, padded with spaces to a multiple
    // of 64 and ended by a newline.
    header.push_str(&" ".repeat((64 - (10 + header.len() + 1) % 64) % 64));
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + 4 * values.len());
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend(values.iter().flat_map(|v| v.to_le_bytes()));
    std::fs::write(path, bytes).with_context(|| format!("{}: cannot write", path.display()))
}

/// The `.milsd` bytes of a training run's last checkpoint.
#[cfg(feature = "train")]
fn export_run(dir: &Path) -> Result<Vec<u8>> {
    Ok(milsd_train::training::export_checkpoint(dir, &super::run_config(dir)?)?)
}

/// The float ONNX graph of a training run's last checkpoint, and the float model's head
/// maps for `frame`.
#[cfg(feature = "train")]
fn float_onnx(dir: &Path, frame: Option<&[u8]>) -> Result<(Vec<u8>, Option<RefMaps>)> {
    let config = super::run_config(dir)?;
    let (model, _) = milsd_train::training::load_checkpoint(dir, &config)?;
    let net = milsd_train::export::to_float_network(&model, &config.net);
    let graph = milsd_export::onnx::float(&net)?;
    let maps = frame.map(|f| {
        let frames =
            [milsd_train::data::Frame { pixels: f.to_vec(), lines: vec![], doubtful: vec![], soft: None }];
        let repr = config.net.repr.repr();
        let device = milsd_train::Device::flex();
        let maps = milsd_train::evaluate::predict(&model, &frames, repr, &device, None).concat();
        (maps, [1, repr.maps(), 128, 128])
    });
    Ok((graph, maps))
}

/// Without the training stack a run's checkpoint cannot be read.
#[cfg(not(feature = "train"))]
fn export_run(dir: &Path) -> Result<Vec<u8>> {
    bail!("{}: exporting a training run needs the training stack: {}", dir.display(), super::TRAIN_BUILD)
}

/// Without the training stack a run's checkpoint cannot be read.
#[cfg(not(feature = "train"))]
fn float_onnx(dir: &Path, _frame: Option<&[u8]>) -> Result<(Vec<u8>, Option<RefMaps>)> {
    bail!("{}: exporting a training run needs the training stack: {}", dir.display(), super::TRAIN_BUILD)
}
