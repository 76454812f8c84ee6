#!/usr/bin/env bash
# Reproduces the shipped models/padenet-lite.onnx and the tables of models/MODEL_CARD.md:
# renders the synthetic rooms, trains the lite PADENet with each regimen on the same budget,
# exports the fused run, and evaluates all of them with `panodepth eval`.
#
# Not part of CI (it takes about an hour on 2 cores). Knobs: EPOCHS, BATCHES (per epoch),
# WORK (scratch folder), REGIMENS.
set -euo pipefail
cd "$(dirname "$0")/.."

WORK=${WORK:-target/train}
EPOCHS=${EPOCHS:-8}
BATCHES=${BATCHES:-150}
REGIMENS=${REGIMENS:-"supervised unsupervised fused"}
VERSION=${VERSION:-$(date -u +%Y.%m.%d)}

bash scripts/fetch-onnxruntime.sh
cargo build --locked --bin panodepth --bin panodepth-train
PD=target/debug/panodepth
PT=target/debug/panodepth-train

mkdir -p "$WORK"
# Seeds never reused across splits: training 101, validation 202, test 303, shifted test 404.
[ -f "$WORK/train256/split.txt" ] || $PD synth --out "$WORK/train256" --count 1000 --seed 101 --width 256
[ -f "$WORK/val256/split.txt" ] || $PD synth --out "$WORK/val256" --count 40 --seed 202 --width 256
[ -f "$WORK/test512/split.txt" ] || $PD synth --out "$WORK/test512" --count 60 --seed 303 --width 512
[ -f "$WORK/shifted512/split.txt" ] || $PD synth --out "$WORK/shifted512" --count 60 --seed 404 --width 512 --preset shifted

for r in $REGIMENS; do
  $PT fit --variant lite --data "$WORK/train256" --val "$WORK/val256" --regimen "$r" \
    --epochs "$EPOCHS" --max-batches-per-epoch "$BATCHES" --width 256 --batch-size 2 --lr 1e-4 \
    --seed 1 --out "$WORK/runs/$r"
  $PT export --weights "$WORK/runs/$r/best.bpk" --out "$WORK/runs/$r/padenet-lite.onnx" \
    --native-width 256 --name padenet-lite --model-version "$VERSION-$r"
done

for r in $REGIMENS; do
  for set in test512 shifted512; do
    $PD eval --model "$WORK/runs/$r/padenet-lite.onnx" --data "$WORK/$set" --json > "$WORK/runs/$r/eval-$set.json"
    echo "$r $set: $(cat "$WORK/runs/$r/eval-$set.json")"
  done
done

if [ -f "$WORK/runs/fused/padenet-lite.onnx" ]; then
  cp "$WORK/runs/fused/padenet-lite.onnx" models/padenet-lite.onnx
  echo "models/padenet-lite.onnx updated"
fi
