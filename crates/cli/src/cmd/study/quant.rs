//! `milsd study quant`: what 8 and 4 bits cost each representation, in the paper's
//! per-tensor symmetric scheme and in the deployed per-channel one, after training (PTQ)
//! and with quantization-aware fine-tuning (QAT); and which head map loses most.
//!
//! Per representation one float model trains on the study's samples; PTQ calibrates it
//! on 32 training samples; each QAT model fine-tunes it with fake quantization for a
//! tenth of those samples at a tenth of the learning rate. Every entry is scored by the
//! fake-quantized forward in Rust (weights, biases and activations on the integer grid,
//! simulated in f32); the int8 per-channel models, which the engine runs, are also
//! exported and scored by the int8 engine itself.

use super::table::{Table, saps};
use super::{Study, Trained, scheme, score_options, write};
use anyhow::Result;
use milsd_core::Representation;
use milsd_eval::Summary;
use milsd_train::evaluate::{predict, score_maps};
use milsd_train::model::{NetConfig, ReprName};
use milsd_train::quant::QuantScheme;
use milsd_train::training::TrainConfig;

/// The representations compared.
pub const REPRS: [ReprName; 3] = [ReprName::V1, ReprName::V2, ReprName::V6];
/// `(per_tensor, label)`.
const SCHEMES: [(bool, &str); 2] =
    [(true, "per-tensor symmetric (paper)"), (false, "per-channel (deployed)")];
const BITS: [u32; 2] = [8, 4];

/// The names of a representation's head maps, in order.
pub fn map_names(repr: Representation) -> &'static [&'static str] {
    match repr {
        Representation::Heatmap => &["line heatmap"],
        Representation::CenterDisplacement => &["center", "dx1", "dy1", "dx2", "dy2"],
        Representation::FClip => &["center", "length", "cos 2θ", "sin 2θ"],
    }
}

/// The maps of one model on the study's held-out frames, `[frame][maps·128·128]`.
type Maps = Vec<Vec<f32>>;

/// The fp32 maps with map `k` taken from `quantized`.
fn with_map(fp32: &Maps, quantized: &Maps, k: usize) -> Maps {
    let cells = 128 * 128;
    fp32.iter()
        .zip(quantized)
        .map(|(f, q)| {
            let mut m = f.clone();
            m[k * cells..(k + 1) * cells].copy_from_slice(&q[k * cells..(k + 1) * cells]);
            m
        })
        .collect()
}

/// RMS of map `k`'s quantization error over its fp32 spread (RMS about its mean): 0 when
/// exact, 1 when the error is as large as the map's own variation.
pub fn relative_error(fp32: &Maps, quantized: &Maps, k: usize) -> f64 {
    let cells = 128 * 128;
    let pairs = || {
        fp32.iter()
            .zip(quantized)
            .flat_map(move |(f, q)| f[k * cells..(k + 1) * cells].iter().zip(&q[k * cells..(k + 1) * cells]))
    };
    let n = pairs().count().max(1) as f64;
    let mean = pairs().map(|(&f, _)| f as f64).sum::<f64>() / n;
    let spread = (pairs().map(|(&f, _)| (f as f64 - mean).powi(2)).sum::<f64>() / n).sqrt();
    let err = (pairs().map(|(&f, &q)| (f as f64 - q as f64).powi(2)).sum::<f64>() / n).sqrt();
    if spread > 0.0 { err / spread } else { err }
}

/// One quantized variant of a representation's model.
struct Variant {
    scheme_label: &'static str,
    bits: u32,
    training: &'static str,
    maps: Maps,
    fake: Summary,
    engine: Option<Summary>,
    samples: u64,
}

/// Fine-tuning of `float` with fake quantization in `scheme`: a tenth of its samples
/// (at least one epoch), at a tenth of its learning rate.
fn qat_recipe(study: &Study, float: &Trained, scheme: QuantScheme) -> TrainConfig {
    let mut c = study.recipe(float.config.net);
    c.init = Some(float.dir.clone());
    c.epochs = (c.epochs / 10).max(1);
    c.qat_epochs = c.epochs;
    c.lr /= 10.0;
    c.scheme = scheme;
    c
}

/// Run the study.
pub fn run(study: &Study) -> Result<()> {
    let device = milsd_train::Device::flex();
    let mut long = Table::new(&[
        "representation",
        "scheme",
        "bits",
        "training",
        "samples",
        "sAP5 / 10 / 15 (fake-quant)",
        "sAP5 / 10 / 15 (int8 engine)",
    ]);
    let mut wide =
        Table::new(&["representation", "scheme", "fp32", "int8 PTQ", "int8 QAT", "int4 PTQ", "int4 QAT"]);
    let mut per_map = Table::new(&[
        "representation",
        "scheme",
        "map",
        "relative error, 8 bits",
        "relative error, 4 bits",
        "sAP10, only this map at 4 bits",
    ]);
    for repr in REPRS {
        let net = NetConfig::paper(1, repr);
        let r = repr.repr();
        let float = study.model(&format!("float-{}", r.name()), study.recipe(net))?;
        let frames = &study.eval;
        let opts = score_options(net.pieces);
        let fp32_maps = predict(&float.model, frames, r, &device, None);
        let fp32 = score_maps(&fp32_maps, frames, r, &opts);
        long.row(vec![
            r.name().into(),
            "-".into(),
            "32 (float)".into(),
            "float".into(),
            float.samples().to_string(),
            saps(&fp32),
            "-".into(),
        ]);
        let ptq_ranges = study.calibrate(&float)?;
        for (per_tensor, scheme_label) in SCHEMES {
            let mut variants = Vec::new();
            for bits in BITS {
                let s = scheme(bits, per_tensor);
                let maps = predict(&float.model, frames, r, &device, Some((&ptq_ranges, s)));
                let fake = score_maps(&maps, frames, r, &opts);
                let engine = (s.deployed && bits == 8)
                    .then(|| study.engine_summary(&float, &ptq_ranges))
                    .transpose()?;
                variants.push(Variant {
                    scheme_label,
                    bits,
                    training: "PTQ",
                    maps,
                    fake,
                    engine,
                    samples: float.samples(),
                });
                let name =
                    format!("qat-{}-int{bits}-{}", r.name(), if per_tensor { "tensor" } else { "channel" });
                let qat = study.model(&name, qat_recipe(study, &float, s))?;
                let fq = qat.quant.clone().unwrap_or_else(|| ptq_ranges.clone());
                let maps = predict(&qat.model, frames, r, &device, Some((&fq, s)));
                let fake = score_maps(&maps, frames, r, &opts);
                let engine =
                    (s.deployed && bits == 8).then(|| study.engine_summary(&qat, &fq)).transpose()?;
                let samples = float.samples() + qat.samples();
                variants.push(Variant { scheme_label, bits, training: "QAT", maps, fake, engine, samples });
            }
            let cell = |bits: u32, training: &str| {
                variants
                    .iter()
                    .find(|v| v.bits == bits && v.training == training)
                    .map_or("-".to_string(), |v| format!("{:.1}", v.fake.sap10))
            };
            wide.row(vec![
                r.name().into(),
                scheme_label.into(),
                format!("{:.1}", fp32.sap10),
                cell(8, "PTQ"),
                cell(8, "QAT"),
                cell(4, "PTQ"),
                cell(4, "QAT"),
            ]);
            for v in &variants {
                long.row(vec![
                    r.name().into(),
                    v.scheme_label.into(),
                    v.bits.to_string(),
                    v.training.into(),
                    v.samples.to_string(),
                    saps(&v.fake),
                    v.engine.as_ref().map_or("-".into(), saps),
                ]);
            }
            let ptq = |bits: u32| variants.iter().find(|v| v.bits == bits && v.training == "PTQ");
            if let (Some(v8), Some(v4)) = (ptq(8), ptq(4)) {
                for (k, name) in map_names(r).iter().enumerate() {
                    let alone = score_maps(&with_map(&fp32_maps, &v4.maps, k), frames, r, &opts);
                    per_map.row(vec![
                        r.name().into(),
                        scheme_label.into(),
                        (*name).into(),
                        format!("{:.3}", relative_error(&fp32_maps, &v8.maps, k)),
                        format!("{:.3}", relative_error(&fp32_maps, &v4.maps, k)),
                        format!("{:.1}", alone.sap10),
                    ]);
                }
            }
        }
    }
    let dir = study.path("");
    let md = format!(
        "# Quantization study\n\n\
         sAP10 on {} held-out images, every model trained on the same samples (QAT: a tenth more, \
         fine-tuning the float model). Scored by the fake-quantized forward in Rust; the int8 \
         per-channel models also by the int8 engine (`quant-long.csv`).\n\n{}\n\
         ## Every entry\n\n{}\n\
         ## Which head map loses most (PTQ)\n\n\
         Relative error: RMS of the quantized map's error over the float map's own spread (its RMS \
         about its mean). The last column scores the float maps with that one map replaced by its \
         4-bit version.\n\n{}",
        study.eval.len(),
        wide.save_csv(&dir, "quant")?,
        long.save_csv(&dir, "quant-long")?,
        per_map.save_csv(&dir, "quant-maps")?,
    );
    write(&study.path("quant.md"), md)?;
    eprintln!("wrote {}", study.path("quant.md").display());
    Ok(())
}
