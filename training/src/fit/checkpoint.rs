//! The run folder of `fit`: configuration, resumable checkpoint, best weights and logs.
//!
//! ```text
//! RUN/run.json                  the FitConfig (a resumed run must match it)
//! RUN/checkpoint/weights.bpk    last weights        ┐ written as checkpoint.new/, then swapped
//! RUN/checkpoint/optim.bpk      Adam state          │ in by renames, so an interruption never
//! RUN/checkpoint/state.json     position and stats  ┘ leaves a half-written checkpoint
//! RUN/best.bpk (+ .config.json) best weights by validation score, for `export`
//! RUN/epochs.csv                one line per epoch: losses, validation metrics, time
//! RUN/steps.csv                 one line per step: phase and loss
//! ```

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::validate::ValidationMetrics;
use super::{FitConfig, Phase, append_line};
use crate::model::PadeNet;

/// How many recent step losses the state keeps (for the fused regimen's plateau test).
const RECENT_LOSSES: usize = 4096;

/// Best epoch so far.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Best {
    /// 0-based epoch.
    pub epoch: usize,
    /// [`ValidationMetrics::selection_score`] (lower is better).
    pub score: f64,
    /// Its metrics.
    pub metrics: ValidationMetrics,
}

/// Where a run stands; saved with every checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    /// Current 0-based epoch.
    pub epoch: usize,
    /// Batches of the current epoch already taken.
    pub batch_in_epoch: usize,
    /// Steps taken in total.
    pub global_step: usize,
    /// The loss in use.
    pub phase: Phase,
    /// Step at which the fused regimen switched.
    pub switched_at_step: Option<usize>,
    /// Latest step losses, oldest first.
    pub recent_losses: Vec<f64>,
    /// Sum and count of this epoch's step losses.
    pub epoch_loss: (f64, usize),
    /// Best validation so far.
    pub best: Option<Best>,
    /// Training wall time so far (all sessions), seconds.
    pub elapsed_s: f64,
}

impl RunState {
    /// The state before the first step.
    pub fn new(phase: Phase) -> Self {
        Self {
            epoch: 0,
            batch_in_epoch: 0,
            global_step: 0,
            phase,
            switched_at_step: None,
            recent_losses: Vec::new(),
            epoch_loss: (0.0, 0),
            best: None,
            elapsed_s: 0.0,
        }
    }

    /// Counts a finished step with its loss.
    pub fn record_step(&mut self, loss: f32) {
        self.global_step += 1;
        self.batch_in_epoch += 1;
        self.recent_losses.push(f64::from(loss));
        if self.recent_losses.len() > RECENT_LOSSES {
            self.recent_losses.drain(..self.recent_losses.len() - RECENT_LOSSES);
        }
        self.epoch_loss.0 += f64::from(loss);
        self.epoch_loss.1 += 1;
    }

    /// Mean step loss of the current epoch (NaN before its first step).
    pub fn epoch_loss_mean(&self) -> f64 {
        self.epoch_loss.0 / self.epoch_loss.1 as f64
    }

    /// Moves to the start of the next epoch.
    pub fn next_epoch(&mut self) {
        self.epoch += 1;
        self.batch_in_epoch = 0;
        self.epoch_loss = (0.0, 0);
    }
}

/// Paths of a run folder.
pub struct RunFiles {
    dir: PathBuf,
}

impl RunFiles {
    /// The run folder `dir` (need not exist yet).
    pub fn new(dir: &Path) -> Self {
        Self { dir: dir.to_owned() }
    }

    /// `run.json`.
    pub fn run_json(&self) -> PathBuf {
        self.dir.join("run.json")
    }
    fn checkpoint_dir(&self) -> PathBuf {
        self.dir.join("checkpoint")
    }
    fn checkpoint_new(&self) -> PathBuf {
        self.dir.join("checkpoint.new")
    }
    fn checkpoint_old(&self) -> PathBuf {
        self.dir.join("checkpoint.old")
    }
    /// Last checkpoint's weights.
    pub fn last_weights(&self) -> PathBuf {
        self.checkpoint_dir().join("weights.bpk")
    }
    /// Last checkpoint's optimizer state.
    pub fn last_optim(&self) -> PathBuf {
        self.checkpoint_dir().join("optim.bpk")
    }
    /// Best weights.
    pub fn best_weights(&self) -> PathBuf {
        self.dir.join("best.bpk")
    }
    /// The network configuration beside the best weights (what `export` reads).
    pub fn best_config(&self) -> PathBuf {
        self.dir.join("best.bpk.config.json")
    }
    fn epochs_csv(&self) -> PathBuf {
        self.dir.join("epochs.csv")
    }
    fn steps_csv(&self) -> PathBuf {
        self.dir.join("steps.csv")
    }

    /// Writes `run.json`.
    pub fn save_config(&self, cfg: &FitConfig) -> anyhow::Result<()> {
        let json = serde_json::to_string_pretty(cfg)?;
        std::fs::write(self.run_json(), json).with_context(|| format!("writing {}", self.run_json().display()))
    }

    /// Reads `run.json`.
    pub fn load_config(&self) -> anyhow::Result<FitConfig> {
        let text = std::fs::read_to_string(self.run_json()).with_context(|| format!("reading {}", self.run_json().display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", self.run_json().display()))
    }

    /// The last checkpoint's state, `None` for a fresh run folder. Completes a checkpoint swap
    /// that an interruption left half done, and cuts the logs back to the checkpoint.
    pub fn load_state(&self) -> anyhow::Result<Option<RunState>> {
        if !self.checkpoint_dir().exists() && self.checkpoint_old().exists() {
            std::fs::rename(self.checkpoint_old(), self.checkpoint_dir())?;
        }
        let path = self.checkpoint_dir().join("state.json");
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let state: RunState = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        self.truncate_logs(&state)?;
        Ok(Some(state))
    }

    /// Saves weights, optimizer and state as one checkpoint (see the module docs).
    pub fn save_checkpoint(&self, model: &PadeNet, optim: &burn::optim::ModuleOptimizer, state: &RunState) -> anyhow::Result<()> {
        let new = self.checkpoint_new();
        if new.exists() {
            std::fs::remove_dir_all(&new)?;
        }
        std::fs::create_dir_all(&new).with_context(|| format!("creating {}", new.display()))?;
        model.save_weights(&new.join("weights.bpk"))?;
        optim
            .save(new.join("optim.bpk"))
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", new.join("optim.bpk").display()))?;
        std::fs::write(new.join("state.json"), serde_json::to_string(state)?)?;
        let (cur, old) = (self.checkpoint_dir(), self.checkpoint_old());
        if old.exists() {
            std::fs::remove_dir_all(&old)?;
        }
        if cur.exists() {
            std::fs::rename(&cur, &old)?;
        }
        std::fs::rename(&new, &cur)?;
        if old.exists() {
            std::fs::remove_dir_all(&old)?;
        }
        Ok(())
    }

    /// Starts empty logs for a fresh run.
    pub fn start_logs(&self) -> anyhow::Result<()> {
        for p in [self.epochs_csv(), self.steps_csv()] {
            if p.exists() {
                std::fs::remove_file(&p)?;
            }
        }
        Ok(())
    }

    /// Drops log lines written after the checkpoint a run resumes from.
    fn truncate_logs(&self, state: &RunState) -> anyhow::Result<()> {
        let keep = |path: PathBuf, keep_line: &dyn Fn(usize) -> bool| -> anyhow::Result<()> {
            let Ok(text) = std::fs::read_to_string(&path) else { return Ok(()) };
            let mut lines = text.lines();
            let mut out = String::new();
            if let Some(h) = lines.next() {
                out.push_str(h);
                out.push('\n');
            }
            for l in lines {
                let first: Option<usize> = l.split(',').next().and_then(|v| v.parse().ok());
                if first.is_some_and(keep_line) {
                    out.push_str(l);
                    out.push('\n');
                }
            }
            Ok(std::fs::write(&path, out)?)
        };
        keep(self.steps_csv(), &|step| step <= state.global_step)?;
        keep(self.epochs_csv(), &|epoch| epoch <= state.epoch)?;
        Ok(())
    }

    /// Appends a step line.
    pub fn append_step(&self, step: usize, epoch: usize, phase: &str, loss: f32) -> anyhow::Result<()> {
        append_line(&self.steps_csv(), "step,epoch,phase,loss", &format!("{step},{},{phase},{loss}", epoch + 1))
    }

    /// Appends an epoch line (epochs are 1-based in the log).
    pub fn append_epoch(
        &self,
        epoch: usize,
        phase: &str,
        train_loss: f64,
        m: &ValidationMetrics,
        elapsed_s: f64,
        best: bool,
    ) -> anyhow::Result<()> {
        let header = "epoch,phase,train_loss,val_abs_rel,val_sq_rel,val_rmse,val_rmse_log,val_delta1,val_delta2,val_delta3,\
                      val_abs_rel_median,val_delta1_median,val_samples,elapsed_s,best";
        let r = &m.raw;
        let line = format!(
            "{},{phase},{train_loss:.6},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{},{elapsed_s:.1},{}",
            epoch + 1,
            r.abs_rel,
            r.sq_rel,
            r.rmse,
            r.rmse_log,
            r.delta1,
            r.delta2,
            r.delta3,
            m.median_scaled.abs_rel,
            m.median_scaled.delta1,
            m.samples,
            u8::from(best)
        );
        append_line(&self.epochs_csv(), header, &line)
    }
}
