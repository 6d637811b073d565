//! Label files. The L-CNN raw layout is a JSON list of
//! `{"filename", "lines": [[x1, y1, x2, y2], ...], "width", "height"}` in image pixels;
//! York Urban ships it with a split file, and users' own data may be a folder of
//! images with one JSON per image (`photo.jpg` + `photo.json` holding `{"lines": …}`).

use crate::{DataError, Line};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One entry of an L-CNN label file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LcnnEntry {
    /// File name (matched by basename).
    pub filename: String,
    /// Segments in image pixels.
    pub lines: Vec<[f64; 4]>,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// A score per segment, when the labels carry them (pseudo-labels: the teachers'
    /// agreement; predictions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scores: Option<Vec<f64>>,
}

/// A labelled image ready for training or evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Image file.
    pub image: PathBuf,
    /// Image width in pixels (from the labels).
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Segments in image pixels, clipped to the image.
    pub lines: Vec<Line>,
}

/// A sample that was left out, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Skipped {
    /// The file concerned.
    pub path: String,
    /// What was wrong.
    pub reason: String,
}

/// Read an L-CNN label file.
pub fn read_lcnn(path: &Path) -> Result<Vec<LcnnEntry>, DataError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| DataError::Io { path: path.display().to_string(), source })?;
    let entries: Vec<LcnnEntry> = serde_json::from_str(&text)
        .map_err(|source| DataError::Json { path: path.display().to_string(), source })?;
    if entries.is_empty() {
        return Err(DataError::Empty { path: path.display().to_string(), what: "label file has no images" });
    }
    Ok(entries)
}

/// How far outside the image (as a fraction of its size) a label may reach before the
/// sample counts as broken rather than slightly off (York Urban has endpoints a few
/// pixels past the border).
pub const OUTSIDE_TOLERANCE: f32 = 0.05;

/// Check and clip labels to the image `[0, w] × [0, h]`. Segments reaching further than
/// [`OUTSIDE_TOLERANCE`] outside, or with NaN, make the whole sample bad.
pub fn clip_labels(lines: &[[f64; 4]], w: u32, h: u32) -> Result<Vec<Line>, String> {
    let (wf, hf) = (w as f32, h as f32);
    let (mx, my) = (OUTSIDE_TOLERANCE * wf, OUTSIDE_TOLERANCE * hf);
    let mut out = Vec::with_capacity(lines.len());
    for (i, l) in lines.iter().enumerate() {
        let l = [l[0] as f32, l[1] as f32, l[2] as f32, l[3] as f32];
        if l.iter().any(|v| !v.is_finite()) {
            return Err(format!("segment {i} has a non-finite coordinate"));
        }
        let far = |x: f32, y: f32| x < -mx || y < -my || x > wf + mx || y > hf + my;
        if far(l[0], l[1]) || far(l[2], l[3]) {
            return Err(format!("segment {i} {l:?} lies far outside the {w}x{h} image"));
        }
        if let Some(c) = clip_segment(l, wf, hf) {
            out.push(c);
        }
    }
    Ok(out)
}

/// Liang–Barsky clipping of a segment to `[0, w] × [0, h]`; `None` if nothing is left.
pub fn clip_segment(l: Line, w: f32, h: f32) -> Option<Line> {
    let (dx, dy) = (l[2] - l[0], l[3] - l[1]);
    let (mut t0, mut t1) = (0.0f32, 1.0f32);
    for (p, q) in [(-dx, l[0]), (dx, w - l[0]), (-dy, l[1]), (dy, h - l[1])] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    if t0 >= t1 {
        return None;
    }
    // Clamp away the last float rounding of the parametric form.
    let (cx, cy) = (|x: f32| x.clamp(0.0, w), |y: f32| y.clamp(0.0, h));
    Some([cx(l[0] + t0 * dx), cy(l[1] + t0 * dy), cx(l[0] + t1 * dx), cy(l[1] + t1 * dy)])
}

/// Scale image-pixel segments to the 128 grid.
pub fn to_grid(lines: &[Line], w: u32, h: u32) -> Vec<Line> {
    let (sx, sy) = (crate::preprocess::GRID / w as f32, crate::preprocess::GRID / h as f32);
    lines.iter().map(|l| [l[0] * sx, l[1] * sy, l[2] * sx, l[3] * sy]).collect()
}

/// Basename of a path-like string.
pub fn basename(name: &str) -> &str {
    name.rsplit(['/', '\\']).next().unwrap_or(name)
}

/// Load an L-CNN dataset: the label file and the directory its images are in.
/// With `subset`, only those file names (basenames) are kept. Bad samples are returned
/// in the second list, never fatal.
pub fn load_lcnn(
    labels: &Path,
    images: &Path,
    subset: Option<&[String]>,
) -> Result<(Vec<Sample>, Vec<Skipped>), DataError> {
    load_lcnn_scored(labels, images, subset, None)
}

/// [`load_lcnn`] keeping, with `min_score`, only the segments scored at least that
/// (a pseudo-labelled set's lines of high agreement); a file without scores is then an
/// error.
pub fn load_lcnn_scored(
    labels: &Path,
    images: &Path,
    subset: Option<&[String]>,
    min_score: Option<f64>,
) -> Result<(Vec<Sample>, Vec<Skipped>), DataError> {
    let mut samples = Vec::new();
    let mut skipped = Vec::new();
    for mut e in read_lcnn(labels)? {
        if let Some(min) = min_score {
            let Some(scores) = e.scores.as_ref().filter(|s| s.len() == e.lines.len()) else {
                return Err(DataError::BadLabels {
                    path: labels.display().to_string(),
                    what: format!("{}: no score per segment to keep those of at least {min}", e.filename),
                });
            };
            e.lines = e.lines.iter().zip(scores).filter(|&(_, &s)| s >= min).map(|(l, _)| *l).collect();
        }
        let name = basename(&e.filename).to_string();
        if subset.is_some_and(|s| !s.iter().any(|k| basename(k) == name)) {
            continue;
        }
        let image = images.join(&name);
        if !image.is_file() {
            skipped
                .push(Skipped { path: image.display().to_string(), reason: "image file not found".into() });
            continue;
        }
        match clip_labels(&e.lines, e.width, e.height) {
            Ok(lines) if e.width > 0 && e.height > 0 => {
                samples.push(Sample { image, width: e.width, height: e.height, lines })
            }
            Ok(_) => {
                skipped.push(Skipped { path: image.display().to_string(), reason: "zero image size".into() })
            }
            Err(reason) => skipped.push(Skipped { path: image.display().to_string(), reason }),
        }
    }
    if samples.is_empty() {
        return Err(DataError::Empty { path: labels.display().to_string(), what: "no usable samples" });
    }
    Ok((samples, skipped))
}

/// Read a name list for `--subset`: a JSON list of file names, or `FILE:KEY` naming a
/// list inside a JSON object (York Urban's `split.json:test`).
pub fn read_subset(spec: &str) -> Result<Vec<String>, DataError> {
    let (file, key) = match spec.rsplit_once(':') {
        Some((f, k)) if !k.contains('/') && !k.is_empty() && Path::new(f).is_file() => (f, Some(k)),
        _ => (spec, None),
    };
    let text =
        std::fs::read_to_string(file).map_err(|source| DataError::Io { path: file.to_string(), source })?;
    let json = |source| DataError::Json { path: file.to_string(), source };
    let names: Vec<String> = match key {
        None => serde_json::from_str(&text).map_err(json)?,
        Some(k) => {
            let mut obj: serde_json::Map<String, serde_json::Value> =
                serde_json::from_str(&text).map_err(json)?;
            let v = obj.remove(k).ok_or_else(|| DataError::BadLabels {
                path: file.to_string(),
                what: format!("no key \"{k}\" in the split file"),
            })?;
            serde_json::from_value(v).map_err(json)?
        }
    };
    if names.is_empty() {
        return Err(DataError::Empty { path: spec.to_string(), what: "subset lists no images" });
    }
    Ok(names)
}

/// York Urban as laid out in `shared/data/york-urban`: `images/`, `line-segment.json`
/// (dense) or `manhattan.json`, and `split.json`.
pub fn load_york(root: &Path, gt: &str, split: &str) -> Result<(Vec<Sample>, Vec<Skipped>), DataError> {
    let subset = read_subset(&format!("{}:{split}", root.join("split.json").display()))?;
    load_lcnn(&root.join(format!("{gt}.json")), &root.join("images"), Some(&subset))
}

/// Per-image label file of a folder dataset.
#[derive(Debug, Deserialize)]
struct FolderLabels {
    lines: Vec<[f64; 4]>,
}

/// A folder of images, each with a JSON of the same stem holding `{"lines": [...]}` in
/// image pixels. Images without a JSON are skipped and reported.
pub fn load_folder(dir: &Path) -> Result<(Vec<Sample>, Vec<Skipped>), DataError> {
    let rd =
        std::fs::read_dir(dir).map_err(|source| DataError::Io { path: dir.display().to_string(), source })?;
    let mut paths: Vec<PathBuf> =
        rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| is_image(p)).collect();
    paths.sort();
    let (mut samples, mut skipped) = (Vec::new(), Vec::new());
    for image in paths {
        let label = image.with_extension("json");
        let entry = std::fs::read_to_string(&label)
            .map_err(|e| e.to_string())
            .and_then(|t| serde_json::from_str::<FolderLabels>(&t).map_err(|e| e.to_string()));
        let dims = image::image_dimensions(&image).map_err(|e| e.to_string());
        match (entry, dims) {
            (Ok(l), Ok((w, h))) => match clip_labels(&l.lines, w, h) {
                Ok(lines) => samples.push(Sample { image, width: w, height: h, lines }),
                Err(reason) => skipped.push(Skipped { path: label.display().to_string(), reason }),
            },
            (Err(reason), _) => skipped.push(Skipped { path: label.display().to_string(), reason }),
            (_, Err(reason)) => skipped.push(Skipped { path: image.display().to_string(), reason }),
        }
    }
    if samples.is_empty() {
        return Err(DataError::Empty {
            path: dir.display().to_string(),
            what: "no labelled images in directory",
        });
    }
    Ok((samples, skipped))
}

/// Whether a path has an image extension the tools read (jpg, jpeg, png, bmp, pgm).
pub fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png" | "bmp" | "pgm"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_keeps_direction_and_drops_outside() {
        assert_eq!(clip_segment([-10.0, 5.0, 10.0, 5.0], 20.0, 20.0), Some([0.0, 5.0, 10.0, 5.0]));
        assert_eq!(clip_segment([30.0, 5.0, 40.0, 5.0], 20.0, 20.0), None);
        let l = clip_labels(&[[-2.0, 0.0, 10.0, 12.0]], 100, 100).unwrap();
        assert_eq!(l, vec![[0.0, 2.0, 10.0, 12.0]]);
        assert!(clip_labels(&[[-50.0, 0.0, 10.0, 12.0]], 100, 100).is_err());
    }

    #[test]
    fn york_urban_loads_with_its_split() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/york-urban");
        let (train, skipped) = load_york(&root, "line-segment", "train").unwrap();
        let (test, _) = load_york(&root, "manhattan", "test").unwrap();
        assert_eq!(train.len() + skipped.len(), 51);
        assert_eq!(test.len(), 51);
        let names = |v: &[Sample]| v.iter().map(|s| s.image.clone()).collect::<Vec<_>>();
        assert!(names(&train).iter().all(|n| !names(&test).contains(n)), "train and test overlap");
        assert!(train.iter().all(|s| s.lines.iter().all(|l| l.iter().all(|v| *v >= 0.0 && *v <= 640.0))));
    }

    #[test]
    fn bad_paths_and_json_give_errors_naming_the_file() {
        let err = read_lcnn(Path::new("/nonexistent/train.json")).unwrap_err().to_string();
        assert!(err.contains("/nonexistent/train.json"), "{err}");
        let dir = std::env::temp_dir().join(format!("milsd-labels-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("bad.json");
        std::fs::write(&bad, "[{\"filename\": 3}]").unwrap();
        let err = read_lcnn(&bad).unwrap_err().to_string();
        assert!(err.contains("bad.json") && err.contains("invalid label JSON"), "{err}");
        std::fs::write(&bad, "[]").unwrap();
        assert!(read_lcnn(&bad).unwrap_err().to_string().contains("no images"));
        let err = load_folder(&dir).unwrap_err().to_string();
        assert!(err.contains("no labelled images"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn scored_labels_keep_the_lines_of_at_least_the_minimum_score() {
        let dir = std::env::temp_dir().join(format!("milsd-scored-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        image::GrayImage::new(64, 48).save(dir.join("a.png")).unwrap();
        let labels = dir.join("train.json");
        let lines = "[[1, 1, 30, 1], [2, 5, 2, 40], [10, 10, 50, 40]]";
        let entry = |scores: &str| {
            format!(r#"[{{"filename": "a.png", "width": 64, "height": 48, "lines": {lines}{scores}}}]"#)
        };
        std::fs::write(&labels, entry(r#", "scores": [0.9, 0.3, 0.6]"#)).unwrap();
        let kept = |min| load_lcnn_scored(&labels, &dir, None, min).unwrap().0[0].lines.len();
        assert_eq!((kept(None), kept(Some(0.6)), kept(Some(0.95))), (3, 2, 0));
        std::fs::write(&labels, entry("")).unwrap();
        let err = load_lcnn_scored(&labels, &dir, None, Some(0.5)).unwrap_err().to_string();
        assert!(err.contains("train.json") && err.contains("no score per segment"), "{err}");
        assert_eq!(load_lcnn(&labels, &dir, None).unwrap().0[0].lines.len(), 3);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn subset_reads_lists_and_split_keys() {
        let split = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/york-urban/split.json");
        let test = read_subset(&format!("{}:test", split.display())).unwrap();
        assert_eq!(test.len(), 51);
        let err = read_subset(&format!("{}:nope", split.display())).unwrap_err().to_string();
        assert!(err.contains("nope"));
    }
}
