//! The knobs of the matcher, with the defaults that the accuracy tests and the benchmark use.

use crate::geometry::{Equirect, VerticalRig};
use crate::{Error, Result};

/// Size of the census window (odd width and height, at most 64 pixels besides the centre).
///
/// The window is `width` columns by `height` rows. The epipolar lines of a vertical rig are
/// columns, so a window taller than it is wide is libSGM's 9×7 turned by 90°.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CensusWindow {
    pub width: usize,
    pub height: usize,
}

impl CensusWindow {
    /// 9 columns × 7 rows (libSGM's window).
    pub const W9H7: Self = Self { width: 9, height: 7 };
    /// 7 columns × 9 rows (libSGM's window turned along the vertical epipolar lines).
    pub const W7H9: Self = Self { width: 7, height: 9 };
    pub const W7H7: Self = Self { width: 7, height: 7 };
    pub const W5H5: Self = Self { width: 5, height: 5 };

    /// Number of bits of one census descriptor (= the largest Hamming cost).
    pub fn bits(&self) -> usize {
        self.width * self.height - 1
    }
}

/// How many aggregation paths.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Paths {
    /// Left↔right and up↔down only.
    Four,
    /// The four of [`Paths::Four`] and the four diagonals (Hirschmüller's usual choice).
    Eight,
}

/// How the matcher searches the disparity range.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Search {
    /// Coarse to fine: a half-resolution level over the whole range, then the full resolution
    /// over a per-pixel band around the coarse result (see `sgm::pyramid`). Images whose half
    /// resolution is under 8 rows run [`Search::Full`]. Its cost hardly grows with D and it
    /// keeps more pixels, but at the usual ranges it is slower than the full search: on AVX-512 a
    /// pixel's paths cost about as much over a band of 16 candidates as over a whole register of
    /// them, and the coarse level comes on top (see ARCHITECTURE.md and docs/performance.md).
    Pyramid,
    /// Every pixel over the whole range `0..D` (the default: the fastest at the usual ranges).
    #[default]
    Full,
}

impl Search {
    /// The name the CLI and the service take (`pyramid`, `full`).
    pub fn name(self) -> &'static str {
        match self {
            Search::Pyramid => "pyramid",
            Search::Full => "full",
        }
    }
}

impl std::str::FromStr for Search {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "pyramid" => Ok(Search::Pyramid),
            "full" => Ok(Search::Full),
            _ => Err(Error::invalid(format!("search {s:?} must be `pyramid` or `full`"))),
        }
    }
}

impl std::fmt::Display for Search {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Parameters of [`super::Sgm`]. `SgmParams::default()` is what the tests and the benchmark use,
/// except for `num_disparities`, which depends on the image size and rig (see
/// [`SgmParams::disparities_for_min_depth`]).
#[derive(Clone, Debug, PartialEq)]
pub struct SgmParams {
    /// Census window. Default 9 columns × 7 rows.
    pub census: CensusWindow,
    /// Number of disparity candidates `D`: rows `0..D` are searched (OpenCV's `numDisparities`).
    /// Must satisfy `1 ≤ D < H`. Default 64.
    pub num_disparities: usize,
    /// Penalty for a disparity change of one row between neighbours along a path. Default 10.
    pub p1: u16,
    /// Base penalty for larger disparity changes. Along a path step whose bottom-image intensities
    /// differ by `ΔI`, the penalty used is `max(P1 + 1, P2 · k / (k + ΔI))` with
    /// `k = p2_intensity_scale` (so edges, where depth jumps are likely, are cheaper to cross).
    /// Default 120 (libSGM's P2 for a 9×7 census).
    pub p2: u16,
    /// `k` of the adaptive P2 above; `0` switches adaptivity off (constant P2). Default 32.
    pub p2_intensity_scale: u16,
    /// Uniqueness ratio in percent (OpenCV's `uniquenessRatio`): a pixel is kept only if every
    /// disparity more than one row away from the best costs at least `best · 100 / (100 − u)`.
    /// Default 10.
    pub uniqueness_pct: u8,
    /// Aggregation paths. Default [`Paths::Eight`].
    pub paths: Paths,
    /// 3×3 median filter of the disparity (over valid neighbours; wraps in x). Default true.
    pub median: bool,
    /// Edge-aware smoothing after the median (see `sgm::smooth`): each valid pixel becomes the
    /// mean of the valid disparities within this radius that differ from its own `d` by at most
    /// `min(`[`SgmParams::smooth_range_rows`]`, `[`SgmParams::smooth_range_rel`]` · d)`. `0`
    /// disables it; a radius wider than the image shrinks to it. Default 3 (a 7 × 7 window).
    pub smooth_radius: usize,
    /// Largest disparity difference (rows) of a neighbour that [`SgmParams::smooth_radius`]
    /// averages in. Default 1, as [`SgmParams::speckle_range_rows`].
    pub smooth_range_rows: f32,
    /// … and at most this fraction of the pixel's own disparity (far pixels: a neighbour within
    /// 30 % of the disparity is within about 30 % of the depth). Default 0.3.
    pub smooth_range_rel: f32,
    /// Bottom↔top consistency: a pixel whose winner `d` disagrees by more than this many rows with
    /// the top image's winner at `(x, y + d)` is invalid. `None` disables the check. Default `Some(1)`.
    pub consistency_tolerance_px: Option<u16>,
    /// Rows whose |latitude| exceeds this (degrees) are invalid: near the poles the vertical
    /// parallax `∂d/∂depth ∝ cos θ` vanishes. Default 70°.
    pub polar_limit_deg: f64,
    /// Sub-pixel fit (equiangular) of the winner's cost and its two neighbours. Default true.
    pub subpixel: bool,
    /// Columns of warm-up that the two horizontal paths run before the seam, since a path around the
    /// 360° circle has no start. `None` = a full lap (W columns). Default `None`.
    pub seam_warmup_px: Option<usize>,
    /// Local support (see `sgm::support`): a pixel is invalid when, averaged over the
    /// [`SUPPORT_WINDOW`]² window around it, its own matching cost does not prefer the winner by
    /// at least this many Hamming bits over the best candidate more than one row away — i.e. the
    /// winner was carried in by the path penalties (textureless or repetitive surfaces) rather than
    /// seen by the census. `Some(0.0)`: the window's own costs must not, on average, prefer another
    /// disparity. `None` disables the test. Default `Some(0.0)`.
    pub min_support_bits: Option<f32>,
    /// Speckle filter (OpenCV's `filterSpeckles`, see `sgm::speckle`): 4-connected regions of valid
    /// pixels (wrapping in longitude) whose neighbours differ by at most
    /// [`SgmParams::speckle_range_rows`], smaller than this many pixels, are invalid. `0` disables
    /// the filter. Default 100.
    pub speckle_max_px: usize,
    /// Largest disparity step (rows) inside one speckle region. Default 1.
    pub speckle_range_rows: f32,
    /// Coarse-to-fine or exhaustive search. Default [`Search::Full`].
    pub search: Search,
}

/// Side of the square window of the local-support average ([`SgmParams::min_support_bits`]).
pub const SUPPORT_WINDOW: usize = 7;

impl Default for SgmParams {
    fn default() -> Self {
        Self {
            census: CensusWindow::W9H7,
            num_disparities: 64,
            p1: 10,
            p2: 120,
            p2_intensity_scale: 32,
            uniqueness_pct: 10,
            paths: Paths::Eight,
            median: true,
            smooth_radius: 3,
            smooth_range_rows: 1.0,
            smooth_range_rel: 0.3,
            consistency_tolerance_px: Some(1),
            polar_limit_deg: 70.0,
            subpixel: true,
            seam_warmup_px: None,
            min_support_bits: Some(0.0),
            speckle_max_px: 100,
            speckle_range_rows: 1.0,
            search: Search::Full,
        }
    }
}

/// The largest P2 allowed: the sum of 8 path costs, each at most `bits + P2`, must fit `u16`.
pub const MAX_P2: u16 = 4000;

impl SgmParams {
    /// `D = max_disparity_rows + 1` for a rig whose nearest point is `min_depth_m` away.
    pub fn disparities_for_min_depth(size: Equirect, baseline_m: f64, min_depth_m: f64) -> usize {
        VerticalRig::new(baseline_m).max_disparity_rows(size, min_depth_m) + 1
    }

    /// Checks the parameters against an image of `size`.
    ///
    /// # Errors
    /// [`Error::InvalidInput`] naming the parameter to change.
    pub fn validate(&self, size: Equirect) -> Result<()> {
        let c = self.census;
        if c.width % 2 == 0 || c.height % 2 == 0 || c.width == 0 || c.height == 0 || c.bits() > 64 || c.bits() == 0 {
            return Err(Error::invalid(format!(
                "census window {}×{} must have odd sides and at most 65 pixels",
                c.width, c.height
            )));
        }
        if c.width / 2 >= size.width() {
            return Err(Error::invalid(format!("census window {} wide is too wide for width {}", c.width, size.width())));
        }
        if self.num_disparities == 0 || self.num_disparities >= size.height() {
            return Err(Error::invalid(format!(
                "number of disparities D = {} must satisfy 1 ≤ D < image height {}",
                self.num_disparities,
                size.height()
            )));
        }
        if self.num_disparities > u16::MAX as usize {
            return Err(Error::invalid(format!("number of disparities D = {} exceeds 65535", self.num_disparities)));
        }
        if self.p1 == 0 || self.p2 <= self.p1 || self.p2 > MAX_P2 {
            return Err(Error::invalid(format!(
                "penalties P1 = {}, P2 = {} must satisfy 0 < P1 < P2 ≤ {MAX_P2}",
                self.p1, self.p2
            )));
        }
        if self.uniqueness_pct >= 100 {
            return Err(Error::invalid(format!("uniqueness ratio {} % must be below 100", self.uniqueness_pct)));
        }
        if !(0.0..=90.0).contains(&self.polar_limit_deg) {
            return Err(Error::invalid(format!("polar limit {}° must be within 0..=90", self.polar_limit_deg)));
        }
        if let Some(s) = self.min_support_bits
            && !s.is_finite()
        {
            return Err(Error::invalid(format!("minimum support {s} bits must be a finite number")));
        }
        if !(self.speckle_range_rows.is_finite() && self.speckle_range_rows >= 0.0) {
            return Err(Error::invalid(format!("speckle range {} rows must be a non-negative number", self.speckle_range_rows)));
        }
        if self.smooth_radius > super::smooth::MAX_RADIUS {
            return Err(Error::invalid(format!("smoothing radius {} must be at most {}", self.smooth_radius, super::smooth::MAX_RADIUS)));
        }
        if !(self.smooth_range_rows.is_finite() && self.smooth_range_rows > 0.0) {
            return Err(Error::invalid(format!("smoothing range {} rows must be a positive number", self.smooth_range_rows)));
        }
        if !(self.smooth_range_rel.is_finite() && self.smooth_range_rel > 0.0) {
            return Err(Error::invalid(format!("relative smoothing range {} must be a positive number", self.smooth_range_rel)));
        }
        if let Some(k) = self.seam_warmup_px
            && k > size.width()
        {
            return Err(Error::invalid(format!("seam warm-up {k} px exceeds the width {}", size.width())));
        }
        Ok(())
    }

    /// Warm-up columns for an image `width` wide.
    pub(crate) fn warmup(&self, width: usize) -> usize {
        self.seam_warmup_px.unwrap_or(width).min(width)
    }

    /// Whether every path cost fits `u8` (`bits + max P2 ≤ 255`, see `sgm::aggregate::avx512::u8_paths`), so
    /// that the AVX-512 sweeps can use `u8` path lanes (the default 9×7 census with P2 = 120:
    /// 62 + 120). Above that the `u16` kernel runs; P2 may go up to [`MAX_P2`].
    pub fn path_costs_fit_u8(&self) -> bool {
        super::kernel::u8_paths_fit(self.census.bits() as u8, &self.p2_table())
    }

    /// The adaptive P2 for every intensity difference `0..=255` (see [`SgmParams::p2`]).
    pub(crate) fn p2_table(&self) -> [u16; 256] {
        let mut t = [self.p2; 256];
        if self.p2_intensity_scale > 0 {
            let k = self.p2_intensity_scale as u32;
            for (di, v) in t.iter_mut().enumerate() {
                *v = ((self.p2 as u32 * k / (k + di as u32)) as u16).max(self.p1 + 1);
            }
        }
        t
    }
}
