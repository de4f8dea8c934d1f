"""Dataset in the format written by `l2rsi dataset export` (see training/README.md), pairing and augmentation."""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

POSITIVE_RADIUS_M = 30.0  # d/2 (paper §4.2): a pair's centres lie within d/2 of each other


@dataclass
class Dataset:
    maps: np.ndarray  # uint8 [M, P, P] (memory-mapped)
    centres: np.ndarray  # float64 [M, 2] easting, northing
    queries: np.ndarray  # uint8 [N, P, P] (memory-mapped)
    truths: np.ndarray  # float64 [N, 2]
    splits: np.ndarray  # str [N]
    meta: dict  # map.json without "centres"
    query_meta: list  # queries.json "queries"
    gap_maps: np.ndarray | None = None  # uint8 [T, P, P]: submaps of older maps (attach_gap_maps)
    gap_index: np.ndarray | None = None  # int64 [V, M]: row of gap_maps showing submap m on older map v, or −1

    @property
    def px(self) -> int:
        return int(self.maps.shape[1])

    def split_indices(self, split: str) -> np.ndarray:
        return np.flatnonzero(self.splits == split)


def _load_raw(path: str, px: int, count: int) -> np.ndarray:
    size = os.path.getsize(path)
    if size != count * px * px:
        raise ValueError(f"{path}: {size} bytes, expected {count} x {px} x {px} = {count * px * px}")
    if count == 0:
        return np.zeros((0, px, px), np.uint8)
    return np.memmap(path, dtype=np.uint8, mode="r", shape=(count, px, px))


def load(data_dir: str) -> Dataset:
    with open(os.path.join(data_dir, "map.json")) as f:
        mj = json.load(f)
    with open(os.path.join(data_dir, "queries.json")) as f:
        qj = json.load(f)
    px = int(mj["px"])
    if int(qj["px"]) != px:
        raise ValueError(f"map px {px} != queries px {qj['px']}")
    centres = np.asarray(mj["centres"], dtype=np.float64).reshape(-1, 2)
    qs = qj["queries"]
    truths = np.asarray([q["truth"] for q in qs], dtype=np.float64).reshape(-1, 2)
    splits = np.asarray([q.get("split", "train") for q in qs])
    maps = _load_raw(os.path.join(data_dir, "map.u8"), px, len(centres))
    queries = _load_raw(os.path.join(data_dir, "queries.u8"), px, len(qs))
    meta = {k: v for k, v in mj.items() if k != "centres"}
    return Dataset(maps, centres, queries, truths, splits, meta, qs)


REGION_OFFSET_M = 1.0e7  # easting offset between merged regions: far beyond any radius or batch separation


def load_many(data_dirs: list) -> Dataset:
    """Several exported datasets (e.g. one per region, each in its own UTM zone) as one. Region k's
    coordinates are shifted by k x 10,000 km in easting, so no pair, negative or validation database
    ever spans two regions. One folder is returned as loaded (memory-mapped); several are copied
    into memory (16 KB per image)."""
    parts = [load(d) for d in data_dirs]
    if len(parts) == 1:
        return parts[0]
    px = parts[0].px
    for d, p in zip(data_dirs, parts):
        if p.px != px:
            raise ValueError(f"{d}: px {p.px} != {px}")
    off = lambda k, a: a + np.asarray([k * REGION_OFFSET_M, 0.0])  # noqa: E731
    meta = dict(parts[0].meta)
    meta["regions"] = [{"data": d, "epsg": p.meta.get("epsg"), "easting_offset_m": k * REGION_OFFSET_M,
                        "maps": len(p.maps), "queries": len(p.queries)} for k, (d, p) in enumerate(zip(data_dirs, parts))]
    return Dataset(
        maps=np.concatenate([np.asarray(p.maps) for p in parts]),
        centres=np.concatenate([off(k, p.centres) for k, p in enumerate(parts)]),
        queries=np.concatenate([np.asarray(p.queries) for p in parts]),
        truths=np.concatenate([off(k, p.truths) for k, p in enumerate(parts)]),
        splits=np.concatenate([p.splits for p in parts]),
        meta=meta,
        query_meta=[q for p in parts for q in p.query_meta],
    )


def attach_gap_maps(ds: Dataset, data_dirs: list, gap_specs: list) -> tuple:
    """The same places drawn from an older map (`sim world --gap-on-map`: buildings, trees and road
    ways changed), for the map-side gap augmentation.

    `gap_specs` are "CLEAN=GAP" folder pairs: GAP was exported from the same drives as CLEAN (one
    of `data_dirs`) over a gapped raster of the same region. Submaps are matched by centre (a gapped
    export may lack a submap the clean one has, or hold one it lacks). Returns (gap_maps, gap_index):
    gap_maps uint8 [T, P, P], the matched gapped submaps of every pair; gap_index int64 [V, M], for
    version v (one per pair) the row of gap_maps showing clean submap m, −1 where it has none.
    Region offsets are those of `load_many` (the clean folder's position in `data_dirs`)."""
    if not gap_specs:
        return np.zeros((0,) + ds.maps.shape[1:], np.uint8), np.zeros((0, len(ds.maps)), np.int64)
    regions = [os.path.normpath(d) for d in data_dirs]
    key = lambda xy: (int(round(xy[0] * 100)), int(round(xy[1] * 100)))  # noqa: E731 — centres to the cm
    clean_at = {key(c): i for i, c in enumerate(ds.centres)}
    rows, index = [], np.full((len(gap_specs), len(ds.maps)), -1, np.int64)
    total = 0
    for v, spec in enumerate(gap_specs):
        clean, sep, gap = spec.partition("=")
        if not sep or not clean or not gap:
            raise ValueError(f"--gap-data {spec!r}: expected CLEAN=GAP (two dataset folders)")
        if os.path.normpath(clean) not in regions:
            raise ValueError(f"--gap-data {spec!r}: {clean} is not one of --data")
        k = regions.index(os.path.normpath(clean))
        g = load(gap)
        if g.px != ds.px:
            raise ValueError(f"{gap}: px {g.px} != {ds.px}")
        with open(os.path.join(clean, "map.json")) as f:
            clean_epsg = json.load(f).get("epsg")
        if g.meta.get("epsg") != clean_epsg:
            raise ValueError(f"{gap}: EPSG {g.meta.get('epsg')} is not {clean}'s ({clean_epsg})")
        shift = np.asarray([k * REGION_OFFSET_M if len(data_dirs) > 1 else 0.0, 0.0])
        matched = [(j, clean_at.get(key(c))) for j, c in enumerate(g.centres + shift)]
        matched = [(j, i) for j, i in matched if i is not None]
        if not matched:
            raise ValueError(f"--gap-data {spec!r}: no submap of {gap} lies on a submap centre of {clean}")
        js = np.asarray([j for j, _ in matched], np.int64)
        rows.append(np.asarray(g.maps[js]))
        index[v, [i for _, i in matched]] = total + np.arange(len(js))
        total += len(js)
    return np.concatenate(rows), index


def pick_gap_rows(rng: np.random.Generator, gap_index: np.ndarray, pidx: np.ndarray, p: float) -> np.ndarray:
    """For each positive submap, the row of the gap maps it is shown as (−1: the clean map): with
    probability `p`, one of the older maps that show its place, uniformly."""
    out = np.full(len(pidx), -1, np.int64)
    if len(gap_index) == 0 or p <= 0:
        return out
    draw = rng.random(len(pidx)) < p
    for n in np.flatnonzero(draw):
        rows = gap_index[:, pidx[n]]
        rows = rows[rows >= 0]
        if len(rows):
            out[n] = rows[rng.integers(len(rows))]
    return out


def drop_class(img: torch.Tensor, cls: int, mask: torch.Tensor) -> torch.Tensor:
    """Sets class `cls` to 0 (unknown) in the images [N, P, P] where `mask` [N] is true: a pair seen
    without its buildings teaches the encoder the road layout alone (a map whose source holds few
    buildings)."""
    out = img.clone()
    sel = mask.view(-1, 1, 1) & (out == cls)
    out[sel] = 0
    return out


class GridIndex:
    """Buckets points on a square grid for radius queries (no scipy needed)."""

    def __init__(self, points: np.ndarray, cell: float):
        self.points, self.cell = points, cell
        self.buckets: dict = {}
        keys = np.floor(points / cell).astype(np.int64)
        for i, (kx, ky) in enumerate(keys):
            self.buckets.setdefault((int(kx), int(ky)), []).append(i)

    def within(self, p: np.ndarray, radius: float) -> np.ndarray:
        r = int(math.ceil(radius / self.cell))
        kx, ky = (int(v) for v in np.floor(p / self.cell))
        cand = [i for dx in range(-r, r + 1) for dy in range(-r, r + 1) for i in self.buckets.get((kx + dx, ky + dy), ())]
        if not cand:
            return np.zeros(0, np.int64)
        cand = np.asarray(cand, np.int64)
        d = np.hypot(*(self.points[cand] - p).T)
        return np.sort(cand[d <= radius])


def positives(centres: np.ndarray, truths: np.ndarray, radius: float = POSITIVE_RADIUS_M) -> list:
    """For each truth, the indices of map submaps whose centre is within `radius`."""
    index = GridIndex(centres, radius)
    return [index.within(t, radius) for t in truths]


def make_batches(rng: np.random.Generator, items: np.ndarray, truths: np.ndarray, batch: int,
                 min_sep: float = 2 * POSITIVE_RADIUS_M, max_scan: int = 8, min_fill: float = 0.5) -> list:
    """Shuffles `items` into batches whose queries' truths are at least `min_sep` apart.

    In-batch negatives: query j's positive lies within 30 m of truth j; with truths >= 60 m apart it is
    more than 30 m from every other query i's truth, so no negative in the batch is in fact a positive
    of another query (no false negatives). Greedy: each batch takes the first items of the shuffled
    pool that keep the separation, scanning at most `max_scan * batch` items; what is skipped waits
    for a later batch. When the pool runs short (the tail of an epoch, or queries crowded in a small
    area) batches get smaller; the epoch ends at the first batch under `min_fill * batch` items (and
    never keeps one under 2: InfoNCE needs a negative), leaving the rest for other epochs' shuffles.
    """
    pool = list(rng.permutation(items))
    out = []
    while len(pool) >= 2:
        chosen, chosen_xy, rest, scanned = [], [], [], 0
        for k, it in enumerate(pool):
            if len(chosen) == batch or scanned >= max_scan * batch:
                rest.extend(pool[k:])
                break
            scanned += 1
            xy = truths[it]
            if chosen_xy and np.min(np.hypot(*(np.asarray(chosen_xy) - xy).T)) < min_sep:
                rest.append(it)
                continue
            chosen.append(it)
            chosen_xy.append(xy)
        if len(chosen) < max(2, int(min_fill * min(batch, len(items)))):
            break
        out.append(np.asarray(chosen))
        pool = rest
    return out


def rotate_classes(img: torch.Tensor, angles_rad: torch.Tensor) -> torch.Tensor:
    """Rotates class-index images [N, P, P] (any integer dtype) about their centre by `angles_rad` [N]
    (counter-clockwise as seen north-up), nearest-neighbour so class values stay exact; cells that
    come from outside the image become 0 (unknown)."""
    n = img.shape[0]
    x = img.unsqueeze(1).float()
    c, s = torch.cos(angles_rad).float(), torch.sin(angles_rad).float()
    # affine_grid maps output coords to input coords; normalised coords, x right, y down.
    # Output pixel at angle phi CCW samples input at -phi: y axis points down, so the matrix below
    # is a CCW rotation of the content as displayed north-up.
    theta = torch.zeros(n, 2, 3, dtype=torch.float32, device=img.device)
    theta[:, 0, 0], theta[:, 0, 1] = c, -s
    theta[:, 1, 0], theta[:, 1, 1] = s, c
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    out = F.grid_sample(x, grid, mode="nearest", padding_mode="zeros", align_corners=False)
    return out.squeeze(1).round().to(img.dtype)


def pick_positives(rng: np.random.Generator, pos_lists: list, qidx: np.ndarray) -> np.ndarray:
    return np.asarray([pos_lists[q][rng.integers(len(pos_lists[q]))] for q in qidx], np.int64)


def gather(arr: np.ndarray, idx: np.ndarray) -> torch.Tensor:
    """Rows of a memory-mapped uint8 array (read in sorted order, returned in `idx` order)."""
    order = np.argsort(idx, kind="stable")
    rows = np.empty((len(idx),) + arr.shape[1:], np.uint8)
    rows[order] = arr[idx[order]]
    return torch.from_numpy(rows)
