"""T_N and the dual-view renderer in PyTorch, batched, matching the firmware bit for bit.

The firmware (`firmware/core/src/normalize.rs`, `render.rs`) and its NumPy twin
(`tools/python/democap_reference.py`) define the input: the raw cloud is normalized into
[0.1, 0.9] per axis, then drawn from the front and from the back as discs of radius 10 px on
an 800x800 grid (pixel centres at +0.5, covered when dx^2 + dy^2 <= r^2, nearest i.e. the
largest value wins, background 0) and averaged over 5x5 blocks to 160x160, the 25 fine
pixels summed in row-major order. Everything here is float32 with the same operation order,
so `tests/test_render.py` can demand the golden views exactly (tolerance 1e-6).
"""

from __future__ import annotations

import torch

VIEW_SIZE = 160
SUPERSAMPLE = 5
FINE_SIZE = VIEW_SIZE * SUPERSAMPLE
DISC_RADIUS_FINE_PX = 10.0
HEATMAP_SIZE = 40
CLOUD_CAPACITY = 256
MARGIN = 0.1
MIN_EXTENT_MM = 100.0

# Fine-pixel window around a disc centre: columns floor(u) - 10 .. floor(u) + 10 hold every
# pixel centre within 10 px of u (c + 0.5 in [u - 10, u + 10]).
_WINDOW = 21
_WINDOW_START = -10


def normalization(points_mm: torch.Tensor, valid: torch.Tensor):
    """Per-axis T_N of padded clouds: points [B, N, 3] float32, valid [B, N] bool.

    Returns (scale [B, 3], offset [B, 3]) with normalized = points * scale + offset.
    """
    if points_mm.dtype != torch.float32:
        raise ValueError(f"points must be float32, got {points_mm.dtype}")
    counts = valid.sum(dim=1)
    if bool((counts == 0).any()):
        raise ValueError("cannot normalize an empty cloud")
    big = torch.tensor(float("inf"), dtype=torch.float32, device=points_mm.device)
    mask = valid.unsqueeze(-1)
    lo = torch.where(mask, points_mm, big).amin(dim=1)
    hi = torch.where(mask, points_mm, -big).amax(dim=1)
    centre = (lo + hi) * torch.tensor(0.5, dtype=torch.float32)
    extent = torch.clamp(hi - lo, min=MIN_EXTENT_MM)
    one = torch.tensor(1.0, dtype=torch.float32)
    span = one - torch.tensor(2.0, dtype=torch.float32) * torch.tensor(MARGIN, dtype=torch.float32)
    scale = span / extent
    offset = torch.tensor(0.5, dtype=torch.float32) - centre * scale
    return scale, offset


def normalize(points_mm: torch.Tensor, scale: torch.Tensor, offset: torch.Tensor):
    """points [B, N, 3] -> normalized, with per-sample scale/offset [B, 3]."""
    return points_mm * scale.unsqueeze(1) + offset.unsqueeze(1)


def render_views(normalized: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Normalized padded clouds [B, N, 3] (valid [B, N]) -> views [B, 2, 160, 160] float32.

    Only the first 256 valid points of a cloud are drawn, as in the firmware.
    """
    b, n, _ = normalized.shape
    device = normalized.device
    f32 = torch.float32
    # The firmware's cloud holds 256 points: the first 256 valid ones.
    order = torch.cumsum(valid.to(torch.int64), dim=1)
    valid = valid & (order <= CLOUD_CAPACITY)
    x, y, z = normalized[..., 0], normalized[..., 1], normalized[..., 2]
    one = torch.tensor(1.0, dtype=f32, device=device)
    fine = torch.tensor(float(FINE_SIZE), dtype=f32, device=device)
    r = torch.tensor(DISC_RADIUS_FINE_PX, dtype=f32, device=device)
    out = []
    offs = torch.arange(_WINDOW, device=device) + _WINDOW_START
    for view in (0, 1):
        if view == 1:
            vx, vz = one - x, one - z
        else:
            vx, vz = x, z
        u = vx * fine
        v = (one - y) * fine
        value = torch.clamp(vz, 0.0, 1.0)
        finite = valid & torch.isfinite(u) & torch.isfinite(v) & torch.isfinite(value)
        u = torch.where(finite, u, torch.zeros_like(u))
        v = torch.where(finite, v, torch.zeros_like(v))
        cols = torch.floor(u).to(torch.int64).unsqueeze(-1) + offs  # [B, N, W]
        rows = torch.floor(v).to(torch.int64).unsqueeze(-1) + offs
        dx = (cols.to(f32) + 0.5) - u.unsqueeze(-1)
        dy = (rows.to(f32) + 0.5) - v.unsqueeze(-1)
        covered = (dx.unsqueeze(-2) * dx.unsqueeze(-2) + dy.unsqueeze(-1) * dy.unsqueeze(-1)) <= r * r
        inside = ((cols >= 0) & (cols < FINE_SIZE)).unsqueeze(-2) & (
            (rows >= 0) & (rows < FINE_SIZE)).unsqueeze(-1)
        keep = covered & inside & finite.unsqueeze(-1).unsqueeze(-1)  # [B, N, W(rows), W(cols)]
        # Subpixel-major layout: fine (row, col) = (5 R + dr, 5 C + dc) lives at
        # ((dr * 5 + dc) * 160 + R) * 160 + C, so the 5x5 block sum reads 25 contiguous planes.
        rr = rows.clamp(0, FINE_SIZE - 1)
        cc = cols.clamp(0, FINE_SIZE - 1)
        row_part = ((rr % SUPERSAMPLE) * SUPERSAMPLE * VIEW_SIZE + rr // SUPERSAMPLE) * VIEW_SIZE
        col_part = (cc % SUPERSAMPLE) * VIEW_SIZE * VIEW_SIZE + cc // SUPERSAMPLE
        flat_index = row_part.unsqueeze(-1) + col_part.unsqueeze(-2)
        values = torch.where(keep, value.unsqueeze(-1).unsqueeze(-1), torch.zeros((), dtype=f32, device=device))
        image = torch.zeros(b, FINE_SIZE * FINE_SIZE, dtype=f32, device=device)
        image.scatter_reduce_(1, flat_index.reshape(b, -1), values.reshape(b, -1), reduce="amax")
        planes = image.reshape(b, SUPERSAMPLE * SUPERSAMPLE, VIEW_SIZE, VIEW_SIZE)
        # Row-major order of the 25 fine pixels, one addition at a time, as the firmware does.
        acc = planes[:, 0].clone()
        for k in range(1, SUPERSAMPLE * SUPERSAMPLE):
            acc = acc + planes[:, k]
        out.append(acc / float(SUPERSAMPLE * SUPERSAMPLE))
    return torch.stack(out, dim=1)


def project_keypoints(normalized: torch.Tensor):
    """Normalized keypoints [..., 3] -> per-view heatmap pixel positions (col, row) in [0, 40).

    Returns [..., 2 views, 2] in heatmap pixels, matching the decode convention
    x = sum p (col + 0.5) / 40, y = 1 - sum p (row + 0.5) / 40.
    """
    x, y = normalized[..., 0], normalized[..., 1]
    size = float(HEATMAP_SIZE)
    row = (1.0 - y) * size - 0.5
    front = torch.stack([x * size - 0.5, row], dim=-1)
    back = torch.stack([(1.0 - x) * size - 0.5, row], dim=-1)
    return torch.stack([front, back], dim=-2)
