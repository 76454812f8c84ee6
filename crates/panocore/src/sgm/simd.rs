//! Which instruction set the kernels run with, chosen once at run time.
//!
//! Every hot kernel is one `#[inline(always)]` generic body written in safe Rust so that LLVM
//! auto-vectorises it; [`dispatch!`] calls it through a `#[target_feature]` wrapper for AVX-512
//! (BW + VPOPCNTDQ) or AVX2 when [`Isa::detect`] found them, else through a plain call (portable
//! SSE2 / other architectures). The bodies are identical, so results do not depend on the ISA.

/// An instruction-set level the kernels are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// AVX-512 F/BW/VL/VPOPCNTDQ (+ AVX2, BMI1/2, POPCNT, FMA): the hand-written kernels of
    /// `sgm::aggregate::avx512` for the sweeps.
    Avx512,
    /// AVX2 (+ BMI2, POPCNT, FMA).
    Avx2,
    /// Whatever the build target guarantees.
    Portable,
}

impl Isa {
    /// The best level this CPU supports.
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512bw")
                && is_x86_feature_detected!("avx512vl")
                && is_x86_feature_detected!("avx512vpopcntdq")
                && is_x86_feature_detected!("avx2")
                && is_x86_feature_detected!("bmi1")
                && is_x86_feature_detected!("bmi2")
                && is_x86_feature_detected!("popcnt")
                && is_x86_feature_detected!("fma")
            {
                return Isa::Avx512;
            }
            if is_x86_feature_detected!("avx2")
                && is_x86_feature_detected!("bmi2")
                && is_x86_feature_detected!("popcnt")
                && is_x86_feature_detected!("fma")
            {
                return Isa::Avx2;
            }
        }
        Isa::Portable
    }

    /// Every level this CPU can run (for tests that compare them).
    pub fn available() -> Vec<Self> {
        let best = Self::detect();
        match best {
            Isa::Avx512 => vec![Isa::Avx512, Isa::Avx2, Isa::Portable],
            Isa::Avx2 => vec![Isa::Avx2, Isa::Portable],
            Isa::Portable => vec![Isa::Portable],
        }
    }
}

/// Defines `$name(isa, args…)` that runs `$body(args…)` compiled for `isa`.
macro_rules! dispatch {
    ($vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? => $body:path) => {
        $vis fn $name(isa: $crate::sgm::simd::Isa, $($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vpopcntdq,avx2,bmi2,popcnt,fma")]
            fn avx512($($arg: $ty),*) $(-> $ret)? {
                $body($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,bmi2,popcnt,fma")]
            fn avx2($($arg: $ty),*) $(-> $ret)? {
                $body($($arg),*)
            }
            match isa {
                // SAFETY: `Isa::detect` returned this level only after checking every feature the
                // wrapper enables.
                #[cfg(target_arch = "x86_64")]
                $crate::sgm::simd::Isa::Avx512 => unsafe { avx512($($arg),*) },
                // SAFETY: as above.
                #[cfg(target_arch = "x86_64")]
                $crate::sgm::simd::Isa::Avx2 => unsafe { avx2($($arg),*) },
                _ => $body($($arg),*),
            }
        }
    };
}
pub(crate) use dispatch;
