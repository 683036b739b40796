"""The dataset files (docs/dataset.md) as training batches, with the augmentation done on the fly.

A batch is built from raw clouds exactly as the box sees them: optional augmentation on the
raw cloud and its truth (rotation before T_N, a dropped camera, gaps, ghosts), then T_N from
the detected points only, then the two rendered views (render.py, bit-exact with the
firmware).
"""

from __future__ import annotations

import json
import math
import pathlib
from dataclasses import dataclass

import numpy as np

MARKERS = 53
JOINTS = 19
CAMERAS = 4

# The firmware's body model (firmware/core/src/body.rs), in its order; tests_py checks the copy.
MARKER_LABELS = (
    "ARIEL", "C7", "CLAV", "LANK", "LBHD", "LBSH", "LBWT", "LELB", "LFHD", "LFRM", "LFSH", "LFWT",
    "LHEL", "LIEL", "LIHAND", "LIWR", "LKNE", "LKNI", "LMT1", "LMT5", "LOHAND", "LOWR", "LSHN",
    "LTHI", "LTOE", "LUPA", "RANK", "RBHD", "RBSH", "RBWT", "RELB", "RFHD", "RFRM", "RFSH", "RFWT",
    "RHEL", "RIEL", "RIHAND", "RIWR", "RKNE", "RKNI", "RMT1", "RMT5", "ROHAND", "ROWR", "RSHN",
    "RTHI", "RTOE", "RUPA", "STRN", "T10", "LMWT", "RMWT",
)
JOINT_NAMES = (
    "Hips", "Spine1", "Spine2", "Neck", "Head", "RightArm", "RightForeArm", "RightHand",
    "LeftArm", "LeftForeArm", "LeftHand", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
)


def _mirror_label(name: str) -> str:
    for a, b in (("Right", "Left"), ("Left", "Right")):
        if name.startswith(a):
            return b + name[len(a):]
    if name in MARKER_LABELS and name[0] in "LR":
        return ("R" if name[0] == "L" else "L") + name[1:]
    return name


def mirror_permutation() -> np.ndarray:
    """Row i of a mirrored body's truth is row perm[i] of the original (left and right swapped;
    the midline markers ARIEL, C7, CLAV, STRN, T10 and the spine joints stay)."""
    names = MARKER_LABELS + JOINT_NAMES
    index = {n: i for i, n in enumerate(names)}
    return np.array([index[_mirror_label(n)] for n in names], dtype=np.int64)


class DataError(Exception):
    """Missing, empty or inconsistent dataset files; the message names the file."""


@dataclass
class Augment:
    rotate_y_deg: float = 180.0
    rotate_xz_deg: float = 10.0
    drop_camera_p: float = 0.3
    gap_p: float = 0.02
    ghosts_mean: float = 0.5
    ghost_margin_mm: float = 200.0
    # Probability of a left-right mirror image (x reflected about the centroid, the truth's
    # left and right labels swapped): more distinct poses from the same motions.
    mirror_p: float = 0.0

    @staticmethod
    def off():
        return Augment(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _load(dir_: pathlib.Path, name: str, dtype, ndim: int):
    path = dir_ / name
    if not path.is_file():
        raise DataError(f"{path}: missing (generate the split with democap-dataset)")
    try:
        a = np.load(path, mmap_mode="r")
    except (ValueError, OSError) as e:
        raise DataError(f"{path}: not a readable .npy file ({e})") from e
    if a.dtype != np.dtype(dtype) or a.ndim != ndim:
        raise DataError(f"{path}: expected {np.dtype(dtype)} with {ndim} dims, got {a.dtype} {a.shape}")
    return a


class Dataset:
    def __init__(self, dir_: pathlib.Path | str):
        d = pathlib.Path(dir_)
        index_path = d / "index.json"
        if not index_path.is_file():
            raise DataError(f"{index_path}: missing (is {d} a split folder written by democap-dataset?)")
        try:
            self.index = json.loads(index_path.read_text())
        except json.JSONDecodeError as e:
            raise DataError(f"{index_path}: not JSON ({e})") from e
        self.dir = d
        self.split = self.index.get("split")
        self.offsets = np.asarray(_load(d, "cloud_offsets.npy", np.int64, 1))
        self.points = np.asarray(_load(d, "cloud_points_mm.npy", np.float32, 2))
        self.masks = np.asarray(_load(d, "cloud_camera_mask.npy", np.uint8, 1))
        self.markers = _load(d, "markers_mm.npy", np.float32, 3)
        self.joints = _load(d, "joints_mm.npy", np.float32, 3)
        n = len(self.offsets) - 1
        if n <= 0:
            raise DataError(f"{d}: the split holds no samples")
        if self.points.shape[1:] != (3,) or len(self.masks) != len(self.points):
            raise DataError(f"{d}: cloud_points_mm.npy {self.points.shape} and "
                            f"cloud_camera_mask.npy {self.masks.shape} disagree")
        if self.offsets[0] != 0 or self.offsets[-1] != len(self.points) or np.any(np.diff(self.offsets) < 0):
            raise DataError(f"{d}/cloud_offsets.npy: offsets do not cover cloud_points_mm.npy "
                            f"({self.offsets[0]}..{self.offsets[-1]} for {len(self.points)} points)")
        if self.markers.shape != (n, MARKERS, 3):
            raise DataError(f"{d}/markers_mm.npy: expected ({n}, {MARKERS}, 3), got {self.markers.shape}")
        if self.joints.shape != (n, JOINTS, 3):
            raise DataError(f"{d}/joints_mm.npy: expected ({n}, {JOINTS}, 3), got {self.joints.shape}")
        if self.index.get("samples") not in (None, n):
            raise DataError(f"{index_path}: says {self.index.get('samples')} samples, the files hold {n}")
        empty = int(np.sum(np.diff(self.offsets) == 0))
        self.empty_clouds = empty
        self.n = n

    def __len__(self):
        return self.n

    def truth_mm(self, idx):
        """[B, 72, 3]: markers then joints (NaN where the source has no truth)."""
        return np.concatenate([self.markers[idx], self.joints[idx]], axis=1).astype(np.float32)

    def clouds(self, idx, rng: np.random.Generator | None, aug: Augment | None,
               drop_cameras: list[tuple[int, ...]] | None = None):
        """Raw (possibly augmented) clouds and truth for samples idx.

        Returns points [B, N, 3], valid [B, N], truth [B, 72, 3] (all float32 / bool numpy).
        drop_cameras: per sample, the cameras whose own observations are removed (the 3- and
        2-camera evaluations); a point seen by another camera too is kept.
        """
        clouds = []
        truths = self.truth_mm(idx)
        for b, i in enumerate(idx):
            lo, hi = self.offsets[i], self.offsets[i + 1]
            p = self.points[lo:hi].copy()
            m = self.masks[lo:hi]
            drop = ()
            if drop_cameras is not None:
                drop = drop_cameras[b]
            elif aug is not None and rng is not None and rng.random() < aug.drop_camera_p:
                drop = (int(rng.integers(CAMERAS)),)
            if drop:
                bits = np.uint8(sum(1 << c for c in drop))
                keep = (m & ~bits) != 0
                if keep.any():
                    p = p[keep]
            if aug is not None and rng is not None and len(p) > 0:
                if aug.gap_p > 0:
                    keep = rng.random(len(p)) >= aug.gap_p
                    if keep.any():
                        p = p[keep]
                ghosts = rng.poisson(aug.ghosts_mean) if aug.ghosts_mean > 0 else 0
                if ghosts:
                    lo3 = p.min(axis=0) - aug.ghost_margin_mm
                    hi3 = p.max(axis=0) + aug.ghost_margin_mm
                    p = np.concatenate([p, rng.uniform(lo3, hi3, size=(ghosts, 3)).astype(np.float32)])
                if aug.mirror_p > 0 and rng.random() < aug.mirror_p:
                    cx = p[:, 0].mean()
                    p[:, 0] = 2.0 * cx - p[:, 0]
                    t = truths[b][_MIRROR]
                    t[:, 0] = 2.0 * cx - t[:, 0]
                    truths[b] = t
                if aug.rotate_y_deg > 0 or aug.rotate_xz_deg > 0:
                    r = _rotation(rng, aug)
                    c = p.mean(axis=0)
                    p = ((p - c) @ r.T + c).astype(np.float32)
                    truths[b] = ((truths[b] - c) @ r.T + c).astype(np.float32)
            clouds.append(p)
        n = max(1, max(len(c) for c in clouds))
        points = np.zeros((len(idx), n, 3), dtype=np.float32)
        valid = np.zeros((len(idx), n), dtype=bool)
        for b, c in enumerate(clouds):
            points[b, :len(c)] = c
            valid[b, :len(c)] = True
        return points, valid, truths

    def render_samples(self, idx, rng=None, aug=None, drop_cameras=None, device=None):
        """(views [B, 2, 160, 160], truth normalized [B, 72, 3], scale [B, 3], offset [B, 3], truth mm).

        The clouds are drawn and augmented on the CPU; T_N and the rendering run on `device`
        (default the CPU, where they equal the firmware bit for bit; on a GPU the training's
        batches are rendered there, where the CPU would hold the GPU back).
        """
        # torch only here: the file checks and the packing (pack.py) start without it.
        import torch

        from . import render

        points, valid, truth = self.clouds(idx, rng, aug, drop_cameras)
        if not valid.any(axis=1).all():
            bad = [int(idx[b]) for b in np.flatnonzero(~valid.any(axis=1))]
            raise DataError(f"{self.dir}: samples {bad[:5]} have an empty raw cloud")
        pts = torch.from_numpy(points).to(device)
        val = torch.from_numpy(valid).to(device)
        scale, offset = render.normalization(pts, val)
        views = render.render_views(render.normalize(pts, scale, offset), val)
        t = torch.from_numpy(truth).to(device)
        return views, render.normalize(t, scale, offset), scale, offset, t


_MIRROR = mirror_permutation()


def _rotation(rng, aug: Augment):
    ax = math.radians(rng.uniform(-aug.rotate_xz_deg, aug.rotate_xz_deg))
    ay = math.radians(rng.uniform(-aug.rotate_y_deg, aug.rotate_y_deg))
    az = math.radians(rng.uniform(-aug.rotate_xz_deg, aug.rotate_xz_deg))
    cx, sx = math.cos(ax), math.sin(ax)
    cy, sy = math.cos(ay), math.sin(ay)
    cz, sz = math.cos(az), math.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return (ry @ rx @ rz).astype(np.float32)


def val_indices(n: int, k: int) -> np.ndarray:
    """The fixed validation subset train.py scores: k of n samples, sorted (seeded, not random)."""
    return np.sort(np.random.default_rng(12345).choice(n, size=min(k, n), replace=False))


def camera_drops(n: int, cameras: int, seed: int = 0, clips=None):
    """Deterministic camera removals for the k-camera evaluations: sample i loses cameras
    (s, s+1, ...) mod 4 with s drawn per sample from a fixed seed (adjacent cameras for 2).
    With `clips` (each sample's clip id) s is drawn per clip, in the order the clips first
    appear, and every sample of a clip loses the same cameras: a camera lost for a whole
    take, as the box meets it, where tracking carries over from one frame set to the next."""
    if cameras == CAMERAS:
        return None
    if not 1 <= cameras < CAMERAS:
        raise DataError(f"--cameras must be 1..{CAMERAS}, got {cameras}")
    rng = np.random.default_rng(seed)
    if clips is None:
        starts = rng.integers(CAMERAS, size=n)
    else:
        clips = np.asarray(clips)
        if clips.shape != (n,):
            raise DataError(f"clip ids: {clips.shape[0] if clips.ndim else 0} for {n} samples")
        _, first, inverse = np.unique(clips, return_index=True, return_inverse=True)
        per_clip = np.empty(len(first), dtype=np.int64)
        per_clip[np.argsort(first)] = rng.integers(CAMERAS, size=len(first))
        starts = per_clip[inverse.reshape(-1)]
    k = CAMERAS - cameras
    return [tuple(int((s + j) % CAMERAS) for j in range(k)) for s in starts]
