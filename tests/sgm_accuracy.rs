//! SGM accuracy on synthetic rooms (standard preset, B = 0.26 m) against their exact depth:
//! on valid pixels Abs Rel ≤ 0.03, ≥ 65 % of the non-polar pixels valid, and ≤ 5 % of the valid
//! pixels more than one row off the exact disparity.

use panocore::geometry::{Equirect, VerticalRig};
use panocore::metrics::DisparityScore;
use panocore::raster::Plane;
use panocore::sgm::{Sgm, SgmOutput, SgmParams, luma};
use panocore::synth::{Preset, Scene, ViewRender, render_view};


/// Calls `f(x, y, latitude, true depth, valid)` for every scored pixel: within the polar limit,
/// with a finite positive ground truth.
fn for_each_scored(out: &SgmOutput, gt: &Plane<f32>, polar_limit_deg: f64, mut f: impl FnMut(usize, usize, f64, f64, bool)) {
    let size = Equirect::new(gt.width(), gt.height()).unwrap();
    for y in 0..size.height() {
        let lat = size.latitude(y as f64);
        if lat.abs() > polar_limit_deg.to_radians() {
            continue;
        }
        for x in 0..size.width() {
            let g = *gt.get(x, y) as f64;
            if g.is_finite() && g > 0.0 {
                f(x, y, lat, g, *out.valid.get(x, y));
            }
        }
    }
}


/// One standard-preset room (seed 7, sample `index`) seen by a 0.26 m rig, with the default SGM
/// parameters and D sized from the nearest surface seen within the polar limit (as a rig's
/// minimum depth would give).
struct Room {
    size: Equirect,
    rig: VerticalRig,
    bottom: ViewRender,
    top: ViewRender,
    min_depth_m: f64,
    params: SgmParams,
}

fn room(height: usize, index: usize) -> Room {
    let size = Equirect::with_height(height);
    let rig = VerticalRig::new(0.26);
    let scene = Scene::generate_for_baseline(Preset::Standard, 7, index, rig.baseline_m);
    let bottom = render_view(&scene, size, [0.0; 3]);
    let top = render_view(&scene, size, rig.top_centre());
    let params = SgmParams::default();
    let min_depth_m = (0..size.height())
        .filter(|&y| size.latitude(y as f64).abs() <= params.polar_limit_deg.to_radians())
        .flat_map(|y| bottom.depth.row(y).iter().copied())
        .filter(|d| d.is_finite())
        .fold(f32::INFINITY, f32::min) as f64;
    let d = SgmParams::disparities_for_min_depth(size, rig.baseline_m, min_depth_m).min(size.height() - 1);
    Room { size, rig, bottom, top, min_depth_m, params: SgmParams { num_disparities: d, ..params } }
}

impl Room {
    /// SGM with `params` on this room's pair, and its score against the true depth.
    fn matched(&self, pool: &rayon::ThreadPool, params: &SgmParams) -> (SgmOutput, DisparityScore) {
        let out = Sgm::new(params.clone()).compute(pool, panocore::pair::StereoPair::new(&luma(&self.top.color), &luma(&self.bottom.color)).unwrap(), &panocore::rig::Rig::new(self.rig.baseline_m, panocore::rig::Rig::DEFAULT_MIN_DEPTH_M).unwrap()).unwrap();
        let s = out.score(&self.bottom.depth, self.rig, params.polar_limit_deg);
        (out, s)
    }
}

/// A diagnostic's setting from the environment (`SGM_DIAG_ROOM`, `SGM_DIAG_HEIGHT`).
fn diag_setting(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

/// The valid pixels with confidence ≥ 0.9, and how many of them are more than 25 % off the true
/// depth.
fn confident_and_off(out: &SgmOutput, gt: &Plane<f32>, polar_limit_deg: f64) -> (usize, usize) {
    let (mut confident, mut off) = (0, 0);
    for_each_scored(out, gt, polar_limit_deg, |x, y, _, g, ok| {
        if ok && *out.confidence.get(x, y) >= 0.9 {
            confident += 1;
            off += usize::from((f64::from(*out.depth_m.get(x, y)) - g).abs() / g > 0.25);
        }
    });
    (confident, off)
}

/// Checks one room against the targets; returns [`confident_and_off`].
fn check(height: usize, index: usize, max_abs_rel: f64, max_bad: f64) -> (usize, usize) {
    let room = room(height, index);
    let (size, min_depth, d) = (room.size, room.min_depth_m, room.params.num_disparities);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let (out, s) = room.matched(&pool, &room.params);
    eprintln!(
        "room {index} at {}×{} (min depth {min_depth:.2} m, D = {d}): AbsRel {:.4}, valid {:.1} %, bad>1 {:.2} %",
        size.width(),
        size.height(),
        s.abs_rel(),
        s.valid_fraction() * 100.0,
        s.bad_fraction() * 100.0
    );
    assert!(s.abs_rel() <= max_abs_rel, "room {index}: AbsRel {}", s.abs_rel());
    assert!(s.valid_fraction() >= 0.65, "room {index}: valid {}", s.valid_fraction());
    assert!(s.bad_fraction() <= max_bad, "room {index}: bad {}", s.bad_fraction());
    confident_and_off(&out, &room.bottom.depth, room.params.polar_limit_deg)
}

/// All six rooms meet the 512×256 targets. Rooms 1, 4 and 5 did not before the
/// edge-aware smoothing (0.031 / 0.034 / 0.035): room 1 is a long room (2–4 rows of
/// disparity at this size) under a textureless ceiling, rooms 4 and 5 large rooms whose far walls
/// sit at 2–8 rows, where the sub-pixel noise (≈ 0.15 rows) was 2–8 % of depth.
/// `cargo test --release --test sgm_accuracy room_survey -- --ignored --nocapture` prints all.
/// Confidence means what it says: of their pixels with confidence ≥ 0.9, at most 1 in 1,000 is
/// more than 25 % off (the reliability table over 24 rooms: `reliability`).
#[test]
fn rooms_512x256() {
    let (mut confident, mut off) = (0, 0);
    for index in 0..6 {
        let (c, o) = check(256, index, 0.03, 0.05);
        (confident, off) = (confident + c, off + o);
    }
    let rate = off as f64 / confident as f64;
    eprintln!("confidence ≥ 0.9: {confident} px, {:.3} % more than 25 % off", 100.0 * rate);
    assert!(rate <= 1e-3, "{off} of {confident} pixels with confidence ≥ 0.9 are more than 25 % off");
}

/// The smoothing is what brought the far rooms under 0.03: without it room 5 reads 0.035, with
/// it 0.027 (the same pixels are valid either way: the filter only moves values).
#[test]
fn smoothing_averages_out_sub_pixel_noise_on_a_far_room() {
    let room = room(256, 5);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let (with, s) = room.matched(&pool, &room.params);
    let (without, r) = room.matched(&pool, &SgmParams { smooth_radius: 0, ..room.params.clone() });
    assert_eq!(with.valid.data(), without.valid.data());
    assert!(s.abs_rel() < 0.85 * r.abs_rel(), "AbsRel {} smoothed vs {} not", s.abs_rel(), r.abs_rel());
}

#[test]
fn room_1024x512() {
    let (confident, off) = check(512, 3, 0.03, 0.05);
    assert!(off as f64 <= 1e-3 * confident as f64, "{off} of {confident} pixels with confidence ≥ 0.9 are more than 25 % off");
}

/// Diagnostics of one room (not a check): writes the bottom image, the valid mask and the error
/// map as PNGs to `$SGM_DIAG_DIR` (default `target/sgm-diag`) and prints where the bad pixels are.
/// `SGM_DIAG_ROOM=1 cargo test --release --test sgm_accuracy diagnose -- --ignored --nocapture`
#[test]
#[ignore]
fn diagnose() {
    let index = diag_setting("SGM_DIAG_ROOM", 1);
    let dir = std::path::PathBuf::from(std::env::var("SGM_DIAG_DIR").unwrap_or_else(|_| "target/sgm-diag".into()));
    std::fs::create_dir_all(&dir).unwrap();
    let Room { size, rig, bottom, top, params, .. } = room(diag_setting("SGM_DIAG_HEIGHT", 256), index);
    let d = params.num_disparities;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let out = Sgm::new(params.clone()).compute(&pool, panocore::pair::StereoPair::new(&luma(&top.color), &luma(&bottom.color)).unwrap(), &panocore::rig::Rig::new(rig.baseline_m, panocore::rig::Rig::DEFAULT_MIN_DEPTH_M).unwrap()).unwrap();
    let (w, h) = (size.width(), size.height());
    let mut err = image::RgbImage::new(w as u32, h as u32);
    let (mut bad_rows, mut bad_cols) = (vec![0usize; h], vec![0usize; w]);
    let (mut abs_rel_bad, mut n_bad) = (0.0, 0usize);
    for y in 0..h {
        let lat = size.latitude(y as f64);
        for x in 0..w {
            let g = *bottom.depth.get(x, y) as f64;
            let px = if !*out.valid.get(x, y) {
                [0, 0, 0]
            } else {
                let gd = size.disparity_rows(rig.disparity_from_depth(lat, g));
                let dd = size.disparity_rows(*out.disparity_rad.get(x, y) as f64);
                let e = (dd - gd).abs();
                if e > 1.0 && lat.abs() <= params.polar_limit_deg.to_radians() {
                    bad_rows[y] += 1;
                    bad_cols[x] += 1;
                    n_bad += 1;
                    abs_rel_bad += (*out.depth_m.get(x, y) as f64 - g).abs() / g;
                }
                if e > 1.0 { [255, 0, 0] } else { [0, (255.0 * (1.0 - e)) as u8, 0] }
            };
            err.put_pixel(x as u32, y as u32, image::Rgb(px));
        }
    }
    panocore::io::write_png(&dir.join(format!("room{index}_bottom.png")), &bottom.color).unwrap();
    panocore::io::write_png(&dir.join(format!("room{index}_top.png")), &top.color).unwrap();
    panocore::io::write_png(&dir.join(format!("room{index}_error.png")), &err).unwrap();
    let s = out.score(&bottom.depth, rig, params.polar_limit_deg);
    eprintln!("room {index}: D = {d}, AbsRel {:.4}, valid {:.1} %, bad {:.2} %", s.abs_rel(), s.valid_fraction() * 100.0, s.bad_fraction() * 100.0);
    eprintln!("bad pixels: {n_bad}, their AbsRel sum {abs_rel_bad:.1} (mean {:.3})", abs_rel_bad / n_bad.max(1) as f64);
    let band = |v: &[usize], k: usize| v.chunks(k).map(|c| c.iter().sum::<usize>()).collect::<Vec<_>>();
    eprintln!("bad per 16 rows: {:?}", band(&bad_rows, 16));
    eprintln!("bad per 32 cols: {:?}", band(&bad_cols, 32));
}

/// Parameter variants on one room (not a check): AbsRel / valid / bad for each, to tune the
/// defaults. `SGM_DIAG_ROOM=1 cargo test --release --test sgm_accuracy variants -- --ignored --nocapture`
#[test]
#[ignore]
fn variants() {
    let index = diag_setting("SGM_DIAG_ROOM", 1);
    let Room { rig, bottom, top, params: b, .. } = room(diag_setting("SGM_DIAG_HEIGHT", 256), index);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let (tl, bl) = (luma(&top.color), luma(&bottom.color));
    let variants: Vec<(&str, SgmParams)> = vec![
        ("default", b.clone()),
        ("u=15", SgmParams { uniqueness_pct: 15, ..b.clone() }),
        ("u=20", SgmParams { uniqueness_pct: 20, ..b.clone() }),
        ("u=30", SgmParams { uniqueness_pct: 30, ..b.clone() }),
        ("tol=0", SgmParams { consistency_tolerance_px: Some(0), ..b.clone() }),
        ("p2=200", SgmParams { p2: 200, ..b.clone() }),
        ("p2=60", SgmParams { p2: 60, ..b.clone() }),
        ("p1=5", SgmParams { p1: 5, ..b.clone() }),
        ("p1=20", SgmParams { p1: 20, p2: 160, ..b.clone() }),
        ("k=0", SgmParams { p2_intensity_scale: 0, ..b.clone() }),
        ("k=8", SgmParams { p2_intensity_scale: 8, ..b.clone() }),
        ("w7h9", SgmParams { census: panocore::sgm::CensusWindow::W7H9, ..b.clone() }),
        ("w7h7", SgmParams { census: panocore::sgm::CensusWindow::W7H7, ..b.clone() }),
        ("w9h5", SgmParams { census: panocore::sgm::CensusWindow { width: 9, height: 5 }, ..b.clone() }),
        ("w11h5", SgmParams { census: panocore::sgm::CensusWindow { width: 11, height: 5 }, ..b.clone() }),
        ("w13h5", SgmParams { census: panocore::sgm::CensusWindow { width: 13, height: 5 }, ..b.clone() }),
        ("w13h3", SgmParams { census: panocore::sgm::CensusWindow { width: 13, height: 3 }, ..b.clone() }),
        ("4 paths", SgmParams { paths: panocore::sgm::Paths::Four, ..b.clone() }),
        ("u=20 tol=0", SgmParams { uniqueness_pct: 20, consistency_tolerance_px: Some(0), ..b.clone() }),
        ("no support", SgmParams { min_support_bits: None, ..b.clone() }),
        ("support 0.5", SgmParams { min_support_bits: Some(0.5), ..b.clone() }),
        ("no speckle", SgmParams { speckle_max_px: 0, ..b.clone() }),
        ("neither", SgmParams { min_support_bits: None, speckle_max_px: 0, ..b.clone() }),
        ("no median", SgmParams { median: false, ..b.clone() }),
    ];
    for (name, p) in variants {
        let out = Sgm::new(p.clone()).compute(&pool, panocore::pair::StereoPair::new(&tl, &bl).unwrap(), &panocore::rig::Rig::new(rig.baseline_m, panocore::rig::Rig::DEFAULT_MIN_DEPTH_M).unwrap()).unwrap();
        let s = out.score(&bottom.depth, rig, p.polar_limit_deg);
        eprintln!("room {index} {name:<12} AbsRel {:.4} valid {:5.1} % bad {:5.2} %", s.abs_rel(), s.valid_fraction() * 100.0, s.bad_fraction() * 100.0);
    }
}

/// Scores of rooms 0–5 with the default parameters (a survey, not a check).
/// `SGM_ROOMS=0,1,2 SGM_DIAG_HEIGHT=256 cargo test --release --test sgm_accuracy room_survey -- --ignored --nocapture`;
/// `SGM_SUPPORT=none|<bits>` and `SGM_SPECKLE=<px>` override those filters, `SGM_DETAIL=1` breaks
/// Abs Rel down by the true disparity.
#[test]
#[ignore]
fn room_survey() {
    let rooms: Vec<usize> = std::env::var("SGM_ROOMS")
        .ok()
        .map(|s| s.split(',').filter_map(|v| v.parse().ok()).collect())
        .unwrap_or((0..6).collect());
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    for index in rooms {
        let room = room(diag_setting("SGM_DIAG_HEIGHT", 256), index);
        let (size, rig, mut params) = (room.size, room.rig, room.params.clone());
        if let Ok(v) = std::env::var("SGM_SUPPORT") {
            params.min_support_bits = v.parse().ok();
        }
        if let Some(v) = std::env::var("SGM_SPECKLE").ok().and_then(|v| v.parse().ok()) {
            params.speckle_max_px = v;
        }
        if let Ok(v) = std::env::var("SGM_SEARCH") {
            params.search = v.parse().unwrap();
        }
        let (out, s) = room.matched(&pool, &params);
        eprintln!(
            "room {index} {}×{} D={}: AbsRel {:.4} valid {:.1} % bad {:.2} %",
            size.width(),
            size.height(),
            params.num_disparities,
            s.abs_rel(),
            s.valid_fraction() * 100.0,
            s.bad_fraction() * 100.0
        );
        if std::env::var("SGM_DETAIL").is_ok_and(|v| v == "1") {
            detail(&out, &room.bottom.depth, size, rig, params.polar_limit_deg);
        }
    }
}

/// Where a room's Abs Rel comes from (survey detail): good vs bad pixels, and by true disparity.
fn detail(out: &SgmOutput, gt: &Plane<f32>, size: Equirect, rig: VerticalRig, polar_limit_deg: f64) {
    let (mut n, mut ar_good, mut ar_bad, mut e_good, mut ng) = (0usize, 0.0, 0.0, 0.0, 0usize);
    let mut ar_by_gd = [0.0f64; 8];
    let mut n_by_gd = [0usize; 8];
    let mut big = 0usize;
    // Pixel locking: mean signed row error by the estimate's fractional offset from its integer.
    let (mut e_by_f, mut n_by_f) = ([0.0f64; 10], [0usize; 10]);
    for_each_scored(out, gt, polar_limit_deg, |x, y, lat, g, valid| {
        if !valid {
            return;
        }
        n += 1;
        let a = (*out.depth_m.get(x, y) as f64 - g).abs() / g;
        let gd = size.disparity_rows(rig.disparity_from_depth(lat, g));
        let dd = size.disparity_rows(*out.disparity_rad.get(x, y) as f64);
        let e = (gd - dd).abs();
        if e > 1.0 {
            ar_bad += a;
        } else {
            ar_good += a;
            e_good += e;
            ng += 1;
            let f = (((dd - dd.round() + 0.5) * 10.0) as usize).min(9);
            e_by_f[f] += dd - gd;
            n_by_f[f] += 1;
        }
        if a > 0.3 {
            big += 1;
        }
        let b = (gd.log2().max(0.0) as usize).min(7);
        ar_by_gd[b] += a;
        n_by_gd[b] += 1;
    });
    let nf = n as f64;
    eprintln!(
        "  mean (est − true) rows by est. offset −0.5..0.5: {:?} (n {:?})",
        e_by_f.iter().zip(&n_by_f).map(|(&e, &k)| format!("{:+.3}", e / k.max(1) as f64)).collect::<Vec<_>>(),
        n_by_f
    );
    eprintln!(
        "  AbsRel from good {:.4}, from bad {:.4}; mean |e| good {:.3} rows; pixels AbsRel>0.3: {:.2} %",
        ar_good / nf,
        ar_bad / nf,
        e_good / ng as f64,
        big as f64 / nf * 100.0
    );
    eprintln!("  by true d in [2^k, 2^k+1): share {:?}", n_by_gd.iter().map(|&c| format!("{:.1}", c as f64 / nf * 100.0)).collect::<Vec<_>>());
    eprintln!("  AbsRel contribution          : {:?}", ar_by_gd.iter().map(|&c| format!("{:.4}", c / nf)).collect::<Vec<_>>());
    eprintln!(
        "  mean AbsRel in bin           : {:?}",
        ar_by_gd.iter().zip(&n_by_gd).map(|(&c, &k)| format!("{:.3}", c / k.max(1) as f64)).collect::<Vec<_>>()
    );
}

/// Confidence against error on the 24 rooms of `panodepth synth --seed 4242 --count 24 --width
/// 512` (rendered here, the same pixels; 0.26 m rig, D for a 0.5 m minimum depth): per
/// confidence bin its share of the valid pixels and how many of them are more than 25 % off the
/// true depth; then coverage and the error rate at confidence ≥ 0.9 (a survey, not a check).
/// `SGM_SEARCH=full|pyramid cargo test --release --test sgm_accuracy reliability -- --ignored --nocapture`;
/// `SGM_DETAIL=1` adds where the wrong pixels at confidence ≥ 0.9 are: by rows off, and by true
/// disparity (4 rows per bin).
#[test]
#[ignore]
fn reliability() {
    let mut params = SgmParams::default();
    if let Ok(v) = std::env::var("SGM_SEARCH") {
        params.search = v.parse().unwrap();
    }
    let size = Equirect::with_height(256);
    let rig = VerticalRig::new(0.26);
    params.num_disparities = SgmParams::disparities_for_min_depth(size, rig.baseline_m, 0.5);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let mut sgm = Sgm::new(params.clone());
    const BINS: usize = 10;
    let (mut n, mut off) = ([0usize; BINS], [0usize; BINS]);
    let (mut scored, mut valid, mut worst) = (0usize, 0usize, 0.0f64);
    let (mut dbg_e, mut dbg_g) = ([0usize; 16], [0usize; 8]);
    for index in 0..24 {
        let scene = Scene::generate_for_baseline(Preset::Standard, 4242, index, rig.baseline_m);
        let bottom = render_view(&scene, size, [0.0; 3]);
        let top = render_view(&scene, size, rig.top_centre());
        let out = sgm.compute(&pool, panocore::pair::StereoPair::new(&luma(&top.color), &luma(&bottom.color)).unwrap(), &panocore::rig::Rig::new(rig.baseline_m, panocore::rig::Rig::DEFAULT_MIN_DEPTH_M).unwrap()).unwrap();
        let (mut room_hi, mut room_hi_off) = (0usize, 0usize);
        for_each_scored(&out, &bottom.depth, params.polar_limit_deg, |x, y, _, g, ok| {
            scored += 1;
            if !ok {
                return;
            }
            valid += 1;
            let c = *out.confidence.get(x, y) as f64;
            let bin = ((c * BINS as f64) as usize).min(BINS - 1);
            let bad = (*out.depth_m.get(x, y) as f64 - g).abs() / g > 0.25;
            n[bin] += 1;
            off[bin] += bad as usize;
            if c >= 0.9 {
                room_hi += 1;
                room_hi_off += bad as usize;
                if bad && std::env::var("SGM_DETAIL").is_ok_and(|v| v == "1") {
                    let lat = size.latitude(y as f64);
                    let gd = size.disparity_rows(rig.disparity_from_depth(lat, g));
                    let dd = size.disparity_rows(*out.disparity_rad.get(x, y) as f64);
                    let e = ((dd - gd).abs().min(15.0)) as usize;
                    let k = (gd.min(31.0) / 4.0) as usize;
                    dbg_e[e] += 1;
                    dbg_g[k] += 1;
                }
            }
        });
        worst = worst.max(room_hi_off as f64 / room_hi.max(1) as f64);
    }
    eprintln!("search {}, D = {}: coverage {:.1} % of {scored} scored pixels", params.search, params.num_disparities, 100.0 * valid as f64 / scored as f64);
    eprintln!("{:>12} {:>10} {:>10} {:>12}", "confidence", "pixels", "share %", ">25 % off %");
    for b in 0..BINS {
        eprintln!("{:>5.1}..{:<5.1} {:>10} {:>10.2} {:>12.3}", b as f64 / BINS as f64, (b + 1) as f64 / BINS as f64, n[b], 100.0 * n[b] as f64 / valid as f64, 100.0 * off[b] as f64 / n[b].max(1) as f64);
    }
    let all_off: usize = off.iter().sum();
    if std::env::var("SGM_DETAIL").is_ok_and(|v| v == "1") {
        eprintln!("> 25 % off at confidence ≥ 0.9, by rows off (0, 1, …, ≥ 15): {dbg_e:?}; by true disparity (rows / 4): {dbg_g:?}");
    }
    eprintln!("all valid: {:.3} % off; confidence ≥ 0.9: {:.3} % off ({} px), worst room {:.3} %", 100.0 * all_off as f64 / valid as f64, 100.0 * off[BINS - 1] as f64 / n[BINS - 1].max(1) as f64, n[BINS - 1], 100.0 * worst);
}
