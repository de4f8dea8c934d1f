#!/usr/bin/env python3
"""Measures the encoder's parameter count and training / inference speed on this machine.

  python training/bench.py [--blocks 1,1,1,1] [--batch 64] [--threads 2] [--steps 5] [--device cpu]
`--batch` is in pairs (a training step runs 2 x batch images forward + backward)."""
import argparse
import json
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from l2rsi_train.metrics import symmetric_info_nce  # noqa: E402
from l2rsi_train.model import Encoder, one_hot, param_count  # noqa: E402

p = argparse.ArgumentParser()
p.add_argument("--blocks", default="1,1,1,1")
p.add_argument("--channels", default="32,64,128,256")
p.add_argument("--batch", type=int, default=64)
p.add_argument("--threads", type=int, default=2)
p.add_argument("--steps", type=int, default=5)
p.add_argument("--strides", default="2,2,2,2")
p.add_argument("--amp", action="store_true", help="bf16 autocast")
p.add_argument("--px", type=int, default=128)
p.add_argument("--device", default="cpu")
p.add_argument("--channels-last", action="store_true")
a = p.parse_args()
torch.set_num_threads(a.threads)
torch.manual_seed(0)
m = Encoder(tuple(int(v) for v in a.channels.split(",")), tuple(int(v) for v in a.blocks.split(",")),
            strides=tuple(int(v) for v in a.strides.split(","))).to(a.device)
fmt = torch.channels_last if a.channels_last else torch.contiguous_format
m = m.to(memory_format=fmt)
opt = torch.optim.AdamW(m.parameters(), 1e-3)
x = one_hot(torch.randint(0, 5, (2 * a.batch, a.px, a.px))).to(a.device).contiguous(memory_format=fmt)
sync = torch.cuda.synchronize if a.device == "cuda" else (lambda: None)


def step():
    with torch.autocast(a.device, dtype=torch.bfloat16, enabled=a.amp):
        f = m(x)
    f = f.float()
    loss = symmetric_info_nce(f[: a.batch], f[a.batch:])
    opt.zero_grad()
    loss.backward()
    opt.step()


m.train()
step()
sync()
t0 = time.time()
for _ in range(a.steps):
    step()
sync()
train = 2 * a.batch * a.steps / (time.time() - t0)
m.eval()
with torch.no_grad():
    m(x)
    sync()
    t0 = time.time()
    for _ in range(a.steps):
        with torch.autocast(a.device, dtype=torch.bfloat16, enabled=a.amp):
            m(x)
    sync()
    infer = 2 * a.batch * a.steps / (time.time() - t0)
print(json.dumps({"blocks": a.blocks, "channels": a.channels, "params": param_count(m), "threads": a.threads,
                  "device": a.device, "channels_last": a.channels_last, "strides": a.strides, "amp": a.amp, "train_img_per_s": round(train, 1),
                  "infer_img_per_s": round(infer, 1)}))
