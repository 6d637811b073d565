/// Reference nearest-neighbour x2 upsampling of a `[h, w, c]` tensor into `[2h, 2w, c]`.
/// The engine never materialises this tensor (the head conv reads through the fused
/// index mapping); the tests use it to prove the fusion exact.
pub fn upsample2x_s8(input: &[i8], h: usize, w: usize, c: usize, output: &mut [i8]) {
    for y in 0..2 * h {
        for x in 0..2 * w {
            for ch in 0..c {
                output[(y * 2 * w + x) * c + ch] = input[((y / 2) * w + x / 2) * c + ch];
            }
        }
    }
}
