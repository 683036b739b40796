#!/usr/bin/env bash
# Scores the shipped models with the project's eval tool (docs/accuracy.md, model/README.md):
# int8 and fp32 on Bandai val and test and on the SFU real-placement set, and int8 on test
# with only 3 and 2 of the 4 cameras (drawn per sample, and lost for each whole clip as the
# box meets a lost camera: `--lose clip`), and int8 on every 16th sample of the train split itself
# (how well the model fits what it was trained on), each also after the box's refinement with
# the cameras' rays. Needs the dataset splits in target/datasets (made by
# democap-dataset). Writes predictions and JSON reports under target/eval/ and prints the
# comparison table.
set -euo pipefail
cd "$(dirname "$0")/.."
tools/setup.sh >/dev/null
DS=${DS:-target/datasets}
OUT=target/eval
mkdir -p "$OUT"
cargo build -q --release --locked -p democap-tools --bin democap-eval
EVAL=target/release/democap-eval
py() { (cd model && OMP_NUM_THREADS=1 ../.venv/bin/python -m democap_model.predict "$@"); }
reports=()
pids=()
for split in val test sfu; do
    py split --dataset "../$DS/$split" --model democap-int8.onnx --out "../$OUT/int8-$split" \
        --model democap-fp32.onnx --out "../$OUT/fp32-$split" &
    pids+=($!)
done
for cams in 3 2; do
    py split --dataset "../$DS/test" --cameras "$cams" --model democap-int8.onnx \
        --out "../$OUT/int8-test-${cams}cams" &
    pids+=($!)
    py split --dataset "../$DS/test" --cameras "$cams" --lose clip --model democap-int8.onnx \
        --out "../$OUT/int8-test-${cams}cams-clip" &
    pids+=($!)
done
py split --dataset "../$DS/train" --every 16 --model democap-int8.onnx \
    --out "../$OUT/int8-train-every16" &
pids+=($!)
for p in "${pids[@]}"; do wait "$p"; done   # a failed prediction stops the script
for split in val test sfu; do
    for p in int8 fp32; do
        $EVAL score --dataset "$DS/$split" --predictions "$OUT/$p-$split" --name "$p" \
            --json "$OUT/$p-$split.json" >/dev/null
        reports+=("$OUT/$p-$split.json")
    done
done
for cams in 3 2; do
    $EVAL score --dataset "$DS/test" --predictions "$OUT/int8-test-${cams}cams" \
        --name "int8, $cams of 4 cameras" --json "$OUT/int8-test-${cams}cams.json" >/dev/null
    reports+=("$OUT/int8-test-${cams}cams.json")
    $EVAL score --dataset "$DS/test" --predictions "$OUT/int8-test-${cams}cams-clip" \
        --name "int8, $cams of 4 cameras, lost for each whole clip" \
        --json "$OUT/int8-test-${cams}cams-clip.json" >/dev/null
    reports+=("$OUT/int8-test-${cams}cams-clip.json")
done
$EVAL score --dataset "$DS/train" --every 16 --predictions "$OUT/int8-train-every16" \
    --name "int8, on its training data" --json "$OUT/int8-train-every16.json" >/dev/null
reports+=("$OUT/int8-train-every16.json")
# The box's refinement with the cameras' rays (democap_core::refine) on each of the same
# predictions: what `democap run` sends (model/README.md, "Refinement with the cameras' rays").
refined() {   # split, predictions name, name in the table, [every]
    local every=${4:-1}
    $EVAL refine --dataset "$DS/$1" --predictions "$OUT/$2" --out "$OUT/$2-refined" \
        --every "$every" 2>/dev/null
    $EVAL score --dataset "$DS/$1" --predictions "$OUT/$2-refined" --every "$every" \
        --name "$3, refined" --json "$OUT/$2-refined.json" >/dev/null
    reports+=("$OUT/$2-refined.json")
}
for split in val test sfu; do
    for p in int8 fp32; do refined "$split" "$p-$split" "$p"; done
done
for cams in 3 2; do
    refined test "int8-test-${cams}cams" "int8, $cams of 4 cameras"
    refined test "int8-test-${cams}cams-clip" "int8, $cams of 4 cameras, lost for each whole clip"
done
refined train int8-train-every16 "int8, on its training data" 16
$EVAL compare "${reports[@]}"
