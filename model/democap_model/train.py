"""Train the markers-to-pose network on a dataset split; resumable, seeded, CPU or CUDA.

    python -m democap_model.train --train target/datasets/train --val target/datasets/val \
        --out model/runs/main --steps 20000

Writes to --out: `latest.pt` (weights, optimizer, step, RNG state: an interrupted run goes on
from there when started again with the same --out), `best.pt` (the lowest val MPJPE+MPMPE so
far, on a fixed val subset), `train.log` (one JSON line per log interval and per validation)
and `run.json` (arguments, hardware, wall time). A progress bar with ETA goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time

import numpy as np
import torch

from .data import Augment, DataError, Dataset, val_indices
from .losses import js_loss, wing_loss
from .net import JOINTS, MARKERS, NetConfig, build, count_macs


# The joints MPJPE counts (democap-eval's EVAL_JOINTS): all but the toes (14 RightToeBase, 18 LeftToeBase).
EVAL_JOINTS = [j for j in range(JOINTS) if j not in (14, 18)]


def keypoint_slice(cfg: NetConfig):
    """Which of the 72 truth rows the network predicts."""
    return slice(0, MARKERS + JOINTS) if cfg.markers else slice(MARKERS, MARKERS + JOINTS)


def errors_mm(pred_norm, truth_mm, scale, offset):
    """Per-keypoint Euclidean error in mm [B, K] (NaN where the truth is missing)."""
    pred_mm = (pred_norm - offset.unsqueeze(1)) / scale.unsqueeze(1)
    return torch.linalg.norm(pred_mm - truth_mm, dim=-1)


@torch.no_grad()
def validate(net, ds: Dataset, idx: np.ndarray, batch: int, device):
    net.eval()
    cfg = net.cfg
    ks = keypoint_slice(cfg)
    errs = []
    for s in range(0, len(idx), batch):
        views, _, scale, offset, truth_mm = ds.render_samples(idx[s:s + batch], device=device)
        out = net(views)
        e = errors_mm(out["keypoints"], truth_mm[:, ks], scale, offset)
        errs.append(e.cpu().numpy())
    net.train()
    e = np.concatenate(errs)
    joints = e[:, -JOINTS:][:, EVAL_JOINTS]
    result = {"mpjpe_mm": float(np.nanmean(joints))}
    result["pck50_joints"] = float(np.nanmean(joints < 50.0))
    if cfg.markers:
        result["mpmpe_mm"] = float(np.nanmean(e[:, :MARKERS]))
    return result


def score(v):
    return v["mpjpe_mm"] + v.get("mpmpe_mm", v["mpjpe_mm"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--train", type=pathlib.Path, required=True)
    ap.add_argument("--val", type=pathlib.Path, required=True)
    ap.add_argument("--out", type=pathlib.Path, required=True)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--js-weight", type=float, default=10.0)
    ap.add_argument("--wing-weight", type=float, default=2.0)
    ap.add_argument("--width", type=int, default=32)
    ap.add_argument("--stages", type=int, default=2)
    ap.add_argument("--pose-only", action="store_true", help="ablation: no marker super-stage")
    ap.add_argument("--views", type=int, default=2, choices=(1, 2))
    ap.add_argument("--no-augment", action="store_true")
    ap.add_argument("--mirror-p", type=float, default=0.0,
                    help="probability of a left-right mirrored sample (augmentation; 0: off)")
    ap.add_argument("--arch", default="staged", choices=("staged", "oml"),
                    help="staged: the DeMoCap network; oml: the direct-regression baseline (wing loss only)")
    ap.add_argument("--norm", action="store_true",
                    help="BatchNorm between each Conv and its ReLU while training (folded into the convolutions at export)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: all cores)")
    ap.add_argument("--device", default="auto", help="auto, cpu or cuda")
    ap.add_argument("--val-every", type=int, default=1000)
    ap.add_argument("--val-samples", type=int, default=1024)
    ap.add_argument("--checkpoint-every", type=int, default=250)
    ap.add_argument("--init", type=pathlib.Path, default=None,
                    help="start from this checkpoint's weights (same network), with a new optimizer "
                         "and schedule: a longer run that builds on a finished one")
    ap.add_argument("--qat", type=pathlib.Path, default=None,
                    help="quantization-aware fine-tuning: an int8 model exported from the starting "
                         "network, whose activation scales the simulated rounding uses (quant.py)")
    ap.add_argument("--max-minutes", type=float, default=0.0,
                    help="stop (with a checkpoint) after this much wall time in this process")
    args = ap.parse_args(argv)

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available()
                          else ("cpu" if args.device == "auto" else args.device))
    try:
        train = Dataset(args.train)
        val = Dataset(args.val)
    except DataError as e:
        print(f"train: {e}", file=sys.stderr)
        return 65
    if train.split != "train":
        print(f"train: {args.train} is the {train.split!r} split, not train", file=sys.stderr)
        return 65
    if val.split not in ("val", "sfu"):
        print(f"train: {args.val} is the {val.split!r} split; choose on val (never test)", file=sys.stderr)
        return 65

    if args.arch == "oml" and args.pose_only:
        print("train: the direct-regression baseline has no pose-only form", file=sys.stderr)
        return 64
    if args.arch == "oml" and args.norm:
        print("train: --norm is for the staged network", file=sys.stderr)
        return 64
    if args.qat is not None and (args.norm or args.arch != "staged"):
        print("train: --qat fine-tunes the plain staged network (quant plain folds a --norm one)",
              file=sys.stderr)
        return 64
    cfg = NetConfig(width=args.width, stages=args.stages, markers=not args.pose_only, views=args.views,
                    arch=args.arch, norm=args.norm)
    torch.manual_seed(args.seed)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True   # fixed input shapes: pick the fastest kernels once
    net = build(cfg).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=args.steps,
                                                pct_start=0.05, div_factor=10, final_div_factor=50)
    rng = np.random.default_rng(args.seed)
    if not 0.0 <= args.mirror_p <= 1.0:
        print(f"train: --mirror-p must be in [0, 1], got {args.mirror_p}", file=sys.stderr)
        return 64
    aug = Augment.off() if args.no_augment else Augment(mirror_p=args.mirror_p)
    ks = keypoint_slice(cfg)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    latest = out / "latest.pt"
    step = 0
    best = float("inf")
    wall_before = 0.0
    if latest.is_file():
        state = torch.load(str(latest), map_location=device, weights_only=False)
        if NetConfig.from_dict(state["config"]) != cfg or state["args"]["steps"] != args.steps:
            print(f"train: {latest} was written with another network or schedule "
                  f"({state['config']}, {state['args']['steps']} steps); use another --out", file=sys.stderr)
            return 65
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"].cpu())  # loaded onto `device` with the rest
        step, best, wall_before = state["step"], state["best"], state.get("wall_s", 0.0)
        print(f"train: resuming {latest} at step {step}", file=sys.stderr)
    elif args.init is not None:
        if not args.init.is_file():
            print(f"train: --init {args.init}: no such checkpoint", file=sys.stderr)
            return 66
        state = torch.load(str(args.init), map_location=device, weights_only=False)
        if "config" not in state or NetConfig.from_dict(state["config"]) != cfg:
            print(f"train: --init {args.init} holds another network ({state.get('config')}, "
                  f"this run: {cfg.to_dict()})", file=sys.stderr)
            return 65
        net.load_state_dict(state["model"])
        print(f"train: starting from the weights of {args.init} (its step {state['step']})",
              file=sys.stderr)
    if args.qat is not None:
        from .quant import QuantError, attach, read_qparams
        try:
            attach(net, read_qparams(args.qat))
        except QuantError as e:
            print(f"train: --qat {e}", file=sys.stderr)
            return 65
    params, macs = count_macs(cfg)
    val_idx = val_indices(len(val), args.val_samples)
    log = open(out / "train.log", "a")
    started = time.time()

    def save(path, **extra):
        tmp = path.with_suffix(".tmp")
        torch.save({"config": cfg.to_dict(), "args": vars(args) | {"train": str(args.train),
                    "val": str(args.val), "out": str(args.out)}, "model": net.state_dict(),
                    "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                    "rng": rng.bit_generator.state, "torch_rng": torch.get_rng_state(), "step": step,
                    "best": best, "wall_s": wall_before + time.time() - started, **extra}, str(tmp))
        os.replace(tmp, path)

    def run_info():
        return {"config": cfg.to_dict(), "parameters": params, "macs_per_view": macs,
                "steps": args.steps, "batch": args.batch, "step": step,
                "wall_s": wall_before + time.time() - started, "device": str(device),
                "cpu": platform.processor() or platform.machine(), "threads": torch.get_num_threads(),
                "torch": torch.__version__, "train": str(args.train), "train_samples": len(train),
                "augment": not args.no_augment, "seed": args.seed, "best_val_score": best}

    from tqdm import tqdm
    bar = tqdm(total=args.steps, initial=step, unit="step", dynamic_ncols=False, ncols=100,
               mininterval=5.0, file=sys.stderr)
    net.train()
    acc = {"loss": 0.0, "wing": 0.0, "js": 0.0, "n": 0}
    while step < args.steps:
        idx = rng.integers(len(train), size=args.batch)
        views, truth, _, _, _ = train.render_samples(idx, rng, aug, device=device)
        truth = truth[:, ks]
        present = torch.isfinite(truth).all(-1)
        outp = net(views)
        lw = wing_loss(outp["keypoints"], torch.nan_to_num(truth), present)
        lj = (js_loss(outp["logp"], truth, present) if outp["logp"] is not None
              else torch.zeros((), device=device))
        loss = args.wing_weight * lw + args.js_weight * lj
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
        opt.step()
        sched.step()
        step += 1
        bar.update(1)
        acc["loss"] += float(loss.detach())
        acc["wing"] += float(lw.detach())
        acc["js"] += float(lj.detach())
        acc["n"] += 1
        if step % 50 == 0:
            n = acc.pop("n")
            rec = {"step": step, "lr": sched.get_last_lr()[0], **{k: v / n for k, v in acc.items()},
                   "wall_s": round(wall_before + time.time() - started, 1)}
            log.write(json.dumps(rec) + "\n")
            log.flush()
            bar.set_postfix(loss=f"{rec['loss']:.3f}")
            acc = {"loss": 0.0, "wing": 0.0, "js": 0.0, "n": 0}
        if step % args.val_every == 0 or step == args.steps:
            v = validate(net, val, val_idx, 64, device)
            improved = score(v) < best
            if improved:
                best = score(v)
                save(out / "best.pt", val=v)
            log.write(json.dumps({"step": step, "val": v, "best": improved}) + "\n")
            log.flush()
            tqdm.write(f"step {step}: val {v}{' (best)' if improved else ''}", file=sys.stderr)
        if step % args.checkpoint_every == 0 or step == args.steps:
            save(latest)
            (out / "run.json").write_text(json.dumps(run_info(), indent=1) + "\n")
        if args.max_minutes > 0 and time.time() - started > args.max_minutes * 60:
            save(latest)
            (out / "run.json").write_text(json.dumps(run_info(), indent=1) + "\n")
            print(f"train: stopping at step {step} after {args.max_minutes} min; run again to resume",
                  file=sys.stderr)
            break
        del loss
    bar.close()
    log.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
