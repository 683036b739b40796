"""Python reference of democap's whole frame: NumPy/OpenCV stages around the model, onnxruntime.

The stages follow `firmware/core` step for step, in float32 and in the same order, so the
results can be checked against the firmware's on the same recorded frames before anything
is timed (`test_reference_pipeline.py`):

- detect: OpenCV 8-connected components of the IR at or above the threshold, area and shape
  gates, intensity-weighted centroids, the robust blob / rim depth (detect.rs), deprojection
  and the capture-volume gate;
- fuse: each observation joins the nearest point within the merge radius that its camera has
  not joined yet, running mean (fuse.rs);
- normalize, render, decode: `democap_reference` (T_N, the 800x800 disc renderer with the
  5x5 mean, CoM3D), already proven on the golden vectors;
- model: onnxruntime on the same ONNX file the box loads;
- encode: protocol v1 (postcard varints, little-endian f32) into bytes equal to the
  firmware's (`tests/protocol/v1_vectors.json`).

What the reference leaves out: joint orientations (the encoder sends the identity), the
camera masks of the solved markers and the per-camera health fields beyond the
observation count. It does less work than the firmware, which only flatters it.
"""

from __future__ import annotations

import json
import pathlib
import struct

import cv2
import numpy as np

import democap_reference as ref

F = np.float32
MAX_DEPTH_SAMPLES = 1024
MAX_CLOUD_POINTS = 256
MARKERS = 53
JOINTS = 19


class Recording:
    """Frames written by `democap-record-frames` and the firmware's results for them."""

    def __init__(self, folder: str | pathlib.Path):
        d = pathlib.Path(folder)
        if not (d / "rig.json").is_file():
            raise FileNotFoundError(
                f"{d}/rig.json: no recording here; run "
                f"`cargo run --release -p democap-tools --bin democap-record-frames -- --out {d}`")
        self.rig = json.loads((d / "rig.json").read_text())
        self.ir = np.load(d / "ir.npy")
        self.depth = np.load(d / "depth.npy")
        if self.ir.shape != self.depth.shape or self.ir.ndim != 4:
            raise ValueError(f"{d}: ir {self.ir.shape} and depth {self.depth.shape} must match")
        if len(self.rig["cameras"]) != self.ir.shape[1]:
            raise ValueError(f"{d}: rig.json has {len(self.rig['cameras'])} cameras, "
                             f"the frames {self.ir.shape[1]}")
        self.cloud = np.load(d / "cloud.npy")
        self.cloud_len = np.load(d / "cloud_len.npy")
        self.observations = np.load(d / "observations.npy")
        self.normalization = np.load(d / "normalization.npy")
        self.views = np.load(d / "views.npy")
        self.cameras = [Camera(c) for c in self.rig["cameras"]]
        self.detector = self.rig["detector"]
        self.merge_radius_mm = F(self.rig["fusion"]["merge_radius_mm"])
        self.units = F(self.rig["depth_units_mm"])
        self.volume_min = np.array(self.rig["volume"]["min_mm"], dtype=F)
        self.volume_max = np.array(self.rig["volume"]["max_mm"], dtype=F)
        self.norm_cfg = self.rig["normalization"]

    def __len__(self):
        return self.ir.shape[0]

    def firmware_cloud(self, i: int) -> np.ndarray:
        return self.cloud[i, : self.cloud_len[i]]


class Camera:
    def __init__(self, c: dict):
        self.id = int(c["id"])
        self.fx, self.fy = F(c["fx"]), F(c["fy"])
        self.ppx, self.ppy = F(c["ppx"]), F(c["ppy"])
        m = np.array(c["world_from_camera"], dtype=F)
        if m.shape != (3, 4):
            raise ValueError(f"camera {self.id}: world_from_camera must be 3x4, got {m.shape}")
        self.rotation = m[:, :3]
        self.translation = m[:, 3]


def _blob_depth_mm(ir, depth_mm, x0, y0, x1, y1, det, h, w):
    """The robust marker-centre depth of detect.rs `blob_depth_mm` (blob pixels, then rim)."""
    thr = det["ir_threshold"]
    lo, hi = F(det["min_depth_mm"]), F(det["max_depth_mm"])
    radius = F(det["marker_radius_mm"])
    box_ir = ir[y0:y1 + 1, x0:x1 + 1]
    box_d = depth_mm[y0:y1 + 1, x0:x1 + 1]
    valid = (box_d >= lo) & (box_d <= hi)
    samples = box_d[(box_ir >= thr) & valid] + radius
    if samples.size < det["min_valid_depth_px"]:
        r = det["rim_px"]
        rx0, ry0 = max(x0 - r, 0), max(y0 - r, 0)
        rx1, ry1 = min(x1 + r, w - 1), min(y1 + r, h - 1)
        rim_ir = ir[ry0:ry1 + 1, rx0:rx1 + 1]
        rim_d = depth_mm[ry0:ry1 + 1, rx0:rx1 + 1]
        rim_valid = (rim_d >= lo) & (rim_d <= hi)
        samples = np.concatenate([samples, rim_d[(rim_ir < thr) & rim_valid] - radius])
    samples = samples[:MAX_DEPTH_SAMPLES]
    n = samples.size
    if n == 0:
        return None
    samples = np.sort(samples)
    cutoff = samples[n // 4] + F(det["near_window_mm"])
    keep = samples[samples <= cutoff]
    m = keep.size // 2
    if keep.size % 2 == 1:
        return keep[m]
    return F(0.5) * (keep[m - 1] + keep[m])


def detect(rec: Recording, ir: np.ndarray, depth_raw: np.ndarray, cam: Camera) -> list:
    """One camera's observations: (camera_id, world position float32 [3])."""
    det = rec.detector
    thr = det["ir_threshold"]
    h, w = ir.shape
    mask = (ir >= thr).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return []
    flat = labels.ravel()
    on = flat > 0
    lab = flat[on]
    idx = np.flatnonzero(on)
    weights = (ir.ravel()[on].astype(np.int64) - thr + 1).astype(np.float64)
    ws = np.bincount(lab, weights=weights, minlength=n)
    wx = np.bincount(lab, weights=weights * (idx % w), minlength=n)
    wy = np.bincount(lab, weights=weights * (idx // w), minlength=n)
    # The firmware numbers blobs by their first pixel in raster order; so does this.
    _, first = np.unique(lab, return_index=True)
    order = np.argsort(idx[first], kind="stable") + 1
    depth_mm = depth_raw.astype(F) * rec.units
    depth_mm[depth_raw == 0] = F(np.nan)
    out = []
    for c in order:
        x0, y0, bw, bh, area = (int(v) for v in stats[c])
        if area < det["min_area_px"] or area > det["max_area_px"]:
            continue
        bwf, bhf = F(bw), F(bh)
        aspect = bwf / bhf if bwf > bhf else bhf / bwf
        if aspect > F(det["max_aspect_ratio"]) or F(area) / (bwf * bhf) < F(det["min_fill_ratio"]):
            continue
        cx = F(wx[c]) / F(ws[c])
        cy = F(wy[c]) / F(ws[c])
        d = _blob_depth_mm(ir, depth_mm, x0, y0, x0 + bw - 1, y0 + bh - 1, det, h, w)
        if d is None:
            continue
        p = np.array([(cx - cam.ppx) / cam.fx * d, (cy - cam.ppy) / cam.fy * d, d], dtype=F)
        r = cam.rotation
        world = (r[:, 0] * p[0] + r[:, 1] * p[1]) + r[:, 2] * p[2] + cam.translation
        if not np.all(np.isfinite(world)):
            continue
        if np.any(world < rec.volume_min) or np.any(world > rec.volume_max):
            continue
        out.append((cam.id, world.astype(F)))
    return out


def fuse(observations: list, merge_radius_mm) -> tuple[np.ndarray, np.ndarray]:
    """(points float32 [P, 3], camera masks uint8 [P]) as fuse.rs makes them."""
    r2 = F(merge_radius_mm) * F(merge_radius_mm)
    pts = np.zeros((MAX_CLOUD_POINTS, 3), dtype=F)
    masks = np.zeros(MAX_CLOUD_POINTS, dtype=np.uint8)
    counts = np.zeros(MAX_CLOUD_POINTS, dtype=F)
    n = 0
    for cam_id, o in observations:
        if cam_id >= 8 or not np.all(np.isfinite(o)):
            continue
        bit = np.uint8(1 << cam_id)
        if n:
            d = pts[:n] - o
            d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
            d2[(masks[:n] & bit) != 0] = np.inf
            i = int(np.argmin(d2))
            best = d2[i] < r2
        else:
            best = False
        if best:
            k = counts[i]
            pts[i] = (pts[i] * k + o) / (k + F(1.0))
            masks[i] |= bit
            counts[i] += F(1.0)
        elif n < MAX_CLOUD_POINTS:
            pts[n], masks[n], counts[n] = o, bit, F(1.0)
            n += 1
    return pts[:n].copy(), masks[:n].copy()


# --- protocol v1 encoder (postcard) ---------------------------------------------------------

MAGIC = b"DMCP"


def _varint(out: bytearray, v: int):
    while True:
        b = v & 0x7F
        v >>= 7
        if v:
            out.append(b | 0x80)
        else:
            out.append(b)
            return


def _zigzag(out: bytearray, v: int, bits: int):
    _varint(out, ((v << 1) ^ (v >> (bits - 1))) & ((1 << bits) - 1))


def encode(frame: dict, flags: int) -> bytes:
    """A frame dict (the shape `democap_client.decode` returns) to one datagram."""
    body = bytearray()
    _varint(body, frame["sequence"])
    s = frame["stamps"]
    for k in ("trigger_nanos", "last_frame_offset_nanos", "solved_offset_nanos",
              "sent_offset_nanos"):
        _varint(body, s[k])
    _varint(body, len(frame["cameras"]))
    for c in frame["cameras"]:
        body += bytes((c["camera_id"], c["status"], c["observations"]))
        _zigzag(body, c["exposure_offset_nanos"], 32)
    _varint(body, len(frame["markers"]))
    for m in frame["markers"]:
        body.append(m["label"])
        body += struct.pack("<3f", *m["position_mm"])
        body += bytes((m["confidence"], m["camera_mask"]))
    _varint(body, len(frame["joints"]))
    for j in frame["joints"]:
        body.append(j["joint"])
        body += struct.pack("<3f", *j["position_mm"])
        for q in j["orientation_xyzw_i16"]:
            _zigzag(body, q, 16)
        body.append(j["confidence"])
    return MAGIC + struct.pack("<BBHH", 1, 0, flags, len(body)) + bytes(body)


# --- the whole frame ------------------------------------------------------------------------

class Pipeline:
    """detect x cameras -> fuse -> T_N -> render -> onnxruntime -> inverse T_N -> encode."""

    def __init__(self, rec: Recording, model_path: str | None = None, threads: int = 1):
        self.rec = rec
        self.session = None
        if model_path is not None:
            import onnxruntime as ort
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
            self.session = ort.InferenceSession(model_path, opts,
                                                providers=["CPUExecutionProvider"])
            self.input_name = self.session.get_inputs()[0].name

    def cloud(self, i: int):
        rec = self.rec
        obs = []
        for c, cam in enumerate(rec.cameras):
            obs += detect(rec, rec.ir[i, c], rec.depth[i, c], cam)
        return obs, fuse(obs, rec.merge_radius_mm)

    def views(self, points: np.ndarray):
        cfg = self.rec.norm_cfg
        scale, offset = ref.normalization(points, cfg["scaling"], cfg["margin"],
                                          cfg["min_extent_mm"])
        normalized = ref.normalize(points, scale, offset)
        return scale, offset, ref.render_views(normalized)

    def solve(self, views: np.ndarray, scale, offset):
        keypoints, confidence = self.session.run(
            None, {self.input_name: views.reshape(2, 1, ref.VIEW_SIZE, ref.VIEW_SIZE)})
        return (keypoints - offset) / scale, confidence

    def frame(self, i: int, sequence: int = 0) -> bytes:
        obs, (points, _masks) = self.cloud(i)
        scale, offset, views = self.views(points)
        mm, conf = self.solve(views, scale, offset)
        return encode(pose_frame(sequence, obs, mm, conf, len(self.rec.cameras)), 0)


def pose_frame(sequence: int, observations: list, keypoints_mm, confidence, cameras: int) -> dict:
    seen = [0] * cameras
    for cam_id, _ in observations:
        seen[cam_id] += 1
    c8 = np.clip(np.round(np.clip(confidence, 0.0, 1.0) * 255.0), 0, 255).astype(int)
    return {
        "sequence": sequence,
        "stamps": {"trigger_nanos": 0, "last_frame_offset_nanos": 0,
                   "solved_offset_nanos": 0, "sent_offset_nanos": 0},
        "cameras": [{"camera_id": c, "status": 0, "observations": min(seen[c], 255),
                     "exposure_offset_nanos": 0} for c in range(cameras)],
        "markers": [{"label": k, "position_mm": [float(v) for v in keypoints_mm[k]],
                     "confidence": int(c8[k]), "camera_mask": 0} for k in range(MARKERS)],
        "joints": [{"joint": j, "position_mm": [float(v) for v in keypoints_mm[MARKERS + j]],
                    "orientation_xyzw_i16": [0, 0, 0, 32767],
                    "confidence": int(c8[MARKERS + j])} for j in range(JOINTS)],
    }
