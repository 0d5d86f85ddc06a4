//! The xrfusion hub: one process owns the UDP inputs, the engine and the calibration store,
//! and serves every consumer at once over the local IPC (DESIGN.md, "Processes and data flow").
//!
//! Threads, each behind `catch_unwind` (a panic is counted and, where it can be, recovered; it
//! never takes the process down):
//!
//! - one **receiver** per source ([`source`]): `recv` on its UDP socket, stamp the arrival on
//!   the host clock, decode with `xrfusion-protocols`, hand the readings to the engine through a
//!   bounded queue (full queue: dropped and counted);
//! - the **engine** thread ([`engine_loop`]): registers streams as names appear, pushes
//!   samples, steps the engine as soon as input arrived (at most `step_hz_max`, at least
//!   `idle_step_hz`), publishes every step to the shared snapshot, keeps status and the store;
//! - the **control** thread ([`consumers`]): accepts consumers on the Unix socket, one small
//!   thread per consumer (handshake, native poses in, status out), so a consumer that hangs or
//!   crashes costs only its own thread.
//!
//! Why a crate of its own (not inside `tools/`): the demo, the reliability tests and later the
//! end-to-end harnesses start hubs in-process; `tools` only parses arguments and prints.

#![forbid(unsafe_code)]

pub mod config;
mod consumers;
mod engine_loop;
mod source;
pub mod status;
pub mod store;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

pub use config::{HubConfig, Prereg, SourceConfig, SourceKind};

/// Makes the engine's stages (called at start and again after an engine panic).
pub type StagesFactory = Arc<dyn Fn() -> Stages + Send + Sync>;
use xrfusion_engine::calibrate::{Calibrator, CalibratorConfig};
use xrfusion_engine::pipeline::{Snapshot, Stages};

/// What flows from the receivers and consumers into the engine thread.
pub(crate) enum Input {
    Readings {
        source: usize,
        arrival_ns: i64,
        readings: Vec<xrfusion_protocols::Reading>,
    },
    Native {
        runtime: Arc<str>,
        poses: Vec<xrfusion_ipc::DevicePose>,
    },
    /// A consumer's native hand, validated (see [`xrfusion_ipc::skeleton::native_hand_sample`]).
    Hand(Box<xrfusion_engine::stream::HandSample>),
    /// A consumer's native body, validated (see [`xrfusion_ipc::skeleton::native_body_sample`]).
    Body(Box<xrfusion_engine::stream::BodySample>),
}

/// State shared by the hub's threads.
pub(crate) struct Shared {
    pub stop: AtomicBool,
    pub start_ns: i64,
    pub cfg: HubConfig,
    pub runtime_dir: PathBuf,
    pub sources: Vec<source::SourceRuntime>,
    pub status: Mutex<status::StatusCore>,
    pub consumers: Mutex<Vec<consumers::ConsumerInfo>>,
    pub next_consumer: AtomicU64,
    pub thread_panics: AtomicU64,
    pub stages_factory: StagesFactory,
}

/// A running hub. Dropping it (or [`Hub::shutdown`]) stops every thread and removes the socket.
pub struct Hub {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
    tx: Option<SyncSender<Input>>,
}

impl std::fmt::Debug for Hub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hub").field("runtime_dir", &self.shared.runtime_dir).finish()
    }
}

/// A source's UDP socket with the receive buffer it asks for; returns the socket and the buffer
/// size the kernel granted (Linux reports twice the usable size, capped by `net.core.rmem_max`).
fn bind_udp(s: &SourceConfig) -> std::io::Result<(std::net::UdpSocket, usize)> {
    use socket2::{Domain, Protocol, Socket, Type};
    let addr = SocketAddr::new(s.bind, s.port);
    let sock = Socket::new(Domain::for_address(addr), Type::DGRAM, Some(Protocol::UDP))?;
    // Best effort: a refused size leaves the default, which only costs kernel drops (counted).
    let _ = sock.set_recv_buffer_size(s.recv_buffer_bytes);
    sock.bind(&addr.into())?;
    let granted = sock.recv_buffer_size().unwrap_or(0);
    Ok((sock.into(), granted))
}

/// Runs `f`, counting a panic instead of unwinding past a thread boundary.
pub(crate) fn guarded(shared: &Shared, what: &str, f: impl FnOnce()) {
    if std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).is_err() {
        shared.thread_panics.fetch_add(1, Ordering::Relaxed);
        eprintln!("xrfusion hub: internal error in the {what} thread (counted in status)");
    }
}

impl Hub {
    /// Starts a hub with the engine's standard stages; the calibration stage starts from the
    /// store's entries when a store is configured.
    pub fn start(cfg: HubConfig) -> Result<Hub, String> {
        let stored =
            cfg.store.clone().map(store::Store::open).map(|s| s.loaded).unwrap_or_default();
        Self::start_with(
            cfg,
            Arc::new(move || {
                let mut s = Stages::standard();
                s.calibration =
                    Box::new(Calibrator::with_store(CalibratorConfig::default(), stored.clone()));
                s
            }),
        )
    }

    /// Starts a hub whose engine uses `stages` (rebuilt with it after an engine panic).
    pub fn start_with(cfg: HubConfig, stages: StagesFactory) -> Result<Hub, String> {
        let runtime_dir = match &cfg.runtime_dir {
            Some(d) => {
                xrfusion_ipc::transport::ensure_private_dir(d)
                    .map_err(|e| format!("runtime directory {}: {e}", d.display()))?;
                d.clone()
            }
            None => xrfusion_ipc::transport::runtime_dir()
                .map_err(|e| format!("runtime directory: {e}"))?,
        };
        let listener = xrfusion_ipc::transport::Listener::bind(&runtime_dir)
            .map_err(|e| format!("control socket in {}: {e}", runtime_dir.display()))?;
        let writer = xrfusion_ipc::SnapshotWriter::create(&xrfusion_ipc::transport::snapshot_path(
            &runtime_dir,
        ))
        .map_err(|e| format!("snapshot file in {}: {e}", runtime_dir.display()))?;
        let mut sockets = Vec::new();
        let mut sources = Vec::new();
        for s in &cfg.sources {
            let (sock, granted) = bind_udp(s).map_err(|e| {
                format!(
                    "source {:?} ({}) cannot listen on {}:{}: {e}",
                    s.name,
                    s.protocol.name(),
                    s.bind,
                    s.port
                )
            })?;
            let addr = sock.local_addr().map_err(|e| e.to_string())?;
            sources.push(source::SourceRuntime::new(s.clone(), addr, granted));
            sockets.push(sock);
        }
        let store = cfg.store.clone().map(store::Store::open);
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            start_ns: xrfusion_ipc::host_now_ns(),
            runtime_dir,
            sources,
            status: Mutex::new(status::StatusCore::default()),
            consumers: Mutex::new(Vec::new()),
            next_consumer: AtomicU64::new(1),
            thread_panics: AtomicU64::new(0),
            stages_factory: stages,
            cfg,
        });
        let (tx, rx) = sync_channel::<Input>(shared.cfg.queue);
        let mut threads = Vec::new();
        let spawn = |name: String, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name)
                .stack_size(4 << 20)
                .spawn(f)
                .map_err(|e| e.to_string())
        };
        {
            let sh = shared.clone();
            threads.push(spawn(
                "xrfusion-engine".into(),
                Box::new(move || engine_loop::run(sh, rx, writer, store)),
            )?);
        }
        for (i, sock) in sockets.into_iter().enumerate() {
            let sh = shared.clone();
            let tx = tx.clone();
            threads.push(spawn(
                format!("xrfusion-src-{i}"),
                Box::new(move || source::run(sh, i, sock, tx)),
            )?);
        }
        {
            let sh = shared.clone();
            let tx = tx.clone();
            threads.push(spawn(
                "xrfusion-control".into(),
                Box::new(move || consumers::serve(sh, listener, tx)),
            )?);
        }
        Ok(Hub { shared, threads, tx: Some(tx) })
    }

    /// The address each source listens on, by source name (port 0 in the config is resolved).
    pub fn source_addrs(&self) -> Vec<(String, SocketAddr)> {
        self.shared.sources.iter().map(|s| (s.cfg.name.clone(), s.addr)).collect()
    }

    pub fn runtime_dir(&self) -> &std::path::Path {
        &self.shared.runtime_dir
    }

    /// The engine's newest snapshot (host-clock times).
    pub fn snapshot(&self) -> Arc<Snapshot> {
        self.shared
            .status
            .lock()
            .map(|s| s.snapshot.clone())
            .unwrap_or_else(|p| p.into_inner().snapshot.clone())
    }

    /// The status document of `xrfusion status --json`.
    pub fn status(&self) -> serde_json::Value {
        status::build(&self.shared)
    }

    /// Whether the hub's threads are all still running.
    pub fn is_running(&self) -> bool {
        !self.shared.stop.load(Ordering::Acquire) && self.threads.iter().all(|t| !t.is_finished())
    }

    /// Stops every thread and waits for them (at most ~0.3 s).
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        self.tx.take();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for Hub {
    fn drop(&mut self) {
        self.stop();
    }
}
