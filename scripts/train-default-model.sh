#!/usr/bin/env bash
# Reproduces the tables of models/MODEL_CARD.md and the first stage of the shipped model
# (the second, supervised steps from that export with `fit --init-weights`, is in the card):
# renders the synthetic rooms, trains the lite PADENet with each regimen on the same budget,
# exports every run, evaluates all of them with `panodepth eval` (Table 1: held-out standard
# rooms; Table 2: the shifted preset, with and without SGM fusion) and, with SHIP=1, copies the
# fused run to models/ (off by default: the shipped model has trained longer than this).
#
# Not part of CI: at the defaults (4 epochs × 120 batches of 2 = 480 steps per regimen) it takes
# about 1.5 hours of 2 free cores. Knobs: EPOCHS, BATCHES (per epoch), LR, WORK (scratch folder),
# REGIMENS, VERSION. Each run resumes if interrupted (run the script again); raising EPOCHS
# extends finished runs.
set -euo pipefail
cd "$(dirname "$0")/.."

WORK=${WORK:-target/train}
EPOCHS=${EPOCHS:-4}
BATCHES=${BATCHES:-120}
# The paper uses 1e-4 for 20 epochs on 6826 images; this budget is ~1 % of that, so the rate is higher.
LR=${LR:-5e-4}
REGIMENS=${REGIMENS:-"supervised unsupervised fused"}
VERSION=${VERSION:-$(date -u +%Y.%m.%d)}

bash scripts/fetch-onnxruntime.sh
cargo build --locked --workspace --bin panodepth --bin panodepth-train
PD=$PWD/target/debug/panodepth
PT=$PWD/target/debug/panodepth-train

mkdir -p "$WORK"
cd "$WORK"
# Seeds never reused across splits: training 101, validation 202, test 303, shifted test 404.
[ -f train256/split.txt ] || $PD synth --out train256 --count 1000 --seed 101 --width 256
[ -f val256/split.txt ] || $PD synth --out val256 --count 40 --seed 202 --width 256
[ -f test512/split.txt ] || $PD synth --out test512 --count 60 --seed 303 --width 512
[ -f shifted512/split.txt ] || $PD synth --out shifted512 --count 60 --seed 404 --width 512 --preset shifted

for r in $REGIMENS; do
  # One rayon thread per run: runs are then bitwise reproducible, and several can share the cores.
  RAYON_NUM_THREADS=${RAYON_NUM_THREADS:-1} $PT fit --variant lite --data train256 --val val256 --regimen "$r" \
    --epochs "$EPOCHS" --max-batches-per-epoch "$BATCHES" --width 256 --batch-size 2 --lr "$LR" \
    --seed 1 --max-val-samples 20 --checkpoint-every 50 --steady-window 40 --steady-tolerance 0.02 \
    --switch-max-fraction 0.5 --jitter 0.2 --quiet --out "runs/$r"
  $PT export --weights "runs/$r/best.bpk" --out "runs/$r/padenet-lite.onnx" \
    --native-width 256 --name padenet-lite --model-version "$VERSION-$r"
done

for r in $REGIMENS; do
  for set in test512 shifted512; do
    $PD eval --model "runs/$r/padenet-lite.onnx" --data "$set" --json > "runs/$r/eval-$set.json"
    echo "$r $set: $(cat "runs/$r/eval-$set.json")"
  done
done

cd - > /dev/null
if [ "${SHIP:-0}" = 1 ] && [ -f "$WORK/runs/fused/padenet-lite.onnx" ]; then
  cp "$WORK/runs/fused/padenet-lite.onnx" models/padenet-lite.onnx
  echo "models/padenet-lite.onnx updated"
fi
