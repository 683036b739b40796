#!/usr/bin/env bash
# Every test of democap: the README's test command and what CI runs.
set -euo pipefail
cd "$(dirname "$0")/.."

tools/setup.sh
echo "== [$SECONDS s] format and lints"
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings
echo "== [$SECONDS s] the core builds for a bare target (no_std, no alloc)"
cargo build -p democap-core --target thumbv7em-none-eabihf --locked
echo "== [$SECONDS s] crate map"
tools/check-deps.sh
echo "== [$SECONDS s] Yocto layer: crates list current, oelint-adv clean"
tools/lint-yocto.sh
echo "== [$SECONDS s] Python: NumPy reference against the golden vectors, a dataset split read by NumPy,"
echo "   the NumPy/OpenCV reference pipeline against the firmware on recorded frames"
cargo run --locked -q -p democap-tools --bin democap-dataset -- \
    --split val --limit-clips 2 --out target/test-datasets --force
cargo run --locked -q -p democap-tools --bin democap-record-frames -- \
    --sets 3 --out target/test-frames
DEMOCAP_DATASET_DIR=target/test-datasets/val DEMOCAP_FRAMES_DIR=target/test-frames \
    .venv/bin/python -m unittest discover -s tools/python -v
echo "== [$SECONDS s] Python: the training code (renderer and T_N against the golden vectors, losses, data checks, resume)"
OMP_NUM_THREADS=2 .venv/bin/python -m unittest discover -s model/tests_py -v
echo "== [$SECONDS s] Rust tests"
cargo test --workspace --locked
echo "== [$SECONDS s] tools/test.sh passed"
