//! Finding and loading the ONNX Runtime shared library.
//!
//! `ort` is built with `load-dynamic`, so nothing is linked at build time and the library is
//! opened here, once per process. Looking in a fixed, documented order (rather than letting `ort`
//! panic on a missing library at the first session) turns a missing or wrong library into an
//! error that says how to fix it.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use super::Error;

/// What to run when the library is missing.
pub const FETCH_SCRIPT: &str = "scripts/fetch-onnxruntime.sh";
const LIB_NAME: &str = "libonnxruntime.so";

/// Candidate library paths, in the order they are tried: the project-local copy
/// (`third_party/onnxruntime/lib/`) relative to the working directory and to the executable's
/// ancestors (so `target/release/panodepth` finds the repo's copy); `lib/` and the folder beside the
/// executable (the Docker image's layout).
///
/// An explicit `$ORT_DYLIB_PATH` is the only candidate: a user who points somewhere wants that
/// library or an error, not a silent fallback to another copy.
pub fn candidates() -> Vec<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return vec![PathBuf::from(p)];
    }
    let mut out = Vec::new();
    let local = Path::new("third_party/onnxruntime/lib").join(LIB_NAME);
    out.push(local.clone());
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            out.push(dir.join(LIB_NAME));
            out.push(dir.join("lib").join(LIB_NAME));
            out.extend(dir.ancestors().skip(1).take(4).map(|a| a.join(&local)));
        }
    }
    out
}

/// Loads ONNX Runtime (once) and returns the shared environment.
///
/// # Errors
/// When no candidate exists, or the library found cannot be loaded (wrong version, wrong file):
/// the message lists where it looked and names [`FETCH_SCRIPT`].
pub fn environment() -> Result<ort::environment::Environment, Error> {
    static ENV: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();
    ENV.get_or_init(load).clone().map_err(Error::Runtime)
}

/// The library's environment, or the whole message of why not (kept for every later caller).
fn load() -> Result<ort::environment::Environment, String> {
    let tried = candidates();
    let path = tried.iter().find(|p| p.is_file()).cloned().ok_or_else(|| {
        format!(
            "ONNX Runtime library not found (looked for {}); run `{FETCH_SCRIPT}` from the repository root \
             or set ORT_DYLIB_PATH to a libonnxruntime.so of version ≥ 1.31",
            tried.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
        )
    })?;
    let builder = ort::init_from(&path).map_err(|e| {
        format!("cannot load ONNX Runtime from {}: {e}; run `{FETCH_SCRIPT}` to fetch the pinned version", path.display())
    })?;
    let env = builder.with_name("panodepth").build().map_err(|e| format!("creating the ONNX Runtime environment: {e}"))?;
    tracing::info!(library = %path.display(), "ONNX Runtime loaded");
    Ok(env)
}
