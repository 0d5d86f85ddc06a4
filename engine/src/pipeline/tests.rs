use nalgebra::{Isometry3, Matrix3, Matrix6, Quaternion, UnitQuaternion, Vector3};

use super::*;
use crate::history::Lookup;
use crate::stream::{DeviceRole, Measurement, StreamKind, StreamOrigin};
use crate::time::Duration;

fn engine() -> (Engine, StreamId, StreamId) {
    let mut e = Engine::new(EngineConfig::default(), Stages::null());
    let sys = e.register_system(SystemInfo { name: "cam".into(), kind: StreamKind::Pose });
    let head = e.register_stream(StreamInfo {
        name: "head".into(),
        origin: StreamOrigin::Runtime { role: DeviceRole::Head },
        kind: StreamKind::Pose,
    });
    let ext = e.register_stream(StreamInfo {
        name: "Head".into(),
        origin: StreamOrigin::External { system: sys },
        kind: StreamKind::Position,
    });
    (e, head, ext)
}

fn pose_sample(stream: StreamId, t_ms: i64, x: f64) -> Sample {
    Sample {
        stream,
        arrival: Timestamp(t_ms * 1_000_000),
        source_time: None,
        value: Measurement::Pose {
            pose: Isometry3::translation(x, 0.0, 0.0),
            cov: Matrix6::identity() * 1e-6,
        },
    }
}

#[test]
fn bad_samples_are_dropped_and_counted() {
    let (mut e, head, ext) = engine();
    assert!(e.push(pose_sample(head, 0, 0.0)).is_ok());
    assert_eq!(e.push(pose_sample(StreamId(99), 0, 0.0)), Err(Rejection::UnknownStream));
    assert_eq!(e.push(pose_sample(ext, 0, 0.0)), Err(Rejection::WrongKind));
    assert_eq!(e.push(pose_sample(head, 10, f64::NAN)), Err(Rejection::NonFinite));
    let mut zero_q = pose_sample(head, 20, 0.0);
    if let Measurement::Pose { pose, .. } = &mut zero_q.value {
        pose.rotation = UnitQuaternion::new_unchecked(Quaternion::new(0.0, 0.0, 0.0, 0.0));
    }
    assert_eq!(e.push(zero_q), Err(Rejection::NonFinite));
    let bad_cov = Sample {
        stream: ext,
        arrival: Timestamp(0),
        source_time: None,
        value: Measurement::Position {
            position: Vector3::zeros(),
            cov: Matrix3::identity() * -1.0,
        },
    };
    assert_eq!(e.push(bad_cov), Err(Rejection::NonFinite));
    let s = e.step(Timestamp(30_000_000)).stats;
    assert_eq!(s.accepted, 1);
    assert_eq!(s.rejected_unknown_stream, 1);
    assert_eq!(s.rejected_wrong_kind, 1);
    assert_eq!(s.rejected_non_finite, 3);
}

#[test]
fn histories_answer_with_latency_applied() {
    let (mut e, head, _) = engine();
    for k in 0..10 {
        e.push(pose_sample(head, k * 10, k as f64)).unwrap();
    }
    let snap = e.step(Timestamp(100_000_000));
    assert_eq!(snap.time, Timestamp(100_000_000));
    assert!(!snap.stages.identification);
    // The value true at 35 ms, for a stream 20 ms late, is the one stamped at 55 ms.
    let l = e.streams().query_at(
        head,
        Timestamp(35_000_000),
        Duration::from_millis(20),
        Duration::ZERO,
    );
    match l {
        Lookup::Interpolated { value, .. } => assert!((value.translation.x - 5.5).abs() < 1e-9),
        other => panic!("expected interpolation, got {other:?}"),
    }
}

/// A stage that counts the fresh samples it is shown.
struct Counting(usize);
impl LatencyStage for Counting {
    fn step(&mut self, ctx: &StepContext<'_>) -> Vec<LatencyEstimate> {
        self.0 += ctx.fresh.len();
        vec![LatencyEstimate {
            system: SystemId(0),
            latency: Duration(self.0 as i64),
            sigma: Duration::ZERO,
            state: EstimateState::Tentative,
        }]
    }
}

#[test]
fn stages_see_each_fresh_sample_once() {
    let mut stages = Stages::null();
    stages.latency = Box::new(Counting(0));
    let mut e = Engine::new(EngineConfig::default(), stages);
    let sys = e.register_system(SystemInfo { name: "cam".into(), kind: StreamKind::Pose });
    let s = e.register_stream(StreamInfo {
        name: "0".into(),
        origin: StreamOrigin::External { system: sys },
        kind: StreamKind::Pose,
    });
    e.push(pose_sample(s, 0, 0.0)).unwrap();
    e.push(pose_sample(s, 1, 0.0)).unwrap();
    assert_eq!(e.step(Timestamp(1)).latency[0].latency, Duration(2));
    e.push(pose_sample(s, 2, 0.0)).unwrap();
    let snap = e.step(Timestamp(2));
    assert_eq!(snap.latency[0].latency, Duration(3));
    assert!(snap.stages.latency && !snap.stages.calibration);
}
