//! Decoding head maps into line segments, on any target, without allocation:
//! tie-safe 3x3 peak NMS on the integer maps, threshold and top-K, parabolic
//! sub-pixel refinement, the three representations, the TTA merge and an optional
//! segment-level NMS. Coordinates are in the continuous grid space `[0, W) × [0, H)`
//! of the head (128² for MiLSD): cell `(i, j)` covers `[j, j+1) × [i, i+1)`.
//!
//! All float math goes through `libm` so that the host and the MCU decode the same
//! maps into bit-identical segments.

mod displacement;
mod fclip;
mod heatmap;
pub mod link;
mod nms;
mod peaks;
mod rows;
mod tta;

pub use heatmap::decode_heatmap;
use nms::is_point;
pub use nms::suppress_duplicates;
pub use rows::RowDecoder;
pub use tta::{TtaAccumulator, View};

use crate::engine::HeadMaps;
use crate::format::Representation;

/// A line segment in grid coordinates with its score (a probability in `[0, 1]`).
/// `repr(C)`: the C interface hands the caller's buffer of the same five floats to
/// the decoder.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Segment {
    /// First endpoint x.
    pub x1: f32,
    /// First endpoint y.
    pub y1: f32,
    /// Second endpoint x.
    pub x2: f32,
    /// Second endpoint y.
    pub y2: f32,
    /// Confidence.
    pub score: f32,
}

impl Segment {
    /// Length, `√(Δx² + Δy²)` in `libm` (the same bits on host and MCU).
    pub fn length(&self) -> f32 {
        let (dx, dy) = (self.x2 - self.x1, self.y2 - self.y1);
        libm::sqrtf(dx * dx + dy * dy)
    }
}

/// The most segments a decoder is asked for: one per cell of the 128² head grid. Callers
/// (the CLI, the C interface) refuse larger counts; the planners clamp to the head's
/// cells, which bound the number of peaks.
pub const MAX_TOP_K: usize = 128 * 128;

/// Decoder settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecodeOptions {
    /// Minimum center probability of a peak (0.06 in the public MiLSD code).
    pub threshold: f32,
    /// Most segments returned. The output buffer bounds the peaks ranked for them
    /// ([`DecodeOptions::peaks`] gives its size for all of them).
    pub top_k: usize,
    /// Parabolic sub-pixel refinement of the peak position (v6).
    pub subpixel: bool,
    /// Segment NMS: drop a segment whose endpoints are both within this squared
    /// distance of a higher-scored one. `None` (off) for sAP evaluation.
    pub segment_nms: Option<f32>,
    /// Re-score the best candidates with the model's LoI verifier (when it has one).
    pub verify: bool,
    /// Link collinear pieces into whole lines (v6, v2; for models trained on piece
    /// targets, see [`link`]), before the segment NMS.
    pub link: bool,
}

impl DecodeOptions {
    /// The defaults for `model`: its pieces linked when it was trained on piece targets.
    pub fn for_model(model: &crate::format::Model<'_>) -> Self {
        DecodeOptions { link: model.links_pieces(), ..Default::default() }
    }

    /// The peaks ranked before linking, for at most `top_k` segments: [`peaks`].
    pub fn peaks(&self) -> usize {
        peaks(self.top_k, self.link)
    }
}

/// How many peaks the decoder ranks to return at most `top_k` segments: `top_k`, and a
/// third more when pieces are linked. Linking merges about a quarter of a list of pieces
/// into the lines they extend, so the extra peaks refill the list to about `top_k` lines
/// (docs/long-lines.md measures it). A caller's segment buffer of this many entries lets
/// the decoder rank them all; a shorter one ranks fewer.
pub fn peaks(top_k: usize, link: bool) -> usize {
    if link { top_k.saturating_add(top_k / 3).min(MAX_TOP_K).max(top_k) } else { top_k }
}

impl Default for DecodeOptions {
    fn default() -> Self {
        DecodeOptions {
            threshold: 0.06,
            top_k: 300,
            subpixel: true,
            segment_nms: None,
            verify: false,
            link: false,
        }
    }
}

/// Integer-valued head maps with per-map dequantization `real = scale · (v − zp)`.
/// Implemented by the engine's int8 maps and by the TTA accumulator, so one decoder
/// serves both.
pub trait MapSource {
    /// Grid height.
    fn height(&self) -> usize;
    /// Grid width.
    fn width(&self) -> usize;
    /// Number of maps.
    fn maps(&self) -> usize;
    /// What the maps mean.
    fn representation(&self) -> Representation;
    /// Stored integer value of map `m` at cell `(y, x)`.
    fn value(&self, y: usize, x: usize, m: usize) -> i32;
    /// `(scale, zero point)` of map `m`.
    fn quant(&self, m: usize) -> (f32, i32);
    /// Real value of map `m` at `(y, x)` (wrapping: `HeadMaps`' public fields allow a
    /// zero point no parsed model has, and a debug build must not panic on it).
    #[inline(always)]
    fn real(&self, y: usize, x: usize, m: usize) -> f32 {
        let (s, zp) = self.quant(m);
        s * self.value(y, x, m).wrapping_sub(zp) as f32
    }
}

impl MapSource for HeadMaps<'_> {
    fn height(&self) -> usize {
        self.height
    }
    fn width(&self) -> usize {
        self.width
    }
    fn maps(&self) -> usize {
        self.maps
    }
    fn representation(&self) -> Representation {
        self.representation
    }
    #[inline(always)]
    fn value(&self, y: usize, x: usize, m: usize) -> i32 {
        self.q(y, x, m) as i32
    }
    fn quant(&self, m: usize) -> (f32, i32) {
        self.quant.get(m).copied().unwrap_or((1.0, 0))
    }
}

/// Logistic sigmoid through `libm`.
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + libm::expf(-x))
}

/// Decode v6 (F-Clip) or v2 (center + displacement) maps into `out`; returns how many
/// segments were written, best first (ties in raster order of their peaks). v1
/// heatmaps need a scratch buffer: use [`decode_heatmap`]; here they yield 0.
pub fn decode<M: MapSource>(maps: &M, opts: &DecodeOptions, out: &mut [Segment]) -> usize {
    let repr = maps.representation();
    if repr == Representation::Heatmap || maps.maps() < repr.maps() {
        return 0;
    }
    let cap = out.len().min(opts.peaks());
    let Some(out) = out.get_mut(..cap) else { return 0 };
    let n = peaks::top_peaks(maps, opts.threshold, out, |p| !is_point(&peak_segment(maps, p, opts)));
    for seg in out.iter_mut().take(n) {
        *seg = peak_segment(maps, peaks::Peak::unpack(seg), opts);
    }
    finish(out, n, opts)
}

/// The segment of one center peak (v6 or v2 geometry at the peak cell).
fn peak_segment<M: MapSource>(maps: &M, peak: peaks::Peak, opts: &DecodeOptions) -> Segment {
    match maps.representation() {
        Representation::FClip => fclip::segment(maps, peak, opts.subpixel),
        _ => displacement::segment(maps, peak),
    }
}

/// Over the `n` best segments: the optional piece linking and segment NMS, then at most
/// `top_k` of them; returns the count kept.
fn finish(out: &mut [Segment], n: usize, opts: &DecodeOptions) -> usize {
    let n = match out.get_mut(..n) {
        Some(lines) if opts.link => link::link_pieces(lines),
        _ => n,
    };
    let n = match (opts.segment_nms, out.get_mut(..n)) {
        (Some(d2), Some(kept)) => suppress_duplicates(kept, d2),
        _ => n,
    };
    n.min(opts.top_k)
}

/// Decode maps of any representation: [`decode`] for v6/v2, [`decode_heatmap`] for v1
/// (`linker`: its scratch, `2 · cells` elements; may be empty for v2/v6). Returns the
/// count written to `out`, best first.
pub fn decode_any<M: MapSource>(
    maps: &M,
    opts: &DecodeOptions,
    linker: &mut [u16],
    out: &mut [Segment],
) -> usize {
    if maps.representation() == Representation::Heatmap {
        decode_heatmap(maps, opts, linker, out)
    } else {
        decode(maps, opts, out)
    }
}

#[cfg(test)]
mod tests;
