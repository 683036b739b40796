#!/usr/bin/env bash
# Installs what the build and the tests need on a fresh machine. Idempotent and quick when
# everything is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

# The bare target that proves the core is no_std.
if ! rustup target list --installed | grep -qx thumbv7em-none-eabihf; then
    rustup target add thumbv7em-none-eabihf
fi
rustup component list --installed | grep -q '^clippy' || rustup component add clippy
rustup component list --installed | grep -q '^rustfmt' || rustup component add rustfmt

# libclang and the kernel's V4L2 headers for the v4l crate's bindgen (board crate); rusb
# builds its libusb from source with the C compiler.
if ! ls /usr/lib/llvm-*/lib/libclang.so* /usr/lib/*/libclang*.so* >/dev/null 2>&1 \
    || [ ! -f /usr/include/linux/videodev2.h ]; then
    apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q libclang-dev linux-libc-dev >/dev/null
fi

# Python for the golden-vector check of the NumPy reference and the independent readers of
# the recorder's exports (tools/python/requirements.txt).
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
# pip by the environment's own path (.venv may be a link to it, .ci/run's cache): what pip
# installs then names that path, not this clone's.
py=$(cd .venv && pwd -P)/bin/python
if ! .venv/bin/python -c 'import numpy, ezc3d, bvh, cv2, oelint_adv' 2>/dev/null; then
    "$py" -m pip install --quiet --disable-pip-version-check \
        -r tools/python/requirements.txt
fi
# The training code and the onnxruntime side of the model checks (model/requirements.txt;
# PyPI's torch brings its CUDA runtime wheels, about 5 GB, once).
if ! .venv/bin/python -c 'import torch, onnx, onnxruntime, tqdm' 2>/dev/null; then
    "$py" -m pip install --quiet --disable-pip-version-check \
        -r model/requirements.txt
fi
