//! `xrfusion`: the command-line tool. Each subcommand lives in `commands/`.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod commands;
mod record;

#[derive(Debug, Parser)]
#[command(
    name = "xrfusion",
    version,
    about = "Ambient sensor fusion for mixed VR tracking systems"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the built-in demo scenario end to end, with no hardware.
    Demo(commands::demo::Args),
    /// Run a scenario through the engine offline and print its report.
    Simulate(commands::simulate::Args),
    /// Calibrate, fuse and score the real Leap Motion + Perception Neuron recordings.
    EvaluateSpookyHands(commands::spooky::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => commands::demo::run(args),
        Command::Simulate(args) => commands::simulate::run(args),
        Command::EvaluateSpookyHands(args) => commands::spooky::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("xrfusion: {e}");
            ExitCode::FAILURE
        }
    }
}
