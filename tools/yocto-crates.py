#!/usr/bin/env python3
"""The democap recipe's crates list, from Cargo.lock: what oe-core's cargo class fetches so that
`cargo build --frozen` runs offline inside bitbake.

    tools/yocto-crates.py            # rewrite yocto/meta-democap/.../democap-crates.inc
    tools/yocto-crates.py --check    # fail (exit 1) when the committed list is not Cargo.lock's

Same format as oe-core's `bitbake -c update_crates` (cargo-update-recipe-crates.bbclass): one
`crate://crates.io/NAME/VERSION;name=NAME-VERSION` per registry package of Cargo.lock, and its
`SRC_URI[NAME-VERSION.sha256sum]` from the lock's checksum.
"""

from __future__ import annotations

import pathlib
import sys
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]
LOCK = ROOT / "Cargo.lock"
INC = ROOT / "yocto/meta-democap/recipes-democap/democap/democap-crates.inc"


def render(lock_path: pathlib.Path) -> str:
    lock = tomllib.loads(lock_path.read_text())
    packages = [p for p in lock.get("package", []) if "crates.io" in p.get("source", "")]
    if not packages:
        raise SystemExit(f"{lock_path}: no crates.io packages")
    git = [p["name"] for p in lock["package"] if p.get("source", "").startswith("git+")]
    if git:
        raise SystemExit(f"{lock_path}: git dependencies ({', '.join(git)}) need SRC_URI git entries")
    out = ["# Generated from Cargo.lock by tools/yocto-crates.py; do not edit.", ""]
    sums = []
    ordered = sorted(packages, key=lambda p: (p["name"], p["version"]))
    for i, p in enumerate(ordered):
        key = f"{p['name']}-{p['version']}"
        uri = f"crate://crates.io/{p['name']}/{p['version']};name={key}"
        out.append(f'SRC_URI += "{uri} \\' if i == 0 else f"            {uri} \\")
        if "checksum" not in p:
            raise SystemExit(f"{lock_path}: {key} has no checksum")
        sums.append(f'SRC_URI[{key}.sha256sum] = "{p["checksum"]}"')
    out.append('            "')
    out.append("")
    out.extend(sums)
    return "\n".join(out) + "\n"


def main(argv: list[str]) -> int:
    text = render(LOCK)
    if argv == ["--check"]:
        current = INC.read_text() if INC.exists() else ""
        if current != text:
            print(f"{INC.relative_to(ROOT)} is not Cargo.lock's crates list; "
                  "run tools/yocto-crates.py and commit it", file=sys.stderr)
            return 1
        print(f"{INC.relative_to(ROOT)}: {text.count('crate://')} crates, matches Cargo.lock")
        return 0
    if argv:
        print(__doc__, file=sys.stderr)
        return 64
    INC.parent.mkdir(parents=True, exist_ok=True)
    INC.write_text(text)
    print(f"wrote {INC.relative_to(ROOT)}: {text.count('crate://')} crates")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
