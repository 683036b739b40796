#!/usr/bin/env bash
# The Yocto layer's checks (run by tools/test.sh): its crates list is Cargo.lock's, and
# oelint-adv (PyPI, pinned in tools/python/requirements.txt) finds nothing in its recipes, and
# its kas file is valid for the pinned kas (tools/check-kas.py).
#
# Rules switched off, and why:
# - oelint.vars.homepageping: HOMEPAGE is the repository's placeholder address (and the
#   check needs the network);
# - oelint.vars.srcurifile: the in-tree build's source is the checkout itself (file://), first
#   in SRC_URI on purpose;
# - oelint.var.bbclassextend: democap is a service for the target, with no native variant;
# - oelint.var.suggestedvar.CVE_PRODUCT: an image has no CVE product (the democap recipe sets
#   its own).
set -euo pipefail
cd "$(dirname "$0")/.."
.venv/bin/python tools/yocto-crates.py --check
.venv/bin/python tools/check-kas.py
cd yocto/meta-democap
out=$(../../.venv/bin/python -m oelint_adv --quiet --release wrynose --relpaths --jobs 1 \
    --suppress oelint.vars.homepageping \
    --suppress oelint.vars.srcurifile \
    --suppress oelint.var.bbclassextend \
    --suppress oelint.var.suggestedvar.CVE_PRODUCT \
    recipes-*/*/*.bb 2>&1) || true
if [ -n "$out" ]; then
    echo "$out"
    echo "lint-yocto: oelint-adv findings above" >&2
    exit 1
fi
echo "lint-yocto: meta-democap lints clean (oelint-adv, release wrynose)"
