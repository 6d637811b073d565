//! `milsd memory`.

use super::{model_bytes, parse_model};
use anyhow::Result;
use milsd_core::decode::TtaAccumulator;
use milsd_core::{Plan, Representation, Segment};
use serde::Serialize;
use std::path::PathBuf;

/// F746 SRAM.
const F746: usize = 320 * 1024;
/// H7 SRAM (as one region; a real H743's largest block is 512 KB).
const H7: usize = 1024 * 1024;

/// Per-layer memory of a model's plan and the whole pipeline's peak (KB = 1024 bytes).
///
/// Examples:
///   milsd memory                     the embedded default model
///   milsd memory models/milsd-w1-v6.milsd --json
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// A .milsd model (default: the embedded model).
    model: Option<PathBuf>,
    /// One JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Segments the decoder keeps (decode state = top-K × segment size).
    #[arg(long, default_value_t = 300)]
    top_k: usize,
}

#[derive(Serialize)]
struct LayerRow {
    layer: usize,
    op: String,
    input: [usize; 3],
    output: [usize; 3],
    input_bytes: usize,
    output_bytes: usize,
    scratch_bytes: usize,
    live_bytes: usize,
    macs: usize,
}

#[derive(Serialize)]
struct Report {
    model: String,
    parameters: usize,
    macs: usize,
    layers: Vec<LayerRow>,
    arena_bytes: usize,
    decode_state_bytes: usize,
    tta_accumulator_bytes: usize,
    plain_peak_bytes: usize,
    plain_peak_tta_bytes: usize,
    fits_f746: bool,
    fits_h7: bool,
}

/// Run `milsd memory`.
pub fn run(a: Args) -> Result<()> {
    let bytes = model_bytes(a.model.as_deref())?;
    let model = parse_model(&bytes, a.model.as_deref())?;
    let plan = Plan::plain(&model);
    let layers: Vec<LayerRow> = model
        .layers()
        .enumerate()
        .map(|(i, l)| {
            let scratch = milsd_core::kernels::scratch_len(l) * 2;
            let k = l.kind.kernel();
            LayerRow {
                layer: i,
                op: format!(
                    "conv{k}x{k} s{}{}{}",
                    l.stride,
                    if l.relu { " relu" } else { "" },
                    if l.upsample { " (after nearest x2)" } else { "" }
                ),
                input: [l.in_h, l.in_w, l.in_c],
                output: [l.out_h, l.out_w, l.out_c],
                input_bytes: l.input_bytes(),
                output_bytes: l.output_bytes(),
                scratch_bytes: scratch,
                live_bytes: l.input_bytes() + l.output_bytes() + scratch,
                macs: l.macs(),
            }
        })
        .collect();
    let head = model.head();
    let decode_state = a.top_k * std::mem::size_of::<Segment>()
        + if model.representation() == Representation::Heatmap { 4 * head.out_h * head.out_w } else { 0 };
    let tta = TtaAccumulator::len_for(head.out_h, head.out_w, head.out_c) * 2;
    let arena = plan.arena_bytes();
    let r = Report {
        model: model.name().to_string(),
        parameters: model.parameters(),
        macs: model.macs(),
        layers,
        arena_bytes: arena,
        decode_state_bytes: decode_state,
        tta_accumulator_bytes: tta,
        plain_peak_bytes: arena + decode_state,
        plain_peak_tta_bytes: arena + decode_state + tta,
        fits_f746: arena + decode_state <= F746,
        fits_h7: arena + decode_state <= H7,
    };
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    let kb = |b: usize| b as f64 / 1024.0;
    println!("{}: {} parameters, {} MACs per frame", r.model, r.parameters, r.macs);
    println!(
        "{:>3}  {:<28} {:>14} {:>14} {:>9} {:>9} {:>9} {:>12}",
        "#", "op", "input", "output", "in KB", "out KB", "live KB", "MACs"
    );
    for l in &r.layers {
        let shape = |s: [usize; 3]| format!("{}x{}x{}", s[0], s[1], s[2]);
        println!(
            "{:>3}  {:<28} {:>14} {:>14} {:>9.1} {:>9.1} {:>9.1} {:>12}",
            l.layer,
            l.op,
            shape(l.input),
            shape(l.output),
            kb(l.input_bytes),
            kb(l.output_bytes),
            kb(l.live_bytes),
            l.macs
        );
    }
    let fits = |b: usize| match (b <= F746, b <= H7) {
        (true, _) => "fits F746 (320 KB) and H7 (1 MB)",
        (false, true) => "fits H7 (1 MB), not F746 (320 KB)",
        _ => "exceeds H7 (1 MB)",
    };
    println!("arena (plain ping-pong plan): {} bytes ({:.1} KB)", arena, kb(arena));
    println!("decode state (top-{}): {} bytes", a.top_k, decode_state);
    println!(
        "peak, plain: {} bytes ({:.1} KB): {}",
        r.plain_peak_bytes,
        kb(r.plain_peak_bytes),
        fits(r.plain_peak_bytes)
    );
    println!(
        "peak with TTA accumulator ({} bytes): {} bytes ({:.1} KB): {}",
        tta,
        r.plain_peak_tta_bytes,
        kb(r.plain_peak_tta_bytes),
        fits(r.plain_peak_tta_bytes)
    );
    Ok(())
}
