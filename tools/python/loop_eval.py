"""The whole loop on a split's clips: `democap run --lockstep` on each clip of a Bandai split.

Each clip is played by the simulated rig as democap-dataset places it in the split (the same
subject, heading, place and seed: `--motion CLIP --motion-index K --seed SEED`), for as many
frame sets as the split has samples of it. The image-level simulated cameras, detection,
fusion, the model and the refinement run as the box runs them; `--lockstep` solves every
frame set in order, so the result does not depend on the machine's speed. Each run ends with
its error against the simulator's truth; this script collects them, weighs them by frame sets
(as democap-eval weighs samples) and writes them as JSON.

Standard library only. Run by tools/loop-eval.sh, which builds democap and the split first.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

TRUTH_LINE = re.compile(
    r"against the simulator's truth over (\d+) solved sets.*?: joints ([0-9.]+) mm .*?, "
    r"([0-9.]+) % within 50 mm, markers ([0-9.]+) mm"
)


def parse_truth_line(stderr: str) -> tuple[int, float, float, float]:
    """(sets, joint MPJPE mm, PCK3D@50 %, marker error mm) from a run's last lines."""
    for line in reversed(stderr.splitlines()):
        m = TRUTH_LINE.search(line)
        if m:
            return int(m[1]), float(m[2]), float(m[3]), float(m[4])
    raise ValueError("no 'against the simulator's truth' line in the run's output")


def lost_cameras(index: dict, split_dir: Path) -> list[int]:
    """Per clip, the camera `democap_model.predict split --cameras 3 --lose clip` drops for
    the whole clip (`democap_model.data.camera_drops`, the same draw): needs the model
    package and NumPy (the project's venv)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "model"))
    import numpy as np  # noqa: PLC0415 (only for --lose clip)
    from democap_model.data import camera_drops  # noqa: PLC0415

    sample_clip = np.load(split_dir / "sample_clip.npy")
    drops = camera_drops(len(sample_clip), 3, clips=sample_clip)
    return [drops[c["first_sample"]][0] for c in index["clips"]]


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--democap", required=True, help="the democap binary")
    ap.add_argument("--dataset", required=True, help="the split's folder (its index.json)")
    ap.add_argument("--data", required=True, help="the shared data folder (bandai/<split>/)")
    ap.add_argument("--every", type=int, default=1, help="every Kth clip (default: all)")
    ap.add_argument(
        "--rig-fps", type=float, default=30.0,
        help="the rate of the simulated rig the runs use (its --rig file's; 30 by default)",
    )
    ap.add_argument("--out", required=True, help="JSON report")
    ap.add_argument(
        "--lose", choices=("none", "clip"), default="none",
        help="clip: each clip played with one camera stalled from its first set "
        "(--sim-fault camN:stall@0), the camera democap_model.predict --cameras 3 --lose clip "
        "drops for it",
    )
    ap.add_argument("run_args", nargs="*", help="more `democap run` arguments (after --)")
    a = ap.parse_args(argv)
    if a.every < 1:
        ap.error(f"--every {a.every}: must be at least 1")
    index_path = Path(a.dataset) / "index.json"
    try:
        index = json.loads(index_path.read_text())
    except (OSError, ValueError) as e:
        print(f"loop_eval: {index_path}: {e}", file=sys.stderr)
        return 66
    split = index.get("split")
    if split not in ("train", "val", "test"):
        print(f"loop_eval: {index_path}: split {split!r} is not a Bandai split", file=sys.stderr)
        return 65
    fps = float(index.get("fps", 30.0))
    if fps != a.rig_fps:
        print(
            f"loop_eval: {index_path}: made at {fps} Hz, but the simulated rig runs at "
            f"{a.rig_fps} Hz: a clip's frame sets would not be its samples",
            file=sys.stderr,
        )
        return 65
    seed = int(index["seed"])
    clips = index["clips"]
    lost = lost_cameras(index, Path(a.dataset)) if a.lose == "clip" else None
    rows = []
    started = time.monotonic()
    chosen = list(range(0, len(clips), a.every))
    for n, k in enumerate(chosen):
        clip = clips[k]
        path = Path(a.data) / "bandai" / split / clip["file"]
        cmd = [
            a.democap, "run", "--cameras", "sim", "--lockstep",
            "--motion", str(path), "--motion-index", str(k), "--seed", str(seed),
            "--frames", str(clip["samples"]),
            "--udp", "off", "--http", "off", "--discovery", "off",
            "--status-interval-secs", "3600",
            *([] if lost is None else ["--sim-fault", f"cam{lost[k]}:stall@0"]),
            *a.run_args,
        ]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            print(
                f"loop_eval: clip {k} ({clip['file']}): democap run exited {r.returncode}:\n"
                + r.stderr[-2000:],
                file=sys.stderr,
            )
            return r.returncode
        sets, joints, pck, markers = parse_truth_line(r.stderr)
        # A set the box could not solve (too few points for T_N, with a camera lost) goes
        # out flagged, without joints: counted, and left out of the means.
        if not 0 < sets <= clip["samples"]:
            print(
                f"loop_eval: clip {k} ({clip['file']}): {sets} sets scored of {clip['samples']}",
                file=sys.stderr,
            )
            return 70
        rows.append({
            "clip": k, "file": clip["file"], "sets": sets,
            "not_solved": clip["samples"] - sets,
            "lost_camera": None if lost is None else lost[k],
            "joints_mm": joints, "pck50": pck, "markers_mm": markers,
        })
        spent = time.monotonic() - started
        eta = spent / (n + 1) * (len(chosen) - n - 1)
        print(
            f"{n + 1}/{len(chosen)} clip {k} {clip['file']}: {sets} of {clip['samples']} sets "
            f"solved, joints {joints:.2f} mm, "
            f"{pck:.1f} % within 50 mm, markers {markers:.2f} mm (ETA {eta:.0f} s)",
            flush=True,
        )
    total = sum(r["sets"] for r in rows)
    not_solved = sum(r["not_solved"] for r in rows)
    summary = {
        "split": split,
        "seed": seed,
        "every": a.every,
        "lose": a.lose,
        "fps": fps,
        "clips": len(rows),
        "sets": total,
        "not_solved": not_solved,
        "joints_mm": sum(r["joints_mm"] * r["sets"] for r in rows) / total,
        "pck50": sum(r["pck50"] * r["sets"] for r in rows) / total,
        "markers_mm": sum(r["markers_mm"] * r["sets"] for r in rows) / total,
        "run_args": a.run_args,
        "seconds": time.monotonic() - started,
        "per_clip": rows,
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(summary, indent=1) + "\n")
    print(
        f"{split}: {len(rows)} clips, {total} frame sets solved through the whole loop"
        f"{f' ({not_solved} not solved, left out)' if not_solved else ''}: joints "
        f"{summary['joints_mm']:.2f} mm (MPJPE, 17 joints), {summary['pck50']:.2f} % within "
        f"50 mm, markers {summary['markers_mm']:.2f} mm; {a.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
