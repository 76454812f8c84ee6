//! Procedural surface textures, evaluated at the hit point's surface coordinates `(u, v)` in metres
//! (see [`super::scene::Hit::uv`]). Everything is a pure function of `(u, v)` and the material's
//! seed, so every camera sees the same albedo at the same world point.

use super::preset::Rgb;

/// A surface pattern.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pattern {
    /// Painted: one colour with faint (±1.5 %) paint noise — the project's textureless regions.
    Plain,
    /// Planks along `u` with per-plank tone and grain.
    Wood,
    /// Square tiles with per-tile tone and grout lines.
    Tiles,
    /// Alternating stripes with a dot motif.
    Wallpaper,
    /// Multi-octave value noise blending two colours, with speckles.
    Noise,
    /// Bands of irregular colour across `u` or `v`.
    Stripes,
}

/// A surface's appearance: a pattern, its colours (linear RGB), feature size and seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    pub pattern: Pattern,
    /// Main, secondary and accent (grout, motif, speckle) colours.
    pub colors: [Rgb; 3],
    /// Feature size in metres (plank width, tile size, stripe period, noise cell).
    pub scale_m: f64,
    /// Whether the pattern runs along `v` instead of `u` (stripes, planks).
    pub transposed: bool,
    pub seed: u32,
}

impl Material {
    /// Albedo (linear RGB) at surface coordinates `(u, v)` metres.
    pub fn albedo(&self, u: f64, v: f64) -> Rgb {
        let (u, v) = if self.transposed { (v, u) } else { (u, v) };
        let [c0, c1, c2] = self.colors;
        let s = self.scale_m;
        let seed = self.seed;
        match self.pattern {
            Pattern::Plain => {
                // Roller-paint noise: mostly fine, a little medium scale.
                let n = 0.7 * (fbm(u / 0.02, v / 0.02, 2, seed) - 0.5) + 0.3 * (fbm(u / 0.3, v / 0.3, 2, seed ^ 7) - 0.5);
                mul(c0, 1.0 + 0.03 * n)
            }
            Pattern::Wood => {
                let row = floor(v / s);
                let plank_len = 4.0 * s + 1.0;
                let offset = hash01(row as i64, 0, seed) * plank_len;
                let col = floor((u + offset) / plank_len);
                let tone = hash01(row as i64, col as i64, seed ^ 0x55);
                let local_v = v / s - row;
                let local_u = (u + offset) / plank_len - col;
                let warp = fbm(u / (0.4 * s), v / (0.2 * s), 3, seed ^ 0x99);
                let grain = 0.5 + 0.5 * (std::f64::consts::TAU * (local_v * 5.0 + 2.5 * warp)).sin();
                let base = mix(c0, c1, tone);
                let edge = local_v.min(1.0 - local_v) * s < 0.003 || local_u.min(1.0 - local_u) * plank_len < 0.003;
                if edge { mul(base, 0.45) } else { mul(base, 0.78 + 0.22 * grain) }
            }
            Pattern::Tiles => {
                let (iu, iv) = (floor(u / s), floor(v / s));
                let (fu, fv) = (u / s - iu, v / s - iv);
                let grout = 0.012 / s;
                if fu < grout || fv < grout {
                    return mul(c2, 0.9 + 0.2 * fbm(u / 0.01, v / 0.01, 1, seed));
                }
                let tone = hash01(iu as i64, iv as i64, seed);
                let base = mix(c0, c1, if tone < 0.5 { 0.2 * tone } else { 0.6 + 0.4 * tone });
                mul(base, 0.9 + 0.2 * fbm(u / (0.3 * s), v / (0.3 * s), 2, seed ^ 3))
            }
            Pattern::Wallpaper => {
                let stripe = (floor(u / s) as i64).rem_euclid(2) == 0;
                let base = if stripe { c0 } else { c1 };
                let period = 0.5 * s;
                let (cu, cv) = (u / period - floor(u / period) - 0.5, v / period - floor(v / period) - 0.5);
                let dot = cu * cu + cv * cv < 0.06;
                let fine = 0.92 + 0.16 * fbm(u / 0.015, v / 0.015, 1, seed);
                mul(if dot { c2 } else { base }, fine)
            }
            Pattern::Noise => {
                let n = fbm(u / s, v / s, 5, seed);
                let t = ((n - 0.5) * 2.2 + 0.5).clamp(0.0, 1.0);
                let speck = cell_value(u, v, 0.02, seed ^ 0x1234) > 0.94;
                if speck { c2 } else { mix(c0, c1, t) }
            }
            Pattern::Stripes => {
                let k = floor(u / s) as i64;
                let f = u / s - k as f64;
                let pick = hash01(k, 17, seed);
                let base = if pick < 0.4 { c0 } else if pick < 0.8 { c1 } else { c2 };
                // A narrow line of the next colour inside some bands, so band widths vary.
                let line = f > 0.8 && hash01(k, 3, seed) < 0.5;
                let fine = 0.94 + 0.12 * fbm(u / 0.03, v / 0.03, 1, seed);
                mul(if line { mix(base, c2, 0.6) } else { base }, fine)
            }
        }
    }
}

fn mix(a: Rgb, b: Rgb, t: f64) -> Rgb {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

fn mul(a: Rgb, s: f64) -> Rgb {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// A well-mixed 64-bit hash of a lattice point and a seed (SplitMix64 finaliser).
pub(crate) fn hash(a: i64, b: i64, seed: u32) -> u64 {
    let mut z = (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F).rotate_left(31)
        ^ (u64::from(seed)).wrapping_mul(0x1656_67B1_9E37_79F9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Uniform in `[0, 1)` from a lattice point.
pub(crate) fn hash01(a: i64, b: i64, seed: u32) -> f64 {
    (hash(a, b, seed) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// `x.floor()` without a libm call: the baseline x86-64 target has no rounding instruction
/// (SSE4.1 `roundsd`), so `f64::floor` is a function call, and the patterns call it at every
/// sub-pixel ray. Exact for `|x| < 2⁶³`; texture coordinates are far smaller.
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64; // rounds towards zero
    if t > x { t - 1.0 } else { t }
}

/// `(⌊x⌋, x − ⌊x⌋)` for the noise lattice, with no float → integer conversion at all (Rust's
/// saturating `as` casts cost several instructions each): adding 1.5·2⁵² rounds `x` to an integer
/// that then sits, in two's complement, in the low bits of the sum's mantissa. Exact for
/// `|x| < 2³¹`; noise coordinates (metres over centimetre cells) stay far below that.
fn floor_split(x: f64) -> (i32, f64) {
    const ROUNDER: f64 = 6_755_399_441_055_744.0; // 1.5 · 2⁵²
    let biased = x + ROUNDER;
    let (mut cell, mut corner) = (biased.to_bits() as i32, biased - ROUNDER); // round(x), twice
    if corner > x {
        cell -= 1;
        corner -= 1.0;
    }
    (cell, x - corner)
}

/// The value of value-noise lattice point `(a, b)` in `[0, 1)`, for a `seed` already mixed by
/// [`fbm`]: a much cheaper hash than [`hash`] (32-bit: one multiply per coordinate, then one
/// xorshift-multiply round, whose high bits — the ones that matter in the value — are well
/// mixed), plenty for noise, which samples it four times per octave and is averaged over octaves
/// and sub-pixel rays.
fn lattice(a: i32, b: i32, seed: u32) -> f64 {
    let h = (a as u32).wrapping_mul(0x9E37_79B1) ^ (b as u32).wrapping_mul(0x85EB_CA77) ^ seed;
    let h = (h ^ (h >> 15)).wrapping_mul(0x2C1B_3C6D);
    f64::from(h) * (1.0 / 4_294_967_296.0)
}

/// A value in `[0, 1)` per square cell of side `cell_m` metres (like [`hash01`] of the cell, but
/// with the cheap lattice hash, for patterns evaluated at every sub-pixel ray).
fn cell_value(u: f64, v: f64, cell_m: f64, seed: u32) -> f64 {
    lattice(floor_split(u / cell_m).0, floor_split(v / cell_m).0, seed.wrapping_mul(0xC2B2_AE3D))
}

/// Smoothly interpolated lattice noise in `[0, 1]`.
fn value_noise(u: f64, v: f64, seed: u32) -> f64 {
    let ((a, fu), (b, fv)) = (floor_split(u), floor_split(v));
    let (su, sv) = (fu * fu * (3.0 - 2.0 * fu), fv * fv * (3.0 - 2.0 * fv));
    let n00 = lattice(a, b, seed);
    let n10 = lattice(a.wrapping_add(1), b, seed);
    let n01 = lattice(a, b.wrapping_add(1), seed);
    let n11 = lattice(a.wrapping_add(1), b.wrapping_add(1), seed);
    let top = n00 + (n10 - n00) * su;
    let bottom = n01 + (n11 - n01) * su;
    top + (bottom - top) * sv
}

/// Fractal sum of `octaves` value-noise octaves, normalised to `[0, 1]`.
fn fbm(u: f64, v: f64, octaves: u32, seed: u32) -> f64 {
    let (mut sum, mut amp, mut total, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        let octave_seed = seed.wrapping_add(o.wrapping_mul(0x9E37)).wrapping_mul(0xC2B2_AE3D);
        sum += amp * value_noise(u * f, v * f, octave_seed);
        total += amp;
        amp *= 0.5;
        f *= 2.03;
    }
    sum / total
}

#[cfg(test)]
mod tests {
    use super::*;

    fn material(pattern: Pattern) -> Material {
        Material {
            pattern,
            colors: [[0.8, 0.6, 0.4], [0.3, 0.4, 0.5], [0.1, 0.1, 0.1]],
            scale_m: 0.2,
            transposed: false,
            seed: 42,
        }
    }

    /// Standard deviation of the albedo's green channel over a 1 m × 1 m patch sampled at 1 cm.
    fn spread(m: &Material) -> f64 {
        let vals: Vec<f64> =
            (0..100).flat_map(|i| (0..100).map(move |j| (i as f64 * 0.01, j as f64 * 0.01))).map(|(u, v)| m.albedo(u, v)[1]).collect();
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        (vals.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / vals.len() as f64).sqrt()
    }

    #[test]
    fn plain_paint_is_faint_and_patterns_are_textured() {
        let plain = spread(&material(Pattern::Plain));
        assert!(plain > 1e-4 && plain < 0.01, "paint noise should be faint but present: {plain}");
        for p in [Pattern::Wood, Pattern::Tiles, Pattern::Wallpaper, Pattern::Noise, Pattern::Stripes] {
            let s = spread(&material(p));
            assert!(s > 0.03, "{p:?} should carry texture: {s}");
        }
    }

    #[test]
    fn albedo_is_a_pure_function_in_range() {
        for p in [Pattern::Plain, Pattern::Wood, Pattern::Tiles, Pattern::Wallpaper, Pattern::Noise, Pattern::Stripes] {
            let m = material(p);
            for k in 0..500 {
                let (u, v) = (k as f64 * 0.37 - 90.0, k as f64 * 0.11 - 20.0);
                let a = m.albedo(u, v);
                assert_eq!(a, m.albedo(u, v));
                assert!(a.iter().all(|c| (0.0..=1.2).contains(c)), "{p:?} {a:?}");
            }
        }
    }

    #[test]
    fn fast_floor_is_floor() {
        for x in [-3.5, -3.0, -2.999_999, -1e-300, -0.0, 0.0, 1e-300, 0.5, 1.0, 7.25, 1e15 + 0.5, -1e15 - 0.5, 4.5e15] {
            assert_eq!(floor(x), x.floor(), "{x}");
        }
        for k in -2000..2000 {
            let x = k as f64 * 0.013_7;
            assert_eq!(floor(x), x.floor(), "{x}");
        }
    }

    #[test]
    fn floor_split_is_floor_and_fraction() {
        for k in -40_000..40_000 {
            let x = k as f64 * 0.031_3 + 0.000_7;
            let (cell, frac) = floor_split(x);
            assert_eq!(f64::from(cell), x.floor(), "{x}");
            assert_eq!(frac, x - x.floor(), "{x}");
        }
        for x in [-2.5, -2.0, -1.5, -0.5, -0.0, 0.0, 0.5, 1.5, 2.5, -1e-300, 1e-300, 0.999_999_999_999_999_9, -2e9, 2e9 + 0.5] {
            let (cell, frac) = floor_split(x);
            assert_eq!((f64::from(cell), frac), (x.floor(), x - x.floor()), "{x}");
        }
    }

    #[test]
    fn lattice_values_are_spread_evenly() {
        let vals: Vec<f64> = (-50..50).flat_map(|a| (-50..50).map(move |b| lattice(a, b, 7))).collect();
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        let mut bins = [0usize; 10];
        for v in &vals {
            bins[(v * 10.0) as usize] += 1;
        }
        assert!(bins.iter().all(|&n| (900..1100).contains(&n)), "{bins:?}");
        // Neighbours (which value noise interpolates between) are uncorrelated, also across
        // neighbouring seeds once mixed as `fbm` mixes them.
        let centred = |a: i32, b: i32, seed: u32| lattice(a, b, seed.wrapping_mul(0xC2B2_AE3D)) - 0.5;
        let pairs = (-50..50).flat_map(|a| (-50..50).map(move |b| (a, b)));
        let n = 10_000.0;
        let right = pairs.clone().map(|(a, b)| centred(a, b, 7) * centred(a + 1, b, 7)).sum::<f64>() / n;
        let up = pairs.clone().map(|(a, b)| centred(a, b, 7) * centred(a, b + 1, 7)).sum::<f64>() / n;
        let diagonal = pairs.clone().map(|(a, b)| centred(a, b, 7) * centred(a + 1, b + 1, 7)).sum::<f64>() / n;
        let seeds = pairs.map(|(a, b)| centred(a, b, 7) * centred(a, b, 8)).sum::<f64>() / n;
        // Variance is 1/12 ≈ 0.083; the sampling error of these means is ≈ 0.0008.
        for c in [right, up, diagonal, seeds] {
            assert!(c.abs() < 0.004, "correlation {c} (right {right}, up {up}, diagonal {diagonal}, seeds {seeds})");
        }
        assert_ne!(lattice(3, 4, 1), lattice(3, 4, 2));
        assert_ne!(lattice(3, 4, 1), lattice(4, 3, 1));
    }

    #[test]
    fn value_noise_is_continuous_across_cells() {
        let (a, b) = (value_noise(2.999_999, 5.5, 1), value_noise(3.000_001, 5.5, 1));
        assert!((a - b).abs() < 1e-4);
    }
}
