//! The control thread: accepts consumers, one thread each (handshake, native poses and hands
//! in, status out). A native hand or body that does not validate (wrong joint count, NaN, a zero
//! quaternion) is dropped and counted here, before it reaches the engine. A consumer that hangs only parks its own thread; one that crashes is an EOF; one that
//! stops reading hits the write timeout and is disconnected.

use std::sync::atomic::Ordering;
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::Arc;
use std::time::Duration;

use serde::Serialize;
use xrfusion_ipc::transport::{Conn, Listener};
use xrfusion_ipc::{ConsumerKind, Message, PROTOCOL_VERSION};

use crate::{guarded, Input, Shared};

/// One consumer as status shows it.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct ConsumerInfo {
    pub id: u64,
    pub kind: ConsumerKind,
    pub runtime: String,
    pub name: String,
    pub pid: u32,
    pub connected_ns: i64,
    pub last_seen_ns: i64,
    pub pose_batches: u64,
    pub poses: u64,
    /// Native hands accepted / refused by validation.
    pub hands: u64,
    pub hands_rejected: u64,
    /// Native bodies accepted / refused by validation.
    pub bodies: u64,
    pub bodies_rejected: u64,
    pub dropped_queue_full: u64,
    /// Undecodable control messages (skipped).
    pub malformed: u64,
}

pub(crate) fn serve(sh: Arc<Shared>, listener: Listener, tx: SyncSender<Input>) {
    let sh2 = sh.clone();
    guarded(&sh2, "control", move || {
        let mut threads: Vec<std::thread::JoinHandle<()>> = Vec::new();
        while !sh.stop.load(Ordering::Acquire) {
            match listener.accept() {
                Ok(Some(conn)) => {
                    threads.retain(|t| !t.is_finished());
                    let sh = sh.clone();
                    let tx = tx.clone();
                    let too_many = threads.len() >= sh.cfg.max_consumers;
                    let t = std::thread::Builder::new().name("xrfusion-consumer".into()).spawn(
                        move || {
                            let sh2 = sh.clone();
                            guarded(&sh2, "consumer", move || consumer(&sh, conn, tx, too_many));
                        },
                    );
                    if let Ok(t) = t {
                        threads.push(t);
                    }
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(10)),
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        }
        for t in threads {
            let _ = t.join();
        }
    });
}

fn update(sh: &Shared, id: u64, f: impl FnOnce(&mut ConsumerInfo)) {
    if let Ok(mut cs) = sh.consumers.lock() {
        if let Some(c) = cs.iter_mut().find(|c| c.id == id) {
            f(c);
        }
    }
}

/// Queues a validated native hand or body for the engine (a refused one is only counted by the
/// caller) and records the consumer's activity; whether it validated.
fn forward_native<E>(
    sh: &Shared,
    id: u64,
    tx: &SyncSender<Input>,
    malformed: u64,
    now: i64,
    input: Result<Input, E>,
) -> bool {
    let ok = input.is_ok();
    let full = input.is_ok_and(|i| matches!(tx.try_send(i), Err(TrySendError::Full(_))));
    update(sh, id, |c| {
        c.malformed = malformed;
        c.last_seen_ns = now;
        c.dropped_queue_full += full as u64;
    });
    ok
}

fn consumer(sh: &Shared, mut conn: Conn, tx: SyncSender<Input>, too_many: bool) {
    if conn.set_read_timeout(Some(Duration::from_millis(100))).is_err() {
        return;
    }
    // The first message must be a Hello, within 2 s.
    let t0 = std::time::Instant::now();
    let hello = loop {
        match conn.recv() {
            Ok(Some(m)) => break m,
            Ok(None)
                if t0.elapsed() < Duration::from_secs(2) && !sh.stop.load(Ordering::Acquire) => {}
            _ => return,
        }
    };
    let Message::Hello { protocol, kind, runtime, name, pid } = hello else {
        let _ = conn.send(&Message::Refused {
            reason: "the first message must be a hello".into(),
            hub_protocol: PROTOCOL_VERSION,
        });
        return;
    };
    if protocol != PROTOCOL_VERSION {
        let _ = conn.send(&Message::Refused {
            reason: format!(
                "protocol mismatch: this hub speaks xrfusion IPC protocol {PROTOCOL_VERSION}, the {} speaks {protocol}; update the older of the two (staying pass-through)",
                kind.name()
            ),
            hub_protocol: PROTOCOL_VERSION,
        });
        return;
    }
    if too_many {
        let _ = conn.send(&Message::Refused {
            reason: format!(
                "the hub already serves its maximum of {} consumers (hub.max_consumers)",
                sh.cfg.max_consumers
            ),
            hub_protocol: PROTOCOL_VERSION,
        });
        return;
    }
    let id = sh.next_consumer.fetch_add(1, Ordering::Relaxed);
    let now = xrfusion_ipc::host_now_ns();
    // Tools asking for status once are not listed as consumers.
    let listed = kind != ConsumerKind::Tool || !name.starts_with("xrfusion status");
    if listed {
        if let Ok(mut cs) = sh.consumers.lock() {
            cs.push(ConsumerInfo {
                id,
                kind,
                runtime: runtime.clone(),
                name,
                pid,
                connected_ns: now,
                last_seen_ns: now,
                pose_batches: 0,
                poses: 0,
                hands: 0,
                hands_rejected: 0,
                bodies: 0,
                bodies_rejected: 0,
                dropped_queue_full: 0,
                malformed: 0,
            });
        }
    }
    let welcome = Message::Welcome {
        protocol: PROTOCOL_VERSION,
        consumer_id: id,
        snapshot_path: xrfusion_ipc::transport::snapshot_path(&sh.runtime_dir)
            .display()
            .to_string(),
        clock: "CLOCK_MONOTONIC".into(),
    };
    let runtime: Arc<str> = Arc::from(runtime.as_str());
    if conn.send(&welcome).is_ok() {
        while !sh.stop.load(Ordering::Acquire) {
            match conn.recv() {
                Ok(None) => continue,
                Ok(Some(Message::Poses { poses })) => {
                    let n = poses.len() as u64;
                    let r = tx.try_send(Input::Native { runtime: runtime.clone(), poses });
                    let full = matches!(r, Err(TrySendError::Full(_)));
                    let malformed = conn.malformed;
                    update(sh, id, |c| {
                        c.malformed = malformed;
                        c.last_seen_ns = xrfusion_ipc::host_now_ns();
                        c.pose_batches += 1;
                        c.poses += n;
                        c.dropped_queue_full += full as u64;
                    });
                }
                Ok(Some(Message::HandJoints { hand })) => {
                    let now = xrfusion_ipc::host_now_ns();
                    let input = xrfusion_ipc::skeleton::native_hand_sample(&hand, now)
                        .map(|s| Input::Hand(Box::new(s)));
                    let ok = forward_native(sh, id, &tx, conn.malformed, now, input);
                    update(sh, id, |c| {
                        c.hands += ok as u64;
                        c.hands_rejected += !ok as u64;
                    });
                }
                Ok(Some(Message::BodyJoints { body })) => {
                    let now = xrfusion_ipc::host_now_ns();
                    let input = xrfusion_ipc::skeleton::native_body_sample(&body, now)
                        .map(|s| Input::Body(Box::new(s)));
                    let ok = forward_native(sh, id, &tx, conn.malformed, now, input);
                    update(sh, id, |c| {
                        c.bodies += ok as u64;
                        c.bodies_rejected += !ok as u64;
                    });
                }
                Ok(Some(Message::StatusRequest)) => {
                    let status = crate::status::build(sh);
                    if conn.send(&Message::Status { status }).is_err() {
                        break;
                    }
                }
                Ok(Some(Message::Bye)) => break,
                Ok(Some(_)) => {}
                Err(_) => break,
            }
        }
    }
    if let Ok(mut cs) = sh.consumers.lock() {
        cs.retain(|c| c.id != id);
    }
}
