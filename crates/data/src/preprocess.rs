//! The single image → frame conversion: grayscale (ITU-R BT.601 luma, as the `image`
//! crate computes it), then a bilinear (triangle filter) resize to 256x256, the same
//! bytes as `image`'s resize ([`crate::resize`]). The same
//! function feeds `detect`, training and the firmware's test frames, so all three see
//! identical bytes.

use crate::DataError;
use image::{DynamicImage, GrayImage};
use std::path::Path;

/// Side of the network input.
pub const INPUT_SIZE: u32 = 256;
/// Side of the output grid.
pub const GRID: f32 = 128.0;

/// Decode an image file (jpg, png, bmp, pgm …) of any colour type.
pub fn load_image(path: &Path) -> Result<DynamicImage, DataError> {
    let bytes =
        std::fs::read(path).map_err(|source| DataError::Io { path: path.display().to_string(), source })?;
    if bytes.is_empty() {
        return Err(DataError::Empty { path: path.display().to_string(), what: "empty file" });
    }
    image::load_from_memory(&bytes)
        .map_err(|source| DataError::Image { path: path.display().to_string(), source })
}

/// Grayscale of any image.
pub fn to_gray(img: &DynamicImage) -> GrayImage {
    img.to_luma8()
}

/// Resize a grayscale image to the network input: 256x256 u8, row-major.
pub fn to_frame(gray: &GrayImage) -> Vec<u8> {
    if gray.width() == INPUT_SIZE && gray.height() == INPUT_SIZE {
        return gray.as_raw().clone();
    }
    crate::resize::resize_gray(gray.as_raw(), gray.width(), gray.height(), INPUT_SIZE, INPUT_SIZE)
}

/// Load an image file straight to a frame; also returns the original `(width, height)`.
pub fn load_frame(path: &Path) -> Result<(Vec<u8>, u32, u32), DataError> {
    let img = load_image(path)?;
    let (w, h) = (img.width(), img.height());
    Ok((to_frame(&to_gray(&img)), w, h))
}
