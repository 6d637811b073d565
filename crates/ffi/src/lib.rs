//! C interface to MiLSD for users' own firmware: validate a model and size the arena
//! (`milsd_init`), then detect segments in 256x256 grayscale frames on a
//! caller-provided arena (`milsd_detect`). It runs the row-band streamed pipeline of
//! `milsd-core` (bit-identical to the plain plan, a tenth of its memory), allocates
//! nothing, and never unwinds into C: every failure is a negative status.
//!
//! This crate owns the `unsafe` of the C boundary (raw pointers in, a panic handler on
//! bare-metal targets). `milsd-core` denies `unsafe_code` except in its SIMD kernels: the
//! Cortex-M7 inline assembly (`dsp` feature) and, with `std` on x86-64, the calls into the
//! AVX-512 VNNI kernels after the CPU was checked for them.
#![cfg_attr(target_os = "none", no_std)]

use core::ffi::c_char;
use milsd_core::decode::MAX_TOP_K;
use milsd_core::stream::{StreamConfig, StreamEngine, StreamPlan};
use milsd_core::{DecodeOptions, EngineError, Model, Segment};

/// A detected segment in the 128x128 output grid (multiply by `image size / 128` for
/// pixels), score in `[0, 1]`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MilsdSegment {
    /// First endpoint x.
    pub x1: f32,
    /// First endpoint y.
    pub y1: f32,
    /// Second endpoint x.
    pub x2: f32,
    /// Second endpoint y.
    pub y2: f32,
    /// Confidence.
    pub score: f32,
}

/// How to run. `milsd_default_config` gives the defaults.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MilsdConfig {
    /// Head rows per band of the streamed run (1 = least memory).
    pub band_rows: u32,
    /// Non-zero: four-view flip TTA (needs a 128 KB accumulator in the arena).
    pub tta: u32,
    /// Minimum center probability (default 0.06).
    pub threshold: f32,
    /// Most segments returned (default 300; 1 to 16,384, else `MILSD_STATUS_INVALID_CONFIG`).
    pub top_k: u32,
    /// Non-zero: re-score the best candidates with the model's LoI verifier when the
    /// model has one (a second streamed pass; at most its candidate count returned).
    pub verify: u32,
}

/// Status codes (`milsd_detect` returns a count ≥ 0 or one of these).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MilsdStatus {
    /// Success.
    Ok = 0,
    /// A required pointer was null.
    NullPointer = -1,
    /// The model bytes are not a valid `.milsd` file (bad magic, CRC, shapes…).
    InvalidModel = -2,
    /// The arena is smaller than `milsd_init` said.
    ArenaTooSmall = -3,
    /// The arena does not start at a 4-byte aligned address.
    ArenaMisaligned = -4,
    /// The frame is not `input_h × input_w` bytes (65,536 for MiLSD).
    FrameSize = -5,
    /// A configuration value is out of range (threshold NaN or outside [0, 1], `top_k`
    /// 0 or above 16,384).
    InvalidConfig = -6,
}

/// The default configuration: band 1, no TTA, threshold 0.06, top-300, no verifier.
#[unsafe(no_mangle)]
pub extern "C" fn milsd_default_config() -> MilsdConfig {
    let d = DecodeOptions::default();
    MilsdConfig { band_rows: 1, tta: 0, threshold: d.threshold, top_k: d.top_k as u32, verify: 0 }
}

/// Borrow `len` bytes at `ptr`; `None` for a null pointer.
///
/// # Safety
/// `ptr` must be null or point to `len` readable bytes that outlive the borrow.
unsafe fn bytes<'a>(ptr: *const u8, len: usize) -> Option<&'a [u8]> {
    // SAFETY: the caller's contract.
    (!ptr.is_null()).then(|| unsafe { core::slice::from_raw_parts(ptr, len) })
}

fn parse<'m>(
    model: &'m [u8],
    config: &MilsdConfig,
) -> Result<(Model<'m>, StreamConfig, DecodeOptions), MilsdStatus> {
    let model = Model::parse(model).map_err(|_| MilsdStatus::InvalidModel)?;
    let top_k = config.top_k as usize;
    if !(0.0..=1.0).contains(&config.threshold) || !(1..=MAX_TOP_K).contains(&top_k) {
        return Err(MilsdStatus::InvalidConfig);
    }
    let verify = config.verify != 0;
    let opts =
        DecodeOptions { threshold: config.threshold, top_k, verify, ..DecodeOptions::for_model(&model) };
    let stream = StreamConfig {
        band_rows: config.band_rows.max(1) as usize,
        tta: config.tta != 0,
        top_k: opts.top_k,
        verify,
    };
    Ok((model, stream, opts))
}

/// Validate `model` and write the arena bytes `milsd_detect` needs for `config` to
/// `*arena_bytes`. Returns `MILSD_STATUS_OK` or a negative status.
///
/// # Safety
/// `model` points to `model_len` readable bytes; `config` and `arena_bytes` are valid
/// pointers (or null, which is reported).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn milsd_init(
    model: *const u8,
    model_len: usize,
    config: *const MilsdConfig,
    arena_bytes: *mut usize,
) -> MilsdStatus {
    // SAFETY: the caller's contract for each pointer; null is checked.
    let (Some(model), Some(config)) = (unsafe { bytes(model, model_len) }, unsafe { config.as_ref() }) else {
        return MilsdStatus::NullPointer;
    };
    let Some(out) = (unsafe { arena_bytes.as_mut() }) else {
        return MilsdStatus::NullPointer;
    };
    match parse(model, config) {
        Ok((model, stream, _)) => {
            *out = StreamPlan::new(&model, stream).arena_bytes();
            MilsdStatus::Ok
        }
        Err(e) => e,
    }
}

/// Detect line segments in a grayscale frame (`frame_len` bytes, row-major, the
/// model's input size) into `out` (room for `out_cap`), best first. Returns the count
/// (≥ 0, at most `top_k`) or a negative `MilsdStatus`. The decoder ranks as many peaks
/// as `out` has room for, up to `top_k + top_k / 3` (a model that links pieces ranks that
/// many before linking them): with room for `top_k + top_k / 3`, `out` receives the
/// segments `milsd detect` finds. The model is validated on every call (a CRC-32
/// of the file and a walk of its layer table: small beside the inference).
///
/// # Safety
/// Each pointer is null (reported) or valid for its length: `model` and `frame` for
/// reading, `arena` (`arena_len` bytes) and `out` (`out_cap` segments) for writing;
/// none overlap.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn milsd_detect(
    model: *const u8,
    model_len: usize,
    config: *const MilsdConfig,
    arena: *mut u8,
    arena_len: usize,
    frame: *const u8,
    frame_len: usize,
    out: *mut MilsdSegment,
    out_cap: usize,
) -> i32 {
    // SAFETY: the caller's contract for each pointer; null is checked.
    let (Some(model), Some(frame), Some(config)) =
        (unsafe { bytes(model, model_len) }, unsafe { bytes(frame, frame_len) }, unsafe { config.as_ref() })
    else {
        return MilsdStatus::NullPointer as i32;
    };
    if arena.is_null() || out.is_null() {
        return MilsdStatus::NullPointer as i32;
    }
    // SAFETY: non-null, valid for the stated lengths, not aliased (the caller's contract).
    let arena = unsafe { core::slice::from_raw_parts_mut(arena, arena_len) };
    // SAFETY: as above; `MilsdSegment` and `Segment` are both five f32s, written below only.
    let out = unsafe { core::slice::from_raw_parts_mut(out, out_cap) };
    let (model, stream, opts) = match parse(model, config) {
        Ok(p) => p,
        Err(e) => return e as i32,
    };
    let mut engine = match StreamEngine::new(&model, arena, stream) {
        Ok(e) => e,
        Err(e) => return status(e) as i32,
    };
    let n = match engine.detect(frame, &opts, &mut [], as_segments(out)) {
        Ok(n) => n,
        Err(e) => return status(e) as i32,
    };
    i32::try_from(n).unwrap_or(i32::MAX)
}

/// The caller's segment buffer as `milsd-core` segments (the same five f32 fields).
fn as_segments(out: &mut [MilsdSegment]) -> &mut [Segment] {
    const _: () = assert!(core::mem::size_of::<MilsdSegment>() == core::mem::size_of::<Segment>());
    // SAFETY: both types are repr(C) structs of the same five f32 fields in the same
    // order (no padding); the lengths are equal.
    unsafe { core::slice::from_raw_parts_mut(out.as_mut_ptr().cast::<Segment>(), out.len()) }
}

fn status(e: EngineError) -> MilsdStatus {
    match e {
        EngineError::ArenaTooSmall { .. } => MilsdStatus::ArenaTooSmall,
        EngineError::ArenaMisaligned => MilsdStatus::ArenaMisaligned,
        EngineError::InputSize { .. } => MilsdStatus::FrameSize,
        _ => MilsdStatus::InvalidConfig,
    }
}

/// A static, NUL-terminated English message for a status code.
#[unsafe(no_mangle)]
pub extern "C" fn milsd_status_message(status: i32) -> *const c_char {
    let text: &'static [u8] = match status {
        0 => b"ok\0",
        -1 => b"a required pointer was null\0",
        -2 => b"the model is not a valid .milsd file\0",
        -3 => b"the arena is smaller than milsd_init said\0",
        -4 => b"the arena is not 4-byte aligned\0",
        -5 => b"the frame size does not match the model's input\0",
        -6 => b"a configuration value is out of range\0",
        n if n > 0 => b"segments detected\0",
        _ => b"unknown status\0",
    };
    text.as_ptr().cast()
}

/// Bare-metal targets: a panic cannot unwind into C; stop here. The core never panics
/// on any input, so this is reached only through a bug.
#[cfg(all(target_os = "none", not(feature = "panic-never")))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    loop {
        core::hint::spin_loop();
    }
}

/// The panic-never check's negative control: indexing with a caller's value keeps a
/// bounds-check panic, so a library built with it must not link (`example/run.sh`).
#[cfg(feature = "panic-probe")]
#[unsafe(no_mangle)]
pub extern "C" fn milsd_panic_probe(i: usize) -> u8 {
    [1u8, 2, 3][i]
}

/// The proof that no panic path survives (`panic-never`): the handler calls a function
/// that exists nowhere, so a program that links this library links only if the
/// optimiser removed every call to the handler.
#[cfg(all(target_os = "none", feature = "panic-never"))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    unsafe extern "C" {
        /// Deliberately undefined.
        fn milsd_panic_path_survived_in_the_release_build() -> !;
    }
    // SAFETY: never called in a program that links (see above).
    unsafe { milsd_panic_path_survived_in_the_release_build() }
}
