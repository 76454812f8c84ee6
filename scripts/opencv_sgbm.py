#!/usr/bin/env python3
"""OpenCV StereoSGBM on vertical 360° pairs, timed inside the process (the other half of
`panodepth bench sgm`).

Vertical stereo is turned into OpenCV's horizontal stereo by transposing: left = fliplr(bottomᵀ),
right = fliplr(topᵀ). Left pixel (r, c) = bottom (x = r, y = H−1−c); right (r, c − d) = top
(x = r, y = H−1−c+d) = top (x, y + d): OpenCV's match left(c) ↔ right(c − d) is our bottom (x, y) ↔
top (x, y + d), and the disparity map, in the left image's grid, maps back to the bottom's grid by
the inverse transform (disp_bottom = fliplr(disp)ᵀ).

Inputs: PAIRS_DIR/pair_<i>_top.png and pair_<i>_bottom.png. Writes OUT_DIR/<mode>_<i>.npy (float32
rows, H×W, NaN invalid) and prints one JSON line: {mode: [median ms per pair]}.
"""
import argparse
import json
import os
import time

import cv2
import numpy as np

MODES = {"SGBM": cv2.STEREO_SGBM_MODE_SGBM, "HH": cv2.STEREO_SGBM_MODE_HH, "SGBM_3WAY": cv2.STEREO_SGBM_MODE_SGBM_3WAY}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs-dir", required=True)
    ap.add_argument("--pairs", type=int, required=True)
    ap.add_argument("--num-disparities", type=int, required=True)
    ap.add_argument("--block-size", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--modes", default="HH,SGBM_3WAY,SGBM")
    ap.add_argument("--out-dir", required=True)
    a = ap.parse_args()
    if a.num_disparities % 16:
        raise SystemExit(f"numDisparities {a.num_disparities} must be a multiple of 16 for OpenCV")
    cv2.setNumThreads(a.threads)
    bs = a.block_size
    pairs = []
    for i in range(a.pairs):
        imgs = []
        for cam in ("top", "bottom"):
            path = os.path.join(a.pairs_dir, f"pair_{i}_{cam}.png")
            img = cv2.imread(path, cv2.IMREAD_COLOR)
            if img is None:
                raise SystemExit(f"cannot read {path}")
            imgs.append(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        top, bottom = imgs
        left = np.ascontiguousarray(np.fliplr(bottom.T))
        right = np.ascontiguousarray(np.fliplr(top.T))
        pairs.append((left, right))
    result = {}
    for name in a.modes.split(","):
        matcher = cv2.StereoSGBM_create(
            minDisparity=0,
            numDisparities=a.num_disparities,
            blockSize=bs,
            P1=8 * bs * bs,
            P2=32 * bs * bs,
            disp12MaxDiff=1,
            preFilterCap=63,
            uniquenessRatio=10,
            speckleWindowSize=0,
            speckleRange=0,
            mode=MODES[name],
        )
        per_pair = []
        for i, (left, right) in enumerate(pairs):
            disp = matcher.compute(left, right)  # warm-up
            times = []
            for _ in range(a.repeat):
                t = time.perf_counter()
                disp = matcher.compute(left, right)
                times.append((time.perf_counter() - t) * 1e3)
            per_pair.append(float(np.median(times)))
            d = disp.astype(np.float32) / 16.0
            d[disp < 0] = np.nan
            np.save(os.path.join(a.out_dir, f"{name}_{i}.npy"), np.ascontiguousarray(np.fliplr(d).T))
        result[name] = per_pair
    print(json.dumps(result))


if __name__ == "__main__":
    main()
