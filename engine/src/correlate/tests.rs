//! Correlation on simulated users: the shared scenarios, a still user, a latency change.

use std::path::Path;

use crate::eval::Report;
use crate::pipeline::{Engine, EngineConfig, LinkState, Stages};
use crate::scenario::Scenario;
use crate::sim::{NoHooks, Simulation};
use crate::time::{Duration, Timestamp};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/scenarios");

fn run_shared(name: &str, seed: u64) -> Report {
    let sc = Scenario::load(&Path::new(SHARED).join(name)).expect("shared scenario loads");
    let sim = Simulation::new(&sc, seed).expect("simulation");
    sim.run(Stages::standard(), &mut NoHooks)
}

/// A scenario written here, as if it were a file among the shared scenarios (for clip paths).
fn scenario(text: &str) -> Scenario {
    Scenario::parse(text, &Path::new(SHARED).join("correlate-test.toml")).expect("valid scenario")
}

/// The shared scenarios on two seeds: nothing wrong is ever linked, every expected link of the
/// tracker scenarios is found, and latency is sub-millisecond for the ≥ 90 Hz tracker systems
/// and within 3 ms for the 30 Hz skeletons. (The full 20-seed sweep with every number is the
/// `correlation_sweep` example; see the README's "Correlation" section.)
#[test]
fn shared_scenarios_link_nothing_wrong_and_estimate_latency() {
    for seed in [1, 2] {
        for name in [
            "headset-and-lighthouse-trackers.toml",
            "tracker-moved-and-decoys.toml",
            "kinect-skeleton.toml",
            "kinect-bumped.toml",
            "imu-suit.toml",
        ] {
            let r = run_shared(name, seed);
            let id = &r.identification;
            assert_eq!(id.wrong_links, Some(0), "{name} seed {seed}: {id:?}");
            assert_eq!(id.decoys_linked, Some(0), "{name} seed {seed}: {id:?}");
            if name.contains("tracker") || name == "kinect-skeleton.toml" {
                assert_eq!(id.correct_links, Some(id.expected_links), "{name} seed {seed}: {id:?}");
            }
            for l in &r.latency {
                let bound = match name {
                    n if n.contains("kinect") => 3.0,
                    "imu-suit.toml" => 10.0,
                    _ => 1.0,
                };
                let err = l.error_ms.expect("latency estimated");
                assert!(err <= bound, "{name} seed {seed}: latency error {err} ms");
            }
        }
    }
}

/// Issue 3: a 6DoF tracker on a slowly turning head links within 2 s of the first motion. Once
/// the hand's link gives the lighthouse base, the head is a constant-X test, whose samples are
/// taken (and were kept before the base) at the known-base step of 1°, not only at the 5° steps
/// an AX = YB fit needs: it was 2.1 s (lighthouse) and 2.4 s (moved tracker) with 5° steps only.
#[test]
fn a_six_dof_head_links_within_two_seconds() {
    for name in ["headset-and-lighthouse-trackers.toml", "tracker-moved-and-decoys.toml"] {
        let r = run_shared(name, 1);
        let head: Vec<_> =
            r.identification.links.iter().filter(|l| l.truth.as_deref() == Some("head")).collect();
        assert!(!head.is_empty(), "{name}: no head tracker");
        for l in head {
            let t = l.first_correct_s;
            assert!(t.is_some_and(|t| t <= 2.0), "{name}: head linked after {t:?} s");
        }
    }
}

/// After the reattach of `tracker-moved-and-decoys.toml` (tracker 1 from the left hand to the
/// right hand at 20 s) the old link is dropped within a second and the new one made quickly.
#[test]
fn a_moved_tracker_is_dropped_and_found_again() {
    // Seed 4: the head's link had been dropped as a moved sensor after the relink (the relinked
    // tracker's brand-new link counted as one that kept fitting).
    for seed in [1, 4] {
        moved_tracker_run(seed);
    }
}

fn moved_tracker_run(seed: u64) {
    let sc = Scenario::load(&Path::new(SHARED).join("tracker-moved-and-decoys.toml")).unwrap();
    let sim = Simulation::new(&sc, seed).unwrap();
    let mut engine = Engine::new(EngineConfig::default(), Stages::standard());
    sim.register(&mut engine);
    let tracker = sim.systems[0].sensors.iter().find(|s| s.name == "1").unwrap().stream;
    let left = sim.devices.iter().find(|d| d.name == "left_hand").unwrap().stream;
    let right = sim.devices.iter().find(|d| d.name == "right_hand").unwrap().stream;
    let head_tracker = sim.systems[0].sensors.iter().find(|s| s.name == "0").unwrap().stream;
    let head = sim.devices.iter().find(|d| d.name == "head").unwrap().stream;
    let samples = sim.generate();
    let (mut next, mut dropped, mut relinked) = (0, None, None);
    for k in 0..=(30.0 * sim.runtime_rate_hz) as usize {
        let now = Timestamp::from_secs_f64(k as f64 / sim.runtime_rate_hz);
        while next < samples.len() && samples[next].sample.arrival <= now {
            let _ = engine.push(samples[next].sample);
            next += 1;
        }
        let t = now.as_secs_f64();
        let snap = engine.step(now);
        let link = snap.link_of(tracker).and_then(|l| l.linked_device());
        if t > 15.0 {
            let head_link = snap.link_of(head_tracker).and_then(|l| l.linked_device());
            assert_eq!(head_link, Some(head), "seed {seed}: the head tracker's link kept at {t}");
        }
        if t > 20.0 && dropped.is_none() && link != Some(left) {
            dropped = Some(t - 20.0);
        }
        if t > 20.0 && relinked.is_none() && link == Some(right) {
            relinked = Some(t - 20.0);
        }
        if t > 15.0 && t < 20.0 {
            assert_eq!(link, Some(left), "linked before the move at {t}");
        }
    }
    // Tracker 0's link keeps fitting while tracker 1's is stale at every sample: a moved
    // sensor, not the base, so its old link goes within a second, not when its forgotten
    // evidence runs out (1.8-2.0 s).
    assert!(dropped.is_some_and(|d| d <= 1.0), "seed {seed}: old link dropped after {dropped:?} s");
    assert!(relinked.is_some_and(|d| d <= 3.0), "seed {seed}: new link after {relinked:?} s");
}

/// A still user (procedural idle: less than a centimetre and a degree) for ten minutes, with a
/// noisy skeleton tracker and trackers on the body: no link at all, ever.
#[test]
fn a_still_user_for_ten_minutes_links_nothing() {
    let sc = scenario(
        r#"
name = "idle-soak"
duration_s = 600.0
seed = 1
[motion]
source = "procedural"
procedural = "idle"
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
offset = { random_mm = 60.0, random_deg = 40.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[systems]]
name = "kinect"
kind = "skeleton"
rate_hz = 30.0
latency_ms = 60.0
jitter_ms = 3.0
position_noise_mm = 15.0
rotation_noise_deg = 3.0
base = { random = true }
[[systems.sensors]]
name = "HandLeft"
segment = "left_hand"
[[systems.sensors]]
name = "Head"
segment = "head"
[[systems]]
name = "trackers"
kind = "trackers"
rate_hz = 90.0
latency_ms = 20.0
jitter_ms = 1.0
position_noise_mm = 1.0
rotation_noise_deg = 0.3
base = { random = true }
[[systems.sensors]]
name = "0"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 90.0 }
[[systems.sensors]]
name = "1"
segment = "hips"
"#,
    );
    let sim = Simulation::new(&sc, 1).unwrap();
    let mut engine = Engine::new(EngineConfig::default(), Stages::standard());
    sim.register(&mut engine);
    let samples = sim.generate();
    let mut next = 0;
    for k in 0..=(sim.duration_s * sim.runtime_rate_hz) as usize {
        let now = Timestamp::from_secs_f64(k as f64 / sim.runtime_rate_hz);
        while next < samples.len() && samples[next].sample.arrival <= now {
            let _ = engine.push(samples[next].sample);
            next += 1;
        }
        let snap = engine.step(now);
        for l in &snap.links {
            assert_ne!(l.state, LinkState::Linked, "{now}: {l:?}");
        }
    }
}

/// A latency that changes mid-run (the source's pipeline got 30 ms slower at 20 s) is followed
/// within 10 s, to within a millisecond.
#[test]
fn a_changed_latency_is_followed_within_ten_seconds() {
    let sc = scenario(
        r#"
name = "latency-step"
duration_s = 40.0
seed = 5
[motion]
source = "bvh"
path = "../data/motion/cmu_01_01.bvh"
units_to_m = 0.0564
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
offset = { random_mm = 60.0, random_deg = 40.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[systems]]
name = "trackers"
kind = "trackers"
rate_hz = 60.0
latency_ms = 20.0
jitter_ms = 1.0
position_noise_mm = 1.0
rotation_noise_deg = 0.3
base = { random = true }
[[systems.sensors]]
name = "0"
segment = "left_hand"
offset = { random_mm = 60.0, random_deg = 90.0 }
[[systems.sensors]]
name = "1"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 90.0 }
"#,
    );
    let sim = Simulation::new(&sc, 5).unwrap();
    let step_at = Timestamp::from_secs_f64(20.0);
    let extra = Duration::from_millis(30);
    let mut samples = sim.generate();
    for s in &mut samples {
        if s.sample.source_time.is_none() && s.true_time >= step_at {
            s.sample.arrival += extra;
        }
    }
    samples.sort_by_key(|s| (s.sample.arrival, s.sample.stream));
    let mut engine = Engine::new(EngineConfig::default(), Stages::standard());
    sim.register(&mut engine);
    let mut next = 0;
    let mut errors = Vec::new();
    for k in 0..=(sim.duration_s * sim.runtime_rate_hz) as usize {
        let now = Timestamp::from_secs_f64(k as f64 / sim.runtime_rate_hz);
        while next < samples.len() && samples[next].sample.arrival <= now {
            let _ = engine.push(samples[next].sample);
            next += 1;
        }
        let snap = engine.step(now);
        let t = now.as_secs_f64();
        let truth = if now < step_at + Duration::from_millis(20) { 20.0 } else { 50.0 };
        if let Some(l) = snap.latency.first() {
            errors.push((t, (l.latency.as_millis_f64() - truth).abs()));
        }
    }
    let worst = |a: f64, b: f64| {
        errors.iter().filter(|e| e.0 >= a && e.0 <= b).map(|e| e.1).fold(0.0, f64::max)
    };
    let trace: Vec<String> =
        errors.iter().step_by(45).map(|e| format!("{:.1}:{:.2}", e.0, e.1)).collect();
    eprintln!("{}", trace.join(" "));
    assert!(worst(12.0, 20.0) <= 1.0, "before the change: {}", worst(12.0, 20.0));
    assert!(worst(30.0, 40.0) <= 1.0, "10 s after the change: {}", worst(30.0, 40.0));
}

/// A 30 Hz depth-camera skeleton with 3° of rotation noise on a gentle procedural reach (the
/// demo's kind of user), its latency halfway between two 10 ms grid steps: the latency is found
/// to a few ms, not snapped to a grid step (the lag curve is accumulated alike at every lag and
/// refined off the grid, and the hands' `‖v‖` curves, less noisy here than their `‖ω‖`, carry
/// most of the weight). The error is averaged over seeds: each seed's is a draw of the noise
/// (claimed sigma 4-6 ms), the snapping was a bias of 5-10 ms on most of them.
#[test]
fn a_noisy_skeleton_on_gentle_motion_gives_the_latency_off_the_grid() {
    let text = r#"
name = "reach-skeleton"
duration_s = 30.0
seed = 1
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
offset = { random_mm = 60.0, random_deg = 40.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[systems]]
name = "camera"
kind = "skeleton"
rate_hz = 30.0
latency_ms = 55.0
jitter_ms = 3.0
position_noise_mm = 15.0
rotation_noise_deg = 3.0
base = { random = true }
[[systems.sensors]]
name = "Head"
segment = "head"
[[systems.sensors]]
name = "ElbowLeft"
segment = "left_lower_arm"
[[systems.sensors]]
name = "HandLeft"
segment = "left_hand"
[[systems.sensors]]
name = "HandRight"
segment = "right_hand"
"#;
    let reports = run_text(text, &[1, 2, 3, 4, 5, 6, 7, 8]);
    let mut errors = Vec::new();
    for r in &reports {
        assert_eq!(r.identification.wrong_links, Some(0), "seed {}", r.seed);
        errors.push(r.latency[0].error_ms.expect("latency estimated"));
    }
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    assert!(mean <= 3.0, "mean latency error {mean} ms ({errors:?})");
}

/// Runs a scenario written here on a few seeds and returns the reports.
fn run_text(text: &str, seeds: &[u64]) -> Vec<Report> {
    let sc = scenario(text);
    seeds
        .iter()
        .map(|&seed| Simulation::new(&sc, seed).unwrap().run(Stages::standard(), &mut NoHooks))
        .collect()
}

fn first_correct(r: &Report, sensor: &str) -> Option<f64> {
    r.identification.links.iter().find(|l| l.sensor == sensor).and_then(|l| l.first_correct_s)
}

/// 6DoF trackers on both hands at 60 Hz on a clip none of the shared scenarios uses for
/// trackers (a hop), and one on the hips.
const TRACKERS_60HZ: &str = r#"
name = "hop-trackers"
duration_s = 12.0
seed = 1
[motion]
source = "bvh"
path = "../data/motion/cmu_131_03.bvh"
units_to_m = 1.0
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
offset = { random_mm = 60.0, random_deg = 40.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[systems]]
name = "trackers"
kind = "trackers"
rate_hz = 60.0
latency_ms = 35.0
jitter_ms = 1.0
position_noise_mm = 1.0
rotation_noise_deg = 0.3
base = { random = true }
[[systems.sensors]]
name = "0"
segment = "left_hand"
offset = { random_mm = 60.0, random_deg = 90.0 }
[[systems.sensors]]
name = "1"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 90.0 }
[[systems.sensors]]
name = "2"
segment = "hips"
"#;

/// Samples that arrive before the system's latency is known are kept and scored once it is:
/// 6DoF trackers on both hands, at 60 Hz on a clip none of the shared scenarios uses for
/// trackers (a hop), are linked within 2 s of the first motion.
#[test]
fn trackers_link_within_two_seconds_of_the_first_motion() {
    let reports = run_text(TRACKERS_60HZ, &[1, 2, 3]);
    for r in &reports {
        let id = &r.identification;
        assert_eq!(id.wrong_links, Some(0), "seed {}: {id:?}", r.seed);
        for s in ["0", "1"] {
            let fc = first_correct(r, s);
            assert!(fc.is_some_and(|t| t <= 2.0), "seed {} tracker {s}: {fc:?}", r.seed);
        }
    }
}

/// A 30 Hz skeleton head whose rotation says little (a walking user's head turns a few
/// degrees, under 3° of noise) is found from its position (the body translates a lot), and
/// the neighbouring joints that translate with it (Neck, SpineShoulder) are never linked in
/// its place: a commit needs a likelihood ratio over them on equal data.
#[test]
fn a_skeleton_head_is_found_by_position_and_never_confused_with_the_neck() {
    let reports = run_text(
        r#"
name = "walking-head"
duration_s = 40.0
seed = 1
[motion]
source = "bvh"
path = "../data/motion/cmu_131_03.bvh"
units_to_m = 1.0
[runtime]
rate_hz = 90.0
position_noise_mm = 0.5
rotation_noise_deg = 0.1
[[runtime.devices]]
role = "head"
segment = "head"
offset = { translation = [0.0, 0.09, 0.11], rotation_deg = [0.0, 0.0, 0.0] }
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[systems]]
name = "camera"
kind = "skeleton"
rate_hz = 30.0
latency_ms = 45.0
jitter_ms = 2.0
position_noise_mm = 12.0
rotation_noise_deg = 3.0
base = { random = true }
[[systems.sensors]]
name = "Head"
segment = "head"
[[systems.sensors]]
name = "Neck"
segment = "neck"
[[systems.sensors]]
name = "SpineShoulder"
segment = "chest"
[[systems.sensors]]
name = "SpineBase"
segment = "hips"
[[systems.sensors]]
name = "HandLeft"
segment = "left_hand"
[[systems.sensors]]
name = "ElbowLeft"
segment = "left_lower_arm"
"#,
        &[1, 2, 3, 4],
    );
    for r in &reports {
        let id = &r.identification;
        assert_eq!(id.wrong_links, Some(0), "seed {}: {id:?}", r.seed);
        assert!(first_correct(r, "Head").is_some(), "seed {}: {id:?}", r.seed);
    }
}

/// Hands and elbows of a 30 Hz camera whose base is bumped at 20 s (8° and 6 cm).
const BUMPED_ELBOWS: &str = r#"
name = "bumped-elbows"
duration_s = 40.0
seed = 1
[motion]
source = "bvh"
path = "../data/motion/cmu_01_01.bvh"
units_to_m = 0.0564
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
offset = { random_mm = 60.0, random_deg = 40.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[systems]]
name = "camera"
kind = "skeleton"
rate_hz = 30.0
latency_ms = 70.0
jitter_ms = 3.0
position_noise_mm = 18.0
rotation_noise_deg = 3.0
base = { random = true }
[[systems.sensors]]
name = "HandLeft"
segment = "left_hand"
[[systems.sensors]]
name = "HandRight"
segment = "right_hand"
[[systems.sensors]]
name = "ElbowLeft"
segment = "left_lower_arm"
[[systems.sensors]]
name = "ElbowRight"
segment = "right_lower_arm"
[[systems.sensors]]
name = "KneeLeft"
segment = "left_lower_leg"
[[systems.events]]
at_s = 20.0
move_base = { translation = [0.0, 0.0, 0.06], rotation_deg = [0.0, -8.0, 0.0] }
"#;

/// A bumped camera (base moved by 8° and 6 cm at 20 s) makes every link's fit stale at once:
/// the system restarts all its pairs together and holds its links, so a neighbour joint with a
/// fresher fit (an elbow next to the hand) never takes a hand's device, and the hands stay
/// linked.
#[test]
fn a_bumped_base_restarts_its_pairs_together_and_links_no_neighbour() {
    let reports = run_text(BUMPED_ELBOWS, &[1, 2, 3]);
    for r in &reports {
        let id = &r.identification;
        assert_eq!(id.wrong_links, Some(0), "seed {}: {id:?}", r.seed);
        assert_eq!(id.correct_links, Some(2), "seed {}: {id:?}", r.seed);
    }
}

/// A bump that hardly shows in the residuals of the informative steps: `kinect-bumped` seed 13
/// (8° and 5 cm under 3° and 15 mm of noise) left the rotation residual means at 3-5.7 against
/// the stale threshold 6, and each link's positions showed it only at that link's next 5 cm
/// step, so the hands and the head went stale 0.5-0.6 s apart and two of the three links were
/// lost. The links' residuals at every sample, averaged as vectors, show the common shift within
/// a few samples on every link, and the base move restarts the system together.
#[test]
fn a_bump_under_the_noise_keeps_every_link() {
    let r = run_shared("kinect-bumped.toml", 13);
    let id = &r.identification;
    assert_eq!(id.wrong_links, Some(0), "{id:?}");
    assert_eq!(id.correct_links, Some(id.expected_links), "{id:?}");
}

/// A bumped base is not taken for moved sensors: on the bumped-elbows scene, with the bump a
/// rotation alone and a smaller one (5°, no translation), no link is dropped on its own
/// (every link goes stale together, or none does) and nothing wrong is linked.
#[test]
fn a_small_pure_rotation_bump_drops_no_link_as_a_moved_sensor() {
    let text = BUMPED_ELBOWS.replace(
        "move_base = { translation = [0.0, 0.0, 0.06], rotation_deg = [0.0, -8.0, 0.0] }",
        "move_base = { rotation_deg = [0.0, 5.0, 0.0] }",
    );
    for r in run_text(&text, &[4, 5, 6]) {
        let id = &r.identification;
        assert_eq!(id.wrong_links, Some(0), "seed {}: {id:?}", r.seed);
        assert_eq!(id.correct_links, Some(2), "seed {}: {id:?}", r.seed);
    }
}

/// Drifting yaw does not bias the latency: `‖ω‖` from `R(t−h)ᵀ R(t+h)` is the angular speed
/// in the sensor's own frame, which a yaw drift about gravity (3°/min here, 0.05°/s) changes by
/// nothing measurable. With one orientation-only IMU rigidly on a hand, among suit sensors on
/// the neighbouring segments, the latency is sub-millisecond (the shared `imu-suit` scenario
/// has no sensor on any device, so only neighbours, whose `‖ω‖` leads or lags the devices' by
/// the body's own dynamics, can tell its latency).
#[test]
fn a_drifting_imu_on_a_hand_gives_the_latency() {
    let reports = run_text(
        r#"
# An IMU suit (SlimeVR / mocopi class): orientation only, one sensor per segment, drifting in
# yaw, fused with the headset and controllers into a full-body skeleton.
name = "imu-hand"
duration_s = 40.0
seed = 4

[motion]
source = "bvh"
path = "../data/motion/cmu_131_02.bvh"
units_to_m = 1.0

[runtime]
rate_hz = 90.0
position_noise_mm = 0.5
rotation_noise_deg = 0.1

[[runtime.devices]]
role = "head"
segment = "head"
offset = { translation = [0.0, 0.09, 0.11], rotation_deg = [0.0, 0.0, 0.0] }
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }

[[systems]]
name = "imu-hand"
kind = "orientations"
rate_hz = 100.0
latency_ms = 12.0
jitter_ms = 2.0
rotation_noise_deg = 1.0
drift_deg_per_min = 3.0
base = { random = true }

[[systems.sensors]]
name = "chest"
segment = "chest"
offset = { random_deg = 20.0 }
[[systems.sensors]]
name = "waist"
segment = "hips"
offset = { random_deg = 20.0 }
[[systems.sensors]]
name = "left_thigh"
segment = "left_upper_leg"
offset = { random_deg = 20.0 }
[[systems.sensors]]
name = "left_shin"
segment = "left_lower_leg"
offset = { random_deg = 20.0 }
[[systems.sensors]]
name = "left_foot"
segment = "left_foot"
offset = { random_deg = 20.0 }
[[systems.sensors]]
name = "right_thigh"
segment = "right_upper_leg"
offset = { random_deg = 20.0 }
[[systems.sensors]]
name = "right_shin"
segment = "right_lower_leg"
offset = { random_deg = 20.0 }
[[systems.sensors]]
name = "right_foot"
segment = "right_foot"
offset = { random_deg = 20.0 }
[[systems.sensors]]
name = "left_upper_arm"
segment = "left_upper_arm"
offset = { random_deg = 20.0 }
[[systems.sensors]]
name = "right_upper_arm"
segment = "right_upper_arm"
offset = { random_deg = 20.0 }

[[systems.sensors]]
name = "left_wrist"
segment = "left_hand"
offset = { random_deg = 20.0 }
"#,
        &[1, 2],
    );
    for r in &reports {
        let id = &r.identification;
        assert_eq!(id.wrong_links, Some(0), "seed {}: {id:?}", r.seed);
        assert!(first_correct(r, "left_wrist").is_some(), "seed {}: {id:?}", r.seed);
        let err = r.latency[0].error_ms.expect("latency estimated");
        assert!(err <= 1.5, "seed {}: latency error {err} ms", r.seed);
    }
}

/// The shared suit on two other clips where an arm turned with its hand for a stretch: the
/// upper arm's rotation-only evidence against the controller then reached the commit margin on
/// its 8 samples (cmu_131_01 seed 2, cmu_131_03 seed 3: `right_upper_arm` linked to the right
/// hand for a moment). The name prior (`name_prior_nats`: the suit itself says the sensor is on
/// the upper arm) asks that much more evidence of it, which such a stretch does not give.
#[test]
fn a_suits_upper_arm_is_not_linked_to_its_controller_while_the_arm_turns_rigidly() {
    let text = std::fs::read_to_string(Path::new(SHARED).join("imu-suit.toml")).unwrap();
    for (clip, seed) in [("cmu_131_01", 2), ("cmu_131_03", 3)] {
        let text = text.replace("cmu_131_02.bvh", &format!("{clip}.bvh"));
        assert!(text.contains(clip));
        let r = run_text(&text, &[seed]).remove(0);
        let id = &r.identification;
        assert_eq!(id.wrong_links, Some(0), "{clip} seed {seed}: {id:?}");
    }
}

/// The kinect-skeleton setup with a headset only (no controllers): its clip loops twice, each a
/// teleport of the user that the headset and the Kinect both see. A stream sample whose device
/// time falls near the device's jump cannot be paired with the device's pose there (which side
/// of the jump it was true on is known only to the latency's error): one such sample had cost
/// the Head its link at 46.6 s on seed 1, and the Neck took the headset. Now nothing wrong is
/// ever linked and the Head keeps its link.
#[test]
fn a_headset_jump_costs_a_rigid_link_nothing() {
    let text = std::fs::read_to_string(Path::new(SHARED).join("kinect-skeleton.toml")).unwrap();
    let (a, b) = (
        text.find("[[runtime.devices]]\nrole = \"left_hand\"").unwrap(),
        text.find("[[systems]]").unwrap(),
    );
    let text = format!("{}{}", &text[..a], &text[b..]);
    let r = run_text(&text, &[1]).remove(0);
    let id = &r.identification;
    assert_eq!(id.wrong_links, Some(0), "{id:?}");
    let head = id.links.iter().find(|l| l.sensor == "Head").expect("Head linked");
    assert!(head.correct_fraction.is_some_and(|f| f > 0.95), "{head:?}");
}

/// The prior is not a veto: an IMU on the hand that its suit names for the elbow
/// (`left_elbow`, a strap on the wrong body part) is still linked to the controller, on a
/// little more data (2.2 s on seeds 1-2; as `left_wrist` it is linked sooner).
#[test]
fn a_mislabelled_imu_on_a_hand_is_still_linked() {
    let text = std::fs::read_to_string(Path::new(SHARED).join("imu-suit.toml")).unwrap()
        + r#"
[[systems.sensors]]
name = "left_elbow"
segment = "left_hand"
offset = { random_deg = 20.0 }
"#;
    for r in run_text(&text, &[1, 2]) {
        let id = &r.identification;
        assert_eq!(id.wrong_links, Some(0), "seed {}: {id:?}", r.seed);
        let t = first_correct(&r, "left_elbow");
        assert!(t.is_some_and(|t| t < 10.0), "seed {}: {id:?}", r.seed);
    }
}

/// Once a hand tracker is linked, its fit gives the system's base, and a head tracker of the
/// same system (on a head that turns mostly about one axis) is tested for a constant offset
/// alone: at 60 Hz on the hop clip it links within 3.5 s of the first motion (its own AX = YB
/// fit, which waits for 5° of rotation about a second axis, took 4 s or more), while a decoy on
/// a second person's head and a tracker on the hips, beside it, are never linked.
#[test]
fn a_known_base_links_a_head_tracker_that_turns_about_one_axis() {
    let text = include_str!("../../tests/data/scenarios/hop-head-tracker.toml");
    for r in &run_text(text, &[1, 2, 3]) {
        let id = &r.identification;
        let wrong = (id.wrong_links, id.decoys_linked);
        assert_eq!(wrong, (Some(0), Some(0)), "seed {}: {id:?}", r.seed);
        let fc = first_correct(r, "head");
        assert!(fc.is_some_and(|t| t <= 3.5), "seed {} head: {fc:?}", r.seed);
    }
}

/// The system's latency estimate, except that until `until` it is reported `off` short of the
/// truth with a frame-scale sigma: a first estimate from a few windows that is wrong while
/// claiming to be good.
struct EarlyLatencyOff {
    inner: crate::correlate::LatencyTracker,
    until: Timestamp,
    truth: Duration,
    off: Duration,
}

impl crate::pipeline::LatencyStage for EarlyLatencyOff {
    fn step(
        &mut self,
        ctx: &crate::pipeline::StepContext<'_>,
    ) -> Vec<crate::pipeline::LatencyEstimate> {
        let mut v = self.inner.step(ctx);
        if ctx.now < self.until {
            for e in &mut v {
                e.latency = self.truth - self.off;
                e.sigma = Duration::from_millis(5);
                e.state = crate::pipeline::EstimateState::Tentative;
            }
        }
        v
    }
}

/// Samples fed to the pairs at a first latency estimate 40 ms off (claiming 5 ms) are fed
/// again once the estimate moves away from it, before anything is linked: with hand trackers
/// at 60 Hz the links come within 0.6 s of the right latency, as if it had been known from
/// the start; without feeding them again the pairs have to start over from the samples after
/// it.
#[test]
fn samples_fed_at_a_wrong_first_latency_are_fed_again() {
    let sc = scenario(&TRACKERS_60HZ.replace("latency_ms = 35.0", "latency_ms = 50.0"));
    let until = 2.5;
    let run = |refeed_sigmas: f64, seed: u64| {
        let cfg = crate::correlate::CorrelationConfig { refeed_sigmas, ..Default::default() };
        let (latency, identification) = crate::correlate::correlation_stages(cfg);
        let mut stages = Stages::standard();
        stages.latency = Box::new(EarlyLatencyOff {
            inner: latency,
            until: Timestamp::from_secs_f64(until),
            truth: Duration::from_millis(50),
            off: Duration::from_millis(40),
        });
        stages.identification = Box::new(identification);
        Simulation::new(&sc, seed).unwrap().run(stages, &mut NoHooks)
    };
    for seed in [1, 2, 3] {
        let with = run(3.0, seed);
        let without = run(f64::INFINITY, seed);
        for r in [&with, &without] {
            assert_eq!(
                r.identification.wrong_links,
                Some(0),
                "seed {seed}: {:?}",
                r.identification
            );
        }
        for s in ["0", "1"] {
            let (a, b) = (first_correct(&with, s), first_correct(&without, s));
            eprintln!("seed {seed} tracker {s}: fed again {a:?}, not {b:?}");
            let motion = with.identification.first_motion_s.unwrap_or(0.0);
            assert!(
                a.is_some_and(|t| t + motion <= until + 0.6),
                "seed {seed} tracker {s}: {a:?} (without feeding again {b:?})"
            );
        }
    }
}
