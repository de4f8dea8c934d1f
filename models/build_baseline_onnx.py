#!/usr/bin/env python3
"""Builds the non-learned baseline encoder `baseline-pyramid-pool-v2.onnx` (SPEC §4 contract).

Descriptor: per-class average pooling of the one-hot input on 1x1, 2x2, 4x4 and 8x8 grids,
each level weighted by 1/g so that every level carries a similar share of the norm, concatenated,
centred (the descriptor's own mean is subtracted, so the dot product of two descriptors is their
Pearson correlation) and L2-normalised.

Only the disc inscribed in the square is pooled: a heading-up BEV rotated north-up by an arbitrary
heading holds data only there, so masking the corners on both views keeps them comparable.

Channel 0 (unknown/empty) is left out: on the LiDAR side it means "no point seen", on the map side
"none of the four classes", so it is not evidence shared by both views.

Deterministic: the same script writes byte-identical files (no weights are learned or sampled).
Usage: python3 models/build_baseline_onnx.py [OUT.onnx]
"""
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

INPUT_PX = 128
SUBMAP_M = 60
CLASSES = "unknown,road,sidewalk,vegetation,building"
GRIDS = (1, 2, 4, 8)
USED_CHANNELS = 4  # road, sidewalk, vegetation, building


def build() -> onnx.ModelProto:
    dim = USED_CHANNELS * sum(g * g for g in GRIDS)
    nodes, inits = [], []
    inits.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "starts"))
    inits.append(numpy_helper.from_array(np.array([5], dtype=np.int64), "ends"))
    inits.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "axes"))
    nodes.append(helper.make_node("Slice", ["input", "starts", "ends", "axes"], ["unmasked"]))
    centre = (np.arange(INPUT_PX, dtype=np.float64) + 0.5) - INPUT_PX / 2
    disc = (centre[None, :] ** 2 + centre[:, None] ** 2) <= (INPUT_PX / 2) ** 2
    inits.append(numpy_helper.from_array(disc.astype(np.float32)[None, None], "disc"))
    nodes.append(helper.make_node("Mul", ["unmasked", "disc"], ["classes"]))
    level_outputs = []
    for g in GRIDS:
        k = INPUT_PX // g
        pooled, flat, weighted = f"pool{g}", f"flat{g}", f"w{g}"
        nodes.append(helper.make_node("AveragePool", ["classes"], [pooled], kernel_shape=[k, k], strides=[k, k]))
        nodes.append(helper.make_node("Flatten", [pooled], [flat], axis=1))
        inits.append(numpy_helper.from_array(np.array(1.0 / g, dtype=np.float32), f"scale{g}"))
        nodes.append(helper.make_node("Mul", [flat, f"scale{g}"], [weighted]))
        level_outputs.append(weighted)
    nodes.append(helper.make_node("Concat", level_outputs, ["raw"], axis=1))
    nodes.append(helper.make_node("ReduceMean", ["raw"], ["mean"], axes=[1], keepdims=1))
    nodes.append(helper.make_node("Sub", ["raw", "mean"], ["centred"]))
    nodes.append(helper.make_node("ReduceL2", ["centred"], ["norm"], axes=[1], keepdims=1))
    inits.append(numpy_helper.from_array(np.array(1e-12, dtype=np.float32), "eps"))
    nodes.append(helper.make_node("Max", ["norm", "eps"], ["safe_norm"]))
    nodes.append(helper.make_node("Div", ["centred", "safe_norm"], ["descriptor"]))

    graph = helper.make_graph(
        nodes,
        "l2rsi_baseline_pyramid_pool",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["N", 5, INPUT_PX, INPUT_PX])],
        [helper.make_tensor_value_info("descriptor", TensorProto.FLOAT, ["N", dim])],
        initializer=inits,
    )
    model = helper.make_model(
        graph,
        producer_name="l2rsi",
        producer_version="baseline-v2",
        opset_imports=[helper.make_opsetid("", 17)],
    )
    model.ir_version = 8
    helper.set_model_props(
        model,
        {
            "l2rsi.classes": CLASSES,
            "l2rsi.input_px": str(INPUT_PX),
            "l2rsi.submap_m": str(SUBMAP_M),
            "l2rsi.descriptor_dim": str(dim),
            "l2rsi.input_encoding": "onehot",
            "l2rsi.name": "baseline-pyramid-pool-v2",
        },
    )
    onnx.checker.check_model(model)
    return model


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "models/baseline-pyramid-pool-v2.onnx"
    onnx.save(build(), out)
    print(f"wrote {out}")
