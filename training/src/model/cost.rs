//! Analytic size and cost of a [`PadeNetConfig`]: parameters and multiply-accumulates of the
//! convolutions and the FC layer (pooling, resizing, activations and normalisation are
//! element-wise and left out; they are < 1 % here). FLOPs are reported as 2 · MACs.

use super::PadeNetConfig;

/// Parameter and compute count of a configuration at one input size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelCost {
    /// Trainable parameters (weights + biases).
    pub params: u64,
    /// Multiply-accumulates of one forward pass for one image.
    pub macs: u64,
}

impl ModelCost {
    /// Floating-point operations, counting a multiply-accumulate as 2.
    pub fn flops(&self) -> u64 {
        2 * self.macs
    }
}

struct Counter {
    cost: ModelCost,
}

impl Counter {
    fn conv(&mut self, c_in: usize, c_out: usize, kernel: usize, pixels: usize) {
        let weights = (c_in * c_out * kernel * kernel) as u64;
        self.cost.params += weights + c_out as u64;
        self.cost.macs += weights * pixels as u64;
    }
}

impl PadeNetConfig {
    /// Counts parameters and MACs for a `height × width` input (one image).
    pub fn cost(&self, height: usize, width: usize) -> ModelCost {
        let mut n = Counter {
            cost: ModelCost { params: 0, macs: 0 },
        };
        let pixels = |level: u32| (height >> level) * (width >> level);
        let mut c_in = 3;
        for s in 0..5 {
            for _ in 0..self.encoder_convs[s] {
                n.conv(c_in, self.encoder_channels[s], 3, pixels(s as u32));
                c_in = self.encoder_channels[s];
            }
        }
        let deep = self.encoder_channels[4];
        // Global branch FC, run once per image.
        n.cost.params += (deep * self.global_channels + self.global_channels) as u64;
        n.cost.macs += (deep * self.global_channels) as u64;
        n.conv(deep, self.pixel_channels, 1, pixels(4));
        for _ in 0..3 {
            n.conv(deep, self.dilated_channels, 3, pixels(4));
        }
        let concat = self.global_channels + self.pixel_channels + 3 * self.dilated_channels;
        n.conv(concat, self.scene_channels, 1, pixels(4));
        let mut c_in = self.scene_channels;
        for l in 0..4 {
            let skip = self.encoder_channels[3 - l];
            let level = 3 - l as u32;
            n.conv(c_in + skip, self.decoder_channels[l], 3, pixels(level));
            n.conv(self.decoder_channels[l], 1, 3, pixels(level));
            c_in = self.decoder_channels[l];
        }
        n.cost
    }
}
