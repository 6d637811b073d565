//! `milsd`: line-segment detection with a learned int8 model that also runs on a
//! Cortex-M7. Errors are one line naming the file and the problem, exit code 1.

mod cmd;
mod plot;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// MiLSD: a learned line-segment detector for microcontrollers and laptops.
#[derive(Parser)]
#[command(
    name = "milsd",
    version,
    about,
    long_about = None,
    after_help = "Training (train, train-verifier, score-run, study, export --run) is in the build with \
                  `--features train`."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Subcommands; each one's help comes from its `Args` documentation (with examples).
#[derive(Subcommand)]
enum Command {
    Detect(cmd::detect::Args),
    Eval(cmd::eval::Args),
    #[cfg(feature = "train")]
    Train(cmd::train::Args),
    #[cfg(feature = "train")]
    TrainVerifier(cmd::train_verifier::Args),
    #[cfg(feature = "train")]
    ScoreRun(cmd::score::Args),
    #[cfg(feature = "train")]
    Study(cmd::study::Args),
    /// A subcommand this build does not have (the training commands without `--features train`).
    #[cfg(not(feature = "train"))]
    #[command(external_subcommand)]
    Other(Vec<String>),
    PseudoLabel(cmd::pseudo_label::Args),
    Synth(cmd::synth::Args),
    Export(cmd::export::Args),
    Frame(cmd::frame::Args),
    Memory(cmd::memory::Args),
    Bench(cmd::bench::Args),
}

/// A subcommand this build lacks: the training commands say how to get them.
#[cfg(not(feature = "train"))]
fn unknown_command(args: &[String]) -> anyhow::Result<()> {
    let name = args.first().map_or("", String::as_str);
    if cmd::TRAIN_COMMANDS.contains(&name) {
        anyhow::bail!("`milsd {name}` needs the training stack: {}", cmd::TRAIN_BUILD);
    }
    anyhow::bail!("unknown subcommand {name:?} (see milsd --help)")
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Training frees and re-allocates ~100 MB per step: keep it in the process.
    #[cfg(feature = "train")]
    if matches!(cli.command, Command::Train(_) | Command::TrainVerifier(_) | Command::Study(_)) {
        milsd_train::keep_freed_memory();
    }
    let result = match cli.command {
        Command::Detect(a) => cmd::detect::run(a),
        Command::Eval(a) => cmd::eval::run(a),
        #[cfg(feature = "train")]
        Command::Train(a) => cmd::train::run(a),
        #[cfg(feature = "train")]
        Command::TrainVerifier(a) => cmd::train_verifier::run(a),
        #[cfg(feature = "train")]
        Command::ScoreRun(a) => cmd::score::run(a),
        #[cfg(feature = "train")]
        Command::Study(a) => cmd::study::run(a),
        #[cfg(not(feature = "train"))]
        Command::Other(args) => unknown_command(&args),
        Command::PseudoLabel(a) => cmd::pseudo_label::run(a),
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
