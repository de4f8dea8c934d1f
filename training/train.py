#!/usr/bin/env python3
"""Train the shared L2RSI encoder.

  python training/train.py --data DIR --out DIR [--epochs N] [--batch 64] [--seed 1] [--resume]
                           [--threads 2] [--device cpu|cuda]      (--help for the rest)
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from l2rsi_train.trainer import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
