//! Ground truth of a simulation, in the form the evaluator consumes ([`crate::eval`]).

use super::{SimSample, Simulation};
use crate::eval::{EvalDevice, EvalSensor, EvalSetup, EvalSystem, SensorObservation, TruthFrame};
use crate::motion::{Segment, SegmentPoses};
use crate::time::Timestamp;

impl Simulation {
    /// What the evaluator must know of the run before it starts.
    pub fn eval_setup(&self) -> EvalSetup {
        let (bound_t, bound_r) = (
            self.expect.translation_error_mm.unwrap_or(20.0) * 1e-3,
            self.expect.rotation_error_deg.unwrap_or(1.0).to_radians(),
        );
        EvalSetup {
            scenario: self.name.clone(),
            seed: self.seed,
            duration_s: self.duration_s,
            devices: self
                .devices
                .iter()
                .map(|d| EvalDevice { stream: d.stream, name: d.name.clone() })
                .collect(),
            systems: self
                .systems
                .iter()
                .map(|s| EvalSystem {
                    id: s.id,
                    name: s.name.clone(),
                    kind: s.kind,
                    true_latency_ms: s.latency_s * 1e3,
                    move_events_s: s.moves.iter().map(|m| m.at_s).collect(),
                    reattach_events_s: s
                        .sensors
                        .iter()
                        .flat_map(|x| x.mounts.iter().skip(1).map(|m| m.from_s))
                        .collect(),
                })
                .collect(),
            sensors: self
                .systems
                .iter()
                .flat_map(|s| {
                    s.sensors.iter().map(move |x| EvalSensor {
                        stream: x.stream,
                        system: s.id,
                        name: x.name.clone(),
                        decoy: x.decoy.is_some(),
                    })
                })
                .collect(),
            working_centroid: self.working_centroid,
            translation_bound_m: bound_t,
            rotation_bound_rad: bound_r,
        }
    }

    /// The truth at host time `t`; `latest` holds the newest sample the engine has seen of each
    /// stream (indexed by stream id), for the external-only baseline.
    pub fn truth_at(&self, t: Timestamp, latest: &[Option<SimSample>]) -> TruthFrame {
        let t_s = t.as_secs_f64();
        let mut poses = SegmentPoses::new();
        self.motion.all_segment_poses(t_s, &mut poses);
        let segments = Segment::ALL.iter().map(|&seg| (seg, poses[seg])).collect();
        let mut sensor_device = Vec::new();
        let mut sensor_latest = Vec::new();
        for sys in &self.systems {
            for s in &sys.sensors {
                sensor_device.push(self.true_device_of(s, t_s).map(|d| d.stream));
                let obs = latest.get(s.stream.0 as usize).copied().flatten().and_then(|ls| {
                    let true_s = ls.true_time.as_secs_f64();
                    let segment = s
                        .mount_at(true_s)
                        .and_then(|m| super::segment_of_joint(&self.motion, m.joint));
                    (s.decoy.is_none()).then(|| SensorObservation {
                        measured: ls.sample.value,
                        true_point_in_stage: self.sensor_stage_truth(s, true_s).translation.vector,
                        true_point_now_in_stage: self.sensor_stage_truth(s, t_s).translation.vector,
                        segment,
                    })
                });
                sensor_latest.push(obs);
            }
        }
        TruthFrame {
            time: t,
            segments,
            stage_from_ext: self.systems.iter().map(|s| s.stage_from_ext(t_s)).collect(),
            sensor_device,
            sensor_latest,
            device_poses: self.devices.iter().map(|d| self.device_truth(d, t_s)).collect(),
        }
    }
}
