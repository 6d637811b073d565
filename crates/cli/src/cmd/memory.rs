//! `milsd memory`.

use super::{emit, model_bytes, outln, parse_model};
use anyhow::Result;
use milsd_core::decode::{TtaAccumulator, peaks};
use milsd_core::stream::{StreamConfig, StreamPlan};
use milsd_core::{Model, Plan, Representation, Segment};
use serde::Serialize;
use std::path::PathBuf;

/// F746 SRAM.
const F746: usize = 320 * 1024;
/// H7 SRAM (as one region; a real H743's largest block is 512 KB).
const H7: usize = 1024 * 1024;

/// Per-layer memory of a model's plain plan, its row-band streamed plan and the whole
/// pipeline's peak in each (arena, input frame, decode state; KB = 1024 bytes; the
/// stack is measured on the target by `firmware/run.sh`).
///
/// Examples:
///   milsd memory                     the embedded default model
///   milsd memory models/milsd-w1-v6.milsd --json
///   milsd memory --band 4            streamed with 4 head rows per band
#[derive(clap::Args)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// A .milsd model (default: the embedded model).
    model: Option<PathBuf>,
    /// One JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Segments the decoder keeps (decode state = top-K × segment size), 1 to 16384.
    #[arg(long, default_value_t = 300, value_parser = super::parse_top_k)]
    top_k: usize,
    /// Head rows per band of the streamed plan (1 to the head's height; more is the same).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..))]
    band: u16,
}

/// One layer's row of the table.
#[derive(Serialize)]
pub struct LayerRow {
    layer: usize,
    op: String,
    input: [usize; 3],
    output: [usize; 3],
    input_bytes: usize,
    output_bytes: usize,
    scratch_bytes: usize,
    live_bytes: usize,
    ring_rows: usize,
    ring_bytes: usize,
    macs: u64,
}

/// Every figure of a model's plans.
#[derive(Serialize)]
pub struct Report {
    pub model: String,
    pub parameters: usize,
    pub macs: u64,
    pub layers: Vec<LayerRow>,
    pub arena_bytes: usize,
    pub decode_state_bytes: usize,
    pub tta_accumulator_bytes: usize,
    pub frame_bytes: usize,
    pub plain_peak_bytes: usize,
    pub plain_peak_tta_bytes: usize,
    pub band_rows: usize,
    pub streamed_arena_bytes: usize,
    pub streamed_peak_bytes: usize,
    pub streamed_peak_tta_bytes: usize,
    /// With the LoI verifier (when the model has one), without and with TTA.
    pub streamed_peak_verify_bytes: Option<usize>,
    pub streamed_peak_tta_verify_bytes: Option<usize>,
    pub fits_f746: bool,
    pub fits_h7: bool,
    pub streamed_fits_f746: bool,
}

/// Run `milsd memory`.
pub fn run(a: Args) -> Result<()> {
    let bytes = model_bytes(a.model.as_deref())?;
    let model = parse_model(&bytes, a.model.as_deref())?;
    let r = report(&model, a.top_k, a.band as usize);
    if a.json {
        return emit(&format!("{}\n", serde_json::to_string(&r)?));
    }
    emit(&table(&r, a.top_k))
}

/// Every figure of `model`'s plans, keeping `top_k` segments, `band` head rows per band.
pub fn report(model: &Model<'_>, top_k: usize, band: usize) -> Report {
    let plan = Plan::plain(model);
    let config = StreamConfig { band_rows: band, tta: false, top_k, verify: false };
    let streamed = StreamPlan::new(model, config);
    let streamed_tta = StreamPlan::new(model, StreamConfig { tta: true, ..config });
    let verified = |tta: bool| {
        model
            .verifier()
            .map(|_| StreamPlan::new(model, StreamConfig { tta, verify: true, ..config }).arena_bytes())
    };
    let layers: Vec<LayerRow> = model
        .layers()
        .enumerate()
        .map(|(i, l)| {
            let scratch = milsd_core::kernels::scratch_len(l) * 2;
            let k = l.spec.kind.kernel();
            LayerRow {
                layer: i,
                op: format!(
                    "conv{k}x{k} s{}{}{}{}",
                    l.spec.stride,
                    if l.spec.dilation > 1 { format!(" d{}", l.spec.dilation) } else { String::new() },
                    if l.spec.relu { " relu" } else { "" },
                    if l.spec.upsample { " (after nearest x2)" } else { "" }
                ),
                input: [l.in_h, l.in_w, l.spec.in_c],
                output: [l.out_h, l.out_w, l.spec.out_c],
                input_bytes: l.input_bytes(),
                output_bytes: l.output_bytes(),
                scratch_bytes: scratch,
                live_bytes: l.input_bytes() + l.output_bytes() + scratch,
                ring_rows: streamed.ring_rows(i + 1),
                ring_bytes: streamed.ring(i + 1).len,
                macs: l.macs(),
            }
        })
        .collect();
    let head = model.head();
    // The segment buffer holds every peak the decoder ranks (a third more than `top_k`
    // for a model that links pieces).
    let segments = peaks(top_k, model.links_pieces()) * std::mem::size_of::<Segment>();
    let decode_state = segments
        + if model.representation() == Representation::Heatmap { 4 * head.out_h * head.out_w } else { 0 };
    let tta = TtaAccumulator::len_for(head.out_h, head.out_w, head.spec.out_c) * 2;
    let arena = plan.arena_bytes();
    let (h, w) = model.input_size();
    let frame = h * w;
    // The plain plan holds the frame in its arena; TTA must keep a copy to reload each
    // view. The streamed plan reads the caller's frame and holds its own accumulator.
    let plain_peak = arena + decode_state;
    let streamed_peak = streamed.arena_bytes() + frame + decode_state;
    Report {
        model: model.name().to_string(),
        parameters: model.parameters(),
        macs: model.macs(),
        layers,
        arena_bytes: arena,
        decode_state_bytes: decode_state,
        tta_accumulator_bytes: tta,
        frame_bytes: frame,
        plain_peak_bytes: plain_peak,
        plain_peak_tta_bytes: plain_peak + tta + frame,
        band_rows: band,
        streamed_arena_bytes: streamed.arena_bytes(),
        streamed_peak_bytes: streamed_peak,
        streamed_peak_tta_bytes: streamed_tta.arena_bytes() + frame + decode_state,
        streamed_peak_verify_bytes: verified(false).map(|b| b + frame + decode_state),
        streamed_peak_tta_verify_bytes: verified(true).map(|b| b + frame + decode_state),
        fits_f746: plain_peak <= F746,
        fits_h7: plain_peak <= H7,
        streamed_fits_f746: streamed_peak <= F746,
    }
}

/// The report as the human-readable table.
fn table(r: &Report, top_k: usize) -> String {
    let mut s = String::new();
    let kb = |b: usize| b as f64 / 1024.0;
    outln!(s, "{}: {} parameters, {} MACs per frame", r.model, r.parameters, r.macs);
    outln!(
        s,
        "{:>3}  {:<28} {:>14} {:>14} {:>9} {:>9} {:>9} {:>11} {:>12}",
        "#",
        "op",
        "input",
        "output",
        "in KB",
        "out KB",
        "live KB",
        "ring rows",
        "MACs"
    );
    for l in &r.layers {
        let shape = |s: [usize; 3]| format!("{}x{}x{}", s[0], s[1], s[2]);
        outln!(
            s,
            "{:>3}  {:<28} {:>14} {:>14} {:>9.1} {:>9.1} {:>9.1} {:>11} {:>12}",
            l.layer,
            l.op,
            shape(l.input),
            shape(l.output),
            kb(l.input_bytes),
            kb(l.output_bytes),
            kb(l.live_bytes),
            format!("{} ({:.1} KB)", l.ring_rows, kb(l.ring_bytes)),
            l.macs
        );
    }
    let fits = |b: usize| match (b <= F746, b <= H7) {
        (true, _) => "fits F746 (320 KB) and H7 (1 MB)",
        (false, true) => "fits H7 (1 MB), not F746 (320 KB)",
        _ => "exceeds H7 (1 MB)",
    };
    outln!(s, "arena (plain ping-pong plan): {} bytes ({:.1} KB)", r.arena_bytes, kb(r.arena_bytes));
    outln!(s, "decode state (top-{}): {} bytes", top_k, r.decode_state_bytes);
    outln!(
        s,
        "peak, plain: {} bytes ({:.1} KB): {}",
        r.plain_peak_bytes,
        kb(r.plain_peak_bytes),
        fits(r.plain_peak_bytes)
    );
    outln!(
        s,
        "peak with TTA accumulator ({} bytes) and a frame copy: {} bytes ({:.1} KB): {}",
        r.tta_accumulator_bytes,
        r.plain_peak_tta_bytes,
        kb(r.plain_peak_tta_bytes),
        fits(r.plain_peak_tta_bytes)
    );
    outln!(
        s,
        "streamed arena ({} head rows per band; rings, ranking keys, scratch): {} bytes ({:.1} KB)",
        r.band_rows,
        r.streamed_arena_bytes,
        kb(r.streamed_arena_bytes)
    );
    outln!(
        s,
        "peak, streamed (arena + {} B frame + decode state): {} bytes ({:.1} KB): {}",
        r.frame_bytes,
        r.streamed_peak_bytes,
        kb(r.streamed_peak_bytes),
        fits(r.streamed_peak_bytes)
    );
    outln!(
        s,
        "peak, streamed with TTA: {} bytes ({:.1} KB): {}",
        r.streamed_peak_tta_bytes,
        kb(r.streamed_peak_tta_bytes),
        fits(r.streamed_peak_tta_bytes)
    );
    for (what, b) in
        [("LoI", r.streamed_peak_verify_bytes), ("TTA and LoI", r.streamed_peak_tta_verify_bytes)]
    {
        if let Some(b) = b {
            outln!(s, "peak, streamed with {what}: {b} bytes ({:.1} KB): {}", kb(b), fits(b));
        }
    }
    s
}
