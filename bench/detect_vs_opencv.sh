#!/usr/bin/env bash
# End-to-end detection time per 640x480 frame (JPEG decoding excluded, resize included)
# for the default MiLSD model, beside the Rust LSD (in the same process) and OpenCV's LSD
# (one thread), on the same York Urban images in one run. Prints the ratios.
# Needs: pip install opencv-contrib-python-headless
set -euo pipefail
cd "$(dirname "$0")/.."
imgs=$(ls ../shared/data/york-urban/images/*.jpg | head -8)
cargo build --release -q -p milsd-cli
out=$(./target/release/milsd bench $imgs --iters 10)
echo "$out"
ms=$(echo "$out" | awk '/^milsd from the gray image/ {print $6}')
cv=$(python3 bench/opencv_lsd.py --time $imgs | sed 's/opencv_lsd_ms=//')
echo "opencv LSD        $cv ms/frame (one thread)"
python3 -c 'import sys; print("ratio opencv/milsd = %.2f" % (float(sys.argv[1]) / float(sys.argv[2])))' "$cv" "$ms"
