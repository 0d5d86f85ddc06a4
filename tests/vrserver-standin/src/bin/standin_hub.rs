//! `xrfusion-standin-hub`: a hub for a scenario's external systems, as its own process, so a
//! test can `kill -9` it (see [`xrfusion_vrserver_standin::scenario_hub_config`]).
//!
//! ```text
//! xrfusion-standin-hub --scenario FILE --dir DIR [--seed N] [--ports P1,P2,...] --ports-out FILE
//! ```
//! Writes the sources' UDP ports (comma-separated) to `--ports-out` once listening, then runs
//! until killed or until its standard input closes (so it never outlives a dead parent).

use std::io::Read;
use std::path::PathBuf;

use clap::Parser;

#[derive(Debug, Parser)]
struct Args {
    #[arg(long)]
    scenario: PathBuf,
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long)]
    dir: PathBuf,
    /// Listen on these ports (a restarted hub keeps its predecessor's).
    #[arg(long, value_delimiter = ',')]
    ports: Vec<u16>,
    #[arg(long)]
    ports_out: PathBuf,
}

fn main() {
    let args = Args::parse();
    let fail = |e: String| -> ! {
        eprintln!("xrfusion-standin-hub: {e}");
        std::process::exit(1)
    };
    let scenario = xrfusion_engine::scenario::Scenario::load(&args.scenario)
        .unwrap_or_else(|e| fail(e.to_string()));
    let sim = xrfusion_engine::sim::Simulation::new(&scenario, args.seed.unwrap_or(scenario.seed))
        .unwrap_or_else(|e| fail(e.to_string()));
    let ports = (!args.ports.is_empty()).then_some(args.ports.as_slice());
    let cfg = xrfusion_vrserver_standin::scenario_hub_config(&sim, &args.dir, ports);
    let hub = xrfusion_hub::Hub::start(cfg).unwrap_or_else(|e| fail(e));
    let list: Vec<String> = hub.source_addrs().iter().map(|(_, a)| a.port().to_string()).collect();
    let tmp = args.ports_out.with_extension("tmp");
    std::fs::write(&tmp, list.join(","))
        .and_then(|_| std::fs::rename(&tmp, &args.ports_out))
        .unwrap_or_else(|e| fail(format!("{}: {e}", args.ports_out.display())));
    // Until killed, or until the parent goes away (stdin closes).
    let mut buf = [0u8; 64];
    while matches!(std::io::stdin().read(&mut buf), Ok(n) if n > 0) {}
    hub.shutdown();
}
