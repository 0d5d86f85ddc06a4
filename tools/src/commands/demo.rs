//! `xrfusion demo`: the main job for a new user, on the built-in scenario, with no hardware.
//!
//! Today it runs the built-in scenario through the engine offline and shows the report; the hub
//! issue turns it into the live chain (hub, UDP players, IPC consumers) and the OpenXR issue adds
//! the mock runtime, the layer and a real OpenXR app.

use std::path::PathBuf;

use xrfusion_engine::scenario::Scenario;

/// The built-in scenario, compiled into the binary so the demo needs no files.
pub const DEMO_SCENARIO: &str = include_str!("../../scenarios/demo.toml");

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run this scenario instead of the built-in one.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Seed for every random draw; defaults to the scenario's `seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> Result<(), String> {
    let scenario = match &args.scenario {
        Some(p) => Scenario::load(p).map_err(|e| e.to_string())?,
        None => Scenario::parse(DEMO_SCENARIO, std::path::Path::new("<built-in demo.toml>"))
            .map_err(|e| format!("the built-in scenario is broken: {e}"))?,
    };
    eprintln!(
        "xrfusion demo: scenario \"{}\" ({:.0} s simulated, {} external system(s))",
        scenario.name,
        scenario.duration_s,
        scenario.systems.len()
    );
    super::simulate::run_scenario(&scenario, args.seed, args.json, None)
}
