#!/usr/bin/env python3
"""Host side of the emulated boot test: receives democap's pose frames on a UDP port
(qemu's user network delivers the guest's datagrams to 10.0.2.2 here on 127.0.0.1) and
prints one JSON summary: when the first frame and the first solved frame arrived (seconds
since `--since`, the guest's start), how many frames, how many solved with 53 markers and
19 joints, and the flags seen. Stops after `--solved` solved frames or `--limit` seconds."""
import argparse
import json
import os
import socket
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "python"))
import democap_client as dc  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--since", type=float, required=True, help="time.time() of the boot")
    ap.add_argument("--solved", type=int, default=30)
    ap.add_argument("--limit", type=float, default=600.0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", a.port))
    sock.settimeout(1.0)
    s = {"frames": 0, "solved": 0, "rejected": 0, "first_frame_secs": None,
         "first_solved_secs": None, "flags_seen": [], "cameras": None, "last_sequence": None}
    flags = set()

    def save():
        s["flags_seen"] = sorted(flags)
        with open(a.out, "w") as fh:
            json.dump(s, fh)

    save()  # written after every frame too: the caller may stop this process at any time
    while time.time() - a.since < a.limit and s["solved"] < a.solved:
        try:
            data, _ = sock.recvfrom(2048)
        except socket.timeout:
            continue
        try:
            f = dc.decode(data)
        except dc.ProtocolError:
            s["rejected"] += 1
            continue
        now = round(time.time() - a.since, 1)
        s["frames"] += 1
        s["first_frame_secs"] = s["first_frame_secs"] or now
        flags.add(f["flags"])
        s["cameras"] = len(f["cameras"])
        s["last_sequence"] = f["sequence"]
        if not f["flags"] & dc.FLAG_NOT_SOLVED and len(f["markers"]) == 53 and len(f["joints"]) == 19:
            s["solved"] += 1
            s["first_solved_secs"] = s["first_solved_secs"] or now
        save()
    save()
    print(json.dumps(s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
