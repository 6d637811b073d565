//! Peak finding on the center map: tie-safe 3x3 NMS in the integer domain,
//! threshold, and a bounded best-first list (the top K).

use super::{MapSource, Segment, sigmoid};

/// A center peak: its cell and stored integer value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Peak {
    pub y: usize,
    pub x: usize,
    pub value: i32,
}

impl Peak {
    /// Peaks are kept in the caller's segment buffer before decoding (no extra memory):
    /// `x1`, `y1` hold the cell and `score` the value (exact in f32: |v| < 2^24).
    fn pack(self) -> Segment {
        Segment { x1: self.x as f32, y1: self.y as f32, x2: 0.0, y2: 0.0, score: self.value as f32 }
    }
    pub fn unpack(s: &Segment) -> Peak {
        Peak { y: s.y1 as usize, x: s.x1 as usize, value: s.score as i32 }
    }
}

/// Smallest stored value whose probability reaches `threshold` on map 0.
/// Evaluated with the same float expression as the scores, so the integer compare
/// agrees exactly with `sigmoid(real) >= threshold`.
pub(crate) fn min_value<M: MapSource>(maps: &M, threshold: f32, lo: i32, hi: i32) -> i32 {
    let (s, zp) = maps.quant(0);
    // Binary search: probability is monotone in the stored value.
    let (mut a, mut b) = (lo, hi + 1);
    while a < b {
        let mid = a + (b - a) / 2;
        if sigmoid(s * mid.wrapping_sub(zp) as f32) >= threshold { b = mid } else { a = mid + 1 }
    }
    a
}

/// Whether `(y, x)` is a peak: ≥ all 8 neighbours and > those earlier in raster
/// order, so that a plateau of equal int8 values yields exactly one peak.
#[inline]
pub(crate) fn is_peak<M: MapSource>(maps: &M, y: usize, x: usize, v: i32) -> bool {
    let (h, w) = (maps.height(), maps.width());
    for dy in 0..3usize {
        for dx in 0..3usize {
            if dy == 1 && dx == 1 {
                continue;
            }
            let (ny, nx) = ((y + dy).wrapping_sub(1), (x + dx).wrapping_sub(1));
            if ny >= h || nx >= w {
                continue;
            }
            let n = maps.value(ny, nx, 0);
            let earlier = dy == 0 || (dy == 1 && dx == 0);
            if n > v || (earlier && n == v) {
                return false;
            }
        }
    }
    true
}

/// Fill `out` with the best peaks that `accept` takes (value descending, raster order
/// among equals) and return their count. `accept` is asked only about a peak that would
/// enter the list, so a rejected one leaves its place to the next best.
pub(crate) fn top_peaks<M: MapSource>(
    maps: &M,
    threshold: f32,
    out: &mut [Segment],
    accept: impl Fn(Peak) -> bool,
) -> usize {
    if out.is_empty() {
        return 0;
    }
    let vmin = min_value(maps, threshold, -(1 << 20), 1 << 20);
    let mut n = 0;
    for y in 0..maps.height() {
        for x in 0..maps.width() {
            let v = maps.value(y, x, 0);
            if v < vmin || !is_peak(maps, y, x, v) {
                continue;
            }
            let Some(at) = rank_slot(n, out.len(), v, |i| out.get(i).map_or(i32::MIN, |s| s.score as i32))
            else {
                continue;
            };
            let peak = Peak { y, x, value: v };
            if accept(peak) {
                n = insert_at(out, n, at, peak.pack());
            }
        }
    }
    n
}

/// Where an entry of value `v` goes in a best-first list of `n` entries with room for
/// `cap` (`value_at(i)`: entry `i`'s value): after every entry ≥ `v`, so equal values
/// keep their arrival (raster) order. `None` when the list is full and `v` does not beat
/// its last entry.
pub(crate) fn rank_slot(n: usize, cap: usize, v: i32, value_at: impl Fn(usize) -> i32) -> Option<usize> {
    if cap == 0 || (n >= cap && v <= value_at(cap.saturating_sub(1))) {
        return None;
    }
    let (mut lo, mut hi) = (0, n.min(cap));
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if value_at(mid) >= v { lo = mid + 1 } else { hi = mid }
    }
    Some(lo)
}

/// Insert `item` at `at` (from [`rank_slot`]) into the first `n` entries of `list`,
/// dropping the last one when the list is full; returns the new count.
pub(crate) fn insert_at<T: Copy>(list: &mut [T], n: usize, at: usize, item: T) -> usize {
    let keep = n.min(list.len().saturating_sub(1));
    let Some(moved) = list.get_mut(at..=keep) else { return n.min(list.len()) };
    // `item` into `at`, each entry after it one place on, the last one out.
    let mut carry = item;
    for slot in moved {
        core::mem::swap(slot, &mut carry);
    }
    keep + 1
}

/// Parabolic sub-pixel offset from three samples: `0.5·(c₊−c₋)/(2c−c₊−c₋)`,
/// clipped to ±1, 0 when the parabola is not a maximum.
#[inline]
pub(crate) fn parabolic(minus: f32, c: f32, plus: f32) -> f32 {
    let den = 2.0 * c - plus - minus;
    if den <= 0.0 {
        return 0.0;
    }
    (0.5 * (plus - minus) / den).clamp(-1.0, 1.0)
}
