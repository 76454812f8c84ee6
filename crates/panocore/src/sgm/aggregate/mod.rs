//! Path aggregation, fused with the matching cost and with winner-take-all.
//!
//! # Schedule
//! Two sweeps run side by side on the pool, each owning four of the eight paths:
//! * the **forward** sweep goes down the rows and carries the paths that arrive from above or from
//!   the left: `+x` (horizontal, left → right), `+y` (vertical), and the diagonals from
//!   `(x − 1, y − 1)` and `(x + 1, y − 1)`;
//! * the **backward** sweep goes up the rows with the mirror set: `−x`, `−y`, and the diagonals
//!   from `(x + 1, y + 1)` and `(x − 1, y + 1)`.
//!
//! Each sweep keeps only the previous row of its three vertical/diagonal paths (`W·dp` lanes each)
//! and one vector for its horizontal path, has the costs of the row it is on ([`cost_row`](super::cost::cost_row)),
//! and adds its four paths into one sum per pixel. The image is cut at the middle row `H/2`:
//! * phase 1: forward does rows `0..H/2`, backward does rows `H−1..H/2`; each stores its 4-path
//!   sum for its half in the shared `u16` volume (and, in the portable sweeps, the rows' costs);
//! * phase 2: forward continues `H/2..H` and backward `H/2−1..0`, each adding the other sweep's
//!   stored sums, so the 8-path total of every pixel appears in registers exactly once, where
//!   winner-take-all ([`wta_pixel`](super::wta::wta_pixel), completed over whole rows by [`super::wta::finish`]) and the
//!   top image's running winner ([`ring_update`](super::wta::ring_update)) are
//!   done on the spot. The volume is written once and read once, and never as a whole 8-path sum.
//!
//! With more than two threads the census stages and the post-processing use them; the sweeps use
//! two.
//!
//! # Seam
//! Columns wrap: the diagonals read column `x ± 1 mod W` of the previous row, and each horizontal
//! path first runs `K` warm-up columns (a full lap by default) ending just before the seam, then
//! records a full lap continuing the same chain (see [`super::reference::aggregate_path`]; with
//! a full warm-up lap, the recorded lap stops where it meets the warm-up lap: [`portable::horizontal`]).
//!
//! # Arithmetic
//! Path costs per pixel are `dp` lanes (`D` rounded up to 32) of saturating `u16`, or of `u8`
//! where every path cost fits a byte ([`portable::PathLane`], [`uses_u8_paths`]); sums and the volume are
//! `u16`. The `d ± 1` neighbours are unaligned loads at offset ±1 of the previous vector;
//! lane-constant penalty vectors (`P1`, or the lane type's maximum at `d = 0` from the left and at
//! `d ≥ D − 1` from the right) keep neighbouring pixels' lanes and padding out of the minimum
//! without any branch.
//!
//! What keeps these sweeps fast on AVX2:
//! * `u8` lanes where exact, loops over zipped exact chunks (indexed chunks are bounds-checked
//!   every chunk), winner-take-all and the local support as minima over contiguous slices (the
//!   masked-lane loops stay scalar), and a prefetch of the top census column ahead in
//!   `cost_row` (columns are a page apart);
//! * each row's costs computed once, in phase 1, and stored for the other sweep's phase 2
//!   ([`Phase::Store`]`::costs`, `W·H·dp` bytes): AVX2 has no vector popcount, and 64 popcounts
//!   per pixel cost more than a store and a reload;
//! * `portable::step` and the sums computing each chunk into a local array and copying it out once:
//!   written in place, LLVM cannot rule out that the output overlaps the inputs, guards each
//!   loop with run-time overlap checks and a scalar fallback, and keeps the running minimum in
//!   memory;
//! * the buffers walked at the same pixel index placed at their own offsets within a page
//!   (`buffers::line_offsets`, `buffers::Placed`): jemalloc, the service's allocator, starts each at a random
//!   line within its page, so buffers could share an offset and loads wait on unrelated older
//!   stores (4K aliasing);
//! * each row's horizontal path computed before the row's pixel loop, with the recorded lap
//!   stopping where it meets the warm-up lap ([`portable::horizontal`]).
//!
//! # Kernels
//! Which one runs: the AVX-512 kernel with `u8` path lanes ([`avx512::u8_paths`]) where
//! [`uses_u8_paths`] (AVX-512 + VBMI, `dp` a multiple of 64, every path cost within `u8`, and not
//! forbidden by `Sgm::with_u8_paths`), else the AVX-512 `u16` kernel ([`avx512::u16_paths`]) where
//! [`uses_avx512`], else the auto-vectorised sweeps ([`portable`]), with `u8` lanes where
//! [`uses_u8_paths`]. All give the same bits. The pyramid's fine level runs [`banded`]: the
//! portable sweeps over each pixel's own band of candidates.
//!
//! # Layout
//! This module dispatches; the kernels import the shared types from the leaves `kernel`
//! ([`Frame`], [`Phase`]) and `buffers`, never from here, so no module imports its importer.
//!
//! | module | holds |
//! |---|---|
//! | [`portable`] | the auto-vectorised sweeps (`u16` or `u8` lanes) and their row helpers |
//! | [`banded`] | the sweeps over per-pixel bands (pyramid search) |
//! | [`avx512`] | the AVX-512 census layout, lane helpers, shared row schedule and both lane types |


pub(crate) mod banded;
pub(crate) mod portable;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;

use std::ops::Range;

use super::kernel::{Frame, Phase, u8_paths_fit};
use super::simd::Isa;

/// Reusable buffers of one sweep.
#[derive(Default)]
pub(crate) struct SweepState {
    /// The auto-vectorised sweeps' buffers.
    portable: portable::Buffers,
    /// The AVX-512 sweeps' buffers with `u16` path lanes.
    #[cfg(target_arch = "x86_64")]
    avx512_u16: avx512::u16_paths::Buffers,
    /// The AVX-512 sweeps' buffers with `u8` path lanes.
    #[cfg(target_arch = "x86_64")]
    avx512_u8: avx512::u8_paths::Buffers,
}

impl SweepState {
    /// Sizes the buffers (reusing their allocations) and clears the path state so that the first
    /// row starts every path (`L = C`), for the kernel that [`sweep`] picks for `isa`, `dp` and
    /// `u8_paths` ([`Frame::u8_paths`]).
    pub fn start(&mut self, isa: Isa, w: usize, d: usize, dp: usize, u8_paths: bool) {
        #[cfg(target_arch = "x86_64")]
        if uses_avx512(isa, dp) {
            if u8_paths {
                self.avx512_u8.start(w, dp);
            } else {
                self.avx512_u16.start(w, dp);
            }
            return;
        }
        let _ = isa;
        self.portable.start(w, d, dp, u8_paths);
    }
}

/// Whether [`sweep`] runs the AVX-512 kernel (whose [`Frame::top_census_cols`] is laid out by
/// [`avx512::columns`]) for this level and `dp`.
pub(crate) fn uses_avx512(isa: Isa, dp: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        isa == Isa::Avx512 && avx512::u16_paths::supports(dp)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (isa, dp);
        false
    }
}

/// Whether the sweeps run with `u8` path lanes: every path cost fits ([`u8_paths_fit`]), and on
/// the AVX-512 level `dp` is a whole number of 64-byte registers and the CPU has AVX512_VBMI
/// (else the AVX-512 `u16` kernel runs); the auto-vectorised sweeps take any `dp`.
pub(crate) fn uses_u8_paths(isa: Isa, dp: usize, max_cost: u8, lut: &[u16; 256]) -> bool {
    if !u8_paths_fit(max_cost, lut) {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    if uses_avx512(isa, dp) {
        return avx512::u8_paths::supports(dp) && avx512::u8_paths::detected();
    }
    let _ = (isa, dp);
    true
}

/// Runs one sweep over `rows` (`forward`: ascending, else descending).
pub(crate) fn sweep(isa: Isa, f: &Frame<'_>, st: &mut SweepState, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    #[cfg(target_arch = "x86_64")]
    if f.u8_paths && uses_avx512(isa, f.dp) {
        // Checked here (once per sweep) so that the kernel's preconditions never rest on the caller.
        assert!(uses_u8_paths(isa, f.dp, f.max_cost, f.lut), "u8 path lanes requested where they are not exact");
        // SAFETY: as below, plus AVX512_VBMI detected, `u8_paths::supports(dp)` and every path
        // cost within `u8` (all asserted just above); `start` was called with `u8_paths`.
        unsafe { avx512::u8_paths::sweep(f, &mut st.avx512_u8, rows, forward, phase) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if uses_avx512(isa, f.dp) {
        // SAFETY: `Isa::Avx512` is only chosen after detecting every feature the kernel uses;
        // `supports(dp)` holds; callers lay `top_census_cols` out with `avx512::columns` whenever
        // `uses_avx512` and `start` the state with the same level.
        unsafe { avx512::u16_paths::sweep(f, &mut st.avx512_u16, rows, forward, phase) };
        return;
    }
    portable::sweep(isa, f, &mut st.portable, rows, forward, phase);
}
