"""Export a checkpoint to fp32 ONNX and to int8 QOperator ONNX (static calibration).

    python -m democap_model.export --checkpoint model/runs/main/best.pt --out model/ \
        --calibration target/datasets/train \
        [--choose-percentile-on target/datasets/val --percentiles 99.999,99.9999]

`--choose-percentile-on` quantizes once per candidate percentile, runs each int8 model (as the
box runs it, `predict.session`) on every 8th sample of that val split, and keeps the one with
the lowest MPJPE + MPMPE (train.py's checkpoint score); the scores go to
`<name>-int8-calibration.json`. The best percentile is a property of the network: 99.9999 for
the shipped fourth stage, 99.999 for the width-32 run (model/README.md). `--scales-candidate
INT8` adds one more candidate: the activation scales of another int8 model of the same network
(`--scales-from`'s overrides), typically the shipped model when exporting its continued run;
the seventh width-32 cycle kept the sixth's scales that way (val/8 int8 score 169.6 mm against
182.4 for its best own percentile, 99.9999: percentile calibration of a network can be far
worse than the scales of its predecessor, which were themselves chosen on val).

The int8 model quantizes the convolutions and their ReLUs (folded into the convolution's uint8
output with zero point 0), per tensor (QLinearConv with uint8
activations and int8 weights): tract runs exactly that form as an integer GEMM with the
requantization fused (`../shared/docs/tract.md`). Concat, the heatmap Adds and the CoM3D head
stay float between DequantizeLinear and QuantizeLinear; no com.microsoft op is emitted.
Activation ranges: the 99.9999th percentile of 600 training frames, chosen on val for each
shipped model (model/README.md): for the first, 99.99 over MinMax on 200 and on 600 frames
(int8 - fp32 MPJPE 0.8 mm against 7.0 and 2.2); for the fourth-stage model, 99.9999 over
99.9, 99.99, 99.999 and MinMax (0.35 mm on every 8th val sample, against 4.2, 1.1, 0.6 and
0.6).

Bias correction (`--bias-correction-frames`, default 64 of the calibration frames): after
quantizing, each view's QLinearConv gets the bias that makes the simulated int8 network's mean
pre-activation per channel the float network's on those frames (`quant.bias_correction`,
layer by layer), and the model is quantized again with its activation scales kept
(`correct_int8`). The views are mostly background, where the first convolution outputs a
constant per channel whose rounding shifts every later map together: without it a 0.5 %
change of that one layer's output scale moved val/32 by up to 10 mm, and each percentile sweep
chose, in effect, that rounding (session 27); with it the shipped seventh cycle's int8 score
on val/32 went from 171.64 to 169.78 mm (fp32 169.56) at the same scales. With
`--choose-percentile-on` every candidate is scored both as quantized and corrected.

Before quantizing, every Conv gets its own copy of its weight and bias (`unshare_conv_constants`):
the body runs once per view with shared weights, and onnxruntime rounds a shared bias to int32
once, at the first view's scales, so the back view read its biases at the wrong scale (found in
session 15; every int8 model shipped before had it). `check_int8_biases` asserts the result.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pathlib
import sys

import numpy as np
import torch

from . import split_views
from .data import Dataset, DataError
from .net import Exported, MarkersToPose, NetConfig, build, fold_batchnorm
from .render import VIEW_SIZE

INPUT = "views"
OUTPUTS = ["keypoints", "confidence"]
OPSET = 17
MAX_BYTES = 10 * 1024 * 1024
# Activation ranges at this percentile of the calibration frames' values (chosen on val).
CALIBRATION_PERCENTILE = 99.9999
# Calibration frames `quant.bias_correction` averages the int8 network's error over (session 28:
# 64 frames took the shipped model's int8 - fp32 score on val/32 from 2.1 to 0.2 mm).
BIAS_CORRECTION_FRAMES = 64


def export_fp32(net: MarkersToPose, path: pathlib.Path):
    net = net.eval()
    dummy = torch.zeros(2, 1, VIEW_SIZE, VIEW_SIZE)
    torch.onnx.export(Exported(net), (dummy,), str(path), input_names=[INPUT],
                      output_names=OUTPUTS, opset_version=OPSET, dynamo=False,
                      do_constant_folding=True)
    import onnx
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    meta = model.metadata_props.add()
    meta.key, meta.value = "democap.net", json.dumps(net.cfg.to_dict())
    onnx.save(model, str(path))


class _Reader:
    def __init__(self, views: np.ndarray):
        self.views = views
        self.i = 0

    def get_next(self):
        if self.i >= len(self.views):
            return None
        v = self.views[self.i]
        self.i += 1
        return {INPUT: v}

    def rewind(self):
        self.i = 0


def unshare_conv_constants(model) -> int:
    """Give every Conv its own weight and bias initializers (changes `model` in place; returns
    how many were copied). The exported graph calls the body once per view with the same
    weights, and onnxruntime's quantizer quantizes a shared bias once, to int32 in units of
    the first caller's input scale times the weight scale; the second view's QLinearConv then
    reads it with its own, different input scale, so its bias comes out scaled by the ratio of
    the two. On the session 9 plain network the biases were up to 53 int32 steps off (its
    re-export without the fault scored within 0.2 mm of it); on the BatchNorm network, whose
    folded biases are large, 3,858 steps and 63 mm of val MPJPE (int8 153.1 -> 90.5 mm on
    every 8th val sample; its back view's heatmaps came out +0.15 too high on average)."""
    from onnx import numpy_helper
    inits = {i.name: i for i in model.graph.initializer}
    seen: set[str] = set()
    copied = 0
    for n in model.graph.node:
        if n.op_type != "Conv":
            continue
        for k in range(1, len(n.input)):
            name = n.input[k]
            if name not in inits:
                continue
            if name in seen:
                fresh = f"{name}.{n.name}"
                model.graph.initializer.append(numpy_helper.from_array(
                    numpy_helper.to_array(inits[name]), fresh))
                n.input[k] = fresh
                copied += 1
            seen.add(n.input[k])
    return copied


def scale_overrides(fp32_model, reference: pathlib.Path) -> dict:
    """onnxruntime TensorQuantOverrides that give each Conv of `fp32_model` the activation
    scales and zero points of the reference int8 model's QLinearConv in the same place (layer
    of the body and view branch): its input, its output, and the output of the ReLU fused into
    it. For a `--qat` run the reference is the calibration export it was fine-tuned with, so the
    shipped int8 graph rounds where training rounded, instead of at scales calibrated anew on
    the fine-tuned network. Layers are matched by order in the body and weight shape, as
    `quant.attach` matches them (a folded BatchNorm network names its layers differently from
    the plain one); a tensor given two different scales is refused."""
    from onnx import numpy_helper

    from .quant import FLOAT_CONV_NAME, QuantError, layer_branches, read_qparams
    try:
        ref = read_qparams(reference)
        layers = layer_branches(fp32_model.graph.node, "Conv", FLOAT_CONV_NAME, "the export")
    except QuantError as e:
        raise DataError(f"{e} (--scales-from)") from None
    f_init = {i.name: numpy_helper.to_array(i) for i in fp32_model.graph.initializer}
    if len(layers) != len(ref):
        raise DataError(f"{reference}: another network ({len(ref)} convolutions per view, the "
                        f"export has {len(layers)})")
    consumers: dict[str, list] = {}
    for n in fp32_model.graph.node:
        for t in n.input:
            consumers.setdefault(t, []).append(n)
    overrides: dict[str, list[dict]] = {}

    def put(tensor: str, scale: float, zero: float, where: str):
        val = {"scale": np.array(scale, dtype=np.float32), "zero_point": np.array(zero, dtype=np.uint8)}
        old = overrides.get(tensor)
        if old is not None and (old[0]["scale"] != val["scale"] or old[0]["zero_point"] != val["zero_point"]):
            raise DataError(f"{reference}: {where}: tensor {tensor} would have two scales "
                            f"({float(old[0]['scale'])} and {float(val['scale'])})")
        overrides[tensor] = [val]

    for (stem, branches), p in zip(layers.items(), ref):
        if sorted(branches) != list(range(len(p["x_scale"]))):
            raise DataError(f"{reference}: another network ({p['name']} has {len(p['x_scale'])} view "
                            f"branches, the export's {stem} {sorted(branches)})")
        for b, c in sorted(branches.items()):
            shape = f_init[c.input[1]].shape if c.input[1] in f_init else None
            if shape != p["weight_shape"]:
                raise DataError(f"{reference}: another network ({p['name']} has weights "
                                f"{p['weight_shape']}, the export's {c.name} {shape})")
            put(c.input[0], p["x_scale"][b], p["x_zero"][b], p["name"])
            put(c.output[0], p["y_scale"][b], p["y_zero"][b], p["name"])
            after = consumers.get(c.output[0], [])
            if len(after) == 1 and after[0].op_type == "Relu":
                put(after[0].output[0], p["y_scale"][b], p["y_zero"][b], p["name"])
    return overrides


def check_int8_biases(fp32_model, int8_model) -> float:
    """The worst difference, in int32 steps, between each QLinearConv's bias and its float
    Conv's bias in units of that node's own input scale times weight scale; over 1 means a
    bias is read at the wrong scale."""
    from onnx import numpy_helper
    f_init = {i.name: numpy_helper.to_array(i) for i in fp32_model.graph.initializer}
    q_init = {i.name: numpy_helper.to_array(i) for i in int8_model.graph.initializer}
    f_bias = {n.name: f_init[n.input[2]] for n in fp32_model.graph.node
              if n.op_type == "Conv" and len(n.input) > 2 and n.input[2] in f_init}
    worst = 0.0
    for n in int8_model.graph.node:
        if n.op_type != "QLinearConv" or len(n.input) < 9:
            continue
        conv = n.name.removesuffix("_quant")
        if conv not in f_bias:
            raise RuntimeError(f"QLinearConv {n.name}: no float Conv {conv} with a bias")
        step = float(q_init[n.input[1]]) * float(q_init[n.input[4]])
        want = np.round(f_bias[conv].astype(np.float64) / step)
        worst = max(worst, float(np.abs(q_init[n.input[8]].astype(np.float64) - want).max()))
    return worst


def quantize_int8(fp32: pathlib.Path, out: pathlib.Path, calibration_views: np.ndarray,
                  percentile: float = CALIBRATION_PERCENTILE, scales_from: pathlib.Path | None = None,
                  correct: tuple[MarkersToPose, np.ndarray] | None = None):
    """`scales_from`: take the activation scales from this int8 model (`scale_overrides`)
    rather than from the calibration; the calibration frames still run. `correct`: (the
    network `fp32` was exported from, training views [N, 2, 1, 160, 160]): after quantizing,
    give each view's QLinearConv the bias `quant.bias_correction` computes on those views at
    the int8 model's scales, and quantize again with those scales kept."""
    import onnx
    if len(calibration_views) == 0:
        raise DataError("no calibration views: the int8 model needs training frames")
    source = onnx.load(str(fp32))
    overrides = scale_overrides(source, scales_from) if scales_from is not None else None
    unshare_conv_constants(source)
    _quantize_source(source, out, calibration_views, percentile, overrides)
    if correct is not None:
        correct_int8(fp32, out, out, calibration_views, *correct)
    else:
        check_int8(source, out)


def correct_int8(fp32: pathlib.Path, int8: pathlib.Path, out: pathlib.Path, calibration_views: np.ndarray,
                 net: MarkersToPose, correction_views: np.ndarray):
    """`int8` quantized again to `out` (which may be `int8`) with its activation scales and
    each view's biases from `quant.bias_correction` on `correction_views` [N, 2, 1, 160, 160]
    (`corrected_source`). Every activation scale is fixed, so the calibration frames only run."""
    import onnx
    source = onnx.load(str(fp32))
    overrides = scale_overrides(source, int8)
    unshare_conv_constants(source)
    source = corrected_source(source, int8, net, correction_views)
    _quantize_source(source, out, calibration_views, CALIBRATION_PERCENTILE, overrides)
    check_int8(source, out)


def _quantize_source(source, out: pathlib.Path, calibration_views: np.ndarray, percentile: float,
                     overrides: dict | None):
    """`_quantize` of the graph `source` (saved beside `out` for onnxruntime, then removed)."""
    import onnx
    unshared = out.with_name(out.stem + ".unshared.onnx")
    onnx.save(source, str(unshared))
    try:
        _quantize(unshared, out, calibration_views, percentile, overrides)
    finally:
        unshared.unlink(missing_ok=True)


def check_int8(source, out: pathlib.Path):
    """The int8 model at `out`, quantized from `source`, is what tract runs as int8: no
    com.microsoft op, no float convolution, each bias at its own node's scales."""
    import onnx
    model = onnx.load(str(out))
    bad = sorted({n.op_type for n in model.graph.node if n.domain not in ("", "ai.onnx")})
    if bad:
        raise RuntimeError(f"{out}: quantizer emitted ops tract cannot load: {bad}")
    convs = [n for n in model.graph.node if n.op_type == "Conv"]
    if convs:
        raise RuntimeError(f"{out}: {len(convs)} convolution(s) left in float")
    worst = check_int8_biases(source, model)
    if worst > 1.0:
        raise RuntimeError(f"{out}: a convolution's int32 bias is {worst:.0f} steps from its float "
                           "bias at that node's own scales")


def corrected_source(source, int8: pathlib.Path, net: MarkersToPose, views: np.ndarray):
    """`source` (the fp32 graph with every Conv's constants its own, `unshare_conv_constants`;
    changed in place and returned) with each view branch's Conv bias replaced by
    `quant.bias_correction`'s for the scales of `int8`, computed on `views`."""
    from onnx import numpy_helper

    from .quant import FLOAT_CONV_NAME, QuantError, bias_correction, layer_branches, read_qparams, to_plain
    try:
        params = read_qparams(int8)
        biases = bias_correction(to_plain(net), params,
                                 torch.from_numpy(views).reshape(-1, 2, VIEW_SIZE, VIEW_SIZE))
        layers = layer_branches(source.graph.node, "Conv", FLOAT_CONV_NAME, "the export")
    except QuantError as e:
        raise DataError(f"bias correction: {e}") from None
    if len(layers) != len(biases):
        raise RuntimeError(f"bias correction: {len(biases)} layers for a graph of {len(layers)}")
    inits = {i.name: i for i in source.graph.initializer}
    for (stem, branches), bias in zip(layers.items(), biases):
        for b, conv in branches.items():
            name = conv.input[2]
            old = numpy_helper.to_array(inits[name])
            if old.shape != tuple(bias[b].shape):
                raise RuntimeError(f"bias correction: {conv.name}: bias {old.shape}, corrected {tuple(bias[b].shape)}")
            inits[name].CopyFrom(numpy_helper.from_array(bias[b].numpy().astype(np.float32), name))
    return source


def _quantize(fp32: pathlib.Path, out: pathlib.Path, calibration_views: np.ndarray, percentile: float,
              overrides: dict | None = None):
    from onnxruntime.quantization import (CalibrationMethod, QuantFormat, QuantType,
                                          quantize_static)
    quantize_static(str(fp32), str(out), _Reader(calibration_views),
                    quant_format=QuantFormat.QOperator, per_channel=False,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    op_types_to_quantize=["Conv", "Relu"], calibrate_method=CalibrationMethod.Percentile,
                    extra_options={"CalibPercentile": percentile, "TensorQuantOverrides": overrides or {}})


def parse_percentiles(text: str) -> list[float]:
    """'99.999,99.9999' -> [99.999, 99.9999]: at least one, no repeats."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError("not a comma-separated list of numbers") from None
    if len(set(values)) != len(values):
        raise ValueError("a percentile is listed twice")
    return values


def int8_val_score(int8: pathlib.Path, val: Dataset, every: int) -> dict:
    """MPJPE and MPMPE (mm) of an int8 model on every `every`th val sample, run as the box runs
    it (`predict.session`): the figures train.py chooses checkpoints by."""
    from . import predict, train
    markers, joints, _ = predict.run_split([int8], val, every=every)[0]
    truth = val.truth_mm(np.arange(0, len(val), every))
    joint_err = np.linalg.norm(joints - truth[:, -joints.shape[1]:], axis=-1)[:, train.EVAL_JOINTS]
    row = {"samples": int(len(truth)), "mpjpe_mm": float(np.nanmean(joint_err))}
    if not np.isnan(markers).all():
        row["mpmpe_mm"] = float(np.nanmean(np.linalg.norm(markers - truth[:, :markers.shape[1]], axis=-1)))
    row["score_mm"] = train.score(row)
    return row


def choose_percentile(fp32: pathlib.Path, out: pathlib.Path, calibration_views: np.ndarray,
                      percentiles: list[float], val: Dataset, every: int,
                      scales_candidates: list[pathlib.Path] = (),
                      correct: tuple[MarkersToPose, np.ndarray] | None = None) -> tuple[dict, list[dict]]:
    """Quantizes `fp32` at each percentile, and with the activation scales of each of
    `scales_candidates` (int8 models of the same network, `scale_overrides`), scores each on
    `val`, and leaves the best at `out`; with `correct` (`quantize_int8`), each of those also
    bias-corrected at its scales (`correct_int8`), scored as one more candidate. Returns the
    chosen row and one row per candidate: its percentile (None for a scales candidate), its
    `scales_from` (None for a percentile), `bias_correction` and its scores. On a tie the
    first listed wins: the percentiles, then the scales candidates, each uncorrected first."""
    if not percentiles and not scales_candidates:
        raise DataError("no candidate percentiles")
    import shutil
    import tempfile
    rows, best = [], None
    todo = [(p, None) for p in percentiles] + [(None, r) for r in scales_candidates]
    with tempfile.TemporaryDirectory() as refs:
        # The references (read and checked by `main` before anything is written) are read
        # from copies: one of them may be the int8 model at `out` (the shipped one, which the
        # first better candidate replaces).
        copies = {}
        for k, ref in enumerate(scales_candidates):
            copies[ref] = pathlib.Path(refs) / f"scales{k}.onnx"
            shutil.copyfile(ref, copies[ref])
        for k, (p, ref) in enumerate(todo):
            plain = out.with_name(f"{out.stem}.c{k}.onnx")
            variants = [(plain, None)]
            if correct is not None:
                variants.append((out.with_name(f"{out.stem}.c{k}b.onnx"), plain))
            try:
                for candidate, corrects in variants:
                    row = _candidate(fp32, candidate, calibration_views, p, ref, copies.get(ref),
                                     val, every, corrects, correct)
                    rows.append(row)
                    if best is None or row["score_mm"] < best["score_mm"]:
                        best = row
                        shutil.copyfile(candidate, out)
            finally:
                for candidate, _ in variants:
                    candidate.unlink(missing_ok=True)
    return best, rows


def _candidate(fp32, candidate, calibration_views, p, ref, ref_copy, val, every, corrects, correct) -> dict:
    """One candidate of `choose_percentile`, quantized to `candidate` (or, with `corrects`,
    the candidate at that path bias-corrected) and scored."""
    if corrects is None:
        quantize_int8(fp32, candidate, calibration_views,
                      CALIBRATION_PERCENTILE if p is None else p, ref_copy)
    else:
        correct_int8(fp32, corrects, candidate, calibration_views, *correct)
    row = {"percentile": p, "scales_from": None if ref is None else str(ref),
           "bias_correction": corrects is not None, **int8_val_score(candidate, val, every)}
    what = (f"percentile {p}" if ref is None else f"the scales of {ref}") + \
        (", bias-corrected" if corrects is not None else "")
    print(f"export: {what}: MPJPE {row['mpjpe_mm']:.2f} mm, "
          f"MPMPE {row.get('mpmpe_mm', float('nan')):.2f} mm on {row['samples']} val samples", flush=True)
    return row


def sha256(path: pathlib.Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_checkpoint(path: pathlib.Path) -> torch.nn.Module:
    """Any democap checkpoint's network (the staged one or the baseline), in eval mode."""
    return load_checkpoint_state(path)[0]


def load_checkpoint_state(path: pathlib.Path) -> tuple[torch.nn.Module, dict]:
    """`load_checkpoint`'s network and the checkpoint it came from (step, args, ...)."""
    if not path.is_file():
        raise DataError(f"{path}: no such checkpoint")
    state = torch.load(str(path), map_location="cpu", weights_only=False)
    if "config" not in state or "model" not in state:
        raise DataError(f"{path}: not a democap checkpoint (no config/model)")
    try:
        net = build(NetConfig.from_dict(state["config"]))
    except (TypeError, ValueError) as e:
        raise DataError(f"{path}: unknown network {state['config']}: {e}") from None
    net.load_state_dict(state["model"])
    return net.eval(), state


def save_derived(net: torch.nn.Module, state: dict, out: pathlib.Path, **provenance) -> None:
    """Writes `net`, made from the checkpoint `state` (by widen, renorm or quant plain), as a
    checkpoint `train --init` starts from: its config and weights, the source's step, and
    where it came from (`provenance`)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"config": net.cfg.to_dict(), "model": net.state_dict(),
                "step": state.get("step", 0), **provenance}, str(out))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", type=pathlib.Path, required=True)
    ap.add_argument("--out", type=pathlib.Path, required=True)
    ap.add_argument("--name", default="democap")
    ap.add_argument("--calibration", type=pathlib.Path, required=True,
                    help="a dataset split of training frames (never val or test)")
    ap.add_argument("--calibration-samples", type=int, default=600)
    ap.add_argument("--calibration-percentile", type=float,
                    help="activation ranges at this percentile of the calibration frames' values "
                         f"(default {CALIBRATION_PERCENTILE})")
    ap.add_argument("--choose-percentile-on", type=pathlib.Path,
                    help="a val split: quantize at each of --percentiles and keep the int8 model "
                         "with the lowest MPJPE + MPMPE on it")
    ap.add_argument("--percentiles", default="99.99,99.999,99.9995,99.9999",
                    help="comma-separated candidates for --choose-percentile-on")
    ap.add_argument("--choose-every", type=int, default=8,
                    help="score every Nth val sample when choosing the percentile")
    ap.add_argument("--scales-candidate", type=pathlib.Path, action="append", default=[],
                    help="with --choose-percentile-on: also try the activation scales of this int8 "
                         "model of the same network (e.g. the shipped one, for its continued run); "
                         "may be given more than once")
    ap.add_argument("--bias-correction-frames", type=int, default=BIAS_CORRECTION_FRAMES,
                    help="correct the int8 model's biases on this many of the calibration frames (at most all) "
                         "(quant.bias_correction; with --choose-percentile-on each candidate is "
                         "scored with and without); 0: no correction")
    ap.add_argument("--scales-from", type=pathlib.Path,
                    help="an int8 model of the same network whose activation scales the int8 export "
                         "keeps (for a --qat run: the calibration model it was fine-tuned with)")
    args = ap.parse_args(argv)
    if args.calibration_samples < 1:
        print(f"export: --calibration-samples must be at least 1, got {args.calibration_samples}",
              file=sys.stderr)
        return 64
    if args.scales_candidate and args.choose_percentile_on is None:
        print("export: --scales-candidate is a candidate for --choose-percentile-on to choose "
              "among; without a choice use --scales-from", file=sys.stderr)
        return 64
    if args.choose_percentile_on is not None and args.calibration_percentile is not None:
        print("export: --calibration-percentile fixes the percentile and --choose-percentile-on "
              "chooses it: give one", file=sys.stderr)
        return 64
    if args.calibration_percentile is None:
        args.calibration_percentile = CALIBRATION_PERCENTILE
    try:
        percentiles = parse_percentiles(args.percentiles)
    except ValueError as e:
        print(f"export: --percentiles {args.percentiles!r}: {e}", file=sys.stderr)
        return 64
    for p in [args.calibration_percentile, *percentiles]:
        if not 50.0 < p <= 100.0:
            print(f"export: a calibration percentile must be in (50, 100], got {p}", file=sys.stderr)
            return 64
    if args.bias_correction_frames < 0:
        print(f"export: --bias-correction-frames must be 0 or more, got {args.bias_correction_frames}",
              file=sys.stderr)
        return 64
    if args.choose_every < 1:
        print(f"export: --choose-every must be at least 1, got {args.choose_every}", file=sys.stderr)
        return 64
    try:
        net = load_checkpoint(args.checkpoint)
        if not isinstance(net, MarkersToPose):
            raise DataError(f"{args.checkpoint}: the {net.cfg.arch} baseline is for the ablation table, "
                            "not exported for the box")
        net = fold_batchnorm(net)   # a --norm network exports as the same Conv + ReLU chain
        ds = Dataset(args.calibration)
        if ds.split != "train":
            raise DataError(f"{args.calibration}: calibration must use the train split, not {ds.split}")
        val = None
        if args.choose_percentile_on is not None:
            if args.scales_from is not None:
                raise DataError("--scales-from fixes the activation scales: there is no percentile "
                                "for --choose-percentile-on to choose")
            val = Dataset(args.choose_percentile_on)
            if val.split != "val":
                raise DataError(f"{args.choose_percentile_on}: the percentile is chosen on the val "
                                f"split, not {val.split}")
        # Every reference model is read before anything is written, so that a missing or
        # corrupt one leaves the models at --out as they were.
        from .quant import QuantError, read_qparams
        for flag, refs in (("--scales-from", [args.scales_from] if args.scales_from else []),
                           ("--scales-candidate", args.scales_candidate)):
            for ref in refs:
                try:
                    read_qparams(ref)
                except QuantError as e:
                    raise DataError(f"{e} ({flag})") from None
        args.out.mkdir(parents=True, exist_ok=True)
        fp32 = args.out / f"{args.name}-fp32.onnx"
        int8 = args.out / f"{args.name}-int8.onnx"
        export_fp32(net, fp32)
        rng = np.random.default_rng(7)
        idx = rng.choice(len(ds), size=min(args.calibration_samples, len(ds)), replace=False)
        views = ds.render_samples(np.sort(idx))[0].numpy().reshape(-1, 2, 1, VIEW_SIZE, VIEW_SIZE)
        report = args.out / f"{args.name}-int8-calibration.json"
        # The correction's frames: spread over the calibration frames (sorted by sample, so by clip).
        n_correct = min(args.bias_correction_frames, len(views))
        correct = (net, views[np.linspace(0, len(views) - 1, n_correct).round().astype(int)]) \
            if n_correct else None
        if args.choose_percentile_on is None:
            quantize_int8(fp32, int8, views, args.calibration_percentile, args.scales_from, correct)
            report.unlink(missing_ok=True)   # a chosen percentile's scores, no longer this model's
        else:
            chosen, rows = choose_percentile(fp32, int8, views, percentiles, val, args.choose_every,
                                             args.scales_candidate, correct)
            report.write_text(json.dumps({
                "checkpoint": str(args.checkpoint), "val": str(args.choose_percentile_on),
                "every": args.choose_every, "samples": rows[0]["samples"],
                "calibration_samples": len(views), "bias_correction_frames": n_correct,
                "chosen_percentile": chosen["percentile"], "chosen_scales_from": chosen["scales_from"],
                "chosen_bias_correction": chosen["bias_correction"], "candidates": rows}, indent=1) + "\n")
            what = (f"percentile {chosen['percentile']}" if chosen["scales_from"] is None
                    else f"the scales of {chosen['scales_from']}")
            if chosen["bias_correction"]:
                what += ", bias-corrected,"
            print(f"{report}: {what} chosen")
        # The per-view branches, for the two views on two threads (split_views.py).
        branches = split_views.split(fp32) + split_views.split(int8)
        for p in (fp32, int8, *branches):
            size = p.stat().st_size
            if size > MAX_BYTES:
                raise RuntimeError(f"{p}: {size} bytes, over the 10 MB budget")
            print(f"{p}: {size} bytes, sha256 {sha256(p)}")
    except DataError as e:
        print(f"export: {e}", file=sys.stderr)
        return 65
    return 0


if __name__ == "__main__":
    sys.exit(main())
