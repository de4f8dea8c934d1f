#!/usr/bin/env bash
# Optional: trains the learned encoder on the benchmark's Liechtenstein training drives and
# exports it to models/$NAME.onnx. Needs the drives of `STEPS="world drives" scripts/bench_accuracy.sh`.
# Usage: scripts/train_encoder.sh [--data-only]
# Env: EPOCHS (12), NAME (l2rsi-cnn-v1), OUT (var/bench), DATA ($OUT/train-data), RUN (var/runs/$NAME), DEVICE (cpu), TRAIN_ARGS
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-var/bench}
NAME=${NAME:-l2rsi-cnn-v1}
RUN=${RUN:-var/runs/$NAME}
EPOCHS=${EPOCHS:-12}
DEVICE=${DEVICE:-cpu}
BIN=target/release/l2rsi
. scripts/bench_lib.sh
DRIVES=$OUT/drives
DATA=${DATA:-$OUT/train-data}
cargo build --release --locked
if [ ! -f "$DATA/queries.json" ]; then
  train=()
  for d in "$DRIVES"/li-train-*; do train+=(--train "$d"); done
  if [ ${#train[@]} -eq 0 ]; then
    echo "train_encoder: no training drives in $DRIVES (run STEPS=\"world drives\" scripts/bench_accuracy.sh)" >&2
    exit 1
  fi
  # Map submaps around the training drives, none within 200 m of a test query (SPEC §6).
  "$BIN" dataset export --raster "$OUT/liechtenstein/satellite.tif" "${train[@]}" --val "$DRIVES/li-dev" \
    --exclude-near "$DRIVES/li-test" --exclude-radius-m 200 --margin-m 100 --out "$DATA"
fi
if [ "${1:-}" = "--data-only" ]; then exit 0; fi
train_and_export "$NAME" "$RUN" "$DATA" --data "$DATA"
echo "exported models/$NAME.onnx; measure it with: scripts/bench_accuracy.sh models/$NAME.onnx"
