//! Distillation: a teacher model's head maps on photographs as a student's targets, so
//! that a small network learns from photos that carry no labels what a larger one sees
//! in them.
//!
//! The teacher is an int8 `.milsd` model run by the engine, one view or with four-view
//! flip TTA. Its maps are kept as the TTA accumulator keeps them: per cell and map the
//! sum over the views of `q − zp`, in `i16`. A photo then costs its frame and two bytes
//! a map cell, and flipping a sample flips its maps exactly. Targets: the geometry maps
//! as they are; the center map's probability corrected for the loss's positive weight
//! ([`soft_center`]), so that a student equal to the teacher is at the loss's minimum.

use crate::TrainError;
use crate::data::Frame;
use crate::loss::pos_weight;
use crate::model::NetConfig;
use indicatif::{ProgressBar, ProgressStyle};
use milsd_core::decode::{MapSource, TtaAccumulator, View, sigmoid};
use milsd_core::engine::{Engine, HeadMaps};
use milsd_core::format::layout::CRC_LEN;
use milsd_core::format::{Model, Representation, crc32};
use milsd_core::plan::Plan;
use milsd_data::labels::Skipped;
use milsd_data::preprocess::{load_image, to_frame_sized, to_gray};
use milsd_data::targets::MASK_THRESHOLD;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub mod cache;

/// A run's distillation: where its photos and teacher are, and how often it draws them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Distill {
    /// The teacher, an int8 `.milsd` model of the student's representation, input size
    /// and piece targets.
    pub teacher: PathBuf,
    /// The CRC-32 of the teacher's file when the run started: a resumed run refuses a
    /// teacher that changed.
    pub teacher_crc: u32,
    /// The teacher runs with four-view flip TTA.
    pub tta: bool,
    /// Photos (files or directories).
    pub photos: Vec<PathBuf>,
    /// Photos whose name contains one of these are left out (the held-out scenes of a
    /// pseudo-labelled set).
    pub heldout: Vec<String>,
    /// Probability that a training sample is one of the photos.
    pub fraction: f64,
}

/// The CRC-32 of a teacher's bytes but its last `CRC_LEN`: for a model file, the CRC it
/// records (a CRC over a whole file that ends in its own CRC is the same for every file).
pub fn teacher_crc(bytes: &[u8]) -> u32 {
    crc32(&bytes[..bytes.len().saturating_sub(CRC_LEN)])
}

/// A teacher's maps on one frame: per cell `(y, x)` and map `m` (`[y][x][m]`) the sum of
/// `q − zp` over its views; map `m`'s real value is that times `scale[m]`.
#[derive(Debug, Clone, PartialEq)]
pub struct SoftMaps {
    sums: Vec<i16>,
    side: usize,
    maps: usize,
    scale: [f32; 8],
    representation: Representation,
}

impl SoftMaps {
    /// Side of the (square) grid.
    pub fn side(&self) -> usize {
        self.side
    }

    /// Map `m`'s real value at `cell` (`y · side + x`): the mean over the teacher's views.
    pub fn real(&self, cell: usize, m: usize) -> f32 {
        let v = self.sums.get(cell * self.maps + m).copied().unwrap_or(0);
        self.scale.get(m).copied().unwrap_or(0.0) * v as f32
    }

    /// The maps of the frame flipped by `view`, from these: each cell reads its mirror
    /// cell, and a map whose meaning a flip changes (sin 2θ, v2's displacements) is
    /// moved and negated as the TTA accumulator does it; a moved map keeps its scale.
    pub fn flipped(&self, view: View) -> SoftMaps {
        let (n, c, repr) = (self.side, self.maps, self.representation);
        let mut scale = self.scale;
        for (m, s) in scale.iter_mut().enumerate().take(c) {
            *s = self.scale[view.map_source(repr, m)];
        }
        let mut sums = vec![0i16; self.sums.len()];
        for (cell, out) in sums.chunks_exact_mut(c.max(1)).enumerate() {
            let (sy, sx) = view.source(cell / n, cell % n, n, n);
            let src = &self.sums[(sy * n + sx) * c..][..c];
            for (m, o) in out.iter_mut().enumerate() {
                let v = src[view.map_source(repr, m)];
                *o = if view.negates(repr, m) { v.saturating_neg() } else { v };
            }
        }
        SoftMaps { sums, scale, ..*self }
    }

    /// The teacher's center probability of every cell.
    pub fn probabilities(&self) -> Vec<f32> {
        (0..self.side * self.side).map(|cell| sigmoid(self.real(cell, 0))).collect()
    }

    /// Write the targets `[maps][side²]` into `out`: the center from the teacher's
    /// probabilities `p` ([`SoftMaps::probabilities`]) for the loss's positive weight
    /// `pw`, then the geometry maps.
    pub fn write_targets(&self, p: &[f32], pw: f32, out: &mut [f32]) {
        let plane = self.side * self.side;
        for (m, out) in out.chunks_exact_mut(plane).take(self.maps).enumerate() {
            for (cell, o) in out.iter_mut().enumerate() {
                *o = if m == 0 { soft_center(p[cell], pw) } else { self.real(cell, m) };
            }
        }
    }
}

/// The center target whose minimum, in the loss's BCE with positive weight `pw`, is at
/// probability `p`. That BCE, `−pw·y·log σ − (1 − y)·log(1 − σ)`, is least at
/// `σ = pw·y / (pw·y + 1 − y)`; taking the teacher's `p` as the target itself would move
/// the student's probabilities up once more (a teacher trained by the same loss already
/// carries that weight), and lift the background where `pw` is large.
pub fn soft_center(p: f32, pw: f32) -> f32 {
    p / (pw * (1.0 - p) + p)
}

/// The loss's positive weight for a batch of `cells` center cells of which `fixed` (the
/// labelled samples' targets) exceed [`MASK_THRESHOLD`], plus the soft samples' cells
/// whose [`soft_center`] does at that weight: the weight the loss then computes from
/// the targets. A larger weight lowers the soft targets and their count, which raises
/// the weight: the rounds move one way, and stop when the count does.
pub fn batch_pos_weight(fixed: usize, soft: &[Vec<f32>], cells: usize) -> f32 {
    let count =
        |pw: f32| fixed + soft.iter().flatten().filter(|&&p| soft_center(p, pw) > MASK_THRESHOLD).count();
    let mut pos = count(1.0);
    let mut pw = pos_weight(pos as f32, cells as f32);
    // A bound on the rounds for safety only: they end after a handful.
    for _ in 0..100 {
        let now = count(pw);
        if now == pos {
            break;
        }
        pos = now;
        pw = pos_weight(pos as f32, cells as f32);
    }
    pw
}

/// The teacher: a parsed model and its buffers.
pub struct Teacher<'m> {
    model: Model<'m>,
    arena: Vec<u32>,
    tta: bool,
}

impl<'m> Teacher<'m> {
    /// The model in `bytes` as the teacher of `net`: refused unless it has `net`'s
    /// representation, input size and piece targets (the maps are the targets as they
    /// are).
    pub fn new(bytes: &'m [u8], net: &NetConfig, tta: bool) -> Result<Self, TrainError> {
        let model =
            Model::parse(bytes).map_err(|e| TrainError::Config(format!("the distillation teacher: {e}")))?;
        let mismatch = |what: &str, theirs: String, ours: String| {
            TrainError::Config(format!("the distillation teacher's {what}: {theirs}, the student's: {ours}"))
        };
        if model.representation() != net.repr.repr() {
            let name = |r: Representation| r.name().to_string();
            return Err(mismatch("representation", name(model.representation()), name(net.repr.repr())));
        }
        if model.input_size() != (net.input, net.input) {
            let (h, w) = model.input_size();
            return Err(mismatch("input", format!("{w}x{h}"), format!("{0}x{0}", net.input)));
        }
        let head = model.head();
        if (head.out_h, head.out_w) != (net.input / 2, net.input / 2) {
            let grid = |h: usize, w: usize| format!("{w}x{h}");
            return Err(mismatch("grid", grid(head.out_h, head.out_w), grid(net.input / 2, net.input / 2)));
        }
        if model.links_pieces() != net.pieces {
            let pieces = |p: bool| if p { "pieces" } else { "whole lines" }.to_string();
            return Err(mismatch("targets", pieces(model.links_pieces()), pieces(net.pieces)));
        }
        let arena = vec![0u32; Plan::plain(&model).arena_bytes().div_ceil(4)];
        Ok(Teacher { model, arena, tta })
    }

    /// The teacher's maps on a frame of its input size.
    pub fn maps(&mut self, frame: &[u8]) -> Result<SoftMaps, TrainError> {
        let like = HeadMaps::of_head(&self.model);
        let (side, maps) = (like.width, like.maps);
        let mut sums = vec![0i16; TtaAccumulator::len_for(side, side, maps)];
        let mut acc = TtaAccumulator::new(&mut sums, &like)
            .ok_or_else(|| TrainError::Config("the teacher's maps are not square".into()))?;
        let mut engine = Engine::new(&self.model, bytemuck::cast_slice_mut(&mut self.arena))
            .map_err(|e| TrainError::Config(format!("the distillation teacher: {e}")))?;
        let views: &[View] = if self.tta { &View::ALL } else { &[View::Original] };
        for &view in views {
            engine
                .load_frame_view(frame, view)
                .and_then(|_| engine.run().map(|m| acc.add(view, &m)))
                .map_err(|e| TrainError::Config(format!("the distillation teacher: {e}")))?;
        }
        let mut scale = [0f32; 8];
        for (m, s) in scale.iter_mut().enumerate().take(maps) {
            *s = acc.quant(m).0;
        }
        Ok(SoftMaps { sums, side, maps, scale, representation: like.representation })
    }
}

/// Each photo as a frame of `net`'s input size with the teacher's maps, in parallel (a
/// teacher per thread), with a progress bar; photos that cannot be read are reported
/// in `skipped`. With `cache` (a file in the run's directory), maps stored there for the
/// same teacher, TTA, input size and photos are read back instead, and maps computed
/// are stored there ([`cache`]; a cache that cannot be written is reported, not fatal).
/// Also returns whether the maps were read from the cache.
pub fn teacher_frames(
    teacher: &[u8],
    net: &NetConfig,
    tta: bool,
    photos: &[PathBuf],
    cache: Option<&Path>,
    skipped: &mut Vec<Skipped>,
) -> Result<(Vec<Frame>, bool), TrainError> {
    Teacher::new(teacher, net, tta)?;
    let key = cache.map(|_| cache::key(teacher, tta, net.input, photos));
    let store = |results: &[Result<Frame, Skipped>]| {
        if let (Some(c), Some(k)) = (cache, &key)
            && let Err(e) = cache::save(c, k, results)
        {
            eprintln!("{}: the teacher's maps not stored ({e}); a resume computes them again", c.display());
        }
    };
    let stored = cache.zip(key.as_deref()).and_then(|(c, k)| cache::load(c, k));
    let read = stored.is_some();
    let results = match stored {
        Some(mut results) => {
            if retry_skipped(&mut results, teacher, net, tta, photos) {
                store(&results);
            }
            results
        }
        None => {
            let results = compute_frames(teacher, net, tta, photos);
            store(&results);
            results
        }
    };
    let mut frames = Vec::with_capacity(results.len());
    for r in results {
        match r {
            Ok(f) => frames.push(f),
            Err(s) => skipped.push(s),
        }
    }
    Ok((frames, read))
}

/// The photos skipped when the maps were stored, tried again (what kept them out may be
/// gone); whether one of them loaded now.
fn retry_skipped(
    results: &mut [Result<Frame, Skipped>],
    teacher: &[u8],
    net: &NetConfig,
    tta: bool,
    photos: &[PathBuf],
) -> bool {
    let again: Vec<usize> = (0..results.len()).filter(|&i| results[i].is_err()).collect();
    if again.is_empty() {
        return false;
    }
    let paths: Vec<PathBuf> = again.iter().filter_map(|&i| photos.get(i).cloned()).collect();
    let mut loaded = false;
    for (i, r) in again.into_iter().zip(compute_frames(teacher, net, tta, &paths)) {
        loaded |= r.is_ok();
        results[i] = r;
    }
    loaded
}

/// The teacher's maps of each photo, or why it was skipped, in the photos' order.
fn compute_frames(
    teacher: &[u8],
    net: &NetConfig,
    tta: bool,
    photos: &[PathBuf],
) -> Vec<Result<Frame, Skipped>> {
    use rayon::prelude::*;
    let bar = ProgressBar::new(photos.len() as u64).with_message("teacher maps");
    if let Ok(style) = ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} photos, {eta} left") {
        bar.set_style(style);
    }
    let results: Vec<Result<Frame, Skipped>> = photos
        .par_iter()
        .map_init(
            || Teacher::new(teacher, net, tta),
            |t, path| {
                bar.inc(1);
                let skip = |reason: String| Skipped { path: path.display().to_string(), reason };
                let t = t.as_mut().map_err(|e| skip(e.to_string()))?;
                let gray = to_gray(&load_image(path).map_err(|e| skip(e.to_string()))?);
                let pixels = to_frame_sized(&gray, (net.input, net.input));
                let soft = t.maps(&pixels).map_err(|e| skip(e.to_string()))?;
                Ok(Frame { pixels, lines: Vec::new(), doubtful: Vec::new(), soft: Some(soft) })
            },
        )
        .collect();
    bar.finish_and_clear();
    results
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{TrainSet, render_synth, tensors};
    use crate::model::ReprName;
    use crate::ops::loss::{Maps, loss_and_grad};
    use burn::tensor::Device;
    use milsd_data::augment::{flip_frame_h, flip_frame_v};
    use milsd_export::network::Arch;

    pub(super) fn shipped() -> Vec<u8> {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/milsd-w1-v6.milsd");
        std::fs::read(path).expect("the shipped W=1 model")
    }

    /// A 256² frame of bright dashes, vertical, horizontal and diagonal: many lines for
    /// the teacher to see.
    pub(super) fn frame() -> Vec<u8> {
        let mut f = vec![60u8; 256 * 256];
        for y in 0..256 {
            for x in 0..256 {
                let vertical = x % 24 < 2 && (y / 40) % 2 == 0;
                let horizontal = y % 32 < 2 && (x / 48) % 2 == 1;
                if vertical || horizontal || (x + y) % 97 < 2 {
                    f[y * 256 + x] = 220;
                }
            }
        }
        f
    }

    #[test]
    fn the_soft_center_puts_the_bce_minimum_at_the_teachers_probability() {
        for pw in [1.0f32, 2.7, 50.0] {
            for p in [0.001f32, 0.05, 0.3, 0.5, 0.9, 0.999] {
                let y = soft_center(p, pw);
                assert!((0.0..=1.0).contains(&y));
                let at_minimum = pw * y / (pw * y + 1.0 - y);
                assert!((at_minimum - p).abs() < 1e-5, "pw {pw}, p {p}: minimum at {at_minimum}");
            }
        }
    }

    /// With TTA the teacher's maps are flip-equivariant (its four views are the flips'
    /// group), so the maps of a flipped frame are those of the frame, flipped: exactly.
    #[test]
    fn with_tta_the_maps_of_a_flipped_frame_are_the_flipped_maps() {
        let bytes = shipped();
        let net = NetConfig::paper(1, ReprName::V6);
        let mut t = Teacher::new(&bytes, &net, true).unwrap();
        let f = frame();
        let maps = t.maps(&f).unwrap();
        assert!(maps.probabilities().iter().any(|&p| p > 0.5), "the teacher sees the bars");
        for view in [View::FlipH, View::FlipV, View::FlipHV] {
            let mut g = f.clone();
            if view.flips_x() {
                flip_frame_h(&mut g, 256);
            }
            if view.flips_y() {
                flip_frame_v(&mut g, 256);
            }
            assert_eq!(t.maps(&g).unwrap(), maps.flipped(view), "{view:?}");
        }
        // One view is not equivariant, and the flips are not the identity.
        let mut one = Teacher::new(&bytes, &net, false).unwrap();
        let single = one.maps(&f).unwrap();
        assert_ne!(single, maps);
        assert_ne!(maps.flipped(View::FlipH), maps);
        assert_eq!(maps.flipped(View::FlipHV).flipped(View::FlipHV), maps);
    }

    /// v2 swaps its endpoints' maps under an x flip, each map in its own scale: flipped
    /// maps keep each moved map's scale, so they are the teacher's maps of the flipped
    /// frame up to the accumulator's rounding of the moved maps (a step of the scale in
    /// each of two views, on either side).
    #[test]
    fn v2_maps_flip_with_their_scales() {
        let net =
            milsd_export::FloatNetwork::milsd_random(1, Representation::CenterDisplacement, Arch::Paper, 3);
        let f = frame();
        let bytes =
            milsd_export::write_model(&milsd_export::quantize(&net, std::slice::from_ref(&f), "v2").unwrap())
                .unwrap();
        let mut t = Teacher::new(&bytes, &NetConfig::paper(1, ReprName::V2), true).unwrap();
        let maps = t.maps(&f).unwrap();
        let (x1, x2) = (maps.scale[1], maps.scale[3]);
        assert!((x1 / x2 - 1.0).abs() > 0.1, "the endpoints' scales differ: {x1} {x2}");
        let mut g = f.clone();
        flip_frame_h(&mut g, 256);
        let (direct, flipped) = (t.maps(&g).unwrap(), maps.flipped(View::FlipH));
        for m in 0..5 {
            let step = 2.0 * direct.scale[m].max(flipped.scale[m]) * 1.001;
            for cell in 0..128 * 128 {
                let (a, b) = (direct.real(cell, m), flipped.real(cell, m));
                assert!((a - b).abs() <= step, "map {m} cell {cell}: {a} against {b}");
            }
        }
    }

    /// A set of one photo with its teacher's maps (TTA) beside two synthetic scenes.
    fn photo_set(t: &mut Teacher<'_>, distill_fraction: f64) -> TrainSet {
        let pixels = frame();
        let soft = Some(t.maps(&pixels).unwrap());
        TrainSet {
            real: vec![],
            pseudo: vec![],
            synth: render_synth(1, 2),
            distill: vec![Frame { pixels, lines: vec![], doubtful: vec![], soft }],
            distill_fraction,
            real_fraction: 0.0,
            pseudo_fraction: 0.0,
            ignore_doubtful: false,
            side: 256,
        }
    }

    /// Drawn at its share and flipped at random, a photo carries the teacher's maps of
    /// its own (flipped) pixels.
    #[test]
    fn a_sampled_photo_carries_the_teachers_maps_of_its_own_pixels() {
        let bytes = shipped();
        let mut t = Teacher::new(&bytes, &NetConfig::paper(1, ReprName::V6), true).unwrap();
        let set = photo_set(&mut t, 0.5);
        let batch = set.batch(7, 0, 64);
        let drawn: Vec<&Frame> = batch.iter().filter(|f| f.soft.is_some()).collect();
        assert!((20..=44).contains(&drawn.len()), "{} of 64", drawn.len());
        let mut flips = std::collections::HashSet::new();
        for f in drawn {
            assert_eq!(f.soft.as_ref(), Some(&t.maps(&f.pixels).unwrap()));
            flips.insert(f.pixels.clone());
        }
        assert_eq!(flips.len(), 4, "all four flips drawn");
        let never = photo_set(&mut t, 0.0).batch(7, 0, 64);
        assert!(never.iter().all(|f| f.soft.is_none()));
    }

    /// In a batch of a photo and a labelled scene (as `tensors` makes it), a student whose
    /// maps on the photo equal the teacher's is at the loss's minimum there: the
    /// photo's gradient vanishes (its targets were made at the positive weight the loss
    /// computes for the whole batch), and is far from zero a logit away; the scene's
    /// targets are its labels'.
    #[test]
    fn a_student_equal_to_the_teacher_has_no_gradient_on_its_photo() {
        let bytes = shipped();
        let net = NetConfig::paper(1, ReprName::V6);
        let mut t = Teacher::new(&bytes, &net, true).unwrap();
        let set = photo_set(&mut t, 0.5);
        // A scene labelled as densely as York Urban's images are, so that the batch's
        // weight is well under the cap.
        let lines = (0..144).map(|k| {
            let (x, y) = ((k % 12) as f32 * 10.0 + 4.0, (k / 12) as f32 * 10.0 + 4.0);
            [x, y, x + 6.0, y + 3.0]
        });
        let scene = Frame { lines: lines.collect(), ..set.synth[0].clone() };
        let frames = [set.distill[0].clone(), scene];
        let (_, target) = tensors(&frames, &net, &Device::flex());
        let target = target.into_data().try_to_vec::<f32>().unwrap();
        let (maps, plane) = (4, 128 * 128);
        let labels = milsd_data::targets::encode(net.repr.repr(), &frames[1].lines, 128);
        assert_eq!(&target[maps * plane..], &labels.maps[..]);
        let soft = frames[0].soft.as_ref().unwrap();
        for m in 1..maps {
            assert!((0..plane).all(|c| target[m * plane + c] == soft.real(c, m)), "geometry map {m}");
        }
        // The batch's weight is under the cap, where a wrong count would show.
        let pos = target.chunks_exact(plane).step_by(maps).flatten().filter(|&&y| y > MASK_THRESHOLD).count();
        let pw = pos_weight(pos as f32, (2 * plane) as f32);
        assert!(pw < crate::loss::MAX_POS_WEIGHT / 2.0, "{pw}");
        // The student: the teacher's logits and geometry on the photo, zeros on the scene.
        let mut pred = vec![0f32; target.len()];
        for (c, p) in pred[..plane].iter_mut().enumerate() {
            *p = soft.real(c, 0);
        }
        pred[plane..maps * plane].copy_from_slice(&target[plane..maps * plane]);
        let s = Maps { batch: 2, maps, plane };
        let worst = |pred: &[f32]| {
            let (_, g) = loss_and_grad(&s, pred, &target);
            g[..maps * plane].iter().fold(0f32, |a, &b| a.max(b.abs()))
        };
        let at_teacher = worst(&pred);
        for v in &mut pred[..plane] {
            *v += 1.0;
        }
        let away = worst(&pred);
        assert!(at_teacher < away * 1e-3, "gradient {at_teacher} at the teacher, {away} a logit away");
    }

    /// The study names its models by a hash of their configs: a run without distillation
    /// writes none of it (its hash stays), and one with it reads back the same.
    #[test]
    fn a_config_without_distillation_serializes_as_before() {
        use crate::training::TrainConfig;
        let plain = serde_json::to_value(TrainConfig::default()).unwrap();
        assert!(plain.get("distill").is_none(), "{plain}");
        let distill = Distill {
            teacher: "w4.milsd".into(),
            teacher_crc: 7,
            tta: true,
            photos: vec!["photos".into()],
            heldout: vec!["Kitchen_".into()],
            fraction: 0.3,
        };
        let with = TrainConfig { distill: Some(distill), ..TrainConfig::default() };
        let text = serde_json::to_string(&with).unwrap();
        assert_eq!(serde_json::from_str::<TrainConfig>(&text).unwrap(), with);
    }

    #[test]
    fn a_teacher_unlike_the_student_is_refused() {
        let bytes = shipped();
        let refused = |net: NetConfig, what: &str| {
            let e = Teacher::new(&bytes, &net, false).err().expect("refused").to_string();
            assert!(e.contains(what), "{e}");
        };
        refused(
            NetConfig { pieces: true, ..NetConfig::paper(1, ReprName::V6) },
            "targets: whole lines, the student's: pieces",
        );
        refused(NetConfig::paper(1, ReprName::V2), "representation");
        refused(
            NetConfig { input: 128, ..NetConfig::paper(1, ReprName::V6) },
            "input: 256x256, the student's: 128x128",
        );
        let e = Teacher::new(&bytes[..100], &NetConfig::paper(1, ReprName::V6), false).err().unwrap();
        assert!(e.to_string().contains("the distillation teacher"), "{e}");
        // A head that reads its input without upsampling: maps at a quarter of the input.
        let mut net = milsd_export::FloatNetwork::milsd_random(1, Representation::FClip, Arch::Paper, 3);
        net.layers.last_mut().unwrap().spec.upsample = false;
        let quarter =
            milsd_export::write_model(&milsd_export::quantize(&net, &[frame()], "v6").unwrap()).unwrap();
        let e = Teacher::new(&quarter, &NetConfig::paper(1, ReprName::V6), false).err().expect("refused");
        assert!(e.to_string().contains("grid: 64x64, the student's: 128x128"), "{e}");
    }
}
