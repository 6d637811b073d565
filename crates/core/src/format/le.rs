//! Little-endian views of unaligned arrays inside the model bytes. A flash image
//! gives no alignment guarantee, so 32-bit values are assembled from bytes.

/// Read a `u32` at byte offset `o` (0 past the end: callers check lengths first).
pub(crate) fn u32_at(b: &[u8], o: usize) -> u32 {
    b.get(o..).and_then(|s| s.first_chunk::<4>()).map_or(0, |s| u32::from_le_bytes(*s))
}

/// Read a `u16` at byte offset `o`, widened (0 past the end).
pub(crate) fn u16_at(b: &[u8], o: usize) -> usize {
    b.get(o..).and_then(|s| s.first_chunk::<2>()).map_or(0, |s| u16::from_le_bytes(*s) as usize)
}

/// Read a byte at offset `o` (0 past the end).
pub(crate) fn u8_at(b: &[u8], o: usize) -> u8 {
    b.get(o).copied().unwrap_or(0)
}

/// Whether every byte of `range` (within `b`) is zero; a range past the end is not.
pub(crate) fn zeros(b: &[u8], range: core::ops::Range<usize>) -> bool {
    b.get(range).is_some_and(|r| r.iter().all(|&x| x == 0))
}

/// Read an `i32` at byte offset `o`.
pub(crate) fn i32_at(b: &[u8], o: usize) -> i32 {
    u32_at(b, o) as i32
}

/// Read an `f32` at byte offset `o`.
pub(crate) fn f32_at(b: &[u8], o: usize) -> f32 {
    f32::from_bits(u32_at(b, o))
}

/// An unaligned little-endian `i32` array.
#[derive(Debug, Clone, Copy)]
pub struct LeI32s<'a>(&'a [u8]);

impl<'a> LeI32s<'a> {
    pub(crate) fn new(b: &'a [u8]) -> Self {
        LeI32s(b)
    }
    /// Element `i` (0 past the end; validated models never read past it).
    #[inline(always)]
    pub fn get(&self, i: usize) -> i32 {
        i32_at(self.0, i.wrapping_mul(4))
    }
    /// The little-endian bytes (four per element).
    // The vector requantizations (Cortex-M7, AVX-512) read them raw.
    #[cfg(any(all(feature = "dsp", target_arch = "arm"), all(feature = "std", target_arch = "x86_64")))]
    #[inline(always)]
    pub(crate) fn bytes(&self) -> &'a [u8] {
        self.0
    }
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.0.len() / 4
    }
    /// Whether the array is empty.
    pub fn is_empty(&self) -> bool {
        self.0.len() < 4
    }
}

/// An unaligned little-endian `f32` array.
#[derive(Debug, Clone, Copy)]
pub struct LeF32s<'a>(&'a [u8]);

impl<'a> LeF32s<'a> {
    pub(crate) fn new(b: &'a [u8]) -> Self {
        LeF32s(b)
    }
    /// Element `i` (0.0 past the end).
    #[inline(always)]
    pub fn get(&self, i: usize) -> f32 {
        f32_at(self.0, i.wrapping_mul(4))
    }
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.0.len() / 4
    }
    /// Whether the array is empty.
    pub fn is_empty(&self) -> bool {
        self.0.len() < 4
    }
}
