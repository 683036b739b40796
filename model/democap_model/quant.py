"""The int8 graph's rounding, simulated in PyTorch, for quantization-aware fine-tuning (`train
--qat`) and for the export's bias correction (`bias_correction`, `export.py`).

Why: the BatchNorm network (`--norm`, folded at export; runs/bn-stage2) is 2.7 mm better than
the shipped plain network in fp32 on val/8 (84.8 against 87.5 mm) but loses 5.6 mm in int8
(90.5), where the plain network loses under 1 mm. Its pre-activations sit around zero, where
ReLU turns each layer's input rounding into a bias that grows layer by layer, and the
heatmaps' mean is the depth read-out (zMean). Fine-tuning with the rounding in the forward pass
lets the network learn around it.

What is simulated is what onnxruntime's QOperator quantizer emits and tract runs (export.py):
per QLinearConv, the uint8 input at its scale and zero point, int8 per-tensor symmetric weights
(scale max|w| / 127, recomputed from the current weights, as the quantizer computes it), the
bias rounded to int32 in steps of each view's input scale times the weight scale, and the
uint8 output at its scale and zero point, after the ReLU where the ReLU is fused. The
activation scales and zero points are read from an int8 model quantized from the
starting network (the calibration's ranges), one set per view branch (the exported graph calls
the body once per view and calibrates each call). Rounding passes gradients straight through
inside the range and none where it clips. Not simulated: onnxruntime's own u8 x s8 pair
saturation on x86 CPUs without VNNI (its AVX2/AVX-512 kernel sums two products in int16; on
the shipped models a few pixels of the first layer; tract computes those exactly).

    python -m democap_model.quant plain --checkpoint runs/bn-stage2/best.pt --out runs/qat/init.pt
    python -m democap_model.export --checkpoint runs/qat/init.pt --out runs/qat/calibration \
        --calibration ../target/datasets/train
    python -m democap_model.train ... --init runs/qat/init.pt \
        --qat runs/qat/calibration/democap-int8.onnx
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import re
import sys

import torch
from torch import nn

from .net import MarkersToPose, build, fold_batchnorm


class QuantError(ValueError):
    pass


def fake_quant(x: torch.Tensor, scale, zero, qmin: float, qmax: float) -> torch.Tensor:
    """`x` rounded to the grid (q - zero) * scale, q in [qmin, qmax]; the gradient passes
    straight through inside the range and is zero where it clips."""
    lo, hi = (qmin - zero) * scale, (qmax - zero) * scale
    inside = torch.maximum(torch.minimum(x, hi), lo)
    q = torch.clamp(torch.round(x / scale) + zero, qmin, qmax)
    return inside + ((q - zero) * scale - inside).detach()


class QConv2d(nn.Conv2d):
    """A Conv2d (the same parameters and state_dict) computing what its QLinearConv computes.
    The batch interleaves the views (front, back, front, back, ...), as MarkersToPose.forward
    lays them out; each view takes its own branch's scales."""

    def setup(self, params: dict, relu: bool):
        # Plain tensors, not buffers: the state_dict stays the plain network's.
        def t(k):
            return torch.tensor(params[k], dtype=torch.float32).view(1, -1, 1, 1, 1)
        self.q = {k: t(k) for k in ("x_scale", "x_zero", "y_scale", "y_zero")}
        self.branches = len(params["x_scale"])
        self.relu = relu
        # Per view branch [views, C]: the int8 graph's own bias of each view's QLinearConv
        # (`bias_correction`); None: the module's shared bias.
        self.view_bias: torch.Tensor | None = None
        # A list to append the pre-activations (before the ReLU and the output rounding) to.
        self.capture: list | None = None

    def _per_view(self, t: torch.Tensor, scale: torch.Tensor, zero: torch.Tensor):
        v = self.branches
        if t.shape[0] % v:
            raise QuantError(f"a batch of {t.shape[0]} views is not whole groups of {v}")
        s = t.reshape(t.shape[0] // v, v, *t.shape[1:])
        return fake_quant(s, scale.to(t.device), zero.to(t.device), 0.0, 255.0).reshape(t.shape)

    def forward(self, x):
        xq = self._per_view(x, self.q["x_scale"], self.q["x_zero"])
        w_scale = self.weight.detach().abs().amax().clamp(min=1e-12) / 127.0
        wq = fake_quant(self.weight, w_scale, 0.0, -127.0, 127.0)
        y = self._conv_forward(xq, wq, None)
        # The int32 bias, in steps of each view's input scale times the weight scale (coarse
        # where a layer's input is dead and its calibrated scale falls back to 1).
        steps = self.q["x_scale"].to(x.device).view(-1, 1) * w_scale
        bias = self.bias.unsqueeze(0) if self.view_bias is None else self.view_bias.to(x.device)
        bq = bias + (torch.round(bias / steps) * steps - bias).detach()
        v = self.branches
        y = (y.reshape(y.shape[0] // v, v, *y.shape[1:]) + bq.view(1, v, -1, 1, 1)).reshape(y.shape)
        if self.capture is not None:
            self.capture.append(y)
        if self.relu:
            y = torch.relu(y)
        return self._per_view(y, self.q["y_scale"], self.q["y_zero"])


_CONV_NAME = re.compile(r"^(?P<stem>.*?)(?P<branch>_\d+)?/Conv_quant$")
# The same layers in the fp32 graph, before quantizing.
FLOAT_CONV_NAME = re.compile(r"^(?P<stem>.*?)(?P<branch>_\d+)?/Conv$")


def layer_branches(nodes, op_type: str, pattern: re.Pattern, where) -> dict[str, dict[int, object]]:
    """The `op_type` nodes of an exported graph by layer of the body (in order of first
    appearance) and view branch: the exporter names a module's second call with a "_1"
    suffix, which `pattern` (`_CONV_NAME`, `FLOAT_CONV_NAME`) splits off."""
    layers: dict[str, dict[int, object]] = {}
    for n in nodes:
        if n.op_type != op_type:
            continue
        hit = pattern.match(n.name)
        if hit is None:
            raise QuantError(f"{where}: {op_type} {n.name!r} is not named after a Conv of the body")
        branch = int(hit["branch"][1:]) if hit["branch"] else 0
        layers.setdefault(hit["stem"], {})[branch] = n
    return layers


def read_qparams(int8_path: pathlib.Path) -> list[dict]:
    """Per convolution of one view's body, in graph order: its weight shape and its
    QLinearConvs' input and output scales and zero points, one entry per view branch (front
    first). The names come from the network that was exported (a folded BatchNorm network
    counts its Sequentials differently from the plain one), so `attach` matches convolutions to
    modules by order and weight shape."""
    import onnx
    from onnx import numpy_helper
    if not int8_path.is_file():
        raise QuantError(f"{int8_path}: no such int8 model")
    try:
        m = onnx.load(str(int8_path))
    except Exception as e:    # onnx raises its own DecodeError and friends
        raise QuantError(f"{int8_path}: not an ONNX model ({e})") from None
    init = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    out = []
    for stem, branches in layer_branches(m.graph.node, "QLinearConv", _CONV_NAME, int8_path).items():
        got = sorted(branches)
        if got != list(range(len(got))):
            raise QuantError(f"{int8_path}: {stem}: view branches {got}")
        params = {"name": stem, "weight_shape": None, **{k: [] for k in ("x_scale", "x_zero", "y_scale", "y_zero")}}
        for b in got:
            n = branches[b]
            try:
                vals = {k: float(init[n.input[i]]) for k, i in
                        (("x_scale", 1), ("x_zero", 2), ("y_scale", 6), ("y_zero", 7))}
                shape = tuple(init[n.input[3]].shape)
            except KeyError as e:
                raise QuantError(f"{int8_path}: {n.name}: {e} is not a constant") from None
            if params["weight_shape"] is not None and params["weight_shape"] != shape:
                raise QuantError(f"{int8_path}: {n.name}: weights {shape}, its other call's "
                                 f"{params['weight_shape']}")
            params["weight_shape"] = shape
            for k, v in vals.items():
                params[k].append(v)
        out.append(params)
    return out


def conv_relus(net: nn.Module) -> dict[str, bool]:
    """Per Conv2d module path, in registration order (the body's forward order): whether a ReLU
    follows it (the QLinearConv with the ReLU fused)."""
    found = {}
    for name, module in net.named_modules():
        if not isinstance(module, nn.Sequential):
            continue
        kids = list(module)
        for i, c in enumerate(kids):
            if isinstance(c, nn.Conv2d):
                rest = [k for k in kids[i + 1:] if not isinstance(k, (nn.Identity, nn.BatchNorm2d))]
                found[f"{name}.{i}"] = bool(rest) and isinstance(rest[0], nn.ReLU)
    return found


def attach(net: MarkersToPose, params: list[dict]) -> MarkersToPose:
    """`net` (a plain staged network, changed in place) with every Conv2d computing its int8
    counterpart; its state_dict is unchanged."""
    if not isinstance(net, MarkersToPose):
        raise QuantError("only the staged network is exported to int8")
    if net.cfg.norm:
        raise QuantError("simulate the folded network (quant plain), not the BatchNorm one")
    relus = conv_relus(net)
    if len(relus) != len(params):
        raise QuantError(f"the int8 model is another network: {len(params)} convolutions per "
                         f"view, the network has {len(relus)}")
    for (path, relu), p in zip(relus.items(), params):
        conv = net.get_submodule(path)
        if tuple(conv.weight.shape) != p["weight_shape"]:
            raise QuantError(f"the int8 model is another network: {p['name']} has weights "
                             f"{p['weight_shape']}, {path} {tuple(conv.weight.shape)}")
        if len(p["x_scale"]) != net.cfg.views:
            raise QuantError(f"{p['name']}: {len(p['x_scale'])} view branches for a "
                             f"{net.cfg.views}-view network")
        conv.__class__ = QConv2d
        conv.setup(p, relu)
    return net


def bias_correction(plain: MarkersToPose, params: list[dict], views: torch.Tensor,
                    batch: int = 16) -> list[torch.Tensor]:
    """Empirical bias correction (Nagel et al., "Data-Free Quantization Through Weight
    Equalization and Bias Correction", ICCV 2019, Sect. 4.2, with data): per convolution of
    the body in forward order, each view branch's bias for the int8 graph, such that the
    simulated int8 network (`attach`, with `params`' scales) has, on `views` [N, 2, 160, 160],
    the float network's mean pre-activation per output channel. Each layer is corrected with
    every earlier one already corrected, so a layer also absorbs the mean error of its
    input's rounding. Why: the views are mostly background (0), where the first convolution
    outputs ReLU(bias) per channel, and how that constant falls on the uint8 grid shifts
    every later map together; a 0.5 % change of that one layer's output scale moved the
    int8 network's val score by up to 10 mm (model/README.md, session 27). Returns one
    [views, C] tensor per layer; `plain` is left as it was."""
    import copy
    if len(views) == 0:
        raise QuantError("bias correction needs calibration views")
    sim = attach(copy.deepcopy(plain).eval(), params)
    paths = list(conv_relus(plain))
    floats = [plain.get_submodule(p) for p in paths]
    quants = [sim.get_submodule(p) for p in paths]
    v = plain.cfg.views

    def channel_sums(out: torch.Tensor) -> torch.Tensor:
        """[views, C]: a layer's pre-activations summed over frames and pixels, per view
        branch and channel."""
        return out.double().reshape(-1, v, *out.shape[1:]).sum(dim=(0, 3, 4))

    for q in quants:
        q.view_bias = q.bias.detach().unsqueeze(0).expand(v, -1).clone()
    ref_sums = [torch.zeros_like(q.view_bias, dtype=torch.float64) for q in quants]
    with torch.no_grad():
        # The float network's pre-activations do not depend on the correction: one pass
        # over the views sums every layer's.
        def summer(k: int):
            def hook(_m, _i, out):
                ref_sums[k] += channel_sums(out)  # returns None: the output stays as it was
            return hook
        hooks = [f.register_forward_hook(summer(k)) for k, f in enumerate(floats)]
        try:
            for k in range(0, len(views), batch):
                plain(views[k:k + batch])
        finally:
            for h in hooks:
                h.remove()
        # The int8 network's, per layer in forward order, with every earlier layer corrected.
        grabbed: list = []
        for layer, q in enumerate(quants):
            q.capture = grabbed
            got_sum = torch.zeros_like(ref_sums[layer])
            try:
                for k in range(0, len(views), batch):
                    grabbed.clear()
                    sim(views[k:k + batch])
                    (got,) = grabbed
                    got_sum += channel_sums(got)
            finally:
                q.capture = None
            pixels = len(views) * got.shape[2] * got.shape[3]
            q.view_bias = q.view_bias - ((got_sum - ref_sums[layer]) / pixels).float()
    return [q.view_bias.clone() for q in quants]


def to_plain(net: MarkersToPose) -> MarkersToPose:
    """A plain (norm=False) network computing what `net` computes in eval mode: a BatchNorm
    network folded, a plain one copied."""
    net = fold_batchnorm(net)
    plain = build(dataclasses.replace(net.cfg, norm=False)).eval()
    pairs = zip((m for m in net.modules() if isinstance(m, nn.Conv2d)),
                (m for m in plain.modules() if isinstance(m, nn.Conv2d)), strict=True)
    with torch.no_grad():
        for a, b in pairs:
            b.weight.copy_(a.weight)
            b.bias.copy_(a.bias)
    return plain


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("plain", help="a checkpoint's network with its BatchNorm folded, for train --init --qat")
    p.add_argument("--checkpoint", type=pathlib.Path, required=True)
    p.add_argument("--out", type=pathlib.Path, required=True)
    args = ap.parse_args(argv)
    from .data import DataError
    from .export import load_checkpoint_state, save_derived
    try:
        net, state = load_checkpoint_state(args.checkpoint)
        if not isinstance(net, MarkersToPose):
            raise DataError(f"{args.checkpoint}: the {net.cfg.arch} baseline is not exported")
        plain = to_plain(net)
    except DataError as e:
        print(f"quant: {e}", file=sys.stderr)
        return 65
    save_derived(plain, state, args.out, folded_from=str(args.checkpoint))
    print(f"quant: {args.checkpoint} -> {args.out} (the plain network, BatchNorm folded)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
