//! Network inference through ONNX Runtime (crate `ort`, loaded at run time).
//!
//! * [`runtime`] finds and loads the ONNX Runtime library (fetched by `scripts/fetch-onnxruntime.sh`).
//! * [`contract`] reads and checks the model's metadata contract (what the exporter promises).
//! * [`engine`] holds a pool of sessions on the chosen execution provider and runs batches.
//! * [`batcher`] collects concurrent requests into one network call (dynamic batching).
//! * [`preprocess`] turns RGB8 panoramas into the model's input tensor and its output back into maps.
//! * [`Error`] says what went wrong in any of them.

pub mod batcher;
pub mod contract;
pub mod engine;
mod error;
pub mod preprocess;
pub mod runtime;

pub use batcher::{BatchConfig, BatchError, Batcher};
pub use contract::ModelContract;
pub use engine::{Device, Engine, EngineConfig, ExecutionProvider};
pub use error::Error;
