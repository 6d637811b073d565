//! v6 F-Clip geometry: center (with sub-pixel refinement), length and the double
//! angle (cos 2θ, sin 2θ) at the peak cell.

use super::peaks::{Peak, parabolic};
use super::{MapSource, Segment, sigmoid};

/// The segment of one peak. Length is stored as a fraction of the grid width.
pub(crate) fn segment<M: MapSource>(maps: &M, p: Peak, subpixel: bool) -> Segment {
    let (h, w) = (maps.height(), maps.width());
    let c = maps.real(p.y, p.x, 0);
    let (mut dx, mut dy) = (0.0, 0.0);
    if subpixel {
        if p.x > 0 && p.x + 1 < w {
            dx = parabolic(maps.real(p.y, p.x - 1, 0), c, maps.real(p.y, p.x + 1, 0));
        }
        if p.y > 0 && p.y + 1 < h {
            dy = parabolic(maps.real(p.y - 1, p.x, 0), c, maps.real(p.y + 1, p.x, 0));
        }
    }
    let cx = p.x as f32 + 0.5 + dx;
    let cy = p.y as f32 + 0.5 + dy;
    let len = maps.real(p.y, p.x, 1).max(0.0) * w as f32;
    let theta = 0.5 * libm::atan2f(maps.real(p.y, p.x, 3), maps.real(p.y, p.x, 2));
    let (hx, hy) = (0.5 * len * libm::cosf(theta), 0.5 * len * libm::sinf(theta));
    let clip_x = |v: f32| v.clamp(0.0, w as f32);
    let clip_y = |v: f32| v.clamp(0.0, h as f32);
    Segment {
        x1: clip_x(cx - hx),
        y1: clip_y(cy - hy),
        x2: clip_x(cx + hx),
        y2: clip_y(cy + hy),
        score: sigmoid(c),
    }
}
