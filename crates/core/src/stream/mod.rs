//! Row-band (streamed) execution: every layer, the stride-2 layers and the head
//! included, is computed a band of rows at a time into rolling row buffers, and the
//! decoder consumes the head's rows as they come, so no whole intermediate tensor is
//! ever alive. The frame stays in the caller's buffer (read a row at a time, flipped
//! on the fly for TTA). It runs the same row kernels as the plain engine, so the
//! segments are bit-identical to a plain run.

mod plan;
mod schedule;

pub use plan::{StreamConfig, StreamPlan};

use crate::decode::{DecodeOptions, RowDecoder, Segment, TtaAccumulator, View, decode_any};
use crate::engine::{HeadMaps, load_row, loi_grids};
use crate::error::EngineError;
use crate::format::{LayerKind, MAX_LAYERS, Model};
use crate::kernels::{ContextRow, optimized, source_rows};
use crate::plan::Span;
use crate::verify::{GEOMETRY, POOL_START, Sampling, pool_int8, score, sort_best_first};
use plan::{Sink, decoded_rows};
use schedule::{FUSED_CHUNK, Schedule, Work};

/// A stage of a streamed run, reported to the observer after each piece of work.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// A band of rows of layer `i` was computed.
    Layer(usize),
    /// The head rows of a step were decoded (or accumulated, under TTA).
    Decode,
}

/// The arena cut into the plan's spans.
struct Parts<'x> {
    rings: Rings<'x>,
    ranks: &'x mut [i32],
    tta: &'x mut [u8],
    /// The verifier's spans when they are not inside the TTA accumulator.
    loi: &'x mut [u8],
    scratch: &'x mut [i16],
}

/// Cut `span` (at or after `*at`) off the front of `rest`.
fn split_off<'x>(rest: &mut &'x mut [u8], at: &mut usize, span: Span) -> &'x mut [u8] {
    let buf = core::mem::take(rest);
    let (_, buf) = buf.split_at_mut((span.offset - *at).min(buf.len()));
    let (piece, tail) = buf.split_at_mut(span.len.min(buf.len()));
    *rest = tail;
    *at = span.end();
    piece
}

/// Runs one model streamed in one arena.
pub struct StreamEngine<'m, 'a> {
    model: &'m Model<'m>,
    arena: &'a mut [u8],
    plan: StreamPlan,
}

impl<'m, 'a> StreamEngine<'m, 'a> {
    /// Set up a streamed run. Refuses an arena smaller than the plan (saying how many
    /// bytes are needed) or not 4-byte aligned.
    pub fn new(model: &'m Model<'m>, arena: &'a mut [u8], config: StreamConfig) -> Result<Self, EngineError> {
        let plan = StreamPlan::new(model, config);
        let need = plan.arena_bytes();
        if arena.len() < need {
            return Err(EngineError::ArenaTooSmall { need, have: arena.len() });
        }
        if !(arena.as_ptr() as usize).is_multiple_of(4) {
            return Err(EngineError::ArenaMisaligned);
        }
        Ok(StreamEngine { model, arena, plan })
    }

    /// The plan in use.
    pub fn plan(&self) -> &StreamPlan {
        &self.plan
    }

    /// Detect segments in a grayscale frame of `input_h · input_w` pixels; returns the
    /// count written to `out`, best first. `linker` is the v1 decoder's scratch
    /// (`2 · cells` elements; may be empty for v6/v2).
    pub fn detect(
        &mut self,
        pixels: &[u8],
        opts: &DecodeOptions,
        linker: &mut [u16],
        out: &mut [Segment],
    ) -> Result<usize, EngineError> {
        self.detect_observed(pixels, opts, linker, out, |_| {})
    }

    /// [`StreamEngine::detect`], calling `observe` after each piece of work (for
    /// per-stage instruction counts on the target).
    pub fn detect_observed(
        &mut self,
        pixels: &[u8],
        opts: &DecodeOptions,
        linker: &mut [u16],
        out: &mut [Segment],
        mut observe: impl FnMut(Stage),
    ) -> Result<usize, EngineError> {
        let (h, w) = self.model.input_size();
        if pixels.len() != h * w {
            return Err(EngineError::InputSize { expected: h * w, found: pixels.len() });
        }
        let (model, plan) = (self.model, &self.plan);
        let mut parts = carve(self.arena, plan);
        let pass = Pass { model, plan, pixels };
        let n = decode_pass(pass, &mut parts, opts, linker, out, &mut observe)?;
        observe(Stage::Decode);
        if !(opts.verify && plan.config().verify) {
            return Ok(n);
        }
        let k = verify_pass(pass, &mut parts, out, n, &mut observe);
        observe(Stage::Decode);
        Ok(k)
    }
}

/// The first pass: the network over the frame (four views under TTA) with the plan's
/// sink consuming the head rows: decoded as they come, kept whole (v1), or accumulated
/// over the views. Returns the count of segments in `out`, best first.
fn decode_pass(
    pass: Pass<'_>,
    parts: &mut Parts<'_>,
    opts: &DecodeOptions,
    linker: &mut [u16],
    out: &mut [Segment],
    observe: &mut dyn FnMut(Stage),
) -> Result<usize, EngineError> {
    let Pass { model, plan, .. } = pass;
    let (n_layers, head) = (model.layer_count(), model.head());
    let probe = HeadMaps::of_head(model);
    let scratch = &mut *parts.scratch;
    Ok(match plan.sink {
        Sink::Rows => {
            let mut decoder = RowDecoder::new(&probe, opts, out, parts.ranks);
            let mut on_rows = |layer: usize, rows: (usize, usize), rings: &Rings<'_>| {
                if layer + 1 == n_layers {
                    decoder.rows(&ring_maps(rings, plan, &probe), decoded_rows(rows.1, head.out_h));
                }
            };
            run_view(pass, (&mut parts.rings, scratch), View::Original, &mut on_rows, observe);
            decoder.finish()
        }
        Sink::Whole => {
            run_view(pass, (&mut parts.rings, scratch), View::Original, &mut |_, _, _| {}, observe);
            decode_any(&ring_maps(&parts.rings, plan, &probe), opts, linker, out)
        }
        Sink::Tta => {
            let shape = (head.out_h, head.out_w, head.spec.out_c);
            let sums = bytemuck::try_cast_slice_mut(&mut *parts.tta).unwrap_or(&mut []);
            // The plan sized the accumulator; a mismatch is an error, not an empty result.
            let (need, have) = (TtaAccumulator::len_for(shape.0, shape.1, shape.2), sums.len());
            let Some(mut acc) = TtaAccumulator::with_shape(sums, shape, probe.quant, model.representation())
            else {
                return Err(EngineError::TtaBufferTooSmall { need, have });
            };
            for view in View::ALL {
                let mut on_rows = |layer: usize, rows: (usize, usize), rings: &Rings<'_>| {
                    if layer + 1 != n_layers {
                        return;
                    }
                    let maps = ring_maps(rings, plan, &probe);
                    let len = maps.width * maps.maps;
                    for y in rows.0..rows.1 {
                        let at = (y % maps.rows) * len;
                        if let Some(row) = maps.data.get(at..at + len) {
                            acc.add_row(view, y, row);
                        }
                    }
                };
                run_view(pass, (&mut parts.rings, &mut *scratch), view, &mut on_rows, observe);
                acc.end_view();
            }
            decode_any(&acc, opts, linker, out)
        }
    })
}

/// The verifier's second pass over the original view: the candidates `out[..n]` pool
/// the feature map's and the head's rows as they go by, then the MLP re-scores each.
/// Returns how many remain (at most the verifier's candidates), best first.
fn verify_pass(
    pass: Pass<'_>,
    parts: &mut Parts<'_>,
    out: &mut [Segment],
    n: usize,
    observe: &mut dyn FnMut(Stage),
) -> usize {
    let Pass { model, plan, .. } = pass;
    let n_layers = model.layer_count();
    let Some(v) = model.verifier() else { return n };
    let Some(src) = model.layer(v.source_layer) else { return n };
    let k = n.min(v.candidates).min(out.len());
    let (pooled, work) = loi_parts(parts.tta, parts.loi, plan);
    let per = v.features - GEOMETRY;
    pooled.fill(POOL_START);
    let sampling = Sampling::of(model, v);
    let scales = v.feature_scales(model);
    let cands = out.get(..k).unwrap_or_default();
    let mut on_rows = |layer: usize, rows: (usize, usize), rings: &Rings<'_>| {
        // Only the rows this piece of work added count: of the feature map (grid 0)
        // or of the head (grid 1).
        let ranges = match layer {
            l if l == v.source_layer => [rows.0..rows.1, 0..0],
            l if l + 1 == n_layers => [0..0, rows.0..rows.1],
            _ => return,
        };
        let (Some(feature), Some(head)) = (rings.get(v.source_layer + 1), rings.get(n_layers)) else {
            return;
        };
        let bytes = (bytemuck::cast_slice(feature), bytemuck::cast_slice(head));
        let ring_rows = [plan.ring_rows(v.source_layer + 1), plan.ring_rows(n_layers)];
        let [feature, maps] = loi_grids(model, src, bytes, ring_rows);
        for (seg, p) in cands.iter().zip(pooled.chunks_exact_mut(per.max(1))) {
            pool_int8(sampling, seg, [&feature, &maps], [&ranges[0], &ranges[1]], &|j| scales.get(j), p);
        }
    };
    run_view(pass, (&mut parts.rings, &mut *parts.scratch), View::Original, &mut on_rows, observe);
    let top = out.get_mut(..k).unwrap_or_default();
    for (seg, p) in top.iter_mut().zip(pooled.chunks_exact(per.max(1))) {
        if let Some(w) = work.get_mut(..p.len()) {
            w.copy_from_slice(p);
        }
        seg.score *= score(model, v, seg, work, &mut *parts.scratch);
    }
    sort_best_first(top);
    k
}

/// The head rows in `rings`, shaped like `probe`.
fn ring_maps<'r>(rings: &'r Rings<'_>, plan: &StreamPlan, probe: &HeadMaps<'_>) -> HeadMaps<'r> {
    let n = plan.ring_count().saturating_sub(1);
    let data = rings.get(n).map_or(&[][..], |r| bytemuck::cast_slice(r));
    HeadMaps { data, rows: plan.ring_rows(n).max(1), ..*probe }
}

/// The rings of a run.
type Rings<'x> = [&'x mut [u8]; MAX_LAYERS + 1];

/// What a run reports after each piece of work: the layer, its new rows, the rings.
type OnRows<'f> = dyn FnMut(usize, (usize, usize), &Rings<'_>) + 'f;

/// The verifier's pooled features and MLP vectors: inside the TTA accumulator when the
/// plan put them there, else their own spans.
fn loi_parts<'x>(tta: &'x mut [u8], loi: &'x mut [u8], plan: &StreamPlan) -> (&'x mut [i8], &'x mut [i8]) {
    let (pooled, work) = (plan.pooled(), plan.work());
    let (region, base) =
        if pooled.offset >= plan.tta().offset && pooled.end() <= plan.tta().end() && plan.tta().len > 0 {
            (tta, plan.tta().offset)
        } else {
            (loi, pooled.offset)
        };
    let (a, b) = region.split_at_mut((work.offset - base).min(region.len()));
    let p = a.get_mut(pooled.offset - base..pooled.end() - base).unwrap_or(&mut []);
    let w = b.get_mut(..work.len).unwrap_or(&mut []);
    (bytemuck::cast_slice_mut(p), bytemuck::cast_slice_mut(w))
}

fn carve<'x>(arena: &'x mut [u8], plan: &StreamPlan) -> Parts<'x> {
    let (mut rest, mut at) = (arena, 0);
    let mut rings: Rings<'x> = Default::default();
    for (i, ring) in rings.iter_mut().enumerate().take(plan.ring_count()) {
        *ring = split_off(&mut rest, &mut at, plan.ring(i));
    }
    let ranks = split_off(&mut rest, &mut at, plan.ranks());
    let tta = split_off(&mut rest, &mut at, plan.tta());
    let (pooled, work) = (plan.pooled(), plan.work());
    let loi = if pooled.offset >= at && pooled.len > 0 {
        split_off(&mut rest, &mut at, Span { offset: pooled.offset, len: work.end() - pooled.offset })
    } else {
        &mut []
    };
    let scratch = split_off(&mut rest, &mut at, plan.scratch());
    Parts {
        rings,
        ranks: bytemuck::try_cast_slice_mut(ranks).unwrap_or(&mut []),
        tta,
        loi,
        scratch: bytemuck::try_cast_slice_mut(scratch).unwrap_or(&mut []),
    }
}

/// Row `r` of a ring of `rows` rows of `len` bytes.
fn slot(ring: &[u8], rows: usize, len: usize, r: usize) -> Option<&[u8]> {
    let at = (r % rows.max(1)) * len;
    ring.get(at..at + len)
}

/// What every pass of one frame shares: the model, the plan and the frame.
#[derive(Clone, Copy)]
struct Pass<'p> {
    model: &'p Model<'p>,
    plan: &'p StreamPlan,
    pixels: &'p [u8],
}

/// One view of the frame through the network, piece by piece; after each piece of
/// work `on_rows(layer, rows, rings)` sees the rings with that layer's new rows.
fn run_view(
    Pass { model, plan, pixels }: Pass<'_>,
    (rings, scratch): (&mut Rings<'_>, &mut [i16]),
    view: View,
    on_rows: &mut OnRows<'_>,
    observe: &mut dyn FnMut(Stage),
) {
    let (h, w) = model.input_size();
    let n = model.layer_count();
    for work in Schedule::new(model, plan.config().band_rows) {
        for y in work.frame.0..work.frame.1 {
            let at = (y % plan.ring_rows(0).max(1)) * w;
            if let Some(dst) = rings[0].get_mut(at..at + w) {
                load_row(pixels, (h, w), view, y, dst);
            }
        }
        let i = work.layer;
        let Some(layer) = model.layer(i) else { return };
        let rows_of = |ring: usize| plan.ring_rows(ring);
        if work.fused {
            let Some(producer) = model.layer(i - 1) else { return };
            let (lo, hi) = rings.split_at_mut(i);
            let (Some(input), Some((chunk, hi))) = (lo.get(work.input), hi.split_first_mut()) else { return };
            let Some(output) = hi.first_mut() else { return };
            let context = context_ring(work, &*lo, plan);
            let rows = (rows_of(work.input), rows_of(i + 1));
            fused_rows(model, (producer, layer), rows, (input, context), chunk, output, work.rows, scratch);
            observe(Stage::Layer(i - 1));
        } else {
            let (lo, hi) = rings.split_at_mut(i + 1);
            let (Some(input), Some(output)) = (lo.get(work.input), hi.first_mut()) else { return };
            let context = context_ring(work, &*lo, plan);
            let params = model.params(layer);
            let (in_rows, out_rows) = (rows_of(work.input), rows_of(i + 1));
            for r in work.rows.0..work.rows.1 {
                let out_len = layer.out_w * layer.spec.out_c;
                let Some((srcs, out)) = row_io(layer, r, (input, in_rows), (&mut *output, out_rows), out_len)
                else {
                    continue;
                };
                match layer.spec.kind {
                    LayerKind::Conv3x3 => optimized::conv2d_3x3_s8_row(layer, &params, srcs, 0, out, scratch),
                    LayerKind::Conv1x1 => {
                        let ctx = ContextRow { data: context_row(layer, context, r), x0: 0 };
                        optimized::conv2d_1x1_s8(layer, &params, srcs[1].unwrap_or(&[]), ctx, out, scratch)
                    }
                }
            }
        }
        observe(Stage::Layer(i));
        // What consumes the rows (decoder, TTA sums, verifier pooling) counts as decoding.
        on_rows(i, work.rows, rings);
        if i + 1 == n || plan.config().verify {
            observe(Stage::Decode);
        }
    }
}

/// The stored input rows one output row reads (`None`: padding), as the row kernels take them.
type InputRows<'i> = [Option<&'i [i8]>; 3];

/// For output row `r` of `reader`: the stored input rows it reads from the ring `input`
/// (of `in_rows` rows; `None` in the padding), and the slot of `out_len` bytes it writes
/// in the ring `output` (of `out_rows` rows).
fn row_io<'i, 'o>(
    reader: &crate::format::Layer,
    r: usize,
    (input, in_rows): (&'i [u8], usize),
    (output, out_rows): (&'o mut [u8], usize),
    out_len: usize,
) -> Option<(InputRows<'i>, &'o mut [i8])> {
    let in_len = reader.in_w * reader.spec.main_c();
    let srcs = source_rows(reader, r)
        .map(|s| s.and_then(|s| slot(input, in_rows, in_len, s)).map(bytemuck::cast_slice));
    let at = (r % out_rows.max(1)) * out_len;
    Some((srcs, bytemuck::cast_slice_mut(output.get_mut(at..at + out_len)?)))
}

/// The context ring a work's 1x1 reads, and the rows it holds (empty without one).
fn context_ring<'r>(work: Work, lo: &'r [&mut [u8]], plan: &StreamPlan) -> (&'r [u8], usize) {
    work.context.and_then(|(ring, _)| Some((&**lo.get(ring)?, plan.ring_rows(ring)))).unwrap_or((&[], 0))
}

/// The context row that output row `r` of `layer` reads from the ring `(ring, rows)`.
fn context_row<'c>(layer: &crate::format::Layer, (ring, rows): (&'c [u8], usize), r: usize) -> &'c [i8] {
    let Some(c) = layer.spec.context else { return &[] };
    slot(ring, rows, layer.context_row_bytes(), r >> c.shift()).map_or(&[], bytemuck::cast_slice)
}

/// Rows `rows` of a 3x3 and the 1x1 fused after it: per chunk of [`FUSED_CHUNK`]
/// pixels, the 3x3 writes `chunk` and the 1x1 turns it into its output pixels.
#[allow(clippy::too_many_arguments)]
fn fused_rows(
    model: &Model<'_>,
    (conv, reduce): (&crate::format::Layer, &crate::format::Layer),
    (in_rows, out_rows): (usize, usize),
    (input, context): (&[u8], (&[u8], usize)),
    chunk: &mut [u8],
    output: &mut [u8],
    rows: (usize, usize),
    scratch: &mut [i16],
) {
    let (pc, pr) = (model.params(conv), model.params(reduce));
    let chunk: &mut [i8] = bytemuck::cast_slice_mut(chunk);
    for r in rows.0..rows.1 {
        let out_len = reduce.out_w * reduce.spec.out_c;
        let Some((srcs, out)) = row_io(conv, r, (input, in_rows), (&mut *output, out_rows), out_len) else {
            continue;
        };
        let ctx = context_row(reduce, context, r);
        for x0 in (0..conv.out_w).step_by(FUSED_CHUNK) {
            let px = FUSED_CHUNK.min(conv.out_w - x0);
            let (Some(mid), Some(dst)) = (
                chunk.get_mut(..px * conv.spec.out_c),
                out.get_mut(x0 * reduce.spec.out_c..(x0 + px) * reduce.spec.out_c),
            ) else {
                continue;
            };
            optimized::conv2d_3x3_s8_row(conv, &pc, srcs, x0, mid, scratch);
            optimized::conv2d_1x1_s8(reduce, &pr, mid, ContextRow { data: ctx, x0 }, dst, scratch);
        }
    }
}
