//! v1 heatmap linker: threshold the line map, group cells into 8-connected
//! components, fit each with its principal axis (PCA) and span its cells.

use super::{DecodeOptions, MapSource, Segment, sigmoid};

/// Smallest component (cells) that becomes a segment.
const MIN_CELLS: usize = 3;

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
    let cells = h * w;
    if scratch.len() < 2 * cells || cells > u16::MAX as usize + 1 {
        return 0;
    }
    let (visited, queue) = scratch.split_at_mut(cells);
    visited.fill(0);
    let cap = out.len().min(opts.top_k);
    let mut n = 0;
    let on = |y: usize, x: usize| sigmoid(maps.real(y, x, 0)) >= opts.threshold;
    for start in 0..cells {
        if visited[start] != 0 || !on(start / w, start % w) {
            continue;
        }
        // Flood fill; the queue keeps every member for the second pass.
        visited[start] = 1;
        queue[0] = start as u16;
        let (mut head, mut len) = (0, 1);
        while head < len {
            let c = queue[head] as usize;
            head += 1;
            let (y, x) = (c / w, c % w);
            for dy in 0..3usize {
                for dx in 0..3usize {
                    let (ny, nx) = ((y + dy).wrapping_sub(1), (x + dx).wrapping_sub(1));
                    if ny < h && nx < w && visited[ny * w + nx] == 0 && on(ny, nx) {
                        visited[ny * w + nx] = 1;
                        queue[len] = (ny * w + nx) as u16;
                        len += 1;
                    }
                }
            }
        }
        if len < MIN_CELLS || cap == 0 {
            continue;
        }
        let seg = fit(maps, &queue[..len], w);
        if n == cap {
            if seg.score <= out[n - 1].score {
                continue;
            }
            n -= 1;
        }
        let at = out[..n].partition_point(|s| s.score >= seg.score);
        out.copy_within(at..n, at + 1);
        out[at] = seg;
        n += 1;
    }
    match opts.segment_nms {
        Some(d2) => super::suppress_duplicates(&mut out[..n], d2),
        None => n,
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
