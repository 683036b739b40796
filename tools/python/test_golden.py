"""The NumPy reference reproduces the firmware's golden vectors (tests/golden).

Run: python3 -m unittest discover -s tools/python -v
"""

import json
import pathlib
import unittest

import numpy as np

import democap_reference as ref

GOLDEN = pathlib.Path(__file__).resolve().parents[2] / "tests" / "golden"


def load(name):
    return np.load(GOLDEN / name)


class GoldenVectors(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.index = json.loads((GOLDEN / "index.json").read_text())

    def test_index_describes_the_set(self):
        self.assertEqual(self.index["format"], 1)
        self.assertEqual(self.index["render"]["view_size"], ref.VIEW_SIZE)
        self.assertEqual(self.index["render"]["disc_radius_fine_px"], 10.0)
        self.assertGreaterEqual(len(self.index["clouds"]), 5)

    def test_normalization_and_views_match_bit_for_bit(self):
        cfg = self.index["normalization"]
        for case in self.index["clouds"]:
            with self.subTest(cloud=case["name"]):
                points = load(case["points_mm"])
                scale, offset = ref.normalization(
                    points, case["scaling"], cfg["margin"], cfg["min_extent_mm"])
                expected = load(case["normalization"])
                np.testing.assert_array_equal(scale, expected[0])
                np.testing.assert_array_equal(offset, expected[1])
                views = ref.render_views(ref.normalize(points, scale, offset))
                golden = load(case["views"])
                self.assertEqual(views.shape, golden.shape)
                worst = float(np.abs(views - golden).max())
                self.assertLessEqual(worst, 1e-6, f"max abs difference {worst}")
                self.assertGreater(float(golden.max()), 0.0)

    def test_decoding_matches(self):
        d = self.index["decode"]
        norm = load(d["normalization"])
        fused, confidence, mm = ref.decode_com3d(load(d["heatmaps"]), norm[0], norm[1])
        expected = load(d["expected"])
        np.testing.assert_allclose(fused, expected[:, :3], rtol=0, atol=1e-5)
        np.testing.assert_allclose(confidence, expected[:, 3], rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(mm, load(d["expected_mm"]), rtol=0, atol=0.05)

    def test_bad_input_is_refused(self):
        with self.assertRaises(ValueError):
            ref.normalization(np.zeros((0, 3)))
        with self.assertRaises(ValueError):
            ref.normalization(np.array([[np.nan, 0, 0]]))
        with self.assertRaises(ValueError):
            ref.decode_com3d(np.zeros((2, 3, 40, 41)), np.ones(3), np.zeros(3))


if __name__ == "__main__":
    unittest.main()
