//! v2 center + displacement geometry: the four maps hold the endpoints relative to
//! the peak cell's centre, as fractions of the grid width. Sub-pixel refinement does
//! not apply (the displacements already carry the sub-cell position).

use super::peaks::Peak;
use super::{MapSource, Segment, sigmoid};

pub(crate) fn segment<M: MapSource>(maps: &M, p: Peak) -> Segment {
    let (h, w) = (maps.height() as f32, maps.width() as f32);
    let (cx, cy) = (p.x as f32 + 0.5, p.y as f32 + 0.5);
    let d = |m: usize| maps.real(p.y, p.x, m) * w;
    Segment {
        x1: (cx + d(1)).clamp(0.0, w),
        y1: (cy + d(2)).clamp(0.0, h),
        x2: (cx + d(3)).clamp(0.0, w),
        y2: (cy + d(4)).clamp(0.0, h),
        score: sigmoid(maps.real(p.y, p.x, 0)),
    }
}
