//! `panodepth sgm` end to end on a small synthetic pair: the four files with the right shapes, the
//! timing line last, and clear non-zero exits for bad input.

use std::path::Path;
use std::process::Command;

use panocore::geometry::{Equirect, VerticalRig};
use panocore::synth::{Preset, Scene, render_view};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_panodepth"))
}

/// Shape of a `.npy` file from its header (`'shape': (H, W)`), and its dtype.
fn npy_header(path: &Path) -> (String, Vec<usize>) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..6], b"\x93NUMPY", "{}", path.display());
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + len]).unwrap();
    let descr = header.split("'descr':").nth(1).unwrap().split('\'').nth(1).unwrap().to_owned();
    let shape = header.split("'shape': (").nth(1).unwrap().split(')').next().unwrap();
    (descr, shape.split(',').filter_map(|s| s.trim().parse().ok()).collect())
}

fn write_pair(dir: &Path, height: usize) -> (std::path::PathBuf, std::path::PathBuf) {
    let size = Equirect::with_height(height);
    let rig = VerticalRig::new(0.26);
    let scene = Scene::generate_for_baseline(Preset::Standard, 3, 0, rig.baseline_m);
    let (t, b) = (dir.join("top.png"), dir.join("bottom.png"));
    panocore::io::write_png(&t, &render_view(&scene, size, rig.top_centre()).color).unwrap();
    panocore::io::write_png(&b, &render_view(&scene, size, [0.0; 3]).color).unwrap();
    (t, b)
}

#[test]
fn writes_the_four_files_and_the_timing_line() {
    let dir = tempfile::tempdir().unwrap();
    let (top, bottom) = write_pair(dir.path(), 64);
    let out = dir.path().join("out");
    let o = bin()
        .args(["sgm", "--baseline", "0.26", "--max-disparity", "16", "--repeat", "3", "--threads", "2"])
        .arg("--top")
        .arg(&top)
        .arg("--bottom")
        .arg(&bottom)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}{}", String::from_utf8_lossy(&o.stderr));
    let last = stdout.lines().last().unwrap();
    let ms: f64 = last.strip_prefix("sgm_ms_median=").expect(last).parse().unwrap();
    assert!(ms > 0.0);
    for name in ["disparity.npy", "depth.npy", "confidence.npy"] {
        let (descr, shape) = npy_header(&out.join(name));
        assert_eq!(descr, "<f4", "{name}");
        assert_eq!(shape, vec![64, 128], "{name}");
    }
    let png = image::open(out.join("depth.png")).unwrap();
    assert_eq!((png.width(), png.height()), (128, 64));
}

fn fails_with(args: &[&str], dir: &Path, needle: &str) {
    let o = bin().args(args).arg("--out").arg(dir.join("bad")).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{args:?} should fail");
    assert!(stderr.contains(needle), "{args:?}: expected {needle:?} in {stderr}");
}

#[test]
fn bad_inputs_exit_non_zero_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let (top, bottom) = write_pair(dir.path(), 32);
    let (top, bottom) = (top.to_str().unwrap(), bottom.to_str().unwrap());
    // Different sizes.
    let small = dir.path().join("small.png");
    image::RgbImage::new(32, 16).save(&small).unwrap();
    fails_with(&["sgm", "--baseline", "0.26", "--top", top, "--bottom", small.to_str().unwrap()], dir.path(), "same size");
    // W ≠ 2H.
    let square = dir.path().join("square.png");
    image::RgbImage::new(32, 32).save(&square).unwrap();
    let sq = square.to_str().unwrap();
    fails_with(&["sgm", "--baseline", "0.26", "--top", sq, "--bottom", sq], dir.path(), "width = 2 × height");
    // D ≥ H.
    fails_with(&["sgm", "--baseline", "0.26", "--max-disparity", "32", "--top", top, "--bottom", bottom], dir.path(), "D = 32");
    // Missing file.
    let missing = dir.path().join("missing.png");
    fails_with(&["sgm", "--baseline", "0.26", "--top", missing.to_str().unwrap(), "--bottom", bottom], dir.path(), "missing.png");
}
