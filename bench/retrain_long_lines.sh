#!/usr/bin/env bash
# The retrains of docs/data.md ("Photos in the long-lines recipe"): the long-lines
# network (`--arch d321 --pieces`) in one cosine cycle on York Urban train (the last 10
# images held out for model selection, never York Urban test), 3,000 plain scenes, 70 %
# real samples and, when PSEUDO_DIR is given, its photos' lines of agreement >= 0.6 as
# 30 % of the real samples; QAT in the last 8 epochs; then the LoI verifier with the same
# images held out. W=1: 250 epochs of 1,024 samples (256,000), W=4: 300 (307,200).
# With TEACHER=MODEL.milsd in the environment, 30 % of the samples are the unlabelled
# photos with that model's head maps (four-view TTA) as targets, the pseudo-labelled
# set's held-out scenes left out (`milsd train --distill`, rule D of docs/data.md).
# The run checkpoints every epoch and on Ctrl-C: rerunning the script resumes it
# (across working sessions, with bench/carry.sh).
#
# Usage: [TEACHER=MODEL] bench/retrain_long_lines.sh WIDTH [PSEUDO_DIR]
#        (runs in runs/long-wWIDTH/; with PSEUDO_DIR in runs/long-wWIDTH-photos/, with
#        TEACHER in runs/long-wWIDTH-distill/)
set -euo pipefail
cd "$(dirname "$0")/.."
width=${1:-}
pseudo=${2:-}
teacher=${TEACHER:-}
york=../shared/data/york-urban
# A build with the training stack (cargo build --release -p milsd-cli --features train).
bin=${MILSD_BIN:-target/release/milsd}
case $width in
1) epochs=250 ;;
4) epochs=300 ;;
*) echo "usage: $0 1|4 [PSEUDO_DIR]" >&2; exit 2 ;;
esac
[ -z "$teacher" ] || [ -f "$teacher" ] || { echo "TEACHER: no such model: $teacher" >&2; exit 2; }
out=runs/long-w$width${pseudo:+-photos}${teacher:+-distill}
run=$out/train
mkdir -p "$out"
args=(--york "$york" --heldout 10 --width "$width" --arch d321 --pieces --epochs "$epochs"
    --qat-epochs 8 --synth 3000 --real-fraction 0.7 --seed 42 --out "$run")
if [ -n "$pseudo" ]; then
    args+=(--pseudo "$pseudo" --pseudo-min-score 0.6 --pseudo-fraction 0.3)
fi
if [ -n "$teacher" ]; then
    args+=(--distill ../shared/data/unlabelled --teacher "$teacher" --teacher-tta --distill-fraction 0.3
        --distill-heldout Kitchen_ --distill-heldout campus_sun --distill-heldout Seq05VD)
fi
if [ ! -f "$run/model.milsd" ]; then
    resume=()
    [ -f "$run/config.json" ] && resume=(--resume)
    "$bin" train "${args[@]}" "${resume[@]}" >>"$out/train.log" 2>&1
    # Stopped early (Ctrl-C) it exits 0 without its model: no verifier for an unfinished run.
    [ -f "$run/model.milsd" ] || { echo "$run stopped before its end; rerun to resume" >&2; exit 1; }
fi
[ -f "$out/with-verifier.milsd" ] ||
    "$bin" train-verifier --model "$run/model.milsd" --york "$york" --heldout 10 \
        --out "$out/with-verifier.milsd" >>"$out/verifier.log" 2>&1
