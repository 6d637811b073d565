//! MiLSD on a Cortex-M7: the whole on-device pipeline (int8 inference and decoding) on an
//! embedded model and test frame, reporting through semihosting the segments, a hash of
//! the head maps, instructions retired per stage and memory, and exiting 0 only when the
//! maps and segments equal the host's bit for bit.
#![no_std]
#![no_main]

use core::ptr::{addr_of, addr_of_mut};
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use milsd_core::pipeline::{Maps, decode_maps, infer};
use milsd_core::stream::{Stage, StreamConfig, StreamEngine};
use milsd_core::{Arena, DecodeOptions, Engine, KernelSet, Model, Segment};
use panic_semihosting as _;

mod config {
    include!(concat!(env!("OUT_DIR"), "/config.rs"));
}

#[repr(C, align(4))]
struct Aligned<T: ?Sized>(T);

static MODEL: &Aligned<[u8]> = &Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/model.milsd")));
static FRAME: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/frame.raw"));
/// Random small networks for the kernel conformance check (`[u32 length][model]…`).
static CONFORMANCE: &Aligned<[u8]> = &Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/conformance.bin")));

/// The activation arena, sized at build time from the model's plan.
static mut ARENA: Arena<{ config::ARENA_BYTES }> = Arena::new();
/// TTA accumulator (empty without TTA).
static mut TTA: [i16; config::TTA_LEN] = [0; config::TTA_LEN];
/// The frame in SRAM, as a camera would leave it, when the arena does not hold it
/// (streamed runs and TTA); empty otherwise.
static mut FRAME_BUF: [u8; config::FRAME_SRAM] = [0; config::FRAME_SRAM];
/// Decoder output.
static mut SEGMENTS: [Segment; config::PEAKS] =
    [Segment { x1: 0.0, y1: 0.0, x2: 0.0, y2: 0.0, score: 0.0 }; config::PEAKS];

/// FPGAIO free-running 25 MHz counter of the MPS2 board. Under `-icount shift=0` QEMU
/// retires one instruction per virtual nanosecond: one tick is 40 instructions.
const FPGAIO_COUNTER: *const u32 = 0x4002_8018 as *const u32;

fn instructions() -> u64 {
    // SAFETY: a read-only MMIO register of the board.
    (unsafe { core::ptr::read_volatile(FPGAIO_COUNTER) }) as u64 * 40
}

unsafe extern "C" {
    static __stack_reserve_start: u32;
    static __stack_reserve_end: u32;
    static __sdata: u32;
    static __ebss: u32;
    static __sbss: u32;
    static __edata: u32;
}

const PAINT: u32 = 0x5A5A_A5A5;

/// Fill the unused stack below the current frame with a pattern.
fn paint_stack() {
    let start = addr_of!(__stack_reserve_start) as usize;
    let sp = cortex_m::register::msp::read() as usize;
    let mut p = start;
    while p + 256 < sp {
        // SAFETY: [start, sp − 256) is reserved stack not in use yet.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Deepest stack use since painting, in bytes.
fn stack_high_water() -> usize {
    let (start, end) = (addr_of!(__stack_reserve_start) as usize, addr_of!(__stack_reserve_end) as usize);
    let mut p = start;
    // SAFETY: reading the reserved stack region.
    while p < end && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    end - p
}

fn fnv1a(bytes: &[i8]) -> u64 {
    bytes
        .iter()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u8 as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

/// The same hash over the little-endian bytes of i16 values (the TTA sums).
fn fnv1a_i16(v: &[i16]) -> u64 {
    v.iter()
        .flat_map(|x| x.to_le_bytes())
        .fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

#[entry]
fn main() -> ! {
    paint_stack();
    let ok = run() & conformance();
    debug::exit(if ok { debug::EXIT_SUCCESS } else { debug::EXIT_FAILURE });
    loop {
        cortex_m::asm::wfi();
    }
}

fn run() -> bool {
    let t0 = instructions();
    let model = match Model::parse(&MODEL.0) {
        Ok(m) => m,
        Err(e) => {
            hprintln!("model rejected: {}", e);
            return false;
        }
    };
    // SAFETY: the only reference to ARENA and SEGMENTS, taken once.
    let arena = unsafe { &mut (*addr_of_mut!(ARENA)).0 };
    let segments = unsafe { &mut *addr_of_mut!(SEGMENTS) };
    let tta = unsafe { &mut *addr_of_mut!(TTA) };
    let frame_buf = unsafe { &mut *addr_of_mut!(FRAME_BUF) };
    let mut per_layer = [0u64; 16];
    let t1 = instructions();
    let frame: &[u8] = if config::FRAME_SRAM != 0 {
        frame_buf.copy_from_slice(FRAME);
        frame_buf
    } else {
        FRAME
    };
    let timing = if config::BAND_ROWS != 0 {
        streamed(&model, arena, frame, segments, &mut per_layer)
    } else {
        plain(&model, arena, frame, tta, segments, &mut per_layer)
    };
    let Some(Timing { setup, load_frame, inference, decode, n, hash }) = timing else {
        return false;
    };
    let t0 = t1 - t0;
    // A streamed run never holds whole maps: it is checked by its segments.
    let maps_match = hash.is_none_or(|h| h == config::EXPECTED_MAP_HASH);
    let segs_match = n == config::EXPECTED_SEGMENTS.len()
        && segments[..n].iter().zip(config::EXPECTED_SEGMENTS.iter()).all(|(s, e)| {
            [s.x1.to_bits(), s.y1.to_bits(), s.x2.to_bits(), s.y2.to_bits(), s.score.to_bits()] == *e
        });
    for (i, s) in segments[..n.min(10)].iter().enumerate() {
        hprintln!(
            "segment {} ({:.2}, {:.2}) - ({:.2}, {:.2}) score {:.3}",
            i,
            s.x1,
            s.y1,
            s.x2,
            s.y2,
            s.score
        );
    }
    let macs = model.macs();
    // Network passes: four views with TTA, and the verifier's pass when streamed.
    let views = if config::TTA { 4 } else { 1 } + (config::VERIFY && config::BAND_ROWS != 0) as u64;
    hprintln!(
        "model {} ({} parameters, {} MACs), profile {}",
        model.name(),
        model.parameters(),
        macs,
        config::PROFILE
    );
    hprintln!("segments {} (host {})", n, config::EXPECTED_SEGMENTS.len());
    match hash {
        Some(h) => hprintln!("map_hash {:#018x} (host {:#018x})", h, config::EXPECTED_MAP_HASH),
        None => hprintln!("map_hash none (streamed, band {} rows: no whole map exists)", config::BAND_ROWS),
    }
    hprintln!("instr_parse {}", t0 + setup);
    hprintln!("instr_load_frame {}", load_frame);
    hprintln!("instr_inference {}", inference);
    hprintln!("instr_decode {}", decode);
    for (i, l) in model.layers().enumerate().filter(|_| views == 1) {
        let n = per_layer.get(i).copied().unwrap_or(0);
        hprintln!(
            "  layer {} {}x{}x{} -> {}x{}x{}: {} instructions, {:.2} per MAC",
            i,
            l.in_h,
            l.in_w,
            l.spec.in_c,
            l.out_h,
            l.out_w,
            l.spec.out_c,
            n,
            n as f32 / l.macs() as f32
        );
    }
    let stack = stack_high_water();
    let data = addr_of!(__edata) as usize - addr_of!(__sdata) as usize;
    let bss = addr_of!(__ebss) as usize - addr_of!(__sbss) as usize;
    hprintln!("data_bytes {}", data);
    hprintln!(
        "bss_bytes {} (arena {}, segments {}, TTA accumulator {}, frame {})",
        bss,
        config::ARENA_BYTES,
        core::mem::size_of_val(segments),
        core::mem::size_of_val(tta),
        config::FRAME_SRAM
    );
    hprintln!("stack_high_water_bytes {}", stack);
    hprintln!("bit_exact={}", if maps_match && segs_match { "yes" } else { "no" });
    hprintln!("instr_per_mac={:.3}", inference as f32 / (views * macs) as f32);
    hprintln!("peak_sram_bytes={}", data + bss + stack);
    maps_match && segs_match
}

/// What one run measured.
struct Timing {
    setup: u64,
    load_frame: u64,
    inference: u64,
    decode: u64,
    n: usize,
    /// Hash of the decoded maps (plain runs only).
    hash: Option<u64>,
}

/// The plain plan: whole tensors ping-pong in the arena.
fn plain(
    model: &Model<'_>,
    arena: &mut [u8],
    frame: &[u8],
    tta: &mut [i16],
    segments: &mut [Segment],
    per_layer: &mut [u64; 16],
) -> Option<Timing> {
    let t0 = instructions();
    let mut engine = match Engine::new(model, arena) {
        Ok(e) => e,
        Err(e) => {
            hprintln!("engine: {}", e);
            return None;
        }
    };
    let t1 = instructions();
    let single = !config::TTA;
    // With TTA, `infer` loads each flipped view itself (counted in inference).
    if single && let Err(e) = engine.load_frame(frame) {
        hprintln!("frame: {}", e);
        return None;
    }
    let t2 = instructions();
    let mut last = t2;
    let maps = if single {
        // One view: time each layer.
        let run = engine.run_observed(|i| {
            let now = instructions();
            if let Some(slot) = per_layer.get_mut(i) {
                *slot = now - last;
            }
            last = now;
        });
        match run {
            Ok(m) => Maps::Single(m),
            Err(e) => {
                hprintln!("run: {}", e);
                return None;
            }
        }
    } else {
        match infer(&mut engine, frame, tta) {
            Ok(m) => m,
            Err(e) => {
                hprintln!("frame: {}", e);
                return None;
            }
        }
    };
    let t3 = instructions();
    let opts = DecodeOptions { top_k: config::TOP_K, ..DecodeOptions::for_model(model) };
    let mut n = decode_maps(&maps, &opts, &mut [], segments);
    let single = match &maps {
        Maps::Single(m) => Some(fnv1a(m.data)),
        Maps::Tta(_) => None,
    };
    // The TTA sums, once the accumulator borrowing them is gone.
    let hash = single.unwrap_or_else(|| fnv1a_i16(tta));
    if config::VERIFY {
        n = engine.verify(segments, n);
    }
    let t4 = instructions();
    Some(Timing {
        setup: t1 - t0,
        load_frame: t2 - t1,
        inference: t3 - t2,
        decode: t4 - t3,
        n,
        hash: Some(hash),
    })
}

/// The streamed plan: bands of rows through rolling buffers, decoded as they come.
fn streamed(
    model: &Model<'_>,
    arena: &mut [u8],
    frame: &[u8],
    segments: &mut [Segment],
    per_layer: &mut [u64; 16],
) -> Option<Timing> {
    let t0 = instructions();
    let config = StreamConfig {
        band_rows: config::BAND_ROWS,
        tta: config::TTA,
        top_k: config::TOP_K,
        verify: config::VERIFY,
    };
    let mut engine = match StreamEngine::new(model, arena, config) {
        Ok(e) => e,
        Err(e) => {
            hprintln!("engine: {}", e);
            return None;
        }
    };
    let t1 = instructions();
    let mut decode = 0;
    let mut last = t1;
    let opts = DecodeOptions { verify: config::VERIFY, top_k: config::TOP_K, ..DecodeOptions::for_model(model) };
    let n = engine.detect_observed(frame, &opts, &mut [], segments, |stage| {
        let now = instructions();
        match stage {
            Stage::Layer(i) => {
                if let Some(slot) = per_layer.get_mut(i) {
                    *slot += now - last;
                }
            }
            Stage::Decode => decode += now - last,
        }
        last = now;
    });
    let t2 = instructions();
    let n = match n {
        Ok(n) => n,
        Err(e) => {
            hprintln!("frame: {}", e);
            return None;
        }
    };
    // Decoding after the last view (TTA) is counted once the run returns.
    decode += t2 - last;
    Some(Timing { setup: t1 - t0, load_frame: 0, inference: t2 - t1 - decode, decode, n, hash: None })
}

/// On the target: every random network of `CONFORMANCE`, run with the reference
/// kernels and with the optimised (DSP) kernels in the main arena, must give the same
/// head maps byte for byte.
fn conformance() -> bool {
    let (mut at, mut networks, mut layers, mut ok) = (0usize, 0usize, 0usize, true);
    let blob = &CONFORMANCE.0;
    while let Some(len) = blob.get(at..at + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    {
        let Some(bytes) = blob.get(at + 4..at + 4 + len) else { break };
        at = (at + 4 + len).next_multiple_of(4);
        let Ok(model) = Model::parse(bytes) else {
            hprintln!("conformance model {} rejected", networks);
            return false;
        };
        let (h, w) = model.input_size();
        let mut hashes = [0u64; 2];
        for (hash, set) in hashes.iter_mut().zip([KernelSet::Reference, KernelSet::Optimized]) {
            // SAFETY: the main run is over; this is the only reference to ARENA now.
            let arena = unsafe { &mut (*addr_of_mut!(ARENA)).0 };
            let Ok(engine) = Engine::new(&model, arena) else {
                hprintln!("conformance model {}: arena too small", networks);
                return false;
            };
            let mut engine = engine.with_kernels(set);
            let mut pixels = [0u8; 32 * 32];
            for (i, p) in pixels.iter_mut().enumerate().take(h * w) {
                *p = (i * 97 % 251) as u8;
            }
            if engine.load_frame(&pixels[..h * w]).is_err() {
                return false;
            }
            match engine.run() {
                Ok(maps) => *hash = fnv1a(maps.data),
                Err(_) => return false,
            }
        }
        ok &= hashes[0] == hashes[1];
        networks += 1;
        layers += model.layer_count();
    }
    hprintln!(
        "kernel_conformance={} ({} random networks, {} layers: reference == DSP-optimised)",
        if ok && networks > 0 { "yes" } else { "no" },
        networks,
        layers
    );
    ok && networks > 0
}
