//! The `--record` format: JSON lines, one object per line, documented in docs/recording.md.
//!
//! Line 1 is a `header` (scenario, seed, systems, streams and the set-up truth); every further
//! line is a `sample` in the order the engine saw them, with its truth. Times are integer
//! nanoseconds on the run's host clock; poses are `{ "t": [x, y, z], "q": [x, y, z, w] }` in
//! metres, with the frame named by the stream (runtime: `stage_from_device`, external:
//! `ext_from_sensor`).

use std::io::{self, Write};

use nalgebra::Isometry3;
use serde_json::{json, Value};
use xrfusion_engine::sim::{joint_name, SimSample, Simulation};
use xrfusion_engine::stream::Measurement;

/// Version of the recording format; bumped on any incompatible change.
pub const FORMAT_VERSION: u32 = 1;

pub fn pose_json(p: &Isometry3<f64>) -> Value {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    json!({ "t": [t.x, t.y, t.z], "q": [q.x, q.y, q.z, q.w] })
}

fn measurement_json(m: &Measurement) -> Value {
    match m {
        Measurement::Pose { pose, cov } => {
            json!({ "kind": "pose", "pose": pose_json(pose), "cov_diag": cov.diagonal().as_slice() })
        }
        Measurement::Position { position, cov } => json!({
            "kind": "position", "p": [position.x, position.y, position.z],
            "cov_diag": cov.diagonal().as_slice()
        }),
        Measurement::Orientation { rotation, cov } => {
            let q = rotation.coords;
            json!({ "kind": "orientation", "q": [q.x, q.y, q.z, q.w], "cov_diag": cov.diagonal().as_slice() })
        }
    }
}

#[derive(Debug)]
pub struct Recorder<W: Write> {
    out: W,
}

impl<W: Write> Recorder<W> {
    pub fn new(out: W) -> Self {
        Recorder { out }
    }

    pub fn header(&mut self, sim: &Simulation) -> io::Result<()> {
        let streams: Vec<Value> = sim
            .streams
            .iter()
            .enumerate()
            .map(|(i, s)| json!({ "id": i, "name": s.name, "origin": s.origin, "kind": s.kind }))
            .collect();
        let devices: Vec<Value> = sim
            .devices
            .iter()
            .map(|d| {
                json!({
                    "stream": d.stream.0, "name": d.name,
                    "segment": joint_name(&sim.motion, d.joint),
                    "segment_from_device": pose_json(&d.segment_from_device)
                })
            })
            .collect();
        let systems: Vec<Value> = sim
            .systems
            .iter()
            .map(|s| {
                let sensors: Vec<Value> = s
                    .sensors
                    .iter()
                    .map(|x| json!({
                        "stream": x.stream.0, "name": x.name, "decoy": x.decoy.is_some(),
                        "mounts": x.mounts.iter().map(|m| json!({
                            "from_s": m.from_s, "segment": joint_name(&sim.motion, m.joint),
                            "segment_from_sensor": pose_json(&m.segment_from_sensor),
                            "device": sim.devices.iter().find(|d| d.joint == m.joint && x.decoy.is_none()).map(|d| d.stream.0),
                        })).collect::<Vec<_>>(),
                    }))
                    .collect();
                json!({
                    "id": s.id.0, "name": s.name, "kind": s.kind, "rate_hz": s.rate_hz,
                    "latency_ms": s.latency_s * 1e3, "jitter_ms": s.jitter_s * 1e3,
                    "stage_from_ext_initial": pose_json(&s.stage_from_ext(0.0)),
                    "drift_rad_per_s": s.drift_rad_per_s,
                    "base_moves": s.moves.iter().map(|m| json!({ "at_s": m.at_s, "delta": pose_json(&m.delta) })).collect::<Vec<_>>(),
                    "stop_s": s.stop_s,
                    "sensors": sensors,
                })
            })
            .collect();
        let header = json!({
            "type": "header", "format": "xrfusion-recording", "version": FORMAT_VERSION,
            "scenario": sim.name, "seed": sim.seed, "duration_s": sim.duration_s,
            "runtime_rate_hz": sim.runtime_rate_hz,
            "working_centroid": sim.working_centroid.as_slice(),
            "streams": streams, "devices": devices, "systems": systems,
        });
        writeln!(self.out, "{header}")
    }

    pub fn sample(&mut self, s: &SimSample) -> io::Result<()> {
        let line = json!({
            "type": "sample",
            "stream": s.sample.stream.0,
            "arrival_ns": s.sample.arrival.nanos(),
            "source_time_ns": s.sample.source_time.map(|t| t.nanos()),
            "value": measurement_json(&s.sample.value),
            "truth": { "time_ns": s.true_time.nanos(), "pose": pose_json(&s.truth) },
        });
        writeln!(self.out, "{line}")
    }

    pub fn finish(mut self) -> io::Result<()> {
        self.out.flush()
    }
}
