//! Walks a [`PadeNet`] layer by layer and emits the same computation as ONNX nodes. Every
//! weight is read from the burn module itself, so the graph cannot drift from the network:
//! the parity test (`tests/parity.rs`) checks the two forward passes against each other.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::Tensor;

use super::ExportError;
use super::graph::{Attr, GraphBuilder};
use crate::model::{NUM_SCALES, PadeNet, RGB_MEAN, RGB_STD};

/// Names of the tensors the graph produces, coarse to fine where per scale.
pub struct GraphTensors {
    /// Inverse depth per scale (index 3 = input resolution).
    pub inverse_depth: Vec<String>,
    /// Pre-activation per scale.
    pub pre_activation: Vec<String>,
    /// Concatenated scene-module branches.
    pub scene_features: String,
}

fn values<const D: usize>(t: Tensor<D>) -> Result<(Vec<usize>, Vec<f32>), ExportError> {
    let dims = t.dims().to_vec();
    let data = t
        .into_data()
        .try_into_vec_as::<f32>()
        .map_err(|e| ExportError::Weights(format!("{e:?}")))?;
    Ok((dims, data))
}

/// Emits `Conv` for a burn `Conv2d` (weights `[out, in, kh, kw]` are the same layout in both).
fn conv(g: &mut GraphBuilder, x: &str, layer: &Conv2d, name: &str) -> Result<String, ExportError> {
    let (wd, w) = values(layer.weight.val())?;
    let weight = g.init_f32(&format!("{name}.weight"), &wd, &w);
    let mut inputs = vec![x.to_string(), weight];
    if let Some(bias) = &layer.bias {
        let (bd, b) = values(bias.val())?;
        inputs.push(g.init_f32(&format!("{name}.bias"), &bd, &b));
    }
    // ONNX pads are [top, left, bottom, right], burn's Explicit is (top, left, bottom, right).
    let pads = match layer.padding {
        PaddingConfig2d::Explicit(top, left, bottom, right) => [top, left, bottom, right],
        PaddingConfig2d::Valid => [0, 0, 0, 0],
        PaddingConfig2d::Same => {
            return Err(ExportError::Unsupported(format!(
                "{name}: `Same` padding (PADENet layers use explicit padding)"
            )));
        }
    };
    if layer.groups != 1 {
        return Err(ExportError::Unsupported(format!("{name}: grouped convolution")));
    }
    let ints = |v: &[usize]| Attr::Ints(v.iter().map(|&x| x as i64).collect());
    let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
    Ok(g.node(
        "Conv",
        &inputs,
        None,
        vec![
            ("kernel_shape", ints(&layer.kernel_size)),
            ("strides", ints(&layer.stride)),
            ("dilations", ints(&layer.dilation)),
            ("pads", ints(&pads)),
            ("group", Attr::Int(1)),
        ],
    ))
}

fn relu(g: &mut GraphBuilder, x: &str) -> String {
    g.node("Relu", &[x], None, vec![])
}

fn conv_relu(
    g: &mut GraphBuilder,
    x: &str,
    layer: &Conv2d,
    name: &str,
) -> Result<String, ExportError> {
    let y = conv(g, x, layer, name)?;
    Ok(relu(g, &y))
}

/// Adds PADENet's nodes reading from the graph input `input`. `names` gives the output names
/// to use for the finest inverse depth and, where wanted, the other tensors.
pub fn emit(
    g: &mut GraphBuilder,
    net: &PadeNet,
    input: &str,
    output_name: impl Fn(&str) -> Option<String>,
) -> Result<GraphTensors, ExportError> {
    // Normalisation, as `encoder::normalise`.
    let mean = g.init_f32("rgb_mean", &[1, 3, 1, 1], &RGB_MEAN);
    let std = g.init_f32("rgb_std", &[1, 3, 1, 1], &RGB_STD);
    let centred = g.node("Sub", &[input, &mean], None, vec![]);
    let mut x = g.node("Div", &[&centred, &std], None, vec![]);

    // Encoder.
    let pool = &net.encoder.pool;
    let mut skips = Vec::new();
    for (s, stage) in net.encoder.stages.iter().enumerate() {
        if s > 0 {
            let ints = |v: &[usize]| Attr::Ints(v.iter().map(|&x| x as i64).collect());
            x = g.node(
                "MaxPool",
                &[&x],
                None,
                vec![("kernel_shape", ints(&pool.kernel_size)), ("strides", ints(&pool.stride))],
            );
        }
        for (c, layer) in stage.convs.iter().enumerate() {
            x = conv_relu(g, &x, layer, &format!("encoder.stages.{s}.convs.{c}"))?;
        }
        if s < 4 {
            skips.push(x.clone());
        }
    }

    // Scene Understanding Module.
    let scene = &net.scene;
    let pooled = g.node("GlobalAveragePool", &[&x], None, vec![]);
    let flat = g.node("Flatten", &[&pooled], None, vec![("axis", Attr::Int(1))]);
    let (wd, w) = values(scene.global_fc.weight.val())?;
    let fc_w = g.init_f32("scene.global_fc.weight", &wd, &w);
    let mut gemm_inputs = vec![flat, fc_w];
    if let Some(bias) = &scene.global_fc.bias {
        let (bd, b) = values(bias.val())?;
        gemm_inputs.push(g.init_f32("scene.global_fc.bias", &bd, &b));
    }
    let gemm_inputs: Vec<&str> = gemm_inputs.iter().map(String::as_str).collect();
    // burn's Linear stores W as [in, out] (y = x·W + b): Gemm without transposition.
    let fc = g.node("Gemm", &gemm_inputs, None, vec![]);
    let fc = relu(g, &fc);
    let axes = g.init_i64("unsqueeze_axes_2_3", &[2], &[2, 3]);
    let fc = g.node("Unsqueeze", &[&fc, &axes], None, vec![]);
    // Tile over the map: Expand to [1, 1, h, w] broadcasts [N, g, 1, 1] to [N, g, h, w]; h and
    // w come from the feature map at run time, so the graph stays size-agnostic.
    let hw = g.node("Shape", &[&x], None, vec![("start", Attr::Int(2))]);
    let ones = g.init_i64("shape_1_1", &[2], &[1, 1]);
    let tile_shape = g.node("Concat", &[&ones, &hw], None, vec![("axis", Attr::Int(0))]);
    let global = g.node("Expand", &[&fc, &tile_shape], None, vec![]);
    let pixel = conv_relu(g, &x, &scene.pixel, "scene.pixel")?;
    let mut branches = vec![global, pixel];
    for (i, layer) in scene.dilated.iter().enumerate() {
        branches.push(conv_relu(g, &x, layer, &format!("scene.dilated.{i}"))?);
    }
    let branch_refs: Vec<&str> = branches.iter().map(String::as_str).collect();
    let scene_name = output_name("scene_features");
    let scene_features =
        g.node("Concat", &branch_refs, scene_name.as_deref(), vec![("axis", Attr::Int(1))]);
    let mut x = conv_relu(g, &scene_features, &scene.fuse, "scene.fuse")?;

    // Upsampling Module.
    let scales = g.init_f32("resize_scales_2x", &[4], &[1.0, 1.0, 2.0, 2.0]);
    let max_inv = g.init_f32("max_inverse_depth_per_m", &[], &[net.max_inverse_depth_per_m]);
    let mut inverse_depth = Vec::new();
    let mut pre_activation = Vec::new();
    for (l, level) in net.decoder.levels.iter().enumerate() {
        let up = g.node(
            "Resize",
            &[&x, "", &scales],
            None,
            vec![
                ("mode", Attr::Str("linear")),
                ("coordinate_transformation_mode", Attr::Str("half_pixel")),
            ],
        );
        let cat = g.node("Concat", &[&up, &skips[3 - l]], None, vec![("axis", Attr::Int(1))]);
        x = conv_relu(g, &cat, &level.conv, &format!("decoder.levels.{l}.conv"))?;
        let suffix = scale_suffix(l);
        let pre = conv(g, &x, &level.head, &format!("decoder.levels.{l}.head"))?;
        let pre = match output_name(&format!("pre_activation{suffix}")) {
            // Identity gives the head's output its public name.
            Some(name) => g.node("Identity", &[&pre], Some(&name), vec![]),
            None => pre,
        };
        let sig = g.node("Sigmoid", &[&pre], None, vec![]);
        let out_name = output_name(&format!("inverse_depth{suffix}"));
        let inv = g.node("Mul", &[&sig, &max_inv], out_name.as_deref(), vec![]);
        pre_activation.push(pre);
        inverse_depth.push(inv);
    }
    debug_assert_eq!(inverse_depth.len(), NUM_SCALES);
    Ok(GraphTensors {
        inverse_depth,
        pre_activation,
        scene_features,
    })
}

/// Output-name suffix of decoder level `l` (coarse to fine): `_1_8`, `_1_4`, `_1_2`, ``.
pub fn scale_suffix(level: usize) -> &'static str {
    ["_1_8", "_1_4", "_1_2", ""][level]
}
