"""Training loop: symmetric InfoNCE on (LiDAR BEV, satellite submap) pairs, shared encoder.

With `--teacher MODEL.onnx` the loop also distils: every image of a batch (after augmentation) is
embedded by the teacher (onnxruntime, float32, as the service runs it) and the student is pulled
towards the teacher's descriptor by `--distill-weight` × mean(1 − cos). A student of a quarter of
the teacher's convolution cost then learns the teacher's map of places, not just any map that
separates the batch (see training/README.md, "Distilling a smaller encoder")."""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import time

import numpy as np
import torch

from . import data as D
from .metrics import recall_at_n, symmetric_info_nce
from .model import build, one_hot, param_count

BUILDING = 4  # class index of building (contracts §1: 0 unknown, 1 road, 2 sidewalk, 3 vegetation, 4 building)



def cpu_has_bf16() -> bool:
    try:
        flags = open("/proc/cpuinfo").read()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Train the L2RSI shared semantic encoder (see training/README.md).")
    p.add_argument("--data", required=True, nargs="+",
                   help="dataset folder(s) (map.u8/map.json/queries.u8/queries.json); several are merged, one region each")
    p.add_argument("--out", required=True, help="output folder: log.jsonl, last.pt, best.pt")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--batch", type=int, default=64, help="pairs per batch (paper: 64)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    p.add_argument("--schedule", choices=["cosine", "paper"], default="cosine",
                   help="cosine: AdamW, linear warm-up then cosine decay (default, for training from scratch); "
                        "paper: Adam, lr 5e-5, x0.95 every 1000 steps (the paper's fine-tuning of MAE-B)")
    p.add_argument("--lr", type=float, default=None, help="peak learning rate (default 1e-3 cosine, 5e-5 paper)")
    p.add_argument("--weight-decay", type=float, default=0.01, help="AdamW weight decay (cosine schedule)")
    p.add_argument("--warmup-steps", type=int, default=None, help="default: one epoch, at most 500 steps")
    p.add_argument("--tau", type=float, default=0.1, help="InfoNCE temperature (paper: 0.1)")
    p.add_argument("--rot-deg", type=float, default=10.0, help="query rotation augmentation, uniform +-deg")
    p.add_argument("--drop-buildings-p", type=float, default=0.0,
                   help="share of pairs whose buildings are removed from both views (road-layout augmentation)")
    p.add_argument("--gap-data", nargs="+", default=[], metavar="CLEAN=GAP",
                   help="map-side gap augmentation: GAP is CLEAN (one of --data) exported from the same drives over "
                        "an older map (sim world --gap-on-map); with probability --gap-p a pair's submap is drawn "
                        "from one of its gap versions")
    p.add_argument("--gap-p", type=float, default=0.5,
                   help="share of pairs whose submap comes from a gap version (with --gap-data)")
    p.add_argument("--no-batch-separation", action="store_true",
                   help="do not keep the queries of a batch >= 60 m apart (allows false negatives)")
    p.add_argument("--blocks", default="1,1,1,1", help="residual blocks per stage")
    p.add_argument("--channels", default="32,64,128,256")
    p.add_argument("--strides", default="2,2,2,2", help="first-block stride per stage (after the stride-2 stem)")
    p.add_argument("--amp", choices=["auto", "on", "off"], default="auto",
                   help="bf16 autocast for training steps (auto: on with CUDA, or a CPU with AMX/AVX512-BF16); "
                        "validation and export always run float32")
    p.add_argument("--dim", type=int, default=256, help="descriptor dimension")
    p.add_argument("--teacher", default=None,
                   help="ONNX encoder to distil from (same input and descriptor size as the student)")
    p.add_argument("--distill-weight", type=float, default=10.0,
                   help="weight of mean(1 - cos(student, teacher)) with --teacher")
    p.add_argument("--contrastive-weight", type=float, default=1.0,
                   help="weight of the symmetric InfoNCE term (0 with --teacher: pure distillation)")
    p.add_argument("--max-steps-per-epoch", type=int, default=0, help="cap (0 = whole epoch); for smoke tests")
    p.add_argument("--val-batch", type=int, default=128)
    p.add_argument("--val-radius-m", type=float, default=1500.0,
                   help="validate against the map submaps within this distance of a val query (0 = all)")
    p.add_argument("--log-every", type=int, default=25)
    return p.parse_args(argv)


class Teacher:
    """An exported encoder (SPEC §4) run by onnxruntime in float32, the way the service runs it."""

    def __init__(self, path: str, threads: int, px: int, dim: int):
        import hashlib

        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = max(1, threads)
        so.inter_op_num_threads = 1
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        if int(meta.get("l2rsi.input_px", px)) != px or int(meta.get("l2rsi.descriptor_dim", dim)) != dim:
            raise SystemExit(f"train: teacher {path} takes {meta.get('l2rsi.input_px')} px images and gives "
                             f"{meta.get('l2rsi.descriptor_dim')}-dimensional descriptors; the student takes {px} px "
                             f"and gives {dim}")
        self.input = self.session.get_inputs()[0].name
        self.name = meta.get("l2rsi.name", os.path.basename(path))
        self.sha256 = hashlib.sha256(open(path, "rb").read()).hexdigest()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = self.session.run(None, {self.input: x.detach().cpu().contiguous().numpy()})[0]
        return torch.from_numpy(out)


def distill_loss(student: torch.Tensor, teacher: torch.Tensor) -> torch.Tensor:
    """mean(1 − cos) between unit descriptors (both L2-normalised, so cos is the dot product)."""
    return (1.0 - (student * teacher).sum(dim=1)).mean()


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


@torch.no_grad()
def embed(model, images: np.ndarray, idx: np.ndarray, device: str, batch: int = 128) -> np.ndarray:
    """float32 descriptors (no autocast: the service runs the exported model in float32)."""
    model.eval()
    fmt = memory_format_of(model)
    out = []
    for s in range(0, len(idx), batch):
        x = one_hot(D.gather(images, idx[s:s + batch])).to(device).contiguous(memory_format=fmt)
        out.append(model(x).float().cpu().numpy())
    dim = model.fc.out_features
    return np.concatenate(out) if out else np.zeros((0, dim), np.float32)


def memory_format_of(model) -> torch.memory_format:
    w = model.stem[0].weight
    return torch.channels_last if w.is_contiguous(memory_format=torch.channels_last) and not w.is_contiguous() \
        else torch.contiguous_format


def val_database(ds: D.Dataset, val_idx: np.ndarray, radius_m: float) -> np.ndarray:
    """Indices of the map submaps within `radius_m` of any validation query (all if radius <= 0):
    a small database around the validation drive keeps per-epoch validation cheap."""
    if radius_m <= 0:
        return np.arange(len(ds.maps))
    keep = np.zeros(len(ds.centres), dtype=bool)
    truths = ds.truths[val_idx]
    for start in range(0, len(truths), 256):
        t = truths[start:start + 256]
        d2 = ((ds.centres[None, :, :] - t[:, None, :]) ** 2).sum(-1)
        keep |= (d2 <= radius_m ** 2).any(0)
    return np.nonzero(keep)[0]


def validate(model, ds: D.Dataset, val_idx: np.ndarray, device: str, batch: int, radius_m: float = 0.0) -> dict:
    return validate_with(lambda images, idx: embed(model, images, idx, device, batch), ds, val_idx, radius_m)


def teacher_embedder(teacher: "Teacher", batch: int):
    def f(images: np.ndarray, idx: np.ndarray) -> np.ndarray:
        out = [teacher(one_hot(D.gather(images, idx[s:s + batch]))).numpy() for s in range(0, len(idx), batch)]
        return np.concatenate(out) if out else np.zeros((0, 1), np.float32)
    return f


def validate_with(embed_fn, ds: D.Dataset, val_idx: np.ndarray, radius_m: float = 0.0) -> dict:
    """Recall@1/5/10 of the validation queries against the map submaps near them; `embed_fn(images,
    idx)` gives the descriptors (the student in PyTorch or a teacher in onnxruntime)."""
    t0 = time.time()
    qd = embed_fn(ds.queries, val_idx)
    db = val_database(ds, val_idx, radius_m)
    md = embed_fn(ds.maps, db)
    r = recall_at_n(qd, md, ds.truths[val_idx], ds.centres[db], ns=(1, 5, 10))
    r["db"] = int(len(db))
    r["s"] = round(time.time() - t0, 1)
    return r


def lr_lambda_factory(schedule: str, warmup: int, total: int):
    if schedule == "paper":
        return lambda step: 0.95 ** (step // 1000)

    def f(step: int) -> float:
        if step < warmup:
            return 0.01 + 0.99 * step / max(1, warmup)
        prog = min(1.0, (step - warmup) / max(1, total - warmup))
        return 0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * prog))

    return f


def make_optimizer(model, schedule: str, lr: float, wd: float):
    if schedule == "paper":
        return torch.optim.Adam(model.parameters(), lr=lr)
    decay, no_decay = [], []
    for n, p in model.named_parameters():
        (no_decay if p.ndim <= 1 else decay).append(p)  # no decay on BN, biases, GeM p
    return torch.optim.AdamW([{"params": decay, "weight_decay": wd}, {"params": no_decay, "weight_decay": 0.0}], lr=lr)


def save_atomic(obj, path: str) -> None:
    tmp = path + ".tmp"
    torch.save(obj, tmp)
    os.replace(tmp, path)


def train_step(model, opt, sched, ds, qidx, pidx, rng, args, device, amp: bool = False, teacher=None):
    """One optimiser step; returns (loss, mean cosine to the teacher or None)."""
    model.train()
    q = D.gather(ds.queries, qidx)
    if args.rot_deg > 0:
        ang = torch.from_numpy(rng.uniform(-args.rot_deg, args.rot_deg, len(qidx)) * math.pi / 180.0)
        q = D.rotate_classes(q, ang)
    p = D.gather(ds.maps, pidx)
    # Map-side gap: the student sees the older map's submap, the teacher the current one, so the
    # distillation pulls the student's descriptor of an outdated map towards the teacher's
    # descriptor of the place as it is (the InfoNCE pair is query against the older submap).
    p_seen, gapped = p, False
    if ds.gap_index is not None and len(ds.gap_index):
        rows = D.pick_gap_rows(rng, ds.gap_index, pidx, args.gap_p)
        gapped = bool((rows >= 0).any())
        if gapped:
            p_seen = p.clone()
            shown = np.flatnonzero(rows >= 0)
            p_seen[shown] = torch.from_numpy(ds.gap_maps[rows[shown]])
    if args.drop_buildings_p > 0:
        drop = torch.from_numpy(rng.random(len(qidx)) < args.drop_buildings_p)
        q, p = D.drop_class(q, BUILDING, drop), D.drop_class(p, BUILDING, drop)
        p_seen = D.drop_class(p_seen, BUILDING, drop) if gapped else p
    x = one_hot(torch.cat([q, p_seen])).to(device).contiguous(memory_format=memory_format_of(model))
    with torch.autocast(device, dtype=torch.bfloat16, enabled=amp):
        f = model(x)
    f = f.float()
    n = len(qidx)
    loss = symmetric_info_nce(f[:n], f[n:], args.tau)
    cos = None
    if teacher is not None:
        x_teacher = one_hot(torch.cat([q, p])).contiguous() if gapped else x
        d = distill_loss(f, teacher(x_teacher).to(f.device))
        loss = args.contrastive_weight * loss + args.distill_weight * d
        cos = 1.0 - float(d.detach())
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    sched.step()
    return float(loss.detach()), cos


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    device = args.device
    if device == "cuda" and not torch.cuda.is_available():
        print("train: --device cuda but CUDA is not available", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    last_path, best_path = os.path.join(args.out, "last.pt"), os.path.join(args.out, "best.pt")
    log_path = os.path.join(args.out, "log.jsonl")

    ds = D.load_many(args.data)
    if not 0.0 <= args.gap_p <= 1.0:
        print(f"train: --gap-p must be in [0, 1], got {args.gap_p}", file=sys.stderr)
        return 2
    if args.gap_data:
        try:
            ds.gap_maps, ds.gap_index = D.attach_gap_maps(ds, args.data, args.gap_data)
        except (ValueError, OSError) as e:
            print(f"train: {e}", file=sys.stderr)
            return 2
        print(f"train: map-side gap: {len(ds.gap_index)} older map(s) showing "
              f"{[int((r >= 0).sum()) for r in ds.gap_index]} submaps, p {args.gap_p}", flush=True)
    pos = D.positives(ds.centres, ds.truths)
    train_all = ds.split_indices("train")
    train_idx = np.asarray([i for i in train_all if len(pos[i]) > 0], np.int64)
    val_idx = ds.split_indices("val")
    print(f"train: {len(ds.maps)} map submaps, {len(train_all)} train queries ({len(train_all) - len(train_idx)} without a "
          f"submap within 30 m, skipped), {len(val_idx)} val queries, px {ds.px}", flush=True)
    if len(train_idx) < 2:
        print("train: need at least 2 train queries with a positive", file=sys.stderr)
        return 2

    ckpt = None
    if args.resume and os.path.exists(last_path):
        ckpt = torch.load(last_path, map_location="cpu", weights_only=False)
        arch, sched_cfg = ckpt["arch"], ckpt["schedule"]
        print(f"train: resuming from {last_path} after epoch {ckpt['epoch']}", flush=True)
    else:
        if args.resume:
            print(f"train: --resume but {last_path} does not exist; starting fresh", flush=True)
        arch = {"channels": [int(v) for v in args.channels.split(",")], "blocks": [int(v) for v in args.blocks.split(",")],
                "strides": [int(v) for v in args.strides.split(",")], "dim": args.dim, "in_ch": 5}
        # The batching of epoch 0 (dry run) sizes the schedule; later epochs differ by a batch or so.
        steps_per_epoch = len(D.make_batches(np.random.default_rng([args.seed, 0]), train_idx, ds.truths, args.batch,
                                             min_sep=0.0 if args.no_batch_separation else 2 * D.POSITIVE_RADIUS_M))
        if args.max_steps_per_epoch:
            steps_per_epoch = min(steps_per_epoch, args.max_steps_per_epoch)
        lr = args.lr if args.lr is not None else (5e-5 if args.schedule == "paper" else 1e-3)
        warmup = args.warmup_steps if args.warmup_steps is not None else min(500, steps_per_epoch)
        sched_cfg = {"schedule": args.schedule, "lr": lr, "weight_decay": args.weight_decay, "warmup": warmup,
                     "total": steps_per_epoch * args.epochs, "epochs": args.epochs}
    set_seed(args.seed)
    amp = args.amp == "on" or (args.amp == "auto" and (device == "cuda" or cpu_has_bf16()))
    # Channels-last doubles bf16 CPU throughput (oneDNN/AMX). It is used only with autocast: float32
    # channels-last backward crashed (heap corruption) in torch 2.15 CPU for 8-channel convolutions.
    model = build(arch).to(device).to(memory_format=torch.channels_last if amp else torch.contiguous_format)
    opt = make_optimizer(model, sched_cfg["schedule"], sched_cfg["lr"], sched_cfg["weight_decay"])
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda_factory(sched_cfg["schedule"], sched_cfg["warmup"], sched_cfg["total"]))
    start_epoch, step, best = 0, 0, None
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        start_epoch, step, best = ckpt["epoch"], ckpt["step"], ckpt["best"]
        torch.set_rng_state(ckpt["rng"]["torch"])
        np.random.set_state(ckpt["rng"]["numpy"])
        random.setstate(ckpt["rng"]["python"])
        if args.epochs != sched_cfg["epochs"]:
            print(f"train: note: the schedule was planned for {sched_cfg['epochs']} epochs; running to {args.epochs}", flush=True)
    print(f"train: encoder {arch}, {param_count(model):,} parameters; bf16 autocast {'on' if amp else 'off'}; "
          f"{sched_cfg}", flush=True)
    teacher, distill = None, None
    if args.teacher:
        teacher = Teacher(args.teacher, args.threads, ds.px, arch["dim"])
        distill = {"teacher": teacher.name, "teacher_sha256": teacher.sha256, "distill_weight": args.distill_weight,
                   "contrastive_weight": args.contrastive_weight}
        if len(val_idx) and ckpt is None:
            # The teacher's own score on the same validation set: the figure the student is chasing.
            v = validate_with(teacher_embedder(teacher, args.val_batch), ds, val_idx, args.val_radius_m)
            line = json.dumps({"teacher": teacher.name, **{f"val_{k}": v[k] for k in v}})
            print(line, flush=True)
            with open(log_path, "a") as f:
                f.write(line + "\n")
        print(f"train: distilling from {args.teacher} ({teacher.sha256[:12]}), weights: InfoNCE "
              f"{args.contrastive_weight}, 1 - cos {args.distill_weight}", flush=True)

    for epoch in range(start_epoch, args.epochs):
        # All randomness of an epoch (batch order, positives, rotations) comes from (seed, epoch), so a
        # resumed run repeats exactly what an uninterrupted one would have done.
        rng = np.random.default_rng([args.seed, epoch])
        batches = D.make_batches(rng, train_idx, ds.truths, args.batch,
                                 min_sep=0.0 if args.no_batch_separation else 2 * D.POSITIVE_RADIUS_M)
        if args.max_steps_per_epoch:
            batches = batches[:args.max_steps_per_epoch]
        t0, losses, coss, seen = time.time(), [], [], 0
        for b, qidx in enumerate(batches):
            pidx = D.pick_positives(rng, pos, qidx)
            loss, cos = train_step(model, opt, sched, ds, qidx, pidx, rng, args, device, amp, teacher)
            losses.append(loss)
            if cos is not None:
                coss.append(cos)
            step += 1
            seen += 2 * len(qidx)
            if args.log_every and (b + 1) % args.log_every == 0:
                el = time.time() - t0
                extra = f" cos {np.mean(coss[-args.log_every:]):.4f}" if coss else ""
                print(f"  epoch {epoch + 1} step {b + 1}/{len(batches)} loss {np.mean(losses[-args.log_every:]):.4f}"
                      f"{extra} lr {sched.get_last_lr()[0]:.2e} {seen / el:.1f} img/s", flush=True)
        train_s = time.time() - t0
        rec = {"epoch": epoch + 1, "step": step, "loss": float(np.mean(losses)) if losses else float("nan"),
               "lr": sched.get_last_lr()[0], "batches": len(batches), "train_s": round(train_s, 1),
               "img_per_s": round(seen / max(train_s, 1e-9), 1)}
        if coss:
            rec["teacher_cos"] = round(float(np.mean(coss)), 5)
        if len(val_idx):
            v = validate(model, ds, val_idx, device, args.val_batch, args.val_radius_m)
            rec.update({f"val_{k}": v[k] for k in v})
            score = (v["r@1"], v["r@10"])
        else:
            score = (-rec["loss"], 0.0)
        is_best = best is None or tuple(score) > tuple(best)
        if is_best:
            best = list(score)
        rec["best"] = is_best
        state = {"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                 "epoch": epoch + 1, "step": step, "best": best, "arch": arch, "schedule": sched_cfg,
                 "data_meta": {"px": ds.px, "submap_m": float(ds.meta.get("submap_m", 60.0)),
                               "epsg": ds.meta.get("epsg")},
                 "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()},
                 "metrics": rec, "args": vars(args), "distill": distill}
        save_atomic(state, last_path)
        if is_best:
            save_atomic(state, best_path)
        with open(log_path, "a") as f:
            f.write(json.dumps(rec) + "\n")
        print(json.dumps(rec), flush=True)
    return 0
