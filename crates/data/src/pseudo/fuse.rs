//! Fusion of the segments that a teacher found in several views of one photo into whole,
//! scored lines: collinear fragments are grouped (across views and within one), each
//! group is fitted by one line, and the line is kept where enough of the views that see
//! that part of the photo found it.

use super::homography::{Homography, visible};
use crate::Line;
use std::collections::HashMap;

/// One view of a photo: its warp and the teacher's segments mapped back to the photo.
#[derive(Debug, Clone)]
pub struct View {
    /// Photo → view.
    pub warp: Homography,
    /// Segments in photo pixels.
    pub segments: Vec<Line>,
}

/// A fused line in photo pixels and the share of the views that agree on it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Voted {
    /// The segment.
    pub line: Line,
    /// Mean, along the segment, of the share of the views seeing a point that found it.
    pub score: f32,
}

/// The rules of fusion, in photo pixels and degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fusion {
    /// Two fragments are collinear below this angle …
    pub angle_deg: f32,
    /// … with the shorter one's endpoints this close to the longer one's line …
    pub offset: f32,
    /// … and at most this gap between them along it.
    pub gap: f32,
    /// A point of a fused line is kept where at least this share of the views that see
    /// it found it.
    pub agree: f32,
    /// Kept lines are at least this long.
    pub min_len: f32,
    /// Points nearer than this to the photo's or a view's border count as unseen.
    pub margin: f32,
}

impl Default for Fusion {
    fn default() -> Self {
        Fusion { angle_deg: 3.0, offset: 1.5, gap: 3.0, agree: 0.5, min_len: 8.0, margin: 2.0 }
    }
}

/// Most views (the agreement is a bit mask per point).
pub const MAX_VIEWS: usize = 64;
/// Side of the cells that index fragments for the neighbour search, in pixels (larger
/// than every tolerance, so that partners share a cell or touch neighbouring ones).
const CELL: f32 = 16.0;
/// A hole in the agreement shorter than this (pixels) does not split a line.
const BRIDGE: usize = 3;

struct Fragment {
    view: usize,
    a: [f32; 2],
    b: [f32; 2],
    len: f32,
    dir: [f32; 2],
}

impl Fragment {
    fn new(view: usize, l: Line) -> Option<Fragment> {
        let (dx, dy) = (l[2] - l[0], l[3] - l[1]);
        let len = dx.hypot(dy);
        (len.is_finite() && len >= 1.0).then(|| Fragment {
            view,
            a: [l[0], l[1]],
            b: [l[2], l[3]],
            len,
            dir: [dx / len, dy / len],
        })
    }
}

/// Perpendicular distance from `p` to the line through `o` along unit `d`, and the
/// position of its foot along `d`.
fn project(o: [f32; 2], d: [f32; 2], p: [f32; 2]) -> (f32, f32) {
    let (vx, vy) = (p[0] - o[0], p[1] - o[1]);
    ((vx * d[1] - vy * d[0]).abs(), vx * d[0] + vy * d[1])
}

fn collinear(f: &Fusion, p: &Fragment, q: &Fragment) -> bool {
    let (long, short) = if p.len >= q.len { (p, q) } else { (q, p) };
    let cos = (long.dir[0] * short.dir[0] + long.dir[1] * short.dir[1]).abs();
    if cos < f.angle_deg.to_radians().cos() {
        return false;
    }
    let (da, ta) = project(long.a, long.dir, short.a);
    let (db, tb) = project(long.a, long.dir, short.b);
    if da > f.offset || db > f.offset {
        return false;
    }
    let (lo, hi) = (ta.min(tb), ta.max(tb));
    lo - long.len <= f.gap && -hi <= f.gap
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// The cells a fragment touches (sampled every half cell, both ends included).
fn cells(fr: &Fragment) -> Vec<(i32, i32)> {
    let steps = (fr.len / (CELL / 2.0)).ceil() as usize;
    let mut out: Vec<(i32, i32)> = (0..=steps)
        .map(|k| {
            let t = fr.len * k as f32 / steps.max(1) as f32;
            (
                (fr.a[0] + t * fr.dir[0]).div_euclid(CELL) as i32,
                (fr.a[1] + t * fr.dir[1]).div_euclid(CELL) as i32,
            )
        })
        .collect();
    out.dedup();
    out
}

/// Groups of collinear fragments (union-find over neighbours in the cell index).
fn groups(f: &Fusion, frags: &[Fragment]) -> Vec<Vec<usize>> {
    let mut index: HashMap<(i32, i32), Vec<usize>> = HashMap::new();
    let touched: Vec<Vec<(i32, i32)>> = frags.iter().map(cells).collect();
    for (i, cs) in touched.iter().enumerate() {
        for &c in cs {
            index.entry(c).or_default().push(i);
        }
    }
    let mut parent: Vec<usize> = (0..frags.len()).collect();
    for (i, cs) in touched.iter().enumerate() {
        for &(cx, cy) in cs {
            for (dx, dy) in (-1..=1).flat_map(|dx| (-1..=1).map(move |dy| (dx, dy))) {
                let Some(list) = index.get(&(cx + dx, cy + dy)) else { continue };
                for &j in list {
                    if j <= i {
                        continue;
                    }
                    let (ri, rj) = (find(&mut parent, i), find(&mut parent, j));
                    if ri != rj && collinear(f, &frags[i], &frags[j]) {
                        parent[ri] = rj;
                    }
                }
            }
        }
    }
    let mut by_root: HashMap<usize, Vec<usize>> = HashMap::new();
    for i in 0..frags.len() {
        let r = find(&mut parent, i);
        by_root.entry(r).or_default().push(i);
    }
    let mut out: Vec<Vec<usize>> = by_root.into_values().collect();
    out.sort_by_key(|g| g[0]);
    out
}

/// One line through a group: the length-weighted mean direction (averaged as doubled
/// angles, so opposite orientations agree) through the length-weighted mean midpoint.
fn fit(frags: &[Fragment], group: &[usize]) -> ([f32; 2], [f32; 2]) {
    let (mut c2, mut s2, mut mx, mut my, mut wsum) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for &i in group {
        let fr = &frags[i];
        let (w, t) = (fr.len as f64, (fr.dir[1] as f64).atan2(fr.dir[0] as f64));
        c2 += w * (2.0 * t).cos();
        s2 += w * (2.0 * t).sin();
        mx += w * (fr.a[0] + fr.b[0]) as f64 / 2.0;
        my += w * (fr.a[1] + fr.b[1]) as f64 / 2.0;
        wsum += w;
    }
    let t = s2.atan2(c2) / 2.0;
    ([(mx / wsum) as f32, (my / wsum) as f32], [t.cos() as f32, t.sin() as f32])
}

/// Fuse the views of one `w × h` photo into scored lines (best first).
pub fn fuse(views: &[View], w: u32, h: u32, f: &Fusion) -> Vec<Voted> {
    let views = &views[..views.len().min(MAX_VIEWS)];
    let frags: Vec<Fragment> = views
        .iter()
        .enumerate()
        .flat_map(|(v, view)| view.segments.iter().filter_map(move |&l| Fragment::new(v, l)))
        .collect();
    let (wf, hf) = (w as f64, h as f64);
    let mut out = Vec::new();
    for group in groups(f, &frags) {
        let (o, d) = fit(&frags, &group);
        // Each inlier fragment covers an interval of the fitted line, for its view.
        let mut spans = Vec::with_capacity(group.len());
        for &i in &group {
            let fr = &frags[i];
            let (da, ta) = project(o, d, fr.a);
            let (db, tb) = project(o, d, fr.b);
            if da <= 2.0 * f.offset && db <= 2.0 * f.offset {
                spans.push((fr.view, ta.min(tb), ta.max(tb)));
            }
        }
        let Some(lo) = spans.iter().map(|s| s.1).min_by(f32::total_cmp) else { continue };
        let hi = spans.iter().map(|s| s.2).fold(lo, f32::max);
        let n = ((hi - lo).ceil() as usize + 1).min(8192);
        let coverage: Vec<f32> = (0..n)
            .map(|k| {
                let t = lo + k as f32;
                let p = [(o[0] + t * d[0]) as f64, (o[1] + t * d[1]) as f64];
                let mut seen = 0u64;
                for (v, view) in views.iter().enumerate() {
                    if visible(&view.warp, p, wf, hf, f.margin as f64) {
                        seen |= 1 << v;
                    }
                }
                let found =
                    spans.iter().filter(|s| s.1 - 0.5 <= t && t <= s.2 + 0.5).fold(0u64, |m, s| m | 1 << s.0);
                let views_seeing = seen.count_ones();
                if views_seeing == 0 || views_seeing * 4 < views.len() as u32 {
                    return 0.0;
                }
                (found & seen).count_ones() as f32 / views_seeing as f32
            })
            .collect();
        for (a, b) in agreeing_runs(&coverage, f.agree) {
            if (b - a) as f32 + 1.0 < f.min_len {
                continue;
            }
            let score = coverage[a..=b].iter().sum::<f32>() / (b - a + 1) as f32;
            let (ta, tb) = (lo + a as f32, lo + b as f32);
            out.push(Voted {
                line: [o[0] + ta * d[0], o[1] + ta * d[1], o[0] + tb * d[0], o[1] + tb * d[1]],
                score,
            });
        }
    }
    out.sort_by(|p, q| {
        q.score.total_cmp(&p.score).then(p.line.map(f32::to_bits).cmp(&q.line.map(f32::to_bits)))
    });
    out
}

/// Maximal index ranges `[a, b]` where `coverage ≥ agree`, holes shorter than
/// [`BRIDGE`] samples bridged.
fn agreeing_runs(coverage: &[f32], agree: f32) -> Vec<(usize, usize)> {
    let mut runs: Vec<(usize, usize)> = Vec::new();
    for (k, &c) in coverage.iter().enumerate() {
        if c < agree {
            continue;
        }
        match runs.last_mut() {
            Some(last) if k - last.1 <= BRIDGE => last.1 = k,
            _ => runs.push((k, k)),
        }
    }
    runs
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(segments: Vec<Line>) -> View {
        View { warp: Homography::IDENTITY, segments }
    }

    fn f() -> Fusion {
        Fusion::default()
    }

    #[test]
    fn fragments_of_one_line_across_views_become_one_line() {
        // Each of four views sees a different part of the line y = 50, x 10..190; every
        // point is found by at least half of them.
        let views = vec![
            view(vec![[10.0, 50.0, 120.0, 50.2]]),
            view(vec![[60.0, 49.9, 190.0, 50.0]]),
            view(vec![[10.0, 50.0, 70.0, 50.0], [72.0, 50.0, 190.0, 50.1]]),
            view(vec![[100.0, 50.0, 190.0, 50.0]]),
        ];
        let out = fuse(&views, 200, 100, &f());
        assert_eq!(out.len(), 1, "{out:?}");
        let l = out[0].line;
        let (x0, x1) = (l[0].min(l[2]), l[0].max(l[2]));
        assert!((x0 - 10.0).abs() < 1.0 && (x1 - 190.0).abs() < 1.0, "{l:?}");
        assert!((l[1] - 50.0).abs() < 0.3 && (l[3] - 50.0).abs() < 0.3, "{l:?}");
        assert!(out[0].score > 0.5 && out[0].score <= 1.0);
    }

    #[test]
    fn a_line_one_view_in_four_found_is_dropped() {
        let views = vec![view(vec![[10.0, 50.0, 190.0, 50.0]]), view(vec![]), view(vec![]), view(vec![])];
        assert!(fuse(&views, 200, 100, &f()).is_empty());
    }

    #[test]
    fn parallel_neighbours_and_crossing_lines_stay_apart() {
        // Two parallel lines 4 px apart (beyond the offset tolerance) and a vertical one
        // crossing both: three lines, in every view.
        let lines = vec![[10.0, 50.0, 190.0, 50.0], [10.0, 54.0, 190.0, 54.0], [100.0, 5.0, 100.0, 95.0]];
        let views = vec![view(lines.clone()), view(lines.clone())];
        let out = fuse(&views, 200, 100, &f());
        assert_eq!(out.len(), 3, "{out:?}");
        assert!(out.iter().all(|v| v.score == 1.0));
    }

    #[test]
    fn collinear_lines_with_a_wide_gap_stay_two() {
        let lines = vec![[10.0, 50.0, 80.0, 50.0], [90.0, 50.0, 190.0, 50.0]];
        let out = fuse(&[view(lines.clone()), view(lines)], 200, 100, &f());
        assert_eq!(out.len(), 2, "{out:?}");
    }

    #[test]
    fn the_agreeing_part_of_a_line_is_kept() {
        // All views see x 10..100; only one of three continues to 190.
        let views = vec![
            view(vec![[10.0, 50.0, 190.0, 50.0]]),
            view(vec![[10.0, 50.0, 100.0, 50.0]]),
            view(vec![[10.0, 50.0, 100.0, 50.0]]),
        ];
        let out = fuse(&views, 200, 100, &f());
        assert_eq!(out.len(), 1, "{out:?}");
        let l = out[0].line;
        assert!((l[0].max(l[2]) - 100.0).abs() <= 1.0, "{l:?}");
    }

    #[test]
    fn a_view_that_does_not_see_a_point_does_not_vote_on_it() {
        // The second view is shifted so far that the left half of the photo is off its
        // canvas: its silence there is not disagreement.
        let shifted = Homography([1.0, 0.0, -100.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let views = vec![view(vec![[10.0, 50.0, 90.0, 50.0]]), View { warp: shifted, segments: vec![] }];
        let out = fuse(&views, 200, 100, &f());
        assert_eq!(out.len(), 1, "{out:?}");
        assert_eq!(out[0].score, 1.0);
    }

    #[test]
    fn short_and_degenerate_input_gives_nothing() {
        let views = vec![view(vec![[5.0, 5.0, 9.0, 5.0], [3.0, 3.0, 3.0, 3.0], [f32::NAN, 0.0, 1.0, 1.0]])];
        assert!(fuse(&views, 200, 100, &f()).is_empty());
        assert!(fuse(&[], 200, 100, &f()).is_empty());
    }
}
