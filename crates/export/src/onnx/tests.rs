//! The graphs' structure and numbers, read back with prost. That onnxruntime computes
//! what the engine does is checked in `python/tests/test_onnx.py`.

use super::*;
use crate::network::Arch;
use crate::{quantize, write_model};
use milsd_core::Representation;
use prost::Message;
use std::collections::{HashMap, HashSet};

fn frame(seed: u8) -> Vec<u8> {
    (0..256 * 256).map(|i: usize| ((i * 7 + seed as usize * 31) % 251) as u8).collect()
}

fn random_model(arch: Arch) -> Vec<u8> {
    let net = FloatNetwork::milsd_random(1, Representation::FClip, arch, 3);
    write_model(&quantize(&net, &[frame(0), frame(5)], "onnx-test").unwrap()).unwrap()
}

fn read(bytes: &[u8]) -> (ModelProto, GraphProto, HashMap<String, TensorProto>) {
    let m = ModelProto::decode(bytes).unwrap();
    let g = m.graph.clone().unwrap();
    let inits = g.initializer.iter().map(|t| (t.name.clone(), t.clone())).collect();
    (m, g, inits)
}

/// Every node input is the graph input, an initializer or an earlier node's output
/// (the graph is in topological order, as ONNX requires), and the output is produced.
fn assert_well_formed(g: &GraphProto, inits: &HashMap<String, TensorProto>) {
    let mut known: HashSet<String> = inits.keys().cloned().collect();
    known.insert(INPUT.into());
    for n in &g.node {
        for i in n.input.iter().filter(|i| !i.is_empty()) {
            assert!(known.contains(i), "{} reads {i} before it exists", n.name);
        }
        known.extend(n.output.iter().cloned());
    }
    assert!(known.contains(OUTPUT));
    assert_eq!(g.output[0].name, OUTPUT);
}

fn dims(v: &ValueInfoProto) -> Vec<i64> {
    let t = v.r#type.as_ref().unwrap().tensor_type.as_ref().unwrap();
    t.shape.as_ref().unwrap().dim.iter().map(|d| d.dim_value.unwrap()).collect()
}

fn f32s(t: &TensorProto) -> Vec<f32> {
    t.raw_data.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
}

#[test]
fn qdq_graph_holds_the_models_integers_and_scales() {
    for arch in [Arch::Paper, Arch::D321] {
        let bytes = random_model(arch);
        let model = Model::parse(&bytes).unwrap();
        let (m, g, inits) = read(&qdq(&model).unwrap());
        assert_eq!(m.opset_import[0].version, OPSET);
        assert_well_formed(&g, &inits);
        assert_eq!(dims(&g.input[0]), [1, 1, 256, 256]);
        assert_eq!(dims(&g.output[0]), [1, 4, 128, 128]);
        let convs: Vec<&NodeProto> = g.node.iter().filter(|n| n.op_type == "Conv").collect();
        // Six backbone convolutions, then the head as one convolution per map.
        assert_eq!(convs.len(), 6 + 4);
        for (i, layer) in model.layers().enumerate() {
            let p = model.params(layer);
            let (k, in_c, per) = (layer.spec.kernel(), layer.spec.in_c, layer.weights_per_channel());
            let groups = if i + 1 == model.layer_count() { layer.spec.out_c } else { 1 };
            let mut c = 0;
            for group in 0..groups {
                let w = &inits[&format!("layer{i}.w{group}")];
                let n = w.dims[0] as usize;
                assert_eq!(w.dims, [n as i64, in_c as i64, k as i64, k as i64]);
                let scales = f32s(&inits[&format!("layer{i}.w_scale{group}")]);
                let b_scales = f32s(&inits[&format!("layer{i}.b_scale{group}")]);
                let y_scale = f32s(&inits[&format!("layer{i}.y{group}.scale")])[0];
                let y_zp = inits[&format!("layer{i}.y{group}.zp")].raw_data[0] as i8;
                for o in 0..n {
                    for ic in 0..in_c {
                        for t in 0..k * k {
                            let onnx = w.raw_data[(o * in_c + ic) * k * k + t] as i8;
                            assert_eq!(onnx, p.weights[(c + o) * per + t * in_c + ic], "layer {i}");
                        }
                    }
                    assert_eq!(scales[o], p.weight_scale.get(c + o));
                    assert_eq!(b_scales[o], layer.in_scale * p.weight_scale.get(c + o));
                    assert_eq!((y_scale, y_zp as i32), (p.out_scale(c + o), p.out_zp(c + o)));
                }
                c += n;
            }
            assert_eq!(c, layer.spec.out_c);
            let conv = convs.iter().find(|n| n.name == format!("layer{i}.conv0")).unwrap();
            let attr = |name: &str| conv.attribute.iter().find(|a| a.name == name).unwrap().ints.clone();
            let d = layer.spec.dilation as i64;
            assert_eq!(attr("dilations"), [d, d]);
            assert_eq!(attr("pads"), [layer.spec.pad() as i64; 4]);
            assert_eq!(attr("strides"), [layer.spec.stride as i64; 2]);
        }
        let resize = g.node.iter().filter(|n| n.op_type == "Resize").count();
        assert_eq!(resize, 1);
        let meta: HashMap<_, _> =
            m.metadata_props.iter().map(|e| (e.key.as_str(), e.value.as_str())).collect();
        assert_eq!(meta["milsd.representation"], "v6");
        assert_eq!(meta["milsd.head_quant"].split(',').count(), 4);
    }
}

#[test]
fn float_graph_holds_the_float_weights() {
    let net = FloatNetwork::milsd_random(2, Representation::CenterDisplacement, Arch::D321, 9);
    let (_, g, inits) = read(&float(&net).unwrap());
    assert_well_formed(&g, &inits);
    assert_eq!(dims(&g.output[0]), [1, 5, 128, 128]);
    assert_eq!(g.node.iter().filter(|n| n.op_type == "Conv").count(), net.layers.len());
    for (i, layer) in net.layers.iter().enumerate() {
        let (k, in_c, per) = (layer.spec.kernel(), layer.spec.in_c, layer.spec.weights_per_channel());
        let w = f32s(&inits[&format!("layer{i}.w")]);
        for o in 0..layer.spec.out_c {
            for ic in 0..in_c {
                for t in 0..k * k {
                    assert_eq!(w[(o * in_c + ic) * k * k + t], layer.weights[o * per + t * in_c + ic]);
                }
            }
        }
        assert_eq!(f32s(&inits[&format!("layer{i}.b")]), layer.bias);
    }
}

/// The node writing `output`.
fn producer<'g>(g: &'g GraphProto, output: &str) -> &'g NodeProto {
    g.node.iter().find(|n| n.output.iter().any(|o| o == output)).unwrap()
}

#[test]
fn context_graphs_branch_and_concatenate_the_upsampled_context() {
    let i64s = |t: &TensorProto| -> Vec<i64> {
        t.raw_data.chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().unwrap())).collect()
    };
    let bytes = random_model(Arch::Context);
    let model = Model::parse(&bytes).unwrap();
    let net = FloatNetwork::milsd_random(1, Representation::FClip, Arch::Context, 3);
    for (g, inits) in [read(&qdq(&model).unwrap()), read(&float(&net).unwrap())].map(|(_, g, i)| (g, i)) {
        assert_well_formed(&g, &inits);
        assert_eq!(dims(&g.output[0]), [1, 4, 128, 128]);
        // Layer 6 (the backbone after the branch point) reads layer 1's output.
        let conv6 =
            g.node.iter().find(|n| n.op_type == "Conv" && n.output[0].starts_with("layer6.")).unwrap();
        assert_eq!(conv6.input[0], "layer1");
        // The 1x1 (layer 9) reads layer 8's output and layer 5's, resized x4 and cut to 64x64.
        let conv9 =
            g.node.iter().find(|n| n.op_type == "Conv" && n.output[0].starts_with("layer9.")).unwrap();
        let concat = producer(&g, &conv9.input[0]);
        assert_eq!(concat.op_type, "Concat");
        assert_eq!(concat.input[0], "layer8");
        let slice = producer(&g, &concat.input[1]);
        assert_eq!(slice.op_type, "Slice");
        assert_eq!(i64s(&inits[&slice.input[2]]), [64, 64]);
        let resize = producer(&g, &slice.input[0]);
        assert_eq!((resize.op_type.as_str(), resize.input[0].as_str()), ("Resize", "layer5"));
        assert_eq!(f32s(&inits[&resize.input[2]]), [1.0, 1.0, 4.0, 4.0]);
    }
}

#[test]
fn a_network_whose_weights_do_not_fit_its_layers_is_refused() {
    let mut net = FloatNetwork::milsd_random(1, Representation::FClip, Arch::Paper, 1);
    net.layers[2].weights.pop();
    assert!(matches!(float(&net), Err(ExportError::Shape { layer: 2, .. })));
}
