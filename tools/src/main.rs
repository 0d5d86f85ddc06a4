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
    /// Compare our calibration solver with the thesis's and SpaceCalibrator's on recordings.
    CalibrationBench(commands::calibration_bench::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => commands::demo::run(args),
        Command::Simulate(args) => commands::simulate::run(args),
        Command::CalibrationBench(args) => commands::calibration_bench::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("xrfusion: {e}");
            ExitCode::FAILURE
        }
    }
}
