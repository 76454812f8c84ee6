//! Fast stages against [`super::reference`], bit for bit, on random odd-sized inputs and every
//! instruction-set level this CPU has; accuracy and seam behaviour on an analytic room.

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::aggregate::{self, SweepState, portable, sweep};
#[cfg(target_arch = "x86_64")]
use super::aggregate::avx512;
use super::kernel::{Frame, Phase};
use super::reference as r;
use super::*;
use crate::geometry::Equirect;

/// [`Sgm::compute`] on two planes and a baseline, through the checked pair and rig (whose
/// constructors refuse mismatched sizes and bad baselines).
trait ComputeImages {
    fn compute_images(&mut self, pool: &rayon::ThreadPool, top: &Plane<u8>, bottom: &Plane<u8>, baseline_m: f64) -> crate::Result<SgmOutput>;
}

impl ComputeImages for Sgm {
    fn compute_images(&mut self, pool: &rayon::ThreadPool, top: &Plane<u8>, bottom: &Plane<u8>, baseline_m: f64) -> crate::Result<SgmOutput> {
        let rig = crate::rig::Rig::new(baseline_m, crate::rig::Rig::DEFAULT_MIN_DEPTH_M)?;
        self.compute(pool, crate::pair::StereoPair::new(top, bottom)?, &rig)
    }
}


/// The default parameters with the exhaustive search, which the reference implements.
fn full_search() -> SgmParams {
    SgmParams { search: Search::Full, ..SgmParams::default() }
}

fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap()
}

/// A random pair with some structure: the top image is the bottom one shifted down by a
/// smoothly varying number of rows, plus noise, so matching finds real minima.
fn random_pair(w: usize, h: usize, seed: u64) -> (Plane<u8>, Plane<u8>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let bottom: Vec<u8> = (0..w * h).map(|_| rng.random()).collect();
    let mut top = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let s = (3.0 + 2.0 * (x as f64 * 0.3).sin()) as usize;
            let src = y.saturating_sub(s);
            let n: i16 = rng.random_range(-6..=6);
            top[y * w + x] = (bottom[src * w + x] as i16 + n).clamp(0, 255) as u8;
        }
    }
    (Plane::from_vec(w, h, top), Plane::from_vec(w, h, bottom))
}

#[test]
fn census_matches_reference() {
    let p = pool(2);
    // Narrow rows, and rows of one or more 64-pixel AVX-512 blocks with and without a tail.
    let cases = [
        (13, 26, CensusWindow::W9H7, 1),
        (9, 18, CensusWindow::W7H9, 2),
        (7, 14, CensusWindow::W5H5, 3),
        (5, 10, CensusWindow::W7H7, 4),
        (11, 64, CensusWindow::W9H7, 5),
        (9, 133, CensusWindow::W7H9, 6),
        (12, 256, CensusWindow::W9H7, 7),
        (6, 71, CensusWindow::W5H5, 8),
    ];
    for (h, w, win, seed) in cases {
        let (_, img) = random_pair(w, h, seed);
        let want = r::census(&img, win.width, win.height);
        for isa in Isa::available() {
            let mut got = vec![0u64; w * h];
            census::census(isa, &p, img.data(), w, h, win, &mut got);
            assert_eq!(got, want, "{isa:?} {win:?} {w}×{h}");
        }
        let mut t = vec![0u64; w * h];
        census::transpose(&p, &want, w, h, &mut t);
        for y in 0..h {
            for x in 0..w {
                assert_eq!(t[x * h + y], want[y * w + x]);
            }
        }
    }
}

/// The AVX-512 column-major census layout (8 × 8 blocks and the scalar edges).
#[cfg(target_arch = "x86_64")]
#[test]
fn columns_layout() {
    let p = pool(2);
    for (w, h, dp) in [(8, 8, 32), (24, 17, 64), (13, 40, 32), (70, 9, 96), (5, 3, 32)] {
        let mut rng = ChaCha8Rng::seed_from_u64((w * h) as u64);
        let src: Vec<u64> = (0..w * h).map(|_| rng.random()).collect();
        let hs = avx512::column_stride(h, dp);
        let mut out = vec![u64::MAX; w * hs];
        avx512::columns(&p, &src, w, h, dp, &mut out);
        for x in 0..w {
            for y in 0..hs {
                let want = if y < h { src[y * w + x] } else { 0 };
                assert_eq!(out[x * hs + y], want, "{w}×{h} ({x}, {y})");
            }
        }
    }
}

#[test]
fn cost_rows_match_reference() {
    let p = pool(2);
    let (h, d) = (11, 7);
    let w = 2 * h;
    let (top, bottom) = random_pair(w, h, 5);
    let bc = r::census(&bottom, 9, 7);
    let tc = r::census(&top, 9, 7);
    let want = r::cost_volume(&bc, &tc, w, h, d, 62);
    let mut tt = vec![0u64; w * h];
    census::transpose(&p, &tc, w, h, &mut tt);
    let dp = 16;
    let mut row = vec![0u8; w * dp];
    for y in 0..h {
        cost::cost_row(&bc[y * w..(y + 1) * w], &tt, h, y, d, dp, 62, &mut row);
        for x in 0..w {
            assert_eq!(&row[x * dp..x * dp + d], &want[(y * w + x) * d..(y * w + x + 1) * d], "({x}, {y})");
        }
    }
}

/// The two fast sweeps run over the whole image in store mode, summed, against the reference sum;
/// `u8_paths`: with `u8` path lanes where [`aggregate::uses_u8_paths`] allows them.
fn fast_aggregate(isa: Isa, top: &Plane<u8>, bottom: &Plane<u8>, params: &SgmParams, u8_paths: bool) -> Vec<u16> {
    let p = pool(1);
    let (w, h, d) = (bottom.width(), bottom.height(), params.num_disparities);
    let dp = lanes(d);
    let mut bc = vec![0; w * h];
    let mut tc = vec![0; w * h];
    let mut tt = vec![0; w * h];
    census::census(isa, &p, bottom.data(), w, h, params.census, &mut bc);
    census::census(isa, &p, top.data(), w, h, params.census, &mut tc);
    census::transpose(&p, &tc, w, h, &mut tt);
    // The AVX-512 layout, 64-byte aligned as in the workspace.
    let mut cols = buffers::Aligned::<u64>::default();
    #[cfg(target_arch = "x86_64")]
    if aggregate::uses_avx512(isa, dp) {
        cols.fit_fill(w * avx512::column_stride(h, dp), 0);
        avx512::columns(&p, &tc, w, h, dp, cols.as_mut_slice());
    }
    let tt: &[u64] = if aggregate::uses_avx512(isa, dp) { cols.as_slice() } else { &tt };
    let lut = params.p2_table();
    let u8_paths = u8_paths && aggregate::uses_u8_paths(isa, dp, params.census.bits() as u8, &lut);
    let [p1l, p1r, padmask] = kernel::lane_tables(params.p1, d, dp);
    let f = Frame {
        w,
        h,
        d,
        dp,
        img: bottom.data(),
        bcen: &bc,
        top_census_cols: tt,
        max_cost: params.census.bits() as u8,
        p1l: &p1l,
        p1r: &p1r,
        padmask: &padmask,
        lut: &lut,
        diag: params.paths == Paths::Eight,
        warmup: params.warmup(w),
        u8_paths,
    };
    let mut fwd = vec![0u16; w * h * dp];
    let mut bwd = vec![0u16; w * h * dp];
    let mut costs = vec![0u8; if aggregate::uses_avx512(isa, dp) { 0 } else { w * h * dp }];
    let mut st = SweepState::default();
    st.start(isa, w, d, dp, u8_paths);
    sweep(isa, &f, &mut st, 0..h, true, &mut Phase::Store { vol: &mut fwd, costs: &mut costs });
    st.start(isa, w, d, dp, u8_paths);
    sweep(isa, &f, &mut st, 0..h, false, &mut Phase::Store { vol: &mut bwd, costs: &mut costs });
    let mut out = vec![0u16; w * h * d];
    for px in 0..w * h {
        for k in 0..d {
            out[px * d + k] = fwd[px * dp + k] + bwd[px * dp + k];
        }
    }
    out
}

#[test]
fn aggregation_matches_reference() {
    let cases = [
        (15, 7, Paths::Eight, None, 32),
        (17, 16, Paths::Eight, Some(5), 0),
        (13, 12, Paths::Four, Some(0), 16),
        (21, 17, Paths::Eight, Some(3), 8),
        (9, 1, Paths::Eight, None, 32),
        // Two and three AVX-512 chunks per pixel.
        (37, 33, Paths::Eight, None, 32),
        (41, 70, Paths::Four, Some(11), 32),
    ];
    for (i, &(h, d, paths, warm, k)) in cases.iter().enumerate() {
        let w = 2 * h;
        let (top, bottom) = random_pair(w, h, 10 + i as u64);
        let params = SgmParams { num_disparities: d, paths, seam_warmup_px: warm, p2_intensity_scale: k, ..full_search() };
        let bc = r::census(&bottom, 9, 7);
        let tc = r::census(&top, 9, 7);
        let cost = r::cost_volume(&bc, &tc, w, h, d, 62);
        let want = r::aggregate(&cost, &bottom, d, &params);
        for isa in Isa::available() {
            for u8_paths in [false, true] {
                let got = fast_aggregate(isa, &top, &bottom, &params, u8_paths);
                assert!(got == want, "{isa:?} u8 {u8_paths} case {i}: first difference at {:?}", got.iter().zip(&want).position(|(a, b)| a != b));
            }
        }
    }
}

/// One lane type's horizontal paths of every row of a random pair, both directions, against the
/// reference chain; returns how many second-lap columns they ran in all.
fn horizontal_rows<E: portable::PathLane>(params: &SgmParams, w: usize, h: usize, dp: usize) -> usize {
    let d = params.num_disparities;
    let (top, bottom) = random_pair(w, h, 77);
    let cost = r::cost_volume(&r::census(&bottom, 9, 7), &r::census(&top, 9, 7), w, h, d, 62);
    let lut = params.p2_table();
    let [p1l, p1r, padmask] = kernel::lane_tables(params.p1, d, dp);
    let lanes = |t: &[u16]| t.iter().map(|&v| E::from_u16(v)).collect::<Vec<E>>();
    let (l1l, l1r, lpad) = (lanes(&p1l), lanes(&p1r), lanes(&padmask));
    let f = Frame {
        w,
        h,
        d,
        dp,
        img: bottom.data(),
        bcen: &[],
        top_census_cols: &[],
        max_cost: 62,
        p1l: &p1l,
        p1r: &p1r,
        padmask: &padmask,
        lut: &lut,
        diag: true,
        warmup: params.warmup(w),
        u8_paths: false,
    };
    let (mut hprev, mut hcur) = (buffers::Placed::<E>::default(), buffers::Placed::<E>::default());
    hprev.fit_fill(0, dp + 2, E::default());
    hcur.fit_fill(8, dp + 2, E::default());
    let mut hrow = vec![E::default(); w * dp];
    let mut second = 0;
    for (forward, dir) in [(true, (1, 0)), (false, (-1, 0))] {
        let want = r::aggregate_path(&cost, &bottom, d, dir, params);
        for y in 0..h {
            let costs: Vec<u8> = (0..w * dp).map(|i| if i % dp < d { cost[(y * w + i / dp) * d + i % dp] } else { 62 }).collect();
            let img = &bottom.data()[y * w..(y + 1) * w];
            second += portable::horizontal(&f, &costs, img, forward, &mut hprev, &mut hcur, &mut hrow, &l1l, &l1r, &lpad);
            for x in 0..w {
                let got: Vec<u16> = hrow[x * dp..x * dp + d].iter().map(|v| v.wide()).collect();
                assert_eq!(got, &want[(y * w + x) * d..(y * w + x + 1) * d], "forward {forward}, ({x}, {y})");
            }
        }
    }
    second
}

/// With a full warm-up lap, the recorded horizontal lap stops where it meets the warm-up lap, and
/// the paths are still the reference's: in both lane types, both directions, and with a partial
/// warm-up (no second lap).
#[test]
fn horizontal_lap_stops_where_it_meets_the_warm_up() {
    let (h, dp) = (24, 32);
    let w = 2 * h;
    let full = SgmParams { num_disparities: 16, ..full_search() };
    for second in [horizontal_rows::<u8>(&full, w, h, dp), horizontal_rows::<u16>(&full, w, h, dp)] {
        // 2h rows (both directions): each ran at least one column, and together well under a lap each.
        assert!(second >= 2 * h && second < 2 * h * w / 2, "second-lap columns {second} of {}", 2 * h * w);
    }
    let partial = SgmParams { seam_warmup_px: Some(5), ..full };
    assert_eq!(horizontal_rows::<u16>(&partial, w, h, dp), 0);
}

/// Whether this CPU runs the `u8`-lane kernel at all (AVX-512 with VBMI).
fn has_u8_kernel() -> bool {
    Isa::available().contains(&Isa::Avx512) && aggregate::uses_u8_paths(Isa::Avx512, 64, 62, &full_search().p2_table())
}

/// The selection rule for `u8` path lanes: census bits + the largest adaptive P2 ≤ 255, and on
/// the AVX-512 level only for a whole number of 64-lane registers.
#[test]
fn u8_path_rule() {
    let p = full_search();
    assert!(p.path_costs_fit_u8(), "the defaults (62 + 120) fit");
    assert!(SgmParams { p2: 193, ..p.clone() }.path_costs_fit_u8(), "62 + 193 = 255 fits");
    assert!(!SgmParams { p2: 194, ..p.clone() }.path_costs_fit_u8(), "62 + 194 does not");
    assert!(!SgmParams { p2: params::MAX_P2, ..p.clone() }.path_costs_fit_u8());
    assert!(SgmParams { census: CensusWindow::W5H5, p2: 231, ..p.clone() }.path_costs_fit_u8(), "24 + 231");
    assert!(!SgmParams { census: CensusWindow::W5H5, p2: 232, ..p.clone() }.path_costs_fit_u8());
    // The adaptive table never exceeds P2 itself, and P1 + 1 stays below it.
    assert!(SgmParams { p2: 193, p1: 192, p2_intensity_scale: 1, ..p.clone() }.path_costs_fit_u8());
    let lut = p.p2_table();
    assert!(kernel::u8_paths_fit(62, &lut) && !kernel::u8_paths_fit(136, &lut));
    // The kernel is exercised wherever the CPU has it (these tests would otherwise pass vacuously).
    #[cfg(target_arch = "x86_64")]
    if Isa::detect() == Isa::Avx512 && is_x86_feature_detected!("avx512vbmi") {
        assert!(has_u8_kernel());
    }
    for isa in Isa::available() {
        // On AVX-512 (with VBMI), D = 64 and D = 40 (64 lanes) qualify, D = 16 (32 lanes) and
        // D = 70 (96 lanes) do not; the auto-vectorised sweeps (other levels) take any D. Past
        // the bound (P2 = 194) no level does.
        let with = |d: usize, p2: u16| Sgm::new(SgmParams { num_disparities: d, p2, ..full_search() }).with_isa(isa).uses_u8_paths();
        let on = isa != Isa::Avx512 || has_u8_kernel();
        assert_eq!(with(64, 120), on, "{isa:?}");
        assert_eq!(with(40, 120), on, "{isa:?}");
        assert_eq!(with(128, 193), on, "{isa:?}");
        assert_eq!(with(16, 120), isa != Isa::Avx512, "{isa:?}");
        assert_eq!(with(70, 120), isa != Isa::Avx512, "{isa:?}");
        assert!(!with(64, 194), "{isa:?}");
        assert!(!Sgm::new(full_search()).with_isa(isa).with_u8_paths(false).uses_u8_paths());
    }
}

/// The `u8`-lane sweeps against the reference: one to four registers per pixel, padding lanes,
/// constant and adaptive P2 up to the bound (costs + P2 = 255), uncorrelated images (high costs),
/// and P2 just past the bound (the `u16` kernel runs instead).
#[test]
fn u8_path_lanes_match_reference() {
    let default = full_search();
    let cases = [
        // (h, w, D, correlated, params)
        (37, 20, 33, true, SgmParams { ..default.clone() }),
        (70, 30, 64, true, SgmParams { ..default.clone() }),
        (69, 24, 64, true, SgmParams { paths: Paths::Four, seam_warmup_px: Some(5), p2_intensity_scale: 0, ..default.clone() }),
        (66, 22, 64, false, SgmParams { p2: 193, p2_intensity_scale: 0, ..default.clone() }),
        (66, 22, 50, false, SgmParams { p1: 150, p2: 193, p2_intensity_scale: 8, ..default.clone() }),
        (67, 21, 64, false, SgmParams { census: CensusWindow::W5H5, p2: 231, p2_intensity_scale: 0, seam_warmup_px: Some(0), ..default.clone() }),
        (110, 18, 100, true, SgmParams { seam_warmup_px: Some(3), p2_intensity_scale: 8, ..default.clone() }),
        (200, 12, 190, true, SgmParams { ..default.clone() }),
        (258, 9, 256, false, SgmParams { paths: Paths::Four, ..default.clone() }),
        (66, 22, 64, false, SgmParams { p2: 194, p2_intensity_scale: 0, ..default.clone() }),
    ];
    for (i, (h, w, d, correlated, params)) in cases.into_iter().enumerate() {
        let params = SgmParams { num_disparities: d, ..params };
        let (t, bottom) = random_pair(w, h, 70 + i as u64);
        let top = if correlated { t } else { random_pair(w, h, 170 + i as u64).1 };
        let c = params.census;
        let bc = r::census(&bottom, c.width, c.height);
        let tc = r::census(&top, c.width, c.height);
        let cost = r::cost_volume(&bc, &tc, w, h, d, c.bits() as u8);
        let want = r::aggregate(&cost, &bottom, d, &params);
        let dp = lanes(d);
        let fits = params.path_costs_fit_u8();
        assert_eq!(fits, i + 1 < cases_len(), "case {i}: only the last case is past the bound");
        assert_eq!(aggregate::uses_u8_paths(Isa::Avx512, dp, c.bits() as u8, &params.p2_table()), fits && has_u8_kernel(), "case {i}");
        for isa in Isa::available() {
            let got = fast_aggregate(isa, &top, &bottom, &params, true);
            assert!(got == want, "{isa:?} case {i}: first difference at {:?}", got.iter().zip(&want).position(|(a, b)| a != b));
        }
    }
}

fn cases_len() -> usize {
    10
}

/// The reference pipeline end to end: census → cost → aggregate → WTA → top WTA → consistency →
/// polar rows → median → smoothing → outputs.
struct RefRun {
    wta: r::Wta,
    support: Vec<i8>,
    top: Vec<u16>,
    out: SgmOutput,
}

fn reference_run(top: &Plane<u8>, bottom: &Plane<u8>, params: &SgmParams, baseline_m: f64) -> RefRun {
    reference_run_in(top, bottom, params, baseline_m, None, None)
}

/// The pyramid's coarse margins (`wc × hc`), which bound each pixel's margin in its confidence.
struct CoarseMargins<'a> {
    margin: &'a [f32],
    wc: usize,
    hc: usize,
}

/// [`reference_run`], over per-pixel bands of the matched rows where `bands` are given.
fn reference_run_in(top: &Plane<u8>, bottom: &Plane<u8>, params: &SgmParams, baseline_m: f64, bands: Option<r::BandsRef<'_>>, coarse: Option<CoarseMargins<'_>>) -> RefRun {
    let (w, h, d) = (bottom.width(), bottom.height(), params.num_disparities);
    let bits = params.census.bits();
    let bc = r::census(bottom, params.census.width, params.census.height);
    let tc = r::census(top, params.census.width, params.census.height);
    // Rows `y0..` are matched, as an image of their own; the rows above get no winner.
    let y0 = r::first_matched_row(h, params.polar_limit_deg);
    let hc = h - y0;
    let rows = Plane::from_vec(w, hc, bottom.data()[y0 * w..].to_vec());
    let cost = r::cost_volume(&bc[y0 * w..], &tc[y0 * w..], w, hc, d, bits as u8);
    let sum = match bands {
        None => r::aggregate(&cost, &rows, d, params),
        Some(b) => r::aggregate_banded(&cost, &rows, d, params, b),
    };
    let matched = match bands {
        None => r::wta(&sum, w, hc, d, params),
        Some(b) => r::wta_banded(&sum, w, hc, d, params, b),
    };
    fn rows_above<T: Clone>(n: usize, fill: T, v: &[T]) -> Vec<T> {
        [vec![fill; n], v.to_vec()].concat()
    }
    let mut wta = r::Wta { disp_int: rows_above(y0 * w, 0, &matched.disp_int), disp: rows_above(y0 * w, f32::NAN, &matched.disp), margin: rows_above(y0 * w, 0.0, &matched.margin) };
    let wta_raw = wta.clone();
    let topd = rows_above(y0 * w, u16::MAX, &match bands {
        None => r::top_wta(&sum, w, hc, d),
        Some(b) => r::top_wta_banded(&sum, w, hc, d, b),
    });
    let diff = match params.consistency_tolerance_px {
        Some(t) => r::consistency(&mut wta, &topd, w, h, t),
        None => vec![0; w * h],
    };
    for y in (0..h).filter(|&y| r::row_is_polar(y, h, params.polar_limit_deg)) {
        wta.disp[y * w..(y + 1) * w].fill(f32::NAN);
    }
    let sup = match bands {
        None => r::support(&cost, &matched.disp_int, w, hc, d, bits as u8),
        Some(b) => r::support_banded(&cost, &matched.disp_int, w, hc, d, bits as u8, b),
    };
    let sup = rows_above(y0 * w, 0, &sup);
    // The matches the local support drops are the weak matches, unfiltered.
    let weak = params.min_support_bits.map(|m| {
        let before = wta.disp.clone();
        support::apply(&pool(1), &mut wta.disp, &sup, w, h, m);
        before.iter().zip(&wta.disp).map(|(&b, &a)| if a.is_nan() { b } else { f32::NAN }).collect::<Vec<f32>>()
    });
    r::speckle(&mut wta.disp, w, h, params.speckle_max_px, params.speckle_range_rows);
    let disp = if params.median { r::median(&wta.disp, w, h) } else { wta.disp.clone() };
    let disp = if params.smooth_radius > 0 { r::smooth(&disp, w, h, params.smooth_radius, params.smooth_range_rows, params.smooth_range_rel) } else { disp };
    let mut margin = wta.margin.clone();
    if let Some(c) = coarse {
        for y in 0..h {
            for x in 0..w {
                let m = c.margin[(y / 2).min(c.hc - 1) * c.wc + (x / 2).min(c.wc - 1)];
                margin[y * w + x] = margin[y * w + x].min(m);
            }
        }
    }
    let out = outputs(Isa::Portable, &pool(1), Equirect::new(w, h).unwrap(), baseline_m, &disp, &margin, &diff, params.consistency_tolerance_px, weak.as_deref());
    RefRun { wta: wta_raw, top: topd, support: sup, out }
}

/// Every output plane of `got` bit-identical to `want`'s; the answer and the weak matches
/// disjoint; something matched.
fn assert_same_outputs(got: &SgmOutput, want: &SgmOutput, what: &str) {
    assert!(same_f32(got.disparity_rad.data(), want.disparity_rad.data()), "{what}: disparity");
    assert!(same_f32(got.depth_m.data(), want.depth_m.data()), "{what}: depth");
    assert!(same_f32(got.confidence.data(), want.confidence.data()), "{what}: confidence");
    assert_eq!(got.valid, want.valid, "{what}: valid");
    assert!(same_f32(got.weak_depth_m.data(), want.weak_depth_m.data()), "{what}: weak depth");
    assert!(same_f32(got.weak_disparity_rad.data(), want.weak_disparity_rad.data()), "{what}: weak disparity");
    assert!(got.valid.data().iter().zip(got.weak_depth_m.data()).all(|(&v, w)| !(v && w.is_finite())), "{what}: a pixel both valid and weak");
    assert!(got.valid.data().iter().any(|&v| v), "{what}: something must match");
}

fn same_f32(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()))
}

#[test]
fn pipeline_matches_reference() {
    let cases = [
        (23, 9, full_search()),
        (19, 16, SgmParams { paths: Paths::Four, median: false, uniqueness_pct: 0, ..full_search() }),
        (25, 11, SgmParams { census: CensusWindow::W5H5, consistency_tolerance_px: None, polar_limit_deg: 90.0, ..full_search() }),
        (17, 5, SgmParams { seam_warmup_px: Some(7), subpixel: false, consistency_tolerance_px: Some(0), ..full_search() }),
        // Two chunks per pixel, D above H/2 (the backward sweep's top rows reach past the middle);
        // one `u8` register with padding lanes.
        (45, 40, full_search()),
        // D = 64: one `u8` register, no padding.
        (70, 64, full_search()),
        // Filters off, and strong enough to remove much.
        (21, 9, SgmParams { min_support_bits: None, speckle_max_px: 0, ..full_search() }),
        (27, 13, SgmParams { min_support_bits: Some(-1.5), speckle_max_px: 12, speckle_range_rows: 0.5, ..full_search() }),
        // A wide polar band: matching starts at row 8 and covers 15 rows, fewer than D.
        (23, 17, SgmParams { polar_limit_deg: 30.0, speckle_max_px: 0, ..full_search() }),
    ];
    for (i, (h, d, params)) in cases.into_iter().enumerate() {
        let w = 2 * h;
        let params = SgmParams { num_disparities: d, ..params };
        let (top, bottom) = random_pair(w, h, 40 + i as u64);
        let want = reference_run(&top, &bottom, &params, 0.26);
        for (isa, u8_paths) in Isa::available().into_iter().flat_map(|isa| [(isa, true), (isa, false)]) {
            for threads in [1, 2, 3] {
                let mut sgm = Sgm::new(params.clone()).with_isa(isa).with_u8_paths(u8_paths);
                let got = sgm.compute_images(&pool(threads), &top, &bottom, 0.26).unwrap();
                let ws = sgm.workspace();
                assert_eq!(&ws.disp_int[..w * h], &want.wta.disp_int[..], "{isa:?} case {i}: integer WTA");
                assert!(same_f32(&ws.margin[..w * h], &want.wta.margin), "{isa:?} case {i}: margin");
                assert_eq!(&ws.support[..w * h], &want.support[..], "{isa:?} case {i}: support");
                let topd = consistency::top_disparities(&ws.top_a[..w * h], &ws.top_b[..w * h]);
                assert_eq!(topd, want.top, "{isa:?} case {i}: top WTA");
                assert_same_outputs(&got, &want.out, &format!("{isa:?} case {i}"));
                // A second call on the same workspace gives the same result.
                let again = sgm.compute_images(&pool(threads), &top, &bottom, 0.26).unwrap();
                assert!(same_f32(again.depth_m.data(), got.depth_m.data()));
            }
        }
    }
}

/// The pyramid search's full-resolution level over the bands its coarse level chose, against
/// the banded reference over the same bands, on every level and thread count; the coarse level
/// is the full search (tested above), so the bands agree across levels too.
#[test]
fn pyramid_matches_banded_reference() {
    let pyr = SgmParams { search: Search::Pyramid, ..SgmParams::default() };
    let cases = [
        (23, 9, pyr.clone()),
        (33, 20, SgmParams { paths: Paths::Four, seam_warmup_px: Some(7), subpixel: false, ..pyr.clone() }),
        // Two chunks of 32 lanes, bands from 16 lanes to all 64.
        (45, 40, pyr.clone()),
        (70, 64, SgmParams { consistency_tolerance_px: Some(0), ..pyr.clone() }),
        (27, 13, SgmParams { polar_limit_deg: 30.0, speckle_max_px: 0, ..pyr.clone() }),
    ];
    for (i, (h, d, params)) in cases.into_iter().enumerate() {
        let w = 2 * h;
        let params = SgmParams { num_disparities: d, ..params };
        let (top, bottom) = random_pair(w, h, 140 + i as u64);
        let y0 = r::first_matched_row(h, params.polar_limit_deg);
        let mut first: Option<(Vec<u16>, Vec<u16>, RefRun)> = None;
        for isa in Isa::available() {
            for threads in [1, 2] {
                let mut sgm = Sgm::new(params.clone()).with_isa(isa);
                let got = sgm.compute_images(&pool(threads), &top, &bottom, 0.26).unwrap();
                let ws = sgm.workspace();
                let (lo, n) = (ws.band_lo[..(h - y0) * w].to_vec(), ws.band_n[..(h - y0) * w].to_vec());
                let (wc, hc) = pyramid::coarse_size(w, h);
                let coarse = CoarseMargins { margin: &sgm.pyramid.ws.margin[..wc * hc], wc, hc };
                let (blo, bn, want) = first.get_or_insert_with(|| {
                    let b = r::BandsRef { lo: &lo, n: &n };
                    let want = reference_run_in(&top, &bottom, &params, 0.26, Some(b), Some(coarse));
                    (lo.clone(), n.clone(), want)
                });
                assert!(*blo == lo && *bn == n, "{isa:?} case {i}: bands");
                assert!(n.iter().any(|&k| (k as usize) < lanes(d)), "case {i}: some band narrower than the range");
                assert_eq!(&ws.disp_int[..w * h], &want.wta.disp_int[..], "{isa:?} case {i}: integer WTA");
                assert!(same_f32(&ws.margin[..w * h], &want.wta.margin), "{isa:?} case {i}: margin");
                assert_eq!(&ws.support[..w * h], &want.support[..], "{isa:?} case {i}: support");
                let topd = consistency::top_disparities(&ws.top_a[..w * h], &ws.top_b[..w * h]);
                assert_eq!(topd, want.top, "{isa:?} case {i}: top WTA");
                assert_same_outputs(&got, &want.out, &format!("{isa:?} case {i}"));
            }
        }
    }
}

/// With every band the whole range, the banded sweeps are the full search.
#[test]
fn whole_range_bands_are_the_full_search() {
    let (h, d) = (29, 21);
    let w = 2 * h;
    let params = SgmParams { num_disparities: d, ..full_search() };
    let (top, bottom) = random_pair(w, h, 7);
    let y0 = r::first_matched_row(h, params.polar_limit_deg);
    let lo = vec![0u16; (h - y0) * w];
    let n = vec![lanes(d) as u16; (h - y0) * w];
    let banded = reference_run_in(&top, &bottom, &params, 0.26, Some(r::BandsRef { lo: &lo, n: &n }), None);
    let full = reference_run(&top, &bottom, &params, 0.26);
    let first = |a: &[u16], b: &[u16]| a.iter().zip(b).position(|(x, y)| x != y);
    assert!(banded.wta.disp_int == full.wta.disp_int, "integer WTA differs at {:?}", first(&banded.wta.disp_int, &full.wta.disp_int));
    assert!(same_f32(&banded.wta.disp, &full.wta.disp), "WTA differs");
    assert!(same_f32(&banded.wta.margin, &full.wta.margin), "margin differs");
    assert!(banded.top == full.top, "top WTA differs at {:?}", first(&banded.top, &full.top));
    assert!(banded.support == full.support, "support differs");
    assert!(same_f32(banded.out.depth_m.data(), full.out.depth_m.data()));
}

/// D = 256 (the largest the AVX-512 kernels take; the winner's right neighbour can be lane 256),
/// on the best level only, `u8` lanes on and off.
#[test]
fn pipeline_d256_matches_reference() {
    let (h, d) = (257, 256);
    let w = 2 * h;
    let params = SgmParams { num_disparities: d, ..full_search() };
    let (top, bottom) = random_pair(w, h, 90);
    let want = reference_run(&top, &bottom, &params, 0.26);
    for u8_paths in [true, false] {
        let mut sgm = Sgm::new(params.clone()).with_u8_paths(u8_paths);
        let got = sgm.compute_images(&pool(2), &top, &bottom, 0.26).unwrap();
        let ws = sgm.workspace();
        assert_eq!(&ws.disp_int[..w * h], &want.wta.disp_int[..], "u8 {u8_paths}: integer WTA");
        assert!(same_f32(&ws.margin[..w * h], &want.wta.margin), "u8 {u8_paths}: margin");
        assert_eq!(&ws.support[..w * h], &want.support[..], "u8 {u8_paths}: support");
        assert!(same_f32(got.depth_m.data(), want.out.depth_m.data()), "u8 {u8_paths}: depth");
        assert!(same_f32(got.confidence.data(), want.out.confidence.data()), "u8 {u8_paths}: confidence");
        assert_eq!(got.valid, want.out.valid, "u8 {u8_paths}: valid");
    }
}

/// A textured cylindrical room (radius 2.6 m, floor 1.3 m below and ceiling 1.5 m above the bottom
/// camera), seen by both cameras; everything computed per pixel by exact ray geometry.
pub(crate) struct AnalyticRoom {
    pub radius: f64,
    pub floor_z: f64,
    pub ceiling_z: f64,
    pub seed: u64,
}

fn hash(ix: i64, iy: i64, seed: u64) -> f64 {
    let mut z = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F) ^ seed;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
}

fn value_noise(u: f64, v: f64, seed: u64) -> f64 {
    let (fu, fv) = (u.floor(), v.floor());
    let (tu, tv) = (u - fu, v - fv);
    let (iu, iv) = (fu as i64, fv as i64);
    let s = |a: f64| a * a * (3.0 - 2.0 * a);
    let (su, sv) = (s(tu), s(tv));
    let a = hash(iu, iv, seed) * (1.0 - su) + hash(iu + 1, iv, seed) * su;
    let b = hash(iu, iv + 1, seed) * (1.0 - su) + hash(iu + 1, iv + 1, seed) * su;
    a * (1.0 - sv) + b * sv
}

impl AnalyticRoom {
    pub fn new(seed: u64) -> Self {
        Self { radius: 2.6, floor_z: -1.3, ceiling_z: 1.5, seed }
    }

    /// Distance along the unit ray `v` from `(0, 0, oz)` to the room's surface, and the texture there.
    fn hit(&self, oz: f64, v: [f64; 3]) -> (f64, f64) {
        let horizontal = v[0].hypot(v[1]);
        let mut t = if horizontal > 1e-12 { self.radius / horizontal } else { f64::INFINITY };
        let z = oz + t * v[2];
        let (u, w, seed) = if z > self.ceiling_z || z < self.floor_z {
            let zp = if z > self.ceiling_z { self.ceiling_z } else { self.floor_z };
            t = (zp - oz) / v[2];
            (t * v[0], t * v[1], self.seed ^ if zp > 0.0 { 1 } else { 2 })
        } else {
            (self.radius * v[1].atan2(v[0]), z, self.seed)
        };
        let tex = 0.6 * value_noise(u / 0.035, w / 0.035, seed) + 0.4 * value_noise(u / 0.2, w / 0.2, seed ^ 7);
        (t, tex)
    }

    /// Colour of a camera at height `oz` (3×3 supersampled) as grey, and the depth of the centres.
    pub fn render(&self, size: Equirect, oz: f64) -> (Plane<u8>, Plane<f32>) {
        let (w, h) = (size.width(), size.height());
        let mut img = vec![0u8; w * h];
        let mut depth = vec![0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for sy in 0..3 {
                    for sx in 0..3 {
                        let v = size.ray(x as f64 + (sx as f64 - 1.0) / 3.0, y as f64 + (sy as f64 - 1.0) / 3.0);
                        acc += self.hit(oz, v).1;
                    }
                }
                img[y * w + x] = (acc / 9.0 * 255.0).round().clamp(0.0, 255.0) as u8;
                depth[y * w + x] = self.hit(oz, size.ray(x as f64, y as f64)).0 as f32;
            }
        }
        (Plane::from_vec(w, h, img), Plane::from_vec(w, h, depth))
    }
}

/// Abs Rel, valid fraction of the non-polar pixels, and the fraction of valid pixels off by more
/// than one row.
fn score(out: &SgmOutput, gt: &Plane<f32>, baseline_m: f64, polar_limit_deg: f64) -> (f64, f64, f64) {
    let s = out.score(gt, crate::geometry::VerticalRig::new(baseline_m), polar_limit_deg);
    (s.abs_rel(), s.valid_fraction(), s.bad_fraction())
}

#[test]
fn analytic_room_is_accurate() {
    let size = Equirect::with_height(256);
    let baseline = 0.26;
    let room = AnalyticRoom::new(3);
    let (bottom, gt) = room.render(size, 0.0);
    let (top, _) = room.render(size, baseline);
    let d = SgmParams::disparities_for_min_depth(size, baseline, 1.0);
    let params = SgmParams { num_disparities: d, ..full_search() };
    let out = Sgm::new(params.clone()).compute_images(&pool(2), &top, &bottom, baseline).unwrap();
    let (absrel, valid, bad) = score(&out, &gt, baseline, params.polar_limit_deg);
    eprintln!("analytic room 512×256 D={d}: AbsRel {absrel:.4}, valid {:.1} %, bad>1 {:.2} %", valid * 100.0, bad * 100.0);
    assert!(absrel <= 0.03, "AbsRel {absrel}");
    assert!(valid >= 0.65, "valid {valid}");
    assert!(bad <= 0.05, "bad {bad}");
    let c = out.confidence.data();
    assert!(c.iter().all(|v| (0.0..=1.0).contains(v)));
    assert!(out.valid.data().iter().zip(c).all(|(&v, &c)| v || c == 0.0));
    assert!(out.depth_m.data().iter().zip(out.valid.data()).all(|(z, &v)| v == z.is_finite()));
}

fn rotate<T: Copy>(p: &Plane<T>, k: usize) -> Plane<T> {
    let (w, h) = (p.width(), p.height());
    let mut v = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            v.push(*p.get((x + w - k % w) % w, y));
        }
    }
    Plane::from_vec(w, h, v)
}

/// Fraction of pixels whose disparity (bits, NaN = NaN) equals the rotated result's.
fn equivariance(params: &SgmParams, top: &Plane<u8>, bottom: &Plane<u8>, shifts: &[usize]) -> f64 {
    let p = pool(2);
    let mut sgm = Sgm::new(params.clone());
    let base = sgm.compute_images(&p, top, bottom, 0.26).unwrap();
    let (mut same, mut all) = (0usize, 0usize);
    for &k in shifts {
        let out = sgm.compute_images(&p, &rotate(top, k), &rotate(bottom, k), 0.26).unwrap();
        let want = rotate(&base.disparity_rad, k);
        for (a, b) in out.disparity_rad.data().iter().zip(want.data()) {
            all += 1;
            if a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()) {
                same += 1;
            }
        }
    }
    same as f64 / all as f64
}

#[test]
fn rotation_equivariance_across_the_seam() {
    let size = Equirect::with_height(96);
    let room = AnalyticRoom::new(11);
    let (bottom, _) = room.render(size, 0.0);
    let (top, _) = room.render(size, 0.26);
    let shifts = [1, 37, 96, 191];
    // Full warm-up lap (default): the horizontal chains forget their start within the lap.
    let full = equivariance(&SgmParams { num_disparities: 24, ..full_search() }, &top, &bottom, &shifts);
    eprintln!("rotation equivariance, full warm-up lap: {:.5}", full);
    assert_eq!(full, 1.0, "a full warm-up lap should make rotation exact");
    // No warm-up: an artificial border at column 0 — visibly not equivariant (the test can fail).
    let none = equivariance(&SgmParams { num_disparities: 24, seam_warmup_px: Some(0), ..full_search() }, &top, &bottom, &shifts);
    eprintln!("rotation equivariance, no warm-up: {:.5}", none);
    assert!(none < 1.0);
}

/// The window mean of the support test against a direct sum, on random supports and sizes
/// (including a window wider than the image).
#[test]
fn support_window_matches_direct_mean() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (w, h) in [(5, 3), (22, 11), (40, 20)] {
        let sup: Vec<i8> = (0..w * h).map(|_| rng.random_range(-20..=20)).collect();
        for min_bits in [-2.0f32, 0.0, 0.25, 3.0] {
            let mut disp = vec![1.0f32; w * h];
            support::apply(&pool(2), &mut disp, &sup, w, h, min_bits);
            let r = (params::SUPPORT_WINDOW / 2) as isize;
            for y in 0..h as isize {
                for x in 0..w as isize {
                    let (mut s, mut n) = (0i32, 0i32);
                    for yy in (y - r).max(0)..(y + r + 1).min(h as isize) {
                        let xs: Vec<usize> = if 2 * r + 1 > w as isize { (0..w).collect() } else { (x - r..=x + r).map(|v| v.rem_euclid(w as isize) as usize).collect() };
                        for xx in xs {
                            s += sup[yy as usize * w + xx] as i32;
                            n += 1;
                        }
                    }
                    let keep = s as f32 >= min_bits * n as f32;
                    assert_eq!(!disp[y as usize * w + x as usize].is_nan(), keep, "{w}×{h} ({x}, {y}) min {min_bits}");
                }
            }
        }
    }
}

/// Small islands go, large regions and those joined across the seam stay.
#[test]
fn speckle_filter_removes_small_islands() {
    let (w, h) = (20, 10);
    let mut disp = vec![5.0f32; w * h];
    // A 2×2 island 3 rows off, a 4-pixel region cut by the seam at 9 rows, one lone NaN hole.
    for (x, y) in [(4, 4), (5, 4), (4, 5), (5, 5)] {
        disp[y * w + x] = 8.0;
    }
    for x in [18, 19, 0, 1] {
        disp[2 * w + x] = 9.0;
    }
    disp[7 * w + 10] = f32::NAN;
    let mut a = disp.clone();
    speckle::filter(&pool(2), &mut a, w, h, 4, 1.0, &mut Default::default());
    assert!((0..w * h).all(|i| a[i].to_bits() == disp[i].to_bits() || a[i].is_nan() && disp[i].is_nan()), "regions of 4 stay");
    let mut b = disp.clone();
    speckle::filter(&pool(2), &mut b, w, h, 5, 1.0, &mut Default::default());
    for i in 0..w * h {
        let island = disp[i] == 8.0 || disp[i] == 9.0;
        assert_eq!(b[i].is_nan(), island || disp[i].is_nan(), "pixel {i}");
    }
    // A smooth ramp (steps ≤ range) is one region.
    let mut ramp: Vec<f32> = (0..w * h).map(|i| (i / w) as f32 * 0.9).collect();
    speckle::filter(&pool(2), &mut ramp, w, h, 50, 1.0, &mut Default::default());
    assert!(ramp.iter().all(|v| !v.is_nan()));
}

/// The banded union-find speckle filter equals the reference flood fill on random maps, for every
/// band height and thread count: regions that cross band borders, the seam, or both.
#[test]
fn speckle_filter_matches_reference() {
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let sizes = [(1, 6), (2, 7), (3, 3), (17, 9), (40, 23), (64, 33), (31, 40)];
    for (case, &(w, h)) in sizes.iter().enumerate() {
        for kind in 0..4 {
            let disp: Vec<f32> = (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    if rng.random::<f32>() < [0.1, 0.02, 0.3, 0.05][kind] {
                        return f32::NAN;
                    }
                    match kind {
                        // Steps of 0.75 join, 1.5 do not.
                        0 | 2 => rng.random_range(0..4) as f32 * 0.75,
                        // Smooth bands with jumps, plus noise: long regions across borders and the seam.
                        1 => ((x + 2 * y) / 5 % 3) as f32 * 2.0 + rng.random_range(0..3) as f32 * 0.25,
                        // A stripe across the seam at every row, columns 0 and w − 1, else noise.
                        _ => {
                            if x == 0 || x + 1 == w {
                                10.0
                            } else {
                                rng.random_range(0..8) as f32 * 1.1
                            }
                        }
                    }
                })
                .collect();
            for &(max_px, range) in &[(2, 1.0f32), (5, 1.0), (30, 1.0), (200, 1.0), (8, 0.0), (12, 0.5), (1000, 100.0)] {
                let mut want = disp.clone();
                r::speckle(&mut want, w, h, max_px, range);
                for rows in [1, 2, 3, 5, 8, h] {
                    for threads in [1, 2, 3] {
                        let mut got = disp.clone();
                        speckle::filter_bands(&pool(threads), &mut got, w, h, max_px, range, rows, &mut Default::default());
                        assert!(same_f32(&got, &want), "case {case} kind {kind} {w}×{h} max {max_px} range {range} rows {rows} threads {threads}");
                    }
                }
                let mut got = disp.clone();
                speckle::filter(&pool(2), &mut got, w, h, max_px, range, &mut Default::default());
                assert!(same_f32(&got, &want), "case {case} kind {kind} default bands");
            }
        }
    }
    // A reused scratch across sizes.
    let mut s = Default::default();
    for &(w, h) in &[(64, 33), (17, 9), (40, 23)] {
        let disp: Vec<f32> = (0..w * h).map(|_| rng.random_range(0..3) as f32).collect();
        let mut want = disp.clone();
        r::speckle(&mut want, w, h, 6, 1.0);
        let mut got = disp.clone();
        speckle::filter_bands(&pool(2), &mut got, w, h, 6, 1.0, 4, &mut s);
        assert!(same_f32(&got, &want), "reused scratch {w}×{h}");
    }
}

#[test]
fn bad_inputs_are_errors() {
    let p = pool(1);
    let mut sgm = Sgm::new(SgmParams { num_disparities: 8, ..full_search() });
    let a = Plane::filled(32, 16, 0u8);
    let b = Plane::filled(30, 15, 0u8);
    let msg = sgm.compute_images(&p, &a, &b, 0.26).unwrap_err().to_string();
    assert!(msg.contains("same size"), "{msg}");
    let c = Plane::filled(30, 16, 0u8);
    assert!(matches!(sgm.compute_images(&p, &c, &c, 0.26), Err(Error::Geometry(_))));
    let z = Plane::filled(0, 0, 0u8);
    assert!(sgm.compute_images(&p, &z, &z, 0.26).is_err());
    let mut big_d = Sgm::new(SgmParams { num_disparities: 16, ..full_search() });
    let msg = big_d.compute_images(&p, &a, &a, 0.26).unwrap_err().to_string();
    assert!(msg.contains("D = 16"), "{msg}");
    assert!(sgm.compute_images(&p, &a, &a, 0.0).is_err());
    assert!(sgm.compute_images(&p, &a, &a, f64::NAN).is_err());
    let mut bad = Sgm::new(SgmParams { p2: 5, ..full_search() });
    assert!(bad.compute_images(&p, &a, &a, 0.26).is_err());
    for (params, says) in [
        (SgmParams { smooth_radius: 16, ..full_search() }, "smoothing radius 16"),
        (SgmParams { smooth_range_rows: f32::NAN, ..full_search() }, "smoothing range"),
        (SgmParams { smooth_range_rel: 0.0, ..full_search() }, "relative smoothing range"),
    ] {
        let msg = Sgm::new(SgmParams { num_disparities: 8, ..params }).compute_images(&p, &a, &a, 0.26).unwrap_err().to_string();
        assert!(msg.contains(says), "{msg}");
    }
    // A window wider than the image shrinks to it instead of failing.
    let tiny = Plane::filled(8, 4, 0u8);
    assert!(Sgm::new(SgmParams { num_disparities: 2, smooth_radius: 15, ..full_search() }).compute_images(&p, &tiny, &tiny, 0.26).is_ok());
    // Every row polar: one row is matched, nothing is valid, on every level.
    let (top, bottom) = random_pair(32, 16, 3);
    for isa in Isa::available() {
        let out = Sgm::new(SgmParams { num_disparities: 8, polar_limit_deg: 0.0, ..full_search() }).with_isa(isa).compute_images(&p, &top, &bottom, 0.26).unwrap();
        assert!(out.valid.data().iter().all(|&v| !v), "{isa:?}");
    }
}

#[test]
fn luma_matches_opencv_weights() {
    let img = RgbImage::from_fn(2, 1, |x, _| if x == 0 { image::Rgb([255, 0, 0]) } else { image::Rgb([10, 200, 30]) });
    let l = luma(&img);
    // (255·4899 + 8192) >> 14 = 76; (10·4899 + 200·9617 + 30·1868 + 8192) >> 14 = 124 (as cv2.cvtColor).
    assert_eq!(l.data(), &[76, 124]);
    let _ = PI;
}

/// `cargo test --release -p panocore sgm::tests::timing -- --ignored --nocapture`
#[test]
#[ignore]
fn timing_1024x512_d64() {
    let height: usize = std::env::var("SGM_HEIGHT").ok().and_then(|s| s.parse().ok()).unwrap_or(512);
    let size = Equirect::with_height(height);
    let room = AnalyticRoom::new(5);
    let (bottom, gt) = room.render(size, 0.0);
    let (top, _) = room.render(size, 0.26);
    let threads: usize = std::env::var("SGM_THREADS").ok().and_then(|s| s.parse().ok()).unwrap_or(2);
    let p = pool(threads);
    for paths in [Paths::Eight, Paths::Four] {
        let params = SgmParams { num_disparities: 64, paths, ..full_search() };
        // `SGM_U8=0`: the `u16` AVX-512 kernel even where `u8` path lanes would run.
        let mut sgm = Sgm::new(params.clone()).with_u8_paths(std::env::var("SGM_U8").as_deref() != Ok("0"));
        if let Ok(isa) = std::env::var("SGM_ISA") {
            sgm = sgm.with_isa(match isa.as_str() {
                "avx2" => Isa::Avx2,
                "portable" => Isa::Portable,
                _ => Isa::Avx512,
            });
        }
        let mut all = Vec::new();
        let mut out = None;
        let cpu0 = crate::stats::process_cpu_ns();
        for _ in 0..25 {
            let o = sgm.compute_images(&p, &top, &bottom, 0.26).unwrap();
            all.push(o.timings);
            out = Some(o);
        }
        let cpu_ms = (crate::stats::process_cpu_ns() - cpu0) as f64 / 25.0 / 1e6;
        eprintln!("  CPU time per call (all threads): {cpu_ms:.2} ms");
        eprintln!("  min ms: {}", SgmTimings::per_stage(&all, Stat::Min).unwrap());
        all.sort_by(|a, b| a.total_ms.total_cmp(&b.total_ms));
        let t = all[all.len() / 2];
        let (absrel, valid, bad) = score(out.as_ref().unwrap(), &gt, 0.26, params.polar_limit_deg);
        eprintln!("{paths:?} {:?} u8 paths {} threads={threads}: {t:?}\n  AbsRel {absrel:.4} valid {valid:.3} bad {bad:.4}", sgm.isa(), sgm.uses_u8_paths());
    }
}


/// The output stage's depth equals the exact law-of-sines triangulation of `geometry` (to f32
/// rounding) on every ISA, validity included, for sub-pixel disparities over the whole range.
#[test]
fn output_depth_matches_geometry() {
    for h in [16, 64, 256, 512] {
        let w = 2 * h;
        let size = Equirect::new(w, h).unwrap();
        let rig = crate::geometry::VerticalRig::new(0.26);
        let mut rng = ChaCha8Rng::seed_from_u64(h as u64);
        let disp: Vec<f32> = (0..w * h)
            .map(|i| match i % 11 {
                0 => f32::NAN,
                1 => 0.0,
                _ => rng.random_range(0.0..(h as f32 * 0.9)),
            })
            .collect();
        let margin = vec![0.25f32; w * h];
        let diff = vec![1u16; w * h];
        for isa in Isa::available() {
            let out = outputs(isa, &pool(2), size, rig.baseline_m, &disp, &margin, &diff, Some(1), None);
            for y in 0..h {
                let lat = size.latitude(y as f64);
                for x in 0..w {
                    let i = y * w + x;
                    let a = size.disparity_rad(disp[i] as f64);
                    let z = rig.depth_from_disparity(lat, a);
                    let want_valid = disp[i].is_finite() && z.is_finite() && z > 0.0;
                    assert_eq!(*out.valid.get(x, y), want_valid, "{isa:?} h={h} ({x}, {y}) d={} z={z}", disp[i]);
                    if want_valid {
                        let got = *out.depth_m.get(x, y) as f64;
                        assert!((got - z).abs() <= 1e-6 * z, "{isa:?} h={h} ({x}, {y}): {got} vs {z}");
                        assert_eq!(*out.disparity_rad.get(x, y), a as f32);
                        // min(1, m / 0.85) · d² / (d² + 1.25²) · (1 − Δ / (t + 1)), m = 0.25, Δ = t = 1.
                        let d2 = f64::from(disp[i]).powi(2);
                        let want = 0.25 / 0.85 * d2 / (d2 + 1.5625) * 0.5;
                        let got = f64::from(*out.confidence.get(x, y));
                        assert!((got - want).abs() <= 1e-6, "{isa:?} h={h} ({x}, {y}) d={}: confidence {got} vs {want}", disp[i]);
                    } else {
                        assert!(out.depth_m.get(x, y).is_nan() && *out.confidence.get(x, y) == 0.0);
                    }
                }
            }
        }
    }
}










/// The local-support filter as it was before the banded version (per row: sum the window's rows,
/// slide with `% w`), for [`timing_filters`].
#[allow(clippy::needless_range_loop)]
fn support_rowwise(pool: &rayon::ThreadPool, disp: &mut [f32], support: &[i8], w: usize, h: usize, min_bits: f32) {
    use rayon::prelude::*;
    let r = params::SUPPORT_WINDOW / 2;
    pool.install(|| {
        disp[..w * h].par_chunks_mut(w).enumerate().for_each(|(y, drow)| {
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            let mut col = vec![0i32; w];
            for yy in y0..y1 {
                for (c, &s) in col.iter_mut().zip(&support[yy * w..(yy + 1) * w]) {
                    *c += s as i32;
                }
            }
            let k = (2 * r + 1).min(w);
            let lo = r.min(w - 1);
            let mut sum: i32 = (0..k).map(|i| col[(i + w - lo) % w]).sum();
            let n = ((y1 - y0) * k) as f32;
            let limit = min_bits * n;
            for x in 0..w {
                if (sum as f32) < limit {
                    drow[x] = f32::NAN;
                }
                if k == 2 * r + 1 {
                    sum += col[(x + r + 1) % w] - col[(x + w - r) % w];
                }
            }
        })
    });
}

/// The banded support filter equals the row-wise one (random support, every small width).
#[test]
fn support_filter_matches_rowwise() {
    let mut rng = ChaCha8Rng::seed_from_u64(91);
    for &(w, h) in &[(1, 3), (2, 9), (6, 5), (7, 7), (8, 20), (33, 41), (64, 70)] {
        let sup: Vec<i8> = (0..w * h).map(|_| rng.random_range(-6..6)).collect();
        let disp: Vec<f32> = (0..w * h).map(|_| rng.random_range(0..50) as f32).collect();
        for min_bits in [-1.0f32, 0.0, 0.3, 1.5] {
            let mut want = disp.clone();
            support_rowwise(&pool(1), &mut want, &sup, w, h, min_bits);
            for threads in [1, 2, 3] {
                let mut got = disp.clone();
                support::apply(&pool(threads), &mut got, &sup, w, h, min_bits);
                assert!(same_f32(&got, &want), "{w}×{h} min {min_bits} threads {threads}");
            }
        }
    }
}

/// `cargo test --release -p panocore sgm::tests::timing_filters -- --ignored --nocapture`: the
/// support and speckle filters, old and new, on a room's disparity at 1024×512 (min of 30, ms).
#[test]
#[ignore]
fn timing_filters() {
    use std::time::Instant;
    let size = Equirect::with_height(512);
    let room = AnalyticRoom::new(5);
    let (bottom, _) = room.render(size, 0.0);
    let (top, _) = room.render(size, 0.26);
    let (w, h) = (size.width(), size.height());
    let threads: usize = std::env::var("SGM_THREADS").ok().and_then(|s| s.parse().ok()).unwrap_or(2);
    let p = pool(threads);
    let params = SgmParams { num_disparities: 64, min_support_bits: None, speckle_max_px: 0, ..full_search() };
    let mut sgm = Sgm::new(params);
    sgm.compute_images(&p, &top, &bottom, 0.26).unwrap();
    let ws = sgm.workspace();
    let disp0 = ws.disp[..w * h].to_vec();
    let sup = ws.support[..w * h].to_vec();
    // Best of 30 runs of `f` on a fresh copy of `input`, and its output.
    let time = |input: &[f32], f: &mut dyn FnMut(&mut Vec<f32>)| {
        let mut best = f64::INFINITY;
        let mut out = Vec::new();
        for _ in 0..30 {
            let mut d = input.to_vec();
            let t = Instant::now();
            f(&mut d);
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
            out = d;
        }
        (best, out)
    };
    let (t_sup_old, a) = time(&disp0, &mut |d| support_rowwise(&p, d, &sup, w, h, 0.0));
    let (t_sup_new, b) = time(&disp0, &mut |d| support::apply(&p, d, &sup, w, h, 0.0));
    assert!(same_f32(&a, &b));
    let after_support = a;
    let mut scratch = Default::default();
    let (t_sp_old, c) = time(&after_support, &mut |d| r::speckle(d, w, h, 100, 1.0));
    let (t_sp_new, e) = time(&after_support, &mut |d| speckle::filter(&p, d, w, h, 100, 1.0, &mut scratch));
    assert!(same_f32(&c, &e));
    let removed = after_support.iter().zip(&c).filter(|(x, y)| !x.is_nan() && y.is_nan()).count();
    eprintln!(
        "{threads} threads: support old {t_sup_old:.2} new {t_sup_new:.2}; speckle old (flood fill) {t_sp_old:.2} new {t_sp_new:.2} ms; speckle removed {removed} px"
    );
}

/// A textured room 16 m across with a thin pole (3 px wide at 512×256) 1.2 m away and a box
/// 0.8 m away, both at least 15 rows of disparity nearer than the walls behind them (more
/// than a band's 16 lanes).
fn thin_and_near_scene() -> crate::synth::Scene {
    use crate::synth::{Aabb, Cylinder, Material, Pattern, Scene, Shape, Solid};
    let wall = Material { pattern: Pattern::Noise, colors: [[0.7, 0.6, 0.5], [0.2, 0.25, 0.3], [0.9, 0.9, 0.8]], scale_m: 0.15, transposed: false, seed: 11 };
    let near = Material { pattern: Pattern::Stripes, colors: [[0.95, 0.9, 0.8], [0.05, 0.05, 0.1], [0.9, 0.2, 0.1]], scale_m: 0.04, transposed: true, seed: 5 };
    let mut scene = Scene::bare_box([-8.0, -8.0, -1.3], [8.0, 8.0, 1.8], wall);
    scene.materials.push(near);
    scene.solids.push(Solid { shape: Shape::Cylinder(Cylinder { centre: [POLE_M, 0.0], radius: POLE_RADIUS_M, z_lo: -1.3, z_hi: 1.8 }), material: 1 });
    scene.solids.push(Solid { shape: Shape::Box(Aabb::new([-1.1, -0.3, -0.5], [-0.8, 0.3, 0.3])), material: 1 });
    scene
}

/// The pole's axis distance and radius: 3 px of 2π/512 rad at that distance.
const POLE_M: f64 = 1.2;
const POLE_RADIUS_M: f64 = POLE_M * 3.0 * std::f64::consts::PI / 512.0;

/// Of the non-polar pixels where `select(longitude, latitude, true depth)`, the fraction valid
/// and within one row of the exact disparity, and their number.
fn recovered(out: &SgmOutput, gt: &Plane<f32>, size: Equirect, baseline_m: f64, select: impl Fn(f64, f64, f64) -> bool) -> (f64, usize) {
    let rig = crate::geometry::VerticalRig::new(baseline_m);
    let (mut n, mut good) = (0usize, 0usize);
    for y in 0..size.height() {
        let lat = size.latitude(y as f64);
        if lat.abs() > 70f64.to_radians() {
            continue;
        }
        for x in 0..size.width() {
            let g = *gt.get(x, y) as f64;
            if !(g.is_finite() && select(size.longitude(x as f64), lat, g)) {
                continue;
            }
            n += 1;
            let want = size.disparity_rows(rig.disparity_from_depth(lat, g));
            let got = size.disparity_rows(*out.disparity_rad.get(x, y) as f64);
            if *out.valid.get(x, y) && (got - want).abs() <= 1.0 {
                good += 1;
            }
        }
    }
    (good as f64 / n.max(1) as f64, n)
}

/// Thin and near structures are not lost by the pyramid's coarse level: on the pole and on the
/// box, against exact depth, the pyramid recovers as many pixels as the full search (which
/// recovers some of the pole and most of the box, so the comparison has something to lose).
#[test]
fn pyramid_keeps_thin_and_near_structures() {
    let scene = thin_and_near_scene();
    let size = Equirect::with_height(128 * 2);
    let baseline = 0.26;
    let bottom = crate::synth::render_view(&scene, size, [0.0; 3]);
    let top = crate::synth::render_view(&scene, size, [0.0, 0.0, baseline]);
    let d = SgmParams::disparities_for_min_depth(size, baseline, 0.7);
    let (tl, bl) = (luma(&top.color), luma(&bottom.color));
    let run = |search| Sgm::new(SgmParams { num_disparities: d, search, ..SgmParams::default() }).compute_images(&pool(2), &tl, &bl, baseline).unwrap();
    let (full, pyr) = (run(Search::Full), run(Search::Pyramid));
    // Points by their horizontal distance and height: the pole's surface, the box's near face.
    let pole = |lon: f64, lat: f64, g: f64| lon.abs() < 0.05 && (g * lat.cos() - POLE_M).abs() < POLE_RADIUS_M + 0.01 && (-1.2..1.7).contains(&(g * lat.sin()));
    let block = |lon: f64, lat: f64, g: f64| lon.abs() > 2.5 && g * lat.cos() < 1.2 && (-0.5..0.3).contains(&(g * lat.sin()));
    // What the full search itself recovers: a 3 px pole 15 rows in front of its background is
    // at the edge of a 9×7 census with path penalties; the box's face is easy.
    for (name, select, full_least) in [("pole", &pole as &dyn Fn(f64, f64, f64) -> bool, 0.04), ("box", &block, 0.5)] {
        let (f, n) = recovered(&full, &bottom.depth, size, baseline, select);
        let (p, _) = recovered(&pyr, &bottom.depth, size, baseline, select);
        eprintln!("{name}: {n} px, recovered full {:.1} %, pyramid {:.1} %", 100.0 * f, 100.0 * p);
        assert!(n > 100, "{name}: {n} pixels");
        assert!(f > full_least, "{name}: the full search recovers {f}");
        assert!(p >= f - 0.03, "{name}: pyramid {p} against full {f}");
    }
}

/// The start-up check passes on this CPU (its kernels equal the portable ones on the check
/// pair) and matchers run on the level it detected.
#[test]
fn kernel_check_passes_here() {
    let c = kernel_check();
    assert_eq!(c.mismatch, None);
    assert_eq!(c.isa, Isa::detect());
    assert_eq!(Sgm::new(SgmParams::default()).isa(), c.isa);
}
