#!/usr/bin/env bash
# What each new data source does alone, at W=1 under the budget of the long-lines
# ablation (80 epochs of 1,024 samples, seed 42, the last 10 York Urban train images held
# out, 70 % real samples): runs/long-lines/paper is the control (York Urban + 3,000 plain
# synthetic scenes); `textured` swaps half of the scenes for textured ones; `pseudo`
# draws 60 % of the real samples from the pseudo-labelled photos. Scored by
# bench/photos.sh on the held-out images only. Resumable.
#
# Usage: bench/data_ablation.sh PSEUDO_DIR TEXTURE_PHOTOS
set -euo pipefail
cd "$(dirname "$0")/.."
pseudo=$1
textures=$2
york=../shared/data/york-urban
# A build with the training stack (cargo build --release -p milsd-cli --features train).
bin=${MILSD_BIN:-target/release/milsd}
out=runs/data-ablation
mkdir -p "$out"
common=(--york "$york" --heldout 10 --epochs 80 --qat-epochs 8 --real-fraction 0.7 --seed 42)
train() {
    local name=$1; shift
    local run=$out/$name resume=()
    [ -f "$run/model.milsd" ] && return
    [ -f "$run/config.json" ] && resume=(--resume)
    "$bin" train "${common[@]}" "$@" --out "$run" "${resume[@]}" >"$out/$name.log" 2>&1
}
train textured --synth 1500 --textured 1500 --synth-textures "$textures" &
first=$!
train pseudo --synth 3000 --pseudo "$pseudo" --pseudo-fraction 0.6 &
second=$!
# Either run failing fails the script (its log says why).
wait "$first"
wait "$second"
bench/photos.sh "$pseudo" control=runs/long-lines/paper/model.milsd \
    textured=$out/textured/model.milsd pseudo=$out/pseudo/model.milsd
