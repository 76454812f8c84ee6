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
                let row = (v / s).floor();
                let plank_len = 4.0 * s + 1.0;
                let offset = hash01(row as i64, 0, seed) * plank_len;
                let col = ((u + offset) / plank_len).floor();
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
                let (iu, iv) = ((u / s).floor(), (v / s).floor());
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
                let stripe = ((u / s).floor() as i64).rem_euclid(2) == 0;
                let base = if stripe { c0 } else { c1 };
                let period = 0.5 * s;
                let (cu, cv) = (u / period - (u / period).floor() - 0.5, v / period - (v / period).floor() - 0.5);
                let dot = cu * cu + cv * cv < 0.06;
                let fine = 0.92 + 0.16 * fbm(u / 0.015, v / 0.015, 1, seed);
                mul(if dot { c2 } else { base }, fine)
            }
            Pattern::Noise => {
                let n = fbm(u / s, v / s, 5, seed);
                let t = ((n - 0.5) * 2.2 + 0.5).clamp(0.0, 1.0);
                let speck = hash01((u / 0.02).floor() as i64, (v / 0.02).floor() as i64, seed ^ 0x1234) > 0.94;
                if speck { c2 } else { mix(c0, c1, t) }
            }
            Pattern::Stripes => {
                let k = (u / s).floor() as i64;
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

/// Smoothly interpolated lattice noise in `[0, 1]`.
fn value_noise(u: f64, v: f64, seed: u32) -> f64 {
    let (iu, iv) = (u.floor(), v.floor());
    let (fu, fv) = (u - iu, v - iv);
    let (su, sv) = (fu * fu * (3.0 - 2.0 * fu), fv * fv * (3.0 - 2.0 * fv));
    let (a, b) = (iu as i64, iv as i64);
    let n00 = hash01(a, b, seed);
    let n10 = hash01(a + 1, b, seed);
    let n01 = hash01(a, b + 1, seed);
    let n11 = hash01(a + 1, b + 1, seed);
    let top = n00 + (n10 - n00) * su;
    let bottom = n01 + (n11 - n01) * su;
    top + (bottom - top) * sv
}

/// Fractal sum of `octaves` value-noise octaves, normalised to `[0, 1]`.
fn fbm(u: f64, v: f64, octaves: u32, seed: u32) -> f64 {
    let (mut sum, mut amp, mut total, mut f) = (0.0, 1.0, 0.0, 1.0);
    for o in 0..octaves {
        sum += amp * value_noise(u * f, v * f, seed.wrapping_add(o.wrapping_mul(0x9E37)));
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
    fn value_noise_is_continuous_across_cells() {
        let (a, b) = (value_noise(2.999_999, 5.5, 1), value_noise(3.000_001, 5.5, 1));
        assert!((a - b).abs() < 1e-4);
    }
}
