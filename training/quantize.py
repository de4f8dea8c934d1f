#!/usr/bin/env python3
"""Static int8 quantisation of an l2rsi encoder (QDQ, per-channel int8 weights, uint8 activations).

Calibrated on real inputs of the training region: the LiDAR BEVs and the satellite submaps of a
`l2rsi dataset export` folder (queries.u8, map.u8), never on the test drive or a cross-scene city.
Keeps the model's SPEC §4 metadata (l2rsi.*), names it `<name>-int8`, and prints how close its
descriptors are to the fp32 model's on held-out inputs of the same folder.

Needs onnxruntime and onnx (scripts/setup.sh installs both into .deps/python):
  PYTHONPATH=.deps/python python3 training/quantize.py --model models/l2rsi-cnn-v2.onnx \
      --data var/q8/calib --out models/l2rsi-cnn-v2-int8.onnx
"""

import argparse
import json
import os
import tempfile

import numpy as np
import onnx
import onnxruntime as ort
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process


def load_u8(folder, name):
    meta = json.load(open(os.path.join(folder, name + ".json")))
    px = meta["px"]
    raw = np.fromfile(os.path.join(folder, name + ".u8"), dtype=np.uint8)
    return raw.reshape(-1, px, px)


def one_hot(images, classes):
    """[N, px, px] class indices -> [N, classes, px, px] float32 one-hot (SPEC §4)."""
    eye = np.eye(classes, dtype=np.float32)
    return np.ascontiguousarray(eye[np.clip(images, 0, classes - 1)].transpose(0, 3, 1, 2))


class Batches(CalibrationDataReader):
    def __init__(self, input_name, images, classes, batch):
        self.input_name, self.images, self.classes, self.batch, self.at = input_name, images, classes, batch, 0

    def get_next(self):
        if self.at >= len(self.images):
            return None
        chunk = self.images[self.at : self.at + self.batch]
        self.at += self.batch
        return {self.input_name: one_hot(chunk, self.classes)}


def descriptors(path, images, classes, input_name):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    s = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
    out = [s.run(None, {input_name: one_hot(images[i : i + 32], classes)})[0] for i in range(0, len(images), 32)]
    return np.concatenate(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True, help="a `l2rsi dataset export` folder of the training region")
    ap.add_argument("--out", required=True)
    ap.add_argument("--calib", type=int, default=1024, help="calibration inputs, half BEVs, half map submaps")
    ap.add_argument("--check", type=int, default=512, help="held-out inputs for the fp32 comparison")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()

    fp32 = onnx.load(a.model)
    meta = {p.key: p.value for p in fp32.metadata_props}
    classes = len(meta["l2rsi.classes"].split(","))
    input_name = fp32.graph.input[0].name
    rng = np.random.default_rng(a.seed)
    queries, submaps = load_u8(a.data, "queries"), load_u8(a.data, "map")
    qi, mi = rng.permutation(len(queries)), rng.permutation(len(submaps))
    half = a.calib // 2
    calib = np.concatenate([queries[qi[:half]], submaps[mi[:half]]])
    check = np.concatenate([queries[qi[half : half + a.check // 2]], submaps[mi[half : half + a.check // 2]]])
    calib = calib[rng.permutation(len(calib))]
    print(f"calibration: {len(calib)} inputs ({half} BEVs of {len(queries)}, {half} submaps of {len(submaps)}); check: {len(check)} held out")

    with tempfile.TemporaryDirectory() as tmp:
        pre = os.path.join(tmp, "pre.onnx")
        quant_pre_process(a.model, pre)
        q = os.path.join(tmp, "q.onnx")
        quantize_static(
            pre,
            q,
            Batches(input_name, calib, classes, 32),
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
        )
        model = onnx.load(q)
    del model.metadata_props[:]
    meta["l2rsi.name"] = meta.get("l2rsi.name", "encoder") + "-int8"
    meta["l2rsi.quantization"] = json.dumps(
        {
            "format": "QDQ",
            "weights": "int8 per channel",
            "activations": "uint8",
            "calibration": f"{len(calib)} BEVs and map submaps of {os.path.basename(os.path.normpath(a.data))}",
            "from": os.path.basename(a.model),
            "onnxruntime": ort.__version__,
        }
    )
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    onnx.save(model, a.out)

    ref = descriptors(a.model, check, classes, input_name)
    got = descriptors(a.out, check, classes, input_name)
    cos = np.sum(ref * got, axis=1) / (np.linalg.norm(ref, axis=1) * np.linalg.norm(got, axis=1))
    print(f"wrote {a.out}: descriptor cosine to fp32 on {len(check)} held-out inputs: min {cos.min():.5f}, median {np.median(cos):.5f}")


if __name__ == "__main__":
    main()
