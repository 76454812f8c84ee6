#!/usr/bin/env bash
# The no-ground-truth check of issue 6 on real photographs: for every top/bottom pair under ROOT
# (ROOT/<set>/top/<name>.png with ROOT/<set>/bottom/<name>.png), rebuild the bottom view from
# the top one through the estimated depth (exact vertical-stereo geometry, |latitude| < 60°) and
# print the mean photometric error relative to that of a constant depth at the median, for the
# fused depth and for SGM alone. Lower is better; 1 means no better than a constant depth.
#
#   scripts/eval-real360.sh ROOT [BASELINE_M] [MODEL]
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=${1:?usage: scripts/eval-real360.sh ROOT [BASELINE_M] [MODEL]}
BASELINE=${2:-0.2}
MODEL=${3:-models/padenet-lite.onnx}

bash scripts/fetch-onnxruntime.sh
cargo build --locked --bin panodepth
PD=target/debug/panodepth

printf '| pair | fused ratio | SGM ratio |\n|---|---|---|\n'
for top in "$ROOT"/*/top/*.png; do
  set_dir=$(dirname "$(dirname "$top")")
  bottom="$set_dir/bottom/$(basename "$top")"
  [ -f "$bottom" ] || continue
  ratio() {
    $PD eval-reprojection --top "$top" --bottom "$bottom" --baseline "$BASELINE" --model "$MODEL" --mode "$1" |
      sed -n 's/^ratio=//p'
  }
  printf '| %s/%s | %s | %s |\n' "$(basename "$set_dir")" "$(basename "$top" .png)" "$(ratio fused)" "$(ratio sgm)"
done
