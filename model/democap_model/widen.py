"""Widen a trained staged network to more channels without changing what it computes.

The wider network (F and every stage's inner layers at `--width`; the stem's first layer, the
53 + 19 heatmap outputs and the decoding unchanged) is initialised so that its outputs equal the
trained one's: each old channel keeps its weights at its place in the wider layout, the new
channels get the default initialisation, and the weights that read a new channel into an old one
are zero. Training then starts from the trained network's accuracy instead of from scratch, and
the new channels take part as soon as the gradient moves those zero weights (nothing downstream
reads them at first, but their own activations are not zero). The body has no normalization
layers, so the convolutions are all there is to map.

    python -m democap_model.widen --checkpoint runs/stage5/best.pt --width 32 --out runs/w32/init.pt
    python -m democap_model.train ... --width 32 --init runs/w32/init.pt

Where an old layer's channels sit in the wider one (by the body's structure, `_kinds`): a layer
whose input is F or a stage's inner width reads channels 0..w of the wider input; a stage's
entry layer reads the concatenation [F, heatmaps...], whose heatmap channels move up by the
added width. The stem's second layer and every inner layer are widened; the stem's first layer
(16 channels) and each stage's last (53 or 19 heatmaps) are not.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys

import torch
from torch import nn

from .net import MarkersToPose, build


def _kinds(body: nn.Module) -> list[tuple[str, str]]:
    """(input, output) layout of each convolution of the body, in module order: "same" (not
    widened), "wide" (the width's channels) or "cat" (a stage's entry: [F, heatmaps...])."""
    kinds = [("same", "same"), ("same", "wide"), ("wide", "wide"), ("wide", "wide")]  # the stem
    if sum(isinstance(m, nn.Conv2d) for m in body.stem) != len(kinds):
        raise ValueError("the stem is not the one this tool knows")
    for stage in list(body.marker_stages) + list(body.joint_stages):
        convs = [m for m in stage if isinstance(m, nn.Conv2d)]
        entry = convs[0].kernel_size == (1, 1)      # the inner layers are dilated 3 x 3
        inner = convs[1:-1] if entry else convs[:-1]
        kinds += ([("cat", "wide")] if entry else []) + [("wide", "wide")] * len(inner) + [("wide", "same")]
    return kinds


def widen(old: nn.Module, width: int, seed: int = 0) -> MarkersToPose:
    """A staged network of `width` channels computing what `old` computes."""
    cfg_old = old.cfg
    if cfg_old.arch != "staged":
        raise ValueError(f"only the staged network can be widened (this one is {cfg_old.arch!r})")
    if cfg_old.norm:
        raise ValueError("a BatchNorm network cannot be widened (only the plain Conv + ReLU chain)")
    w0 = cfg_old.width
    if width <= w0:
        raise ValueError(f"--width {width} must be more than the trained network's {w0}")
    torch.manual_seed(seed)
    new = build(dataclasses.replace(cfg_old, width=width))
    pairs = list(zip((m for m in old.modules() if isinstance(m, nn.Conv2d)),
                     (m for m in new.modules() if isinstance(m, nn.Conv2d)), strict=True))
    kinds = _kinds(old.body)
    if len(kinds) != len(pairs):
        raise ValueError(f"{len(pairs)} convolutions, but the layout names {len(kinds)}")
    grow = width - w0
    with torch.no_grad():
        for (o, n), (kin, kout) in zip(pairs, kinds):
            src = list(range(o.in_channels)) if kin == "same" else \
                list(range(w0)) + [c + grow for c in range(w0, o.in_channels)]
            expect_in = o.in_channels + (grow if kin != "same" else 0)
            expect_out = o.out_channels + (grow if kout == "wide" else 0)
            if (n.out_channels, n.in_channels) != (expect_out, expect_in) or o.kernel_size != n.kernel_size:
                raise ValueError(f"layer {o} does not map onto {n}")
            rows = n.weight[: o.out_channels]
            rows.zero_()
            rows[:, src] = o.weight
            n.bias[: o.out_channels] = o.bias
    return new


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", type=pathlib.Path, required=True, help="a trained staged network")
    ap.add_argument("--width", type=int, required=True)
    ap.add_argument("--out", type=pathlib.Path, required=True, help="the widened checkpoint, for train --init")
    ap.add_argument("--seed", type=int, default=0, help="the new channels' initialisation")
    args = ap.parse_args(argv)
    if not args.checkpoint.is_file():
        print(f"widen: {args.checkpoint}: no such checkpoint", file=sys.stderr)
        return 66
    from .data import DataError
    from .export import load_checkpoint_state, save_derived
    try:
        old, state = load_checkpoint_state(args.checkpoint)
    except DataError as e:
        print(f"widen: {e}", file=sys.stderr)
        return 65
    try:
        new = widen(old, args.width, args.seed)
    except ValueError as e:
        print(f"widen: {args.checkpoint}: {e}", file=sys.stderr)
        return 64
    save_derived(new, state, args.out, widened_from=str(args.checkpoint))
    print(f"widen: {args.checkpoint} (width {old.cfg.width}) -> {args.out} (width {args.width})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
