#!/usr/bin/env bash
# The MiLSD stage table on York Urban test (sAP5/10/15, Manhattan and dense GT):
# without sub-pixel, sub-pixel decode, + TTA, + LoI, LoI alone, and the oracle of the
# final candidate set. Usage: bench/stages.sh [MODEL] (default: the embedded model).
set -euo pipefail
cd "$(dirname "$0")/.."
york=../shared/data/york-urban
bin=${MILSD_BIN:-target/release/milsd}
model=()
if [ $# -ge 1 ]; then model=(--model "$1"); fi
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
row() {
    local name=$1 oracle=$2; shift 2
    "$bin" detect "$york/images" "${model[@]}" "$@" --format lcnn --out "$tmp/p.json" --force >/dev/null
    local line="| $name"
    for gt in manhattan line-segment; do
        local r
        r=$("$bin" eval --gt "$york/$gt.json" --pred "$tmp/p.json" --subset "$york/split.json:test" --json $oracle)
        line+=" | $(echo "$r" | python3 -c 'import json,sys; r=json.load(sys.stdin); print("%.1f / %.1f / %.1f" % (r["sAP5"], r["sAP10"], r["sAP15"]))')"
    done
    echo "$line |"
}
echo "| stage | Manhattan GT sAP5 / 10 / 15 | dense GT sAP5 / 10 / 15 |"
echo "|---|---|---|"
row "centre-cell decode (no sub-pixel)" "" --no-subpixel
row "sub-pixel decode" ""
row "+ TTA (4 views)" "" --tta
row "+ LoI verifier (no TTA)" "" --verify
row "+ TTA + LoI (MiLSD)" "" --tta --verify
row "oracle of the TTA candidates" "--oracle" --tta
