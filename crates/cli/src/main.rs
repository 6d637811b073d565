//! `milsd`: line-segment detection with a learned int8 model that also runs on a
//! Cortex-M7. Errors are one line naming the file and the problem, exit code 1.

mod cmd;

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
    /// Train a model (float, then QAT) and export it to .milsd.
    Train(cmd::train::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(a) => cmd::train::run(a),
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
