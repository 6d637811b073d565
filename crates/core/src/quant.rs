//! Fixed-point requantization, rounding exactly like TFLite's
//! `MultiplyByQuantizedMultiplier` (gemmlowp double rounding) and CMSIS-NN's
//! `arm_nn_requantize` without `CMSIS_NN_USE_SINGLE_ROUNDING`.
//!
//! Invariant of the whole engine: a real value `r` is stored as int8 `q` with
//! `r = s · (q − Z)`; a conv accumulates `Σ (x − Zx) · w` in i32, adds the bias
//! (scale `sx·sw`) and maps to the output by `M = sx·sw / so = m · 2^shift`,
//! `m` a Q31 number in `[0.5, 1)`.

/// `(a · b · 2) >> 32` with round-to-nearest and saturation of the one overflowing case,
/// gemmlowp's `SaturatingRoundingDoublingHighMul`.
///
/// gemmlowp adds a sign-dependent nudge (`2^30`, or `1 − 2^30` for a negative product)
/// and divides by `2^31` truncating toward zero. For a negative product `p`, truncation
/// of `p + 1 − 2^30` equals the floor of `p + 1 − 2^30 + (2^31 − 1) = p + 2^30`, the same
/// expression as for a positive one, so one add and one arithmetic shift give exactly
/// gemmlowp's result (a few instructions on a Cortex-M7 instead of a branchy division).
/// The only result outside `i32` is `a = b = i32::MIN` (2^31), saturated to `i32::MAX`.
/// (The smallest possible `v`, from `i32::MIN · i32::MAX`, is `−2^31 + 1`.)
#[inline(always)]
pub fn saturating_rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
    // v is in [−2^31 + 1, 2^31] for every a, b: it wraps to i32::MIN exactly when it
    // is 2^31, so that one compare is the saturation (cheaper than a 64-bit min).
    let v = ((a as i64 * b as i64 + (1 << 30)) >> 31) as i32;
    if v == i32::MIN { i32::MAX } else { v }
}

/// `x / 2^exponent` rounded to nearest, ties away from zero (gemmlowp `RoundingDivideByPOT`).
/// `exponent` must be in `0..=31`.
///
/// gemmlowp rounds up when the remainder exceeds `mask / 2` (`+ 1` for negative `x`).
/// That is adding a nudge of `(mask + [x ≥ 0]) / 2` before the shift; the nudge is added
/// to the remainder only (in u32, where it cannot overflow) and the carry joins `x >> e`.
#[inline(always)]
pub fn rounding_divide_by_pot(x: i32, exponent: u32) -> i32 {
    let e = exponent & 31;
    let mask = ((1u64 << e) - 1) as u32;
    let nudge = (mask + (x >= 0) as u32) >> 1;
    (x >> e) + (((x as u32 & mask) + nudge) >> e) as i32
}

/// TFLite's `MultiplyByQuantizedMultiplier(x, multiplier, shift)`.
/// `shift` is in `-31..=30` (validated when a model is parsed).
#[inline(always)]
pub fn multiply_by_quantized_multiplier(x: i32, multiplier: i32, shift: i32) -> i32 {
    let left = shift.max(0) as u32;
    let right = shift.min(0).unsigned_abs();
    rounding_divide_by_pot(saturating_rounding_doubling_high_mul(x.wrapping_shl(left), multiplier), right)
}

/// Requantize an i32 accumulator to int8 with output zero point and clamp
/// (the clamp's lower end is the zero point when ReLU is fused).
#[inline(always)]
pub fn requantize(acc: i32, multiplier: i32, shift: i32, out_zp: i32, act_min: i32) -> i8 {
    let v = multiply_by_quantized_multiplier(acc, multiplier, shift).saturating_add(out_zp);
    // Saturate to int8 first (one SSAT on the Cortex-M), then the ReLU floor; no panic
    // path (clamp asserts its bounds). act_min is in −128..=127 for a valid model.
    v.clamp(-128, 127).max(act_min) as i8
}

/// TFLite's `QuantizeMultiplier`: a real multiplier as a Q31 mantissa and a power-of-two
/// exponent. Used by the exporter; here so that the writer and the validator agree.
pub fn quantize_multiplier(real: f64) -> (i32, i32) {
    if real == 0.0 || !real.is_finite() {
        return (0, 0);
    }
    let (q, mut shift) = libm::frexp(real);
    let mut q_fixed = libm::round(q * (1i64 << 31) as f64) as i64;
    if q_fixed == 1i64 << 31 {
        q_fixed /= 2;
        shift += 1;
    }
    if shift < -31 {
        return (0, 0);
    }
    if shift > 30 {
        return (i32::MAX, 30);
    }
    (q_fixed as i32, shift)
}

/// Whether `(multiplier, shift)` is a value [`quantize_multiplier`] can produce.
pub fn multiplier_is_valid(multiplier: i32, shift: i32) -> bool {
    (multiplier == 0 || multiplier >= 1 << 30) && (-31..=30).contains(&shift)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Straightforward 64-bit model of the same arithmetic, written independently
    /// from the gemmlowp formulation: exact product, then the two roundings spelt out.
    fn reference_64bit(x: i32, m: i32, shift: i32) -> i32 {
        let left = shift.max(0);
        let right = (-shift).max(0);
        let xs = (x as i64) << left;
        let xs = xs as i32 as i64; // TFLite's `x * (1 << left)` wraps in i32
        // High multiply of the doubled product: gemmlowp rounds half up for
        // non-negative products and half toward zero for negative ones.
        let p = xs * m as i64;
        let high = if p >= 0 { (p + (1 << 30)) >> 31 } else { -((-p + (1 << 30) - 1) >> 31) };
        let high = if x == i32::MIN && m == i32::MIN { i32::MAX as i64 } else { high };
        if right == 0 {
            return high as i32;
        }
        let d = 1i64 << right;
        let q = high.div_euclid(d);
        let r = high.rem_euclid(d);
        // round to nearest, ties away from zero
        let twice = 2 * r;
        let up = if high >= 0 { twice >= d } else { twice > d };
        (q + up as i64) as i32
    }

    /// gemmlowp's own formulations, as written there (nudge, truncating division; mask
    /// and threshold), to check the shorter forms above on every input.
    fn gemmlowp_srdhm(a: i32, b: i32) -> i32 {
        if a == i32::MIN && b == i32::MIN {
            return i32::MAX;
        }
        let ab = a as i64 * b as i64;
        let nudge: i64 = if ab >= 0 { 1 << 30 } else { 1 - (1 << 30) };
        ((ab + nudge) / (1i64 << 31)) as i32
    }

    fn gemmlowp_rounding_divide_by_pot(x: i32, exponent: u32) -> i32 {
        let mask = ((1i64 << exponent) - 1) as i32;
        let remainder = x & mask;
        let threshold = (mask >> 1) + (x < 0) as i32;
        (x >> exponent) + (remainder > threshold) as i32
    }

    #[test]
    fn short_forms_match_gemmlowp_at_the_edges() {
        let edges = [
            i32::MIN,
            i32::MIN + 1,
            -(1 << 30) - 1,
            -(1 << 30),
            -3,
            -2,
            -1,
            0,
            1,
            2,
            3,
            1 << 30,
            i32::MAX - 1,
            i32::MAX,
        ];
        for &a in &edges {
            for &b in &edges {
                assert_eq!(saturating_rounding_doubling_high_mul(a, b), gemmlowp_srdhm(a, b), "{a} {b}");
            }
            for e in 0..=31 {
                assert_eq!(rounding_divide_by_pot(a, e), gemmlowp_rounding_divide_by_pot(a, e), "{a} {e}");
            }
        }
    }

    #[test]
    fn golden_vectors_derived_by_hand() {
        // m = 2^30 is 0.5 in Q31. 100 · 0.5 = 50 exactly.
        assert_eq!(multiply_by_quantized_multiplier(100, 1 << 30, 0), 50);
        // 101 · 0.5 = 50.5: the doubling high mul nudges positive halves up → 51.
        assert_eq!(multiply_by_quantized_multiplier(101, 1 << 30, 0), 51);
        // −101 · 0.5: (−101·2^30 + 1 − 2^30) / 2^31 = −50.99…, truncated → −50.
        assert_eq!(multiply_by_quantized_multiplier(-101, 1 << 30, 0), -50);
        // 1000 · 0.5 · 2^-3 = 62.5: 500 / 8 = 62.5, ties away from zero → 63.
        assert_eq!(multiply_by_quantized_multiplier(1000, 1 << 30, -3), 63);
        assert_eq!(multiply_by_quantized_multiplier(-1000, 1 << 30, -3), -63);
        // 999 · 0.5 = 499.5 → 500 (high mul), / 8 = 62.5 → 63.
        assert_eq!(multiply_by_quantized_multiplier(999, 1 << 30, -3), 63);
        // 7 · 0.75 · 2^1 = 10.5: 14 · 0.75 = 10.5 → 11.
        assert_eq!(multiply_by_quantized_multiplier(7, 3 << 29, 1), 11);
        // The saturating corner case.
        assert_eq!(saturating_rounding_doubling_high_mul(i32::MIN, i32::MIN), i32::MAX);
        // rounding_divide_by_pot: −5 / 2 = −2.5 → −3 (away from zero); 5 / 2 → 3; 3 / 4 → 1.
        assert_eq!(rounding_divide_by_pot(-5, 1), -3);
        assert_eq!(rounding_divide_by_pot(5, 1), 3);
        assert_eq!(rounding_divide_by_pot(3, 2), 1);
        assert_eq!(rounding_divide_by_pot(-6, 2), -2); // −1.5 → −2
        // Requantize with zero point and ReLU clamp.
        assert_eq!(requantize(1000, 1 << 30, -3, -128, -128), -65);
        assert_eq!(requantize(-1000, 1 << 30, -3, -128, -128), -128);
        assert_eq!(requantize(1 << 20, 1 << 30, 0, 0, -128), 127);
    }

    #[test]
    fn quantize_multiplier_matches_tflite_examples() {
        // 0.5 = 0.5 · 2^0; 0.25 = 0.5 · 2^-1; 0.75 = 0.75 · 2^0; 3 = 0.75 · 2^2.
        assert_eq!(quantize_multiplier(0.5), (1 << 30, 0));
        assert_eq!(quantize_multiplier(0.25), (1 << 30, -1));
        assert_eq!(quantize_multiplier(0.75), (3 << 29, 0));
        assert_eq!(quantize_multiplier(3.0), (3 << 29, 2));
        assert_eq!(quantize_multiplier(0.0), (0, 0));
    }

    proptest! {
        #[test]
        fn srdhm_matches_gemmlowp(a in any::<i32>(), b in any::<i32>()) {
            prop_assert_eq!(saturating_rounding_doubling_high_mul(a, b), gemmlowp_srdhm(a, b));
        }

        #[test]
        fn rounding_divide_matches_gemmlowp(x in any::<i32>(), e in 0u32..=31) {
            prop_assert_eq!(rounding_divide_by_pot(x, e), gemmlowp_rounding_divide_by_pot(x, e));
        }

        #[test]
        fn matches_straightforward_64bit(x in any::<i32>(), m in (1i32 << 30)..=i32::MAX, shift in -31i32..=0) {
            prop_assert_eq!(multiply_by_quantized_multiplier(x, m, shift), reference_64bit(x, m, shift));
        }

        #[test]
        fn matches_64bit_with_left_shift(x in -(1i32 << 20)..(1i32 << 20), m in (1i32 << 30)..=i32::MAX, shift in 0i32..=10) {
            prop_assert_eq!(multiply_by_quantized_multiplier(x, m, shift), reference_64bit(x, m, shift));
        }

        #[test]
        fn quantized_multiplier_is_close(real in 1e-6f64..100.0) {
            let (m, s) = quantize_multiplier(real);
            prop_assert!(multiplier_is_valid(m, s));
            let back = m as f64 / (1u64 << 31) as f64 * libm::pow(2.0, s as f64);
            prop_assert!(((back - real) / real).abs() < 1e-9);
        }
    }
}
