"""democap protocol v1 client (docs/protocol.md), Python standard library only.

    import democap_client as dc
    for frame in dc.receive(("0.0.0.0", 9750)):
        print(frame["sequence"], len(frame["markers"]))

`decode(datagram)` returns a dict shaped like the Rust `PoseFrame` (see the test vectors in
tests/protocol/v1_vectors.json) plus "flags" and "minor"; it raises `ProtocolError` with the
reason for anything a v1 reader must reject.
"""

from __future__ import annotations

import json
import socket
import struct

MAGIC = b"DMCP"
VERSION_MAJOR = 1
HEADER_BYTES = 10
FLAG_SIMULATED = 1 << 0
FLAG_SIMULATED_TRUTH = 1 << 1
FLAG_INCOMPLETE = 1 << 2
FLAG_NOT_SOLVED = 1 << 3
FLAG_UNCALIBRATED = 1 << 4
DISCOVERY_REQUEST = b"DMCP?"


class ProtocolError(ValueError):
    """A datagram a v1 reader rejects; `kind` names the reason as the Rust WireError does."""

    def __init__(self, kind: str, message: str):
        super().__init__(f"{kind}: {message}")
        self.kind = kind


class _Reader:
    def __init__(self, data: bytes):
        self.data = data
        self.pos = 0

    def byte(self) -> int:
        if self.pos >= len(self.data):
            raise ProtocolError("Malformed", "payload ends inside a field")
        b = self.data[self.pos]
        self.pos += 1
        return b

    def varint(self, bits: int) -> int:
        value = 0
        for shift in range(0, bits + 7, 7):
            b = self.byte()
            value |= (b & 0x7F) << shift
            if not b & 0x80:
                if value >> bits:
                    raise ProtocolError("Malformed", "varint out of range")
                return value
        raise ProtocolError("Malformed", "varint too long")

    def zigzag(self, bits: int) -> int:
        v = self.varint(bits)
        return (v >> 1) ^ -(v & 1)

    def f32(self) -> float:
        if self.pos + 4 > len(self.data):
            raise ProtocolError("Malformed", "payload ends inside a float")
        (v,) = struct.unpack_from("<f", self.data, self.pos)
        self.pos += 4
        return v

    def seq(self, limit: int, item):
        n = self.varint(64)
        if n > limit:
            raise ProtocolError("Malformed", f"{n} items, at most {limit}")
        return [item() for _ in range(n)]


def _frame(r: _Reader) -> dict:
    sequence = r.varint(32)
    stamps = {
        "trigger_nanos": r.varint(64),
        "last_frame_offset_nanos": r.varint(32),
        "solved_offset_nanos": r.varint(32),
        "sent_offset_nanos": r.varint(32),
    }
    cameras = r.seq(8, lambda: {
        "camera_id": r.byte(),
        "status": r.byte(),
        "observations": r.byte(),
        "exposure_offset_nanos": r.zigzag(32),
    })
    markers = r.seq(53, lambda: {
        "label": r.byte(),
        "position_mm": [r.f32(), r.f32(), r.f32()],
        "confidence": r.byte(),
        "camera_mask": r.byte(),
    })
    joints = r.seq(19, lambda: {
        "joint": r.byte(),
        "position_mm": [r.f32(), r.f32(), r.f32()],
        "orientation_xyzw_i16": [r.zigzag(16), r.zigzag(16), r.zigzag(16), r.zigzag(16)],
        "confidence": r.byte(),
    })
    return {"sequence": sequence, "stamps": stamps, "cameras": cameras,
            "markers": markers, "joints": joints}


def decode(datagram: bytes) -> dict:
    """One datagram to a frame dict (any minor of major 1)."""
    if len(datagram) < HEADER_BYTES:
        if len(datagram) >= 4 and datagram[:4] != MAGIC:
            raise ProtocolError("BadMagic", "not a democap datagram")
        raise ProtocolError("Truncated", f"{len(datagram)} bytes, the header needs 10")
    if datagram[:4] != MAGIC:
        raise ProtocolError("BadMagic", "not a democap datagram")
    major, minor, flags, length = struct.unpack_from("<BBHH", datagram, 4)
    if major != VERSION_MAJOR:
        raise ProtocolError("UnsupportedVersion", f"major version {major}, this reader speaks 1")
    payload = datagram[HEADER_BYTES:]
    if len(payload) < length:
        raise ProtocolError("Truncated", f"payload {len(payload)} bytes of {length}")
    if len(payload) > length:
        raise ProtocolError("TrailingBytes", f"{len(payload) - length} bytes after the payload")
    r = _Reader(payload)
    frame = _frame(r)
    if minor == 0 and r.pos != len(payload):
        raise ProtocolError("Malformed", "bytes left after a minor-0 frame")
    frame["flags"] = flags
    frame["minor"] = minor
    return frame


def receive(address=("127.0.0.1", 9750), group: str | None = None, timeout: float | None = None):
    """Yields decoded frames received on `address`; joins multicast `group` if given.
    Rejected datagrams are skipped and counted in `receive.rejected`."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(address)
    if group:
        mreq = struct.pack("4s4s", socket.inet_aton(group), socket.inet_aton("0.0.0.0"))
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
    sock.settimeout(timeout)
    receive.rejected = 0
    try:
        while True:
            data, _ = sock.recvfrom(2048)
            try:
                yield decode(data)
            except ProtocolError:
                receive.rejected += 1
    finally:
        sock.close()


def discover(address=("255.255.255.255", 9751), timeout: float = 1.0) -> list[dict]:
    """Asks for boxes on the LAN (broadcast by default) and returns their replies."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
    sock.settimeout(timeout)
    sock.sendto(DISCOVERY_REQUEST, address)
    found = []
    try:
        while True:
            data, peer = sock.recvfrom(2048)
            try:
                reply = json.loads(data.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError):
                continue
            reply["address"] = peer[0]
            found.append(reply)
    except socket.timeout:
        pass
    finally:
        sock.close()
    return found
