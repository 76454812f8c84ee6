#!/usr/bin/env python3
"""SGM through a rectified (turned) top camera against an aligned rig, on synthetic rooms as
rendered and as a camera's sensor would see them.

`panodepth synth` renders each pixel from 2×2 rays, so its images are sharp to the pixel: two
cameras that sample a texture at different sub-pixel phases see different aliases of it, and no
resampler recovers the aligned view from the turned one. A sensor integrates the light over each
pixel's area, behind optics that blur further, so its images are band-limited. This script renders
the same rooms (same seed) aligned and turned, once at the width asked and once at FACTOR times it,
blurs the wide renders by a Gaussian lens of OPTICS pixels (at the width asked), reduces them to
the width asked by pixel-area averaging (the sensor's integration), and prints
`panodepth eval --mode sgm` (Abs Rel and valid fraction) for the four sets, with the turned rig's
ratios to the aligned one. The renders go to a temporary folder, removed at the end.

  scripts/optics-check.py [--seed 920] [--count 16] [--width 512] [--factor 4] [--optics 0.5]
                          [--top-rotation 1.5,2.5,-1.5] [--panodepth target/release/panodepth]

Needs numpy and opencv-python-headless (scripts/setup-bench-venv.sh makes .venvs/bench with both).
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile

import cv2

from lens import lens


def run(cmd):
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if res.returncode != 0:
        sys.exit(f"{' '.join(map(str, cmd))} failed:\n{res.stderr}")
    return res.stdout


def synth(pd, out, args, width, rotation):
    cmd = [pd, "synth", "--out", out, "--count", args.count, "--seed", args.seed, "--width", width]
    if rotation:
        cmd.append(f"--top-rotation={rotation}")
    run(cmd)


def sensor(wide, narrow, out, width, sigma):
    """`narrow` (the set at `width`) with its colour images replaced by `wide`'s, through a lens
    of `sigma` pixels at `width`, area-reduced."""
    out.mkdir()
    for f in os.listdir(narrow):
        if f.endswith(".png") and "_color_" in f:
            img = cv2.imread(str(wide / f), cv2.IMREAD_COLOR)
            img = lens(img, sigma * img.shape[1] / width)
            cv2.imwrite(str(out / f), cv2.resize(img, (width, width // 2), interpolation=cv2.INTER_AREA))
        else:
            os.symlink((narrow / f).resolve(), out / f)


def score(pd, data):
    sgm = json.loads(run([pd, "eval", "--data", data, "--mode", "sgm", "--json"]))["sgm"]
    return sgm["abs_rel"], 100.0 * sgm["valid_fraction"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=920)
    ap.add_argument("--count", type=int, default=16)
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--factor", type=int, default=4)
    ap.add_argument("--optics", type=float, default=0.5)
    ap.add_argument("--top-rotation", default="1.5,2.5,-1.5")
    ap.add_argument("--panodepth", default="target/release/panodepth")
    args = ap.parse_args()
    pd = args.panodepth
    rows = {}
    with tempfile.TemporaryDirectory(prefix="optics-check-") as tmp:
        tmp = pathlib.Path(tmp)
        for name, rotation in [("aligned", None), ("turned", args.top_rotation)]:
            narrow, wide = tmp / f"{name}-{args.width}", tmp / f"{name}-wide"
            synth(pd, narrow, args, args.width, rotation)
            synth(pd, wide, args, args.width * args.factor, rotation)
            sensor(wide, narrow, tmp / f"{name}-sensor", args.width, args.optics)
            rows[name] = {"rendered": score(pd, narrow), "sensor": score(pd, tmp / f"{name}-sensor")}
    print(f"seed {args.seed}, {args.count} rooms at {args.width}×{args.width // 2}; turned by "
          f"({args.top_rotation})°; sensor: rendered at {args.factor}×, a lens of {args.optics} px, area-reduced")
    print("| images | aligned Abs Rel / valid | turned Abs Rel / valid | turned ÷ aligned |")
    print("|---|---|---|---|")
    for kind in ["rendered", "sensor"]:
        (a, av), (t, tv) = rows["aligned"][kind], rows["turned"][kind]
        print(f"| {kind} | {a:.4f} / {av:.1f} % | {t:.4f} / {tv:.1f} % | {t / a:.2f} / {tv / av:.2f} |")


if __name__ == "__main__":
    main()
