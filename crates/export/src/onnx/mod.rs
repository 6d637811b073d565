//! ONNX export (opset 13), for runtimes and toolchains other than the engine: ST Edge AI
//! / X-CUBE-AI, TFLite converters, onnxruntime on a host or an accelerator.
//!
//! - [`qdq`]: a `.milsd` model as a QDQ graph. The int8 weights stay int8 behind a
//!   per-axis (axis 0) `DequantizeLinear`, the biases int32 at scale
//!   `s_in · s_w[c]`, every activation is one per-tensor `QuantizeLinear` →
//!   `DequantizeLinear` pair with the engine's scale and zero point. The head has one
//!   scale per map, so it becomes one single-map convolution per map, concatenated:
//!   runtimes that allow only per-tensor activation scales take the graph unchanged.
//! - [`float`]: a float network (BN folded) as plain `Conv`/`Relu`/`Resize`.
//!
//! Both take `image`, `[1, 1, H, W]` f32, the grayscale frame's pixels divided by 255,
//! and give `maps`, `[1, maps, H/2, W/2]` f32, the head's maps (the center map as
//! logits). The nearest x2 upsampling is `Resize` (nearest, asymmetric, floor). In the
//! QDQ graph layer `i`'s int8 output is `layer{i}.q{g}` for its channel group `g`
//! (one group, `g = 0`, except for the head: one per map), for checking a runtime
//! against the engine layer by layer.

pub mod proto;

use crate::{ExportError, FloatNetwork};
use milsd_core::LayerSpec;
use milsd_core::format::Model;
use proto::*;

/// The opset the graphs use (per-axis `DequantizeLinear` needs 13).
pub const OPSET: i64 = 13;
/// The ONNX IR version of opset 13.
const IR_VERSION: i64 = 7;
/// Name of the graph input.
pub const INPUT: &str = "image";
/// Name of the graph output.
pub const OUTPUT: &str = "maps";

/// A `.milsd` model as QDQ ONNX bytes.
pub fn qdq(model: &Model<'_>) -> Result<Vec<u8>, ExportError> {
    let mut g = Graph::default();
    let (s_in, zp_in) = model.input_quant();
    g.scalar_quant("input", s_in, zp_in, 0)?;
    g.node("QuantizeLinear", &[INPUT, "input.scale", "input.zp"], "input.q", vec![]);
    g.node("DequantizeLinear", &["input.q", "input.scale", "input.zp"], "input", vec![]);
    let mut tensors = vec!["input".to_string()];
    let last = model.layer_count().saturating_sub(1);
    for (i, layer) in model.layers().enumerate() {
        let spec = layer.spec;
        let p = model.params(layer);
        let x = g.layer_input(i, &spec, &tensors, (layer.in_h, layer.in_w));
        let x_up = g.upsampled(&x, i, &spec);
        let (k, in_c) = (spec.kernel(), spec.in_c);
        let per_channel = spec.weights_per_channel();
        let quant = |c: usize| (p.out_scale(c), p.out_zp(c));
        let out = if i == last { OUTPUT.to_string() } else { format!("layer{i}") };
        let groups = groups(spec.out_c, quant);
        let mut outputs = Vec::new();
        for (group, channels) in groups.iter().cloned().enumerate() {
            let n = channels.len();
            let name = |what: &str| format!("layer{i}.{what}{group}");
            let mut w = Vec::with_capacity(n * per_channel);
            for c in channels.clone() {
                let ohwi = p.weights.get(c * per_channel..(c + 1) * per_channel).ok_or(shape(i))?;
                w.extend(oihw(ohwi, k, in_c));
            }
            let w_scale: Vec<f32> = channels.clone().map(|c| p.weight_scale.get(c)).collect();
            let b: Vec<i32> = channels.clone().map(|c| p.bias.get(c)).collect();
            let b_scale: Vec<f32> = w_scale.iter().map(|s| layer.in_scale * s).collect();
            let dims = [n as i64, in_c as i64, k as i64, k as i64];
            g.init(&name("w"), &dims, data_type::INT8, w.iter().map(|&v| v as u8).collect());
            g.init_f32(&name("w_scale"), &[n as i64], &w_scale);
            g.init(&name("w_zp"), &[n as i64], data_type::INT8, vec![0; n]);
            g.init(&name("b"), &[n as i64], data_type::INT32, le(&b));
            g.init_f32(&name("b_scale"), &[n as i64], &b_scale);
            g.init(&name("b_zp"), &[n as i64], data_type::INT32, vec![0; 4 * n]);
            let axis0 = vec![int("axis", 0)];
            g.node(
                "DequantizeLinear",
                &[&name("w"), &name("w_scale"), &name("w_zp")],
                &name("wdq"),
                axis0.clone(),
            );
            g.node("DequantizeLinear", &[&name("b"), &name("b_scale"), &name("b_zp")], &name("bdq"), axis0);
            g.node("Conv", &[&x_up, &name("wdq"), &name("bdq")], &name("conv"), conv_attributes(&spec));
            let mut y = name("conv");
            if spec.relu {
                g.node("Relu", &[&y], &name("relu"), vec![]);
                y = name("relu");
            }
            let (s, zp) = quant(channels.start);
            let yq = format!("layer{i}.y{group}");
            g.scalar_quant(&yq, s, zp, i)?;
            let (scale, zp) = (format!("{yq}.scale"), format!("{yq}.zp"));
            g.node("QuantizeLinear", &[&y, &scale, &zp], &name("q"), vec![]);
            // One group is the layer's output; several are concatenated into it.
            let dq = if groups.len() == 1 { out.clone() } else { name("dq") };
            g.node("DequantizeLinear", &[&name("q"), &scale, &zp], &dq, vec![]);
            outputs.push(dq);
        }
        if groups.len() > 1 {
            let refs: Vec<&str> = outputs.iter().map(String::as_str).collect();
            g.node("Concat", &refs, &out, vec![int("axis", 1)]);
        }
        tensors.push(out);
    }
    let head = model.head();
    Ok(g.finish(model.input_size(), (head.spec.out_c, head.out_h, head.out_w), metadata(model)))
}

/// A float network (BN folded) as ONNX bytes: the trained model before quantization.
pub fn float(net: &FloatNetwork) -> Result<Vec<u8>, ExportError> {
    let mut g = Graph::default();
    let mut tensors = vec![INPUT.to_string()];
    let last = net.layers.len().saturating_sub(1);
    let mut size = net.input;
    for (i, (layer, in_hw)) in net.layers.iter().zip(net.input_shapes()).enumerate() {
        let spec = layer.spec;
        size = spec.out_size(in_hw);
        let x = g.layer_input(i, &spec, &tensors, in_hw);
        let x_up = g.upsampled(&x, i, &spec);
        let (k, in_c, per_channel) = (spec.kernel(), spec.in_c, spec.weights_per_channel());
        if layer.weights.len() != spec.out_c * per_channel || layer.bias.len() != spec.out_c {
            return Err(shape(i));
        }
        let w: Vec<f32> = layer.weights.chunks_exact(per_channel).flat_map(|c| oihw(c, k, in_c)).collect();
        let dims = [spec.out_c as i64, in_c as i64, k as i64, k as i64];
        let (wn, bn) = (format!("layer{i}.w"), format!("layer{i}.b"));
        g.init_f32(&wn, &dims, &w);
        g.init_f32(&bn, &[spec.out_c as i64], &layer.bias);
        let out = if i == last { OUTPUT.to_string() } else { format!("layer{i}") };
        let conv = if spec.relu { format!("layer{i}.conv") } else { out.clone() };
        g.node("Conv", &[&x_up, &wn, &bn], &conv, conv_attributes(&spec));
        if spec.relu {
            g.node("Relu", &[&conv], &out, vec![]);
        }
        tensors.push(out);
    }
    let meta =
        vec![entry("milsd.representation", net.representation.name()), entry("milsd.width", net.width)];
    let maps = net.layers.last().map_or(0, |l| l.spec.out_c);
    Ok(g.finish(net.input, (maps, size.0, size.1), meta))
}

/// What a runtime needs beside the graph to decode the maps as the engine does.
fn metadata(model: &Model<'_>) -> Vec<StringStringEntryProto> {
    let p = model.params(model.head());
    let scales: Vec<String> =
        (0..model.head().spec.out_c).map(|m| format!("{}:{}", p.out_scale(m), p.out_zp(m))).collect();
    vec![
        entry("milsd.name", model.name()),
        entry("milsd.representation", model.representation().name()),
        entry("milsd.width", model.width()),
        entry("milsd.links_pieces", model.links_pieces()),
        entry("milsd.head_quant", scales.join(",")),
    ]
}

fn entry(key: &str, value: impl ToString) -> StringStringEntryProto {
    StringStringEntryProto { key: key.to_string(), value: value.to_string() }
}

/// Runs of consecutive output channels that share `(scale, zero point)`.
fn groups(out_c: usize, quant: impl Fn(usize) -> (f32, i32)) -> Vec<std::ops::Range<usize>> {
    let mut out: Vec<std::ops::Range<usize>> = Vec::new();
    for c in 0..out_c {
        match out.last_mut() {
            Some(r) if quant(r.start) == quant(c) => r.end = c + 1,
            _ => out.push(c..c + 1),
        }
    }
    out
}

/// One output channel's weights `[ky][kx][in_c]` as ONNX lays them, `[in_c][ky][kx]`.
fn oihw<T: Copy>(ohwi: &[T], k: usize, in_c: usize) -> impl Iterator<Item = T> + '_ {
    (0..in_c).flat_map(move |ic| (0..k * k).map(move |t| ohwi[t * in_c + ic]))
}

fn shape(layer: usize) -> ExportError {
    ExportError::Shape { layer, what: "weights or biases do not match the layer's shape" }
}

fn conv_attributes(spec: &LayerSpec) -> Vec<AttributeProto> {
    let (k, s, p, d) = (spec.kernel() as i64, spec.stride as i64, spec.pad() as i64, spec.dilation as i64);
    vec![
        ints("kernel_shape", &[k, k]),
        ints("strides", &[s, s]),
        ints("pads", &[p, p, p, p]),
        ints("dilations", &[d, d]),
    ]
}

fn int(name: &str, i: i64) -> AttributeProto {
    AttributeProto { name: name.into(), r#type: attribute_type::INT, i, ..Default::default() }
}

fn ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto { name: name.into(), r#type: attribute_type::INTS, ints: v.to_vec(), ..Default::default() }
}

fn string(name: &str, s: &str) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: attribute_type::STRING,
        s: s.as_bytes().to_vec(),
        ..Default::default()
    }
}

fn le<T: bytemuck::NoUninit>(v: &[T]) -> Vec<u8> {
    // Every target the exporter runs on is little-endian, as ONNX's raw_data is.
    bytemuck::cast_slice(v).to_vec()
}

fn tensor_value(name: &str, elem_type: i32, dims: &[i64]) -> ValueInfoProto {
    let dim = dims.iter().map(|&d| Dimension { dim_value: Some(d) }).collect();
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto { elem_type, shape: Some(TensorShapeProto { dim }) }),
        }),
    }
}

/// Nodes and initializers as they are added.
#[derive(Default)]
struct Graph {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
}

impl Graph {
    fn node(&mut self, op: &str, inputs: &[&str], output: &str, attribute: Vec<AttributeProto>) {
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.to_string()],
            name: output.to_string(),
            op_type: op.to_string(),
            attribute,
        });
    }

    fn init(&mut self, name: &str, dims: &[i64], data_type: i32, raw_data: Vec<u8>) {
        self.initializers.push(TensorProto { dims: dims.to_vec(), data_type, name: name.into(), raw_data });
    }

    fn init_f32(&mut self, name: &str, dims: &[i64], v: &[f32]) {
        self.init(name, dims, data_type::FLOAT, le(v));
    }

    /// Scalars `{name}.scale` (f32) and `{name}.zp` (int8) of a per-tensor quantization.
    fn scalar_quant(&mut self, name: &str, scale: f32, zp: i32, layer: usize) -> Result<(), ExportError> {
        let zp =
            i8::try_from(zp).map_err(|_| ExportError::Shape { layer, what: "zero point outside int8" })?;
        self.init_f32(&format!("{name}.scale"), &[], &[scale]);
        self.init(&format!("{name}.zp"), &[], data_type::INT8, vec![zp as u8]);
        Ok(())
    }

    /// `x`, or `x` nearest-upsampled x2 when layer `i` reads it so.
    /// The tensor layer `i` reads (`tensors[b]`: buffer `b`, 0 the input): its main
    /// input, or with a context the main input and the context (nearest `Resize` by
    /// `2^shift`, sliced to the input's `hw`) concatenated along the channels.
    fn layer_input(
        &mut self,
        i: usize,
        spec: &LayerSpec,
        tensors: &[String],
        (h, w): (usize, usize),
    ) -> String {
        let tensor = |b: usize| tensors.get(b).cloned().unwrap_or_default();
        let main = tensor(spec.input_buffer(i));
        let (Some(c), Some(b)) = (spec.context, spec.context_buffer()) else { return main };
        let up = (1u32 << c.shift()) as f32;
        let (scales, resized) = (format!("layer{i}.ctx_scales"), format!("layer{i}.ctx_up"));
        self.init_f32(&scales, &[4], &[1.0, 1.0, up, up]);
        let attributes = vec![
            string("mode", "nearest"),
            string("coordinate_transformation_mode", "asymmetric"),
            string("nearest_mode", "floor"),
        ];
        self.node("Resize", &[&tensor(b), "", &scales], &resized, attributes);
        let i64s = |v: &[i64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let (starts, ends, axes) =
            (format!("layer{i}.ctx_starts"), format!("layer{i}.ctx_ends"), format!("layer{i}.ctx_axes"));
        self.init(&starts, &[2], data_type::INT64, i64s(&[0, 0]));
        self.init(&ends, &[2], data_type::INT64, i64s(&[h as i64, w as i64]));
        self.init(&axes, &[2], data_type::INT64, i64s(&[2, 3]));
        let sliced = format!("layer{i}.ctx");
        self.node("Slice", &[&resized, &starts, &ends, &axes], &sliced, vec![]);
        let joined = format!("layer{i}.in");
        self.node("Concat", &[&main, &sliced], &joined, vec![int("axis", 1)]);
        joined
    }

    fn upsampled(&mut self, x: &str, i: usize, spec: &LayerSpec) -> String {
        if !spec.upsample {
            return x.to_string();
        }
        let (scales, out) = (format!("layer{i}.up_scales"), format!("layer{i}.up"));
        self.init_f32(&scales, &[4], &[1.0, 1.0, 2.0, 2.0]);
        let attributes = vec![
            string("mode", "nearest"),
            string("coordinate_transformation_mode", "asymmetric"),
            string("nearest_mode", "floor"),
        ];
        self.node("Resize", &[x, "", &scales], &out, attributes);
        out
    }

    /// The model: input `[1, 1, h, w]`, output `[1, maps, oh, ow]`.
    fn finish(
        self,
        (h, w): (usize, usize),
        (maps, oh, ow): (usize, usize, usize),
        metadata_props: Vec<StringStringEntryProto>,
    ) -> Vec<u8> {
        use prost::Message;
        let d = |v: usize| v as i64;
        let graph = GraphProto {
            node: self.nodes,
            name: "milsd".into(),
            initializer: self.initializers,
            input: vec![tensor_value(INPUT, data_type::FLOAT, &[1, 1, d(h), d(w)])],
            output: vec![tensor_value(OUTPUT, data_type::FLOAT, &[1, d(maps), d(oh), d(ow)])],
        };
        ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
            producer_name: "milsd".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            doc_string: "MiLSD line-segment detector. image: [1, 1, H, W] grayscale pixels / 255; \
                         maps: the head's maps (the center map as logits)"
                .into(),
            graph: Some(graph),
            metadata_props,
        }
        .encode_to_vec()
    }
}

#[cfg(test)]
mod tests;
