//! # milsd-train
//!
//! The off-device half of MiLSD, on burn `=0.22.1` (CPU `flex` backend by default):
//! - [`model`]: the MiLSD network for any width and the three representations, with
//!   a float forward (BN in training mode) and a fake-quantized forward that folds BN
//!   into the convolutions, so that QAT trains exactly what [`export`] writes;
//! - [`loss`]: BCE with logits on the center map (capped positive weight) plus 2.0 × L1
//!   on the geometry maps, masked to cells with a center target > 0.1;
//! - [`data`]: the training mix of real images (random crops) and synthetic scenes, flips;
//! - [`training`]: the loop (Adam, cosine schedule), checkpoints every epoch and on
//!   Ctrl-C with exact resume, progress bar, CSV log and PNG loss plot;
//! - [`export`]: BN folding, calibration and the `.milsd` file;
//! - [`verifier`]: the LoI verifier trained on a frozen int8 backbone and exported
//!   into its `.milsd` file;
//! - [`evaluate`]: decoding the float or fake-quant model's maps with the core decoder
//!   and scoring sAP.

pub mod data;
pub mod distill;
pub mod evaluate;
pub mod export;
pub mod loss;
pub mod model;
pub mod ops;
pub mod plot;
pub mod quant;
pub mod training;
pub mod verifier;

pub use burn::tensor::Device;

/// The default training device: burn's pure-Rust `flex` CPU backend with autodiff.
pub fn cpu_device() -> Device {
    Device::flex().autodiff()
}

/// Make glibc's `malloc` keep freed memory for reuse: `mmap` only blocks above 32 MiB (its
/// maximum; the largest W=1 tensor is 8 MiB) and trim the heap only when 1 GiB is free at
/// its top. A W=1 training step frees and allocates about 100 MB of activations and
/// gradients; with glibc's defaults most of it goes back to the kernel and is
/// page-faulted in again on the next step (the README's training section measures it).
///
/// It changes the allocator of the whole process, so the library never calls it: a
/// program that trains (the `milsd` binary, the examples) does, once, at its start.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
pub fn keep_freed_memory() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // SAFETY: `mallopt` only sets two of glibc's allocation thresholds (it takes the
        // allocator's own lock); no memory is touched.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
            libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        }
    });
}

/// Other C libraries keep their own policy.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub fn keep_freed_memory() {}

#[cfg(any(not(feature = "wgpu"), not(feature = "cuda")))]
fn not_built(name: &str) -> TrainError {
    TrainError::Config(format!(
        "the {name} backend is not in this build: rebuild with `cargo build --release -p milsd-cli --features {name}`"
    ))
}

/// The training device named `name`: `cpu` (flex), or `wgpu` / `cuda` when this build
/// has that cargo feature (`--features wgpu` or `cuda`).
pub fn device(name: &str) -> Result<Device, TrainError> {
    match name {
        "cpu" => Ok(cpu_device()),
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(Device::wgpu(Default::default()).autodiff()),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(Device::cuda(Default::default()).autodiff()),
        #[cfg(not(feature = "wgpu"))]
        "wgpu" => Err(not_built(name)),
        #[cfg(not(feature = "cuda"))]
        "cuda" => Err(not_built(name)),
        other => Err(TrainError::Config(format!("unknown device {other:?} (cpu, wgpu or cuda)"))),
    }
}

/// Errors of training and export.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Reading data failed.
    #[error(transparent)]
    Data(#[from] milsd_data::DataError),
    /// Export failed.
    #[error(transparent)]
    Export(#[from] milsd_export::ExportError),
    /// A checkpoint could not be written or read.
    #[error("checkpoint {path}: {what}")]
    Checkpoint { path: String, what: String },
    /// Invalid settings.
    #[error("{0}")]
    Config(String),
}
