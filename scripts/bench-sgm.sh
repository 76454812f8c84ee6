#!/usr/bin/env bash
# One command: set up the OpenCV venv, build release, run `panodepth bench sgm` (our SGM, 8 and 4
# paths, vs OpenCV StereoSGBM HH / 3WAY / SGBM on synthetic rooms, in one process run, interleaved).
# Extra arguments go to `panodepth bench sgm` (e.g. --width 1024 --max-disparity 64 --threads 2).
# Honours CARGO_TARGET_DIR.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
scripts/setup-bench-venv.sh
cargo build --release --bin panodepth
target_dir="${CARGO_TARGET_DIR:-$root/target}"
exec "$target_dir/release/panodepth" bench sgm --python "$root/.venvs/bench/bin/python" "$@"
