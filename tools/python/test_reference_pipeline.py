"""The Python reference pipeline computes what the firmware computes, before anyone times it.

tools/test.sh records a few simulated frame sets with the firmware's results and points
DEMOCAP_FRAMES_DIR at them; by hand:
  cargo run --release -p democap-tools --bin democap-record-frames -- --sets 3 --out target/test-frames
  DEMOCAP_FRAMES_DIR=target/test-frames python3 -m unittest tools/python/test_reference_pipeline.py
"""

import json
import os
import pathlib
import tempfile
import unittest

import numpy as np

import democap_client as dc
import reference_pipeline as rp

ROOT = pathlib.Path(__file__).resolve().parents[2]


class ReferencePipeline(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        path = os.environ.get("DEMOCAP_FRAMES_DIR")
        if not path:
            raise RuntimeError(
                "set DEMOCAP_FRAMES_DIR to a recording of democap-record-frames (tools/test.sh does)")
        cls.rec = rp.Recording(path)
        cls.pipe = rp.Pipeline(cls.rec)

    def test_detection_and_fusion_equal_the_firmware(self):
        for i in range(len(self.rec)):
            with self.subTest(set=i):
                obs, (points, masks) = self.pipe.cloud(i)
                self.assertEqual(len(obs), self.rec.observations[i])
                self.assertGreater(len(points), 20)
                np.testing.assert_array_equal(points, self.rec.firmware_cloud(i))
                self.assertTrue(np.all(masks > 0))

    def test_normalization_and_views_equal_the_firmware(self):
        for i in range(len(self.rec)):
            with self.subTest(set=i):
                _, (points, _) = self.pipe.cloud(i)
                scale, offset, views = self.pipe.views(points)
                np.testing.assert_array_equal(scale, self.rec.normalization[i, 0])
                np.testing.assert_array_equal(offset, self.rec.normalization[i, 1])
                np.testing.assert_array_equal(views, self.rec.views[i])

    def test_a_changed_frame_changes_the_cloud(self):
        # The comparison can fail: blank one camera and that camera's observations vanish.
        rec = rp.Recording(os.environ["DEMOCAP_FRAMES_DIR"])
        rec.ir = rec.ir.copy()
        rec.ir[0, 0] = 0
        obs, (points, _) = rp.Pipeline(rec).cloud(0)
        self.assertFalse(any(cam == 0 for cam, _ in obs))
        self.assertLess(len(obs), self.rec.observations[0])

    def test_the_encoder_writes_the_firmware_bytes(self):
        vectors = json.loads((ROOT / "tests/protocol/v1_vectors.json").read_text())
        for case in vectors["frames"]:
            with self.subTest(case=case["name"]):
                frame = dc.decode(bytes.fromhex(case["hex"]))
                flags = frame.pop("flags")
                frame.pop("minor")
                self.assertEqual(rp.encode(frame, flags).hex(), case["hex"])

    def test_a_missing_recording_names_the_fix(self):
        with tempfile.TemporaryDirectory() as d:
            with self.assertRaisesRegex(FileNotFoundError, "democap-record-frames"):
                rp.Recording(d)


if __name__ == "__main__":
    unittest.main()
