//! The planner of streamed runs: exact arena bytes for a band height, with or without
//! TTA, from the same [`Schedule`] the engine follows.

use super::schedule::{FUSED_CHUNK, Schedule, is_fused};
use crate::decode::TtaAccumulator;
use crate::format::{MAX_LAYERS, Model, Representation};
use crate::kernels::scratch_len;
use crate::plan::Span;
use crate::verify::GEOMETRY;

/// How a streamed run is executed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamConfig {
    /// Head rows computed per step (at least 1, at most the head's height). Larger bands
    /// hold more rows in every ring and change nothing in the result.
    pub band_rows: usize,
    /// Four-view test-time augmentation (needs a whole-grid accumulator).
    pub tta: bool,
    /// Segments the row decoder keeps. Its ranking keys live in the arena, one per peak it
    /// ranks: [`crate::decode::peaks`] for whether the model links pieces, as
    /// [`crate::DecodeOptions::for_model`] decodes it (linking a model not trained on
    /// pieces ranks only `top_k` peaks here).
    pub top_k: usize,
    /// Re-score candidates with the model's LoI verifier (when it has one): a second
    /// streamed pass over the original view pools their features.
    pub verify: bool,
}

impl Default for StreamConfig {
    fn default() -> Self {
        StreamConfig { band_rows: 1, tta: false, top_k: 300, verify: false }
    }
}

/// Where the head rows go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Sink {
    /// Decoded as they come (v6, v2).
    Rows,
    /// Added into the TTA accumulator, decoded after the fourth view.
    Tta,
    /// Kept whole and decoded at the end (the v1 linker needs the whole heatmap).
    Whole,
}

/// Spans of a streamed run: one ring of rows per buffer (the frame rows, each layer's
/// output), the decoder's ranking keys, the TTA accumulator and the kernel scratch.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamPlan {
    config: StreamConfig,
    rings: [Span; MAX_LAYERS + 1],
    ring_rows: [usize; MAX_LAYERS + 1],
    n_buffers: usize,
    ranks: Span,
    tta: Span,
    pooled: Span,
    work: Span,
    scratch: Span,
    pub(crate) sink: Sink,
}

impl StreamPlan {
    /// Plan a streamed run of `model`.
    pub fn new(model: &Model<'_>, config: StreamConfig) -> StreamPlan {
        let n = model.layer_count();
        let head = model.head();
        // Bands taller than the head and more segments than it has cells change nothing;
        // clamping keeps every size below small whatever a caller passes.
        let config = StreamConfig {
            band_rows: config.band_rows.clamp(1, head.out_h.max(1)),
            top_k: config.top_k.min(head.out_h * head.out_w),
            ..config
        };
        let sink = match (config.tta, model.representation()) {
            (true, _) => Sink::Tta,
            (false, Representation::Heatmap) => Sink::Whole,
            _ => Sink::Rows,
        };
        let verifier = model.verifier().filter(|_| config.verify);
        let mut ring_rows = [0usize; MAX_LAYERS + 1];
        let mut widen = |ring: usize, rows: usize| {
            if let Some(r) = ring_rows.get_mut(ring) {
                *r = (*r).max(rows);
            }
        };
        for work in Schedule::new(model, config.band_rows) {
            let i = work.layer;
            widen(work.input, work.window.1 - work.window.0);
            if let Some((ring, (first, written))) = work.context {
                widen(ring, written - first);
            }
            // The verifier's pass samples rows r and r − 1 of the feature map and the
            // head as each band arrives.
            if let Some(v) = verifier
                && (i == v.source_layer || i + 1 == n)
            {
                widen(i + 1, work.rows.1 - work.rows.0 + 1);
            }
            if i + 1 == n {
                let (r0, r1) = work.rows;
                let window = match sink {
                    Sink::Rows => r1 - decoded_rows(r0, head.out_h).saturating_sub(1),
                    Sink::Tta => r1 - r0,
                    Sink::Whole => head.out_h,
                };
                widen(n, window);
            }
        }
        let mut cursor = 0usize;
        let mut take = |len: usize| {
            let span = Span { offset: cursor.next_multiple_of(4), len };
            cursor = span.end();
            span
        };
        let (_, w) = model.input_size();
        let mut rings = [Span::default(); MAX_LAYERS + 1];
        rings[0] = take(ring_rows[0] * w);
        for ((i, layer), (ring, &rows)) in
            model.layers().enumerate().zip(rings.iter_mut().zip(&ring_rows).skip(1))
        {
            // The output of a 3x3 fused with the 1x1 after it is one chunk, not rows.
            let fused = is_fused(model, i + 1);
            let row = if fused { FUSED_CHUNK.min(layer.out_w) } else { rows * layer.out_w };
            *ring = take(row * layer.spec.out_c);
        }
        // One ranking key per peak the row decoder ranks (a third more than the segments
        // kept for a model that links pieces: `decode::peaks`).
        let peaks = crate::decode::peaks(config.top_k, model.links_pieces()).min(head.out_h * head.out_w);
        let ranks = take(if sink == Sink::Rows { 4 * peaks } else { 0 });
        let tta_len = TtaAccumulator::len_for(head.out_h, head.out_w, head.spec.out_c);
        let tta = take(if sink == Sink::Tta { 2 * tta_len } else { 0 });
        // The verifier's pooled features and vectors: inside the TTA accumulator when
        // they fit (it is dead once the four views are decoded), else after it.
        let (pooled_len, work_len) =
            verifier.map_or((0, 0), |v| (v.candidates * (v.features - GEOMETRY), v.work_bytes()));
        let (pooled, work) = if pooled_len + work_len + 4 <= tta.len {
            let pooled = Span { offset: tta.offset, len: pooled_len };
            (pooled, Span { offset: pooled.end().next_multiple_of(4), len: work_len })
        } else {
            (take(pooled_len), take(work_len))
        };
        let fc_scratch = verifier.and_then(|v| v.layers().map(scratch_len).max()).unwrap_or(0);
        let scratch = take(2 * model.layers().map(scratch_len).max().unwrap_or(0).max(fc_scratch));
        StreamPlan { config, rings, ring_rows, n_buffers: n + 1, ranks, tta, pooled, work, scratch, sink }
    }

    /// Total arena bytes.
    pub fn arena_bytes(&self) -> usize {
        self.scratch.end()
    }
    /// The configuration planned for (band at least 1).
    pub fn config(&self) -> StreamConfig {
        self.config
    }
    /// Ring of buffer `i`: 0 holds frame rows, `i` output rows of layer `i − 1`.
    pub fn ring(&self, i: usize) -> Span {
        self.rings.get(i).copied().unwrap_or_default()
    }
    /// Rows held by ring `i` (0 for the chunk between a 3x3 and its fused 1x1).
    pub fn ring_rows(&self, i: usize) -> usize {
        self.ring_rows.get(i).copied().unwrap_or(0)
    }
    /// Number of rings (layers + 1).
    pub fn ring_count(&self) -> usize {
        self.n_buffers
    }
    /// The row decoder's ranking keys (an i32 per peak ranked; empty under TTA and for v1).
    pub fn ranks(&self) -> Span {
        self.ranks
    }
    /// The TTA accumulator (i16; empty without TTA).
    pub fn tta(&self) -> Span {
        self.tta
    }
    /// The verifier's pooled features (`candidates × pooled` int8; empty without it).
    pub fn pooled(&self) -> Span {
        self.pooled
    }
    /// The verifier's MLP vectors.
    pub fn work(&self) -> Span {
        self.work
    }
    /// The kernels' scratch.
    pub fn scratch(&self) -> Span {
        self.scratch
    }
}

/// Head rows the row decoder has finished once `rows` of `height` exist: row `y` needs
/// row `y + 1`, except the last.
pub(crate) fn decoded_rows(rows: usize, height: usize) -> usize {
    if rows >= height { height } else { rows.saturating_sub(1) }
}
