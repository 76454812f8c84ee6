//! What can go wrong finding ONNX Runtime, loading a model or running the network.

use std::num::ParseFloatError;
use std::path::PathBuf;

use super::batcher::BatchError;

/// A failed load or network call. Every message says what to fix.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No usable ONNX Runtime library: where it looked and what to run.
    #[error("{0}")]
    Runtime(String),
    /// Settings that cannot work (zero sessions, threads or batch size).
    #[error("{0}")]
    Config(&'static str),
    /// A batch worker thread could not be started.
    #[error("spawning batch worker {index}: {message}")]
    Spawn { index: usize, message: String },
    /// The model file cannot be read.
    #[error("reading model {}", path.display())]
    ReadModel { path: PathBuf, source: std::io::Error },
    /// ONNX Runtime could not make a session of the model (not an ONNX file, CUDA refused).
    #[error("loading model {}", path.display())]
    LoadModel { path: PathBuf, source: Box<Error> },
    /// The model does not state the panodepth contract, or one this service cannot use.
    #[error("model {}", path.display())]
    ModelContract { path: PathBuf, source: Box<Error> },
    /// A call into ONNX Runtime failed: what was being done, and its message.
    #[error("{0}")]
    Ort(String),
    /// `--device cuda` and CUDA cannot be registered.
    #[error(
        "CUDA execution provider could not be registered: {0} (needs an NVIDIA GPU with its driver and the \
         onnxruntime-gpu build of ONNX Runtime with CUDA 13 and cuDNN 9 libraries; use --device cpu or auto)"
    )]
    Cuda(String),
    /// The model's metadata lacks a key or holds a value this service does not support.
    #[error("{0}")]
    Contract(String),
    /// A number in the model's metadata does not parse.
    #[error("model metadata `{key}` is not a number")]
    ContractNumber { key: String, source: ParseFloatError },
    /// An input frame of the wrong length for the model's native size.
    #[error("{0}")]
    Frame(String),
    /// The network's output is not what its contract says.
    #[error("{0}")]
    Output(String),
    /// The batched network call failed, or the batcher stopped.
    #[error(transparent)]
    Batch(#[from] BatchError),
}
