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
    /// Run the hub: inputs, engine, calibration store, IPC for the layer and the driver.
    Serve(commands::serve::Args),
    /// Show what the running hub sees: sources, systems, consumers, skeleton.
    Status(commands::status::Args),
    /// Send a recording as real packets in real time.
    Replay(commands::replay::Args),
    /// Calibrate, fuse and score the real Leap Motion + Perception Neuron recordings.
    EvaluateSpookyHands(commands::spooky::Args),
    /// Register the OpenXR layer (or with --steamvr the SteamVR driver) for this user.
    Install(commands::install::Args),
    /// Remove what `install` registered.
    Uninstall(commands::install::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => commands::demo::run(args),
        Command::Simulate(args) => commands::simulate::run(args),
        Command::CalibrationBench(args) => commands::calibration_bench::run(args),
        Command::Serve(args) => commands::serve::run(args),
        Command::Status(args) => commands::status::run(args),
        Command::Replay(args) => commands::replay::run(args),
        Command::EvaluateSpookyHands(args) => commands::spooky::run(args),
        Command::Install(args) => commands::install::install(args),
        Command::Uninstall(args) => commands::install::uninstall(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("xrfusion: {e}");
            ExitCode::FAILURE
        }
    }
}
