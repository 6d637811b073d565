//! The training mix: real labelled images (random crops covering half to all of each
//! side, resized to 256²) and synthetic scenes, each flipped at random horizontally and
//! vertically. Every batch is drawn from a generator seeded by `(seed, step)`, so a run
//! resumed at any step sees exactly the batches of an uninterrupted one.

use crate::model::NetConfig;
use burn::tensor::{Device, Tensor, TensorData};
use image::GrayImage;
use milsd_core::decode::link::PIECE_LEN;
use milsd_data::augment::{flip_frame_h, flip_frame_v, flip_lines_h, flip_lines_v, random_crop};
use milsd_data::labels::{Sample, Skipped, to_grid};
use milsd_data::preprocess::{GRID, INPUT_SIZE, load_image, to_frame, to_gray};
use milsd_data::synth::textures::Textures;
use milsd_data::targets::{encode, pieces};
use milsd_data::{Line, synth};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// A decoded real image and its labels in pixels.
pub struct RealImage {
    /// Grayscale image.
    pub gray: GrayImage,
    /// Segments in pixels.
    pub lines: Vec<Line>,
}

/// A ready frame and its labels on the grid.
#[derive(Clone)]
pub struct Frame {
    /// 256² pixels.
    pub pixels: Vec<u8>,
    /// Segments on the 128 grid.
    pub lines: Vec<Line>,
}

/// Everything a run samples from.
pub struct TrainSet {
    /// Real images with human labels.
    pub real: Vec<RealImage>,
    /// Photos with pseudo-labels (`milsd pseudo-label`), drawn apart from `real`.
    pub pseudo: Vec<RealImage>,
    /// Synthetic scenes (rendered once).
    pub synth: Vec<Frame>,
    /// Probability that a sample is real (when real images exist).
    pub real_fraction: f64,
    /// Probability that a real sample is a pseudo-labelled photo (when both kinds exist).
    pub pseudo_fraction: f64,
}

/// Decode samples; unreadable images are reported (path and reason) and skipped.
pub fn load_real(samples: &[Sample], skipped: &mut Vec<Skipped>) -> Vec<RealImage> {
    samples
        .iter()
        .filter_map(|s| match load_image(&s.image) {
            Ok(img) => {
                let gray = to_gray(&img);
                // Labels were given for the declared size; rescale if the file differs.
                let (fx, fy) = (gray.width() as f32 / s.width as f32, gray.height() as f32 / s.height as f32);
                let lines = s.lines.iter().map(|l| [l[0] * fx, l[1] * fy, l[2] * fx, l[3] * fy]).collect();
                Some(RealImage { gray, lines })
            }
            Err(e) => {
                skipped.push(Skipped { path: s.image.display().to_string(), reason: e.to_string() });
                None
            }
        })
        .collect()
}

/// Render `count` synthetic scenes of `seed` (in parallel, deterministic).
pub fn render_synth(seed: u64, count: usize) -> Vec<Frame> {
    render(count, |i| synth::scene(seed, i, INPUT_SIZE as usize))
}

/// Render `count` textured scenes of `seed` (in parallel, deterministic for the seed
/// and the textures).
pub fn render_textured(seed: u64, count: usize, textures: &Textures) -> Vec<Frame> {
    render(count, |i| synth::textured_scene(seed, i, INPUT_SIZE as usize, textures))
}

/// Scenes `0..count` as frames, labels scaled to the grid.
fn render(count: usize, scene: impl Fn(u64) -> synth::Scene + Sync) -> Vec<Frame> {
    use rayon::prelude::*;
    let s = GRID / INPUT_SIZE as f32;
    (0..count as u64)
        .into_par_iter()
        .map(|i| {
            let sc = scene(i);
            Frame { pixels: sc.pixels, lines: sc.lines.iter().map(|l| l.map(|v| v * s)).collect() }
        })
        .collect()
}

/// A real image as a full frame (no crop): for evaluation and calibration.
pub fn real_frame(r: &RealImage) -> Frame {
    Frame { pixels: to_frame(&r.gray), lines: to_grid(&r.lines, r.gray.width(), r.gray.height()) }
}

/// A frame and its three flips (h, v, both), labels moved with the pixels.
pub fn flips(f: &Frame) -> [Frame; 4] {
    let side = INPUT_SIZE as usize;
    let h = |f: &Frame| {
        let mut g = f.clone();
        flip_frame_h(&mut g.pixels, side);
        flip_lines_h(&mut g.lines, GRID);
        g
    };
    let v = |f: &Frame| {
        let mut g = f.clone();
        flip_frame_v(&mut g.pixels, side);
        flip_lines_v(&mut g.lines, GRID);
        g
    };
    let fh = h(f);
    let fhv = v(&fh);
    [f.clone(), fh, v(f), fhv]
}

impl TrainSet {
    /// One augmented sample.
    pub fn sample(&self, rng: &mut StdRng) -> Frame {
        let any_real = !self.real.is_empty() || !self.pseudo.is_empty();
        let use_real = any_real && (self.synth.is_empty() || rng.random_bool(self.real_fraction));
        let mut f = if use_real {
            // Without pseudo-labelled photos no draw is made: older runs resume on the
            // same batches.
            let pool = if !self.pseudo.is_empty()
                && (self.real.is_empty() || rng.random_bool(self.pseudo_fraction))
            {
                &self.pseudo
            } else {
                &self.real
            };
            let r = &pool[rng.random_range(0..pool.len())];
            let (crop, lines) = random_crop(&r.gray, &r.lines, 0.5, rng);
            Frame { pixels: to_frame(&crop), lines: to_grid(&lines, crop.width(), crop.height()) }
        } else {
            self.synth[rng.random_range(0..self.synth.len())].clone()
        };
        let side = INPUT_SIZE as usize;
        if rng.random_bool(0.5) {
            flip_frame_h(&mut f.pixels, side);
            flip_lines_h(&mut f.lines, GRID);
        }
        if rng.random_bool(0.5) {
            flip_frame_v(&mut f.pixels, side);
            flip_lines_v(&mut f.lines, GRID);
        }
        f
    }

    /// The batch of training step `step`.
    pub fn batch(&self, seed: u64, step: u64, size: usize) -> Vec<Frame> {
        let mut rng = StdRng::seed_from_u64(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ step);
        (0..size).map(|_| self.sample(&mut rng)).collect()
    }
}

/// Input `[B, 1, 256, 256]` (pixel / 255) and targets `[B, maps, 128, 128]` of `net`'s
/// head (long lines cut into pieces when it is trained on them).
pub fn tensors(frames: &[Frame], net: &NetConfig, device: &Device) -> (Tensor<4>, Tensor<4>) {
    let b = frames.len();
    let side = INPUT_SIZE as usize;
    let grid = GRID as usize;
    let repr = net.repr.repr();
    let x: Vec<f32> = frames.iter().flat_map(|f| f.pixels.iter().map(|&p| p as f32 / 255.0)).collect();
    let lines = |f: &Frame| if net.pieces { pieces(&f.lines, PIECE_LEN) } else { f.lines.clone() };
    let t: Vec<f32> = frames.iter().flat_map(|f| encode(repr, &lines(f), grid).maps).collect();
    let x = Tensor::from_data(TensorData::new(x, [b, 1, side, side]), device);
    let t = Tensor::from_data(TensorData::new(t, [b, repr.maps(), grid, grid]), device);
    (x, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat image whose grey level names it (crops and flips keep it).
    fn flat(level: u8) -> RealImage {
        RealImage { gray: GrayImage::from_pixel(64, 64, image::Luma([level])), lines: vec![] }
    }

    fn share_of_pseudo(set: &TrainSet) -> f64 {
        let frames = set.batch(1, 0, 2000);
        frames.iter().filter(|f| f.pixels[0] == 200).count() as f64 / frames.len() as f64
    }

    #[test]
    fn pseudo_labelled_photos_are_drawn_at_their_share() {
        let set = |pseudo_fraction| TrainSet {
            real: vec![flat(10)],
            pseudo: vec![flat(200)],
            synth: vec![],
            real_fraction: 1.0,
            pseudo_fraction,
        };
        assert_eq!(share_of_pseudo(&set(0.0)), 0.0);
        assert_eq!(share_of_pseudo(&set(1.0)), 1.0);
        let half = share_of_pseudo(&set(0.3));
        assert!((half - 0.3).abs() < 0.04, "{half}");
        // Pseudo-labelled photos alone are drawn whatever the share.
        let alone = TrainSet { real: vec![], ..set(0.0) };
        assert_eq!(share_of_pseudo(&alone), 1.0);
    }
}
