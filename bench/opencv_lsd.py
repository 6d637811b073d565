#!/usr/bin/env python3
"""OpenCV's LSD as a reference baseline (pip: opencv-contrib-python-headless).

  opencv_lsd.py IMAGE_DIR OUT.json      predictions in the L-CNN layout (milsd eval --pred)
  opencv_lsd.py --time IMAGE...         ms per frame, one thread (JPEG decoding excluded)

Scores are n / (n + 1) with OpenCV's n = -log10(NFA) (clamped at 0), the mapping
`milsd detect --method lsd` uses.
"""
import json
import os
import sys
import time

import cv2

cv2.setNumThreads(1)


def detector():
    return cv2.createLineSegmentDetector(cv2.LSD_REFINE_ADV)


def detect(lsd, gray):
    lines, _width, _prec, nfa = lsd.detect(gray)
    if lines is None:
        return [], []
    lines = lines.reshape(-1, 4).tolist()
    nfa = nfa.reshape(-1).tolist() if nfa is not None else [0.0] * len(lines)
    return lines, [max(v, 0.0) / (max(v, 0.0) + 1.0) for v in nfa]


def main():
    lsd = detector()
    if sys.argv[1] == "--time":
        frames = [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in sys.argv[2:]]
        reps = 20
        t0 = time.perf_counter()
        for _ in range(reps):
            for g in frames:
                detect(lsd, g)
        ms = (time.perf_counter() - t0) * 1e3 / (reps * len(frames))
        print(f"opencv_lsd_ms={ms:.3f}")
        return
    src, out = sys.argv[1], sys.argv[2]
    entries = []
    for name in sorted(os.listdir(src)):
        g = cv2.imread(os.path.join(src, name), cv2.IMREAD_GRAYSCALE)
        if g is None:
            continue
        lines, scores = detect(lsd, g)
        order = sorted(range(len(scores)), key=lambda i: -scores[i])[:300]
        entries.append({"filename": name, "lines": [lines[i] for i in order],
                        "scores": [scores[i] for i in order], "width": g.shape[1], "height": g.shape[0]})
    json.dump(entries, open(out, "w"))


if __name__ == "__main__":
    main()
