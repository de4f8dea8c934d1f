#!/usr/bin/env bash
# Issue 15: a smaller encoder distilled from the shipped one (models/$NAME.onnx and its int8
# quantisation). The student has the teacher's layout at CHANNELS (half the width by default: a
# quarter of the convolution cost) and is trained on the teacher's data (scripts/train_robust.sh
# --data-only: the same sensor-randomised drives in Liechtenstein and Baltimore, away from every
# test drive) with the same recipe, plus a pull towards the teacher's descriptor of every image
# (training/README.md, "Distilling a smaller encoder").
# Usage: scripts/train_distilled.sh
# Env: OUT (var/bench), NAME (l2rsi-cnn-v3-small), TEACHER (models/l2rsi-cnn-v3.onnx, float32),
#      CHANNELS (16,32,64,128), EPOCHS (12), DISTILL_WEIGHT (10), TRAIN_ARGS, DEVICE (cpu)
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-var/bench}
NAME=${NAME:-l2rsi-cnn-v3-small}
TEACHER=${TEACHER:-models/l2rsi-cnn-v3.onnx}
CHANNELS=${CHANNELS:-16,32,64,128}
RUN=var/runs/$NAME
. scripts/bench_lib.sh
# The teacher's training data (its dataset folders are named after the teacher).
TEACHER_NAME=$(basename "$TEACHER" .onnx)
OUT=$OUT NAME=$TEACHER_NAME scripts/train_robust.sh --data-only
LI_DATA=$OUT/train-data-$TEACHER_NAME-li
BAL_DATA=$OUT/train-data-$TEACHER_NAME-baltimore
train_and_export "$NAME" "$RUN" "$LI_DATA" --data "$LI_DATA" "$BAL_DATA" --drop-buildings-p 0.15 \
  --channels "$CHANNELS" --teacher "$TEACHER" --distill-weight "${DISTILL_WEIGHT:-10}"
PYTHONPATH=.deps/python python3 training/quantize.py --model "models/$NAME.onnx" --data "$LI_DATA" \
  --out "models/$NAME-int8.onnx"
(cd models && sha256sum "$NAME-int8.onnx" > "$NAME-int8.onnx.sha256")
echo "exported models/$NAME.onnx and models/$NAME-int8.onnx"
