"""The Python client passes protocol v1's test vectors (tests/protocol/v1_vectors.json)."""

import json
import math
import pathlib
import struct
import unittest

import democap_client as dc

VECTORS = pathlib.Path(__file__).resolve().parents[2] / "tests/protocol/v1_vectors.json"


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        # The JSON holds the f32 value printed as a double.
        return math.isclose(struct.unpack("<f", struct.pack("<f", b))[0], a, rel_tol=1e-7)
    return a == b


class ProtocolVectors(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.v = json.loads(VECTORS.read_text())

    def test_frames_decode(self):
        for case in self.v["frames"]:
            with self.subTest(case=case["name"]):
                frame = dc.decode(bytes.fromhex(case["hex"]))
                self.assertEqual(frame.pop("flags"), case["flags"])
                self.assertEqual(frame.pop("minor"), 0)
                self.assertTrue(same(frame, case["frame"]), frame)

    def test_rejections_name_the_reason(self):
        for case in self.v["rejected"]:
            with self.subTest(case=case["name"]):
                with self.assertRaises(dc.ProtocolError) as e:
                    dc.decode(bytes.fromhex(case["hex"]))
                self.assertEqual(e.exception.kind, case["error"])

    def test_newer_minor_is_read(self):
        typical = next(c for c in self.v["frames"] if c["name"] == "typical")
        for case in self.v["accepted_newer_minor"]:
            frame = dc.decode(bytes.fromhex(case["hex"]))
            self.assertEqual(frame.pop("minor"), 1)
            frame.pop("flags")
            self.assertTrue(same(frame, typical["frame"]))


if __name__ == "__main__":
    unittest.main()
