//! The layer's link to the hub: one [`xrfusion_ipc::Consumer`] per instance, the newest fused
//! skeleton decoded once per published snapshot and predicted to each query's time, native poses
//! pushed without blocking, and one stderr line whenever the joints become unavailable (no hub,
//! a dead hub, a refused protocol) or available again.
//!
//! Frames and units are the snapshot's: stage space, metres, host `CLOCK_MONOTONIC` ns.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Mutex;

use xrfusion_engine::pipeline::Skeleton;
use xrfusion_engine::time::Timestamp;
use xrfusion_ipc::{
    skeleton, Consumer, ConsumerConfig, ConsumerKind, ConsumerState, DevicePose, NativeHand,
    ReadMark, ReadStatus, SnapshotData,
};

use crate::prepared::{JointsAt, Prepared};

/// Environment variable naming the hub's directory (tests); unset = the IPC's default
/// (`XRFUSION_RUNTIME_DIR`, then `$XDG_RUNTIME_DIR/xrfusion`).
pub const HUB_DIR_ENV: &str = "XRFUSION_HUB_DIR";

#[derive(Debug)]
struct Cache {
    consumer: Consumer,
    data: Box<SnapshotData>,
    /// Which snapshot `data` holds (an unchanged one is not copied again).
    mark: ReadMark,
    /// `(hub start, publish count)` of the decoded skeleton.
    key: (i64, u64),
    skeleton: Option<Skeleton>,
    /// The decoded skeleton's output sets, located once per snapshot as queries ask for them.
    prepared: Prepared,
}

/// One instance's hub connection.
#[derive(Debug)]
pub struct HubLink {
    cache: Mutex<Cache>,
    /// Joints at the last query: 0 never queried, else [`HubLink::note`]'s code (drives the
    /// log lines: one per change, never one per frame).
    available: AtomicU8,
    /// Native hand queries at the last answer: 0 none yet, 1 fused, 2 the runtime's own
    /// (one log line per change).
    native_answer: AtomicU8,
    native_body_answer: AtomicU8,
}

impl HubLink {
    /// Starts the consumer (never blocks, never fails).
    pub fn start(runtime: &str, app: &str) -> HubLink {
        let mut cfg = ConsumerConfig::new(ConsumerKind::Layer, runtime, app);
        cfg.dir = std::env::var_os(HUB_DIR_ENV).filter(|d| !d.is_empty()).map(PathBuf::from);
        HubLink::with_config(cfg)
    }

    pub fn with_config(cfg: ConsumerConfig) -> HubLink {
        HubLink {
            cache: Mutex::new(Cache {
                consumer: Consumer::start(cfg),
                data: Box::new(bytemuck_zeroed()),
                mark: ReadMark::default(),
                key: (0, 0),
                skeleton: None,
                prepared: Prepared::default(),
            }),
            available: AtomicU8::new(0),
            native_answer: AtomicU8::new(0),
            native_body_answer: AtomicU8::new(0),
        }
    }

    /// The newest fused skeleton, whole, predicted to `host_ns`; `None` when there is no live
    /// hub or it has no skeleton (the joints are then inactive). For the rare calls that need
    /// every joint (`xrGetBodySkeletonFB`); joint queries use [`HubLink::with_joints_at`].
    pub fn skeleton_at(&self, host_ns: i64) -> Option<Skeleton> {
        let mut c = self.cache.lock().unwrap_or_else(|p| p.into_inner());
        let ok = self.refresh(&mut c);
        c.skeleton.as_ref().filter(|_| ok).map(|sk| skeleton::predict(sk, Timestamp(host_ns)))
    }

    /// Runs `f` on the newest snapshot's joints at `host_ns` (`None`: no live hub, or no
    /// skeleton): the fast path of the joint queries, which predicts only the joints a query
    /// reads (see [`crate::prepared`]).
    pub fn with_joints_at<R>(&self, host_ns: i64, f: impl FnOnce(Option<JointsAt>) -> R) -> R {
        let mut c = self.cache.lock().unwrap_or_else(|p| p.into_inner());
        let c = &mut *c;
        let ok = self.refresh(c);
        match (ok, &c.skeleton) {
            (true, Some(sk)) => f(Some(JointsAt::new(sk, &mut c.prepared, host_ns))),
            _ => f(None),
        }
    }

    /// Reads the newest snapshot into the cache, decoding its skeleton when it is a new one;
    /// `true` when there is a live hub with a skeleton. Notes availability changes.
    fn refresh(&self, c: &mut Cache) -> bool {
        let status = c.consumer.read_if_changed(&mut c.data, &mut c.mark);
        let ok = if status == ReadStatus::Fresh {
            let key = (c.data.snapshot_time_ns ^ c.data.publish_ns, c.data.publish_count);
            if key != c.key || c.skeleton.is_none() {
                c.key = key;
                c.skeleton = skeleton::read_skeleton(&c.data).map(|r| r.skeleton);
                c.prepared.clear();
            }
            c.skeleton.is_some()
        } else {
            c.skeleton = None;
            c.prepared.clear();
            false
        };
        self.note(ok, status, &c.consumer);
        ok
    }

    /// Queues native poses for the hub; never blocks (dropped and counted when disconnected).
    pub fn push(&self, poses: Vec<DevicePose>) -> bool {
        match self.cache.try_lock() {
            Ok(c) => c.consumer.push(poses),
            // A query holds the lock for microseconds: drop this batch rather than wait.
            Err(_) => false,
        }
    }

    /// Queues one native hand for the hub, like [`HubLink::push`].
    pub fn push_hand(&self, hand: NativeHand) -> bool {
        match self.cache.try_lock() {
            Ok(c) => c.consumer.push_hand(hand),
            Err(_) => false,
        }
    }

    /// Queues one native body for the hub, like [`HubLink::push`].
    pub fn push_body(&self, body: xrfusion_ipc::NativeBody) -> bool {
        match self.cache.try_lock() {
            Ok(c) => c.consumer.push_body(body),
            Err(_) => false,
        }
    }

    /// Notes how a native body query was answered: one stderr line whenever that changes.
    pub fn note_native_body_answer(&self, fused: bool) {
        let code = if fused { 1 } else { 2 };
        if self.native_body_answer.swap(code, Ordering::Relaxed) != code {
            crate::log(if fused {
                "native body tracking: answering with the hub's fused body"
            } else {
                "native body tracking: answering with the runtime's own body"
            });
        }
    }

    /// Notes how a native hand query was answered: one stderr line whenever that changes.
    pub fn note_native_answer(&self, fused: bool) {
        let code = if fused { 1 } else { 2 };
        if self.native_answer.swap(code, Ordering::Relaxed) != code {
            crate::log(if fused {
                "native hand tracking: answering with the hub's fused hands"
            } else {
                "native hand tracking: answering with the runtime's own hands"
            });
        }
    }

    /// One stderr line whenever the joints' availability or its reason changes (never per
    /// frame): 1 available, 2 no hub, 3 stale hub, 4 no skeleton yet, 5 refused/pass-through.
    fn note(&self, ok: bool, status: ReadStatus, consumer: &Consumer) {
        let refused = |c: &Consumer| match c.state() {
            ConsumerState::PassThrough { reason } => Some(reason),
            _ => None,
        };
        let (code, reason) = match (ok, status) {
            (true, _) => (1, None),
            // NoHub is also what a refused consumer reads: tell them apart (a short lock, only
            // while there is no hub).
            (false, ReadStatus::NoHub) => match refused(consumer) {
                Some(r) => (5, Some(r)),
                None => (2, None),
            },
            (false, ReadStatus::Stale) => (3, None),
            (false, ReadStatus::Fresh) => (4, None),
        };
        if self.available.swap(code, Ordering::Relaxed) == code {
            return;
        }
        let why = match code {
            1 => {
                crate::log("hub available: hand and body joints active");
                return;
            }
            2 => "no hub running".to_string(),
            3 => "the hub stopped responding".to_string(),
            4 => "the hub has no skeleton yet".to_string(),
            _ => format!("hub refused us: {}", reason.unwrap_or_default()),
        };
        crate::log(&format!("{why}; hand and body joints inactive, layer passing through"));
    }
}

fn bytemuck_zeroed() -> SnapshotData {
    // Plain old data: all-zero is its empty value.
    bytemuck::Zeroable::zeroed()
}
