#!/usr/bin/env bash
# Model selection for the models retrained on real photographs (docs/data.md): each
# model, one view and with --tta --verify (--tta alone without a verifier section), on
# the held-out images only:
#   - the last 10 images of York Urban's train split (`milsd train --heldout 10`), both
#     label sets, with the per-length recall;
#   - the held-out scenes of a pseudo-labelled set (its heldout.json: LSD under
#     homographic adaptation, so this measures agreement with the teacher, not truth),
#     unless PSEUDO_DIR is "-".
# York Urban test is not used here: it is reported once per shipped model
# (bench/stages.sh).
#
# Usage: bench/photos.sh PSEUDO_DIR|- NAME=MODEL…   (results in runs/photos-eval/NAME-*.json)
set -euo pipefail
cd "$(dirname "$0")/.."
pseudo=$1
shift
york=../shared/data/york-urban
bin=${MILSD_BIN:-target/release/milsd}
out=runs/photos-eval
mkdir -p "$out"
python3 -c 'import json,sys; s=json.load(open(sys.argv[1])); json.dump(s["train"][-10:], open(sys.argv[2], "w"))' \
    "$york/split.json" "$out/york-heldout.json"
if [ "$pseudo" != - ]; then
    python3 -c 'import json,sys; json.dump([e["filename"] for e in json.load(open(sys.argv[1]))], open(sys.argv[2], "w"))' \
        "$pseudo/heldout.json" "$out/pseudo-heldout.json"
    pseudo_images=$(python3 -c 'import json,sys; print(" ".join(sys.argv[2] + "/images/" + f for f in json.load(open(sys.argv[1]))))' \
        "$out/pseudo-heldout.json" "$pseudo")
fi
york_images=$(python3 -c 'import json,sys; print(" ".join(sys.argv[2] + "/images/" + f for f in json.load(open(sys.argv[1]))))' \
    "$out/york-heldout.json" "$york")
names=()
for spec in "$@"; do
    name=${spec%%=*}
    model=${spec#*=}
    # "full": TTA and the verifier, or TTA alone for a model without a verifier section.
    full=(--tta --verify)
    first=${york_images%% *}
    "$bin" detect "$first" --model "$model" --verify >/dev/null 2>&1 || full=(--tta)
    for mode in plain full; do
        flags=(); if [ "$mode" = full ]; then flags=("${full[@]}"); fi
        tag=$name-$mode
        # shellcheck disable=SC2086
        "$bin" detect $york_images --model "$model" "${flags[@]}" --format lcnn --out "$out/$tag-york.json" --force >/dev/null
        for gt in manhattan line-segment; do
            "$bin" eval --gt "$york/$gt.json" --pred "$out/$tag-york.json" --subset "$out/york-heldout.json" \
                --by-length --json >"$out/$tag-york-$gt.eval.json"
        done
        rm -f "$out/$tag-pseudo.eval.json"
        if [ "$pseudo" != - ]; then
            # shellcheck disable=SC2086
            "$bin" detect $pseudo_images --model "$model" "${flags[@]}" --format lcnn --out "$out/$tag-pseudo.json" --force >/dev/null
            "$bin" eval --gt "$pseudo/heldout.json" --pred "$out/$tag-pseudo.json" --json >"$out/$tag-pseudo.eval.json"
        fi
        names+=("$tag")
    done
done
python3 - "$out" "${names[@]}" <<'PY'
import json, os, sys
out, names = sys.argv[1], sys.argv[2:]
f = lambda r: "%.1f / %.1f / %.1f" % (r["sAP5"], r["sAP10"], r["sAP15"])
print("| model | York held-out Manhattan | York held-out dense | recall [17,32) / [32,inf), Manhattan | pseudo held-out (teacher agreement) |")
print("|---|---|---|---|---|")
for n in names:
    m = json.load(open(f"{out}/{n}-york-manhattan.eval.json"))
    d = json.load(open(f"{out}/{n}-york-line-segment.eval.json"))
    p = f"{out}/{n}-pseudo.eval.json"
    p = f(json.load(open(p))) if os.path.exists(p) else "–"
    rec = " / ".join("%.0f %%" % (100 * b["recall"][1]) for b in m["by_length"][2:])
    print(f"| {n} | {f(m)} | {f(d)} | {rec} | {p} |")
PY
