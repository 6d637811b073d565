//! # milsd-export
//!
//! The host-side bridge between a trained float network and the `.milsd` file:
//! - [`FloatNetwork`]: the MiLSD network in f32 with BN folded (layout matches the
//!   engine: activations `[H, W, C]`, weights `[out_c][ky][kx][in_c]`), and its
//!   forward pass, which is also the float reference of the int8 engine;
//! - [`quantize`]: calibration of activation ranges and int8 quantization
//!   (symmetric per-channel weights, asymmetric per-tensor activations, a separate
//!   scale per head map);
//! - [`write_model`]: serialisation to the versioned `.milsd` byte layout;
//! - [`fake_quant`]: a plain reference of fake quantization at 4 to 8 bits, per-channel
//!   or per-tensor (what the engine cannot run, scored in float);
//! - [`onnx`]: a `.milsd` model as a QDQ ONNX graph, a float network as a float one.

pub mod fake_quant;
pub mod network;
pub mod onnx;
mod quantize;
mod writer;

pub use network::{FloatLayer, FloatNetwork};
pub use quantize::{
    Pooling, QuantLayer, QuantVerifier, QuantizedModel, Ranges, asymmetric, asymmetric_bits, calibrate,
    quantize, quantize_verifier, quantize_with_ranges, share_ranges, shared_activations,
};
pub use writer::{c_header, write_model};

/// Errors of building or exporting a model.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The network does not chain (a layer's input differs from the previous output).
    #[error("layer {layer}: {what}")]
    Shape { layer: usize, what: &'static str },
    /// Calibration needs at least one frame of the network's input size.
    #[error("calibration needs at least one {h}x{w} frame")]
    NoCalibration { h: usize, w: usize },
    /// A weight, bias or activation is NaN or infinite.
    #[error("layer {layer}: non-finite value in {what}")]
    NonFinite { layer: usize, what: &'static str },
    /// The written bytes did not parse back (an exporter bug, reported not hidden).
    #[error("exported model does not validate: {0}")]
    Invalid(#[from] milsd_core::ModelError),
}
