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

/// Decode an image file (jpg, png, bmp, pgm …) of any colour type. A truncated JPEG is
/// an error ([`DataError::TruncatedJpeg`]).
pub fn load_image(path: &Path) -> Result<DynamicImage, DataError> {
    decode_image(path, false).map(|d| d.image)
}

/// A decoded image and whether it is the partial decode of a truncated file.
#[derive(Debug, Clone)]
pub struct Decoded {
    /// The pixels (a truncated JPEG's missing part as the decoder fills it).
    pub image: DynamicImage,
    /// The file was truncated and `allow_partial` kept its partial decode.
    pub partial: bool,
}

/// Decode an image file; a truncated JPEG is an error unless `allow_partial`.
pub fn decode_image(path: &Path, allow_partial: bool) -> Result<Decoded, DataError> {
    let name = || path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| DataError::Io { path: name(), source })?;
    if bytes.is_empty() {
        return Err(DataError::Empty { path: name(), what: "empty file" });
    }
    // Decode first: a file that is no image at all says so, not that it is truncated.
    let image =
        image::load_from_memory(&bytes).map_err(|source| DataError::Image { path: name(), source })?;
    let partial = is_truncated_jpeg(&bytes);
    if partial && !allow_partial {
        return Err(DataError::TruncatedJpeg { path: name() });
    }
    Ok(Decoded { image, partial })
}

/// Whether `bytes` are a JPEG without an end-of-image marker (FF D9) after its last
/// start-of-scan (FF DA). Entropy-coded data cannot hold FF DA (an FF there is stuffed
/// as FF 00), so the last FF DA is the last scan's, also when an EXIF thumbnail with
/// its own markers comes first.
fn is_truncated_jpeg(bytes: &[u8]) -> bool {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return false;
    }
    let marker = |m: u8| move |w: &[u8]| w == [0xFF, m];
    match bytes.windows(2).rposition(marker(0xDA)) {
        Some(sos) => !bytes[sos..].windows(2).any(marker(0xD9)),
        None => true,
    }
}

/// Grayscale of any image.
pub fn to_gray(img: &DynamicImage) -> GrayImage {
    img.to_luma8()
}

/// Resize a grayscale image to the network input: 256x256 u8, row-major.
pub fn to_frame(gray: &GrayImage) -> Vec<u8> {
    to_frame_sized(gray, (INPUT_SIZE as usize, INPUT_SIZE as usize))
}

/// Resize a grayscale image to a model's input of `(height, width)`, u8 row-major (the
/// format takes the input size from the model; the shipped models take 256x256).
pub fn to_frame_sized(gray: &GrayImage, (h, w): (usize, usize)) -> Vec<u8> {
    let (w, h) = (w as u32, h as u32);
    if gray.width() == w && gray.height() == h {
        return gray.as_raw().clone();
    }
    crate::resize::resize_gray(gray.as_raw(), gray.width(), gray.height(), w, h)
}

/// Load an image file straight to a frame; also returns the original `(width, height)`.
pub fn load_frame(path: &Path) -> Result<(Vec<u8>, u32, u32), DataError> {
    let img = load_image(path)?;
    let (w, h) = (img.width(), img.height());
    Ok((to_frame(&to_gray(&img)), w, h))
}

#[cfg(test)]
mod truncation_tests {
    use super::*;

    /// A 64x48 JPEG of a gradient, as bytes.
    fn jpeg() -> Vec<u8> {
        let img = GrayImage::from_fn(64, 48, |x, y| image::Luma([(x * 3 + y * 2) as u8]));
        let mut out = std::io::Cursor::new(Vec::new());
        DynamicImage::ImageLuma8(img).write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
        out.into_inner()
    }

    #[test]
    fn a_truncated_jpeg_is_an_error_naming_the_file_unless_partial_is_allowed() {
        let dir = std::env::temp_dir().join(format!("milsd-trunc-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bytes = jpeg();
        let (whole, cut) = (dir.join("whole.jpg"), dir.join("cut.jpg"));
        std::fs::write(&whole, &bytes).unwrap();
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        assert!(!decode_image(&whole, false).unwrap().partial);
        let err = load_image(&cut).unwrap_err().to_string();
        assert!(err.contains("cut.jpg") && err.contains("truncated JPEG"), "{err}");
        let partial = decode_image(&cut, true).unwrap();
        assert!(partial.partial);
        assert_eq!((partial.image.width(), partial.image.height()), (64, 48));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_end_marker_must_follow_the_last_scan() {
        // SOI, an APP1 holding a thumbnail's SOS…EOI, the main SOS, data, no EOI.
        let thumb = [0xFF, 0xD8, 0xFF, 0xE1, 0xFF, 0xDA, 1, 2, 0xFF, 0xD9, 0xFF, 0xDA, 3, 4, 0xFF, 0x00];
        assert!(is_truncated_jpeg(&thumb));
        let mut closed = thumb.to_vec();
        closed.extend([0xFF, 0xD9]);
        assert!(!is_truncated_jpeg(&closed));
        assert!(!is_truncated_jpeg(b"\\x89PNG not a jpeg"));
    }
}
