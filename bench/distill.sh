#!/usr/bin/env bash
# The distillation pilot of docs/data.md ("Distillation: `milsd train --distill`"): the
# climb's step 9 (the W=1 long-lines network `d321 --pieces`, 100 epochs of 1,024
# samples with QAT in the last 10, 2,000 plain scenes, 70 % real, York Urban train with
# its last 10 images held out, seed 42) trained twice by `milsd train`: as it is (the
# control), and with 30 % of its samples photos whose targets are TEACHER's head maps
# with four-view TTA (PHOTOS, the unlabelled set by default, the pseudo-labelled set's
# held-out scenes left out). Then each gets a verifier with the same 10 images held out.
# Each run checkpoints every epoch and on Ctrl-C; rerunning the script resumes it.
#
# Usage: bench/distill.sh TEACHER.milsd [PHOTOS]   (runs in runs/distill/)
# Score: bench/photos.sh - control=runs/distill/control/with-verifier.milsd \
#            distilled=runs/distill/student/with-verifier.milsd
set -euo pipefail
cd "$(dirname "$0")/.."
teacher=${1:-}
photos=${2:-../shared/data/unlabelled}
[ -f "$teacher" ] || { echo "usage: $0 TEACHER.milsd [PHOTOS]" >&2; exit 2; }
york=../shared/data/york-urban
# A build with the training stack (cargo build --release -p milsd-cli --features train).
bin=${MILSD_BIN:-target/release/milsd}
recipe=(--york "$york" --heldout 10 --arch d321 --pieces --epochs 100 --epoch-samples 1024
    --qat-epochs 10 --synth 2000 --real-fraction 0.7 --seed 42)
distill=(--distill "$photos" --teacher "$teacher" --teacher-tta --distill-fraction 0.3
    --distill-heldout Kitchen_ --distill-heldout campus_sun --distill-heldout Seq05VD)
train() { # NAME [OPTIONS…]
    local out=runs/distill/$1 run=runs/distill/$1/train
    shift
    mkdir -p "$out"
    if [ ! -f "$run/model.milsd" ]; then
        if [ -f "$run/config.json" ]; then
            "$bin" train --out "$run" --resume >>"$out/train.log" 2>&1
        else
            "$bin" train "${recipe[@]}" "$@" --out "$run" >>"$out/train.log" 2>&1
        fi
        # Stopped early (Ctrl-C) it exits 0 without its model: no verifier for it.
        [ -f "$run/model.milsd" ] || { echo "$run stopped before its end; rerun to resume" >&2; exit 1; }
    fi
    [ -f "$out/with-verifier.milsd" ] ||
        "$bin" train-verifier --model "$run/model.milsd" --york "$york" --heldout 10 \
            --out "$out/with-verifier.milsd" >>"$out/verifier.log" 2>&1
}
train control
train student "${distill[@]}"
echo "done: bench/photos.sh - control=runs/distill/control/with-verifier.milsd distilled=runs/distill/student/with-verifier.milsd"
