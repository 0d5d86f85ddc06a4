//! `xrfusion serve [--config FILE]`: the hub (docs/hub.md). Runs until killed.

use std::path::PathBuf;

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
    while hub.is_running() {
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    Err("the hub stopped unexpectedly (see the messages above)".into())
}
