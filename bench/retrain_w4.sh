#!/usr/bin/env bash
# The W=4 retrain on the recipe docs/data.md chose at W=1: pretraining with the
# pseudo-labelled photos (their lines of agreement >= 0.6, 60 % of the real samples),
# then a second cosine cycle on York Urban train and plain synthetic scenes alone, then
# the LoI verifier. 60 + 80 epochs of 1,024 samples (143,360 in all), batch 16, the last
# 10 York Urban train images held out for model selection (bench/photos.sh), never York
# Urban test. Each stage checkpoints every epoch, so rerunning the script resumes it.
#
# Usage: bench/retrain_w4.sh PSEUDO_DIR   (runs in runs/w4-photos/)
set -euo pipefail
cd "$(dirname "$0")/.."
pseudo=$1
york=../shared/data/york-urban
# A build with the training stack (cargo build --release -p milsd-cli --features train).
bin=${MILSD_BIN:-target/release/milsd}
out=runs/w4-photos
mkdir -p "$out"
common=(--york "$york" --heldout 10 --width 4 --real-fraction 0.7 --synth 3000)
train() {
    local name=$1; shift
    local run=$out/$name resume=()
    [ -f "$run/model.milsd" ] && return
    [ -f "$run/config.json" ] && resume=(--resume)
    "$bin" train "${common[@]}" "$@" --out "$run" "${resume[@]}" >>"$out/$name.log" 2>&1
    # A stage stopped early (Ctrl-C, --max-steps) exits 0 without its model: stop here,
    # so that the next stage never starts from an unfinished one.
    [ -f "$run/model.milsd" ] || { echo "$name stopped before its end; rerun to resume" >&2; exit 1; }
}
train pretrain --epochs 60 --qat-epochs 0 --seed 42 \
    --pseudo "$pseudo" --pseudo-min-score 0.6 --pseudo-fraction 0.6
train finetune --epochs 80 --qat-epochs 8 --seed 43 --init "$out/pretrain"
[ -f "$out/with-verifier.milsd" ] ||
    "$bin" train-verifier --model "$out/finetune/model.milsd" --york "$york" --heldout 10 \
        --out "$out/with-verifier.milsd" >>"$out/verifier.log" 2>&1
