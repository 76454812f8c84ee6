//! Speckle filter (OpenCV's `filterSpeckles`): small islands of disparity that disagree with their
//! surroundings are mismatches far more often than real objects, so they are invalidated.
//!
//! Regions are 4-connected sets of valid (non-NaN) pixels whose neighbours differ by at most
//! `range` rows; columns wrap across the seam, so a region cut by it is one region. Every region
//! smaller than `max_px` pixels becomes NaN. Deterministic (a plain flood fill in raster order),
//! implemented once for every kernel and the reference.

/// Reusable buffers of the flood fill.
#[derive(Default)]
pub(crate) struct Scratch {
    label: Vec<u32>,
    stack: Vec<u32>,
    members: Vec<u32>,
}

/// Invalidates (NaN) the regions of `disp` (`w × h`) smaller than `max_px`. `max_px = 0` or `1`:
/// nothing to do.
pub(crate) fn filter(disp: &mut [f32], w: usize, h: usize, max_px: usize, range: f32, s: &mut Scratch) {
    if max_px <= 1 {
        return;
    }
    let n = w * h;
    s.label.clear();
    s.label.resize(n, 0);
    // 0: not visited; 1: visited.
    for start in 0..n {
        if s.label[start] != 0 || disp[start].is_nan() {
            continue;
        }
        s.label[start] = 1;
        s.stack.clear();
        s.members.clear();
        s.stack.push(start as u32);
        while let Some(p) = s.stack.pop() {
            let p = p as usize;
            s.members.push(p as u32);
            let (x, y) = (p % w, p / w);
            let v = disp[p];
            let left = if x == 0 { p + w - 1 } else { p - 1 };
            let right = if x + 1 == w { p + 1 - w } else { p + 1 };
            let mut visit = |q: usize| {
                if s.label[q] == 0 && !disp[q].is_nan() && (disp[q] - v).abs() <= range {
                    s.label[q] = 1;
                    s.stack.push(q as u32);
                }
            };
            visit(left);
            visit(right);
            if y > 0 {
                visit(p - w);
            }
            if y + 1 < h {
                visit(p + w);
            }
        }
        if s.members.len() < max_px {
            for &m in &s.members {
                disp[m as usize] = f32::NAN;
            }
        }
    }
}
