//! The `.milsd` model format: parsed zero-copy from a flash image and validated
//! completely before use. See `docs/model-format.md` for the byte layout.
//!
//! After [`Model::parse`] succeeds, every offset, length, shape and quantization
//! parameter has been checked, so the engine reads the file without further checks
//! and without any possibility of an out-of-bounds access.

pub mod layout;
mod le;

pub use crate::layer::{Context, LayerKind, LayerSpec, MAX_CONTEXT_SHIFT, MAX_DILATION};
pub use layout::{CRC_LEN, FLAG_PIECES, FLAG_VERIFIER, HEADER_LEN, LAYER_LEN, MAGIC, VERSION};
pub use le::{LeF32s, LeI32s};

use crate::error::ModelError;
use crate::plan::Plan;
use crate::quant::multiplier_is_valid;

/// Most layers a model may have (the MiLSD network has 7).
pub const MAX_LAYERS: usize = 16;
/// Largest height or width of any tensor.
pub const MAX_DIM: usize = 1024;
/// Largest channel count of any tensor.
pub const MAX_CHANNELS: usize = 512;
/// Zero point of the input frame: pixel `p` (u8) is stored as int8 `p − 128`.
pub const INPUT_ZERO_POINT: i32 = -128;
/// Scale of the input frame.
pub const INPUT_SCALE: f32 = 1.0 / 255.0;
/// Most fully connected layers of a verifier.
pub const MAX_VERIFIER_LAYERS: usize = 4;
/// Most candidates a verifier re-scores.
pub const MAX_CANDIDATES: usize = 1024;

/// Output representation of the head (the paper's v1, v2 and v6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Representation {
    /// v1: a per-pixel line heatmap (1 map) that a linker turns into segments.
    Heatmap,
    /// v2: center + two endpoint displacements (5 maps).
    CenterDisplacement,
    /// v6 F-Clip: center, length, cos 2θ, sin 2θ (4 maps). The default.
    FClip,
}

impl Representation {
    /// Code stored in the file.
    pub fn code(self) -> u8 {
        match self {
            Representation::Heatmap => 1,
            Representation::CenterDisplacement => 2,
            Representation::FClip => 6,
        }
    }
    /// Decode a stored code.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            1 => Some(Representation::Heatmap),
            2 => Some(Representation::CenterDisplacement),
            6 => Some(Representation::FClip),
            _ => None,
        }
    }
    /// Number of head maps.
    pub fn maps(self) -> usize {
        match self {
            Representation::Heatmap => 1,
            Representation::CenterDisplacement => 5,
            Representation::FClip => 4,
        }
    }
    /// Short name used in files and on the command line ("v1", "v2", "v6").
    pub fn name(self) -> &'static str {
        match self {
            Representation::Heatmap => "v1",
            Representation::CenterDisplacement => "v2",
            Representation::FClip => "v6",
        }
    }
}

/// One validated layer: what it computes, the shapes it runs on and the byte ranges of
/// its parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layer {
    /// What the layer computes.
    pub spec: LayerSpec,
    /// Stored input height (before the fused upsample).
    pub in_h: usize,
    /// Stored input width (before the fused upsample).
    pub in_w: usize,
    /// Output height.
    pub out_h: usize,
    /// Output width.
    pub out_w: usize,
    /// Input zero point (the previous layer's output zero point, or the frame's).
    pub in_zp: i32,
    /// Input scale.
    pub in_scale: f32,
    weights: (usize, usize),
    bias: usize,
    mult: usize,
    shift: usize,
    wscale: usize,
    outq: usize,
}

impl Layer {
    /// Multiply-accumulates of this layer for one frame.
    pub fn macs(&self) -> u64 {
        self.spec.macs((self.in_h, self.in_w))
    }
    /// Bytes of the stored (main) input tensor, `[in_h, in_w, main_c]` int8.
    pub fn input_bytes(&self) -> usize {
        self.in_h.saturating_mul(self.in_w).saturating_mul(self.spec.main_c())
    }
    /// Bytes of the context tensor, `[ceil(in_h / 2^s), ceil(in_w / 2^s), channels]`
    /// int8 (0 without one).
    pub fn context_bytes(&self) -> usize {
        self.spec.context.map_or(0, |c| c.coarse(self.in_h).saturating_mul(self.context_row_bytes()))
    }
    /// Bytes of one row of the context tensor, `[ceil(in_w / 2^s), channels]` (0 without one).
    pub fn context_row_bytes(&self) -> usize {
        self.spec.context.map_or(0, |c| c.coarse(self.in_w).saturating_mul(c.channels()))
    }
    /// Bytes of the output tensor, `[out_h, out_w, out_c]` int8.
    pub fn output_bytes(&self) -> usize {
        self.out_h.saturating_mul(self.out_w).saturating_mul(self.spec.out_c)
    }
    /// Weights per output channel (`k·k·in_c`).
    pub fn weights_per_channel(&self) -> usize {
        self.spec.weights_per_channel()
    }
}

/// Parameters of one layer, borrowed from the model bytes.
#[derive(Debug, Clone, Copy)]
pub struct LayerParams<'a> {
    /// Weights `[out_c][ky][kx][in_c]` (OHWI), int8 symmetric per output channel.
    pub weights: &'a [i8],
    /// Bias per output channel, int32 at scale `in_scale · weight_scale[c]`.
    pub bias: LeI32s<'a>,
    /// Q31 requantization multiplier per output channel.
    pub multiplier: LeI32s<'a>,
    /// Power-of-two exponent per output channel.
    pub shift: LeI32s<'a>,
    /// Weight scale per output channel (for the float reference).
    pub weight_scale: LeF32s<'a>,
    /// Output `(scale, zero point)` per output channel, interleaved as f32/i32 pairs.
    out_q: &'a [u8],
}

impl<'a> LayerParams<'a> {
    /// Output scale of channel `c`.
    pub fn out_scale(&self, c: usize) -> f32 {
        le::f32_at(self.out_q, c.wrapping_mul(8))
    }
    /// Output zero point of channel `c`.
    pub fn out_zp(&self, c: usize) -> i32 {
        le::i32_at(self.out_q, c.wrapping_mul(8).wrapping_add(4))
    }
    /// The interleaved output `(scale f32, zero point i32)` pairs, little-endian.
    // The vector requantizations (Cortex-M7, AVX-512) read them raw.
    #[cfg(any(all(feature = "dsp", target_arch = "arm"), all(feature = "std", target_arch = "x86_64")))]
    #[inline(always)]
    pub(crate) fn out_q_bytes(&self) -> &'a [u8] {
        self.out_q
    }
    /// Whether these parameters serve `layer` as the parser proved a layer's own do: an
    /// entry of every array for each output channel, valid multipliers and output zero
    /// points in range. `kernels::run_layer`'s check: the fields are public, so arrays of
    /// another layer, or swapped between fields, can reach it.
    pub(crate) fn fits(&self, layer: &Layer) -> bool {
        let n = layer.spec.out_c;
        let arrays = [self.bias.len(), self.multiplier.len(), self.shift.len(), self.weight_scale.len()];
        self.weights.len() >= n.saturating_mul(layer.spec.weights_per_channel())
            && arrays.iter().all(|&len| len >= n)
            && self.out_q.len() / 8 >= n
            && (0..n).all(|c| {
                multiplier_is_valid(self.multiplier.get(c), self.shift.get(c)) && zp_ok(self.out_zp(c))
            })
    }
}

/// A parsed, validated `.milsd` model. Borrows the file bytes; copies nothing large.
#[derive(Debug, Clone)]
pub struct Model<'a> {
    bytes: &'a [u8],
    representation: Representation,
    width: u8,
    name: [u8; 24],
    input_h: usize,
    input_w: usize,
    input_scale: f32,
    input_zp: i32,
    recorded_arena: usize,
    layers: [Option<Layer>; MAX_LAYERS],
    n_layers: usize,
    verifier: Option<Verifier>,
    pieces: bool,
}

/// The optional Line-of-Interest verifier: how candidates are pooled from the maps and
/// the int8 MLP that scores them (layers are 1x1 convolutions on a 1x1 "image").
#[derive(Debug, Clone, Copy)]
pub struct Verifier {
    /// Candidates re-scored (the decoder's best).
    pub candidates: usize,
    /// Points sampled along each candidate.
    pub samples: usize,
    /// Max-pooling bins along the candidate (`samples / bins` points each).
    pub bins: usize,
    /// The layer whose output feature map is sampled (the one before the head).
    pub source_layer: usize,
    /// MLP inputs: `(source channels + head maps) · bins + 4` geometry values.
    pub features: usize,
    scales: usize,
    layers: [Option<Layer>; MAX_VERIFIER_LAYERS],
    n: usize,
}

impl Verifier {
    /// Scale of MLP input `j` (the real feature is `scale · q`, symmetric int8).
    pub fn feature_scales<'a>(&self, model: &Model<'a>) -> LeF32s<'a> {
        let end = self.features.checked_mul(4).and_then(|n| n.checked_add(self.scales));
        LeF32s::new(end.and_then(|end| model.bytes.get(self.scales..end)).unwrap_or(&[]))
    }
    /// The MLP's layers in order; the last has one output, the verification logit.
    pub fn layers(&self) -> impl Iterator<Item = &Layer> + Clone + '_ {
        self.layers.iter().take(self.n).flatten()
    }
    /// Bytes the MLP needs for its input vector and every hidden activation.
    pub fn work_bytes(&self) -> usize {
        crate::plan::VerifierNeeds::of(self.features, self.layers().map(|l| &l.spec)).work_bytes
    }
}

impl<'a> Model<'a> {
    /// Parse and validate a model file. Never panics; every failure is a [`ModelError`].
    pub fn parse(bytes: &'a [u8]) -> Result<Self, ModelError> {
        use layout::header as h;
        if bytes.len() < HEADER_LEN + CRC_LEN {
            return Err(ModelError::Truncated { need: HEADER_LEN + CRC_LEN, have: bytes.len() });
        }
        if bytes.get(..MAGIC.len()) != Some(&MAGIC[..]) {
            return Err(ModelError::BadMagic);
        }
        let version = le::u16_at(bytes, h::VERSION) as u16;
        if !(layout::OLDEST_VERSION..=VERSION).contains(&version) {
            return Err(ModelError::UnsupportedVersion { found: version });
        }
        let declared = le::u32_at(bytes, h::FILE_LEN) as usize;
        if declared != bytes.len() {
            if declared > bytes.len() {
                return Err(ModelError::Truncated { need: declared, have: bytes.len() });
            }
            return Err(ModelError::LengthMismatch { declared, actual: bytes.len() });
        }
        let body = bytes.len() - CRC_LEN;
        let stored = le::u32_at(bytes, body);
        let computed = crc32(bytes.get(..body).unwrap_or(&[]));
        if stored != computed {
            return Err(ModelError::ChecksumMismatch { stored, computed });
        }
        // The header and the layer table have one fixed place; a file saying otherwise
        // was not written by this format.
        let header_len = le::u16_at(bytes, h::HEADER_LEN);
        let table = le::u32_at(bytes, h::TABLE) as usize;
        if header_len != HEADER_LEN || table != HEADER_LEN {
            return Err(ModelError::BadHeader { header_len, table });
        }
        let code = le::u8_at(bytes, h::REPRESENTATION);
        let representation =
            Representation::from_code(code).ok_or(ModelError::UnknownRepresentation { code })?;
        let width = le::u8_at(bytes, h::WIDTH);
        let n_layers = le::u8_at(bytes, h::LAYERS) as usize;
        if n_layers == 0 || n_layers > MAX_LAYERS {
            return Err(ModelError::LayerCount { found: n_layers });
        }
        let table_end = layout::record_at(n_layers);
        if table_end > body {
            return Err(ModelError::Truncated { need: table_end + CRC_LEN, have: bytes.len() });
        }
        let input_h = le::u16_at(bytes, h::INPUT_H);
        let input_w = le::u16_at(bytes, h::INPUT_W);
        let input_scale = le::f32_at(bytes, h::INPUT_SCALE);
        let input_zp = le::i32_at(bytes, h::INPUT_ZP);
        let recorded_arena = le::u32_at(bytes, h::ARENA) as usize;
        let mut name = [0u8; h::NAME_LEN];
        if let Some(stored) = bytes.get(h::NAME..h::NAME + h::NAME_LEN) {
            name.copy_from_slice(stored);
        }
        // The frame convention is fixed: pixel p is stored as p − 128 (zero point −128).
        if !scale_ok(input_scale) || input_zp != INPUT_ZERO_POINT {
            return Err(ModelError::BadQuantization { layer: 0 });
        }

        let file = File { bytes, body, version };
        let flags = le::u8_at(bytes, h::FLAGS);
        // Built in place and filled layer by layer: the model is parsed on an MCU's stack,
        // where another copy of its layer table would be the deepest frame of a run.
        let mut model = Model {
            bytes,
            representation,
            width,
            name,
            input_h,
            input_w,
            input_scale,
            input_zp,
            recorded_arena,
            layers: [None; MAX_LAYERS],
            n_layers,
            verifier: None,
            pieces: flags & FLAG_PIECES != 0,
        };
        let frame = Tensor { h: input_h, w: input_w, c: 1, zp: input_zp, scale: input_scale };
        for i in 0..n_layers {
            let earlier = Earlier { bytes, frame, layers: model.layers.get(..i).unwrap_or_default() };
            let default = earlier.tensor(i).ok_or(ModelError::ShapeChain { layer: i })?;
            let layer = parse_layer(&file, i, default, &earlier)?;
            let p = layer_params_of(bytes, &layer);
            let last = i + 1 == n_layers;
            validate_quant(&layer, &p, i, last)?;
            if last && layer.spec.from.is_some() {
                // The head reads the layer before it: the verifier samples that one, and
                // a streamed run computes only what the head reads.
                return Err(ModelError::ShapeChain { layer: i });
            }
            if let Some(slot) = model.layers.get_mut(i) {
                *slot = Some(layer);
            }
        }
        let c = model.layers().last().map_or(0, |l| l.spec.out_c);
        if c != representation.maps() {
            return Err(ModelError::HeadMismatch { expected: representation.maps(), found: c });
        }
        let known = if version >= 2 { FLAG_VERIFIER | FLAG_PIECES } else { FLAG_VERIFIER };
        if flags & !known != 0 {
            return Err(ModelError::BadFlags { flags });
        }
        if flags & FLAG_VERIFIER != 0 {
            model.verifier = Some(parse_verifier(&file, model.layers.get(..n_layers).unwrap_or(&[]))?);
        }
        let planned = Plan::plain(&model).arena_bytes();
        if planned != recorded_arena {
            return Err(ModelError::ArenaMismatch { recorded: recorded_arena, planned });
        }
        Ok(model)
    }

    /// Output representation of the head.
    pub fn representation(&self) -> Representation {
        self.representation
    }
    /// Width multiplier W the network was built with.
    pub fn width(&self) -> u8 {
        self.width
    }
    /// Model name recorded in the file (UTF-8; empty if it is not valid UTF-8).
    pub fn name(&self) -> &str {
        let end = self.name.iter().position(|&b| b == 0).unwrap_or(self.name.len());
        core::str::from_utf8(&self.name[..end]).unwrap_or("")
    }
    /// Input frame `(height, width)`; the frame is one grayscale channel.
    pub fn input_size(&self) -> (usize, usize) {
        (self.input_h, self.input_w)
    }
    /// Input `(scale, zero point)`: pixel `p` is stored as `p − 128` with scale 1/255.
    pub fn input_quant(&self) -> (f32, i32) {
        (self.input_scale, self.input_zp)
    }
    /// Arena bytes recorded in the file for the plain configuration.
    pub fn recorded_arena_bytes(&self) -> usize {
        self.recorded_arena
    }
    /// The validated layers, in execution order.
    pub fn layers(&self) -> impl Iterator<Item = &Layer> + Clone + '_ {
        self.layers.iter().take(self.n_layers).flatten()
    }
    /// Number of layers.
    pub fn layer_count(&self) -> usize {
        self.n_layers
    }
    /// Layer `i` (`None` past the end).
    pub fn layer(&self, i: usize) -> Option<&Layer> {
        self.layers.get(i).and_then(|l| l.as_ref())
    }
    /// Parameters of a layer of this model.
    pub fn params(&self, layer: &Layer) -> LayerParams<'a> {
        layer_params_of(self.bytes, layer)
    }
    /// The head layer (the last one).
    pub fn head(&self) -> &Layer {
        // n_layers ≥ 1 is validated, so the last slot is filled.
        self.layers().last().unwrap_or_else(|| unreachable_layer())
    }
    /// Whether the model was trained on piece targets: its long lines come out as
    /// overlapping pieces that decoding links (`DecodeOptions::link`).
    pub fn links_pieces(&self) -> bool {
        self.pieces
    }
    /// The LoI verifier section, if the file has one.
    pub fn verifier(&self) -> Option<&Verifier> {
        self.verifier.as_ref()
    }
    /// Total multiply-accumulates per frame.
    pub fn macs(&self) -> u64 {
        self.layers().map(Layer::macs).sum()
    }
    /// Number of weights and biases (the parameter count with BN folded).
    pub fn parameters(&self) -> usize {
        self.layers().map(|l| l.spec.parameters()).sum()
    }
}

#[cold]
fn unreachable_layer() -> &'static Layer {
    // Model::parse rejects models without layers; this is never reached. Returning a
    // static instead of panicking keeps the "no panic on any input" promise provable.
    static EMPTY: Layer = Layer {
        spec: LayerSpec::conv1x1(0, 0, false),
        in_h: 0,
        in_w: 0,
        out_h: 0,
        out_w: 0,
        in_zp: 0,
        in_scale: 1.0,
        weights: (0, 0),
        bias: 0,
        mult: 0,
        shift: 0,
        wscale: 0,
        outq: 0,
    };
    &EMPTY
}

/// CRC-32 (IEEE 802.3), as zlib computes it.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(bytes);
    h.finalize()
}

fn scale_ok(s: f32) -> bool {
    s.is_finite() && s > 0.0 && s < 1e30
}

fn zp_ok(zp: i32) -> bool {
    (-128..=127).contains(&zp)
}

fn check_range(layer: usize, body: usize, offset: usize, len: usize) -> Result<usize, ModelError> {
    let end = offset.checked_add(len);
    match end {
        Some(end) if offset >= HEADER_LEN && end <= body => Ok(offset),
        _ => Err(ModelError::OutOfBounds { layer, offset, len }),
    }
}

/// The file being parsed: its bytes, where the data region ends (the CRC follows) and
/// its format version.
struct File<'a> {
    bytes: &'a [u8],
    body: usize,
    version: u16,
}

impl File<'_> {
    fn u8(&self, o: usize) -> u8 {
        le::u8_at(self.bytes, o)
    }
    fn u16(&self, o: usize) -> usize {
        le::u16_at(self.bytes, o)
    }
    fn u32(&self, o: usize) -> usize {
        le::u32_at(self.bytes, o) as usize
    }
}

/// Shape and quantization of a tensor a layer may read.
#[derive(Debug, Clone, Copy, Default)]
struct Tensor {
    h: usize,
    w: usize,
    c: usize,
    zp: i32,
    scale: f32,
}

impl Tensor {
    fn same_quant(&self, other: &Tensor) -> bool {
        self.zp == other.zp && self.scale.to_bits() == other.scale.to_bits()
    }
}

/// The tensors a layer being parsed may read: buffer 0 the frame, buffer `k + 1` the
/// output of the parsed layer `k` (computed when asked, so parsing holds no table of
/// them: the model is parsed on an MCU's stack).
struct Earlier<'x> {
    bytes: &'x [u8],
    frame: Tensor,
    layers: &'x [Option<Layer>],
}

impl Earlier<'_> {
    fn tensor(&self, b: usize) -> Option<Tensor> {
        let Some(k) = b.checked_sub(1) else { return Some(self.frame) };
        let l = self.layers.get(k)?.as_ref()?;
        let p = layer_params_of(self.bytes, l);
        Some(Tensor { h: l.out_h, w: l.out_w, c: l.spec.out_c, zp: p.out_zp(0), scale: p.out_scale(0) })
    }
}

/// Layer record `i`, reading `default` unless it names an earlier buffer of `earlier`
/// (none for the verifier's MLP, which has no branches).
fn parse_layer(f: &File<'_>, i: usize, default: Tensor, earlier: &Earlier<'_>) -> Result<Layer, ModelError> {
    use layout::record as r;
    let at = layout::record_at(i);
    let code = f.u8(at + r::KIND);
    let kind = layout::kind_of_code(code).ok_or(ModelError::UnknownLayerKind { layer: i, code })?;
    let flags = f.u8(at + r::FLAGS);
    let bad = ModelError::BadShape { layer: i };
    // Version 1 kept the dilation byte reserved (0): every layer had dilation 1.
    let dilation = match (f.version, f.u8(at + r::DILATION)) {
        (1, 0) => 1,
        (1, _) => return Err(bad),
        (_, d) => d as usize,
    };
    // Before version 3 the branch fields were reserved (0): every layer read the one before.
    let reserved = if f.version >= 3 { r::RESERVED.start } else { r::FROM };
    if !le::zeros(f.bytes, at + reserved..at + r::RESERVED.end) {
        return Err(bad);
    }
    let (from, context) = (f.u8(at + r::FROM) as usize, f.u8(at + r::CONTEXT) as usize);
    let shift = f.u8(at + r::CONTEXT_SHIFT) as usize;
    // A branch reads a buffer before the default one (`from − 1 + 1 < i`).
    let input = match from {
        0 => default,
        k if k < i => earlier.tensor(k).ok_or(ModelError::ShapeChain { layer: i })?,
        _ => return Err(ModelError::ShapeChain { layer: i }),
    };
    let context = match context {
        0 => None,
        k if k <= i && kind == LayerKind::Conv1x1 && shift <= MAX_CONTEXT_SHIFT => {
            Some((k, earlier.tensor(k).ok_or(ModelError::ShapeChain { layer: i })?))
        }
        _ => return Err(bad),
    };
    if context.is_none() && shift != 0 {
        return Err(bad);
    }
    let in_c = f.u16(at + r::IN_C);
    let spec = LayerSpec {
        kind,
        stride: f.u8(at + r::STRIDE) as usize,
        dilation,
        relu: flags & layout::FLAG_RELU != 0,
        upsample: flags & layout::FLAG_UPSAMPLE != 0,
        in_c,
        out_c: f.u16(at + r::OUT_C),
        from: from.checked_sub(1).map(|k| k as u8),
        context: context.map(|(k, t)| Context::new(k - 1, shift, t.c)),
    };
    let (in_h, in_w) = (f.u16(at + r::IN_H), f.u16(at + r::IN_W));
    let (out_h, out_w) = (f.u16(at + r::OUT_H), f.u16(at + r::OUT_W));
    let known_flags = layout::FLAG_RELU | layout::FLAG_UPSAMPLE;
    if flags & !known_flags != 0 {
        return Err(bad);
    }
    if !shape_ok(&spec, (in_h, in_w), (out_h, out_w)) {
        return Err(bad);
    }
    if (in_h, in_w, spec.main_c()) != (input.h, input.w, input.c) {
        return Err(ModelError::ShapeChain { layer: i });
    }
    // The context covers the input's grid at 2^shift coarser, and shares its
    // quantization: the 1x1's one multiplier per channel serves both parts.
    if let (Some((_, t)), Some(c)) = (context, spec.context) {
        if (t.h, t.w) != (c.coarse(in_h), c.coarse(in_w)) || spec.main_c() + t.c != spec.in_c {
            return Err(ModelError::ShapeChain { layer: i });
        }
        if !t.same_quant(&input) {
            return Err(ModelError::BadQuantization { layer: i });
        }
    }
    let (in_zp, in_scale) = (input.zp, input.scale);
    use layout::Array as A;
    let bytes = |a: A| a.bytes(spec.out_c, spec.weights_per_channel());
    let array = |a: A| check_range(i, f.body, f.u32(at + a.field()), bytes(a));
    Ok(Layer {
        spec,
        in_h,
        in_w,
        out_h,
        out_w,
        in_zp,
        in_scale,
        weights: (array(A::Weights)?, bytes(A::Weights)),
        bias: array(A::Bias)?,
        mult: array(A::Multiplier)?,
        shift: array(A::Shift)?,
        wscale: array(A::WeightScale)?,
        outq: array(A::OutQuant)?,
    })
}

/// The verifier record after the layer table and its MLP layer records after it.
fn parse_verifier(f: &File<'_>, backbone: &[Option<Layer>]) -> Result<Verifier, ModelError> {
    use layout::verifier as v;
    let n = backbone.len();
    let r = layout::record_at(n);
    let bad = ModelError::BadVerifier;
    if r + LAYER_LEN > f.body {
        return Err(ModelError::Truncated { need: r + LAYER_LEN + CRC_LEN, have: f.bytes.len() });
    }
    let m = f.u8(r + v::LAYERS) as usize;
    let samples = f.u8(r + v::SAMPLES) as usize;
    let bins = f.u8(r + v::BINS) as usize;
    let source_layer = f.u8(r + v::SOURCE) as usize;
    let (candidates, features) = (f.u16(r + v::CANDIDATES), f.u16(r + v::FEATURES));
    if !(1..=MAX_VERIFIER_LAYERS).contains(&m)
        || !(1..=8).contains(&bins)
        || !(2..=64).contains(&samples)
        || !samples.is_multiple_of(bins)
        || !(1..=MAX_CANDIDATES).contains(&candidates)
        || !le::zeros(f.bytes, r + v::RESERVED.start..r + v::RESERVED.end)
    {
        return Err(bad);
    }
    // The sampled map must be the one before the head: both outlive the plain run.
    let (Some(Some(src)), Some(Some(head))) = (backbone.get(source_layer), backbone.last()) else {
        return Err(bad);
    };
    if source_layer + 2 != n || features != (src.spec.out_c + head.spec.out_c) * bins + 4 {
        return Err(bad);
    }
    let scales = check_range(n, f.body, f.u32(r + v::SCALES), 4 * features)?;
    if (0..features).any(|j| !scale_ok(le::f32_at(f.bytes, scales + 4 * j))) {
        return Err(bad);
    }
    let end = layout::record_at(n + 1 + m);
    if end > f.body {
        return Err(ModelError::Truncated { need: end + CRC_LEN, have: f.bytes.len() });
    }
    let mut layers = [None; MAX_VERIFIER_LAYERS];
    // Inputs are symmetric int8 with their scales folded into the first layer's weights.
    let (mut c, mut zp, mut scale) = (features, 0, 1.0);
    for (j, slot) in layers.iter_mut().enumerate().take(m) {
        let i = n + 1 + j;
        let input = Tensor { h: 1, w: 1, c, zp, scale };
        let layer = parse_layer(f, i, input, &Earlier { bytes: f.bytes, frame: input, layers: &[] })?;
        if layer.spec.kind != LayerKind::Conv1x1 {
            return Err(bad);
        }
        let p = layer_params_of(f.bytes, &layer);
        validate_quant(&layer, &p, i, false)?;
        (c, zp, scale) = (layer.spec.out_c, p.out_zp(0), p.out_scale(0));
        *slot = Some(layer);
    }
    if c != 1 {
        return Err(bad);
    }
    Ok(Verifier { candidates, samples, bins, source_layer, features, scales, layers, n: m })
}

/// Whether `spec` on a stored input of `(in_h, in_w)` computes an output of
/// `(out_h, out_w)`, with a stride, dilation, channel counts and sizes a model file may
/// hold: the parser's check of every layer, and `kernels::run_layer`'s of a layer it is
/// given (a [`Layer`]'s fields are public). Within these limits no size overflows.
pub(crate) fn shape_ok(
    spec: &LayerSpec,
    (in_h, in_w): (usize, usize),
    (out_h, out_w): (usize, usize),
) -> bool {
    let kind_ok = match spec.kind {
        LayerKind::Conv3x3 => (1..=MAX_DILATION).contains(&spec.dilation) && spec.context.is_none(),
        LayerKind::Conv1x1 => spec.dilation == 1 && spec.stride == 1 && !spec.upsample,
    };
    let dims_ok = |v: usize, max: usize| (1..=max).contains(&v);
    kind_ok
        && (1..=2).contains(&spec.stride)
        && dims_ok(spec.in_c, MAX_CHANNELS)
        && dims_ok(spec.main_c(), MAX_CHANNELS)
        && dims_ok(spec.out_c, MAX_CHANNELS)
        && dims_ok(in_h, MAX_DIM)
        && dims_ok(in_w, MAX_DIM)
        && (out_h, out_w) == spec.out_size((in_h, in_w))
        && out_h <= MAX_DIM
        && out_w <= MAX_DIM
}

fn layer_params_of<'a>(b: &'a [u8], l: &Layer) -> LayerParams<'a> {
    let n = l.spec.out_c.saturating_mul(4);
    // Ranges were checked against the file length in `parse_layer`; `get` keeps this
    // function panic-free even if called with a layer of another model, or one whose
    // public fields were changed.
    let slice = |o: usize, len: usize| b.get(o..).and_then(|s| s.get(..len)).unwrap_or(&[]);
    LayerParams {
        weights: bytemuck::cast_slice(slice(l.weights.0, l.weights.1)),
        bias: LeI32s::new(slice(l.bias, n)),
        multiplier: LeI32s::new(slice(l.mult, n)),
        shift: LeI32s::new(slice(l.shift, n)),
        weight_scale: LeF32s::new(slice(l.wscale, n)),
        out_q: slice(l.outq, l.spec.out_c.saturating_mul(8)),
    }
}

fn validate_quant(l: &Layer, p: &LayerParams<'_>, i: usize, last: bool) -> Result<(), ModelError> {
    let (zp0, s0) = (p.out_zp(0), p.out_scale(0));
    for c in 0..l.spec.out_c {
        let (m, s) = (p.multiplier.get(c), p.shift.get(c));
        if !multiplier_is_valid(m, s) {
            return Err(ModelError::BadMultiplier { layer: i, channel: c });
        }
        let ws = p.weight_scale.get(c);
        if !scale_ok(ws) || !scale_ok(p.out_scale(c)) || !zp_ok(p.out_zp(c)) {
            return Err(ModelError::BadQuantization { layer: i });
        }
        if !last && (p.out_zp(c) != zp0 || p.out_scale(c).to_bits() != s0.to_bits()) {
            return Err(ModelError::NonUniformActivation { layer: i });
        }
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod testing {
    //! Build a single layer over an owned byte blob, for kernel tests.
    use super::*;
    use std::vec::Vec;

    /// A layer and the bytes its parameters live in.
    pub struct OwnedLayer {
        pub layer: Layer,
        pub blob: Vec<u8>,
    }

    impl OwnedLayer {
        /// `spec` on a stored input of `in_hw`, reading zero point `in_zp`; one entry of
        /// `bias`, `mult`, `shift` and `out_zp` per output channel.
        pub fn new(
            spec: LayerSpec,
            in_hw: (usize, usize),
            in_zp: i32,
            weights: &[i8],
            (bias, mult, shift, out_zp): (&[i32], &[i32], &[i32], &[i32]),
        ) -> Self {
            let out_c = spec.out_c;
            let mut blob = Vec::new();
            let mut push = |bytes: &[u8]| {
                let at = blob.len();
                blob.extend_from_slice(bytes);
                at
            };
            let w_off = push(bytemuck::cast_slice(weights));
            let le = |v: &[i32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
            let b_off = push(&le(bias));
            let m_off = push(&le(mult));
            let s_off = push(&le(shift));
            let ws: Vec<u8> = (0..out_c).flat_map(|_| 0.01f32.to_le_bytes()).collect();
            let ws_off = push(&ws);
            let oq: Vec<u8> =
                out_zp.iter().flat_map(|z| 0.1f32.to_le_bytes().into_iter().chain(z.to_le_bytes())).collect();
            let q_off = push(&oq);
            let (out_h, out_w) = spec.out_size(in_hw);
            let layer = Layer {
                spec,
                in_h: in_hw.0,
                in_w: in_hw.1,
                out_h,
                out_w,
                in_zp,
                in_scale: 0.01,
                weights: (w_off, weights.len()),
                bias: b_off,
                mult: m_off,
                shift: s_off,
                wscale: ws_off,
                outq: q_off,
            };
            OwnedLayer { layer, blob }
        }

        pub fn params(&self) -> LayerParams<'_> {
            layer_params_of(&self.blob, &self.layer)
        }
    }
}
