//! The network scaled by a smooth grid of local scales — the "local alignment" family (a grid of
//! per-tile median log-offsets between SGM and the network, interpolated bilinearly). Kept as a
//! measured alternative to [`super::anchored`]: it aligns the network locally but knows nothing of
//! image edges, and a tile's median is only as robust as its count of anchors.

use crate::fusion::median::{FusionParams, median_scale};
use crate::stats::median;
use crate::geometry::Equirect;
use crate::Result;

/// Fused depth (metres) by a `cols × rows` grid of median log-offsets; SGM's confident pixels keep
/// SGM's depth. Tiles without anchors take the mean of their neighbours (repeated until filled).
///
/// # Errors
/// As [`median_scale`].
pub fn local_grid_fusion(
    size: Equirect,
    network_inv_depth: &[f32],
    sgm_depth_m: &[f32],
    sgm_confidence: &[f32],
    cols: usize,
    rows: usize,
    params: &FusionParams,
) -> Result<Vec<f32>> {
    let scale = median_scale(network_inv_depth, sgm_depth_m, sgm_confidence, params)?;
    let (w, h) = (size.width(), size.height());
    let g: Vec<f32> = network_inv_depth.iter().map(|&q| -(q * scale.scale).ln()).collect();
    let anchor = |i: usize| sgm_depth_m[i].is_finite() && sgm_depth_m[i] > 0.0 && sgm_confidence[i] >= params.min_confidence && g[i].is_finite();
    let mut tiles: Vec<Vec<f32>> = vec![Vec::new(); cols * rows];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if anchor(i) {
                tiles[(y * rows / h) * cols + x * cols / w].push(sgm_depth_m[i].ln() - g[i]);
            }
        }
    }
    let mut offset: Vec<Option<f32>> = tiles.iter_mut().map(|t| (!t.is_empty()).then(|| median(t))).collect();
    while offset.iter().any(Option::is_none) {
        let before = offset.clone();
        for ty in 0..rows {
            for tx in 0..cols {
                if before[ty * cols + tx].is_some() {
                    continue;
                }
                let mut near = vec![before[ty * cols + (tx + 1) % cols], before[ty * cols + (tx + cols - 1) % cols]];
                if ty > 0 {
                    near.push(before[(ty - 1) * cols + tx]);
                }
                if ty + 1 < rows {
                    near.push(before[(ty + 1) * cols + tx]);
                }
                let known: Vec<f32> = near.into_iter().flatten().collect();
                if !known.is_empty() {
                    offset[ty * cols + tx] = Some(known.iter().sum::<f32>() / known.len() as f32);
                }
            }
        }
    }
    let offset: Vec<f32> = offset.into_iter().map(|o| o.unwrap_or(0.0)).collect();
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        let fy = ((y as f32 + 0.5) * rows as f32 / h as f32 - 0.5).clamp(0.0, (rows - 1) as f32);
        let y0 = (fy.floor() as usize).min(rows.saturating_sub(2));
        let (y1, s) = if rows > 1 { (y0 + 1, fy - y0 as f32) } else { (y0, 0.0) };
        for x in 0..w {
            let i = y * w + x;
            if anchor(i) {
                out[i] = sgm_depth_m[i];
                continue;
            }
            let fx = (x as f32 + 0.5) * cols as f32 / w as f32 - 0.5;
            let x0f = fx.floor();
            let t = fx - x0f;
            let x0 = (x0f as isize).rem_euclid(cols as isize) as usize;
            let x1 = (x0 + 1) % cols;
            let at = |ty: usize, tx: usize| offset[ty * cols + tx];
            let top = at(y0, x0) + t * (at(y0, x1) - at(y0, x0));
            let bottom = at(y1, x0) + t * (at(y1, x1) - at(y1, x0));
            out[i] = (g[i] + top + s * (bottom - top)).exp();
        }
    }
    Ok(out)
}
