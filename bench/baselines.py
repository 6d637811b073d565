#!/usr/bin/env python3
"""Classical line detectors as baselines, through OpenCV and pytlsd
(pip: opencv-contrib-python-headless pytlsd).

  baselines.py predict NAME IMAGE_DIR OUT.json   predictions in the L-CNN layout (milsd eval --pred)
  baselines.py time NAME IMAGE...                ms per frame, one thread: detection on the decoded
                                                 grayscale image, and end to end from the file

NAME and how its segments are ranked (sAP needs a ranking; the score only orders them):
  lsd-adv      OpenCV LSD, LSD_REFINE_ADV: by n / (n + 1), n = -log10(NFA) clamped at 0
  lsd-std      OpenCV LSD, LSD_REFINE_STD (OpenCV's default): by length (it reports no NFA)
  edlines      OpenCV ximgproc EdgeDrawing lines (EDLines): by length (no score)
  fld          OpenCV ximgproc FastLineDetector: by length (no score)
  pytlsd       pytlsd (the reference LSD in C, refine on): by length (it returns no NFA)
Length scores are L / (L + 1), L in image pixels: monotone in L, in [0, 1).
At most 300 segments per image, best first, as `milsd detect --format lcnn` writes.
"""
import json
import os
import sys
import time

import cv2
import numpy as np

cv2.setNumThreads(1)


def by_length(lines):
    lengths = [float(np.hypot(x2 - x1, y2 - y1)) for x1, y1, x2, y2 in lines]
    return [v / (v + 1.0) for v in lengths]


def lsd(mode):
    det = cv2.createLineSegmentDetector(mode)

    def run(gray):
        lines, _width, _prec, nfa = det.detect(gray)
        if lines is None:
            return [], []
        lines = lines.reshape(-1, 4).tolist()
        if nfa is None:
            return lines, by_length(lines)
        return lines, [max(v, 0.0) / (max(v, 0.0) + 1.0) for v in nfa.reshape(-1).tolist()]

    return run


def edlines():
    det = cv2.ximgproc.createEdgeDrawing()

    def run(gray):
        det.detectEdges(gray)
        lines = det.detectLines()
        lines = [] if lines is None else lines.reshape(-1, 4).tolist()
        return lines, by_length(lines)

    return run


def fld():
    det = cv2.ximgproc.createFastLineDetector()

    def run(gray):
        lines = det.detect(gray)
        lines = [] if lines is None else lines.reshape(-1, 4).tolist()
        return lines, by_length(lines)

    return run


def tlsd():
    import pytlsd

    def run(gray):
        out = pytlsd.lsd(gray.astype(np.float64))
        lines = [] if len(out) == 0 else out[:, :4].tolist()
        return lines, by_length(lines)

    return run


DETECTORS = {
    "lsd-adv": lambda: lsd(cv2.LSD_REFINE_ADV),
    "lsd-std": lambda: lsd(cv2.LSD_REFINE_STD),
    "edlines": edlines,
    "fld": fld,
    "pytlsd": tlsd,
}


def predict(run, src, out):
    entries = []
    for name in sorted(os.listdir(src)):
        g = cv2.imread(os.path.join(src, name), cv2.IMREAD_GRAYSCALE)
        if g is None:
            continue
        lines, scores = run(g)
        order = sorted(range(len(scores)), key=lambda i: -scores[i])[:300]
        entries.append({"filename": name, "lines": [lines[i] for i in order],
                        "scores": [scores[i] for i in order], "width": g.shape[1], "height": g.shape[0]})
    with open(out, "w") as f:
        json.dump(entries, f)


def timing(run, paths, reps=10):
    frames = [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in paths]
    for g in frames:
        run(g)  # warm-up
    t0 = time.perf_counter()
    for _ in range(reps):
        for g in frames:
            run(g)
    detect_ms = (time.perf_counter() - t0) * 1e3 / (reps * len(frames))
    t0 = time.perf_counter()
    for _ in range(reps):
        for p in paths:
            run(cv2.imread(p, cv2.IMREAD_GRAYSCALE))
    e2e_ms = (time.perf_counter() - t0) * 1e3 / (reps * len(frames))
    print(f"detect_ms={detect_ms:.3f} end_to_end_ms={e2e_ms:.3f}")


def main():
    if len(sys.argv) < 4 or sys.argv[1] not in ("predict", "time") or sys.argv[2] not in DETECTORS:
        sys.exit(__doc__)
    run = DETECTORS[sys.argv[2]]()
    if sys.argv[1] == "predict":
        predict(run, sys.argv[3], sys.argv[4])
    else:
        timing(run, sys.argv[3:])


if __name__ == "__main__":
    main()
