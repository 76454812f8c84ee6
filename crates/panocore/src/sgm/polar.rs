//! The polar rule: rows whose |latitude| exceeds the limit are invalid (near the poles the
//! parallax of a vertical rig vanishes), and the top polar band is not matched at all (see
//! `sgm` § Polar rows).

use std::f64::consts::PI;

/// Rows outside the polar limit (`|latitude| > limit`) of an image `h` rows high.
pub fn row_is_polar(y: usize, h: usize, polar_limit_deg: f64) -> bool {
    let lat = PI / 2.0 - (y as f64 + 0.5) * PI / h as f64;
    lat.abs() > polar_limit_deg.to_radians()
}

/// The first bottom row that is matched: the rows above it, the top polar band, take no part in
/// matching; `h − 1` where every row is polar.
pub fn first_matched_row(h: usize, polar_limit_deg: f64) -> usize {
    (0..h).find(|&y| !row_is_polar(y, h, polar_limit_deg)).unwrap_or(h).min(h.saturating_sub(1))
}
