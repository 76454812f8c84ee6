//! The `panodepth estimate` binary against the real exported test model
//! (`tests/data/tiny-padenet.onnx`, see the library's `tests/inference_engine.rs`): the files it
//! writes, and the fetch script it names when ONNX Runtime is missing.

mod service_support;

use std::path::PathBuf;
use std::process::Command;

use panocore::geometry::{Equirect, VerticalRig};
use panocore::synth::{self, Preset};

fn model() -> PathBuf {
    service_support::repo_root().join("tests/data/tiny-padenet.onnx")
}

#[test]
fn a_missing_runtime_names_the_fetch_script() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_panodepth"))
        .args(["estimate", "--top", "t.png", "--bottom", "b.png", "--baseline", "0.26", "--out"])
        .arg(dir.path())
        .arg("--model")
        .arg(model())
        .current_dir(dir.path())
        .env("ORT_DYLIB_PATH", dir.path().join("libonnxruntime.so"))
        .output()
        .unwrap();
    // The images do not exist either: decoding comes first and must fail clearly.
    assert!(!out.status.success());
    let png = image::RgbImage::new(64, 32);
    png.save(dir.path().join("t.png")).unwrap();
    png.save(dir.path().join("b.png")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_panodepth"))
        .args(["estimate", "--top", "t.png", "--bottom", "b.png", "--baseline", "0.26", "--out", "o", "--model"])
        .arg(model())
        .current_dir(dir.path())
        .env("ORT_DYLIB_PATH", dir.path().join("libonnxruntime.so"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("scripts/fetch-onnxruntime.sh"), "{stderr}");
}

#[test]
fn estimate_cli_writes_every_file() {
    let dir = tempfile::tempdir().unwrap();
    // A synthetic room seen by the standard rig's two cameras.
    let scene = synth::Scene::generate(Preset::Standard, 5, 0);
    let size = Equirect::with_height(64);
    for (name, centre) in [("top.png", VerticalRig::new(0.26).top_centre()), ("bottom.png", [0.0; 3])] {
        synth::render_view(&scene, size, centre).color.save(dir.path().join(name)).unwrap();
    }
    let out = Command::new(env!("CARGO_BIN_EXE_panodepth"))
        .args(["estimate", "--top", "top.png", "--bottom", "bottom.png", "--baseline", "0.26", "--out", "o", "--mode", "fused"])
        .arg("--model")
        .arg(model())
        .current_dir(dir.path())
        .env("ORT_DYLIB_PATH", service_support::repo_root().join("third_party/onnxruntime/lib/libonnxruntime.so"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["depth.npy", "network_depth.npy", "sgm_depth.npy", "confidence.npy", "fused_confidence.npy", "depth.png", "points.ply"] {
        let len = std::fs::metadata(dir.path().join("o").join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 100, "{f} missing or empty");
    }
    let npy = std::fs::read(dir.path().join("o/depth.npy")).unwrap();
    let header = String::from_utf8_lossy(&npy[..128]);
    assert!(header.contains("'shape': (64, 128)") && header.contains("<f4"), "{header}");
    let ply = std::fs::read(dir.path().join("o/points.ply")).unwrap();
    assert!(ply.starts_with(b"ply\nformat binary_little_endian 1.0\nelement vertex "));
}
