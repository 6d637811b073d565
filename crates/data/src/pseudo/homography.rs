//! Plane homographies: the random warps of homographic adaptation, mapping points and
//! segments both ways, and warping a grayscale image (with the part of the warped canvas
//! that the photo does not cover marked).

use crate::Line;
use image::GrayImage;
use rand::Rng;

/// A 3x3 homography, row-major, mapping source (photo) points to warped points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography(pub [f64; 9]);

impl Homography {
    /// The identity.
    pub const IDENTITY: Homography = Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);

    /// The horizontal flip of a `w`-wide image: x → w − x.
    pub fn flip_h(w: f64) -> Homography {
        Homography([-1.0, 0.0, w, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    }

    /// `p` mapped; `None` where the point goes to infinity (or beyond the horizon).
    pub fn apply(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        let m = &self.0;
        let w = m[6] * p[0] + m[7] * p[1] + m[8];
        if w.is_nan() || w <= 1e-9 {
            return None;
        }
        Some([(m[0] * p[0] + m[1] * p[1] + m[2]) / w, (m[3] * p[0] + m[4] * p[1] + m[5]) / w])
    }

    /// A segment mapped (a homography maps lines to lines); `None` if an endpoint is not
    /// mapped.
    pub fn apply_line(&self, l: Line) -> Option<Line> {
        let a = self.apply([l[0] as f64, l[1] as f64])?;
        let b = self.apply([l[2] as f64, l[3] as f64])?;
        Some([a[0] as f32, a[1] as f32, b[0] as f32, b[1] as f32])
    }

    /// `self` after `first`: the map `p ↦ self(first(p))`.
    pub fn after(&self, first: &Homography) -> Homography {
        let (a, b) = (&self.0, &first.0);
        let mut m = [0.0; 9];
        for r in 0..3 {
            for c in 0..3 {
                m[3 * r + c] = (0..3).map(|k| a[3 * r + k] * b[3 * k + c]).sum();
            }
        }
        Homography(m)
    }

    /// The inverse (adjugate over determinant); `None` if singular.
    pub fn inverse(&self) -> Option<Homography> {
        let m = &self.0;
        let c = [
            m[4] * m[8] - m[5] * m[7],
            m[2] * m[7] - m[1] * m[8],
            m[1] * m[5] - m[2] * m[4],
            m[5] * m[6] - m[3] * m[8],
            m[0] * m[8] - m[2] * m[6],
            m[2] * m[3] - m[0] * m[5],
            m[3] * m[7] - m[4] * m[6],
            m[1] * m[6] - m[0] * m[7],
            m[0] * m[4] - m[1] * m[3],
        ];
        let det = m[0] * c[0] + m[1] * c[3] + m[2] * c[6];
        if !det.is_finite() || det.abs() <= 1e-12 {
            return None;
        }
        Some(Homography(c.map(|v| v / det)))
    }

    /// The homography taking the four points `src` to `dst` (direct linear transform with
    /// `h₈ = 1`, solved by Gaussian elimination with partial pivoting); `None` when three
    /// of the points are collinear.
    pub fn from_points(src: [[f64; 2]; 4], dst: [[f64; 2]; 4]) -> Option<Homography> {
        let mut a = [[0.0f64; 9]; 8];
        for i in 0..4 {
            let ([x, y], [u, v]) = (src[i], dst[i]);
            a[2 * i] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, u];
            a[2 * i + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, v];
        }
        for col in 0..8 {
            let pivot = (col..8).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
            if a[pivot][col].abs() < 1e-9 {
                return None;
            }
            a.swap(col, pivot);
            let pivot_row = a[col];
            for (row, r) in a.iter_mut().enumerate() {
                if row != col {
                    let f = r[col] / pivot_row[col];
                    for (x, p) in r[col..].iter_mut().zip(&pivot_row[col..]) {
                        *x -= f * p;
                    }
                }
            }
        }
        let mut h = [1.0; 9];
        for i in 0..8 {
            h[i] = a[i][8] / a[i][i];
        }
        h.iter().all(|v| v.is_finite()).then_some(Homography(h))
    }

    /// A random warp of a `w × h` photo for homographic adaptation: a horizontal flip
    /// with probability ½, then the photo's corners scaled about the centre by
    /// `[0.7, 1.05]`, rotated by up to ±15°, shifted by up to 8 % of each side and each
    /// corner moved by up to 12 % of the shorter side (perspective) — the ranges of
    /// SuperPoint's adaptation, kept mild enough that the warped photo still fills most
    /// of the canvas.
    pub fn random(rng: &mut impl Rng, w: f64, h: f64) -> Homography {
        let corners = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
        let (cx, cy) = (w / 2.0, h / 2.0);
        loop {
            let s = rng.random_range(0.7..1.05);
            let t = rng.random_range(-15f64..15.0).to_radians();
            let (tx, ty) = (rng.random_range(-0.08..0.08) * w, rng.random_range(-0.08..0.08) * h);
            let p = 0.12 * w.min(h);
            let dst = corners.map(|[x, y]| {
                let (dx, dy) = (s * (x - cx), s * (y - cy));
                [
                    cx + tx + dx * t.cos() - dy * t.sin() + rng.random_range(-p..p),
                    cy + ty + dx * t.sin() + dy * t.cos() + rng.random_range(-p..p),
                ]
            });
            if let Some(warp) = Homography::from_points(corners, dst) {
                let flip = rng.random_bool(0.5);
                return if flip { warp.after(&Homography::flip_h(w)) } else { warp };
            }
        }
    }
}

/// `gray` warped by `h` onto a canvas of the same size, bilinear; canvas pixels whose
/// source lies outside the photo take the photo's mean grey (a softer false edge than
/// black, and the teacher's segments there are dropped anyway, see [`visible`]).
pub fn warp(gray: &GrayImage, h: &Homography) -> Option<GrayImage> {
    let inv = h.inverse()?;
    let (w, ht) = (gray.width(), gray.height());
    let raw = gray.as_raw();
    let mean = (raw.iter().map(|&v| v as u64).sum::<u64>() / raw.len().max(1) as u64) as u8;
    let px = |x: i64, y: i64| raw[y as usize * w as usize + x as usize] as f64;
    Some(GrayImage::from_fn(w, ht, |x, y| {
        let Some([sx, sy]) = inv.apply([x as f64 + 0.5, y as f64 + 0.5]) else { return image::Luma([mean]) };
        let (fx, fy) = (sx - 0.5, sy - 0.5);
        if !(fx >= 0.0 && fy >= 0.0 && fx <= (w - 1) as f64 && fy <= (ht - 1) as f64) {
            return image::Luma([mean]);
        }
        let (x0, y0) = (fx.floor() as i64, fy.floor() as i64);
        let (x1, y1) = ((x0 + 1).min(w as i64 - 1), (y0 + 1).min(ht as i64 - 1));
        let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
        let top = px(x0, y0) * (1.0 - ax) + px(x1, y0) * ax;
        let bottom = px(x0, y1) * (1.0 - ax) + px(x1, y1) * ax;
        image::Luma([(top * (1.0 - ay) + bottom * ay).round().clamp(0.0, 255.0) as u8])
    }))
}

/// Whether photo point `p` is seen in the view warped by `h`: its image lies on the
/// canvas at least `margin` pixels from the canvas border, and `p` itself lies at least
/// `margin` from the photo's border (the edge between photo and fill is not a line of
/// the scene).
pub fn visible(h: &Homography, p: [f64; 2], w: f64, ht: f64, margin: f64) -> bool {
    let inside = |q: [f64; 2]| q[0] >= margin && q[1] >= margin && q[0] <= w - margin && q[1] <= ht - margin;
    inside(p) && h.apply(p).is_some_and(inside)
}
