#!/usr/bin/env python3
"""Self-calibration on real pairs turned by known rotations.

For every pair ROOT/<set>/top/<name>.png + ROOT/<set>/bottom/<name>.png, the top image is turned
by a few known rotations -- yaw by whole-column shifts, pitch and roll by OpenCV's remap (a
resampler independent of panodepth's own) -- then `panodepth calibrate` estimates the rotation and
`panodepth sgm --rig` matches the turned pair through it. Prints, per case, the rotation found, its
error per axis, SGM's valid fraction for the unturned pair, the turned pair taken as aligned and
the turned pair rectified, and how far the rectified pair's depth is from the unturned pair's (the
mean relative difference on the pixels both keep: what resampling costs SGM's accuracy). With
--as-is, every pair is also calibrated as it is (a captured rig).

With --optics SIGMA both images first go through a Gaussian lens blur of SIGMA pixels, as a real
camera's optics would: the rendered pairs are sharp to the pixel, so that no resampler can turn
one and turn it back without loss, where a camera's band-limited image can be.

  scripts/rig-check.py ROOT [--baseline 0.2] [--panodepth target/release/panodepth] [--as-is] [--optics SIGMA]

Needs numpy and opencv-python-headless (scripts/setup-bench-venv.sh makes .venvs/bench with both).
Rotation convention (rig.json's top_rotation_deg): R = Rz(yaw) Ry(pitch) Rx(roll) takes directions
in the top camera's frame to the bottom camera's; the raw top image shows, at its own direction u,
what the aligned top camera shows at R u.
"""
import argparse
import json
import pathlib
import re
import subprocess
import sys
import tempfile

import cv2
import numpy as np

from lens import lens


def rotation(yaw, pitch, roll):
    y, p, r = np.radians([yaw, pitch, roll])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return rz @ ry @ rx


def turn(img, yaw_cols, pitch, roll):
    """The top image of a camera turned by yaw (whole columns), pitch and roll (degrees)."""
    h, w = img.shape[:2]
    # Yaw +k columns: a scene point appears k columns to the left in the turned image.
    out = np.roll(img, -yaw_cols, axis=1)
    if pitch == 0 and roll == 0:
        return out
    m = rotation(0.0, pitch, roll)
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    lon = xs * 2 * np.pi / w - np.pi
    lat = np.pi / 2 - ys * np.pi / h
    u = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], axis=-1)
    v = u @ m.T
    lon_v = np.arctan2(v[..., 1], v[..., 0])
    lat_v = np.arcsin(np.clip(v[..., 2], -1, 1))
    map_x = ((lon_v + np.pi) * w / (2 * np.pi) - 0.5).astype(np.float32)
    map_y = ((np.pi / 2 - lat_v) * h / np.pi - 0.5).astype(np.float32)
    return cv2.remap(out, map_x, map_y, interpolation=cv2.INTER_CUBIC, borderMode=cv2.BORDER_WRAP)


def blurred(path, sigma, out):
    """The image at `path` through a lens of `sigma` pixels, saved to `out`."""
    cv2.imwrite(str(out), lens(cv2.imread(str(path), cv2.IMREAD_COLOR), sigma))
    return out


def run(cmd):
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed:\n{res.stderr}")
    return res.stdout


def valid(pd, top, bottom, rig_args, out):
    text = run([pd, "sgm", "--top", top, "--bottom", bottom, *rig_args, "--out", out])
    return float(re.search(r"valid=([0-9.]+)%", text).group(1))


def depth(out):
    return np.load(pathlib.Path(out) / "depth.npy")


def difference(a, b):
    """Mean relative difference of two depth maps on the pixels both keep."""
    both = np.isfinite(a) & np.isfinite(b)
    return float(np.mean(np.abs(a[both] / b[both] - 1.0)))


def calibrate(pd, top, bottom, baseline, out):
    text = run([pd, "calibrate", "--top", top, "--bottom", bottom, "--baseline", str(baseline), "--out", out])
    found = json.loads(pathlib.Path(out).read_text())
    ms = float(re.search(r"; (\d+) ms", text).group(1))
    return found, ms, text


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root", type=pathlib.Path)
    ap.add_argument("--baseline", type=float, default=0.2)
    ap.add_argument("--panodepth", default="target/release/panodepth")
    ap.add_argument("--as-is", action="store_true")
    ap.add_argument("--optics", type=float, default=0.0, metavar="SIGMA")
    args = ap.parse_args()
    cases = [(3, 0.0, 0.0), (-8, 0.0, 0.0), (0, 2.0, 0.0), (0, 0.0, -2.5), (5, -1.5, 2.0), (-7, 2.8, -2.9)]
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="rig-check-"))
    pd = args.panodepth
    print("| pair | turned by (yaw, pitch, roll) ° | found ° | error ° (max) | calibrate ms | "
          "SGM valid: unturned / turned as aligned / rectified | rectified depth vs unturned |")
    print("|---|---|---|---|---|---|---|")
    for top_path in sorted(args.root.glob("*/top/*.png")):
        bottom_path = top_path.parent.parent / "bottom" / top_path.name
        if not bottom_path.is_file():
            continue
        name = f"{top_path.parent.parent.name}/{top_path.stem}"
        if args.optics > 0:
            top_path, bottom_path = (blurred(p, args.optics, tmp / f"lens-{p.parent.name}.png") for p in (top_path, bottom_path))
        aligned = [ "--baseline", str(args.baseline)]
        base = valid(pd, str(top_path), str(bottom_path), aligned, str(tmp / "sgm"))
        unturned = depth(tmp / "sgm")
        if args.as_is:
            found, ms, _ = calibrate(pd, str(top_path), str(bottom_path), args.baseline, str(tmp / "rig.json"))
            rect = valid(pd, str(top_path), str(bottom_path), ["--rig", str(tmp / "rig.json")], str(tmp / "sgm"))
            f = found["top_rotation_deg"]
            print(f"| {name} | as captured | {f[0]:+.3f}, {f[1]:+.3f}, {f[2]:+.3f} (σ {max(found['std_deg']):.3f}) | – | "
                  f"{ms:.0f} | {base:.1f} / – / {rect:.1f} | {difference(depth(tmp / 'sgm'), unturned):.4f} |")
        img = cv2.imread(str(top_path), cv2.IMREAD_COLOR)
        w = img.shape[1]
        for yaw_cols, pitch, roll in cases:
            truth = np.array([yaw_cols * 360.0 / w, pitch, roll])
            turned = tmp / "top.png"
            cv2.imwrite(str(turned), turn(img, yaw_cols, pitch, roll))
            found, ms, _ = calibrate(pd, str(turned), str(bottom_path), args.baseline, str(tmp / "rig.json"))
            f = np.array(found["top_rotation_deg"])
            err = np.abs(f - truth)
            as_aligned = valid(pd, str(turned), str(bottom_path), aligned, str(tmp / "sgm"))
            rect = valid(pd, str(turned), str(bottom_path), ["--rig", str(tmp / "rig.json")], str(tmp / "sgm"))
            print(f"| {name} | {truth[0]:+.3f}, {truth[1]:+.3f}, {truth[2]:+.3f} | {f[0]:+.3f}, {f[1]:+.3f}, {f[2]:+.3f} | "
                  f"{err.max():.3f} | {ms:.0f} | {base:.1f} / {as_aligned:.1f} / {rect:.1f} | "
                  f"{difference(depth(tmp / 'sgm'), unturned):.4f} |")


if __name__ == "__main__":
    main()
