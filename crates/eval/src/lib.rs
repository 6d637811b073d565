//! # milsd-eval
//!
//! Structural average precision (sAP) as L-CNN computes it, in the 128x128 space:
//!
//! 1. Per image, predictions are sorted by score descending with a **stable** sort (ties
//!    keep the order of the prediction file).
//! 2. A prediction's distance to a GT segment is the smaller, over both endpoint
//!    orderings, of the summed squared endpoint distances. It looks only at its nearest
//!    GT: a true positive if that distance is `< t` and that GT is not yet matched, else
//!    a false positive.
//! 3. All images' predictions, concatenated in the order of the GT file, are sorted by
//!    score descending with a second stable sort; cumulative TP/FP give recall
//!    (TP / all GT) and precision (TP / (TP + FP)).
//! 4. AP is the area under the precision envelope made monotone from the right, with
//!    recall padded by 0 and 1 and precision by 0 and 0; reported ×100.

pub mod by_length;
pub mod coverage;
mod files;

pub use by_length::{Bucket, by_length};
pub use coverage::{Coverage, coverage};
pub use files::{EvalError, GtEntry, PredEntry, match_files, read_gt, read_pred};

/// A segment `[x1, y1, x2, y2]`.
pub type Seg = [f64; 4];

/// Squared endpoint distance, the smaller over both endpoint orderings.
pub fn seg_distance(p: &Seg, g: &Seg) -> f64 {
    let d = |ax: f64, ay: f64, bx: f64, by: f64| (ax - bx).powi(2) + (ay - by).powi(2);
    let same = d(p[0], p[1], g[0], g[1]) + d(p[2], p[3], g[2], g[3]);
    let swapped = d(p[0], p[1], g[2], g[3]) + d(p[2], p[3], g[0], g[1]);
    same.min(swapped)
}

/// One image: GT segments and scored predictions, in the 128 space.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ImageEval {
    /// Ground truth.
    pub gt: Vec<Seg>,
    /// Predictions.
    pub pred: Vec<Seg>,
    /// One score per prediction.
    pub scores: Vec<f64>,
}

/// The GT segment nearest to prediction `i` and its distance (`None` without GT).
pub(crate) fn nearest_gt(img: &ImageEval, i: usize) -> Option<(usize, f64)> {
    img.gt
        .iter()
        .enumerate()
        .map(|(j, g)| (j, seg_distance(&img.pred[i], g)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// Per-image matching result at one threshold: `(score, is_tp)` in the image's sorted
/// order.
pub fn match_image(img: &ImageEval, threshold: f64) -> Vec<(f64, bool)> {
    let mut order: Vec<usize> = (0..img.pred.len()).collect();
    // Stable: ties keep file order. NaN scores are rejected when files are read.
    order.sort_by(|&a, &b| img.scores[b].total_cmp(&img.scores[a]));
    let mut matched = vec![false; img.gt.len()];
    order
        .into_iter()
        .map(|i| {
            let tp = match nearest_gt(img, i) {
                Some((j, d)) if d < threshold && !matched[j] => {
                    matched[j] = true;
                    true
                }
                _ => false,
            };
            (img.scores[i], tp)
        })
        .collect()
}

/// A precision/recall curve and its AP.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Recall after each prediction, in global score order.
    pub recall: Vec<f64>,
    /// Precision after each prediction.
    pub precision: Vec<f64>,
    /// Area under the monotone precision envelope, ×100.
    pub ap: f64,
}

/// AP from recall/precision points, L-CNN's `ap()`.
pub fn average_precision(recall: &[f64], precision: &[f64]) -> f64 {
    let mut r = Vec::with_capacity(recall.len() + 2);
    r.push(0.0);
    r.extend_from_slice(recall);
    r.push(1.0);
    let mut p = Vec::with_capacity(precision.len() + 2);
    p.push(0.0);
    p.extend_from_slice(precision);
    p.push(0.0);
    for i in (0..p.len() - 1).rev() {
        p[i] = p[i].max(p[i + 1]);
    }
    (1..r.len()).filter(|&i| r[i] != r[i - 1]).map(|i| (r[i] - r[i - 1]) * p[i]).sum::<f64>() * 100.0
}

/// sAP at `threshold` over images in GT-file order.
pub fn sap(images: &[ImageEval], threshold: f64) -> Curve {
    let n_gt: usize = images.iter().map(|i| i.gt.len()).sum();
    let mut all: Vec<(f64, bool)> = images.iter().flat_map(|i| match_image(i, threshold)).collect();
    all.sort_by(|a, b| b.0.total_cmp(&a.0)); // stable: the second sort of the protocol
    let (mut tp, mut fp) = (0usize, 0usize);
    let (mut recall, mut precision) = (Vec::with_capacity(all.len()), Vec::with_capacity(all.len()));
    for (_, is_tp) in all {
        if is_tp {
            tp += 1
        } else {
            fp += 1
        }
        recall.push(if n_gt == 0 { 0.0 } else { tp as f64 / n_gt as f64 });
        precision.push(tp as f64 / (tp + fp) as f64);
    }
    let ap = average_precision(&recall, &precision);
    Curve { recall, precision, ap }
}

/// The oracle: the same candidates re-ranked by their true labels at `threshold`
/// (every true positive, in its score order, before every false positive), then scored
/// as usual. It is the ceiling of the candidate set — what a perfect verifier would
/// reach — and equals 100 × the fraction of GT its true positives recall.
pub fn oracle(images: &[ImageEval], threshold: f64) -> Curve {
    let relabelled: Vec<ImageEval> = images
        .iter()
        .map(|img| {
            // Scores are probabilities in [0, 1]: +2 lifts every true positive above
            // every false positive and keeps the order within each group.
            let tp = true_positives(img, threshold);
            let scores = img.scores.iter().zip(&tp).map(|(&s, &t)| if t { s + 2.0 } else { s }).collect();
            ImageEval { scores, ..img.clone() }
        })
        .collect();
    sap(&relabelled, threshold)
}

/// Whether each prediction (in file order) is a true positive at `threshold`.
pub fn true_positives(img: &ImageEval, threshold: f64) -> Vec<bool> {
    let mut order: Vec<usize> = (0..img.pred.len()).collect();
    order.sort_by(|&a, &b| img.scores[b].total_cmp(&img.scores[a]));
    let mut tp = vec![false; img.pred.len()];
    for (&i, (_, is_tp)) in order.iter().zip(match_image(img, threshold)) {
        tp[i] = is_tp;
    }
    tp
}

/// Oracle sAP5/10/15 (see [`oracle`]) and counts.
pub fn oracle_summary(images: &[ImageEval]) -> Summary {
    Summary {
        sap5: oracle(images, 5.0).ap,
        sap10: oracle(images, 10.0).ap,
        sap15: oracle(images, 15.0).ap,
        ..summary(images)
    }
}

/// sAP5/10/15 and counts.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Summary {
    /// sAP at 5.
    #[serde(rename = "sAP5")]
    pub sap5: f64,
    /// sAP at 10.
    #[serde(rename = "sAP10")]
    pub sap10: f64,
    /// sAP at 15.
    #[serde(rename = "sAP15")]
    pub sap15: f64,
    /// Images evaluated.
    pub images: usize,
    /// GT segments.
    pub gt: usize,
    /// Predictions.
    pub pred: usize,
}

/// The three standard thresholds.
pub fn summary(images: &[ImageEval]) -> Summary {
    Summary {
        sap5: sap(images, 5.0).ap,
        sap10: sap(images, 10.0).ap,
        sap15: sap(images, 15.0).ap,
        images: images.len(),
        gt: images.iter().map(|i| i.gt.len()).sum(),
        pred: images.iter().map(|i| i.pred.len()).sum(),
    }
}

#[cfg(test)]
mod tests;
