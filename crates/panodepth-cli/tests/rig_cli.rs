//! A turned top camera end to end: `synth --top-rotation` renders it, `calibrate` finds the
//! rotation from the images alone, and `sgm --rig` matches through it as well as on an aligned rig;
//! and a tilted baseline: `synth --baseline-direction` renders it and `sgm --rig` matches through it.

use std::path::Path;
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_panodepth")).args(args).output().unwrap()
}

fn ok(args: &[&str]) -> String {
    let o = run(args);
    assert!(o.status.success(), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout).unwrap()
}

fn valid_percent(stdout: &str) -> f64 {
    stdout.split("valid=").nth(1).and_then(|s| s.split('%').next()).and_then(|s| s.parse().ok()).expect(stdout)
}

fn view(dir: &Path, name: &str) -> String {
    dir.join(format!("0_synth_color_0_{name}_0.0.png")).to_str().unwrap().to_owned()
}

#[test]
fn a_turned_top_camera_is_calibrated_and_rectified() {
    let tmp = tempfile::tempdir().unwrap();
    let (turned, aligned) = (tmp.path().join("turned"), tmp.path().join("aligned"));
    let truth = [2.1, -1.4, 1.8];
    let rotation = format!("--top-rotation={},{},{}", truth[0], truth[1], truth[2]);
    for (dir, extra) in [(&turned, Some(rotation.as_str())), (&aligned, None)] {
        let mut args = vec!["synth", "--count", "1", "--seed", "31", "--width", "512", "--out", dir.to_str().unwrap()];
        args.extend(extra);
        ok(&args);
    }
    // synth records the rotation it rendered, in the one rig.json schema.
    let rig: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(turned.join("rig.json")).unwrap()).unwrap();
    assert_eq!(rig["top_rotation_deg"], serde_json::json!(truth));
    // Only the top camera turned: the bottom images are identical.
    assert_eq!(std::fs::read(view(&turned, "Left_Down")).unwrap(), std::fs::read(view(&aligned, "Left_Down")).unwrap());

    let cal = tmp.path().join("cal.json");
    let printed = ok(&["calibrate", "--top", &view(&turned, "Up"), "--bottom", &view(&turned, "Left_Down"), "--baseline", "0.26", "--out", cal.to_str().unwrap()]);
    assert!(printed.contains("residual") && printed.contains("confidence"), "{printed}");
    let found: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    for (axis, want) in truth.iter().enumerate() {
        let got = found["top_rotation_deg"][axis].as_f64().unwrap();
        assert!((got - want).abs() < 0.1, "axis {axis}: found {got}, rendered {want}\n{printed}");
    }
    assert_eq!(found["baseline_m"], 0.26);

    let sgm = |top: &str, bottom: &str, rig: &[&str]| {
        let out = tmp.path().join("sgm");
        let mut args = vec!["sgm", "--top", top, "--bottom", bottom, "--out", out.to_str().unwrap()];
        args.extend_from_slice(rig);
        valid_percent(&ok(&args))
    };
    let reference = sgm(&view(&aligned, "Up"), &view(&aligned, "Left_Down"), &["--baseline", "0.26"]);
    let as_aligned = sgm(&view(&turned, "Up"), &view(&turned, "Left_Down"), &["--baseline", "0.26"]);
    let rectified = sgm(&view(&turned, "Up"), &view(&turned, "Left_Down"), &["--rig", cal.to_str().unwrap()]);
    assert!(as_aligned < 0.3 * reference, "a turned camera taken as aligned: {as_aligned} % vs {reference} %");
    assert!(rectified > 0.8 * reference, "rectified: {rectified} % vs aligned rig {reference} %");

    // One way to give the rig: --baseline and --rig together are refused.
    let o = run(&["sgm", "--top", "a", "--bottom", "b", "--baseline", "0.2", "--rig", cal.to_str().unwrap(), "--out", "x"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--rig"));
    let o = run(&["synth", "--count", "1", "--seed", "1", "--out", "x", "--top-rotation=1,2"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("YAW,PITCH,ROLL"));
}

#[test]
fn a_tilted_baseline_is_rendered_recorded_and_matched_through() {
    let tmp = tempfile::tempdir().unwrap();
    let (tilted, aligned) = (tmp.path().join("tilted"), tmp.path().join("aligned"));
    for (dir, extra) in [(&tilted, Some("--baseline-direction=0.05,-0.03,1")), (&aligned, None)] {
        let mut args = vec!["synth", "--count", "1", "--seed", "32", "--width", "512", "--out", dir.to_str().unwrap()];
        args.extend(extra);
        ok(&args);
    }
    // synth records the unit vector it rendered along.
    let rig: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(tilted.join("rig.json")).unwrap()).unwrap();
    let d: Vec<f64> = (0..3).map(|i| rig["baseline_direction"][i].as_f64().unwrap()).collect();
    let n = (0.05f64 * 0.05 + 0.03 * 0.03 + 1.0).sqrt();
    assert!((d[0] - 0.05 / n).abs() < 1e-12 && (d[1] + 0.03 / n).abs() < 1e-12 && (d[2] - 1.0 / n).abs() < 1e-12, "{d:?}");
    let sgm = |dir: &Path, rig: &[&str]| {
        let out = tmp.path().join("sgm");
        let mut args = vec!["sgm".to_owned(), "--top".to_owned(), view(dir, "Up"), "--bottom".to_owned(), view(dir, "Left_Down"), "--out".to_owned(), out.to_str().unwrap().to_owned()];
        args.extend(rig.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let printed = ok(&args);
        (valid_percent(&printed), printed.contains("rectify_ms="))
    };
    let (reference, _) = sgm(&aligned, &["--baseline", "0.26"]);
    let (as_vertical, _) = sgm(&tilted, &["--baseline", "0.26"]);
    let (rectified, timed) = sgm(&tilted, &["--rig", tilted.join("rig.json").to_str().unwrap()]);
    assert!(as_vertical < 0.75 * reference, "a tilted baseline taken as vertical: {as_vertical} % vs {reference} %");
    assert!(rectified > 0.8 * reference && timed, "through the tilted rig: {rectified} % vs vertical rig {reference} %");
    // calibrate finds the direction on request and writes it; without the request it keeps the
    // baseline vertical.
    let cal = tmp.path().join("cal.json");
    let (up, down) = (view(&tilted, "Up"), view(&tilted, "Left_Down"));
    let calibrate = |extra: &[&str]| {
        let mut args = vec!["calibrate", "--top", &up, "--bottom", &down, "--baseline", "0.26", "--out", cal.to_str().unwrap()];
        args.extend_from_slice(extra);
        let printed = ok(&args);
        let found: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
        let f: Vec<f64> = (0..3).map(|i| found["baseline_direction"][i].as_f64().unwrap()).collect();
        (f, printed)
    };
    // One 512-wide pair pins the direction to a degree or so (the baseline is 3.3° off vertical):
    // in a room a tilt and a pitch or roll move the matches much alike (more pairs, finer images).
    let (found, printed) = calibrate(&["--estimate-baseline-direction"]);
    let angle = found.iter().zip(&d).map(|(a, b)| a * b).sum::<f64>().clamp(-1.0, 1.0).acos().to_degrees();
    assert!(angle < 1.0 && printed.contains("from vertical"), "direction {found:?} is {angle:.3}° off {d:?}\n{printed}");
    let (found, _) = calibrate(&[]);
    assert_eq!(found, [0.0, 0.0, 1.0]);
    let o = run(&["synth", "--count", "1", "--seed", "1", "--out", "x", "--baseline-direction=1,0,1"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("baseline_direction"));
}
