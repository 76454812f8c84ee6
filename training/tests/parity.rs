//! burn forward vs ONNX Runtime forward of the exported graph: pre-activations and scene-module
//! features within 1e-4, a symbolic batch (and size) axis, the metadata contract, and a
//! negative control showing the comparison catches swapped dilation axes.
//!
//! Needs the ONNX Runtime library (`scripts/fetch-onnxruntime.sh`; `.cargo/config.toml` points
//! `ORT_DYLIB_PATH` at it for `cargo test`).
//!
//! The latency benchmark is `#[ignore]`d (ORT does the work, so the test profile is enough):
//! `cargo test -p panodepth-train --test
//! parity -- --ignored --nocapture ort_latency`.

use std::collections::HashMap;
use std::sync::OnceLock;
use std::time::Instant;

use burn::config::Config;
use burn::tensor::{Device, Tensor, TensorData};
use ort::session::Session;
use ort::value::TensorRef;
use prost::Message;

use panodepth_train::export::proto::attribute_proto::AttributeType;
use panodepth_train::export::{self, ExportOptions};
use panodepth_train::model::{PadeNet, PadeNetConfig, PadeNetOutput};

const TOLERANCE: f32 = 1e-4;

fn pseudo_random(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect()
}

fn build(config: &PadeNetConfig, seed: u64) -> PadeNet {
    config.init(&Device::flex(), seed).unwrap()
}

fn debug_options() -> ExportOptions {
    let mut options = ExportOptions::new("test");
    options.all_scales = true;
    options.debug_outputs = true;
    options
}

fn onnx_bytes(net: &PadeNet, config: &PadeNetConfig, options: &ExportOptions) -> Vec<u8> {
    export::to_onnx(net, config, options).unwrap().encode_to_vec()
}

/// ONNX Runtime allows one environment per process: the tests share it.
fn environment() -> &'static ort::environment::Environment {
    static ENV: OnceLock<ort::environment::Environment> = OnceLock::new();
    ENV.get_or_init(|| ort::init().build().expect("ONNX Runtime (run scripts/fetch-onnxruntime.sh)"))
}

fn session(bytes: &[u8], threads: usize) -> Session {
    Session::builder(environment())
        .unwrap()
        .with_intra_threads(threads)
        .unwrap()
        .commit_from_memory(bytes)
        .unwrap()
}

/// Runs the session and returns every output as (shape, values).
fn run_ort(session: &mut Session, dims: [usize; 4], data: &[f32]) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let input = TensorRef::from_array_view((dims, data)).unwrap();
    let outputs = session.run(ort::inputs!["rgb" => input]).unwrap();
    outputs
        .iter()
        .map(|(name, value)| {
            let (shape, v) = value.try_extract_tensor::<f32>().unwrap();
            let shape = shape.iter().map(|&d| d as usize).collect();
            (name.to_string(), (shape, v.to_vec()))
        })
        .collect()
}

fn burn_forward(net: &PadeNet, dims: [usize; 4], data: &[f32]) -> PadeNetOutput {
    let x = Tensor::<4>::from_data(TensorData::new(data.to_vec(), dims), &Device::flex());
    net.forward(x)
}

fn flat(t: &Tensor<4>) -> (Vec<usize>, Vec<f32>) {
    (t.dims().to_vec(), t.to_data().try_into_vec_as::<f32>().unwrap())
}

fn max_abs_diff(a: &(Vec<usize>, Vec<f32>), b: &(Vec<usize>, Vec<f32>), what: &str) -> f32 {
    assert_eq!(a.0, b.0, "{what}: shapes differ");
    a.1.iter().zip(&b.1).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Max abs diff per compared tensor (burn vs ORT), for every debug output.
fn parity(net: &PadeNet, config: &PadeNetConfig, dims: [usize; 4], seed: u64) -> Vec<(String, f32)> {
    let data = pseudo_random(dims.iter().product(), seed);
    let mut s = session(&onnx_bytes(net, config, &debug_options()), 2);
    let ort = run_ort(&mut s, dims, &data);
    let burn = burn_forward(net, dims, &data);
    let suffix = ["_1_8", "_1_4", "_1_2", ""];
    let mut diffs = vec![(
        "scene_features".to_string(),
        max_abs_diff(&flat(&burn.scene_features), &ort["scene_features"], "scene_features"),
    )];
    for (l, sfx) in suffix.iter().enumerate() {
        for (name, t) in [("pre_activation", &burn.pre_activation[l]), ("inverse_depth", &burn.inverse_depth[l])] {
            let key = format!("{name}{sfx}");
            diffs.push((key.clone(), max_abs_diff(&flat(t), &ort[&key], &key)));
        }
    }
    diffs
}

fn assert_parity(diffs: &[(String, f32)], label: &str) {
    eprintln!("{label}: {diffs:?}");
    for (name, d) in diffs {
        assert!(*d <= TOLERANCE, "{label}: {name} differs by {d} > {TOLERANCE}");
    }
}

#[test]
fn tiny_network_matches_burn_at_batch_2() {
    let config = PadeNetConfig::tiny();
    let net = build(&config, 21);
    assert_parity(&parity(&net, &config, [2, 3, 32, 64], 5), "tiny 64x32 batch 2");
}

#[test]
fn lite_network_matches_burn() {
    let config = PadeNetConfig::lite();
    let net = build(&config, 22);
    assert_parity(&parity(&net, &config, [1, 3, 64, 128], 6), "lite 128x64 batch 1");
}

#[test]
fn symbolic_batch_and_size_axes() {
    let config = PadeNetConfig::tiny();
    let net = build(&config, 23);
    let mut options = ExportOptions::new("test");
    options.native_size_hw = [32, 64];
    let mut s = session(&onnx_bytes(&net, &config, &options), 2);
    let (h, w) = (32, 64);
    let a = pseudo_random(3 * h * w, 1);
    let b = pseudo_random(3 * h * w, 2);
    let single_a = run_ort(&mut s, [1, 3, h, w], &a);
    let single_b = run_ort(&mut s, [1, 3, h, w], &b);
    let both = run_ort(&mut s, [2, 3, h, w], &[a.clone(), b].concat());
    assert_eq!(both.len(), 1, "only `inverse_depth` without debug outputs");
    let (shape, values) = &both["inverse_depth"];
    assert_eq!(shape, &[2, 1, h, w]);
    let n = h * w;
    let first = (vec![1, 1, h, w], values[..n].to_vec());
    let second = (vec![1, 1, h, w], values[n..].to_vec());
    assert!(max_abs_diff(&first, &single_a["inverse_depth"], "batch item 0") < 1e-5);
    assert!(max_abs_diff(&second, &single_b["inverse_depth"], "batch item 1") < 1e-5);
    // The two images differ, so the batch items must too (a broken batch axis repeating item
    // 0 would pass the checks above only if they did not).
    assert!(max_abs_diff(&first, &second, "items") > 1e-3);
    // Another size from the same file (height/width are symbolic too), batch 3.
    let big = pseudo_random(3 * 3 * 64 * 128, 3);
    assert_eq!(run_ort(&mut s, [3, 3, 64, 128], &big)["inverse_depth"].0, [3, 1, 64, 128]);
}

#[test]
fn metadata_contract_is_present() {
    let config = PadeNetConfig::lite();
    let net = build(&config, 24);
    let mut options = ExportOptions::new("lite");
    options.model_version = "7.1".into();
    let s = session(&onnx_bytes(&net, &config, &options), 1);
    let meta = s.metadata().unwrap();
    let get = |k: &str| meta.custom(k).unwrap_or_else(|| panic!("metadata key {k} missing"));
    assert_eq!(get("panodepth.contract_version"), export::CONTRACT_VERSION);
    assert_eq!(get("model_name"), "padenet-lite");
    assert_eq!(get("model_version"), "7.1");
    assert_eq!(get("model_variant"), "lite");
    assert_eq!(get("input_name"), "rgb");
    assert_eq!(get("input_layout"), "NCHW");
    assert!(get("input_normalisation").contains("/255"));
    assert_eq!(get("output_name"), "inverse_depth");
    assert_eq!(get("output_unit"), "inverse_depth_per_m");
    assert_eq!(get("native_width"), "512");
    assert_eq!(get("native_height"), "256");
    assert_eq!(get("training_baseline_m"), "0.26");
    assert_eq!(get("max_inverse_depth_per_m"), "10");
    assert_eq!(get("input_size_multiple"), "16");
    let json = get("config_json");
    let parsed = PadeNetConfig::load_binary(json.as_bytes()).unwrap();
    assert_eq!(parsed, config);
    let input = &s.inputs()[0];
    assert_eq!(input.name(), "rgb");
    assert_eq!(s.outputs().len(), 1);
    assert_eq!(s.outputs()[0].name(), "inverse_depth");
}

/// Negative control: the same weights with the vertical and horizontal dilation (and padding)
/// of the last dilated branch swapped must fail the scene-feature comparison — otherwise the
/// parity test could not detect an axis mix-up in the exporter.
#[test]
fn parity_detects_swapped_dilation_axes() {
    let config = PadeNetConfig::tiny();
    let net = build(&config, 25);
    let mut model = export::to_onnx(&net, &config, &debug_options()).unwrap();
    let graph = model.graph.as_mut().unwrap();
    let node = graph
        .node
        .iter_mut()
        .find(|n| n.input.get(1).is_some_and(|w| w == "scene.dilated.2.weight"))
        .unwrap();
    let mut swapped = 0;
    for a in &mut node.attribute {
        if a.r#type == Some(AttributeType::Ints as i32) && matches!(a.name.as_deref(), Some("dilations" | "pads")) {
            a.ints.swap(0, 1);
            if a.ints.len() == 4 {
                a.ints.swap(2, 3);
            }
            swapped += 1;
        }
    }
    assert_eq!(swapped, 2);
    assert_eq!(config.dilations_vh[2], [2, 6], "test assumes an asymmetric last branch");
    let dims = [1, 3, 32, 64];
    let data = pseudo_random(3 * 32 * 64, 8);
    let mut s = session(&model.encode_to_vec(), 2);
    let ort = run_ort(&mut s, dims, &data);
    let burn = burn_forward(&net, dims, &data);
    let d = max_abs_diff(&flat(&burn.scene_features), &ort["scene_features"], "scene_features");
    assert!(d > 10.0 * TOLERANCE, "swapped dilations moved scene features by only {d}");
}


/// ONNX Runtime CPU latency at the native 512×256, batch 1, 2 intra-op threads. Prints the wall
/// time and, because a shared machine inflates wall time, the CPU time per run / 2 with
/// spinning off (what 2 uncontended cores would take at perfect 2-thread scaling). The lite
/// variant is also timed with ONNX Runtime's default intra-op spinning (what the service uses),
/// which trades CPU for lower wall time on a quiet machine.
#[test]
#[ignore = "benchmark: run with -- --ignored --nocapture"]
fn ort_latency() {
    let cases = [("lite", PadeNetConfig::lite(), false), ("lite", PadeNetConfig::lite(), true), ("full", PadeNetConfig::full(), false)];
    for (name, config, spinning) in cases {
        let net = build(&config, 26);
        let bytes = onnx_bytes(&net, &config, &ExportOptions::new(name));
        let mut s = Session::builder(environment())
            .unwrap()
            .with_intra_threads(2)
            .unwrap()
            .with_intra_op_spinning(spinning)
            .unwrap()
            .commit_from_memory(&bytes)
            .unwrap();
        let dims = [1, 3, 256, 512];
        let data = pseudo_random(3 * 256 * 512, 9);
        let runs = if name == "lite" { 40 } else { 5 };
        for _ in 0..3 {
            run_ort(&mut s, dims, &data);
        }
        let cpu0 = panocore::stats::process_cpu_ns();
        let mut times: Vec<f64> = (0..runs)
            .map(|_| {
                let t = Instant::now();
                run_ort(&mut s, dims, &data);
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        let cpu_per_run = (panocore::stats::process_cpu_ns() - cpu0) as f64 / 1e6 / runs as f64;
        times.sort_by(f64::total_cmp);
        let cost = config.cost(256, 512);
        println!(
            "ORT CPU {name} (spinning {spinning}): wall median {:.1} ms, min {:.1} ms; CPU {:.1} ms/run (/2 = {:.1} ms) \
             over {runs} runs (512x256, batch 1, 2 threads); {} params, {:.2} GFLOPs, {:.1} MB onnx",
            times[runs / 2],
            times[0],
            cpu_per_run,
            cpu_per_run / 2.0,
            cost.params,
            cost.flops() as f64 / 1e9,
            bytes.len() as f64 / 1e6
        );
    }
}
