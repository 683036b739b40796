"""The markers-to-pose network: a light staged FCN per view, CoM3D decoding and dual-view fusion.

Shape (DeMoCap Sect. 4.1, scaled down for the box): a stem takes the 1 x 160 x 160 view to a
feature map F at 40 x 40; a marker super-stage of K stages predicts 53 heatmaps per stage, each
stage fed with F and the previous stage's heatmaps; a joint super-stage of K stages predicts 19
heatmaps, fed with F, the summed marker heatmaps and the previous joint stage. Heatmaps are
summed over the stages of a super-stage (Eq. 3). Context comes from dilated 3x3 convolutions
at 40 x 40 (no pooling, no resize), so the body is a plain chain of Conv + ReLU that tract can
run as int8; the only float ops between convolutions are the Concats that feed a stage and the
Adds that sum the heatmaps.

The exported graph takes [2, 1, 160, 160] (front, back), runs the body once per view as a
batch-1 call (weights shared; tract falls back to an eager im2col on batch 2), and decodes
inside the graph in float:
  z = mean(H) (zMean, Eq. 5), p = softmax(H), x = sum p (col + 0.5) / 40,
  y = 1 - sum p (row + 0.5) / 40, confidence = max p,
  fused: x = (x_f + 1 - x_b) / 2, y = (y_f + y_b) / 2, z = (z_f + 1 - z_b) / 2 (Eq. 7),
  confidence = min over the views.
Outputs: keypoints [72, 3] (53 markers then 19 joints, normalized) and confidence [72].
The confidence is the softmax peak: 1 for a heatmap with all its mass on one cell, 1/1600 for a
flat one.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from .render import HEATMAP_SIZE, VIEW_SIZE

MARKERS = 53
JOINTS = 19
KEYPOINTS = MARKERS + JOINTS


@dataclass(frozen=True)
class NetConfig:
    width: int = 32          # channels of F and inside every stage
    stages: int = 2          # K, per super-stage
    markers: bool = True     # False: pose-only (joint stages straight from F)
    views: int = 2           # 1: front view only
    stem_width: int = 16
    arch: str = "staged"     # "staged": the DeMoCap network; "oml": the direct-regression baseline
    norm: bool = False       # BatchNorm between each Conv and its ReLU while training; folded
                             # into the convolutions at export (`fold_batchnorm`), so the exported
                             # graph is the same plain Conv + ReLU chain

    def to_dict(self):
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "NetConfig":
        """A checkpoint's config; those written before `arch` existed are the staged network."""
        return NetConfig(**d)


def conv(cin, cout, k=3, stride=1, dilation=1, relu=True, norm=False):
    """Conv (+ BatchNorm when `norm`) (+ ReLU); the heatmap heads (relu=False) are never normalized."""
    pad = dilation * (k // 2)
    layers = [nn.Conv2d(cin, cout, k, stride=stride, padding=pad, dilation=dilation)]
    if relu:
        if norm:
            layers.append(nn.BatchNorm2d(cout))
        layers.append(nn.ReLU(inplace=False))
    return layers


class Stage(nn.Sequential):
    def __init__(self, cin, width, cout, dilations, norm=False):
        layers = []
        if cin != width:
            layers += conv(cin, width, k=1, norm=norm)
        for d in dilations:
            layers += conv(width, width, dilation=d, norm=norm)
        layers += conv(width, cout, k=1, relu=False)
        super().__init__(*layers)


class Body(nn.Module):
    """One view: [B, 1, 160, 160] -> (marker heatmaps [B, 53, 40, 40] or None, joints [B, 19, 40, 40])."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        w, s, n = cfg.width, cfg.stem_width, cfg.norm
        self.cfg = cfg
        self.stem = nn.Sequential(
            *conv(1, s, stride=2, norm=n),           # 80 x 80
            *conv(s, w, stride=2, norm=n),           # 40 x 40
            *conv(w, w, dilation=1, norm=n),
            *conv(w, w, dilation=2, norm=n),
        )
        self.marker_stages = nn.ModuleList()
        if cfg.markers:
            for k in range(cfg.stages):
                cin = w if k == 0 else w + MARKERS
                self.marker_stages.append(Stage(cin, w, MARKERS, (4, 8) if k == 0 else (2, 4), n))
        self.joint_stages = nn.ModuleList()
        for k in range(cfg.stages):
            cin = w + (MARKERS if cfg.markers else 0) + (JOINTS if k > 0 else 0)
            self.joint_stages.append(Stage(cin, w, JOINTS, (2, 4) if cfg.markers else (4, 8), n))

    def forward(self, x):
        f = self.stem(x)
        hm = None
        prev = None
        for stage in self.marker_stages:
            h = stage(f if prev is None else torch.cat([f, prev], dim=1))
            hm = h if hm is None else hm + h
            prev = h
        hj = None
        prev = None
        for stage in self.joint_stages:
            parts = [f]
            if hm is not None:
                parts.append(hm)
            if prev is not None:
                parts.append(prev)
            h = stage(torch.cat(parts, dim=1) if len(parts) > 1 else f)
            hj = h if hj is None else hj + h
            prev = h
        return hm, hj


def com3d(h: torch.Tensor):
    """Raw heatmaps [B, K, 40, 40] -> (x, y, z, confidence, log-softmax) per keypoint [B, K]."""
    b, k = h.shape[0], h.shape[1]
    flat = h.reshape(b, k, HEATMAP_SIZE * HEATMAP_SIZE)
    z = flat.mean(dim=2)
    logp = torch.log_softmax(flat, dim=2)
    p = torch.exp(logp).reshape(b, k, HEATMAP_SIZE, HEATMAP_SIZE)
    centres = (torch.arange(HEATMAP_SIZE, dtype=h.dtype, device=h.device) + 0.5) / HEATMAP_SIZE
    x = (p.sum(dim=2) * centres).sum(dim=2)
    y = 1.0 - (p.sum(dim=3) * centres).sum(dim=2)
    conf = p.reshape(b, k, -1).amax(dim=2)
    return x, y, z, conf, logp


class MarkersToPose(nn.Module):
    """Training form: views [B, 2, 160, 160] -> dict with fused keypoints and per-view log-softmax."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        self.cfg = cfg
        self.body = Body(cfg)

    def heatmaps(self, view):
        hm, hj = self.body(view)
        return hj if hm is None else torch.cat([hm, hj], dim=1)

    def forward(self, views):
        b = views.shape[0]
        if self.cfg.views == 2:
            both = self.heatmaps(views.reshape(b * 2, 1, VIEW_SIZE, VIEW_SIZE))
            k = both.shape[1]
            both = both.reshape(b, 2, k, HEATMAP_SIZE, HEATMAP_SIZE)
            xf, yf, zf, cf, lf = com3d(both[:, 0])
            xb, yb, zb, cb, lb = com3d(both[:, 1])
            x = (xf + 1.0 - xb) * 0.5
            y = (yf + yb) * 0.5
            z = (zf + 1.0 - zb) * 0.5
            conf = torch.minimum(cf, cb)
            logp = torch.stack([lf, lb], dim=1)
        else:
            h = self.heatmaps(views[:, 0:1])
            x, y, z, conf, lf = com3d(h)
            logp = lf.unsqueeze(1)
        return {"keypoints": torch.stack([x, y, z], dim=-1), "confidence": conf, "logp": logp}


class DirectRegression(nn.Module):
    """The OML-style baseline (Han et al. 2018, DeMoCap's Table 3 comparison): a plain CNN per
    view (weights shared), its two feature maps flattened side by side and two fully connected
    layers regressing the 72 x 3 normalized coordinates directly: no heatmaps, no CoM3D, no
    view fusion by geometry. Trained with the same wing loss on the same samples."""

    def __init__(self, cfg: NetConfig):
        super().__init__()
        if not cfg.markers:
            raise ValueError("the direct-regression baseline predicts markers and joints")
        self.cfg = cfg
        a = max(8, round(cfg.width * 4 / 3))
        self.trunk = nn.Sequential(
            *conv(1, cfg.stem_width, stride=2),          # 80 x 80
            *conv(cfg.stem_width, a, stride=2),          # 40 x 40
            *conv(a, a),
            *conv(a, 2 * a, stride=2),                   # 20 x 20
            *conv(2 * a, 2 * a),
            *conv(2 * a, 2 * a, dilation=2),
            *conv(2 * a, 4 * a, stride=2),               # 10 x 10
            *conv(4 * a, a, k=1),
        )
        self.features = a * 10 * 10
        self.head = nn.Sequential(nn.Linear(self.features * cfg.views, 512), nn.ReLU(),
                                  nn.Linear(512, KEYPOINTS * 3))

    def forward(self, views):
        b, v = views.shape[0], self.cfg.views
        f = self.trunk(views[:, :v].reshape(b * v, 1, VIEW_SIZE, VIEW_SIZE)).reshape(b, -1)
        keypoints = self.head(f).reshape(b, KEYPOINTS, 3) + 0.5
        return {"keypoints": keypoints, "confidence": None, "logp": None}


def fold_batchnorm(net: nn.Module) -> nn.Module:
    """`net`, in eval mode and changed in place: every Conv -> BatchNorm pair folded into one
    Conv (the running statistics and the affine terms moved into its weight and bias) and the
    BatchNorm replaced by an identity; a network without BatchNorm is returned as it is. The
    result computes what the eval-mode network computed, within float rounding."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval
    net = net.eval()
    for module in net.modules():
        if not isinstance(module, nn.Sequential):
            continue
        for i in range(len(module) - 1):
            c, b = module[i], module[i + 1]
            if isinstance(c, nn.Conv2d) and isinstance(b, nn.BatchNorm2d):
                module[i] = fuse_conv_bn_eval(c, b)
                module[i + 1] = nn.Identity()
    if any(isinstance(m, nn.BatchNorm2d) for m in net.modules()):
        raise ValueError("a BatchNorm not after a convolution: cannot fold it")
    return net


def build(cfg: NetConfig) -> nn.Module:
    if cfg.arch == "staged":
        return MarkersToPose(cfg)
    if cfg.arch == "oml":
        return DirectRegression(cfg)
    raise ValueError(f"unknown network {cfg.arch!r} (staged or oml)")


class Exported(nn.Module):
    """Deployment form: [2, 1, 160, 160] -> keypoints [K, 3], confidence [K]; one batch-1 body call per view."""

    def __init__(self, net: MarkersToPose):
        super().__init__()
        self.net = net

    def forward(self, views):
        cfg = self.net.cfg
        xf, yf, zf, cf, _ = com3d(self.net.heatmaps(views[0:1]))
        if cfg.views == 2:
            xb, yb, zb, cb, _ = com3d(self.net.heatmaps(views[1:2]))
            x = (xf + 1.0 - xb) * 0.5
            y = (yf + yb) * 0.5
            z = (zf + 1.0 - zb) * 0.5
            conf = torch.minimum(cf, cb)
        else:
            x, y, z, conf = xf, yf, zf, cf
        return torch.stack([x, y, z], dim=-1)[0], conf[0]


def count_macs(cfg: NetConfig) -> tuple[int, int]:
    """(parameters, multiply-accumulates per view) of the convolutions and linear layers; a
    layer that sees both views at once (the baseline's head) counts half to each view."""
    net = build(cfg)
    macs = 0
    hooks = []

    def conv_hook(m, _inp, out):
        nonlocal macs
        kh, kw = m.kernel_size
        macs += out.shape[0] * out.shape[2] * out.shape[3] * m.out_channels * (m.in_channels // m.groups) * kh * kw

    def linear_hook(m, _inp, out):
        nonlocal macs
        macs += out.shape[0] * m.in_features * m.out_features
    for m in net.modules():
        if isinstance(m, nn.Conv2d):
            hooks.append(m.register_forward_hook(conv_hook))
        elif isinstance(m, nn.Linear):
            hooks.append(m.register_forward_hook(linear_hook))
    with torch.no_grad():
        net(torch.zeros(1, 2, VIEW_SIZE, VIEW_SIZE))
    for h in hooks:
        h.remove()
    params = sum(p.numel() for p in net.parameters())
    return params, macs // cfg.views
