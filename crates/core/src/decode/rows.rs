//! Decoding head rows as they are produced (the streamed engine's decoder): row `y`
//! is final once row `y + 1` exists, since its 3x3 peak test and sub-pixel refinement
//! read one row above and below. Peaks enter the best-first list in raster order with
//! the rule of the whole-map decoder, so both give the same segments in the same order.

use super::peaks::{Peak, insert_at, is_peak, min_value, rank_slot};
use super::{DecodeOptions, MapSource, Segment, finish, is_point, peak_segment};
use crate::format::Representation;

/// A v6/v2 decoder fed rows in order. The caller's segment buffer holds the list; a
/// second buffer holds the stored center value of each entry, the ranking key (two
/// values may share one f32 score).
pub struct RowDecoder<'o> {
    out: &'o mut [Segment],
    ranks: &'o mut [i32],
    n: usize,
    vmin: i32,
    next_row: usize,
    opts: DecodeOptions,
}

impl<'o> RowDecoder<'o> {
    /// A decoder for maps quantized like `maps` (only map 0's quantization is read
    /// here), ranking at most `min(opts.peaks(), out.len(), ranks.len())` peaks and
    /// keeping at most `opts.top_k` segments.
    pub fn new<M: MapSource>(
        maps: &M,
        opts: &DecodeOptions,
        out: &'o mut [Segment],
        ranks: &'o mut [i32],
    ) -> Self {
        let cap = opts.peaks().min(out.len()).min(ranks.len());
        let vmin = min_value(maps, opts.threshold, -(1 << 20), 1 << 20);
        RowDecoder { out: &mut out[..cap], ranks: &mut ranks[..cap], n: 0, vmin, next_row: 0, opts: *opts }
    }

    /// Decode every row below `upto` not decoded yet. `maps` must still hold the rows
    /// from one above the first of them to `upto` (or the last row of the grid).
    pub fn rows<M: MapSource>(&mut self, maps: &M, upto: usize) {
        let repr = maps.representation();
        if repr == Representation::Heatmap || maps.maps() < repr.maps() {
            return;
        }
        for y in self.next_row..upto.min(maps.height()) {
            for x in 0..maps.width() {
                let v = maps.value(y, x, 0);
                if v < self.vmin || !is_peak(maps, y, x, v) {
                    continue;
                }
                let Some(at) =
                    rank_slot(self.n, self.out.len(), v, |i| self.ranks.get(i).copied().unwrap_or(i32::MIN))
                else {
                    continue;
                };
                let seg = peak_segment(maps, Peak { y, x, value: v }, &self.opts);
                if is_point(&seg) {
                    continue;
                }
                insert_at(self.ranks, self.n, at, v);
                self.n = insert_at(self.out, self.n, at, seg);
            }
        }
        self.next_row = self.next_row.max(upto.min(maps.height()));
    }

    /// Rows decoded so far.
    pub fn rows_done(&self) -> usize {
        self.next_row
    }

    /// Finish: the optional linking and segment NMS, at most `top_k` segments; returns
    /// their count, best first.
    pub fn finish(self) -> usize {
        finish(self.out, self.n, &self.opts)
    }
}
