"""A democap-dataset split reads with NumPy alone, as docs/dataset.md describes.

tools/test.sh writes a small split and points DEMOCAP_DATASET_DIR at it; run by hand with
  cargo run --release -p democap-tools --bin democap-dataset -- --split val --limit-clips 2 \
      --out target/test-datasets --force
  DEMOCAP_DATASET_DIR=target/test-datasets/val python3 -m unittest discover -s tools/python
"""

import json
import os
import pathlib
import unittest

import numpy as np


class DatasetSplit(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        path = os.environ.get("DEMOCAP_DATASET_DIR")
        if not path:
            raise RuntimeError(
                "set DEMOCAP_DATASET_DIR to a split written by democap-dataset (tools/test.sh does)")
        cls.dir = pathlib.Path(path)
        cls.index = json.loads((cls.dir / "index.json").read_text())

    def load(self, name):
        return np.load(self.dir / f"{name}.npy")

    def test_arrays_match_the_index(self):
        n = self.index["samples"]
        self.assertGreater(n, 0)
        self.assertEqual(self.load("markers_mm").shape, (n, 53, 3))
        self.assertEqual(self.load("markers_mm").dtype, np.float32)
        self.assertEqual(self.load("joints_mm").shape, (n, 19, 3))
        self.assertEqual(self.load("joint_orientations_xyzw").shape, (n, 19, 4))
        self.assertEqual(self.load("marker_seen_by").dtype, np.uint8)
        self.assertEqual(self.load("sample_clip").dtype, np.int32)
        offsets = self.load("cloud_offsets")
        self.assertEqual(offsets.dtype, np.int64)
        self.assertEqual(offsets.shape, (n + 1,))
        self.assertTrue(np.all(np.diff(offsets) >= 0))
        points = self.load("cloud_points_mm")
        self.assertEqual(points.shape, (offsets[-1], 3))
        self.assertEqual(self.load("cloud_camera_mask").shape, (offsets[-1],))
        self.assertEqual(len(self.index["marker_labels"]), 53)
        self.assertEqual(len(self.index["joint_names"]), 19)

    def test_contents_are_plausible(self):
        markers = self.load("markers_mm")
        joints = self.load("joints_mm")
        q = self.load("joint_orientations_xyzw")
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-4)
        # Every marker lies within 40 cm of some joint of its own body.
        d = np.linalg.norm(markers[:, :, None, :] - joints[:, None, :, :], axis=-1).min(axis=2)
        self.assertLess(float(np.nanmax(d)), 400.0)
        # Camera masks name only the rig's cameras.
        cams = self.index["rig_cameras"]
        self.assertTrue(np.all(self.load("cloud_camera_mask") < (1 << cams)))
        seen = self.load("marker_seen_by")
        self.assertGreater(float((seen != 0).sum(axis=1).mean()), 20.0)
        # The clips' sample ranges tile the split.
        total = sum(c["samples"] for c in self.index["clips"])
        self.assertEqual(total, self.index["samples"])


if __name__ == "__main__":
    unittest.main()
