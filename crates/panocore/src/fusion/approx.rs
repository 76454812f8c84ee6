//! `ln` and `exp` for `f32` as short branch-free polynomials: the fusion takes one of each per
//! pixel, and the standard library's calls into libm (one call per value, never vectorised)
//! cost more than the rest of the fusion's per-pixel work. Both are within a few ulps of the
//! standard library's over the range fusion uses (tested below).

use std::f32::consts::LN_2;

/// Natural logarithm of a positive, finite, normal `x`.
#[inline]
pub fn ln(x: f32) -> f32 {
    // x = m · 2^e with m in [√½, √2): ln x = e·ln 2 + ln m, and ln m = 2 atanh(s) with
    // s = (m − 1)/(m + 1), |s| ≤ 0.172, whose odd series converges to f32 precision by s⁹.
    let bits = x.to_bits();
    // Move m's range to [√½, √2) by borrowing from the exponent: add the bits of (1 − √½).
    let shifted = bits.wrapping_add(0x3f80_0000 - 0x3f35_04f3);
    let e = (shifted >> 23) as i32 - 127;
    let m = f32::from_bits((shifted & 0x007f_ffff) + 0x3f35_04f3);
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series = 2.0 + s2 * (2.0 / 3.0 + s2 * (2.0 / 5.0 + s2 * (2.0 / 7.0 + s2 * (2.0 / 9.0))));
    e as f32 * LN_2 + s * series
}

/// `e^x`, for `x` in about ±87 (beyond it the result saturates to 0 or a huge finite value).
#[inline]
pub fn exp(x: f32) -> f32 {
    // e^x = 2^k · e^r with k = round(x / ln 2) and |r| ≤ ln 2 / 2; e^r by its Taylor series to
    // r⁷ (error below 2e-8).
    let x = x.clamp(-87.0, 88.0);
    // Round to nearest by adding and removing 1.5 · 2²³ (f32 keeps no fraction there): `round`
    // is a libm call on baseline x86-64.
    const ROUND: f32 = 12_582_912.0;
    let k = (x * std::f32::consts::LOG2_E + ROUND) - ROUND;
    // ln 2 split into a part exact in f32 and the rest, so that r keeps its low bits.
    let r = (x - k * 0.693_145_75) - k * 1.428_606_8e-6;
    let p = 1.0
        + r * (1.0
            + r * (1.0 / 2.0
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    let scale = f32::from_bits(((k as i32 + 127) as u32) << 23);
    p * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_matches_the_standard_library() {
        // Depths and inverse depths from millimetres to kilometres, and every mantissa region.
        let mut worst = 0f32;
        let mut x = 1e-4f32;
        while x < 1e5 {
            let (a, b) = (ln(x), x.ln());
            worst = worst.max((a - b).abs() / b.abs().max(1.0));
            x *= 1.000_37;
        }
        assert!(worst < 3e-7, "worst error {worst}");
        assert_eq!(ln(1.0), 0.0);
    }

    #[test]
    fn exp_matches_the_standard_library() {
        let mut worst = 0f32;
        let mut x = -30.0f32;
        while x < 30.0 {
            let (a, b) = (exp(x), x.exp());
            worst = worst.max((a / b - 1.0).abs());
            x += 0.000_731;
        }
        assert!(worst < 5e-7, "worst relative error {worst}");
        assert!(exp(-200.0) >= 0.0 && exp(-200.0) < 1e-37);
        assert!(exp(200.0).is_finite());
        assert!((exp(ln(3.7)) - 3.7).abs() < 1e-5);
    }
}
