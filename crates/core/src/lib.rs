//! # milsd-core
//!
//! The on-device half of MiLSD, a learned line-segment detector for microcontrollers:
//! the `.milsd` model format (parsed zero-copy from flash), int8 kernels (a plain
//! reference and an optimised version of each, bit-identical), a static arena
//! planner and the engine that runs a model in a caller-provided arena.
//!
//! `#![no_std]`, no `alloc`, and no panics on any input: every fallible step returns
//! a typed error. The same code runs on the host and on a Cortex-M7.
//!
//! ```text
//! bytes ──► Model::parse ──► Plan::plain ──► Engine::new(&model, &mut arena)
//!       ──► load_frame(256² u8) ──► run() ──► HeadMaps (128² × 4 int8)
//! ```
//!
//! # Optional features
//! - `std`: run-time selection of the x86-64 ISA level (SSE4.1, AVX2, AVX-512) for the
//!   optimised kernels and of the AVX-512 VNNI kernels (the same arithmetic,
//!   bit-identical results); never enabled for firmware.
//! - `dsp`: the Cortex-M7 SXTB16/SMLAD inner loop (`kernels/optimized/dsp.rs`) on ARM
//!   targets; bit-identical to the portable and reference kernels.
#![no_std]
#![deny(unsafe_code)]
#![deny(missing_docs)]

#[cfg(any(test, feature = "std"))]
extern crate std;

pub mod decode;
pub mod engine;
pub mod error;
pub mod format;
pub mod kernels;
pub mod layer;
pub mod pipeline;
pub mod plan;
pub mod quant;
pub mod stream;
pub mod verify;

pub use decode::{DecodeOptions, Segment, decode};
pub use engine::{Arena, Engine, HeadMaps};
pub use error::{EngineError, ModelError};
pub use format::{Layer, Model, Representation};
pub use kernels::KernelSet;
pub use layer::{Context, LayerKind, LayerSpec};
pub use plan::Plan;
