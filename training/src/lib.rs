//! panodepth-train: PADENet defined once in burn (flex CPU backend), its training regimens and
//! its ONNX exporter. The service never links this crate; it loads the exported `.onnx` through
//! ONNX Runtime.
//!
//! - [`model`]: the network (`PadeNetConfig` → `PadeNet`, forward, weights I/O, cost).
//! - [`data`]: samples from a 3D60-layout data set, augmentation, the background batch loader.
//! - [`loss`]: the paper's supervised and unsupervised (exact vertical-stereo warp) losses.
//! - [`fit`]: the training loop (regimens, validation, checkpoints that resume, logs).
//! - [`export`]: the hand-written ONNX exporter and the metadata contract.

pub mod data;
pub mod export;
pub mod fit;
pub mod loss;
pub mod model;
