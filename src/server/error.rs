//! What can go wrong in a call, and the one place it becomes a gRPC status code.

use crate::cancel::Cancelled;
use crate::pipeline;

/// A failed call. Every message says what to fix.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The request cannot be served as sent (sizes, rig, encoding, limits).
    #[error("{0}")]
    InvalidArgument(String),
    /// `--max-in-flight` requests are already admitted.
    #[error("{0}")]
    ResourceExhausted(String),
    /// The model is still loading, or the server is draining.
    #[error("{0}")]
    Unavailable(String),
    /// The call's deadline passed before its work started.
    #[error("{0}")]
    DeadlineExceeded(String),
    /// A failure inside the server (network, a worker panic).
    #[error("{0}")]
    Internal(String),
}

impl ServiceError {
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::InvalidArgument(message.into())
    }

    /// The status code's name as Prometheus labels and logs show it.
    pub fn code(&self) -> tonic::Code {
        match self {
            Self::InvalidArgument(_) => tonic::Code::InvalidArgument,
            Self::ResourceExhausted(_) => tonic::Code::ResourceExhausted,
            Self::Unavailable(_) => tonic::Code::Unavailable,
            Self::DeadlineExceeded(_) => tonic::Code::DeadlineExceeded,
            Self::Internal(_) => tonic::Code::Internal,
        }
    }
}

/// Classifies a pipeline error: a pair the pipeline refuses (sizes, baseline, an SGM search that
/// does not fit, too little SGM support to anchor median mode) is the caller's to fix, a caller
/// that left is past its deadline, anything else is ours. The message is the error with its
/// causes.
impl From<pipeline::Error> for ServiceError {
    fn from(err: pipeline::Error) -> Self {
        let message = with_causes(&err);
        match err {
            pipeline::Error::Cancelled => Self::DeadlineExceeded(message),
            pipeline::Error::Core(
                panocore::Error::InvalidInput(_)
                | panocore::Error::NoMetricAnchor { .. }
                | panocore::Error::Geometry(_)
                | panocore::Error::Decode { .. },
            ) => Self::InvalidArgument(message),
            pipeline::Error::Core(panocore::Error::Io { .. } | panocore::Error::Format { .. })
            | pipeline::Error::Network(_)
            | pipeline::Error::SgmPool(_)
            | pipeline::Error::BatchSize => Self::Internal(message),
        }
    }
}

/// `err: cause: cause…`, as the command line prints an error.
fn with_causes(err: &dyn std::error::Error) -> String {
    let mut message = err.to_string();
    let mut cause = err.source();
    while let Some(c) = cause {
        message.push_str(": ");
        message.push_str(&c.to_string());
        cause = c.source();
    }
    message
}

/// A request whose caller left or whose deadline passed before a stage is past its deadline.
impl From<Cancelled> for ServiceError {
    fn from(err: Cancelled) -> Self {
        Self::DeadlineExceeded(err.to_string())
    }
}

/// The one mapping from service errors to gRPC statuses.
impl From<ServiceError> for tonic::Status {
    fn from(err: ServiceError) -> Self {
        tonic::Status::new(err.code(), err.to_string())
    }
}
