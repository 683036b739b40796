#!/usr/bin/env bash
# The whole loop scored on a Bandai split (docs/accuracy.md, "The whole loop"): for each clip,
# `democap run --lockstep --motion CLIP --motion-index K` plays it on the image-level simulated
# rig as democap-dataset places it in the split, through detection, fusion, the model and the
# refinement, every frame set solved in order, and ends with its error against the
# simulator's truth; tools/python/loop_eval.py weighs the clips by frame sets and writes JSON.
#
#   tools/loop-eval.sh [--split val|test] [--every K] [--fps HZ] [--lose clip] [-- more democap run arguments]
#
# `--lose clip` plays each clip with one camera gone from its first frame set (`--sim-fault
# camN:stall@0`), the camera `democap_model.predict --cameras 3 --lose clip` drops for it.
# e.g. `tools/loop-eval.sh --split val -- --model model/democap-fp32.onnx`. `--fps 90` runs
# the default rig at 90 Hz (board/sim/rigs/cross4.toml with its rate changed, written to
# target/eval/) on the split sampled at 90 Hz (target/datasets-90). Writes
# target/eval/loop-<split>[-<fps>hz][-every<K>].json (OUT= overrides). Makes the split's
# index with democap-dataset when it is not there.
set -euo pipefail
cd "$(dirname "$0")/.."
split=val
every=1
fps=30
lose=none
while [ $# -gt 0 ]; do
    case "$1" in
        --split) split=$2; shift 2 ;;
        --every) every=$2; shift 2 ;;
        --fps) fps=$2; shift 2 ;;
        --lose) lose=$2; shift 2 ;;
        --) shift; break ;;
        *) echo "loop-eval.sh: unknown argument $1 (--split S, --every K, --fps HZ, --lose clip, -- run args)" >&2; exit 64 ;;
    esac
done
case "$split" in
    train|val|test) ;;
    *) echo "loop-eval.sh: --split $split: a Bandai split (train, val, test)" >&2; exit 64 ;;
esac
case "$fps" in
    ''|*[!0-9]*) echo "loop-eval.sh: --fps $fps: a whole number of Hz" >&2; exit 64 ;;
esac
suffix=""
rig=()
if [ "$fps" = 30 ]; then
    DS=${DS:-target/datasets}
else
    DS=${DS:-target/datasets-$fps}
    suffix="-${fps}hz"
    mkdir -p target/eval
    sed "s/^frame_rate_hz = .*/frame_rate_hz = $fps/" board/sim/rigs/cross4.toml \
        > "target/eval/rig-${fps}hz.toml"
    rig=(--rig "target/eval/rig-${fps}hz.toml")
fi
[ "$lose" = clip ] && suffix="$suffix-3cams-clip"
[ "$every" != 1 ] && suffix="$suffix-every$every"
OUT=${OUT:-target/eval/loop-$split$suffix.json}
cargo build -q --release --locked -p democap -p democap-tools --bin democap --bin democap-dataset
if [ ! -f "$DS/$split/index.json" ]; then
    target/release/democap-dataset --split "$split" --fps "$fps" --out "$DS"
fi
tools/setup.sh >/dev/null
exec .venv/bin/python tools/python/loop_eval.py --democap target/release/democap --dataset "$DS/$split" \
    --data ../shared/data --every "$every" --rig-fps "$fps" --lose "$lose" --out "$OUT" -- "${rig[@]}" "$@"
