//! `grpc.health.v1.Health`: tonic-health's service, except that `Watch` streams end when the
//! server starts draining.
//!
//! A Watch is a stream that never ends on its own, and a graceful shutdown waits for every open
//! stream: one watching client (a load balancer, a sidecar) held every drain for the whole
//! `--drain-timeout-s`. Here each Watch first delivers the NOT_SERVING that the drain sets, then
//! ends with status OK, so the drain waits only for real calls.

use std::pin::Pin;
use std::task::{Context, Poll};

use futures::future::BoxFuture;
use futures::{FutureExt, Stream};
use tonic::{Request, Response, Status};
use tonic_health::pb::health_server::{Health, HealthServer};
use tonic_health::pb::{HealthCheckRequest, HealthCheckResponse};
use tonic_health::server::{HealthReporter, HealthService};

/// The reporter (to set statuses), the service to serve, and the sender that starts the drain
/// for every Watch (`send(true)`).
pub fn health_reporter() -> (HealthReporter, HealthServer<Draining>, tokio::sync::watch::Sender<bool>) {
    let reporter = HealthReporter::new();
    let (drain_tx, drain_rx) = tokio::sync::watch::channel(false);
    let service = Draining { inner: HealthService::from_health_reporter(reporter.clone()), drain: drain_rx };
    (reporter, HealthServer::new(service), drain_tx)
}

pub struct Draining {
    inner: HealthService,
    drain: tokio::sync::watch::Receiver<bool>,
}

type Inner = <HealthService as Health>::WatchStream;

/// A Watch stream that ends once the drain has started and every status change before it went out.
pub struct WatchUntilDrain {
    inner: Inner,
    drained: BoxFuture<'static, ()>,
}

impl Stream for WatchUntilDrain {
    type Item = Result<HealthCheckResponse, Status>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        // Pending changes first: the drain sets NOT_SERVING before it signals.
        if let Poll::Ready(item) = Pin::new(&mut self.inner).poll_next(cx) {
            return Poll::Ready(item);
        }
        match self.drained.poll_unpin(cx) {
            Poll::Ready(()) => Poll::Ready(None),
            Poll::Pending => Poll::Pending,
        }
    }
}

#[tonic::async_trait]
impl Health for Draining {
    async fn check(&self, request: Request<HealthCheckRequest>) -> Result<Response<HealthCheckResponse>, Status> {
        self.inner.check(request).await
    }

    type WatchStream = WatchUntilDrain;

    async fn watch(&self, request: Request<HealthCheckRequest>) -> Result<Response<Self::WatchStream>, Status> {
        let mut drain = self.drain.clone();
        let inner = self.inner.watch(request).await?.into_inner();
        let drained = async move {
            // An error means the sender is gone: the server is stopping all the same.
            let _ = drain.wait_for(|started| *started).await;
        }
        .boxed();
        Ok(Response::new(WatchUntilDrain { inner, drained }))
    }
}
