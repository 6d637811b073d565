//! The order of a streamed run, shared by the planner and the engine so that the
//! planned ring sizes are exactly what the run touches.
//!
//! Buffer 0 holds frame rows, buffer `i + 1` the output rows of layer `i`. The run is
//! demand-driven and depth-first: the head wants its next `band` rows; a layer whose
//! inputs are not there yet first lets the layer that writes them compute (at most
//! `band` rows at a time) just what it reads — its context first, then its main input.
//! So every ring holds only the rows its consumers read, and nothing is computed twice.
//! A buffer with two readers (a branch point) is computed as far as the reader furthest
//! ahead needs; its ring holds rows from there back to what the other still reads.
//!
//! A 1x1 layer after a 3x3 is fused with it: the 3x3 computes a chunk of
//! [`FUSED_CHUNK`] pixels, the 1x1 consumes it at once, so the 3x3's output never
//! exists as a row (at W=4 that row is 8 KB, the chunk 1 KB).

use crate::format::{Layer, LayerKind, MAX_LAYERS, Model};
use crate::kernels::source_rows;

/// Pixels per chunk between a 3x3 and the 1x1 fused after it.
pub(crate) const FUSED_CHUNK: usize = 8;

/// Whether layer `i` is a 1x1 fused with the 3x3 before it: it reads that layer's
/// output, and nothing else does (the output then never exists as rows).
pub(crate) fn is_fused(model: &Model<'_>, i: usize) -> bool {
    let kind = |i: usize| model.layer(i).map(|l| l.spec.kind);
    let read_elsewhere = model
        .layers()
        .enumerate()
        .any(|(j, l)| (j != i && l.spec.input_buffer(j) == i) || l.spec.context_buffer() == Some(i));
    i > 0
        && kind(i) == Some(LayerKind::Conv1x1)
        && kind(i - 1) == Some(LayerKind::Conv3x3)
        && model.layer(i).is_some_and(|l| l.spec.from.is_none())
        && !read_elsewhere
}

/// One piece of work: layer `layer` computes its output rows `rows` (with `fused`, the
/// 3x3 before it computes them chunk by chunk with it); for layer 0 the frame rows
/// `frame` are loaded first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Work {
    pub layer: usize,
    pub fused: bool,
    pub rows: (usize, usize),
    pub frame: (usize, usize),
    /// The ring read: `layer`'s input, or with `fused` the 3x3's.
    pub input: usize,
    /// The lowest row of ring `input` the work reads, and the rows written to that ring
    /// so far: rows `window.0..window.1` must all still be there.
    pub window: (usize, usize),
    /// The context ring of a 1x1 with one, and its window.
    pub context: Option<(usize, (usize, usize))>,
}

/// The work of one streamed view of `model` with bands of `band` rows.
pub(crate) struct Schedule<'m> {
    model: &'m Model<'m>,
    band: usize,
    done: [usize; MAX_LAYERS + 1],
    /// [`is_fused`] of every layer, once: it scans the whole model, and the schedule
    /// asks at every step of every piece of work.
    fused: [bool; MAX_LAYERS],
}

impl<'m> Schedule<'m> {
    pub fn new(model: &'m Model<'m>, band: usize) -> Self {
        let fused = core::array::from_fn(|i| is_fused(model, i));
        Schedule { model, band: band.max(1), done: [0; MAX_LAYERS + 1], fused }
    }
}

/// Stored input rows of `layer` that its output rows `..rows` read. Not always what the
/// last row reads: at dilation `d`, a row whose lower tap falls in the bottom padding
/// reads lower rows than the rows up to `d` above it, so those are looked at too.
fn input_rows_needed(layer: &Layer, rows: usize) -> usize {
    let Some(last) = rows.checked_sub(1) else { return 0 };
    let from = last.saturating_sub(layer.spec.dilation);
    let max = (from..=last).flat_map(|r| source_rows(layer, r)).flatten().max();
    max.map_or(0, |r| (r + 1).min(layer.in_h))
}

/// The lowest stored input row that output rows `oy..` of `layer` read: what the ring
/// must still hold. Not always row `oy`'s own lowest row: at dilation `d`, a row whose
/// upper tap falls in the top padding reads higher rows than row `d / stride` does, so
/// the rows up to `oy + d` are looked at (from there on each row's lowest row grows).
fn first_input_row(layer: &Layer, oy: usize) -> usize {
    let last = oy.saturating_add(layer.spec.dilation).min(layer.out_h.saturating_sub(1)).max(oy);
    (oy..=last).flat_map(|r| source_rows(layer, r)).flatten().min().unwrap_or(oy)
}

impl Iterator for Schedule<'_> {
    type Item = Work;

    fn next(&mut self) -> Option<Work> {
        let n = self.model.layer_count();
        let mut target = (self.done.get(n)? + self.band).min(self.model.head().out_h);
        let mut i = n.checked_sub(1)?;
        loop {
            let fused = self.fused.get(i).copied().unwrap_or(false);
            let reader_at = if fused { i - 1 } else { i };
            let (layer, reader) = (self.model.layer(i)?, self.model.layer(reader_at)?);
            let input = reader.spec.input_buffer(reader_at);
            let (r0, r1) = (self.done[i + 1], (self.done[i + 1] + self.band).min(target));
            if r0 >= r1 {
                return None;
            }
            // A 1x1 with a context reads its rows `r >> shift`.
            if let Some(c) = layer.spec.context {
                let need = ((r1 - 1) >> c.shift()) + 1;
                if *self.done.get(c.layer() + 1)? < need {
                    (target, i) = (need, c.layer());
                    continue;
                }
            }
            // A fused 1x1 maps row r to row r: the 3x3's rows are the work's rows.
            let need = input_rows_needed(reader, r1);
            let have = *self.done.get(input)?;
            if input == 0 || have >= need {
                let frame = if input == 0 { (self.done[0], need.max(self.done[0])) } else { (0, 0) };
                self.done[0] = self.done[0].max(frame.1);
                self.done[reader_at + 1] = r1;
                self.done[i + 1] = r1;
                let window = (first_input_row(reader, r0), have.max(frame.1));
                let written = |ring: usize| self.done.get(ring).copied().unwrap_or(0);
                let context =
                    layer.spec.context.map(|c| (c.layer() + 1, (r0 >> c.shift(), written(c.layer() + 1))));
                return Some(Work { layer: i, fused, rows: (r0, r1), frame, input, window, context });
            }
            (target, i) = (need, input - 1);
        }
    }
}
