//! The types every sweep kernel shares (the auto-vectorised, banded and AVX-512 ones): what a
//! sweep reads ([`Frame`]) and what it does with each pixel's sum ([`Phase`]), and the rule for
//! `u8` path lanes. A leaf: it imports no other stage.

/// Read-only inputs of both sweeps.
pub(crate) struct Frame<'a> {
    pub w: usize,
    pub h: usize,
    /// `D`, the number of candidates.
    pub d: usize,
    /// Lanes per pixel (`D` rounded up to 32).
    pub dp: usize,
    /// Bottom luma (for the adaptive P2).
    pub img: &'a [u8],
    /// Bottom census, row-major.
    pub bcen: &'a [u64],
    /// Top census, column-major: stride `H` for this file's sweeps ([`super::census::transpose`]),
    /// `avx512::column_stride` for the AVX-512 ones (`avx512::columns`).
    pub top_census_cols: &'a [u64],
    pub max_cost: u8,
    /// `P1`, but `u16::MAX` at `d = 0` (penalty for coming from `d − 1`).
    pub p1l: &'a [u16],
    /// `P1`, but `u16::MAX` at `d ≥ D − 1` (penalty for coming from `d + 1`).
    pub p1r: &'a [u16],
    /// `u16::MAX` on padding lanes, else 0 (keeps them out of the per-pixel minimum).
    pub padmask: &'a [u16],
    pub lut: &'a [u16; 256],
    pub diag: bool,
    pub warmup: usize,
    /// Run the sweeps with `u8` path lanes (the `avx512::u8_paths` kernel on AVX-512); only where `aggregate::uses_u8_paths`.
    pub u8_paths: bool,
}

/// [`Frame::p1l`], [`Frame::p1r`] and [`Frame::padmask`] for penalty `p1`, `d` candidates and
/// `dp` lanes.
pub(crate) fn lane_tables(p1: u16, d: usize, dp: usize) -> [Vec<u16>; 3] {
    [
        (0..dp).map(|i| if i == 0 { u16::MAX } else { p1 }).collect(),
        (0..dp).map(|i| if i + 1 >= d { u16::MAX } else { p1 }).collect(),
        (0..dp).map(|i| if i >= d { u16::MAX } else { 0 }).collect(),
    ]
}

/// Whether every path cost fits `u8` for census costs up to `max_cost` and the adaptive P2 table
/// `lut`: path costs lie in `0 ..= max C + max P2` (see `avx512::u8_paths`), so the rule is
/// `max_cost + max(lut) ≤ 255`. (P1 < P2 needs no term of its own.)
pub(crate) fn u8_paths_fit(max_cost: u8, lut: &[u16; 256]) -> bool {
    let p2 = lut.iter().copied().max().unwrap_or(0);
    max_cost as u32 + p2 as u32 <= u8::MAX as u32
}

/// What a sweep does with each pixel's 4-path sum, for rows `rows` (slices cover exactly those rows).
pub(crate) enum Phase<'a> {
    /// Store it in `vol` (`[y − rows.start][x][dp]`). The auto-vectorised sweeps also store each
    /// row's matching costs in `costs` (same layout, `u8`), for the other sweep's phase 2; the
    /// AVX-512 kernels compute costs in registers and take an empty `costs`.
    Store { vol: &'a mut [u16], costs: &'a mut [u8] },
    /// Add the other sweep's `vol`, then WTA: each pixel's winner into `disp_int` and its best
    /// cost, best cost more than a row away and the costs at `d ± 1` into `raw`
    /// (`[y − rows.start][x]`), for `wta::finish`; and the top image's winners into `top`
    /// (whole image, `[yt][x]` keys `cost << 16 | d`).
    Finish {
        vol: &'a [u16],
        /// The other sweep's stored costs of these rows (auto-vectorised sweeps; else empty).
        costs: &'a [u8],
        disp_int: &'a mut [u16],
        raw: &'a mut [[u16; 4]],
        /// Each pixel's local support `c_far − c_b` from its raw costs (`support`).
        support: &'a mut [i8],
        top: &'a mut [u32],
    },
}

