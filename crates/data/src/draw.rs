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
}
