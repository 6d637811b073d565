//! `milsd` for Python: the int8 detector of the `milsd` command (the same model files,
//! the same image → frame conversion, the same decoder, so the segments are bit for bit
//! those of `milsd detect` on the same pixels), drawing, and structural AP.

use milsd_core::{DecodeOptions, Model};
use milsd_data::detector::{Detector as HostDetector, decode_options};
use milsd_data::preprocess::{to_frame, to_gray};
use numpy::ndarray::{Array2, ArrayView2, ArrayViewD, Axis};
use numpy::{IntoPyArray, PyArray2, PyArray3, PyReadonlyArray2, PyReadonlyArrayDyn};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use self_cell::self_cell;

/// The model `milsd detect` embeds.
const DEFAULT_MODEL: &[u8] = include_bytes!("../../models/milsd-w1-v6.milsd");
/// Most segments per image: the cells of the 128² grid.
const MAX_TOP_K: usize = milsd_core::decode::MAX_TOP_K;

type Running<'a> = HostDetector<'a>;

self_cell!(
    /// The model file's bytes and the detector that reads them.
    struct Loaded {
        owner: Vec<u8>,
        #[covariant]
        dependent: Running,
    }
);

/// `image` as a uint8 array; anything else is a ValueError naming what it is.
fn uint8_array<'py>(image: &Bound<'py, PyAny>) -> PyResult<PyReadonlyArrayDyn<'py, u8>> {
    image.extract::<PyReadonlyArrayDyn<'py, u8>>().map_err(|_| {
        let what = match image.getattr("dtype") {
            Ok(d) => format!("an array of {d}"),
            Err(_) => {
                image.get_type().name().map_or_else(|_| "something else".to_string(), |n| n.to_string())
            }
        };
        PyValueError::new_err(format!(
            "image must be a numpy uint8 array (HxW gray or HxWx3 RGB), not {what}"
        ))
    })
}

/// The image of a uint8 array: HxW (gray) or HxWx3 (RGB), any strides.
fn decoded(image: &ArrayViewD<'_, u8>) -> PyResult<image::DynamicImage> {
    let shape = image.shape();
    let (h, w) = match shape {
        [h, w] | [h, w, 3] => (*h, *w),
        [_, _, c] => {
            return Err(PyValueError::new_err(format!("an HxWx3 RGB image has 3 channels, not {c}")));
        }
        _ => {
            return Err(PyValueError::new_err(format!(
                "image must be HxW (gray) or HxWx3 (RGB), not {}-dimensional",
                shape.len()
            )));
        }
    };
    if h == 0 || w == 0 {
        return Err(PyValueError::new_err(format!("image is empty ({h}x{w})")));
    }
    let (Ok(wu), Ok(hu)) = (u32::try_from(w), u32::try_from(h)) else {
        return Err(PyValueError::new_err("image is too large"));
    };
    // Iterating in logical order makes the copy right for any strides (a transposed or
    // sliced array, OpenCV's BGR flipped with [..., ::-1], …).
    let pixels: Vec<u8> = image.iter().copied().collect();
    Ok(if shape.len() == 2 {
        image::DynamicImage::ImageLuma8(image::GrayImage::from_raw(wu, hu, pixels).ok_or_else(size_error)?)
    } else {
        image::DynamicImage::ImageRgb8(image::RgbImage::from_raw(wu, hu, pixels).ok_or_else(size_error)?)
    })
}

fn size_error() -> PyErr {
    PyValueError::new_err("image size does not match its pixels")
}

/// `threshold`: a probability.
fn check_threshold(threshold: f32) -> PyResult<f32> {
    if !(0.0..=1.0).contains(&threshold) {
        return Err(PyValueError::new_err(format!(
            "threshold must be a probability in [0, 1], not {threshold}"
        )));
    }
    Ok(threshold)
}

/// A line-segment detector: parses its model once and keeps its buffers; detection
/// releases the GIL.
///
/// Detector(model=None, tta=False, verify=False, threshold=0.25, top_k=300)
///
/// model: a path to a .milsd file, its bytes, or None for the embedded default model.
#[pyclass(module = "milsd")]
struct Detector {
    loaded: Loaded,
    name: String,
}

#[pymethods]
impl Detector {
    #[new]
    #[pyo3(signature = (model=None, tta=false, verify=false, threshold=0.25, top_k=300))]
    fn new(
        model: Option<&Bound<'_, PyAny>>,
        tta: bool,
        verify: bool,
        threshold: f32,
        top_k: usize,
    ) -> PyResult<Self> {
        let threshold = check_threshold(threshold)?;
        if !(1..=MAX_TOP_K).contains(&top_k) {
            return Err(PyValueError::new_err(format!("top_k must be from 1 to {MAX_TOP_K}, not {top_k}")));
        }
        let (bytes, source) = match model {
            None => (DEFAULT_MODEL.to_vec(), "embedded default model".to_string()),
            Some(m) => {
                if let Ok(b) = m.extract::<Vec<u8>>() {
                    (b, "model bytes".to_string())
                } else {
                    let path: std::path::PathBuf = m.extract().map_err(|_| {
                        PyValueError::new_err("model must be a path, the bytes of a .milsd file, or None")
                    })?;
                    let b = std::fs::read(&path).map_err(|e| {
                        PyOSError::new_err(format!("{}: cannot read model: {e}", path.display()))
                    })?;
                    (b, path.display().to_string())
                }
            }
        };
        let loaded = Loaded::try_new(bytes, |b| -> PyResult<Running<'_>> {
            let model = Model::parse(b).map_err(|e| PyValueError::new_err(format!("{source}: {e}")))?;
            let opts = decode_options(&model, DecodeOptions::for_model(&model), verify, threshold, top_k)
                .ok_or_else(|| {
                    PyValueError::new_err(format!("{source}: the model has no LoI verifier section"))
                })?;
            Ok(HostDetector::new(model, tta, opts).keep(threshold, top_k))
        })?;
        let name = loaded.borrow_dependent().model().name().to_string();
        Ok(Detector { loaded, name })
    }

    /// Segments of `image` (uint8, HxW gray or HxWx3 RGB; OpenCV users pass
    /// cv2.cvtColor(img, cv2.COLOR_BGR2RGB) or a gray image) as a float32 array (N, 5):
    /// x1, y1, x2, y2 in image pixels and the score, best first.
    fn detect<'py>(
        &mut self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let image = uint8_array(image)?;
        // The conversion `milsd detect` applies to a decoded file.
        let gray = to_gray(&decoded(&image.as_array())?);
        let found = py.detach(|| self.loaded.with_dependent_mut(|_, d| d.detect_gray(&gray)));
        let found = found.map_err(|e| PyValueError::new_err(e.to_string()))?;
        let rows: Vec<f32> = found.segments.iter().flatten().copied().collect();
        let array = Array2::from_shape_vec((found.segments.len(), 5), rows)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(array.into_pyarray(py))
    }

    /// The int8 output of every layer on `frame` (uint8, the model's input size: see
    /// milsd.frame), as int8 arrays (C, H, W), the last the head's maps: for checking
    /// another runtime (the ONNX export) against the engine layer by layer.
    fn layers<'py>(
        &self,
        py: Python<'py>,
        frame: &Bound<'py, PyAny>,
    ) -> PyResult<Vec<Bound<'py, PyArray3<i8>>>> {
        let frame = uint8_array(frame)?;
        let pixels: Vec<u8> = frame.as_array().iter().copied().collect();
        let d = self.loaded.borrow_dependent();
        let model = d.model();
        let (h, w) = model.input_size();
        let shape = frame.as_array().shape().to_vec();
        if shape != [h, w] {
            return Err(PyValueError::new_err(format!("frame must be {h}x{w}, not {shape:?}")));
        }
        let outputs =
            py.detach(|| d.layer_outputs(&pixels)).map_err(|e| PyValueError::new_err(e.to_string()))?;
        outputs
            .into_iter()
            .zip(model.layers())
            .map(|(hwc, l)| {
                let a = numpy::ndarray::Array3::from_shape_vec((l.out_h, l.out_w, l.spec.out_c), hwc)
                    .map_err(|e| PyValueError::new_err(e.to_string()))?;
                Ok(a.permuted_axes([2, 0, 1]).as_standard_layout().to_owned().into_pyarray(py))
            })
            .collect()
    }

    /// Segments of head maps computed elsewhere (onnxruntime on the ONNX export, say):
    /// `maps` float32 (M, H, W) or (1, M, H, W), quantized with the model's head scales
    /// (a QDQ export's maps then decode exactly as the engine's) and decoded as detect
    /// decodes one view (no verifier: it needs the network's features). Segments are in
    /// the pixels of an image of `size` (height, width), by default the model's frame.
    #[pyo3(signature = (maps, size=None))]
    fn decode<'py>(
        &mut self,
        py: Python<'py>,
        maps: &Bound<'py, PyAny>,
        size: Option<(usize, usize)>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let maps = maps.extract::<PyReadonlyArrayDyn<'py, f32>>().map_err(|_| {
            PyValueError::new_err("maps must be a numpy float32 array (M, H, W) or (1, M, H, W)")
        })?;
        let shape = maps.as_array().shape().to_vec();
        if !(shape.len() == 3 || (shape.len() == 4 && shape[0] == 1)) {
            return Err(PyValueError::new_err(format!(
                "maps must be (M, H, W) or (1, M, H, W), not {shape:?}"
            )));
        }
        let values: Vec<f32> = maps.as_array().iter().copied().collect();
        let (h, w) = size.unwrap_or_else(|| self.loaded.borrow_dependent().model().input_size());
        if h == 0 || w == 0 {
            return Err(PyValueError::new_err(format!("size must be positive, not ({h}, {w})")));
        }
        let found = py.detach(|| self.loaded.with_dependent_mut(|_, d| d.decode_real(&values)));
        let found = found.map_err(|e| PyValueError::new_err(e.to_string()))?;
        let (sx, sy) = self.loaded.borrow_dependent().grid_to_image((w as u32, h as u32));
        let rows: Vec<f32> =
            found.iter().flat_map(|s| [s.x1 * sx, s.y1 * sy, s.x2 * sx, s.y2 * sy, s.score]).collect();
        let array = Array2::from_shape_vec((found.len(), 5), rows)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(array.into_pyarray(py))
    }

    /// The model's name.
    #[getter]
    fn model_name(&self) -> &str {
        &self.name
    }

    fn __repr__(&self) -> String {
        format!("milsd.Detector(model={:?})", self.name)
    }
}

/// The 256x256 uint8 frame the engine sees for `image` (uint8 HxW gray or HxWx3 RGB),
/// exactly as detect makes it: feed `frame / 255` as `image` [1, 1, 256, 256] to the
/// ONNX export.
#[pyfunction]
fn frame<'py>(py: Python<'py>, image: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<u8>>> {
    let image = uint8_array(image)?;
    let gray = to_gray(&decoded(&image.as_array())?);
    let side = milsd_data::preprocess::INPUT_SIZE as usize;
    let array = Array2::from_shape_vec((side, side), to_frame(&gray))
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(array.into_pyarray(py))
}

/// Segments of `image` with a new Detector (see Detector.detect); for many images, make
/// one Detector and call its detect.
#[pyfunction]
#[pyo3(signature = (image, model=None, tta=false, verify=false, threshold=0.25, top_k=300))]
fn detect<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    model: Option<&Bound<'py, PyAny>>,
    tta: bool,
    verify: bool,
    threshold: f32,
    top_k: usize,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    Detector::new(model, tta, verify, threshold, top_k)?.detect(py, image)
}

/// `x` (any array-like of numbers) as a float32 2-D array, converted as numpy does.
fn float_rows<'py>(x: &Bound<'py, PyAny>, what: &str) -> PyResult<PyReadonlyArray2<'py, f32>> {
    let numpy = x.py().import("numpy")?;
    let converted = numpy
        .call_method1("asarray", (x, "float32"))
        .map_err(|e| PyValueError::new_err(format!("{what} must be an array of numbers: {e}")))?;
    converted.extract::<PyReadonlyArray2<'py, f32>>().map_err(|_| {
        let ndim = converted.getattr("ndim").and_then(|n| n.extract::<usize>()).unwrap_or(0);
        PyValueError::new_err(format!("{what} must be 2-D, (N, 4) or (N, 5), not {ndim}-dimensional"))
    })
}

/// Rows of an (N, 4) or (N, 5) float array as segments (and scores).
fn segments(a: &ArrayView2<'_, f32>, what: &str) -> PyResult<Vec<[f32; 5]>> {
    if a.ncols() != 4 && a.ncols() != 5 {
        return Err(PyValueError::new_err(format!(
            "{what} must be (N, 4) or (N, 5), not (N, {})",
            a.ncols()
        )));
    }
    let rows: Vec<[f32; 5]> = a
        .axis_iter(Axis(0))
        .map(|r| [r[0], r[1], r[2], r[3], if r.len() == 5 { r[4] } else { 1.0 }])
        .collect();
    if rows.iter().flatten().any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!("{what} holds NaN or infinite values")));
    }
    Ok(rows)
}

/// `image` (uint8 HxW or HxWx3 RGB) as RGB with `segments` ((N, 4) or (N, 5) float32,
/// image pixels) drawn over it, as `milsd detect --format png` draws them.
#[pyfunction]
#[pyo3(signature = (image, segments, color=(255, 40, 200), width=2))]
fn draw<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    segments: &Bound<'py, PyAny>,
    color: (u8, u8, u8),
    width: u32,
) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let image = uint8_array(image)?;
    let mut rgb = decoded(&image.as_array())?.into_rgb8();
    let (w, h) = (rgb.width(), rgb.height());
    for s in self::segments(&float_rows(segments, "segments")?.as_array(), "segments")? {
        let pen = milsd_data::draw::Pen {
            colour: [color.0, color.1, color.2],
            alpha: s[4].clamp(0.15, 1.0),
            width: width.clamp(1, 16),
        };
        milsd_data::draw::line(&mut rgb, (s[0], s[1]), (s[2], s[3]), pen);
    }
    let array = numpy::ndarray::Array3::from_shape_vec((h as usize, w as usize, 3), rgb.into_raw())
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(array.into_pyarray(py))
}

/// Structural AP (L-CNN protocol, in the 128x128 space, as `milsd eval`): `gt` (M, 4)
/// and `pred` (N, 5) arrays in image pixels, or lists of them (one per image), with the
/// image `size` (height, width) or a list of sizes. Returns {"sAP5", "sAP10", "sAP15"}
/// in percent.
#[pyfunction]
fn sap<'py>(
    py: Python<'py>,
    gt: &Bound<'py, PyAny>,
    pred: &Bound<'py, PyAny>,
    size: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    // One array (an image) or a list of arrays (one per image).
    let many = |x: &Bound<'py, PyAny>, what: &str| -> PyResult<Vec<PyReadonlyArray2<'py, f32>>> {
        if let Ok(list) = x.cast::<pyo3::types::PyList>() {
            return list.iter().map(|item| float_rows(&item, what)).collect();
        }
        Ok(vec![float_rows(x, what)?])
    };
    let (gts, preds) = (many(gt, "gt")?, many(pred, "pred")?);
    let sizes: Vec<(usize, usize)> = match size.extract::<(usize, usize)>() {
        Ok(one) => vec![one],
        Err(_) => size
            .extract()
            .map_err(|_| PyValueError::new_err("size must be (height, width) or a list of them"))?,
    };
    if gts.len() != preds.len() || gts.len() != sizes.len() {
        return Err(PyValueError::new_err(format!(
            "{} ground truths, {} predictions and {} sizes: one of each per image",
            gts.len(),
            preds.len(),
            sizes.len()
        )));
    }
    let mut images = Vec::with_capacity(gts.len());
    for ((g, p), &(h, w)) in gts.iter().zip(&preds).zip(&sizes) {
        if h == 0 || w == 0 {
            return Err(PyValueError::new_err(format!("image size {h}x{w} is empty")));
        }
        let (sx, sy) = (128.0 / w as f64, 128.0 / h as f64);
        let grid = |s: &[f32; 5]| [s[0] as f64 * sx, s[1] as f64 * sy, s[2] as f64 * sx, s[3] as f64 * sy];
        let (g, p) = (segments(&g.as_array(), "gt")?, segments(&p.as_array(), "pred")?);
        if p.iter().any(|s| s[4] < 0.0) {
            return Err(PyValueError::new_err("pred scores must not be negative"));
        }
        images.push(milsd_eval::ImageEval {
            gt: g.iter().map(grid).collect(),
            pred: p.iter().map(grid).collect(),
            scores: p.iter().map(|s| s[4] as f64).collect(),
        });
    }
    let s = milsd_eval::summary(&images);
    let out = PyDict::new(py);
    out.set_item("sAP5", s.sap5)?;
    out.set_item("sAP10", s.sap10)?;
    out.set_item("sAP15", s.sap15)?;
    Ok(out)
}

/// MiLSD: a learned line-segment detector (int8, the same bits as on a Cortex-M7).
#[pymodule]
fn milsd(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Detector>()?;
    m.add_function(wrap_pyfunction!(detect, m)?)?;
    m.add_function(wrap_pyfunction!(frame, m)?)?;
    m.add_function(wrap_pyfunction!(draw, m)?)?;
    m.add_function(wrap_pyfunction!(sap, m)?)?;
    m.add("DEFAULT_THRESHOLD", 0.25)?;
    Ok(())
}
