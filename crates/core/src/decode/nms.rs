//! Segment-level filters: points that are no lines dropped, and NMS, which removes
//! near-duplicates that users do not want to see twice.

use super::Segment;

fn endpoint_distance(a: &Segment, b: &Segment) -> f32 {
    let d = |ax: f32, ay: f32, bx: f32, by: f32| (ax - bx) * (ax - bx) + (ay - by) * (ay - by);
    let same = d(a.x1, a.y1, b.x1, b.y1) + d(a.x2, a.y2, b.x2, b.y2);
    let swapped = d(a.x1, a.y1, b.x2, b.y2) + d(a.x2, a.y2, b.x1, b.y1);
    same.min(swapped)
}

/// Keep, in order, each segment that `keep` accepts, given the segments kept before it.
/// Compacts in place; returns the new length.
fn retain(segs: &mut [Segment], keep: impl Fn(&[Segment], &Segment) -> bool) -> usize {
    let mut kept = 0;
    for i in 0..segs.len() {
        let (Some(&s), Some(earlier)) = (segs.get(i), segs.get(..kept)) else { break };
        if keep(earlier, &s) {
            if let Some(slot) = segs.get_mut(kept) {
                *slot = s;
            }
            kept += 1;
        }
    }
    kept
}

/// Keep, in order, the segments whose endpoints differ: a peak whose predicted length is
/// zero (v6) or whose two endpoints coincide (v2) marks a point, not a line. Compacts in
/// place; returns the new length.
pub fn drop_points(segs: &mut [Segment]) -> usize {
    retain(segs, |_, s| s.x1 != s.x2 || s.y1 != s.y2)
}

/// Keep, in order, each segment whose summed squared endpoint distance (smaller over
/// both endpoint orderings) to every kept, earlier (higher-scored) segment is at
/// least `d2`. Compacts in place; returns the new length.
pub fn suppress_duplicates(segs: &mut [Segment], d2: f32) -> usize {
    retain(segs, |earlier, s| earlier.iter().all(|k| endpoint_distance(k, s) >= d2))
}
