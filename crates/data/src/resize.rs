//! The triangle-filter (bilinear) resize of a grayscale image, bit-identical to
//! `image::imageops::resize(…, FilterType::Triangle)` for `Luma<u8>`, but for the one
//! channel only. `image` samples four f32 channels per pixel through generic pixel
//! accessors, which made the resize a large part of `milsd detect`'s time (README,
//! Memory and speed); here the vertical pass runs over whole rows, which the compiler
//! vectorises. The
//! arithmetic is `image`'s, operation for operation (same taps and weights, the same
//! order of f32 multiply-adds from 0.0, the same clamp and rounding), so the frames —
//! and with them what the shipped models were trained on — do not change; the tests
//! compare the two on random sizes and contents.

/// The source taps of one output coordinate: `weights[i]` applies to `left + i`.
struct Taps {
    left: usize,
    weights: Vec<f32>,
}

/// `image`'s tap computation for resizing `src` samples to `dst` with the triangle
/// kernel (support 1, widened by the ratio when shrinking).
fn taps(src: u32, dst: u32) -> Vec<Taps> {
    let ratio = src as f32 / dst as f32;
    let sratio = if ratio < 1.0 { 1.0 } else { ratio };
    let support = sratio;
    (0..dst)
        .map(|out| {
            let input = (out as f32 + 0.5) * ratio;
            let left = ((input - support).floor() as i64).clamp(0, src as i64 - 1);
            let right = ((input + support).ceil() as i64).clamp(left + 1, src as i64);
            let input = input - 0.5;
            let mut weights: Vec<f32> =
                (left..right).map(|i| triangle((i as f32 - input) / sratio)).collect();
            let sum = weights.iter().fold(0.0f32, |s, &w| s + w);
            for w in &mut weights {
                *w /= sum;
            }
            Taps { left: left as usize, weights }
        })
        .collect()
}

fn triangle(x: f32) -> f32 {
    if x.abs() < 1.0 { 1.0 - x.abs() } else { 0.0 }
}

/// Resize `pixels` (`width` × `height`, row-major) to `new_width` × `new_height`:
/// a vertical pass to f32 rows, then a horizontal pass rounded to u8.
pub fn resize_gray(pixels: &[u8], width: u32, height: u32, new_width: u32, new_height: u32) -> Vec<u8> {
    let (w, h) = (width as usize, height as usize);
    if w == 0 || h == 0 || pixels.len() < w * h {
        return vec![0; new_width as usize * new_height as usize];
    }
    let mut rows = vec![0.0f32; w * new_height as usize];
    for (row, t) in rows.chunks_exact_mut(w).zip(taps(height, new_height)) {
        for (i, &wt) in t.weights.iter().enumerate() {
            let src = &pixels[(t.left + i) * w..(t.left + i + 1) * w];
            for (acc, &p) in row.iter_mut().zip(src) {
                *acc += p as f32 * wt;
            }
        }
    }
    let columns = taps(width, new_width);
    let mut out = Vec::with_capacity(new_width as usize * new_height as usize);
    for row in rows.chunks_exact(w) {
        for t in &columns {
            let src = &row[t.left..t.left + t.weights.len()];
            let v = src.iter().zip(&t.weights).fold(0.0f32, |acc, (&p, &wt)| acc + p * wt);
            out.push(v.clamp(0.0, 255.0).round() as u8);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, imageops::FilterType};
    use proptest::prelude::*;

    fn with_image(pixels: &[u8], w: u32, h: u32, nw: u32, nh: u32) -> Vec<u8> {
        let img = GrayImage::from_raw(w, h, pixels.to_vec()).unwrap();
        image::imageops::resize(&img, nw, nh, FilterType::Triangle).into_raw()
    }

    #[test]
    fn equals_image_on_a_camera_frame() {
        // 640x480 → 256x256, the York Urban case, with structure at every scale.
        let (w, h) = (640u32, 480u32);
        let pixels: Vec<u8> =
            (0..w * h).map(|i| ((i % w) * 7 + (i / w) * 13 + i.wrapping_mul(i) % 251) as u8).collect();
        assert_eq!(resize_gray(&pixels, w, h, 256, 256), with_image(&pixels, w, h, 256, 256));
    }

    proptest! {
        #[test]
        fn equals_image_on_random_sizes(
            (w, h, pixels) in (1u32..90, 1u32..90).prop_flat_map(|(w, h)| (Just(w), Just(h), proptest::collection::vec(any::<u8>(), (w * h) as usize))),
            nw in 1u32..70,
            nh in 1u32..70,
        ) {
            prop_assert_eq!(resize_gray(&pixels, w, h, nw, nh), with_image(&pixels, w, h, nw, nh));
        }
    }
}
