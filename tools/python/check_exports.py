"""Reads democap-recv's exports back with independent readers and compares them with the
recorded datagrams (decoded by democap_client): C3D with ezc3d, BVH with the `bvh` package
(forward kinematics done here), TRC and CSV with the standard library.

    python3 tools/python/check_exports.py PREFIX     # PREFIX.dmcp, .csv, .trc, .bvh, .c3d

Exits 1 naming the format and the worst error if any position differs by more than 0.1 mm.
"""

import csv
import math
import pathlib
import struct
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import democap_client as dc  # noqa: E402

TOLERANCE_MM = 0.1
MARKERS = 53
JOINTS = 19
JOINT_NAMES = ["Hips", "Spine1", "Spine2", "Neck", "Head", "RightArm", "RightForeArm",
               "RightHand", "LeftArm", "LeftForeArm", "LeftHand", "RightUpLeg", "RightLeg",
               "RightFoot", "RightToeBase", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"]


def recorded(prefix):
    data = pathlib.Path(str(prefix) + ".dmcp").read_bytes()
    frames, pos = [], 0
    while pos < len(data):
        (n,) = struct.unpack_from("<H", data, pos)
        frames.append(dc.decode(data[pos + 2:pos + 2 + n]))
        pos += 2 + n
    markers = np.full((len(frames), MARKERS, 3), np.nan)
    joints = np.full((len(frames), JOINTS, 3), np.nan)
    for i, f in enumerate(frames):
        for m in f["markers"]:
            markers[i, m["label"]] = m["position_mm"]
        for j in f["joints"]:
            joints[i, j["joint"]] = j["position_mm"]
    return markers, joints


def worst(a, b):
    mask = np.isfinite(a)
    if not np.array_equal(mask, np.isfinite(b)):
        return math.inf
    return float(np.abs(a[mask] - b[mask]).max()) if mask.any() else 0.0


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    val = lambda r, c: float(r[c]) if r[c] != "" else math.nan  # noqa: E731
    m = np.array([[[val(r, 3 + 3 * k + a) for a in range(3)] for k in range(MARKERS)] for r in body])
    base = 3 + 3 * MARKERS
    j = np.array([[[val(r, base + 7 * k + a) for a in range(3)] for k in range(JOINTS)] for r in body])
    assert header[3] == "ARIEL_x" and header[base] == "Hips_x", "unexpected CSV header"
    return m, j


def read_trc(path):
    lines = pathlib.Path(path).read_text().splitlines()
    assert lines[0].startswith("PathFileType"), "not a TRC file"
    meta = dict(zip(lines[1].split("\t"), lines[2].split("\t")))
    assert meta["Units"] == "mm" and int(meta["NumMarkers"]) == MARKERS
    rows = [l.split("\t") for l in lines[5:] if l.strip()]
    val = lambda s: float(s) if s != "" else math.nan  # noqa: E731
    return np.array([[[val(r[2 + 3 * k + a]) for a in range(3)] for k in range(MARKERS)] for r in rows])


def read_c3d(path):
    import ezc3d
    c = ezc3d.c3d(str(path))
    labels = c["parameters"]["POINT"]["LABELS"]["value"]
    assert labels[0] == "ARIEL" and labels[MARKERS] == "Hips", labels[:3]
    assert c["parameters"]["POINT"]["UNITS"]["value"][0] == "mm"
    pts = np.array(c["data"]["points"])[:3]  # [3, points, frames]
    residual = np.array(c["data"]["meta_points"]["residuals"])[0]
    pts = np.where(residual[None] < 0, np.nan, pts)
    pts = np.transpose(pts, (2, 1, 0))
    return pts[:, :MARKERS], pts[:, MARKERS:]


def rot(axis, deg):
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def read_bvh(path):
    from bvh import Bvh
    mocap = Bvh(pathlib.Path(path).read_text())
    names = mocap.get_joints_names()
    assert sorted(names) == sorted(JOINT_NAMES), names
    parent = {n: (mocap.joint_parent(n).name if mocap.joint_parent(n) else None) for n in names}
    out = np.zeros((mocap.nframes, JOINTS, 3))
    for f in range(mocap.nframes):
        glob = {}
        for n in names:  # hierarchy order: parents first
            ch = mocap.joint_channels(n)
            v = mocap.frame_joint_channels(f, n, ch)
            t = np.array(v[:3], dtype=float)
            r = np.eye(3)
            for name, value in zip(ch[3:], v[3:]):
                r = r @ rot(name[0], value)
            if parent[n] is None:
                glob[n] = (t, r)
            else:
                pt, pr = glob[parent[n]]
                glob[n] = (pt + pr @ t, pr @ r)
            out[f, JOINT_NAMES.index(n)] = glob[n][0]
    return out


def main(prefix):
    prefix = pathlib.Path(prefix)
    markers, joints = recorded(prefix)
    results = []
    m, j = read_csv(prefix.with_suffix(".csv"))
    results += [("csv markers", worst(m, markers)), ("csv joints", worst(j, joints))]
    results.append(("trc markers", worst(read_trc(prefix.with_suffix(".trc")), markers)))
    m, j = read_c3d(prefix.with_suffix(".c3d"))
    results += [("c3d markers (ezc3d)", worst(m, markers)), ("c3d joints (ezc3d)", worst(j, joints))]
    results.append(("bvh joints (bvh + FK)", worst(read_bvh(prefix.with_suffix(".bvh")), joints)))
    failed = False
    for name, err in results:
        ok = err <= TOLERANCE_MM
        failed |= not ok
        print(f"{name}: max round-trip error {err:.5f} mm over {len(markers)} frames {'ok' if ok else 'FAILED'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
