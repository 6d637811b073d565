//! Patches of real photographs for the faces of textured scenes, screened so that no
//! patch holds a straight edge as long as a label: the scene's labels are the polygon edges, and a line
//! inside a texture would be a line without a label.

use image::GrayImage;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Side of a texture patch in pixels.
pub const PATCH: u32 = 96;
/// Patches taken from each photo at most, unless asked otherwise.
pub const PATCHES_PER_PHOTO: usize = 4;

/// Screened texture patches.
#[derive(Debug, Clone, Default)]
pub struct Textures {
    /// Patches of `PATCH²` pixels with no LSD segment.
    pub patches: Vec<GrayImage>,
    /// Each patch's mean grey (the texture is added to a face as deviations from it).
    pub means: Vec<f32>,
    /// Candidate patches tried.
    pub tried: usize,
}

/// The longest straight edge a patch may hold, in pixels: the shortest label is 6 px
/// long (shorter runs are dropped), and patches are never enlarged on a face, so a
/// patch's edge stays below the length a label would need.
pub const LONGEST_EDGE: f64 = 6.0;

/// Whether the classical LSD finds no segment longer than [`LONGEST_EDGE`] in `img`.
pub fn lsd_free(img: &GrayImage) -> bool {
    lsdetect::detect(img.as_raw(), img.width() as usize, img.height() as usize, lsdetect::SCALE)
        .is_ok_and(|s| s.iter().all(|s| s.length() <= LONGEST_EDGE))
}

/// Standard deviation of the grey levels.
fn spread(img: &GrayImage) -> f32 {
    let n = img.as_raw().len().max(1) as f32;
    let mean = img.as_raw().iter().map(|&v| v as f32).sum::<f32>() / n;
    (img.as_raw().iter().map(|&v| (v as f32 - mean).powi(2)).sum::<f32>() / n).sqrt()
}

impl Textures {
    /// Up to `per_photo` patches from each photo, from at most eight times as many random
    /// positions; a patch is kept when LSD finds no segment in it longer than
    /// [`LONGEST_EDGE`] and it is not flat
    /// (grey-level deviation at least 4). Deterministic for `seed`.
    pub fn from_photos(photos: &[GrayImage], per_photo: usize, seed: u64) -> Textures {
        let mut out = Textures::default();
        let mut rng = StdRng::seed_from_u64(seed);
        for photo in photos {
            if photo.width() < PATCH || photo.height() < PATCH {
                continue;
            }
            let mut kept = 0;
            for _ in 0..8 * per_photo {
                if kept == per_photo {
                    break;
                }
                let (x, y) = (
                    rng.random_range(0..=photo.width() - PATCH),
                    rng.random_range(0..=photo.height() - PATCH),
                );
                let patch = image::imageops::crop_imm(photo, x, y, PATCH, PATCH).to_image();
                out.tried += 1;
                if spread(&patch) >= 4.0 && lsd_free(&patch) {
                    let raw = patch.as_raw();
                    out.means.push(raw.iter().map(|&v| v as f32).sum::<f32>() / raw.len() as f32);
                    out.patches.push(patch);
                    kept += 1;
                }
            }
        }
        out
    }

    /// Whether there are no patches.
    pub fn is_empty(&self) -> bool {
        self.patches.is_empty()
    }

    /// Patch `k` at real coordinates `(u, v)`, as a deviation from the patch's mean:
    /// bilinear (nearest sampling would draw the pixel grid as straight steps), tiled
    /// without seams by cross-fading the patch with itself shifted by half its side
    /// (each copy's weight falls to zero at its own border; mirrored tiling would draw
    /// its axes of symmetry as lines).
    pub fn sample(&self, k: usize, u: f32, v: f32) -> f32 {
        let n = PATCH as f32;
        let half = n / 2.0;
        let weight = |t: f32| 1.0 - (2.0 * t.rem_euclid(n) / n - 1.0).abs();
        let (wu, wv) = (weight(u), weight(v));
        let mut acc = 0.0;
        for (du, fu) in [(0.0, wu), (half, 1.0 - wu)] {
            for (dv, fv) in [(0.0, wv), (half, 1.0 - wv)] {
                if fu * fv > 0.0 {
                    acc += fu * fv * self.bilinear(k, u + du, v + dv);
                }
            }
        }
        acc - self.means[k]
    }

    /// Patch `k` at `(u, v)` wrapped around its sides, bilinear.
    fn bilinear(&self, k: usize, u: f32, v: f32) -> f32 {
        let p = &self.patches[k];
        let n = PATCH as f32;
        let (u, v) = (u.rem_euclid(n), v.rem_euclid(n));
        let (x0, y0) = ((u.floor() as u32).min(PATCH - 1), (v.floor() as u32).min(PATCH - 1));
        let (x1, y1) = ((x0 + 1) % PATCH, (y0 + 1) % PATCH);
        let (a, b) = (u - x0 as f32, v - y0 as f32);
        let g = |x, y| p.get_pixel(x, y)[0] as f32;
        let top = g(x0, y0) * (1.0 - a) + g(x1, y0) * a;
        let bottom = g(x0, y1) * (1.0 - a) + g(x1, y1) * a;
        top * (1.0 - b) + bottom * b
    }
}
