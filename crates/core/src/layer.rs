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
}

impl LayerSpec {
    /// A 3x3 convolution (dilation 1, no upsampling).
    pub const fn conv3x3(in_c: usize, out_c: usize, stride: usize, relu: bool) -> Self {
        LayerSpec { kind: LayerKind::Conv3x3, stride, dilation: 1, relu, upsample: false, in_c, out_c }
    }
    /// A 1x1 convolution, stride 1.
    pub const fn conv1x1(in_c: usize, out_c: usize, relu: bool) -> Self {
        LayerSpec { kind: LayerKind::Conv1x1, stride: 1, dilation: 1, relu, upsample: false, in_c, out_c }
    }
    /// This layer with dilation `d`.
    pub const fn dilated(self, d: usize) -> Self {
        LayerSpec { dilation: d, ..self }
    }
    /// This layer reading its input nearest-upsampled x2.
    pub const fn upsampled(self) -> Self {
        LayerSpec { upsample: true, ..self }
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
    /// Weights per output channel (`k·k·in_c`).
    pub const fn weights_per_channel(&self) -> usize {
        self.kernel() * self.kernel() * self.in_c
    }
    /// Weights and biases.
    pub const fn parameters(&self) -> usize {
        self.out_c * (self.weights_per_channel() + 1)
    }
    /// Output `(height, width)` for a stored input of `(h, w)`: `ceil(h·up / stride)`.
    pub const fn out_size(&self, (h, w): (usize, usize)) -> (usize, usize) {
        let up = if self.upsample { 2 } else { 1 };
        // A parsed layer's stride is 1 or 2; never a division by zero.
        let stride = if self.stride == 0 { 1 } else { self.stride };
        ((h * up).div_ceil(stride), (w * up).div_ceil(stride))
    }
    /// Multiply-accumulates for a stored input of `(h, w)` (u64: a large layer
    /// overflows a 32-bit `usize`).
    pub const fn macs(&self, input: (usize, usize)) -> u64 {
        let (oh, ow) = self.out_size(input);
        oh as u64 * ow as u64 * self.out_c as u64 * self.weights_per_channel() as u64
    }
}
