"""Times the Python reference pipeline on a recording and compares with the Rust bench.

    python tools/python/bench_reference.py --frames target/bench-frames \
        --model-int8 model/democap-int8.onnx --model-fp32 model/democap-fp32.onnx \
        --out target/bench/python.json [--rust target/bench/rust.json]

Every stage runs on all recorded frame sets, `--repeat` times; the figure is the median of
the per-call times (microseconds). Before timing, the reference's clouds, T_N and views are
checked against the firmware's results stored with the recording; a mismatch stops the run.
With `--rust`, prints the side-by-side table of docs/benchmarks.md (Rust and Python timed in
the same command by tools/bench-reference.sh).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

import numpy as np

import democap_reference as ref
import reference_pipeline as rp

ROOT = pathlib.Path(__file__).resolve().parents[2]


def median_us(fn, calls):
    for c in calls[: min(3, len(calls))]:
        fn(*c)
    samples = []
    for c in calls:
        t = time.perf_counter()
        fn(*c)
        samples.append((time.perf_counter() - t) * 1e6)
    samples.sort()
    return samples[len(samples) // 2]


def check(rec: rp.Recording, pipe: rp.Pipeline):
    for i in range(len(rec)):
        _, (points, _) = pipe.cloud(i)
        if not np.array_equal(points, rec.firmware_cloud(i)):
            sys.exit(f"frame set {i}: the reference cloud differs from the firmware's")
        scale, offset, views = pipe.views(points)
        if not (np.array_equal(scale, rec.normalization[i, 0])
                and np.array_equal(offset, rec.normalization[i, 1])
                and np.array_equal(views, rec.views[i])):
            sys.exit(f"frame set {i}: the reference T_N or views differ from the firmware's")


def run(args) -> dict:
    rec = rp.Recording(args.frames)
    base = rp.Pipeline(rec)
    check(rec, base)
    n = len(rec)
    sets = [(i,) for i in range(n)] * args.repeat
    results = {}

    def detect_all(i):
        obs = []
        for c, cam in enumerate(rec.cameras):
            obs += rp.detect(rec, rec.ir[i, c], rec.depth[i, c], cam)
        return obs

    observations = [detect_all(i) for i in range(n)]
    clouds = [rp.fuse(o, rec.merge_radius_mm)[0] for o in observations]
    norms = [ref.normalization(c, rec.norm_cfg["scaling"], rec.norm_cfg["margin"],
                               rec.norm_cfg["min_extent_mm"]) for c in clouds]
    normalized = [ref.normalize(c, s, o) for c, (s, o) in zip(clouds, norms)]
    results["detect: four cameras"] = median_us(detect_all, sets)
    results["fuse"] = median_us(lambda i: rp.fuse(observations[i], rec.merge_radius_mm), sets)
    results["normalize (T_N + apply)"] = median_us(
        lambda i: ref.normalize(clouds[i], *ref.normalization(
            clouds[i], rec.norm_cfg["scaling"], rec.norm_cfg["margin"],
            rec.norm_cfg["min_extent_mm"])), sets)
    results["render: two 160x160 views"] = median_us(
        lambda i: ref.render_views(normalized[i]), [(i,) for i in range(n)])
    heatmaps = np.load(ROOT / "tests/golden/decode_heatmaps.npy")
    dnorm = np.load(ROOT / "tests/golden/decode_normalization.npy")
    results["decode: CoM3D, 72 keypoints x 2 views"] = median_us(
        lambda: ref.decode_com3d(heatmaps, dnorm[0], dnorm[1]), [()] * (n * args.repeat))
    kp = np.zeros((rp.MARKERS + rp.JOINTS, 3), dtype=np.float32)
    conf = np.full(rp.MARKERS + rp.JOINTS, 0.5, dtype=np.float32)
    results["encode: pose frame"] = median_us(
        lambda i: rp.encode(rp.pose_frame(i, observations[i], kp, conf, len(rec.cameras)), 0),
        sets)
    def stages(i):
        # Everything but the model: detect, fuse, T_N, render, inverse T_N, encode.
        obs, (points, _) = base.cloud(i)
        scale, offset, _views = base.views(points)
        mm = (kp - offset) / scale
        return rp.encode(rp.pose_frame(i, obs, mm, conf, len(rec.cameras)), 0)

    results["stages around the model"] = median_us(stages, [(i,) for i in range(n)])
    for kind, path in (("int8", args.model_int8), ("fp32", args.model_fp32)):
        pipe = rp.Pipeline(rec, str(path))
        views = [base.views(c)[2] for c in clouds]
        results[f"model {kind} (onnxruntime, 1 thread)"] = median_us(
            lambda i: pipe.solve(views[i], *norms[i]), sets)
        results[f"whole frame, model {kind}"] = median_us(
            lambda i: pipe.frame(i, i), [(i,) for i in range(n)])
    return results


def compare(python: dict, rust: dict):
    rows = [
        ("detect: four cameras", "detect: four cameras"),
        ("fuse", "fuse"),
        ("normalize (T_N + apply)", "normalize (T_N + apply)"),
        ("render: two 160x160 views", "render: two 160x160 views"),
        ("decode: CoM3D, 72 keypoints x 2 views", "decode: CoM3D, 72 keypoints x 2 views"),
        ("encode: pose frame", "encode: pose frame"),
        ("stages around the model", "stages around the model"),
        ("whole frame, model int8", "whole frame, model int8, 1 thread"),
        ("whole frame, model fp32", "whole frame, model fp32, 1 thread"),
    ]
    print("| stage | Rust (us) | Python reference (us) | Rust speed-up |")
    print("|---|---:|---:|---:|")
    for py_key, rs_key in rows:
        if py_key in python and rs_key in rust:
            p, r = python[py_key], rust[rs_key]
            print(f"| {rs_key} | {r:.1f} | {p:.1f} | {p / r:.1f}x |")
    print()
    print("| model (both views) | time (us) |")
    print("|---|---:|")
    for k in sorted(k for k in rust if k.startswith("model ")):
        print(f"| {k} | {rust[k]:.1f} |")
    for k in ("model int8 (onnxruntime, 1 thread)", "model fp32 (onnxruntime, 1 thread)"):
        print(f"| {k} | {python[k]:.1f} |")
    others = [k for k in rust if k.startswith("whole frame") and k not in dict(rows).values()]
    if others:
        print()
        print("| Rust whole frame | time (us) |")
        print("|---|---:|")
        for k in others:
            print(f"| {k} | {rust[k]:.1f} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default=str(ROOT / "target/bench-frames"))
    ap.add_argument("--model-int8", default=str(ROOT / "model/democap-int8.onnx"))
    ap.add_argument("--model-fp32", default=str(ROOT / "model/democap-fp32.onnx"))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "target/bench/python.json"))
    ap.add_argument("--rust", help="the Rust bench's JSON, for the side-by-side table")
    args = ap.parse_args()
    if args.repeat < 1:
        sys.exit("--repeat must be at least 1")
    for p in (args.model_int8, args.model_fp32):
        if not os.path.isfile(p):
            sys.exit(f"{p}: model file not found")
    results = run(args)
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    for k, v in results.items():
        print(f"python {k}: {v:.1f} us", file=sys.stderr)
    if args.rust:
        compare(results, json.loads(pathlib.Path(args.rust).read_text()))


if __name__ == "__main__":
    main()
