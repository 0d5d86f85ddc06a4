//! `xrfusion serve [--config FILE]`: the hub (docs/hub.md). Runs until SIGINT or SIGTERM, then
//! shuts down cleanly: threads joined, the snapshot marked dead at once so consumers go
//! pass-through without waiting for the staleness timeout, the socket removed. (A killed hub is
//! also safe: the store is written atomically and consumers notice the stale heartbeat.)

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use xrfusion_hub::{Hub, HubConfig};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The hub's TOML configuration (docs/hub.md); without it, the defaults.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<(), String> {
    let cfg = match &args.config {
        Some(p) => HubConfig::load(p).map_err(|e| e.to_string())?,
        None => HubConfig::default(),
    };
    let hub = Hub::start(cfg)?;
    eprintln!("xrfusion hub: serving consumers in {}", hub.runtime_dir().display());
    for (name, addr) in hub.source_addrs() {
        eprintln!("xrfusion hub: source {name:?} listening on udp {addr}");
    }
    eprintln!("xrfusion hub: `xrfusion status` shows what it sees; Ctrl-C stops it");
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone())
            .map_err(|e| format!("cannot handle signal {sig}: {e}"))?;
    }
    while hub.is_running() && !stop.load(Ordering::Acquire) {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    if stop.load(Ordering::Acquire) {
        hub.shutdown();
        eprintln!("xrfusion hub: stopped");
        return Ok(());
    }
    Err("the hub stopped unexpectedly (see the messages above)".into())
}
