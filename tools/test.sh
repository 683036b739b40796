#!/usr/bin/env bash
# Every test of democap: the README's test command and what CI runs.
set -euo pipefail
cd "$(dirname "$0")/.."

tools/setup.sh
echo "== format and lints"
cargo fmt --all --check
cargo clippy --workspace --all-targets --locked -- -D warnings
echo "== the core builds for a bare target (no_std, no alloc)"
cargo build -p democap-core --target thumbv7em-none-eabihf --locked
echo "== crate map"
tools/check-deps.sh
echo "== NumPy reference against the golden vectors"
.venv/bin/python -m unittest discover -s tools/python -v
echo "== Rust tests"
cargo test --workspace --locked
