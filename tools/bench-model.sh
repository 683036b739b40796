#!/usr/bin/env bash
# The model in tract (fp32, int8) and in onnxruntime (fp32, int8), same fixture inputs, one
# thread each, one after the other in one run on this machine (docs/benchmarks.md).
#   tools/bench-model.sh [MODEL.onnx ...]   (default: the shipped fp32 and int8 models)
set -euo pipefail
cd "$(dirname "$0")/.."
tools/setup.sh >/dev/null
if [ "$#" -eq 0 ]; then
    set -- model/democap-fp32.onnx model/democap-int8.onnx
fi
models=()
for m in "$@"; do
    models+=("$(realpath "$m")")
done
cargo bench -q --locked -p democap-model --bench tract -- "${models[@]}" 2>/dev/null
(cd model && OMP_NUM_THREADS=1 ../.venv/bin/python -m democap_model.bench "${models[@]}" | tail -n +3)
