#!/usr/bin/env bash
# The long-lines ablation at W=1 (docs/long-lines.md): the paper's network against the
# dilated backbones and piece targets, each trained on the same number of samples from
# York Urban train (the last 10 images of its split held out) and synthetic scenes, then
# scored on the held-out images, both label sets, with the per-length recall. York
# Urban test is not used here: it is reported once, for the shipped model
# (bench/stages.sh). Resumable: a finished run is scored again, an unfinished one
# continues.
#
# Usage: bench/long_lines.sh [EPOCHS] [VARIANT…]   (default: 80 epochs of 1,024 samples;
#        paper d321 d521 d321-pieces). A variant is an --arch, with "-pieces" for piece
#        targets (--pieces). Runs go to runs/long-lines/VARIANT.
set -euo pipefail
cd "$(dirname "$0")/.."
epochs=${1:-80}
shift || true
archs=("${@:-paper d321 d521 d321-pieces}")
read -r -a archs <<<"${archs[*]}"
york=../shared/data/york-urban
bin=${MILSD_BIN:-target/release/milsd}
out=runs/long-lines
mkdir -p "$out"
# The held-out images: `milsd train --heldout 10` keeps the last 10 train images of the split.
python3 -c 'import json,sys; s=json.load(open(sys.argv[1])); json.dump(s["train"][-10:], open(sys.argv[2], "w"))' \
    "$york/split.json" "$out/heldout.json"
for arch in "${archs[@]}"; do
    run=$out/$arch
    if [ ! -f "$run/model.milsd" ]; then
        resume=()
        if [ -f "$run/config.json" ]; then resume=(--resume); fi
        pieces=(); if [ "${arch%-pieces}" != "$arch" ]; then pieces=(--pieces); fi
        "$bin" train --york "$york" --heldout 10 --arch "${arch%-pieces}" "${pieces[@]}" --epochs "$epochs" \
            --qat-epochs 8 --synth 3000 --real-fraction 0.7 --seed 42 --out "$run" "${resume[@]}"
    fi
    "$bin" detect "$york/images" --model "$run/model.milsd" --format lcnn --out "$run/pred.json" --force >/dev/null
    for gt in manhattan line-segment; do
        "$bin" eval --gt "$york/$gt.json" --pred "$run/pred.json" --subset "$out/heldout.json" --by-length \
            --json >"$run/eval-heldout-$gt.json"
    done
    "$bin" memory "$run/model.milsd" --json >"$run/memory.json"
done
python3 - "$out" "${archs[@]}" <<'PY'
import json, sys
out, archs = sys.argv[1], sys.argv[2:]
for subset in ["heldout"]:
    print(f"\n{subset}: sAP5/10/15 Manhattan | dense; recall at 10 (top 300) per GT length, Manhattan")
    print("| arch | Manhattan sAP5/10/15 | dense sAP5/10/15 | [0,8) | [8,17) | [17,32) | [32,inf) |")
    print("|---|---|---|---|---|---|---|")
    for a in archs:
        m = json.load(open(f"{out}/{a}/eval-{subset}-manhattan.json"))
        d = json.load(open(f"{out}/{a}/eval-{subset}-line-segment.json"))
        f = lambda r: "%.1f / %.1f / %.1f" % (r["sAP5"], r["sAP10"], r["sAP15"])
        rec = " | ".join("%.0f %%" % (100 * b["recall"][1]) for b in m["by_length"])
        print(f"| {a} | {f(m)} | {f(d)} | {rec} |")
PY
