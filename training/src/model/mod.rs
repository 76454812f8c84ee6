//! PADENet (Zhou, Yang, Wang 2021), defined once in burn: a VGG-style encoder, the Scene
//! Understanding Module and a bilinear Upsampling Module predicting inverse depth at 4 scales.
//!
//! - [`encoder`]: input normalisation and 5 stages of 3×3 conv + ReLU, 2×2 max pooling between
//!   stages (output stride 16, like the paper's public code).
//! - [`scene`]: global pooling → FC → tiled, 1×1 conv, and three dilated 3×3 convs with
//!   asymmetric (vertical, horizontal) rates, concatenated and fused by a 1×1 conv.
//! - [`decoder`]: ×2 bilinear upsampling (half-pixel, i.e. `align_corners = false`) + skip
//!   concatenation + 3×3 conv, with a 3×3 prediction head at 1/8, 1/4, 1/2 and 1/1.
//! - [`cost`]: analytic parameter and multiply-accumulate counts of a configuration.
//!
//! # Input and output contract
//! Input: RGB, float32 NCHW `[batch, 3, height, width]`, values `rgb_u8 / 255` in `[0, 1]`;
//! the ImageNet mean/std normalisation happens inside the network (and inside the ONNX graph),
//! so callers only divide by 255. `height` and `width` must be multiples of 16 (native 256×512).
//! Output: inverse depth in 1/m, `max_inverse_depth_per_m · sigmoid(pre_activation)`, so it is
//! positive and bounded (10 /m ⇔ depth ≥ 0.1 m by default).

pub mod cost;
pub mod decoder;
pub mod encoder;
pub mod scene;

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};

use decoder::{Decoder, DecoderConfig};
use encoder::{Encoder, EncoderConfig};
use scene::{SceneConfig, SceneUnderstanding};

/// The input's height and width must be multiples of this (4 poolings of 2×2).
pub const SIZE_MULTIPLE: usize = 16;
/// Inverse depth (1/m) the freshly initialised heads predict: 2.5 m, a typical indoor distance.
pub const INITIAL_INVERSE_DEPTH_PER_M: f32 = 0.4;

/// Number of prediction scales (1/8, 1/4, 1/2, 1/1 of the input).
pub const NUM_SCALES: usize = 4;

/// ImageNet statistics of RGB in `[0, 1]`, applied inside the network.
pub const RGB_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// See [`RGB_MEAN`].
pub const RGB_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Which width preset a configuration is (recorded in the ONNX metadata).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Variant {
    /// Narrow widths for CPU serving (1.1 GMAC at 512×256).
    Lite,
    /// VGG16 encoder widths (64-128-256-512-512, 2-2-3-3-3 convs).
    Full,
}

impl Variant {
    /// The configuration of this preset.
    pub fn config(self) -> PadeNetConfig {
        match self {
            Variant::Lite => PadeNetConfig::lite(),
            Variant::Full => PadeNetConfig::full(),
        }
    }

    /// Lower-case name (`lite`, `full`).
    pub fn name(self) -> &'static str {
        match self {
            Variant::Lite => "lite",
            Variant::Full => "full",
        }
    }
}

/// Widths and constants of PADENet. Build with [`PadeNetConfig::lite`], [`PadeNetConfig::full`]
/// or field by field (tests use tiny widths), then [`PadeNetConfig::init`].
#[derive(Config, Debug, PartialEq)]
pub struct PadeNetConfig {
    /// Output channels of the 5 encoder stages.
    pub encoder_channels: [usize; 5],
    /// Number of 3×3 conv + ReLU layers in each encoder stage (≥ 1).
    pub encoder_convs: [usize; 5],
    /// Channels of the global branch (FC output, tiled back over the feature map).
    pub global_channels: usize,
    /// Channels of the 1×1 pixel-transformation branch.
    pub pixel_channels: usize,
    /// Channels of each dilated 3×3 branch.
    pub dilated_channels: usize,
    /// Dilation rates `[vertical, horizontal]` of the three dilated branches: three horizontal
    /// and two vertical rates, because equirectangular distortion stretches rows near the poles.
    #[config(default = "[[1, 2], [1, 4], [2, 6]]")]
    pub dilations_vh: [[usize; 2]; 3],
    /// Output channels of the 1×1 conv that fuses the concatenated scene branches.
    pub scene_channels: usize,
    /// Channels of the 4 decoder levels, coarse (1/8) to fine (1/1).
    pub decoder_channels: [usize; 4],
    /// Upper bound of the predicted inverse depth in 1/m (the output is this · sigmoid(x)).
    #[config(default = 10.0)]
    pub max_inverse_depth_per_m: f32,
}

impl PadeNetConfig {
    /// CPU-serving widths: 1.1 GMAC (2.2 GFLOPs), 0.52 M parameters at 512×256 (see [`cost`]).
    pub fn lite() -> Self {
        Self::new([8, 16, 32, 64, 128], [1, 1, 2, 2, 2], 32, 32, 32, 96, [48, 24, 12, 8])
    }

    /// VGG16 encoder widths and conv counts, with a proportionally wide decoder.
    pub fn full() -> Self {
        Self::new([64, 128, 256, 512, 512], [2, 2, 3, 3, 3], 128, 128, 128, 512, [256, 128, 64, 32])
    }

    /// Tiny widths for fast tests (not a useful network).
    pub fn tiny() -> Self {
        Self::new([4, 6, 8, 8, 12], [1, 1, 2, 1, 2], 3, 4, 5, 8, [8, 6, 4, 4])
    }

    /// Checks that every width and count is usable.
    ///
    /// # Errors
    /// [`ModelError::Config`] naming the first bad field.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |what: &str| Err(ModelError::Config(what.to_string()));
        if self.encoder_channels.contains(&0) {
            return bad("encoder_channels must all be ≥ 1");
        }
        if self.encoder_convs.contains(&0) {
            return bad("encoder_convs must all be ≥ 1");
        }
        if self.global_channels == 0 || self.pixel_channels == 0 || self.dilated_channels == 0 {
            return bad("global_channels, pixel_channels and dilated_channels must be ≥ 1");
        }
        if self.dilations_vh.iter().flatten().any(|&d| d == 0) {
            return bad("dilations_vh must all be ≥ 1");
        }
        if self.scene_channels == 0 || self.decoder_channels.contains(&0) {
            return bad("scene_channels and decoder_channels must be ≥ 1");
        }
        if !(self.max_inverse_depth_per_m.is_finite() && self.max_inverse_depth_per_m > 0.0) {
            return bad("max_inverse_depth_per_m must be finite and > 0");
        }
        Ok(())
    }

    /// Builds the network with weights drawn from `seed` on `device`: the same seed gives the
    /// same weights bit for bit.
    ///
    /// burn's random state is global to the backend, so seeding it and drawing the weights
    /// happen under one process-wide lock: concurrent initialisations (parallel tests, two runs
    /// in one process) would otherwise interleave their draws and get other weights.
    ///
    /// # Errors
    /// [`ModelError::Config`] when [`validate`](Self::validate) fails.
    pub fn init(&self, device: &Device, seed: u64) -> Result<PadeNet, ModelError> {
        static INIT_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
        self.validate()?;
        let _guard = INIT_LOCK.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        device.seed(seed);
        let encoder = EncoderConfig {
            channels: self.encoder_channels,
            convs: self.encoder_convs,
        }
        .init(device);
        let scene = SceneConfig {
            in_channels: self.encoder_channels[4],
            global_channels: self.global_channels,
            pixel_channels: self.pixel_channels,
            dilated_channels: self.dilated_channels,
            dilations_vh: self.dilations_vh,
            out_channels: self.scene_channels,
        }
        .init(device);
        let mut decoder = DecoderConfig {
            in_channels: self.scene_channels,
            skip_channels: [
                self.encoder_channels[3],
                self.encoder_channels[2],
                self.encoder_channels[1],
                self.encoder_channels[0],
            ],
            channels: self.decoder_channels,
        }
        .init(device);
        // Start every head at a typical indoor inverse depth instead of sigmoid(0) = half the
        // bound (0.2 m for the default bound): the early steps then refine a plausible room
        // rather than spend themselves pulling the whole map out of the sigmoid's flat top.
        let p = (INITIAL_INVERSE_DEPTH_PER_M / self.max_inverse_depth_per_m).clamp(1e-4, 1.0 - 1e-4);
        let bias = (p / (1.0 - p)).ln();
        for level in &mut decoder.levels {
            level.head.bias = Some(Param::from_tensor(Tensor::full([1], bias, device)));
        }
        let net = PadeNet {
            encoder,
            scene,
            decoder,
            max_inverse_depth_per_m: self.max_inverse_depth_per_m,
        };
        // burn draws a parameter's values lazily, on its first use: draw them all now, under the lock.
        net.visit(&mut Materialise);
        Ok(net)
    }
}

/// Reads every parameter once, which makes burn initialise the lazy ones.
struct Materialise;

impl burn::module::ModuleVisitor for Materialise {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let _ = param.val();
    }
}

/// Errors of model construction, input checks and weight files.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A configuration field is unusable.
    #[error("invalid PADENet configuration: {0}")]
    Config(String),
    /// The input tensor does not have the shape the network accepts.
    #[error("invalid PADENet input: {0}")]
    Input(String),
    /// A weight record could not be read, written or applied.
    #[error("weights {path}: {message}")]
    Weights {
        /// The record file.
        path: std::path::PathBuf,
        /// What went wrong (includes burn's message, e.g. the mismatching parameter).
        message: String,
    },
}

/// PADENet: encoder → scene understanding → upsampling decoder, 4 inverse-depth scales.
#[derive(Module, Debug)]
pub struct PadeNet {
    /// Feature extraction (VGG-style).
    pub encoder: Encoder,
    /// Scene Understanding Module on the deepest (1/16) features.
    pub scene: SceneUnderstanding,
    /// Upsampling Module with skip connections and the 4 prediction heads.
    pub decoder: Decoder,
    /// Upper bound of the output in 1/m.
    #[module(skip)]
    pub max_inverse_depth_per_m: f32,
}

/// Everything one forward pass produces. Scales are ordered coarse to fine: index 0 is 1/8 of
/// the input, index 3 ([`PadeNetOutput::finest`]) is the input resolution.
#[derive(Debug, Clone)]
pub struct PadeNetOutput {
    /// Inverse depth in 1/m per scale, `[batch, 1, h/2^(3-i), w/2^(3-i)]`.
    pub inverse_depth: Vec<Tensor<4>>,
    /// The heads' outputs before `max_inverse_depth_per_m · sigmoid(·)`, same shapes.
    pub pre_activation: Vec<Tensor<4>>,
    /// Concatenated scene-module branches (global, pixel, 3 dilated) before the fuse conv,
    /// `[batch, global + pixel + 3·dilated, h/16, w/16]`.
    pub scene_features: Tensor<4>,
}

impl PadeNetOutput {
    /// Inverse depth at the input resolution, `[batch, 1, height, width]`.
    pub fn finest(&self) -> &Tensor<4> {
        &self.inverse_depth[NUM_SCALES - 1]
    }
}

impl PadeNet {
    /// Checks that `dims` (`[batch, 3, height, width]`) is an input this network accepts.
    ///
    /// # Errors
    /// [`ModelError::Input`] naming the bad dimension.
    pub fn check_input_dims(dims: [usize; 4]) -> Result<(), ModelError> {
        let [batch, channels, height, width] = dims;
        if batch == 0 {
            return Err(ModelError::Input("batch size is 0".into()));
        }
        if channels != 3 {
            return Err(ModelError::Input(format!("expected 3 (RGB) channels, got {channels}")));
        }
        if height == 0 || width == 0 || height % SIZE_MULTIPLE != 0 || width % SIZE_MULTIPLE != 0 {
            return Err(ModelError::Input(format!(
                "width×height {width}×{height} must be non-zero multiples of {SIZE_MULTIPLE}"
            )));
        }
        Ok(())
    }

    /// Runs the network.
    ///
    /// # Shapes
    /// - `rgb`: `[batch, 3, height, width]`, RGB / 255 in `[0, 1]`, height and width multiples
    ///   of 16.
    /// - output: see [`PadeNetOutput`].
    ///
    /// # Panics
    /// On an input [`check_input_dims`](Self::check_input_dims) rejects (check it first where
    /// the input comes from outside).
    pub fn forward(&self, rgb: Tensor<4>) -> PadeNetOutput {
        if let Err(e) = Self::check_input_dims(rgb.dims()) {
            panic!("{e}");
        }
        let features = self.encoder.forward(rgb);
        let scene = self.scene.forward(features.deepest);
        let pre_activation = self.decoder.forward(scene.fused, &features.skips);
        let inverse_depth = pre_activation
            .iter()
            .map(|x| sigmoid(x.clone()).mul_scalar(self.max_inverse_depth_per_m))
            .collect();
        PadeNetOutput {
            inverse_depth,
            pre_activation,
            scene_features: scene.features,
        }
    }

    /// Saves the weights as a burn record (burnpack) file.
    ///
    /// # Errors
    /// [`ModelError::Weights`] when the file cannot be written.
    pub fn save_weights(&self, path: &std::path::Path) -> Result<(), ModelError> {
        self.clone().save_file(path).map_err(|e| ModelError::Weights {
            path: path.to_owned(),
            message: e.to_string(),
        })
    }

    /// Loads weights saved by [`save_weights`](Self::save_weights) into this network, which must
    /// have been built from the same configuration.
    ///
    /// # Errors
    /// [`ModelError::Weights`] when the file is missing, corrupt or holds other shapes.
    pub fn load_weights(self, path: &std::path::Path) -> Result<Self, ModelError> {
        let err = |e: burn::store::RecordError| {
            // burn lists every mismatching parameter; the first few say enough.
            let mut message = e.to_string();
            if let Some((cut, _)) = message.char_indices().nth(400) {
                message.truncate(cut);
                message.push_str(" …");
            }
            ModelError::Weights {
                path: path.to_owned(),
                message: format!("{message} (was it saved from the same --variant/config?)"),
            }
        };
        if !path.is_file() {
            return Err(ModelError::Weights {
                path: path.to_owned(),
                message: "no such file".into(),
            });
        }
        let record = burn::store::ModuleRecord::load(path).map_err(err)?;
        self.try_load_record(record).map_err(err)
    }
}

/// A 3×3 (or 1×1) convolution whose explicit padding keeps the spatial size (padding =
/// dilation · (kernel − 1) / 2 per axis). The exporter reads the padding back from the layer.
pub(crate) fn same_conv(
    channels: [usize; 2],
    kernel: usize,
    dilation_vh: [usize; 2],
    device: &Device,
) -> Conv2d {
    let pad_v = dilation_vh[0] * (kernel - 1) / 2;
    let pad_h = dilation_vh[1] * (kernel - 1) / 2;
    Conv2dConfig::new(channels, [kernel, kernel])
        .with_dilation(dilation_vh)
        .with_padding(PaddingConfig2d::Explicit(pad_v, pad_h, pad_v, pad_h))
        .init(device)
}

#[cfg(test)]
pub(crate) mod tests;
