"""The Python package against the `milsd` command: the same segments, bit for bit, on
the same PNG pixels; bad input raises ValueError; drawing and sAP.

MILSD_BIN names the command (default: the workspace's target/release/milsd)."""

import json
import os
import subprocess

import numpy as np
import pytest
from PIL import Image

import milsd

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
SHARED = os.path.join(ROOT, "..", "shared", "data")
MILSD = os.environ.get("MILSD_BIN", os.path.join(ROOT, "target", "release", "milsd"))
PHOTOS = [os.path.join(SHARED, "photos", n) for n in ["home.jpg", "building.jpg", "leuvenA.jpg"]]
LONG = os.path.join(ROOT, "models", "milsd-w1-v6-long.milsd")


@pytest.fixture(scope="module")
def pngs(tmp_path_factory):
    """Each photo as a gray PNG and an RGB PNG (PNG: both sides decode the same pixels)."""
    d = tmp_path_factory.mktemp("png")
    out = []
    for p in PHOTOS:
        name = os.path.splitext(os.path.basename(p))[0]
        rgb = Image.open(p).convert("RGB")
        for mode, img in [("L", rgb.convert("L")), ("RGB", rgb)]:
            path = str(d / f"{name}-{mode}.png")
            img.save(path)
            out.append(path)
    return out


def cli(path, *flags):
    r = subprocess.run([MILSD, "detect", path, *flags], check=True, capture_output=True, text=True)
    segs = json.loads(r.stdout)["segments"]
    return np.array([[s["x1"], s["y1"], s["x2"], s["y2"], s["score"]] for s in segs], dtype=np.float32).reshape(-1, 5)


def pixels(path):
    return np.asarray(Image.open(path))


@pytest.mark.parametrize("flags", [(), ("--tta",), ("--tta", "--verify"), ("--threshold", "0.5", "--top-k", "40")])
def test_segments_equal_the_cli_bit_for_bit(pngs, flags):
    kw = {"tta": "--tta" in flags, "verify": "--verify" in flags}
    if "--threshold" in flags:
        kw.update(threshold=0.5, top_k=40)
    det = milsd.Detector(**kw)
    for path in pngs:
        want = cli(path, *flags)
        got = det.detect(pixels(path))
        assert got.dtype == np.float32 and got.shape == want.shape, (path, got.shape, want.shape)
        assert np.array_equal(got, want), path
        assert np.array_equal(milsd.detect(pixels(path), **kw), want)


def test_other_models_from_a_path_or_bytes(pngs):
    path = pngs[0]
    want = cli(path, "--model", LONG)
    assert np.array_equal(milsd.Detector(model=LONG).detect(pixels(path)), want)
    with open(LONG, "rb") as f:
        assert np.array_equal(milsd.Detector(model=f.read()).detect(pixels(path)), want)


def test_any_strides_give_the_same_segments(pngs):
    img = pixels(pngs[0])
    det = milsd.Detector()
    want = det.detect(img)
    # A transposed copy transposed back (Fortran order), and a sliced view of a wider array.
    fortran = np.asfortranarray(img)
    wide = np.zeros((img.shape[0], img.shape[1] * 2), dtype=np.uint8)
    wide[:, ::2] = img
    assert not fortran.flags.c_contiguous and not wide[:, ::2].flags.c_contiguous
    assert np.array_equal(det.detect(fortran), want)
    assert np.array_equal(det.detect(wide[:, ::2]), want)
    # BGR reversed into RGB, as OpenCV users do: a negative stride.
    rgb = pixels(pngs[1])
    assert np.array_equal(det.detect(rgb[..., ::-1][..., ::-1]), det.detect(rgb))


@pytest.mark.parametrize(
    "image, message",
    [
        (np.zeros((64, 64), dtype=np.float32), "uint8 array.*float32"),
        ([[0, 1], [2, 3]], "uint8 array.*list"),
        (np.zeros(64, dtype=np.uint8), "dimensional"),
        (np.zeros((64, 64, 4), dtype=np.uint8), "3 channels"),
        (np.zeros((0, 64), dtype=np.uint8), "empty"),
        (np.zeros((1, 1, 1, 1), dtype=np.uint8), "dimensional"),
    ],
)
def test_bad_images_raise_value_error(image, message):
    with pytest.raises(ValueError, match=message):
        milsd.detect(image)
    with pytest.raises(ValueError, match=message):
        milsd.draw(image, np.zeros((0, 4), dtype=np.float32))


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"threshold": float("nan")}, "threshold"),
        ({"threshold": 1.5}, "threshold"),
        ({"top_k": 0}, "top_k"),
        ({"top_k": 100000}, "top_k"),
        ({"model": b"not a model"}, "model bytes"),
        ({"model": 3.5}, "model must be"),
    ],
)
def test_bad_options_raise_value_error(kw, message):
    with pytest.raises(ValueError, match=message):
        milsd.Detector(**kw)


def test_a_missing_model_file_is_named():
    with pytest.raises(OSError, match="no-such.milsd"):
        milsd.Detector(model="no-such.milsd")


def test_draw_returns_the_image_with_segments(pngs):
    img = pixels(pngs[0])
    segs = milsd.detect(img)
    out = milsd.draw(img, segs)
    assert out.shape == img.shape + (3,) and out.dtype == np.uint8
    assert (out != np.stack([img] * 3, axis=-1)).any()
    assert np.array_equal(milsd.draw(img, segs[:0]), np.stack([img] * 3, axis=-1))
    with pytest.raises(ValueError, match="NaN"):
        milsd.draw(img, np.full((1, 5), np.nan, dtype=np.float32))
    # float64 segments (OpenCV's LSD gives them) are taken as they are.
    assert np.array_equal(milsd.draw(img, segs.astype(np.float64)), out)
    with pytest.raises(ValueError, match="2-D"):
        milsd.draw(img, np.zeros(4))


def test_sap_equals_the_cli_eval(pngs, tmp_path):
    # Predictions of one model scored against another's as ground truth, here and by
    # `milsd eval` on the same files.
    names, gts, preds, sizes = [], [], [], []
    for path in pngs[::2]:
        img = pixels(path)
        g = milsd.detect(img, model=LONG)[:, :4]
        p = milsd.detect(img, threshold=0.01)
        names.append(os.path.basename(path))
        gts.append(g)
        preds.append(p)
        sizes.append(img.shape[:2])
    got = milsd.sap(gts, preds, sizes)
    entry = lambda n, s, lines, scores=None: dict(
        filename=n, width=s[1], height=s[0], lines=lines[:, :4].tolist(), **({"scores": scores} if scores is not None else {})
    )
    gt_file, pred_file = tmp_path / "gt.json", tmp_path / "pred.json"
    gt_file.write_text(json.dumps([entry(n, s, g) for n, s, g in zip(names, sizes, gts)]))
    pred_file.write_text(json.dumps([entry(n, s, p, p[:, 4].tolist()) for n, s, p in zip(names, sizes, preds)]))
    r = subprocess.run([MILSD, "eval", "--json", "--gt", str(gt_file), "--pred", str(pred_file)], check=True,
                       capture_output=True, text=True)
    want = json.loads(r.stdout)
    for k in ["sAP5", "sAP10", "sAP15"]:
        assert abs(got[k] - want[k]) < 1e-6, (k, got[k], want[k])
    assert milsd.sap(gts[0], gts[0], sizes[0])["sAP10"] > 99.0
    assert milsd.sap([g.astype(np.float64) for g in gts], preds, sizes) == got
    with pytest.raises(ValueError, match="one of each"):
        milsd.sap(gts, preds[:1], sizes)
