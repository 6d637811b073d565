#!/usr/bin/env python3
"""Independent structural-AP reference (L-CNN protocol) used by the test suite.

Usage: sap_reference.py GT.json PRED.json  ->  prints {"sAP5": .., "sAP10": .., "sAP15": ..}

Written from the protocol text, not from the Rust code: per image a stable sort by score
descending; each prediction looks only at its nearest GT (squared endpoint distance,
the smaller of both endpoint orders); TP if below the threshold and that GT is unmatched.
All images concatenated in GT-file order and stable-sorted again; AP is the area under
the precision envelope made monotone from the right, recall padded with 0 and 1,
precision with 0 and 0; x100. Coordinates are scaled to the 128x128 space.
"""
import json
import sys


def scale(lines, w, h):
    return [[l[0] * 128.0 / w, l[1] * 128.0 / h, l[2] * 128.0 / w, l[3] * 128.0 / h] for l in lines]


def dist(p, g):
    a = (p[0] - g[0]) ** 2 + (p[1] - g[1]) ** 2 + (p[2] - g[2]) ** 2 + (p[3] - g[3]) ** 2
    b = (p[0] - g[2]) ** 2 + (p[1] - g[3]) ** 2 + (p[2] - g[0]) ** 2 + (p[3] - g[1]) ** 2
    return min(a, b)


def ap(tp_fp, n_gt):
    tp = fp = 0
    rec, prec = [], []
    for is_tp in tp_fp:
        tp += is_tp
        fp += not is_tp
        rec.append(tp / n_gt if n_gt else 0.0)
        prec.append(tp / (tp + fp))
    r = [0.0] + rec + [1.0]
    p = [0.0] + prec + [0.0]
    for i in range(len(p) - 2, -1, -1):
        p[i] = max(p[i], p[i + 1])
    return 100.0 * sum((r[i] - r[i - 1]) * p[i] for i in range(1, len(r)) if r[i] != r[i - 1])


def main():
    gt = json.load(open(sys.argv[1]))
    pred = {e["filename"].split("/")[-1]: e for e in json.load(open(sys.argv[2]))}
    out = {}
    for t in (5, 10, 15):
        scored, n_gt = [], 0
        for g in gt:
            name = g["filename"].split("/")[-1]
            p = pred[name]
            gl = scale(g["lines"], g["width"], g["height"])
            pl = scale(p["lines"], p["width"], p["height"])
            n_gt += len(gl)
            order = sorted(range(len(pl)), key=lambda i: -p["scores"][i])
            used = [False] * len(gl)
            for i in order:
                hit = False
                if gl:
                    ds = [dist(pl[i], q) for q in gl]
                    j = min(range(len(gl)), key=lambda k: ds[k])
                    if ds[j] < t and not used[j]:
                        used[j] = hit = True
                scored.append((p["scores"][i], hit))
        scored = sorted(scored, key=lambda s: -s[0])
        out[f"sAP{t}"] = ap([s[1] for s in scored], n_gt)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
