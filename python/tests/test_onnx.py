"""`milsd export --onnx` run by onnxruntime against the engine and the trained model.

- QDQ (a .milsd model): each layer alone, given the engine's int8 input, against the
  engine's int8 output (onnxruntime rounds in float, the engine in fixed point as
  TFLite does, so a value may differ by 1); the whole graph's maps decoded on York Urban
  test against the engine's segments (sAP within 0.3), with onnxruntime running the graph
  as written.
- Float (a training run, MILSD_TRAIN_BIN: a build with the training stack): the maps
  against the trained model's own (`--reference`) within float tolerance.

MILSD_BIN names the command (default: the workspace's target/release/milsd)."""

import json
import os
import subprocess

import numpy as np
import onnx
import onnx.numpy_helper
import onnx.utils
import onnxruntime as ort
import pytest
from PIL import Image

import milsd

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
SHARED = os.path.join(ROOT, "..", "shared", "data")
YORK = os.path.join(SHARED, "york-urban")
MILSD = os.environ.get("MILSD_BIN", os.path.join(ROOT, "target", "release", "milsd"))
TRAIN_BIN = os.environ.get("MILSD_TRAIN_BIN")
MODELS = {
    "default": None,
    "long-lines": os.path.join(ROOT, "models", "milsd-w1-v6-long.milsd"),
    "w4": os.path.join(ROOT, "models", "milsd-w4-v6.milsd"),
    "w4-long-lines": os.path.join(ROOT, "models", "milsd-w4-v6-long.milsd"),
}
PHOTOS = [os.path.join(SHARED, "photos", n) for n in ["home.jpg", "building.jpg"]]


def export(tmp, *flags):
    path = str(tmp / "model.onnx")
    subprocess.run([MILSD, "export", "--onnx", path, *flags], check=True, capture_output=True)
    return path


def gray(path):
    return np.asarray(Image.open(path).convert("L"))


def feed(frame):
    return {"image": (frame.astype(np.float32) / 255.0)[None, None]}


@pytest.mark.parametrize("name", list(MODELS))
def test_qdq_layers_equal_the_engine_within_one_step(name, tmp_path):
    flags = ["--model", MODELS[name]] if MODELS[name] else []
    graph = onnx.shape_inference.infer_shapes(onnx.load(export(tmp_path, *flags)))
    onnx.checker.check_model(graph)
    inits = {t.name: onnx.numpy_helper.to_array(t) for t in graph.graph.initializer}
    det = milsd.Detector(MODELS[name])
    names = [o for n in graph.graph.node for o in n.output]
    shares = []
    for path in PHOTOS:
        frame = milsd.frame(gray(path))
        engine = det.layers(frame)
        for i, want in enumerate(engine):
            groups = sorted(n for n in names if n.startswith(f"layer{i}.q"))
            if i == 0:
                src, x = "image", feed(frame)["image"]
            else:
                src = f"layer{i - 1}"
                s, zp = float(inits[f"layer{i - 1}.y0.scale"]), int(inits[f"layer{i - 1}.y0.zp"])
                x = (s * (engine[i - 1].astype(np.float32) - zp))[None]
            sub = onnx.utils.Extractor(graph).extract_model([src], groups)
            got = np.concatenate([o[0] for o in ort.InferenceSession(sub.SerializeToString()).run(groups, {src: x})])
            diff = np.abs(got.astype(np.int32) - want.astype(np.int32))
            assert got.shape == want.shape, (name, i)
            assert diff.max() <= 1, (name, path, i, diff.max())
            shares.append((diff == 0).mean())
    # Rounding ties differ (float round-half-even against fixed point), rarely.
    assert min(shares) > 0.98, shares


def york_test():
    gt = {e["filename"]: e for e in json.load(open(os.path.join(YORK, "manhattan.json")))}
    return [gt[f] for f in json.load(open(os.path.join(YORK, "split.json")))["test"]]


def session_at(path, level):
    options = ort.SessionOptions()
    options.graph_optimization_level = level
    return ort.InferenceSession(path, options)


def test_qdq_maps_decode_to_the_engines_sap_on_york_test(tmp_path):
    """The graph as written (ORT_ENABLE_BASIC: Q/DQ pairs not fused into onnxruntime's
    own int8 kernels) against the engine. Its default level (ORT_ENABLE_ALL) fuses them,
    and on some x86 CPUs those kernels lose accuracy (docs/onnx.md): printed, not asserted."""
    path = export(tmp_path)
    sessions = {
        "as written": session_at(path, ort.GraphOptimizationLevel.ORT_ENABLE_BASIC),
        "fused (default)": session_at(path, ort.GraphOptimizationLevel.ORT_ENABLE_ALL),
    }
    det = milsd.Detector(threshold=0.01)
    entries = york_test()
    gts, engine, sizes = [], [], []
    runtime = {name: [] for name in sessions}
    for e in entries:
        img = gray(os.path.join(YORK, "images", e["filename"]))
        size = img.shape
        engine.append(det.detect(img))
        for name, session in sessions.items():
            maps = session.run(["maps"], feed(milsd.frame(img)))[0]
            runtime[name].append(det.decode(maps, size))
        gts.append(np.asarray(e["lines"], dtype=np.float32))
        sizes.append(size)
    a = milsd.sap(gts, engine, sizes)
    b = {name: milsd.sap(gts, r, sizes) for name, r in runtime.items()}
    print(f"York test, Manhattan: engine {a}, onnxruntime QDQ {b}")
    for k in ["sAP5", "sAP10", "sAP15"]:
        assert abs(a[k] - b["as written"][k]) <= 0.3, (k, a[k], b["as written"][k])
    assert a["sAP10"] > 3.0


def test_engine_maps_decode_to_the_engines_segments(tmp_path):
    """The engine's own maps (--reference) through decode are detect's segments (on a
    PNG: both sides decode the same pixels)."""
    png, out = str(tmp_path / "photo.png"), str(tmp_path / "ref.npy")
    Image.fromarray(gray(PHOTOS[0])).save(png)
    export(tmp_path, "--reference", png, "--reference-out", out)
    det = milsd.Detector(threshold=0.01)
    img = gray(png)
    assert np.array_equal(det.decode(np.load(out), img.shape), det.detect(img))


@pytest.mark.skipif(TRAIN_BIN is None, reason="needs MILSD_TRAIN_BIN, a milsd built with --features train")
@pytest.mark.parametrize("arch", ["paper", "ctx"])
def test_float_export_equals_the_trained_model(arch, tmp_path):
    # ctx: the branch, the context's Resize + Slice and the Concat into the 1x1.
    run = str(tmp_path / "run")
    subprocess.run(
        [TRAIN_BIN, "train", "--synth", "16", "--epochs", "2", "--epoch-samples", "32", "--qat-epochs", "0",
         "--arch", arch, "--out", run],
        check=True, capture_output=True)
    png, onnx_path, ref = str(tmp_path / "photo.png"), str(tmp_path / "float.onnx"), str(tmp_path / "ref.npy")
    Image.fromarray(gray(PHOTOS[1])).save(png)
    subprocess.run(
        [TRAIN_BIN, "export", "--run", run, "--onnx", onnx_path, "--reference", png, "--reference-out", ref],
        check=True, capture_output=True)
    onnx.checker.check_model(onnx.load(onnx_path))
    got = ort.InferenceSession(onnx_path).run(["maps"], feed(milsd.frame(gray(png))))[0]
    want = np.load(ref)
    assert got.shape == want.shape == (1, 4, 128, 128)
    assert np.abs(want).max() > 0.01
    assert np.allclose(got, want, rtol=1e-4, atol=1e-4), np.abs(got - want).max()


def test_bad_maps_raise_value_error():
    det = milsd.Detector()
    for bad in [np.zeros((4, 64, 64), np.float32), np.zeros((2, 4, 128, 128), np.float32),
                np.zeros((4, 128, 128), np.int8), np.full((4, 128, 128), np.nan, np.float32)]:
        with pytest.raises(ValueError):
            det.decode(bad)
    with pytest.raises(ValueError):
        det.layers(np.zeros((100, 100), np.uint8))
    with pytest.raises(ValueError):
        milsd.Detector(verify=True).decode(np.zeros((4, 128, 128), np.float32))
