#!/usr/bin/env python3
"""Exports a trained checkpoint to the ONNX encoder the service loads (SPEC §4) and checks parity.

  python training/export.py --checkpoint OUT/best.pt --out models/NAME.onnx [--data DIR] [--name NAME]

Writes NAME.onnx (input `input` float32 [N, 5, P, P], output `descriptor` float32 [N, D], dynamic N,
BatchNorm folded in eval mode, metadata l2rsi.*) and NAME.onnx.sha256 (`<hex>  NAME.onnx`, the
sha256sum format). Then runs onnxruntime and PyTorch on the same batch (real images from --data when
given, else random class images plus an all-unknown image) and fails if the largest absolute
difference of the descriptors is >= 1e-4.
"""
import argparse
import hashlib
import json
import os
import sys
import warnings

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from l2rsi_train.model import CLASSES, NUM_CLASSES, build, one_hot  # noqa: E402

OPSET = 17
PARITY_TOL = 1e-4


def _fmt_num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(float(v))


def export_onnx(model: torch.nn.Module, px: int, path: str, opset: int = OPSET) -> str:
    """Exports with the TorchScript exporter (exact opset, plain graph); falls back to the dynamo
    exporter where this torch no longer has it. Returns which exporter ran."""
    x = torch.zeros(2, NUM_CLASSES, px, px)
    kw = dict(input_names=["input"], output_names=["descriptor"], opset_version=opset)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(model, (x,), path, dynamo=False, do_constant_folding=True,
                              dynamic_axes={"input": {0: "N"}, "descriptor": {0: "N"}}, **kw)
        return "torchscript"
    except Exception as e:  # noqa: BLE001 - older/newer torch without the legacy exporter
        print(f"export: TorchScript exporter unavailable ({e}); using dynamo", file=sys.stderr)
    batch = torch.export.Dim("N", min=1, max=4096)
    kw["opset_version"] = max(opset, 18)
    prog = torch.onnx.export(model, (x,), None, dynamo=True, dynamic_shapes=({0: batch},), external_data=False, **kw)
    prog.optimize()
    prog.save(path, external_data=False)
    return "dynamo"


def set_metadata(path: str, meta: dict) -> None:
    import onnx

    m = onnx.load(path)
    del m.metadata_props[:]
    for k, v in meta.items():
        e = m.metadata_props.add()
        e.key, e.value = k, str(v)
    m.producer_name = "l2rsi"
    m.producer_version = meta["l2rsi.name"]
    # Name the batch axis "N" whichever exporter ran (the service reads shapes, not names; cosmetic).
    for vi in list(m.graph.input) + list(m.graph.output):
        d0 = vi.type.tensor_type.shape.dim[0]
        d0.dim_param = "N"
    onnx.checker.check_model(m)
    onnx.save(m, path)


def parity(model: torch.nn.Module, path: str, images: torch.Tensor) -> float:
    import onnxruntime as ort

    x = one_hot(images)
    with torch.no_grad():
        ref = model(x).numpy()
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    got = sess.run(["descriptor"], {"input": x.numpy()})[0]
    if got.shape != ref.shape:
        raise SystemExit(f"export: onnxruntime output shape {got.shape} != torch {ref.shape}")
    return float(np.abs(got - ref).max())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--out", required=True, help="models/NAME.onnx")
    p.add_argument("--name", default=None, help="l2rsi.name metadata (default: file stem)")
    p.add_argument("--data", default=None, help="dataset folder for the parity batch (default: random images)")
    p.add_argument("--parity-batch", type=int, default=16)
    p.add_argument("--opset", type=int, default=OPSET)
    args = p.parse_args(argv)
    if args.opset < 17:
        raise SystemExit("export: opset must be >= 17")

    ck = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
    model = build(ck["arch"])
    model.load_state_dict(ck["model"])
    model.eval()
    px = int(ck["data_meta"]["px"])
    submap_m = float(ck["data_meta"]["submap_m"])
    name = args.name or os.path.splitext(os.path.basename(args.out))[0]
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)

    exporter = export_onnx(model, px, args.out, args.opset)
    m = ck.get("metrics", {})
    meta = {
        "l2rsi.classes": CLASSES,
        "l2rsi.input_px": str(px),
        "l2rsi.submap_m": _fmt_num(submap_m),
        "l2rsi.descriptor_dim": str(model.fc.out_features),
        "l2rsi.input_encoding": "onehot",
        "l2rsi.name": name,
        "l2rsi.arch": json.dumps({"type": "resnet-gem", **ck["arch"]}, separators=(",", ":")),
        "l2rsi.training": json.dumps({"epoch": ck.get("epoch"), "val_r@1": m.get("val_r@1"), "val_r@10": m.get("val_r@10"),
                                      "schedule": ck.get("schedule", {}).get("schedule"),
                                      **({"distilled_from": ck["distill"]["teacher"],
                                          "teacher_sha256": ck["distill"]["teacher_sha256"]} if ck.get("distill") else {})},
                                     separators=(",", ":")),
    }
    set_metadata(args.out, meta)

    g = torch.Generator().manual_seed(0)
    if args.data:
        from l2rsi_train import data as D

        ds = D.load(args.data)
        h = args.parity_batch // 2
        imgs = torch.cat([D.gather(ds.queries, np.arange(min(h, len(ds.queries)))),
                          D.gather(ds.maps, np.arange(min(args.parity_batch - h, len(ds.maps))))])
    else:
        imgs = torch.randint(0, NUM_CLASSES, (args.parity_batch - 1, px, px), generator=g, dtype=torch.uint8)
    imgs = torch.cat([imgs, torch.zeros(1, px, px, dtype=torch.uint8)])  # the service's empty probe image
    diff = parity(model, args.out, imgs)

    # The service checks the same thing through its own runtime binding (tests/model_parity.rs).
    fixture = os.path.splitext(args.out)[0] + ".parity.json"
    sel = torch.cat([imgs[:3], imgs[-1:]])
    with torch.no_grad():
        ref = model(one_hot(sel)).numpy()
    import base64
    with open(fixture, "w") as f:
        json.dump({"model": os.path.basename(args.out), "px": px,
                   "images_u8_base64": [base64.b64encode(i.numpy().tobytes()).decode() for i in sel],
                   "torch_descriptors": ref.astype(float).tolist()}, f)

    digest = hashlib.sha256(open(args.out, "rb").read()).hexdigest()
    with open(args.out + ".sha256", "w") as f:
        f.write(f"{digest}  {os.path.basename(args.out)}\n")
    size = os.path.getsize(args.out)
    print(json.dumps({"onnx": args.out, "exporter": exporter, "bytes": size, "sha256": digest, "parity_batch": len(imgs),
                      "parity_max_abs_diff": diff, "metadata": meta}, indent=1))
    if not diff < PARITY_TOL:
        print(f"export: parity FAILED: max |onnx - torch| = {diff:.3g} >= {PARITY_TOL}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
