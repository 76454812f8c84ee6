//! panodepth-train: PADENet defined once in burn (flex CPU backend) and its ONNX exporter.
//! The service never links this crate; it loads the exported `.onnx` through ONNX Runtime.
//!
//! - [`model`]: the network (`PadeNetConfig` → `PadeNet`, forward, weights I/O, cost).
//! - [`export`]: the hand-written ONNX exporter and the metadata contract.

pub mod export;
pub mod model;
