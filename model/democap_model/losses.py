"""The paper's losses (Sect. 4.3): wing on fused 3D distances, Jensen-Shannon on heatmaps.

Wing (w = 10, eps = 2) is applied to the Euclidean distance of each fused keypoint in units of
1/100 of the normalized cube (one unit is ~20 mm for a 1.8 m body), so small errors sit in the
log branch, where wing's gradient is largest, and gross errors in the linear one.
JS compares each softmaxed heatmap with a normalized Gaussian (sigma 1 px on the 40 x 40 grid)
at the keypoint's orthographic projection in that view.
"""

from __future__ import annotations

import math

import torch

from .render import HEATMAP_SIZE, project_keypoints

WING_W = 10.0
WING_EPS = 2.0
DISTANCE_UNITS = 100.0
SIGMA_PX = 1.0


def wing(d: torch.Tensor, w: float = WING_W, eps: float = WING_EPS) -> torch.Tensor:
    c = w - w * math.log(1.0 + w / eps)
    return torch.where(d < w, w * torch.log1p(d / eps), d - c)


def wing_loss(pred: torch.Tensor, truth: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """pred, truth [B, K, 3] normalized; present [B, K] bool."""
    diff = torch.where(present.unsqueeze(-1), pred - truth, torch.zeros_like(pred))
    d = torch.sqrt((diff * diff).sum(-1) + 1e-12) * DISTANCE_UNITS
    return (wing(d) * present).sum() / present.sum().clamp(min=1)


def gaussian_targets(truth: torch.Tensor, views: int) -> torch.Tensor:
    """[B, K, 3] normalized -> per-view target distributions [B, V, K, 1600]."""
    centres = project_keypoints(torch.nan_to_num(truth))[..., :views, :]   # [B, K, V, 2]
    grid = torch.arange(HEATMAP_SIZE, dtype=truth.dtype, device=truth.device)
    gx = torch.exp(-((grid - centres[..., 0:1]) ** 2) / (2 * SIGMA_PX ** 2))   # [B, K, V, 40]
    gy = torch.exp(-((grid - centres[..., 1:2]) ** 2) / (2 * SIGMA_PX ** 2))
    g = gy.unsqueeze(-1) * gx.unsqueeze(-2)                                   # [B, K, V, 40, 40]
    g = g.reshape(*g.shape[:3], -1)
    g = g / g.sum(-1, keepdim=True).clamp(min=1e-12)
    return g.permute(0, 2, 1, 3)


def js_loss(logp: torch.Tensor, truth: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
    """logp [B, V, K, 1600] (log-softmax of each heatmap); mean JS over present keypoints and views."""
    q = gaussian_targets(truth, logp.shape[1])
    p = torch.exp(logp)
    m = 0.5 * (p + q)
    logm = torch.log(m.clamp(min=1e-12))
    kl_pm = (p * (logp - logm)).sum(-1)
    kl_qm = (q * (torch.log(q.clamp(min=1e-12)) - logm)).sum(-1)
    js = 0.5 * (kl_pm + kl_qm)                                  # [B, V, K]
    mask = present.unsqueeze(1).expand_as(js).to(js.dtype)
    return (js * mask).sum() / mask.sum().clamp(min=1)
