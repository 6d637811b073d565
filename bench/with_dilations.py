#!/usr/bin/env python3
"""A copy of a .milsd model with other dilations in its three stride-1 3x3 backbone
layers (layers 2, 3, 4), written as format version 2, for memory planning only: the
weights are kept, so the copy computes something else, but every buffer, ring and arena
of the planner and of the firmware is the dilated network's.

  with_dilations.py MODEL.milsd D3,D4,D5 OUT.milsd

Then `milsd memory OUT.milsd --json` or `firmware/run.sh OUT.milsd …` give the dilated
design's exact bytes before any training (docs/long-lines.md).
"""
import struct
import sys
import zlib

HEADER, RECORD = 64, 48


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    b = bytearray(open(sys.argv[1], "rb").read())
    dil = [int(d) for d in sys.argv[2].split(",")]
    if len(dil) != 3 or not all(1 <= d <= 8 for d in dil):
        sys.exit("three dilations from 1 to 8, e.g. 3,2,1")
    version = struct.unpack_from("<H", b, 8)[0]
    n, verifier = b[18], b[19] & 1
    # Every layer record's dilation byte (version 1: reserved zero) becomes 1; the
    # verifier record (after the n backbone records) keeps its own byte 3.
    mlp = b[HEADER + n * RECORD] if verifier else 0
    records = list(range(n)) + list(range(n + 1, n + 1 + mlp))
    for r in records:
        at = HEADER + r * RECORD + 3
        if version == 1:
            b[at] = 1
    for layer, d in zip((2, 3, 4), dil):
        b[HEADER + layer * RECORD + 3] = d
    struct.pack_into("<H", b, 8, 2)
    body = len(b) - 4
    struct.pack_into("<I", b, body, zlib.crc32(bytes(b[:body])) & 0xFFFFFFFF)
    open(sys.argv[3], "wb").write(b)


if __name__ == "__main__":
    main()
