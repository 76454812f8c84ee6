//! `panodepth bench load --server URL --concurrency C --requests N`: closed-loop load against a
//! running server (C callers, each sending its next request when the previous one returns);
//! prints throughput and latency percentiles. With `--in-process-model` it also runs the same
//! requests through the in-process pipeline, for the service overhead. The in-process run uses
//! the server's batching settings (read from `GetModelInfo`), the same C closed-loop callers, and
//! lets at most as many compute at once as the server does (`--sessions` × batch size; the rest
//! wait, as they queue for a worker in the server), so both sides do the same work and latencies
//! include the same queueing.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use image::RgbImage;

use crate::inference::{Device, Engine, EngineConfig};
use crate::pipeline::{Mode, Pipeline, PipelineConfig, Rig};
use crate::server::client;

#[derive(clap::Args, Debug)]
pub struct LoadArgs {
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    server: String,
    /// Callers running at once.
    #[arg(long, default_value_t = 1)]
    concurrency: usize,
    /// Requests in all (after --warmup).
    #[arg(long, default_value_t = 32)]
    requests: usize,
    /// Unmeasured requests first.
    #[arg(long, default_value_t = 2)]
    warmup: usize,
    /// Pair to send; a synthetic room of --width is rendered when omitted.
    #[arg(long, requires = "bottom")]
    top: Option<PathBuf>,
    #[arg(long, requires = "top")]
    bottom: Option<PathBuf>,
    /// Baseline (m) for --top/--bottom.
    #[arg(long, default_value_t = 0.26)]
    baseline: f64,
    /// Width of the synthetic pair (height = width / 2).
    #[arg(long, default_value_t = 512)]
    width: usize,
    #[arg(long, value_enum, default_value_t = Mode::Fused)]
    mode: Mode,
    /// Also run the requests in-process with this model (same --sessions/--intra-threads/--sgm-threads
    /// as the server should use) and print the service overhead.
    #[arg(long)]
    in_process_model: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    sessions: usize,
    #[arg(long, default_value_t = 1)]
    intra_threads: usize,
    #[arg(long, default_value_t = 1)]
    sgm_threads: usize,
    /// Ask for every optional output (network and SGM depth, confidence: 4 tensors instead of 1).
    /// Off by default: a robot asks for the fused depth only.
    #[arg(long)]
    all_outputs: bool,
    /// TLS to an https:// --server.
    #[command(flatten)]
    tls: client::ClientTls,
}

/// Latency summary of one run.
#[derive(Debug, Clone, Copy)]
pub struct Summary {
    pub throughput_per_s: f64,
    pub mean_ms: f64,
    pub p50_ms: f64,
    pub p90_ms: f64,
    pub p99_ms: f64,
    pub errors: usize,
}

/// Nearest-rank percentiles of `latencies_ms` over a run of `wall_s` seconds.
pub fn summarise(mut latencies_ms: Vec<f64>, wall_s: f64, errors: usize) -> Summary {
    latencies_ms.sort_by(f64::total_cmp);
    let pct = |p: f64| {
        if latencies_ms.is_empty() {
            return f64::NAN;
        }
        let rank = ((p / 100.0) * latencies_ms.len() as f64).ceil() as usize;
        latencies_ms[rank.clamp(1, latencies_ms.len()) - 1]
    };
    let n = latencies_ms.len();
    Summary {
        throughput_per_s: n as f64 / wall_s,
        mean_ms: latencies_ms.iter().sum::<f64>() / n.max(1) as f64,
        p50_ms: pct(50.0),
        p90_ms: pct(90.0),
        p99_ms: pct(99.0),
        errors,
    }
}

fn print(label: &str, concurrency: usize, s: &Summary) {
    println!(
        "{label}: concurrency={concurrency} throughput={:.2}/s mean={:.1}ms p50={:.1}ms p90={:.1}ms p99={:.1}ms errors={}",
        s.throughput_per_s, s.mean_ms, s.p50_ms, s.p90_ms, s.p99_ms, s.errors
    );
}

pub fn run(args: LoadArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.concurrency >= 1 && args.requests >= 1, "--concurrency and --requests must be at least 1");
    let (top, bottom, baseline_m) = match (&args.top, &args.bottom) {
        (Some(t), Some(b)) => (
            panocore::io::read_rgb(t, panocore::io::DEFAULT_MAX_PIXELS)?,
            panocore::io::read_rgb(b, panocore::io::DEFAULT_MAX_PIXELS)?,
            args.baseline,
        ),
        _ => client::synthetic_pair(args.width, 1)?,
    };
    let rig = Rig { baseline_m, min_depth_m: Rig::DEFAULT_MIN_DEPTH_M };
    println!("pair {}×{}, mode {:?}, {} requests", bottom.width(), bottom.height(), args.mode, args.requests);

    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let (service, batching) = runtime.block_on(async {
        let limits = client::connect_with(&args.server, &args.tls)
            .await?
            .get_model_info(crate::server::proto::GetModelInfoRequest {})
            .await
            .map_err(|s| anyhow::anyhow!("GetModelInfo: {}", s.message()))?
            .into_inner()
            .limits
            .unwrap_or_default();
        let batching = Batching { max: (limits.batch_max as usize).max(1), wait_ms: u64::from(limits.batch_wait_ms) };
        anyhow::Ok((remote(&args, &top, &bottom, &rig).await?, batching))
    })?;
    println!("server batching: batch_max={} batch_wait_ms={}", batching.max, batching.wait_ms);
    print("service", args.concurrency, &service);

    if let Some(model) = &args.in_process_model {
        let local = in_process(&args, model, batching, &top, &bottom, &rig)?;
        print("in-process", args.concurrency, &local);
        println!("{}", overhead_line(&service, &local));
    }
    Ok(())
}

/// The server's dynamic batching, mirrored by the in-process run.
#[derive(Clone, Copy, Debug)]
struct Batching {
    max: usize,
    wait_ms: u64,
}

/// Service versus in-process on the same requests: positive latency and negative throughput
/// figures are what the service costs.
pub fn overhead_line(service: &Summary, local: &Summary) -> String {
    let pct = |a: f64, b: f64| 100.0 * (a / b - 1.0);
    format!(
        "service overhead: mean {:+.1} %, p50 {:+.1} %, p99 {:+.1} %, throughput {:+.1} %",
        pct(service.mean_ms, local.mean_ms),
        pct(service.p50_ms, local.p50_ms),
        pct(service.p99_ms, local.p99_ms),
        pct(service.throughput_per_s, local.throughput_per_s)
    )
}

async fn remote(args: &LoadArgs, top: &RgbImage, bottom: &RgbImage, rig: &Rig) -> anyhow::Result<Summary> {
    let client = client::connect_with(&args.server, &args.tls).await?;
    let mut request = client::request("bench", top, bottom, rig, args.mode);
    if !args.all_outputs {
        (request.return_network_depth, request.return_sgm_depth, request.return_confidence) = (false, false, false);
    }
    for _ in 0..args.warmup {
        client.clone().estimate(request.clone()).await.context("warm-up request")?;
    }
    let next = Arc::new(AtomicUsize::new(0));
    let start = Instant::now();
    let mut tasks = Vec::new();
    for _ in 0..args.concurrency {
        let (mut client, request, next, total) = (client.clone(), request.clone(), next.clone(), args.requests);
        tasks.push(tokio::spawn(async move {
            let (mut latencies, mut errors) = (Vec::new(), 0usize);
            while next.fetch_add(1, Ordering::Relaxed) < total {
                let t = Instant::now();
                match client.estimate(request.clone()).await {
                    Ok(_) => latencies.push(t.elapsed().as_secs_f64() * 1e3),
                    Err(status) => {
                        errors += 1;
                        tracing::warn!(code = ?status.code(), message = status.message(), "request failed");
                    }
                }
            }
            (latencies, errors)
        }));
    }
    let (mut all, mut errors) = (Vec::new(), 0);
    for task in tasks {
        let (l, e) = task.await?;
        all.extend(l);
        errors += e;
    }
    Ok(summarise(all, start.elapsed().as_secs_f64(), errors))
}

fn in_process(
    args: &LoadArgs,
    model: &std::path::Path,
    batching: Batching,
    top: &RgbImage,
    bottom: &RgbImage,
    rig: &Rig,
) -> anyhow::Result<Summary> {
    let engine = Engine::load(model, &EngineConfig { device: Device::Auto, sessions: args.sessions, intra_threads: args.intra_threads })?;
    engine.warm_up_batch(batching.max)?;
    let pipeline = Pipeline::new(
        engine,
        PipelineConfig {
            sgm_threads: args.sgm_threads,
            batch_max: batching.max,
            batch_wait: Duration::from_millis(batching.wait_ms),
            ..PipelineConfig::default()
        },
    )?;
    for _ in 0..args.warmup {
        pipeline.estimate(top, bottom, rig, args.mode)?;
    }
    let next = AtomicUsize::new(0);
    // C callers, at most `workers` computing at once (the server's worker slots = sessions ×
    // batch size); the others wait, as in the server's queue.
    let callers = args.concurrency;
    let slots = Slots::new(args.sessions * batching.max);
    let start = Instant::now();
    let results: Vec<(Vec<f64>, usize)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..callers)
            .map(|_| {
                scope.spawn(|| {
                    let (mut lat, mut errors) = (Vec::new(), 0);
                    while next.fetch_add(1, Ordering::Relaxed) < args.requests {
                        let t = Instant::now();
                        let _slot = slots.acquire();
                        match pipeline.estimate(top, bottom, rig, args.mode) {
                            Ok(_) => lat.push(t.elapsed().as_secs_f64() * 1e3),
                            Err(_) => errors += 1,
                        }
                    }
                    (lat, errors)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("in-process caller panicked")).collect()
    });
    let wall = start.elapsed().as_secs_f64();
    let errors = results.iter().map(|r| r.1).sum();
    Ok(summarise(results.into_iter().flat_map(|r| r.0).collect(), wall, errors))
}

/// A counting semaphore for the in-process callers (std has none).
struct Slots {
    free: std::sync::Mutex<usize>,
    returned: std::sync::Condvar,
}

struct Slot<'a>(&'a Slots);

impl Slots {
    fn new(n: usize) -> Self {
        Self { free: std::sync::Mutex::new(n.max(1)), returned: std::sync::Condvar::new() }
    }
    fn acquire(&self) -> Slot<'_> {
        let mut free = self.free.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        while *free == 0 {
            free = self.returned.wait(free).unwrap_or_else(std::sync::PoisonError::into_inner);
        }
        *free -= 1;
        Slot(self)
    }
}

impl Drop for Slot<'_> {
    fn drop(&mut self) {
        *self.0.free.lock().unwrap_or_else(std::sync::PoisonError::into_inner) += 1;
        self.0.returned.notify_one();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let s = summarise((1..=100).map(f64::from).collect(), 2.0, 0);
        assert_eq!((s.p50_ms, s.p90_ms, s.p99_ms), (50.0, 90.0, 99.0));
        assert_eq!(s.throughput_per_s, 50.0);
    }

    #[test]
    fn overhead_is_relative_to_in_process() {
        let local = summarise(vec![100.0; 10], 1.0, 0);
        let service = summarise(vec![105.0; 10], 1.0 / 0.95, 0);
        let line = overhead_line(&service, &local);
        assert!(line.contains("mean +5.0 %") && line.contains("p99 +5.0 %") && line.contains("throughput -5.0 %"), "{line}");
    }
}
