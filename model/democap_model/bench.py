"""onnxruntime timing of the exported models on the stored fixture views (one thread).

    python -m democap_model.bench model/democap-fp32.onnx model/democap-int8.onnx

Prints the same table as `cargo bench -p democap-model --bench tract`, so
`tools/bench-model.sh` can put tract and onnxruntime side by side from one run.
"""

from __future__ import annotations

import pathlib
import sys
import time

import numpy as np

from .predict import session

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures"


def fixture_views():
    """The fixture clouds rendered by the training renderer (bit-exact with the firmware)."""
    import json
    import torch
    from . import render
    pts = np.load(FIXTURES / "cloud_points_mm.npy")
    off = np.load(FIXTURES / "cloud_offsets.npy")
    views = []
    for i in range(len(off) - 1):
        p = torch.from_numpy(pts[off[i]:off[i + 1]]).unsqueeze(0)
        v = torch.ones(p.shape[:2], dtype=torch.bool)
        s, o = render.normalization(p, v)
        views.append(render.render_views(render.normalize(p, s, o), v)[0].numpy().reshape(2, 1, 160, 160))
    del json
    return views


def main(argv=None):
    paths = [pathlib.Path(a) for a in (argv if argv is not None else sys.argv[1:])]
    views = fixture_views()
    print("| model | runtime | median (ms) | p90 (ms) | runs |")
    print("|---|---|---:|---:|---:|")
    for p in paths:
        s = session(p, threads=1, exact=False)   # onnxruntime's own int8 kernels: their time
        for v in views[:10]:
            s.run(None, {"views": v})
        times = []
        for i in range(200):
            t = time.perf_counter()
            s.run(None, {"views": views[i % len(views)]})
            times.append((time.perf_counter() - t) * 1e3)
        times.sort()
        print(f"| {p.name} | onnxruntime | {times[len(times) // 2]:.2f} | {times[len(times) * 9 // 10]:.2f} | {len(times)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
