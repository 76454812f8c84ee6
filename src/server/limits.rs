//! Backpressure and abandoned work.
//!
//! * **Admission**: at most `--max-in-flight` requests are admitted (computing or queued); the
//!   next one is refused at once with `RESOURCE_EXHAUSTED` instead of queueing without bound.
//! * **Workers**: admitted requests wait (asynchronously, holding no thread) for one of
//!   `--sessions` × `--batch-max` worker slots (so that dynamic batches can fill); the wait is the
//!   queue time.
//! * **Abandonment**: tonic drops a handler's future when its client cancels or its
//!   `grpc-timeout` passes. The handler's [`CancelOnDrop`](crate::cancel::CancelOnDrop) guard then
//!   fires the request's [`Cancel`](crate::cancel::Cancel), which the blocking worker checks
//!   before each stage, so abandoned work stops costing CPU at the next stage boundary.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::error::ServiceError;

/// Admission and worker slots, shared by every call.
#[derive(Debug)]
pub struct Limits {
    admitted: Arc<Semaphore>,
    workers: Arc<Semaphore>,
    max_in_flight: usize,
}

/// Held from admission until the work (and its blocking thread) is finished.
#[derive(Debug)]
pub struct Admission {
    _permit: OwnedSemaphorePermit,
}

/// Held while a worker computes.
#[derive(Debug)]
pub struct Worker {
    _permit: OwnedSemaphorePermit,
}

impl Limits {
    pub fn new(max_in_flight: usize, workers: usize) -> Self {
        Self { admitted: Arc::new(Semaphore::new(max_in_flight)), workers: Arc::new(Semaphore::new(workers)), max_in_flight }
    }

    /// Admits one request, or refuses it at once.
    ///
    /// # Errors
    /// [`ServiceError::ResourceExhausted`] when `--max-in-flight` requests are already admitted.
    pub fn admit(&self) -> Result<Admission, ServiceError> {
        self.admitted.clone().try_acquire_owned().map(|p| Admission { _permit: p }).map_err(|_| {
            ServiceError::ResourceExhausted(format!(
                "the server already holds {} requests (--max-in-flight): retry with backoff",
                self.max_in_flight
            ))
        })
    }

    /// Waits for a worker slot (the request's queue time).
    pub async fn worker(&self) -> Worker {
        // The semaphore is never closed, so acquiring cannot fail.
        Worker { _permit: self.workers.clone().acquire_owned().await.expect("worker semaphore is never closed") }
    }

    pub fn in_flight(&self) -> usize {
        self.max_in_flight - self.admitted.available_permits()
    }
}

/// The call's deadline from its `grpc-timeout` header (`<digits><unit>`, unit one of H M S m u n).
pub fn deadline(metadata: &tonic::metadata::MetadataMap, now: Instant) -> Option<Instant> {
    now.checked_add(parse_timeout(metadata.get("grpc-timeout")?.to_str().ok()?)?)
}

/// A `grpc-timeout` value (`<digits><unit>`) as a duration.
pub fn parse_timeout(value: &str) -> Option<Duration> {
    let (digits, unit) = value.split_at(value.len().checked_sub(1)?);
    let n: u64 = digits.parse().ok()?;
    let timeout = match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    };
    Some(timeout)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn admission_refuses_beyond_the_limit_and_frees_on_drop() {
        let limits = Limits::new(2, 1);
        let a = limits.admit().unwrap();
        let _b = limits.admit().unwrap();
        assert!(matches!(limits.admit(), Err(ServiceError::ResourceExhausted(_))));
        assert_eq!(limits.in_flight(), 2);
        drop(a);
        assert!(limits.admit().is_ok());
    }

    #[test]
    fn grpc_timeout_header_parses() {
        let mut md = tonic::metadata::MetadataMap::new();
        let now = Instant::now();
        assert_eq!(deadline(&md, now), None);
        md.insert("grpc-timeout", "250m".parse().unwrap());
        assert_eq!(deadline(&md, now), Some(now + Duration::from_millis(250)));
        md.insert("grpc-timeout", "3S".parse().unwrap());
        assert_eq!(deadline(&md, now), Some(now + Duration::from_secs(3)));
        md.insert("grpc-timeout", "xS".parse().unwrap());
        assert_eq!(deadline(&md, now), None);
    }

}
