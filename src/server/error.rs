//! What can go wrong in a call, and the one place it becomes a gRPC status code.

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

    /// Classifies a pipeline error: panocore's input and geometry errors (sizes, baseline, an SGM
    /// search that does not fit, too little SGM support to anchor fusion) are the caller's to fix;
    /// anything else is ours.
    pub fn from_pipeline(err: anyhow::Error) -> Self {
        let message = format!("{err:#}");
        if crate::pipeline::is_cancelled(&err) {
            return Self::DeadlineExceeded(message);
        }
        let callers = err.chain().any(|cause| {
            matches!(
                cause.downcast_ref::<panocore::Error>(),
                Some(
                    panocore::Error::InvalidInput(_)
                        | panocore::Error::NoMetricAnchor { .. }
                        | panocore::Error::Geometry(_)
                        | panocore::Error::Decode { .. }
                )
            ) || cause.downcast_ref::<panocore::geometry::GeometryError>().is_some()
        });
        if callers { Self::InvalidArgument(message) } else { Self::Internal(message) }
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

/// The one mapping from service errors to gRPC statuses.
impl From<ServiceError> for tonic::Status {
    fn from(err: ServiceError) -> Self {
        tonic::Status::new(err.code(), err.to_string())
    }
}
