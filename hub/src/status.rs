//! The status document (`xrfusion status --json`), built on request from what the threads
//! share. Times are "seconds ago" on the host clock; counts are totals since the hub started.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use serde::Serialize;
use serde_json::{json, Value};
use xrfusion_engine::pipeline::{LinkState, Snapshot, StagePresence};
use xrfusion_engine::stream::StreamKind;

use crate::Shared;

#[derive(Clone, Debug, Serialize)]
pub struct StreamStat {
    pub id: u32,
    pub name: String,
    /// Source index, for external streams.
    pub source: Option<usize>,
    /// Runtime name, for native streams.
    pub runtime: Option<String>,
    pub class: String,
    pub kind: StreamKind,
    pub samples: u64,
    pub rejected: u64,
    pub last_seen_ns: i64,
    #[serde(skip)]
    pub last_time_ns: i64,
}

#[derive(Clone, Debug, Serialize)]
pub struct StoreStatus {
    pub dir: String,
    /// Systems whose stored calibration was loaded at start.
    pub loaded: Vec<String>,
    /// Files ignored at start, with the reason.
    pub load_errors: Vec<String>,
    pub saves: u64,
    pub save_errors: u64,
    pub last_error: Option<String>,
}

/// What the engine thread shares every 50 ms.
#[derive(Debug)]
pub struct StatusCore {
    pub snapshot: Arc<Snapshot>,
    pub streams: Vec<StreamStat>,
    pub systems: Vec<String>,
    pub per_source_limit_drops: Vec<u64>,
    pub per_source_rejected: Vec<u64>,
    pub native_rejected: u64,
    pub native_backwards: u64,
    pub native_hands: u64,
    pub native_hands_backwards: u64,
    pub native_bodies: u64,
    pub native_bodies_backwards: u64,
    pub engine_panics: u64,
    pub steps: u64,
    /// Engine step cost: running mean and the slowest so far (µs).
    pub step_us_mean: f64,
    pub step_us_max: f64,
    pub store: Option<StoreStatus>,
}

impl Default for StatusCore {
    fn default() -> Self {
        StatusCore {
            snapshot: Arc::new(Snapshot::empty(StagePresence::default())),
            streams: Vec::new(),
            systems: Vec::new(),
            per_source_limit_drops: Vec::new(),
            per_source_rejected: Vec::new(),
            native_rejected: 0,
            native_backwards: 0,
            native_hands: 0,
            native_hands_backwards: 0,
            native_bodies: 0,
            native_bodies_backwards: 0,
            engine_panics: 0,
            steps: 0,
            step_us_mean: 0.0,
            step_us_max: 0.0,
            store: None,
        }
    }
}

fn ago(now: i64, t: i64) -> Value {
    if t == 0 {
        Value::Null
    } else {
        json!(((now - t) as f64 / 1e9 * 1000.0).round() / 1000.0)
    }
}

fn built(b: bool) -> &'static str {
    if b {
        "built"
    } else {
        "not built"
    }
}

/// Datagrams the kernel dropped on this socket because its receive buffer was full (Linux:
/// the `drops` column of /proc/net/udp{,6}), so a flood's losses are counted too.
pub fn kernel_drops(addr: std::net::SocketAddr) -> Option<u64> {
    let (file, want) = match addr.ip() {
        std::net::IpAddr::V4(ip) => (
            "/proc/net/udp",
            format!("{:08X}:{:04X}", u32::from_le_bytes(ip.octets()), addr.port()),
        ),
        std::net::IpAddr::V6(ip) => {
            let o = ip.octets();
            let words: String = o
                .chunks(4)
                .map(|c| format!("{:08X}", u32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect();
            ("/proc/net/udp6", format!("{words}:{:04X}", addr.port()))
        }
    };
    let text = std::fs::read_to_string(file).ok()?;
    text.lines().skip(1).find_map(|l| {
        let f: Vec<&str> = l.split_whitespace().collect();
        (f.get(1) == Some(&want.as_str())).then(|| f.last()?.parse().ok()).flatten()
    })
}

pub(crate) fn build(sh: &Shared) -> Value {
    let now = xrfusion_ipc::host_now_ns();
    let core = match sh.status.lock() {
        Ok(c) => c,
        Err(p) => p.into_inner(),
    };
    let snap = core.snapshot.clone();
    let streams_of = |src: usize| -> Vec<Value> {
        core.streams
            .iter()
            .filter(|s| s.source == Some(src))
            .map(|s| {
                json!({ "id": s.id, "name": s.name, "class": s.class, "kind": s.kind, "samples": s.samples,
                        "rejected": s.rejected, "last_seen_s_ago": ago(now, s.last_seen_ns) })
            })
            .collect()
    };
    let sources: Vec<Value> = sh
        .sources
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let st = &s.stats;
            let c = st.counters.lock().map(|c| *c).unwrap_or_default();
            let rate = st.rate.lock().map(|r| r.2).unwrap_or(0.0);
            let vmc = st.vmc.lock().ok().and_then(|v| *v).map(|v| {
                json!({ "loaded": v.loaded, "calibration_state": v.calibration_state, "calibration_mode": v.calibration_mode,
                        "tracking": v.tracking, "sender_time_s": v.sender_time_s })
            });
            json!({
                "name": s.cfg.name, "protocol": s.cfg.protocol.name(), "listen": s.addr.to_string(),
                "recv_buffer_bytes": s.recv_buffer_bytes,
                "packets": st.packets.load(Ordering::Relaxed),
                "packets_per_s": (rate * 10.0).round() / 10.0,
                "last_seen_s_ago": ago(now, st.last_seen_ns.load(Ordering::Relaxed)),
                "messages_ok": c.messages_ok, "messages_ignored": c.messages_ignored, "readings": c.readings,
                "malformed": c.faults(),
                "malformed_by_reason": { "malformed": c.malformed, "non_finite": c.non_finite, "bad_quaternion": c.bad_quaternion,
                                         "time_backwards": c.time_backwards, "too_large": c.too_large },
                "unknown_address": c.unknown_address,
                "dropped": st.dropped_queue_full.load(Ordering::Relaxed)
                    + core.per_source_limit_drops.get(i).copied().unwrap_or(0)
                    + core.per_source_rejected.get(i).copied().unwrap_or(0),
                "dropped_by_reason": {
                    "queue_full_datagrams": st.dropped_queue_full.load(Ordering::Relaxed),
                    "stream_limit": core.per_source_limit_drops.get(i).copied().unwrap_or(0),
                    "rejected_by_engine": core.per_source_rejected.get(i).copied().unwrap_or(0),
                    "filtered_by_config": st.filtered.load(Ordering::Relaxed),
                    "decoder_panics": st.decoder_panics.load(Ordering::Relaxed),
                    "kernel_socket_drops": kernel_drops(s.addr),
                },
                "vmc": vmc,
                "streams": streams_of(i),
            })
        })
        .collect();
    let stages = snap.stages;
    // Streams by their engine id (not by their position in the list).
    let stream_by_id =
        |id: xrfusion_engine::stream::StreamId| core.streams.iter().find(|s| s.id == id.0);
    let systems: Vec<Value> = core
        .systems
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let id = xrfusion_engine::stream::SystemId(i as u32);
            let latency = snap.latency_of(id).map(|l| {
                json!({ "ms": l.latency.as_millis_f64(), "sigma_ms": l.sigma.as_millis_f64(), "state": l.state })
            });
            let calibration = snap.calibration_of(id).map(|c| {
                let d = c.covariance.diagonal();
                json!({ "state": c.state.name(), "fault": c.fault, "degenerate": c.degenerate,
                        "sigma_mm": d.rows(0, 3).max().max(0.0).sqrt() * 1e3,
                        "sigma_deg": d.rows(3, 3).max().max(0.0).sqrt().to_degrees() })
            });
            let links: Vec<Value> = core
                .streams
                .iter()
                .filter(|s| s.source == Some(i))
                .filter_map(|s| snap.link_of(xrfusion_engine::stream::StreamId(s.id)).map(|l| (s, l)))
                .map(|(s, l)| {
                    let device = l.device.and_then(&stream_by_id).map(|d| d.name.clone());
                    json!({ "stream": s.name, "device": device,
                            "state": match l.state { LinkState::Candidate => "candidate", LinkState::Linked => "linked" },
                            "score": l.score })
                })
                .collect();
            // Unnamed trackers of this system that the fusion has placed on the body by their
            // movement (a tracker with a link or a name is not placed).
            let placements: Vec<Value> = snap
                .assignments
                .iter()
                .filter_map(|a| stream_by_id(a.stream).map(|s| (s, a)))
                .filter(|(s, _)| s.source == Some(i))
                .map(|(s, a)| json!({ "stream": s.name, "segment": a.segment.name() }))
                .collect();
            json!({
                "name": name,
                "latency": if stages.latency { latency.unwrap_or(Value::Null) } else { json!("not built") },
                "calibration": if stages.calibration { calibration.unwrap_or(Value::Null) } else { json!("not built") },
                "links": if stages.identification { json!(links) } else { json!("not built") },
                "placements": if stages.fusion { json!(placements) } else { json!("not built") },
            })
        })
        .collect();
    let native: Vec<Value> = core
        .streams
        .iter()
        .filter(|s| s.runtime.is_some())
        .map(|s| json!({ "runtime": s.runtime, "device": s.name, "samples": s.samples, "rejected": s.rejected,
                         "last_seen_s_ago": ago(now, s.last_seen_ns) }))
        .collect();
    let consumers: Vec<Value> = sh
        .consumers
        .lock()
        .map(|cs| {
            cs.iter()
                .map(|c| json!({ "id": c.id, "kind": c.kind, "runtime": c.runtime, "name": c.name, "pid": c.pid,
                                 "connected_s": ((now - c.connected_ns) as f64 / 1e9 * 10.0).round() / 10.0,
                                 "last_seen_s_ago": ago(now, c.last_seen_ns),
                                 "pose_batches": c.pose_batches, "poses": c.poses, "dropped": c.dropped_queue_full,
                                 "hands": c.hands, "hands_rejected": c.hands_rejected,
                                 "bodies": c.bodies, "bodies_rejected": c.bodies_rejected,
                                 "malformed_messages": c.malformed }))
                .collect()
        })
        .unwrap_or_default();
    let skeleton = if !stages.fusion {
        json!("not built")
    } else {
        match &snap.skeleton {
            None => Value::Null,
            Some(sk) => json!({
                "age_s": (now - sk.time.nanos()) as f64 / 1e9,
                "joints": sk.joints.len(),
                "valid": sk.joints.iter().filter(|j| j.valid).count(),
                "tracked": sk.joints.iter().filter(|j| j.tracked).count(),
                "max_position_sigma_mm": sk.joints.iter().map(|j| j.position_sigma).fold(0.0, f64::max) * 1e3,
            }),
        }
    };
    json!({
        "hub": {
            "pid": std::process::id(),
            "protocol": xrfusion_ipc::PROTOCOL_VERSION,
            "uptime_s": ((now - sh.start_ns) as f64 / 1e9 * 10.0).round() / 10.0,
            "runtime_dir": sh.runtime_dir.display().to_string(),
            "engine_steps": core.steps,
            "engine_step_us": { "mean": core.step_us_mean.round(), "max": core.step_us_max.round() },
            "engine_panics": core.engine_panics,
            "thread_panics": sh.thread_panics.load(Ordering::Relaxed),
            "snapshot_age_s": ago(now, snap.time.nanos()),
            "store": core.store,
        },
        "stages": { "latency": built(stages.latency), "identification": built(stages.identification),
                    "calibration": built(stages.calibration), "fusion": built(stages.fusion) },
        "engine": snap.stats,
        "sources": sources,
        "systems": systems,
        "native": { "streams": native, "rejected": core.native_rejected, "out_of_order": core.native_backwards,
                    "hands": { "accepted": core.native_hands, "out_of_order": core.native_hands_backwards },
                    "bodies": { "accepted": core.native_bodies, "out_of_order": core.native_bodies_backwards,
                                "gated": snap.stats.native_body_gated } },
        "consumers": consumers,
        "skeleton": skeleton,
    })
}
