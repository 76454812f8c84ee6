//! `panodepth estimate`: depth for one stereo pair, in-process (the same pipeline the service runs).

use std::path::PathBuf;

use anyhow::Context;
use panocore::pair::StereoPair;
use panocore::io;
use panocore::raster::Plane;

use panodepth::inference::{Device, Engine, EngineConfig};
use crate::output;
use panodepth::pipeline::{Mode, Pipeline, PipelineConfig, Rig};
use clap::builder::TypedValueParser;
use panocore::sgm::{Search, SgmParams};

/// Largest input accepted from disk (pixels per image), checked from the header before decoding.
const MAX_PIXELS: usize = 4096 * 2048;

/// A stereo pair on disk and its rig (shared by `estimate` and `eval-reprojection`).
#[derive(clap::Args, Debug)]
pub struct PairArgs {
    /// Top (`Up`) panorama.
    #[arg(long)]
    top: PathBuf,
    /// Bottom (`Left_Down`, reference) panorama.
    #[arg(long)]
    bottom: PathBuf,
    #[command(flatten)]
    rig: super::rig_args::RigArgs,
    /// Nearest depth SGM must resolve, in metres (sizes the disparity search).
    #[arg(long, default_value_t = Rig::DEFAULT_MIN_DEPTH_M)]
    min_depth: f64,
}

impl PairArgs {
    /// Decodes both images (sizes checked from the headers first) and returns them with the rig.
    pub fn load(&self) -> anyhow::Result<(image::RgbImage, image::RgbImage, Rig)> {
        let top = io::read_rgb(&self.top, MAX_PIXELS)?;
        let bottom = io::read_rgb(&self.bottom, MAX_PIXELS)?;
        Ok((top, bottom, self.rig.rig(self.min_depth)?))
    }
}

/// Model and compute settings of every in-process command (`estimate`, `eval`, `eval-reprojection`).
#[derive(clap::Args, Debug)]
pub struct ModelArgs {
    /// ONNX model exported by `panodepth-train export`.
    #[arg(long, env = "PANODEPTH_MODEL", default_value = panodepth::DEFAULT_MODEL)]
    model: PathBuf,
    #[arg(long, default_value_t = Device::Auto, value_parser = super::choice_parser::<Device>())]
    device: Device,
    /// Threads for ONNX Runtime and for SGM (each).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// SGM disparity search: `pyramid` (coarse to fine, per-pixel bands) or `full` (every pixel over the whole range).
    #[arg(long, default_value_t = SgmParams::default().search, value_parser = clap::builder::PossibleValuesParser::new(["pyramid", "full"]).map(|s| s.parse::<Search>().unwrap()))]
    search: Search,
}

impl ModelArgs {
    pub fn pipeline(&self) -> anyhow::Result<Pipeline> {
        let config = EngineConfig { device: self.device, sessions: 1, intra_threads: self.threads };
        let engine = Engine::load(&self.model, &config)?;
        Ok(Pipeline::new(engine, PipelineConfig { sgm_threads: self.threads, sgm: SgmParams { search: self.search, ..SgmParams::default() }, ..PipelineConfig::default() })?)
    }
}

#[derive(clap::Args, Debug)]
pub struct EstimateArgs {
    #[command(flatten)]
    pair: PairArgs,
    #[arg(long, default_value_t = Mode::Fused, value_parser = super::choice_parser::<Mode>())]
    mode: Mode,
    #[command(flatten)]
    model: ModelArgs,
    /// Output folder (created).
    #[arg(long)]
    out: PathBuf,
    /// Ask a running `panodepth serve` (e.g. http://127.0.0.1:50051, or unix:PATH for its
    /// --listen-unix socket) instead of computing in-process;
    /// the files written are the same.
    #[arg(long)]
    server: Option<String>,
    /// TLS to an https:// --server.
    #[command(flatten)]
    tls: panodepth::server::client::ClientTls,
}

pub fn run(args: EstimateArgs) -> anyhow::Result<()> {
    let (top, bottom, rig) = args.pair.load()?;
    let est = match &args.server {
        Some(url) => panodepth::server::client::estimate_blocking_with(url, &args.tls, &top, &bottom, &rig, args.mode)?,
        None => {
            anyhow::ensure!(
                args.tls.is_default(),
                "--tls-* and --auth-token-file are for --server; without --server the estimate runs in-process"
            );
            args.model.pipeline()?.estimate(StereoPair::new(&top, &bottom)?, &rig, args.mode)?
        }
    };

    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let out = |name: &str| args.out.join(name);
    output::write_npy(&out("depth.npy"), &est.depth_m)?;
    output::write_depth_png(&out("depth.png"), &est.depth_m)?;
    output::write_ply(&out("points.ply"), &est.depth_m, &bottom)?;
    let optional: [(&str, &Option<Plane<f32>>); 4] = [
        ("network_depth.npy", &est.network_depth_m),
        ("sgm_depth.npy", &est.sgm_depth_m),
        ("confidence.npy", &est.confidence),
        ("fused_confidence.npy", &est.fused_confidence),
    ];
    for (name, plane) in optional {
        if let Some(plane) = plane {
            output::write_npy(&out(name), plane)?;
        }
    }
    let t = est.timings;
    if let Some(s) = est.scale {
        println!("scale={:.4} median_network_inv={:.4} median_sgm_inv={:.4} support={}", s.scale, s.median_network_inv, s.median_sgm_inv, s.support);
    }
    if args.mode == Mode::Fused {
        println!("anchored={}", est.anchored);
    }
    println!("sgm_valid_fraction={:.3}", est.sgm_valid_fraction);
    println!("network_ms={:.1} sgm_ms={:.1} fusion_ms={:.1} total_ms={:.1}", t.network_ms, t.sgm_ms, t.fusion_ms, t.total_ms);
    Ok(())
}
