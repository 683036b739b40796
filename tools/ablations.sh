#!/usr/bin/env bash
# The model card's ablation table (model/README.md, issue #4): the staged markers-to-pose
# network against its ablations and the direct-regression (OML-style) baseline, every one
# trained from scratch on the same train split with the same budget and seed, chosen on the
# val subset, then scored by the project's democap-eval on val and test. Also the loss-weight
# sweep (the JS heatmap weight against the wing weight), scored on val only: it is tuning.
#
#   tools/ablations.sh [STEPS] [JOBS]      # defaults: 600 steps, 2 trainings at a time
#
# A run already at STEPS is not trained again (train.py resumes an unfinished one), so the
# script can be stopped and started. Checkpoints stay in model/runs/ablation/<name>/ (only
# train.log and run.json are committed); predictions and reports go to target/ablation/.
# Scoring uses every EVERY-th sample (default 4) of each split, the same samples for every
# variant (democap-eval score --every); the fp32 checkpoints are run by torch.
#
# MIRROR_P (default 0) is every variant's --mirror-p. The committed table was trained with 0,
# before the mirror augmentation existed; MIRROR_P=0.5 is the shipped recipe's mirror. Runs
# with another MIRROR_P live in their own folders (model/runs/ablation-mirror<P>/,
# target/ablation-mirror<P>/), so a finished run of one recipe is never taken for the other.
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS=${1:-600}
JOBS=${2:-2}
EVERY=${EVERY:-4}
DS=${DS:-target/datasets}
MIRROR_P=${MIRROR_P:-0}
if ! awk -v p="$MIRROR_P" 'BEGIN { exit !(p ~ /^[0-9]*\.?[0-9]+$/ && p >= 0 && p <= 1) }'; then
    echo "ablations: MIRROR_P must be a number in [0, 1], got '$MIRROR_P'" >&2
    exit 64
fi
if awk -v p="$MIRROR_P" 'BEGIN { exit !(p == 0) }'; then
    RUNS=runs/ablation
    OUT=target/ablation
else
    RUNS=runs/ablation-mirror$MIRROR_P
    OUT=target/ablation-mirror$MIRROR_P
fi
for split in train val test; do
    if [ ! -f "$DS/$split/index.json" ]; then
        echo "ablations: $DS/$split is missing; make it with" >&2
        echo "  cargo run --release -p democap-tools --bin democap-dataset -- --split $split" >&2
        exit 66
    fi
done
tools/setup.sh >/dev/null
cargo build -q --release --locked -p democap-tools --bin democap-eval
EVAL=target/release/democap-eval

# name and the flags that make it differ from the full network
variants=(
    "full|"
    "pose-only|--pose-only"
    "one-view|--views 1"
    "no-augment|--no-augment"
    "oml|--arch oml"
    "batchnorm|--norm"
    "pose-only-bn|--pose-only --norm"
    "one-view-bn|--views 1 --norm"
)
tuning=(
    "js-weight-3|--js-weight 3"
    "js-weight-30|--js-weight 30"
)
train_one() {
    local name=${1%%|*} flags=${1#*|}
    # shellcheck disable=SC2086
    (cd model && OMP_NUM_THREADS=1 nice -n 5 ../.venv/bin/python -m democap_model.train \
        --train "../$DS/train" --val "../$DS/val" --out "$RUNS/$name" --width 24 \
        --steps "$STEPS" --lr 1e-3 --val-every $((STEPS > 1 ? STEPS / 2 : 1)) --val-samples 512 --threads 1 \
        --mirror-p "$MIRROR_P" $flags 2>>"$RUNS/$name.stderr")
}
export -f train_one
export DS STEPS MIRROR_P RUNS
mkdir -p "model/$RUNS" "$OUT"
printf '%s\n' "${variants[@]}" "${tuning[@]}" | xargs -P "$JOBS" -I{} bash -c 'train_one "$1"' _ {}

# Predictions of the checkpoints not yet predicted (or trained since), on one split, in one pass.
predict() {
    local split=$1 models=() outs=() n
    shift
    for n in "$@"; do
        if [ ! "$OUT/$n-$split/pred_joints_mm.npy" -nt "model/$RUNS/$n/best.pt" ]; then
            models+=(--model "$RUNS/$n/best.pt")
            outs+=(--out "../$OUT/$n-$split")
        fi
    done
    [ ${#models[@]} -eq 0 ] && return 0
    (cd model && OMP_NUM_THREADS=1 ../.venv/bin/python -m democap_model.predict split \
        --dataset "../$DS/$split" --every "$EVERY" "${models[@]}" "${outs[@]}")
}
names=()
for v in "${variants[@]}"; do names+=("${v%%|*}"); done
tuned=()
for v in "${tuning[@]}"; do tuned+=("${v%%|*}"); done
predict val "${names[@]}" "${tuned[@]}" &
val_pid=$!
predict test "${names[@]}" &
test_pid=$!
wait "$val_pid"
wait "$test_pid"
score() {
    local split=$1 n=$2
    $EVAL score --dataset "$DS/$split" --every "$EVERY" --predictions "$OUT/$n-$split" \
        --name "$n" --json "$OUT/$n-$split.json" >/dev/null
    echo "$OUT/$n-$split.json"
}
reports=()
for split in val test; do
    for n in "${names[@]}"; do reports+=("$(score "$split" "$n")"); done
done
echo "## Ablations and the direct-regression baseline (every ${EVERY}th sample, mirror p = $MIRROR_P)"
$EVAL compare "${reports[@]}"
sweep=("$OUT/full-val.json")
for n in "${tuned[@]}"; do sweep+=("$(score val "$n")"); done
echo "## Loss weights, val only (full: JS weight 10)"
$EVAL compare "${sweep[@]}"
