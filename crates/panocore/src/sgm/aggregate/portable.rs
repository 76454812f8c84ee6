//! The auto-vectorised sweeps (every instruction-set level; see the parent module for the
//! schedule, the seam and the arithmetic): path costs in `u16` lanes, or `u8` ones where every
//! path cost fits a byte ([`PathLane`]), written so that LLVM vectorises them for the level
//! `simd::dispatch` compiles them for. The banded sweeps reuse their row helpers.

use std::ops::Range;

use crate::sgm::buffers::{Placed, Plain, line_offsets};
use crate::sgm::cost::cost_row;
use crate::sgm::kernel::{Frame, Phase, u8_paths_fit};
use crate::sgm::simd::{Isa, dispatch};
use crate::sgm::support::pixel_support;
use crate::sgm::wta::{ring_update, wta_pixel};

/// A path-cost lane of the auto-vectorised sweeps: `u16` (any P2) or `u8` where every path cost
/// fits a byte ([`u8_paths_fit`]): half the bytes, so twice the lanes per instruction. The step
/// is computed as `C + sat(v − min L(q))`, the order in which no intermediate exceeds
/// `max C + P2` (see `avx512::u8_paths` for why this is exact in `u8`).
pub(crate) trait PathLane: Plain + Default + Ord + Send + Sync {
    const MAX: Self;
    fn from_cost(c: u8) -> Self;
    /// A penalty or mask value: one that fits (see [`u8_paths_fit`]), or `u16::MAX` → `MAX`.
    fn from_u16(v: u16) -> Self;
    fn sat_add(self, o: Self) -> Self;
    fn sat_sub(self, o: Self) -> Self;
    fn wide(self) -> u16;
    /// [`step`] with the chunk length that fits this lane type's registers: 16 `u16` or 32 `u8`,
    /// one `ymm` per operand (with two, the step's operands no longer fit the 16 registers and
    /// spill).
    #[allow(clippy::too_many_arguments)]
    fn step(c: &[u8], prev: &[Self], p1l: &[Self], p1r: &[Self], pad: &[Self], prev_min: Self, p2: Self, out: &mut [Self]) -> Self;
}

/// Both lane types with the same saturating arithmetic and `as` casts (for `u8`, `from_u16`
/// clamps: the tables' `u16::MAX` becomes `u8::MAX`), and the chunk length of their `step`.
macro_rules! path_lane {
    ($t:ty, $chunk:literal) => {
        #[allow(clippy::unnecessary_cast)]
        impl PathLane for $t {
            const MAX: Self = <$t>::MAX;
            #[inline(always)]
            fn from_cost(c: u8) -> Self {
                c as $t
            }
            #[inline(always)]
            fn from_u16(v: u16) -> Self {
                v.min(<$t>::MAX as u16) as $t
            }
            #[inline(always)]
            fn sat_add(self, o: Self) -> Self {
                self.saturating_add(o)
            }
            #[inline(always)]
            fn sat_sub(self, o: Self) -> Self {
                self.saturating_sub(o)
            }
            #[inline(always)]
            fn wide(self) -> u16 {
                self as u16
            }
            #[inline(always)]
            fn step(c: &[u8], prev: &[Self], p1l: &[Self], p1r: &[Self], pad: &[Self], prev_min: Self, p2: Self, out: &mut [Self]) -> Self {
                step::<Self, $chunk>(c, prev, p1l, p1r, pad, prev_min, p2, out)
            }
        }
    };
}
path_lane!(u16, 16);
path_lane!(u8, 32);

/// The path state of the auto-vectorised sweeps in one lane type.
#[derive(Default)]
pub(crate) struct PathBufs<E> {
    /// Previous and current row of the vertical path and the two diagonals, `dp` lanes per pixel
    /// after one margin lane (the `d − 1` neighbour of lane 0), and their per-pixel minima.
    pub(super) prev: [Placed<E>; 3],
    pub(super) cur: [Placed<E>; 3],
    pub(super) prev_min: [Vec<E>; 3],
    pub(super) cur_min: [Vec<E>; 3],
    /// The horizontal path's previous and current pixel (margin lanes on both sides).
    pub(super) hprev: Placed<E>,
    pub(super) hcur: Placed<E>,
    /// The row's horizontal path, `dp` lanes per pixel ([`horizontal`]).
    pub(super) hrow: Placed<E>,
    /// [`Frame::p1l`], [`Frame::p1r`] and [`Frame::padmask`] in this lane type.
    pub(super) p1l: Placed<E>,
    pub(super) p1r: Placed<E>,
    pub(super) pad: Placed<E>,
}

impl<E: PathLane> PathBufs<E> {
    pub(crate) fn start(&mut self, w: usize, dp: usize) {
        // Six buffers, each at its own colour, five lines apart (see `line_offsets`).
        for (k, v) in self.prev.iter_mut().chain(self.cur.iter_mut()).enumerate() {
            v.fit_fill(line_offsets::PATHS + 5 * k, w * dp + 2, E::default());
        }
        for v in self.prev_min.iter_mut().chain(self.cur_min.iter_mut()) {
            fit(v, w, E::default());
        }
        for v in &mut self.prev_min {
            v.fill(E::default());
        }
        self.hprev.fit_fill(line_offsets::HPREV, dp + 2, E::default());
        self.hcur.fit_fill(line_offsets::HCUR, dp + 2, E::default());
        self.hrow.fit_fill(line_offsets::HROW, w * dp, E::default());
    }

    /// The frame's penalty tables in this lane type.
    pub(crate) fn tables(&mut self, f: &Frame<'_>) {
        let tables = [(&mut self.p1l, f.p1l, line_offsets::P1L), (&mut self.p1r, f.p1r, line_offsets::P1R), (&mut self.pad, f.padmask, line_offsets::PAD)];
        for (out, src, colour) in tables {
            out.fit(colour, src.len());
            for (o, &v) in out.iter_mut().zip(src) {
                *o = E::from_u16(v);
            }
        }
    }
}

fn fit<T: Clone>(v: &mut Vec<T>, n: usize, value: T) {
    if v.len() != n {
        v.clear();
        v.resize(n, value);
    }
}

/// Reusable buffers of one portable sweep.
#[derive(Default)]
pub(crate) struct Buffers {
    cost: Placed<u8>,
    /// The path state in `u16` lanes, or in `u8` ones ([`Frame::u8_paths`]).
    u16_lanes: PathBufs<u16>,
    u8_lanes: PathBufs<u8>,
    sum: Placed<u16>,
    ring: Placed<u32>,
}

impl Buffers {
    /// Sizes the buffers (reusing their allocations) and clears the path state of the lane type
    /// that `u8_paths` picks.
    pub(crate) fn start(&mut self, w: usize, d: usize, dp: usize, u8_paths: bool) {
        self.cost.fit_fill(line_offsets::COST_ROW, w * dp, 0);
        if u8_paths {
            self.u8_lanes.start(w, dp);
        } else {
            self.u16_lanes.start(w, dp);
        }
        self.sum.fit_fill(line_offsets::SUM, dp, 0);
        self.ring.fit_fill(line_offsets::RING, w * d, u32::MAX);
    }
}

/// Runs one sweep over `rows` (`forward`: ascending, else descending).
pub(crate) fn sweep(isa: Isa, f: &Frame<'_>, st: &mut Buffers, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    if let Phase::Finish { .. } = phase {
        st.ring.fill(u32::MAX);
    }
    let Buffers { cost, u16_lanes, u8_lanes, sum, ring } = st;
    let row_bufs = RowBufs { cost, sum, ring };
    if f.u8_paths {
        assert!(u8_paths_fit(f.max_cost, f.lut), "u8 path lanes requested where they are not exact");
        u8_lanes.tables(f);
        sweep_u8(isa, f, row_bufs, u8_lanes, rows.clone(), forward, phase);
    } else {
        u16_lanes.tables(f);
        sweep_u16(isa, f, row_bufs, u16_lanes, rows.clone(), forward, phase);
    }
    // The backward sweep's last rows: top rows 0..D−1 got all their candidates only now.
    if let Phase::Finish { top, .. } = phase
        && !forward
        && rows.start == 0
    {
        for yt in 0..(f.d - 1).min(f.h) {
            emit(f, &mut st.ring, top, yt);
        }
    }
}

/// The buffers of one sweep that do not depend on the lane type: the row's costs, a pixel's sum
/// and the top winners in progress.
struct RowBufs<'a> {
    cost: &'a mut Placed<u8>,
    sum: &'a mut Placed<u16>,
    ring: &'a mut Placed<u32>,
}

dispatch!(fn sweep_u16(f: &Frame<'_>, c: RowBufs<'_>, b: &mut PathBufs<u16>, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) => sweep_body::<u16>);
dispatch!(fn sweep_u8(f: &Frame<'_>, c: RowBufs<'_>, b: &mut PathBufs<u8>, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) => sweep_body::<u8>);

#[inline(always)]
fn sweep_body<E: PathLane>(f: &Frame<'_>, mut c: RowBufs<'_>, b: &mut PathBufs<E>, rows: Range<usize>, forward: bool, phase: &mut Phase<'_>) {
    let r0 = rows.start;
    for i in 0..rows.len() {
        let y = if forward { rows.start + i } else { rows.end - 1 - i };
        row(f, &mut c, b, y, r0, forward, phase);
    }
}

/// Lanes of one chunk of the `u16` sums: fixed-size arrays of this many, which LLVM turns into
/// single vector instructions (one `ymm`; `dp` is a multiple of it).
const LANES: usize = 16;

/// One SGM step: `L(p, d) = C(p, d) + min(L(q, d), L(q, d ± 1) + P1, min L(q) + P2) − min L(q)`,
/// computed as `C + sat(v − min L(q))` (see [`PathLane`]), `N` lanes at a time (`dp` is a
/// multiple of 32). `prev` is `L(q)` with one extra lane on each side (`prev[1 + d]` is `d`).
/// Returns `min L(p)` over the real lanes.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn step<E: PathLane, const N: usize>(c: &[u8], prev: &[E], p1l: &[E], p1r: &[E], pad: &[E], prev_min: E, p2: E, out: &mut [E]) -> E {
    let n = out.len();
    let cap = prev_min.sat_add(p2);
    let mut m = [E::MAX; N];
    // Zipped exact chunks: no per-chunk bounds checks.
    let lanes = out
        .chunks_exact_mut(N)
        .zip(c[..n].chunks_exact(N))
        .zip(prev[..n].chunks_exact(N).zip(prev[1..n + 1].chunks_exact(N)).zip(prev[2..n + 2].chunks_exact(N)))
        .zip(p1l[..n].chunks_exact(N).zip(p1r[..n].chunks_exact(N)).zip(pad[..n].chunks_exact(N)));
    for (((o, cc), ((pl, pc), pr)), ((a, b), pd)) in lanes {
        // Into a local array, then one copy out: written in place, LLVM could not rule out that
        // `o` overlaps the inputs, added run-time overlap checks with a scalar fallback and kept
        // `m` in memory.
        let mut l = [E::default(); N];
        for j in 0..N {
            let v = pc[j].min(pl[j].sat_add(a[j])).min(pr[j].sat_add(b[j])).min(cap);
            l[j] = E::from_cost(cc[j]).sat_add(v.sat_sub(prev_min));
            // Padding lanes (pd = MAX) stay out of the minimum.
            m[j] = m[j].min(l[j].max(pd[j]));
        }
        o.copy_from_slice(&l);
    }
    m.iter().fold(E::MAX, |a, &b| a.min(b))
}

/// `s = a + b + c + d` (`u16`, saturating), zipped exact chunks (no bounds checks in the loop).
#[inline(always)]
pub(crate) fn sum4<E: PathLane>(s: &mut [u16], a: &[E], b: &[E], c: &[E], d: &[E]) {
    let n = s.len();
    let ab = a[..n].chunks_exact(LANES).zip(b[..n].chunks_exact(LANES));
    let cd = c[..n].chunks_exact(LANES).zip(d[..n].chunks_exact(LANES));
    for (o, ((a, b), (c, d))) in s.chunks_exact_mut(LANES).zip(ab.zip(cd)) {
        // Through a local array, as in `step`.
        let mut t = [0u16; LANES];
        for j in 0..LANES {
            t[j] = a[j].wide().saturating_add(b[j].wide()).saturating_add(c[j].wide()).saturating_add(d[j].wide());
        }
        o.copy_from_slice(&t);
    }
}

/// `s = a + b` (`u16`, saturating).
#[inline(always)]
pub(crate) fn sum2<E: PathLane>(s: &mut [u16], a: &[E], b: &[E]) {
    let n = s.len();
    for (o, (a, b)) in s.chunks_exact_mut(LANES).zip(a[..n].chunks_exact(LANES).zip(b[..n].chunks_exact(LANES))) {
        let mut t = [0u16; LANES];
        for j in 0..LANES {
            t[j] = a[j].wide().saturating_add(b[j].wide());
        }
        o.copy_from_slice(&t);
    }
}

/// `s += a` (saturating).
#[inline(always)]
pub(crate) fn add_into(s: &mut [u16], a: &[u16]) {
    let n = s.len();
    for (o, a) in s.chunks_exact_mut(LANES).zip(a[..n].chunks_exact(LANES)) {
        let mut t = [0u16; LANES];
        for j in 0..LANES {
            t[j] = o[j].saturating_add(a[j]);
        }
        o.copy_from_slice(&t);
    }
}

/// The columns left and right of `x` across the seam (a compare, not a division per pixel).
#[inline(always)]
pub(crate) fn left(x: usize, w: usize) -> usize {
    if x == 0 { w - 1 } else { x - 1 }
}

#[inline(always)]
pub(crate) fn right(x: usize, w: usize) -> usize {
    if x + 1 == w { 0 } else { x + 1 }
}

#[inline(always)]
pub(crate) fn absdiff(a: u8, b: u8) -> usize {
    a.abs_diff(b) as usize
}

/// Writes the finished top row `yt` from the ring and clears its slot.
#[inline(always)]
pub(crate) fn emit(f: &Frame<'_>, ring: &mut [u32], top: &mut [u32], yt: usize) {
    let slot = yt % f.d;
    let row = &mut top[yt * f.w..(yt + 1) * f.w];
    for (x, t) in row.iter_mut().enumerate() {
        *t = ring[x * f.d + slot];
        ring[x * f.d + slot] = u32::MAX;
    }
}

/// The horizontal path of one row into `hrow` (`dp` lanes per pixel) from the row's `costs`, as
/// the reference chains it (see [`aggregate_path`](crate::sgm::reference::aggregate_path)): `K` warm-up columns ending
/// just before the seam, then a recorded lap. With a full warm-up lap (`K = W`, the default) the
/// warm-up lap itself is recorded first, and the recorded lap then runs only until it meets it:
/// from the first column where both laps hold the same lanes, the chain depends only on that
/// state and the costs, so the rest of the laps agree too. Returns how many columns that second
/// lap ran (0 with `K < W`).
///
/// Rows of textured surfaces meet within a few dozen columns; the states of flat stretches can
/// differ for good, and those rows run the whole lap.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn horizontal<E: PathLane>(f: &Frame<'_>, costs: &[u8], img: &[u8], forward: bool, hprev: &mut Placed<E>, hcur: &mut Placed<E>, hrow: &mut [E], p1l: &[E], p1r: &[E], pad: &[E]) -> usize {
    let (w, dp) = (f.w, f.dp);
    let p2 = |x: usize, xq: usize| E::from_u16(f.lut[absdiff(img[x], img[xq])]);
    let col = |i: usize| {
        let x = if forward { i } else { w - 1 - i };
        (x, if forward { left(x, w) } else { right(x, w) })
    };
    hprev.fill(E::default());
    let mut hmin = E::default();
    let k = f.warmup;
    if k < w {
        for j in 0..k {
            let x = if forward { w - k + j } else { k - 1 - j };
            let xq = if forward { left(x, w) } else { right(x, w) };
            hmin = E::step(&costs[x * dp..(x + 1) * dp], hprev, p1l, p1r, pad, hmin, p2(x, xq), &mut hcur[1..dp + 1]);
            std::mem::swap(hprev, hcur);
        }
    }
    for i in 0..w {
        let (x, xq) = col(i);
        hmin = E::step(&costs[x * dp..(x + 1) * dp], hprev, p1l, p1r, pad, hmin, p2(x, xq), &mut hcur[1..dp + 1]);
        std::mem::swap(hprev, hcur);
        hrow[x * dp..(x + 1) * dp].copy_from_slice(&hprev[1..dp + 1]);
    }
    if k < w {
        return 0;
    }
    for i in 0..w {
        let (x, xq) = col(i);
        hmin = E::step(&costs[x * dp..(x + 1) * dp], hprev, p1l, p1r, pad, hmin, p2(x, xq), &mut hcur[1..dp + 1]);
        std::mem::swap(hprev, hcur);
        let (l, recorded) = (&hprev[1..dp + 1], &mut hrow[x * dp..(x + 1) * dp]);
        if l == &recorded[..] {
            return i + 1;
        }
        recorded.copy_from_slice(l);
    }
    w
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn row<'p, E: PathLane>(f: &Frame<'_>, c: &mut RowBufs<'_>, b: &mut PathBufs<E>, y: usize, r0: usize, forward: bool, phase: &mut Phase<'p>) {
    let (w, h, dp) = (f.w, f.h, f.dp);
    let RowBufs { cost, sum, ring } = c;
    let PathBufs { prev, cur, prev_min, cur_min, hprev, hcur, hrow, p1l, p1r, pad } = b;
    let (p1l, p1r, pad) = (&p1l[..], &p1r[..], &pad[..]);
    // Each row's costs are computed once, by the sweep that reaches it in phase 1, and reloaded by
    // the other sweep in phase 2 (see the module docs). `row_costs` is the row's costs.
    let row_costs: &[u8] = match phase {
        Phase::Store { costs, .. } => {
            cost_row(&f.bcen[y * w..(y + 1) * w], f.top_census_cols, h, y, f.d, dp, f.max_cost, cost);
            costs[(y - r0) * w * dp..(y - r0 + 1) * w * dp].copy_from_slice(cost);
            cost
        }
        Phase::Finish { costs, .. } => {
            // The shared reference itself (lifetime `'p`), not a borrow of `phase`.
            let shared: &'p [u8] = costs;
            &shared[(y - r0) * w * dp..(y - r0 + 1) * w * dp]
        }
    };
    let img = &f.img[y * w..(y + 1) * w];
    // The row the vertical paths come from (its intensities only matter where that row exists).
    let py = if forward { y.checked_sub(1) } else { (y + 1 < h).then_some(y + 1) };
    let pimg = &f.img[py.unwrap_or(y) * w..(py.unwrap_or(y) + 1) * w];
    let p2 = |a: u8, b: u8| E::from_u16(f.lut[absdiff(a, b)]);

    horizontal(f, row_costs, img, forward, hprev, hcur, hrow, p1l, p1r, pad);
    let hrow: &[E] = hrow;

    let [prev0, prev1, prev2] = &*prev;
    let [cur0, cur1, cur2] = cur;
    let [pmin0, pmin1, pmin2] = &*prev_min;
    let [cmin0, cmin1, cmin2] = cur_min;
    for i in 0..w {
        let x = if forward { i } else { w - 1 - i };
        let (xl, xr) = (left(x, w), right(x, w));
        let c = &row_costs[x * dp..(x + 1) * dp];
        let pv = p2(img[x], pimg[x]);
        let o = 1 + x * dp;
        cmin0[x] = E::step(c, &prev0[x * dp..x * dp + dp + 2], p1l, p1r, pad, pmin0[x], pv, &mut cur0[o..o + dp]);
        let lh = &hrow[x * dp..(x + 1) * dp];
        let l0 = &cur0[o..o + dp];
        if f.diag {
            let pa = p2(img[x], pimg[xl]);
            cmin1[x] = E::step(c, &prev1[xl * dp..xl * dp + dp + 2], p1l, p1r, pad, pmin1[xl], pa, &mut cur1[o..o + dp]);
            let pb = p2(img[x], pimg[xr]);
            cmin2[x] = E::step(c, &prev2[xr * dp..xr * dp + dp + 2], p1l, p1r, pad, pmin2[xr], pb, &mut cur2[o..o + dp]);
        }
        let s = &mut sum[..dp];
        if f.diag {
            sum4(s, lh, l0, &cur1[o..o + dp], &cur2[o..o + dp]);
        } else {
            sum2(s, lh, l0);
        }

        let base = ((y - r0) * w + x) * dp;
        match phase {
            Phase::Store { vol, .. } => vol[base..base + dp].copy_from_slice(s),
            Phase::Finish { vol, disp_int, raw, support, .. } => {
                add_into(s, &vol[base..base + dp]);
                let n = f.d.min(h - y);
                let (b, r) = wta_pixel(s, n);
                let i = (y - r0) * w + x;
                disp_int[i] = b;
                raw[i] = r;
                support[i] = pixel_support(c, b as usize);
                ring_update(&mut ring[x * f.d..(x + 1) * f.d], &s[..n], y);
            }
        }
    }
    std::mem::swap(prev, cur);
    std::mem::swap(prev_min, cur_min);

    if let Phase::Finish { top, .. } = phase {
        // Forward: top row y has all its candidates (bottom rows y − D + 1 ..= y). Backward: top
        // row y + D − 1 has (no later bottom row reaches it).
        let yt = if forward { Some(y) } else { Some(y + f.d - 1).filter(|&t| t < h) };
        if let Some(yt) = yt {
            emit(f, ring, top, yt);
        }
    }
}
