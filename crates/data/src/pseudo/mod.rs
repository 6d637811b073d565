//! Pseudo-labels for unlabelled photographs by homographic adaptation (as in SuperPoint,
//! SOLD2 and DeepLSD): a teacher detector runs on the photo and on random homographic
//! warps of it, its segments are mapped back to the photo, and [`fuse::fuse`] keeps
//! the lines the views agree on, fused from their fragments. The teacher is any
//! function from a grayscale image to segments in its pixels, so that classical
//! detectors and the learned model (and both together) serve alike.

pub mod fuse;
pub mod homography;

use crate::Line;
use fuse::View;
use homography::{Homography, warp};
use image::GrayImage;
use rand::SeedableRng;
use rand::rngs::StdRng;

/// The warps of a `w × h` photo: the photo itself, its mirror image, then `n − 2`
/// random homographies; deterministic for `seed`.
pub fn warps(w: u32, h: u32, n: usize, seed: u64) -> Vec<Homography> {
    let mut rng = StdRng::seed_from_u64(seed);
    let (wf, hf) = (w as f64, h as f64);
    let fixed = [Homography::IDENTITY, Homography::flip_h(wf)];
    fixed.into_iter().chain(std::iter::repeat_with(|| Homography::random(&mut rng, wf, hf))).take(n).collect()
}

/// The teacher's segments in each warped view of `gray`, mapped back to the photo.
/// A warp that cannot be inverted is left out.
pub fn observe<E>(
    gray: &GrayImage,
    warps: &[Homography],
    mut teacher: impl FnMut(&GrayImage) -> Result<Vec<Line>, E>,
) -> Result<Vec<View>, E> {
    let mut views = Vec::with_capacity(warps.len());
    for h in warps {
        let (Some(inv), Some(image)) = (h.inverse(), warp(gray, h)) else { continue };
        let segments = teacher(&image)?.into_iter().filter_map(|l| inv.apply_line(l)).collect();
        views.push(View { warp: *h, segments });
    }
    Ok(views)
}

/// A seed for one photo from the run's seed and the photo's name (FNV-1a), so that a
/// photo gets the same warps whatever order or thread it is processed in.
pub fn photo_seed(seed: u64, name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325 ^ seed, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// Every segment the classical LSD (lsdetect) finds in a `w × h` grayscale image, in its
/// pixels, in one view and without any agreement: the lines a pseudo-labelled frame may
/// hold beyond its labels ([`crate::targets::ignore_doubtful`]). An image LSD refuses
/// (none of the sizes a frame has) holds none.
pub fn lsd_lines(pixels: &[u8], w: usize, h: usize) -> Vec<Line> {
    lsdetect::detect(pixels, w, h, lsdetect::SCALE)
        .map(|s| s.iter().map(|s| [s.x1 as f32, s.y1 as f32, s.x2 as f32, s.y2 as f32]).collect())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::fuse::{Fusion, fuse};
    use super::homography::Homography;
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Random warps and their inverses round-trip points and segments.
        #[test]
        fn warp_and_inverse_round_trip_segments(
            seed in any::<u64>(), w in 64u32..800, h in 64u32..800,
            fx in 0.0f32..1.0, fy in 0.0f32..1.0, gx in 0.0f32..1.0, gy in 0.0f32..1.0,
        ) {
            let l = [fx * w as f32, fy * h as f32, gx * w as f32, gy * h as f32];
            for hm in warps(w, h, 6, seed) {
                let inv = hm.inverse().unwrap();
                let back = inv.apply_line(hm.apply_line(l).unwrap()).unwrap();
                for k in 0..4 {
                    prop_assert!((back[k] - l[k]).abs() < 1e-3, "{l:?} → {back:?}");
                }
                // The composition is the identity up to scale.
                let id = inv.after(&hm).0;
                for k in 0..9 {
                    let want = if k % 4 == 0 { id[8] } else { 0.0 };
                    prop_assert!((id[k] - want).abs() < 1e-9 * id[8].abs().max(1.0));
                }
            }
        }

        /// A homography maps collinear points to collinear points (the midpoint of a
        /// segment lands on the mapped segment).
        #[test]
        fn warps_keep_lines_straight(seed in any::<u64>(), t in 0.0f64..1.0) {
            let (a, b) = ([30.0, 40.0], [500.0, 300.0]);
            for hm in warps(640, 480, 4, seed) {
                let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                let (ma, mb, mp) = (hm.apply(a).unwrap(), hm.apply(b).unwrap(), hm.apply(p).unwrap());
                let cross = (mb[0] - ma[0]) * (mp[1] - ma[1]) - (mb[1] - ma[1]) * (mp[0] - ma[0]);
                let len = (mb[0] - ma[0]).hypot(mb[1] - ma[1]);
                prop_assert!((cross / len).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn from_points_hits_its_four_points() {
        let src = [[0.0, 0.0], [100.0, 0.0], [100.0, 80.0], [0.0, 80.0]];
        let dst = [[5.0, 3.0], [97.0, -4.0], [110.0, 90.0], [-8.0, 70.0]];
        let h = Homography::from_points(src, dst).unwrap();
        for (s, d) in src.iter().zip(&dst) {
            let m = h.apply(*s).unwrap();
            assert!((m[0] - d[0]).abs() < 1e-9 && (m[1] - d[1]).abs() < 1e-9);
        }
        let line = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 5.0]];
        assert!(Homography::from_points(line, dst).is_none(), "three collinear points");
    }

    #[test]
    fn warps_are_deterministic_and_start_with_the_photo_and_its_mirror() {
        let a = warps(320, 240, 8, 7);
        assert_eq!(a, warps(320, 240, 8, 7));
        assert_ne!(a, warps(320, 240, 8, 8));
        assert_eq!(a[0], Homography::IDENTITY);
        assert_eq!(a[1], Homography::flip_h(320.0));
        assert_eq!(photo_seed(1, "a/b.jpg"), photo_seed(1, "a/b.jpg"));
        assert_ne!(photo_seed(1, "a/b.jpg"), photo_seed(1, "a/c.jpg"));
    }

    /// A teacher that finds the dark bar's long edges in any view (the image rows and
    /// columns where the intensity steps): adaptation with it recovers the bar's edges
    /// in the photo, which checks the warp of the image against the warp of segments.
    #[test]
    fn adaptation_recovers_the_edges_of_a_rectangle() {
        let (w, h) = (160u32, 120u32);
        let photo = GrayImage::from_fn(w, h, |x, y| {
            image::Luma([if (40..120).contains(&x) && (50..70).contains(&y) { 30 } else { 220 }])
        });
        // The teacher: fit the straight runs of strong horizontal gradient (top and
        // bottom edges of the bar) by least squares over the edge pixels per run.
        let teacher = |img: &GrayImage| -> Result<Vec<Line>, ()> {
            let mut top = Vec::new();
            let mut bottom = Vec::new();
            for x in 0..img.width() {
                for y in 1..img.height() {
                    let (a, b) = (img.get_pixel(x, y - 1)[0] as i32, img.get_pixel(x, y)[0] as i32);
                    if a - b > 60 {
                        top.push((x as f32 + 0.5, y as f32));
                    } else if b - a > 60 {
                        bottom.push((x as f32 + 0.5, y as f32));
                    }
                }
            }
            let fit = |pts: &[(f32, f32)]| -> Option<Line> {
                if pts.len() < 10 {
                    return None;
                }
                let n = pts.len() as f32;
                let (mx, my) =
                    (pts.iter().map(|p| p.0).sum::<f32>() / n, pts.iter().map(|p| p.1).sum::<f32>() / n);
                let sxx: f32 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
                let sxy: f32 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
                let k = sxy / sxx;
                let (x0, x1) = (
                    pts.iter().map(|p| p.0).fold(f32::MAX, f32::min),
                    pts.iter().map(|p| p.0).fold(f32::MIN, f32::max),
                );
                Some([x0, my + k * (x0 - mx), x1, my + k * (x1 - mx)])
            };
            Ok(fit(&top).into_iter().chain(fit(&bottom)).collect())
        };
        let views = observe(&photo, &warps(w, h, 6, 3), teacher).unwrap();
        let out = fuse(&views, w, h, &Fusion { offset: 2.5, ..Fusion::default() });
        assert_eq!(out.len(), 2, "{out:?}");
        let mut ys: Vec<f32> = out.iter().map(|v| (v.line[1] + v.line[3]) / 2.0).collect();
        ys.sort_by(f32::total_cmp);
        assert!((ys[0] - 50.0).abs() < 1.5 && (ys[1] - 70.0).abs() < 1.5, "{out:?}");
        for v in &out {
            let (x0, x1) = (v.line[0].min(v.line[2]), v.line[0].max(v.line[2]));
            assert!((x0 - 40.0).abs() < 4.0 && (x1 - 120.0).abs() < 4.0, "{v:?}");
        }
    }
}
