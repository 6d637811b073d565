//! The training mix: real labelled images (random crops covering half to all of each
//! side, resized to 256²), synthetic scenes and photos with a teacher's maps
//! ([`crate::distill`]), each flipped at random horizontally and vertically. Every batch
//! is drawn from a generator seeded by `(seed, step)`, so a run resumed at any step sees
//! exactly the batches of an uninterrupted one.

use crate::distill::{SoftMaps, batch_pos_weight};
use crate::model::NetConfig;
use burn::tensor::{Device, Tensor, TensorData};
use image::GrayImage;
use milsd_core::decode::View;
use milsd_core::decode::link::PIECE_LEN;
use milsd_data::augment::{flip_frame_h, flip_frame_v, flip_lines_h, flip_lines_v, random_crop};
use milsd_data::labels::{Sample, Skipped, to_grid};
use milsd_data::preprocess::{GRID, INPUT_SIZE, load_image, to_frame_sized, to_gray};
use milsd_data::pseudo::lsd_lines;
use milsd_data::synth::textures::Textures;
use milsd_data::targets::{MASK_THRESHOLD, encode, ignore_doubtful, pieces};
use milsd_data::{Line, synth};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// A decoded real image and its labels in pixels.
#[derive(Clone)]
pub struct RealImage {
    /// Grayscale image.
    pub gray: GrayImage,
    /// Segments in pixels.
    pub lines: Vec<Line>,
}

/// A ready frame and its labels on the grid.
#[derive(Clone)]
pub struct Frame {
    /// The network's input, square (256² for the paper's network).
    pub pixels: Vec<u8>,
    /// Segments in the 128² space of the metric, whatever the frame's size.
    pub lines: Vec<Line>,
    /// Segments on the grid that may be lines the labels left out: no center loss near
    /// them ([`milsd_data::targets::ignore_doubtful`]). Empty for complete labels.
    pub doubtful: Vec<Line>,
    /// A teacher's maps on the frame, the targets instead of `lines` (a photo drawn for
    /// distillation).
    pub soft: Option<SoftMaps>,
}

impl Frame {
    /// Side of the (square) frame.
    pub fn side(&self) -> usize {
        (self.pixels.len() as f64).sqrt().round() as usize
    }
}

/// Everything a run samples from.
pub struct TrainSet {
    /// Real images with human labels.
    pub real: Vec<RealImage>,
    /// Photos with pseudo-labels (`milsd pseudo-label`), drawn apart from `real`.
    pub pseudo: Vec<RealImage>,
    /// Synthetic scenes (rendered once).
    pub synth: Vec<Frame>,
    /// Photos with a teacher's maps ([`crate::distill::teacher_frames`]).
    pub distill: Vec<Frame>,
    /// Probability that a sample is one of `distill` (when there are any).
    pub distill_fraction: f64,
    /// Probability that a sample is real (when real images exist).
    pub real_fraction: f64,
    /// Probability that a real sample is a pseudo-labelled photo (when both kinds exist).
    pub pseudo_fraction: f64,
    /// Treat the pseudo-labels as incomplete: what LSD finds in a pseudo-labelled
    /// sample's frame, one view, becomes its [`Frame::doubtful`] segments.
    pub ignore_doubtful: bool,
    /// Side of the frames the real samples are made at (the synthetic scenes must be
    /// rendered at it too): the network's input size.
    pub side: usize,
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

/// Render `count` synthetic scenes of `seed` (in parallel, deterministic), 256².
pub fn render_synth(seed: u64, count: usize) -> Vec<Frame> {
    render_synth_sized(seed, count, INPUT_SIZE as usize)
}

/// Render `count` synthetic scenes of `seed` at `side`².
pub fn render_synth_sized(seed: u64, count: usize, side: usize) -> Vec<Frame> {
    render(count, side, |i| synth::scene(seed, i, side))
}

/// Render `count` textured scenes of `seed` (in parallel, deterministic for the seed
/// and the textures).
pub fn render_textured(seed: u64, count: usize, textures: &Textures) -> Vec<Frame> {
    render(count, INPUT_SIZE as usize, |i| synth::textured_scene(seed, i, INPUT_SIZE as usize, textures))
}

/// Scenes `0..count` of `side`² as frames, labels scaled to the 128² space.
fn render(count: usize, side: usize, scene: impl Fn(u64) -> synth::Scene + Sync) -> Vec<Frame> {
    use rayon::prelude::*;
    let s = GRID / side as f32;
    (0..count as u64)
        .into_par_iter()
        .map(|i| {
            let sc = scene(i);
            Frame {
                pixels: sc.pixels,
                lines: sc.lines.iter().map(|l| l.map(|v| v * s)).collect(),
                doubtful: Vec::new(),
                soft: None,
            }
        })
        .collect()
}

/// A real image as a full 256² frame (no crop): for evaluation and calibration.
pub fn real_frame(r: &RealImage) -> Frame {
    real_frame_sized(r, INPUT_SIZE as usize)
}

/// A real image as a full `side`² frame (no crop).
pub fn real_frame_sized(r: &RealImage, side: usize) -> Frame {
    Frame {
        pixels: to_frame_sized(&r.gray, (side, side)),
        lines: to_grid(&r.lines, r.gray.width(), r.gray.height()),
        doubtful: Vec::new(),
        soft: None,
    }
}

/// A frame and its three flips (h, v, both), labels and maps moved with the pixels.
pub fn flips(f: &Frame) -> [Frame; 4] {
    View::ALL.map(|view| flip(f.clone(), view))
}

/// `f` mirrored as `view` mirrors the frame (left-right, then top-bottom): its pixels,
/// labels and maps.
pub fn flip(mut f: Frame, view: View) -> Frame {
    let side = f.side();
    if view.flips_x() {
        flip_frame_h(&mut f.pixels, side);
        flip_lines_h(&mut f.lines, GRID);
        flip_lines_h(&mut f.doubtful, GRID);
    }
    if view.flips_y() {
        flip_frame_v(&mut f.pixels, side);
        flip_lines_v(&mut f.lines, GRID);
        flip_lines_v(&mut f.doubtful, GRID);
    }
    if let Some(s) = &mut f.soft {
        *s = s.flipped(view);
    }
    f
}

impl TrainSet {
    /// One augmented sample.
    pub fn sample(&self, rng: &mut StdRng) -> Frame {
        // Without distillation photos no draw is made: older runs resume on the same
        // batches.
        let nothing_else = self.real.is_empty() && self.pseudo.is_empty() && self.synth.is_empty();
        if !self.distill.is_empty() && (nothing_else || rng.random_bool(self.distill_fraction)) {
            let f = &self.distill[rng.random_range(0..self.distill.len())];
            return flip_at_random(f.clone(), rng);
        }
        let any_real = !self.real.is_empty() || !self.pseudo.is_empty();
        let use_real = any_real && (self.synth.is_empty() || rng.random_bool(self.real_fraction));
        let f = if use_real {
            // Without pseudo-labelled photos no draw is made: older runs resume on the
            // same batches.
            let pseudo =
                !self.pseudo.is_empty() && (self.real.is_empty() || rng.random_bool(self.pseudo_fraction));
            let pool = if pseudo { &self.pseudo } else { &self.real };
            let r = &pool[rng.random_range(0..pool.len())];
            let (crop, lines) = random_crop(&r.gray, &r.lines, 0.5, rng);
            let pixels = to_frame_sized(&crop, (self.side, self.side));
            let doubtful = if pseudo && self.ignore_doubtful {
                let (side, s) = (self.side, GRID / self.side as f32);
                lsd_lines(&pixels, side, side).iter().map(|l| l.map(|v| v * s)).collect()
            } else {
                Vec::new()
            };
            Frame { pixels, lines: to_grid(&lines, crop.width(), crop.height()), doubtful, soft: None }
        } else {
            self.synth[rng.random_range(0..self.synth.len())].clone()
        };
        flip_at_random(f, rng)
    }

    /// The batch of training step `step`.
    pub fn batch(&self, seed: u64, step: u64, size: usize) -> Vec<Frame> {
        let mut rng = StdRng::seed_from_u64(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ step);
        (0..size).map(|_| self.sample(&mut rng)).collect()
    }
}

/// `f` flipped at random: left-right with probability ½, then top-bottom (the draws in
/// that order, as runs before distillation made them).
fn flip_at_random(f: Frame, rng: &mut StdRng) -> Frame {
    let (h, v) = (rng.random_bool(0.5), rng.random_bool(0.5));
    let view = match (h, v) {
        (false, false) => View::Original,
        (true, false) => View::FlipH,
        (false, true) => View::FlipV,
        (true, true) => View::FlipHV,
    };
    flip(f, view)
}

/// Input `[B, 1, S, S]` (pixel / 255, `S` = `net.input`) and targets `[B, maps, S/2, S/2]`
/// of `net`'s head (long lines cut into pieces when it is trained on them).
pub fn tensors(frames: &[Frame], net: &NetConfig, device: &Device) -> (Tensor<4>, Tensor<4>) {
    let b = frames.len();
    let side = net.input;
    let grid = side / 2;
    let repr = net.repr.repr();
    let x: Vec<f32> = frames.iter().flat_map(|f| f.pixels.iter().map(|&p| p as f32 / 255.0)).collect();
    // Labels live in the 128² space; the head's grid is half the input. Pieces are cut
    // in the head's own cells, which is what its receptive field spans at any size.
    let k = grid as f32 / GRID;
    let lines = |f: &Frame| {
        let l: Vec<Line> = f.lines.iter().map(|l| l.map(|v| v * k)).collect();
        if net.pieces { pieces(&l, PIECE_LEN) } else { l }
    };
    let plane = grid * grid;
    let mut t = vec![0f32; b * repr.maps() * plane];
    let per_frame = repr.maps() * plane;
    let mut labelled_pos = 0;
    for (f, out) in frames.iter().zip(t.chunks_exact_mut(per_frame)) {
        if f.soft.is_some() {
            continue;
        }
        let labels = lines(f);
        let mut e = encode(repr, &labels, grid);
        if !f.doubtful.is_empty() {
            let doubtful: Vec<Line> = f.doubtful.iter().map(|l| l.map(|v| v * k)).collect();
            ignore_doubtful(&mut e.maps[..plane], grid, &labels, &doubtful);
        }
        labelled_pos += e.maps[..plane].iter().filter(|&&y| y > MASK_THRESHOLD).count();
        out.copy_from_slice(&e.maps);
    }
    // The teacher's samples: their center targets depend on the batch's positive weight,
    // which depends on them.
    let soft: Vec<(usize, &SoftMaps)> =
        frames.iter().enumerate().filter_map(|(i, f)| f.soft.as_ref().map(|s| (i, s))).collect();
    if !soft.is_empty() {
        let p: Vec<Vec<f32>> = soft.iter().map(|(_, s)| s.probabilities()).collect();
        let pw = batch_pos_weight(labelled_pos, &p, b * plane);
        for ((i, s), p) in soft.iter().zip(&p) {
            s.write_targets(p, pw, &mut t[i * per_frame..(i + 1) * per_frame]);
        }
    }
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
            distill: vec![],
            distill_fraction: 0.0,
            real_fraction: 1.0,
            pseudo_fraction,
            ignore_doubtful: false,
            side: 256,
        };
        assert_eq!(share_of_pseudo(&set(0.0)), 0.0);
        assert_eq!(share_of_pseudo(&set(1.0)), 1.0);
        let half = share_of_pseudo(&set(0.3));
        assert!((half - 0.3).abs() < 0.04, "{half}");
        // Pseudo-labelled photos alone are drawn whatever the share.
        let alone = TrainSet { real: vec![], ..set(0.0) };
        assert_eq!(share_of_pseudo(&alone), 1.0);
    }

    /// A photo with one unlabelled vertical step edge: with `ignore_doubtful` its samples
    /// carry LSD's segments of the edge (vertical, moved with every flip and crop, on
    /// the grid), and no center target near them carries loss; without it, none.
    #[test]
    fn pseudo_samples_carry_what_lsd_finds_as_doubtful() {
        let photo = RealImage {
            gray: GrayImage::from_fn(96, 96, |x, _| image::Luma([if x < 48 { 40 } else { 200 }])),
            lines: vec![],
        };
        let set = |ignore_doubtful| TrainSet {
            real: vec![],
            pseudo: vec![RealImage { gray: photo.gray.clone(), lines: vec![] }],
            synth: vec![],
            distill: vec![],
            distill_fraction: 0.0,
            real_fraction: 1.0,
            pseudo_fraction: 1.0,
            ignore_doubtful,
            side: 256,
        };
        let frames = set(true).batch(3, 0, 8);
        let mut with_edge = 0;
        for f in &frames {
            // Where the frame's first row crosses mid-grey (a crop may miss the edge).
            let cross = |x: &usize| (f.pixels[x - 1] < 120) != (f.pixels[*x] < 120);
            let Some(step) = (1..INPUT_SIZE as usize).find(cross) else {
                assert!(f.doubtful.is_empty());
                continue;
            };
            with_edge += 1;
            assert!(!f.doubtful.is_empty());
            for l in &f.doubtful {
                assert!((l[0] - l[2]).abs() < 1.0 && (l[1] - l[3]).abs() > 32.0, "{l:?}");
                assert!((l[0] * 2.0 - step as f32).abs() < 3.0, "{l:?} vs the step at {step}");
            }
        }
        assert!(with_edge >= 4, "{with_edge} of 8 crops hold the edge");
        let net = NetConfig::paper(1, crate::model::ReprName::V6);
        let (_, t) = tensors(&frames, &net, &Device::flex());
        let t = t.into_data().try_to_vec::<f32>().unwrap();
        assert!(t.contains(&milsd_data::targets::IGNORE));
        assert!(set(false).batch(3, 0, 8).iter().all(|f| f.doubtful.is_empty()));
    }
}
