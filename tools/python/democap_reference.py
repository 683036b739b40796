"""NumPy reference of democap's normalization (T_N), dual-view rendering and CoM3D decoding.

This is the Python twin of `firmware/core` (normalize.rs, render.rs, decode.rs), written
for the training code: it builds the same input tensor and decodes the same output as the
firmware, which `test_golden.py` proves on the golden vectors in `tests/golden`.

Everything is float32 and done in the same operation order as the Rust code, so the
normalization and the rendered views match bit for bit; decoding matches to ~1e-6 (exp
implementations differ in the last bit).
"""

from __future__ import annotations

import numpy as np

F = np.float32
VIEW_SIZE = 160
SUPERSAMPLE = 5
FINE_SIZE = VIEW_SIZE * SUPERSAMPLE
DISC_RADIUS_FINE_PX = F(10.0)
HEATMAP_SIZE = 40


def normalization(points_mm: np.ndarray, scaling: str = "per_axis",
                  margin: float = 0.1, min_extent_mm: float = 100.0):
    """T_N of a cloud: (scale, offset), normalized = points * scale + offset."""
    p = np.asarray(points_mm, dtype=F).reshape(-1, 3)
    if p.shape[0] == 0:
        raise ValueError("cannot normalize an empty cloud")
    if not np.all(np.isfinite(p)):
        raise ValueError("cloud has a non-finite point")
    lo = p.min(axis=0)
    hi = p.max(axis=0)
    centre = (lo + hi) * F(0.5)
    extent = np.maximum(hi - lo, F(min_extent_mm))
    span = F(1.0) - F(2.0) * F(margin)
    if scaling == "per_axis":
        scale = span / extent
    elif scaling == "uniform":
        scale = np.full(3, span / extent.max(), dtype=F)
    else:
        raise ValueError(f"unknown scaling {scaling!r}")
    offset = F(0.5) - centre * scale
    return scale.astype(F), offset.astype(F)


def normalize(points_mm: np.ndarray, scale: np.ndarray, offset: np.ndarray) -> np.ndarray:
    return np.asarray(points_mm, dtype=F) * scale + offset


def project(normalized: np.ndarray, view: int):
    """Fine-image (u, v) and value of normalized points in view 0 (front) or 1 (back)."""
    n = np.asarray(normalized, dtype=F).reshape(-1, 3)
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    if view == 1:
        x, z = F(1.0) - x, F(1.0) - z
    fine = F(FINE_SIZE)
    return x * fine, (F(1.0) - y) * fine, np.clip(z, F(0.0), F(1.0))


def render_views(normalized: np.ndarray) -> np.ndarray:
    """[2, 160, 160] float32: discs of radius 10 at 800x800, nearest wins, 5x5 area mean."""
    n = np.asarray(normalized, dtype=F).reshape(-1, 3)
    n = n[np.all(np.isfinite(n), axis=1)][:256]
    out = np.zeros((2, VIEW_SIZE, VIEW_SIZE), dtype=F)
    r = DISC_RADIUS_FINE_PX
    for view in (0, 1):
        fine = np.zeros((FINE_SIZE, FINE_SIZE), dtype=F)
        us, vs, values = project(n, view)
        for u, v, value in zip(us, vs, values):
            c0 = max(int(np.floor(u - r)) - 1, 0)
            c1 = min(int(np.ceil(u + r)) + 1, FINE_SIZE - 1)
            r0 = max(int(np.floor(v - r)) - 1, 0)
            r1 = min(int(np.ceil(v + r)) + 1, FINE_SIZE - 1)
            if c0 > c1 or r0 > r1:
                continue
            cols = np.arange(c0, c1 + 1, dtype=F)
            rows = np.arange(r0, r1 + 1, dtype=F)
            dx = (cols + F(0.5)) - u
            dy = (rows + F(0.5)) - v
            covered = (dx[None, :] * dx[None, :] + dy[:, None] * dy[:, None]) <= r * r
            block = fine[r0:r1 + 1, c0:c1 + 1]
            np.copyto(block, np.maximum(block, value), where=covered)
        # Sum the 25 fine pixels in row-major order, one at a time, as the firmware does.
        blocks = fine.reshape(VIEW_SIZE, SUPERSAMPLE, VIEW_SIZE, SUPERSAMPLE)
        acc = np.zeros((VIEW_SIZE, VIEW_SIZE), dtype=F)
        for dr in range(SUPERSAMPLE):
            for dc in range(SUPERSAMPLE):
                acc = acc + blocks[:, dr, :, dc]
        out[view] = acc / F(SUPERSAMPLE * SUPERSAMPLE)
    return out


def decode_com3d(heatmaps: np.ndarray, scale: np.ndarray, offset: np.ndarray):
    """Raw heatmaps [2, K, 40, 40] -> (normalized [K, 3], confidence [K], mm [K, 3])."""
    h = np.asarray(heatmaps, dtype=F)
    if h.ndim != 4 or h.shape[0] != 2 or h.shape[2:] != (HEATMAP_SIZE, HEATMAP_SIZE):
        raise ValueError(f"heatmaps must be [2, K, 40, 40], got {h.shape}")
    if not np.all(np.isfinite(h)):
        raise ValueError("heatmaps hold a non-finite value")
    k = h.shape[1]
    flat = h.reshape(2, k, -1)
    z = flat.mean(axis=2, dtype=np.float64).astype(F)
    e = np.exp(flat - flat.max(axis=2, keepdims=True))
    total = e.sum(axis=2, dtype=np.float64)
    idx = np.arange(HEATMAP_SIZE, dtype=np.float64) + 0.5
    e4 = e.reshape(2, k, HEATMAP_SIZE, HEATMAP_SIZE).astype(np.float64)
    ex = (e4.sum(axis=2) * idx).sum(axis=2) / total / HEATMAP_SIZE
    ey = (e4.sum(axis=3) * idx).sum(axis=2) / total / HEATMAP_SIZE
    x = ex
    y = 1.0 - ey
    conf = 1.0 / total
    fused = np.stack([
        (x[0] + 1.0 - x[1]) * 0.5,
        (y[0] + y[1]) * 0.5,
        (z[0] + 1.0 - z[1]) * 0.5,
    ], axis=1).astype(F)
    confidence = np.minimum(conf[0], conf[1]).astype(F)
    mm = (fused - offset) / scale
    return fused, confidence, mm.astype(F)
