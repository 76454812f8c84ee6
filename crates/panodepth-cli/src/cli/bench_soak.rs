//! `panodepth bench soak --server URL --server-pid PID --callers N --streams M --minutes T`: a
//! long mixed load against a running server — N unary callers and M streams, each request drawn
//! from several panorama sizes, rigs (distinct `min_depth_m` included, so the server sees many SGM
//! workspaces) and modes, plus a few requests meant to be refused (a disparity search that does not
//! fit) — while the server's RSS and open file descriptors are sampled from `/proc/PID`. Prints
//! the calls by outcome, the RSS drift, the peak (beside the largest request of the mix as
//! README § Memory estimates it) and the descriptor range; exits non-zero when a call failed other
//! than as intended.
//!
//! RSS at any instant includes whatever requests are in flight, so single samples and even
//! minute medians swing by tens of percent with the mix. The drift is therefore the least-squares
//! trend of every sample after the warm-up, over the run's length, as a share of their mean: a
//! leak shows as a steady rise; the in-flight swings average out. The medians of the first and
//! last windows and of each minute are printed beside it.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use futures::StreamExt;
use image::RgbImage;

use panodepth::pipeline::{Mode, Rig};
use panodepth::server::{client, proto};

#[derive(clap::Args, Debug)]
pub struct SoakArgs {
    /// Server URL: http://HOST:PORT, https://HOST:PORT or unix:PATH.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    server: String,
    /// The server's process id, for its RSS and file descriptors (`/proc/PID`); without it only
    /// the calls are counted.
    #[arg(long)]
    server_pid: Option<u32>,
    /// Unary callers (closed loop: each sends its next request when the previous one returns).
    #[arg(long, default_value_t = 8)]
    callers: usize,
    /// Streams, each sending frames of the same mix.
    #[arg(long, default_value_t = 2)]
    streams: usize,
    /// Length of the run, minutes.
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Seconds at the start that the drift is not measured from (workspaces and pools fill).
    #[arg(long, default_value_t = 60.0)]
    warmup_s: f64,
    /// Seconds between samples of RSS and descriptors.
    #[arg(long, default_value_t = 1.0)]
    sample_s: f64,
    /// Largest panorama width of the mix (widths 256, 512, … up to it; height = width / 2).
    #[arg(long, default_value_t = 1024)]
    max_width: usize,
    /// Threads of the client's async runtime.
    #[arg(long, default_value_t = 2)]
    client_threads: usize,
    /// TLS to an https:// --server.
    #[command(flatten)]
    tls: client::ClientTls,
}

/// `min_depth_m` values of the mix: distinct disparity searches at every size.
const MIN_DEPTHS_M: [f64; 6] = [0.5, 0.4, 0.7, 1.0, 2.0, 0.3];
/// One request in this many asks for a search deeper than any panorama allows (refused on purpose).
const REFUSED_EVERY: u64 = 25;

struct Mix {
    pairs: Vec<(RgbImage, RgbImage, f64)>,
}

impl Mix {
    /// The `n`-th request of caller `caller`: a size, rig and mode drawn by a fixed rule, so that
    /// every caller walks the whole mix in a different order.
    fn request(&self, caller: usize, n: u64) -> (proto::EstimateRequest, bool) {
        let k = n.wrapping_mul(2_654_435_761).wrapping_add(caller as u64 * 40_503);
        let pair = &self.pairs[(k % self.pairs.len() as u64) as usize];
        let intended_refusal = n % REFUSED_EVERY == REFUSED_EVERY - 1;
        let min_depth_m = if intended_refusal { 0.001 } else { MIN_DEPTHS_M[((k / 7) % MIN_DEPTHS_M.len() as u64) as usize] };
        let mode = [Mode::Fused, Mode::Sgm, Mode::Network][((k / 11) % 3) as usize];
        let mode = if intended_refusal { Mode::Sgm } else { mode };
        let rig = Rig::new(pair.2, min_depth_m).expect("the mix's rigs are valid");
        (client::request(&format!("soak-{caller}-{n}"), &pair.0, &pair.1, &rig, mode), intended_refusal)
    }

    /// The largest estimated peak of the mix's requests (`convert::peak_bytes`), bytes.
    fn largest_estimate(&self) -> u64 {
        self.pairs
            .iter()
            .flat_map(|(bottom, _, baseline)| MIN_DEPTHS_M.iter().map(move |&m| (bottom.width() as usize, *baseline, m)))
            .filter_map(|(w, baseline, min_depth)| {
                let rig = Rig::new(baseline, min_depth).ok()?;
                let (per_pixel, sgm, _) = panodepth::server::convert::peak_bytes(w, w / 2, &rig, Mode::Sgm);
                Some(per_pixel + sgm)
            })
            .max()
            .unwrap_or(0)
    }
}

/// The least-squares slope of `(t, v)` times the span of `t`, over the mean of `v`, and that span:
/// how much `v` rose over the run as a share of its level. `None` with fewer than 3 points.
fn trend_share(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let (mt, mv) = (points.iter().map(|p| p.0).sum::<f64>() / n, points.iter().map(|p| p.1).sum::<f64>() / n);
    let (stt, stv) = points.iter().fold((0.0, 0.0), |(tt, tv), &(t, v)| (tt + (t - mt) * (t - mt), tv + (t - mt) * (v - mv)));
    let span = points[points.len() - 1].0 - points[0].0;
    (stt > 0.0 && mv > 0.0).then(|| (stv / stt * span / mv, span))
}

#[derive(Default)]
struct Tally {
    by_outcome: BTreeMap<String, u64>,
    unexpected: u64,
}

impl Tally {
    fn record(&mut self, code: tonic::Code, intended_refusal: bool) {
        let expected = if intended_refusal { code == tonic::Code::InvalidArgument } else { code == tonic::Code::Ok };
        let label = format!("{}{}", panodepth::server::metrics::code_name(code), if intended_refusal { " (intended)" } else { "" });
        *self.by_outcome.entry(label).or_default() += 1;
        if !expected {
            self.unexpected += 1;
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    at_s: f64,
    rss: u64,
    fds: usize,
}

fn sample(pid: u32, start: Instant) -> Option<Sample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb: u64 = status.lines().find_map(|l| l.strip_prefix("VmRSS:"))?.split_whitespace().next()?.parse().ok()?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).map(|d| d.count()).unwrap_or(0);
    Some(Sample { at_s: start.elapsed().as_secs_f64(), rss: kb * 1024, fds })
}

pub fn run(args: SoakArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.callers + args.streams >= 1, "--callers and --streams cannot both be 0");
    anyhow::ensure!(args.minutes.is_finite() && args.minutes > 0.0, "--minutes must be a positive number");
    anyhow::ensure!(args.sample_s.is_finite() && args.sample_s > 0.0, "--sample-s must be a positive number of seconds");
    let mut pairs = Vec::new();
    let mut width = 256;
    while width <= args.max_width.max(256) {
        pairs.push(client::synthetic_pair(width, width as u64).with_context(|| format!("rendering a {width}-wide pair"))?);
        width *= 2;
    }
    let mix = Arc::new(Mix { pairs });
    let duration = Duration::from_secs_f64(args.minutes * 60.0);
    println!(
        "soak: {} callers + {} streams for {:.1} min; widths {:?}; min_depth_m {:?}; 1 in {REFUSED_EVERY} refused on purpose",
        args.callers,
        args.streams,
        args.minutes,
        mix.pairs.iter().map(|p| p.0.width()).collect::<Vec<_>>(),
        MIN_DEPTHS_M
    );
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(args.client_threads.max(1)).enable_all().build()?;
    let tally = Arc::new(Mutex::new(Tally::default()));
    let samples = Arc::new(Mutex::new(Vec::new()));
    runtime.block_on(async {
        let client = client::connect_with(&args.server, &args.tls).await?;
        let start = Instant::now();
        let end = start + duration;
        let mut tasks = Vec::new();
        for caller in 0..args.callers {
            let (mut c, mix, tally) = (client.clone(), mix.clone(), tally.clone());
            tasks.push(tokio::spawn(async move {
                let mut n = 0;
                while Instant::now() < end {
                    let (req, intended) = mix.request(caller, n);
                    let code = c.estimate(req).await.map_or_else(|s| s.code(), |_| tonic::Code::Ok);
                    tally.lock().expect("tally").record(code, intended);
                    n += 1;
                }
            }));
        }
        for stream in 0..args.streams {
            let (mut c, mix, tally) = (client.clone(), mix.clone(), tally.clone());
            let id = args.callers + stream;
            tasks.push(tokio::spawn(async move {
                let mut n = 0u64;
                while Instant::now() < end {
                    // A stream of 20 frames at a time, then a fresh one.
                    let frames: Vec<_> = (n..n + 20).map(|k| mix.request(id, k)).collect();
                    let intended: Vec<bool> = frames.iter().map(|f| f.1).collect();
                    n += 20;
                    let sent = futures::stream::iter(frames.into_iter().map(|f| f.0));
                    match c.estimate_stream(sent).await {
                        Ok(answers) => {
                            let mut answers = answers.into_inner().enumerate();
                            while let Some((i, answer)) = answers.next().await {
                                let code = match answer {
                                    Ok(r) => r.error.map_or(tonic::Code::Ok, |e| tonic::Code::from_i32(e.code)),
                                    Err(s) => s.code(),
                                };
                                tally.lock().expect("tally").record(code, intended.get(i).copied().unwrap_or(false));
                            }
                        }
                        Err(s) => tally.lock().expect("tally").record(s.code(), false),
                    }
                }
            }));
        }
        if let Some(pid) = args.server_pid {
            let samples = samples.clone();
            let every = Duration::from_secs_f64(args.sample_s);
            tasks.push(tokio::spawn(async move {
                while Instant::now() < end {
                    if let Some(s) = sample(pid, start) {
                        samples.lock().expect("samples").push(s);
                    }
                    tokio::time::sleep(every).await;
                }
            }));
        }
        for task in tasks {
            task.await.context("a soak task panicked")?;
        }
        anyhow::Ok(())
    })?;

    let tally = tally.lock().expect("tally");
    for (outcome, n) in &tally.by_outcome {
        println!("  {outcome:<28} {n}");
    }
    let samples = samples.lock().expect("samples");
    if let (Some(first), Some(last)) = (samples.first(), samples.last()) {
        // One sample lands inside a large request or between two: the drift compares the medians
        // of a window just after the warm-up and of the same window at the end.
        let window_s = 60f64.min((last.at_s - args.warmup_s) / 3.0).max(args.sample_s);
        let median = |from: f64, to: f64| {
            let mut v: Vec<u64> = samples.iter().filter(|s| s.at_s >= from && s.at_s < to).map(|s| s.rss).collect();
            v.sort_unstable();
            v.get(v.len() / 2).copied()
        };
        let settled: Vec<(f64, f64)> = samples.iter().filter(|s| s.at_s >= args.warmup_s).map(|s| (s.at_s, s.rss as f64)).collect();
        let trend = trend_share(&settled);
        let early = median(args.warmup_s, args.warmup_s + window_s).unwrap_or(first.rss);
        let late = median(last.at_s - window_s, f64::INFINITY).unwrap_or(last.rss);
        let peak = samples.iter().max_by_key(|s| s.rss).expect("a sample");
        let (fd_min, fd_max) = samples.iter().fold((usize::MAX, 0), |(lo, hi), s| (lo.min(s.fds), hi.max(s.fds)));
        let mb = |b: u64| b as f64 / 1e6;
        println!(
            "  RSS: start {:.0} MB; after the {:.0} s warm-up: drift {} over {:.0} s (least-squares trend / mean); \
             median of the first {window_s:.0} s {:.0} MB, of the last {window_s:.0} s {:.0} MB; peak {:.0} MB at {:.0} s",
            mb(first.rss),
            args.warmup_s,
            trend.map_or_else(|| "n/a".to_string(), |(share, _)| format!("{:+.1} %", share * 100.0)),
            trend.map_or(0.0, |(_, span)| span),
            mb(early),
            mb(late),
            mb(peak.rss),
            peak.at_s,
        );
        println!("  largest request of the mix: {:.0} MB estimated (README § Memory: the peak stays under base + workers × that + --sgm-workspace-budget + messages in flight)", mb(mix.largest_estimate()));
        let minutes: Vec<String> = (0..)
            .map(|m| median(m as f64 * 60.0, (m + 1) as f64 * 60.0))
            .take_while(Option::is_some)
            .map(|v| format!("{:.0}", mb(v.expect("taken while some"))))
            .collect();
        println!("  RSS median by minute, MB: {}", minutes.join(" "));
        println!("  file descriptors: {fd_min} … {fd_max}");
    }
    anyhow::ensure!(tally.unexpected == 0, "{} calls failed other than as intended", tally.unexpected);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::trend_share;

    #[test]
    fn the_trend_sees_a_steady_rise_and_not_a_swing() {
        // 10 % over the run, under a swing of ±20 % that repeats.
        let rising: Vec<(f64, f64)> = (0..600).map(|t| (t as f64, 100.0 + 10.0 * t as f64 / 599.0 + if t % 20 < 10 { 20.0 } else { -20.0 })).collect();
        let (share, span) = trend_share(&rising).unwrap();
        assert!((share - 0.095).abs() < 0.025, "{share}");
        assert_eq!(span, 599.0);
        let flat: Vec<(f64, f64)> = (0..600).map(|t| (t as f64, 300.0 + if t % 37 < 5 { 150.0 } else { 0.0 })).collect();
        assert!(trend_share(&flat).unwrap().0.abs() < 0.02);
        assert!(trend_share(&flat[..2]).is_none());
    }
}
