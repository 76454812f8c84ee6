//! # panodepth — the service package
//!
//! The binary (`src/main.rs`) only parses arguments and dispatches to [`cli`]; the library holds
//! what the subcommands (and the integration tests in `tests/`) share:
//!
//! | module | what it holds |
//! |---|---|
//! | [`cli`] | one module per subcommand (`synth`, `sgm`, `estimate`, `eval`, `serve`, `health`, `bench`) |
//! | [`evaluation`] | `eval`'s data-set metrics and the no-ground-truth reprojection check |
//! | [`inference`] | ONNX Runtime loading, the model contract, the session pool, pre/post-processing |
//! | [`pipeline`] | network ∥ SGM on one pair, then the anchored fusion (or the paper's median rule) |
//! | [`cancel`] | one request's cancellation: its caller gone or its deadline passed, checked per stage |
//! | [`choice`] | modes and devices chosen by name: names, help, `Display`, `FromStr` (no CLI parser) |
//! | [`matchers`] | SGM matchers kept between requests within `--sgm-workspace-budget` |
//! | [`server`] | the gRPC service (`serve`): API, validation, limits, metrics, health, shutdown |
//! | [`output`] | `.npy`, colourised depth PNG and PLY writers |
//!
//! Pure computation (geometry, synthetic rooms, 3D60 I/O, metrics, SGM, fusion) lives in `panocore`.

pub mod cancel;
pub mod choice;
pub mod cli;
pub mod coverage;
pub mod evaluation;
pub mod inference;
pub mod matchers;
pub mod output;
pub mod pipeline;
pub mod server;

/// The shipped default model, relative to the repository root (or the working directory).
pub const DEFAULT_MODEL: &str = "models/padenet-lite.onnx";
