//! Upsampling Module: bilinear ×2 (instead of deconvolution) + concatenation with the encoder
//! skip of that resolution + 3×3 conv + ReLU, and a 3×3 head predicting one channel per level.
//! Levels run at 1/8, 1/4, 1/2 and 1/1 of the input.

use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor};

use super::same_conv;

/// Widths of the decoder.
#[derive(Debug, Clone)]
pub struct DecoderConfig {
    /// Channels of the scene module output.
    pub in_channels: usize,
    /// Channels of the skips used by levels 0..4 (encoder stages 4, 3, 2, 1).
    pub skip_channels: [usize; 4],
    /// Output channels per level, coarse to fine.
    pub channels: [usize; 4],
}

impl DecoderConfig {
    /// Builds the decoder.
    pub fn init(&self, device: &Device) -> Decoder {
        let mut in_channels = self.in_channels;
        let levels = (0..4)
            .map(|l| {
                let level = DecoderLevel {
                    conv: same_conv(
                        [in_channels + self.skip_channels[l], self.channels[l]],
                        3,
                        [1, 1],
                        device,
                    ),
                    head: same_conv([self.channels[l], 1], 3, [1, 1], device),
                };
                in_channels = self.channels[l];
                level
            })
            .collect();
        Decoder { levels }
    }
}

/// One upsampling level.
#[derive(Module, Debug)]
pub struct DecoderLevel {
    /// 3×3 conv over `concat(upsampled, skip)`, followed by ReLU.
    pub conv: Conv2d,
    /// 3×3 conv to one channel: the level's pre-activation prediction.
    pub head: Conv2d,
}

/// The Upsampling Module.
#[derive(Module, Debug)]
pub struct Decoder {
    /// Levels, coarse (1/8) to fine (1/1).
    pub levels: Vec<DecoderLevel>,
}

/// Bilinear ×2 with half-pixel centres (`align_corners = false`, burn's default is `true`),
/// which is what ONNX `Resize(mode=linear, coordinate_transformation_mode=half_pixel)` does.
pub fn upsample2(x: Tensor<4>) -> Tensor<4> {
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Bilinear)
            .with_align_corners(false)
            .with_scale_factor([2.0, 2.0]),
    )
}

impl Decoder {
    /// # Shapes
    /// - `x`: `[batch, in, h/16, w/16]`; `skips`: the encoder's, finest first
    /// - returns the 4 pre-activation predictions `[batch, 1, h/2^(3-l), w/2^(3-l)]`
    pub fn forward(&self, mut x: Tensor<4>, skips: &[Tensor<4>]) -> Vec<Tensor<4>> {
        let mut predictions = Vec::with_capacity(4);
        for (l, level) in self.levels.iter().enumerate() {
            let skip = skips[3 - l].clone();
            x = upsample2(x);
            x = relu(level.conv.forward(Tensor::cat(vec![x, skip], 1)));
            predictions.push(level.head.forward(x.clone()));
        }
        predictions
    }
}
