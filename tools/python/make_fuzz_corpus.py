"""Writes the protocol test vectors as raw datagrams into fuzz/corpus/decode/."""

import json
import pathlib

root = pathlib.Path(__file__).resolve().parents[2]
vectors = json.loads((root / "tests/protocol/v1_vectors.json").read_text())
out = root / "fuzz/corpus/decode"
out.mkdir(parents=True, exist_ok=True)
for case in vectors["frames"] + vectors["rejected"] + vectors["accepted_newer_minor"]:
    (out / f"{case['name']}.bin").write_bytes(bytes.fromhex(case["hex"]))
