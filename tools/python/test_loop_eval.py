"""tools/python/loop_eval.py: it reads `democap run`'s closing line, runs each clip as
democap-dataset placed it, weighs the clips by frame sets and refuses a split it cannot
replay. A stand-in for `democap` (a script that prints the closing line) keeps it fast; the
real loop is tools/loop-eval.sh's (docs/accuracy.md, "The whole loop")."""

import json
import os
import pathlib
import stat
import sys
import tempfile
import unittest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import loop_eval  # noqa: E402

# What `democap run --lockstep` printed last in session 54 (firmware/app/src/run.rs).
REAL_LINE = (
    "democap: against the simulator's truth over 116 solved sets (lockstep: every set, in "
    "order): joints 16.34 mm (the 17 scored, as democap-eval's MPJPE), 91.8 % within 50 mm, "
    "markers 19.99 mm"
)

# A stand-in `democap`: its joint error is the clip index + 10 mm, its PCK 50 %, and it
# records its arguments.
FAKE = """#!{python}
import sys
args = sys.argv[1:]
with open({log!r}, "a") as f:
    f.write(" ".join(args) + "\\n")
k = int(args[args.index("--motion-index") + 1])
n = int(args[args.index("--frames") + 1])
if k == 2:
    n -= 5  # five sets the box could not solve
print("democap: stopped after %d frame sets" % n, file=sys.stderr)
print("democap: against the simulator's truth over %d solved sets (lockstep: every set, in "
      "order): joints %.2f mm (the 17 scored, as democap-eval's MPJPE), 50.0 %% within 50 "
      "mm, markers 1.00 mm" % (n, k + 10), file=sys.stderr)
"""


class LoopEval(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.dir = pathlib.Path(self.tmp.name)
        self.log = self.dir / "calls.txt"
        self.democap = self.dir / "democap"
        self.democap.write_text(FAKE.format(python=sys.executable, log=str(self.log)))
        self.democap.chmod(self.democap.stat().st_mode | stat.S_IEXEC)
        self.split = self.dir / "test"
        self.split.mkdir()

    def tearDown(self):
        self.tmp.cleanup()

    def write_index(self, **over):
        index = {
            "split": "test", "seed": 3, "fps": 30.0,
            "clips": [
                {"file": "a.bvh.gz", "first_sample": 0, "samples": 100},
                {"file": "b.bvh.gz", "first_sample": 100, "samples": 300},
                {"file": "c.bvh.gz", "first_sample": 400, "samples": 50},
            ],
        }
        index.update(over)
        (self.split / "index.json").write_text(json.dumps(index))

    def run_main(self, *extra):
        out = self.dir / "report.json"
        code = loop_eval.main([
            "--democap", str(self.democap), "--dataset", str(self.split),
            "--data", "/shared/data", "--out", str(out), *extra,
        ])
        return code, out

    def test_the_closing_line_of_a_real_run_is_read(self):
        self.assertEqual(loop_eval.parse_truth_line("other\n" + REAL_LINE + "\n"),
                         (116, 16.34, 91.8, 19.99))
        with self.assertRaises(ValueError):
            loop_eval.parse_truth_line("democap: stopped after 116 frame sets\n")

    def test_each_clip_runs_as_the_dataset_placed_it_and_the_split_is_weighed_by_sets(self):
        self.write_index()
        code, out = self.run_main("--", "--model", "m.onnx")
        self.assertEqual(code, 0)
        report = json.loads(out.read_text())
        # Clip 2's five unsolved sets are counted and left out of the means.
        self.assertEqual(report["sets"], 445)
        self.assertEqual(report["not_solved"], 5)
        self.assertEqual(report["per_clip"][2]["not_solved"], 5)
        # (10 x 100 + 11 x 300 + 12 x 45) / 445
        self.assertAlmostEqual(report["joints_mm"], 4840 / 445, places=6)
        self.assertEqual([r["clip"] for r in report["per_clip"]], [0, 1, 2])
        calls = self.log.read_text().splitlines()
        self.assertEqual(len(calls), 3)
        self.assertIn("--motion /shared/data/bandai/test/b.bvh.gz --motion-index 1 --seed 3 "
                      "--frames 300", calls[1])
        self.assertIn("--lockstep", calls[1])
        self.assertTrue(calls[1].endswith("--model m.onnx"))
        # Every other clip.
        self.log.unlink()
        code, out = self.run_main("--every", "2")
        self.assertEqual(code, 0)
        self.assertEqual([r["clip"] for r in json.loads(out.read_text())["per_clip"]], [0, 2])

    def test_a_split_it_cannot_replay_is_refused_by_name(self):
        self.write_index(split="sfu")
        self.assertEqual(self.run_main()[0], 65)
        self.write_index(fps=90.0)
        self.assertEqual(self.run_main()[0], 65)
        # At 90 Hz with a rig at 90 Hz it runs.
        self.assertEqual(self.run_main("--rig-fps", "90")[0], 0)
        os.remove(self.split / "index.json")
        self.assertEqual(self.run_main()[0], 66)


if __name__ == "__main__":
    unittest.main()
