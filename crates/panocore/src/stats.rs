//! The few statistics the benchmarks, the metrics and fusion share: the median, nearest-rank
//! percentiles, and this process's CPU time (on a shared machine, contention from other processes
//! inflates wall time but not the CPU time this process spent).

/// A float the median can order and average: `f32` (fusion's hot paths) or `f64`.
pub trait Float: Copy {
    const NAN: Self;
    fn total_cmp(&self, other: &Self) -> std::cmp::Ordering;
    fn mean2(a: Self, b: Self) -> Self;
}

macro_rules! float {
    ($t:ty) => {
        impl Float for $t {
            const NAN: Self = <$t>::NAN;
            fn total_cmp(&self, other: &Self) -> std::cmp::Ordering {
                <$t>::total_cmp(self, other)
            }
            fn mean2(a: Self, b: Self) -> Self {
                0.5 * (a + b)
            }
        }
    };
}
float!(f32);
float!(f64);

/// The median by selection (O(n), reorders `values`): the mean of the two middle values for an
/// even count, NaN for none.
pub fn median<T: Float>(values: &mut [T]) -> T {
    let n = values.len();
    if n == 0 {
        return T::NAN;
    }
    let (_, &mut upper, _) = values.select_nth_unstable_by(n / 2, T::total_cmp);
    if n % 2 == 1 {
        return upper;
    }
    // After the selection every value left of n/2 is ≤ upper: the lower middle is their maximum.
    let lower = values[..n / 2].iter().copied().max_by(T::total_cmp).expect("n ≥ 2");
    T::mean2(lower, upper)
}

/// The nearest-rank `p`-th percentile (`0 < p ≤ 100`) of `sorted` (ascending); NaN for none.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// CPU time of this process so far (every thread, exited ones included), in nanoseconds:
/// `CLOCK_PROCESS_CPUTIME_ID` on Unix, 0 elsewhere.
pub fn process_cpu_ns() -> u64 {
    #[cfg(unix)]
    {
        let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: `t` is a valid, writable timespec; the clock id is a constant the C library knows.
        if unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut t) } == 0 {
            return t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64;
        }
        0
    }
    #[cfg(not(unix))]
    {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_even_and_empty_counts() {
        assert_eq!(median(&mut [4.0f64, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut [5.0f64, 1.0, 3.0]), 3.0);
        assert_eq!(median(&mut [7.0f32]), 7.0);
        assert_eq!(median(&mut [2.0f32, -1.0]), 0.5);
        assert!(median::<f64>(&mut []).is_nan());
    }

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!((percentile(&v, 50.0), percentile(&v, 90.0), percentile(&v, 99.0), percentile(&v, 100.0)), (50.0, 90.0, 99.0, 100.0));
        assert_eq!(percentile(&[3.0], 1.0), 3.0);
        assert!(percentile(&[], 50.0).is_nan());
    }

    #[test]
    fn cpu_time_grows_with_work_and_keeps_exited_threads() {
        let t0 = process_cpu_ns();
        // A thread that has exited still counts.
        std::thread::spawn(|| {
            let mut x = 0u64;
            for i in 0..20_000_000u64 {
                x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(i));
            }
            std::hint::black_box(x)
        })
        .join()
        .unwrap();
        let t1 = process_cpu_ns();
        let mut x = 0u64;
        for i in 0..20_000_000u64 {
            x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(i));
        }
        assert!(std::hint::black_box(x) != 1);
        if cfg!(unix) {
            assert!(t1 > t0 + 1_000_000, "an exited thread's 20 M multiply-adds are missing: {t0} → {t1}");
            assert!(process_cpu_ns() > t1, "20 M multiply-adds took no CPU time");
        }
    }
}
