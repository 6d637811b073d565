#!/usr/bin/env bash
# The classical baselines of docs/baselines.md in one run: OpenCV LSD (advanced refine,
# and OpenCV's default standard refine), EDLines, FLD and pytlsd beside the Rust LSD
# (`milsd detect --method lsd`) and the default MiLSD model, on York Urban test (both
# label sets) and the four Wireframe sample images (sAP5/10/15, 128² space), and the
# time per 640x480 York frame on one thread (detection on the decoded gray image, and
# end to end from the JPEG file). Needs: pip install opencv-contrib-python-headless pytlsd
set -euo pipefail
cd "$(dirname "$0")/.."
york=../shared/data/york-urban
wf=../shared/data/wireframe-sample
bin=${MILSD_BIN:-target/release/milsd}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
sap() { # GT PRED [SUBSET]
    local args=(--gt "$1" --pred "$2" --json)
    if [ $# -ge 3 ]; then args+=(--subset "$3"); fi
    "$bin" eval "${args[@]}" | python3 -c 'import json,sys; r=json.load(sys.stdin); print("%.1f / %.1f / %.1f" % (r["sAP5"], r["sAP10"], r["sAP15"]))'
}
frames=$(ls "$york"/images/*.jpg | head -8)
echo "| detector | ranked by | York Manhattan | York dense | Wireframe sample (4) | ms/frame, gray image | ms/frame, from the file |"
echo "|---|---|---|---|---|---|---|"
for name in lsd-adv lsd-std edlines fld pytlsd; do
    python3 bench/baselines.py predict "$name" "$york/images" "$tmp/y.json"
    python3 bench/baselines.py predict "$name" "$wf/images" "$tmp/w.json"
    t=$(python3 bench/baselines.py time "$name" $frames)
    rank=length; if [ "$name" = lsd-adv ]; then rank="-log NFA"; fi
    echo "| $name | $rank | $(sap "$york/manhattan.json" "$tmp/y.json" "$york/split.json:test") | $(sap "$york/line-segment.json" "$tmp/y.json" "$york/split.json:test") | $(sap "$wf/train.json" "$tmp/w.json") | $(echo "$t" | sed 's/detect_ms=\([0-9.]*\).*/\1/') | $(echo "$t" | sed 's/.*end_to_end_ms=//') |"
done
b=$("$bin" bench $frames --iters 10)
# "NAME … 12.34 ms…" lines of `milsd bench`: the first number after the label.
ms() { echo "$b" | python3 -c 'import re,sys; t=sys.stdin.read(); print(re.search(re.escape(sys.argv[1]) + r"\D*([0-9.]+) ms", t).group(1))' "$1"; }
for method in lsd milsd; do
    if [ $method = lsd ]; then
        args=(--method lsd); label="lsdetect (\`--method lsd\`)"; rank="-log NFA"
        gray=$(ms "lsdetect (LSD) on the gray image"); e2e=$(ms "lsdetect end to end, from the file")
    else
        args=(); label="MiLSD W=1 (default model, one view)"; rank="center score"
        gray=$(ms "milsd from the gray image"); e2e=$(ms "milsd end to end, from the file")
    fi
    "$bin" detect "$york/images" "${args[@]}" --format lcnn --out "$tmp/y.json" --force >/dev/null
    "$bin" detect "$wf/images" "${args[@]}" --format lcnn --out "$tmp/w.json" --force >/dev/null
    echo "| $label | $rank | $(sap "$york/manhattan.json" "$tmp/y.json" "$york/split.json:test") | $(sap "$york/line-segment.json" "$tmp/y.json" "$york/split.json:test") | $(sap "$wf/train.json" "$tmp/w.json") | $gray | $e2e |"
done
