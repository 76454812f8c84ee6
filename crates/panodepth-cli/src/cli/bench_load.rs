//! `panodepth bench load --server URL --concurrency C --requests N`: closed-loop load against a
//! running server (C callers, each sending its next request when the previous one returns);
//! prints throughput and latency percentiles. With `--in-process-model` it also runs the same
//! requests through the in-process pipeline, for the service overhead. The in-process run uses
//! the server's batching settings (read from `GetModelInfo`), the same C closed-loop callers, and
//! lets at most as many compute at once as the server does (`--sessions` × batch size; the rest
//! wait, as they queue for a worker in the server), so both sides do the same work and latencies
//! include the same queueing.
//!
//! A request's latency runs from when its caller meant to send it — the moment the caller's
//! previous answer arrived (or the run's start) — not from when the caller's thread got round to
//! it. With both cores busy computing the next request, a caller thread that has just been
//! answered can wait milliseconds for a CPU before it reads the clock again; timing from that
//! late reading hides the wait (coordinated omission), which would make the in-process callers'
//! latency look shorter than concurrency ÷ throughput — impossible for a closed loop — and the
//! service slower than the in-process pipeline at the same throughput.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use image::RgbImage;

use panodepth::inference::{Device, Engine, EngineConfig};
use panodepth::pipeline::{Mode, Pipeline, PipelineConfig, Rig};
use panodepth::server::{client, convert};
use panocore::pair::StereoPair;
use panocore::stats::{median, percentile, process_cpu_ns};

#[derive(clap::Args, Debug)]
pub struct LoadArgs {
    /// Server URL: http://HOST:PORT, https://HOST:PORT or unix:PATH (`serve --listen-unix`).
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    server: String,
    /// Callers running at once.
    #[arg(long, default_value_t = 1)]
    concurrency: usize,
    /// Requests in all (after --warmup).
    #[arg(long, default_value_t = 32)]
    requests: usize,
    /// Unmeasured requests first (on each side, each round).
    #[arg(long, default_value_t = 2)]
    warmup: usize,
    /// Rounds of --requests on each side, alternating which side goes first; the medians over
    /// rounds are printed last.
    #[arg(long, default_value_t = 1)]
    rounds: usize,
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
    #[arg(long, default_value_t = Mode::Fused, value_parser = super::choice_parser::<Mode>())]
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
    /// Largest HTTP/2 frame the client accepts (the server's own limit is `serve
    /// --http2-max-frame-bytes`); 16384 is HTTP/2's default.
    #[arg(long, default_value_t = panodepth::server::HTTP2_MAX_FRAME_BYTES)]
    http2_max_frame_bytes: u32,
    /// Threads of the client's async runtime (1: a current-thread runtime).
    #[arg(long, default_value_t = 1)]
    client_threads: usize,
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

/// Where the time of a run went, beside the caller-side latencies: the pipeline's own wall time
/// per request (for the service, as the server reports it in `Timings`, decode and encode
/// included) and this process's CPU time per request (the client's, for the service).
#[derive(Debug, Clone, Copy, Default)]
pub struct Breakdown {
    pub compute_mean_ms: f64,
    pub network_mean_ms: f64,
    pub sgm_mean_ms: f64,
    pub cpu_per_request_ms: f64,
}

impl Breakdown {
    fn add(&mut self, total_ms: f64, network_ms: f64, sgm_ms: f64) {
        self.compute_mean_ms += total_ms;
        self.network_mean_ms += network_ms;
        self.sgm_mean_ms += sgm_ms;
    }
    /// Sums to means over `n` requests, with `cpu_ms` of this process's CPU time in all.
    fn finish(mut self, n: usize, cpu_ms: f64) -> Self {
        let n = n.max(1) as f64;
        self.compute_mean_ms /= n;
        self.network_mean_ms /= n;
        self.sgm_mean_ms /= n;
        self.cpu_per_request_ms = cpu_ms / n;
        self
    }
    fn merge(mut self, other: &Self) -> Self {
        self.add(other.compute_mean_ms, other.network_mean_ms, other.sgm_mean_ms);
        self
    }
}

/// CPU time of this process so far, in milliseconds (see [`process_cpu_ns`]).
fn process_cpu_ms() -> f64 {
    process_cpu_ns() as f64 / 1e6
}

/// Nearest-rank percentiles of `latencies_ms` over a run of `wall_s` seconds.
pub fn summarise(mut latencies_ms: Vec<f64>, wall_s: f64, errors: usize) -> Summary {
    latencies_ms.sort_by(f64::total_cmp);
    let pct = |p: f64| percentile(&latencies_ms, p);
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

fn print_summary(label: &str, concurrency: usize, s: &Summary) {
    println!(
        "{label}: concurrency={concurrency} throughput={:.2}/s mean={:.1}ms p50={:.1}ms p90={:.1}ms p99={:.1}ms errors={}",
        s.throughput_per_s, s.mean_ms, s.p50_ms, s.p90_ms, s.p99_ms, s.errors
    );
}

fn print(label: &str, concurrency: usize, s: &Summary, b: &Breakdown, compute: &str) {
    print_summary(label, concurrency, s);
    println!(
        "  {label}: {compute} mean={:.1}ms (network {:.1}ms, SGM {:.1}ms, concurrent); this process's CPU per request={:.1}ms",
        b.compute_mean_ms, b.network_mean_ms, b.sgm_mean_ms, b.cpu_per_request_ms
    );
}

pub fn run(args: LoadArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.concurrency >= 1 && args.requests >= 1 && args.rounds >= 1,
        "--concurrency, --requests and --rounds must be at least 1"
    );
    let (top, bottom, baseline_m) = match (&args.top, &args.bottom) {
        (Some(t), Some(b)) => (
            panocore::io::read_rgb(t, panocore::io::DEFAULT_MAX_PIXELS)?,
            panocore::io::read_rgb(b, panocore::io::DEFAULT_MAX_PIXELS)?,
            args.baseline,
        ),
        _ => client::synthetic_pair(args.width, 1)?,
    };
    let rig = Rig::new(baseline_m, Rig::DEFAULT_MIN_DEPTH_M)?;
    println!("pair {}×{}, mode {:?}, {} requests", bottom.width(), bottom.height(), args.mode, args.requests);

    // The load generator shares the cores with the server: one thread (no cross-thread wake-ups
    // between the caller tasks, the channel's buffer task and the connection) unless asked.
    let runtime = match args.client_threads {
        0 | 1 => tokio::runtime::Builder::new_current_thread().enable_all().build()?,
        n => tokio::runtime::Builder::new_multi_thread().worker_threads(n).enable_all().build()?,
    };
    let batching = runtime.block_on(async {
        let limits = client::connect_with(&args.server, &args.tls)
            .await?
            .get_model_info(panodepth::server::proto::GetModelInfoRequest {})
            .await
            .map_err(|s| anyhow::anyhow!("GetModelInfo: {}", s.message()))?
            .into_inner()
            .limits
            .unwrap_or_default();
        anyhow::Ok(Batching { max: (limits.batch_max as usize).max(1), wait_ms: u64::from(limits.batch_wait_ms) })
    })?;
    println!("server batching: batch_max={} batch_wait_ms={}", batching.max, batching.wait_ms);
    let shared = (Arc::new(top.clone()), Arc::new(bottom.clone()));
    let local = args.in_process_model.as_deref().map(|model| local_pipeline(&args, model, batching)).transpose()?;

    // Rounds alternate which side goes first (S I, I S, …), so a host whose speed drifts during
    // the run weighs on both sides alike.
    const SERVICE: &str = "server-side compute (Timings.total_ms: decode, pipeline, encode)";
    const LOCAL: &str = "pipeline (StageTimings.total_ms)";
    let (mut services, mut locals) = (Vec::new(), Vec::new());
    let (mut added_ms, mut compute_ms) = (Vec::new(), Vec::new());
    for round in 0..args.rounds {
        if args.rounds > 1 {
            println!("round {}/{}", round + 1, args.rounds);
        }
        let local_first = round % 2 == 1;
        let mut run_local = || -> anyhow::Result<()> {
            if let Some(pipeline) = &local {
                let (summary, breakdown) = in_process(&args, pipeline, batching, &top, &bottom, &rig)?;
                print("in-process", args.concurrency, &summary, &breakdown, LOCAL);
                locals.push(summary);
            }
            Ok(())
        };
        if local_first {
            run_local()?;
        }
        let (summary, breakdown) = runtime.block_on(remote(&args, &shared.0, &shared.1, &rig))?;
        print("service", args.concurrency, &summary, &breakdown, SERVICE);
        // What the service adds to the same requests' compute: transport, copies, thread hops
        // and the client's own work. Unlike service-vs-in-process, this difference is taken
        // on the same requests, so the host's speed drifting between the two runs cancels.
        // Only a lone caller never queues, so only then is the difference all service cost.
        if args.concurrency == 1 {
            let added = summary.mean_ms - breakdown.compute_mean_ms;
            println!("  service: added to the server's compute: {added:.2}ms per request (mean latency − mean Timings.total_ms)");
            added_ms.push(added);
            compute_ms.push(breakdown.compute_mean_ms);
        }
        services.push(summary);
        if !local_first {
            run_local()?;
        }
        if let (Some(s), Some(l)) = (services.last(), locals.last()) {
            println!("{}", overhead_line(s, l));
        }
    }
    if args.rounds > 1 {
        let service = median_summary(&services);
        println!("median of {} rounds:", args.rounds);
        print_summary("service", args.concurrency, &service);
        if !locals.is_empty() {
            let local = median_summary(&locals);
            print_summary("in-process", args.concurrency, &local);
            println!("{}", overhead_line(&service, &local));
        }
        if !added_ms.is_empty() {
            let (added, compute) = (median(&mut added_ms), median(&mut compute_ms));
            println!(
                "added to the server's compute: {added:.2}ms per request = {:+.1} % of its {compute:.1}ms (same requests)",
                100.0 * added / compute
            );
        }
    }
    Ok(())
}

/// Each figure's median over rounds (errors summed).
fn median_summary(rounds: &[Summary]) -> Summary {
    let over_rounds = |f: fn(&Summary) -> f64| median(&mut rounds.iter().map(f).collect::<Vec<f64>>());
    Summary {
        throughput_per_s: over_rounds(|s| s.throughput_per_s),
        mean_ms: over_rounds(|s| s.mean_ms),
        p50_ms: over_rounds(|s| s.p50_ms),
        p90_ms: over_rounds(|s| s.p90_ms),
        p99_ms: over_rounds(|s| s.p99_ms),
        errors: rounds.iter().map(|s| s.errors).sum(),
    }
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

async fn remote(args: &LoadArgs, top: &Arc<RgbImage>, bottom: &Arc<RgbImage>, rig: &Rig) -> anyhow::Result<(Summary, Breakdown)> {
    let token = args.tls.auth_token_file.as_deref().map(client::BearerToken::read).transpose()?.unwrap_or_default();
    let client = client::client_with_token(client::channel_framed(&args.server, &args.tls, args.http2_max_frame_bytes).await?, token);
    // What a caller does per frame on each side of the call, so that the comparison with the
    // in-process pipeline (images in, `Plane<f32>` depth out) is like for like: copy the images
    // into a request, and turn the answer's depth tensor back into a plane.
    let all_outputs = args.all_outputs;
    let build = move |top: &RgbImage, bottom: &RgbImage, rig: &Rig, mode: Mode| {
        let mut request = client::request("bench", top, bottom, rig, mode);
        if !all_outputs {
            (request.return_network_depth, request.return_sgm_depth, request.return_confidence) = (false, false, false);
        }
        request
    };
    for _ in 0..args.warmup {
        client.clone().estimate(build(top, bottom, rig, args.mode)).await.context("warm-up request")?;
    }
    let next = Arc::new(AtomicUsize::new(0));
    let (start, cpu0) = (Instant::now(), process_cpu_ms());
    let mut tasks = Vec::new();
    for _ in 0..args.concurrency {
        let (mut client, next, total) = (client.clone(), next.clone(), args.requests);
        let (top, bottom, rig, mode) = (top.clone(), bottom.clone(), *rig, args.mode);
        tasks.push(tokio::spawn(async move {
            let (mut latencies, mut errors, mut server) = (Vec::new(), 0usize, Breakdown::default());
            // When this caller meant to send its next request (see the module docs).
            let mut due = start;
            while next.fetch_add(1, Ordering::Relaxed) < total {
                let answer = match client.estimate(build(&top, &bottom, &rig, mode)).await {
                    Ok(response) => {
                        let response = response.into_inner();
                        let depth = response.depth.as_ref().map(convert::plane_from_tensor);
                        (depth, response.timings.unwrap_or_default())
                    }
                    Err(status) => {
                        errors += 1;
                        tracing::warn!(code = ?status.code(), message = status.message(), "request failed");
                        due = Instant::now();
                        continue;
                    }
                };
                let done = Instant::now();
                let latency_ms = (done - due).as_secs_f64() * 1e3;
                due = done;
                match answer {
                    (Some(Ok(depth)), timings) => {
                        latencies.push(latency_ms);
                        std::hint::black_box(depth);
                        server.add(timings.total_ms, timings.network_ms, timings.sgm_ms);
                    }
                    (depth, _) => {
                        errors += 1;
                        tracing::warn!(depth = ?depth.map(|d| d.map(|_| ())), "response without a readable depth tensor");
                    }
                }
            }
            (latencies, errors, server)
        }));
    }
    let (mut all, mut errors, mut server) = (Vec::new(), 0, Breakdown::default());
    for task in tasks {
        let (l, e, s) = task.await?;
        all.extend(l);
        errors += e;
        server = server.merge(&s);
    }
    let (wall, cpu) = (start.elapsed().as_secs_f64(), process_cpu_ms() - cpu0);
    let n = all.len();
    Ok((summarise(all, wall, errors), server.finish(n, cpu)))
}

/// The in-process side: the server's engine and pipeline settings, loaded and warmed once.
fn local_pipeline(args: &LoadArgs, model: &std::path::Path, batching: Batching) -> anyhow::Result<Pipeline> {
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
    Ok(pipeline)
}

fn in_process(
    args: &LoadArgs,
    pipeline: &Pipeline,
    batching: Batching,
    top: &RgbImage,
    bottom: &RgbImage,
    rig: &Rig,
) -> anyhow::Result<(Summary, Breakdown)> {
    let pair = StereoPair::new(top, bottom)?;
    for _ in 0..args.warmup {
        pipeline.estimate(pair, rig, args.mode)?;
    }
    let next = AtomicUsize::new(0);
    // C callers, at most `workers` computing at once (the server's worker slots = sessions ×
    // batch size); the others wait, as in the server's queue.
    let callers = args.concurrency;
    let slots = Slots::new(args.sessions * batching.max);
    let (start, cpu0) = (Instant::now(), process_cpu_ms());
    let results: Vec<(Vec<f64>, usize, Breakdown)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..callers)
            .map(|_| {
                scope.spawn(|| {
                    let (mut lat, mut errors, mut compute) = (Vec::new(), 0, Breakdown::default());
                    // When this caller meant to send its next request (see the module docs).
                    let mut due = start;
                    while next.fetch_add(1, Ordering::Relaxed) < args.requests {
                        let _slot = slots.acquire();
                        let result = pipeline.estimate(pair, rig, args.mode);
                        let done = Instant::now();
                        let latency_ms = (done - due).as_secs_f64() * 1e3;
                        due = done;
                        match result {
                            Ok(est) => {
                                lat.push(latency_ms);
                                let t = est.timings;
                                compute.add(t.total_ms, t.network_ms, t.sgm_ms);
                            }
                            Err(_) => errors += 1,
                        }
                    }
                    (lat, errors, compute)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("in-process caller panicked")).collect()
    });
    let (wall, cpu) = (start.elapsed().as_secs_f64(), process_cpu_ms() - cpu0);
    let errors = results.iter().map(|r| r.1).sum();
    let compute = results.iter().fold(Breakdown::default(), |acc, r| acc.merge(&r.2));
    let latencies: Vec<f64> = results.into_iter().flat_map(|r| r.0).collect();
    let n = latencies.len();
    Ok((summarise(latencies, wall, errors), compute.finish(n, cpu)))
}

/// A first-come-first-served counting semaphore for the in-process callers (std has none). FIFO
/// like the server's tokio semaphore: with a plain mutex and condvar the caller that just released
/// a slot usually takes it straight back, and the others starve into a tail the service never has.
struct Slots {
    state: std::sync::Mutex<Tickets>,
    changed: std::sync::Condvar,
}

struct Tickets {
    free: usize,
    next: u64,
    serving: u64,
}

struct Slot<'a>(&'a Slots);

impl Slots {
    fn new(n: usize) -> Self {
        Self { state: std::sync::Mutex::new(Tickets { free: n.max(1), next: 0, serving: 0 }), changed: std::sync::Condvar::new() }
    }
    fn acquire(&self) -> Slot<'_> {
        let mut state = self.state.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let ticket = state.next;
        state.next += 1;
        while state.serving != ticket || state.free == 0 {
            state = self.changed.wait(state).unwrap_or_else(std::sync::PoisonError::into_inner);
        }
        state.free -= 1;
        state.serving += 1;
        drop(state);
        // The next ticket may find a free slot too.
        self.changed.notify_all();
        Slot(self)
    }
}

impl Drop for Slot<'_> {
    fn drop(&mut self) {
        self.0.state.lock().unwrap_or_else(std::sync::PoisonError::into_inner).free += 1;
        self.0.changed.notify_all();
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
    fn slots_are_served_in_arrival_order() {
        let slots = Slots::new(1);
        let order = std::sync::Mutex::new(Vec::new());
        std::thread::scope(|scope| {
            let first = slots.acquire();
            for i in 0..4 {
                // Take tickets in order 0..4 while the only slot is held.
                let (slots, order) = (&slots, &order);
                scope.spawn(move || {
                    let _slot = slots.acquire();
                    order.lock().unwrap().push(i);
                });
                while slots.state.lock().unwrap().next < i + 2 {
                    std::thread::yield_now();
                }
            }
            drop(first);
        });
        assert_eq!(*order.lock().unwrap(), vec![0, 1, 2, 3]);
    }

    #[test]
    fn overhead_is_relative_to_in_process() {
        let local = summarise(vec![100.0; 10], 1.0, 0);
        let service = summarise(vec![105.0; 10], 1.0 / 0.95, 0);
        let line = overhead_line(&service, &local);
        assert!(line.contains("mean +5.0 %") && line.contains("p99 +5.0 %") && line.contains("throughput -5.0 %"), "{line}");
    }
}
