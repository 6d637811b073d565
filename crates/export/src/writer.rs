//! Serialisation to the `.milsd` byte layout (docs/model-format.md).

use crate::QuantLayer;
use crate::{ExportError, QuantizedModel};
use milsd_core::format::{
    CRC_LEN, FLAG_VERIFIER, HEADER_LEN, INPUT_SCALE, INPUT_ZERO_POINT, LAYER_LEN, MAGIC, VERSION, crc32,
};
use milsd_core::plan::VerifierNeeds;
use milsd_core::stream::{StreamConfig, StreamPlan};
use milsd_core::{LayerKind, Model, Plan};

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
    let mut out = vec![0u8; HEADER_LEN + (n + v_records) * LAYER_LEN];
    out[..8].copy_from_slice(&MAGIC);
    put_u16(&mut out, 8, VERSION as usize);
    put_u16(&mut out, 10, HEADER_LEN);
    out[16] = q.representation.code();
    out[17] = q.width;
    out[18] = n as u8;
    out[19] = if q.verifier.is_some() { FLAG_VERIFIER } else { 0 };
    put_u16(&mut out, 20, q.input.0);
    put_u16(&mut out, 22, q.input.1);
    put_u32(&mut out, 24, INPUT_SCALE.to_bits());
    put_u32(&mut out, 28, INPUT_ZERO_POINT as u32);
    let kernel = |l: &QuantLayer| match l.kind {
        LayerKind::Conv3x3 => 9,
        LayerKind::Conv1x1 => 1,
    };
    let verifier = q.verifier.as_ref().map(|v| VerifierNeeds {
        work_bytes: v.feature_scales.len() + v.layers.iter().map(|l| l.out_c).sum::<usize>(),
        scratch: v.layers.iter().map(|l| l.in_c).max().unwrap_or(0),
    });
    let plan = Plan::from_sizes(
        q.input.0 * q.input.1,
        q.layers.iter().map(|l| (l.out_hw.0 * l.out_hw.1 * l.out_c, kernel(l) * l.in_c)),
        verifier,
    );
    put_u32(&mut out, 32, plan.arena_bytes() as u32);
    put_u32(&mut out, 36, HEADER_LEN as u32);
    let name = q.name.as_bytes();
    let keep = name.len().min(23);
    out[40..40 + keep].copy_from_slice(&name[..keep]);
    for (i, l) in q.layers.iter().enumerate() {
        write_layer(&mut out, HEADER_LEN + i * LAYER_LEN, l);
    }
    if let Some(v) = &q.verifier {
        let r = HEADER_LEN + n * LAYER_LEN;
        out[r] = v.layers.len() as u8;
        out[r + 1] = v.samples as u8;
        out[r + 2] = v.bins as u8;
        out[r + 3] = v.source_layer as u8;
        put_u16(&mut out, r + 4, v.candidates);
        put_u16(&mut out, r + 6, v.feature_scales.len());
        let scales = append(&mut out, &le_bytes(&v.feature_scales, f32::to_le_bytes));
        put_u32(&mut out, r + 8, scales as u32);
        for (j, l) in v.layers.iter().enumerate() {
            write_layer(&mut out, r + (1 + j) * LAYER_LEN, l);
        }
    }
    let total = out.len() + CRC_LEN;
    put_u32(&mut out, 12, total as u32);
    let crc = crc32(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Model::parse(&out)?;
    Ok(out)
}

/// One layer record at `r` and its data arrays at the end of `out`.
fn write_layer(out: &mut Vec<u8>, r: usize, l: &QuantLayer) {
    out[r] = match l.kind {
        LayerKind::Conv3x3 => 0,
        LayerKind::Conv1x1 => 1,
    };
    out[r + 1] = l.stride as u8;
    out[r + 2] = l.relu as u8 | (l.upsample as u8) << 1;
    put_u16(out, r + 4, l.in_c);
    put_u16(out, r + 6, l.out_c);
    put_u16(out, r + 8, l.in_hw.0);
    put_u16(out, r + 10, l.in_hw.1);
    put_u16(out, r + 12, l.out_hw.0);
    put_u16(out, r + 14, l.out_hw.1);
    let w = append(out, &le_bytes(&l.weights, i8::to_le_bytes));
    let b = append(out, &le_bytes(&l.bias, i32::to_le_bytes));
    let m = append(out, &le_bytes(&l.multiplier, i32::to_le_bytes));
    let s = append(out, &le_bytes(&l.shift, i32::to_le_bytes));
    let ws = append(out, &le_bytes(&l.weight_scale, f32::to_le_bytes));
    let oq: Vec<u8> =
        l.out_q.iter().flat_map(|&(s, z)| s.to_le_bytes().into_iter().chain(z.to_le_bytes())).collect();
    let q = append(out, &oq);
    for (k, off) in [w, b, m, s, ws, q].into_iter().enumerate() {
        put_u32(out, r + 16 + 4 * k, off as u32);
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
