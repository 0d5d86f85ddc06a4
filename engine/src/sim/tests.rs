//! The simulated truth is right: devices sit on their segments, external samples are the truth
//! moved by the base and delayed by the latency, decoys replay the clip at another time, noise
//! has the configured statistics, and a seed fixes everything.

use std::path::Path;

use nalgebra::Vector3;

use super::*;
use crate::scenario::Scenario;

fn scenario(extra_system: &str, runtime_noise: (f64, f64)) -> Scenario {
    let text = format!(
        r#"
name = "sim-check"
duration_s = 20.0
seed = 3

[motion]
source = "procedural"
procedural = "reach"

[runtime]
rate_hz = 90.0
position_noise_mm = {}
rotation_noise_deg = {}

[[runtime.devices]]
role = "head"
segment = "head"
offset = {{ translation = [0.0, 0.09, 0.11], rotation_deg = [10.0, 0.0, 0.0] }}
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
offset = {{ random_mm = 60.0, random_deg = 40.0 }}

{extra_system}
"#,
        runtime_noise.0, runtime_noise.1
    );
    Scenario::parse(&text, Path::new("sim-check.toml")).expect("valid scenario")
}

const EXACT_SYSTEM: &str = r#"
[[systems]]
name = "trk"
kind = "trackers"
rate_hz = 60.0
latency_ms = 30.0
base = { translation = [0.5, -1.0, 2.0], rotation_deg = [5.0, 120.0, -3.0] }
[[systems.sensors]]
name = "0"
segment = "left_hand"
offset = { random_mm = 40.0, random_deg = 60.0 }
[[systems.sensors]]
name = "decoy"
segment = "head"
attached = "none"
decoy_offset_s = 4.0
[[systems.events]]
at_s = 10.0
move_base = { translation = [0.05, 0.0, 0.0], rotation_deg = [0.0, 8.0, 0.0] }
"#;

#[test]
fn devices_are_their_segment_times_their_offset() {
    let sim = Simulation::new(&scenario(EXACT_SYSTEM, (0.0, 0.0)), 3).unwrap();
    let samples = sim.generate();
    let head = &sim.devices[0];
    let expected_offset =
        crate::math::pose_from_translation_euler_deg([0.0, 0.09, 0.11], [10.0, 0.0, 0.0]);
    assert!(
        (head.segment_from_device.to_homogeneous() - expected_offset.to_homogeneous()).norm()
            < 1e-12
    );
    let mut checked = 0;
    for s in samples.iter().filter(|s| s.sample.stream == head.stream).step_by(37) {
        let t = s.true_time.as_secs_f64();
        let want = sim.motion.segment_pose(Segment::Head, t) * expected_offset;
        let got = s.sample.value.as_pose();
        assert!((got.translation.vector - want.translation.vector).norm() < 1e-9);
        assert!(got.rotation.angle_to(&want.rotation) < 1e-6);
        assert_eq!(s.sample.arrival, s.true_time, "runtime samples arrive when true");
        assert_eq!(s.sample.source_time, Some(s.true_time));
        checked += 1;
    }
    assert!(checked > 40);
    // 90 Hz over 20 s.
    let n = samples.iter().filter(|s| s.sample.stream == head.stream).count();
    assert_eq!(n, 1801);
    // A random offset respects its bounds.
    let lh = &sim.devices[1].segment_from_device;
    assert!(lh.translation.vector.norm() <= 0.060 + 1e-12);
    assert!(lh.rotation.angle() <= 40f64.to_radians() + 1e-12);
}

#[test]
fn external_samples_are_truth_through_the_base_and_late_by_the_latency() {
    let sim = Simulation::new(&scenario(EXACT_SYSTEM, (0.0, 0.0)), 3).unwrap();
    let sys = &sim.systems[0];
    let base = crate::math::pose_from_translation_euler_deg([0.5, -1.0, 2.0], [5.0, 120.0, -3.0]);
    let delta = crate::math::pose_from_translation_euler_deg([0.05, 0.0, 0.0], [0.0, 8.0, 0.0]);
    let sensor = &sys.sensors[0];
    let mount = &sensor.mounts[0];
    let samples = sim.generate();
    let mut n = 0;
    let mut last_arrival = Timestamp(i64::MIN);
    for s in samples.iter().filter(|s| s.sample.stream == sensor.stream) {
        let t = s.true_time.as_secs_f64();
        let ext_from_stage = if t < 10.0 { base } else { (base.inverse() * delta).inverse() };
        let want = ext_from_stage
            * sim.motion.segment_pose(Segment::LeftHand, t)
            * mount.segment_from_sensor;
        let got = s.sample.value.as_pose();
        assert!((got.translation.vector - want.translation.vector).norm() < 1e-9, "at {t}");
        assert!(got.rotation.angle_to(&want.rotation) < 1e-6);
        assert_eq!((s.sample.arrival - s.true_time).nanos(), 30_000_000);
        assert!(s.sample.arrival > last_arrival, "arrival order within a stream");
        last_arrival = s.sample.arrival;
        assert_eq!(s.sample.source_time, None);
        n += 1;
    }
    assert!((1195..=1201).contains(&n), "60 Hz over 20 s, got {n}");
    // The whole run is sorted by arrival.
    assert!(samples.windows(2).all(|w| w[0].sample.arrival <= w[1].sample.arrival));
    // The truth the evaluator sees is the same base.
    assert!(
        (sys.stage_from_ext(5.0).to_homogeneous() - base.inverse().to_homogeneous()).norm() < 1e-12
    );
}

#[test]
fn a_decoy_is_the_clip_at_another_time() {
    let sim = Simulation::new(&scenario(EXACT_SYSTEM, (0.0, 0.0)), 3).unwrap();
    let sys = &sim.systems[0];
    let decoy = &sys.sensors[1];
    assert!(sim.true_device_of(decoy, 1.0).is_none());
    let samples = sim.generate();
    for s in samples.iter().filter(|s| s.sample.stream == decoy.stream).step_by(50) {
        let t = s.true_time.as_secs_f64();
        let stage = sys.stage_from_ext(t) * s.sample.value.as_pose();
        let other = sim.motion.segment_pose(Segment::Head, t + 4.0);
        let d = stage.translation.vector - other.translation.vector;
        assert!((d - Vector3::new(1.5, 0.0, 0.0)).norm() < 1e-9, "second person 1.5 m aside");
        assert!(stage.rotation.angle_to(&other.rotation) < 1e-6);
    }
}

#[test]
fn noise_matches_the_configured_deviations() {
    let system = r#"
[[systems]]
name = "noisy"
kind = "skeleton"
rate_hz = 100.0
latency_ms = 50.0
jitter_ms = 4.0
position_noise_mm = 10.0
rotation_noise_deg = 2.0
base = { random = true }
[[systems.sensors]]
name = "Hand"
segment = "left_hand"
"#;
    let sim = Simulation::new(&scenario(system, (0.5, 0.1)), 3).unwrap();
    let samples = sim.generate();
    let ext = sim.systems[0].sensors[0].stream;
    let (mut pos, mut rot, mut lat) = (Vec::new(), Vec::new(), Vec::new());
    for s in samples.iter().filter(|s| s.sample.stream == ext) {
        let got = s.sample.value.as_pose();
        let d = got.translation.vector - s.truth.translation.vector;
        pos.extend_from_slice(&[d.x, d.y, d.z]);
        rot.push(got.rotation.angle_to(&s.truth.rotation));
        lat.push((s.sample.arrival - s.true_time).as_millis_f64());
    }
    let n = pos.len() as f64;
    let sd = (pos.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
    assert!((sd - 0.010).abs() < 0.010 * 0.05, "position sd {sd}");
    let rms = (rot.iter().map(|x| x * x).sum::<f64>() / rot.len() as f64).sqrt();
    assert!((rms.to_degrees() - 2.0).abs() < 0.1, "rotation rms {}", rms.to_degrees());
    let m = lat.iter().sum::<f64>() / lat.len() as f64;
    let jsd = (lat.iter().map(|x| (x - m).powi(2)).sum::<f64>() / lat.len() as f64).sqrt();
    assert!((m - 50.0).abs() < 0.3, "mean delay {m}");
    assert!((jsd - 4.0).abs() < 0.3, "jitter sd {jsd}");
    // Runtime noise too.
    let head = sim.devices[0].stream;
    let hp: Vec<f64> = samples
        .iter()
        .filter(|s| s.sample.stream == head)
        .flat_map(|s| {
            let d = s.sample.value.as_pose().translation.vector - s.truth.translation.vector;
            [d.x, d.y, d.z]
        })
        .collect();
    let hsd = (hp.iter().map(|x| x * x).sum::<f64>() / hp.len() as f64).sqrt();
    assert!((hsd - 0.0005).abs() < 0.0005 * 0.05, "runtime position sd {hsd}");
}

#[test]
fn the_same_seed_gives_the_same_run_and_another_seed_another() {
    let sc = scenario(EXACT_SYSTEM, (0.5, 0.1));
    let a = Simulation::new(&sc, 11).unwrap().generate();
    let b = Simulation::new(&sc, 11).unwrap().generate();
    let c = Simulation::new(&sc, 12).unwrap().generate();
    assert_eq!(a.len(), b.len());
    assert!(a.iter().zip(b.iter()).all(|(x, y)| x.sample == y.sample));
    assert!(a.iter().zip(c.iter()).any(|(x, y)| x.sample != y.sample));
}

#[test]
fn dropouts_stop_and_reattach_change_the_streams() {
    let system = r#"
[[systems]]
name = "cam"
kind = "positions"
rate_hz = 30.0
latency_ms = 10.0
position_noise_mm = 1.0
dropout = { rate_per_min = 30.0, mean_duration_s = 0.5 }
base = { random = true }
[[systems.sensors]]
name = "A"
segment = "left_hand"
[[systems.sensors]]
name = "B"
segment = "hips"
[[systems.events]]
at_s = 8.0
reattach = { sensor = "B", segment = "head" }
[[systems.events]]
at_s = 15.0
stop = true
"#;
    let sim = Simulation::new(&scenario(system, (0.5, 0.1)), 3).unwrap();
    let sys = &sim.systems[0];
    let samples = sim.generate();
    let a = sys.sensors[0].stream;
    let got: Vec<&SimSample> = samples.iter().filter(|s| s.sample.stream == a).collect();
    // Stopped at 15 s: nothing true after that.
    assert!(got.iter().all(|s| s.true_time.as_secs_f64() < 15.0));
    // Gaps: fewer samples than 30 Hz × 15 s, and the longest gap is longer than a frame.
    assert!(got.len() < 450, "{}", got.len());
    let longest =
        got.windows(2).map(|w| (w[1].true_time - w[0].true_time).as_secs_f64()).fold(0.0, f64::max);
    assert!(longest > 0.1, "longest gap {longest}");
    assert!(matches!(got[0].sample.value, crate::stream::Measurement::Position { .. }));
    // Reattached: B follows the hips, then the head (a device), so its true device changes.
    let b = &sys.sensors[1];
    assert!(sim.true_device_of(b, 7.9).is_none());
    assert_eq!(sim.true_device_of(b, 8.1).map(|d| d.stream), Some(sim.devices[0].stream));
}
