//! The one description of a convolution layer: what it computes, without its weights
//! or the tensor sizes it runs on. The parsed model ([`crate::Layer`]), the float and
//! quantized networks of `milsd-export` and the trained network all hold a [`LayerSpec`].

/// Operator of one layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LayerKind {
    /// 3x3 convolution, padded by its dilation on every side.
    Conv3x3,
    /// 1x1 convolution.
    Conv1x1,
}

impl LayerKind {
    /// Kernel side length.
    pub const fn kernel(self) -> usize {
        match self {
            LayerKind::Conv3x3 => 3,
            LayerKind::Conv1x1 => 1,
        }
    }
}

/// Largest dilation a 3x3 layer may have.
pub const MAX_DILATION: usize = 8;

/// A second input of a 1x1 layer: the output of an earlier layer at a coarser grid,
/// nearest-upsampled and concatenated after the main input's channels. This is how a
/// low-resolution context path joins the backbone again while every tensor still
/// streams by rows (the concatenation exists only inside the 1x1's dot products).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
// Stored narrow: every parsed layer holds one, and the whole model lives on an MCU's stack.
pub struct Context {
    layer: u8,
    shift: u8,
    channels: u16,
}

impl Context {
    /// The output of layer `layer` (below [`crate::format::MAX_LAYERS`]), upsampled by
    /// `2^shift` (at most [`MAX_CONTEXT_SHIFT`]; a larger shift is taken as that, so
    /// that no shift by it overflows), of `channels` channels (at most
    /// [`crate::format::MAX_CHANNELS`]). Values past the stored widths are kept at the
    /// widths' largest (no model holds them), never wrapped to small valid ones.
    pub const fn new(layer: usize, shift: usize, channels: usize) -> Self {
        let shift = if shift > MAX_CONTEXT_SHIFT { MAX_CONTEXT_SHIFT } else { shift };
        let layer = if layer > u8::MAX as usize { u8::MAX } else { layer as u8 };
        let channels = if channels > u16::MAX as usize { u16::MAX } else { channels as u16 };
        Context { layer, shift: shift as u8, channels }
    }
    /// The layer whose output is read.
    pub const fn layer(&self) -> usize {
        self.layer as usize
    }
    /// Nearest upsampling by `2^shift`: output pixel `(y, x)` reads context pixel
    /// `(y >> shift, x >> shift)`.
    pub const fn shift(&self) -> usize {
        self.shift as usize
    }
    /// Channels of the context (the last `channels` of the layer's `in_c`).
    pub const fn channels(&self) -> usize {
        self.channels as usize
    }
    /// The context's size along an axis where the layer's input has `v` pixels:
    /// `ceil(v / 2^shift)`.
    pub const fn coarse(&self, v: usize) -> usize {
        v.div_ceil(1 << self.shift)
    }
}

/// Largest [`Context::shift`] (upsampling by 8).
pub const MAX_CONTEXT_SHIFT: usize = 3;

/// What one convolution layer computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LayerSpec {
    /// Operator.
    pub kind: LayerKind,
    /// 1 or 2.
    pub stride: usize,
    /// Spacing of the 3x3 taps (1: adjacent pixels); the padding equals it, so the
    /// output size does not depend on it. Always 1 for a 1x1 layer.
    pub dilation: usize,
    /// ReLU fused into the requantization clamp.
    pub relu: bool,
    /// The input is nearest-upsampled x2 before the convolution (fused, never stored).
    pub upsample: bool,
    /// Input channels.
    pub in_c: usize,
    /// Output channels.
    pub out_c: usize,
    /// Where the main input comes from: `None` the layer before (the frame for the
    /// first layer), `Some(k)` the output of an earlier layer `k` (a branch point).
    pub from: Option<u8>,
    /// A context input concatenated after the main input (1x1 layers only).
    pub context: Option<Context>,
}

impl LayerSpec {
    /// A 3x3 convolution (dilation 1, no upsampling).
    pub const fn conv3x3(in_c: usize, out_c: usize, stride: usize, relu: bool) -> Self {
        Self::chained(LayerKind::Conv3x3, stride, relu, (in_c, out_c))
    }
    /// A 1x1 convolution, stride 1.
    pub const fn conv1x1(in_c: usize, out_c: usize, relu: bool) -> Self {
        Self::chained(LayerKind::Conv1x1, 1, relu, (in_c, out_c))
    }
    /// A layer reading the one before it: dilation 1, no upsampling, no context.
    const fn chained(kind: LayerKind, stride: usize, relu: bool, (in_c, out_c): (usize, usize)) -> Self {
        LayerSpec { kind, stride, dilation: 1, relu, upsample: false, in_c, out_c, from: None, context: None }
    }
    /// This layer with dilation `d`.
    pub const fn dilated(self, d: usize) -> Self {
        LayerSpec { dilation: d, ..self }
    }
    /// This layer reading its input nearest-upsampled x2.
    pub const fn upsampled(self) -> Self {
        LayerSpec { upsample: true, ..self }
    }
    /// This layer reading the output of layer `k` instead of the layer before it.
    pub const fn reading(self, k: usize) -> Self {
        LayerSpec { from: Some(k as u8), ..self }
    }
    /// This 1x1 layer with `channels` more input channels: the output of layer `layer`,
    /// nearest-upsampled by `2^shift`.
    pub const fn with_context(self, layer: usize, shift: usize, channels: usize) -> Self {
        let in_c = self.in_c.saturating_add(channels);
        LayerSpec { in_c, context: Some(Context::new(layer, shift, channels)), ..self }
    }
    /// Channels of the main input (`in_c` without the context's).
    pub const fn main_c(&self) -> usize {
        match self.context {
            Some(c) => self.in_c.saturating_sub(c.channels()),
            None => self.in_c,
        }
    }
    /// The buffer layer `i` (this one) reads, in the engines' numbering: buffer 0 is the
    /// frame, buffer `k + 1` the output of layer `k`.
    pub const fn input_buffer(&self, i: usize) -> usize {
        match self.from {
            Some(k) => k as usize + 1,
            None => i,
        }
    }
    /// The buffer of the context input, in the same numbering.
    pub const fn context_buffer(&self) -> Option<usize> {
        match self.context {
            Some(c) => Some(c.layer() + 1),
            None => None,
        }
    }
    /// Kernel side length.
    pub const fn kernel(&self) -> usize {
        self.kind.kernel()
    }
    /// Zero padding on each side: the dilation for a 3x3 layer, 0 for a 1x1.
    pub const fn pad(&self) -> usize {
        match self.kind {
            LayerKind::Conv3x3 => self.dilation,
            LayerKind::Conv1x1 => 0,
        }
    }
    /// Weights per output channel (`k·k·in_c`). Sizes here saturate: a spec whose fields
    /// were set by hand beyond what a model file holds gets a size that fits no buffer.
    pub const fn weights_per_channel(&self) -> usize {
        (self.kernel() * self.kernel()).saturating_mul(self.in_c)
    }
    /// Weights and biases.
    pub const fn parameters(&self) -> usize {
        self.out_c.saturating_mul(self.weights_per_channel().saturating_add(1))
    }
    /// Output `(height, width)` for a stored input of `(h, w)`: `ceil(h·up / stride)`.
    pub const fn out_size(&self, (h, w): (usize, usize)) -> (usize, usize) {
        let up = if self.upsample { 2 } else { 1 };
        // A parsed layer's stride is 1 or 2; never a division by zero.
        let stride = if self.stride == 0 { 1 } else { self.stride };
        (h.saturating_mul(up).div_ceil(stride), w.saturating_mul(up).div_ceil(stride))
    }
    /// Multiply-accumulates for a stored input of `(h, w)` (u64: a large layer
    /// overflows a 32-bit `usize`).
    pub const fn macs(&self, input: (usize, usize)) -> u64 {
        let (oh, ow) = self.out_size(input);
        (oh as u64)
            .saturating_mul(ow as u64)
            .saturating_mul(self.out_c as u64)
            .saturating_mul(self.weights_per_channel() as u64)
    }
}
