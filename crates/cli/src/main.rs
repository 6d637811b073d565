//! `milsd`: line-segment detection with a learned int8 model that also runs on a
//! Cortex-M7. Errors are one line naming the file and the problem, exit code 1.

mod cmd;
mod plot;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// MiLSD: a learned line-segment detector for microcontrollers and laptops.
#[derive(Parser)]
#[command(name = "milsd", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Detect line segments in images (JSON, L-CNN predictions, SVG or PNG).
    Detect(cmd::detect::Args),
    /// Score predictions with structural AP (sAP5/10/15).
    Eval(cmd::eval::Args),
    /// Train a model (float, then QAT) and export it to .milsd.
    Train(cmd::train::Args),
    /// sAP of a training run's float (and fake-quant) model on labelled images.
    ScoreRun(cmd::score::Args),
    /// Render synthetic scenes with exact labels as an L-CNN dataset.
    Synth(cmd::synth::Args),
    /// Export a training run to .milsd, or a model to a C header.
    Export(cmd::export::Args),
    /// Write the 256x256 frame the engine sees for an image (for firmware tests).
    Frame(cmd::frame::Args),
    /// Per-layer memory plan and peak SRAM of a model (F746 / H7 budgets).
    Memory(cmd::memory::Args),
    /// Host timings per stage, beside the Rust LSD.
    Bench(cmd::bench::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Detect(a) => cmd::detect::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::ScoreRun(a) => cmd::score::run(a),
        Command::Synth(a) => cmd::synth::run(a),
        Command::Export(a) => cmd::export::run(a),
        Command::Frame(a) => cmd::frame::run(a),
        Command::Memory(a) => cmd::memory::run(a),
        Command::Bench(a) => cmd::bench::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // One line: the context chain joined, no backtrace.
            eprintln!("error: {}", format!("{e:#}").replace('\n', " "));
            ExitCode::FAILURE
        }
    }
}
