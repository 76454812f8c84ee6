//! # panodepth — the service package
//!
//! The library of the depth service; the `panodepth` binary and its tools (subcommands,
//! benchmarks, evaluation, file writers) are the `panodepth-cli` package (`crates/panodepth-cli`).
//!
//! | module | what it holds |
//! |---|---|
//! | [`inference`] | ONNX Runtime loading, the model contract, the session pool, pre/post-processing |
//! | [`pipeline`] | network ∥ SGM on one pair, then the anchored fusion (or the paper's median rule) |
//! | [`cancel`] | one request's cancellation: its caller gone or its deadline passed, checked per stage |
//! | [`choice`] | modes and devices chosen by name: names, help, `Display`, `FromStr` (clap's parser only with the `clap` feature) |
//! | [`matchers`] | SGM matchers kept between requests within `--sgm-workspace-budget` |
//! | [`server`] | the gRPC service (`serve`): API, validation, limits, metrics, health, shutdown |
//!
//! The `clap` feature derives `serve`'s and the client's flags ([`server::ServeArgs`],
//! [`server::client::ClientTls`]); without it the library does not depend on clap.
//!
//! Pure computation (geometry, synthetic rooms, 3D60 I/O, metrics, SGM, fusion) lives in `panocore`.

pub mod cancel;
pub mod choice;
pub mod coverage;
pub mod inference;
pub mod matchers;
pub mod pipeline;
pub mod server;

/// The shipped default model, relative to the repository root (or the working directory).
pub const DEFAULT_MODEL: &str = "models/padenet-lite.onnx";
