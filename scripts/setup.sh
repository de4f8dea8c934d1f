#!/usr/bin/env bash
# Installs what l2rsi needs beyond cargo into the project folder (never system-wide):
# ONNX Runtime 1.31.1 from its PyPI wheel (the `ort` crate loads it dynamically), plus the
# `onnx` package used to rebuild the baseline encoder. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
DEPS=.deps/python
LIB="$DEPS/onnxruntime/capi/libonnxruntime.so.1.31.1"
if [ ! -f "$LIB" ] || [ ! -d "$DEPS/onnx" ]; then
  echo "setup: installing onnxruntime==1.31.1, onnx, numpy into $DEPS" >&2
  python3 -m pip install --quiet --disable-pip-version-check --no-warn-script-location \
    --target "$DEPS" onnxruntime==1.31.1 onnx==1.* numpy 2>&1 | grep -v "Running pip as the 'root' user" >&2 || true
fi
if [ ! -f "$LIB" ]; then
  echo "setup: $LIB is missing after the install; check that PyPI is reachable" >&2
  exit 1
fi
