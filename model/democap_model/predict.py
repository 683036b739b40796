"""Run an exported model (onnxruntime) or a checkpoint on a split; write predictions for democap-eval.

    python -m democap_model.predict split --model model/democap-int8.onnx \
        --dataset target/datasets/test --out target/predictions/int8-test [--cameras 3]
    democap-eval score --dataset target/datasets/test --predictions target/predictions/int8-test

A `--model` ending in `.pt` is a training checkpoint, run in float by torch in batches (the
ablations and the direct-regression baseline, which are not exported); anything else is an
ONNX model run by onnxruntime one sample at a time, as the box runs it.

Writes `pred_markers_mm.npy` [n, 53, 3] and `pred_joints_mm.npy` [n, 19, 3] (float32; a
pose-only model writes no marker file). `--cameras 3` or `2`
removes the observations of one or two cameras per sample (seeded, the same for every model)
before T_N, as the 3- and 2-camera evaluations.

Also writes the fixtures the Rust tract check compares against (`fixtures` subcommand).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pathlib
import sys
import time

import numpy as np

from .data import DataError, Dataset, camera_drops
from .net import JOINTS, MARKERS


def exact_int8(model):
    """`model` (an int8 QOperator graph, changed in place) with each QLinearConv written out in
    exact integer arithmetic: the input minus its zero point, convolved with the integer weights
    and the int32 bias as integer-valued floats (exact: every partial sum is bounded below 2^24,
    checked here per output channel), then rescaled by x_scale * w_scale / y_scale (formed in
    float32, the product taken exactly in float64), rounded half to even, offset by the output
    zero point and clamped to [0, 255], as the ONNX QLinearConv defines it.

    onnxruntime's own QLinearConv is not exact on x86 CPUs without VNNI (this project's
    machines): its u8 x s8 kernel adds two products in int16 (VPMADDUBSW) and saturates, which
    moved every fixture of the BatchNorm network by ~3e-3 against tract, which computes the
    int32 sums exactly. (Until session 17 this graph dequantized and ran a float Conv on the
    scaled values, whose float32 rounding moved outputs that lie near a rounding tie by a step:
    3 of the 24 fixtures of session 17's model were over 1e-3 from tract that way. Until session
    18 the scale was formed in float64: tract rounds with the float32 scale (`Scaler`, an exact
    fixed-point multiplier of that float32, ties to even), and a sum whose product lay within
    the float32 scale's rounding of a half step landed one step apart: 3 of 24 fixtures of
    session 18's model over 1e-3.) Returns how many convolutions were rewritten."""
    from onnx import TensorProto, helper, numpy_helper
    inits = {i.name: i for i in model.graph.initializer}

    def arr(name):
        if name not in inits:
            raise DataError(f"{name}: a QLinearConv input that is not a constant")
        return numpy_helper.to_array(inits[name])

    def const(name, value, dtype):
        model.graph.initializer.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    nodes, rewritten = [], 0
    for n in model.graph.node:
        if n.op_type != "QLinearConv":
            nodes.append(n)
            continue
        x, xs, xz, w, ws, wz, ys, yz = n.input[:8]
        tag = n.name or n.output[0]
        w_int = arr(w).astype(np.float64) - arr(wz).astype(np.float64)
        bias = (arr(n.input[8]).astype(np.float64) if len(n.input) > 8 and n.input[8]
                else np.zeros(w_int.shape[0]))
        x_zero = float(arr(xz))
        # The largest |partial sum| any input in [0, 255] can give, per output channel.
        bound = np.abs(w_int).reshape(w_int.shape[0], -1).sum(axis=1) * max(x_zero, 255.0 - x_zero) + np.abs(bias)
        if float(bound.max()) >= 2.0 ** 24:
            raise DataError(f"{tag}: integer sums up to {bound.max():.0f} are not exact in float32")
        # The requantization scale in float32, as tract forms it (x_scale * w_scale, then / y_scale,
        # each rounded to float32) and as onnxruntime does; the product with an integer sum below
        # 2^24 is then exact in float64, so the rounding is decided where tract decides it.
        scale = float(np.float32(np.float32(arr(xs)) * np.float32(arr(ws))) / np.float32(arr(ys)))
        nodes += [
            helper.make_node("Cast", [x], [f"{tag}.x_float"], to=TensorProto.FLOAT, name=f"{tag}.cast_in"),
            helper.make_node("Sub", [f"{tag}.x_float", const(f"{tag}.x_zero", x_zero, np.float32)],
                             [f"{tag}.x_int"], name=f"{tag}.sub_zero"),
        ]
        conv = helper.make_node("Conv", [f"{tag}.x_int", const(f"{tag}.w_int", w_int, np.float32),
                                         const(f"{tag}.b_int", bias, np.float32)],
                                [f"{tag}.acc"], name=f"{tag}.conv")
        conv.attribute.extend(n.attribute)
        nodes += [
            conv,
            helper.make_node("Cast", [f"{tag}.acc"], [f"{tag}.acc64"], to=TensorProto.DOUBLE, name=f"{tag}.cast_acc"),
            helper.make_node("Mul", [f"{tag}.acc64", const(f"{tag}.scale", scale, np.float64)],
                             [f"{tag}.scaled"], name=f"{tag}.rescale"),
            helper.make_node("Round", [f"{tag}.scaled"], [f"{tag}.rounded"], name=f"{tag}.round"),
            helper.make_node("Add", [f"{tag}.rounded", const(f"{tag}.y_zero", float(arr(yz)), np.float64)],
                             [f"{tag}.offset"], name=f"{tag}.add_zero"),
            helper.make_node("Clip", [f"{tag}.offset", const(f"{tag}.lo", 0.0, np.float64),
                                      const(f"{tag}.hi", 255.0, np.float64)],
                             [f"{tag}.clipped"], name=f"{tag}.clip"),
            helper.make_node("Cast", [f"{tag}.clipped"], [n.output[0]], to=TensorProto.UINT8, name=f"{tag}.cast_out"),
        ]
        rewritten += 1
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    if rewritten:      # the integer weights and biases that only the QLinearConvs read
        used = {i for n in model.graph.node for i in n.input} | {o.name for o in model.graph.output}
        keep = [i for i in model.graph.initializer if i.name in used]
        del model.graph.initializer[:]
        model.graph.initializer.extend(keep)
    return rewritten


def session(path: pathlib.Path, threads: int = 1, exact: bool = True):
    """An onnxruntime session on an exported model; an int8 model runs as `exact_int8` makes it
    (`exact=False`: onnxruntime's own int8 kernels, for timing them)."""
    import onnx
    import onnxruntime as ort
    if not path.is_file():
        raise DataError(f"{path}: no such model")
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    model = onnx.load(str(path))
    if exact and exact_int8(model):
        # No graph fusions: they would fold DequantizeLinear -> Conv -> QuantizeLinear back into
        # the saturating QLinearConv.
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    return ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])


class OnnxRunner:
    """An exported model, one sample at a time ([2, 1, 160, 160] in, [K, 3] and [K] out)."""

    def __init__(self, path: pathlib.Path):
        self.s = session(path)
        self.keypoints = self.s.get_outputs()[1].shape[0]

    def run(self, views: np.ndarray):
        kps, cfs = [], []
        for v in views:
            kp, cf = self.s.run(None, {"views": v.reshape(2, 1, 160, 160)})
            kps.append(kp)
            cfs.append(cf)
        return np.stack(kps), np.stack(cfs)


class TorchRunner:
    """A training checkpoint, in float, a batch at a time."""

    def __init__(self, path: pathlib.Path):
        import torch
        from .export import load_checkpoint
        self.torch = torch
        self.net = load_checkpoint(path)
        cfg = self.net.cfg
        self.keypoints = MARKERS + JOINTS if cfg.markers else JOINTS

    def run(self, views: np.ndarray):
        with self.torch.no_grad():
            out = self.net(self.torch.from_numpy(views))
        kp = out["keypoints"].numpy()
        cf = out["confidence"]
        return kp, (np.full(kp.shape[:2], np.nan, np.float32) if cf is None else cf.numpy())


def runner(path: pathlib.Path):
    if path.suffix == ".pt":
        return TorchRunner(path)   # load_checkpoint names a missing file
    return OnnxRunner(path)


def run_split(models: list[pathlib.Path], ds: Dataset, cameras: int = 4, batch: int = 64,
              limit: int | None = None, every: int = 1, clips=None):
    """Predictions of every model on the same rendered inputs: [(markers, joints, confidence)].

    `every` > 1 predicts samples 0, every, 2 every, ... only (score with `democap-eval score
    --every`); each keeps the camera drops it has in a whole-split run. `clips` (each
    sample's clip id, `clip_ids`): each clip loses the same cameras (`camera_drops`)."""
    if every < 1:
        raise DataError(f"--every {every}: the stride must be at least 1")
    runners = [runner(m) for m in models]
    chosen = np.arange(0, len(ds), every)
    if limit is not None:
        chosen = chosen[:limit]
    n = len(chosen)
    all_drops = camera_drops(len(ds), cameras, clips=clips)
    drops = None if all_drops is None else [all_drops[i] for i in chosen]
    results = []
    for m, r in zip(models, runners):
        k = r.keypoints
        if k not in (MARKERS + JOINTS, JOINTS):
            raise DataError(f"{m}: {k} keypoints, expected {MARKERS + JOINTS} or {JOINTS}")
        results.append((np.full((n, MARKERS, 3), np.nan, dtype=np.float32),
                        np.full((n, JOINTS, 3), np.nan, dtype=np.float32),
                        np.zeros((n, k), dtype=np.float32)))
    for start in range(0, n, batch):
        idx = chosen[start:start + batch]
        views, _, scale, offset, _ = ds.render_samples(
            idx, drop_cameras=None if drops is None else drops[start:start + len(idx)])
        views = views.numpy()
        scale, offset = scale.numpy()[:, None], offset.numpy()[:, None]
        rows = slice(start, start + len(idx))
        for r, (markers, joints, confidence) in zip(runners, results):
            kp, cf = r.run(views)
            mm = (kp - offset) / scale
            if r.keypoints == MARKERS + JOINTS:
                markers[rows] = mm[:, :MARKERS]
                joints[rows] = mm[:, MARKERS:]
            else:
                joints[rows] = mm
            confidence[rows] = cf
    return results


def dropped_camera_masks(n: int, cameras: int, every: int, count: int, clips=None):
    """Per predicted sample, the bit mask of the cameras `run_split` removed (None for all
    cameras): `democap-eval refine` removes the same cameras' points."""
    drops = camera_drops(n, cameras, clips=clips)
    if drops is None:
        return None
    chosen = np.arange(0, n, every)[:count]
    return np.array([sum(1 << c for c in drops[i]) for i in chosen], dtype=np.uint8)


def clip_ids(ds: Dataset):
    """Each sample's clip id (`sample_clip.npy`), for `--lose clip`; a missing or short file
    is named."""
    path = ds.dir / "sample_clip.npy"
    if not path.is_file():
        raise DataError(f"{path}: missing (--lose clip needs each sample's clip)")
    clips = np.load(path)
    if clips.shape != (len(ds),):
        raise DataError(f"{path}: shape {clips.shape}, expected ({len(ds)},), one per sample")
    return clips


def file_sha256(path: pathlib.Path) -> str:
    """The file's SHA-256 (hex), recorded in `meta.json` so that what is counted on the
    predictions (democap-eval confidence-tables) can name the model that made them."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_predictions(out: pathlib.Path, markers, joints, meta: dict, dropped=None):
    """A model with no marker output (pose-only) writes no marker file: democap-eval then
    reports its marker metrics as absent, not as every marker missed. `dropped`
    (`dropped_camera_masks`) goes to `dropped_cameras.npy`."""
    out.mkdir(parents=True, exist_ok=True)
    drop_path = out / "dropped_cameras.npy"
    if dropped is None:
        drop_path.unlink(missing_ok=True)
    else:
        np.save(drop_path, dropped)
    markers_path = out / "pred_markers_mm.npy"
    if np.isnan(markers).all():
        markers_path.unlink(missing_ok=True)
    else:
        np.save(markers_path, markers)
    np.save(out / "pred_joints_mm.npy", joints)
    (out / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")


def fixtures(models: list[pathlib.Path], ds: Dataset, out: pathlib.Path, count: int):
    """Raw clouds of `count` samples and each model's onnxruntime outputs on their views."""
    rng = np.random.default_rng(2024)
    idx = np.sort(rng.choice(len(ds), size=count, replace=False))
    points, valid, _ = ds.clouds(idx, None, None)
    clouds = [points[b][valid[b]] for b in range(len(idx))]
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in clouds])]).astype(np.int64)
    out.mkdir(parents=True, exist_ok=True)
    np.save(out / "cloud_points_mm.npy", np.concatenate(clouds).astype(np.float32))
    np.save(out / "cloud_offsets.npy", offsets)
    views, _, scale, offset, _ = ds.render_samples(idx)
    np.save(out / "normalization.npy", np.stack([scale.numpy(), offset.numpy()], axis=1))
    index = {"split": ds.split, "samples": [int(i) for i in idx], "models": {}}
    for m in models:
        s = session(m)
        kps, cfs = [], []
        for j in range(len(idx)):
            kp, cf = s.run(None, {"views": views[j].numpy().reshape(2, 1, 160, 160)})
            kps.append(kp)
            cfs.append(cf)
        stem = m.stem
        np.save(out / f"{stem}_keypoints.npy", np.stack(kps).astype(np.float32))
        np.save(out / f"{stem}_confidence.npy", np.stack(cfs).astype(np.float32))
        index["models"][m.name] = {"keypoints": f"{stem}_keypoints.npy", "confidence": f"{stem}_confidence.npy"}
    (out / "index.json").write_text(json.dumps(index, indent=1) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("split", help="predictions on a split")
    p.add_argument("--model", type=pathlib.Path, action="append", required=True,
                   help="repeat for several models on the same inputs")
    p.add_argument("--dataset", type=pathlib.Path, required=True)
    p.add_argument("--out", type=pathlib.Path, action="append", required=True,
                   help="one per --model, in order")
    p.add_argument("--cameras", type=int, default=4)
    p.add_argument("--lose", choices=("sample", "clip"), default="sample",
                   help="with --cameras 3 or 2: draw the lost cameras per sample, or per clip "
                        "(the same cameras lost for a whole take, as the box meets it)")
    p.add_argument("--limit", type=int)
    p.add_argument("--every", type=int, default=1,
                   help="predict every Nth sample only (democap-eval score --every N)")
    f = sub.add_parser("fixtures", help="stored inputs and onnxruntime outputs for the Rust check")
    f.add_argument("--models", type=pathlib.Path, nargs="+", required=True)
    f.add_argument("--dataset", type=pathlib.Path, required=True)
    f.add_argument("--out", type=pathlib.Path, required=True)
    f.add_argument("--count", type=int, default=24)
    args = ap.parse_args(argv)
    try:
        ds = Dataset(args.dataset)
        if args.cmd == "split":
            if len(args.out) != len(args.model):
                raise DataError(f"{len(args.model)} --model but {len(args.out)} --out")
            t = time.time()
            clips = clip_ids(ds) if args.lose == "clip" else None
            results = run_split(args.model, ds, args.cameras, limit=args.limit, every=args.every,
                                clips=clips)
            drops = dropped_camera_masks(len(ds), args.cameras, args.every, len(results[0][0]),
                                         clips)
            for m, out, (markers, joints, _) in zip(args.model, args.out, results):
                write_predictions(out, markers, joints, {"model": str(m),
                                                         "model_sha256": file_sha256(m),
                                                         "dataset": str(args.dataset),
                                                         "cameras": args.cameras, "lose": args.lose,
                                                         "every": args.every,
                                                         "seconds": time.time() - t}, drops)
                print(f"{out}: {len(markers)} samples in {time.time() - t:.0f} s")
        else:
            fixtures(args.models, ds, args.out, args.count)
            print(f"{args.out}: {args.count} fixtures")
    except DataError as e:
        print(f"predict: {e}", file=sys.stderr)
        return 65
    return 0


if __name__ == "__main__":
    sys.exit(main())
