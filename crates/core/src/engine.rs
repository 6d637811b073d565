//! The inference engine: runs a validated model over a caller-provided arena.
//! It allocates nothing; all buffers are the spans of the [`Plan`].

use crate::decode::View;
use crate::error::EngineError;
use crate::format::{Model, Representation};
use crate::kernels::{KernelSet, run_layer};
use crate::plan::Plan;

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

/// The head's output maps after a run, borrowed from the arena.
#[derive(Debug, Clone, Copy)]
pub struct HeadMaps<'a> {
    /// `[height, width, maps]` int8.
    pub data: &'a [i8],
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

impl HeadMaps<'_> {
    /// Map `m` at cell `(y, x)` as stored (int8).
    #[inline(always)]
    pub fn q(&self, y: usize, x: usize, m: usize) -> i8 {
        self.data.get((y * self.width + x) * self.maps + m).copied().unwrap_or(i8::MIN)
    }
    /// Map `m` at cell `(y, x)` dequantized.
    #[inline(always)]
    pub fn real(&self, y: usize, x: usize, m: usize) -> f32 {
        let (s, zp) = self.quant.get(m).copied().unwrap_or((0.0, 0));
        s * (self.q(y, x, m) as i32 - zp) as f32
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
        let dst = &mut self.arena[span.offset..span.end()];
        for (y, row) in dst.chunks_exact_mut(w).enumerate() {
            load_row(pixels, (h, w), view, y, row);
        }
        Ok(())
    }

    /// Run every layer on the loaded frame and return the head maps.
    pub fn run(&mut self) -> HeadMaps<'_> {
        self.run_observed(|_| {})
    }

    /// [`Engine::run`], calling `after_layer(i)` when layer `i` is done (for per-layer
    /// instruction counts on the target).
    pub fn run_observed(&mut self, mut after_layer: impl FnMut(usize)) -> HeadMaps<'_> {
        let scratch_span = self.plan.scratch();
        let (acts, rest) = self.arena.split_at_mut(self.plan.activation_bytes());
        let pad = scratch_span.offset - self.plan.activation_bytes();
        let scratch: &mut [i16] = rest
            .get_mut(pad..pad + scratch_span.len)
            .and_then(|s| bytemuck::try_cast_slice_mut(s).ok())
            .unwrap_or(&mut []);
        for (i, layer) in self.model.layers().enumerate() {
            let (inp, out) = (self.plan.buffer(i), self.plan.buffer(i + 1));
            let (input, output) = split_disjoint(acts, inp.offset, inp.len, out.offset, out.len);
            let params = self.model.params(layer);
            run_layer(
                self.kernels,
                layer,
                &params,
                bytemuck::cast_slice(input),
                bytemuck::cast_slice_mut(output),
                scratch,
            );
            after_layer(i);
        }
        self.head_maps()
    }

    /// The head maps of the last run.
    pub fn head_maps(&self) -> HeadMaps<'_> {
        let span = self.plan.buffer(self.plan.buffer_count() - 1);
        let head = self.model.head();
        let quant = head_quant(self.model);
        HeadMaps {
            data: bytemuck::cast_slice(&self.arena[span.offset..span.end()]),
            height: head.out_h,
            width: head.out_w,
            maps: head.out_c,
            quant,
            representation: self.model.representation(),
        }
    }
}

/// Per-map `(scale, zero point)` of the head's output.
pub(crate) fn head_quant(model: &Model<'_>) -> [(f32, i32); 8] {
    let head = model.head();
    let p = model.params(head);
    let mut quant = [(0.0, 0); 8];
    for (c, q) in quant.iter_mut().enumerate().take(head.out_c) {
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

/// Two non-overlapping sub-slices of one buffer (the plan guarantees disjointness).
fn split_disjoint(
    buf: &mut [u8],
    a_off: usize,
    a_len: usize,
    b_off: usize,
    b_len: usize,
) -> (&[u8], &mut [u8]) {
    if a_off < b_off {
        let (lo, hi) = buf.split_at_mut(b_off);
        (&lo[a_off..a_off + a_len], &mut hi[..b_len])
    } else {
        let (lo, hi) = buf.split_at_mut(a_off);
        (&hi[..a_len], &mut lo[b_off..b_off + b_len])
    }
}
