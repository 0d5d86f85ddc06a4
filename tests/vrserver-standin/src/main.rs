//! `xrfusion-vrserver-standin`: runs the SteamVR driver in a fake vrserver (see the library
//! docs) and writes the JSON report.
//!
//! ```text
//! xrfusion-vrserver-standin --driver DIR|LIB --scenario FILE [--seed N] [--epoch-ns T]
//!     [--duration S] [--setting SECTION.KEY=VALUE]... [--report OUT.json] [--log]
//! ```
//! `XRFUSION_SCENARIO`, `XRFUSION_SEED` and `XRFUSION_EPOCH_NS` stand in for the flags, so a
//! scenario player can hand its clock to the stand-in through the environment.

use std::path::PathBuf;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "xrfusion-vrserver-standin", about = "Runs the SteamVR driver in a fake vrserver")]
struct Args {
    /// The driver folder (with driver.vrdrivermanifest) or the driver library.
    #[arg(long)]
    driver: PathBuf,
    /// The scenario whose runtime devices are served as raw poses.
    #[arg(long, env = "XRFUSION_SCENARIO")]
    scenario: PathBuf,
    #[arg(long, env = "XRFUSION_SEED")]
    seed: Option<u64>,
    /// Host time (CLOCK_MONOTONIC ns) of scenario time 0; default now + 1 s.
    #[arg(long, env = "XRFUSION_EPOCH_NS")]
    epoch_ns: Option<i64>,
    /// Scenario seconds to run (default: the scenario's duration).
    #[arg(long)]
    duration: Option<f64>,
    /// A setting on top of default.vrsettings, `section.key=value`.
    #[arg(long = "setting")]
    settings: Vec<String>,
    /// Where to write the JSON report (default: stdout).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Echo the driver's log to stderr.
    #[arg(long)]
    log: bool,
}

fn main() {
    let args = Args::parse();
    let mut settings = Vec::new();
    for s in &args.settings {
        let parsed = s.split_once('=').and_then(|(k, v)| k.split_once('.').map(|(a, b)| (a, b, v)));
        match parsed {
            Some((sec, key, v)) => settings.push((sec.to_string(), key.to_string(), v.to_string())),
            None => {
                eprintln!("--setting wants section.key=value, got {s:?}");
                std::process::exit(2);
            }
        }
    }
    let opts = xrfusion_vrserver_standin::Options {
        driver: args.driver,
        scenario: args.scenario,
        seed: args.seed,
        epoch_ns: args.epoch_ns,
        duration_s: args.duration,
        settings,
        echo_log: args.log,
    };
    let report = match xrfusion_vrserver_standin::run(&opts) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("xrfusion-vrserver-standin: {e}");
            std::process::exit(1);
        }
    };
    let json = serde_json::to_string(&report).expect("the report serialises");
    match &args.report {
        Some(p) => {
            if let Err(e) = std::fs::write(p, json) {
                eprintln!("cannot write {}: {e}", p.display());
                std::process::exit(1);
            }
        }
        None => println!("{json}"),
    }
    eprintln!(
        "xrfusion-vrserver-standin: {} frames, {} devices added, {} pose updates, RunFrame p99 {:.0} µs",
        report.frames,
        report.devices.len(),
        report.poses.len(),
        report.run_frame_us_p99
    );
}
