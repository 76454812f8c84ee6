//! Buffers reused from one call to the next; grown only when an image needs more.

use super::aggregate::SweepState;
use super::aggregate::banded::BandState;
use super::buffers::{Aligned, Placed, line_offsets};

#[derive(Default)]
pub(crate) struct Workspace {
    pub bcen: Vec<u64>,
    pub tcen: Vec<u64>,
    /// Top census column-major (`Frame::top_census_cols`), 64-byte aligned (`avx512::u8_paths` reads whole lines).
    pub top_census_cols: Aligned<u64>,
    /// 4-path sums of both halves: `[y][x][dp]`.
    pub vol: Aligned<u16>,
    /// Matching costs `[y][x][dp]`, stored by phase 1 of the auto-vectorised sweeps
    /// (`kernel::Phase`); exactly `W·H·dp` long for them, empty for the AVX-512 kernels.
    pub costs: Placed<u8>,
    pub disp_int: Vec<u16>,
    pub disp: Vec<f32>,
    pub margin: Vec<f32>,
    /// The AVX-512 kernel's WTA intermediates (`kernel::Phase::Finish`).
    pub raw: Vec<[u16; 4]>,
    /// Local support of each pixel (`sgm::support`), whether its window passes the test, and
    /// the rows of the matches that do not (the weak matches).
    pub support: Vec<i8>,
    pub supported: Vec<bool>,
    pub weak: Vec<f32>,
    pub speckle: super::speckle::Scratch,
    pub top_a: Vec<u32>,
    pub top_b: Vec<u32>,
    pub diff: Vec<u16>,
    pub filtered: Vec<f32>,
    pub sweeps: [SweepState; 2],
    /// The pyramid search's bands of the full-resolution rows (`banded::Bands`).
    pub band_lo: Vec<u16>,
    pub band_n: Vec<u16>,
    pub band_sweeps: [BandState; 2],
    /// The pyramid's margins over the whole range (`pyramid::whole_range_margin`).
    pub margin_all: Vec<f32>,
}

/// Grows `v` to at least `n` elements (never shrinks: the allocation is reused).
pub(crate) fn grow<T: Clone + Default>(v: &mut Vec<T>, n: usize) {
    if v.len() < n {
        v.resize(n, T::default());
    }
}

impl Workspace {
    /// Bytes the workspace needs for a `w × h` image with `dp` lanes per pixel (an upper bound of
    /// what either kernel allocates).
    pub fn bytes_needed(w: usize, h: usize, d: usize, dp: usize) -> usize {
        let px = w * h;
        let q = w * (h + dp + 24) * 8;
        px * dp * 3 + px * (3 * 8 + 2 + 4 + 4 + 8 + 1 + 1 + 4 + 4 + 4 + 2 + 4 + 12) + q + 2 * (w * (dp + 64) * 2 * (1 + 12) + w * (d + 64) * 8)
    }

    /// Sizes the buffers for a `w × h` image with `dp` lanes; `costs`: for the auto-vectorised
    /// sweeps (else the cost buffer is released: the AVX-512 kernels do not use it).
    pub fn ensure(&mut self, w: usize, h: usize, dp: usize, costs: bool) {
        let px = w * h;
        if costs {
            self.costs.fit(line_offsets::COSTS, px * dp);
        } else {
            self.costs = Placed::default();
        }
        grow(&mut self.bcen, px);
        grow(&mut self.tcen, px);
        self.vol.grow(px * dp);
        grow(&mut self.disp_int, px);
        grow(&mut self.disp, px);
        grow(&mut self.margin, px);
        grow(&mut self.margin_all, px);
        grow(&mut self.raw, px);
        grow(&mut self.support, px);
        grow(&mut self.top_a, px);
        grow(&mut self.top_b, px);
        grow(&mut self.diff, px);
        grow(&mut self.filtered, px);
    }
}
