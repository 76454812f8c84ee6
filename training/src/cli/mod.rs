//! Command line of `panodepth-train`, one subcommand per concern.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use burn::config::Config;
use burn::tensor::Device;
use clap::{Args, Parser, Subcommand};

use panodepth_train::export::{self, ExportOptions};
use panodepth_train::fit::{self, AugmentConfig, Backend, FitConfig, Regimen, steady::SteadyRule};
use panodepth_train::model::{PadeNet, PadeNetConfig, Variant};

/// PADENet tooling: training, random-init weights, ONNX export, size/cost report.
#[derive(Parser, Debug)]
#[command(name = "panodepth-train", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Train with the supervised, unsupervised or fused regimen (resumes an interrupted run).
    Fit(Box<FitArgs>),
    /// Write a randomly initialised weight record (burnpack).
    Init(InitArgs),
    /// Export weights to ONNX (symbolic batch/height/width, contract in metadata_props).
    Export(ExportArgs),
    /// Print parameter count and FLOPs of a configuration at a resolution.
    Cost(CostArgs),
}

/// Which network shape: a preset, or a config JSON written by `init`.
#[derive(Args, Debug)]
struct ModelArgs {
    /// Width preset.
    #[arg(long, value_enum, default_value = "lite")]
    variant: Variant,
    /// A `PadeNetConfig` JSON (overrides --variant; `init` writes one next to the weights).
    #[arg(long)]
    config: Option<PathBuf>,
}

impl ModelArgs {
    fn resolve(&self) -> anyhow::Result<(PadeNetConfig, String)> {
        match &self.config {
            Some(path) => {
                let config = PadeNetConfig::load(path)
                    .map_err(|e| anyhow::anyhow!("{e}"))
                    .with_context(|| format!("reading config {}", path.display()))?;
                let variant = [Variant::Lite, Variant::Full]
                    .into_iter()
                    .find(|v| v.config() == config)
                    .map_or("custom", |v| v.name());
                Ok((config, variant.to_string()))
            }
            None => Ok((self.variant.config(), self.variant.name().to_string())),
        }
    }
}

#[derive(Args, Debug)]
struct InitArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Seed of the initialisation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output record (`.bpk`); its config is written beside it as `<out>.config.json`.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args, Debug)]
struct ExportArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Weight record to export (from `init` or training).
    #[arg(long, required_unless_present = "random_init", conflicts_with = "random_init")]
    weights: Option<PathBuf>,
    /// Export freshly initialised weights instead (tests, benchmarks).
    #[arg(long)]
    random_init: bool,
    /// Seed for --random-init.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output ONNX file, e.g. models/padenet-lite.onnx.
    #[arg(long)]
    out: PathBuf,
    /// Model name in the metadata (default `padenet-<variant>`).
    #[arg(long)]
    name: Option<String>,
    /// Model version in the metadata (default: this crate's version).
    #[arg(long)]
    model_version: Option<String>,
    /// Native resolution width (height = width / 2).
    #[arg(long, default_value_t = 512)]
    native_width: usize,
    /// Baseline of the training rig in metres (3D60: 0.26).
    #[arg(long, default_value_t = 0.26)]
    training_baseline_m: f32,
    /// Also output the coarser scales (inverse_depth_1_2, _1_4, _1_8).
    #[arg(long)]
    all_scales: bool,
    /// Also output pre-activations and scene_features (parity checks).
    #[arg(long)]
    debug_outputs: bool,
}

#[derive(Args, Debug)]
struct FitArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Training data (3D60 layout with split.txt, e.g. `panodepth synth` output).
    #[arg(long)]
    data: PathBuf,
    /// Validation data; default: the last --val-fraction of --data.
    #[arg(long)]
    val: Option<PathBuf>,
    /// Held-out fraction of --data when --val is not given.
    #[arg(long, default_value_t = 0.1)]
    val_fraction: f64,
    /// Regimen (the paper's best is fused).
    #[arg(long, value_enum, default_value = "fused")]
    regimen: Regimen,
    /// Epochs.
    #[arg(long, default_value_t = 20)]
    epochs: usize,
    /// Run folder (checkpoints, logs, best weights); an existing run there is resumed.
    #[arg(long)]
    out: PathBuf,
    /// Delete an existing run in --out and start over.
    #[arg(long)]
    restart: bool,
    /// Batch size.
    #[arg(long, default_value_t = 2)]
    batch_size: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Training width (height = width/2); stored images are downscaled by an integer factor.
    #[arg(long, default_value_t = 256)]
    width: usize,
    /// Seed of initialisation, data order and augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stop each epoch after this many batches (smoke runs).
    #[arg(long)]
    max_batches_per_epoch: Option<usize>,
    /// Validate on at most this many samples.
    #[arg(long)]
    max_val_samples: Option<usize>,
    /// Checkpoint every N steps (and at every epoch end).
    #[arg(long, default_value_t = 50)]
    checkpoint_every: usize,
    /// Fused regimen: steps per window of the plateau test.
    #[arg(long, default_value_t = 100)]
    steady_window: usize,
    /// Fused regimen: relative improvement between windows below which the loss is steady.
    #[arg(long, default_value_t = 0.02)]
    steady_tolerance: f64,
    /// Fused regimen: switch at the latest after this fraction of the planned steps.
    #[arg(long, default_value_t = 0.5)]
    switch_max_fraction: f64,
    /// Disable the random longitude roll.
    #[arg(long)]
    no_roll: bool,
    /// Disable the random horizontal flip.
    #[arg(long)]
    no_flip: bool,
    /// Colour jitter amplitude (0 disables).
    #[arg(long, default_value_t = 0.2)]
    jitter: f32,
    /// Training backend.
    #[arg(long, value_enum, default_value = "flex")]
    backend: Backend,
    /// Start from these weights instead of a random initialisation: a burnpack (`.bpk`) or an
    /// ONNX file written by `export`, e.g. models/padenet-lite.onnx (ignored on a resume).
    #[arg(long)]
    init_weights: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(Args, Debug)]
struct CostArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// Input width (height = width / 2).
    #[arg(long, default_value_t = 512)]
    width: usize,
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Fit(args) => fit_cmd(*args),
        Command::Init(args) => init(args),
        Command::Export(args) => export_cmd(args),
        Command::Cost(args) => cost(args),
    }
}

fn fit_cmd(args: FitArgs) -> anyhow::Result<()> {
    let (model, _) = args.model.resolve()?;
    let cfg = FitConfig {
        data: args.data,
        val: args.val,
        val_fraction: args.val_fraction,
        regimen: args.regimen,
        epochs: args.epochs,
        batch_size: args.batch_size,
        learning_rate: args.lr,
        width: args.width,
        seed: args.seed,
        max_batches_per_epoch: args.max_batches_per_epoch,
        max_val_samples: args.max_val_samples,
        checkpoint_every: args.checkpoint_every,
        steady: SteadyRule {
            window: args.steady_window,
            tolerance: args.steady_tolerance,
            max_fraction: args.switch_max_fraction,
        },
        augment: AugmentConfig { roll: !args.no_roll, flip: !args.no_flip, jitter: args.jitter },
        model,
        backend: args.backend,
        init_weights: args.init_weights,
    };
    if args.restart && args.out.exists() {
        std::fs::remove_dir_all(&args.out).with_context(|| format!("removing {}", args.out.display()))?;
    }
    let summary = fit::fit(&cfg, &args.out, !args.quiet)?;
    if let Some(step) = summary.switched_at_step {
        eprintln!("fused regimen switched to supervised at step {step}");
    }
    match &summary.best {
        Some((epoch, m)) => println!(
            "best epoch {}: val abs_rel {:.4} δ1 {:.2}% (median-scaled abs_rel {:.4} δ1 {:.2}%) · {} steps in {:.0} s · {}",
            epoch + 1,
            m.raw.abs_rel,
            100.0 * m.raw.delta1,
            m.median_scaled.abs_rel,
            100.0 * m.median_scaled.delta1,
            summary.steps,
            summary.seconds,
            summary.best_weights.display()
        ),
        None => println!("no epoch finished"),
    }
    Ok(())
}

fn build(config: &PadeNetConfig, seed: u64) -> anyhow::Result<PadeNet> {
    Ok(config.init(&Device::flex(), seed)?)
}

fn config_path(weights: &Path) -> PathBuf {
    let mut name = weights.as_os_str().to_owned();
    name.push(".config.json");
    PathBuf::from(name)
}

fn init(args: InitArgs) -> anyhow::Result<()> {
    let (config, variant) = args.model.resolve()?;
    let net = build(&config, args.seed)?;
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    net.save_weights(&args.out)?;
    let cfg = config_path(&args.out);
    config.save(&cfg).with_context(|| format!("writing {}", cfg.display()))?;
    eprintln!(
        "wrote {} ({variant}, seed {}, {} parameters) and {}",
        args.out.display(),
        args.seed,
        config.cost(256, 512).params,
        cfg.display()
    );
    Ok(())
}

fn export_cmd(args: ExportArgs) -> anyhow::Result<()> {
    let (config, variant) = match (&args.model.config, &args.weights) {
        // Prefer the config saved beside the weights, so --variant cannot silently mismatch.
        (None, Some(w)) if config_path(w).is_file() => ModelArgs {
            variant: args.model.variant,
            config: Some(config_path(w)),
        }
        .resolve()?,
        _ => args.model.resolve()?,
    };
    let net = build(&config, args.seed)?;
    let net = match &args.weights {
        Some(path) => net.load_weights(path)?,
        None => net,
    };
    if args.native_width == 0 || args.native_width % 32 != 0 {
        bail!("--native-width {} must be a non-zero multiple of 32", args.native_width);
    }
    let mut options = ExportOptions::new(&variant);
    if let Some(name) = args.name {
        options.model_name = name;
    }
    if let Some(version) = args.model_version {
        options.model_version = version;
    }
    options.native_size_hw = [args.native_width / 2, args.native_width];
    options.training_baseline_m = args.training_baseline_m;
    options.all_scales = args.all_scales;
    options.debug_outputs = args.debug_outputs;
    let model = export::to_onnx(&net, &config, &options)?;
    export::write_onnx(&model, &args.out)?;
    eprintln!("wrote {} ({}, {variant})", args.out.display(), options.model_name);
    Ok(())
}

fn cost(args: CostArgs) -> anyhow::Result<()> {
    let (config, variant) = args.model.resolve()?;
    if args.width == 0 || args.width % 32 != 0 {
        bail!("--width {} must be a non-zero multiple of 32", args.width);
    }
    let c = config.cost(args.width / 2, args.width);
    println!(
        "{variant}: {} parameters, {:.3} GMAC = {:.3} GFLOPs at {}x{}",
        c.params,
        c.macs as f64 / 1e9,
        c.flops() as f64 / 1e9,
        args.width,
        args.width / 2
    );
    Ok(())
}
