"""Give a trained plain network BatchNorm layers without changing what it computes.

A `--norm` network (net.py: BatchNorm between every Conv and its ReLU while training, folded
into the convolutions at export) trains from scratch in its own way; this tool lets a BatchNorm
run start from a finished plain run instead. The convolutions keep their weights; each new
BatchNorm gets the statistics of its input (the plain network's convolution outputs, per
channel, over `--samples` training views) as its running mean and variance, and the affine
terms that undo them: weight sqrt(var + eps), bias mean. In eval mode each BatchNorm is then the
identity (the checkpoint's outputs are the plain network's within float rounding); in training
mode a batch's own statistics stand in for those, which is close when a batch looks like the
training set.

    python -m democap_model.renorm --checkpoint runs/stage5/best.pt \
        --train ../target/datasets/train --out runs/bn24/init.pt
    python -m democap_model.train ... --width 24 --norm --init runs/bn24/init.pt
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys

import numpy as np
import torch
from torch import nn

from .data import DataError, Dataset
from .net import MarkersToPose, build


@torch.no_grad()
def add_batchnorm(old: nn.Module, views: torch.Tensor) -> MarkersToPose:
    """`old` (a plain staged network) with a BatchNorm between each Conv and its ReLU, set
    from `views` [N, 2, 160, 160] so that the eval-mode network computes what `old` does."""
    cfg = old.cfg
    if cfg.arch != "staged":
        raise ValueError(f"only the staged network takes BatchNorm (this one is {cfg.arch!r})")
    if cfg.norm:
        raise ValueError("the network already has BatchNorm")
    if len(views) == 0:
        raise ValueError("no views to take the statistics from")
    new = build(dataclasses.replace(cfg, norm=True)).eval()
    pairs = list(zip((m for m in old.modules() if isinstance(m, nn.Conv2d)),
                     (m for m in new.modules() if isinstance(m, nn.Conv2d)), strict=True))
    for o, n in pairs:
        n.weight.copy_(o.weight)
        n.bias.copy_(o.bias)
    norms = [m for m in new.modules() if isinstance(m, nn.BatchNorm2d)]
    sums = {id(b): [0.0, 0.0, 0] for b in norms}

    def hook(module, inputs, _out):
        x = inputs[0].double()
        acc = sums[id(module)]
        acc[0] = acc[0] + x.sum(dim=(0, 2, 3))
        acc[1] = acc[1] + (x * x).sum(dim=(0, 2, 3))
        acc[2] += x.shape[0] * x.shape[2] * x.shape[3]

    for b in norms:       # the identity while the statistics are taken
        b.running_mean.zero_()
        b.running_var.fill_(1.0 - b.eps)
        b.weight.fill_(1.0)
        b.bias.zero_()
    hooks = [b.register_forward_hook(hook) for b in norms]
    for s in range(0, len(views), 16):
        new(views[s:s + 16])
    for h in hooks:
        h.remove()
    for b in norms:
        total, squares, count = sums[id(b)]
        mean = total / count
        var = (squares / count - mean * mean).clamp(min=0.0)
        b.running_mean.copy_(mean.float())
        b.running_var.copy_(var.float())
        b.weight.copy_(torch.sqrt(var + b.eps).float())
        b.bias.copy_(mean.float())
    return new


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", type=pathlib.Path, required=True, help="a trained plain staged network")
    ap.add_argument("--train", type=pathlib.Path, required=True, help="the train split (the statistics' views)")
    ap.add_argument("--out", type=pathlib.Path, required=True, help="the BatchNorm checkpoint, for train --init")
    ap.add_argument("--samples", type=int, default=512, help="training samples the statistics are taken over")
    ap.add_argument("--seed", type=int, default=0, help="which training samples")
    args = ap.parse_args(argv)
    from .export import load_checkpoint_state, save_derived
    try:
        if args.samples < 1:
            raise ValueError(f"--samples must be at least 1, got {args.samples}")
        old, state = load_checkpoint_state(args.checkpoint)
        ds = Dataset(args.train)
        if ds.split != "train":
            raise DataError(f"{args.train}: the statistics come from the train split, not {ds.split}")
        idx = np.sort(np.random.default_rng(args.seed).choice(len(ds), size=min(args.samples, len(ds)),
                                                              replace=False))
        views = torch.cat([ds.render_samples(idx[s:s + 64])[0] for s in range(0, len(idx), 64)])
        new = add_batchnorm(old, views)
    except DataError as e:
        print(f"renorm: {e}", file=sys.stderr)
        return 65
    except ValueError as e:
        print(f"renorm: {args.checkpoint}: {e}", file=sys.stderr)
        return 64
    save_derived(new, state, args.out, renormed_from=str(args.checkpoint),
                 statistics_samples=len(idx))
    print(f"renorm: {args.checkpoint} -> {args.out} (BatchNorm from {len(idx)} training samples)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
