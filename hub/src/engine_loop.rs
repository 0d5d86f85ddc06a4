//! The engine thread: samples in, steps, snapshot out (shared memory, status, store).

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::Duration as StdDuration;

use nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion, Vector3};
use xrfusion_engine::pipeline::{CalibrationState, Engine, EngineConfig, Snapshot};
use xrfusion_engine::stream::{
    DeviceRole, Measurement, Sample, StreamId, StreamInfo, StreamKind, StreamOrigin, SystemId,
    SystemInfo,
};
use xrfusion_engine::time::Timestamp;
use xrfusion_ipc::layout::{self, SnapshotData};
use xrfusion_ipc::{Role, SnapshotWriter};
use xrfusion_protocols::{ReadingClass, Value};

use crate::config::{Prereg, SourceKind};
use crate::status::StreamStat;
use crate::store::Store;
use crate::{guarded, Input, Shared};

#[derive(Clone, PartialEq, Eq, Hash, Debug)]
enum Key {
    Source(usize, String),
    Native(String, String),
}

struct Loop {
    sh: Arc<Shared>,
    engine: Engine,
    /// Everything registered, in order (to rebuild the engine after a panic).
    systems: Vec<SystemInfo>,
    streams: Vec<StreamInfo>,
    ids: HashMap<Key, StreamId>,
    stats: Vec<StreamStat>,
    per_source_streams: Vec<usize>,
    per_source_limit_drops: Vec<u64>,
    per_source_rejected: Vec<u64>,
    native_rejected: u64,
    native_backwards: u64,
    /// Native hands fed to the engine / refused by it (older than the side's newest).
    native_hands: u64,
    native_hands_backwards: u64,
    /// Native bodies fed to the engine / refused by it (older than the newest).
    native_bodies: u64,
    native_bodies_backwards: u64,
    engine_panics: u64,
    steps: u64,
}

fn role(r: Role) -> DeviceRole {
    match r {
        Role::Head => DeviceRole::Head,
        Role::LeftHand => DeviceRole::LeftHand,
        Role::RightHand => DeviceRole::RightHand,
        Role::Tracker => DeviceRole::Tracker,
    }
}

impl Loop {
    fn new(sh: Arc<Shared>) -> Loop {
        let n = sh.sources.len();
        let mut l = Loop {
            engine: Engine::new(
                EngineConfig { history_capacity: sh.cfg.history_capacity },
                (sh.stages_factory)(),
            ),
            systems: Vec::new(),
            streams: Vec::new(),
            ids: HashMap::new(),
            stats: Vec::new(),
            per_source_streams: vec![0; n],
            per_source_limit_drops: vec![0; n],
            per_source_rejected: vec![0; n],
            native_rejected: 0,
            native_backwards: 0,
            native_hands: 0,
            native_hands_backwards: 0,
            native_bodies: 0,
            native_bodies_backwards: 0,
            engine_panics: 0,
            steps: 0,
            sh,
        };
        for s in l.sh.sources.iter() {
            let kind = match s.cfg.kind {
                SourceKind::Auto | SourceKind::Pose => StreamKind::Pose,
                SourceKind::Position => StreamKind::Position,
                SourceKind::Orientation => StreamKind::Orientation,
            };
            let info = SystemInfo { name: s.cfg.name.clone(), kind };
            l.engine.register_system(info.clone());
            l.systems.push(info);
        }
        for p in l.sh.cfg.prereg.clone() {
            match p {
                Prereg::Source { source, name, kind } if source < n => {
                    l.register(
                        Key::Source(source, name.clone()),
                        &name,
                        StreamOrigin::External { system: SystemId(source as u32) },
                        kind,
                        None,
                    );
                    l.per_source_streams[source] += 1;
                }
                Prereg::Source { .. } => {}
                Prereg::Native { runtime, device, role } => {
                    l.register(
                        Key::Native(runtime.clone(), device.clone()),
                        &device,
                        StreamOrigin::Runtime { role },
                        StreamKind::Pose,
                        Some(runtime),
                    );
                }
            }
        }
        l
    }

    fn register(
        &mut self,
        key: Key,
        name: &str,
        origin: StreamOrigin,
        kind: StreamKind,
        runtime: Option<String>,
    ) -> StreamId {
        let info = StreamInfo { name: name.to_string(), origin: origin.clone(), kind };
        let id = self.engine.register_stream(info.clone());
        self.streams.push(info);
        self.ids.insert(key, id);
        let (source, class) = match &origin {
            StreamOrigin::External { system } => (Some(system.0 as usize), None),
            StreamOrigin::Runtime { .. } => (None, Some("native")),
        };
        self.stats.push(StreamStat {
            id: id.0,
            name: name.to_string(),
            source,
            runtime,
            class: class.unwrap_or("").to_string(),
            kind,
            samples: 0,
            rejected: 0,
            last_seen_ns: 0,
            last_time_ns: i64::MIN,
        });
        id
    }

    fn rebuild_engine(&mut self) {
        self.engine_panics += 1;
        self.engine = Engine::new(
            EngineConfig { history_capacity: self.sh.cfg.history_capacity },
            (self.sh.stages_factory)(),
        );
        for s in &self.systems {
            self.engine.register_system(s.clone());
        }
        for s in &self.streams {
            self.engine.register_stream(s.clone());
        }
    }

    fn push(&mut self, id: StreamId, sample: Sample) -> bool {
        let st = &mut self.stats[id.0 as usize];
        let t = sample.time().nanos();
        if t < st.last_time_ns {
            st.rejected += 1;
            return false;
        }
        match self.engine.push(sample) {
            Ok(()) => {
                st.samples += 1;
                st.last_seen_ns = sample.arrival.nanos();
                st.last_time_ns = t;
                true
            }
            Err(_) => {
                st.rejected += 1;
                false
            }
        }
    }

    fn handle(&mut self, input: Input) {
        match input {
            Input::Readings { source, arrival_ns, readings } => {
                let cfg = self.sh.sources[source].cfg.clone();
                for r in readings {
                    let key = Key::Source(source, r.name.clone());
                    let kind = match (cfg.kind, r.class) {
                        (SourceKind::Auto, ReadingClass::Bone) => StreamKind::Orientation,
                        (SourceKind::Auto, _) | (SourceKind::Pose, _) => StreamKind::Pose,
                        (SourceKind::Position, _) => StreamKind::Position,
                        (SourceKind::Orientation, _) => StreamKind::Orientation,
                    };
                    let id = match self.ids.get(&key) {
                        Some(id) => *id,
                        None => {
                            if self.per_source_streams[source] >= cfg.max_streams {
                                self.per_source_limit_drops[source] += 1;
                                continue;
                            }
                            self.per_source_streams[source] += 1;
                            let id = self.register(
                                key,
                                &r.name,
                                StreamOrigin::External { system: SystemId(source as u32) },
                                kind,
                                None,
                            );
                            self.stats[id.0 as usize].class = class_name(r.class).into();
                            id
                        }
                    };
                    let kind = self.streams[id.0 as usize].kind;
                    let ps = cfg.position_sigma_m;
                    let rs = cfg.rotation_sigma_rad / 3f64.sqrt();
                    let pose = match r.value {
                        Value::Pose(p) => p,
                        Value::Orientation(q) => Isometry3::from_parts(Translation3::identity(), q),
                        Value::Position(p) => {
                            Isometry3::from_parts(Translation3::from(p), UnitQuaternion::identity())
                        }
                    };
                    let value = match kind {
                        StreamKind::Pose => {
                            Measurement::Pose { pose, cov: Measurement::pose_cov(ps, rs) }
                        }
                        StreamKind::Position => Measurement::Position {
                            position: pose.translation.vector,
                            cov: Matrix3::identity() * ps * ps,
                        },
                        StreamKind::Orientation => Measurement::Orientation {
                            rotation: pose.rotation,
                            cov: Matrix3::identity() * rs * rs,
                        },
                    };
                    let sample = Sample {
                        stream: id,
                        arrival: Timestamp(arrival_ns),
                        source_time: None,
                        value,
                    };
                    if !self.push(id, sample) {
                        self.per_source_rejected[source] += 1;
                    }
                }
            }
            Input::Native { runtime, poses } => {
                let now = xrfusion_ipc::host_now_ns();
                for p in poses {
                    let key = Key::Native(runtime.to_string(), p.device.clone());
                    let id = match self.ids.get(&key) {
                        Some(id) => *id,
                        None => {
                            if self.ids.len() >= 4096 || p.device.is_empty() || p.device.len() > 128
                            {
                                self.native_rejected += 1;
                                continue;
                            }
                            self.register(
                                key,
                                &p.device,
                                StreamOrigin::Runtime { role: role(p.role) },
                                StreamKind::Pose,
                                Some(runtime.to_string()),
                            )
                        }
                    };
                    let [x, y, z, w] = p.orientation;
                    let q = Quaternion::new(w, x, y, z);
                    let n = q.norm();
                    let finite =
                        p.position.iter().chain(p.orientation.iter()).all(|v| v.is_finite());
                    if !finite || (n - 1.0).abs() > xrfusion_protocols::QUAT_NORM_TOLERANCE {
                        self.native_rejected += 1;
                        self.stats[id.0 as usize].rejected += 1;
                        continue;
                    }
                    let pose = Isometry3::from_parts(
                        Translation3::from(Vector3::from(p.position)),
                        UnitQuaternion::from_quaternion(q),
                    );
                    let sample = Sample {
                        stream: id,
                        arrival: Timestamp(now),
                        source_time: Some(Timestamp(p.time_ns)),
                        value: Measurement::Pose {
                            pose,
                            cov: Measurement::pose_cov(
                                self.sh.cfg.native_position_sigma_m,
                                self.sh.cfg.native_rotation_sigma_rad / 3f64.sqrt(),
                            ),
                        },
                    };
                    if !self.push(id, sample) {
                        self.native_backwards += 1;
                    }
                }
            }
            // In the runtime's own space and on its clock, like its device poses: no
            // calibration, straight to the fusion stage's finger path.
            Input::Hand(h) => match self.engine.push_hand(&h) {
                Ok(()) => self.native_hands += 1,
                Err(_) => self.native_hands_backwards += 1,
            },
            // The same for the runtime's body tracking: a measurement source of the fusion
            // stage in the runtime's own space.
            Input::Body(b) => match self.engine.push_body(&b) {
                Ok(()) => self.native_bodies += 1,
                Err(_) => self.native_bodies_backwards += 1,
            },
        }
    }

    fn step(&mut self, now: i64) -> Snapshot {
        let engine = &mut self.engine;
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            engine.step(Timestamp(now)).clone()
        }));
        match r {
            Ok(s) => {
                self.steps += 1;
                s
            }
            Err(_) => {
                // A stage bug: count it and start the engine afresh (same ids) rather than keep
                // a possibly poisoned filter.
                self.rebuild_engine();
                Snapshot::empty(self.engine.snapshot().stages)
            }
        }
    }
}

fn flag(on: bool, bit: u32) -> u32 {
    if on {
        bit
    } else {
        0
    }
}

fn class_name(c: ReadingClass) -> &'static str {
    match c {
        ReadingClass::Bone => "bone",
        ReadingClass::Root => "root",
        ReadingClass::Device => "device",
        ReadingClass::ScaledDevice => "scaled_device",
        ReadingClass::Head => "head",
    }
}

/// The engine snapshot in the shared layout.
pub(crate) fn to_shared(s: &Snapshot, systems: &[SystemInfo]) -> SnapshotData {
    let mut d: SnapshotData = bytemuck::Zeroable::zeroed();
    d.snapshot_time_ns = s.time.nanos();
    d.samples_accepted = s.stats.accepted;
    d.samples_rejected = s.stats.rejected_unknown_stream
        + s.stats.rejected_wrong_kind
        + s.stats.rejected_non_finite
        + s.stats.rejected_too_old;
    let p = s.stages;
    d.stages = flag(p.latency, layout::STAGE_LATENCY)
        | flag(p.identification, layout::STAGE_IDENTIFICATION)
        | flag(p.calibration, layout::STAGE_CALIBRATION)
        | flag(p.fusion, layout::STAGE_FUSION);
    if let Some(sk) = &s.skeleton {
        xrfusion_ipc::skeleton::write_skeleton(sk, &mut d);
    }
    let mut n = 0;
    for c in s.calibrations.iter().take(layout::MAX_SYSTEMS) {
        let out = &mut d.calibrations[n];
        n += 1;
        out.system = c.system.0;
        out.state = match c.state {
            CalibrationState::Uncalibrated => layout::CALIB_UNCALIBRATED,
            CalibrationState::Refining => layout::CALIB_REFINING,
            CalibrationState::Calibrated => layout::CALIB_CALIBRATED,
        };
        out.flags = flag(c.fault, layout::CALIB_FAULT)
            | flag(c.degenerate.is_some(), layout::CALIB_DEGENERATE);
        out.set_name(systems.get(c.system.0 as usize).map_or("", |s| s.name.as_str()));
        let t = c.stage_from_ext.translation.vector;
        let q = c.stage_from_ext.rotation.coords;
        out.position = [t.x, t.y, t.z];
        out.orientation = [q.x, q.y, q.z, q.w];
        let dg = c.covariance.diagonal();
        out.position_sigma = dg.rows(0, 3).max().max(0.0).sqrt();
        out.rotation_sigma = dg.rows(3, 3).max().max(0.0).sqrt();
        if let Some(l) = s.latency_of(c.system) {
            out.flags |= layout::CALIB_HAS_LATENCY;
            out.latency_ns = l.latency.nanos();
            out.latency_sigma_ns = l.sigma.nanos();
        }
    }
    d.calibration_count = n as u32;
    d
}

pub(crate) fn run(
    sh: Arc<Shared>,
    rx: Receiver<Input>,
    mut writer: SnapshotWriter,
    mut store: Option<Store>,
) {
    let sh2 = sh.clone();
    guarded(&sh2, "engine", move || {
        let mut l = Loop::new(sh.clone());
        let cfg_min_dt = (1e9 / sh.cfg.step_hz_max) as i64;
        // Steps may take at most a quarter of this thread's time: the interval between steps
        // is at least 4 × the (smoothed) cost of a step, so heavy stages throttle themselves.
        let mut step_cost_ns = 0f64;
        let (mut step_ns_sum, mut step_ns_max) = (0f64, 0f64);
        let idle_dt = (1e9 / sh.cfg.idle_step_hz) as i64;
        let store_dt = (sh.cfg.store_period_s * 1e9) as i64;
        let mut last_step = 0i64;
        let mut last_status = 0i64;
        let mut last_rate = xrfusion_ipc::host_now_ns();
        let mut last_store = xrfusion_ipc::host_now_ns();
        let mut pending = false;
        let mut snap = Arc::new(l.engine.snapshot().clone());
        loop {
            if sh.stop.load(Ordering::Acquire) {
                break;
            }
            let now = xrfusion_ipc::host_now_ns();
            let min_dt = cfg_min_dt.max((4.0 * step_cost_ns) as i64);
            let due = if pending { last_step + min_dt } else { last_step + idle_dt };
            let wait = (due - now).clamp(0, 50_000_000);
            match rx.recv_timeout(StdDuration::from_nanos(wait as u64)) {
                Ok(first) => {
                    l.handle(first);
                    pending = true;
                    // Drain what is queued, bounded so a flood cannot starve the steps.
                    for _ in 0..8192 {
                        match rx.try_recv() {
                            Ok(i) => l.handle(i),
                            Err(_) => break,
                        }
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            let now = xrfusion_ipc::host_now_ns();
            if (pending && now >= last_step + min_dt) || now >= last_step + idle_dt {
                let s = l.step(now);
                let cost = (xrfusion_ipc::host_now_ns() - now) as f64;
                step_cost_ns =
                    if step_cost_ns == 0.0 { cost } else { 0.9 * step_cost_ns + 0.1 * cost };
                step_ns_sum += cost;
                step_ns_max = step_ns_max.max(cost);
                writer.publish(&to_shared(&s, &l.systems));
                snap = Arc::new(s);
                pending = false;
                last_step = now;
            }
            if now - last_status >= 50_000_000 {
                last_status = now;
                if let Ok(mut st) = sh.status.lock() {
                    st.snapshot = snap.clone();
                    st.streams = l.stats.clone();
                    st.systems = l.systems.iter().map(|s| s.name.clone()).collect();
                    st.per_source_limit_drops = l.per_source_limit_drops.clone();
                    st.per_source_rejected = l.per_source_rejected.clone();
                    st.native_rejected = l.native_rejected;
                    st.native_backwards = l.native_backwards;
                    st.native_hands = l.native_hands;
                    st.native_hands_backwards = l.native_hands_backwards;
                    st.native_bodies = l.native_bodies;
                    st.native_bodies_backwards = l.native_bodies_backwards;
                    st.engine_panics = l.engine_panics;
                    st.steps = l.steps;
                    st.step_us_mean = step_ns_sum / (l.steps.max(1) as f64) / 1e3;
                    st.step_us_max = step_ns_max / 1e3;
                    if let Some(s) = &store {
                        st.store = Some(crate::status::StoreStatus {
                            dir: s.dir.display().to_string(),
                            loaded: s.loaded.iter().map(|c| c.system.clone()).collect(),
                            load_errors: s.load_errors.clone(),
                            saves: s.saves,
                            save_errors: s.save_errors,
                            last_error: s.last_error.clone(),
                        });
                    }
                }
            }
            if now - last_rate >= 1_000_000_000 {
                for s in &sh.sources {
                    if let Ok(mut r) = s.stats.rate.lock() {
                        let p = s.stats.packets.load(Ordering::Relaxed);
                        let dt = (now - r.0) as f64 / 1e9;
                        if r.0 != 0 && dt > 0.0 {
                            r.2 = (p - r.1) as f64 / dt;
                        }
                        *r = (now, p, r.2);
                    }
                }
                last_rate = now;
            }
            if let Some(st) = store.as_mut() {
                if now - last_store >= store_dt && !snap.calibrations.is_empty() {
                    last_store = now;
                    st.save(&snap.calibrations, &l.systems, &l.streams);
                }
            }
        }
        writer.close();
    });
}
