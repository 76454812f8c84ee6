//! `panodepth bench pipeline`: where the time of one fused estimate goes, and whether the network
//! and SGM really overlap. Runs, interleaved in one process on the same synthetic pair: network
//! alone, SGM alone, and the fused pipeline (both concurrently + fusion), and prints the medians
//! with `fused / max(network, sgm)` and `fused / (network + sgm)`, and the same ratios for the
//! concurrent section alone (the fused run up to its fusion stage: ≈ 1 × max when they overlap).
//! With `--top-rotation` or `--baseline-direction`, SGM on a pair of a turned top camera or a tilted
//! baseline too: the cost of rectification.

use std::path::PathBuf;

use anyhow::bail;
use panocore::pair::StereoPair;
use panocore::geometry::{Equirect, VerticalRig};
use panocore::rig::Rotation;
use panocore::synth::{Preset, Scene, render_view, render_view_rotated};

use panodepth::inference::{Device, Engine, EngineConfig};
use panodepth::pipeline::{Mode, Pipeline, PipelineConfig, Rig};
use clap::builder::TypedValueParser;
use panocore::stats::median;
use panocore::sgm::{Search, SgmParams};

use super::rig_args::{parse_direction, parse_rotation};

#[derive(clap::Args, Debug)]
pub struct PipelineBenchArgs {
    /// ONNX model (any exported PadeNet; weights do not change the timing).
    #[arg(long, default_value = panodepth::DEFAULT_MODEL)]
    pub model: PathBuf,
    /// Input width (height = width / 2); the network runs at the model's native size.
    #[arg(long, default_value_t = 512)]
    pub width: usize,
    #[arg(long, default_value_t = Device::Auto, value_parser = super::choice_parser::<Device>())]
    pub device: Device,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 1)]
    pub ort_threads: usize,
    /// SGM pool threads.
    #[arg(long, default_value_t = 1)]
    pub sgm_threads: usize,
    /// SGM disparity search: `pyramid` (coarse to fine, per-pixel bands) or `full` (every pixel over the whole range).
    #[arg(long, default_value_t = SgmParams::default().search, value_parser = clap::builder::PossibleValuesParser::new(["pyramid", "full"]).map(|s| s.parse::<Search>().unwrap()))]
    pub search: Search,
    /// Timed runs of each kind (interleaved).
    #[arg(long, default_value_t = 15)]
    pub repeat: usize,
    /// Also time SGM on the pair rendered with the top camera turned by YAW,PITCH,ROLL degrees,
    /// through a rig with that rotation (rectification included), interleaved with the others.
    #[arg(long, value_parser = parse_rotation, allow_negative_numbers = true)]
    pub top_rotation: Option<Rotation>,
    /// Also time SGM on the pair rendered with the top camera along X,Y,Z from the bottom one (a
    /// tilted baseline: both images resampled, SGM's maps brought back), with `--top-rotation`
    /// if given.
    #[arg(long, value_parser = parse_direction, allow_negative_numbers = true)]
    pub baseline_direction: Option<[f64; 3]>,
}

pub fn run(args: PipelineBenchArgs) -> anyhow::Result<()> {
    if args.width < 64 || args.width % 2 != 0 || args.repeat == 0 {
        bail!("--width must be even and ≥ 64, --repeat ≥ 1");
    }
    let engine = Engine::load(&args.model, &EngineConfig { device: args.device, sessions: 1, intra_threads: args.ort_threads })?;
    engine.warm_up()?;
    let contract = engine.contract().clone();
    let provider = engine.provider().name();
    let pipeline = Pipeline::new(engine, PipelineConfig { sgm_threads: args.sgm_threads, sgm: SgmParams { search: args.search, ..SgmParams::default() }, ..PipelineConfig::default() })?;
    let size = Equirect::with_height(args.width / 2);
    let scene = Scene::generate(Preset::Standard, 7, 0);
    let b = Preset::Standard.default_baseline_m();
    let bottom = render_view(&scene, size, [0.0; 3]).color;
    let top = render_view(&scene, size, VerticalRig::new(b).top_centre()).color;
    let rig = Rig::new(b, Rig::DEFAULT_MIN_DEPTH_M)?;
    let turned = if args.top_rotation.is_some() || args.baseline_direction.is_some() {
        let r = args.top_rotation.unwrap_or(Rotation::IDENTITY);
        let turned = rig.with_top_rotation(r).with_baseline_direction(args.baseline_direction.unwrap_or(panocore::rig::VERTICAL))?;
        let top = render_view_rotated(&scene, size, turned.top_centre(), Some(&r)).color;
        Some((top, turned))
    } else {
        None
    };

    let (mut net, mut sgm, mut fused, mut overlapped, mut fusion) = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut sgm_turned, mut rectify) = (Vec::new(), Vec::new());
    pipeline.estimate(StereoPair::new(&top, &bottom)?, &rig, Mode::Fused)?; // warm the SGM workspace
    if let Some((top, rig)) = &turned {
        pipeline.estimate(StereoPair::new(top, &bottom)?, rig, Mode::Sgm)?; // and the rectification map
    }
    for _ in 0..args.repeat {
        if let Some((top, rig)) = &turned {
            let t = pipeline.estimate(StereoPair::new(top, &bottom)?, rig, Mode::Sgm)?.timings;
            sgm_turned.push(t.total_ms);
            rectify.push(t.rectify_ms);
        }
        net.push(pipeline.estimate(StereoPair::new(&top, &bottom)?, &rig, Mode::Network)?.timings.total_ms);
        sgm.push(pipeline.estimate(StereoPair::new(&top, &bottom)?, &rig, Mode::Sgm)?.timings.total_ms);
        let t = pipeline.estimate(StereoPair::new(&top, &bottom)?, &rig, Mode::Fused)?.timings;
        fused.push(t.total_ms);
        // The concurrent section alone: everything before the fusion stage starts.
        overlapped.push(t.total_ms - t.fusion_ms);
        fusion.push(t.fusion_ms);
    }
    let (n, s, f) = (median(&mut net), median(&mut sgm), median(&mut fused));
    let (o, fu) = (median(&mut overlapped), median(&mut fusion));
    println!(
        "model {} {}×{} on {provider} ({} ORT threads), SGM on {} threads, input {}×{}, {} runs each",
        contract.model_name, contract.native_width, contract.native_height, args.ort_threads, args.sgm_threads,
        size.width(), size.height(), args.repeat
    );
    println!("network_ms_median={n:.1}");
    println!("sgm_ms_median={s:.1}");
    println!("fused_ms_median={f:.1}");
    println!("fused_concurrent_ms_median={o:.1} (network ∥ SGM) fusion_stage_ms_median={fu:.1}");
    println!("concurrent_over_max={:.2} concurrent_over_sum={:.2}", o / n.max(s), o / (n + s));
    println!("fused_over_max={:.2} fused_over_sum={:.2}", f / n.max(s), f / (n + s));
    if let Some((_, rig)) = &turned {
        let t = median(&mut sgm_turned);
        let [y, p, r] = rig.top_rotation().degrees();
        let [dx, dy, dz] = rig.baseline_direction();
        println!(
            "sgm_turned_ms_median={t:.1} (top camera turned by {y}, {p}, {r}°, baseline along {dx:.4}, {dy:.4}, {dz:.4}) rectify_ms_median={:.2} (the rectification inside it)",
            median(&mut rectify)
        );
    }
    Ok(())
}

