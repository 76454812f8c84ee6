//! Semi-global matching for a vertical pair of 360° equirectangular cameras, with confidence.
//!
//! Epipolar lines are image columns: bottom pixel `(x, y)` matches top pixel `(x, y + d)` for a
//! disparity of `d ≥ 0` rows. The pipeline (one file per stage):
//!
//! | stage | file | what |
//! |---|---|---|
//! | coarse level | `pyramid.rs` | (pyramid search) the stages below at half resolution over the whole range, then each pixel's band |
//! | census | [`census`] | 9×7 census (configurable), columns wrap across the seam, rows clamp |
//! | cost | `cost.rs` | Hamming distance, computed per row inside the sweeps; `y + d ≥ H` costs the maximum |
//! | aggregation | `aggregate/` (`portable`, `banded`, `avx512/`) | 8 (or 4) paths, P1 and intensity-adaptive P2, horizontal paths wrap the seam after a warm-up lap; over the whole range, or over each pixel's band |
//! | winner-take-all | `wta.rs` | smallest cost, uniqueness ratio, equiangular sub-pixel; top winners for the consistency check; each pixel's raw-cost support `c_far − c_b` |
//! | consistency | `consistency.rs` | bottom↔top check from the same volume |
//! | local support | `support.rs` | invalid where, over a 7×7 window, the pixels' own census costs prefer another disparity than the winner (textureless / repetitive surfaces filled in by the penalties); those pixels' matches are kept apart as the weak matches |
//! | speckle | `speckle.rs` | 4-connected regions (wrapping in x) of < 100 pixels whose steps are ≤ 1 row are invalid (OpenCV's `filterSpeckles`) |
//! | median | `median.rs` | 3×3 of valid pixels (invalid neighbours count as the centre), wrapping in x |
//! | smoothing | `smooth.rs` | each valid pixel → mean of the valid pixels of its 7×7 window within 1 row and 30 % of its disparity (its own surface): averages out the sub-pixel noise |
//! | output | here | rows → radians, exact triangulation, confidence, validity (polar rows out); the weak matches' radians and depth |
//!
//! [`reference`] holds a plain implementation of every stage that the fast one is tested against
//! (only the tests use it). `kernel` and `buffers` hold what the kernels share; `selfcheck`
//! compares the CPU's kernels with the portable ones once per process ([`kernel_check`]).
//!
//! # Confidence
//! For a valid pixel, `confidence = min(1, m / 0.85) · d² / (d² + 1.25²) · (1 − Δ / (t + 1))`
//! where `m = (c₂ − c₁)/c₂` is the uniqueness margin between the best cost `c₁` and the best cost
//! `c₂` more than one row away, `d` the disparity in rows, `Δ` the bottom↔top disagreement in
//! rows and `t` the consistency tolerance (`Δ = 0` without the check). Invalid pixels have
//! confidence 0. The disparity's factor is the match's own precision: a match is off by a
//! fraction of a row, now and then by a whole one, so a depth from a disparity of a row or two is
//! uncertain by tens of per cent however unique the match. On synthetic rooms at most 1 in 1,000
//! of the pixels with confidence ≥ 0.9 is more than 25 % off (`sgm_accuracy`'s reliability
//! table).
//!
//! The local-support and speckle tests only invalidate pixels (confidence 0); they do not enter
//! the confidence of the pixels they keep.
//!
//! # Weak matches
//! The pixels that pass the uniqueness and consistency tests but not the local support are not
//! part of the answer, but their matches are returned apart (`SgmOutput::weak_*`, unfiltered):
//! on a textureless wall the penalties' fill is often right and sometimes a period off, and
//! fusion takes them as weak anchors. They take no part in the filters, so the answer is the
//! same with or without them.
//!
//! # Validity
//! A pixel is valid when it passes the uniqueness test, the consistency check, the local-support
//! test ([`SgmParams::min_support_bits`]) and the speckle filter ([`SgmParams::speckle_max_px`]), lies within the
//! polar limit (`|latitude| ≤ polar_limit_deg`, 70° by default: closer to the poles the parallax of
//! a 0.26 m rig falls below a row for most of a room), and triangulates to a finite depth.
//!
//! In the pyramid search the margin `m` is the smaller of the band's and the coarse level's (see
//! `pyramid::whole_range_margin`).
//!
//! # Polar rows
//! The rows of the top polar band (above `polar::first_matched_row`) are not matched at
//! all: their output is invalid by the rule above, and a bottom pixel's candidates lie below it
//! (top rows `y + d`), so no other pixel's candidates are among them. The matcher sees the image
//! from that row down: the paths start there and those rows drop out of the top image's winners.
//! This saves their share of the census-to-WTA work (11 % of the rows at the default 70°). The
//! bottom band cannot be skipped the same way: its top rows are candidates of the rows above it.

mod aggregate;
mod buffers;
pub mod census;
mod consistency;
mod cost;
mod kernel;
mod median;
pub mod params;
mod polar;
mod pyramid;
mod selfcheck;
// The tests' oracle (and the documentation's): no production module uses it.
#[cfg(any(test, doc))]
pub mod reference;
pub mod simd;
mod smooth;
mod speckle;
mod support;
mod timings;
mod workspace;
mod wta;

#[cfg(test)]
mod tests;

use std::mem::MaybeUninit;
use std::time::Instant;

use rayon::prelude::*;

pub use params::{CensusWindow, Paths, Search, SgmParams};
pub use selfcheck::{KernelCheck, kernel_check};
pub use simd::Isa;
pub use timings::{STAGE_NAMES, SgmTimings, Stat};

use crate::geometry::{Equirect, VerticalRig};
use crate::metrics::DisparityScore;
use crate::pair::StereoPair;
use crate::raster::{Plane, RgbImage};
use crate::rig::Rig;
use crate::{Error, Result};
use aggregate::banded::{self, BandState, Bands};
use aggregate::{SweepState, sweep};
use kernel::{Frame, Phase};
use simd::dispatch;
use workspace::{Workspace, grow};

/// The largest workspace one call may allocate.
pub const MAX_WORKSPACE_BYTES: usize = 8 << 30;

/// The matcher's result, in the bottom camera's pixel grid ([`Sgm::compute_rectified`] brings a
/// tilted baseline's back from the frame it was matched in).
#[derive(Clone, Debug)]
pub struct SgmOutput {
    /// Angular disparity `θ_bottom − θ_top` in radians (`rows · π/H`); NaN where invalid.
    pub disparity_rad: Plane<f32>,
    /// Radial depth from the bottom camera (law of sines), metres; NaN where invalid.
    pub depth_m: Plane<f32>,
    /// In `[0, 1]`, 0 where invalid (see the module docs).
    pub confidence: Plane<f32>,
    pub valid: Plane<bool>,
    /// The matches that passed the uniqueness and consistency tests but not the local support (a
    /// textureless or repetitive surface, filled in by the path penalties), unfiltered: angular
    /// disparity and depth as above, NaN elsewhere. Often right, sometimes a period off: not
    /// part of the answer, but fusion takes them as weak anchors where SGM has nothing better.
    pub weak_disparity_rad: Plane<f32>,
    pub weak_depth_m: Plane<f32>,
    pub timings: SgmTimings,
}

impl SgmOutput {
    /// This result against the exact depth `gt_depth` of the bottom camera of `rig`, within
    /// `polar_limit_deg` ([`DisparityScore`]).
    pub fn score(&self, gt_depth: &Plane<f32>, rig: VerticalRig, polar_limit_deg: f64) -> DisparityScore {
        let size = Equirect::new(gt_depth.width(), gt_depth.height()).expect("the output's own grid");
        let rows: Vec<f32> = self.disparity_rad.data().iter().map(|&r| size.disparity_rows(f64::from(r)) as f32).collect();
        DisparityScore::of(size, rig, gt_depth, &rows, polar_limit_deg)
    }

    /// Every map read through `back` (output pixel `i` takes the value at `back[i]`), in one pass.
    fn read_through(self, back: &[u32]) -> Self {
        let (w, h) = (self.depth_m.width(), self.depth_m.height());
        let src = (self.disparity_rad.data(), self.depth_m.data(), self.confidence.data(), self.valid.data(), self.weak_disparity_rad.data(), self.weak_depth_m.data());
        // SAFETY: every element of every row is written.
        let out = unsafe {
            written_by_rows(w, h, |y, o| {
                for (x, &s) in back[y * w..(y + 1) * w].iter().enumerate() {
                    let s = s as usize;
                    o.rad[x].write(src.0[s]);
                    o.depth[x].write(src.1[s]);
                    o.conf[x].write(src.2[s]);
                    o.valid[x].write(src.3[s]);
                    o.weak_rad[x].write(src.4[s]);
                    o.weak_depth[x].write(src.5[s]);
                }
            })
        };
        Self { timings: self.timings, ..out }
    }

    /// The maps fusion anchors on.
    pub fn maps(&self) -> crate::fusion::SgmMaps<'_> {
        crate::fusion::SgmMaps {
            depth_m: self.depth_m.data(),
            disparity_rad: self.disparity_rad.data(),
            confidence: self.confidence.data(),
            weak_depth_m: self.weak_depth_m.data(),
            weak_disparity_rad: self.weak_disparity_rad.data(),
            top: None,
        }
    }
}

/// Grey level of an RGB image, with OpenCV's `RGB2GRAY` fixed-point weights (0.299, 0.587, 0.114
/// in 14-bit fixed point, rounded), so that both matchers of the benchmark see the same pixels.
pub fn luma(rgb: &RgbImage) -> Plane<u8> {
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let data = rgb.pixels().map(|p| ((p[0] as u32 * 4899 + p[1] as u32 * 9617 + p[2] as u32 * 1868 + (1 << 13)) >> 14) as u8).collect();
    Plane::from_vec(w, h, data)
}

/// Lanes per pixel for `d` candidates: `d` rounded up to a multiple of 32 (one AVX-512 register of
/// `u16`, two AVX2 ones).
pub(crate) fn lanes(d: usize) -> usize {
    d.div_ceil(32) * 32
}

/// A matcher with its reusable workspace: keep one per thread of work and call
/// [`Sgm::compute`] for each pair; buffers grow to the largest image seen and are then reused.
pub struct Sgm {
    params: SgmParams,
    isa: Isa,
    /// Whether the AVX-512 sweeps may use `u8` path lanes where they are exact.
    u8_paths: bool,
    ws: Workspace,
    /// The pyramid search's coarse level.
    pyramid: Pyramid,
    /// The largest workspace a call has sized ([`Workspace::bytes_needed`]): buffers only grow.
    ws_bytes: usize,
}

/// Bytes of workspace a matcher needs for a `width × height` pair with `num_disparities`
/// candidates (an upper bound of what either kernel allocates), before it allocates them.
pub fn workspace_bytes(width: usize, height: usize, num_disparities: usize) -> usize {
    let full = Workspace::bytes_needed(width, height, num_disparities, lanes(num_disparities));
    // The pyramid's coarse level (its workspace and images) and the bands.
    let (wc, hc) = pyramid::coarse_size(width, height);
    let dc = pyramid::coarse_disparities(num_disparities, hc);
    full + Workspace::bytes_needed(wc, hc, dc, lanes(dc)) + 2 * wc * hc + 4 * width * height
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Sgm {
    /// A matcher on the best instruction-set level that passed the start-up check
    /// ([`kernel_check`], run on the first call in the process).
    pub fn new(params: SgmParams) -> Self {
        Self::at_level(params, kernel_check().isa)
    }

    /// A matcher on `isa` (which the CPU must support), without the start-up check.
    fn at_level(params: SgmParams, isa: Isa) -> Self {
        Self { params, isa, u8_paths: true, ws: Workspace::default(), pyramid: Pyramid::default(), ws_bytes: 0 }
    }

    /// Allows (the default) or forbids the sweeps' `u8` path lanes. They run only where exact
    /// ([`Sgm::uses_u8_paths`]), so this changes the speed, never the result; benchmarks and
    /// tests use `false` to run the `u16` lanes.
    pub fn with_u8_paths(mut self, allow: bool) -> Self {
        self.u8_paths = allow;
        self
    }

    /// Whether [`Sgm::compute`] runs the sweeps with `u8` path lanes: allowed, every path cost
    /// within `u8` ([`SgmParams::path_costs_fit_u8`]), and on the AVX-512 level AVX512_VBMI and
    /// `D` rounded up to 32 a multiple of 64 (the auto-vectorised sweeps of the other levels take
    /// any `D`).
    pub fn uses_u8_paths(&self) -> bool {
        let p = &self.params;
        self.u8_paths && aggregate::uses_u8_paths(self.isa, lanes(p.num_disparities), p.census.bits() as u8, &p.p2_table())
    }

    /// Forces an instruction-set level (tests compare them; the default is the best detected).
    /// Levels the CPU lacks fall back to the best it has.
    pub fn with_isa(mut self, isa: Isa) -> Self {
        if Isa::available().contains(&isa) {
            self.isa = isa;
        }
        self
    }

    pub fn isa(&self) -> Isa {
        self.isa
    }

    pub fn params(&self) -> &SgmParams {
        &self.params
    }

    /// Bytes this matcher's workspace holds (an upper bound; see [`workspace_bytes`]).
    pub fn workspace_bytes(&self) -> usize {
        self.ws_bytes
    }

    /// Matches one pair of grey images of an aligned (or rectified) rig.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] when the parameters do not fit the size (`D ≥ H`, …), the rig's top
    /// camera is turned (rectify the top image and pass [`Rig::aligned`]) or the workspace would
    /// exceed [`MAX_WORKSPACE_BYTES`].
    pub fn compute(&mut self, pool: &rayon::ThreadPool, pair: StereoPair<&Plane<u8>>, rig: &Rig) -> Result<SgmOutput> {
        self.run(pool, pair, rig, None)
    }

    /// Matches the pair that `rectification` made ([`crate::rectify::Rectification::grey_pair`])
    /// for `rig`, and returns its maps in the bottom camera's own grid: for a tilted baseline the
    /// output stage reads them back, each bottom pixel taking the value of its nearest pixel of
    /// the frame it was matched in (depth is a distance from the bottom camera's centre,
    /// unchanged by the rotation, and a nearest value mixes no depths across an edge);
    /// disparities stay those of that frame, where they were measured. The rectification depends
    /// on the rig's orientation only, so one made for another rig of the same orientation serves
    /// (the pipeline caches it); the depth is triangulated with `rig`'s own baseline.
    ///
    /// # Errors
    /// As [`Sgm::compute`]; [`Error::InvalidInput`] when `rectification` is not for `rig`'s
    /// orientation and the pair's size.
    pub fn compute_rectified(&mut self, pool: &rayon::ThreadPool, pair: StereoPair<&Plane<u8>>, rig: &Rig, rectification: &crate::rectify::Rectification) -> Result<SgmOutput> {
        if !rectification.is_for(pair.size(), rig) {
            return Err(Error::invalid("the rectification was made for another rig orientation or image size"));
        }
        self.run(pool, pair, &rig.aligned(), rectification.bottom_grid_sources())
    }

    /// [`Sgm::compute`], the outputs read through `back` (each output pixel's index in the
    /// matched frame) when given.
    fn run(&mut self, pool: &rayon::ThreadPool, pair: StereoPair<&Plane<u8>>, rig: &Rig, back: Option<&[u32]>) -> Result<SgmOutput> {
        let t_all = Instant::now();
        let size = pair.size();
        self.check(size, rig)?;
        let (top, bottom) = pair.into_parts();
        let baseline_m = rig.baseline_m();
        let (w, h) = (size.width(), size.height());
        let mut t = SgmTimings::default();
        let kernel = Kernel { isa: self.isa, u8_paths: self.uses_u8_paths() };
        let p = &self.params;
        let banded = match self.plan(size) {
            Plan::Full => false,
            Plan::Pyramid => {
                timed(&mut t.coarse_ms, || coarse_level(pool, kernel, p, &mut self.pyramid, &mut self.ws, top.data(), bottom.data(), w, h));
                true
            }
        };
        let ws = &mut self.ws;
        match_level(pool, kernel, p, ws, top.data(), bottom.data(), w, h, banded, &mut t);
        let weak = timed(&mut t.filter_ms, || filters(pool, p, ws, w, h, true));
        let in_filtered = post_filters(pool, kernel.isa, p, ws, w, h, &mut t);
        let disp = if in_filtered { &ws.filtered[..w * h] } else { &ws.disp[..w * h] };
        let weak = weak.then(|| &ws.weak[..w * h]);
        let margin = if banded {
            let c = &self.pyramid.ws;
            let (wc, hc) = pyramid::coarse_size(w, h);
            timed(&mut t.output_ms, || pyramid::whole_range_margin(pool, &ws.margin[..w * h], &c.margin[..wc * hc], w, wc, hc, &mut ws.margin_all));
            &ws.margin_all[..w * h]
        } else {
            &ws.margin[..w * h]
        };
        let out = timed(&mut t.output_ms, || {
            let out = outputs(kernel.isa, pool, size, baseline_m, disp, margin, &ws.diff[..w * h], p.consistency_tolerance_px, weak);
            match back {
                Some(back) => pool.install(|| out.read_through(back)),
                None => out,
            }
        });
        t.total_ms = ms(t_all);
        Ok(SgmOutput { timings: t, ..out })
    }

    /// The search [`Sgm::compute`] runs for `size`: the pyramid needs a coarse level of at least
    /// [`pyramid::MIN_COARSE_HEIGHT`] rows.
    fn plan(&self, size: Equirect) -> Plan {
        match self.params.search {
            Search::Pyramid if size.height() / 2 >= pyramid::MIN_COARSE_HEIGHT => Plan::Pyramid,
            _ => Plan::Full,
        }
    }

    /// Checks the parameters against the size, the rig's orientation and the workspace size, and
    /// notes the workspace's size.
    fn check(&mut self, size: Equirect, rig: &Rig) -> Result<()> {
        let p = &self.params;
        p.validate(size)?;
        if !rig.top_rotation().is_identity() {
            return Err(Error::invalid(format!(
                "the rig's top camera is turned by {:?}°: SGM matches a rectified pair (rectify the top image and pass the aligned rig)",
                rig.top_rotation().degrees()
            )));
        }
        let (w, h, d) = (size.width(), size.height(), p.num_disparities);
        let need = workspace_bytes(w, h, d);
        if need > MAX_WORKSPACE_BYTES {
            return Err(Error::invalid(format!(
                "{w}×{h} with D = {d} needs {} MiB of workspace, above the {} MiB limit: use a smaller image or D",
                need >> 20,
                MAX_WORKSPACE_BYTES >> 20
            )));
        }
        self.ws_bytes = self.ws_bytes.max(need);
        Ok(())
    }

    /// Intermediate results of the last [`Sgm::compute`], for the stage tests.
    #[cfg(test)]
    pub(crate) fn workspace(&self) -> &Workspace {
        &self.ws
    }
}

/// Which kernels a call runs: the instruction-set level, and `u8` path lanes where exact.
#[derive(Clone, Copy)]
struct Kernel {
    isa: Isa,
    u8_paths: bool,
}

enum Plan {
    Full,
    Pyramid,
}

/// Runs `f`, adding its wall time to `ms_acc`.
fn timed<R>(ms_acc: &mut f64, f: impl FnOnce() -> R) -> R {
    let t = Instant::now();
    let r = f();
    *ms_acc += ms(t);
    r
}

/// The pyramid's coarse level: its images, workspace and parameters.
#[derive(Default)]
struct Pyramid {
    top: Vec<u8>,
    bottom: Vec<u8>,
    ws: Workspace,
    /// Each coarse pixel's band (`pyramid::bands`).
    bands: Vec<(u16, u16)>,
}

/// The coarse level's parameters for the full-resolution `p` on a coarse image `hc` rows high:
/// the whole range at half resolution, the tests that drop pixels, no median or smoothing (the
/// bands need the coarse disparity only to within a row).
fn coarse_params(p: &SgmParams, hc: usize) -> SgmParams {
    SgmParams {
        num_disparities: pyramid::coarse_disparities(p.num_disparities, hc),
        median: false,
        smooth_radius: 0,
        speckle_max_px: p.speckle_max_px / 4,
        search: Search::Full,
        ..p.clone()
    }
}

/// Matches the half-resolution pair and writes the bands of the full-resolution rows into
/// `fine.band_lo` / `fine.band_n`.
#[allow(clippy::too_many_arguments)]
fn coarse_level(pool: &rayon::ThreadPool, kernel: Kernel, p: &SgmParams, pyr: &mut Pyramid, fine: &mut Workspace, top: &[u8], bottom: &[u8], w: usize, h: usize) {
    let (wc, hc) = pyramid::coarse_size(w, h);
    workspace::grow(&mut pyr.top, wc * hc);
    workspace::grow(&mut pyr.bottom, wc * hc);
    pyramid::downsample(pool, top, w, &mut pyr.top[..wc * hc]);
    pyramid::downsample(pool, bottom, w, &mut pyr.bottom[..wc * hc]);
    let cp = coarse_params(p, hc);
    let lut = cp.p2_table();
    let u8_paths = kernel.u8_paths && aggregate::uses_u8_paths(kernel.isa, lanes(cp.num_disparities), cp.census.bits() as u8, &lut);
    let mut t = SgmTimings::default();
    let ck = Kernel { isa: kernel.isa, u8_paths };
    match_level(pool, ck, &cp, &mut pyr.ws, &pyr.top[..wc * hc], &pyr.bottom[..wc * hc], wc, hc, false, &mut t);
    filters(pool, &cp, &mut pyr.ws, wc, hc, false);
    let y0 = polar::first_matched_row(h, p.polar_limit_deg);
    let coarse = pyramid::Coarse {
        w: wc,
        h: hc,
        disp: &pyr.ws.disp[..wc * hc],
        disp_int: &pyr.ws.disp_int[..wc * hc],
        y0: polar::first_matched_row(hc, cp.polar_limit_deg),
    };
    let d = p.num_disparities;
    workspace::grow(&mut fine.band_lo, w * h);
    workspace::grow(&mut fine.band_n, w * h);
    pyramid::bands(pool, &coarse, w, h, y0, d, lanes(d), &mut pyr.bands, &mut fine.band_lo, &mut fine.band_n);
}

/// One level's matching: census, the two sweeps with winner-take-all, the consistency check and
/// the polar rule, into `ws.disp` (sub-pixel rows, NaN where invalid), `ws.margin`, `ws.diff`,
/// `ws.disp_int` and `ws.support`. `banded`: over the bands in `ws.band_lo` / `ws.band_n`.
#[allow(clippy::too_many_arguments)]
fn match_level(pool: &rayon::ThreadPool, kernel: Kernel, p: &SgmParams, ws: &mut Workspace, top: &[u8], bottom: &[u8], w: usize, h: usize, banded: bool, timings: &mut SgmTimings) {
    let (d, isa) = (p.num_disparities, kernel.isa);
    let dp = lanes(d);
    // The banded sweeps are the auto-vectorised ones, with `u16` lanes.
    let u8_paths = kernel.u8_paths && !banded;
    let avx512 = !banded && aggregate::uses_avx512(isa, dp);
    ws.ensure(w, h, dp, !avx512);

    // Matched rows: `y0..h` (see § Polar rows), `hc` of them; the sweeps and WTA see them as
    // an image of their own (row `y0` is its row 0), which the planes below are cut to.
    let y0 = polar::first_matched_row(h, p.polar_limit_deg);
    let hc = h - y0;
    timed(&mut timings.census_ms, || {
        // The census of the whole images: the windows of row `y0` reach the rows above it.
        census::census(isa, pool, bottom, w, h, p.census, &mut ws.bcen);
        census::census(isa, pool, top, w, h, p.census, &mut ws.tcen);
        let tcen = &ws.tcen[y0 * w..w * h];
        #[cfg(target_arch = "x86_64")]
        if avx512 {
            let hs = aggregate::avx512::column_stride(hc, dp);
            ws.top_census_cols.grow(w * hs);
            aggregate::avx512::columns(pool, tcen, w, hc, dp, ws.top_census_cols.as_mut_slice());
        }
        if !avx512 {
            ws.top_census_cols.grow(w * hc);
            census::transpose(pool, tcen, w, hc, ws.top_census_cols.as_mut_slice());
        }
    });

    let lut = p.p2_table();
    let [p1l, p1r, padmask] = kernel::lane_tables(p.p1, d, dp);
    let frame = Frame {
        w,
        h: hc,
        d,
        dp,
        img: &bottom[y0 * w..],
        bcen: &ws.bcen[y0 * w..w * h],
        top_census_cols: ws.top_census_cols.as_slice(),
        max_cost: p.census.bits() as u8,
        p1l: &p1l,
        p1r: &p1r,
        padmask: &padmask,
        lut: &lut,
        diag: p.paths == Paths::Eight,
        warmup: p.warmup(w),
        u8_paths,
    };
    let bands = Bands { lo: &ws.band_lo[..if banded { hc * w } else { 0 }], n: &ws.band_n[..if banded { hc * w } else { 0 }] };
    let mid = hc / 2;
    // `down`: the forward sweep (rows top to bottom), `up`: the backward one.
    let [down, up] = &mut ws.sweeps;
    let [down_bands, up_bands] = &mut ws.band_sweeps;
    if banded {
        down_bands.start(w, d, dp);
        up_bands.start(w, d, dp);
    } else {
        down.start(isa, w, d, dp, u8_paths);
        up.start(isa, w, d, dp, u8_paths);
    }
    // One sweep of either search.
    let run = |st: &mut SweepState, bst: &mut BandState, rows: std::ops::Range<usize>, forward: bool, phase: &mut Phase<'_>| {
        if banded {
            banded::sweep(isa, &frame, bands, bst, rows, forward, phase)
        } else {
            sweep(isa, &frame, st, rows, forward, phase)
        }
    };

    timed(&mut timings.sweep_store_ms, || {
        let (vol_top, vol_bottom) = ws.vol.as_mut_slice()[..w * hc * dp].split_at_mut(mid * w * dp);
        let (c_top, c_bottom) = ws.costs.split_at_mut(if avx512 { 0 } else { mid * w * dp });
        pool.join(
            || run(down, down_bands, 0..mid, true, &mut Phase::Store { vol: vol_top, costs: c_top }),
            || run(up, up_bands, mid..hc, false, &mut Phase::Store { vol: vol_bottom, costs: c_bottom }),
        );
    });

    timed(&mut timings.sweep_finish_ms, || {
        // The rows not matched: no winner, no support, no top candidates.
        ws.disp_int[..y0 * w].fill(0);
        ws.support[..y0 * w].fill(0);
        ws.disp[..y0 * w].fill(f32::NAN);
        ws.margin[..y0 * w].fill(0.0);
        {
            let (vol_top, vol_bottom) = ws.vol.as_slice()[..w * hc * dp].split_at(mid * w * dp);
            let (c_top, c_bottom) = ws.costs.split_at(if avx512 { 0 } else { mid * w * dp });
            let (di_top, di_bottom) = ws.disp_int[y0 * w..w * h].split_at_mut(mid * w);
            let (r_top, r_bottom) = ws.raw[y0 * w..w * h].split_at_mut(mid * w);
            let (s_top, s_bottom) = ws.support[y0 * w..w * h].split_at_mut(mid * w);
            ws.top_a[..w * h].fill(u32::MAX);
            ws.top_b[..w * h].fill(u32::MAX);
            let top_a = &mut ws.top_a[y0 * w..w * h];
            let top_b = &mut ws.top_b[y0 * w..w * h];
            pool.join(
                || {
                    let mut ph = Phase::Finish { vol: vol_bottom, costs: c_bottom, disp_int: di_bottom, raw: r_bottom, support: s_bottom, top: top_a };
                    run(down, down_bands, mid..hc, true, &mut ph)
                },
                || {
                    let mut ph = Phase::Finish { vol: vol_top, costs: c_top, disp_int: di_top, raw: r_top, support: s_top, top: top_b };
                    run(up, up_bands, 0..mid, false, &mut ph)
                },
            );
        }
        let m = y0 * w..w * h;
        wta::finish(isa, pool, &ws.raw[m.clone()], &ws.disp_int[m.clone()], w, d, p.uniqueness_pct, p.subpixel, &mut ws.disp[m.clone()], &mut ws.margin[m.clone()]);
        if banded {
            banded::band_edge_rule(&mut ws.disp[m.clone()], &ws.disp_int[m], bands, w, d);
        }
    });

    timed(&mut timings.consistency_ms, || {
        consistency::consistency(pool, &mut ws.disp[..w * h], &ws.disp_int[..w * h], &ws.top_a[..w * h], &ws.top_b[..w * h], w, p.consistency_tolerance_px, &mut ws.diff[..w * h]);
        // Polar rows take no part in the median either.
        for y in (0..h).filter(|&y| polar::row_is_polar(y, h, p.polar_limit_deg)) {
            ws.disp[y * w..(y + 1) * w].fill(f32::NAN);
        }
    });
}

/// The tests that only drop pixels, local support and speckles, on `ws.disp`. With `keep_weak`
/// the matches the local support drops move to `ws.weak` (NaN elsewhere); returns whether they
/// did (there is no such test without [`SgmParams::min_support_bits`]).
fn filters(pool: &rayon::ThreadPool, p: &SgmParams, ws: &mut Workspace, w: usize, h: usize, keep_weak: bool) -> bool {
    let n = w * h;
    let weak = match p.min_support_bits {
        Some(min_bits) if keep_weak => {
            grow(&mut ws.supported, n);
            grow(&mut ws.weak, n);
            support::verdicts(pool, &mut ws.supported[..n], &ws.support[..n], w, h, min_bits);
            pool.install(|| {
                ws.disp[..n].par_chunks_mut(w).zip(ws.weak[..n].par_chunks_mut(w)).zip(ws.supported[..n].par_chunks(w)).for_each(|((d, wk), s)| {
                    for ((d, wk), &s) in d.iter_mut().zip(wk).zip(s) {
                        (*d, *wk) = if s { (*d, f32::NAN) } else { (f32::NAN, *d) };
                    }
                })
            });
            true
        }
        Some(min_bits) => {
            support::apply(pool, &mut ws.disp[..n], &ws.support[..n], w, h, min_bits);
            false
        }
        None => false,
    };
    speckle::filter(pool, &mut ws.disp[..n], w, h, p.speckle_max_px, p.speckle_range_rows, &mut ws.speckle);
    weak
}

/// The median and the edge-aware smoothing; returns whether the result is in `ws.filtered`
/// (else `ws.disp`: each filter writes the other buffer).
fn post_filters(pool: &rayon::ThreadPool, isa: Isa, p: &SgmParams, ws: &mut Workspace, w: usize, h: usize, t: &mut SgmTimings) -> bool {
    let mut in_filtered = false;
    timed(&mut t.median_ms, || {
        if p.median {
            median::median(isa, pool, &ws.disp[..w * h], w, h, &mut ws.filtered);
            in_filtered = true;
        }
    });
    timed(&mut t.smooth_ms, || {
        if p.smooth_radius > 0 {
            let (src, dst) = if in_filtered { (&ws.filtered, &mut ws.disp) } else { (&ws.disp, &mut ws.filtered) };
            // On an image narrower than the window, the window shrinks to the image.
            let radius = p.smooth_radius.min((w - 1) / 2);
            let win = smooth::Window { radius, range_rows: p.smooth_range_rows, range_rel: p.smooth_range_rel };
            smooth::smooth(isa, pool, &src[..w * h], w, h, win, &mut dst[..w * h]);
            in_filtered = !in_filtered;
        }
    });
    in_filtered
}

/// `(sin a, cos a)` of each lane, `0 ≤ a < π`: Taylor series of degree 17/16 at `a/4` (error below 1e-16
/// there) and two angle doublings — accurate to a few ulp of `f64`, far below the `f32` of the
/// outputs, and branch-free, so that the output loop vectorises.
#[inline(always)]
fn sin_cos_small<const C: usize>(a: &[f64; C]) -> ([f64; C], [f64; C]) {
    // sin b = b·(1 − b²/(2·3)·(1 − b²/(4·5)·(…))), cos b = 1 − b²/(1·2)·(1 − b²/(3·4)·(…)).
    const INV_S: [f64; 8] = [1.0 / 6.0, 1.0 / 20.0, 1.0 / 42.0, 1.0 / 72.0, 1.0 / 110.0, 1.0 / 156.0, 1.0 / 210.0, 1.0 / 272.0];
    const INV_C: [f64; 8] = [1.0 / 2.0, 1.0 / 12.0, 1.0 / 30.0, 1.0 / 56.0, 1.0 / 90.0, 1.0 / 132.0, 1.0 / 182.0, 1.0 / 240.0];
    let (mut s, mut c) = ([0f64; C], [0f64; C]);
    for j in 0..C {
        let b = a[j] * 0.25;
        let b2 = b * b;
        let (mut sj, mut cj) = (1.0, 1.0);
        for k in (0..8).rev() {
            sj = 1.0 - b2 * INV_S[k] * sj;
            cj = 1.0 - b2 * INV_C[k] * cj;
        }
        let (sj, cj) = (b * sj, cj);
        let (sj, cj) = (2.0 * sj * cj, (cj - sj) * (cj + sj));
        (s[j], c[j]) = (2.0 * sj * cj, (cj - sj) * (cj + sj));
    }
    (s, c)
}

/// What the output stage needs of one row.
struct OutRow<'a> {
    rad_per_px: f64,
    baseline_m: f64,
    lat: f64,
    tol: f32,
    disp: &'a [f32],
    margin: &'a [f32],
    diff: &'a [u16],
    /// The weak matches' rows, NaN elsewhere (`None`: no local-support test).
    weak: Option<&'a [f32]>,
}

/// One row of each output plane, written by the output stage.
struct OutPlanes<'a> {
    rad: &'a mut [MaybeUninit<f32>],
    depth: &'a mut [MaybeUninit<f32>],
    conf: &'a mut [MaybeUninit<f32>],
    valid: &'a mut [MaybeUninit<bool>],
    weak_rad: &'a mut [MaybeUninit<f32>],
    weak_depth: &'a mut [MaybeUninit<f32>],
}

dispatch!(fn output_row(r: &OutRow<'_>, o: OutPlanes<'_>) => output_row_body);

/// Writes every element of the row's planes (as long as `r.disp`).
#[inline(always)]
fn output_row_body(r: &OutRow<'_>, o: OutPlanes<'_>) {
    // Chunks of `C` pixels, each step a loop over the chunk's lanes into local arrays (one pixel
    // at a time, the loop stayed scalar: too many streams for LLVM's run-time overlap checks).
    const C: usize = 8;
    let (sl, cl) = r.lat.sin_cos();
    let n = r.disp.len();
    for k in (0..n).step_by(C) {
        let len = C.min(n - k);
        let (mut dpx, mut m, mut df) = ([0f32; C], [0f32; C], [0u16; C]);
        dpx[..len].copy_from_slice(&r.disp[k..k + len]);
        m[..len].copy_from_slice(&r.margin[k..k + len]);
        df[..len].copy_from_slice(&r.diff[k..k + len]);
        // A pixel is in the answer or a weak match, never both: one triangulation for either.
        let mut is_weak = [false; C];
        if let Some(weak) = r.weak {
            for j in 0..len {
                is_weak[j] = dpx[j].is_nan() && !weak[k + j].is_nan();
                if is_weak[j] {
                    dpx[j] = weak[k + j];
                }
            }
        }
        let (mut ra, mut de, mut co, mut va) = out_pixels(r, sl, cl, &dpx, &m, &df);
        let (mut wr, mut wd) = ([f32::NAN; C], [f32::NAN; C]);
        for j in 0..len {
            if is_weak[j] {
                (wr[j], wd[j]) = (ra[j], de[j]);
                (ra[j], de[j], co[j], va[j]) = (f32::NAN, f32::NAN, 0.0, false);
            }
        }
        put(&mut o.rad[k..k + len], &ra[..len]);
        put(&mut o.depth[k..k + len], &de[..len]);
        put(&mut o.conf[k..k + len], &co[..len]);
        put(&mut o.valid[k..k + len], &va[..len]);
        put(&mut o.weak_rad[k..k + len], &wr[..len]);
        put(&mut o.weak_depth[k..k + len], &wd[..len]);
    }
}

/// Writes `src` into `dst` (of the same length).
#[inline(always)]
fn put<T: Copy>(dst: &mut [MaybeUninit<T>], src: &[T]) {
    for (o, &v) in dst.iter_mut().zip(src) {
        o.write(v);
    }
}

/// `C` pixels' (radians, depth, confidence, valid) from their sub-pixel rows, margins and
/// bottom↔top disagreements; `sl`, `cl`: sine and cosine of the row's latitude.
#[inline(always)]
#[allow(clippy::type_complexity)]
fn out_pixels<const C: usize>(r: &OutRow<'_>, sl: f64, cl: f64, dpx: &[f32; C], m: &[f32; C], df: &[u16; C]) -> ([f32; C], [f32; C], [f32; C], [bool; C]) {
    use std::f64::consts::PI;
    let mut a = [0f64; C];
    for j in 0..C {
        // NaN, and disparities ≤ 0 (at or beyond infinity: no finite depth), are invalid.
        a[j] = if dpx[j] > 0.0 { dpx[j] as f64 } else { 1.0 } * r.rad_per_px;
    }
    let (sin_a, cos_a) = sin_cos_small(&a);
    let (mut ra, mut de, mut co, mut va) = ([0f32; C], [0f32; C], [0f32; C], [false; C]);
    for j in 0..C {
        let z = r.baseline_m * (cl * cos_a[j] + sl * sin_a[j]) / sin_a[j];
        // Beyond θ_top = −π/2 (or a ≥ π) no point in front of both cameras has this disparity.
        let ok = (dpx[j] > 0.0) & (r.lat - a[j] >= -PI / 2.0) & (a[j] < PI) & (z.abs() < f64::INFINITY) & (z > 0.0);
        ra[j] = if ok { a[j] as f32 } else { f32::NAN };
        de[j] = if ok { z as f32 } else { f32::NAN };
        co[j] = if ok { confidence(m[j], dpx[j], df[j], r.tol) } else { 0.0 };
        va[j] = ok;
    }
    (ra, de, co, va)
}

/// The uniqueness margin at which a match counts as unique (see the module docs).
const FULL_MARGIN: f32 = 0.85;

/// The disparity, in rows, below which a match's own precision halves its confidence: a match is
/// off by a fraction of a row (and now and then by a row), so at a disparity of a row or two the
/// depth is uncertain by tens of per cent whatever the margin.
const HALF_PRECISION_ROWS: f32 = 1.25;

/// The factor of a match's confidence that its disparity (rows) sets, `d² / (d² + 1.25²)`: the
/// precision of the depth it gives. Fusion, which models that precision itself, divides it out.
#[inline(always)]
pub fn precision(disparity_rows: f32) -> f32 {
    let d2 = disparity_rows * disparity_rows;
    d2 / (d2 + HALF_PRECISION_ROWS * HALF_PRECISION_ROWS)
}

/// A valid pixel's confidence from its margin `m`, disparity (rows) and bottom↔top disagreement
/// `diff` under the consistency tolerance `tol` (see the module docs).
#[inline(always)]
fn confidence(m: f32, disparity: f32, diff: u16, tol: f32) -> f32 {
    (m / FULL_MARGIN).clamp(0.0, 1.0) * precision(disparity) * (1.0 - f32::from(diff) / (tol + 1.0))
}

/// Rows → radians → depth, confidence and validity of every pixel, and radians and depth of the
/// weak matches (`weak`: their rows where `disp_rows` is NaN). Depth is the exact law-of-sines
/// triangulation of [`VerticalRig::depth_from_disparity`], `B·cos(θ − a)/sin a`, evaluated as
/// `B·(cos θ·cos a + sin θ·sin a)/sin a` with per-row `θ` and [`sin_cos_small`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn outputs(
    isa: Isa,
    pool: &rayon::ThreadPool,
    size: Equirect,
    baseline_m: f64,
    disp_rows: &[f32],
    margin: &[f32],
    diff: &[u16],
    tolerance: Option<u16>,
    weak: Option<&[f32]>,
) -> SgmOutput {
    let (w, h) = (size.width(), size.height());
    let tol = tolerance.unwrap_or(0) as f32;
    // SAFETY: `output_row` writes every element of the row's planes (`output_row_body` covers
    // `0..w`).
    pool.install(|| unsafe {
        written_by_rows(w, h, |y, planes| {
            let row = OutRow {
                rad_per_px: size.rad_per_px(),
                baseline_m,
                lat: size.latitude(y as f64),
                tol,
                disp: &disp_rows[y * w..(y + 1) * w],
                margin: &margin[y * w..(y + 1) * w],
                diff: &diff[y * w..(y + 1) * w],
                weak: weak.map(|s| &s[y * w..(y + 1) * w]),
            };
            output_row(isa, &row, planes);
        })
    })
}

/// A result's six `w × h` planes made row by row (in parallel on the current pool) by
/// `fill(row, its planes)`. Fresh planes every call (the caller owns them), written without
/// zeroing them first: under jemalloc a zeroed allocation of this size clears reused memory, a
/// pass of its own.
///
/// # Safety
/// `fill` must write every element of the six rows it is given.
unsafe fn written_by_rows(w: usize, h: usize, fill: impl Fn(usize, OutPlanes<'_>) + Sync) -> SgmOutput {
    let n = w * h;
    let (mut rad, mut depth, mut conf, mut valid) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
    let (mut weak_rad, mut weak_depth) = (Vec::with_capacity(n), Vec::with_capacity(n));
    rad.spare_capacity_mut()[..n]
        .par_chunks_mut(w)
        .zip(depth.spare_capacity_mut()[..n].par_chunks_mut(w))
        .zip(conf.spare_capacity_mut()[..n].par_chunks_mut(w).zip(valid.spare_capacity_mut()[..n].par_chunks_mut(w)))
        .zip(weak_rad.spare_capacity_mut()[..n].par_chunks_mut(w).zip(weak_depth.spare_capacity_mut()[..n].par_chunks_mut(w)))
        .enumerate()
        .for_each(|(y, (((rad, depth), (conf, valid)), (weak_rad, weak_depth)))| fill(y, OutPlanes { rad, depth, conf, valid, weak_rad, weak_depth }));
    // SAFETY: `fill` wrote every element of every row (the caller's contract), and the rows
    // cover `0..n`.
    unsafe {
        rad.set_len(n);
        depth.set_len(n);
        conf.set_len(n);
        valid.set_len(n);
        weak_rad.set_len(n);
        weak_depth.set_len(n);
    }
    SgmOutput {
        disparity_rad: Plane::from_vec(w, h, rad),
        depth_m: Plane::from_vec(w, h, depth),
        confidence: Plane::from_vec(w, h, conf),
        valid: Plane::from_vec(w, h, valid),
        weak_disparity_rad: Plane::from_vec(w, h, weak_rad),
        weak_depth_m: Plane::from_vec(w, h, weak_depth),
        timings: SgmTimings::default(),
    }
}
