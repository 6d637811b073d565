//! The int8 detector on a host: a parsed model with its buffers in `Vec`s, reused from
//! frame to frame, and the path from a grayscale image to segments in its own pixels.
//! `milsd detect`, the pseudo-labeller's model teacher and the Python package all run
//! this one path.

use crate::preprocess::to_frame_sized;
use image::GrayImage;
use milsd_core::decode::TtaAccumulator;
use milsd_core::kernels::{KernelSet, run_layer, scratch_len};
use milsd_core::pipeline::{Maps, decode_maps, infer};
use milsd_core::{DecodeOptions, Engine, EngineError, HeadMaps, Model, Plan, Segment};
use std::time::Instant;

/// The decoder's options on top of `base` for a final `threshold` and `top_k`: without
/// the verifier those two; with it, the verifier's own candidate count at the decoder's
/// threshold (at most the final one), the final threshold then applying to the
/// re-scored segments (see [`Detector::keep`]). `None` when `verify` is asked of a model
/// without a verifier section.
pub fn decode_options(
    model: &Model<'_>,
    base: DecodeOptions,
    verify: bool,
    threshold: f32,
    top_k: usize,
) -> Option<DecodeOptions> {
    match (verify, model.verifier()) {
        (false, _) => Some(DecodeOptions { threshold, top_k, ..base }),
        (true, None) => None,
        (true, Some(v)) => Some(DecodeOptions {
            threshold: base.threshold.min(threshold),
            top_k: v.candidates,
            verify: true,
            ..base
        }),
    }
}

/// What [`Detector::run`] found in one frame.
pub struct Detection {
    /// Segments in grid coordinates, best first.
    pub segments: Vec<Segment>,
    /// Inference time (all TTA views), ms.
    pub inference_ms: f64,
    /// Decoding (and the verifier) time, ms.
    pub decode_ms: f64,
}

/// Head maps from elsewhere that cannot be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapsError {
    /// Not `maps · height · width` values.
    #[error("{found} values given, the model's head has {expected} ({maps} maps of {height}x{width})")]
    Size { expected: usize, found: usize, maps: usize, height: usize, width: usize },
    /// A NaN or an infinity.
    #[error("map {map} holds a non-finite value at cell ({y}, {x})")]
    NonFinite { map: usize, y: usize, x: usize },
    /// The detector re-scores with the verifier, which needs the network's features.
    #[error(
        "the LoI verifier needs the network's features, not only its maps: decode with a detector without it"
    )]
    Verifier,
}

/// Segments of an image in its own pixels.
pub struct ImageDetection {
    /// `[x1, y1, x2, y2, score]`, best first.
    pub segments: Vec<[f32; 5]>,
    /// Time to make the 256² frame from the grayscale image, ms.
    pub preprocess_ms: f64,
    /// Inference time (all TTA views), ms.
    pub inference_ms: f64,
    /// Decoding (and the verifier) time, ms.
    pub decode_ms: f64,
}

/// The int8 detector with its buffers.
pub struct Detector<'m> {
    model: Model<'m>,
    arena: Vec<u32>,
    tta: Vec<i16>,
    linker: Vec<u16>,
    opts: DecodeOptions,
    /// Final score threshold and count (after the verifier).
    keep: (f32, usize),
}

impl<'m> Detector<'m> {
    /// Buffers for `model` (a parsed model: a view of its file's bytes); TTA buffers
    /// only when asked for.
    pub fn new(model: Model<'m>, tta: bool, opts: DecodeOptions) -> Self {
        let head = model.head();
        let tta_len = if tta { TtaAccumulator::len_for(head.out_h, head.out_w, head.spec.out_c) } else { 0 };
        let linker = vec![0u16; 2 * head.out_h * head.out_w];
        Detector {
            // u32 storage keeps the arena 4-byte aligned, as the engine requires.
            arena: vec![0u32; Plan::plain(&model).arena_bytes().div_ceil(4)],
            tta: vec![0i16; tta_len],
            linker,
            keep: (opts.threshold, opts.top_k),
            opts,
            model,
        }
    }

    /// The model.
    pub fn model(&self) -> &Model<'m> {
        &self.model
    }

    /// Keep, after decoding (and the verifier), the best `top_k` segments scoring at
    /// least `threshold`.
    pub fn keep(mut self, threshold: f32, top_k: usize) -> Self {
        self.keep = (threshold, top_k);
        self
    }

    /// Segments (grid coordinates) of a 256² frame, with the stages' times.
    pub fn run(&mut self, frame: &[u8]) -> Result<Detection, EngineError> {
        let mut engine = Engine::new(&self.model, bytemuck::cast_slice_mut(&mut self.arena))?;
        let t0 = Instant::now();
        let maps = infer(&mut engine, frame, &mut self.tta)?;
        let t1 = Instant::now();
        let mut out = vec![Segment::default(); self.opts.peaks()];
        let mut n = decode_maps(&maps, &self.opts, &mut self.linker, &mut out);
        if self.opts.verify {
            n = engine.verify(&mut out, n);
        }
        self.keep_best(&mut out, n);
        let t2 = Instant::now();
        let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
        Ok(Detection { segments: out, inference_ms: ms(t1 - t0), decode_ms: ms(t2 - t1) })
    }

    /// The int8 output of every layer on `frame`, `[out_h][out_w][out_c]` each (the last
    /// is the head's maps), by the engine's kernels one layer at a time into buffers of
    /// their own: for checking another runtime (an ONNX export) layer by layer.
    pub fn layer_outputs(&self, frame: &[u8]) -> Result<Vec<Vec<i8>>, EngineError> {
        let (h, w) = self.model.input_size();
        if frame.len() != h * w {
            return Err(EngineError::InputSize { expected: h * w, found: frame.len() });
        }
        // p − 128, as the engine loads a frame.
        let frame: Vec<i8> = frame.iter().map(|&p| (p ^ 0x80) as i8).collect();
        let mut outputs: Vec<Vec<i8>> = Vec::with_capacity(self.model.layer_count());
        for (i, layer) in self.model.layers().enumerate() {
            let mut output = vec![0i8; layer.output_bytes()];
            let mut scratch = vec![0i16; scratch_len(layer)];
            // Buffer b: 0 the frame, k + 1 the output of layer k.
            let buffer = |b: usize| if b == 0 { &frame } else { &outputs[b - 1] };
            let input = buffer(layer.spec.input_buffer(i));
            let context = layer.spec.context_buffer().map_or(&[][..], |b| buffer(b));
            run_layer(
                KernelSet::Optimized,
                layer,
                &self.model.params(layer),
                (input, context),
                &mut output,
                &mut scratch,
            )?;
            outputs.push(output);
        }
        Ok(outputs)
    }

    /// The head's maps on `frame` as real values, `[maps][height][width]`: what a QDQ
    /// export's `maps` output holds when it computes exactly as the engine.
    pub fn head_maps_real(&self, frame: &[u8]) -> Result<Vec<f32>, EngineError> {
        let layers = self.layer_outputs(frame)?;
        let probe = HeadMaps::of_head(&self.model);
        let maps = HeadMaps {
            data: layers.last().map(Vec::as_slice).unwrap_or_default(),
            rows: probe.height,
            ..probe
        };
        Ok((0..maps.maps)
            .flat_map(|c| (0..maps.height).flat_map(move |y| (0..maps.width).map(move |x| (c, y, x))))
            .map(|(c, y, x)| maps.real(y, x, c))
            .collect())
    }

    /// Segments (grid coordinates) of head maps computed elsewhere (an ONNX runtime, say):
    /// `[maps][height][width]` real values, quantized with the model's own head scales
    /// (so the dequantized int8 maps of a QDQ export decode exactly as the engine's),
    /// then decoded as [`Detector::run`] decodes (linking included; one view). A
    /// detector with the verifier refuses: it needs the backbone's features.
    pub fn decode_real(&mut self, maps: &[f32]) -> Result<Vec<Segment>, MapsError> {
        if self.opts.verify {
            return Err(MapsError::Verifier);
        }
        let probe = HeadMaps::of_head(&self.model);
        let (m, height, width) = (probe.maps, probe.height, probe.width);
        let expected = m * height * width;
        if maps.len() != expected {
            return Err(MapsError::Size { expected, found: maps.len(), maps: m, height, width });
        }
        let mut data = vec![0i8; expected];
        for (c, q) in probe.quant.iter().enumerate().take(m) {
            for (at, &v) in maps[c * height * width..(c + 1) * height * width].iter().enumerate() {
                if !v.is_finite() {
                    return Err(MapsError::NonFinite { map: c, y: at / width, x: at % width });
                }
                let v = (v / q.0).round() as i32 + q.1;
                data[at * m + c] = v.clamp(-128, 127) as i8;
            }
        }
        let maps = HeadMaps { data: &data, rows: height, ..probe };
        let mut out = vec![Segment::default(); self.opts.peaks()];
        let n = decode_maps(&Maps::Single(maps), &self.opts, &mut self.linker, &mut out);
        self.keep_best(&mut out, n);
        Ok(out)
    }

    /// Of the `n` decoded segments in `out` (best first), what [`Detector::keep`] keeps.
    fn keep_best(&self, out: &mut Vec<Segment>, n: usize) {
        out.truncate(n);
        out.retain(|s| s.score >= self.keep.0);
        out.truncate(self.keep.1);
    }

    /// The frame of the model's input size for a grayscale image (the one conversion).
    pub fn frame(&self, gray: &GrayImage) -> Vec<u8> {
        to_frame_sized(gray, self.model.input_size())
    }

    /// The factors `(x, y)` from the head's grid to the pixels of a `width × height` image.
    pub fn grid_to_image(&self, (width, height): (u32, u32)) -> (f32, f32) {
        let head = self.model.head();
        (width as f32 / head.out_w.max(1) as f32, height as f32 / head.out_h.max(1) as f32)
    }

    /// Segments of a grayscale image of any size, in its pixels: the one frame
    /// conversion (to the model's input size), [`Detector::run`], and the grid scaled
    /// back to the image.
    pub fn detect_gray(&mut self, gray: &GrayImage) -> Result<ImageDetection, EngineError> {
        let t0 = Instant::now();
        let frame = self.frame(gray);
        let preprocess_ms = t0.elapsed().as_secs_f64() * 1e3;
        let found = self.run(&frame)?;
        let (sx, sy) = self.grid_to_image((gray.width(), gray.height()));
        Ok(ImageDetection {
            segments: found
                .segments
                .iter()
                .map(|s| [s.x1 * sx, s.y1 * sy, s.x2 * sx, s.y2 * sy, s.score])
                .collect(),
            preprocess_ms,
            inference_ms: found.inference_ms,
            decode_ms: found.decode_ms,
        })
    }
}
