//! CPU time of this process, for benchmarks on a shared machine: contention from other
//! processes inflates wall time but not the CPU time this process spent.

/// CPU time of all threads of this process so far, in nanoseconds, from
/// `/proc/self/task/*/schedstat` (Linux; 0 elsewhere).
pub fn process_cpu_ns() -> u64 {
    std::fs::read_dir("/proc/self/task")
        .map(|d| {
            d.flatten()
                .filter_map(|t| std::fs::read_to_string(t.path().join("schedstat")).ok())
                .filter_map(|s| s.split_whitespace().next().and_then(|v| v.parse::<u64>().ok()))
                .sum()
        })
        .unwrap_or(0)
}
