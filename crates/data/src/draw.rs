//! Lines drawn into RGB images: segments over photos (`detect --format png`) and the
//! curves of the plots ([`plot`]). One implementation, sampled along the segment at half-pixel
//! steps and blended, so no drawing crate (and its font and geometry stack) is needed.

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

/// One curve of a [`plot`]: its points `(x, y)` in data units, joined in order (a
/// non-finite point breaks the curve), or drawn as dots.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Points in data units.
    pub points: Vec<(f64, f64)>,
    /// Its pen.
    pub pen: Pen,
    /// Dots (3x3 squares) at the points instead of a polyline.
    pub dots: bool,
}

/// An x–y plot: white, a light grid at tenths of each axis range, horizontal reference
/// lines at `marks` (dashed), then the series. No text (no font ships offline): the
/// callers write the numbers next to it.
pub fn plot(size: (u32, u32), x: (f64, f64), y: (f64, f64), marks: &[f64], series: &[Series]) -> RgbImage {
    let (w, h) = size;
    let m = 20.0f32;
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let span = |(lo, hi): (f64, f64)| if hi > lo { (lo, hi) } else { (lo - 0.5, lo + 0.5) };
    let (x, y) = (span(x), span(y));
    let px = |v: f64| m + ((v - x.0) / (x.1 - x.0)) as f32 * (w as f32 - 2.0 * m);
    let py = |v: f64| h as f32 - m - ((v - y.0) / (y.1 - y.0)) as f32 * (h as f32 - 2.0 * m);
    let grid = Pen::solid([225, 225, 225]);
    for k in 0..=10 {
        let t = k as f64 / 10.0;
        let (gx, gy) = (x.0 + t * (x.1 - x.0), y.0 + t * (y.1 - y.0));
        line(&mut img, (px(gx), py(y.0)), (px(gx), py(y.1)), grid);
        line(&mut img, (px(x.0), py(gy)), (px(x.1), py(gy)), grid);
    }
    for &v in marks {
        let (x0, x1) = (px(x.0), px(x.1));
        let mut a = x0;
        while a < x1 {
            line(&mut img, (a, py(v)), ((a + 6.0).min(x1), py(v)), Pen::solid([90, 90, 90]));
            a += 12.0;
        }
    }
    for s in series {
        let pts: Vec<Option<(f32, f32)>> =
            s.points.iter().map(|&(a, b)| (a.is_finite() && b.is_finite()).then(|| (px(a), py(b)))).collect();
        if s.dots {
            for &(a, b) in pts.iter().flatten() {
                line(&mut img, (a - 1.0, b - 1.0), (a + 1.0, b - 1.0), Pen { width: 3, ..s.pen });
            }
        } else {
            for pair in pts.windows(2) {
                if let [Some(a), Some(b)] = pair {
                    line(&mut img, *a, *b, s.pen);
                }
            }
        }
    }
    img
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
    fn a_plot_maps_data_to_pixels_and_breaks_at_nan() {
        // 100x100 with a 20-pixel margin: x 0..1 → pixels 20..80, y 0..1 → 80..20.
        let red = Pen::solid([255, 0, 0]);
        let curve = Series { points: vec![(0.0, 0.5), (1.0, 0.5), (f64::NAN, 0.0)], pen: red, dots: false };
        let img = plot((100, 100), (0.0, 1.0), (0.0, 1.0), &[], &[curve]);
        assert_eq!(img.get_pixel(50, 50).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(52, 41).0, [255, 255, 255]);
        let dot = Series { points: vec![(0.5, 1.0)], pen: red, dots: true };
        let img = plot((100, 100), (0.0, 1.0), (0.0, 1.0), &[0.0], &[dot]);
        assert_eq!(img.get_pixel(50, 20).0, [255, 0, 0]);
        assert_eq!(img.get_pixel(22, 80).0, [90, 90, 90]);
    }
}
