#!/usr/bin/env bash
# One command: set up the OpenCV venv, build release, run `panodepth bench sgm` (our SGM, pyramid and
# full search, vs OpenCV StereoSGBM HH / 3WAY / SGBM on synthetic rooms, in one process run, interleaved).
# Extra arguments go to `panodepth bench sgm` (e.g. --max-disparity 64,128 --record docs/performance.md).
# Honours CARGO_TARGET_DIR.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
scripts/setup-bench-venv.sh
cargo build --release --bin panodepth
target_dir="${CARGO_TARGET_DIR:-$root/target}"
exec "$target_dir/release/panodepth" bench sgm --python "$root/.venvs/bench/bin/python" "$@"
