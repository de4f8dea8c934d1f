#!/usr/bin/env python3
"""Writes a small synthetic dataset in the `l2rsi dataset export` format (training/README.md), for tests.

A toy city: a jittered grid of roads with sidewalks, building rectangles and vegetation disks on a
semantic raster at 60/128 m per pixel, in a UTM-like frame (EPSG 32632, origin on multiples of 20 m).
  map:     north-up submaps on the 20 m grid of centres, kept if their central 30 m x 30 m holds road.
  queries: drives along the roads, one every --step-m; each BEV is cut at the true position but rotated
           by a "magnetometer" heading error (uniform +-10 deg), seen only near the road (LiDAR range),
           with random cell dropout and a little class noise. Every 4th drive is split "val".

  python training/make_toy_data.py --out DIR [--extent-m 800] [--step-m 5] [--seed 0]
Needs numpy only.
"""
import argparse
import json
import math
import os

import numpy as np

PX = 128
SUBMAP_M = 60.0
RES = SUBMAP_M / PX
E0, N0 = 690000.0, 5334000.0  # south-west corner, multiples of 20 m


def box_any(mask: np.ndarray, r: int) -> np.ndarray:
    """True where any cell of the (2r+1)^2 box around is True (integral image)."""
    m = np.pad(mask.astype(np.int32), r + 1)
    c = m.cumsum(0).cumsum(1)
    k = 2 * r + 1
    s = c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]
    return s[: mask.shape[0], : mask.shape[1]] > 0


def make_city(rng: np.random.Generator, extent: float):
    n = int(round(extent / RES))
    e = E0 + (np.arange(n) + 0.5) * RES  # column centres (east)
    nn = N0 + extent - (np.arange(n) + 0.5) * RES  # row centres (north), row 0 = north edge
    ras = np.zeros((n, n), np.uint8)
    side = np.zeros((n, n), bool)
    road = np.zeros((n, n), bool)
    roads = []  # (axis, coordinate, half-width)
    for axis in ("e", "n"):
        pos = 30.0 + rng.uniform(0, 40)
        while pos < extent - 20:
            hw = rng.uniform(3.0, 7.0)
            roads.append((axis, (E0 if axis == "e" else N0) + pos, hw))
            pos += rng.uniform(60, 160)
    for axis, c, hw in roads:
        d = np.abs(e - c)[None, :] if axis == "e" else np.abs(nn - c)[:, None]
        road |= np.broadcast_to(d <= hw, (n, n))
        side |= np.broadcast_to(d <= hw + rng.uniform(2.0, 4.0), (n, n))
    # buildings: random rectangles; vegetation: random disks
    bld = np.zeros((n, n), bool)
    for _ in range(int(extent * extent / 900)):
        cx, cy = rng.integers(0, n, 2)
        w, h = (rng.uniform(8, 35, 2) / RES).astype(int)
        bld[max(0, cy - h // 2): cy + h // 2, max(0, cx - w // 2): cx + w // 2] = True
    veg = np.zeros((n, n), bool)
    yy, xx = np.mgrid[0:n, 0:n]
    for _ in range(int(extent * extent / 5000)):
        cx, cy = rng.integers(0, n, 2)
        r = rng.uniform(4, 20) / RES
        y0, y1, x0, x1 = int(max(0, cy - r)), int(min(n, cy + r + 1)), int(max(0, cx - r)), int(min(n, cx + r + 1))
        veg[y0:y1, x0:x1] |= (yy[y0:y1, x0:x1] - cy) ** 2 + (xx[y0:y1, x0:x1] - cx) ** 2 <= r * r
    ras[veg] = 3
    ras[bld & ~veg] = 4
    ras[side] = 2
    ras[road] = 1
    return ras, roads


def sample(ras: np.ndarray, extent: float, ce: float, cn: float, angle: float = 0.0) -> np.ndarray:
    """North-up PX x PX image centred on (ce, cn), nearest neighbour; `angle` rotates the sampling grid
    (a heading error). Outside the raster: 0."""
    off = (np.arange(PX) + 0.5 - PX / 2) * RES
    u, v = np.meshgrid(off, -off)  # u east (columns), v north (rows, row 0 north)
    c, s = math.cos(angle), math.sin(angle)
    e = ce + c * u - s * v
    n = cn + s * u + c * v
    col = np.floor((e - E0) / RES).astype(np.int64)
    row = np.floor((N0 + extent - n) / RES).astype(np.int64)
    ok = (col >= 0) & (col < ras.shape[1]) & (row >= 0) & (row < ras.shape[0])
    out = np.zeros((PX, PX), np.uint8)
    out[ok] = ras[row[ok], col[ok]]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Write a toy dataset in the `l2rsi dataset export` format.")
    p.add_argument("--out", required=True)
    p.add_argument("--extent-m", type=float, default=800.0)
    p.add_argument("--step-m", type=float, default=5.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-drives", type=int, default=0, help="0 = one drive per road")
    a = p.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    ras, roads = make_city(rng, a.extent_m)
    visible = box_any((ras == 1) | (ras == 2), int(12 / RES))  # LiDAR sees ~12 m from the street
    os.makedirs(a.out, exist_ok=True)

    centres, maps = [], []
    lo, hi = 20.0 * math.ceil((SUBMAP_M / 2) / 20.0), a.extent_m - SUBMAP_M / 2
    for ne in np.arange(lo, hi + 1e-9, 20.0):
        for nn in np.arange(lo, hi + 1e-9, 20.0):
            img = sample(ras, a.extent_m, E0 + ne, N0 + nn)
            q = PX // 4  # central 30 m = central PX/2 pixels
            if (img[q:PX - q, q:PX - q] == 1).any():
                centres.append([E0 + ne, N0 + nn])
                maps.append(img)
    np.stack(maps).tofile(os.path.join(a.out, "map.u8"))
    with open(os.path.join(a.out, "map.json"), "w") as f:
        json.dump({"px": PX, "submap_m": SUBMAP_M, "epsg": 32632, "centres": centres}, f)

    queries, imgs = [], []
    order = rng.permutation(len(roads))
    if a.max_drives:
        order = order[: a.max_drives]
    for di, ri in enumerate(order):
        axis, c, hw = roads[ri]
        lateral = rng.uniform(-hw / 2, hw / 2)
        split = "val" if di % 4 == 3 else "train"
        for seq, t in enumerate(np.arange(SUBMAP_M / 2, a.extent_m - SUBMAP_M / 2, a.step_m)):
            te, tn = (c + lateral, N0 + t) if axis == "e" else (E0 + t, c + lateral)
            err = math.radians(rng.uniform(-10, 10))
            img = sample(ras, a.extent_m, te, tn, err)
            vis = sample(visible.astype(np.uint8), a.extent_m, te, tn, err).astype(bool)
            img[~vis] = 0
            img[rng.random(img.shape) < 0.3] = 0  # sparsity
            noise = rng.random(img.shape) < 0.03
            img[noise] = rng.integers(1, 5, int(noise.sum()))
            imgs.append(img)
            queries.append({"drive": f"toy-{di:02d}", "seq": seq, "truth": [te, tn], "split": split})
    np.stack(imgs).tofile(os.path.join(a.out, "queries.u8"))
    with open(os.path.join(a.out, "queries.json"), "w") as f:
        json.dump({"px": PX, "queries": queries}, f)
    nval = sum(q["split"] == "val" for q in queries)
    print(f"toy data: {len(centres)} map submaps, {len(queries)} queries ({nval} val) in {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
