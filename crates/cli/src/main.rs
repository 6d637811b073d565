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

/// Subcommands; each one's help comes from its `Args` documentation (with examples).
#[derive(Subcommand)]
enum Command {
    Detect(cmd::detect::Args),
    Eval(cmd::eval::Args),
    Train(cmd::train::Args),
    TrainVerifier(cmd::train_verifier::Args),
    ScoreRun(cmd::score::Args),
    Synth(cmd::synth::Args),
    Export(cmd::export::Args),
    Frame(cmd::frame::Args),
    Memory(cmd::memory::Args),
    Bench(cmd::bench::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Detect(a) => cmd::detect::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Train(a) => cmd::train::run(a),
        Command::TrainVerifier(a) => cmd::train_verifier::run(a),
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
