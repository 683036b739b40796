#!/usr/bin/env bash
# The Rust frame and its stages against the Python (NumPy/OpenCV + onnxruntime) reference
# pipeline, on the same recorded simulated frame sets, in one command on one machine:
#   1. democap-record-frames writes 16 frame sets with the firmware's results;
#   2. the Rust bench (tests/benches/frame.rs) times the stages, tract and the whole frame;
#   3. bench_reference.py checks the reference against the firmware's results, times it and
#      prints the side-by-side table of docs/benchmarks.md.
set -euo pipefail
cd "$(dirname "$0")/.."
tools/setup.sh
cargo run --release --locked -q -p democap-tools --bin democap-record-frames -- \
    --sets "${SETS:-16}" --out target/bench-frames
cargo bench --locked -q -p democap-tests --bench frame -- \
    "$PWD/target/bench-frames" "$PWD/target/bench/rust.json"
.venv/bin/python tools/python/bench_reference.py --frames target/bench-frames \
    --out target/bench/python.json --rust target/bench/rust.json
