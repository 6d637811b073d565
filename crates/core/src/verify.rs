//! The Line-of-Interest (LoI) verifier: re-scores the decoder's best candidates with
//! a small int8 MLP over features pooled along each candidate.
//!
//! For each candidate, `samples` points evenly spaced from one endpoint to the other
//! are sampled bilinearly from the feature map before the head (64², every channel)
//! and from the head maps (128²); each channel's samples are max-pooled into `bins`
//! consecutive groups. Four geometry values follow: length / grid width, cos 2θ,
//! sin 2θ and the center score. Every value is quantized symmetric int8 with its own
//! scale (folded into the MLP's first layer at export). Final score = sigmoid(MLP) ×
//! length prior × center score; the re-scored candidates are sorted best first.
//!
//! Pooling works on rows as they arrive: a sample is taken when the lower of its two
//! bilinear rows exists, so the streamed engine pools during a second pass without a
//! whole feature map, and the plain engine pools over whole maps with the same code.

use crate::decode::{Segment, sigmoid};
use crate::engine::raster_index;
use crate::format::{Layer, Model, Verifier};
use crate::kernels::optimized;
use core::ops::Range;

/// Geometry values appended to the pooled features.
pub const GEOMETRY: usize = 4;

/// An int8 grid of `height × width × channels` (or a ring of its last `ring_rows`
/// rows), dequantized as `scale[c] · (q − zp[c])`.
#[derive(Debug, Clone, Copy)]
pub struct Grid<'a> {
    /// The bytes, `[rows][width][channels]`.
    pub data: &'a [i8],
    /// Rows stored (a ring when fewer than `height`).
    pub ring_rows: usize,
    /// Height of the whole grid.
    pub height: usize,
    /// Width.
    pub width: usize,
    /// Channels.
    pub channels: usize,
    /// `(scale, zero point)` of every channel (`uniform`) or of the first eight.
    pub quant: [(f32, i32); 8],
    /// All channels share `quant[0]`.
    pub uniform: bool,
}

impl Grid<'_> {
    #[inline(always)]
    fn q(&self, y: usize, x: usize, c: usize) -> f32 {
        let i = raster_index(y % self.ring_rows.max(1), x, c, self.width, self.channels);
        self.data.get(i).copied().unwrap_or(0) as f32
    }
    fn quant(&self, c: usize) -> (f32, i32) {
        if self.uniform { self.quant[0] } else { self.quant.get(c).copied().unwrap_or((1.0, 0)) }
    }
}

/// How candidates are sampled: points per candidate, bins, and the head grid width
/// (the unit of segment coordinates).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sampling {
    /// Points per candidate.
    pub samples: usize,
    /// Max-pooling bins.
    pub bins: usize,
    /// Width of the head grid (128 for MiLSD).
    pub head_width: usize,
}

impl Sampling {
    /// The sampling of a model's verifier.
    pub fn of(model: &Model<'_>, v: &Verifier) -> Sampling {
        Sampling { samples: v.samples, bins: v.bins, head_width: model.head().out_w }
    }
}

/// Call `f(channel, bin, real)` for every sample of `seg` on `grid` whose lower
/// bilinear row lies in `rows`.
fn samples_on(
    s: Sampling,
    seg: &Segment,
    grid: &Grid<'_>,
    rows: &Range<usize>,
    mut f: impl FnMut(usize, usize, f32),
) {
    let (h, w) = (grid.height, grid.width);
    if h == 0 || w == 0 || s.samples < 2 || s.bins == 0 {
        return;
    }
    let per_bin = s.samples.div_ceil(s.bins);
    // Grid cells are `head_width / width` segment units wide; centres at +0.5.
    let unit = w as f32 / s.head_width as f32;
    // Rows are visited in bands: skip a candidate whose samples all lie elsewhere (the
    // lower bilinear row of any sample is within one row of its endpoints' rows).
    let row_of = |y: f32| (y * unit - 0.5).clamp(0.0, (h - 1) as f32) as usize;
    let (ra, rb) = (row_of(seg.y1), row_of(seg.y2));
    if ra.min(rb) > rows.end || ra.max(rb).wrapping_add(1) < rows.start {
        return;
    }
    for k in 0..s.samples {
        let t = k as f32 / (s.samples - 1) as f32;
        let u = ((seg.x1 + t * (seg.x2 - seg.x1)) * unit - 0.5).clamp(0.0, (w - 1) as f32);
        let v = ((seg.y1 + t * (seg.y2 - seg.y1)) * unit - 0.5).clamp(0.0, (h - 1) as f32);
        let (x0, y0) = (u as usize, v as usize);
        let (x1, y1) = (x0.wrapping_add(1).min(w - 1), y0.wrapping_add(1).min(h - 1));
        if !rows.contains(&y1) {
            continue;
        }
        let (fx, fy) = (u - x0 as f32, v - y0 as f32);
        for c in 0..grid.channels {
            let top = (1.0 - fx) * grid.q(y0, x0, c) + fx * grid.q(y0, x1, c);
            let bottom = (1.0 - fx) * grid.q(y1, x0, c) + fx * grid.q(y1, x1, c);
            let (scale, zp) = grid.quant(c);
            f(c, k / per_bin.max(1), scale * ((1.0 - fy) * top + fy * bottom - zp as f32));
        }
    }
}

/// Length / grid width, cos 2θ, sin 2θ and the center score of a segment.
pub fn geometry(seg: &Segment, head_width: usize) -> [f32; GEOMETRY] {
    let (dx, dy) = (seg.x2 - seg.x1, seg.y2 - seg.y1);
    let l2 = dx * dx + dy * dy;
    let (c, s) = if l2 > 0.0 { ((dx * dx - dy * dy) / l2, 2.0 * dx * dy / l2) } else { (0.0, 0.0) };
    [seg.length() / head_width as f32, c, s, seg.score]
}

/// Symmetric int8 of `real` at `scale` (round half away from zero, clamp ±127).
#[inline]
pub fn quantize(real: f32, scale: f32) -> i8 {
    libm::roundf(real / scale).clamp(-127.0, 127.0) as i8
}

/// Pool the samples of `seg` whose lower row is in `rows` into `pooled`
/// (`(channels of grid 0 + channels of grid 1) · bins` int8, start at −127): the
/// running max of each (channel, bin), quantized with `scale(j)` of feature `j`.
pub fn pool_int8(
    s: Sampling,
    seg: &Segment,
    grids: [&Grid<'_>; 2],
    rows: [&Range<usize>; 2],
    scale: &dyn Fn(usize) -> f32,
    pooled: &mut [i8],
) {
    let mut offset = 0usize;
    for (g, r) in grids.into_iter().zip(rows) {
        samples_on(s, seg, g, r, |c, bin, real| {
            let j = offset.wrapping_add(c).wrapping_mul(s.bins).wrapping_add(bin);
            if let Some(p) = pooled.get_mut(j) {
                *p = (*p).max(quantize(real, scale(j)));
            }
        });
        offset = offset.wrapping_add(g.channels);
    }
}

/// The real-valued features of `seg` on whole grids: pooled maxima then the
/// geometry (for calibrating the scales and training the MLP on the host).
pub fn features_f32(s: Sampling, seg: &Segment, grids: [&Grid<'_>; 2], out: &mut [f32]) {
    let pooled = grids[0].channels.wrapping_add(grids[1].channels).wrapping_mul(s.bins);
    out.fill(f32::NEG_INFINITY);
    let mut offset = 0usize;
    for g in grids {
        samples_on(s, seg, g, &(0..g.height), |c, bin, real| {
            if let Some(o) = out.get_mut(offset.wrapping_add(c).wrapping_mul(s.bins).wrapping_add(bin)) {
                *o = o.max(real);
            }
        });
        offset = offset.wrapping_add(g.channels);
    }
    for (o, v) in out.iter_mut().skip(pooled).zip(geometry(seg, s.head_width)) {
        *o = v;
    }
}

/// Candidates shorter than this share of the head grid's width are ranked down by
/// [`length_prior`]; longer ones keep their score.
pub const PRIOR_LENGTH: f32 = 1.0 / 8.0;

/// The length prior of the final score, `min(length / (PRIOR_LENGTH · width), 1)^¼`.
/// The MLP is trained to tell true candidates from false ones, not to rank them, and
/// its probability does not prefer whole lines to their short pieces. With this prior
/// the structural lines a user tracks (and York Urban's Manhattan labels) rank higher,
/// while a short line keeps most of its score; docs/data.md measures it.
pub fn length_prior(seg: &Segment, head_width: usize) -> f32 {
    let share = seg.length() / (PRIOR_LENGTH * head_width as f32);
    libm::sqrtf(libm::sqrtf(share.min(1.0)))
}

/// The verifier's factor of one candidate's score: its verification probability times
/// the [`length_prior`]. `work` (≥ [`Verifier::work_bytes`]) starts with its pooled
/// int8 features; the geometry is appended and the MLP run with `scratch` (i16, ≥ the
/// widest layer input).
pub fn score(model: &Model<'_>, v: &Verifier, seg: &Segment, work: &mut [i8], scratch: &mut [i16]) -> f32 {
    let scales = v.feature_scales(model);
    let Some((input, mut hidden)) = work.split_at_mut_checked(v.features) else {
        return 0.0;
    };
    let Some(n_pooled) = v.features.checked_sub(GEOMETRY) else { return 0.0 };
    for (j, g) in geometry(seg, model.head().out_w).into_iter().enumerate() {
        if let Some(slot) = input.get_mut(n_pooled + j) {
            *slot = quantize(g, scales.get(n_pooled + j));
        }
    }
    let mut x: &[i8] = input;
    let mut last: Option<&Layer> = None;
    for layer in v.layers() {
        let n = layer.spec.out_c.min(hidden.len());
        let (out, rest) = core::mem::take(&mut hidden).split_at_mut(n);
        optimized::conv2d_1x1_s8(layer, &model.params(layer), x, Default::default(), out, scratch);
        x = out;
        hidden = rest;
        last = Some(layer);
    }
    let Some(layer) = last else { return 0.0 };
    let p = model.params(layer);
    let logit = p.out_scale(0) * (x.first().copied().unwrap_or(-128) as i32 - p.out_zp(0)) as f32;
    sigmoid(logit) * length_prior(seg, model.head().out_w)
}

/// Pooled features of one candidate start at the most negative int8.
pub const POOL_START: i8 = -127;

/// Sort segments by score, best first, keeping the order of equal scores.
pub fn sort_best_first(segs: &mut [Segment]) {
    // Insertion sort: stable, allocation-free, a few hundred entries.
    for i in 1..segs.len() {
        let mut j = i;
        while j > 0 && segs[j - 1].score < segs[j].score {
            segs.swap(j - 1, j);
            j -= 1;
        }
    }
}
