//! The one error type of the core crate. Every variant names what to fix: the file, the line, the
//! size that was wrong.

use std::path::PathBuf;

use crate::geometry::GeometryError;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// A file exists but its contents are not what was expected (truncated EXR, bad PNG, …).
    #[error("{}: {message}", path.display())]
    Decode { path: PathBuf, message: String },
    /// A line of a text file (a split file) is malformed.
    #[error("{}:{line}: {message}", path.display())]
    Format { path: PathBuf, line: usize, message: String },
    /// Image sizes that do not fit together or are not equirectangular.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    /// Arguments that cannot be used, with what to change.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// Fusion found too few confident SGM pixels to fix the network's scale.
    #[error(
        "SGM has only {support} confident pixels ({:.2} % of the image, need {:.2} %): no metric anchor for fusion — \
         check the baseline and that top/bottom are not swapped, or use network mode",
        100.0 * *support as f64 / (*pixels).max(1) as f64,
        100.0 * *needed as f64 / (*pixels).max(1) as f64
    )]
    NoMetricAnchor { support: usize, needed: usize, pixels: usize },
}

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io { path: path.into(), source }
    }
    pub fn decode(path: impl Into<PathBuf>, message: impl std::fmt::Display) -> Self {
        Self::Decode { path: path.into(), message: message.to_string() }
    }
    pub fn invalid(message: impl std::fmt::Display) -> Self {
        Self::InvalidInput(message.to_string())
    }
}
