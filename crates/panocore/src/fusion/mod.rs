//! Fusion of the network's relative depth with SGM's metric depth.
//!
//! | module | holds |
//! |---|---|
//! | [`median`] | the paper's rule: one scale, `median(1/ρ_sgm) / median(1/ρ_net)` over confident pixels |
//! | [`anchored`] | the default answer: SGM kept where it is a confident inlier, the network's shape aligned to the anchors *locally* everywhere else (a robust screened-Poisson solve in log-depth on the sphere) |
//! | `caps` | the floor's and the ceiling's planes, fitted to SGM's points around the polar caps: the shape of the answer where SGM cannot see |
//! | [`photometric`] | the images' verdict on an anchor the outlier test would drop: whether the network's depth matches the pair as well as SGM's |
//! | `approx` | `ln` and `exp` for `f32` as vectorisable polynomials (one of each per pixel) |
//! | [`membrane`] | the weighted membrane on the equirectangular grid and its multigrid-preconditioned solver |
//! | [`local_grid`] | a baseline kept for the design comparison: the network scaled by a smooth grid of per-tile median scales |

pub mod anchored;
mod approx;
mod caps;
pub mod local_grid;
pub mod median;
pub mod membrane;
pub mod photometric;

pub use anchored::{Anchored, AnchoredParams, SgmMaps, anchored_fusion};
pub use photometric::{GreyPair, TopView};
pub use median::{FusionParams, Scale, depth_from_inverse, fused_depth, median_scale};

#[cfg(test)]
mod tests;
