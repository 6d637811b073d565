//! v1 heatmap linker: the cells the line map calls line (probability at least one
//! half), grouped into 8-connected components, each fitted with its principal axis
//! (PCA) and spanning its cells.
//!
//! The decoder's `threshold` is a score cut, as for the other representations (there a
//! peak's center probability): it drops segments whose mean cell probability is below
//! it. It does not pick the cells, or a low cut (sAP scoring asks for 0.01) would join
//! a whole frame of background cells into one component.

use super::peaks::insert_at;
use super::{DecodeOptions, MapSource, Segment, sigmoid};

/// Smallest component (cells) that becomes a segment.
const MIN_CELLS: usize = 3;
/// Probability from which a cell is on a line: the classifier's decision boundary.
const LINE_PROBABILITY: f32 = 0.5;

/// Decode a v1 heatmap. `scratch` must hold `2 · height · width` elements (visited
/// flags and the flood-fill queue); with less, nothing is decoded. Returns the count
/// written to `out`, best first (mean probability of the component's cells).
pub fn decode_heatmap<M: MapSource>(
    maps: &M,
    opts: &DecodeOptions,
    scratch: &mut [u16],
    out: &mut [Segment],
) -> usize {
    let (h, w) = (maps.height(), maps.width());
    let cells = h.saturating_mul(w);
    if w == 0 || cells > u16::MAX as usize + 1 {
        return 0;
    }
    let Some((visited, queue)) = scratch.get_mut(..2 * cells).and_then(|s| s.split_at_mut_checked(cells))
    else {
        return 0;
    };
    visited.fill(0);
    let cap = out.len().min(opts.top_k);
    let mut n = 0;
    let on = |c: usize| sigmoid(maps.real(c / w, c % w, 0)) >= LINE_PROBABILITY;
    for start in 0..cells {
        let Some(seen) = visited.get_mut(start) else { break };
        if *seen != 0 || !on(start) {
            continue;
        }
        // Flood fill; the queue keeps every member for the second pass (each cell
        // enters it once, so it never holds more than `cells`).
        *seen = 1;
        let mut len = 0;
        if let Some(q) = queue.get_mut(0) {
            *q = start as u16;
            len = 1;
        }
        let mut head = 0;
        while let Some(&c) = queue.get(head).filter(|_| head < len) {
            head += 1;
            let (y, x) = (c as usize / w, c as usize % w);
            for dy in 0..3usize {
                for dx in 0..3usize {
                    let (ny, nx) = ((y + dy).wrapping_sub(1), (x + dx).wrapping_sub(1));
                    if ny >= h || nx >= w {
                        continue;
                    }
                    let cell = ny * w + nx;
                    match (visited.get_mut(cell), queue.get_mut(len)) {
                        (Some(v), Some(q)) if *v == 0 && on(cell) => {
                            *v = 1;
                            *q = cell as u16;
                            len += 1;
                        }
                        _ => {}
                    }
                }
            }
        }
        let Some(members) = queue.get(..len).filter(|_| len >= MIN_CELLS && cap > 0) else { continue };
        let seg = fit(maps, members, w);
        if seg.score < opts.threshold {
            continue;
        }
        let Some(list) = out.get_mut(..cap) else { continue };
        if n >= cap && list.last().is_none_or(|last| seg.score <= last.score) {
            continue;
        }
        let at = list.get(..n).map_or(0, |r| r.partition_point(|s| s.score >= seg.score));
        n = insert_at(list, n, at, seg);
    }
    match (opts.segment_nms, out.get_mut(..n)) {
        (Some(d2), Some(kept)) => super::suppress_duplicates(kept, d2),
        _ => n,
    }
}

/// Principal-axis fit of a component's cell centres, spanning its extreme cells.
fn fit<M: MapSource>(maps: &M, members: &[u16], w: usize) -> Segment {
    let k = members.len() as f32;
    let centre = |c: u16| ((c as usize % w) as f32 + 0.5, (c as usize / w) as f32 + 0.5);
    let (mut mx, mut my, mut score) = (0.0f32, 0.0f32, 0.0f32);
    for &c in members {
        let (x, y) = centre(c);
        mx += x;
        my += y;
        score += sigmoid(maps.real(c as usize / w, c as usize % w, 0));
    }
    mx /= k;
    my /= k;
    let (mut sxx, mut syy, mut sxy) = (0.0f32, 0.0f32, 0.0f32);
    for &c in members {
        let (x, y) = centre(c);
        sxx += (x - mx) * (x - mx);
        syy += (y - my) * (y - my);
        sxy += (x - mx) * (y - my);
    }
    let phi = 0.5 * libm::atan2f(2.0 * sxy, sxx - syy);
    let (cx, sy) = (libm::cosf(phi), libm::sinf(phi));
    let (mut tmin, mut tmax) = (f32::MAX, f32::MIN);
    for &c in members {
        let (x, y) = centre(c);
        let t = (x - mx) * cx + (y - my) * sy;
        tmin = tmin.min(t);
        tmax = tmax.max(t);
    }
    // A cell centre is half a cell inside the line's end.
    let (tmin, tmax) = (tmin - 0.5, tmax + 0.5);
    Segment {
        x1: mx + tmin * cx,
        y1: my + tmin * sy,
        x2: mx + tmax * cx,
        y2: my + tmax * sy,
        score: score / k,
    }
}
