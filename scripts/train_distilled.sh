#!/usr/bin/env bash
# Issue 15: a smaller encoder distilled from the shipped one (models/$NAME.onnx and its int8
# quantisation). The student has the teacher's layout at CHANNELS (half the width by default: a
# quarter of the convolution cost) and is trained on the teacher's data (scripts/train_robust.sh
# --data-only: the same sensor-randomised drives in Liechtenstein and Baltimore, away from every
# test drive) with the same recipe, plus a pull towards the teacher's descriptor of every image
# (training/README.md, "Distilling a smaller encoder").
# Usage: scripts/train_distilled.sh
# Env: OUT (var/bench), NAME (l2rsi-cnn-v3-small), TEACHER (models/l2rsi-cnn-v3.onnx, float32),
#      CHANNELS (16,32,64,128), EPOCHS (12), DISTILL_WEIGHT (10), TRAIN_ARGS, DEVICE (cpu),
#      ANDORRA_DRIVES and HOLD_BACK (scripts/train_robust.sh: a third region, Liechtenstein's south
#      held back; the datasets are then exported under NAME), GAP_SEVERITIES (scripts/train_robust.sh
#      step 3b: older maps of Liechtenstein and Andorra; the student sees them, the teacher the
#      current map) and GAP_P (0.5, the share of pairs shown an older map)
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-var/bench}
NAME=${NAME:-l2rsi-cnn-v3-small}
TEACHER=${TEACHER:-models/l2rsi-cnn-v3.onnx}
CHANNELS=${CHANNELS:-16,32,64,128}
RUN=var/runs/$NAME
. scripts/bench_lib.sh
# The teacher's training data (its dataset folders are named after the teacher), or with
# ANDORRA_DRIVES / HOLD_BACK set, the student's own (named after the student).
TEACHER_NAME=$(basename "$TEACHER" .onnx)
DATA_NAME=$TEACHER_NAME
if [ "${ANDORRA_DRIVES:-0}" != 0 ] || [ "${HOLD_BACK:-0}" != 0 ]; then DATA_NAME=$NAME; fi
if [ -n "${GAP_SEVERITIES:-}" ]; then DATA_NAME=$NAME; fi
mapfile -t lines < <(OUT=$OUT NAME=$DATA_NAME scripts/train_robust.sh --data-only | tail -n 16 | grep "/train-data-$DATA_NAME-")
datasets=() gaps=()
for l in "${lines[@]}"; do
  case $l in *=*) gaps+=("$l") ;; *) datasets+=("$l") ;; esac
done
[ "${#datasets[@]}" -ge 2 ] || { echo "train_distilled: scripts/train_robust.sh --data-only gave no datasets" >&2; exit 1; }
LI_DATA=${datasets[0]}
gap_args=()
if [ "${#gaps[@]}" -gt 0 ]; then gap_args=(--gap-data "${gaps[@]}" --gap-p "${GAP_P:-0.5}"); fi
train_and_export "$NAME" "$RUN" "$LI_DATA" --data "${datasets[@]}" "${gap_args[@]}" --drop-buildings-p 0.15 \
  --channels "$CHANNELS" --teacher "$TEACHER" --distill-weight "${DISTILL_WEIGHT:-10}"
PYTHONPATH=.deps/python python3 training/quantize.py --model "models/$NAME.onnx" --data "$LI_DATA" \
  --out "models/$NAME-int8.onnx"
(cd models && sha256sum "$NAME-int8.onnx" > "$NAME-int8.onnx.sha256")
echo "exported models/$NAME.onnx and models/$NAME-int8.onnx"
