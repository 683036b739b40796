"""Average the weights of several trained checkpoints of one network (weight averaging).

The width-32 cycles each start from the previous cycle's `best.pt` and end at a low learning
rate, so their end points lie in one basin; the mean of their weights is often a better
network than any one of them (stochastic weight averaging over cycles, Izmailov et al. 2018).
A BatchNorm network's running statistics are either the mean of the checkpoints' own
(`--statistics average`, the default) or taken again for the averaged weights over
`--bn-samples` augmented training samples (`--statistics retake`: each BatchNorm's cumulative
mean of the batches' statistics, in training mode, as training computes them). On val/8 the
mean of the sixteenth and seventeenth cycles scored 156.42 with their statistics averaged and
156.59 with them retaken (fp32 MPJPE + MPMPE, mm; model/README.md). With `--val` each input
checkpoint and the average are scored on train.py's fixed val subset, as train.py scores
`best.pt`, or on every `--val-every`th val sample; nothing is chosen here: the caller
compares those scores.

    python -m democap_model.average --val ../target/datasets/val --val-every 8 \
        --out runs/avg-16-17/best.pt runs/bn32-stage16/best.pt runs/bn32-stage17/best.pt

The written checkpoint is one `export.py --checkpoint` and `train.py --init` take.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np
import torch
from torch import nn

from .data import Augment, DataError, Dataset, val_indices
from .export import load_checkpoint_state, save_derived
from .net import NetConfig, build
from .train import score, validate


def average_states(states: list[dict]) -> tuple[NetConfig, dict]:
    """The mean of the checkpoints' tensors (weights and BatchNorm statistics); every checkpoint
    must hold the same network. Integer buffers (BatchNorm's batch counters) are not averaged:
    the first one's is kept."""
    if len(states) < 2:
        raise ValueError(f"averaging takes at least two checkpoints, got {len(states)}")
    cfg = NetConfig.from_dict(states[0]["config"])
    for i, s in enumerate(states[1:], start=1):
        other = NetConfig.from_dict(s["config"])
        if other != cfg:
            raise ValueError(f"checkpoint {i} holds another network ({other.to_dict()}, "
                             f"checkpoint 0: {cfg.to_dict()})")
        if s["model"].keys() != states[0]["model"].keys():
            raise ValueError(f"checkpoint {i} has other tensors than checkpoint 0")
    mean = {}
    for key, first in states[0]["model"].items():
        tensors = [s["model"][key] for s in states]
        for i, t in enumerate(tensors):
            if t.shape != first.shape:
                raise ValueError(f"{key}: checkpoint {i} has shape {tuple(t.shape)}, "
                                 f"checkpoint 0 {tuple(first.shape)}")
        if first.is_floating_point():
            mean[key] = (torch.stack([t.double() for t in tensors]).mean(0)).to(first.dtype)
        else:
            mean[key] = first.clone()
    return cfg, mean


@torch.no_grad()
def recompute_batchnorm(net: nn.Module, train: Dataset, samples: int, batch: int,
                        seed: int, aug: Augment) -> int:
    """Each BatchNorm's running mean and variance taken again, over `samples` augmented
    training samples in batches of `batch` (training mode: each batch is normalized by its own
    statistics, as in training). Returns the number of BatchNorm layers; 0 leaves `net` as it
    was. `net` is left in eval mode."""
    norms = [m for m in net.modules() if isinstance(m, nn.BatchNorm2d)]
    if not norms:
        return 0
    if samples < batch:
        raise ValueError(f"{samples} samples are fewer than one batch of {batch}")
    momenta = [b.momentum for b in norms]
    for b in norms:
        b.reset_running_stats()
        b.momentum = None            # cumulative mean over the batches
    rng = np.random.default_rng(seed)
    net.train()
    for _ in range(samples // batch):
        idx = rng.integers(len(train), size=batch)
        views, _, _, _, _ = train.render_samples(idx, rng, aug)
        net(views)
    for b, m in zip(norms, momenta, strict=True):
        b.momentum = m
    net.eval()
    return len(norms)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoints", type=pathlib.Path, nargs="+")
    ap.add_argument("--train", type=pathlib.Path, default=None,
                    help="the train split, for --statistics retake")
    ap.add_argument("--out", type=pathlib.Path, required=True)
    ap.add_argument("--val", type=pathlib.Path, default=None,
                    help="score the inputs and the average on train.py's fixed val subset")
    ap.add_argument("--val-samples", type=int, default=512)
    ap.add_argument("--val-every", type=int, default=0,
                    help="score every Nth val sample instead (8: the val/8 the export chooses on)")
    ap.add_argument("--statistics", choices=("average", "retake"), default="average",
                    help="BatchNorm statistics: the checkpoints' own averaged, or taken again")
    ap.add_argument("--bn-samples", type=int, default=4096, help="with --statistics retake")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--mirror-p", type=float, default=0.5,
                    help="the augmentation of the runs averaged (the shipped recipe's mirror)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    try:
        loaded = [load_checkpoint_state(p) for p in args.checkpoints]
        train = Dataset(args.train) if args.train is not None else None
        val = Dataset(args.val) if args.val is not None else None
    except DataError as e:
        print(f"average: {e}", file=sys.stderr)
        return 65
    if args.statistics == "retake" and train is None:
        print("average: --statistics retake takes the statistics on --train", file=sys.stderr)
        return 64
    if train is not None and train.split != "train":
        print(f"average: {args.train} is the {train.split!r} split, not train", file=sys.stderr)
        return 65
    if val is not None and val.split != "val":
        print(f"average: {args.val} is the {val.split!r} split; score on val (never test)",
              file=sys.stderr)
        return 65
    try:
        cfg, mean = average_states([s for _, s in loaded])
    except ValueError as e:
        print(f"average: {e}", file=sys.stderr)
        return 65
    net = build(cfg)
    net.load_state_dict(mean)
    layers = 0
    if args.statistics == "retake":
        try:
            layers = recompute_batchnorm(net, train, args.bn_samples, args.batch, args.seed,
                                         Augment(mirror_p=args.mirror_p))
        except ValueError as e:
            print(f"average: {e}", file=sys.stderr)
            return 64
    net.eval()
    report = {"averaged": [str(p) for p in args.checkpoints], "statistics": args.statistics,
              "batchnorm_layers_retaken": layers, "bn_samples": args.bn_samples if layers else 0,
              "seed": args.seed}
    if val is not None:
        idx = (np.arange(0, len(val), args.val_every) if args.val_every > 0
               else val_indices(len(val), args.val_samples))
        scores = {}
        for p, (n, _) in zip(args.checkpoints, loaded, strict=True):
            v = validate(n, val, idx, 64, torch.device("cpu"))
            scores[str(p)] = v | {"score": score(v)}
        v = validate(net, val, idx, 64, torch.device("cpu"))
        scores["average"] = v | {"score": score(v)}
        report["val_every" if args.val_every > 0 else "val_subset"] = scores
    save_derived(net, loaded[-1][1], args.out, averaged_from=report["averaged"],
                 statistics=args.statistics, bn_samples=report["bn_samples"], bn_seed=args.seed)
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
