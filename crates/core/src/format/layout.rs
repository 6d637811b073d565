//! The byte layout of a `.milsd` file: where each field lies and how it is coded.
//! The parser (`format/mod.rs`) and the writer (`milsd-export`) both read it from
//! here, so the two cannot drift apart. `docs/model-format.md` describes it in words.

use crate::format::LayerKind;

/// First eight bytes of every `.milsd` file (the CR LF catches text-mode mangling).
pub const MAGIC: [u8; 8] = *b"MILSD\0\r\n";
/// The format version this build writes. Version 1 files (no dilation field) and
/// version 2 files (no branches) still load.
pub const VERSION: u16 = 3;
/// The oldest version this build reads.
pub const OLDEST_VERSION: u16 = 1;
/// Size of the fixed header in bytes; the layer table starts right after it.
pub const HEADER_LEN: usize = 64;
/// Size of one layer record (and of the verifier record) in bytes.
pub const LAYER_LEN: usize = 48;
/// Bytes of the trailing CRC-32.
pub const CRC_LEN: usize = 4;

/// Header field offsets.
pub mod header {
    /// `u16` format version.
    pub const VERSION: usize = 8;
    /// `u16` header length, [`super::HEADER_LEN`].
    pub const HEADER_LEN: usize = 10;
    /// `u32` file length, CRC included.
    pub const FILE_LEN: usize = 12;
    /// `u8` representation code.
    pub const REPRESENTATION: usize = 16;
    /// `u8` width multiplier.
    pub const WIDTH: usize = 17;
    /// `u8` layer count.
    pub const LAYERS: usize = 18;
    /// `u8` flags ([`super::FLAG_VERIFIER`]).
    pub const FLAGS: usize = 19;
    /// `u16` input height.
    pub const INPUT_H: usize = 20;
    /// `u16` input width.
    pub const INPUT_W: usize = 22;
    /// `f32` input scale.
    pub const INPUT_SCALE: usize = 24;
    /// `i32` input zero point.
    pub const INPUT_ZP: usize = 28;
    /// `u32` arena bytes of the plain plan.
    pub const ARENA: usize = 32;
    /// `u32` offset of the layer table, [`super::HEADER_LEN`].
    pub const TABLE: usize = 36;
    /// The model name, UTF-8, NUL padded.
    pub const NAME: usize = 40;
    /// Bytes of the name field (the writer keeps at most one less: a NUL ends it).
    pub const NAME_LEN: usize = 24;
}

/// Header flag: an LoI verifier section follows the layer table.
pub const FLAG_VERIFIER: u8 = 1;
/// Header flag (version 2): the model was trained on piece targets; decoding links the
/// pieces (`milsd_core::decode::link`).
pub const FLAG_PIECES: u8 = 2;

/// Layer record field offsets.
pub mod record {
    /// `u8` kind code ([`super::kind_code`]).
    pub const KIND: usize = 0;
    /// `u8` stride.
    pub const STRIDE: usize = 1;
    /// `u8` flags ([`super::FLAG_RELU`], [`super::FLAG_UPSAMPLE`]).
    pub const FLAGS: usize = 2;
    /// `u8` dilation (version 2; reserved, 0, in version 1).
    pub const DILATION: usize = 3;
    /// `u16` input channels.
    pub const IN_C: usize = 4;
    /// `u16` output channels.
    pub const OUT_C: usize = 6;
    /// `u16` stored input height.
    pub const IN_H: usize = 8;
    /// `u16` stored input width.
    pub const IN_W: usize = 10;
    /// `u16` output height.
    pub const OUT_H: usize = 12;
    /// `u16` output width.
    pub const OUT_W: usize = 14;
    /// Six `u32` offsets of the data arrays, in the order of [`super::Array`].
    pub const ARRAYS: usize = 16;
    /// `u8` main input (version 3): 0 the layer before, `k + 1` the output of layer `k`.
    pub const FROM: usize = 40;
    /// `u8` context input of a 1x1 (version 3): 0 none, `k + 1` the output of layer `k`.
    pub const CONTEXT: usize = 41;
    /// `u8` the context's nearest upsampling, as a power of two (version 3).
    pub const CONTEXT_SHIFT: usize = 42;
    /// Reserved bytes, zero (all of 40..48 before version 3).
    pub const RESERVED: core::ops::Range<usize> = 43..48;
}

/// The data arrays of a layer, in the order of their offsets in the record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Array {
    /// `out_c · k · k · in_c` int8.
    Weights,
    /// `out_c` i32.
    Bias,
    /// `out_c` i32 Q31 multipliers.
    Multiplier,
    /// `out_c` i32 shifts.
    Shift,
    /// `out_c` f32 weight scales.
    WeightScale,
    /// `out_c` (f32 scale, i32 zero point) pairs.
    OutQuant,
}

impl Array {
    /// All arrays, in record order.
    pub const ALL: [Array; 6] =
        [Array::Weights, Array::Bias, Array::Multiplier, Array::Shift, Array::WeightScale, Array::OutQuant];

    /// Where this array's `u32` offset lies in a layer record.
    pub const fn field(self) -> usize {
        record::ARRAYS + 4 * self as usize
    }

    /// Bytes of this array for a layer of `out_c` channels and `weights_per_channel` weights each.
    pub const fn bytes(self, out_c: usize, weights_per_channel: usize) -> usize {
        match self {
            Array::Weights => out_c * weights_per_channel,
            Array::OutQuant => out_c * 8,
            _ => out_c * 4,
        }
    }
}

/// Layer flag: ReLU fused into the requantization.
pub const FLAG_RELU: u8 = 1;
/// Layer flag: nearest x2 upsampling of the input (3x3 only).
pub const FLAG_UPSAMPLE: u8 = 2;

/// Verifier record field offsets.
pub mod verifier {
    /// `u8` MLP layer count.
    pub const LAYERS: usize = 0;
    /// `u8` samples per candidate.
    pub const SAMPLES: usize = 1;
    /// `u8` pooling bins.
    pub const BINS: usize = 2;
    /// `u8` the sampled layer.
    pub const SOURCE: usize = 3;
    /// `u16` candidates re-scored.
    pub const CANDIDATES: usize = 4;
    /// `u16` MLP input features.
    pub const FEATURES: usize = 6;
    /// `u32` offset of the feature scales.
    pub const SCALES: usize = 8;
    /// Reserved bytes, zero.
    pub const RESERVED: core::ops::Range<usize> = 12..48;
}

/// The code of a layer kind in a record.
pub const fn kind_code(kind: LayerKind) -> u8 {
    match kind {
        LayerKind::Conv3x3 => 0,
        LayerKind::Conv1x1 => 1,
    }
}

/// The layer kind of a record code.
pub const fn kind_of_code(code: u8) -> Option<LayerKind> {
    match code {
        0 => Some(LayerKind::Conv3x3),
        1 => Some(LayerKind::Conv1x1),
        _ => None,
    }
}

/// Offset of layer record `i` (backbone records first, then the verifier record and its MLP's).
pub const fn record_at(i: usize) -> usize {
    HEADER_LEN + i * LAYER_LEN
}
