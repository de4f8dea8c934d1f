#!/usr/bin/env bash
# Creates the training environment .deps/train-venv (optional: the service and its CI do not need it).
#
# PyTorch comes from plain PyPI. The CPU-only wheels (torch==X+cpu) live only on PyTorch's own
# index, which this project's machines cannot reach; on Linux x86_64 the PyPI wheel is the CUDA
# build and pulls the nvidia-* runtime libraries (several GB). It runs fine on a CPU-only machine
# and the same venv trains on a GPU with --device cuda. Set L2RSI_TORCH_INDEX to a reachable
# PyTorch index URL (e.g. .../whl/cpu) to get the small CPU-only wheel instead.
#
# Usage: bash training/setup.sh            (idempotent: re-running only checks the pins)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${L2RSI_TRAIN_VENV:-$ROOT/.deps/train-venv}"

TORCH_VERSION=2.15.0
PINS=(numpy==2.4.6 onnx==1.23.2 onnxscript==0.7.2 onnxruntime==1.31.1 pytest==9.2.0)

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV" >&2
  python3 -m venv "$VENV"
fi
PY="$VENV/bin/python"
start=$(date +%s)
if [ -n "${L2RSI_TORCH_INDEX:-}" ]; then
  "$PY" -m pip install --quiet --index-url "$L2RSI_TORCH_INDEX" "torch==$TORCH_VERSION"
else
  "$PY" -m pip install --quiet "torch==$TORCH_VERSION"
fi
"$PY" -m pip install --quiet "${PINS[@]}"
end=$(date +%s)
"$PY" - <<'PY'
import torch, onnx, onnxruntime, numpy
print(f"setup: torch {torch.__version__} (cuda build: {torch.version.cuda}, cuda available: {torch.cuda.is_available()}), "
      f"onnx {onnx.__version__}, onnxruntime {onnxruntime.__version__}, numpy {numpy.__version__}")
PY
echo "setup: pip took $((end - start)) s; venv size $(du -sh "$VENV" | cut -f1)" >&2
echo "setup: run training with $PY training/train.py --help" >&2
