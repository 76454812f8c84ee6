//! The shutdown signal: SIGTERM (what orchestrators send) or SIGINT (Ctrl-C), as a future.

use std::future::Future;

/// Installs the SIGTERM and SIGINT handlers **now** (so a signal that arrives while the model is
/// still loading is not lost to the default action) and returns a future that resolves on the
/// first of them. Call it inside a tokio runtime.
///
/// # Errors
/// The handlers cannot be installed.
pub fn signal() -> std::io::Result<impl Future<Output = ()> + Send + 'static> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate())?;
    let mut int = signal(SignalKind::interrupt())?;
    Ok(async move {
        tokio::select! {
            _ = term.recv() => tracing::info!("SIGTERM received"),
            _ = int.recv() => tracing::info!("SIGINT received"),
        }
    })
}
