//! Lines drawn into RGB images: segments over photos (`detect --format png`) and the
//! curves of the plots ([`crate::plot`]). One implementation, sampled along the segment at
//! half-pixel steps and blended once per pixel, so a translucent segment has one opacity.

use image::{Rgb, RgbImage};

/// How a line is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pen {
    /// Colour.
    pub colour: [u8; 3],
    /// Opacity in `[0, 1]` (1: the colour replaces the pixel).
    pub alpha: f32,
    /// Width in pixels (each sample covers a `width × width` square).
    pub width: u32,
}

impl Pen {
    /// An opaque one-pixel pen.
    pub fn solid(colour: [u8; 3]) -> Pen {
        Pen { colour, alpha: 1.0, width: 1 }
    }
}

/// Draw the segment `a`–`b` (pixel coordinates; parts outside the image are clipped).
/// Each pixel the pen covers is blended once, so the opacity is the pen's.
pub fn line(img: &mut RgbImage, a: (f32, f32), b: (f32, f32), pen: Pen) {
    let alpha = pen.alpha.clamp(0.0, 1.0);
    // Clipped before sampling, so that a segment far outside the image (a caller's wild
    // coordinates) costs as much as one across it.
    let margin = pen.width as f32 + 1.0;
    let (w, h) = (img.width() as f32, img.height() as f32);
    let Some((a, b)) = clip(a, b, (-margin, -margin), (w + margin, h + margin)) else { return };
    let len = (b.0 - a.0).hypot(b.1 - a.1);
    if !len.is_finite() {
        return;
    }
    let steps = (len * 2.0) as usize + 1;
    let (w, h) = (img.width() as i64, img.height() as i64);
    let mut covered: Vec<(i64, i64)> = Vec::with_capacity((steps + 1) * (pen.width * pen.width) as usize);
    for k in 0..=steps {
        let t = k as f32 / steps as f32;
        let (x, y) = ((a.0 + t * (b.0 - a.0)).floor() as i64, (a.1 + t * (b.1 - a.1)).floor() as i64);
        for dy in 0..pen.width as i64 {
            for dx in 0..pen.width as i64 {
                covered.push((y + dy, x + dx));
            }
        }
    }
    covered.sort_unstable();
    covered.dedup();
    for (py, px) in covered {
        if px < 0 || py < 0 || px >= w || py >= h {
            continue;
        }
        let p = img.get_pixel_mut(px as u32, py as u32);
        let blended: [u8; 3] = std::array::from_fn(|c| {
            (p.0[c] as f32 * (1.0 - alpha) + pen.colour[c] as f32 * alpha).round() as u8
        });
        *p = Rgb(blended);
    }
}

/// The part of the segment `a`–`b` inside the box `lo`–`hi` (Liang–Barsky), or `None`
/// when it misses the box or is not finite. An end inside the box is returned as it is;
/// a cut end is put on the box edge it crosses exactly (its other coordinate clamped into
/// the box), so that rounding at huge coordinates cannot move it back out.
fn clip(a: (f32, f32), b: (f32, f32), lo: (f32, f32), hi: (f32, f32)) -> Option<((f32, f32), (f32, f32))> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    if !(dx.is_finite() && dy.is_finite()) {
        return None;
    }
    // Entry and exit: the parameter along a–b, and the edge crossed there (x: false, y:
    // true; its value).
    let (mut enter, mut leave) = ((0.0f32, None), (1.0f32, None));
    for (is_y, p, q, edge) in [
        (false, -dx, a.0 - lo.0, lo.0),
        (false, dx, hi.0 - a.0, hi.0),
        (true, -dy, a.1 - lo.1, lo.1),
        (true, dy, hi.1 - a.1, hi.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else if p < 0.0 && q / p > enter.0 {
            enter = (q / p, Some((is_y, edge)));
        } else if p > 0.0 && q / p < leave.0 {
            leave = (q / p, Some((is_y, edge)));
        }
    }
    let cut = |(t, crossed): (f32, Option<(bool, f32)>), end: (f32, f32)| match crossed {
        None => end,
        Some((false, x)) => (x, (a.1 + t * dy).clamp(lo.1, hi.1)),
        Some((true, y)) => ((a.0 + t * dx).clamp(lo.0, hi.0), y),
    };
    (enter.0 <= leave.0).then(|| (cut(enter, a), cut(leave, b)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_horizontal_line_covers_its_pixels_and_nothing_else() {
        let mut img = RgbImage::new(8, 4);
        line(&mut img, (1.0, 2.0), (5.0, 2.0), Pen::solid([255, 0, 0]));
        for y in 0..4 {
            for x in 0..8 {
                let on = y == 2 && (1..=5).contains(&x);
                assert_eq!(img.get_pixel(x, y).0, if on { [255, 0, 0] } else { [0, 0, 0] }, "({x}, {y})");
            }
        }
    }

    #[test]
    fn half_opacity_blends_and_clipping_is_silent() {
        let mut img = RgbImage::from_pixel(4, 4, Rgb([100, 100, 100]));
        let pen = Pen { colour: [200, 0, 100], alpha: 0.5, width: 2 };
        line(&mut img, (-10.0, -10.0), (1.0, 1.0), pen);
        assert_eq!(img.get_pixel(1, 1).0, [150, 50, 100]);
        assert_eq!(img.get_pixel(3, 3).0, [100, 100, 100]);
        line(&mut img, (f32::NAN, 0.0), (1.0, 1.0), pen);
    }

    #[test]
    fn a_segment_far_outside_is_clipped_before_it_is_sampled() {
        let red = Pen::solid([255, 0, 0]);
        let mut img = RgbImage::new(8, 4);
        // Sampled unclipped, this would take 4e30 steps.
        line(&mut img, (-1e30, 2.0), (1e30, 2.0), red);
        for y in 0..4 {
            for x in 0..8 {
                assert_eq!(img.get_pixel(x, y).0, if y == 2 { [255, 0, 0] } else { [0, 0, 0] }, "({x}, {y})");
            }
        }
        // Missing the image entirely, or along an edge outside it: nothing drawn.
        let before = img.clone();
        line(&mut img, (-1e30, -1e30), (-1e29, 1e30), red);
        line(&mut img, (-5.0, -10.0), (20.0, -10.0), red);
        line(&mut img, (f32::MAX, 0.0), (-f32::MAX, 0.0), red);
        assert_eq!(img, before);
    }

    #[test]
    fn clipping_keeps_inner_ends_and_cuts_outer_ones_at_the_box() {
        let unit = ((0.0, 0.0), (10.0, 10.0));
        assert_eq!(clip((1.5, 2.5), (7.25, 3.0), unit.0, unit.1), Some(((1.5, 2.5), (7.25, 3.0))));
        assert_eq!(clip((-10.0, 5.0), (20.0, 5.0), unit.0, unit.1), Some(((0.0, 5.0), (10.0, 5.0))));
        assert_eq!(clip((5.0, -5.0), (5.0, 5.0), unit.0, unit.1), Some(((5.0, 0.0), (5.0, 5.0))));
        assert_eq!(clip((11.0, 0.0), (20.0, 10.0), unit.0, unit.1), None);
        assert_eq!(clip((f32::NAN, 0.0), (1.0, 1.0), unit.0, unit.1), None);
    }
}
