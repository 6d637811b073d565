//! The whole on-device pipeline for one frame: int8 inference, optional four-view TTA
//! through the same arena, and decoding into a caller-sized segment buffer.

use crate::decode::{DecodeOptions, Segment, TtaAccumulator, View, decode_any};
use crate::engine::{Engine, HeadMaps};
use crate::error::EngineError;

/// Head maps of one frame: a single view, or the TTA average of four.
pub enum Maps<'a> {
    /// One view (the engine's int8 maps).
    Single(HeadMaps<'a>),
    /// The four-view accumulator.
    Tta(TtaAccumulator<'a>),
}

/// Run the network on a frame. With an empty `tta` buffer, one view; with one of at
/// least [`TtaAccumulator::len_for`] elements, the four flipped views are run through the
/// same arena and averaged. A buffer in between is an error, not a silent single view.
pub fn infer<'a>(
    engine: &'a mut Engine<'_, '_>,
    pixels: &[u8],
    tta: &'a mut [i16],
) -> Result<Maps<'a>, EngineError> {
    let like = engine.head_maps();
    if tta.is_empty() {
        engine.load_frame(pixels)?;
        return Ok(Maps::Single(engine.run()?));
    }
    let need = TtaAccumulator::len_for(like.height, like.width, like.maps);
    let have = tta.len();
    let mut acc = TtaAccumulator::new(tta, &like).ok_or(EngineError::TtaBufferTooSmall { need, have })?;
    // The original view runs last, so that its feature map and head maps are what the
    // LoI verifier samples; the sums do not depend on the order.
    for view in [View::FlipH, View::FlipV, View::FlipHV, View::Original] {
        engine.load_frame_view(pixels, view)?;
        acc.add(view, &engine.run()?);
    }
    Ok(Maps::Tta(acc))
}

/// Decode maps of any representation; `linker` is the v1 scratch (`2 · cells`
/// elements, may be empty for v2/v6). Returns the count written to `out`, best first.
pub fn decode_maps(maps: &Maps<'_>, opts: &DecodeOptions, linker: &mut [u16], out: &mut [Segment]) -> usize {
    match maps {
        Maps::Single(m) => decode_any(m, opts, linker, out),
        Maps::Tta(m) => decode_any(m, opts, linker, out),
    }
}

/// [`infer`] then [`decode_maps`].
pub fn detect(
    engine: &mut Engine<'_, '_>,
    pixels: &[u8],
    opts: &DecodeOptions,
    tta: &mut [i16],
    linker: &mut [u16],
    out: &mut [Segment],
) -> Result<usize, EngineError> {
    let maps = infer(engine, pixels, tta)?;
    let n = decode_maps(&maps, opts, linker, out);
    Ok(if opts.verify { engine.verify(out, n) } else { n })
}
