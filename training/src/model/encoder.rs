//! Feature extraction: input normalisation, then 5 VGG-style stages of 3×3 conv + ReLU with a
//! 2×2 max pooling in front of stages 2–5 (stage `i` runs at 1/2^i of the input).

use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

use super::{RGB_MEAN, RGB_STD, same_conv};

/// Widths of the encoder.
#[derive(Debug, Clone)]
pub struct EncoderConfig {
    /// Output channels per stage.
    pub channels: [usize; 5],
    /// 3×3 conv layers per stage.
    pub convs: [usize; 5],
}

impl EncoderConfig {
    /// Builds the encoder.
    pub fn init(&self, device: &Device) -> Encoder {
        let mut in_channels = 3;
        let stages = (0..5)
            .map(|s| {
                let convs = (0..self.convs[s])
                    .map(|_| {
                        let conv = same_conv([in_channels, self.channels[s]], 3, [1, 1], device);
                        in_channels = self.channels[s];
                        conv
                    })
                    .collect();
                EncoderStage { convs }
            })
            .collect();
        Encoder {
            stages,
            pool: MaxPool2dConfig::new([2, 2]).init(),
        }
    }
}

/// One stage: a chain of 3×3 conv + ReLU at one resolution.
#[derive(Module, Debug)]
pub struct EncoderStage {
    /// The convolutions, applied in order, each followed by ReLU.
    pub convs: Vec<Conv2d>,
}

impl EncoderStage {
    fn forward(&self, mut x: Tensor<4>) -> Tensor<4> {
        for conv in &self.convs {
            x = relu(conv.forward(x));
        }
        x
    }
}

/// The VGG-style encoder.
#[derive(Module, Debug)]
pub struct Encoder {
    /// The 5 stages, finest first.
    pub stages: Vec<EncoderStage>,
    /// 2×2, stride 2 max pooling between stages.
    pub pool: MaxPool2d,
}

/// Encoder outputs.
#[derive(Debug, Clone)]
pub struct EncoderFeatures {
    /// Outputs of stages 1–4 (at 1/1, 1/2, 1/4, 1/8), finest first: the skip connections.
    pub skips: Vec<Tensor<4>>,
    /// Output of stage 5 (at 1/16).
    pub deepest: Tensor<4>,
}

/// `(rgb − mean) / std` with the ImageNet statistics, per channel.
pub fn normalise(rgb: Tensor<4>) -> Tensor<4> {
    let device = rgb.device();
    let mean = Tensor::<4>::from_data(TensorData::new(RGB_MEAN.to_vec(), [1, 3, 1, 1]), &device);
    let std = Tensor::<4>::from_data(TensorData::new(RGB_STD.to_vec(), [1, 3, 1, 1]), &device);
    (rgb - mean) / std
}

impl Encoder {
    /// # Shapes
    /// - `rgb`: `[batch, 3, h, w]` in `[0, 1]`
    /// - skips: `[batch, c_i, h/2^i, w/2^i]` for i = 0..4; deepest: `[batch, c_4, h/16, w/16]`
    pub fn forward(&self, rgb: Tensor<4>) -> EncoderFeatures {
        let mut x = normalise(rgb);
        let mut skips = Vec::with_capacity(4);
        for (i, stage) in self.stages.iter().enumerate() {
            if i > 0 {
                x = self.pool.forward(x);
            }
            x = stage.forward(x);
            if i < 4 {
                skips.push(x.clone());
            }
        }
        EncoderFeatures { skips, deepest: x }
    }
}
