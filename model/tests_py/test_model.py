"""The training code's own tests: the torch renderer and T_N against the firmware's golden
vectors, the decoding, the losses, the data checks, and an interrupted training run that
resumes where it stopped.

Run: .venv/bin/python -m unittest discover -s model/tests_py -v   (from the repository root)
"""

import hashlib
import json
import math
import pathlib
import shutil
import sys
import tempfile
import unittest

import numpy as np
import torch

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "model"))

from democap_model import render  # noqa: E402
from democap_model.data import (JOINT_NAMES, MARKER_LABELS, Augment, DataError, Dataset,  # noqa: E402
                                camera_drops, mirror_permutation)
from democap_model.losses import js_loss, wing  # noqa: E402
from democap_model.net import MarkersToPose, NetConfig, com3d  # noqa: E402

GOLDEN = ROOT / "tests" / "golden"


def golden(name):
    return np.load(GOLDEN / name)


class Golden(unittest.TestCase):
    def test_normalization_and_views_match_the_firmware_exactly(self):
        index = json.loads((GOLDEN / "index.json").read_text())
        cases = [c for c in index["clouds"] if c["scaling"] == "per_axis"]
        self.assertGreaterEqual(len(cases), 4)
        # All clouds in one padded batch, as training does.
        clouds = [golden(c["points_mm"]) for c in cases]
        n = max(len(c) for c in clouds)
        pts = np.zeros((len(clouds), n, 3), np.float32)
        valid = np.zeros((len(clouds), n), bool)
        for i, c in enumerate(clouds):
            pts[i, :len(c)] = c
            valid[i, :len(c)] = True
        p, v = torch.from_numpy(pts), torch.from_numpy(valid)
        scale, offset = render.normalization(p, v)
        views = render.render_views(render.normalize(p, scale, offset), v).numpy()
        for i, c in enumerate(cases):
            with self.subTest(cloud=c["name"]):
                expected = golden(c["normalization"])
                np.testing.assert_array_equal(scale[i].numpy(), expected[0])
                np.testing.assert_array_equal(offset[i].numpy(), expected[1])
                worst = float(np.abs(views[i] - golden(c["views"])).max())
                self.assertLessEqual(worst, 1e-6, f"max abs difference {worst}")
                self.assertGreater(float(views[i].max()), 0.0)

    def test_com3d_decoding_matches_the_firmware(self):
        d = json.loads((GOLDEN / "index.json").read_text())["decode"]
        h = torch.from_numpy(golden(d["heatmaps"]))
        expected = golden(d["expected"])
        xf, yf, zf, cf, _ = com3d(h[0:1])
        xb, yb, zb, cb, _ = com3d(h[1:2])
        fused = torch.stack([(xf + 1 - xb) / 2, (yf + yb) / 2, (zf + 1 - zb) / 2], -1)[0].numpy()
        np.testing.assert_allclose(fused, expected[:, :3], rtol=0, atol=1e-5)
        np.testing.assert_allclose(torch.minimum(cf, cb)[0].numpy(), expected[:, 3], rtol=1e-4, atol=1e-6)

    def test_projection_targets_the_decoded_position(self):
        # A heatmap peaked at the projected cell decodes back to the keypoint.
        kp = torch.tensor([[[0.3125, 0.7125, 0.4]]])   # cell centres: col 12, row 11
        cells = render.project_keypoints(kp)[0, 0]     # [view, (col, row)]
        for view in (0, 1):
            col, row = cells[view]
            h = torch.full((1, 1, 40, 40), -50.0)
            h[0, 0, int(round(float(row))), int(round(float(col)))] = 50.0
            x, y, _, conf, _ = com3d(h)
            want_x = 0.3125 if view == 0 else 0.6875
            self.assertAlmostEqual(float(x), want_x, delta=1e-4)
            self.assertAlmostEqual(float(y), 0.7125, delta=1e-4)
            self.assertGreater(float(conf), 0.99)


class Losses(unittest.TestCase):
    def test_wing_is_continuous_and_log_then_linear(self):
        w, eps = 10.0, 2.0
        below = wing(torch.tensor(w - 1e-4))
        above = wing(torch.tensor(w + 1e-4))
        self.assertAlmostEqual(float(below), float(above), places=3)
        self.assertAlmostEqual(float(wing(torch.tensor(1.0))), w * math.log(1.5), places=5)
        self.assertAlmostEqual(float(wing(torch.tensor(30.0)) - wing(torch.tensor(20.0))), 10.0, places=4)

    def test_js_is_zero_on_the_target_and_bounded(self):
        truth = torch.tensor([[[0.5, 0.5, 0.5], [0.2, 0.8, 0.3]]])
        present = torch.ones(1, 2, dtype=torch.bool)
        from democap_model.losses import gaussian_targets
        q = gaussian_targets(truth, 2)
        self.assertLess(float(js_loss(torch.log(q.clamp(min=1e-30)), truth, present)), 1e-6)
        flat = torch.full_like(q, -math.log(1600))
        far = float(js_loss(flat, truth, present))
        self.assertGreater(far, 0.3)
        self.assertLessEqual(far, math.log(2) + 1e-6)
        # Missing truth does not count.
        present[0, 1] = False
        self.assertLessEqual(float(js_loss(flat, truth, present)), math.log(2) + 1e-6)


def write_split(dir_, n=12, split="train", seed=0, break_offsets=False):
    """A small split in the dataset tool's format: bodies of 53 points with truth."""
    rng = np.random.default_rng(seed)
    d = pathlib.Path(dir_) / split
    d.mkdir(parents=True)
    markers = rng.normal(0, 300, size=(n, 53, 3)).astype(np.float32) + np.array([0, 1000, 0], np.float32)
    joints = rng.normal(0, 300, size=(n, 19, 3)).astype(np.float32) + np.array([0, 1000, 0], np.float32)
    clouds = [m[rng.random(53) < 0.8] for m in markers]
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in clouds])]).astype(np.int64)
    if break_offsets:
        offsets[-1] += 3
    pts = np.concatenate(clouds).astype(np.float32)
    masks = rng.integers(1, 16, size=len(pts)).astype(np.uint8)
    np.save(d / "cloud_offsets.npy", offsets)
    np.save(d / "cloud_points_mm.npy", pts)
    np.save(d / "cloud_camera_mask.npy", masks)
    np.save(d / "markers_mm.npy", markers)
    np.save(d / "joints_mm.npy", joints)
    (d / "index.json").write_text(json.dumps({"split": split, "samples": n}))
    return d


def train_tiny(test, dir_, name, steps, *extra):
    """Train and val splits of 12 samples in `dir_` and a width-8 network trained `steps` steps
    on them into `dir_/name` (asserted to succeed): (train, val, run directory)."""
    from democap_model import train
    tr = write_split(dir_, split="train")
    va = write_split(dir_, split="val", seed=1)
    out = pathlib.Path(dir_) / name
    test.assertEqual(train.main(["--train", str(tr), "--val", str(va), "--out", str(out), "--width", "8",
                                 "--steps", str(steps), "--batch", "2", "--val-every", str(steps),
                                 "--val-samples", "4", "--threads", "1", *extra]), 0)
    return tr, va, out


class Data(unittest.TestCase):
    def test_missing_empty_and_inconsistent_splits_are_refused_by_file(self):
        with tempfile.TemporaryDirectory() as t:
            with self.assertRaisesRegex(DataError, "index.json"):
                Dataset(pathlib.Path(t) / "nothing")
            d = write_split(t, break_offsets=True)
            with self.assertRaisesRegex(DataError, "cloud_offsets.npy"):
                Dataset(d)
        with tempfile.TemporaryDirectory() as t:
            d = write_split(t)
            (d / "joints_mm.npy").unlink()
            with self.assertRaisesRegex(DataError, "joints_mm.npy: missing"):
                Dataset(d)
        with tempfile.TemporaryDirectory() as t:
            d = write_split(t, n=1)
            np.save(d / "cloud_offsets.npy", np.zeros(1, np.int64))
            np.save(d / "cloud_points_mm.npy", np.zeros((0, 3), np.float32))
            np.save(d / "cloud_camera_mask.npy", np.zeros(0, np.uint8))
            with self.assertRaisesRegex(DataError, "no samples"):
                Dataset(d)

    def test_dropping_a_camera_removes_only_what_it_alone_saw(self):
        with tempfile.TemporaryDirectory() as t:
            ds = Dataset(write_split(t))
            idx = np.arange(len(ds))
            full, fv, _ = ds.clouds(idx, None, None)
            drops = [(0,)] * len(ds)
            part, pv, _ = ds.clouds(idx, None, None, drop_cameras=drops)
            for i in idx:
                m = ds.masks[ds.offsets[i]:ds.offsets[i + 1]]
                self.assertEqual(int(pv[i].sum()), int(np.sum(m != 1)))
            self.assertEqual(camera_drops(5, 4), None)
            self.assertTrue(all(len(d) == 2 for d in camera_drops(5, 2)))

    def test_augmentation_rotates_cloud_and_truth_together(self):
        with tempfile.TemporaryDirectory() as t:
            ds = Dataset(write_split(t))
            aug = Augment(drop_camera_p=0.0, gap_p=0.0, ghosts_mean=0.0)
            idx = np.arange(4)
            p0, v0, t0 = ds.clouds(idx, None, None)
            p1, v1, t1 = ds.clouds(idx, np.random.default_rng(3), aug)
            for b in range(4):
                a = p0[b][v0[b]]
                r = p1[b][v1[b]]
                # Rigid: distances between points and from points to truth are kept.
                d0 = np.linalg.norm(a[:, None] - t0[b][None, :53], axis=-1)
                d1 = np.linalg.norm(r[:, None] - t1[b][None, :53], axis=-1)
                np.testing.assert_allclose(d0, d1, rtol=1e-4, atol=0.05)
                self.assertGreater(float(np.abs(a - r).max()), 1.0)

    def test_the_label_copy_is_the_firmwares(self):
        import re
        src = (ROOT / "firmware" / "core" / "src" / "body.rs").read_text()
        markers = src[src.index("pub const MARKER_LABELS"):src.index("pub const JOINT_NAMES")]
        joints = src[src.index("pub const JOINT_NAMES"):src.index("pub const JOINT_PARENTS")]
        self.assertEqual(tuple(re.findall(r'"([A-Z0-9]+)"', markers)), MARKER_LABELS)
        self.assertEqual(tuple(re.findall(r'"([A-Za-z0-9]+)"', joints)), JOINT_NAMES)

    def test_a_mirrored_sample_is_the_reflected_body_with_left_and_right_swapped(self):
        perm = mirror_permutation()
        names = MARKER_LABELS + JOINT_NAMES
        self.assertEqual(sorted(perm.tolist()), list(range(72)))
        np.testing.assert_array_equal(perm[perm], np.arange(72))
        self.assertEqual(names[perm[names.index("LIHAND")]], "RIHAND")
        self.assertEqual(names[perm[names.index("RightHand")]], "LeftHand")
        self.assertEqual(names[perm[names.index("STRN")]], "STRN")
        with tempfile.TemporaryDirectory() as t:
            ds = Dataset(write_split(t))
            idx = np.arange(6)
            off = Augment.off()
            p0, v0, t0 = ds.clouds(idx, None, None)
            mirror = Augment(**{**off.__dict__, "mirror_p": 1.0})
            p1, v1, t1 = ds.clouds(idx, np.random.default_rng(0), mirror)
            for b in range(6):
                a, r = p0[b][v0[b]], p1[b][v1[b]]
                cx = a[:, 0].mean()
                np.testing.assert_allclose(r[:, 0], 2 * cx - a[:, 0], atol=1e-3)
                np.testing.assert_array_equal(r[:, 1:], a[:, 1:])
                # The truth row of the left hand is now the reflected right hand, and so on.
                np.testing.assert_allclose(t1[b][:, 0], 2 * cx - t0[b][perm, 0], atol=1e-3)
                np.testing.assert_array_equal(t1[b][:, 1:], t0[b][perm, 1:])
            # Off by default: the same draws give the unmirrored cloud.
            p2, v2, t2 = ds.clouds(idx, np.random.default_rng(0), off)
            np.testing.assert_array_equal(p2, p0)
            np.testing.assert_array_equal(t2, t0)


class Breakdown(unittest.TestCase):
    def test_arm_error_is_split_by_hand_height(self):
        from democap_model import breakdown
        n = 10
        truth = np.zeros((n, 19, 3), np.float32)
        truth[:, JOINT_NAMES.index("Neck"), 1] = 1500.0
        truth[:, JOINT_NAMES.index("RightHand"), 1] = 1000.0
        truth[:, JOINT_NAMES.index("LeftHand"), 1] = 1000.0
        truth[:4, JOINT_NAMES.index("RightHand"), 1] = 1900.0   # 4 samples with a hand raised
        pred = truth.copy()
        pred[:4, JOINT_NAMES.index("RightHand"), 0] += 400.0     # wrong only there, by 400 mm
        pred[:, JOINT_NAMES.index("Hips"), 2] += 30.0             # every sample's hips off by 30
        rows = {band: (share, count, arm, other) for band, share, count, arm, other in breakdown.table(truth, pred)}
        share, count, arm, other = rows[(200.0, np.inf)]
        self.assertEqual(count, 4)
        self.assertAlmostEqual(arm, 100.0, places=4)            # one of four arm joints at 400
        self.assertAlmostEqual(other, 30.0 / 13, places=4)      # 13 other joints, one at 30
        self.assertAlmostEqual(rows[(-np.inf, -400.0)][2], 0.0)
        self.assertEqual(rows[(-np.inf, -400.0)][1], 6)
        with self.assertRaisesRegex(DataError, "same samples"):
            breakdown.table(truth, pred[:5])

    def test_breakdown_axes_and_swaps(self):
        from democap_model import breakdown
        rng = np.random.default_rng(0)
        n = 8
        truth = rng.normal(0.0, 300.0, (n, 19, 3)).astype(np.float32)
        pred = truth.copy()
        pred[:, JOINT_NAMES.index("Hips"), 2] += 34.0              # z only, one of 17 scored joints
        pred[:, JOINT_NAMES.index("RightToeBase"), 0] += 999.0      # toes are not scored
        (mx, bx), (my, by), (mz, bz) = breakdown.axes(truth, pred)
        self.assertAlmostEqual(mz, 34.0 / 17, places=4)
        self.assertAlmostEqual(bz, 34.0 / 17, places=4)
        self.assertAlmostEqual(mx, 0.0, places=4)
        self.assertAlmostEqual(my, 0.0, places=4)
        self.assertAlmostEqual(bx, 0.0, places=4)
        self.assertAlmostEqual(by, 0.0, places=4)
        rh, lh = JOINT_NAMES.index("RightHand"), JOINT_NAMES.index("LeftHand")
        pred[:2, [rh, lh]] = truth[:2, [lh, rh]]                     # 2 of 8 samples: hands swapped
        rows = {r: (share, err, undone) for r, _, share, err, undone in breakdown.swaps(truth, pred)}
        share, err, undone = rows["RightHand"]
        self.assertAlmostEqual(share, 0.25)
        self.assertGreater(err, 0.0)
        self.assertAlmostEqual(undone, 0.0, places=3)
        self.assertEqual(rows["RightFoot"][0], 0.0)
        with self.assertRaisesRegex(DataError, "same samples"):
            breakdown.swaps(truth, pred[:5])

    def test_breakdown_by_distance_from_the_centre(self):
        from democap_model import breakdown
        n = 6
        truth = np.zeros((n, 19, 3), np.float32)
        truth[:, :, 0] = np.array([0, 100, 600, 700, 1200, 2000], np.float32)[:, None]
        truth[:, :, 2] = 300.0            # hips at sqrt(x^2 + 300^2) from the centre: bands 0, 0, 1, 1, 2, 3
        pred = truth.copy()
        pred[4:, :, 1] += 50.0            # the two far samples off by 50 mm in every joint
        points = np.array([80, 80, 60, 60, 40, 20])
        rows = breakdown.distance(truth, pred, points)
        self.assertEqual([r[2] for r in rows], [2, 2, 1, 1])
        self.assertEqual([r[4] for r in rows], [80.0, 60.0, 40.0, 20.0])
        self.assertAlmostEqual(rows[0][3], 0.0)
        self.assertAlmostEqual(rows[2][3], 50.0, places=4)
        self.assertAlmostEqual(rows[3][3], 50.0, places=4)
        with self.assertRaisesRegex(DataError, "not the same samples"):
            breakdown.distance(truth, pred, points[:5])


class Training(unittest.TestCase):
    def test_an_interrupted_run_resumes_where_it_stopped(self):
        from democap_model import train
        with tempfile.TemporaryDirectory() as t:
            tr = write_split(t, split="train")
            va = write_split(t, split="val", seed=1)
            out = pathlib.Path(t) / "run"
            common = ["--train", str(tr), "--val", str(va), "--out", str(out), "--width", "8",
                      "--steps", "6", "--batch", "2", "--val-every", "3", "--val-samples", "4",
                      "--checkpoint-every", "1", "--threads", "1"]
            self.assertEqual(train.main(common + ["--max-minutes", "1e-9"]), 0)
            state = torch.load(out / "latest.pt", weights_only=False)
            self.assertEqual(state["step"], 1)
            self.assertEqual(train.main(common), 0)
            state = torch.load(out / "latest.pt", weights_only=False)
            self.assertEqual(state["step"], 6)
            log = [json.loads(x) for x in (out / "train.log").read_text().splitlines()]
            self.assertTrue(any("val" in r for r in log))
            self.assertTrue((out / "best.pt").is_file())
            run = json.loads((out / "run.json").read_text())
            self.assertEqual(run["step"], 6)
            # Another network into the same folder is refused, not mixed.
            self.assertEqual(train.main(common[:-8] + ["--width", "12", "--steps", "6", "--batch", "2",
                                                     "--threads", "1"]), 65)

    def test_a_new_run_starts_from_another_runs_weights(self):
        from democap_model import train
        with tempfile.TemporaryDirectory() as t:
            tr = write_split(t, split="train")
            va = write_split(t, split="val", seed=1)
            first, second = pathlib.Path(t) / "a", pathlib.Path(t) / "b"
            common = ["--train", str(tr), "--val", str(va), "--width", "8", "--batch", "2",
                      "--val-every", "2", "--val-samples", "4", "--threads", "1"]
            self.assertEqual(train.main(common + ["--out", str(first), "--steps", "2"]), 0)
            done = torch.load(first / "latest.pt", weights_only=False)
            # Zero steps of the new run: its checkpoint holds exactly the weights it started from.
            self.assertEqual(train.main(common + ["--out", str(second), "--steps", "4",
                                                  "--init", str(first / "latest.pt"),
                                                  "--max-minutes", "1e-9"]), 0)
            started = torch.load(second / "latest.pt", weights_only=False)
            self.assertEqual(started["step"], 1)
            self.assertEqual(started["args"]["steps"], 4)
            moved = max(float((started["model"][k] - done["model"][k]).abs().max()) for k in done["model"])
            self.assertLess(moved, 0.05)  # one small step away, not a fresh initialisation
            # A missing checkpoint and another network are refused by name.
            self.assertEqual(train.main(common + ["--out", str(pathlib.Path(t) / "c"), "--steps", "2",
                                                  "--init", str(pathlib.Path(t) / "none.pt")]), 66)
            self.assertEqual(train.main(common[:-8] + ["--width", "12", "--batch", "2", "--threads", "1",
                                                       "--out", str(pathlib.Path(t) / "d"), "--steps", "2",
                                                       "--init", str(first / "latest.pt")]), 65)

    def test_training_refuses_the_test_split_for_choosing(self):
        from democap_model import train
        with tempfile.TemporaryDirectory() as t:
            tr = write_split(t, split="train")
            te = write_split(t, split="test", seed=1)
            self.assertEqual(train.main(["--train", str(tr), "--val", str(te), "--out", str(pathlib.Path(t) / "r"),
                                         "--steps", "1", "--threads", "1"]), 65)
            # A mirror probability outside [0, 1] is a usage error, before any training.
            va = write_split(t, split="val", seed=2)
            self.assertEqual(train.main(["--train", str(tr), "--val", str(va), "--out", str(pathlib.Path(t) / "m"),
                                         "--steps", "1", "--threads", "1", "--mirror-p", "1.5"]), 64)
            self.assertFalse((pathlib.Path(t) / "m").exists())

    def test_the_baseline_trains_predicts_a_subset_and_is_not_exported(self):
        from democap_model import export, predict, train
        from democap_model.net import DirectRegression, count_macs
        with tempfile.TemporaryDirectory() as t:
            tr = write_split(t, split="train")
            va = write_split(t, split="val", seed=1, n=10)
            out = pathlib.Path(t) / "oml"
            common = ["--train", str(tr), "--val", str(va), "--out", str(out), "--width", "8",
                      "--steps", "3", "--batch", "2", "--val-every", "3", "--val-samples", "4",
                      "--threads", "1", "--arch", "oml"]
            self.assertEqual(train.main(common), 0)
            state = torch.load(out / "latest.pt", weights_only=False)
            self.assertEqual(state["config"]["arch"], "oml")
            self.assertEqual(state["step"], 3)
            net = export.load_checkpoint(out / "best.pt")
            self.assertIsInstance(net, DirectRegression)
            # A checkpoint runs in torch; every 3rd sample of 10: samples 0, 3, 6, 9.
            ds = Dataset(va)
            pred_dir = pathlib.Path(t) / "pred"
            self.assertEqual(predict.main(["split", "--dataset", str(va), "--every", "3",
                                           "--model", str(out / "best.pt"), "--out", str(pred_dir)]), 0)
            joints = np.load(pred_dir / "pred_joints_mm.npy")
            markers = np.load(pred_dir / "pred_markers_mm.npy")
            self.assertEqual(joints.shape, (4, 19, 3))
            self.assertEqual(markers.shape, (4, 53, 3))
            self.assertTrue(np.isfinite(joints).all())
            # The meta names the model file by its bytes, for what is counted on them.
            meta = json.loads((pred_dir / "meta.json").read_text())
            self.assertEqual(meta["model_sha256"],
                             hashlib.sha256((out / "best.pt").read_bytes()).hexdigest())
            # The rows are those samples: the same as predicting them one by one.
            views, _, scale, offset, _ = ds.render_samples(np.array([6]))
            with torch.no_grad():
                kp = net(views)["keypoints"][0].numpy()
            mm = (kp - offset.numpy()[0]) / scale.numpy()[0]
            np.testing.assert_allclose(joints[2], mm[53:], atol=1e-3)
            self.assertEqual(predict.main(["split", "--dataset", str(va), "--every", "0",
                                           "--model", str(out / "best.pt"), "--out", str(pred_dir)]), 65)
            # The baseline is for the table only: export refuses it by name.
            self.assertEqual(export.main(["--checkpoint", str(out / "best.pt"), "--out", str(t),
                                          "--calibration", str(tr)]), 65)
            # It cannot be pose-only; it resumes only as itself.
            self.assertEqual(train.main(common + ["--pose-only"]), 64)
            self.assertEqual(train.main(common[:-2]), 65)
        # The staged network's count is the model card's; the baseline's head counts half per view.
        self.assertEqual(count_macs(NetConfig(width=24)), (65392, 104524800))
        params, macs = count_macs(NetConfig(width=24, arch="oml"))
        self.assertGreater(params, 3_000_000)
        self.assertLess(macs, 300_000_000)

    def test_a_pose_only_prediction_has_no_marker_file(self):
        from democap_model.predict import write_predictions
        with tempfile.TemporaryDirectory() as t:
            out = pathlib.Path(t) / "p"
            joints = np.zeros((2, 19, 3), np.float32)
            write_predictions(out, np.zeros((2, 53, 3), np.float32), joints, {})
            self.assertTrue((out / "pred_markers_mm.npy").is_file())
            # Written again by a pose-only model: the old marker file goes too.
            write_predictions(out, np.full((2, 53, 3), np.nan, np.float32), joints, {})
            self.assertFalse((out / "pred_markers_mm.npy").exists())
            self.assertTrue((out / "pred_joints_mm.npy").is_file())

    def test_a_fewer_camera_prediction_names_the_cameras_it_removed(self):
        from democap_model.data import camera_drops
        from democap_model.predict import dropped_camera_masks, write_predictions
        # The masks are the bits of run_split's drops, for the samples it predicted.
        drops = camera_drops(40, 3)
        masks = dropped_camera_masks(40, 3, 4, 10)
        self.assertEqual(masks.dtype, np.uint8)
        self.assertEqual(masks.tolist(), [1 << drops[i][0] for i in range(0, 40, 4)])
        # Per clip: every sample of a clip loses the same camera, drawn per clip.
        clips = np.repeat([7, 3, 9, 1, 5], 8)
        per_clip = camera_drops(40, 3, clips=clips)
        for c in np.unique(clips):
            self.assertEqual(len({per_clip[i] for i in np.flatnonzero(clips == c)}), 1)
        self.assertGreater(len(set(per_clip)), 1)
        self.assertEqual(per_clip, camera_drops(40, 3, clips=clips))
        clip_masks = dropped_camera_masks(40, 3, 4, 10, clips)
        self.assertEqual(clip_masks.tolist(), [1 << per_clip[i][0] for i in range(0, 40, 4)])
        with self.assertRaisesRegex(DataError, "clip ids: 39 for 40 samples"):
            camera_drops(40, 3, clips=clips[:39])
        from democap_model.predict import clip_ids
        with tempfile.TemporaryDirectory() as t:
            ds = Dataset(write_split(t))
            with self.assertRaisesRegex(DataError, "sample_clip.npy: missing"):
                clip_ids(ds)
            np.save(ds.dir / "sample_clip.npy", np.zeros(len(ds) + 1, np.int32))
            with self.assertRaisesRegex(DataError, "one per sample"):
                clip_ids(ds)
            np.save(ds.dir / "sample_clip.npy", np.arange(len(ds), dtype=np.int32))
            self.assertEqual(clip_ids(ds).tolist(), list(range(len(ds))))
        two = dropped_camera_masks(40, 2, 1, 40)
        self.assertTrue(all(bin(int(m)).count("1") == 2 for m in two))
        self.assertIsNone(dropped_camera_masks(40, 4, 1, 40))
        with tempfile.TemporaryDirectory() as t:
            out = pathlib.Path(t) / "p"
            joints = np.zeros((10, 19, 3), np.float32)
            write_predictions(out, np.zeros((10, 53, 3), np.float32), joints, {}, masks)
            self.assertEqual(np.load(out / "dropped_cameras.npy").tolist(), masks.tolist())
            # Predicted again from all four cameras: the old file goes.
            write_predictions(out, np.zeros((10, 53, 3), np.float32), joints, {})
            self.assertFalse((out / "dropped_cameras.npy").exists())

    def test_checkpoints_from_before_the_arch_field_are_the_staged_network(self):
        old = {"width": 24, "stages": 2, "markers": True, "views": 2, "stem_width": 16}
        self.assertEqual(NetConfig.from_dict(old), NetConfig(width=24))
        state = torch.load(ROOT / "model" / "runs" / "main" / "best.pt", weights_only=False)
        self.assertNotIn("arch", state["config"])
        from democap_model import export
        self.assertIsInstance(export.load_checkpoint(ROOT / "model" / "runs" / "main" / "best.pt"),
                              MarkersToPose)

    def test_export_refuses_a_bad_calibration_setting_before_writing(self):
        from democap_model import export
        with tempfile.TemporaryDirectory() as t:
            out = pathlib.Path(t) / "out"
            ckpt = ROOT / "model" / "runs" / "main" / "best.pt"
            common = ["--checkpoint", str(ckpt), "--out", str(out), "--calibration", str(t)]
            self.assertEqual(export.main(common + ["--calibration-percentile", "30"]), 64)
            self.assertEqual(export.main(common + ["--calibration-percentile", "100.5"]), 64)
            self.assertEqual(export.main(common + ["--calibration-samples", "0"]), 64)
            self.assertFalse(out.exists())

    def test_export_chooses_the_calibration_percentile_on_val(self):
        from democap_model import export, predict, train
        with tempfile.TemporaryDirectory() as t:
            tr, va, run = train_tiny(self, t, "run", 2)
            out = pathlib.Path(t) / "out"
            # Without bias correction first (the candidates with it are at the end).
            common = ["--checkpoint", str(run / "best.pt"), "--out", str(out), "--calibration", str(tr),
                      "--calibration-samples", "4", "--bias-correction-frames", "0"]
            # Bad settings are refused before anything is written.
            self.assertEqual(export.main(common + ["--bias-correction-frames", "-1"]), 64)
            self.assertEqual(export.main(common + ["--choose-percentile-on", str(va),
                                                   "--calibration-percentile", "99.9"]), 64)
            self.assertEqual(export.main(common + ["--choose-percentile-on", str(va),
                                                   "--percentiles", "99.9,x"]), 64)
            self.assertEqual(export.main(common + ["--choose-percentile-on", str(va),
                                                   "--percentiles", "99.9,99.9"]), 64)
            self.assertEqual(export.main(common + ["--choose-percentile-on", str(va),
                                                   "--percentiles", "99.9,40"]), 64)
            self.assertEqual(export.main(common + ["--choose-percentile-on", str(va),
                                                   "--choose-every", "0"]), 64)
            self.assertEqual(export.main(common + ["--choose-percentile-on", str(tr)]), 65)   # train, not val
            self.assertEqual(export.main(common + ["--choose-percentile-on", str(va),   # scales fixed
                                                   "--scales-from", str(pathlib.Path(t) / "x.onnx")]), 65)
            self.assertFalse(out.exists())
            self.assertEqual(export.main(common + ["--choose-percentile-on", str(va),
                                                   "--percentiles", "60,100", "--choose-every", "3"]), 0)
            report = json.loads((out / "democap-int8-calibration.json").read_text())
            rows = report["candidates"]
            self.assertEqual([r["percentile"] for r in rows], [60.0, 100.0])
            self.assertEqual(report["samples"], 4)            # samples 0, 3, 6, 9 of 12
            best = min(rows, key=lambda r: r["score_mm"])
            self.assertEqual(report["chosen_percentile"], best["percentile"])
            # The two candidates are different models (60 clips most activations) ...
            self.assertNotEqual(rows[0]["score_mm"], rows[1]["score_mm"])
            # ... the scores are those democap-eval's figures come from, recomputed here ...
            markers, joints, _ = predict.run_split([out / "democap-int8.onnx"], Dataset(va), every=3)[0]
            truth = Dataset(va).truth_mm(np.arange(0, 12, 3))
            mpjpe = np.nanmean(np.linalg.norm(joints - truth[:, 53:], axis=-1)[:, train.EVAL_JOINTS])
            self.assertAlmostEqual(best["mpjpe_mm"], float(mpjpe), places=3)
            # ... and the kept int8 model is the chosen one: a fixed-percentile export matches it.
            fixed = pathlib.Path(t) / "fixed"
            self.assertEqual(export.main(["--checkpoint", str(run / "best.pt"), "--out", str(fixed),
                                          "--calibration", str(tr), "--calibration-samples", "4",
                                          "--calibration-percentile", str(best["percentile"]),
                                          "--bias-correction-frames", "0"]), 0)
            self.assertEqual(export.sha256(fixed / "democap-int8.onnx"), export.sha256(out / "democap-int8.onnx"))
            self.assertEqual(sorted(p.name for p in out.glob("*.onnx")),   # no candidate left behind
                             ["democap-fp32.onnx", "democap-fp32.view0.onnx", "democap-fp32.view1.onnx",
                              "democap-int8.onnx", "democap-int8.view0.onnx", "democap-int8.view1.onnx"])
            # The order the candidates are listed in does not change the choice.
            kept = export.sha256(out / "democap-int8.onnx")
            self.assertEqual(export.main(common + ["--choose-percentile-on", str(va),
                                                   "--percentiles", "100,60", "--choose-every", "3"]), 0)
            again = json.loads((out / "democap-int8-calibration.json").read_text())
            self.assertEqual(again["chosen_percentile"], best["percentile"])
            self.assertEqual(export.sha256(out / "democap-int8.onnx"), kept)
            # Another int8 model's activation scales as a candidate (the shipped model's, for a
            # continued run): scored beside the percentiles and kept when it is the best.
            worst = max(rows, key=lambda r: r["score_mm"])
            ref = pathlib.Path(t) / "ref.onnx"
            shutil.copyfile(out / "democap-int8.onnx", ref)   # calibrated at the best percentile
            choose = common + ["--choose-percentile-on", str(va), "--choose-every", "3"]
            self.assertEqual(export.main(common + ["--scales-candidate", str(ref)]), 64)  # no choice
            def written():   # each file's content and time of writing
                return {f.name: (export.sha256(f), f.stat().st_mtime_ns) for f in out.iterdir()}
            before = written()
            self.assertEqual(export.main(choose + ["--scales-candidate", str(pathlib.Path(t) / "x.onnx")]), 65)
            corrupt = pathlib.Path(t) / "corrupt.onnx"
            corrupt.write_bytes(b"not a model")
            self.assertEqual(export.main(choose + ["--scales-candidate", str(corrupt)]), 65)
            self.assertEqual(export.main(common + ["--scales-from", str(corrupt)]), 65)
            self.assertEqual(written(), before)   # nothing written
            self.assertEqual(export.main(choose + ["--percentiles", str(worst["percentile"]),
                                                   "--scales-candidate", str(ref)]), 0)
            report = json.loads((out / "democap-int8-calibration.json").read_text())
            self.assertEqual([(r["percentile"], r["scales_from"]) for r in report["candidates"]],
                             [(worst["percentile"], None), (None, str(ref))])
            self.assertIsNone(report["chosen_percentile"])
            self.assertEqual(report["chosen_scales_from"], str(ref))
            self.assertAlmostEqual(report["candidates"][1]["score_mm"], best["score_mm"], places=3)
            scaled = pathlib.Path(t) / "scaled"
            self.assertEqual(export.main(["--checkpoint", str(run / "best.pt"), "--out", str(scaled),
                                          "--calibration", str(tr), "--calibration-samples", "4",
                                          "--scales-from", str(ref), "--bias-correction-frames", "0"]), 0)
            self.assertEqual(export.sha256(scaled / "democap-int8.onnx"), export.sha256(out / "democap-int8.onnx"))
            # A reference that is the int8 model being replaced is read as it was before the run:
            # with the worst model at `out`, the better percentile replaces it first, and the
            # scales candidate still scores the worst model's scales.
            self.assertEqual(export.main(common + ["--calibration-percentile", str(worst["percentile"])]), 0)
            self.assertEqual(export.main(choose + ["--percentiles", str(best["percentile"]),
                                                   "--scales-candidate", str(out / "democap-int8.onnx")]), 0)
            report = json.loads((out / "democap-int8-calibration.json").read_text())
            self.assertEqual(report["chosen_percentile"], best["percentile"])
            self.assertAlmostEqual(report["candidates"][1]["score_mm"], worst["score_mm"], places=3)
            self.assertEqual(export.sha256(out / "democap-int8.onnx"), kept)
            # A fixed-percentile export over it drops the report that no longer describes it.
            self.assertEqual(export.main(common + ["--calibration-percentile", "99.9"]), 0)
            self.assertFalse((out / "democap-int8-calibration.json").exists())
            # With bias correction (the default, on at most all the calibration frames), each
            # candidate is scored as it is and corrected at its own scales; the chosen one is
            # what a fixed export with the same settings writes.
            corrected = common[:-2] + ["--choose-percentile-on", str(va), "--choose-every", "3"]
            self.assertEqual(export.main(corrected + ["--percentiles", "60,100"]), 0)
            report = json.loads((out / "democap-int8-calibration.json").read_text())
            self.assertEqual(report["bias_correction_frames"], 4)
            rows = report["candidates"]
            self.assertEqual([(r["percentile"], r["bias_correction"]) for r in rows],
                             [(60.0, False), (60.0, True), (100.0, False), (100.0, True)])
            self.assertEqual([r["score_mm"] for r in rows[0::2]],   # as scored uncorrected (100, 60) above
                             [r["score_mm"] for r in again["candidates"]][::-1])
            self.assertNotEqual(rows[0]["score_mm"], rows[1]["score_mm"])
            best = min(rows, key=lambda r: r["score_mm"])
            self.assertEqual((report["chosen_percentile"], report["chosen_bias_correction"]),
                             (best["percentile"], best["bias_correction"]))
            fixed = pathlib.Path(t) / "fixed-corrected"
            self.assertEqual(export.main(["--checkpoint", str(run / "best.pt"), "--out", str(fixed),
                                          "--calibration", str(tr), "--calibration-samples", "4",
                                          "--calibration-percentile", str(best["percentile"]),
                                          "--bias-correction-frames", "4" if best["bias_correction"] else "0"]), 0)
            self.assertEqual(export.sha256(fixed / "democap-int8.onnx"), export.sha256(out / "democap-int8.onnx"))
            self.assertEqual(sorted(p.name for p in out.glob("*.onnx")),   # no candidate left behind
                             ["democap-fp32.onnx", "democap-fp32.view0.onnx", "democap-fp32.view1.onnx",
                              "democap-int8.onnx", "democap-int8.view0.onnx", "democap-int8.view1.onnx"])

    def test_a_batchnorm_network_trains_and_exports_as_the_plain_chain(self):
        from democap_model import export, train
        from democap_model.net import fold_batchnorm
        import onnx
        import onnxruntime as ort
        with tempfile.TemporaryDirectory() as t:
            tr, va, out = train_tiny(self, t, "bn", 4, "--norm")
            state = torch.load(out / "best.pt", weights_only=False)
            self.assertTrue(state["config"]["norm"])
            # Training moved the running statistics: folding them is not a no-op.
            means = [v for k, v in state["model"].items() if k.endswith("running_mean")]
            self.assertEqual(len(means), 15)   # every Conv + ReLU: 4 in the stem, 2 + 3 + 3 + 3 in the stages
            self.assertGreater(max(float(m.abs().max()) for m in means), 1e-3)
            net = export.load_checkpoint(out / "best.pt")
            views = torch.from_numpy(Dataset(va).render_samples(np.arange(3))[0].numpy())
            with torch.no_grad():
                before = net(views)["keypoints"].numpy()
                after = fold_batchnorm(net)(views)["keypoints"].numpy()
            np.testing.assert_allclose(after, before, atol=1e-5)
            self.assertFalse(any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules()))
            # Exported: the same op set as the plain network, and the checkpoint's outputs.
            self.assertEqual(export.main(["--checkpoint", str(out / "best.pt"), "--out", str(out),
                                          "--calibration", str(tr), "--calibration-samples", "4"]), 0)
            ops = {n.op_type for n in onnx.load(str(out / "democap-fp32.onnx")).graph.node}
            self.assertNotIn("BatchNormalization", ops)
            self.assertIn("Conv", ops)
            sess = ort.InferenceSession(str(out / "democap-fp32.onnx"), providers=["CPUExecutionProvider"])
            kp, _ = sess.run(None, {"views": views[0].numpy().reshape(2, 1, 160, 160)})
            np.testing.assert_allclose(kp, before[0], atol=1e-5)
            # A BatchNorm network is not widened (widen.py knows only the plain chain).
            from democap_model import widen
            self.assertEqual(widen.main(["--checkpoint", str(out / "best.pt"), "--width", "12",
                                         "--out", str(out / "w.pt")]), 64)
            # The baseline has no --norm form.
            self.assertEqual(train.main(["--train", str(tr), "--val", str(va), "--out", str(pathlib.Path(t) / "o"),
                                         "--steps", "1", "--threads", "1", "--arch", "oml", "--norm"]), 64)

    def test_the_exported_graph_equals_the_training_graph(self):
        torch.manual_seed(0)
        net = MarkersToPose(NetConfig(width=8)).eval()
        views = torch.rand(1, 2, 160, 160) * (torch.rand(1, 2, 160, 160) > 0.97)
        from democap_model.net import Exported
        with torch.no_grad():
            a = net(views)
            kp, conf = Exported(net)(views.reshape(2, 1, 160, 160))
        np.testing.assert_allclose(a["keypoints"][0].numpy(), kp.numpy(), atol=1e-6)
        np.testing.assert_allclose(a["confidence"][0].numpy(), conf.numpy(), atol=1e-6)
        self.assertEqual(tuple(kp.shape), (72, 3))

    def test_each_views_int8_bias_is_at_its_own_scale(self):
        # The body runs once per view with shared weights; quantized as exported, the back
        # view's QLinearConvs read the bias that was rounded at the front view's input scale.
        from democap_model import export
        import onnx
        import onnxruntime as ort
        torch.manual_seed(1)
        net = MarkersToPose(NetConfig(width=8)).eval()
        with torch.no_grad():
            for m in net.modules():
                if isinstance(m, torch.nn.Conv2d):
                    m.bias.add_(0.3)     # folded BatchNorm shifts: biases that matter
        gen = torch.Generator().manual_seed(2)
        views = torch.rand(6, 2, 1, 160, 160, generator=gen)
        views = views * (torch.rand(6, 2, 1, 160, 160, generator=gen) > 0.96)
        views[:, 1] *= 0.6           # the back view's values differ: its own activation scales
        cal, probe = views[:4].numpy(), views[4:].numpy()
        with tempfile.TemporaryDirectory() as t:
            fp32, shared, fixed = (pathlib.Path(t) / n for n in ("f.onnx", "shared.onnx", "fixed.onnx"))
            export.export_fp32(net, fp32)
            export._quantize(fp32, shared, cal, 99.9999)           # as onnxruntime does it
            export.quantize_int8(fp32, fixed, cal)                 # as the export does it
            source = onnx.load(str(fp32))
            self.assertGreater(export.check_int8_biases(source, onnx.load(str(shared))), 1.0)
            self.assertEqual(export.unshare_conv_constants(source), 2 * 19)   # the back view's convs
            self.assertLessEqual(export.check_int8_biases(source, onnx.load(str(fixed))), 1.0)  # ties

            def run(p):
                s = ort.InferenceSession(str(p), providers=["CPUExecutionProvider"])
                return np.stack([s.run(None, {"views": v})[0] for v in probe])
            ref = run(fp32)
            # The fix moves the int8 outputs toward fp32.
            self.assertLess(np.abs(run(fixed) - ref).mean(), np.abs(run(shared) - ref).mean())
            # And a tampered bias is caught by the export's check.
            bad = onnx.load(str(fixed))
            q = next(n for n in bad.graph.node if n.op_type == "QLinearConv")
            b = next(i for i in bad.graph.initializer if i.name == q.input[8])
            arr = onnx.numpy_helper.to_array(b).copy()
            arr[0] += 5
            b.CopyFrom(onnx.numpy_helper.from_array(arr, b.name))
            self.assertEqual(export.check_int8_biases(source, bad), 5.0)



class Widen(unittest.TestCase):
    def test_a_widened_network_computes_what_the_trained_one_computes(self):
        from democap_model.widen import widen
        views = torch.rand(2, 2, 160, 160) * (torch.rand(2, 2, 160, 160) > 0.97)
        for markers in (True, False):
            torch.manual_seed(0)
            net = MarkersToPose(NetConfig(width=8, markers=markers))
            wide = widen(net, 12, seed=1)
            self.assertEqual(wide.cfg.width, 12)
            self.assertGreater(sum(p.numel() for p in wide.parameters()),
                               sum(p.numel() for p in net.parameters()))
            with torch.no_grad():
                a, b = net(views), wide(views)
            for key in ("keypoints", "confidence", "logp"):
                np.testing.assert_allclose(a[key].numpy(), b[key].numpy(), atol=1e-5, err_msg=key)
            # The new channels learn: the zero weights that read them into a heatmap get a gradient.
            wide(views)["keypoints"].sum().backward()
            last = wide.body.joint_stages[0][-1]
            self.assertEqual(last.in_channels, 12)
            self.assertGreater(float(last.weight.grad[:, 8:].abs().max()), 0.0)
        with self.assertRaises(ValueError):
            widen(net, 8)
        from democap_model.net import build
        with self.assertRaises(ValueError):
            widen(build(NetConfig(width=8, arch="oml")), 12)

    def test_the_widened_checkpoint_starts_a_wider_run(self):
        from democap_model import widen
        torch.manual_seed(0)
        net = MarkersToPose(NetConfig(width=8))
        with tempfile.TemporaryDirectory() as t:
            ckpt, out = pathlib.Path(t) / "a.pt", pathlib.Path(t) / "w" / "init.pt"
            torch.save({"config": net.cfg.to_dict(), "model": net.state_dict(), "step": 7}, str(ckpt))
            self.assertEqual(widen.main(["--checkpoint", str(pathlib.Path(t) / "none.pt"), "--width", "12",
                                         "--out", str(out)]), 66)
            self.assertEqual(widen.main(["--checkpoint", str(ckpt), "--width", "6", "--out", str(out)]), 64)
            self.assertFalse(out.exists())
            self.assertEqual(widen.main(["--checkpoint", str(ckpt), "--width", "12", "--out", str(out)]), 0)
            state = torch.load(str(out), weights_only=False)
            self.assertEqual(NetConfig.from_dict(state["config"]), NetConfig(width=12))
            self.assertEqual(state["step"], 7)
            wide = MarkersToPose(NetConfig(width=12))
            wide.load_state_dict(state["model"])


def trained_like_batchnorm_net() -> MarkersToPose:
    """A width-8 BatchNorm network in eval mode with the running statistics and biases a
    trained one would have (uses the caller's torch seed)."""
    bn = MarkersToPose(NetConfig(width=8, norm=True))
    with torch.no_grad():
        for m in bn.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
                m.bias.uniform_(-0.3, 0.3)
    return bn.eval()


class Quant(unittest.TestCase):
    def test_the_int8_simulation_computes_the_int8_graphs_integer_arithmetic(self):
        from democap_model import export, quant
        import onnx
        import onnxruntime as ort
        torch.manual_seed(3)
        bn = trained_like_batchnorm_net()
        gen = torch.Generator().manual_seed(4)
        views = torch.rand(8, 2, 160, 160, generator=gen) * (torch.rand(8, 2, 160, 160, generator=gen) > 0.96)
        views[:, 1] *= 0.7
        plain = quant.to_plain(bn)
        self.assertFalse(plain.cfg.norm)
        with torch.no_grad():
            np.testing.assert_allclose(plain(views)["keypoints"].numpy(), bn(views)["keypoints"].numpy(),
                                       atol=1e-5)
        with tempfile.TemporaryDirectory() as t:
            fp32, int8 = pathlib.Path(t) / "f.onnx", pathlib.Path(t) / "q.onnx"
            export.export_fp32(plain, fp32)
            export.quantize_int8(fp32, int8, views[:5].numpy().reshape(-1, 2, 1, 160, 160))
            params = quant.read_qparams(int8)
            self.assertEqual(len(params), 19)
            self.assertTrue(all(len(p["x_scale"]) == 2 for p in params))
            probe = views[5:6]
            quant.attach(plain, params)
            # Each convolution, both views, against exact integer arithmetic on the int8 graph's
            # own quantized input to it: sum((x - x_zero) * w_q) + bias_q, rescaled, rounded, clamped
            # (what tract computes; onnxruntime's x86 kernel without VNNI saturates u8 x s8 pair
            # sums, which is why it is not the reference here).
            model = onnx.load(str(int8))
            inits = {i.name: onnx.numpy_helper.to_array(i) for i in model.graph.initializer}
            qconvs = [n for n in model.graph.node if n.op_type == "QLinearConv"]
            for n in qconvs:
                model.graph.output.append(onnx.helper.make_empty_tensor_value_info(n.input[0]))
                model.graph.output.append(onnx.helper.make_empty_tensor_value_info(n.output[0]))
            sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
            outs = dict(zip([o.name for o in sess.get_outputs()],
                            sess.run(None, {"views": probe.numpy().reshape(2, 1, 160, 160)})))
            checked = 0
            for (path, _), p in zip(quant.conv_relus(plain).items(), params):
                conv = plain.get_submodule(path)
                nodes = [n for n in qconvs if quant._CONV_NAME.match(n.name)["stem"] == p["name"]]
                self.assertEqual(len(nodes), 2, p["name"])
                xs, exact = [], []
                for n in nodes:
                    c = {k: float(inits[n.input[i]]) for k, i in (("xs", 1), ("xz", 2), ("ws", 4), ("ys", 6), ("yz", 7))}
                    xq = torch.from_numpy(outs[n.input[0]].astype(np.float64) - c["xz"])
                    w = torch.from_numpy(inits[n.input[3]].astype(np.float64))
                    acc = torch.nn.functional.conv2d(xq, w, torch.from_numpy(inits[n.input[8]].astype(np.float64)),
                                                     stride=conv.stride, padding=conv.padding, dilation=conv.dilation)
                    q = torch.clamp(torch.round(acc * (c["xs"] * c["ws"] / c["ys"])) + c["yz"], 0, 255)
                    exact.append(((q - c["yz"]) * c["ys"]).float())
                    xs.append((xq * c["xs"]).float())
                with torch.no_grad():
                    sim = conv(torch.cat(xs))
                steps = torch.tensor([float(inits[n.input[6]]) for n in nodes]).view(2, 1, 1, 1)
                diff = ((sim - torch.cat(exact)).abs() / steps)
                self.assertLess(float(diff.mean()), 0.01, p["name"])
                self.assertGreater(float((diff < 1.01).float().mean()), 0.999, p["name"])
                checked += 1
            self.assertEqual(checked, 19)
            # predict's int8 session (exact_int8) scores what the simulation computes, within the
            # tract check's bound (1e-4, normalized), on every host. onnxruntime's own
            # QLinearConv does so only where it has VNNI (session 26's Zen 5: both 5.1e-6 off);
            # on x86 without it, it saturates u8 x s8 pair sums and is 1e-3 or more off, which is
            # why it is not the reference. The exact session is never the further of the two.
            from democap_model import predict
            raw = ort.InferenceSession(str(int8), providers=["CPUExecutionProvider"])
            exact = predict.session(int8)
            feed = {"views": probe.numpy().reshape(2, 1, 160, 160)}
            with torch.no_grad():
                sim_z = plain(probe)["keypoints"][0].numpy()
            raw_gap = np.abs(raw.run(None, feed)[0] - sim_z).max()
            exact_gap = np.abs(exact.run(None, feed)[0] - sim_z).max()
            self.assertLess(exact_gap, 1e-4, (exact_gap, raw_gap))
            self.assertLessEqual(exact_gap, raw_gap + 1e-6, (exact_gap, raw_gap))
            self.assertEqual(predict.exact_int8(onnx.load(str(int8))), 38)
            self.assertEqual(predict.exact_int8(onnx.load(str(fp32))), 0)
            # The state_dict is still the plain network's, and gradients reach the weights.
            MarkersToPose(NetConfig(width=8)).load_state_dict(plain.state_dict())
            plain(probe)["keypoints"].sum().backward()
            self.assertGreater(float(plain.body.stem[0].weight.grad.abs().max()), 0.0)
            # Another network, or the BatchNorm one, is refused by name.
            with self.assertRaisesRegex(quant.QuantError, "another network"):
                quant.attach(MarkersToPose(NetConfig(width=12)), params)
            with self.assertRaisesRegex(quant.QuantError, "BatchNorm"):
                quant.attach(MarkersToPose(NetConfig(width=8, norm=True)), params)
            with self.assertRaisesRegex(quant.QuantError, "no such"):
                quant.read_qparams(pathlib.Path(t) / "none.onnx")

    def test_the_int8_reference_rounds_with_tracts_float32_scale(self):
        # One QLinearConv whose sum lies within float32's rounding of a half step: tract (and
        # onnxruntime) form x_scale * w_scale / y_scale in float32 and round the exact sum times
        # that to even; in float64 the same sum rounds one step higher.
        import onnx
        from onnx import TensorProto, helper, numpy_helper
        from democap_model import predict
        xs, ws, ys = np.float32(0.10599352), np.float32(0.19169621), np.float32(0.17904133)
        acc = 1053.0
        s32 = float(np.float32(np.float32(xs * ws) / ys))
        s64 = float(xs) * float(ws) / float(ys)
        self.assertNotEqual(np.round(acc * s32), np.round(acc * s64))   # the case exists
        consts = [numpy_helper.from_array(np.asarray(v, dtype=t), n) for n, v, t in (
            ("xs", xs, np.float32), ("xz", 0, np.uint8), ("w", [[[[1]]]], np.int8),
            ("ws", ws, np.float32), ("wz", 0, np.int8), ("ys", ys, np.float32),
            ("yz", 128, np.uint8), ("b", [int(acc) - 1], np.int32))]
        node = helper.make_node("QLinearConv", ["x", "xs", "xz", "w", "ws", "wz", "ys", "yz", "b"],
                                ["y"], name="conv")
        graph = helper.make_graph([node], "one", [helper.make_tensor_value_info("x", TensorProto.UINT8, [1, 1, 1, 1])],
                                  [helper.make_tensor_value_info("y", TensorProto.UINT8, [1, 1, 1, 1])], consts)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], ir_version=8)
        with tempfile.TemporaryDirectory() as t:
            path = pathlib.Path(t) / "one.onnx"
            onnx.save(model, str(path))
            self.assertEqual(predict.exact_int8(model), 1)   # the saved file keeps the QLinearConv
            sess = predict.session(path)     # the session predictions and fixtures use
            y = int(sess.run(None, {"x": np.ones((1, 1, 1, 1), np.uint8)})[0].ravel()[0])
        self.assertEqual(y, 128 + int(np.round(acc * s32)))
        self.assertNotEqual(y, 128 + int(np.round(acc * s64)))

    def test_an_export_can_keep_the_scales_it_was_fine_tuned_with(self):
        from democap_model import export, quant
        from democap_model.net import fold_batchnorm
        torch.manual_seed(5)
        bn = MarkersToPose(NetConfig(width=8, norm=True)).eval()
        plain = quant.to_plain(bn)
        with torch.no_grad():   # what fine-tuning does to it: other weights, other ranges
            for m in plain.modules():
                if isinstance(m, torch.nn.Conv2d):
                    m.weight.mul_(1.5).add_(0.01 * torch.randn_like(m.weight))
        gen = torch.Generator().manual_seed(6)
        views = (torch.rand(4, 2, 1, 160, 160, generator=gen)
                 * (torch.rand(4, 2, 1, 160, 160, generator=gen) > 0.96)).numpy()
        with tempfile.TemporaryDirectory() as t:
            d = pathlib.Path(t)
            # The reference is the BatchNorm network folded at export, whose layers are named
            # differently from the plain network's.
            export.export_fp32(fold_batchnorm(bn), d / "ref.onnx")
            export.quantize_int8(d / "ref.onnx", d / "ref-int8.onnx", views)
            export.export_fp32(plain, d / "f.onnx")
            export.quantize_int8(d / "f.onnx", d / "new-int8.onnx", views)
            export.quantize_int8(d / "f.onnx", d / "kept-int8.onnx", views, scales_from=d / "ref-int8.onnx")
            ref, new, kept = (quant.read_qparams(d / f"{k}-int8.onnx") for k in ("ref", "new", "kept"))
            keys = ("x_scale", "x_zero", "y_scale", "y_zero")
            self.assertEqual(len(kept), 19)
            self.assertEqual([[p[k] for k in keys] for p in kept], [[p[k] for k in keys] for p in ref])
            self.assertNotEqual([p["y_scale"] for p in new], [p["y_scale"] for p in ref])
            # Its weights are the fine-tuned ones, and its biases at its own scales.
            import onnx
            self.assertLessEqual(export.check_int8_biases(onnx.load(str(d / "f.onnx")),
                                                          onnx.load(str(d / "kept-int8.onnx"))), 1.0)
            # A reference of another network, or none, is refused by name.
            export.export_fp32(MarkersToPose(NetConfig(width=12)).eval(), d / "w12.onnx")
            export.quantize_int8(d / "w12.onnx", d / "w12-int8.onnx", views)
            with self.assertRaisesRegex(DataError, "another network"):
                export.quantize_int8(d / "f.onnx", d / "x.onnx", views, scales_from=d / "w12-int8.onnx")
            with self.assertRaisesRegex(DataError, "no such int8 model"):
                export.quantize_int8(d / "f.onnx", d / "x.onnx", views, scales_from=d / "none.onnx")

    def test_bias_correction_centres_each_layers_int8_error(self):
        import copy
        import onnx
        from democap_model import export, predict, quant
        torch.manual_seed(8)
        bn = trained_like_batchnorm_net()
        gen = torch.Generator().manual_seed(9)
        views = torch.rand(10, 2, 160, 160, generator=gen) * (torch.rand(10, 2, 160, 160, generator=gen) > 0.96)
        plain = quant.to_plain(bn)
        before = [m.bias.clone() for m in plain.modules() if isinstance(m, torch.nn.Conv2d)]

        def mean_errors(params, biases, frames):
            """Per layer, the worst channel's mean int8 - float pre-activation on `frames`."""
            sim = quant.attach(copy.deepcopy(plain), params)
            paths = list(quant.conv_relus(plain))
            got, ref = [], []
            hooks = [plain.get_submodule(p).register_forward_hook(lambda _m, _i, o: ref.append(o))
                     for p in paths]
            for k, p in enumerate(paths):
                q = sim.get_submodule(p)
                q.capture = got
                if biases is not None:
                    q.view_bias = biases[k]
            with torch.no_grad():
                plain(frames)
                sim(frames)
            for h in hooks:
                h.remove()
            return [float((g - r).reshape(-1, 2, *r.shape[1:]).mean(dim=(0, 3, 4)).abs().max())
                    for g, r in zip(got, ref)]

        with tempfile.TemporaryDirectory() as t:
            d = pathlib.Path(t)
            export.export_fp32(plain, d / "f.onnx")
            cal = views[:6].numpy().reshape(-1, 2, 1, 160, 160)
            export.quantize_int8(d / "f.onnx", d / "q.onnx", cal, 99.99)
            params = quant.read_qparams(d / "q.onnx")
            biases = quant.bias_correction(plain, params, views[:6], batch=4)
            self.assertEqual([tuple(b.shape) for b in biases], [(2, p["weight_shape"][0]) for p in params])
            # The float network is left as it was.
            after = [m.bias for m in plain.modules() if isinstance(m, torch.nn.Conv2d)]
            self.assertTrue(all(torch.equal(a, b) for a, b in zip(before, after)))
            # On the frames it was computed on, every layer's mean error per channel is gone
            # but for the int32 rounding of the corrected bias (half a step of input scale x
            # weight scale); uncorrected, the errors are far larger.
            raw = mean_errors(params, None, views[:6])
            fixed = mean_errors(params, biases, views[:6])
            steps = [max(p["x_scale"]) * float(plain.get_submodule(k).weight.detach().abs().max()) / 127.0
                     for k, p in zip(quant.conv_relus(plain), params)]
            for layer, (e, step) in enumerate(zip(fixed, steps)):
                self.assertLessEqual(e, step / 2 + 1e-5, layer)
            self.assertGreater(max(raw), 20 * max(fixed), (raw, fixed))
            # On frames it never saw, the correction still shrinks the error of the int8 model
            # as exported: quantize_int8's `correct` writes those biases into its QLinearConvs,
            # at the uncorrected model's scales.
            export.quantize_int8(d / "f.onnx", d / "qc.onnx", cal, 99.99,
                                 correct=(plain, views[:6].numpy().reshape(-1, 2, 1, 160, 160)))
            keys = ("x_scale", "x_zero", "y_scale", "y_zero")
            self.assertEqual([[p[k] for k in keys] for p in quant.read_qparams(d / "qc.onnx")],
                             [[p[k] for k in keys] for p in params])
            self.assertGreater(export.check_int8_biases(onnx.load(str(d / "f.onnx")),
                                                        onnx.load(str(d / "qc.onnx"))), 1.0)
            held = views[6:]
            with torch.no_grad():
                truth = plain(held)["keypoints"].numpy()

            def output_error(path):
                sess = predict.session(path)
                out = np.stack([sess.run(None, {"views": v.numpy().reshape(2, 1, 160, 160)})[0]
                                for v in held])
                return float(np.abs(out - truth).mean())
            self.assertLess(output_error(d / "qc.onnx"), output_error(d / "q.onnx"))
            with self.assertRaisesRegex(quant.QuantError, "calibration views"):
                quant.bias_correction(plain, params, views[:0])

    def test_quantization_aware_fine_tuning_trains_and_exports(self):
        from democap_model import export, quant, train
        with tempfile.TemporaryDirectory() as t:
            tr = write_split(t, split="train")
            va = write_split(t, split="val", seed=1)
            torch.manual_seed(0)
            bn = MarkersToPose(NetConfig(width=8, norm=True))
            ckpt = pathlib.Path(t) / "bn.pt"
            torch.save({"config": bn.cfg.to_dict(), "model": bn.state_dict(), "step": 3}, str(ckpt))
            init = pathlib.Path(t) / "qat" / "init.pt"
            self.assertEqual(quant.main(["plain", "--checkpoint", str(ckpt), "--out", str(init)]), 0)
            cal = pathlib.Path(t) / "cal"
            self.assertEqual(export.main(["--checkpoint", str(init), "--out", str(cal), "--calibration", str(tr),
                                          "--calibration-samples", "4"]), 0)
            run = pathlib.Path(t) / "qat"
            common = ["--train", str(tr), "--val", str(va), "--out", str(run), "--width", "8", "--steps", "2",
                      "--batch", "2", "--val-every", "2", "--val-samples", "4", "--threads", "1",
                      "--init", str(init)]
            self.assertEqual(train.main(common + ["--qat", str(cal / "democap-int8.onnx"), "--norm"]), 64)
            self.assertEqual(train.main(common + ["--qat", str(pathlib.Path(t) / "none.onnx")]), 65)
            self.assertEqual(train.main(common + ["--qat", str(cal / "democap-int8.onnx")]), 0)
            state = torch.load(run / "best.pt", weights_only=False)
            before = torch.load(init, weights_only=False)["model"]
            self.assertTrue(any(not torch.equal(state["model"][k], before[k]) for k in before))
            self.assertEqual(export.main(["--checkpoint", str(run / "best.pt"), "--out", str(run),
                                          "--calibration", str(tr), "--calibration-samples", "4"]), 0)
            self.assertTrue((run / "democap-int8.onnx").is_file())


class Renorm(unittest.TestCase):
    def test_batchnorm_added_to_a_trained_network_keeps_its_outputs_and_trains(self):
        from democap_model import renorm, train
        from democap_model.net import fold_batchnorm
        with tempfile.TemporaryDirectory() as t:
            tr = write_split(t, split="train")
            va = write_split(t, split="val", seed=1)
            plain, out = pathlib.Path(t) / "plain", pathlib.Path(t) / "bn" / "init.pt"
            common = ["--train", str(tr), "--val", str(va), "--width", "8", "--batch", "2",
                      "--val-every", "2", "--val-samples", "4", "--threads", "1"]
            self.assertEqual(train.main(common + ["--out", str(plain), "--steps", "2"]), 0)
            self.assertEqual(renorm.main(["--checkpoint", str(plain / "latest.pt"), "--train", str(tr),
                                          "--out", str(out), "--samples", "8"]), 0)
            state = torch.load(str(out), weights_only=False)
            self.assertEqual(NetConfig.from_dict(state["config"]), NetConfig(width=8, norm=True))
            from democap_model.export import load_checkpoint
            old, new = load_checkpoint(plain / "latest.pt"), load_checkpoint(out)
            views = Dataset(va).render_samples(np.arange(4))[0]
            with torch.no_grad():
                a, b = old(views), new(views)
                folded = fold_batchnorm(new)(views)
            for key in ("keypoints", "confidence"):
                np.testing.assert_allclose(b[key].numpy(), a[key].numpy(), atol=1e-5, err_msg=key)
                np.testing.assert_allclose(folded[key].numpy(), a[key].numpy(), atol=1e-5, err_msg=key)
            # The statistics are the convolutions' own, not the identity's defaults.
            means = [v for k, v in state["model"].items() if k.endswith("running_mean")]
            self.assertGreater(max(float(m.abs().max()) for m in means), 1e-4)
            # It starts a --norm run; a plain run refuses it (another network).
            self.assertEqual(train.main(common + ["--out", str(pathlib.Path(t) / "r"), "--steps", "2",
                                                  "--norm", "--init", str(out)]), 0)
            self.assertEqual(train.main(common + ["--out", str(pathlib.Path(t) / "s"), "--steps", "2",
                                                  "--init", str(out)]), 65)
            # Bad input, by name: a network that has BatchNorm already, a split that is not train,
            # no samples.
            self.assertEqual(renorm.main(["--checkpoint", str(out), "--train", str(tr),
                                          "--out", str(pathlib.Path(t) / "x.pt")]), 64)
            self.assertEqual(renorm.main(["--checkpoint", str(plain / "latest.pt"), "--train", str(va),
                                          "--out", str(pathlib.Path(t) / "x.pt")]), 65)
            self.assertEqual(renorm.main(["--checkpoint", str(plain / "latest.pt"), "--train", str(tr),
                                          "--out", str(pathlib.Path(t) / "x.pt"), "--samples", "0"]), 64)
            self.assertFalse((pathlib.Path(t) / "x.pt").exists())


class Average(unittest.TestCase):
    def test_checkpoints_average_their_weights_and_statistics_or_take_them_again(self):
        from democap_model import average, train
        from democap_model.export import load_checkpoint
        with tempfile.TemporaryDirectory() as t:
            tr = write_split(t, split="train")
            va = write_split(t, split="val", seed=1)
            te = write_split(t, split="test", seed=2)
            common = ["--train", str(tr), "--val", str(va), "--batch", "2", "--val-every", "2",
                      "--val-samples", "4", "--threads", "1", "--steps", "2"]
            runs = {}
            for name, width, seed in (("a", 8, 1), ("b", 8, 2), ("w", 12, 3)):
                runs[name] = pathlib.Path(t) / name / "latest.pt"
                self.assertEqual(train.main(common + ["--out", str(runs[name].parent), "--norm",
                                                      "--width", str(width), "--seed", str(seed)]), 0)
            # The default: weights and BatchNorm statistics averaged.
            kept = pathlib.Path(t) / "kept.pt"
            self.assertEqual(average.main(["--out", str(kept), "--val", str(va), "--val-every", "3",
                                           str(runs["a"]), str(runs["b"])]), 0)
            a, b = (torch.load(str(runs[k]), weights_only=False)["model"] for k in "ab")
            kept_model = torch.load(str(kept), weights_only=False)["model"]
            for k in (k for k in a if a[k].is_floating_point()):
                torch.testing.assert_close(kept_model[k], (a[k] + b[k]) / 2, rtol=0, atol=1e-6, msg=k)
            # Statistics taken again.
            out = pathlib.Path(t) / "avg.pt"
            args = ["--train", str(tr), "--out", str(out), "--statistics", "retake", "--bn-samples", "6",
                    "--batch", "2", "--val", str(va), "--val-samples", "4", str(runs["a"]), str(runs["b"])]
            self.assertEqual(average.main(args), 0)
            avg = torch.load(str(out), weights_only=False)
            self.assertEqual(NetConfig.from_dict(avg["config"]), NetConfig(width=8, norm=True))
            self.assertEqual(avg["averaged_from"], [str(runs["a"]), str(runs["b"])])
            self.assertEqual(avg["statistics"], "retake")
            weights = [k for k in a if k.endswith("weight") and a[k].dim() == 4]
            self.assertEqual(len(weights), 19)   # 15 Conv + ReLU and the 4 heatmap heads
            for k in weights:
                self.assertGreater(float((a[k] - b[k]).abs().max()), 0.0, k)   # two different runs
                torch.testing.assert_close(avg["model"][k], (a[k] + b[k]) / 2, rtol=0, atol=1e-7)
            # The first BatchNorm's mean is the mean of its inputs over the three batches the
            # tool draws (seed 1), in training mode: taken again, not averaged.
            net = load_checkpoint(out)
            ds, rng = Dataset(tr), np.random.default_rng(1)
            first_conv = next(m for m in net.modules() if isinstance(m, torch.nn.Conv2d))
            first_bn = next(m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d))
            means = []
            with torch.no_grad():
                for _ in range(3):
                    views = ds.render_samples(rng.integers(len(ds), size=2), rng,
                                              Augment(mirror_p=0.5))[0]
                    x = first_conv(views.reshape(-1, 1, 160, 160))
                    means.append(x.mean(dim=(0, 2, 3)))
            expected = torch.stack(means).mean(0)
            torch.testing.assert_close(first_bn.running_mean, expected, rtol=1e-4, atol=1e-5)
            key = next(k for k in a if k.endswith("running_mean"))
            self.assertGreater(float((avg["model"][key] - (a[key] + b[key]) / 2).abs().max()), 1e-4)
            # Bad input, by name, and nothing written: one checkpoint, another network, a split
            # that is not train, scoring on test, fewer samples than a batch, no train split.
            bad = pathlib.Path(t) / "bad.pt"
            base = ["--train", str(tr), "--out", str(bad), "--statistics", "retake",
                    "--bn-samples", "2", "--batch", "2"]
            self.assertEqual(average.main(base + [str(runs["a"])]), 65)
            self.assertEqual(average.main(base + [str(runs["a"]), str(runs["w"])]), 65)
            self.assertEqual(average.main(["--train", str(va), "--out", str(bad), str(runs["a"]),
                                           str(runs["b"])]), 65)
            self.assertEqual(average.main(base + ["--val", str(te), str(runs["a"]), str(runs["b"])]), 65)
            self.assertEqual(average.main(base[:-4] + ["--bn-samples", "1", "--batch", "2",
                                                        str(runs["a"]), str(runs["b"])]), 64)
            self.assertEqual(average.main(["--out", str(bad), "--statistics", "retake", str(runs["a"]),
                                           str(runs["b"])]), 64)   # retaken on what?
            self.assertFalse(bad.exists())


class Pack(unittest.TestCase):
    def test_a_packed_split_unpacks_to_the_same_samples(self):
        from democap_model import pack
        with tempfile.TemporaryDirectory() as t:
            d = write_split(t, n=10)
            m = np.load(d / "markers_mm.npy")
            m[3, 7] = np.nan                      # a marker without truth stays without
            m[4, 0] = [-3276.0, 3276.0, 0.04]     # the ends of the range
            np.save(d / "markers_mm.npy", m)
            f = pathlib.Path(t) / "p" / "train.dcpack"
            self.assertEqual(pack.main(["pack", "--split", str(d), "--out", str(f)]), 0)
            out = pathlib.Path(t) / "u"
            self.assertEqual(pack.main(["unpack", "--file", str(f), "--out", str(out)]), 0)
            a, b = Dataset(d), Dataset(out)
            self.assertEqual(b.split, "train")
            self.assertEqual(len(b), 10)
            np.testing.assert_array_equal(a.offsets, b.offsets)
            np.testing.assert_array_equal(a.masks, b.masks)
            for name in ("points", "markers", "joints"):
                x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
                np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
                self.assertLessEqual(float(np.nanmax(np.abs(x - y))), 0.05 + 1e-3, name)
            self.assertTrue(np.isnan(b.markers[3, 7]).all())
            # Moved by 0.05 mm at most (0.02 fine pixels here), the clouds render to views that
            # differ only at the discs' edges: about 1 of a disc's 314 fine pixels (0.3 %).
            va, _, _, _, _ = a.render_samples(np.arange(10))
            vb, _, _, _, _ = b.render_samples(np.arange(10))
            self.assertLess(float((va - vb).abs().mean()), 1e-2 * float(va.mean()))

    def test_the_val_subset_is_the_one_training_scores(self):
        from democap_model import pack
        from democap_model.data import val_indices
        with tempfile.TemporaryDirectory() as t:
            d = write_split(t, n=12, split="val", seed=2)
            f = pathlib.Path(t) / "val5.dcpack"
            self.assertEqual(pack.main(["pack", "--split", str(d), "--out", str(f), "--val-subset", "5"]), 0)
            out = pathlib.Path(t) / "u"
            self.assertEqual(pack.main(["unpack", "--file", str(f), "--out", str(out)]), 0)
            full, sub = Dataset(d), Dataset(out)
            idx = val_indices(12, 5)
            self.assertEqual(len(sub), 5)
            np.testing.assert_array_equal(val_indices(5, 5), np.arange(5))
            for i, j in enumerate(idx):
                np.testing.assert_allclose(sub.joints[i], full.joints[j], atol=0.051)
                self.assertEqual(sub.offsets[i + 1] - sub.offsets[i], full.offsets[j + 1] - full.offsets[j])
            # A train split has no val subset.
            tr = write_split(t, split="train")
            self.assertEqual(pack.main(["pack", "--split", str(tr), "--out", str(f), "--val-subset", "5"]), 65)

    def test_bad_input_is_refused_by_name(self):
        from democap_model import pack
        from democap_model.data import DataError
        with tempfile.TemporaryDirectory() as t:
            d = write_split(t)
            p = np.load(d / "cloud_points_mm.npy")
            p[2, 1] = 4000.0
            np.save(d / "cloud_points_mm.npy", p)
            f = pathlib.Path(t) / "x.dcpack"
            with self.assertRaisesRegex(DataError, "cloud_points_mm.npy: a coordinate of 4000"):
                pack.pack(d, f)
            self.assertFalse(f.exists())
            f.write_bytes(b"not xz")
            with self.assertRaisesRegex(DataError, "not a democap pack"):
                pack.unpack(f, pathlib.Path(t) / "u")
            self.assertEqual(pack.main(["unpack", "--file", str(pathlib.Path(t) / "none"), "--out", t]), 65)
            self.assertEqual(pack.main(["unpack", "--file", str(f), "--file", str(f), "--out", t]), 64)

    def test_the_device_script_trains_from_the_packs_and_returns_the_run(self):
        import os
        import subprocess
        from democap_model import pack
        with tempfile.TemporaryDirectory() as t:
            tp = pathlib.Path(t)
            packed = tp / "packed"
            pack.pack(write_split(t, split="train"), packed / "train.dcpack")
            pack.pack(write_split(t, split="val", seed=1), packed / "val512.dcpack", val_subset=512)
            outdir = tp / "OUT"
            outdir.mkdir()
            run = tp / "runs" / "gpu-smoke"
            env = os.environ | {"PACKED": str(packed), "DATA_DIR": str(tp / "data"), "OUT": str(outdir),
                                "DEVICE": "cpu", "PYTHON": sys.executable, "PROBE_STEPS": "3"}
            # --steps auto: a timed run of PROBE_STEPS first, then the steps that fit the minutes.
            cmd = [str(ROOT / "tools" / "gpu-train.sh"), "run", "0.35", "--out", str(run), "--width", "8",
                   "--steps", "auto", "--batch", "2", "--val-every", "50", "--threads", "1"]
            r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
            self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
            back = outdir / "gpu-smoke"
            self.assertEqual(sorted(x.name for x in back.iterdir()),
                             ["best.pt", "gpu-train.log", "latest.pt", "run.json", "train.log"])
            log = (back / "gpu-train.log").read_text()
            self.assertIn("train.py exited 0", log)
            steps = int(log.split("; --steps ")[1].split()[0])
            self.assertGreaterEqual(steps, 3)
            state = torch.load(back / "latest.pt", weights_only=False)
            self.assertEqual(state["args"]["steps"], steps)
            self.assertGreaterEqual(state["step"], 1)   # all of them unless the minutes ran out
            self.assertLessEqual(state["step"], steps)
            # A failed training says so in its exit status, and still returns its log.
            r = subprocess.run(cmd[:3] + ["--out", str(tp / "runs" / "bad"), "--width", "0"], env=env,
                               capture_output=True, text=True, timeout=300)
            self.assertNotEqual(r.returncode, 0)
            self.assertTrue((outdir / "bad" / "gpu-train.log").is_file())
            self.assertEqual(subprocess.run(cmd[:2] + ["x"], env=env, capture_output=True).returncode, 64)


if __name__ == "__main__":
    unittest.main()
