//! Linking pieces back into whole lines. A model trained with piece targets (each GT
//! line longer than [`PIECE_LEN`] cells cut into overlapping pieces of that length, so
//! that a piece's midpoint cell sees both its ends) predicts pieces of long lines; this
//! pass joins collinear pieces into one segment. Only candidates at least
//! [`MIN_PIECE`] long take part: the network marks a piece by predicting the piece
//! length, so short lines are never fused with their neighbours.
//!
//! Bounded work and no allocation: at most [`PASSES`] passes over the best-first list,
//! each comparing a candidate with the segments kept before it (`n²/2` tests); the
//! list is compacted in place. Plain `f32` arithmetic and `libm`, so host and
//! microcontroller link bit-identically.

use super::Segment;

/// Length of the pieces the targets cut long lines into, in grid cells.
pub const PIECE_LEN: f32 = 16.0;
/// Candidates shorter than this are lines of their own, never linked.
pub const MIN_PIECE: f32 = 0.75 * PIECE_LEN;
/// Largest angle between two linked pieces: cos 5°.
const COS_MAX_ANGLE: f32 = 0.996_194_7;
/// Largest distance of a piece's endpoints from the other's line, in cells.
const MAX_OFFSET: f32 = 1.0;
/// Largest gap between two linked pieces along their line, in cells.
const MAX_GAP: f32 = 1.0;
/// Passes over the list: a chain whose middle piece scores lowest needs a second one.
pub const PASSES: usize = 3;

/// A segment as origin, unit direction and length.
struct Axis {
    x: f32,
    y: f32,
    ux: f32,
    uy: f32,
    len: f32,
}

impl Axis {
    fn of(s: &Segment) -> Option<Axis> {
        let (dx, dy) = (s.x2 - s.x1, s.y2 - s.y1);
        let len = s.length();
        (len > 0.0 && len.is_finite()).then(|| Axis { x: s.x1, y: s.y1, ux: dx / len, uy: dy / len, len })
    }
    /// Position of `(px, py)` along the axis and its distance from the axis's line.
    fn project(&self, px: f32, py: f32) -> (f32, f32) {
        let (rx, ry) = (px - self.x, py - self.y);
        (rx * self.ux + ry * self.uy, libm::fabsf(rx * self.uy - ry * self.ux))
    }
}

/// `kept` extended over `piece` (whose axis is `b`) when the two are collinear pieces
/// that touch.
fn merged(kept: &Segment, piece: &Segment, b: &Axis) -> Option<Segment> {
    let a = Axis::of(kept)?;
    if a.len < MIN_PIECE || libm::fabsf(a.ux * b.ux + a.uy * b.uy) < COS_MAX_ANGLE {
        return None;
    }
    let (t1, d1) = a.project(piece.x1, piece.y1);
    let (t2, d2) = a.project(piece.x2, piece.y2);
    let (lo, hi) = (t1.min(t2), t1.max(t2));
    if d1 > MAX_OFFSET || d2 > MAX_OFFSET || hi < -MAX_GAP || lo > a.len + MAX_GAP {
        return None;
    }
    let (from, to) = (lo.min(0.0), hi.max(a.len));
    Some(Segment {
        x1: a.x + from * a.ux,
        y1: a.y + from * a.uy,
        x2: a.x + to * a.ux,
        y2: a.y + to * a.uy,
        score: kept.score.max(piece.score),
    })
}

/// Link the pieces among `segs` (best first): each candidate that continues a segment
/// kept before it extends that segment and is dropped. Compacts in place and returns
/// the count kept, still best first (a linked segment keeps the best score).
pub fn link_pieces(segs: &mut [Segment]) -> usize {
    let mut n = segs.len();
    for _ in 0..PASSES {
        let mut kept = 0;
        for i in 0..n {
            let Some(&s) = segs.get(i) else { break };
            // A candidate's own axis once, and none of the pairwise tests for one that is
            // no piece (most of a list are short lines).
            let piece = Axis::of(&s).filter(|b| b.len >= MIN_PIECE);
            let joined = piece.and_then(|b| {
                (0..kept).find_map(|k| segs.get(k).and_then(|t| merged(t, &s, &b)).map(|m| (k, m)))
            });
            match joined {
                Some((k, m)) => {
                    if let Some(t) = segs.get_mut(k) {
                        *t = m;
                    }
                }
                None => {
                    if let Some(t) = segs.get_mut(kept) {
                        *t = s;
                    }
                    kept += 1;
                }
            }
        }
        if kept == n {
            break;
        }
        n = kept;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    fn seg(x1: f32, y1: f32, x2: f32, y2: f32, score: f32) -> Segment {
        Segment { x1, y1, x2, y2, score }
    }

    #[test]
    fn a_line_cut_in_three_becomes_one() {
        // A 40-cell line from x = 10 to 50 in three pieces, the middle one scored lowest, slightly off the line and one
        // reversed: the middle one extends the first, which then (second pass) meets the last.
        let mut s = [
            seg(10.0, 20.2, 26.0, 20.2, 0.9),
            seg(50.0, 19.9, 34.0, 19.9, 0.8),
            seg(22.0, 20.0, 38.0, 20.0, 0.5),
        ];
        assert_eq!(link_pieces(&mut s), 1);
        assert!((s[0].x1 - 10.0).abs() < 1e-4 && (s[0].x2 - 50.0).abs() < 1e-4, "{:?}", s[0]);
        assert_eq!(s[0].score, 0.9);
    }

    #[test]
    fn parallel_neighbours_stay_two_and_a_t_junction_is_not_merged() {
        let mut parallel = [seg(0.0, 10.0, 16.0, 10.0, 0.9), seg(8.0, 12.0, 24.0, 12.0, 0.8)];
        assert_eq!(link_pieces(&mut parallel), 2);
        let mut t = [seg(0.0, 10.0, 16.0, 10.0, 0.9), seg(16.0, 10.0, 16.0, 26.0, 0.8)];
        assert_eq!(link_pieces(&mut t), 2);
        // Collinear but 3 cells apart: two lines.
        let mut gap = [seg(0.0, 10.0, 16.0, 10.0, 0.9), seg(19.0, 10.0, 35.0, 10.0, 0.8)];
        assert_eq!(link_pieces(&mut gap), 2);
    }

    #[test]
    fn short_lines_are_never_linked() {
        // Two collinear 6-cell lines that touch: not pieces (shorter than MIN_PIECE).
        let mut s = [seg(0.0, 5.0, 6.0, 5.0, 0.9), seg(6.0, 5.0, 12.0, 5.0, 0.8)];
        assert_eq!(link_pieces(&mut s), 2);
    }

    #[test]
    fn work_is_bounded_on_300_collinear_candidates() {
        // 300 overlapping pieces of one line, worst order (alternating ends): at most
        // PASSES passes, and the line comes out whole.
        let mut s: Vec<Segment> = (0..300)
            .map(|i| {
                let x = if i % 2 == 0 { i as f32 } else { 299.0 - i as f32 };
                seg(x, 3.0, x + 16.0, 3.0, 1.0 - i as f32 * 1e-3)
            })
            .collect();
        let n = link_pieces(&mut s);
        assert!(n <= 2, "{n} segments left");
        assert!(s[..n].iter().any(|s| s.x1.min(s.x2) <= 0.5 && s.x1.max(s.x2) >= 313.5));
        // Degenerate candidates (zero length, NaN) are left alone, not linked.
        let mut odd = [seg(1.0, 1.0, 1.0, 1.0, 0.9), seg(f32::NAN, 0.0, 16.0, 0.0, 0.8)];
        assert_eq!(link_pieces(&mut odd), 2);
    }
}
