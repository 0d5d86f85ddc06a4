//! Scenario files: the standard scenarios load with the values they say, every key of the
//! schema is accepted, and every class of mistake is reported with the right key and line.
//!
//! - The standard scenarios live beside the repository checkout, in `shared/scenarios/`
//!   (`/work/shared/scenarios` for `/work/main`).
//! - Fixtures that need to be files (a clip to resolve, a missing clip) are in
//!   `tests/data/scenarios/`; the error cases are small TOML texts edited from one valid
//!   minimal scenario, [`MINIMAL`], so each test shows exactly the mistake it makes.
//! - Lines are never hard-coded: [`line_of`] finds the line of the text the test wrote.

use std::path::{Path, PathBuf};

use xrfusion_engine::scenario::{
    Attachment, BaseSpec, DeviceRole, Dropout, MotionSource, OffsetSpec, Scenario, ScenarioError,
    SystemKind, Transform, DEFAULT_DECOY_SEGMENT,
};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/scenarios");
const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/scenarios");

fn shared(name: &str) -> Scenario {
    let path = Path::new(SHARED).join(name);
    Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn fixture(name: &str) -> PathBuf {
    Path::new(FIXTURES).join(name)
}

fn assert_close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-12, "{a} != {b}");
}

/// A valid scenario that needs no file, for the error cases to edit.
const MINIMAL: &str = r#"name = "minimal"
duration_s = 10.0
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
offset = { random_mm = 60.0, random_deg = 40.0 }

[[systems]]
name = "cam"
kind = "skeleton"
rate_hz = 30.0
latency_ms = 50.0
base = { random = true }

[[systems.sensors]]
name = "Head"
segment = "head"

[[systems.sensors]]
name = "HandLeft"
segment = "left_hand"

[[systems.events]]
at_s = 5.0
stop = true

[[systems]]
name = "imu"
kind = "orientations"
rate_hz = 100.0
latency_ms = 10.0
base = { random = true }

[[systems.sensors]]
name = "chest"
segment = "chest"
"#;

const PATH: &str = "scenarios/test.toml";

/// `MINIMAL` with the `n`-th (0-based) occurrence of `from` replaced by `to`.
fn edit_nth(from: &str, n: usize, to: &str) -> String {
    let (at, _) = MINIMAL
        .match_indices(from)
        .nth(n)
        .unwrap_or_else(|| panic!("{from:?} occurs fewer than {} times", n + 1));
    format!("{}{to}{}", &MINIMAL[..at], &MINIMAL[at + from.len()..])
}

/// `MINIMAL` with the only occurrence of `from` replaced by `to`.
fn edit(from: &str, to: &str) -> String {
    assert_eq!(MINIMAL.matches(from).count(), 1, "{from:?} must occur once in MINIMAL");
    edit_nth(from, 0, to)
}

/// The 1-based line of the `n`-th occurrence of `needle` in `text`.
fn nth_line_of(text: &str, needle: &str, n: usize) -> usize {
    let (at, _) = text.match_indices(needle).nth(n).unwrap_or_else(|| panic!("no {needle:?}"));
    text[..at].matches('\n').count() + 1
}

/// The 1-based line of the only occurrence of `needle` in `text`.
fn line_of(text: &str, needle: &str) -> usize {
    assert_eq!(text.matches(needle).count(), 1, "{needle:?} must occur once");
    nth_line_of(text, needle, 0)
}

fn parse(text: &str) -> Result<Scenario, ScenarioError> {
    Scenario::parse(text, Path::new(PATH))
}

fn parse_err(text: &str) -> ScenarioError {
    match parse(text) {
        Ok(_) => panic!("expected an error for:\n{text}"),
        Err(e) => e,
    }
}

/// Asserts the error's key, line and that its message mentions every `words`.
#[track_caller]
fn assert_err(text: &str, key: &str, line: Option<usize>, words: &[&str]) -> ScenarioError {
    let e = parse_err(text);
    assert_eq!(e.key.as_deref(), Some(key), "wrong key in: {e}");
    assert_eq!(e.line, line, "wrong line in: {e}");
    assert_eq!(e.path, Path::new(PATH), "wrong path in: {e}");
    for w in words {
        assert!(e.message.contains(w), "message lacks {w:?}: {e}");
    }
    e
}

// ---------------------------------------------------------------------------------------------
// The standard scenarios

#[test]
fn all_shared_scenarios_load() {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(SHARED).expect("shared/scenarios beside the checkout") {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let s = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(s.path, path);
            assert_eq!(s.base_dir, Path::new(SHARED));
            names.push(s.name);
        }
    }
    names.sort();
    assert_eq!(
        names,
        [
            "headset-and-lighthouse-trackers",
            "imu-suit",
            "kinect-bumped",
            "kinect-skeleton",
            "tracker-moved-and-decoys"
        ]
    );
}

#[test]
fn kinect_skeleton_values() {
    let s = shared("kinect-skeleton.toml");
    assert_eq!(s.name, "kinect-skeleton");
    assert_close(s.duration_s, 60.0);
    assert_eq!(s.seed, 1);
    match &s.motion.source {
        MotionSource::Bvh { path } => {
            assert_eq!(path.value, Path::new(SHARED).join("../data/motion/cmu_01_01.bvh"));
            assert_eq!(path.line, 9);
            assert_eq!(path.key, "motion.path");
        }
        other => panic!("{other:?}"),
    }
    assert_close(s.motion.start_s, 0.0);
    assert!(s.motion.looped, "loop defaults to true");
    assert_eq!(s.motion.units_to_m, Some(0.0564));
    assert!(s.motion.segments.is_empty());

    assert_close(s.runtime.rate_hz, 90.0);
    assert_close(s.runtime.position_noise_mm, 0.5);
    assert_close(s.runtime.rotation_noise_deg, 0.1);
    let roles: Vec<_> = s.runtime.devices.iter().map(|d| d.role).collect();
    assert_eq!(roles, [DeviceRole::Head, DeviceRole::LeftHand, DeviceRole::RightHand]);
    assert_eq!(
        s.runtime.devices[0].offset,
        OffsetSpec::Fixed { translation: [0.0, 0.09, 0.11], rotation_deg: [0.0; 3] }
    );
    assert_eq!(
        s.runtime.devices[1].offset,
        OffsetSpec::Random { random_mm: 60.0, random_deg: 40.0 }
    );
    assert_eq!(s.runtime.devices[2].segment.value, "right_hand");
    assert_eq!(s.runtime.devices[2].segment.line, 29);

    assert_eq!(s.systems.len(), 1);
    let k = &s.systems[0];
    assert_eq!((k.name.as_str(), k.kind, k.line), ("kinect", SystemKind::Skeleton, 32));
    assert_close(k.rate_hz, 30.0);
    assert_close(k.latency_ms, 65.0);
    assert_close(k.jitter_ms, 3.0);
    assert_close(k.position_noise_mm, 15.0);
    assert_close(k.rotation_noise_deg, 3.0);
    assert_close(k.drift_deg_per_min, 0.0);
    assert_eq!(k.dropout, Some(Dropout { rate_per_min: 3.0, mean_duration_s: 0.4 }));
    assert_eq!(
        k.base,
        BaseSpec::Fixed { translation: [0.3, 0.8, -2.5], rotation_deg: [5.0, 170.0, 0.0] }
    );
    assert_eq!(k.sensors.len(), 17);
    let first = &k.sensors[0];
    assert_eq!(first.name, "SpineBase");
    assert_eq!(first.segment.as_ref().unwrap().value, "hips");
    assert_eq!(first.segment.as_ref().unwrap().key, "systems[0].sensors[0].segment");
    assert_eq!(first.offset, OffsetSpec::IDENTITY, "offset defaults to identity");
    assert_eq!(first.attached, Attachment::Segment);
    assert_eq!(first.decoy_offset_s, None);
    assert_eq!(first.line, 43);
    assert_eq!(k.sensors[16].name, "AnkleRight");
    assert_eq!(k.sensors[16].segment.as_ref().unwrap().line, 93);
    assert!(k.events.is_empty());

    assert_eq!(s.expect.translation_error_mm, Some(20.0));
    assert_eq!(s.expect.rotation_error_deg, Some(1.0));
    assert_eq!(s.expect.converged_s, Some(15.0));
    assert_eq!(s.expect.latency_error_ms, Some(3.0));
    assert_eq!(s.expect.fusion_mean_error_mm, None);
    assert_eq!(s.expect.max_jump_mm, None);
}

#[test]
fn kinect_bumped_values() {
    let s = shared("kinect-bumped.toml");
    assert_eq!(s.seed, 2);
    let k = &s.systems[0];
    assert_eq!(k.dropout, None, "dropout is optional");
    assert_eq!(k.base, BaseSpec::Random);
    assert_eq!(k.sensors.len(), 8);
    assert_eq!(k.events.len(), 1);
    let e = &k.events[0];
    assert_close(e.at_s, 30.0);
    assert_eq!(
        e.move_base,
        Some(Transform { translation: [0.05, 0.0, 0.0], rotation_deg: [0.0, 8.0, 0.0] })
    );
    assert_eq!(e.reattach, None);
    assert!(!e.stop);
    assert_eq!(e.line, 65);
    assert_eq!(s.expect.detected_s, Some(3.0));
    assert_eq!(s.expect.recovered_s, Some(10.0));
    assert_eq!(s.expect.max_jump_mm, Some(20.0));
    assert_eq!(s.expect.converged_s, None);
}

#[test]
fn imu_suit_values() {
    let s = shared("imu-suit.toml");
    let imu = &s.systems[0];
    assert_eq!(imu.kind, SystemKind::Orientations);
    assert_close(imu.position_noise_mm, 0.0); // default
    assert_close(imu.rotation_noise_deg, 1.0);
    assert_close(imu.drift_deg_per_min, 1.0);
    assert_close(imu.jitter_ms, 2.0);
    assert_eq!(imu.sensors.len(), 10);
    assert!(imu
        .sensors
        .iter()
        .all(|x| x.offset == OffsetSpec::Random { random_mm: 0.0, random_deg: 20.0 }));
    assert_eq!(imu.sensors[2].name, "left_thigh");
    assert_eq!(imu.sensors[2].segment_name(), "left_upper_leg");
    assert_eq!(s.expect.fusion_mean_error_mm, Some(60.0));
    assert_eq!(s.expect.translation_error_mm, None);
}

#[test]
fn headset_and_lighthouse_values() {
    let s = shared("headset-and-lighthouse-trackers.toml");
    assert_close(s.duration_s, 40.0);
    assert_eq!(s.motion.units_to_m, Some(1.0));
    let lh = &s.systems[0];
    assert_eq!(lh.kind, SystemKind::Trackers);
    assert_close(lh.rate_hz, 120.0);
    assert_close(lh.latency_ms, 18.0);
    assert_close(lh.jitter_ms, 0.5);
    let names: Vec<_> = lh.sensors.iter().map(|x| x.name.as_str()).collect();
    assert_eq!(names, ["0", "1", "2", "3", "4"]);
    assert_eq!(
        lh.sensors[0].offset,
        OffsetSpec::Fixed { translation: [0.0, 0.17, 0.02], rotation_deg: [0.0, 90.0, 0.0] }
    );
    assert_eq!(s.expect.latency_error_ms, Some(1.0));
}

#[test]
fn tracker_moved_and_decoys_values() {
    let s = shared("tracker-moved-and-decoys.toml");
    let t = &s.systems[0];
    assert_eq!(t.sensors.iter().filter(|x| x.is_decoy()).count(), 2);
    let decoy = t.sensor("3").unwrap();
    assert_eq!(decoy.attached, Attachment::None);
    assert_eq!(decoy.segment.as_ref().unwrap().value, "right_hand");
    assert_eq!(decoy.decoy_offset_s, None, "default: half the clip, decided by the simulator");
    assert_eq!(decoy.offset, OffsetSpec::IDENTITY);
    let e = &t.events[0];
    assert_close(e.at_s, 20.0);
    let r = e.reattach.as_ref().unwrap();
    assert_eq!(r.sensor.value, "1");
    assert_eq!(
        (r.sensor.line, r.sensor.key.as_str()),
        (63, "systems[0].events[0].reattach.sensor")
    );
    assert_eq!(r.segment.value, "right_hand");
    assert_eq!(r.offset, OffsetSpec::Random { random_mm: 60.0, random_deg: 90.0 });
    assert_eq!(e.move_base, None);
    assert_eq!(s.expect.rotation_error_deg, Some(0.3));
}

/// The example in SCHEMA.md itself parses (its clip is only an example, so no load).
#[test]
fn schema_example_parses() {
    let schema = std::fs::read_to_string(Path::new(SHARED).join("SCHEMA.md")).unwrap();
    let start = schema.find("```toml\n").expect("a toml block") + "```toml\n".len();
    let end = start + schema[start..].find("```").unwrap();
    let s = Scenario::parse(&schema[start..end], &Path::new(SHARED).join("SCHEMA.md"))
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.name, "kinect-and-headset");
    assert_eq!(s.motion.units_to_m, Some(0.0254));
    assert_eq!(s.systems[0].dropout, Some(Dropout { rate_per_min: 2.0, mean_duration_s: 0.5 }));
    assert!(s.systems[0].events[0].move_base.is_some());
}

// ---------------------------------------------------------------------------------------------
// Fixtures

/// Every key of the schema at least once, each value read back.
#[test]
fn every_key_round_trip() {
    let path = fixture("every-key.toml");
    let s = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let text = std::fs::read_to_string(&path).unwrap();
    assert_eq!((s.name.as_str(), s.duration_s, s.seed), ("every-key", 30.0, 42));

    let m = &s.motion;
    match &m.source {
        MotionSource::Bvh { path } => assert_eq!(path.value, fixture("tiny.bvh")),
        other => panic!("{other:?}"),
    }
    assert_eq!((m.start_s, m.looped, m.units_to_m), (0.5, false, Some(0.01)));
    assert_eq!(m.segments.len(), 2);
    assert_eq!(m.segments["hips"].value, "Hips");
    assert_eq!(m.segments["head"].line, line_of(&text, "head = \"Head\""));
    assert_eq!(m.segments["head"].key, "motion.segments.head");

    let r = &s.runtime;
    assert_eq!((r.rate_hz, r.position_noise_mm, r.rotation_noise_deg), (72.0, 0.4, 0.2));
    let roles: Vec<_> = r.devices.iter().map(|d| d.role.to_string()).collect();
    assert_eq!(roles, ["head", "left_hand", "right_hand", "tracker", "tracker"]);
    assert_eq!(
        r.devices[0].offset,
        OffsetSpec::Fixed { translation: [0.0, 0.09, 0.11], rotation_deg: [1.0, 2.0, 3.0] }
    );
    assert_eq!(r.devices[1].offset, OffsetSpec::Random { random_mm: 60.0, random_deg: 40.0 });
    assert_eq!(r.devices[2].offset, OffsetSpec::IDENTITY);
    assert_eq!(r.devices[2].segment.value, "RightWrist");
    assert_eq!(
        r.devices[3].offset,
        OffsetSpec::Fixed { translation: [0.0, 0.0, -0.1], rotation_deg: [0.0; 3] }
    );
    assert_eq!(r.devices[4].offset, OffsetSpec::Random { random_mm: 0.0, random_deg: 15.0 });

    assert_eq!(s.systems.len(), 4);
    let k = s.system("kinect").unwrap();
    assert_eq!(k.kind, SystemKind::Skeleton);
    assert_eq!((k.rate_hz, k.latency_ms, k.jitter_ms), (30.0, 60.0, 2.0));
    assert_eq!((k.position_noise_mm, k.rotation_noise_deg, k.drift_deg_per_min), (20.0, 3.0, 0.0));
    assert_eq!(k.dropout, Some(Dropout { rate_per_min: 2.0, mean_duration_s: 0.5 }));
    assert_eq!(
        k.base,
        BaseSpec::Fixed { translation: [0.3, 0.8, -2.5], rotation_deg: [5.0, 170.0, 0.0] }
    );
    assert_eq!(k.sensors[0].offset, OffsetSpec::Random { random_mm: 30.0, random_deg: 20.0 });
    let stranger = k.sensor("Stranger").unwrap();
    assert!(stranger.is_decoy());
    assert_eq!(stranger.segment_name(), "right_hand");
    assert_eq!(stranger.decoy_offset_s, Some(12.5));
    let hips = k.sensor("StrangerHips").unwrap();
    assert_eq!((hips.segment.as_ref(), hips.segment_name()), (None, DEFAULT_DECOY_SEGMENT));
    assert_eq!(hips.line, line_of(&text, "name = \"StrangerHips\"") - 1);

    assert_eq!(k.events.len(), 3);
    assert_eq!(
        k.events[0].move_base,
        Some(Transform { translation: [0.05, 0.0, 0.0], rotation_deg: [0.0, 8.0, 0.0] })
    );
    let re = k.events[1].reattach.as_ref().unwrap();
    assert_eq!(
        (re.sensor.value.as_str(), re.segment.value.as_str()),
        ("HandLeft", "right_lower_leg")
    );
    assert_eq!(re.offset, OffsetSpec::Random { random_mm: 30.0, random_deg: 20.0 });
    assert!(k.events[2].stop && k.events[2].move_base.is_none() && k.events[2].reattach.is_none());
    assert_eq!(k.events[2].at_s, 25.0);

    let imu = s.system("imu").unwrap();
    assert_eq!(
        (imu.kind, imu.drift_deg_per_min, imu.base),
        (SystemKind::Orientations, -0.5, BaseSpec::Random)
    );
    assert_eq!(
        imu.sensors[0].offset,
        OffsetSpec::Fixed { translation: [0.0; 3], rotation_deg: [0.0, 90.0, 0.0] }
    );
    let dots = s.system("dots").unwrap();
    assert_eq!(dots.kind, SystemKind::Positions);
    assert_eq!(
        dots.base,
        BaseSpec::Fixed { translation: [0.0; 3], rotation_deg: [0.0, 45.0, 0.0] }
    );
    let lh = s.system("lighthouse").unwrap();
    assert_eq!(lh.kind, SystemKind::Trackers);
    assert_eq!(lh.base, BaseSpec::Fixed { translation: [1.0, 0.0, 0.0], rotation_deg: [0.0; 3] });

    let e = &s.expect;
    assert_eq!(
        [
            e.translation_error_mm,
            e.rotation_error_deg,
            e.converged_s,
            e.latency_error_ms,
            e.fusion_mean_error_mm,
            e.detected_s,
            e.recovered_s,
            e.max_jump_mm
        ],
        [20.0, 1.0, 10.0, 2.0, 40.0, 3.0, 10.0, 20.0].map(Some)
    );
}

#[test]
fn procedural_fixture_and_defaults() {
    let s = Scenario::load(&fixture("procedural.toml")).unwrap_or_else(|e| panic!("{e}"));
    match &s.motion.source {
        MotionSource::Procedural { generator } => {
            assert_eq!(generator.value, "reach");
            assert_eq!((generator.line, generator.key.as_str()), (8, "motion.procedural"));
        }
        other => panic!("{other:?}"),
    }
    // Integers are read as numbers; defaults where the schema gives them.
    assert_eq!((s.duration_s, s.seed, s.runtime.rate_hz), (20.0, 0, 90.0));
    assert_eq!((s.motion.start_s, s.motion.looped, s.motion.units_to_m), (0.0, true, None));
    let cam = &s.systems[0];
    assert_eq!((cam.jitter_ms, cam.position_noise_mm, cam.rotation_noise_deg), (0.0, 0.0, 0.0));
    assert_eq!((cam.drift_deg_per_min, cam.dropout), (0.0, None));
    assert!(cam.events.is_empty());
    assert_eq!(s.expect, Default::default());
}

#[test]
fn missing_clip_names_the_path_line() {
    let path = fixture("missing-clip.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let e = Scenario::load(&path).unwrap_err();
    assert_eq!(e.key.as_deref(), Some("motion.path"));
    assert_eq!(e.line, Some(line_of(&text, "path = \"no/such/clip.bvh\"")));
    assert!(e.message.contains("does not exist") && e.message.contains("clip.bvh"), "{e}");
    // `parse` alone does not touch the file system.
    assert!(Scenario::parse(&text, &path).is_ok());
}

#[test]
fn load_of_a_missing_scenario_file() {
    let e = Scenario::load(&fixture("no-such-scenario.toml")).unwrap_err();
    assert_eq!((e.line, e.key.as_deref()), (None, None));
    assert!(e.message.contains("cannot read"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// Errors: each names the key and the line

#[test]
fn minimal_is_valid() {
    let s = parse(MINIMAL).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.base_dir, Path::new("scenarios"));
    assert_eq!(s.systems[0].line, line_of(MINIMAL, "name = \"cam\"") - 1);
}

#[test]
fn display_is_path_line_key_message() {
    let text = edit("rate_hz = 30.0", "rate_hz = -5");
    let e = parse_err(&text);
    let line = line_of(&text, "rate_hz = -5");
    assert_eq!(e.to_string(), format!("{PATH}:{line}: `systems[0].rate_hz`: must be > 0 (got -5)"));
}

#[test]
fn error_constructors_for_later_stages() {
    let e = ScenarioError::at("scenarios/foo.toml", 12, "systems[0].sensors[1].segment", "no such");
    assert_eq!(e.to_string(), "scenarios/foo.toml:12: `systems[0].sensors[1].segment`: no such");
    let s = parse(MINIMAL).unwrap();
    let seg = s.systems[0].sensors[1].segment.as_ref().unwrap();
    let e = s.error_at(seg, "the clip has no joint for `left_hand`");
    assert_eq!(e.line, Some(line_of(MINIMAL, "segment = \"left_hand\"\n\n[[systems.events]]")));
    assert_eq!(e.key.as_deref(), Some("systems[0].sensors[1].segment"));
    assert_eq!(ScenarioError::new("x.toml", "bad").to_string(), "x.toml: bad");
}

#[test]
fn unknown_keys() {
    let t = edit("seed = 7", "seed = 7\nnmae = \"x\"");
    assert_err(
        &t,
        "nmae",
        Some(line_of(&t, "nmae")),
        &["unknown key", "did you mean `name`", "`duration_s`"],
    );

    let t = edit("latency_ms = 50.0", "latency_ms = 50.0\nlatency = 3");
    assert_err(
        &t,
        "systems[0].latency",
        Some(line_of(&t, "latency = 3")),
        &["`latency_ms`", "`jitter_ms`"],
    );

    let t = edit_nth("segment = \"head\"", 1, "segmnt = \"head\"");
    assert_err(
        &t,
        "systems[0].sensors[0].segmnt",
        Some(line_of(&t, "segmnt")),
        &["did you mean `segment`"],
    );

    let t = edit("random_mm = 60.0", "random_m = 60.0");
    assert_err(
        &t,
        "runtime.devices[1].offset.random_m",
        Some(line_of(&t, "random_m ")),
        &["`random_mm`"],
    );

    let t = format!("{MINIMAL}\n[expect]\nconverge_s = 3.0\n");
    assert_err(
        &t,
        "expect.converge_s",
        Some(line_of(&t, "converge_s")),
        &["did you mean `converged_s`"],
    );

    let t = format!("{MINIMAL}\n[extra]\nx = 1\n");
    assert_err(&t, "extra", Some(line_of(&t, "[extra]")), &["unknown key"]);

    let t = edit("stop = true", "stop = true\nwhen = 3");
    assert_err(
        &t,
        "systems[0].events[0].when",
        Some(line_of(&t, "when")),
        &["`at_s`", "`move_base`"],
    );

    // The second system's sensor: indices count per system.
    let t = edit("segment = \"chest\"", "segment = \"chest\"\nwhere = 1");
    assert_err(&t, "systems[1].sensors[0].where", Some(line_of(&t, "where")), &["unknown key"]);
}

#[test]
fn wrong_types() {
    let t = edit("rate_hz = 30.0", "rate_hz = \"fast\"");
    assert_err(
        &t,
        "systems[0].rate_hz",
        Some(line_of(&t, "\"fast\"")),
        &["expected a number", "\"fast\""],
    );

    let t = edit("name = \"Head\"", "name = 0");
    assert_err(
        &t,
        "systems[0].sensors[0].name",
        Some(line_of(&t, "name = 0")),
        &["expected a string", "write \"0\""],
    );

    let t = edit("stop = true", "stop = \"yes\"");
    assert_err(&t, "systems[0].events[0].stop", Some(line_of(&t, "stop")), &["`true` or `false`"]);

    let t = edit("seed = 7", "seed = 1.5");
    assert_err(&t, "seed", Some(1 + 2), &["whole number"]);
    let t = edit("seed = 7", "seed = -1");
    assert_err(&t, "seed", Some(3), &["must be >= 0"]);

    let t = edit("random_mm = 60.0, random_deg = 40.0", "translation = [0.0, 1.0]");
    assert_err(
        &t,
        "runtime.devices[1].offset.translation",
        Some(line_of(&t, "[0.0, 1.0]")),
        &["3 numbers"],
    );
    let t = edit("random_mm = 60.0, random_deg = 40.0", "rotation_deg = [0.0, \"8\", 0.0]");
    assert_err(
        &t,
        "runtime.devices[1].offset.rotation_deg[1]",
        Some(line_of(&t, "\"8\"")),
        &["expected a number"],
    );

    let t = edit("offset = { random_mm = 60.0, random_deg = 40.0 }", "offset = 5");
    assert_err(
        &t,
        "runtime.devices[1].offset",
        Some(line_of(&t, "offset = 5")),
        &["random_mm", "translation"],
    );

    let t =
        edit("[motion]\nsource = \"procedural\"\nprocedural = \"reach\"\n", "motion = \"reach\"\n");
    assert_err(
        &t,
        "motion",
        Some(line_of(&t, "motion = ")),
        &["[motion] table", "the string \"reach\""],
    );

    let t = edit_nth("[[systems]]", 1, "[[systemz]]");
    assert_err(&t, "systemz", Some(line_of(&t, "[[systemz]]")), &["did you mean `systems`"]);
}

#[test]
fn array_of_tables_written_as_a_table() {
    let t = MINIMAL.replacen("[[runtime.devices]]\nrole = \"head\"", "[runtime.devices]\nrole = \"head\"", 1)
        .replacen("[[runtime.devices]]\nrole = \"left_hand\"\nsegment = \"left_hand\"\noffset = { random_mm = 60.0, random_deg = 40.0 }\n", "", 1);
    assert_err(
        &t,
        "runtime.devices",
        Some(line_of(&t, "[runtime.devices]")),
        &["[[runtime.devices]]", "double brackets"],
    );
}

#[test]
fn missing_required_keys() {
    let t = edit("duration_s = 10.0\n", "");
    assert_err(&t, "duration_s", None, &["missing", "seconds"]);

    let t = edit("latency_ms = 50.0\n", "");
    assert_err(
        &t,
        "systems[0].latency_ms",
        Some(line_of(&t, "[[systems]]\nname = \"cam\"")),
        &["missing"],
    );

    let t = edit("rate_hz = 90.0\n", "");
    assert_err(&t, "runtime.rate_hz", Some(line_of(&t, "[runtime]")), &["missing"]);

    let t = edit("rotation_noise_deg = 0.1\n", "");
    assert_err(&t, "runtime.rotation_noise_deg", Some(line_of(&t, "[runtime]")), &["missing"]);

    let t = edit("[motion]\nsource = \"procedural\"\nprocedural = \"reach\"\n", "");
    assert_err(&t, "motion", None, &["[motion]"]);

    let t = edit("role = \"left_hand\"\nsegment = \"left_hand\"\n", "role = \"left_hand\"\n");
    assert_err(
        &t,
        "runtime.devices[1].segment",
        Some(nth_line_of(&t, "[[runtime.devices]]", 1)),
        &["missing"],
    );

    let t = edit("role = \"head\"\n", "");
    assert_err(
        &t,
        "runtime.devices[0].role",
        Some(line_of(&t, "[[runtime.devices]]\nsegment")),
        &["\"tracker\""],
    );

    let t = edit_nth("base = { random = true }\n", 0, "");
    assert_err(
        &t,
        "systems[0].base",
        Some(line_of(&t, "[[systems]]\nname = \"cam\"")),
        &["random = true"],
    );

    let t = edit("name = \"imu\"\n", "");
    assert_err(&t, "systems[1].name", Some(nth_line_of(&t, "[[systems]]", 1)), &["missing"]);

    let t = edit("at_s = 5.0\n", "");
    assert_err(
        &t,
        "systems[0].events[0].at_s",
        Some(line_of(&t, "[[systems.events]]")),
        &["missing"],
    );

    let t = MINIMAL.split("[[systems]]").next().unwrap().to_string();
    assert_err(&t, "systems", None, &["[[systems]]"]);
}

#[test]
fn rates_must_be_positive() {
    let t = edit("rate_hz = 90.0", "rate_hz = 0");
    assert_err(&t, "runtime.rate_hz", Some(line_of(&t, "rate_hz = 0")), &["must be > 0 (got 0)"]);
    let t = edit("rate_hz = 100.0", "rate_hz = -5");
    assert_err(
        &t,
        "systems[1].rate_hz",
        Some(line_of(&t, "rate_hz = -5")),
        &["must be > 0 (got -5)"],
    );
}

#[test]
fn noise_latency_jitter_must_not_be_negative() {
    let t = edit("position_noise_mm = 0.5", "position_noise_mm = -1");
    assert_err(
        &t,
        "runtime.position_noise_mm",
        Some(line_of(&t, "-1")),
        &["must be >= 0 (got -1)"],
    );
    let t = edit("latency_ms = 50.0", "latency_ms = 50.0\nrotation_noise_deg = -0.5");
    assert_err(&t, "systems[0].rotation_noise_deg", Some(line_of(&t, "-0.5")), &["must be >= 0"]);
    let t = edit("latency_ms = 50.0", "latency_ms = 50.0\nposition_noise_mm = -2.0");
    assert_err(&t, "systems[0].position_noise_mm", Some(line_of(&t, "-2.0")), &["must be >= 0"]);
    let t = edit("latency_ms = 10.0", "latency_ms = -10.0");
    assert_err(
        &t,
        "systems[1].latency_ms",
        Some(line_of(&t, "-10.0")),
        &["must be >= 0 (got -10)"],
    );
    let t = edit("latency_ms = 10.0", "latency_ms = 10.0\njitter_ms = -1");
    assert_err(&t, "systems[1].jitter_ms", Some(line_of(&t, "jitter_ms")), &["must be >= 0"]);
    let t = edit("random_mm = 60.0", "random_mm = -60.0");
    assert_err(
        &t,
        "runtime.devices[1].offset.random_mm",
        Some(line_of(&t, "-60.0")),
        &["must be >= 0"],
    );
    let t = edit("random_deg = 40.0", "random_deg = 400.0");
    assert_err(
        &t,
        "runtime.devices[1].offset.random_deg",
        Some(line_of(&t, "400.0")),
        &["at most 180"],
    );
}

#[test]
fn duration_must_be_positive() {
    for bad in ["0", "-3", "0.0"] {
        let t = edit("duration_s = 10.0", &format!("duration_s = {bad}"));
        assert_err(&t, "duration_s", Some(2), &["must be > 0"]);
    }
}

#[test]
fn nan_and_inf_are_rejected() {
    let t = edit("latency_ms = 50.0", "latency_ms = nan");
    assert_err(&t, "systems[0].latency_ms", Some(line_of(&t, "nan")), &["finite"]);
    let t = edit("duration_s = 10.0", "duration_s = inf");
    assert_err(&t, "duration_s", Some(2), &["finite"]);
    let t = edit("at_s = 5.0", "at_s = -inf");
    assert_err(&t, "systems[0].events[0].at_s", Some(line_of(&t, "-inf")), &["finite"]);
    let t = edit("random_mm = 60.0, random_deg = 40.0", "translation = [0.0, nan, 0.0]");
    assert_err(
        &t,
        "runtime.devices[1].offset.translation[1]",
        Some(line_of(&t, "nan")),
        &["finite"],
    );
}

#[test]
fn motion_source_requirements() {
    let t = edit("procedural = \"reach\"", "");
    let t = t.replace("source = \"procedural\"", "source = \"bvh\"");
    assert_err(&t, "motion.path", Some(line_of(&t, "source = \"bvh\"")), &["needs `path`"]);

    let t = edit("procedural = \"reach\"\n", "");
    assert_err(
        &t,
        "motion.procedural",
        Some(line_of(&t, "source = \"procedural\"")),
        &["needs `procedural`"],
    );

    let t = edit("source = \"procedural\"", "source = \"bhv\"");
    assert_err(
        &t,
        "motion.source",
        Some(line_of(&t, "bhv")),
        &["unknown source", "did you mean \"bvh\""],
    );

    let t = edit("procedural = \"reach\"", "procedural = \"reach\"\npath = \"a.bvh\"");
    assert_err(&t, "motion.path", Some(line_of(&t, "a.bvh")), &["only with source = \"bvh\""]);

    let t = edit("source = \"procedural\"", "source = \"bvh\"\npath = \"a.bvh\"");
    assert_err(
        &t,
        "motion.procedural",
        Some(line_of(&t, "procedural = ")),
        &["only with source = \"procedural\""],
    );

    let t = edit(
        "procedural = \"reach\"",
        "procedural = \"reach\"\n\n[motion.segments]\nlefthand = \"LeftWrist\"",
    );
    assert_err(
        &t,
        "motion.segments.lefthand",
        Some(line_of(&t, "lefthand")),
        &["canonical", "did you mean `left_hand`"],
    );

    let t = edit("procedural = \"reach\"", "procedural = \"reach\"\nstart_s = -1.0");
    assert_err(&t, "motion.start_s", Some(line_of(&t, "start_s")), &["must be >= 0"]);
    let t = edit("procedural = \"reach\"", "procedural = \"reach\"\nloop = 1");
    assert_err(&t, "motion.loop", Some(line_of(&t, "loop")), &["`true` or `false`"]);
}

#[test]
fn bvh_path_is_resolved_against_the_scenario_folder() {
    let t = edit(
        "source = \"procedural\"\nprocedural = \"reach\"",
        "source = \"bvh\"\npath = \"../clips/a.bvh\"\nunits_to_m = 0.01",
    );
    let s = Scenario::parse(&t, Path::new("/some/where/scn.toml")).unwrap();
    match &s.motion.source {
        MotionSource::Bvh { path } => {
            assert_eq!(path.value, Path::new("/some/where/../clips/a.bvh"));
            assert_eq!(path.line, line_of(&t, "../clips/a.bvh"));
        }
        other => panic!("{other:?}"),
    }
    let e = s.check_files().unwrap_err();
    assert_eq!((e.key.as_deref(), e.line), (Some("motion.path"), Some(line_of(&t, "a.bvh"))));
    // A bare file name resolves against ".".
    assert_eq!(Scenario::parse(MINIMAL, Path::new("scn.toml")).unwrap().base_dir, Path::new("."));
}

#[test]
fn unknown_kind_role_attached() {
    let t = edit("kind = \"skeleton\"", "kind = \"skeletn\"");
    assert_err(
        &t,
        "systems[0].kind",
        Some(line_of(&t, "skeletn")),
        &["unknown kind", "did you mean \"skeleton\"", "\"orientations\""],
    );

    let t = edit("role = \"left_hand\"", "role = \"lefthand\"");
    assert_err(
        &t,
        "runtime.devices[1].role",
        Some(line_of(&t, "lefthand")),
        &["unknown role", "did you mean \"left_hand\""],
    );

    let t = edit("segment = \"chest\"", "segment = \"chest\"\nattached = \"segment\"");
    assert_err(
        &t,
        "systems[1].sensors[0].attached",
        Some(line_of(&t, "attached")),
        &["only value is \"none\""],
    );
}

#[test]
fn sensor_segment_required_unless_decoy() {
    let t = edit("name = \"HandLeft\"\nsegment = \"left_hand\"\n", "name = \"HandLeft\"\n");
    let line = nth_line_of(&t, "[[systems.sensors]]", 1);
    assert_err(
        &t,
        "systems[0].sensors[1].segment",
        Some(line),
        &["missing", "attached = \"none\""],
    );

    // A decoy may omit it (follows the second person's hips) or give it.
    let t = edit(
        "name = \"HandLeft\"\nsegment = \"left_hand\"\n",
        "name = \"HandLeft\"\nattached = \"none\"\n",
    );
    let s = parse(&t).unwrap();
    let decoy = &s.systems[0].sensors[1];
    assert_eq!((decoy.attached, decoy.segment.as_ref()), (Attachment::None, None));
    assert_eq!(decoy.segment_name(), "hips");
    let t = edit(
        "segment = \"left_hand\"\n\n",
        "segment = \"left_hand\"\nattached = \"none\"\ndecoy_offset_s = 3\n\n",
    );
    let s = parse(&t).unwrap();
    assert_eq!(s.systems[0].sensors[1].segment_name(), "left_hand");
    assert_eq!(s.systems[0].sensors[1].decoy_offset_s, Some(3.0));

    let t = edit("segment = \"chest\"", "segment = \"chest\"\ndecoy_offset_s = 3");
    assert_err(
        &t,
        "systems[1].sensors[0].decoy_offset_s",
        Some(line_of(&t, "decoy_offset_s")),
        &["only for decoys"],
    );
}

#[test]
fn duplicate_names() {
    let t = edit("name = \"imu\"", "name = \"cam\"");
    let e = assert_err(
        &t,
        "systems[1].name",
        Some(nth_line_of(&t, "name = \"cam\"", 1)),
        &["second system named \"cam\""],
    );
    assert!(
        e.message.contains(&format!("line {}", line_of(MINIMAL, "[[systems]]\nname = \"cam\""))),
        "{e}"
    );

    let t = edit("name = \"HandLeft\"", "name = \"Head\"");
    assert_err(
        &t,
        "systems[0].sensors[1].name",
        Some(nth_line_of(&t, "name = \"Head\"", 1)),
        &["second sensor named \"Head\""],
    );

    // The same sensor name in two systems is fine.
    let t = edit("name = \"chest\"", "name = \"Head\"");
    assert!(parse(&t).is_ok());
}

#[test]
fn reattach_must_name_a_sensor_of_its_system() {
    let t = edit("stop = true", "reattach = { sensor = \"chest\", segment = \"right_hand\" }");
    assert_err(
        &t,
        "systems[0].events[0].reattach.sensor",
        Some(line_of(&t, "reattach")),
        &["no sensor \"chest\"", "\"HandLeft\""],
    );

    let t = edit("stop = true", "reattach = { sensor = \"HandLeft\" }");
    assert_err(
        &t,
        "systems[0].events[0].reattach.segment",
        Some(line_of(&t, "reattach")),
        &["missing"],
    );

    let t = edit("stop = true", "reattach = { sensor = \"HandLeft\", segment = \"right_hand\" }");
    let s = parse(&t).unwrap();
    let r = s.systems[0].events[0].reattach.as_ref().unwrap();
    assert_eq!((r.segment.value.as_str(), r.offset), ("right_hand", OffsetSpec::IDENTITY));
}

#[test]
fn events_need_an_action_and_a_time_in_the_run() {
    let t = edit("stop = true\n", "");
    let e = assert_err(
        &t,
        "systems[0].events[0]",
        Some(line_of(&t, "[[systems.events]]")),
        &["does nothing"],
    );
    assert!(e.message.contains("move_base") && e.message.contains("reattach"), "{e}");
    let t = edit("stop = true", "stop = false");
    assert_err(
        &t,
        "systems[0].events[0]",
        Some(line_of(&t, "[[systems.events]]")),
        &["stop = false does nothing"],
    );

    for bad in ["-1.0", "10.5"] {
        let t = edit("at_s = 5.0", &format!("at_s = {bad}"));
        assert_err(
            &t,
            "systems[0].events[0].at_s",
            Some(line_of(&t, "at_s")),
            &["within the run", "duration_s = 10"],
        );
    }
    for edge in ["0", "10.0"] {
        assert!(parse(&edit("at_s = 5.0", &format!("at_s = {edge}"))).is_ok());
    }

    let t = edit("stop = true", "move_base = {}");
    assert_err(
        &t,
        "systems[0].events[0].move_base",
        Some(line_of(&t, "move_base")),
        &["empty transform"],
    );
}

#[test]
fn runtime_devices() {
    let t = MINIMAL.replace("[[runtime.devices]]\nrole = \"head\"\nsegment = \"head\"\n\n", "").replace(
        "[[runtime.devices]]\nrole = \"left_hand\"\nsegment = \"left_hand\"\noffset = { random_mm = 60.0, random_deg = 40.0 }\n",
        "",
    );
    assert_err(
        &t,
        "runtime.devices",
        Some(line_of(&t, "[runtime]")),
        &["no devices", "[[runtime.devices]]"],
    );

    let t = edit("rotation_noise_deg = 0.1", "rotation_noise_deg = 0.1\ndevices = []");
    let t = t.replace("[[runtime.devices]]\nrole = \"head\"\nsegment = \"head\"\n\n", "").replace(
        "[[runtime.devices]]\nrole = \"left_hand\"\nsegment = \"left_hand\"\noffset = { random_mm = 60.0, random_deg = 40.0 }\n",
        "",
    );
    assert_err(&t, "runtime.devices", Some(line_of(&t, "devices = []")), &["no devices"]);

    let t = edit("role = \"left_hand\"", "role = \"head\"");
    let e = assert_err(
        &t,
        "runtime.devices[1].role",
        Some(nth_line_of(&t, "role = \"head\"", 1)),
        &["second \"head\" device", "runtime.devices[0]"],
    );
    assert!(
        e.message.contains(&format!("line {}", nth_line_of(&t, "[[runtime.devices]]", 0))),
        "{e}"
    );

    let t = edit("role = \"left_hand\"", "role = \"tracker\"").replacen(
        "role = \"head\"",
        "role = \"tracker\"",
        1,
    );
    let s = parse(&t).unwrap();
    assert!(s.runtime.devices.iter().all(|d| d.role == DeviceRole::Tracker));
}

#[test]
fn systems_need_sensors() {
    let t = edit("[[systems.sensors]]\nname = \"chest\"\nsegment = \"chest\"\n", "");
    assert_err(
        &t,
        "systems[1].sensors",
        Some(nth_line_of(&t, "[[systems]]", 1)),
        &["\"imu\" has no sensors"],
    );
    let t = format!("{}sensors = []\n", MINIMAL.rsplit_once("[[systems.sensors]]").unwrap().0);
    assert_err(&t, "systems[1].sensors", Some(line_of(&t, "sensors = []")), &["has no sensors"]);
}

#[test]
fn offsets_and_bases() {
    let t = edit(
        "random_mm = 60.0, random_deg = 40.0",
        "random_mm = 60.0, rotation_deg = [0.0, 0.0, 0.0]",
    );
    assert_err(
        &t,
        "runtime.devices[1].offset",
        Some(line_of(&t, "rotation_deg")),
        &["mixes a fixed offset"],
    );

    let t = edit_nth("base = { random = true }", 0, "base = { random = false }");
    assert_err(
        &t,
        "systems[0].base.random",
        Some(line_of(&t, "random = false")),
        &["`random = false`", "translation = [x, y, z]"],
    );

    let t = edit_nth(
        "base = { random = true }",
        0,
        "base = { random = true, translation = [0, 0, 0] }",
    );
    assert_err(&t, "systems[0].base", Some(line_of(&t, "translation")), &["not both"]);

    let t = edit_nth("base = { random = true }", 0, "base = {}");
    assert_err(&t, "systems[0].base", Some(line_of(&t, "base = {}")), &["empty base"]);

    let t = edit_nth("base = { random = true }", 0, "base = { random = true, yaw = 3 }");
    assert_err(&t, "systems[0].base.yaw", Some(line_of(&t, "yaw")), &["`random`", "`translation`"]);

    // An empty offset table is the identity.
    let t = edit("random_mm = 60.0, random_deg = 40.0", "");
    assert_eq!(parse(&t).unwrap().runtime.devices[1].offset, OffsetSpec::IDENTITY);
}

#[test]
fn dropout_keys() {
    let t = edit("latency_ms = 50.0", "latency_ms = 50.0\ndropout = { rate_per_min = 2.0 }");
    assert_err(
        &t,
        "systems[0].dropout.mean_duration_s",
        Some(line_of(&t, "dropout")),
        &["missing"],
    );
    let t = edit(
        "latency_ms = 50.0",
        "latency_ms = 50.0\ndropout = { rate_per_min = 2.0, mean_duration_s = 0 }",
    );
    assert_err(
        &t,
        "systems[0].dropout.mean_duration_s",
        Some(line_of(&t, "dropout")),
        &["must be > 0"],
    );
}

#[test]
fn syntax_errors_name_the_line_and_key() {
    let t = edit("rate_hz = 30.0", "rate_hz = fast");
    assert_err(&t, "systems[0].rate_hz", Some(line_of(&t, "fast")), &["not valid TOML"]);

    let t = edit("segment = \"chest\"", "segment = \"chest");
    assert_err(
        &t,
        "systems[1].sensors[0].segment",
        Some(line_of(&t, "segment = \"chest\n")),
        &["not valid TOML"],
    );

    let t = edit("seed = 7", "seed = 7\nseed = 8");
    assert_err(&t, "seed", Some(line_of(&t, "seed = 8")), &["duplicate key"]);
}

#[test]
fn inline_and_dotted_forms_are_equivalent() {
    // Arrays of inline tables and dotted keys are plain TOML; they read the same.
    let t = edit(
        "[[systems.sensors]]\nname = \"chest\"\nsegment = \"chest\"\n",
        "sensors = [\n  { name = \"chest\", segment = \"chest\" },\n  { name = \"hip\", segment = \"hips\", offset.random_deg = 5.0 },\n]\n",
    );
    let s = parse(&t).unwrap_or_else(|e| panic!("{e}"));
    let imu = &s.systems[1];
    assert_eq!(imu.sensors.len(), 2);
    assert_eq!(imu.sensors[1].line, line_of(&t, "name = \"hip\""));
    assert_eq!(imu.sensors[1].offset, OffsetSpec::Random { random_mm: 0.0, random_deg: 5.0 });

    let t2 = t.replace("offset.random_deg = 5.0", "offset.random_dg = 5.0");
    assert_err(
        &t2,
        "systems[1].sensors[1].offset.random_dg",
        Some(line_of(&t2, "random_dg")),
        &["did you mean `random_deg`"],
    );
}
