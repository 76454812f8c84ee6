//! Hand-written ONNX exporter of [`PadeNet`] (opset 17, IR 8) with symbolic `batch`, `height`
//! and `width` axes, and the serving contract recorded as `metadata_props`.
//!
//! Why not burn-onnx's `export` feature: it traced a PADENet-like net correctly, but only with
//! static shapes (a symbolic batch axis failed with `DynamicShapeLost`), and the service batches
//! requests. See `training/EXPORT.md`.
//!
//! - [`proto`]: the ONNX IR types, generated from the vendored `proto/onnx.proto`.
//! - [`graph`]: a tiny graph builder (initializers, nodes, value infos).
//! - [`padenet`]: the walk over the network's layers.
//! - [`import`]: the inverse, an exported file read back into a network (to start a run from the
//!   shipped model).

pub mod graph;
pub mod import;
pub mod padenet;
pub mod proto;

use std::path::Path;

use prost::Message;

use crate::model::{NUM_SCALES, PadeNet, PadeNetConfig, RGB_MEAN, RGB_STD, SIZE_MULTIPLE};
use graph::{Dim, GraphBuilder, float_value_info};
use proto::{ModelProto, OperatorSetIdProto, StringStringEntryProto};

/// ONNX opset of the graph (Shape's `start` attribute needs ≥ 15).
pub const OPSET: i64 = 17;
/// ONNX IR version matching [`OPSET`].
pub const IR_VERSION: i64 = 8;
/// Version of the metadata contract below; bump when a key changes meaning.
pub const CONTRACT_VERSION: &str = "1";
/// Name of the graph input.
pub const INPUT_NAME: &str = "rgb";
/// Name of the finest inverse-depth output (what the service reads).
pub const OUTPUT_NAME: &str = "inverse_depth";
/// Unit of the inverse-depth outputs.
pub const OUTPUT_UNIT: &str = "inverse_depth_per_m";
/// Name of the debug output with the scene-module features.
pub const SCENE_FEATURES_NAME: &str = "scene_features";

/// What to write besides the weights.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// Model name recorded in the metadata (e.g. `padenet-lite`).
    pub model_name: String,
    /// Model version recorded in the metadata.
    pub model_version: String,
    /// Width preset (`lite`, `full`, `custom`).
    pub variant: String,
    /// Native (training) resolution `[height, width]`; the service resizes inputs to it.
    pub native_size_hw: [usize; 2],
    /// Camera baseline of the training data in metres (3D60: 0.26 m).
    pub training_baseline_m: f32,
    /// Also output the coarser scales (`inverse_depth_1_2`, `_1_4`, `_1_8`).
    pub all_scales: bool,
    /// Also output the pre-activations (`pre_activation`, `pre_activation_1_2`, …) and
    /// `scene_features`, for the parity test.
    pub debug_outputs: bool,
}

impl ExportOptions {
    /// Defaults for a variant: native 512×256, 3D60's 0.26 m baseline, finest output only.
    pub fn new(variant: &str) -> Self {
        Self {
            model_name: format!("padenet-{variant}"),
            model_version: env!("CARGO_PKG_VERSION").to_string(),
            variant: variant.to_string(),
            native_size_hw: [256, 512],
            training_baseline_m: 0.26,
            all_scales: false,
            debug_outputs: false,
        }
    }
}

/// Errors of the exporter.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A layer setting the exporter does not translate.
    #[error("cannot export: {0}")]
    Unsupported(String),
    /// A weight tensor could not be read.
    #[error("cannot read weights: {0}")]
    Weights(String),
    /// Options that make no valid contract.
    #[error("invalid export options: {0}")]
    Options(String),
    /// Writing the file failed.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The output file.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Builds the ONNX model of `net` (whose configuration is `config`, recorded in the metadata).
///
/// # Errors
/// [`ExportError`] for an untranslatable layer, unreadable weights or bad options.
pub fn to_onnx(
    net: &PadeNet,
    config: &PadeNetConfig,
    options: &ExportOptions,
) -> Result<ModelProto, ExportError> {
    let [native_h, native_w] = options.native_size_hw;
    if native_h == 0 || native_h % SIZE_MULTIPLE != 0 || native_w % SIZE_MULTIPLE != 0 {
        return Err(ExportError::Options(format!(
            "native size {native_w}×{native_h} must be non-zero multiples of {SIZE_MULTIPLE}"
        )));
    }
    let wanted = |name: &str| -> bool {
        name == OUTPUT_NAME
            || (options.all_scales && name.starts_with("inverse_depth_"))
            || (options.debug_outputs
                && (name == SCENE_FEATURES_NAME || name.starts_with("pre_activation")))
    };
    let mut g = GraphBuilder::default();
    let tensors = padenet::emit(&mut g, net, INPUT_NAME, |name| {
        wanted(name).then(|| name.to_string())
    })?;

    let image_dims = [Dim::Param("batch"), Dim::Value(1), Dim::Param("height"), Dim::Param("width")];
    let unknown_map = [Dim::Param("batch"), Dim::Value(1), Dim::Unknown, Dim::Unknown];
    let mut outputs = vec![float_value_info(OUTPUT_NAME, &image_dims)];
    if options.all_scales {
        for name in &tensors.inverse_depth[..NUM_SCALES - 1] {
            outputs.push(float_value_info(name, &unknown_map));
        }
    }
    if options.debug_outputs {
        outputs.push(float_value_info(&tensors.pre_activation[NUM_SCALES - 1], &image_dims));
        for name in &tensors.pre_activation[..NUM_SCALES - 1] {
            outputs.push(float_value_info(name, &unknown_map));
        }
        let scene_dims = [Dim::Param("batch"), Dim::Unknown, Dim::Unknown, Dim::Unknown];
        outputs.push(float_value_info(&tensors.scene_features, &scene_dims));
    }
    let input_dims = [Dim::Param("batch"), Dim::Value(3), Dim::Param("height"), Dim::Param("width")];

    let graph = proto::GraphProto {
        name: Some(options.model_name.clone()),
        node: g.nodes,
        initializer: g.initializers,
        input: vec![float_value_info(INPUT_NAME, &input_dims)],
        output: outputs,
        ..Default::default()
    };
    Ok(ModelProto {
        ir_version: Some(IR_VERSION),
        opset_import: vec![OperatorSetIdProto {
            domain: Some(String::new()),
            version: Some(OPSET),
        }],
        producer_name: Some("panodepth-train".into()),
        producer_version: Some(env!("CARGO_PKG_VERSION").into()),
        model_version: Some(1),
        doc_string: Some(
            "PADENet (Zhou, Yang, Wang 2021): RGB equirectangular panorama -> inverse depth (1/m)"
                .into(),
        ),
        graph: Some(graph),
        metadata_props: metadata(net, config, options)
            .into_iter()
            .map(|(key, value)| StringStringEntryProto {
                key: Some(key.to_string()),
                value: Some(value),
            })
            .collect(),
        ..Default::default()
    })
}

/// The serving contract, as `(key, value)` pairs (documented in `training/EXPORT.md`).
pub fn metadata(
    net: &PadeNet,
    config: &PadeNetConfig,
    options: &ExportOptions,
) -> Vec<(&'static str, String)> {
    let [native_h, native_w] = options.native_size_hw;
    let list = |v: &[f32]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(",");
    vec![
        ("panodepth.contract_version", CONTRACT_VERSION.into()),
        ("model_name", options.model_name.clone()),
        ("model_version", options.model_version.clone()),
        ("model_variant", options.variant.clone()),
        ("input_name", INPUT_NAME.into()),
        ("input_shape", "[batch,3,height,width]".into()),
        ("input_layout", "NCHW".into()),
        ("input_dtype", "float32".into()),
        ("input_channels", "RGB".into()),
        ("input_normalisation", "rgb_u8/255 (range [0,1]); mean/std applied inside the graph".into()),
        ("input_internal_mean", list(&RGB_MEAN)),
        ("input_internal_std", list(&RGB_STD)),
        ("input_size_multiple", SIZE_MULTIPLE.to_string()),
        ("native_width", native_w.to_string()),
        ("native_height", native_h.to_string()),
        ("output_name", OUTPUT_NAME.into()),
        ("output_shape", "[batch,1,height,width]".into()),
        ("output_unit", OUTPUT_UNIT.into()),
        ("max_inverse_depth_per_m", net.max_inverse_depth_per_m.to_string()),
        ("training_baseline_m", options.training_baseline_m.to_string()),
        ("config_json", config.to_string()),
    ]
}

/// Serialises `model` to `path` (creating the parent folder).
///
/// # Errors
/// [`ExportError::Io`] naming the file.
pub fn write_onnx(model: &ModelProto, path: &Path) -> Result<(), ExportError> {
    let io = |source| ExportError::Io {
        path: path.to_owned(),
        source,
    };
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io)?;
    }
    std::fs::write(path, model.encode_to_vec()).map_err(io)
}
