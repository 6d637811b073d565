//! The order of a streamed run, shared by the planner and the engine so that the
//! planned ring sizes are exactly what the run touches.
//!
//! Buffer 0 holds frame rows, buffer `i + 1` the output rows of layer `i`. The run is
//! demand-driven and depth-first: the head wants its next `band` rows; a layer whose
//! inputs are not there yet first lets the layer below compute (at most `band` rows
//! at a time) just what it reads. So every ring holds only the rows one band of its
//! consumer reads, from the first band on, and nothing is computed twice.

use crate::format::{Layer, MAX_LAYERS, Model};
use crate::kernels::source_rows;

/// One piece of work: layer `layer` computes its output rows `rows`; for layer 0 the
/// frame rows `frame` are loaded first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Work {
    pub layer: usize,
    pub rows: (usize, usize),
    pub frame: (usize, usize),
    /// Input rows `window.0..window.1` of the layer must all be in its ring.
    pub window: (usize, usize),
}

/// The work of one streamed view of `model` with bands of `band` rows.
pub(crate) struct Schedule<'m> {
    model: &'m Model<'m>,
    band: usize,
    done: [usize; MAX_LAYERS + 1],
}

impl<'m> Schedule<'m> {
    pub fn new(model: &'m Model<'m>, band: usize) -> Self {
        Schedule { model, band: band.max(1), done: [0; MAX_LAYERS + 1] }
    }
}

/// Stored input rows of `layer` that its output rows `..rows` read.
fn input_rows_needed(layer: &Layer, rows: usize) -> usize {
    let last = rows.checked_sub(1).map(|r| source_rows(layer, r));
    last.iter().flatten().flatten().max().map_or(0, |&r| (r + 1).min(layer.in_h))
}

/// The lowest stored input row that output row `oy` of `layer` reads.
fn first_input_row(layer: &Layer, oy: usize) -> usize {
    source_rows(layer, oy).iter().flatten().min().copied().unwrap_or(oy)
}

impl Iterator for Schedule<'_> {
    type Item = Work;

    fn next(&mut self) -> Option<Work> {
        let n = self.model.layer_count();
        let mut target = (self.done[n] + self.band).min(self.model.head().out_h);
        for i in (0..n).rev() {
            let layer = self.model.layer(i)?;
            let (r0, r1) = (self.done[i + 1], (self.done[i + 1] + self.band).min(target));
            if r0 >= r1 {
                return None;
            }
            let need = input_rows_needed(layer, r1);
            if i == 0 || self.done[i] >= need {
                let frame = if i == 0 { (self.done[0], need.max(self.done[0])) } else { (0, 0) };
                self.done[0] = self.done[0].max(frame.1);
                self.done[i + 1] = r1;
                return Some(Work {
                    layer: i,
                    rows: (r0, r1),
                    frame,
                    window: (first_input_row(layer, r0), need),
                });
            }
            target = need;
        }
        None
    }
}
