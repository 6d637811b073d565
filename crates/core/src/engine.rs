//! The inference engine: runs a validated model over a caller-provided arena.
//! It allocates nothing; all buffers are the spans of the [`Plan`].

use crate::decode::{Segment, View};
use crate::error::EngineError;
use crate::format::{Layer, Model, Representation};
use crate::kernels::{KernelSet, run_layer};
use crate::plan::Plan;
use crate::plan::Span;
use crate::verify::{GEOMETRY, Grid, POOL_START, Sampling, pool_int8, score, sort_best_first};

/// A statically allocatable, 16-byte aligned arena: `static mut` or a stack value.
#[repr(C, align(16))]
pub struct Arena<const N: usize>(pub [u8; N]);

impl<const N: usize> Arena<N> {
    /// A zeroed arena.
    pub const fn new() -> Self {
        Arena([0; N])
    }
}

impl<const N: usize> Default for Arena<N> {
    fn default() -> Self {
        Self::new()
    }
}

/// The head's output maps after a run, borrowed from the arena: the whole grid, or
/// (streamed) a ring of its last `rows` rows.
#[derive(Debug, Clone, Copy)]
pub struct HeadMaps<'a> {
    /// `[rows, width, maps]` int8; row `y` of the grid is stored row `y % rows`.
    pub data: &'a [i8],
    /// Rows stored: `height` for whole maps.
    pub rows: usize,
    /// Grid height.
    pub height: usize,
    /// Grid width.
    pub width: usize,
    /// Maps per cell (4 for v6, 5 for v2, 1 for v1).
    pub maps: usize,
    /// Per-map `(scale, zero point)`.
    pub quant: [(f32, i32); 8],
    /// What the maps mean.
    pub representation: Representation,
}

impl HeadMaps<'static> {
    /// The shape and per-map quantization of `model`'s head, without data (one row): what
    /// the decoders are set up with, and how maps computed elsewhere are quantized.
    pub fn of_head(model: &Model<'_>) -> Self {
        let head = model.head();
        HeadMaps {
            data: &[],
            rows: 1,
            height: head.out_h,
            width: head.out_w,
            maps: head.spec.out_c,
            quant: head_quant(model),
            representation: model.representation(),
        }
    }
}

/// Index of channel `c` at `(y, x)` of a `[y][x][c]` raster `width` wide with `channels`
/// channels. Wrapping: the shapes of `HeadMaps` and of the verifier's grids are public
/// fields, and an index that overflows reads past the data (as missing) instead of
/// panicking a debug build; the release build wraps alike.
#[inline(always)]
pub(crate) fn raster_index(y: usize, x: usize, c: usize, width: usize, channels: usize) -> usize {
    y.wrapping_mul(width).wrapping_add(x).wrapping_mul(channels).wrapping_add(c)
}

impl HeadMaps<'_> {
    /// Map `m` at cell `(y, x)` as stored (int8).
    #[inline(always)]
    pub fn q(&self, y: usize, x: usize, m: usize) -> i8 {
        let y = if y < self.rows { y } else { y % self.rows.max(1) };
        self.data.get(raster_index(y, x, m, self.width, self.maps)).copied().unwrap_or(i8::MIN)
    }
    /// Map `m` at cell `(y, x)` dequantized.
    #[inline(always)]
    pub fn real(&self, y: usize, x: usize, m: usize) -> f32 {
        let (s, zp) = self.quant.get(m).copied().unwrap_or((0.0, 0));
        s * (self.q(y, x, m) as i32).wrapping_sub(zp) as f32
    }
}

/// Runs one model in one arena.
pub struct Engine<'m, 'a> {
    model: &'m Model<'m>,
    arena: &'a mut [u8],
    plan: Plan,
    kernels: KernelSet,
}

impl<'m, 'a> Engine<'m, 'a> {
    /// Set up the engine. Refuses an arena that is too small (saying how many bytes
    /// are needed) or not 4-byte aligned.
    pub fn new(model: &'m Model<'m>, arena: &'a mut [u8]) -> Result<Self, EngineError> {
        let plan = Plan::plain(model);
        let need = plan.arena_bytes();
        if arena.len() < need {
            return Err(EngineError::ArenaTooSmall { need, have: arena.len() });
        }
        if !(arena.as_ptr() as usize).is_multiple_of(4) {
            return Err(EngineError::ArenaMisaligned);
        }
        Ok(Engine { model, arena, plan, kernels: KernelSet::Optimized })
    }

    /// Choose the kernel implementation (reference kernels exist for verification).
    pub fn with_kernels(mut self, kernels: KernelSet) -> Self {
        self.kernels = kernels;
        self
    }

    /// The plan in use.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// Load a grayscale frame of `input_h · input_w` pixels: pixel `p` becomes `p − 128`.
    pub fn load_frame(&mut self, pixels: &[u8]) -> Result<(), EngineError> {
        self.load_frame_view(pixels, View::Original)
    }

    /// Load a flipped view of the frame (for TTA) without a second frame buffer.
    pub fn load_frame_view(&mut self, pixels: &[u8], view: View) -> Result<(), EngineError> {
        let span = self.plan.buffer(0);
        if pixels.len() != span.len {
            return Err(EngineError::InputSize { expected: span.len, found: pixels.len() });
        }
        let (h, w) = self.model.input_size();
        let dst = self.arena.get_mut(span.offset..span.end()).unwrap_or_default();
        for (y, row) in dst.chunks_exact_mut(w.max(1)).enumerate() {
            load_row(pixels, (h, w), view, y, row);
        }
        Ok(())
    }

    /// Run every layer on the loaded frame and return the head maps.
    pub fn run(&mut self) -> Result<HeadMaps<'_>, EngineError> {
        self.run_observed(|_| {})
    }

    /// [`Engine::run`], calling `after_layer(i)` when layer `i` is done (for per-layer
    /// instruction counts on the target).
    pub fn run_observed(&mut self, mut after_layer: impl FnMut(usize)) -> Result<HeadMaps<'_>, EngineError> {
        let scratch_span = self.plan.scratch();
        let (acts, rest) = self.arena.split_at_mut(self.plan.activation_bytes().min(self.arena.len()));
        let pad = scratch_span.offset.saturating_sub(self.plan.activation_bytes());
        let scratch: &mut [i16] = rest
            .get_mut(pad..pad + scratch_span.len)
            .and_then(|s| bytemuck::try_cast_slice_mut(s).ok())
            .unwrap_or(&mut []);
        for (i, layer) in self.model.layers().enumerate() {
            let out = self.plan.buffer(i + 1);
            let inp = self.plan.buffer(layer.spec.input_buffer(i));
            let ctx = layer.spec.context_buffer().map_or(Span::default(), |b| self.plan.buffer(b));
            let ([input, context], output) = reads_and_write(acts, [inp, ctx], out);
            let params = self.model.params(layer);
            run_layer(
                self.kernels,
                layer,
                &params,
                (bytemuck::cast_slice(input), bytemuck::cast_slice(context)),
                bytemuck::cast_slice_mut(output),
                scratch,
            )?;
            after_layer(i);
        }
        Ok(self.head_maps())
    }

    /// Re-score the best `n` segments of `out` (decoded from this engine's last run)
    /// with the model's LoI verifier, sampling that run's feature map and head maps;
    /// returns how many remain (at most the verifier's candidates), best first.
    /// Without a verifier, `n` is returned as is.
    pub fn verify(&mut self, out: &mut [Segment], n: usize) -> usize {
        let model = self.model;
        let Some(v) = model.verifier() else {
            return n;
        };
        let k = n.min(v.candidates).min(out.len());
        let plan = &self.plan;
        let nb = plan.buffer_count();
        let (Some(src), Some(work_span)) = (model.layer(v.source_layer), Some(plan.verifier())) else {
            return n;
        };
        let acts = plan.activation_bytes();
        // The vectors lie between the two surviving buffers; the scratch after them all.
        let (lo, rest) = self.arena.split_at_mut(work_span.offset.min(self.arena.len()));
        let (work, rest) = rest.split_at_mut(work_span.len.min(rest.len()));
        let (mid, tail) = rest.split_at_mut(acts.saturating_sub(work_span.end()).min(rest.len()));
        let view = |span: Span| -> &[i8] {
            let bytes = if span.end() <= work_span.offset {
                lo.get(span.offset..span.end())
            } else {
                mid.get(
                    span.offset.saturating_sub(work_span.end())..span.end().saturating_sub(work_span.end()),
                )
            };
            bytemuck::cast_slice(bytes.unwrap_or(&[]))
        };
        let sp = plan.scratch();
        let scratch: &mut [i16] = tail
            .get_mut(sp.offset.saturating_sub(acts)..sp.end().saturating_sub(acts))
            .and_then(|s| bytemuck::try_cast_slice_mut(s).ok())
            .unwrap_or(&mut []);
        let work: &mut [i8] = bytemuck::cast_slice_mut(work);
        let whole = [src.out_h, model.head().out_h];
        let [feature, maps] =
            loi_grids(model, src, (view(plan.buffer(nb - 2)), view(plan.buffer(nb - 1))), whole);
        let sampling = Sampling::of(model, v);
        let scales = v.feature_scales(model);
        let n_pooled = v.features - GEOMETRY;
        let rows = [&(0..feature.height), &(0..maps.height)];
        for seg in out[..k].iter_mut() {
            let Some(pooled) = work.get_mut(..n_pooled) else { break };
            pooled.fill(POOL_START);
            pool_int8(sampling, seg, [&feature, &maps], rows, &|j| scales.get(j), pooled);
            seg.score *= score(model, v, seg, work, scratch);
        }
        sort_best_first(&mut out[..k]);
        k
    }

    /// The whole feature map before the head and the head maps of the last run, as a
    /// verifier samples them (`None` for a one-layer model). The host uses this to
    /// train verifiers.
    pub fn loi_grids(&self) -> Option<[Grid<'_>; 2]> {
        let src = self.model.layer(self.model.layer_count().checked_sub(2)?)?;
        let nb = self.plan.buffer_count();
        let view = |span: Span| -> &[i8] { bytemuck::cast_slice(&self.arena[span.offset..span.end()]) };
        let bytes = (view(self.plan.buffer(nb - 2)), view(self.plan.buffer(nb - 1)));
        Some(loi_grids(self.model, src, bytes, [src.out_h, self.model.head().out_h]))
    }

    /// The head maps of the last run.
    pub fn head_maps(&self) -> HeadMaps<'_> {
        let span = self.plan.buffer(self.plan.buffer_count().saturating_sub(1));
        HeadMaps {
            data: bytemuck::cast_slice(self.arena.get(span.offset..span.end()).unwrap_or_default()),
            rows: self.model.head().out_h,
            ..HeadMaps::of_head(self.model)
        }
    }
}

/// The sampled feature map (output of `src`) and the head maps as verifier grids,
/// whole or (streamed) rings of `ring_rows` rows.
pub(crate) fn loi_grids<'g>(
    model: &Model<'_>,
    src: &Layer,
    (feature, maps): (&'g [i8], &'g [i8]),
    ring_rows: [usize; 2],
) -> [Grid<'g>; 2] {
    let p = model.params(src);
    let head = model.head();
    [
        Grid {
            data: feature,
            ring_rows: ring_rows[0],
            height: src.out_h,
            width: src.out_w,
            channels: src.spec.out_c,
            quant: [(p.out_scale(0), p.out_zp(0)); 8],
            uniform: true,
        },
        Grid {
            data: maps,
            ring_rows: ring_rows[1],
            height: head.out_h,
            width: head.out_w,
            channels: head.spec.out_c,
            quant: head_quant(model),
            uniform: false,
        },
    ]
}

/// Per-map `(scale, zero point)` of the head's output.
pub(crate) fn head_quant(model: &Model<'_>) -> [(f32, i32); 8] {
    let head = model.head();
    let p = model.params(head);
    let mut quant = [(0.0, 0); 8];
    for (c, q) in quant.iter_mut().enumerate().take(head.spec.out_c) {
        *q = (p.out_scale(c), p.out_zp(c));
    }
    quant
}

/// Row `y` of `view` of an `h × w` frame as int8 input: pixel `p` becomes `p − 128`.
pub(crate) fn load_row(pixels: &[u8], (h, w): (usize, usize), view: View, y: usize, dst: &mut [u8]) {
    for (x, d) in dst.iter_mut().enumerate().take(w) {
        let (sy, sx) = view.source(y, x, h, w);
        // p − 128 as an int8 bit pattern is p with its top bit flipped.
        *d = pixels.get(sy * w + sx).map_or(0, |p| p ^ 0x80);
    }
}

/// The spans `reads` of `buf` to read and the span `write` to write (the plan keeps
/// them disjoint).
fn reads_and_write(buf: &mut [u8], reads: [Span; 2], write: Span) -> ([&[u8]; 2], &mut [u8]) {
    // Out-of-range spans (a plan bug) give empty slices, which the kernels refuse.
    let (lo, hi) = buf.split_at_mut(write.offset.min(buf.len()));
    let (out, above) = hi.split_at_mut(write.len.min(hi.len()));
    let (lo, above) = (&*lo, &*above);
    let read = |s: Span| {
        if s.end() <= write.offset {
            lo.get(s.offset..s.end())
        } else {
            above.get(s.offset.wrapping_sub(write.end())..s.end().wrapping_sub(write.end()))
        }
        .unwrap_or_default()
    };
    (reads.map(read), out)
}
