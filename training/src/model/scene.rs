//! Scene Understanding Module (after PSPNet/DORN): three kinds of parallel branches on the
//! deepest features — global understanding (global average pooling → FC → ReLU, tiled back
//! over the map), pixel transformation (1×1 conv), and dilated 3×3 convs with asymmetric
//! (vertical, horizontal) rates — concatenated, then fused by a 1×1 conv.

use burn::module::Module;
use burn::nn::conv::Conv2d;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::Device;
use burn::tensor::Tensor;
use burn::tensor::activation::relu;
use burn::tensor::module::adaptive_avg_pool2d;

use super::same_conv;

/// Widths of the scene module.
#[derive(Debug, Clone)]
pub struct SceneConfig {
    /// Channels of the deepest encoder features.
    pub in_channels: usize,
    /// FC output channels (global branch).
    pub global_channels: usize,
    /// 1×1 conv output channels.
    pub pixel_channels: usize,
    /// Output channels of each dilated branch.
    pub dilated_channels: usize,
    /// `[vertical, horizontal]` dilation per dilated branch.
    pub dilations_vh: [[usize; 2]; 3],
    /// Output channels of the fuse conv.
    pub out_channels: usize,
}

impl SceneConfig {
    /// Builds the module.
    pub fn init(&self, device: &Device) -> SceneUnderstanding {
        let concat = self.global_channels + self.pixel_channels + 3 * self.dilated_channels;
        SceneUnderstanding {
            global_fc: LinearConfig::new(self.in_channels, self.global_channels).init(device),
            pixel: same_conv([self.in_channels, self.pixel_channels], 1, [1, 1], device),
            dilated: self
                .dilations_vh
                .iter()
                .map(|&d| same_conv([self.in_channels, self.dilated_channels], 3, d, device))
                .collect(),
            fuse: same_conv([concat, self.out_channels], 1, [1, 1], device),
        }
    }
}

/// The Scene Understanding Module.
#[derive(Module, Debug)]
pub struct SceneUnderstanding {
    /// FC of the global branch, `[in, global]` (burn's row layout: y = x·W + b).
    pub global_fc: Linear,
    /// 1×1 conv of the pixel-transformation branch.
    pub pixel: Conv2d,
    /// The dilated 3×3 branches (padding = dilation keeps the size).
    pub dilated: Vec<Conv2d>,
    /// 1×1 conv fusing the concatenation.
    pub fuse: Conv2d,
}

/// Scene-module outputs.
#[derive(Debug, Clone)]
pub struct SceneOutput {
    /// Concatenation `[global, pixel, dilated 0..3]` along channels (all after ReLU).
    pub features: Tensor<4>,
    /// `ReLU(fuse(features))`, the decoder's input.
    pub fused: Tensor<4>,
}

impl SceneUnderstanding {
    /// # Shapes
    /// - `x`: `[batch, in, h, w]`
    /// - features: `[batch, global + pixel + 3·dilated, h, w]`; fused: `[batch, out, h, w]`
    pub fn forward(&self, x: Tensor<4>) -> SceneOutput {
        let [batch, channels, height, width] = x.dims();
        let pooled = adaptive_avg_pool2d(x.clone(), [1, 1]).reshape([batch, channels]);
        let global = relu(self.global_fc.forward(pooled));
        let global_channels = global.dims()[1];
        // Tiling = broadcasting the [batch, g, 1, 1] vector over the map.
        let global = global
            .reshape([batch, global_channels, 1, 1])
            .expand([batch, global_channels, height, width]);
        let mut branches = vec![global, relu(self.pixel.forward(x.clone()))];
        branches.extend(self.dilated.iter().map(|conv| relu(conv.forward(x.clone()))));
        let features = Tensor::cat(branches, 1);
        let fused = relu(self.fuse.forward(features.clone()));
        SceneOutput { features, fused }
    }
}
