//! The start-up check of the kernels the CPU selects: once per process, on the first
//! [`super::Sgm::new`] (or an explicit [`kernel_check`]), a small synthetic pair is matched with
//! the selected instruction-set level (and `u8` path lanes where they run) and with the
//! portable level, in both searches. The fast kernels are tested against the portable ones bit
//! for bit, but only on the CPUs the tests ran on; where a CPU gives other bits, the matcher
//! falls back to the portable level (and says so in [`KernelCheck::mismatch`], which the
//! service logs and counts).

use std::sync::OnceLock;

use super::{Isa, Search, Sgm, SgmParams};
use crate::pair::StereoPair;
use crate::raster::Plane;
use crate::rig::Rig;

/// The outcome of the start-up check.
#[derive(Clone, Debug, PartialEq)]
pub struct KernelCheck {
    /// The level the CPU supports best.
    pub detected: Isa,
    /// The level matchers run with: `detected`, or [`Isa::Portable`] after a mismatch.
    pub isa: Isa,
    /// What differed, where something did.
    pub mismatch: Option<String>,
}

static CHECK: OnceLock<KernelCheck> = OnceLock::new();

/// The start-up check's result, run on the first call in this process.
pub fn kernel_check() -> &'static KernelCheck {
    CHECK.get_or_init(|| {
        let detected = Isa::detect();
        let mismatch = if detected == Isa::Portable { None } else { compare(detected) };
        if let Some(m) = &mismatch {
            tracing::error!(detected = ?detected, mismatch = %m, "SGM kernels of this CPU disagree with the portable ones: running the portable kernels");
        }
        KernelCheck { detected, isa: if mismatch.is_some() { Isa::Portable } else { detected }, mismatch }
    })
}

/// A pair with matchable structure: the top image is the bottom one moved down by a smoothly
/// varying number of rows.
fn pair(w: usize, h: usize) -> (Plane<u8>, Plane<u8>) {
    let noise = |x: usize, y: usize| {
        let mut z = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        z = (z ^ (z >> 29)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        (z >> 56) as u8
    };
    let bottom: Vec<u8> = (0..w * h).map(|i| noise(i % w, i / w)).collect();
    let top: Vec<u8> = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let shift = (4.0 + 3.0 * (x as f64 * 0.2).sin()) as usize;
            bottom[y.saturating_sub(shift) * w + x]
        })
        .collect();
    (Plane::from_vec(w, h, top), Plane::from_vec(w, h, bottom))
}

/// Where `isa` and the portable level disagree on the check pair, a description.
fn compare(isa: Isa) -> Option<String> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().ok()?;
    let (w, h) = (160, 80);
    let (top, bottom) = pair(w, h);
    let (pair, rig) = (StereoPair::new(&top, &bottom).ok()?, Rig::new(0.26, Rig::DEFAULT_MIN_DEPTH_M).ok()?);
    // D = 24 runs 32 lanes (the `u16` AVX-512 kernel), D = 40 runs 64 (the `u8` one).
    for d in [24, 40] {
        for search in [Search::Full, Search::Pyramid] {
            let params = SgmParams { num_disparities: d, search, ..SgmParams::default() };
            let run = |level: Isa| Sgm::at_level(params.clone(), level).compute(&pool, pair, &rig);
            let (fast, portable) = match (run(isa), run(Isa::Portable)) {
                (Ok(a), Ok(b)) => (a, b),
                (a, b) => return Some(format!("D = {d}, {search}: {:?} / {:?}", a.err(), b.err())),
            };
            let same = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()));
            if !(same(fast.disparity_rad.data(), portable.disparity_rad.data()) && same(fast.confidence.data(), portable.confidence.data()) && fast.valid == portable.valid) {
                return Some(format!("{isa:?} and the portable level give different results at D = {d}, {search} search"));
            }
        }
    }
    None
}
