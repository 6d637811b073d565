//! Ground truth and prediction files (docs/formats.md): the L-CNN raw list
//! `[{"filename", "lines": [[x1, y1, x2, y2], ...], "width", "height"}]` in image pixels,
//! predictions the same plus `"scores"`. Images are matched by basename.

use crate::ImageEval;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// A ground-truth entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtEntry {
    /// Image file name.
    pub filename: String,
    /// Segments in pixels.
    pub lines: Vec<[f64; 4]>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
}

/// A prediction entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PredEntry {
    /// Image file name.
    pub filename: String,
    /// Segments in pixels.
    pub lines: Vec<[f64; 4]>,
    /// One score per segment.
    pub scores: Vec<f64>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
}

/// Problems with evaluation inputs; each names the file and, where it applies, the image.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// Unreadable file.
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    /// Not JSON of the expected layout (NaN is not JSON either).
    #[error("{path}: invalid JSON: {source}")]
    Json { path: String, source: serde_json::Error },
    /// Something wrong with one image's entry.
    #[error("{path}: image {image}: {what}")]
    Entry { path: String, image: String, what: String },
    /// Nothing to evaluate.
    #[error("{0}")]
    Empty(String),
}

fn read<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<Vec<T>, EvalError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| EvalError::Io { path: p.clone(), source })?;
    serde_json::from_str(&text).map_err(|source| EvalError::Json { path: p, source })
}

fn basename(name: &str) -> &str {
    name.rsplit(['/', '\\']).next().unwrap_or(name)
}

/// The checks every entry passes: finite numbers, a non-zero size, one score per line.
fn check_entry(
    path: &Path,
    image: &str,
    lines: &[[f64; 4]],
    scores: Option<&[f64]>,
    w: u32,
    h: u32,
) -> Result<(), EvalError> {
    let what = if lines.iter().flatten().chain(scores.unwrap_or(&[])).any(|v| !v.is_finite()) {
        "non-finite coordinate or score".to_string()
    } else if w == 0 || h == 0 {
        "zero width or height".to_string()
    } else if let Some(s) = scores.filter(|s| s.len() != lines.len()) {
        format!("{} scores for {} lines", s.len(), lines.len())
    } else {
        return Ok(());
    };
    Err(EvalError::Entry { path: path.display().to_string(), image: image.to_string(), what })
}

/// Read a ground-truth file.
pub fn read_gt(path: &Path) -> Result<Vec<GtEntry>, EvalError> {
    let v: Vec<GtEntry> = read(path)?;
    for e in &v {
        check_entry(path, &e.filename, &e.lines, None, e.width, e.height)?;
    }
    Ok(v)
}

/// Read a prediction file.
pub fn read_pred(path: &Path) -> Result<Vec<PredEntry>, EvalError> {
    let v: Vec<PredEntry> = read(path)?;
    for e in &v {
        check_entry(path, &e.filename, &e.lines, Some(&e.scores), e.width, e.height)?;
    }
    Ok(v)
}

fn to_grid(lines: &[[f64; 4]], w: u32, h: u32) -> Vec<[f64; 4]> {
    let (sx, sy) = (128.0 / w as f64, 128.0 / h as f64);
    lines.iter().map(|l| [l[0] * sx, l[1] * sy, l[2] * sx, l[3] * sy]).collect()
}

/// Pair GT and predictions by basename, in GT order, scaled to the 128 space.
/// With `subset`, only those names (present in both files) are kept. A prediction for
/// an image not in the GT, or a GT image without a prediction entry, is an error.
pub fn match_files(
    gt_path: &Path,
    gt: &[GtEntry],
    pred_path: &Path,
    pred: &[PredEntry],
    subset: Option<&[String]>,
) -> Result<(Vec<String>, Vec<ImageEval>), EvalError> {
    let keep = |name: &str| subset.is_none_or(|s| s.iter().any(|k| basename(k) == name));
    let mut by_name: HashMap<&str, &PredEntry> = HashMap::new();
    for p in pred {
        let name = basename(&p.filename);
        if !keep(name) {
            continue;
        }
        if !gt.iter().any(|g| basename(&g.filename) == name) {
            return Err(EvalError::Entry {
                path: pred_path.display().to_string(),
                image: name.to_string(),
                what: format!("not in the ground truth {}", gt_path.display()),
            });
        }
        if by_name.insert(name, p).is_some() {
            return Err(EvalError::Entry {
                path: pred_path.display().to_string(),
                image: name.to_string(),
                what: "listed twice".into(),
            });
        }
    }
    let mut names = Vec::new();
    let mut images = Vec::new();
    for g in gt {
        let name = basename(&g.filename);
        if !keep(name) {
            continue;
        }
        let p = by_name.get(name).ok_or_else(|| EvalError::Entry {
            path: gt_path.display().to_string(),
            image: name.to_string(),
            what: format!("has no entry in the predictions {}", pred_path.display()),
        })?;
        images.push(ImageEval {
            gt: to_grid(&g.lines, g.width, g.height),
            pred: to_grid(&p.lines, p.width, p.height),
            scores: p.scores.clone(),
        });
        names.push(name.to_string());
    }
    if images.is_empty() {
        return Err(EvalError::Empty(format!(
            "no images to evaluate in {} and {}",
            gt_path.display(),
            pred_path.display()
        )));
    }
    Ok((names, images))
}
