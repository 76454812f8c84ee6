//! Buffers reused from one call to the next; grown only when an image needs more.

use super::aggregate::SweepState;

#[derive(Default)]
pub(crate) struct Workspace {
    pub bcen: Vec<u64>,
    pub tcen: Vec<u64>,
    pub tcen_t: Vec<u64>,
    /// 4-path sums of both halves: `[y][x][dp]`.
    pub vol: Vec<u16>,
    pub disp_int: Vec<u16>,
    pub disp: Vec<f32>,
    pub margin: Vec<f32>,
    pub top_a: Vec<u32>,
    pub top_b: Vec<u32>,
    pub diff: Vec<u16>,
    pub filtered: Vec<f32>,
    pub sweeps: [SweepState; 2],
}

/// Grows `v` to at least `n` elements (never shrinks: the allocation is reused).
pub(crate) fn grow<T: Clone + Default>(v: &mut Vec<T>, n: usize) {
    if v.len() < n {
        v.resize(n, T::default());
    }
}

impl Workspace {
    /// Bytes the workspace needs for a `w × h` image with `dp` lanes per pixel.
    pub fn bytes_needed(w: usize, h: usize, d: usize, dp: usize) -> usize {
        let px = w * h;
        px * dp * 2 + px * (3 * 8 + 2 + 4 + 4 + 4 + 4 + 2 + 4) + 2 * (w * dp * (1 + 12) + w * d * 4)
    }

    pub fn ensure(&mut self, w: usize, h: usize, dp: usize) {
        let px = w * h;
        grow(&mut self.bcen, px);
        grow(&mut self.tcen, px);
        grow(&mut self.tcen_t, px);
        grow(&mut self.vol, px * dp);
        grow(&mut self.disp_int, px);
        grow(&mut self.disp, px);
        grow(&mut self.margin, px);
        grow(&mut self.top_a, px);
        grow(&mut self.top_b, px);
        grow(&mut self.diff, px);
        grow(&mut self.filtered, px);
    }
}
