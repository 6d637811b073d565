//! What a textured scene adds to the plain one: photo textures on the faces, curved
//! blobs of texture (foliage, stones) that occlude like faces, soft shadows, text-like
//! marks, gamma and JPEG artefacts. None of them has a straight edge of its own that
//! would need a label: textures are screened, blob outlines are curved, shadow edges
//! are wide ramps, and marks are shorter than the shortest label.

use super::P;
use super::textures::Textures;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// A face's texture: a patch, mapped by a rotation, a scale and an offset.
struct Skin {
    patch: usize,
    cos: f32,
    sin: f32,
    inv_scale: f32,
    offset: P,
    amp: f32,
}

impl Skin {
    fn random(rng: &mut StdRng, textures: &Textures, amp: f32) -> Skin {
        let angle = rng.random_range(0.0..std::f32::consts::PI);
        Skin {
            patch: rng.random_range(0..textures.patches.len()),
            cos: angle.cos(),
            sin: angle.sin(),
            // Shrunk, never enlarged: a patch's short edges stay short (see `LONGEST_EDGE`).
            inv_scale: 1.0 / rng.random_range(0.5..1.0),
            offset: (rng.random_range(0.0..200.0), rng.random_range(0.0..200.0)),
            amp,
        }
    }

    fn value(&self, textures: &Textures, p: P) -> f32 {
        let u = (self.cos * p.0 - self.sin * p.1) * self.inv_scale + self.offset.0;
        let v = (self.sin * p.0 + self.cos * p.1) * self.inv_scale + self.offset.1;
        self.amp * textures.sample(self.patch, u, v)
    }
}

/// A closed curved outline (a circle with three harmonics on its radius) filled with
/// a texture.
struct Blob {
    centre: P,
    radius: f32,
    wobble: [(f32, f32); 3],
    base: f32,
    skin: Skin,
}

impl Blob {
    fn contains(&self, p: P, margin: f32) -> bool {
        let (dx, dy) = (p.0 - self.centre.0, p.1 - self.centre.1);
        let t = dy.atan2(dx);
        let r = self.radius
            * (1.0
                + self
                    .wobble
                    .iter()
                    .enumerate()
                    .map(|(k, &(a, ph))| a * ((k + 2) as f32 * t + ph).sin())
                    .sum::<f32>());
        dx.hypot(dy) < r + margin
    }
}

/// A rotated rectangle that darkens what lies under it, with a wide penumbra.
struct Shadow {
    centre: P,
    half: P,
    cos: f32,
    sin: f32,
    penumbra: f32,
    depth: f32,
}

impl Shadow {
    /// The factor on the light reaching `p`.
    fn light(&self, p: P) -> f32 {
        let (dx, dy) = (p.0 - self.centre.0, p.1 - self.centre.1);
        let (qx, qy) = (self.cos * dx + self.sin * dy, -self.sin * dx + self.cos * dy);
        let d = (qx.abs() - self.half.0).max(qy.abs() - self.half.1);
        let t = ((d / self.penumbra) + 0.5).clamp(0.0, 1.0);
        let smooth = t * t * (3.0 - 2.0 * t);
        1.0 - self.depth * (1.0 - smooth)
    }
}

/// A short stroke (a letter's part): a segment shorter than any label.
struct Mark {
    a: P,
    b: P,
    half_width: f32,
    value: f32,
}

impl Mark {
    fn contains(&self, p: P) -> bool {
        let (vx, vy) = (self.b.0 - self.a.0, self.b.1 - self.a.1);
        let t =
            (((p.0 - self.a.0) * vx + (p.1 - self.a.1) * vy) / (vx * vx + vy * vy).max(1e-6)).clamp(0.0, 1.0);
        (p.0 - self.a.0 - t * vx).hypot(p.1 - self.a.1 - t * vy) < self.half_width
    }
}

/// The extras of one textured scene.
pub struct Extras<'t> {
    textures: &'t Textures,
    skins: Vec<Option<Skin>>,
    blobs: Vec<Blob>,
    shadows: Vec<Shadow>,
    marks: Vec<Mark>,
    gamma: f32,
    /// JPEG quality of the final image, if it is compressed.
    pub jpeg_quality: Option<u8>,
}

impl<'t> Extras<'t> {
    /// The extras of scene `index` of `seed` with `faces` faces on an `s`-pixel canvas.
    pub fn new(seed: u64, index: u64, s: f32, faces: usize, textures: &'t Textures) -> Extras<'t> {
        let mut rng = StdRng::seed_from_u64(seed ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03) ^ 0x7E57_0BE5);
        let skins = (0..faces)
            .map(|k| {
                let amp = if k == 0 { 1.0 } else { rng.random_range(0.5..1.0) };
                rng.random_bool(0.85).then(|| Skin::random(&mut rng, textures, amp))
            })
            .collect();
        let blobs = (0..rng.random_range(0..4))
            .map(|_| {
                let amp = rng.random_range(0.8..1.2);
                Blob {
                    centre: (rng.random_range(0.0..s), rng.random_range(0.0..s)),
                    radius: rng.random_range(s / 20.0..s / 6.0),
                    wobble: [(); 3].map(|_| (rng.random_range(0.0..0.2), rng.random_range(0.0..6.3))),
                    base: rng.random_range(40.0..200.0),
                    skin: Skin::random(&mut rng, textures, amp),
                }
            })
            .collect();
        let shadows = (0..rng.random_range(0..3))
            .map(|_| {
                let angle: f32 = rng.random_range(0.0..std::f32::consts::PI);
                Shadow {
                    centre: (rng.random_range(0.0..s), rng.random_range(0.0..s)),
                    half: (rng.random_range(s / 10.0..s / 3.0), rng.random_range(s / 10.0..s / 3.0)),
                    cos: angle.cos(),
                    sin: angle.sin(),
                    penumbra: rng.random_range(12.0..32.0),
                    depth: rng.random_range(0.15..0.45),
                }
            })
            .collect();
        let mut marks = Vec::new();
        for _ in 0..rng.random_range(0..3) {
            let origin = (rng.random_range(0.0..s), rng.random_range(0.0..s));
            let value = if rng.random_bool(0.7) {
                rng.random_range(0.0..60.0)
            } else {
                rng.random_range(190.0..255.0)
            };
            for i in 0..rng.random_range(4..12) {
                let a = (
                    origin.0 + 4.0 * i as f32 + rng.random_range(-1.0..1.0),
                    origin.1 + rng.random_range(-2.0..2.0),
                );
                let (len, t) = (rng.random_range(2.0..5.0), rng.random_range(0.0..std::f32::consts::PI));
                let b = (a.0 + len * t.cos(), a.1 + len * t.sin());
                marks.push(Mark { a, b, half_width: rng.random_range(0.5..0.8), value });
            }
        }
        Extras {
            textures,
            skins,
            blobs,
            shadows,
            marks,
            gamma: rng.random_range(0.6..1.6),
            jpeg_quality: rng.random_bool(0.6).then(|| rng.random_range(35..95)),
        }
    }

    /// The shade at `p` on face `face` (whose plain shade is `v`), with everything
    /// drawn over the faces.
    pub fn shade(&self, p: P, face: Option<usize>, mut v: f32) -> f32 {
        if let Some(Some(skin)) = face.map(|k| &self.skins[k]) {
            v += skin.value(self.textures, p);
        }
        for b in &self.blobs {
            if b.contains(p, 0.0) {
                v = b.base + b.skin.value(self.textures, p);
            }
        }
        if let Some(m) = self.marks.iter().find(|m| m.contains(p)) {
            v = m.value;
        }
        self.shadows.iter().fold(v, |v, s| v * s.light(p))
    }

    /// Whether a blob lies over `p` (within `margin`): face edges there are hidden.
    pub fn covers(&self, p: P, margin: f32) -> bool {
        self.blobs.iter().any(|b| b.contains(p, margin))
    }

    /// The camera's tone curve on grey levels in `[0, 255]`.
    pub fn gamma(&self, img: &mut [f32]) {
        for v in img {
            *v = 255.0 * (v.clamp(0.0, 255.0) / 255.0).powf(self.gamma);
        }
    }
}

/// `pixels` (a `size²` grey image) through a JPEG round trip at `quality`, if any.
pub fn jpeg(pixels: Vec<u8>, size: usize, quality: Option<u8>) -> Vec<u8> {
    let Some(q) = quality else { return pixels };
    let mut bytes = Vec::new();
    let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, q);
    let side = size as u32;
    if image::ImageEncoder::write_image(encoder, &pixels, side, side, image::ExtendedColorType::L8).is_err() {
        return pixels;
    }
    match image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg) {
        Ok(img) => img.to_luma8().into_raw(),
        Err(_) => pixels,
    }
}
