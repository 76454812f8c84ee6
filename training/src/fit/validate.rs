//! The validation pass after each epoch: the network alone (no SGM) on held-out samples at the
//! training resolution, scored with the paper's metrics (ground truth ≤ 20 m), both as predicted
//! (metric scale learnt from the training rig) and median-scaled (relative structure, which is
//! what SGM fusion keeps).

use burn::tensor::{Device, Tensor, TensorData};
use panocore::dataset::Dataset;
use panocore::metrics::{self, DepthMetrics, MetricOptions, MetricsAggregate};
use panocore::raster::Plane;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::FitConfig;
use crate::data::{self, Augment};
use crate::model::PadeNet;

/// Validation result of one epoch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationMetrics {
    /// As predicted (metres at the training rig's scale).
    pub raw: DepthMetrics,
    /// After median scaling per image.
    pub median_scaled: DepthMetrics,
    /// Images scored.
    pub samples: usize,
}

impl ValidationMetrics {
    /// Lower is better: the median-scaled Abs Rel. The shipped model is used with SGM fusion,
    /// which replaces the network's scale, so its relative structure is what to select on.
    pub fn selection_score(&self) -> f64 {
        self.median_scaled.abs_rel
    }
}

/// Runs the network over (up to `max_val_samples` of) `val` and scores it.
pub fn run(model: &PadeNet, val: &Dataset, cfg: &FitConfig, device: &Device) -> anyhow::Result<ValidationMetrics> {
    let n = cfg.max_val_samples.map_or(val.len(), |m| m.min(val.len()));
    let (mut raw, mut scaled) = (MetricsAggregate::new(), MetricsAggregate::new());
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for i in 0..n {
        let sample = val.load(i)?;
        let p = data::prepare(&sample, cfg.width, &Augment::none(), &mut rng)?;
        let [w, h] = p.size;
        let input = Tensor::<4>::from_data(TensorData::new(p.bottom.clone(), [1, 3, h, w]), device);
        let inv: Vec<f32> = model.forward(input).finest().to_data().try_into_vec_as::<f32>().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let pred = Plane::from_vec(w, h, inv.iter().map(|q| 1.0 / q).collect());
        let gt = Plane::from_vec(
            w,
            h,
            p.inv_depth.iter().zip(&p.valid).map(|(q, v)| if *v > 0.0 { 1.0 / q } else { f32::INFINITY }).collect(),
        );
        let mask = Plane::from_vec(w, h, p.valid.iter().map(|v| *v > 0.0).collect());
        let opts = MetricOptions::default();
        raw.add(&metrics::compute(&pred, &gt, Some(&mask), &opts)?);
        scaled.add(&metrics::compute(&pred, &gt, Some(&mask), &MetricOptions { median_scaling: true, ..opts })?);
    }
    let (Some(r), Some(s)) = (raw.mean(), scaled.mean()) else {
        anyhow::bail!("validation: no sample had scorable pixels");
    };
    Ok(ValidationMetrics { raw: r, median_scaled: s, samples: raw.images() })
}
