"""Where the joint error is: arm joints by how high the highest hand is, against the rest.

    python -m democap_model.breakdown --dataset target/datasets/val \
        --predictions target/eval/int8-val [--every 16]

Reads a split's true joints and a predictions folder (`pred_joints_mm.npy`, as written by
`predict split` and scored by democap-eval) and prints one table: per band of "highest hand
minus neck" height (mm, the split's vertical axis y), the share of samples, the mean error of
the four arm joints (both forearms and hands) and of the other joints scored by democap-eval
(toes excluded). It is a diagnostic beside democap-eval's per-joint and per-action tables,
not a metric of its own.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

from .data import JOINT_NAMES, DataError, _load

ARM = tuple(JOINT_NAMES.index(n) for n in ("RightForeArm", "RightHand", "LeftForeArm", "LeftHand"))
HANDS = (JOINT_NAMES.index("RightHand"), JOINT_NAMES.index("LeftHand"))
NECK = JOINT_NAMES.index("Neck")
TOES = (JOINT_NAMES.index("RightToeBase"), JOINT_NAMES.index("LeftToeBase"))
OTHER = tuple(j for j in range(len(JOINT_NAMES)) if j not in ARM and j not in TOES)
BANDS_MM = ((-np.inf, -400.0), (-400.0, -200.0), (-200.0, 0.0), (0.0, 200.0), (200.0, np.inf))


def table(truth_mm: np.ndarray, pred_mm: np.ndarray):
    """Rows (band, share, samples, arm error mm, other joints' error mm) for joints [n, 19, 3]."""
    if truth_mm.shape != pred_mm.shape or truth_mm.ndim != 3 or truth_mm.shape[1:] != (len(JOINT_NAMES), 3):
        raise DataError(f"the truth is {truth_mm.shape} and the predictions {pred_mm.shape}: both must be "
                        "[n, 19, 3] for the same samples (is --every the one they were predicted with?)")
    err = np.linalg.norm(pred_mm - truth_mm, axis=-1)
    height = truth_mm[:, HANDS, 1].max(axis=1) - truth_mm[:, NECK, 1]
    rows = []
    for lo, hi in BANDS_MM:
        m = (height >= lo) & (height < hi)
        n = int(m.sum())
        arm = float(np.nanmean(err[m][:, ARM])) if n else float("nan")
        other = float(np.nanmean(err[m][:, OTHER])) if n else float("nan")
        rows.append(((lo, hi), n / len(err), n, arm, other))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=pathlib.Path, required=True)
    ap.add_argument("--predictions", type=pathlib.Path, required=True)
    ap.add_argument("--every", type=int, default=1, help="the predictions are of every Nth sample")
    args = ap.parse_args(argv)
    if args.every < 1:
        print(f"breakdown: --every must be at least 1, got {args.every}", file=sys.stderr)
        return 64
    try:
        truth = np.asarray(_load(args.dataset, "joints_mm.npy", np.float32, 3))[::args.every]
        pred = np.asarray(_load(args.predictions, "pred_joints_mm.npy", np.float32, 3))
        rows = table(truth, pred)
    except DataError as e:
        print(f"breakdown: {e}", file=sys.stderr)
        return 65
    print("| highest hand - neck (mm) | samples | share | arm joints (mm) | other joints (mm) |")
    print("|---|---:|---:|---:|---:|")
    for (lo, hi), share, n, arm, other in rows:
        band = f"below {hi:.0f}" if lo == -np.inf else (f"{lo:.0f} and above" if hi == np.inf else f"{lo:.0f} to {hi:.0f}")
        print(f"| {band} | {n} | {100 * share:.0f} % | {arm:.1f} | {other:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
