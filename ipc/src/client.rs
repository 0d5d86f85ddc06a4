//! The consumer side, for the layer, the driver and tools: [`Consumer`] connects in the
//! background, registers, pushes native poses without ever blocking the caller, reconnects to a
//! restarted hub on its own, and reads the newest snapshot lock-free. Native hands
//! ([`Consumer::push_hand`]) and bodies ([`Consumer::push_body`]) share the pose queue.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::control::{ConsumerKind, DevicePose, Message, NativeBody, NativeHand};
use crate::layout::SnapshotData;
use crate::shm::{ReadStatus, SnapshotReader};
use crate::transport::{self, Conn};

/// How a consumer is configured.
#[derive(Clone, Debug)]
pub struct ConsumerConfig {
    pub kind: ConsumerKind,
    pub runtime: String,
    pub name: String,
    /// The hub's directory; `None` = [`transport::runtime_dir`].
    pub dir: Option<PathBuf>,
    /// The protocol version announced (tests announce a wrong one).
    pub protocol: u32,
    /// Pose batches and hands buffered while the background thread sends; more are dropped and
    /// counted.
    pub queue: usize,
}

impl ConsumerConfig {
    pub fn new(kind: ConsumerKind, runtime: &str, name: &str) -> Self {
        ConsumerConfig {
            kind,
            runtime: runtime.into(),
            name: name.into(),
            dir: None,
            protocol: crate::PROTOCOL_VERSION,
            queue: 256,
        }
    }
}

/// Where the consumer stands with the hub.
#[derive(Clone, PartialEq, Eq, Debug, Default)]
pub enum ConsumerState {
    /// No hub yet (or it went away): retrying in the background; pushes are dropped.
    #[default]
    Connecting,
    Connected {
        consumer_id: u64,
    },
    /// The hub refused us (e.g. a protocol mismatch) or we failed internally: pass-through
    /// for good, with the reason (log it once).
    PassThrough {
        reason: String,
    },
}

/// Counters of one consumer.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default)]
pub struct ConsumerStats {
    pub batches_sent: u64,
    pub dropped_queue_full: u64,
    pub dropped_disconnected: u64,
    /// Poses with NaN or infinite values, removed before sending (JSON cannot carry them).
    pub dropped_non_finite: u64,
    /// Native hands refused before sending ([`crate::skeleton::validate_native_hand`]).
    pub dropped_invalid_hands: u64,
    /// Native bodies refused before sending ([`crate::skeleton::validate_native_body`]).
    pub dropped_invalid_bodies: u64,
    pub connects: u64,
}

#[derive(Debug, Default)]
struct Shared {
    stop: AtomicBool,
    /// 0 connecting, 1 connected, 2 pass-through.
    state: AtomicU8,
    detail: Mutex<ConsumerState>,
    sent: AtomicU64,
    full: AtomicU64,
    disconnected: AtomicU64,
    non_finite: AtomicU64,
    invalid_hands: AtomicU64,
    invalid_bodies: AtomicU64,
    connects: AtomicU64,
}

/// A consumer of the hub. Dropping it says goodbye and stops the background thread.
#[derive(Debug)]
pub struct Consumer {
    shared: Arc<Shared>,
    tx: SyncSender<Message>,
    thread: Option<JoinHandle<()>>,
    reader: SnapshotReader,
}

impl Consumer {
    /// Starts the background connection; never fails and never blocks. Without a usable
    /// directory the consumer is pass-through.
    pub fn start(cfg: ConsumerConfig) -> Consumer {
        let shared = Arc::new(Shared::default());
        let (tx, rx) = sync_channel(cfg.queue.max(1));
        let dir = match cfg.dir.clone().map(Ok).unwrap_or_else(transport::runtime_dir) {
            Ok(d) => Some(d),
            Err(e) => {
                set_state(
                    &shared,
                    ConsumerState::PassThrough { reason: format!("no runtime directory: {e}") },
                );
                None
            }
        };
        let reader = SnapshotReader::new(&transport::snapshot_path(
            dir.as_deref().unwrap_or(std::path::Path::new("/nonexistent")),
        ));
        let thread = dir.and_then(|dir| {
            let sh = shared.clone();
            std::thread::Builder::new()
                .name("xrfusion-consumer".into())
                .spawn(move || {
                    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        run(&cfg, &dir, &sh, &rx)
                    }));
                    if r.is_err() {
                        set_state(
                            &sh,
                            ConsumerState::PassThrough {
                                reason: "internal error in the IPC client".into(),
                            },
                        );
                    }
                })
                .ok()
        });
        Consumer { shared, tx, thread, reader }
    }

    /// Queues a batch of native poses for the hub; `false` (and counted) when it cannot be
    /// sent: not connected, or the queue is full. Never blocks.
    pub fn push(&self, mut poses: Vec<DevicePose>) -> bool {
        let n = poses.len();
        poses.retain(|p| p.position.iter().chain(&p.orientation).all(|v| v.is_finite()));
        if poses.len() < n {
            self.shared.non_finite.fetch_add((n - poses.len()) as u64, Ordering::Relaxed);
        }
        self.send(Message::Poses { poses })
    }

    /// Queues one native hand for the hub, like [`Consumer::push`]; a malformed hand (wrong
    /// joint count, NaN, a zero quaternion) is dropped and counted instead.
    pub fn push_hand(&self, hand: NativeHand) -> bool {
        if crate::skeleton::validate_native_hand(&hand).is_err() {
            self.shared.invalid_hands.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        self.send(Message::HandJoints { hand })
    }

    /// Queues one native body for the hub, like [`Consumer::push_hand`]; a malformed body
    /// (wrong joint count for its set, NaN, a bad quaternion) is dropped and counted instead.
    pub fn push_body(&self, body: NativeBody) -> bool {
        if crate::skeleton::validate_native_body(&body).is_err() {
            self.shared.invalid_bodies.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        self.send(Message::BodyJoints { body })
    }

    fn send(&self, m: Message) -> bool {
        if self.shared.state.load(Ordering::Acquire) != 1 {
            self.shared.disconnected.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        match self.tx.try_send(m) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.shared.full.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Copies the newest snapshot (lock-free; see [`SnapshotReader::read`]).
    pub fn read(&mut self, out: &mut SnapshotData) -> ReadStatus {
        if self.shared.state.load(Ordering::Acquire) == 2 {
            return ReadStatus::NoHub;
        }
        self.reader.read(out)
    }

    /// [`Consumer::read`] skipping the copy when `out` already holds the newest snapshot (see
    /// [`SnapshotReader::read_if_changed`]).
    pub fn read_if_changed(
        &mut self,
        out: &mut SnapshotData,
        mark: &mut crate::shm::ReadMark,
    ) -> ReadStatus {
        if self.shared.state.load(Ordering::Acquire) == 2 {
            return ReadStatus::NoHub;
        }
        self.reader.read_if_changed(out, mark)
    }

    pub fn is_connected(&self) -> bool {
        self.shared.state.load(Ordering::Acquire) == 1
    }

    /// The state with its detail (takes a short lock: not for the frame loop).
    pub fn state(&self) -> ConsumerState {
        self.shared.detail.lock().map(|s| s.clone()).unwrap_or(ConsumerState::Connecting)
    }

    pub fn stats(&self) -> ConsumerStats {
        let s = &self.shared;
        ConsumerStats {
            batches_sent: s.sent.load(Ordering::Relaxed),
            dropped_queue_full: s.full.load(Ordering::Relaxed),
            dropped_disconnected: s.disconnected.load(Ordering::Relaxed),
            dropped_non_finite: s.non_finite.load(Ordering::Relaxed),
            dropped_invalid_hands: s.invalid_hands.load(Ordering::Relaxed),
            dropped_invalid_bodies: s.invalid_bodies.load(Ordering::Relaxed),
            connects: s.connects.load(Ordering::Relaxed),
        }
    }
}

impl Drop for Consumer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn set_state(sh: &Shared, s: ConsumerState) {
    let code = match s {
        ConsumerState::Connecting => 0,
        ConsumerState::Connected { .. } => 1,
        ConsumerState::PassThrough { .. } => 2,
    };
    if let Ok(mut d) = sh.detail.lock() {
        *d = s;
    }
    sh.state.store(code, Ordering::Release);
}

fn run(cfg: &ConsumerConfig, dir: &std::path::Path, sh: &Shared, rx: &Receiver<Message>) {
    let mut backoff = Duration::from_millis(50);
    while !sh.stop.load(Ordering::Acquire) {
        match session(cfg, dir, sh, rx) {
            Ok(Some(reason)) => {
                set_state(sh, ConsumerState::PassThrough { reason });
                return;
            }
            Ok(None) => return, // stopped
            Err(_) => {
                set_state(sh, ConsumerState::Connecting);
                // Drop what queued up while the hub was away: old poses are useless.
                while let Ok(b) = rx.try_recv() {
                    drop(b);
                    sh.disconnected.fetch_add(1, Ordering::Relaxed);
                }
                let until = std::time::Instant::now() + backoff;
                while std::time::Instant::now() < until && !sh.stop.load(Ordering::Acquire) {
                    std::thread::sleep(Duration::from_millis(10));
                }
                backoff = (backoff * 2).min(Duration::from_millis(500));
            }
        }
    }
}

/// One connection: `Ok(Some(reason))` refused, `Ok(None)` stopped, `Err` lost (retry).
fn session(
    cfg: &ConsumerConfig,
    dir: &std::path::Path,
    sh: &Shared,
    rx: &Receiver<Message>,
) -> std::io::Result<Option<String>> {
    let mut conn = Conn::connect(dir)?;
    conn.send(&Message::Hello {
        protocol: cfg.protocol,
        kind: cfg.kind,
        runtime: cfg.runtime.clone(),
        name: cfg.name.clone(),
        pid: std::process::id(),
    })?;
    conn.set_read_timeout(Some(Duration::from_millis(100)))?;
    let deadline = std::time::Instant::now() + Duration::from_secs(2);
    let id = loop {
        match conn.recv()? {
            Some(Message::Welcome { consumer_id, .. }) => break consumer_id,
            Some(Message::Refused { reason, .. }) => return Ok(Some(reason)),
            Some(_) => {}
            None if std::time::Instant::now() > deadline => {
                return Err(std::io::ErrorKind::TimedOut.into())
            }
            None => {}
        }
        if sh.stop.load(Ordering::Acquire) {
            return Ok(None);
        }
    };
    sh.connects.fetch_add(1, Ordering::Relaxed);
    set_state(sh, ConsumerState::Connected { consumer_id: id });
    conn.set_read_timeout(Some(Duration::from_millis(1)))?;
    loop {
        if sh.stop.load(Ordering::Acquire) {
            let _ = conn.send(&Message::Bye);
            return Ok(None);
        }
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(m) => {
                conn.send(&m)?;
                sh.sent.fetch_add(1, Ordering::Relaxed);
            }
            Err(RecvTimeoutError::Timeout) => {
                // Notice a dead hub even when we have nothing to send.
                let _ = conn.recv()?;
            }
            Err(RecvTimeoutError::Disconnected) => return Ok(None),
        }
    }
}

/// Asks a running hub for its status (for `xrfusion status`).
pub fn query_status(
    dir: &std::path::Path,
    timeout: Duration,
) -> std::io::Result<serde_json::Value> {
    let mut conn = Conn::connect(dir)?;
    conn.send(&Message::Hello {
        protocol: crate::PROTOCOL_VERSION,
        kind: ConsumerKind::Tool,
        runtime: String::new(),
        name: "xrfusion status".into(),
        pid: std::process::id(),
    })?;
    conn.send(&Message::StatusRequest)?;
    conn.set_read_timeout(Some(Duration::from_millis(50)))?;
    let deadline = std::time::Instant::now() + timeout;
    loop {
        match conn.recv()? {
            Some(Message::Status { status }) => {
                let _ = conn.send(&Message::Bye);
                return Ok(status);
            }
            Some(Message::Refused { reason, .. }) => return Err(std::io::Error::other(reason)),
            Some(_) => {}
            None if std::time::Instant::now() > deadline => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::TimedOut,
                    "the hub did not answer",
                ))
            }
            None => {}
        }
    }
}
