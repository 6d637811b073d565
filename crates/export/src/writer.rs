//! Serialisation to the `.milsd` byte layout (docs/model-format.md).

use crate::QuantLayer;
use crate::{ExportError, QuantizedModel};
use milsd_core::format::layout::{
    self, Array, CRC_LEN, FLAG_PIECES, FLAG_RELU, FLAG_UPSAMPLE, FLAG_VERIFIER, HEADER_LEN, LAYER_LEN, MAGIC,
    VERSION, header, record,
};
use milsd_core::format::{INPUT_SCALE, INPUT_ZERO_POINT, crc32};
use milsd_core::plan::VerifierNeeds;
use milsd_core::stream::{StreamConfig, StreamPlan};
use milsd_core::{Model, Plan};

fn put_u16(b: &mut [u8], o: usize, v: usize) {
    b[o..o + 2].copy_from_slice(&(v as u16).to_le_bytes());
}
fn put_u32(b: &mut [u8], o: usize, v: u32) {
    b[o..o + 4].copy_from_slice(&v.to_le_bytes());
}

/// Append `data` 4-byte aligned and return its offset.
fn append(out: &mut Vec<u8>, data: &[u8]) -> usize {
    while !out.len().is_multiple_of(4) {
        out.push(0);
    }
    let at = out.len();
    out.extend_from_slice(data);
    at
}

fn le_bytes<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    v.iter().flat_map(|&x| f(x)).collect()
}

/// Write a quantized model; the result is parsed back to prove it valid.
pub fn write_model(q: &QuantizedModel) -> Result<Vec<u8>, ExportError> {
    let n = q.layers.len();
    let v_records = q.verifier.as_ref().map_or(0, |v| 1 + v.layers.len());
    let mut out = vec![0u8; layout::record_at(n + v_records)];
    out[..MAGIC.len()].copy_from_slice(&MAGIC);
    put_u16(&mut out, header::VERSION, VERSION as usize);
    put_u16(&mut out, header::HEADER_LEN, HEADER_LEN);
    out[header::REPRESENTATION] = q.representation.code();
    out[header::WIDTH] = q.width;
    out[header::LAYERS] = n as u8;
    out[header::FLAGS] =
        if q.verifier.is_some() { FLAG_VERIFIER } else { 0 } | if q.pieces { FLAG_PIECES } else { 0 };
    put_u16(&mut out, header::INPUT_H, q.input.0);
    put_u16(&mut out, header::INPUT_W, q.input.1);
    put_u32(&mut out, header::INPUT_SCALE, INPUT_SCALE.to_bits());
    put_u32(&mut out, header::INPUT_ZP, INPUT_ZERO_POINT as u32);
    let verifier = q
        .verifier
        .as_ref()
        .map(|v| VerifierNeeds::of(v.feature_scales.len(), v.layers.iter().map(|l| &l.spec)));
    let plan = Plan::from_sizes(
        q.input.0 * q.input.1,
        q.layers.iter().map(|l| (&l.spec, l.out_hw.0 * l.out_hw.1 * l.spec.out_c)),
        verifier,
    );
    put_u32(&mut out, header::ARENA, plan.arena_bytes() as u32);
    put_u32(&mut out, header::TABLE, HEADER_LEN as u32);
    let name = q.name.as_bytes();
    let keep = name.len().min(header::NAME_LEN - 1);
    out[header::NAME..header::NAME + keep].copy_from_slice(&name[..keep]);
    for (i, l) in q.layers.iter().enumerate() {
        write_layer(&mut out, layout::record_at(i), l);
    }
    if let Some(v) = &q.verifier {
        use layout::verifier as f;
        let r = layout::record_at(n);
        out[r + f::LAYERS] = v.layers.len() as u8;
        out[r + f::SAMPLES] = v.samples as u8;
        out[r + f::BINS] = v.bins as u8;
        out[r + f::SOURCE] = v.source_layer as u8;
        put_u16(&mut out, r + f::CANDIDATES, v.candidates);
        put_u16(&mut out, r + f::FEATURES, v.feature_scales.len());
        let scales = append(&mut out, &le_bytes(&v.feature_scales, f32::to_le_bytes));
        put_u32(&mut out, r + f::SCALES, scales as u32);
        for (j, l) in v.layers.iter().enumerate() {
            write_layer(&mut out, layout::record_at(n + 1 + j), l);
        }
    }
    let total = out.len() + CRC_LEN;
    put_u32(&mut out, header::FILE_LEN, total as u32);
    let crc = crc32(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Model::parse(&out)?;
    Ok(out)
}

/// One layer record at `r` and its data arrays at the end of `out`.
fn write_layer(out: &mut Vec<u8>, r: usize, l: &QuantLayer) {
    debug_assert!(r + LAYER_LEN <= out.len());
    let spec = &l.spec;
    out[r + record::KIND] = layout::kind_code(spec.kind);
    out[r + record::STRIDE] = spec.stride as u8;
    out[r + record::FLAGS] =
        if spec.relu { FLAG_RELU } else { 0 } | if spec.upsample { FLAG_UPSAMPLE } else { 0 };
    out[r + record::DILATION] = spec.dilation as u8;
    out[r + record::FROM] = spec.from.map_or(0, |k| k + 1);
    out[r + record::CONTEXT] = spec.context.map_or(0, |c| c.layer() as u8 + 1);
    out[r + record::CONTEXT_SHIFT] = spec.context.map_or(0, |c| c.shift() as u8);
    put_u16(out, r + record::IN_C, spec.in_c);
    put_u16(out, r + record::OUT_C, spec.out_c);
    put_u16(out, r + record::IN_H, l.in_hw.0);
    put_u16(out, r + record::IN_W, l.in_hw.1);
    put_u16(out, r + record::OUT_H, l.out_hw.0);
    put_u16(out, r + record::OUT_W, l.out_hw.1);
    let oq: Vec<u8> =
        l.out_q.iter().flat_map(|&(s, z)| s.to_le_bytes().into_iter().chain(z.to_le_bytes())).collect();
    for array in Array::ALL {
        let data = match array {
            Array::Weights => le_bytes(&l.weights, i8::to_le_bytes),
            Array::Bias => le_bytes(&l.bias, i32::to_le_bytes),
            Array::Multiplier => le_bytes(&l.multiplier, i32::to_le_bytes),
            Array::Shift => le_bytes(&l.shift, i32::to_le_bytes),
            Array::WeightScale => le_bytes(&l.weight_scale, f32::to_le_bytes),
            Array::OutQuant => oq.clone(),
        };
        let at = append(out, &data);
        put_u32(out, r + array.field(), at as u32);
    }
}

/// The model as a C header: a `const` byte array (aligned for the engine) and its
/// arena size, for firmware that does not use Rust's `include_bytes!`.
pub fn c_header(bytes: &[u8], symbol: &str) -> Result<String, ExportError> {
    let model = Model::parse(bytes)?;
    let arena = Plan::plain(&model).arena_bytes();
    let streamed = StreamPlan::new(&model, StreamConfig::default()).arena_bytes();
    let streamed_tta =
        StreamPlan::new(&model, StreamConfig { tta: true, ..Default::default() }).arena_bytes();
    let upper = symbol.to_ascii_uppercase();
    let mut s = format!(
        "/* Generated by `milsd export`: {name}, {len} bytes, {macs} MACs per frame. */\n\
         #ifndef {upper}_H\n#define {upper}_H\n#include <stdint.h>\n\n\
         /* Arena bytes: the plain plan; the streamed plan (milsd_detect's, band 1, top-300), without and with TTA. */\n\
         #define {upper}_ARENA_BYTES {arena}u\n#define {upper}_STREAMED_ARENA_BYTES {streamed}u\n\
         #define {upper}_STREAMED_TTA_ARENA_BYTES {streamed_tta}u\n#define {upper}_LEN {len}u\n\n\
         __attribute__((aligned(4))) static const uint8_t {symbol}[{len}] = {{\n",
        name = model.name(),
        len = bytes.len(),
        macs = model.macs(),
    );
    for chunk in bytes.chunks(16) {
        s.push_str("   ");
        for b in chunk {
            s.push_str(&format!(" 0x{b:02x},"));
        }
        s.push('\n');
    }
    s.push_str(&format!("}};\n\n#endif /* {upper}_H */\n"));
    Ok(s)
}
