//! Reading a Prometheus scrape; the library's `tests/pipeline_batching.rs` includes this file too.

/// The value of an unlabelled series (`name value`) in a scrape, if present.
pub fn metric(scrape: &str, name: &str) -> Option<f64> {
    scrape.lines().find_map(|line| line.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
}
