//! `panodepth bench load --server URL --concurrency C --requests N`: closed-loop load against a
//! running server (C callers, each sending its next request when the previous one returns);
//! prints throughput and latency percentiles. With `--in-process-model` it also runs the same
//! requests through the in-process pipeline, for the service overhead.


use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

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
    let service = runtime.block_on(remote(&args, &top, &bottom, &rig))?;
    print("service", args.concurrency, &service);

    if let Some(model) = &args.in_process_model {
        let local = in_process(&args, model, &top, &bottom, &rig)?;
        print("in-process", args.concurrency, &local);
        println!(
            "service overhead: mean {:+.1} % , throughput {:+.1} %",
            100.0 * (service.mean_ms / local.mean_ms - 1.0),
            100.0 * (service.throughput_per_s / local.throughput_per_s - 1.0)
        );
    }
    Ok(())
}

async fn remote(args: &LoadArgs, top: &RgbImage, bottom: &RgbImage, rig: &Rig) -> anyhow::Result<Summary> {
    let client = client::connect(&args.server).await?;
    let request = client::request("bench", top, bottom, rig, args.mode);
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

fn in_process(args: &LoadArgs, model: &std::path::Path, top: &RgbImage, bottom: &RgbImage, rig: &Rig) -> anyhow::Result<Summary> {
    let engine = Engine::load(model, &EngineConfig { device: Device::Auto, sessions: args.sessions, intra_threads: args.intra_threads })?;
    engine.warm_up()?;
    let pipeline = Pipeline::new(engine, PipelineConfig { sgm_threads: args.sgm_threads, ..PipelineConfig::default() })?;
    for _ in 0..args.warmup {
        pipeline.estimate(top, bottom, rig, args.mode)?;
    }
    let next = AtomicUsize::new(0);
    // As many concurrent callers as the server computes at once (its workers = sessions);
    // more would only queue.
    let callers = args.concurrency.min(args.sessions);
    let start = Instant::now();
    let results: Vec<(Vec<f64>, usize)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..callers)
            .map(|_| {
                scope.spawn(|| {
                    let (mut lat, mut errors) = (Vec::new(), 0);
                    while next.fetch_add(1, Ordering::Relaxed) < args.requests {
                        let t = Instant::now();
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let s = summarise((1..=100).map(f64::from).collect(), 2.0, 0);
        assert_eq!((s.p50_ms, s.p90_ms, s.p99_ms), (50.0, 90.0, 99.0));
        assert_eq!(s.throughput_per_s, 50.0);
    }
}
