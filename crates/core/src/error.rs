//! Typed errors of the core. They are `Copy`, carry the numbers a user needs to act,
//! and never allocate, so they can be returned on a microcontroller as well.

use core::fmt;

/// Why a `.milsd` file was rejected by [`crate::Model::parse`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
#[allow(missing_docs)] // fields are named for what they hold; `Display` says the rest
pub enum ModelError {
    /// The file is shorter than its header, its layer table or its declared length.
    Truncated { need: usize, have: usize },
    /// The file does not start with the `.milsd` magic bytes.
    BadMagic,
    /// The format version is not one this build understands.
    UnsupportedVersion { found: u16 },
    /// The header's `file_len` disagrees with the length of the bytes given.
    LengthMismatch { declared: usize, actual: usize },
    /// The CRC-32 stored at the end does not match the file's contents.
    ChecksumMismatch { stored: u32, computed: u32 },
    /// The header length or the layer-table offset is not the format's fixed 64.
    BadHeader { header_len: usize, table: usize },
    /// The header flags hold a bit this version does not define.
    BadFlags { flags: u8 },
    /// The output representation code is not 1, 2 or 6.
    UnknownRepresentation { code: u8 },
    /// The layer count is zero or above [`crate::format::MAX_LAYERS`].
    LayerCount { found: usize },
    /// A layer kind code is not a known operator.
    UnknownLayerKind { layer: usize, code: u8 },
    /// A dimension (channels, height, width, stride or dilation) is zero, too large or inconsistent.
    BadShape { layer: usize },
    /// A layer's input shape does not equal the previous layer's output shape.
    ShapeChain { layer: usize },
    /// A data array lies (partly) outside the file's data region.
    OutOfBounds { layer: usize, offset: usize, len: usize },
    /// A scale is not finite and positive, or a zero point is outside the int8 range.
    BadQuantization { layer: usize },
    /// A requantization multiplier or shift is outside the range TFLite produces.
    BadMultiplier { layer: usize, channel: usize },
    /// An intermediate layer has per-channel output parameters; only the head may.
    NonUniformActivation { layer: usize },
    /// The head's channel count does not match the declared representation.
    HeadMismatch { expected: usize, found: usize },
    /// The arena size recorded in the file disagrees with the planner.
    ArenaMismatch { recorded: usize, planned: usize },
    /// The LoI verifier section (header flag, record or MLP shapes) is malformed.
    BadVerifier,
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use ModelError::*;
        match *self {
            Truncated { need, have } => {
                write!(f, "model file truncated: need {need} bytes, have {have}")
            }
            BadMagic => write!(f, "not a .milsd model file (bad magic bytes)"),
            UnsupportedVersion { found } => write!(
                f,
                "unsupported .milsd format version {found} (this build reads versions {}..={}; re-export the model)",
                crate::format::layout::OLDEST_VERSION,
                crate::format::VERSION
            ),
            LengthMismatch { declared, actual } => {
                write!(f, "model file length {actual} differs from the declared {declared}")
            }
            ChecksumMismatch { stored, computed } => {
                write!(f, "model file corrupt: CRC-32 {computed:08x} does not match stored {stored:08x}")
            }
            BadHeader { header_len, table } => write!(
                f,
                "malformed header: header length {header_len} and layer table at {table}, the format needs 64 and 64"
            ),
            BadFlags { flags } => write!(f, "unknown header flags {flags:#04x}"),
            UnknownRepresentation { code } => {
                write!(f, "unknown output representation code {code}")
            }
            LayerCount { found } => write!(f, "invalid layer count {found}"),
            UnknownLayerKind { layer, code } => write!(f, "layer {layer}: unknown kind {code}"),
            BadShape { layer } => write!(f, "layer {layer}: invalid shape, stride or dilation"),
            ShapeChain { layer } => {
                write!(f, "layer {layer}: input shape differs from the output of the layer it reads")
            }
            OutOfBounds { layer, offset, len } => {
                write!(f, "layer {layer}: data at offset {offset} (+{len} bytes) lies outside the file")
            }
            BadQuantization { layer } => write!(f, "layer {layer}: invalid scale or zero point"),
            BadMultiplier { layer, channel } => {
                write!(f, "layer {layer} channel {channel}: invalid requantization multiplier")
            }
            NonUniformActivation { layer } => {
                write!(f, "layer {layer}: per-channel activation parameters on an inner layer")
            }
            HeadMismatch { expected, found } => {
                write!(f, "head has {found} maps but the representation needs {expected}")
            }
            ArenaMismatch { recorded, planned } => {
                write!(f, "recorded arena size {recorded} differs from the planned {planned} bytes")
            }
            BadVerifier => write!(f, "malformed LoI verifier section"),
        }
    }
}

impl core::error::Error for ModelError {}

/// Why the engine could not be set up or run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
#[allow(missing_docs)] // fields are named for what they hold; `Display` says the rest
pub enum EngineError {
    /// The arena given to [`crate::Engine::new`] is smaller than the plan needs.
    ArenaTooSmall { need: usize, have: usize },
    /// The arena does not start at a 4-byte aligned address (use [`crate::Arena`]).
    ArenaMisaligned,
    /// An input frame of the wrong size was given.
    InputSize { expected: usize, found: usize },
    /// A TTA accumulator buffer was given but is smaller than the four views need.
    TtaBufferTooSmall { need: usize, have: usize },
    /// A layer's input, output or scratch buffer is smaller than the layer needs (the
    /// plans size them, so this is a bug reported rather than a wrong result).
    LayerBuffer { what: &'static str, need: usize, have: usize },
    /// A layer or parameters given to [`crate::kernels::run_layer`] that no model file
    /// holds: shapes, stride, dilation, zero points or multipliers outside what the parser
    /// accepts, or parameter arrays shorter than the layer's channels.
    InvalidLayer,
}

impl fmt::Display for EngineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            EngineError::ArenaTooSmall { need, have } => write!(
                f,
                "arena too small: the plan needs {need} bytes, {have} given ({} short)",
                need - have.min(need)
            ),
            EngineError::ArenaMisaligned => {
                write!(f, "arena must start at a 4-byte aligned address")
            }
            EngineError::InputSize { expected, found } => {
                write!(f, "input frame has {found} pixels, the model needs {expected}")
            }
            EngineError::TtaBufferTooSmall { need, have } => {
                write!(f, "TTA accumulator of {have} elements, the four views need {need}")
            }
            EngineError::LayerBuffer { what, need, have } => {
                write!(f, "layer {what} buffer of {have} elements, the layer needs {need}")
            }
            EngineError::InvalidLayer => write!(f, "a layer or parameters that no valid model file holds"),
        }
    }
}

impl core::error::Error for EngineError {}
