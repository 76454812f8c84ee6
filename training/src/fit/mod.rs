//! The training loop behind `panodepth-train fit`: the paper's three regimens, Adam, a
//! validation pass each epoch, the best checkpoint kept, logs, and resumable checkpoints.
//!
//! - `supervised`: [`loss::supervised`] throughout.
//! - `unsupervised`: [`loss::unsupervised`] throughout (needs no ground truth).
//! - `fused`: unsupervised until the loss is steady ([`steady::SteadyRule`]), then supervised.
//!
//! A run folder holds everything needed to go on after an interruption (see [`checkpoint`]):
//! starting `fit` again with the same `--out` resumes at the batch after the last checkpoint,
//! with the same data order and augmentation as an uninterrupted run.

pub mod checkpoint;
pub mod steady;
mod validate;

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use burn::config::Config;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use crate::data::{self, Augment, Batch, Loader};
use crate::loss::{self, LossConfig};
use crate::model::{PadeNet, PadeNetConfig};
use checkpoint::{RunFiles, RunState};
use steady::SteadyRule;
pub use validate::ValidationMetrics;

/// Which losses a run optimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Regimen {
    /// Smooth-L1 on ground-truth inverse depth.
    Supervised,
    /// Photometric reconstruction of the bottom view from the top one + smoothness.
    Unsupervised,
    /// Unsupervised until the loss is steady, then supervised (the paper's best).
    Fused,
}

/// The loss a step uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// [`loss::supervised`].
    Supervised,
    /// [`loss::unsupervised`].
    Unsupervised,
}

impl Phase {
    fn name(self) -> &'static str {
        match self {
            Phase::Supervised => "supervised",
            Phase::Unsupervised => "unsupervised",
        }
    }
}

/// Where training runs. Only the CPU backend compiles offline here; a GPU backend would be a
/// cargo feature of this crate (burn's `cuda`), built on a machine that has the toolchain.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// burn's flex backend (pure Rust, rayon over all cores).
    Flex,
    /// burn's CUDA backend (only with the `cuda` feature of this crate).
    Cuda,
}

/// Everything that defines a run (saved as `run.json`; a resumed run must match it, except for
/// `epochs`, which a resume may raise to extend the run).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitConfig {
    /// Training data folder (3D60 layout with `split.txt`).
    pub data: PathBuf,
    /// Validation data folder; `None` holds out the last `val_fraction` of `data`.
    pub val: Option<PathBuf>,
    /// Held-out fraction when `val` is `None`.
    pub val_fraction: f64,
    /// Regimen.
    pub regimen: Regimen,
    /// Epochs.
    pub epochs: usize,
    /// Batch size (the paper: 2).
    pub batch_size: usize,
    /// Adam learning rate (the paper: 1e-4).
    pub learning_rate: f64,
    /// Training width (height = width / 2); the stored images are downscaled by an integer.
    pub width: usize,
    /// Seed of initialisation, data order and augmentation.
    pub seed: u64,
    /// Stop each epoch after this many batches (smoke runs); `None` = the whole split.
    pub max_batches_per_epoch: Option<usize>,
    /// Validate on at most this many samples; `None` = all.
    pub max_val_samples: Option<usize>,
    /// Save a resumable checkpoint every this many steps (and at each epoch end).
    pub checkpoint_every: usize,
    /// When the fused regimen switches.
    pub steady: SteadyRule,
    /// Augmentation of training samples.
    pub augment: AugmentConfig,
    /// Network shape.
    pub model: PadeNetConfig,
    /// Backend.
    pub backend: Backend,
    /// Weights to start from instead of a random initialisation: a burnpack saved by a run or
    /// `init`, or an `.onnx` file written by `export` (read back by [`crate::export::import`]),
    /// e.g. the shipped model. Its configuration must be `model`. `None`: random, from `seed`.
    #[serde(default)]
    pub init_weights: Option<PathBuf>,
}

/// Serializable form of [`Augment`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AugmentConfig {
    /// See [`Augment::roll`].
    pub roll: bool,
    /// See [`Augment::flip`].
    pub flip: bool,
    /// See [`Augment::jitter`].
    pub jitter: f32,
}

impl From<AugmentConfig> for Augment {
    fn from(a: AugmentConfig) -> Self {
        Augment { roll: a.roll, flip: a.flip, jitter: a.jitter }
    }
}

/// What a finished run reports.
#[derive(Clone, Debug)]
pub struct FitSummary {
    /// Steps taken in total (over all sessions of a resumed run).
    pub steps: usize,
    /// Step at which `fused` switched to supervised.
    pub switched_at_step: Option<usize>,
    /// Best epoch and its validation metrics.
    pub best: Option<(usize, ValidationMetrics)>,
    /// Training wall time in seconds (over all sessions).
    pub seconds: f64,
    /// The best weights (`best.bpk`, with `best.bpk.config.json` for `export`).
    pub best_weights: PathBuf,
}

fn device(backend: Backend) -> anyhow::Result<Device> {
    match backend {
        Backend::Flex => Ok(Device::flex()),
        Backend::Cuda => bail!(
            "--backend cuda: this build has only the CPU (flex) backend; burn's CUDA backend \
             needs the CUDA toolchain at build time (build panodepth-train with a `cuda` feature \
             enabling burn/cuda on a GPU machine)"
        ),
    }
}

fn tensor4(v: Vec<f32>, dims: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(v, dims), device)
}


/// The network a fresh run starts from: `cfg.init_weights` when given, else a random
/// initialisation from `cfg.seed`.
pub(crate) fn initial_model(cfg: &FitConfig, device: &Device) -> anyhow::Result<PadeNet> {
    let Some(path) = &cfg.init_weights else {
        return Ok(cfg.model.init(device, cfg.seed)?);
    };
    if path.extension().is_some_and(|e| e == "onnx") {
        let (config, net) = crate::export::import::read_onnx(path, device)?;
        if config != cfg.model {
            bail!("{} holds a network of another configuration ({config}); pick the matching --variant/--config", path.display());
        }
        return Ok(net);
    }
    Ok(cfg.model.init(device, cfg.seed)?.load_weights(path)?)
}

/// Trains according to `cfg` into the run folder `out`, resuming if `out` holds a checkpoint of
/// the same configuration.
///
/// # Errors
/// Unreadable data, a run folder of a different configuration, I/O errors of checkpoints/logs.
pub fn fit(cfg: &FitConfig, out: &Path, progress: bool) -> anyhow::Result<FitSummary> {
    run(cfg, out, progress, None)
}

/// Like [`fit`], but stops dead right after step `stop_after_step` without a final checkpoint,
/// as a killed process would (for testing resumption).
///
/// # Errors
/// As [`fit`].
pub fn fit_until(cfg: &FitConfig, out: &Path, stop_after_step: usize) -> anyhow::Result<FitSummary> {
    run(cfg, out, false, Some(stop_after_step))
}

fn run(cfg: &FitConfig, out: &Path, progress: bool, stop_after_step: Option<usize>) -> anyhow::Result<FitSummary> {
    if cfg.batch_size == 0 || cfg.epochs == 0 || cfg.width == 0 || cfg.width % 32 != 0 {
        bail!("--batch-size and --epochs must be ≥ 1 and --width a non-zero multiple of 32");
    }
    cfg.model.validate()?;
    let inner = device(cfg.backend)?;
    let train_device = inner.clone().autodiff();
    let files = RunFiles::new(out);
    let (train_set, val_set) = open_splits(cfg)?;
    if train_set.is_empty() || val_set.is_empty() {
        bail!("{}: need at least one training and one validation sample", cfg.data.display());
    }
    let baseline_m = train_set.baseline_m() as f32;
    let loss_cfg = LossConfig::new(baseline_m);

    // Start fresh or resume.
    let (mut model, mut optim, mut state) = match files.load_state()? {
        Some(state) => {
            // Only the epoch count may change on a resume: more epochs extend a finished or
            // interrupted run; anything else would silently mix two configurations.
            let saved = files.load_config()?;
            if (FitConfig { epochs: cfg.epochs, ..saved.clone() }) != *cfg {
                bail!(
                    "{} holds a run with a different configuration (see {}); use another --out or --restart",
                    out.display(),
                    files.run_json().display()
                );
            }
            if saved.epochs != cfg.epochs {
                files.save_config(cfg)?;
            }
            let model = cfg.model.init(&train_device, cfg.seed)?.load_weights(&files.last_weights())?;
            let optim = AdamConfig::new().init().load(files.last_optim()).map_err(|e| {
                anyhow::anyhow!("{}: {e}", files.last_optim().display())
            })?;
            eprintln!(
                "resuming {} at epoch {} batch {} (step {})",
                out.display(),
                state.epoch + 1,
                state.batch_in_epoch,
                state.global_step
            );
            (model, optim, state)
        }
        None => {
            std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
            files.save_config(cfg)?;
            let model = initial_model(cfg, &train_device)?;
            let phase = match cfg.regimen {
                Regimen::Supervised => Phase::Supervised,
                Regimen::Unsupervised | Regimen::Fused => Phase::Unsupervised,
            };
            files.start_logs()?;
            (model, AdamConfig::new().init(), RunState::new(phase))
        }
    };

    let batches_per_epoch = train_set.len().div_ceil(cfg.batch_size);
    let batches_per_epoch = cfg.max_batches_per_epoch.map_or(batches_per_epoch, |m| m.min(batches_per_epoch));
    let total_steps = batches_per_epoch * cfg.epochs;
    let bar = progress_bar(progress, total_steps as u64, state.global_step as u64);
    let session_start = Instant::now();
    let elapsed_before = state.elapsed_s;

    while state.epoch < cfg.epochs {
        let epoch = state.epoch;
        let order = data::epoch_order(train_set.len(), cfg.seed, epoch, true);
        let order: Vec<usize> = order.into_iter().take(batches_per_epoch * cfg.batch_size).collect();
        let loader = Loader::spawn(
            train_set.clone(),
            order,
            cfg.batch_size,
            state.batch_in_epoch,
            cfg.width,
            cfg.augment.into(),
            cfg.seed,
            epoch,
        );
        for batch in loader {
            let batch = batch?;
            let step_start = Instant::now();
            let (next, value) = step(model, &mut optim, &batch, state.phase, &loss_cfg, cfg.learning_rate, &train_device);
            model = next;
            if !value.is_finite() {
                bail!("loss became {value} at step {} ({} phase)", state.global_step, state.phase.name());
            }
            state.record_step(value);
            files.append_step(state.global_step, epoch, state.phase.name(), value)?;
            if cfg.regimen == Regimen::Fused
                && state.phase == Phase::Unsupervised
                && cfg.steady.should_switch(&state.recent_losses, state.global_step, total_steps)
            {
                state.phase = Phase::Supervised;
                state.switched_at_step = Some(state.global_step);
                bar.println(format!("step {}: unsupervised loss steady, switching to supervised", state.global_step));
            }
            let imgs_per_s = batch.len as f64 / step_start.elapsed().as_secs_f64();
            bar.set_message(format!("{} loss {value:.4} · {imgs_per_s:.1} img/s", state.phase.name()));
            bar.inc(1);
            if state.global_step % cfg.checkpoint_every.max(1) == 0 {
                state.elapsed_s = elapsed_before + session_start.elapsed().as_secs_f64();
                files.save_checkpoint(&model, &optim, &state)?;
            }
            if stop_after_step == Some(state.global_step) {
                return Ok(summary(state, &files));
            }
        }
        // Epoch end: validate, keep the best, checkpoint at the start of the next epoch.
        let metrics = validate::run(&model.valid(), &val_set, cfg, &inner)?;
        let improved = state.best.as_ref().is_none_or(|b| metrics.selection_score() < b.score);
        if improved {
            model.save_weights(&files.best_weights())?;
            cfg.model.save(files.best_config()).with_context(|| format!("writing {}", files.best_config().display()))?;
            state.best = Some(checkpoint::Best { epoch, score: metrics.selection_score(), metrics: metrics.clone() });
        }
        let train_loss = state.epoch_loss_mean();
        state.elapsed_s = elapsed_before + session_start.elapsed().as_secs_f64();
        files.append_epoch(epoch, state.phase.name(), train_loss, &metrics, state.elapsed_s, improved)?;
        bar.println(format!(
            "epoch {}/{}: train loss {train_loss:.4} · val abs_rel {:.3} (median-scaled {:.3}) · δ1 {:.1}% ({:.1}%){}",
            epoch + 1,
            cfg.epochs,
            metrics.raw.abs_rel,
            metrics.median_scaled.abs_rel,
            100.0 * metrics.raw.delta1,
            100.0 * metrics.median_scaled.delta1,
            if improved { " · best" } else { "" }
        ));
        state.next_epoch();
        files.save_checkpoint(&model, &optim, &state)?;
    }
    bar.finish_and_clear();
    Ok(summary(state, &files))
}

fn summary(state: RunState, files: &RunFiles) -> FitSummary {
    FitSummary {
        steps: state.global_step,
        switched_at_step: state.switched_at_step,
        best: state.best.map(|b| (b.epoch, b.metrics)),
        seconds: state.elapsed_s,
        best_weights: files.best_weights(),
    }
}

/// One optimisation step; returns the updated model and the loss value.
fn step(
    model: PadeNet,
    optim: &mut burn::optim::ModuleOptimizer,
    batch: &Batch,
    phase: Phase,
    loss_cfg: &LossConfig,
    lr: f64,
    device: &Device,
) -> (PadeNet, f32) {
    let [w, h] = batch.size;
    let n = batch.len;
    let bottom = tensor4(batch.bottom.clone(), [n, 3, h, w], device);
    let out = model.forward(bottom.clone());
    let loss = match phase {
        Phase::Supervised => {
            let gt = tensor4(batch.inv_depth.clone(), [n, 1, h, w], device);
            let valid = tensor4(batch.valid.clone(), [n, 1, h, w], device);
            loss::supervised(&out, gt, valid, loss_cfg)
        }
        Phase::Unsupervised => {
            let top = tensor4(batch.top.clone(), [n, 3, h, w], device);
            loss::unsupervised(&out, top, bottom, loss_cfg)
        }
    };
    let value: f32 = loss.clone().into_scalar();
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    (optim.step(lr, model, grads), value)
}

fn open_splits(cfg: &FitConfig) -> anyhow::Result<(panocore::dataset::Dataset, panocore::dataset::Dataset)> {
    let train = data::open(&cfg.data)?;
    match &cfg.val {
        Some(dir) => Ok((train, data::open(dir)?)),
        None => {
            if !(0.0..1.0).contains(&cfg.val_fraction) {
                bail!("--val-fraction must be in [0, 1)");
            }
            let held = ((train.len() as f64 * cfg.val_fraction).ceil() as usize).max(1).min(train.len().saturating_sub(1));
            let (t, v) = train.split_at(train.len() - held);
            Ok((t, v))
        }
    }
}

fn progress_bar(enabled: bool, total: u64, position: u64) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total).with_position(position);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} steps · {msg} · ETA {eta}")
            .expect("valid template"),
    );
    bar
}

/// Appends one line to a log file, creating it with `header` first.
pub(crate) fn append_line(path: &Path, header: &str, line: &str) -> anyhow::Result<()> {
    let new = !path.exists();
    let mut f = OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    if new {
        writeln!(f, "{header}")?;
    }
    writeln!(f, "{line}").with_context(|| format!("writing {}", path.display()))
}
