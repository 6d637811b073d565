//! # milsd-data
//!
//! Everything between files on disk and tensors for training or frames for the engine:
//! - [`preprocess`]: any image → 256x256 grayscale u8, the one conversion used by
//!   `detect`, training and the firmware's test frames;
//! - [`resize`]: the triangle-filter resize of `preprocess`, bit-identical to `image`'s
//!   and several times faster;
//! - [`labels`]: the L-CNN raw JSON layout, York Urban with its split, and folders of
//!   images with one JSON per image; labels scaled to the 128 grid and clipped;
//! - [`synth`]: seeded procedural scenes with exact segment labels;
//! - [`targets`]: segments → training maps for v1, v2 and v6;
//! - [`detector`]: the int8 detector on a host (buffers in `Vec`s), image → segments
//!   in its pixels;
//! - [`augment`]: flips and crops that transform image and labels together;
//! - [`pseudo`]: pseudo-labels for unlabelled photos by homographic adaptation of a
//!   teacher detector;
//! - [`draw`]: segments drawn into RGB images;
//! - [`plot`]: plots with axes, ticks, names and a legend.

pub mod augment;
pub mod detector;
pub mod draw;
pub mod labels;
pub mod plot;
pub mod preprocess;
pub mod pseudo;
pub mod resize;
pub mod synth;
pub mod targets;

/// A segment `[x1, y1, x2, y2]` in some coordinate space (pixels or the 128 grid).
pub type Line = [f32; 4];

/// Errors of reading data. Each names the file it concerns.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    /// An image could not be decoded.
    #[error("{path}: cannot decode image: {source}")]
    Image { path: String, source: image::ImageError },
    /// A JPEG ends before its last scan does (a partial download or copy): decoders fill
    /// the rest with grey, which would be detected as if it were the picture.
    #[error("{path}: truncated JPEG (no end-of-image marker after the last scan)")]
    TruncatedJpeg { path: String },
    /// A label file is not valid JSON of the expected layout.
    #[error("{path}: invalid label JSON: {source}")]
    Json { path: String, source: serde_json::Error },
    /// A label file or directory has no usable entries.
    #[error("{path}: {what}")]
    Empty { path: String, what: &'static str },
    /// A sample's labels are unusable (NaN, or far outside the image).
    #[error("{path}: {what}")]
    BadLabels { path: String, what: String },
}
