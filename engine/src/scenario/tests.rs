//! Unit tests of the scenario module's pieces: line numbers from byte offsets, key paths,
//! typo suggestions, the key reconstruction for syntax errors, and the enums' names. The
//! file-level behaviour (every key, every error class) is tested in `tests/scenario_files.rs`.

use std::path::Path;

use super::tree::{edit_distance, guess_key, join, suggest, Cx};
use super::*;

#[test]
fn lines_from_byte_offsets() {
    let text = "a = 1\nb = 2\n\nc = 3";
    let cx = Cx::new(Path::new("x.toml"), text);
    assert_eq!(cx.line(0), 1);
    assert_eq!(cx.line(5), 1); // the newline itself
    assert_eq!(cx.line(6), 2);
    assert_eq!(cx.line(12), 3);
    assert_eq!(cx.line(13), 4);
    assert_eq!(cx.line(1000), 4);
}

#[test]
fn key_paths() {
    assert_eq!(join("", "systems"), "systems");
    assert_eq!(join("systems[0]", "rate_hz"), "systems[0].rate_hz");
    assert_eq!(join("motion.segments", "odd key"), "motion.segments.\"odd key\"");
    assert_eq!(join("", ""), "\"\"");
}

#[test]
fn typo_suggestions() {
    assert_eq!(edit_distance("nmae", "name"), 1);
    assert_eq!(edit_distance("rate_hx", "rate_hz"), 1);
    assert_eq!(edit_distance("", "abc"), 3);
    assert_eq!(edit_distance("kitten", "sitting"), 3);
    let keys = ["name", "duration_s", "seed", "rate_hz", "latency_ms"];
    assert_eq!(suggest("Name", &keys), Some("name"));
    assert_eq!(suggest("durations_s", &keys), Some("duration_s"));
    assert_eq!(suggest("latncy_ms", &keys), Some("latency_ms"));
    assert_eq!(suggest("velocity", &keys), None);
    assert_eq!(suggest("sed", &keys), Some("seed"));
    assert_eq!(suggest("xyz", &keys), None);
}

#[test]
fn keys_of_syntax_errors_from_headers() {
    let text = "\
name = \"x\"
[motion]
source = bvh
[[systems]]
name = \"a\"
[[systems.sensors]]
name = \"s0\"
[[systems.sensors]]
segment = head
[[systems]]
[[systems.sensors]]
offset.random_mm = ?
\"quoted key\" = 1
[[systems.events]]
";
    assert_eq!(guess_key(text, 1).as_deref(), Some("name"));
    assert_eq!(guess_key(text, 3).as_deref(), Some("motion.source"));
    assert_eq!(guess_key(text, 5).as_deref(), Some("systems[0].name"));
    assert_eq!(guess_key(text, 9).as_deref(), Some("systems[0].sensors[1].segment"));
    assert_eq!(guess_key(text, 10).as_deref(), Some("systems[1]"));
    // A new `[[systems]]` restarts the numbering of its sensors.
    assert_eq!(guess_key(text, 12).as_deref(), Some("systems[1].sensors[0].offset.random_mm"));
    assert_eq!(guess_key(text, 13).as_deref(), Some("systems[1].sensors[0].\"quoted key\""));
    assert_eq!(guess_key(text, 14).as_deref(), Some("systems[1].events[0]"));
    assert_eq!(guess_key(text, 99), None);
    assert_eq!(guess_key("# just a comment", 1), None);
}

#[test]
fn syntax_error_reports_the_line() {
    let e = Scenario::parse("name = \"x\"\nduration_s = = 3\n", Path::new("s.toml")).unwrap_err();
    assert_eq!(e.line, Some(2));
    assert_eq!(e.key.as_deref(), Some("duration_s"));
    assert!(e.message.starts_with("not valid TOML"), "{e}");
    assert!(!e.message.contains('\n'), "one line: {e}");
}

#[test]
fn error_display_leaves_out_unknown_parts() {
    let full = ScenarioError::at("a/b.toml", 3, "seed", "bad");
    assert_eq!(full.to_string(), "a/b.toml:3: `seed`: bad");
    let no_line = ScenarioError { line: None, ..full.clone() };
    assert_eq!(no_line.to_string(), "a/b.toml: `seed`: bad");
    assert_eq!(ScenarioError::new("a/b.toml", "bad").to_string(), "a/b.toml: bad");
}

#[test]
fn enum_names() {
    for role in DeviceRole::ALL {
        assert_eq!(DeviceRole::from_name(role.as_str()), Some(role));
        assert_eq!(role.to_string(), role.as_str());
    }
    assert_eq!(DeviceRole::LeftHand.to_string(), "left_hand");
    assert_eq!(DeviceRole::from_name("LeftHand"), None);
    assert!(DeviceRole::Tracker.may_repeat() && !DeviceRole::Head.may_repeat());
    for kind in SystemKind::ALL {
        assert_eq!(SystemKind::from_name(kind.as_str()), Some(kind));
        assert_eq!(kind.to_string(), kind.as_str());
    }
    assert!(!SystemKind::Orientations.has_position() && SystemKind::Orientations.has_rotation());
    assert!(SystemKind::Positions.has_position() && !SystemKind::Positions.has_rotation());
    // serde uses the same names (snake_case) as the file.
    let role: DeviceRole = toml::Value::String("right_hand".into()).try_into().unwrap();
    assert_eq!(role, DeviceRole::RightHand);
    let kind: SystemKind = toml::Value::String("orientations".into()).try_into().unwrap();
    assert_eq!(kind, SystemKind::Orientations);
}

#[test]
fn canonical_segments_are_unique_and_mirrored() {
    let mut sorted = CANONICAL_SEGMENTS.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(sorted.len(), CANONICAL_SEGMENTS.len());
    for s in CANONICAL_SEGMENTS.iter().filter(|s| s.starts_with("left_")) {
        assert!(CANONICAL_SEGMENTS.contains(&s.replacen("left_", "right_", 1).as_str()));
    }
    assert!(CANONICAL_SEGMENTS.contains(&DEFAULT_DECOY_SEGMENT));
}

#[test]
fn minus_zero_reads_as_zero() {
    let text = "\
name = \"z\"
duration_s = 1
seed = 0
[motion]
source = \"procedural\"
procedural = \"idle\"
[runtime]
rate_hz = 90
position_noise_mm = -0.0
rotation_noise_deg = 0
[[runtime.devices]]
role = \"head\"
segment = \"head\"
[[systems]]
name = \"s\"
kind = \"trackers\"
rate_hz = 1
latency_ms = 0
base = { random = true }
[[systems.sensors]]
name = \"0\"
segment = \"hips\"
";
    let s = Scenario::parse(text, Path::new("z.toml")).unwrap_or_else(|e| panic!("{e}"));
    assert!(s.runtime.position_noise_mm.is_sign_positive());
}
