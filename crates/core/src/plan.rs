//! Static arena planning. The plan is computed once from the model and gives the
//! exact byte count the engine needs (KB = 1024) and where every buffer lives.
//!
//! Plain (ping-pong) plan: layer `i` writes buffer `i + 1` (buffer 0 is the input
//! frame, the last one the head maps) and reads buffer `i`, or an earlier one where
//! the network branches. A buffer that a layer other than the next one reads (a branch
//! point, a context) is *held*: it gets its own place at the bottom of the activation
//! region for the whole run. The others ping-pong above the held ones: even buffers at
//! the bottom of the rest, odd ones at its top, so a layer's input and output never
//! overlap; the rest is `max_i (in_i + out_i)` bytes over those buffers. The kernels'
//! i16 im2col patch follows, 4-byte aligned.
//!
//! With an LoI verifier, the last two buffers (the sampled feature map and the head
//! maps) outlive the run, and the verifier's working vectors go between them.
//!
//! Sizes saturate: sizes and layer descriptions given by hand beyond what a model file
//! holds plan an arena no buffer fits ([`crate::EngineError::ArenaTooSmall`]).

use crate::format::{LayerSpec, MAX_LAYERS, Model};
use crate::kernels::scratch_len_of;

/// A byte range inside the arena.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Span {
    /// Offset from the arena start.
    pub offset: usize,
    /// Length in bytes.
    pub len: usize,
}

impl Span {
    /// One past the last byte.
    pub fn end(&self) -> usize {
        self.offset.saturating_add(self.len)
    }
}

/// Where every buffer of one execution lives, and the total arena size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    buffers: [Span; MAX_LAYERS + 1],
    n_buffers: usize,
    activations: usize,
    scratch: Span,
    verifier: Span,
}

/// What the verifier adds to a plain plan: its working bytes (input vector and hidden
/// activations) and its layers' scratch elements.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VerifierNeeds {
    /// Bytes of the MLP's vectors.
    pub work_bytes: usize,
    /// Largest kernel scratch of its layers (i16 elements).
    pub scratch: usize,
}

impl VerifierNeeds {
    /// The needs of an MLP of `features` inputs and the layers `mlp`: its input vector and
    /// every layer's outputs, and the largest scratch among them. The parsed model and the
    /// writer (before a model exists) both plan with it.
    pub fn of<'s>(features: usize, mlp: impl Iterator<Item = &'s LayerSpec> + Clone) -> VerifierNeeds {
        VerifierNeeds {
            work_bytes: mlp.clone().fold(features, |sum, l| sum.saturating_add(l.out_c)),
            scratch: mlp.map(scratch_len_of).max().unwrap_or(0),
        }
    }
}

impl Plan {
    /// The plain ping-pong plan of a model (the figure recorded in the file).
    pub fn plain(model: &Model<'_>) -> Plan {
        let (h, w) = model.input_size();
        let verifier = model.verifier().map(|v| VerifierNeeds::of(v.features, v.layers().map(|l| &l.spec)));
        Plan::from_sizes(h * w, model.layers().map(|l| (&l.spec, l.output_bytes())), verifier)
    }

    /// The plain plan from the input frame bytes and, per layer, what it computes and its
    /// output bytes. The exporter uses this to record the figure before a [`Model`]
    /// exists. Layers past [`MAX_LAYERS`] are ignored (the parser rejects such models).
    pub fn from_sizes<'s>(
        input_bytes: usize,
        layers: impl Iterator<Item = (&'s LayerSpec, usize)>,
        verifier: Option<VerifierNeeds>,
    ) -> Plan {
        let mut sizes = [0usize; MAX_LAYERS + 1];
        let mut held = [false; MAX_LAYERS + 1];
        sizes[0] = input_bytes;
        let mut n = 1;
        let mut scratch_elems = 0;
        for (i, (slot, (spec, out_bytes))) in sizes.iter_mut().skip(1).zip(layers).enumerate() {
            *slot = out_bytes;
            n += 1;
            scratch_elems = scratch_elems.max(scratch_len_of(spec));
            for b in [Some(spec.input_buffer(i)), spec.context_buffer()].into_iter().flatten() {
                if b != i
                    && let Some(h) = held.get_mut(b)
                {
                    *h = true;
                }
            }
        }
        // Held buffers first, in order; the ping-pong region starts after them.
        let mut buffers = [Span::default(); MAX_LAYERS + 1];
        let mut base = 0;
        for ((b, &len), _) in buffers.iter_mut().zip(&sizes).zip(&held).take(n).filter(|(_, h)| **h) {
            *b = Span { offset: base, len };
            base = align4(base.saturating_add(len));
        }
        let pp = |i: usize| if held.get(i) == Some(&false) { sizes.get(i).copied().unwrap_or(0) } else { 0 };
        let mut rest =
            (0..n.saturating_sub(1)).map(|i| pp(i).saturating_add(pp(i + 1))).max().unwrap_or(pp(0));
        // The verifier's vectors sit above the lower of the last two buffers.
        let lower = pp(if n.is_multiple_of(2) { n.wrapping_sub(2) } else { n - 1 });
        let mut verifier_span = Span::default();
        if let Some(v) = verifier.filter(|_| n >= 2) {
            verifier_span = Span { offset: align4(base.saturating_add(lower)), len: v.work_bytes };
            // From the region's base: the verifier's vectors and the two buffers beside them
            // (the lower one lies below the vectors, inside `offset − base`).
            let above = verifier_span.end().saturating_sub(base).saturating_sub(lower);
            rest = rest.max(above.saturating_add(pp(n - 1)).saturating_add(pp(n - 2)));
            scratch_elems = scratch_elems.max(v.scratch);
        }
        let activations = base.saturating_add(rest);
        for (i, (b, (&len, _))) in buffers
            .iter_mut()
            .zip(sizes.iter().zip(&held))
            .enumerate()
            .take(n)
            .filter(|(_, (_, (_, h)))| !**h)
        {
            let offset = if i % 2 == 0 { base } else { activations.saturating_sub(len) };
            *b = Span { offset, len };
        }
        let scratch = Span { offset: align4(activations), len: scratch_elems.saturating_mul(2) };
        Plan { buffers, n_buffers: n, activations, scratch, verifier: verifier_span }
    }

    /// Total arena bytes.
    pub fn arena_bytes(&self) -> usize {
        // The scratch follows the activations (`max`: their end as a saturated size).
        if self.scratch.len == 0 { self.activations } else { self.scratch.end().max(self.activations) }
    }
    /// Bytes of the activation region (input frame, intermediate tensors, head maps).
    pub fn activation_bytes(&self) -> usize {
        self.activations
    }
    /// Buffer `i`: 0 is the input frame, `i` the output of layer `i − 1`.
    pub fn buffer(&self, i: usize) -> Span {
        self.buffers.get(i).copied().unwrap_or_default()
    }
    /// Number of buffers (layers + 1).
    pub fn buffer_count(&self) -> usize {
        self.n_buffers
    }
    /// The kernels' scratch area.
    pub fn scratch(&self) -> Span {
        self.scratch
    }
    /// The verifier's vectors (empty without a verifier).
    pub fn verifier(&self) -> Span {
        self.verifier
    }
}

/// `v` rounded up to a multiple of 4, saturating (to the largest multiple of 4).
fn align4(v: usize) -> usize {
    v.checked_next_multiple_of(4).unwrap_or(usize::MAX & !3)
}
