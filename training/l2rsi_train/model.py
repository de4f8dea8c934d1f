"""The shared encoder: one-hot semantic image -> L2-normalised global descriptor.

Input  float32 [N, 5, P, P] (one-hot of classes 0..4, SPEC §4), any P divisible by 16.
Output float32 [N, D], unit L2 norm.

Architecture (compact ResNet for CPU training; the paper uses MAE-B, far too heavy here):
  stem    conv3x3 stride 2 (5 -> 32) + BN + ReLU                 P/2   (128 px -> 64)
  stage 1 residual blocks, 32 ch, first stride 2                 P/4   (32 px)
  stage 2 residual blocks, 64 ch, first stride 2                 P/8
  stage 3 residual blocks, 128 ch, first stride 2                P/16
  stage 4 residual blocks, 256 ch, first stride 2                P/32  (4 x 4)
(default strides 2,2,2,2 and one block per stage: about 2x faster to train than stage 1 at stride 1 (measured), same
parameters; `strides=(1,2,2,2)` gives the 64-px stage 1 / 8 x 8 variant.)
  GeM pooling (learnable p, init 3)  ->  linear 256 -> D  ->  L2 norm
Blocks are the ResNet "basic block" (two 3x3 conv + BN, identity or 1x1-conv shortcut).
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

NUM_CLASSES = 5
CLASSES = "unknown,road,sidewalk,vegetation,building"


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.short = None
        if stride != 1 or cin != cout:
            self.short = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        s = x if self.short is None else self.short(x)
        return F.relu(y + s)


class GeM(nn.Module):
    """Generalised-mean pooling over H, W (Radenović et al.), learnable exponent p."""

    def __init__(self, p: float = 3.0, eps: float = 1e-6):
        super().__init__()
        self.p = nn.Parameter(torch.tensor(float(p)))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.p.clamp(min=1.0)
        return x.clamp(min=self.eps).pow(p).mean(dim=(2, 3)).pow(1.0 / p)


class Encoder(nn.Module):
    def __init__(self, channels=(32, 64, 128, 256), blocks=(1, 1, 1, 1), dim: int = 256, in_ch: int = NUM_CLASSES,
                 strides=(2, 2, 2, 2)):
        super().__init__()
        self.config = {"channels": list(channels), "blocks": list(blocks), "dim": dim, "in_ch": in_ch,
                       "strides": list(strides)}
        c0 = channels[0]
        self.stem = nn.Sequential(nn.Conv2d(in_ch, c0, 3, 2, 1, bias=False), nn.BatchNorm2d(c0), nn.ReLU(inplace=True))
        layers, cin = [], c0
        for c, n, st in zip(channels, blocks, strides):
            for j in range(n):
                layers.append(BasicBlock(cin, c, st if j == 0 else 1))
                cin = c
        self.stages = nn.Sequential(*layers)
        self.pool = GeM()
        self.fc = nn.Linear(cin, dim)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        # Zero-init the last BN of each residual branch: every block starts as identity (stabler from scratch).
        for m in self.modules():
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.stages(self.stem(x))
        x = self.fc(self.pool(x))
        return F.normalize(x, p=2.0, dim=1, eps=1e-12)


def build(config: dict) -> Encoder:
    return Encoder(tuple(config["channels"]), tuple(config["blocks"]), int(config["dim"]), int(config.get("in_ch", NUM_CLASSES)),
                   tuple(config.get("strides", (2, 2, 2, 2))))


def one_hot(classes: torch.Tensor) -> torch.Tensor:
    """uint8/long [N, P, P] class indices -> float32 [N, 5, P, P] one-hot (SPEC §4), contiguous NCHW.
    Values outside 0..4 become all-zero (the service never sends them)."""
    c = classes.long()
    c = torch.where((c >= 0) & (c < NUM_CLASSES), c, NUM_CLASSES)
    oh = F.one_hot(c, NUM_CLASSES + 1)[..., :NUM_CLASSES].permute(0, 3, 1, 2)
    return oh.to(torch.float32).contiguous()


def param_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
