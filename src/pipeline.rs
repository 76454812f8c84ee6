//! The fused pipeline: the network (ONNX Runtime) and SGM (rayon pool) run **concurrently** on one
//! stereo pair, then `panocore::fusion` combines them: by default the anchored solve (SGM kept
//! where it is a confident inlier, the network's shape aligned locally to it elsewhere), or the
//! paper's median scaling.
//!
//! With `batch_max > 1` the network stage goes through a [`Batcher`]: concurrent callers' frames
//! are run as one ONNX Runtime batch (every input is resized to the model's native size first, so
//! any two requests can share a batch), while each caller's SGM still runs beside its own wait.
//!
//! Everything here blocks: the service calls it from blocking threads, never on the async executor.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use image::RgbImage;
use panocore::fusion::{self, FusionParams, Scale};
use panocore::geometry::Equirect;
use panocore::pair::StereoPair;
use panocore::raster::Plane;
use panocore::rectify::Rectification;
use panocore::sgm::{self, SgmOutput, SgmParams};
use rayon::prelude::*;

use crate::coverage::{CoverageCheck, CoverageWatch};
use crate::matchers::MatcherPool;

use crate::cancel::Cancel;
use crate::inference::batcher::{BATCH_SIZE_METRIC, BatchError};
use crate::inference::{self, BatchConfig, Batcher, Engine, preprocess};

/// What to compute.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Mode {
    /// SGM where it is a confident inlier, the network's shape aligned to SGM locally elsewhere.
    #[default]
    Fused,
    /// Network depth rescaled to SGM's metric median (the paper's fusion).
    Median,
    /// Network depth alone, at the scale of its training rig.
    Network,
    /// SGM depth alone (NaN where SGM is not valid).
    Sgm,
}

crate::choice::choice!(Mode {
    Fused => "fused": "SGM where it is a confident inlier, the network's shape aligned to SGM locally elsewhere",
    Median => "median": "network depth rescaled to SGM's metric median (the paper's fusion)",
    Network => "network": "network depth alone, at the scale of its training rig",
    Sgm => "sgm": "SGM depth alone (NaN where SGM is not valid)",
});

pub use panocore::rig::Rig;

/// Why a pipeline could not be built or a pair not estimated.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// SGM or fusion refused the pair (a baseline or search range that does not fit the image, too
    /// few confident SGM pixels to anchor median mode's scale) or failed.
    #[error(transparent)]
    Core(#[from] panocore::Error),
    /// The network failed (ONNX Runtime, the batch it ran in) or could not be set up.
    #[error(transparent)]
    Network(inference::Error),
    /// The caller's [`Cancel`] fired before its network batch ran; nothing was computed for it.
    #[error("{}", BatchError::Cancelled)]
    Cancelled,
    /// The SGM thread pool could not be started.
    #[error("building the SGM thread pool")]
    SgmPool(#[source] rayon::ThreadPoolBuildError),
    /// `batch_max` is 0.
    #[error("batch size must be at least 1")]
    BatchSize,
}

impl From<inference::Error> for Error {
    fn from(err: inference::Error) -> Self {
        match err {
            inference::Error::Batch(BatchError::Cancelled) => Self::Cancelled,
            other => Self::Network(other),
        }
    }
}

impl From<BatchError> for Error {
    fn from(err: BatchError) -> Self {
        inference::Error::Batch(err).into()
    }
}

/// Wall-clock time of each stage, in milliseconds. Network and SGM overlap, so `total_ms` is
/// close to `max(network, sgm)` plus decode and fusion, not their sum.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimings {
    pub network_ms: f64,
    /// SGM, rectification included.
    pub sgm_ms: f64,
    /// Rectifying the pair for SGM (a turned top camera or a tilted baseline; 0 for an aligned
    /// rig). A tilted baseline's maps are read back into the bottom grid by SGM's output stage.
    pub rectify_ms: f64,
    pub fusion_ms: f64,
    pub total_ms: f64,
}

/// What one estimate returns; every map is in the bottom camera's grid at the input resolution.
#[derive(Debug)]
pub struct Estimate {
    /// The answer for the requested mode (metres, NaN where unknown).
    pub depth_m: Plane<f32>,
    pub network_depth_m: Option<Plane<f32>>,
    pub sgm_depth_m: Option<Plane<f32>>,
    /// SGM's weak matches, NaN elsewhere (`SgmOutput::weak_depth_m`: fusion's weak anchors).
    pub sgm_weak_depth_m: Option<Plane<f32>>,
    /// SGM's confidence.
    pub confidence: Option<Plane<f32>>,
    /// Fused mode: the confidence of `depth_m` (see `panocore::fusion::anchored`); zeros when
    /// not anchored.
    pub fused_confidence: Option<Plane<f32>>,
    /// Fused mode: whether SGM anchored the answer (false: the network at its training scale).
    pub anchored: bool,
    /// Fused and median modes: the global median alignment.
    pub scale: Option<Scale>,
    /// Fraction of the pixels SGM marked valid (0 when SGM did not run).
    pub sgm_valid_fraction: f32,
    /// SGM's valid fraction against its recent usual level ([`CoverageWatch`]); default when SGM
    /// did not run.
    pub coverage: CoverageCheck,
    pub timings: StageTimings,
}

pub struct PipelineConfig {
    pub sgm: SgmParams,
    pub sgm_threads: usize,
    pub fusion: FusionParams,
    /// Dynamic batching of the network: most requests per network call (1 = off, each request
    /// runs its own call as before).
    pub batch_max: usize,
    /// Longest wait for a batch to fill, from its first request.
    pub batch_wait: Duration,
    /// Bytes of SGM workspace kept between calls ([`crate::matchers`]).
    pub sgm_workspace_budget: usize,
}

/// The default `sgm_workspace_budget` (the service's `--sgm-workspace-budget`): room for one
/// 1024×512 matcher of a 0.26 m rig at 0.5 m (237 MiB) beside two at 512×256 (46 MiB each). A stream
/// whose workspace does not fit allocates it afresh on every request, and at 1024×512 first
/// touching those pages costs more than the matching itself.
pub const DEFAULT_SGM_WORKSPACE_BUDGET: usize = 384 << 20;

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            sgm: SgmParams::default(),
            sgm_threads: 1,
            fusion: FusionParams::default(),
            batch_max: 1,
            batch_wait: Duration::from_millis(2),
            sgm_workspace_budget: DEFAULT_SGM_WORKSPACE_BUDGET,
        }
    }
}

/// Counter of fused estimates SGM could not anchor (answered with the network's own scale).
pub const UNANCHORED_METRIC: &str = "panodepth_fusion_unanchored_total";

type NetworkBatcher = Batcher<Vec<f32>, Plane<f32>>;

pub struct Pipeline {
    engine: Arc<Engine>,
    /// `Some` when `batch_max > 1`: one batch worker per session.
    batcher: Option<NetworkBatcher>,
    sgm_params: SgmParams,
    fusion: FusionParams,
    sgm_pool: rayon::ThreadPool,
    /// Matchers with their workspaces, reused across calls within a byte budget.
    matchers: MatcherPool,
    coverage: CoverageWatch,
    /// The last rectification made (a turned top camera or a tilted baseline), see
    /// [`Pipeline::rectification`].
    last_rectifier: Mutex<Option<Arc<Rectification>>>,
}

/// Largest rectification kept between requests: a 2048×1024 turned camera's (its sampling map, 8
/// bytes per pixel, and the bottom image's make-up weights, 2), or a 1024×512 tilted baseline's
/// (two maps, 8 + 8, the map back, 4, and two images' weights, 2 + 2).
pub const RECTIFIER_CACHE_BYTES: usize = 24 << 20;

impl Pipeline {
    pub fn new(engine: Engine, config: PipelineConfig) -> Result<Self, Error> {
        let sgm_pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.sgm_threads.max(1))
            .thread_name(|i| format!("sgm-{i}"))
            .build()
            .map_err(Error::SgmPool)?;
        if config.batch_max == 0 {
            return Err(Error::BatchSize);
        }
        let engine = Arc::new(engine);
        let batcher = if config.batch_max > 1 {
            let runner = engine.clone();
            let batch = BatchConfig::new(config.batch_max, config.batch_wait, engine.sessions());
            Some(Batcher::start(batch, move |frames: Vec<Vec<f32>>| runner.infer_frames(&frames))?)
        } else {
            None
        };
        Ok(Self { engine, batcher, sgm_params: config.sgm, fusion: config.fusion, sgm_pool, matchers: MatcherPool::new(config.sgm_workspace_budget), coverage: CoverageWatch::default(), last_rectifier: Mutex::new(None) })
    }

    /// Bytes of SGM workspace kept between calls (within the budget).
    pub fn idle_sgm_workspace_bytes(&self) -> usize {
        self.matchers.idle_bytes()
    }

    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    pub fn fusion_params(&self) -> &FusionParams {
        &self.fusion
    }

    /// Most requests per network call (1 = no batching).
    pub fn batch_max(&self) -> usize {
        self.batcher.as_ref().map_or(1, |b| b.config().max)
    }

    /// Estimates depth for one pair (top = `Up`, bottom = `Left_Down`; [`StereoPair`] checked their
    /// sizes, [`Rig`] the rig).
    ///
    /// # Errors
    /// An SGM search range that does not fit the image, a network failure, or (median mode) too
    /// few confident SGM pixels to anchor the scale. Fused mode answers that case with the network at its
    /// training scale and `anchored = false`.
    pub fn estimate(&self, pair: StereoPair<&RgbImage>, rig: &Rig, mode: Mode) -> Result<Estimate, Error> {
        self.estimate_cancellable(pair, rig, mode, &Cancel::never())
    }

    /// As [`Pipeline::estimate`] for a caller that may leave: once `cancel` fires, its frame no
    /// longer takes a seat in a network batch (the error is then [`Error::Cancelled`]).
    ///
    /// # Errors
    /// As [`Pipeline::estimate`], and `cancel` firing before the network ran.
    pub fn estimate_cancellable(&self, pair: StereoPair<&RgbImage>, rig: &Rig, mode: Mode, cancel: &Cancel) -> Result<Estimate, Error> {
        let t_all = Instant::now();
        let size = pair.size();
        let (top, bottom) = pair.into_parts();
        let need_net = mode != Mode::Sgm;
        let need_sgm = mode != Mode::Network;

        let mut timings = StageTimings::default();
        // SGM as a job on its own pool while this thread drives ONNX Runtime. `in_place_scope`
        // keeps this thread out of the pool and hands the job to a pool worker that is already
        // running: no thread is created per request (a scoped OS thread cost a clone, a stack
        // mapping and a wake-up on every call).
        // The bottom image's grey levels are SGM's reference and fusion's edge guide: made once,
        // on the SGM job.
        let mut sgm = None;
        let net = self.sgm_pool.in_place_scope(|scope| {
            if need_sgm {
                scope.spawn(|_| {
                    let guide = sgm::luma(bottom);
                    sgm = Some(self.run_sgm(top, &guide, size, rig).map(|(out, top, ms)| (out, ms, guide, top)));
                });
            }
            need_net.then(|| self.run_network(bottom, size, cancel))
        });
        let (net, network_depth_m) = match net.transpose()? {
            Some((inv, depth, ms)) => (Some((inv, ms)), Some(depth)),
            None => (None, None),
        };
        let (sgm, guide, top_grey) = match sgm.transpose()? {
            Some((out, rectify_ms, guide, top)) => {
                timings.rectify_ms = rectify_ms;
                timings.sgm_ms = rectify_ms + out.timings.total_ms;
                (Some(out), Some(guide), Some(top))
            }
            None => (None, None, None),
        };
        if let Some((_, ms)) = &net {
            timings.network_ms = *ms;
        }

        let t_fuse = Instant::now();
        // The per-pixel passes from here on run on the SGM pool, idle by now.
        let sgm_valid_fraction = sgm.as_ref().map_or(0.0, |s| {
            self.sgm_pool.install(|| s.valid.data().par_iter().filter(|v| **v).count()) as f32 / size.pixels() as f32
        });
        let coverage = if sgm.is_some() { self.coverage.observe(sgm_valid_fraction) } else { CoverageCheck::default() };
        let plane = |data: Vec<f32>| Plane::from_vec(size.width(), size.height(), data);
        let (mut fused_confidence, mut anchored) = (None, false);
        let (depth_m, scale) = match mode {
            Mode::Network => (network_depth_m.clone().expect("network ran"), None),
            Mode::Sgm => (sgm.as_ref().expect("SGM ran").depth_m.clone(), None),
            Mode::Median => {
                let (inv, _) = net.as_ref().expect("network ran");
                let s = sgm.as_ref().expect("SGM ran");
                let scale = self.sgm_pool.install(|| fusion::median_scale(inv.data(), s.depth_m.data(), s.confidence.data(), &self.fusion))?;
                (plane(self.sgm_pool.install(|| fusion::fused_depth(inv.data(), scale.scale))), Some(scale))
            }
            Mode::Fused => {
                let (inv, _) = net.as_ref().expect("network ran");
                let s = sgm.as_ref().expect("SGM ran");
                let guide = guide.as_ref().expect("SGM ran");
                let fused = self.sgm_pool.install(|| {
                    let maps = fusion::SgmMaps { top: top_grey.as_ref().map(|g| g.top_view(rig)), ..s.maps() };
                    fusion::anchored_fusion(size, inv.data(), &maps, guide.data(), &self.fusion)
                });
                match fused {
                    Ok(f) => {
                        anchored = true;
                        fused_confidence = Some(plane(f.confidence));
                        (plane(f.depth_m), Some(f.scale))
                    }
                    // SGM found too little to anchor anything (a blank wall, a dark room, a wrong
                    // baseline): the network at its training rig's scale, said so in the answer.
                    Err(panocore::Error::NoMetricAnchor { .. }) => {
                        metrics::counter!(UNANCHORED_METRIC).increment(1);
                        fused_confidence = Some(plane(vec![0.0; size.pixels()]));
                        (network_depth_m.clone().expect("network ran"), None)
                    }
                    Err(e) => return Err(e.into()),
                }
            }
        };
        timings.fusion_ms = t_fuse.elapsed().as_secs_f64() * 1e3;
        timings.total_ms = t_all.elapsed().as_secs_f64() * 1e3;
        let (sgm_depth_m, sgm_weak_depth_m, confidence) = match sgm {
            Some(s) => (Some(s.depth_m), Some(s.weak_depth_m), Some(s.confidence)),
            None => (None, None, None),
        };
        Ok(Estimate { depth_m, network_depth_m, sgm_depth_m, sgm_weak_depth_m, confidence, fused_confidence, anchored, scale, sgm_valid_fraction, coverage, timings })
    }

    /// Network inverse depth resized to the input size, the network's depth, and their wall time.
    fn run_network(&self, bottom: &RgbImage, size: Equirect, cancel: &Cancel) -> Result<(Plane<f32>, Plane<f32>, f64), Error> {
        let t = Instant::now();
        let c = self.engine.contract();
        let inv = match &self.batcher {
            Some(batcher) => {
                // Resized and packed here, on the caller's thread; the batch worker only stacks.
                let frame = preprocess::input_frame(bottom, c.native_width, c.native_height);
                batcher.submit(frame, cancel)?
            }
            None => {
                metrics::histogram!(BATCH_SIZE_METRIC).record(1.0);
                let output = self.engine.infer(&[bottom])?.pop();
                output.ok_or_else(|| inference::Error::Output("the network returned no output".into()))?
            }
        };
        let resized = preprocess::resize_map(inv.data(), c.native_width, c.native_height, size.width(), size.height());
        // The network's own depth is the fused formula at scale 1 (one inversion rule for both),
        // made here, while SGM is still running, rather than after both.
        let depth = resized.iter().map(|&q| fusion::depth_from_inverse(q, 1.0)).collect();
        let (inv, depth) = (Plane::from_vec(size.width(), size.height(), resized), Plane::from_vec(size.width(), size.height(), depth));
        Ok((inv, depth, t.elapsed().as_secs_f64() * 1e3))
    }

    /// The rectification for `size` and `rig`: the last one with sampling maps is kept (a rig
    /// sends the same rotation and baseline with every frame, so its maps are computed once), up
    /// to [`RECTIFIER_CACHE_BYTES`].
    fn rectification(&self, size: Equirect, rig: &Rig) -> Arc<Rectification> {
        let mut last = self.last_rectifier.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(r) = last.as_ref().filter(|r| r.is_for(size, rig)) {
            return r.clone();
        }
        let made = Arc::new(Rectification::new(size, rig));
        // Only a sampling map is worth keeping: an aligned or yaw-only rig's rectifier costs
        // nothing to make, and must not push out another rig's map.
        if (1..=RECTIFIER_CACHE_BYTES).contains(&made.bytes()) {
            *last = Some(made.clone());
        }
        made
    }

    /// SGM on the pair, the top image first rectified into the bottom camera's orientation (a
    /// turned top camera; nothing is resampled for an aligned rig) and, for a tilted baseline,
    /// both into the baseline's frame and SGM's maps read back; with the top image's grey levels
    /// for fusion's photometric check and the rectification's wall time. Runs on the SGM pool.
    fn run_sgm(&self, top: &RgbImage, bottom: &Plane<u8>, size: Equirect, rig: &Rig) -> Result<(SgmOutput, MatchedGrey, f64), Error> {
        let mut params = self.sgm_params.clone();
        params.num_disparities = SgmParams::disparities_for_min_depth(size, rig.baseline_m(), rig.min_depth_m());
        let top = sgm::luma(top);
        let t = Instant::now();
        let rectification = self.rectification(size, rig);
        let mut grey = MatchedGrey::new(&rectification, top, bottom);
        let rectify_ms = if grey.bottom.is_some() { t.elapsed().as_secs_f64() * 1e3 } else { 0.0 };
        // Reuse a matcher (and its buffers) made for the same parameters; the search range only
        // changes with the image size or rig, so a steady stream of frames always finds one.
        let mut matcher = self.matchers.take(&params);
        let result = StereoPair::new(&grey.top, grey.bottom.as_ref().unwrap_or(bottom)).and_then(|pair| matcher.compute_rectified(&self.sgm_pool, pair, rig, &rectification));
        self.matchers.give_back(matcher);
        // Fusion reads the unfiltered bottom image (its guide): the filtered copy goes now.
        grey.bottom = None;
        Ok((result?, grey, rectify_ms))
    }
}

/// The grey images SGM matches for a rig, and the top image that fusion's photometric check
/// reads: made once per request by the pipeline, and by `bench fusion` to hand fusion the same.
pub struct MatchedGrey {
    /// The top image SGM matches: as it is for an aligned rig, else rectified into the bottom
    /// camera's orientation (and, for a tilted baseline, both images into the baseline's frame).
    pub top: Plane<u8>,
    /// The bottom image SGM matches where the rectification filtered it (`None`: as it is).
    pub bottom: Option<Plane<u8>>,
    /// For a tilted baseline, the top camera's own image: SGM matched another grid.
    own_top: Option<Plane<u8>>,
}

impl MatchedGrey {
    /// The pair `rectification` makes of the grey images `top` and `bottom`. An aligned rig's
    /// images are matched as they are: the bottom one, also fusion's guide, is only copied when
    /// it is to be filtered.
    pub fn new(rectification: &Rectification, top: Plane<u8>, bottom: &Plane<u8>) -> Self {
        let own_top = rectification.is_tilted().then(|| top.clone());
        if rectification.is_identity() {
            return Self { top, bottom: None, own_top };
        }
        let (top, bottom) = rectification.grey_pair(top, bottom.clone());
        Self { top, bottom: Some(bottom), own_top }
    }

    /// The top camera's image as fusion's photometric check reads it: the image SGM matched, in
    /// the bottom camera's grid, or for a tilted baseline the camera's own through `rig`.
    pub fn top_view(&self, rig: &Rig) -> fusion::TopView<'_> {
        match &self.own_top {
            Some(own) => fusion::TopView::own(own.data(), rig),
            None => fusion::TopView::InBottomGrid(self.top.data()),
        }
    }
}
