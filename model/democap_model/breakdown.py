"""Where the joint error is: by hand height, world axis, left/right swaps and distance from the centre.

    python -m democap_model.breakdown --dataset target/datasets/val \
        --predictions target/eval/int8-val [--every 16]

Reads a split's true joints and a predictions folder (`pred_joints_mm.npy`, as written by
`predict split` and scored by democap-eval) and prints four tables:
- per band of "highest hand minus neck" height (mm, the split's vertical axis y): the share
  of samples, the mean error of the four arm joints (both forearms and hands) and of the
  other joints scored by democap-eval (toes excluded);
- per world axis (x; y, up; z, the views' depth axis): the scored joints' mean |error| and
  mean signed error;
- per left/right pair of joints: the share of samples where the prediction fits the truth
  better with the two labels swapped, and the pair's error with and without those swaps;
- per band of the hips' horizontal distance from the volume centre: the scored joints'
  error and the mean number of raw cloud points per sample.
It is a diagnostic beside democap-eval's per-joint and per-action tables, not a metric of
its own.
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
HIPS = JOINT_NAMES.index("Hips")
TOES = (JOINT_NAMES.index("RightToeBase"), JOINT_NAMES.index("LeftToeBase"))
OTHER = tuple(j for j in range(len(JOINT_NAMES)) if j not in ARM and j not in TOES)
SCORED = tuple(j for j in range(len(JOINT_NAMES)) if j not in TOES)
PAIRS = tuple((JOINT_NAMES.index("Right" + n), JOINT_NAMES.index("Left" + n))
              for n in ("UpLeg", "Leg", "Foot", "Arm", "ForeArm", "Hand"))
BANDS_MM = ((-np.inf, -400.0), (-400.0, -200.0), (-200.0, 0.0), (0.0, 200.0), (200.0, np.inf))
RADII_MM = ((0.0, 500.0), (500.0, 1000.0), (1000.0, 1500.0), (1500.0, np.inf))


def _check(truth_mm: np.ndarray, pred_mm: np.ndarray):
    if truth_mm.shape != pred_mm.shape or truth_mm.ndim != 3 or truth_mm.shape[1:] != (len(JOINT_NAMES), 3):
        raise DataError(f"the truth is {truth_mm.shape} and the predictions {pred_mm.shape}: both must be "
                        "[n, 19, 3] for the same samples (is --every the one they were predicted with?)")


def _by_band(key: np.ndarray, bands, *columns: np.ndarray):
    """Rows (band, share, samples, mean of each column over the band's samples) for a per-sample
    key [n] and columns whose first axis is the sample (the mean is over every value of the
    band's rows; NaN where a band is empty)."""
    rows = []
    for lo, hi in bands:
        m = (key >= lo) & (key < hi)
        n = int(m.sum())
        means = [float(np.nanmean(c[m])) if n else float("nan") for c in columns]
        rows.append(((lo, hi), n / len(key), n, *means))
    return rows


def table(truth_mm: np.ndarray, pred_mm: np.ndarray):
    """Rows (band, share, samples, arm error mm, other joints' error mm) for joints [n, 19, 3]."""
    _check(truth_mm, pred_mm)
    err = np.linalg.norm(pred_mm - truth_mm, axis=-1)
    height = truth_mm[:, HANDS, 1].max(axis=1) - truth_mm[:, NECK, 1]
    return _by_band(height, BANDS_MM, err[:, ARM], err[:, OTHER])


def axes(truth_mm: np.ndarray, pred_mm: np.ndarray):
    """Per world axis (x, y, z) of the scored joints: (mean |error| mm, mean signed error mm)."""
    _check(truth_mm, pred_mm)
    d = (pred_mm - truth_mm)[:, SCORED]
    return [(float(np.nanmean(np.abs(d[..., a]))), float(np.nanmean(d[..., a]))) for a in range(3)]


def swaps(truth_mm: np.ndarray, pred_mm: np.ndarray):
    """Per left/right pair: (right, left, share swapped, pair error mm, pair error with swaps undone mm).

    A sample counts as swapped when the two predictions are nearer the truth with the labels
    exchanged (the sum of the two distances is smaller)."""
    _check(truth_mm, pred_mm)
    rows = []
    for r, l in PAIRS:
        straight = np.linalg.norm(pred_mm[:, r] - truth_mm[:, r], axis=-1) + \
            np.linalg.norm(pred_mm[:, l] - truth_mm[:, l], axis=-1)
        crossed = np.linalg.norm(pred_mm[:, r] - truth_mm[:, l], axis=-1) + \
            np.linalg.norm(pred_mm[:, l] - truth_mm[:, r], axis=-1)
        rows.append((JOINT_NAMES[r], JOINT_NAMES[l], float(np.mean(crossed < straight)),
                     float(np.mean(straight)) / 2, float(np.mean(np.minimum(straight, crossed))) / 2))
    return rows


def distance(truth_mm: np.ndarray, pred_mm: np.ndarray, cloud_points: np.ndarray):
    """Rows (band, share, samples, scored joints' error mm, mean raw cloud points) by the hips'
    horizontal distance from the volume centre (the world origin); cloud_points [n]."""
    _check(truth_mm, pred_mm)
    if cloud_points.shape != (len(truth_mm),):
        raise DataError(f"{cloud_points.shape[0]} cloud sizes for {len(truth_mm)} samples: not the same samples")
    radius = np.linalg.norm(truth_mm[:, HIPS][:, [0, 2]], axis=1)
    err = np.linalg.norm(pred_mm - truth_mm, axis=-1)[:, SCORED]
    return _by_band(radius, RADII_MM, err, cloud_points)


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
        per_axis = axes(truth, pred)
        pairs = swaps(truth, pred)
        offsets = np.asarray(_load(args.dataset, "cloud_offsets.npy", np.int64, 1))
        ranges = distance(truth, pred, np.diff(offsets)[::args.every])
    except DataError as e:
        print(f"breakdown: {e}", file=sys.stderr)
        return 65
    print("| highest hand - neck (mm) | samples | share | arm joints (mm) | other joints (mm) |")
    print("|---|---:|---:|---:|---:|")
    for (lo, hi), share, n, arm, other in rows:
        band = f"below {hi:.0f}" if lo == -np.inf else (f"{lo:.0f} and above" if hi == np.inf else f"{lo:.0f} to {hi:.0f}")
        print(f"| {band} | {n} | {100 * share:.0f} % | {arm:.1f} | {other:.1f} |")
    print()
    print("| world axis | mean abs error (mm) | mean signed error (mm) |")
    print("|---|---:|---:|")
    for name, (mae, bias) in zip(("x", "y (up)", "z (view depth)"), per_axis):
        print(f"| {name} | {mae:.1f} | {bias:+.1f} |")
    print()
    print("| pair | swapped | pair error (mm) | with the swaps undone (mm) |")
    print("|---|---:|---:|---:|")
    for r, l, share, err, undone in pairs:
        print(f"| {r} / {l} | {100 * share:.1f} % | {err:.1f} | {undone:.1f} |")
    print()
    print("| hips from the volume centre (mm) | samples | share | joints (mm) | raw cloud points |")
    print("|---|---:|---:|---:|---:|")
    for (lo, hi), share, n, err, points in ranges:
        band = f"{lo:.0f} and more" if hi == np.inf else f"{lo:.0f} to {hi:.0f}"
        print(f"| {band} | {n} | {100 * share:.0f} % | {err:.1f} | {points:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
