//! Evaluation behind `panodepth eval` and `panodepth eval-reprojection`.
//!
//! - [`evaluate_dataset`]: the paper's seven metrics of the network alone, SGM alone (over its
//!   valid pixels, with its coverage) and the fused result, over a data set in 3D60 layout —
//!   the structure of the paper's Tables 1 and 2 ("w/o SGM" = network, "w SGM" = fused).
//! - [`reprojection_error`]: a check that needs no ground truth, for real photographs: rebuild
//!   the bottom view from the top one through a depth map with the exact vertical-stereo
//!   geometry and measure the photometric error, against the same for a constant depth.

use anyhow::Context;
use image::RgbImage;
use panocore::pair::StereoPair;
use panocore::dataset::{Dataset, StereoSample};
use panocore::fusion;
use panocore::geometry::{Equirect, Vec3, lon_lat, sub};
use panocore::metrics::{self, DepthMetrics, MetricOptions, MetricsAggregate};
use panocore::raster::Plane;
use serde_json::{Value, json};

use panodepth::pipeline::{Estimate, Mode, Pipeline};

/// Which results `eval` scores.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EvalMode {
    /// The network alone (its training-rig scale).
    Network,
    /// SGM alone, over its valid pixels.
    Sgm,
    /// The anchored fusion (the product's default).
    Fused,
    /// The paper's median scaling.
    Median,
    /// All four.
    All,
}

panodepth::choice::choice!(EvalMode {
    Network => "network": "the network alone (its training-rig scale)",
    Sgm => "sgm": "SGM alone, over its valid pixels",
    Fused => "fused": "the anchored fusion (the product's default)",
    Median => "median": "the paper's median scaling",
    All => "all": "all four",
});

impl EvalMode {
    fn includes(self, m: Mode) -> bool {
        match self {
            EvalMode::All => true,
            EvalMode::Network => m == Mode::Network,
            EvalMode::Sgm => m == Mode::Sgm,
            EvalMode::Fused => m == Mode::Fused,
            EvalMode::Median => m == Mode::Median,
        }
    }

    /// The pipeline mode that produces everything this evaluation needs (the median rule is
    /// applied to the fused run's network and SGM maps).
    fn pipeline_mode(self) -> Mode {
        match self {
            EvalMode::Network => Mode::Network,
            EvalMode::Sgm => Mode::Sgm,
            EvalMode::Fused | EvalMode::Median | EvalMode::All => Mode::Fused,
        }
    }
}

/// Options of [`evaluate_dataset`].
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    pub mode: EvalMode,
    /// Metric options (ground truth ≤ 20 m by default; median scaling off).
    pub metrics: MetricOptions,
    /// Score at most this many samples.
    pub max_samples: Option<usize>,
    /// SGM's minimum depth in metres (sizes its search).
    pub min_depth_m: f64,
}

/// The seven metrics over all scored pixels, and split into the pixels SGM left valid and the
/// holes (every pixel SGM left invalid, polar caps included).
#[derive(Clone, Debug)]
pub struct SplitMetrics {
    pub all: DepthMetrics,
    pub on_sgm: Option<DepthMetrics>,
    pub on_holes: Option<DepthMetrics>,
}

#[derive(Default)]
struct SplitAggregate {
    all: MetricsAggregate,
    on_sgm: MetricsAggregate,
    on_holes: MetricsAggregate,
}

impl SplitAggregate {
    fn add(&mut self, pred: &Plane<f32>, s: &StereoSample, sgm_valid: Option<(&Plane<bool>, &Plane<bool>)>, opts: &MetricOptions) -> anyhow::Result<()> {
        self.all.add(&metrics::compute(pred, &s.depth_m, Some(&s.valid), opts)?);
        if let Some((on_sgm, on_holes)) = sgm_valid {
            self.on_sgm.add(&metrics::compute(pred, &s.depth_m, Some(on_sgm), opts)?);
            self.on_holes.add(&metrics::compute(pred, &s.depth_m, Some(on_holes), opts)?);
        }
        Ok(())
    }

    fn mean(&self) -> Option<SplitMetrics> {
        Some(SplitMetrics { all: self.all.mean()?, on_sgm: self.on_sgm.mean(), on_holes: self.on_holes.mean() })
    }
}

/// Mean metrics per result over the data set.
#[derive(Clone, Debug, Default)]
pub struct EvalReport {
    pub network: Option<SplitMetrics>,
    pub sgm: Option<DepthMetrics>,
    pub fused: Option<SplitMetrics>,
    pub median: Option<SplitMetrics>,
    /// Mean fraction of pixels SGM marked valid.
    pub sgm_valid_fraction: Option<f64>,
    /// Samples evaluated.
    pub samples: usize,
    /// Samples SGM could not anchor: the fused answer was the network at its own scale, and the
    /// median rule was scored with the network's scale too.
    pub unanchored: usize,
}

/// Runs the pipeline on every sample (bottom = `Left_Down`, top = `Up`, the data set's baseline)
/// and scores it against the ground truth.
///
/// # Errors
/// Unreadable samples; pipeline errors.
pub fn evaluate_dataset(
    pipeline: &Pipeline,
    data: &Dataset,
    opts: &EvalOptions,
    mut progress: impl FnMut(usize, usize),
) -> anyhow::Result<EvalReport> {
    let n = opts.max_samples.map_or(data.len(), |m| m.min(data.len()));
    let rig = data.rig_at(opts.min_depth_m)?;
    let (mut net, mut fused, mut median) = (SplitAggregate::default(), SplitAggregate::default(), SplitAggregate::default());
    let mut sgm = MetricsAggregate::new();
    let (mut valid_sum, mut unanchored) = (0.0, 0);
    for i in 0..n {
        let s = data.load(i)?;
        let est = pipeline.estimate(StereoPair::new(&s.top, &s.bottom)?, &rig, opts.mode.pipeline_mode()).with_context(|| format!("sample {} ({})", i, s.name))?;
        let masks = est.sgm_depth_m.as_ref().map(|d| {
            let split = |valid: bool| Plane::from_vec(d.width(), d.height(), d.data().iter().zip(s.valid.data()).map(|(v, ok)| *ok && v.is_finite() == valid).collect());
            (split(true), split(false))
        });
        let masks = masks.as_ref().map(|(a, b)| (a, b));
        if !est.anchored && opts.mode.pipeline_mode() == Mode::Fused {
            unanchored += 1;
        }
        if opts.mode.includes(Mode::Network) {
            if let Some(d) = &est.network_depth_m {
                net.add(d, &s, masks, &opts.metrics)?;
            }
        }
        if opts.mode.includes(Mode::Sgm) {
            if let Some(d) = &est.sgm_depth_m {
                sgm.add(&metrics::compute(d, &s.depth_m, Some(&s.valid), &opts.metrics)?);
            }
            valid_sum += f64::from(est.sgm_valid_fraction);
        }
        if opts.mode.includes(Mode::Fused) {
            fused.add(&est.depth_m, &s, masks, &opts.metrics)?;
        }
        if opts.mode.includes(Mode::Median) {
            median.add(&median_rule(pipeline, &est)?, &s, masks, &opts.metrics)?;
        }
        progress(i + 1, n);
    }
    Ok(EvalReport {
        network: net.mean(),
        sgm: sgm.mean(),
        fused: fused.mean(),
        median: median.mean(),
        sgm_valid_fraction: opts.mode.includes(Mode::Sgm).then(|| valid_sum / n.max(1) as f64),
        samples: n,
        unanchored,
    })
}

/// The paper's median rule on an estimate's network and SGM maps (what `Mode::Median` returns);
/// the network at its own scale where SGM cannot anchor it.
fn median_rule(pipeline: &Pipeline, est: &Estimate) -> anyhow::Result<Plane<f32>> {
    let net = est.network_depth_m.as_ref().context("the network ran")?;
    let (sgm, conf) = (est.sgm_depth_m.as_ref().context("SGM ran")?, est.confidence.as_ref().context("SGM ran")?);
    let inv: Vec<f32> = net.data().iter().map(|d| 1.0 / d).collect();
    let scale = match fusion::median_scale(&inv, sgm.data(), conf.data(), pipeline.fusion_params()) {
        Ok(s) => s.scale,
        Err(panocore::Error::NoMetricAnchor { .. }) => 1.0,
        Err(e) => return Err(e.into()),
    };
    Ok(Plane::from_vec(net.width(), net.height(), fusion::fused_depth(&inv, scale)))
}

fn metrics_json(m: &DepthMetrics) -> Value {
    json!({
        "abs_rel": m.abs_rel, "sq_rel": m.sq_rel, "rmse": m.rmse, "rmse_log": m.rmse_log,
        "delta1": m.delta1, "delta2": m.delta2, "delta3": m.delta3,
    })
}

fn split_json(m: &SplitMetrics) -> Value {
    let mut v = metrics_json(&m.all);
    if let Some(on) = &m.on_sgm {
        v["on_sgm"] = metrics_json(on);
    }
    if let Some(holes) = &m.on_holes {
        v["on_holes"] = metrics_json(holes);
    }
    v
}

impl EvalReport {
    /// `{"network": {..., "on_sgm", "on_holes"}, "sgm": {..., "valid_fraction"}, "fused": {...},
    /// "median": {...}, "samples": n, "unanchored": k}`.
    pub fn to_json(&self) -> Value {
        let mut v = json!({ "samples": self.samples, "unanchored": self.unanchored });
        for (key, m) in [("network", &self.network), ("fused", &self.fused), ("median", &self.median)] {
            if let Some(m) = m {
                v[key] = split_json(m);
            }
        }
        if let Some(m) = &self.sgm {
            v["sgm"] = metrics_json(m);
            v["sgm"]["valid_fraction"] = json!(self.sgm_valid_fraction.unwrap_or(f64::NAN));
            v["sgm"]["coverage"] = json!(m.coverage());
        }
        v
    }

    /// A table like the paper's (errors lower-better, δ accuracies higher-better, in %), with the
    /// SGM-valid / hole split of each fused result.
    pub fn to_table(&self) -> String {
        let mut s = String::from("| result | AbsRel | SqRel | RMSE | RMSElog | δ<1.25 | δ<1.25² | δ<1.25³ |\n|---|---|---|---|---|---|---|---|\n");
        let mut row = |name: &str, m: &DepthMetrics| {
            s.push_str(&format!(
                "| {name} | {:.3} | {:.3} | {:.3} | {:.3} | {:.1}% | {:.1}% | {:.1}% |\n",
                m.abs_rel,
                m.sq_rel,
                m.rmse,
                m.rmse_log,
                100.0 * m.delta1,
                100.0 * m.delta2,
                100.0 * m.delta3
            ));
        };
        if let Some(m) = &self.network {
            row("network", &m.all);
        }
        if let Some(m) = &self.sgm {
            row("sgm (valid px)", m);
        }
        for (name, m) in [("fused", &self.fused), ("median", &self.median)] {
            if let Some(m) = m {
                row(name, &m.all);
                if let Some(on) = &m.on_sgm {
                    row(&format!("{name}, SGM-valid px"), on);
                }
                if let Some(holes) = &m.on_holes {
                    row(&format!("{name}, holes"), holes);
                }
            }
        }
        if let Some(f) = self.sgm_valid_fraction {
            s.push_str(&format!("\nSGM valid fraction {:.1}% · {} samples", 100.0 * f, self.samples));
        } else {
            s.push_str(&format!("\n{} samples", self.samples));
        }
        if self.unanchored > 0 {
            s.push_str(&format!(" · {} samples SGM could not anchor (scored at the network's scale)", self.unanchored));
        }
        s
    }
}

/// Photometric error of rebuilding the bottom view from the top one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReprojectionError {
    /// Mean absolute error (RGB in [0, 1], mean over channels) through the given depth.
    pub depth_error: f64,
    /// The same through a constant depth equal to the median of the given depth.
    pub constant_error: f64,
    /// The constant depth used, metres.
    pub constant_depth_m: f64,
    /// Pixels compared.
    pub pixels: usize,
}

impl ReprojectionError {
    /// `depth_error / constant_error` (lower is better; 1 = no better than a constant).
    pub fn ratio(&self) -> f64 {
        self.depth_error / self.constant_error
    }
}

/// Rebuilds the bottom view from the top view through `depth_m` (radial depth from the bottom
/// camera, bottom grid) with the exact geometry — the top camera's centre at `top_centre_m` in the
/// bottom camera's frame, its image turned into the bottom camera's orientation — over the pixels
/// with |latitude| < `max_lat_deg` and a finite depth whose sample falls inside the top image, and
/// compares with a constant depth (the median of `depth_m` over those pixels) on the same pixels.
///
/// # Errors
/// Sizes that differ or are not 2:1; no pixel to compare.
pub fn reprojection_error(
    top: &RgbImage,
    bottom: &RgbImage,
    depth_m: &Plane<f32>,
    top_centre_m: Vec3,
    max_lat_deg: f64,
) -> anyhow::Result<ReprojectionError> {
    let size = Equirect::new(bottom.width() as usize, bottom.height() as usize)?;
    if top.dimensions() != bottom.dimensions() || (depth_m.width(), depth_m.height()) != (size.width(), size.height()) {
        anyhow::bail!("top, bottom and depth must have the same size");
    }
    let (w, h) = (size.width(), size.height());
    let eligible = |x: usize, y: usize| {
        let d = *depth_m.get(x, y);
        size.latitude(y as f64).abs() < max_lat_deg.to_radians() && d.is_finite() && d > 0.0
    };
    let mut depths: Vec<f32> = (0..h).flat_map(|y| (0..w).map(move |x| (x, y))).filter(|&(x, y)| eligible(x, y)).map(|(x, y)| *depth_m.get(x, y)).collect();
    if depths.is_empty() {
        anyhow::bail!("no pixel with a finite depth within ±{max_lat_deg}° latitude");
    }
    let constant = f64::from(panocore::stats::median(&mut depths));
    // Where the top camera sees the point `depth` along the bottom camera's ray `ray`.
    let seen = |ray: Vec3, depth: f64| {
        let (lon, lat) = lon_lat(sub(ray.map(|c| c * depth), top_centre_m));
        sample(top, size.column(lon), size.row(lat))
    };
    let (mut e_depth, mut e_const, mut n) = (0.0, 0.0, 0usize);
    for y in 0..h {
        for x in 0..w {
            if !eligible(x, y) {
                continue;
            }
            let ray = size.ray(x as f64, y as f64);
            let (Some(a), Some(b)) = (seen(ray, f64::from(*depth_m.get(x, y))), seen(ray, constant)) else {
                continue;
            };
            let p = bottom.get_pixel(x as u32, y as u32).0;
            let err = |s: [f64; 3]| (0..3).map(|c| (f64::from(p[c]) - s[c]).abs()).sum::<f64>() / (3.0 * 255.0);
            e_depth += err(a);
            e_const += err(b);
            n += 1;
        }
    }
    if n == 0 {
        anyhow::bail!("no pixel's sample falls inside the top image");
    }
    Ok(ReprojectionError { depth_error: e_depth / n as f64, constant_error: e_const / n as f64, constant_depth_m: constant, pixels: n })
}

/// Bilinear sample of `img` at fractional pixel coordinates, wrapping in longitude at the seam;
/// `None` beyond the first or last row's centre.
fn sample(img: &RgbImage, column: f64, row: f64) -> Option<[f64; 3]> {
    let (w, h) = (img.width() as i64, img.height() as f64);
    if !(0.0..=h - 1.0).contains(&row) {
        return None;
    }
    let r0 = (row.floor() as u32).min(img.height() - 2);
    let t = row - f64::from(r0);
    let c0 = column.floor();
    let u = column - c0;
    let (c0, c1) = ((c0 as i64).rem_euclid(w) as u32, (c0 as i64 + 1).rem_euclid(w) as u32);
    let px = |c: u32, r: u32| img.get_pixel(c, r).0.map(f64::from);
    let (a, b, c, d) = (px(c0, r0), px(c1, r0), px(c0, r0 + 1), px(c1, r0 + 1));
    Some([0, 1, 2].map(|k| (a[k] * (1.0 - u) + b[k] * u) * (1.0 - t) + (c[k] * (1.0 - u) + d[k] * u) * t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use panocore::geometry::VerticalRig;
    use panocore::synth::{Preset, Scene, render_view};

    /// On a synthetic pair, the exact depth explains the stereo pair far better than a constant
    /// depth, and a wrong baseline makes it worse.
    #[test]
    fn true_depth_rebuilds_the_bottom_view_better_than_a_constant() {
        let scene = Scene::generate(Preset::Standard, 7, 0);
        let size = Equirect::new(256, 128).unwrap();
        let bottom = render_view(&scene, size, [0.0, 0.0, 0.0]);
        let top = render_view(&scene, size, VerticalRig::new(0.26).top_centre());
        let r = reprojection_error(&top.color, &bottom.color, &bottom.depth, [0.0, 0.0, 0.26], 60.0).unwrap();
        assert!(r.ratio() < 0.5, "{r:?}");
        let wrong = reprojection_error(&top.color, &bottom.color, &bottom.depth, [0.0, 0.0, 0.13], 60.0).unwrap();
        assert!(wrong.depth_error > 1.3 * r.depth_error, "{wrong:?} vs {r:?}");
        // A tilted baseline: the exact depth explains the pair through the tilted geometry, and
        // far worse through a vertical one.
        let centre = [0.02, -0.015, 0.259];
        let tilted = render_view(&scene, size, centre);
        let r = reprojection_error(&tilted.color, &bottom.color, &bottom.depth, centre, 60.0).unwrap();
        let as_vertical = reprojection_error(&tilted.color, &bottom.color, &bottom.depth, [0.0, 0.0, 0.26], 60.0).unwrap();
        assert!(r.ratio() < 0.5 && as_vertical.depth_error > 1.3 * r.depth_error, "{r:?} vs {as_vertical:?}");
    }
}
