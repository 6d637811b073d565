//! Detection quality per ground-truth length: which lines a detector finds, short or long.
//!
//! GT segments are put in buckets by their length in the 128² space (default edges 8, 17
//! and 32 cells). Per bucket:
//! - `share`: its fraction of all GT;
//! - `recall[k]`: the fraction of its GT that some prediction among the image's 300
//!   best-scored (any score) lies within summed squared endpoint distance `< t_k` of
//!   (either endpoint order; no one-to-one matching), at `t = 5, 10, 15`;
//! - `recall_scored[k]`: the same with only predictions scored at least the default
//!   threshold 0.25;
//! - `sap[k]`: sAP against this bucket's GT alone. Predictions are matched as in [`sap`]
//!   against all GT; one matched to a GT of another bucket (its nearest GT lies there,
//!   within `t`) is left out of this bucket's ranking rather than counted as false, and
//!   one near no GT is a false positive in every bucket.

use crate::{ImageEval, Seg, average_precision, nearest_gt, seg_distance};

/// The distance thresholds of sAP5/10/15.
pub const THRESHOLDS: [f64; 3] = [5.0, 10.0, 15.0];
/// The default bucket edges, in cells of the 128² grid.
pub const DEFAULT_EDGES: [f64; 3] = [8.0, 17.0, 32.0];
/// Predictions per image that the recall looks at.
pub const RECALL_TOP: usize = 300;
/// The default score threshold of `milsd detect`.
pub const DEFAULT_SCORE: f64 = 0.25;

/// One length bucket's figures.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Bucket {
    /// Lower edge (cells), inclusive.
    pub from: f64,
    /// Upper edge (cells), exclusive; `None`: unbounded.
    pub to: Option<f64>,
    /// GT segments in the bucket.
    pub gt: usize,
    /// Fraction of all GT.
    pub share: f64,
    /// Recall at distance 5, 10, 15 over the top 300 predictions of each image.
    pub recall: [f64; 3],
    /// Recall at distance 5, 10, 15 over predictions scored at least 0.25.
    pub recall_scored: [f64; 3],
    /// sAP5, sAP10, sAP15 against the bucket's GT alone.
    pub sap: [f64; 3],
}

fn length(s: &Seg) -> f64 {
    (s[2] - s[0]).hypot(s[3] - s[1])
}

/// The bucket of a length given the ascending `edges`.
fn bucket_of(len: f64, edges: &[f64]) -> usize {
    edges.iter().take_while(|&&e| len >= e).count()
}

/// Whether GT segment `g` has a prediction among `preds` within `t`.
fn found(g: &Seg, preds: &[&Seg], t: f64) -> bool {
    preds.iter().any(|p| seg_distance(p, g) < t)
}

/// Per image, its predictions in score order (stable) with the bucket each matched GT
/// belongs to at threshold `t`: `Some((bucket, is_tp))` when matched to a GT of that
/// bucket (TP, or FP because that GT was taken), `None` when near no GT.
fn matched_buckets(img: &ImageEval, edges: &[f64], t: f64) -> Vec<(f64, Option<(usize, bool)>)> {
    let mut order: Vec<usize> = (0..img.pred.len()).collect();
    order.sort_by(|&a, &b| img.scores[b].total_cmp(&img.scores[a]));
    let mut taken = vec![false; img.gt.len()];
    order
        .into_iter()
        .map(|i| {
            let m = match nearest_gt(img, i) {
                Some((j, d)) if d < t => {
                    let tp = !taken[j];
                    taken[j] = true;
                    Some((bucket_of(length(&img.gt[j]), edges), tp))
                }
                _ => None,
            };
            (img.scores[i], m)
        })
        .collect()
}

/// The figures of every bucket for ascending `edges` (cells).
pub fn by_length(images: &[ImageEval], edges: &[f64]) -> Vec<Bucket> {
    let n_buckets = edges.len() + 1;
    let total: usize = images.iter().map(|i| i.gt.len()).sum();
    let mut gt = vec![0usize; n_buckets];
    let mut hits = vec![[0usize; 3]; n_buckets];
    let mut hits_scored = vec![[0usize; 3]; n_buckets];
    for img in images {
        let mut order: Vec<usize> = (0..img.pred.len()).collect();
        order.sort_by(|&a, &b| img.scores[b].total_cmp(&img.scores[a]));
        let top: Vec<&Seg> = order.iter().take(RECALL_TOP).map(|&i| &img.pred[i]).collect();
        let scored: Vec<&Seg> =
            order.iter().take_while(|&&i| img.scores[i] >= DEFAULT_SCORE).map(|&i| &img.pred[i]).collect();
        for g in &img.gt {
            let b = bucket_of(length(g), edges);
            gt[b] += 1;
            for (k, &t) in THRESHOLDS.iter().enumerate() {
                hits[b][k] += found(g, &top, t) as usize;
                hits_scored[b][k] += found(g, &scored, t) as usize;
            }
        }
    }
    let mut sap = vec![[0.0f64; 3]; n_buckets];
    for (k, &t) in THRESHOLDS.iter().enumerate() {
        let mut all: Vec<(f64, Option<(usize, bool)>)> =
            images.iter().flat_map(|img| matched_buckets(img, edges, t)).collect();
        all.sort_by(|a, b| b.0.total_cmp(&a.0)); // stable, as in `sap`
        for (b, ap) in sap.iter_mut().enumerate() {
            let (mut tp, mut fp) = (0usize, 0usize);
            let (mut recall, mut precision) = (Vec::new(), Vec::new());
            for &(_, m) in &all {
                match m {
                    Some((mb, is_tp)) if mb == b => {
                        if is_tp {
                            tp += 1
                        } else {
                            fp += 1
                        }
                    }
                    Some(_) => continue,
                    None => fp += 1,
                }
                recall.push(if gt[b] == 0 { 0.0 } else { tp as f64 / gt[b] as f64 });
                precision.push(tp as f64 / (tp + fp) as f64);
            }
            ap[k] = average_precision(&recall, &precision);
        }
    }
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    (0..n_buckets)
        .map(|b| Bucket {
            from: if b == 0 { 0.0 } else { edges[b - 1] },
            to: edges.get(b).copied(),
            gt: gt[b],
            share: ratio(gt[b], total),
            recall: hits[b].map(|h| ratio(h, gt[b])),
            recall_scored: hits_scored[b].map(|h| ratio(h, gt[b])),
            sap: sap[b],
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn img(gt: Vec<Seg>, pred: Vec<(Seg, f64)>) -> ImageEval {
        let (pred, scores) = pred.into_iter().unzip();
        ImageEval { gt, pred, scores }
    }

    #[test]
    fn a_hand_worked_image() {
        // GT: a short line (length 4), a middle one (10) and a long one (40).
        let short = [10.0, 10.0, 14.0, 10.0];
        let middle = [0.0, 50.0, 10.0, 50.0];
        let long = [20.0, 100.0, 60.0, 100.0];
        // Predictions: the short line exactly (0.9); the long one with an endpoint off
        // by 3 cells (distance 9: found at 10 and 15, not at 5; score 0.2, under the
        // default threshold); a duplicate of the short line (0.5: a false positive
        // matched to the short bucket); a line near nothing (0.8).
        let preds = vec![
            (short, 0.9),
            ([20.0, 100.0, 63.0, 100.0], 0.2),
            ([10.0, 10.0, 14.0, 10.0], 0.5),
            ([100.0, 0.0, 120.0, 0.0], 0.8),
        ];
        let b = by_length(&[img(vec![short, middle, long], preds)], &[8.0, 17.0, 32.0]);
        assert_eq!(b.len(), 4);
        assert_eq!(b.iter().map(|b| b.gt).collect::<Vec<_>>(), [1, 1, 0, 1]);
        assert!((b[0].share - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(b[0].recall, [1.0, 1.0, 1.0]);
        assert_eq!(b[1].recall, [0.0, 0.0, 0.0]);
        assert_eq!(b[3].recall, [0.0, 1.0, 1.0]);
        assert_eq!(b[3].recall_scored, [0.0, 0.0, 0.0]);
        // Short bucket, any threshold: ranking TP (0.9), FP near nothing (0.8), FP
        // duplicate (0.5); the long line's prediction is left out. Recall 1 at
        // precision 1: AP 100.
        assert_eq!(b[0].sap, [100.0; 3]);
        // Long bucket at 10: FP (0.8) then TP (0.2): recall 1 at precision 1/2 → 50;
        // the short line's TP and duplicate are left out. At 5 the long prediction is
        // near no GT: two FPs, AP 0.
        assert_eq!(b[3].sap, [0.0, 50.0, 50.0]);
        // An empty bucket scores 0.
        assert_eq!(b[2].sap, [0.0; 3]);
        assert_eq!(b[2].to, Some(32.0));
        assert_eq!(b[3].to, None);
    }

    #[test]
    fn one_bucket_equals_the_plain_sap() {
        let gt = vec![[0.0, 0.0, 10.0, 0.0], [5.0, 5.0, 5.0, 30.0]];
        let pred =
            vec![([0.0, 1.0, 10.0, 1.0], 0.7), ([5.0, 6.0, 5.0, 31.0], 0.4), ([50.0, 5.0, 60.0, 5.0], 0.6)];
        let images = [img(gt, pred)];
        let b = by_length(&images, &[]);
        let s = crate::summary(&images);
        assert_eq!(b[0].sap, [s.sap5, s.sap10, s.sap15]);
    }
}
