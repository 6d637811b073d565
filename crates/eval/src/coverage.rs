//! Coverage (Q1) and noise suppression (Q2): how much of the ground truth's line pixels a
//! detector draws, and how much of what it draws lies on ground truth. The paper cites
//! both from its FPGA predecessor without a definition; this is ours.
//!
//! GT segments and the predictions scored at least a threshold (the default of
//! `milsd detect`, 0.25) are rasterised into the 128² grid: a segment marks every cell
//! that one of its points at most a quarter cell apart (both endpoints included) falls
//! in, endpoints clamped into the grid. Then, pooled over all images:
//! - Q1 = the share of GT cells with a predicted cell within 1 cell (the 3x3 block
//!   around it);
//! - Q2 = the share of predicted cells with a GT cell within 1 cell.
//!
//! Pooling (sums of cells over the images, not a mean of per-image shares) keeps an image
//! with few lines from weighing as much as a dense one. Q2 is `None` when nothing was
//! predicted, Q1 when there is no GT.

use crate::{ImageEval, Seg};

/// Side of the grid the segments live in.
pub const GRID: usize = 128;
/// Spacing, in cells, of the points a segment is sampled at.
const STEP: f64 = 0.25;

/// Q1 and Q2 with the cell counts they come from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Coverage {
    /// Share of GT line cells within 1 cell of a predicted line (`None`: no GT).
    #[serde(rename = "Q1")]
    pub q1: Option<f64>,
    /// Share of predicted line cells within 1 cell of a GT line (`None`: no prediction).
    #[serde(rename = "Q2")]
    pub q2: Option<f64>,
    /// GT line cells, all images.
    pub gt_cells: usize,
    /// Predicted line cells, all images.
    pub pred_cells: usize,
}

/// A 128² bitmap of line cells.
struct Raster(Vec<bool>);

impl Raster {
    fn of<'a>(segments: impl Iterator<Item = &'a Seg>) -> Raster {
        let mut r = Raster(vec![false; GRID * GRID]);
        for s in segments {
            r.draw(s);
        }
        r
    }

    fn draw(&mut self, s: &Seg) {
        if s.iter().any(|v| !v.is_finite()) {
            return;
        }
        let max = GRID as f64 - 1e-9;
        let [x1, y1, x2, y2] = s.map(|v| v.clamp(0.0, max));
        let steps = ((x2 - x1).hypot(y2 - y1) / STEP).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let t = k as f64 / steps as f64;
            let (x, y) = (x1 + t * (x2 - x1), y1 + t * (y2 - y1));
            self.0[y as usize * GRID + x as usize] = true;
        }
    }

    fn cells(&self) -> usize {
        self.0.iter().filter(|&&c| c).count()
    }

    /// Whether some cell of the 3x3 block around `(i, j)` is set.
    fn near(&self, i: usize, j: usize) -> bool {
        let rows = i.saturating_sub(1)..=(i + 1).min(GRID - 1);
        rows.into_iter().any(|y| (j.saturating_sub(1)..=(j + 1).min(GRID - 1)).any(|x| self.0[y * GRID + x]))
    }

    /// Cells of `self` with a cell of `other` within 1 cell.
    fn near_count(&self, other: &Raster) -> usize {
        (0..GRID * GRID).filter(|&c| self.0[c] && other.near(c / GRID, c % GRID)).count()
    }
}

/// Q1 and Q2 over `images`, predictions scored at least `min_score`.
pub fn coverage(images: &[ImageEval], min_score: f64) -> Coverage {
    let (mut gt_cells, mut pred_cells, mut gt_hit, mut pred_hit) = (0, 0, 0, 0);
    for img in images {
        let gt = Raster::of(img.gt.iter());
        let kept = img.pred.iter().zip(&img.scores).filter(|&(_, &s)| s >= min_score).map(|(p, _)| p);
        let pred = Raster::of(kept);
        gt_cells += gt.cells();
        pred_cells += pred.cells();
        gt_hit += gt.near_count(&pred);
        pred_hit += pred.near_count(&gt);
    }
    let share = |hit: usize, all: usize| (all > 0).then(|| hit as f64 / all as f64);
    Coverage { q1: share(gt_hit, gt_cells), q2: share(pred_hit, pred_cells), gt_cells, pred_cells }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(gt: Vec<Seg>, pred: Vec<Seg>, scores: Vec<f64>) -> ImageEval {
        ImageEval { gt, pred, scores }
    }

    #[test]
    fn rasterised_cells_by_hand() {
        // Horizontal along row 10 from x = 2.5 to 7.5: cells 2..=7, six of them.
        assert_eq!(Raster::of([[2.5, 10.5, 7.5, 10.5]].iter()).cells(), 6);
        // A diagonal from (0.5, 0.5) to (3.5, 3.5): its points have x = y, so it crosses
        // cell corners exactly and marks the four diagonal cells only.
        let d = Raster::of([[0.5, 0.5, 3.5, 3.5]].iter());
        assert!((0..4).all(|k| d.0[k * GRID + k]));
        assert_eq!(d.cells(), 4);
        // Endpoints outside the grid are clamped into it; NaN draws nothing.
        assert_eq!(Raster::of([[-5.0, 0.5, 2.5, 0.5]].iter()).cells(), 3);
        assert_eq!(Raster::of([[f64::NAN, 0.5, 2.5, 0.5]].iter()).cells(), 0);
    }

    #[test]
    fn hand_worked_q1_q2() {
        // GT: row 20, x 10..=29 (20 cells). Predictions: the same line one row lower over
        // x 10..=19 (10 cells, all within 1 cell of GT, covering GT x 9..=20 → GT cells
        // 10..=20, 11 of them), a stray line on row 60 over x 50..=54 (5 cells, no GT near),
        // and a line scored under the threshold, ignored.
        let gt = vec![[10.5, 20.5, 29.5, 20.5]];
        let pred = vec![[10.5, 21.5, 19.5, 21.5], [50.5, 60.5, 54.5, 60.5], [10.5, 20.5, 29.5, 20.5]];
        let c = coverage(&[image(gt, pred, vec![0.9, 0.5, 0.1])], 0.25);
        assert_eq!((c.gt_cells, c.pred_cells), (20, 15));
        assert_eq!(c.q1, Some(11.0 / 20.0));
        assert_eq!(c.q2, Some(10.0 / 15.0));
    }

    #[test]
    fn pooled_over_images_and_empty_cases() {
        let line = [0.5, 0.5, 9.5, 0.5];
        // Image 1 found entirely, image 2 (30 GT cells) not at all: pooled 10 / 40.
        let a = image(vec![line], vec![line], vec![1.0]);
        let b = image(vec![[0.5, 50.5, 29.5, 50.5]], vec![], vec![]);
        let c = coverage(&[a, b], 0.25);
        assert_eq!(c.q1, Some(10.0 / 40.0));
        assert_eq!(c.q2, Some(1.0));
        let none = coverage(&[image(vec![], vec![], vec![])], 0.25);
        assert_eq!((none.q1, none.q2), (None, None));
    }
}
