//! Test-time augmentation: the head maps of four flipped views, un-flipped and
//! averaged, then decoded once.
//!
//! Grid convention: a horizontal flip maps cell column `j` to `W − 1 − j` (x → W − x).
//! A single-axis flip turns θ into −θ (mod π): cos 2θ stays, sin 2θ changes sign;
//! both flips leave it. For v2 a horizontal flip negates the x displacements and swaps
//! the canonical endpoint order; a vertical flip negates the y displacements.

use super::MapSource;
use crate::engine::{HeadMaps, raster_index};
use crate::format::Representation;

/// One of the four TTA views.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// The frame as is.
    Original,
    /// Mirrored left-right.
    FlipH,
    /// Mirrored top-bottom.
    FlipV,
    /// Both (a 180° rotation).
    FlipHV,
}

impl View {
    /// All four views in the order they are run.
    pub const ALL: [View; 4] = [View::Original, View::FlipH, View::FlipV, View::FlipHV];
    /// Whether the view mirrors x.
    pub fn flips_x(self) -> bool {
        matches!(self, View::FlipH | View::FlipHV)
    }
    /// Whether the view mirrors y.
    pub fn flips_y(self) -> bool {
        matches!(self, View::FlipV | View::FlipHV)
    }
    /// Source index in an `h × w` raster for destination `(y, x)` (flips are involutions).
    #[inline]
    pub fn source(self, y: usize, x: usize, h: usize, w: usize) -> (usize, usize) {
        // Wrapping: an empty raster (h or w 0) has no source, and must not panic.
        let sy = if self.flips_y() { h.wrapping_sub(1).wrapping_sub(y) } else { y };
        let sx = if self.flips_x() { w.wrapping_sub(1).wrapping_sub(x) } else { x };
        (sy, sx)
    }
    /// The map of the view's maps that lands in map `m` of the original frame's (v2
    /// swaps its endpoints under an x flip).
    pub fn map_source(self, repr: Representation, m: usize) -> usize {
        match (repr, self.flips_x(), m) {
            (Representation::CenterDisplacement, true, 1..=2) => m + 2,
            (Representation::CenterDisplacement, true, 3..=4) => m - 2,
            _ => m,
        }
    }
    /// Whether map `m` changes sign between the view and the original frame.
    pub fn negates(self, repr: Representation, m: usize) -> bool {
        match repr {
            Representation::FClip => m == 3 && self.flips_x() != self.flips_y(),
            Representation::CenterDisplacement => {
                (self.flips_x() && (m == 1 || m == 3)) || (self.flips_y() && (m == 2 || m == 4))
            }
            Representation::Heatmap => false,
        }
    }
}

/// Sums of `(q − zp)` over views, un-flipped (a map that a flip moves into another in
/// that one's scale); a [`MapSource`] with scale `s / views`.
pub struct TtaAccumulator<'a> {
    sums: &'a mut [i16],
    height: usize,
    width: usize,
    maps: usize,
    quant: [(f32, i32); 8],
    representation: Representation,
    views: usize,
}

impl<'a> TtaAccumulator<'a> {
    /// Elements of `i16` the accumulator needs for maps of this shape (`usize::MAX`, which
    /// no buffer has, if the product overflows).
    pub fn len_for(height: usize, width: usize, maps: usize) -> usize {
        height.saturating_mul(width).saturating_mul(maps)
    }

    /// An empty accumulator over `buf` for maps shaped like `like`; `None` if `buf`
    /// is too small.
    pub fn new(buf: &'a mut [i16], like: &HeadMaps<'_>) -> Option<Self> {
        Self::with_shape(buf, (like.height, like.width, like.maps), like.quant, like.representation)
    }

    /// An empty accumulator over `buf` for maps of `(height, width, maps)` with per-map
    /// `(scale, zero point)` `quant`; `None` if `buf` is too small.
    pub fn with_shape(
        buf: &'a mut [i16],
        (height, width, maps): (usize, usize, usize),
        quant: [(f32, i32); 8],
        representation: Representation,
    ) -> Option<Self> {
        let sums = buf.get_mut(..Self::len_for(height, width, maps))?;
        sums.fill(0);
        Some(TtaAccumulator { sums, height, width, maps, quant, representation, views: 0 })
    }

    /// Add the maps computed on `view` of the frame. Maps of another shape or
    /// quantization than the accumulator's are ignored (returns `false`).
    pub fn add(&mut self, view: View, maps: &HeadMaps<'_>) -> bool {
        if (maps.height, maps.width, maps.maps) != (self.height, self.width, self.maps)
            || maps.quant != self.quant
            || self.views >= 4
        {
            return false;
        }
        let row = self.width.wrapping_mul(self.maps);
        for (y, data) in maps.data.chunks_exact(row.max(1)).take(self.height).enumerate() {
            self.add_row(view, y, data);
        }
        self.end_view();
        true
    }

    /// Add row `y` of the maps computed on `view` (`width · maps` int8 values), as the
    /// streamed engine produces them. Call [`TtaAccumulator::end_view`] after the last.
    pub fn add_row(&mut self, view: View, y: usize, data: &[i8]) {
        let (h, w, c) = (self.height, self.width, self.maps);
        if y >= h || data.len() < w * c {
            return;
        }
        let (repr, quant) = (self.representation, self.quant);
        // Flips are involutions: view row `y` lands in row `source(y)` of the original.
        let (dy, _) = view.source(y, 0, h, w);
        for x in 0..w {
            let (_, sx) = view.source(dy, x, h, w);
            let at = raster_index(dy, x, 0, w, c);
            let (Some(dst), Some(src)) = (self.sums.get_mut(at..at + c), data.get(sx * c..sx * c + c)) else {
                return;
            };
            for (m, d) in dst.iter_mut().enumerate() {
                let src_m = view.map_source(repr, m);
                let (q, (scale, zp)) =
                    (src.get(src_m).copied().unwrap_or(0), quant.get(src_m).copied().unwrap_or_default());
                // Wrapping: `HeadMaps`' public fields allow a zero point outside i8's
                // range (the parser never yields one); the release build wraps alike.
                let mut v = (q as i16).wrapping_sub(zp as i16);
                // A map that lands in another (v2's endpoints under an x flip) is added
                // in the scale of the one it lands in: each head map has its own.
                if src_m != m {
                    let to = quant.get(m).map_or(scale, |q| q.0);
                    v = libm::roundf(v as f32 * scale / to) as i16;
                }
                *d = d.saturating_add(if view.negates(repr, m) { v.saturating_neg() } else { v });
            }
        }
    }

    /// Count one more view as added (at most four).
    pub fn end_view(&mut self) {
        self.views = (self.views + 1).min(4);
    }

    /// Views added so far.
    pub fn views(&self) -> usize {
        self.views
    }
}

impl MapSource for TtaAccumulator<'_> {
    fn height(&self) -> usize {
        self.height
    }
    fn width(&self) -> usize {
        self.width
    }
    fn maps(&self) -> usize {
        self.maps
    }
    fn representation(&self) -> Representation {
        self.representation
    }
    #[inline(always)]
    fn value(&self, y: usize, x: usize, m: usize) -> i32 {
        self.sums.get(raster_index(y, x, m, self.width, self.maps)).copied().unwrap_or(i16::MIN) as i32
    }
    fn quant(&self, m: usize) -> (f32, i32) {
        let s = self.quant.get(m).map(|q| q.0).unwrap_or(1.0);
        (s / self.views.max(1) as f32, 0)
    }
}
