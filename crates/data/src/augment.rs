//! Augmentations that move the image and its labels together.

use crate::Line;
use crate::labels::clip_segment;
use image::GrayImage;
use rand::Rng;

/// Mirror a square `side × side` frame left-right in place.
pub fn flip_frame_h(frame: &mut [u8], side: usize) {
    for row in frame.chunks_exact_mut(side) {
        row.reverse();
    }
}

/// Mirror a square frame top-bottom in place.
pub fn flip_frame_v(frame: &mut [u8], side: usize) {
    for y in 0..side / 2 {
        let (top, bottom) = frame.split_at_mut((side - 1 - y) * side);
        top[y * side..(y + 1) * side].swap_with_slice(&mut bottom[..side]);
    }
}

/// Mirror grid segments: x → size − x.
pub fn flip_lines_h(lines: &mut [Line], size: f32) {
    for l in lines {
        l[0] = size - l[0];
        l[2] = size - l[2];
    }
}

/// Mirror grid segments: y → size − y.
pub fn flip_lines_v(lines: &mut [Line], size: f32) {
    for l in lines {
        l[1] = size - l[1];
        l[3] = size - l[3];
    }
}

/// A random crop covering `min_frac..=1` of each side; labels are translated and
/// clipped to it (pieces shorter than 2 pixels are dropped).
pub fn random_crop(
    img: &GrayImage,
    lines: &[Line],
    min_frac: f32,
    rng: &mut impl Rng,
) -> (GrayImage, Vec<Line>) {
    let (w, h) = (img.width(), img.height());
    let cw = ((w as f32 * rng.random_range(min_frac..=1.0)) as u32).clamp(1, w);
    let ch = ((h as f32 * rng.random_range(min_frac..=1.0)) as u32).clamp(1, h);
    let x0 = rng.random_range(0..=w - cw);
    let y0 = rng.random_range(0..=h - ch);
    let crop = image::imageops::crop_imm(img, x0, y0, cw, ch).to_image();
    let (fx, fy) = (x0 as f32, y0 as f32);
    let lines = lines
        .iter()
        .filter_map(|l| clip_segment([l[0] - fx, l[1] - fy, l[2] - fx, l[3] - fy], cw as f32, ch as f32))
        .filter(|l| (l[2] - l[0]).hypot(l[3] - l[1]) >= 2.0)
        .collect();
    (crop, lines)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flips_are_involutions_and_move_labels_with_pixels() {
        let mut f: Vec<u8> = (0..16).collect();
        flip_frame_h(&mut f, 4);
        assert_eq!(&f[..4], &[3, 2, 1, 0]);
        flip_frame_v(&mut f, 4);
        assert_eq!(&f[..4], &[15, 14, 13, 12]);
        let mut l = vec![[1.0, 2.0, 3.0, 4.0]];
        flip_lines_h(&mut l, 128.0);
        assert_eq!(l[0], [127.0, 2.0, 125.0, 4.0]);
        flip_lines_v(&mut l, 128.0);
        assert_eq!(l[0], [127.0, 126.0, 125.0, 124.0]);
    }
}
