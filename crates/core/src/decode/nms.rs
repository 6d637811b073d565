//! Segment-level filters: points, which are no lines, and NMS, which removes
//! near-duplicates that users do not want to see twice.

use super::Segment;

fn endpoint_distance(a: &Segment, b: &Segment) -> f32 {
    let d = |ax: f32, ay: f32, bx: f32, by: f32| (ax - bx) * (ax - bx) + (ay - by) * (ay - by);
    let same = d(a.x1, a.y1, b.x1, b.y1) + d(a.x2, a.y2, b.x2, b.y2);
    let swapped = d(a.x1, a.y1, b.x2, b.y2) + d(a.x2, a.y2, b.x1, b.y1);
    same.min(swapped)
}

/// Whether a segment's endpoints coincide: a peak whose predicted length is zero (v6) or
/// whose two endpoints coincide (v2) marks a point, not a line, and the decoders pass it
/// over when they rank peaks.
pub(crate) fn is_point(s: &Segment) -> bool {
    s.x1 == s.x2 && s.y1 == s.y2
}

/// Keep, in order, each segment whose summed squared endpoint distance (smaller over
/// both endpoint orderings) to every kept, earlier (higher-scored) segment is at
/// least `d2`. Compacts in place; returns the new length.
pub fn suppress_duplicates(segs: &mut [Segment], d2: f32) -> usize {
    let mut kept = 0;
    for i in 0..segs.len() {
        let (Some(&s), Some(earlier)) = (segs.get(i), segs.get(..kept)) else { break };
        if earlier.iter().all(|k| endpoint_distance(k, &s) >= d2) {
            if let Some(slot) = segs.get_mut(kept) {
                *slot = s;
            }
            kept += 1;
        }
    }
    kept
}
