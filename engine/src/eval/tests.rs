//! The evaluator scores an oracle that reports the truth with zero error, and an oracle with a
//! known error with exactly that error.

use std::path::Path;
use std::sync::Arc;

use nalgebra::{Isometry3, Vector3};

use crate::scenario::Scenario;
use crate::sim::{oracle_stages, NoHooks, OracleErrors, Simulation};
use crate::time::Duration;

const SCENARIO: &str = r#"
name = "oracle-check"
duration_s = 12.0
seed = 7

[motion]
source = "procedural"
procedural = "reach"

[runtime]
rate_hz = 90.0
position_noise_mm = 0.5
rotation_noise_deg = 0.1

[[runtime.devices]]
role = "head"
segment = "head"
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
offset = { random_mm = 50.0, random_deg = 30.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"

[[systems]]
name = "cam"
kind = "skeleton"
rate_hz = 30.0
latency_ms = 40.0
position_noise_mm = 10.0
rotation_noise_deg = 2.0
base = { random = true }

[[systems.sensors]]
name = "HandLeft"
segment = "left_hand"
[[systems.sensors]]
name = "Head"
segment = "head"
[[systems.sensors]]
name = "SpineBase"
segment = "hips"
[[systems.sensors]]
name = "Stranger"
segment = "right_hand"
attached = "none"

[[systems.events]]
at_s = 6.0
move_base = { translation = [0.05, 0.0, 0.0], rotation_deg = [0.0, 8.0, 0.0] }
"#;

fn sim() -> Arc<Simulation> {
    let sc = Scenario::parse(SCENARIO, Path::new("oracle-check.toml")).expect("valid scenario");
    Arc::new(Simulation::new(&sc, 7).expect("simulation builds"))
}

#[test]
fn perfect_oracle_scores_zero_error() {
    let sim = sim();
    let r = sim.run(oracle_stages(sim.clone(), OracleErrors::default()), &mut NoHooks);
    let id = &r.identification;
    assert_eq!(
        id.expected_links, 2,
        "HandLeft and Head have a device; SpineBase and the decoy not"
    );
    assert_eq!(id.correct_links, Some(2));
    assert_eq!(id.wrong_links, Some(0));
    assert_eq!(id.decoys_linked, Some(0));
    for l in &id.links {
        assert_eq!(l.device, l.truth);
        assert_eq!(l.first_correct_s, Some(0.0));
        assert_eq!(l.correct_fraction, Some(1.0));
    }
    assert_eq!(r.latency.len(), 1);
    assert!(r.latency[0].error_ms.unwrap() < 1e-9);
    let c = &r.calibration[0];
    assert_eq!(c.state.as_deref(), Some("calibrated"));
    assert!(c.translation_error_mm.unwrap() < 1e-6, "{c:?}");
    assert!(c.rotation_error_deg.unwrap() < 1e-6);
    assert_eq!(c.converged_s, Some(0.0));
    assert_eq!(r.faults.len(), 1);
    let f = &r.faults[0];
    assert!((f.detected_s.unwrap() - 6.0).abs() < 0.02, "{f:?}");
    assert!((f.recovered_s.unwrap() - 6.0).abs() < 0.02, "{f:?}");
    assert!(f.max_jump_mm.unwrap() < 1e-6, "the truth never jumps beyond its motion: {f:?}");
    let fu = &r.fusion;
    assert_eq!(fu.joints, Some(crate::motion::Segment::ALL.len()));
    assert!(fu.mean_error_mm.unwrap() < 1e-9);
    assert!(fu.p95_error_mm.unwrap() < 1e-9);
    assert!(fu.mean_rotation_error_deg.unwrap() < 1e-6);
    // The external-only baseline sees the sensors' real noise (10 mm per axis).
    let ext = fu.external_only_mean_error_mm.unwrap();
    assert!(ext > 8.0 && ext < 30.0, "external-only error {ext} mm for 10 mm/axis noise");
}

#[test]
fn wrong_oracle_scores_its_known_error() {
    let sim = sim();
    let hand_left = sim.systems[0].sensors[0].stream;
    let spine = sim.systems[0].sensors[2].stream;
    let decoy = sim.systems[0].sensors[3].stream;
    let right_hand = sim.devices[2].stream;
    let errors = OracleErrors {
        latency: Duration::from_millis_f64(5.0),
        calibration: Some(Isometry3::translation(0.010, 0.0, 0.0)),
        wrong_links: vec![(hand_left, right_hand), (decoy, right_hand), (spine, right_hand)],
        joint_offset: Vector3::new(0.0, 0.025, 0.0),
    };
    let r = sim.run(oracle_stages(sim.clone(), errors), &mut NoHooks);
    assert!((r.latency[0].error_ms.unwrap() - 5.0).abs() < 1e-6);
    let c = &r.calibration[0];
    assert!((c.translation_error_mm.unwrap() - 10.0).abs() < 1e-6, "{c:?}");
    assert!(c.rotation_error_deg.unwrap() < 1e-6);
    let id = &r.identification;
    assert_eq!(id.wrong_links, Some(2), "HandLeft and SpineBase were linked wrongly");
    assert_eq!(id.decoys_linked, Some(1));
    assert_eq!(id.correct_links, Some(1), "only Head");
    let hl = id.links.iter().find(|l| l.sensor == "HandLeft").unwrap();
    assert_eq!(hl.first_correct_s, None);
    assert_eq!(hl.device.as_deref(), Some("right_hand"));
    assert_eq!(hl.truth.as_deref(), Some("left_hand"));
    let fu = &r.fusion;
    assert!((fu.mean_error_mm.unwrap() - 25.0).abs() < 1e-6);
    assert!((fu.p95_error_mm.unwrap() - 25.0).abs() < 1e-6);
}

#[test]
fn calibration_error_is_measured_at_the_centroid() {
    use super::calibration_error;
    let truth = Isometry3::new(Vector3::new(1.0, 0.5, -2.0), Vector3::new(0.1, 2.0, 0.0));
    let c = Vector3::new(0.3, 1.2, 0.4);
    // A rotation of 2° about an axis through the centroid: no translation error there.
    let c_ext = truth.inverse_transform_point(&c.into()).coords;
    let rot = Isometry3::rotation(Vector3::new(0.0, 2f64.to_radians(), 0.0));
    let about_c = Isometry3::translation(c_ext.x, c_ext.y, c_ext.z)
        * rot
        * Isometry3::translation(-c_ext.x, -c_ext.y, -c_ext.z);
    let (t, r) = calibration_error(&truth, &(truth * about_c), &c);
    assert!(t < 1e-12, "{t}");
    assert!((r.to_degrees() - 2.0).abs() < 1e-9);
    let (t, _) = calibration_error(&truth, &(truth * Isometry3::translation(0.0, 0.0, 0.02)), &c);
    assert!((t - 0.02).abs() < 1e-12);
}

#[test]
fn null_stages_report_null_fields() {
    let sim = sim();
    let r = sim.run(crate::pipeline::Stages::null(), &mut NoHooks);
    assert_eq!(r.identification.expected_links, 2);
    assert_eq!(r.identification.correct_links, None);
    assert_eq!(r.latency[0].estimated_ms, None);
    assert_eq!(r.calibration[0].state, None);
    assert_eq!(r.calibration[0].converged_s, None);
    assert_eq!(r.faults[0].detected_s, None);
    assert_eq!(r.fusion.mean_error_mm, None);
    let json: serde_json::Value = serde_json::from_str(&r.to_json()).unwrap();
    for key in ["identification", "latency", "calibration", "faults", "fusion", "timing"] {
        assert!(json.get(key).is_some(), "missing {key}");
    }
    assert!(json["fusion"]["mean_error_mm"].is_null());
}

/// `first_correct_s` counts from the first motion: a device still for 2 s, then turning at
/// 1 rad/s; a link committed at 3 s is first correct 1 s after the motion began, and a link
/// committed before anyone moved counts as 0.
#[test]
fn first_correct_is_measured_from_the_first_motion() {
    use super::*;
    use crate::pipeline::{Link, LinkState, Snapshot, StagePresence};
    use nalgebra::UnitQuaternion;
    let device = StreamId(0);
    let (late, early) = (StreamId(1), StreamId(2));
    let setup = EvalSetup {
        scenario: "first-motion".into(),
        seed: 1,
        duration_s: 4.0,
        devices: vec![EvalDevice { stream: device, name: "head".into() }],
        systems: vec![EvalSystem {
            id: SystemId(0),
            name: "cam".into(),
            kind: StreamKind::Pose,
            true_latency_ms: 0.0,
            move_events_s: vec![],
            reattach_events_s: vec![],
        }],
        sensors: [late, early]
            .iter()
            .map(|&s| EvalSensor {
                stream: s,
                system: SystemId(0),
                name: format!("s{}", s.0),
                decoy: false,
            })
            .collect(),
        working_centroid: Vector3::zeros(),
        translation_bound_m: 0.02,
        rotation_bound_rad: 0.02,
    };
    let mut ev = Evaluator::new(setup);
    let stages = StagePresence { identification: true, ..Default::default() };
    for k in 0..=360 {
        let t = k as f64 / 90.0;
        // Still (with capture-scale jitter well below the thresholds), then turning.
        let angle = if t < 2.0 { 1e-4 * (k % 2) as f64 } else { t - 2.0 };
        let pose = Isometry3::from_parts(
            nalgebra::Translation3::new(0.0005 * (k % 3) as f64, 1.6, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), angle),
        );
        let mut snap = Snapshot::empty(stages);
        let link = |s: StreamId, on: bool| Link {
            stream: s,
            device: on.then_some(device),
            state: if on { LinkState::Linked } else { LinkState::Candidate },
            score: 0.0,
            device_from_sensor: None,
        };
        snap.links = vec![link(late, t >= 3.0), link(early, t >= 1.0)];
        let truth = TruthFrame {
            time: crate::time::Timestamp::from_secs_f64(t),
            segments: vec![],
            stage_from_ext: vec![Isometry3::identity()],
            sensor_device: vec![Some(device), Some(device)],
            sensor_latest: vec![None, None],
            device_poses: vec![pose],
        };
        ev.observe(&snap, &truth);
    }
    let r = ev.finish(TimingReport::default());
    let motion = r.identification.first_motion_s.expect("the device moved");
    // 1 rad/s exceeds 0.2 rad/s over the 0.1 s baseline a few frames after 2 s.
    assert!(motion > 2.0 && motion < 2.2, "first motion at {motion} s");
    let l = |n: &str| r.identification.links.iter().find(|l| l.sensor == n).unwrap().clone();
    let late_fc = l("s1").first_correct_s.unwrap();
    assert!((late_fc - (3.0 - motion)).abs() < 0.02, "{late_fc}");
    assert_eq!(l("s2").first_correct_s, Some(0.0));
    assert_eq!(l("s1").device_first_motion_s, Some(motion), "one device: its motion is the first");
}

/// A jump is a step neither the true motion nor the joint's own previous step explains.
#[test]
fn a_jump_is_a_step_beyond_the_motion() {
    use super::jump_beyond_motion;
    let v = |x: f64, y: f64| Vector3::new(x, y, 0.0);
    // Following the truth, or coasting on while the truth turns: no jump.
    assert!(jump_beyond_motion(&v(0.03, 0.0), &v(0.03, 0.0), Some(&v(0.0, 0.0))) < 1e-12);
    assert!(jump_beyond_motion(&v(0.01, 0.0), &v(0.0, 0.08), Some(&v(0.01, 0.0))) < 1e-12);
    // A 50 mm snap on top of either is one.
    let j = jump_beyond_motion(&v(0.06, 0.0), &v(0.01, 0.0), Some(&v(0.01, 0.0)));
    assert!((j - 0.05).abs() < 1e-12, "{j}");
    // Without a previous step the truth alone is the reference.
    assert!((jump_beyond_motion(&v(0.02, 0.0), &v(0.0, 0.0), None) - 0.02).abs() < 1e-12);
}

/// The fusion's tracker assignments are reported per sensor against its true segment: when the
/// final one was made, the first right one, and the time spent on a wrong segment (a decoy has
/// no true segment, so any placement of it is wrong).
#[test]
fn tracker_assignments_are_scored_against_the_true_segment() {
    use super::*;
    use crate::pipeline::{Snapshot, StagePresence, TrackerAssignment};
    let (foot, decoy) = (StreamId(1), StreamId(2));
    let setup = EvalSetup {
        scenario: "assignments".into(),
        seed: 1,
        duration_s: 4.0,
        devices: vec![],
        systems: vec![EvalSystem {
            id: SystemId(0),
            name: "lighthouse".into(),
            kind: StreamKind::Pose,
            true_latency_ms: 0.0,
            move_events_s: vec![],
            reattach_events_s: vec![],
        }],
        sensors: [(foot, false), (decoy, true)]
            .iter()
            .map(|&(s, d)| EvalSensor {
                stream: s,
                system: SystemId(0),
                name: format!("s{}", s.0),
                decoy: d,
            })
            .collect(),
        working_centroid: Vector3::zeros(),
        translation_bound_m: 0.02,
        rotation_bound_rad: 0.02,
    };
    let mut ev = Evaluator::new(setup);
    let obs = |segment| SensorObservation {
        measured: Measurement::Position { position: Vector3::zeros(), cov: Default::default() },
        true_point_in_stage: Vector3::zeros(),
        true_point_now_in_stage: Vector3::zeros(),
        segment: Some(segment),
    };
    for k in 0..=360 {
        let t = k as f64 / 90.0;
        let mut snap = Snapshot::empty(StagePresence { fusion: true, ..Default::default() });
        // The foot first taken for a knee (1-1.5 s), then its foot; the decoy (worn by someone
        // else on their hips) placed on our hips for 2-2.5 s, then dropped.
        let foot_on = match t {
            t if t < 1.0 => None,
            t if t < 1.5 => Some(Segment::LeftLowerLeg),
            _ => Some(Segment::LeftFoot),
        };
        let decoy_on = (2.0..2.5).contains(&t).then_some(Segment::Hips);
        snap.assignments = [(foot, foot_on), (decoy, decoy_on)]
            .iter()
            .filter_map(|&(stream, s)| Some(TrackerAssignment { stream, segment: s? }))
            .collect();
        let truth = TruthFrame {
            time: crate::time::Timestamp::from_secs_f64(t),
            segments: vec![],
            stage_from_ext: vec![Isometry3::identity()],
            sensor_device: vec![None, None],
            sensor_latest: vec![Some(obs(Segment::LeftFoot)), Some(obs(Segment::Hips))],
            device_poses: vec![],
        };
        ev.observe(&snap, &truth);
    }
    let r = ev.finish(TimingReport::default());
    let a = |n: &str| r.fusion.assignments.iter().find(|a| a.sensor == n).unwrap().clone();
    let f = a("s1");
    assert_eq!(f.system, "lighthouse");
    assert_eq!(f.segment.as_deref(), Some("left_foot"));
    assert_eq!(f.truth.as_deref(), Some("left_foot"));
    assert!((f.assigned_s.unwrap() - 1.5).abs() < 0.02, "{:?}", f.assigned_s);
    assert!((f.first_right_s.unwrap() - 1.5).abs() < 0.02, "{:?}", f.first_right_s);
    assert!((f.wrong_s - 0.5).abs() < 0.03, "{}", f.wrong_s);
    let d = a("s2");
    assert_eq!((d.segment, d.truth, d.assigned_s, d.first_right_s), (None, None, None, None));
    assert!((d.wrong_s - 0.5).abs() < 0.03, "{}", d.wrong_s);
}
