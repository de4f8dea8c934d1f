"""L2RSI encoder training recipe (optional; needs PyTorch: bash training/setup.sh)."""
