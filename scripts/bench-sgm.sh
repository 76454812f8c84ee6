#!/usr/bin/env bash
# One command: set up the OpenCV venv, build release, run `panodepth bench sgm` (our SGM vs OpenCV
# StereoSGBM HH / 3WAY / SGBM on synthetic rooms). Extra arguments go to `panodepth bench sgm`.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
scripts/setup-bench-venv.sh
cargo build --release --bin panodepth
exec target/release/panodepth bench sgm --python .venvs/bench/bin/python "$@"
