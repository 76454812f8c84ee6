//! `panodepth synth` end to end: determinism of the written files, seed sensitivity, the layout
//! (9 files per sample, split.txt, rig.json) and argument errors.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

fn synth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_panodepth")).arg("synth").args(args).output().expect("run panodepth")
}

/// Every file of a folder, by name.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (e.file_name().into_string().unwrap(), std::fs::read(e.path()).unwrap())
        })
        .collect()
}

fn render(dir: &Path, seed: &str) -> BTreeMap<String, Vec<u8>> {
    let out = synth(&["--count", "8", "--seed", seed, "--width", "64", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "synth failed: {}", String::from_utf8_lossy(&out.stderr));
    files(dir)
}

#[test]
fn same_seed_gives_byte_identical_files_and_other_seeds_differ() {
    let tmp = tempfile::tempdir().unwrap();
    let a = render(&tmp.path().join("a"), "1");
    let b = render(&tmp.path().join("b"), "1");
    assert_eq!(a.len(), 8 * 9 + 2, "9 files per sample + split.txt + rig.json: {:?}", a.keys());
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, bytes) in &a {
        assert!(bytes == &b[name], "{name} differs between two runs with the same seed");
    }
    let split = String::from_utf8(a["split.txt"].clone()).unwrap();
    let lines: Vec<&str> = split.lines().collect();
    assert_eq!(lines.len(), 8);
    for (i, line) in lines.iter().enumerate() {
        let paths: Vec<&str> = line.split(' ').collect();
        assert_eq!(paths.len(), 9);
        assert_eq!(paths[0], format!("./{i}_synth_color_0_Left_Down_0.0.png"));
        for p in paths {
            assert!(a.contains_key(p.strip_prefix("./").unwrap()), "split names a missing file {p}");
        }
    }
    let rig = String::from_utf8(a["rig.json"].clone()).unwrap();
    assert!(rig.contains("\"baseline_m\":0.26") && rig.contains("\"preset\":\"standard\"") && rig.contains("\"width\":64"), "{rig}");

    let c = render(&tmp.path().join("c"), "2");
    let differing = a.iter().filter(|(name, bytes)| name.ends_with(".png") && c[*name] != **bytes).count();
    assert_eq!(differing, 8 * 3, "every colour image must change with the seed");
}

#[test]
fn shifted_preset_uses_its_own_baseline_and_overrides_apply() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("s");
    let out = synth(&["--count", "1", "--seed", "5", "--width", "16", "--preset", "shifted", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rig = std::fs::read_to_string(dir.join("rig.json")).unwrap();
    assert!(rig.contains("\"baseline_m\":0.2,") && rig.contains("\"preset\":\"shifted\""), "{rig}");
    let dir = tmp.path().join("t");
    let out = synth(&["--count", "1", "--seed", "5", "--width", "16", "--baseline", "0.3", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success());
    assert!(std::fs::read_to_string(dir.join("rig.json")).unwrap().contains("\"baseline_m\":0.3,"));
}

#[test]
fn bad_arguments_fail_with_a_clear_message() {
    let tmp = tempfile::tempdir().unwrap();
    let out_dir = tmp.path().join("x");
    let out = out_dir.to_str().unwrap();
    let cases: [(&[&str], &str); 7] = [
        (&["--count", "0", "--seed", "1", "--out", out], "--count"),
        (&["--count", "1", "--seed", "1", "--width", "63", "--out", out], "--width 63"),
        (&["--count", "1", "--seed", "1", "--width", "4", "--out", out], "--width 4"),
        (&["--count", "1", "--seed", "1", "--baseline", "-0.1", "--out", out], "--baseline"),
        (&["--count", "1", "--seed", "1", "--preset", "hall", "--out", out], "standard"),
        (&["--count", "1", "--seed", "x", "--out", out], "--seed"),
        (&["--count", "1", "--seed", "1"], "--out"),
    ];
    for (args, expected) in cases {
        let o = synth(args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} should fail");
        assert!(stderr.contains(expected), "{args:?}: error should mention {expected:?}: {stderr}");
    }
    assert!(!out_dir.exists(), "nothing is written on bad arguments");
    // An output path that cannot be a folder: the error names it.
    let file = tmp.path().join("file");
    std::fs::write(&file, b"").unwrap();
    let o = synth(&["--count", "1", "--seed", "1", "--width", "16", "--out", file.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains(file.to_str().unwrap()));
}
