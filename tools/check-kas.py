#!/usr/bin/env python3
"""Validates meta-democap's kas files against the schema of the pinned kas release.

kas itself needs the git servers to do anything more, so this is the check that can run
here: every key, layer value and revision field must be one kas accepts, the header version
must be one it reads, every remote repository must name a tag, commit or branch, and one
that names only a branch is listed (it is not pinned).
"""
import json
import pathlib
import sys

import jsonschema
import kas
import yaml
from kas import __compatible_file_version__, __file_version__

ROOT = pathlib.Path(__file__).resolve().parent.parent
KAS_DIR = ROOT / "yocto" / "meta-democap" / "kas"


def check(path: pathlib.Path, schema: dict) -> list[str]:
    problems = []
    try:
        config = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        return [f"{path}: not YAML: {err}"]
    try:
        jsonschema.validate(config, schema)
    except jsonschema.ValidationError as err:
        where = "/".join(str(p) for p in err.absolute_path) or "(top)"
        return [f"{path}: {where}: {err.message}"]
    version = config["header"]["version"]
    if not __compatible_file_version__ <= version <= __file_version__:
        problems.append(f"{path}: header version {version} is not one kas {kas.__version__} reads")
    for name, repo in (config.get("repos") or {}).items():
        if not repo or "url" not in repo:
            continue
        if not any(k in repo for k in ("commit", "tag", "branch")):
            problems.append(f"{path}: repository {name} names no commit, tag or branch")
        elif not any(k in repo for k in ("commit", "tag")):
            print(f"check-kas: {path.name}: {name} follows branch {repo['branch']} (not pinned)")
    return problems


def main() -> int:
    schema_path = pathlib.Path(kas.__file__).parent / "schema-kas.json"
    schema = json.loads(schema_path.read_text())
    files = sorted(KAS_DIR.glob("*.yml"))
    if not files:
        print(f"check-kas: no kas file in {KAS_DIR}", file=sys.stderr)
        return 1
    problems = [p for f in files for p in check(f, schema)]
    for p in problems:
        print(f"check-kas: {p}", file=sys.stderr)
    if problems:
        return 1
    print(f"check-kas: {len(files)} kas file(s) valid for kas {kas.__version__}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
