#!/usr/bin/env bash
# What each new data source does, at W=1 under the budget of the long-lines ablation
# (80 epochs of 1,024 samples, seed 42, the last 10 York Urban train images held out,
# 70 % real samples): runs/long-lines/paper is the control (York Urban + 3,000 plain
# synthetic scenes); `textured` swaps half of the scenes for textured ones; `pseudo`
# draws 60 % of the real samples from the pseudo-labelled photos; `pseudo-hi` the same
# with only their lines of agreement >= 0.6; `pseudo-hi-doubtful` that, with no center
# loss near what LSD finds in a sample beyond its labels (--ignore-doubtful). Then the
# pretraining question: the control and `pseudo-hi`, each fine-tuned 40 more epochs on
# York Urban + scenes alone (seed 43). Scored by bench/photos.sh on the held-out images
# only. Resumable.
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
common=(--york "$york" --heldout 10 --real-fraction 0.7 --qat-epochs 8)
train() {
    local name=$1; shift
    local run=$out/$name resume=()
    [ -f "$run/model.milsd" ] && return
    [ -f "$run/config.json" ] && resume=(--resume)
    "$bin" train "${common[@]}" "$@" --out "$run" "${resume[@]}" >"$out/$name.log" 2>&1
    # A run stopped early (Ctrl-C) exits 0 without its model: fail, so that no
    # fine-tuning starts from an unfinished run.
    [ -f "$run/model.milsd" ] || { echo "$name stopped before its end; rerun to resume" >&2; exit 1; }
}
# Two at a time (one per core); either run failing fails the script (its log says why).
scratch=(--epochs 80 --seed 42 --synth 3000)
hi=(--pseudo "$pseudo" --pseudo-min-score 0.6 --pseudo-fraction 0.6)
train textured --epochs 80 --seed 42 --synth 1500 --textured 1500 --synth-textures "$textures" &
first=$!
train pseudo "${scratch[@]}" --pseudo "$pseudo" --pseudo-fraction 0.6 &
second=$!
wait "$first"
wait "$second"
train pseudo-hi "${scratch[@]}" "${hi[@]}" &
first=$!
train pseudo-hi-doubtful "${scratch[@]}" "${hi[@]}" --ignore-doubtful &
second=$!
wait "$first"
wait "$second"
finetune=(--epochs 40 --seed 43 --synth 3000)
train finetune-control "${finetune[@]}" --init runs/long-lines/paper &
first=$!
train finetune-pseudo-hi "${finetune[@]}" --init "$out/pseudo-hi" &
second=$!
wait "$first"
wait "$second"
runs=(control=runs/long-lines/paper/model.milsd)
for name in textured pseudo pseudo-hi pseudo-hi-doubtful finetune-control finetune-pseudo-hi; do
    runs+=("$name=$out/$name/model.milsd")
done
bench/photos.sh "$pseudo" "${runs[@]}"
