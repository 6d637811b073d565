//! Training targets: segments on the 128 grid → dense maps, `[maps][y][x]` f32, for
//! the three representations (DESIGN.md, Targets and loss).
//!
//! Grid convention: cell `(i, j)` covers `[j, j+1) × [i, i+1)`, its centre is
//! `(j + 0.5, i + 0.5)`. Per segment a 5x5 Gaussian (σ = 1 cell) centred on the exact
//! midpoint is evaluated at the 25 cell centres around it; overlapping segments take
//! the max, and the geometry maps of a cell belong to the segment with the largest
//! Gaussian value there.

use crate::Line;
use milsd_core::Representation;
use milsd_core::decode::MapSource;

/// Cells where the center target exceeds this carry geometry loss.
pub const MASK_THRESHOLD: f32 = 0.1;
/// Gaussian σ in cells.
pub const SIGMA: f32 = 1.0;
/// A center target that carries no loss (see [`ignore_doubtful`]).
pub const IGNORE: f32 = -1.0;

/// Dense targets of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct Targets {
    /// Grid side.
    pub size: usize,
    /// Representation.
    pub repr: Representation,
    /// `[repr.maps()][size][size]`.
    pub maps: Vec<f32>,
}

impl Targets {
    /// Value of map `m` at `(y, x)`.
    pub fn at(&self, m: usize, y: usize, x: usize) -> f32 {
        self.maps[(m * self.size + y) * self.size + x]
    }
}

/// Segments with a canonical endpoint order: smaller x first, ties by smaller y
/// (segments have no direction; without an order v2 learns the mean of both).
pub fn canonical(l: Line) -> Line {
    if (l[2], l[3]) < (l[0], l[1]) { [l[2], l[3], l[0], l[1]] } else { l }
}

/// Lines longer than `piece` cut into pieces of length `piece` that overlap by at least
/// half (`k = ⌈(L − piece) / (piece / 2)⌉ + 1` pieces, evenly spaced from one end to the
/// other), so that each piece's midpoint cell can see both its ends; shorter lines are
/// kept. The targets of a piece-trained model (`milsd_core::decode::link`).
pub fn pieces(lines: &[Line], piece: f32) -> Vec<Line> {
    let mut out = Vec::with_capacity(lines.len());
    for &l in lines {
        let [x1, y1, x2, y2] = l;
        let len = (x2 - x1).hypot(y2 - y1);
        if !(len > piece && piece > 0.0) {
            out.push(l);
            continue;
        }
        let k = ((len - piece) / (piece / 2.0)).ceil() as usize + 1;
        let (ux, uy) = ((x2 - x1) / len, (y2 - y1) / len);
        let step = (len - piece) / (k - 1) as f32;
        out.extend((0..k).map(|i| {
            let s = i as f32 * step;
            [x1 + s * ux, y1 + s * uy, x1 + (s + piece) * ux, y1 + (s + piece) * uy]
        }));
    }
    out
}

/// Encode segments (grid coordinates) for `repr` on a `size × size` grid.
pub fn encode(repr: Representation, lines: &[Line], size: usize) -> Targets {
    let n = size * size;
    let mut maps = vec![0f32; repr.maps() * n];
    if repr == Representation::Heatmap {
        for l in lines {
            rasterize(l, size, &mut maps);
        }
        return Targets { size, repr, maps };
    }
    let s = size as f32;
    for l in lines {
        let l = canonical(*l);
        let (dx, dy) = (l[2] - l[0], l[3] - l[1]);
        let len = (dx * dx + dy * dy).sqrt();
        if len < 1e-3 {
            continue;
        }
        let (mx, my) = (0.5 * (l[0] + l[2]), 0.5 * (l[1] + l[3]));
        let theta = dy.atan2(dx);
        let (ci, cj) = (my.floor() as isize, mx.floor() as isize);
        for i in ci - 2..=ci + 2 {
            for j in cj - 2..=cj + 2 {
                if i < 0 || j < 0 || i >= size as isize || j >= size as isize {
                    continue;
                }
                let (cy, cx) = (i as f32 + 0.5, j as f32 + 0.5);
                let g = (-((cx - mx).powi(2) + (cy - my).powi(2)) / (2.0 * SIGMA * SIGMA)).exp();
                let cell = i as usize * size + j as usize;
                if g <= maps[cell] {
                    continue;
                }
                maps[cell] = g;
                let geo: [f32; 4] = match repr {
                    Representation::FClip => [len / s, (2.0 * theta).cos(), (2.0 * theta).sin(), 0.0],
                    _ => [(l[0] - cx) / s, (l[1] - cy) / s, (l[2] - cx) / s, (l[3] - cy) / s],
                };
                for (k, v) in geo.iter().take(repr.maps() - 1).enumerate() {
                    maps[(k + 1) * n + cell] = *v;
                }
            }
        }
    }
    Targets { size, repr, maps }
}

/// Incomplete labels: the center target of every cell within one cell of a `doubtful`
/// segment becomes [`IGNORE`], unless the cell is within one cell of a `labels` segment
/// or already a positive. Pseudo-labels keep only the lines a teacher is sure of, so a
/// line it found in some views only is neither a positive nor a safe negative; without
/// this the loss teaches the network to stay silent on exactly those (mostly short)
/// lines. `center` is the `size × size` center map of [`encode`].
pub fn ignore_doubtful(center: &mut [f32], size: usize, labels: &[Line], doubtful: &[Line]) {
    let n = size * size;
    let (mut near_doubt, mut near_label) = (vec![0f32; n], vec![0f32; n]);
    doubtful.iter().for_each(|l| rasterize(l, size, &mut near_doubt));
    labels.iter().for_each(|l| rasterize(l, size, &mut near_label));
    let (near_doubt, near_label) = (dilate(&near_doubt, size), dilate(&near_label, size));
    for ((c, &d), &l) in center.iter_mut().zip(&near_doubt).zip(&near_label).take(n) {
        if d && !l && *c <= MASK_THRESHOLD {
            *c = IGNORE;
        }
    }
}

/// Cells of `mask` (non-zero) grown by one cell in the eight directions.
fn dilate(mask: &[f32], size: usize) -> Vec<bool> {
    let mut out = vec![false; size * size];
    for (at, _) in mask.iter().enumerate().filter(|&(_, &v)| v != 0.0) {
        let (i, j) = (at / size, at % size);
        for y in i.saturating_sub(1)..=(i + 1).min(size - 1) {
            for x in j.saturating_sub(1)..=(j + 1).min(size - 1) {
                out[y * size + x] = true;
            }
        }
    }
    out
}

/// Mark every cell the segment passes through (samples every quarter cell).
fn rasterize(l: &Line, size: usize, mask: &mut [f32]) {
    let len = ((l[2] - l[0]).powi(2) + (l[3] - l[1]).powi(2)).sqrt();
    let steps = (len * 4.0).ceil().max(1.0) as usize;
    for k in 0..=steps {
        let t = k as f32 / steps as f32;
        let (x, y) = (l[0] + t * (l[2] - l[0]), l[1] + t * (l[3] - l[1]));
        let (i, j) = (y.floor(), x.floor());
        if i >= 0.0 && j >= 0.0 && (i as usize) < size && (j as usize) < size {
            mask[i as usize * size + j as usize] = 1.0;
        }
    }
}

/// Float maps `[maps][H][W]` seen by the integer decoder in fixed point (2^-12 steps,
/// far finer than int8, so decoding is as good as in float).
pub struct FloatMaps<'a> {
    /// `[maps][size][size]`.
    pub data: &'a [f32],
    /// Grid side.
    pub size: usize,
    /// Representation.
    pub repr: Representation,
}

/// Fixed-point steps per unit.
const FIXED: f32 = 4096.0;

impl MapSource for FloatMaps<'_> {
    fn height(&self) -> usize {
        self.size
    }
    fn width(&self) -> usize {
        self.size
    }
    fn maps(&self) -> usize {
        self.repr.maps()
    }
    fn representation(&self) -> Representation {
        self.repr
    }
    fn value(&self, y: usize, x: usize, m: usize) -> i32 {
        (self.data[(m * self.size + y) * self.size + x] * FIXED).round() as i32
    }
    fn quant(&self, _m: usize) -> (f32, i32) {
        (1.0 / FIXED, 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_lines_become_overlapping_pieces() {
        // 40 cells: ⌈24 / 8⌉ + 1 = 4 pieces of 16, 8 apart; the last ends at the end.
        let p = pieces(&[[10.0, 20.0, 50.0, 20.0], [0.0, 0.0, 16.0, 0.0]], 16.0);
        assert_eq!(p.len(), 5);
        assert_eq!(p[0], [10.0, 20.0, 26.0, 20.0]);
        assert_eq!(p[1], [18.0, 20.0, 34.0, 20.0]);
        assert_eq!(p[3], [34.0, 20.0, 50.0, 20.0]);
        assert_eq!(p[4], [0.0, 0.0, 16.0, 0.0], "a line of the piece length stays whole");
        // A diagonal: every piece has the piece length and lies on the line.
        for q in pieces(&[[0.0, 0.0, 30.0, 40.0]], 16.0) {
            assert!(((q[2] - q[0]).hypot(q[3] - q[1]) - 16.0).abs() < 1e-4);
            assert!((q[0] * 40.0 - q[1] * 30.0).abs() < 1e-3);
        }
    }

    #[test]
    fn fclip_targets_match_hand_computed_values() {
        // A horizontal segment from (10, 20.5) to (14, 20.5): midpoint (12, 20.5) lies on
        // the border of cells x=11 and x=12 in row 20; both cell centres are 0.5 away,
        // so the peak is exp(−0.25/2) = 0.8825 in both.
        let t = encode(Representation::FClip, &[[10.0, 20.5, 14.0, 20.5]], 128);
        let peak = (-0.125f32).exp();
        assert!((t.at(0, 20, 11) - peak).abs() < 1e-6 && (t.at(0, 20, 12) - peak).abs() < 1e-6);
        // Row 21, x=12: distance² = 0.25 + 1 → exp(−0.625).
        assert!((t.at(0, 21, 12) - (-0.625f32).exp()).abs() < 1e-6);
        assert_eq!(t.at(0, 20, 15), 0.0); // outside the 5x5 window
        assert!((t.at(1, 20, 12) - 4.0 / 128.0).abs() < 1e-7); // length / 128
        assert!((t.at(2, 20, 12) - 1.0).abs() < 1e-7 && t.at(3, 20, 12).abs() < 1e-7); // θ = 0
        // Reversed endpoints encode the same maps.
        assert_eq!(t, encode(Representation::FClip, &[[14.0, 20.5, 10.0, 20.5]], 128));
    }

    #[test]
    fn displacement_targets_use_canonical_order() {
        let t = encode(Representation::CenterDisplacement, &[[30.0, 10.0, 20.0, 14.0]], 128);
        // Cell (12, 25) has centre (25.5, 12.5); canonical first endpoint is (20, 14).
        let d: Vec<f32> = (1..5).map(|m| t.at(m, 12, 25) * 128.0).collect();
        let want = [20.0 - 25.5, 14.0 - 12.5, 30.0 - 25.5, 10.0 - 12.5];
        for (a, b) in d.iter().zip(want) {
            assert!((a - b).abs() < 1e-4, "{d:?}");
        }
    }

    #[test]
    fn doubtful_lines_are_ignored_except_near_labels() {
        let size = 16;
        let labels = [[2.0, 3.5, 12.0, 3.5]];
        let doubtful = [[2.0, 3.5, 12.0, 3.5], [3.0, 10.5, 9.0, 10.5], [14.5, 0.0, 14.5, 16.0]];
        let mut t = encode(Representation::FClip, &labels, size);
        let before = t.maps.clone();
        ignore_doubtful(&mut t.maps[..size * size], size, &labels, &doubtful);
        let c = |y: usize, x: usize| t.maps[y * size + x];
        // The labelled line's cells and their neighbours keep their targets.
        for y in 2..=4 {
            for x in 1..=12 {
                assert_eq!(c(y, x), before[y * size + x], "({y}, {x})");
            }
        }
        // The unlabelled doubtful line and one cell around it carry no loss…
        for y in 9..=11 {
            for x in 2..=9 {
                assert_eq!(c(y, x), IGNORE, "({y}, {x})");
            }
        }
        // …but the vertical one stays a negative within one cell of the label and is
        // ignored elsewhere.
        assert_eq!(c(3, 13), 0.0);
        assert_eq!(c(3, 14), IGNORE);
        assert_eq!(c(8, 14), IGNORE);
        assert_eq!(c(8, 15), IGNORE);
        assert_eq!(c(8, 12), 0.0);
        // Far from every line: a negative; the geometry maps are untouched.
        assert_eq!(c(14, 4), 0.0);
        assert_eq!(t.maps[size * size..], before[size * size..]);
    }

    #[test]
    fn heatmap_marks_the_cells_a_segment_crosses() {
        let t = encode(Representation::Heatmap, &[[2.2, 3.5, 6.8, 3.5]], 16);
        let row: Vec<f32> = (0..16).map(|x| t.at(0, 3, x)).collect();
        assert_eq!(&row[..9], &[0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0]); // cells 2..=6
        assert_eq!(t.maps.iter().sum::<f32>(), 5.0);
    }
}
