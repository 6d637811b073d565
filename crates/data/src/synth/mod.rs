//! Procedural scenes with exact line labels (`milsd synth`).
//!
//! What it renders: one-point-perspective rooms and corridors (back wall, floor,
//! ceiling, side walls), doors and windows on the walls, box-shaped furniture and
//! free-standing cuboids, each face with its own shade, a lighting gradient and a mild
//! texture; then clutter that has no straight edges (discs), Gaussian blur and sensor
//! noise. The labels are the polygon edges that are visible: not covered by a face
//! drawn later and with enough contrast across them in the rendered image.
//!
//! [`textured_scene`] renders the same geometry with real materials: faces carry
//! patches of photographs ([`textures`], screened so that no patch holds a straight
//! edge), and [`effects`] adds soft shadows, curved blobs of photo texture (foliage,
//! stones), text-like marks, gamma and JPEG artefacts. The labels stay exact: blobs
//! occlude edges like faces do, shadows and marks have no straight edge to label.
//!
//! What neither resembles: specularities, reflections, people, lens distortion, or
//! camera roll beyond a small tilt. Real photographs remain necessary (the models mix
//! in York Urban's training split and pseudo-labelled photos).

pub mod effects;
pub mod textures;

use crate::Line;
use effects::{Extras, jpeg};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use textures::Textures;

type P = (f32, f32);

/// A convex face with a shade, a linear lighting gradient and a texture amplitude.
#[derive(Debug, Clone)]
struct Face {
    pts: Vec<P>,
    base: f32,
    grad: (f32, f32),
    texture: f32,
}

impl Face {
    fn contains(&self, p: P) -> bool {
        let n = self.pts.len();
        let mut sign = 0.0f32;
        for i in 0..n {
            let (a, b) = (self.pts[i], self.pts[(i + 1) % n]);
            let c = (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0);
            if c != 0.0 {
                if sign != 0.0 && c.signum() != sign {
                    return false;
                }
                sign = c.signum();
            }
        }
        true
    }
    fn shade(&self, p: P, tex_phase: f32) -> f32 {
        let t = self.texture * ((p.0 * 0.9 + tex_phase).sin() * (p.1 * 0.7 - tex_phase).cos());
        self.base + self.grad.0 * p.0 + self.grad.1 * p.1 + t
    }
}

/// A rendered scene: a `size × size` grayscale image and its segments in pixels.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Side in pixels.
    pub size: usize,
    /// Row-major u8 pixels.
    pub pixels: Vec<u8>,
    /// Visible segments, image pixels.
    pub lines: Vec<Line>,
}

/// Render scene number `index` of the sequence of `seed` (deterministic).
pub fn scene(seed: u64, index: u64, size: usize) -> Scene {
    render(seed, index, size, None)
}

/// Scene number `index` of `seed` with photo textures and the effects of [`effects`]
/// (deterministic for the seed and the texture set).
pub fn textured_scene(seed: u64, index: u64, size: usize, textures: &Textures) -> Scene {
    render(seed, index, size, Some(textures))
}

/// The plain scene's random draws come first and in the same order with or without
/// textures; the textured extras draw from a generator of their own, so that plain
/// scenes stay as they were.
fn render(seed: u64, index: u64, size: usize, textures: Option<&Textures>) -> Scene {
    let mut rng = StdRng::seed_from_u64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let s = size as f32;
    let mut faces = Vec::new();
    let bg = Face {
        pts: vec![(-1.0, -1.0), (s + 1.0, -1.0), (s + 1.0, s + 1.0), (-1.0, s + 1.0)],
        base: rng.random_range(30.0..220.0),
        grad: (0.0, 0.0),
        texture: 3.0,
    };
    faces.push(bg);
    match rng.random_range(0..3) {
        0 | 1 => room(&mut rng, s, &mut faces),
        _ => {}
    }
    for _ in 0..rng.random_range(1..5) {
        cuboid(&mut rng, s, &mut faces);
    }
    let discs: Vec<(P, f32, f32)> = (0..rng.random_range(0..4))
        .map(|_| {
            (
                (rng.random_range(0.0..s), rng.random_range(0.0..s)),
                rng.random_range(3.0..s / 10.0),
                rng.random_range(0.0..255.0),
            )
        })
        .collect();
    // An arbitrary texture phase range, not 2π; kept as is so that the scenes (and the
    // shipped model trained on them) stay reproducible.
    #[allow(clippy::approx_constant)]
    let phase = rng.random_range(0.0..6.28);
    let extras = textures.filter(|t| !t.is_empty()).map(|t| Extras::new(seed, index, s, faces.len(), t));
    // Render with 2x2 supersampling; later faces cover earlier ones.
    let mut img = vec![0f32; size * size];
    for y in 0..size {
        for x in 0..size {
            let mut acc = 0.0;
            for (oy, ox) in [(0.25, 0.25), (0.25, 0.75), (0.75, 0.25), (0.75, 0.75)] {
                let p = (x as f32 + ox, y as f32 + oy);
                let face = faces.iter().enumerate().rev().find(|(_, f)| f.contains(p));
                let mut v = face.map(|(_, f)| f.shade(p, phase)).unwrap_or(128.0);
                for &(c, r, dv) in &discs {
                    if (p.0 - c.0).hypot(p.1 - c.1) < r {
                        v = dv;
                    }
                }
                if let Some(e) = &extras {
                    v = e.shade(p, face.map(|(k, _)| k), v);
                }
                acc += v;
            }
            img[y * size + x] = acc / 4.0;
        }
    }
    let covered = |p: P| {
        discs.iter().any(|&(c, r, _)| (p.0 - c.0).hypot(p.1 - c.1) < r + 1.0)
            || extras.as_ref().is_some_and(|e| e.covers(p, 1.0))
    };
    let lines = visible_edges(&faces, covered, &img, size);
    let blur_passes = rng.random_range(0..3);
    for _ in 0..blur_passes {
        img = box_blur(&img, size);
    }
    if let Some(e) = &extras {
        e.gamma(&mut img);
    }
    let noise = rng.random_range(1.0..8.0);
    let pixels: Vec<u8> =
        img.iter().map(|&v| (v + noise * gaussian(&mut rng)).round().clamp(0.0, 255.0) as u8).collect();
    let pixels = match &extras {
        Some(e) => jpeg(pixels, size, e.jpeg_quality),
        None => pixels,
    };
    Scene { size, pixels, lines }
}

// Box–Muller with a 7-digit 2π: changing the constant would change every scene.
#[allow(clippy::approx_constant)]
fn gaussian(rng: &mut StdRng) -> f32 {
    let (u1, u2): (f32, f32) = (rng.random_range(1e-7..1.0), rng.random_range(0.0..1.0));
    (-2.0 * u1.ln()).sqrt() * (6.283_185 * u2).cos()
}

fn shade(rng: &mut StdRng) -> (f32, (f32, f32), f32) {
    (
        rng.random_range(20.0..235.0),
        (rng.random_range(-0.15..0.15), rng.random_range(-0.15..0.15)),
        rng.random_range(0.0..4.0),
    )
}

fn push(faces: &mut Vec<Face>, rng: &mut StdRng, pts: Vec<P>) {
    let (base, grad, texture) = shade(rng);
    faces.push(Face { pts, base, grad, texture });
}

/// A one-point-perspective room or corridor with doors and windows.
fn room(rng: &mut StdRng, s: f32, faces: &mut Vec<Face>) {
    let depth = rng.random_range(0.2..0.6); // back wall size as a fraction of the view
    let (cx, cy) = (rng.random_range(0.3..0.7) * s, rng.random_range(0.3..0.7) * s);
    let (hw, hh) = (depth * s * rng.random_range(0.4..0.8), depth * s * rng.random_range(0.4..0.8));
    let b = [(cx - hw, cy - hh), (cx + hw, cy - hh), (cx + hw, cy + hh), (cx - hw, cy + hh)];
    // The room's front corners lie beyond the frame along the rays from the centre.
    let k = rng.random_range(2.2..3.5) / depth.max(0.2);
    let f: Vec<P> = b.iter().map(|&(x, y)| (cx + (x - cx) * k, cy + (y - cy) * k)).collect();
    push(faces, rng, vec![f[0], f[1], b[1], b[0]]); // ceiling
    push(faces, rng, vec![b[3], b[2], f[2], f[3]]); // floor
    push(faces, rng, vec![f[0], b[0], b[3], f[3]]); // left wall
    push(faces, rng, vec![b[1], f[1], f[2], b[2]]); // right wall
    push(faces, rng, b.to_vec()); // back wall
    // Windows and doors on the back wall.
    for _ in 0..rng.random_range(0..4) {
        let (w, h) = (rng.random_range(0.1..0.5) * hw, rng.random_range(0.15..0.8) * hh);
        let (x0, y0) = (rng.random_range(b[0].0..b[1].0 - w), rng.random_range(b[0].1..b[2].1 - h));
        push(faces, rng, vec![(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h)]);
    }
    // Door frames along the side walls (corridor look): quads between two depths.
    for _ in 0..rng.random_range(0..4) {
        let left = rng.random_bool(0.5);
        let (near, far) = if left { (f[0], b[0]) } else { (f[1], b[1]) };
        let (nb, fb) = if left { (f[3], b[3]) } else { (f[2], b[2]) };
        let t0: f32 = rng.random_range(0.45..0.85);
        let t1 = (t0 + rng.random_range(0.04..0.12)).min(0.97);
        let lerp = |a: P, c: P, t: f32| (a.0 + (c.0 - a.0) * t, a.1 + (c.1 - a.1) * t);
        let top = rng.random_range(0.2..0.5);
        let (a0, a1) = (lerp(near, far, t0), lerp(near, far, t1));
        let (c0, c1) = (lerp(nb, fb, t0), lerp(nb, fb, t1));
        let (a0, a1) = (lerp(a0, c0, top), lerp(a1, c1, top));
        push(faces, rng, vec![a0, a1, c1, c0]);
    }
}

/// A box: three visible faces of a cuboid under a random oblique view.
fn cuboid(rng: &mut StdRng, s: f32, faces: &mut Vec<Face>) {
    let o = (rng.random_range(0.1..0.9) * s, rng.random_range(0.2..0.95) * s);
    let a = rng.random_range(-0.5f32..0.5);
    let (w, h, d) =
        (rng.random_range(0.08..0.35) * s, rng.random_range(0.08..0.35) * s, rng.random_range(0.04..0.2) * s);
    let u = (w * a.cos(), w * a.sin() * 0.3);
    let v = (-d * rng.random_range(0.3..1.0), -d * rng.random_range(0.2..0.8));
    let up = (rng.random_range(-0.05..0.05) * h, -h);
    let add = |p: P, q: P| (p.0 + q.0, p.1 + q.1);
    let p0 = o;
    let p1 = add(o, u);
    let p2 = add(p1, up);
    let p3 = add(o, up);
    push(faces, rng, vec![p0, p1, p2, p3]); // front
    push(faces, rng, vec![p3, p2, add(p2, v), add(p3, v)]); // top
    push(faces, rng, vec![p1, add(p1, v), add(p2, v), p2]); // side
}

/// Edges of all faces that are visible (not covered by a later face or by what
/// `covered` says lies over the faces) and have contrast across them in the rendered
/// image; runs shorter than 6 px dropped.
fn visible_edges(faces: &[Face], covered: impl Fn(P) -> bool, img: &[f32], size: usize) -> Vec<Line> {
    let s = size as f32;
    let sample = |x: f32, y: f32| {
        let (xi, yi) = (x.floor(), y.floor());
        if xi < 0.0 || yi < 0.0 || xi >= s || yi >= s {
            None
        } else {
            Some(img[yi as usize * size + xi as usize])
        }
    };
    let mut out: Vec<Line> = Vec::new();
    for (k, f) in faces.iter().enumerate().skip(1) {
        let n = f.pts.len();
        for i in 0..n {
            let (a, b) = (f.pts[i], f.pts[(i + 1) % n]);
            let len = (b.0 - a.0).hypot(b.1 - a.1);
            if len < 1.0 {
                continue;
            }
            let (nx, ny) = (-(b.1 - a.1) / len, (b.0 - a.0) / len);
            let steps = (len * 2.0) as usize;
            let mut run: Option<(P, P)> = None;
            for st in 0..=steps {
                let t = st as f32 / steps as f32;
                let p = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
                let covered = faces[k + 1..].iter().any(|g| g.contains(p)) || covered(p);
                let contrast =
                    match (sample(p.0 + 1.5 * nx, p.1 + 1.5 * ny), sample(p.0 - 1.5 * nx, p.1 - 1.5 * ny)) {
                        (Some(l), Some(r)) => (l - r).abs() >= 12.0,
                        _ => false,
                    };
                let on = !covered && contrast;
                run = match (run, on) {
                    (None, true) => Some((p, p)),
                    (Some((s0, _)), true) => Some((s0, p)),
                    (Some(r), false) => {
                        emit(&mut out, r);
                        None
                    }
                    (None, false) => None,
                };
            }
            if let Some(r) = run {
                emit(&mut out, r);
            }
        }
    }
    out
}

fn emit(out: &mut Vec<Line>, (a, b): (P, P)) {
    if (b.0 - a.0).hypot(b.1 - a.1) < 6.0 {
        return;
    }
    let l = [a.0, a.1, b.0, b.1];
    // Shared edges of adjacent faces appear twice: keep one.
    let dup = out.iter().any(|o| {
        let d = |p: &Line, q: &Line| {
            (p[0] - q[0]).abs() + (p[1] - q[1]).abs() + (p[2] - q[2]).abs() + (p[3] - q[3]).abs()
        };
        d(o, &l) < 3.0 || d(o, &[l[2], l[3], l[0], l[1]]) < 3.0
    });
    if !dup {
        out.push(l);
    }
}

fn box_blur(img: &[f32], size: usize) -> Vec<f32> {
    let mut out = vec![0f32; img.len()];
    for y in 0..size {
        for x in 0..size {
            let (mut acc, mut n) = (0.0, 0.0);
            for dy in -1i32..=1 {
                for dx in -1i32..=1 {
                    let (yy, xx) = (y as i32 + dy, x as i32 + dx);
                    if yy >= 0 && xx >= 0 && (yy as usize) < size && (xx as usize) < size {
                        acc += img[yy as usize * size + xx as usize];
                        n += 1.0;
                    }
                }
            }
            out[y * size + x] = acc / n;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_deterministic_and_labelled() {
        let a = scene(7, 3, 256);
        let b = scene(7, 3, 256);
        assert_eq!(a.pixels, b.pixels);
        assert_eq!(a.lines, b.lines);
        assert_ne!(a.pixels, scene(7, 4, 256).pixels);
        let total: usize = (0..20).map(|i| scene(1, i, 256).lines.len()).sum();
        assert!(total >= 100, "20 scenes gave only {total} segments");
        for i in 0..20 {
            for l in scene(1, i, 256).lines {
                assert!(l.iter().all(|v| (0.0..=256.0).contains(v)), "{l:?}");
            }
        }
    }

    #[test]
    fn labelled_edges_have_contrast_in_the_image() {
        // On a labelled segment's midpoint the gradient across it is large.
        let sc = scene(2, 0, 256);
        let px = |x: f32, y: f32| {
            sc.pixels[(y.clamp(0.0, 255.0) as usize) * 256 + x.clamp(0.0, 255.0) as usize] as f32
        };
        let mut strong = 0;
        for l in &sc.lines {
            let (mx, my) = ((l[0] + l[2]) / 2.0, (l[1] + l[3]) / 2.0);
            let len = (l[2] - l[0]).hypot(l[3] - l[1]);
            let (nx, ny) = (-(l[3] - l[1]) / len, (l[2] - l[0]) / len);
            if (px(mx + 2.5 * nx, my + 2.5 * ny) - px(mx - 2.5 * nx, my - 2.5 * ny)).abs() > 6.0 {
                strong += 1;
            }
        }
        assert!(strong * 10 >= sc.lines.len() * 8, "{strong} of {}", sc.lines.len());
    }
}

#[cfg(test)]
mod textured_tests {
    use super::textures::{PATCH, Textures, lsd_free};
    use super::*;
    use image::GrayImage;

    /// Digest of scenes 0..4 of seed 1 from the plain renderer before textures existed.
    const PLAIN_DIGEST: u64 = 0xb6e5_d45d_3bf7_e5ce;

    /// Photos with texture and no straight edge: grain (hashed noise) over a smooth
    /// radial shading.
    fn photos() -> Vec<GrayImage> {
        (0..3u32)
            .map(|k| {
                GrayImage::from_fn(200, 160, |x, y| {
                    let h = (x.wrapping_mul(73_856_093)
                        ^ y.wrapping_mul(19_349_663)
                        ^ k.wrapping_mul(83_492_791))
                    .wrapping_mul(2_654_435_761)
                        >> 24;
                    let shade = 0.2 * (x as f32 - 100.0).hypot(y as f32 - 80.0);
                    image::Luma([(100.0 + shade + 0.25 * h as f32) as u8])
                })
            })
            .collect()
    }

    /// FNV-1a over a scene's pixels and label bits.
    fn digest(sc: &Scene) -> u64 {
        let bytes = sc
            .pixels
            .iter()
            .copied()
            .chain(sc.lines.iter().flatten().flat_map(|v| v.to_bits().to_le_bytes()));
        bytes.fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
    }

    #[test]
    fn plain_scenes_are_unchanged_by_the_textured_path() {
        // Digest of scenes 0..4 of seed 1 as rendered before textures existed (the
        // shipped models were trained on them).
        let d = (0..4).fold(0u64, |acc, i| acc.rotate_left(7) ^ digest(&scene(1, i, 256)));
        assert_eq!(d, PLAIN_DIGEST, "plain scenes changed: {d:#x}");
        // No textures: the textured path is the plain one.
        assert_eq!(textured_scene(1, 2, 256, &Textures::default()).pixels, scene(1, 2, 256).pixels);
    }

    #[test]
    fn screened_patches_hold_no_lsd_segment() {
        let t = Textures::from_photos(&photos(), 3, 9);
        assert!(!t.is_empty(), "no patch kept of {}", t.tried);
        for p in &t.patches {
            assert_eq!((p.width(), p.height()), (PATCH, PATCH));
            assert!(lsd_free(p));
        }
        // A patch with a straight step is refused.
        let step = GrayImage::from_fn(PATCH, PATCH, |x, _| image::Luma([if x < 40 { 40 } else { 200 }]));
        assert!(!lsd_free(&step));
        assert!(Textures::from_photos(&[step], 3, 9).is_empty());
    }

    #[test]
    fn textured_scenes_are_deterministic_and_their_labels_lie_on_edges() {
        let t = Textures::from_photos(&photos(), 3, 9);
        let a = textured_scene(4, 1, 256, &t);
        assert_eq!(a.pixels, textured_scene(4, 1, 256, &t).pixels);
        assert_eq!(a.lines, textured_scene(4, 1, 256, &t).lines);
        assert!(a.pixels != scene(4, 1, 256).pixels);
        // Along each label, the image gradient across it is strong at most points.
        let (mut on, mut all) = (0usize, 0usize);
        for i in 0..8 {
            let sc = textured_scene(5, i, 256, &t);
            let px = |x: f32, y: f32| {
                sc.pixels[(y.clamp(0.0, 255.0) as usize) * 256 + x.clamp(0.0, 255.0) as usize] as f32
            };
            for l in &sc.lines {
                let len = (l[2] - l[0]).hypot(l[3] - l[1]);
                let (nx, ny) = (-(l[3] - l[1]) / len, (l[2] - l[0]) / len);
                for k in 1..8 {
                    let f = k as f32 / 8.0;
                    let (x, y) = (l[0] + f * (l[2] - l[0]), l[1] + f * (l[3] - l[1]));
                    all += 1;
                    if (px(x + 2.5 * nx, y + 2.5 * ny) - px(x - 2.5 * nx, y - 2.5 * ny)).abs() > 6.0 {
                        on += 1;
                    }
                }
            }
        }
        assert!(all > 200 && on * 10 >= all * 7, "{on} of {all} label points on an edge");
    }
}
