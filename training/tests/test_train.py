"""Tests of the training recipe. Need torch (bash training/setup.sh); not part of the service's CI.

  .deps/train-venv/bin/python -m pytest training/tests -q
"""
import json
import math
import os
import subprocess
import sys
import tempfile
import unittest

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
TRAINING = os.path.dirname(HERE)
sys.path.insert(0, TRAINING)

from l2rsi_train import data as D  # noqa: E402
from l2rsi_train.metrics import recall_at_n, symmetric_info_nce  # noqa: E402
from l2rsi_train.model import build, one_hot, param_count  # noqa: E402

SMALL = {"channels": [8, 16, 32, 64], "blocks": [1, 1, 1, 1], "strides": [2, 2, 2, 2], "dim": 32, "in_ch": 5}
_TOY = None


def toy_dir() -> str:
    """A small toy dataset, made once per test run."""
    global _TOY
    if _TOY is None:
        _TOY = tempfile.mkdtemp(prefix="l2rsi-toy-")
        subprocess.run([sys.executable, os.path.join(TRAINING, "make_toy_data.py"), "--out", _TOY, "--extent-m", "300",
                        "--step-m", "10", "--seed", "3"], check=True, capture_output=True)
    return _TOY


class DataFormat(unittest.TestCase):
    def test_toy_data_loads_and_pairs(self):
        ds = D.load(toy_dir())
        self.assertEqual(ds.px, 128)
        self.assertEqual(ds.maps.shape[1:], (128, 128))
        self.assertEqual(len(ds.centres), len(ds.maps))
        self.assertLessEqual(int(ds.maps.max()), 4)
        self.assertTrue(set(ds.splits) <= {"train", "val"})
        pos = D.positives(ds.centres, ds.truths)
        for q in range(len(ds.truths)):
            d = np.hypot(*(ds.centres - ds.truths[q]).T)
            np.testing.assert_array_equal(pos[q], np.flatnonzero(d <= 30.0))

    def test_batches_keep_queries_apart(self):
        rng = np.random.default_rng(0)
        truths = rng.uniform(0, 2000, (500, 2))
        batches = D.make_batches(rng, np.arange(500), truths, 32)
        seen = np.concatenate(batches)
        self.assertEqual(len(seen), len(set(seen.tolist())))
        for b in batches:
            self.assertGreaterEqual(len(b), 16)
            t = truths[b]
            d = np.hypot(t[:, None, 0] - t[None, :, 0], t[:, None, 1] - t[None, :, 1])
            d[np.arange(len(b)), np.arange(len(b))] = np.inf
            self.assertGreaterEqual(d.min(), 60.0)


class Augmentation(unittest.TestCase):
    def test_rotation_keeps_class_values(self):
        g = torch.Generator().manual_seed(0)
        img = torch.randint(0, 5, (6, 128, 128), generator=g, dtype=torch.uint8)
        ang = torch.tensor([-10.0, -3.3, 0.0, 2.5, 7.0, 10.0]) * math.pi / 180
        out = D.rotate_classes(img, ang)
        self.assertEqual(out.dtype, torch.uint8)
        self.assertEqual(out.shape, img.shape)
        self.assertTrue(set(out.unique().tolist()) <= {0, 1, 2, 3, 4})
        torch.testing.assert_close(out[2], img[2])  # zero angle is the identity
        # Each output cell is a copy of an input cell: the class histogram barely changes
        # (only corner cells rotated in from outside become 0).
        for i in range(6):
            h0 = torch.bincount(img[i].flatten().long(), minlength=5)[1:].float()
            h1 = torch.bincount(out[i].flatten().long(), minlength=5)[1:].float()
            self.assertLess(((h0 - h1).abs() / h0).max().item(), 0.1)

    def test_rotation_direction_and_centre(self):
        img = torch.zeros(1, 128, 128, dtype=torch.uint8)
        img[0, 63:65, 100:110] = 4  # a bar east of the centre
        out = D.rotate_classes(img, torch.tensor([math.pi / 2]))
        rows, cols = torch.nonzero(out[0] == 4, as_tuple=True)
        self.assertGreater(len(rows), 0)
        self.assertTrue(bool((rows < 64).all()))  # counter-clockwise: east goes north (row 0 = north)
        self.assertTrue(bool(((cols >= 63) & (cols <= 64)).all()))


def gapped_copy(src: str, drop_first: int = 5, shift_value: int = 1) -> str:
    """A copy of the dataset `src` as if exported over an older map: every submap's classes changed
    (c -> (c + shift_value) % 5), its first `drop_first` submaps missing and one extra submap at a
    centre off the 20 m grid."""
    out = tempfile.mkdtemp(prefix="l2rsi-gap-")
    ds = D.load(src)
    with open(os.path.join(src, "map.json")) as f:
        mj = json.load(f)
    maps = ((np.asarray(ds.maps).astype(np.int64) + shift_value) % 5).astype(np.uint8)[drop_first:]
    centres = ds.centres[drop_first:].tolist() + [[ds.centres[0][0] + 7.0, ds.centres[0][1] + 3.0]]
    maps = np.concatenate([maps, np.zeros((1,) + maps.shape[1:], np.uint8)])
    mj["centres"] = centres
    with open(os.path.join(out, "map.json"), "w") as f:
        json.dump(mj, f)
    maps.tofile(os.path.join(out, "map.u8"))
    for name in ("queries.json", "queries.u8"):
        with open(os.path.join(src, name), "rb") as a, open(os.path.join(out, name), "wb") as b:
            b.write(a.read())
    return out


class GapAugmentation(unittest.TestCase):
    def test_gap_maps_are_matched_to_the_clean_submaps_by_centre(self):
        clean = toy_dir()
        gap = gapped_copy(clean)
        ds = D.load(clean)
        gap_maps, index = D.attach_gap_maps(ds, [clean], [f"{clean}={gap}"])
        self.assertEqual(index.shape, (1, len(ds.maps)))
        np.testing.assert_array_equal(index[0, :5], -1)  # missing from the older map
        self.assertTrue((index[0, 5:] >= 0).all())
        self.assertEqual(len(gap_maps), len(ds.maps) - 5)  # the off-grid extra matched nothing
        for m in (5, 17, len(ds.maps) - 1):
            want = ((np.asarray(ds.maps[m]).astype(np.int64) + 1) % 5).astype(np.uint8)
            np.testing.assert_array_equal(gap_maps[index[0, m]], want)

    def test_gap_maps_follow_their_region_in_a_merged_dataset(self):
        a = toy_dir()
        b = gapped_copy(a, drop_first=0, shift_value=0)  # a second region holding the same places
        gap_b = gapped_copy(b, drop_first=3, shift_value=2)
        ds = D.load_many([a, b])
        gap_maps, index = D.attach_gap_maps(ds, [a, b], [f"{b}={gap_b}"])
        m = len(D.load(a).maps)
        self.assertTrue((index[0, :m] == -1).all())  # region a has no older map
        np.testing.assert_array_equal(index[0, m:m + 3], -1)
        self.assertTrue((index[0, m + 3:] >= 0).all())
        want = ((np.asarray(ds.maps[m + 4]).astype(np.int64) + 2) % 5).astype(np.uint8)
        np.testing.assert_array_equal(gap_maps[index[0, m + 4]], want)

    def test_bad_gap_specs_are_refused(self):
        clean = toy_dir()
        gap = gapped_copy(clean)
        ds = D.load(clean)
        for spec in (gap, f"={gap}", f"{clean}=", f"{gap}={gap}"):
            with self.assertRaises(ValueError, msg=spec):
                D.attach_gap_maps(ds, [clean], [spec])
        other = gapped_copy(clean)
        with open(os.path.join(other, "map.json")) as f:
            mj = json.load(f)
        mj["epsg"] = 32618
        with open(os.path.join(other, "map.json"), "w") as f:
            json.dump(mj, f)
        with self.assertRaisesRegex(ValueError, "EPSG"):
            D.attach_gap_maps(ds, [clean], [f"{clean}={other}"])

    def test_pick_gap_rows(self):
        index = np.asarray([[-1, 0, 1, -1], [-1, 2, -1, 3]], np.int64)
        rng = np.random.default_rng(0)
        pidx = np.asarray([0, 1, 2, 3] * 500)
        np.testing.assert_array_equal(D.pick_gap_rows(rng, index, pidx, 0.0), -1)
        rows = D.pick_gap_rows(rng, index, pidx, 1.0)
        self.assertTrue((rows[pidx == 0] == -1).all())  # no older map shows it
        self.assertTrue(set(rows[pidx == 1].tolist()) == {0, 2})  # either older map, both drawn
        self.assertTrue((rows[pidx == 2] == 1).all() and (rows[pidx == 3] == 3).all())
        half = D.pick_gap_rows(rng, index, pidx, 0.5)
        share = float((half[pidx == 2] >= 0).mean())
        self.assertGreater(share, 0.4)
        self.assertLess(share, 0.6)

    def test_the_student_sees_the_older_map_and_the_teacher_the_current_one(self):
        import argparse

        from l2rsi_train import trainer as T

        clean = toy_dir()
        gap = gapped_copy(clean, drop_first=0)
        ds = D.load(clean)
        ds.gap_maps, ds.gap_index = D.attach_gap_maps(ds, [clean], [f"{clean}={gap}"])
        seen = {}

        def teacher(x):
            seen["teacher"] = x.detach().clone()
            return torch.nn.functional.normalize(torch.ones(len(x), SMALL["dim"]), dim=1)

        model = build(SMALL)
        model.register_forward_pre_hook(lambda m, inp: seen.__setitem__("student", inp[0].detach().clone()))
        opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0)
        args = argparse.Namespace(rot_deg=0.0, drop_buildings_p=0.0, gap_p=1.0, tau=0.1, contrastive_weight=1.0,
                                  distill_weight=10.0)
        qidx, pidx = np.asarray([0, 1, 2]), np.asarray([4, 9, 30])
        T.train_step(model, opt, sched, ds, qidx, pidx, np.random.default_rng(0), args, "cpu", False, teacher)
        clean_p = D.gather(ds.maps, pidx)
        gap_p = torch.from_numpy(ds.gap_maps[ds.gap_index[0, pidx]])
        q = D.gather(ds.queries, qidx)
        torch.testing.assert_close(seen["student"], one_hot(torch.cat([q, gap_p])))
        torch.testing.assert_close(seen["teacher"], one_hot(torch.cat([q, clean_p])))
        # Without older maps both see the same images (and the draws of the RNG are unchanged).
        ds.gap_maps, ds.gap_index = None, None
        T.train_step(model, opt, sched, ds, qidx, pidx, np.random.default_rng(0), args, "cpu", False, teacher)
        torch.testing.assert_close(seen["student"], seen["teacher"])


class Metrics(unittest.TestCase):
    def test_recall_hand_cases(self):
        centres = np.array([[0.0, 0.0], [100.0, 0.0], [200.0, 0.0], [300.0, 0.0]])
        m = np.eye(4, dtype=np.float32)
        truths = np.array([[10.0, 0.0], [110.0, 0.0], [290.0, 0.0], [1000.0, 0.0]])
        q = np.array([
            [1.0, 0.0, 0.0, 0.0],  # top-1 = centre 0, 10 m away: hit at 1
            [0.0, 0.0, 0.9, 0.1],  # ranks 2, 3, 1, 0: truth near 1 -> first hit at rank 3
            [0.0, 0.0, 0.5, 0.4],  # ranks 2, 3: truth near 3 (10 m) -> hit at rank 2
            [1.0, 0.0, 0.0, 0.0],  # nothing within 30 m
        ], np.float32)
        r = recall_at_n(q, m, truths, centres, ns=(1, 2, 3, 10))
        self.assertAlmostEqual(r["r@1"], 1 / 4)
        self.assertAlmostEqual(r["r@2"], 2 / 4)
        self.assertAlmostEqual(r["r@3"], 3 / 4)
        self.assertAlmostEqual(r["r@10"], 3 / 4)
        self.assertEqual(r["no_positive"], 1)
        self.assertEqual(r["queries"], 4)

    def test_recall_radius_is_inclusive_30m(self):
        r = recall_at_n(np.ones((1, 1), np.float32), np.ones((1, 1), np.float32), np.array([[30.0, 0.0]]),
                        np.array([[0.0, 0.0]]), ns=(1,))
        self.assertEqual(r["r@1"], 1.0)

    def test_info_nce_is_low_for_matching_pairs(self):
        f = torch.nn.functional.normalize(torch.randn(8, 16), dim=1)
        good = symmetric_info_nce(f, f)
        bad = symmetric_info_nce(f, f.roll(1, 0))
        self.assertLess(good.item(), bad.item())


class Model(unittest.TestCase):
    def test_one_hot(self):
        c = torch.tensor([[[0, 1], [4, 7]]], dtype=torch.uint8)
        oh = one_hot(c)
        self.assertEqual(oh.shape, (1, 5, 2, 2))
        self.assertEqual(oh[0, :, 0, 1].tolist(), [0, 1, 0, 0, 0])
        self.assertEqual(oh[0, :, 1, 0].tolist(), [0, 0, 0, 0, 1])
        self.assertEqual(oh[0, :, 1, 1].tolist(), [0, 0, 0, 0, 0])  # out of range: all zero

    def test_descriptor_shape_and_norm(self):
        m = build(SMALL).eval()
        with torch.no_grad():
            f = m(one_hot(torch.randint(0, 5, (3, 128, 128))))
        self.assertEqual(f.shape, (3, 32))
        torch.testing.assert_close(f.norm(dim=1), torch.ones(3))
        self.assertGreater(param_count(m), 0)

    def test_overfits_one_batch(self):
        torch.manual_seed(0)
        ds = D.load(toy_dir())
        pos = D.positives(ds.centres, ds.truths)
        rng = np.random.default_rng(0)
        q = D.make_batches(rng, np.flatnonzero([len(p) > 0 for p in pos]), ds.truths, 8)[0]
        p = D.pick_positives(rng, pos, q)
        x = one_hot(torch.cat([D.gather(ds.queries, q), D.gather(ds.maps, p)]))
        m = build(SMALL)
        opt = torch.optim.AdamW(m.parameters(), 3e-3)
        losses = []
        for _ in range(25):
            f = m(x)
            loss = symmetric_info_nce(f[:len(q)], f[len(q):])
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
        self.assertLess(losses[-1], 0.5 * losses[0], losses)


class EndToEnd(unittest.TestCase):
    def test_train_resume_export(self):
        data = toy_dir()
        out = tempfile.mkdtemp(prefix="l2rsi-run-")
        common = [sys.executable, os.path.join(TRAINING, "train.py"), "--data", data, "--out", out, "--batch", "8",
                  "--max-steps-per-epoch", "3", "--channels", "8,16,32,64", "--dim", "32", "--threads", "2",
                  "--log-every", "0"]
        subprocess.run(common + ["--epochs", "1"], check=True, capture_output=True)
        r = subprocess.run(common + ["--epochs", "2", "--resume"], check=True, capture_output=True, text=True)
        self.assertIn("resuming", r.stdout)
        log = [json.loads(line) for line in open(os.path.join(out, "log.jsonl"))]
        self.assertEqual([e["epoch"] for e in log], [1, 2])
        for e in log:
            self.assertTrue(math.isfinite(e["loss"]))
            self.assertIn("val_r@1", e)
            self.assertIn("val_r@10", e)
        ck = torch.load(os.path.join(out, "last.pt"), map_location="cpu", weights_only=False)
        self.assertEqual(ck["epoch"], 2)
        self.assertEqual(ck["step"], 6)
        self.assertTrue(os.path.exists(os.path.join(out, "best.pt")))

        onnx_path = os.path.join(out, "toy-test.onnx")
        r = subprocess.run([sys.executable, os.path.join(TRAINING, "export.py"), "--checkpoint",
                            os.path.join(out, "best.pt"), "--out", onnx_path, "--data", data],
                           check=True, capture_output=True, text=True)
        rep = json.loads(r.stdout)
        self.assertLess(rep["parity_max_abs_diff"], 1e-4)
        import onnx

        m = onnx.load(onnx_path)
        meta = {p.key: p.value for p in m.metadata_props}
        self.assertEqual(meta["l2rsi.classes"], "unknown,road,sidewalk,vegetation,building")
        self.assertEqual(meta["l2rsi.input_px"], "128")
        self.assertEqual(meta["l2rsi.submap_m"], "60")
        self.assertEqual(meta["l2rsi.descriptor_dim"], "32")
        self.assertEqual(meta["l2rsi.input_encoding"], "onehot")
        self.assertEqual(meta["l2rsi.name"], "toy-test")
        self.assertGreaterEqual(max(o.version for o in m.opset_import if o.domain in ("", "ai.onnx")), 17)
        self.assertEqual([i.name for i in m.graph.input], ["input"])
        self.assertEqual([o.name for o in m.graph.output], ["descriptor"])
        self.assertEqual(m.graph.input[0].type.tensor_type.shape.dim[0].dim_param, "N")
        import hashlib

        digest = open(onnx_path + ".sha256").read().split()[0]
        self.assertEqual(digest, hashlib.sha256(open(onnx_path, "rb").read()).hexdigest())

    def test_training_with_an_older_map(self):
        data = toy_dir()
        gap = gapped_copy(data)
        out = tempfile.mkdtemp(prefix="l2rsi-run-")
        cmd = [sys.executable, os.path.join(TRAINING, "train.py"), "--data", data, "--out", out, "--batch", "8",
               "--max-steps-per-epoch", "3", "--channels", "4,8,16,32", "--dim", "32", "--threads", "2",
               "--log-every", "0", "--epochs", "1", "--gap-data", f"{data}={gap}", "--gap-p", "0.5"]
        r = subprocess.run(cmd, check=True, capture_output=True, text=True)
        self.assertIn("map-side gap: 1 older map(s)", r.stdout)
        log = [json.loads(line) for line in open(os.path.join(out, "log.jsonl"))]
        self.assertTrue(math.isfinite(log[-1]["loss"]))
        bad = subprocess.run(cmd[:-4] + ["--gap-data", f"{gap}={gap}"], capture_output=True, text=True)
        self.assertEqual(bad.returncode, 2)
        self.assertIn("is not one of --data", bad.stderr)
        bad = subprocess.run(cmd[:-2] + ["--gap-p", "1.5"], capture_output=True, text=True)
        self.assertEqual(bad.returncode, 2)
        self.assertIn("--gap-p must be in [0, 1]", bad.stderr)

    def test_distillation_pulls_the_student_to_the_teacher(self):
        data = toy_dir()
        teacher_run = tempfile.mkdtemp(prefix="l2rsi-teacher-")
        base = [sys.executable, os.path.join(TRAINING, "train.py"), "--data", data, "--batch", "8", "--dim", "32",
                "--threads", "2", "--log-every", "0"]
        subprocess.run(base + ["--out", teacher_run, "--epochs", "1", "--max-steps-per-epoch", "3", "--channels",
                               "8,16,32,64"], check=True, capture_output=True)
        teacher = os.path.join(teacher_run, "teacher.onnx")
        subprocess.run([sys.executable, os.path.join(TRAINING, "export.py"), "--checkpoint",
                        os.path.join(teacher_run, "best.pt"), "--out", teacher, "--data", data],
                       check=True, capture_output=True)
        student_run = tempfile.mkdtemp(prefix="l2rsi-student-")
        r = subprocess.run(base + ["--out", student_run, "--epochs", "3", "--max-steps-per-epoch", "8", "--channels",
                                   "4,8,16,32", "--teacher", teacher, "--contrastive-weight", "0", "--lr", "3e-3"],
                           check=True, capture_output=True, text=True)
        self.assertIn("distilling from", r.stdout)
        log = [json.loads(line) for line in open(os.path.join(student_run, "log.jsonl"))]
        self.assertIn("teacher", log[0])  # the teacher's own validation score comes first
        self.assertIn("val_r@1", log[0])
        epochs = [e for e in log if "epoch" in e]
        self.assertEqual([e["epoch"] for e in epochs], [1, 2, 3])
        cos = [e["teacher_cos"] for e in epochs]
        self.assertGreater(cos[-1], cos[0] + 0.05, cos)
        ck = torch.load(os.path.join(student_run, "best.pt"), map_location="cpu", weights_only=False)
        self.assertEqual(ck["distill"]["teacher"], "teacher")
        # A teacher with another descriptor size is refused before training starts.
        bad = subprocess.run(base + ["--out", tempfile.mkdtemp(), "--epochs", "1", "--max-steps-per-epoch", "1",
                                     "--channels", "4,8,16,32", "--teacher", teacher, "--dim", "16"],
                             capture_output=True, text=True)
        self.assertNotEqual(bad.returncode, 0)
        self.assertIn("descriptor", bad.stderr + bad.stdout)


if __name__ == "__main__":
    unittest.main()
