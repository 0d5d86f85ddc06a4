//! The `xrfusion` binary end to end: `simulate` prints every report field of SCHEMA.md, is
//! deterministic for a seed, records what the engine saw, and refuses broken scenarios with a
//! message naming the key and line.

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

fn shared(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared")).join(rel)
}

fn xrfusion(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_xrfusion")).args(args).output().expect("run xrfusion")
}

fn simulate_json(file: &str, seed: Option<&str>) -> Value {
    let path = shared(file);
    let mut args = vec!["simulate", path.to_str().unwrap(), "--json"];
    if let Some(s) = seed {
        args.extend_from_slice(&["--seed", s]);
    }
    let out = xrfusion(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("the report is JSON")
}

#[test]
fn simulate_prints_every_schema_field() {
    let r = simulate_json("scenarios/kinect-skeleton.toml", None);
    for key in ["scenario", "seed", "duration_s"] {
        assert!(r.get(key).is_some(), "missing {key}");
    }
    assert_eq!(r["scenario"], "kinect-skeleton");
    assert_eq!(r["seed"], 1);
    let id = &r["identification"];
    for key in ["expected_links", "correct_links", "wrong_links", "decoys_linked", "links"] {
        assert!(id.get(key).is_some(), "missing identification.{key}");
    }
    // Kinect Head, HandLeft and HandRight sit on segments with a runtime device.
    assert_eq!(id["expected_links"], 3);
    for l in id["links"].as_array().unwrap() {
        for key in ["system", "sensor", "device", "truth", "first_correct_s", "correct_fraction"] {
            assert!(l.get(key).is_some(), "missing links[].{key}");
        }
    }
    for l in r["latency"].as_array().unwrap() {
        for key in ["system", "true_ms", "estimated_ms", "error_ms"] {
            assert!(l.get(key).is_some(), "missing latency[].{key}");
        }
    }
    assert_eq!(r["latency"][0]["true_ms"], 65.0);
    for c in r["calibration"].as_array().unwrap() {
        for key in ["system", "state", "converged_s", "translation_error_mm", "rotation_error_deg"]
        {
            assert!(c.get(key).is_some(), "missing calibration[].{key}");
        }
    }
    assert!(r["faults"].is_array());
    for key in [
        "joints",
        "mean_error_mm",
        "p95_error_mm",
        "external_only_mean_error_mm",
        "external_only_at_sample_time_mean_error_mm",
        "fused_on_external_joints_mean_error_mm",
        "runtime_only_mean_error_mm",
        "mean_rotation_error_deg",
    ] {
        assert!(r["fusion"].get(key).is_some(), "missing fusion.{key}");
    }
    for key in ["engine_us_per_frame_mean", "engine_us_per_frame_p99", "wall_s"] {
        assert!(r["timing"][key].is_number(), "timing.{key} is measured");
    }
}

#[test]
fn the_same_seed_gives_the_same_report_but_timing() {
    let strip = |mut v: Value| {
        v.as_object_mut().unwrap().remove("timing");
        v
    };
    let a = strip(simulate_json("scenarios/kinect-bumped.toml", Some("5")));
    let b = strip(simulate_json("scenarios/kinect-bumped.toml", Some("5")));
    assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&b).unwrap());
    assert_eq!(a["seed"], 5);
    assert_eq!(a["faults"][0]["at_s"], 30.0);
}

#[test]
fn record_writes_a_header_and_every_sample() {
    let dir = std::env::temp_dir().join(format!("xrfusion-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out_path = dir.join("rec.jsonl");
    let scenario = shared("scenarios/tracker-moved-and-decoys.toml");
    let out =
        xrfusion(&["simulate", scenario.to_str().unwrap(), "--record", out_path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&out_path).unwrap();
    let mut lines = text.lines();
    let header: Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    assert_eq!(header["type"], "header");
    assert_eq!(header["version"], 1);
    let streams = header["streams"].as_array().unwrap().len();
    assert_eq!(streams, 3 + 5, "3 runtime devices and 5 trackers");
    let sys = &header["systems"][0];
    assert_eq!(sys["sensors"][1]["mounts"].as_array().unwrap().len(), 2, "tracker 1 is reattached");
    assert_eq!(sys["sensors"][3]["decoy"], true);
    let mut n = 0;
    let mut last_arrival = i64::MIN;
    let mut per_stream = vec![0usize; streams];
    for line in lines {
        let s: Value = serde_json::from_str(line).unwrap();
        assert_eq!(s["type"], "sample");
        let arrival = s["arrival_ns"].as_i64().unwrap();
        assert!(arrival >= last_arrival, "samples in the order the engine saw them");
        last_arrival = arrival;
        per_stream[s["stream"].as_u64().unwrap() as usize] += 1;
        assert!(s["truth"]["pose"]["q"].as_array().unwrap().len() == 4);
        n += 1;
    }
    // 40 s at 90 Hz for 3 devices, and at 90 Hz for 5 trackers (minus the phase of each).
    assert_eq!(per_stream[0], 3601);
    assert!(per_stream[3..].iter().all(|&c| (3590..=3601).contains(&c)), "{per_stream:?}");
    assert_eq!(n, per_stream.iter().sum::<usize>());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_broken_scenario_names_the_key_and_line() {
    let dir = std::env::temp_dir().join(format!("xrfusion-broken-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = std::fs::read_to_string(shared("scenarios/kinect-skeleton.toml")).unwrap();
    let cases = [
        ("rate_hz = 30.0", "rate_hz = -30.0", "systems[0].rate_hz"),
        ("latency_ms = 65.0", "latency_ms = 65.0\nlatency_jitter = 1.0", "latency_jitter"),
        ("rate_hz = 90.0", "rate_hz = \"fast\"", "runtime.rate_hz"),
        ("cmu_01_01.bvh", "no_such_clip.bvh", "motion.path"),
        ("segment = \"hips\"", "segment = \"tail\"", "systems[0].sensors[0].segment"),
    ];
    for (from, to, key) in cases {
        let text = good.replacen(from, to, 1);
        let line = text.lines().position(|l| l.contains(to.lines().last().unwrap())).unwrap() + 1;
        let path = dir.join("broken.toml");
        // Keep the clip path valid relative to the temp dir.
        let text =
            text.replace("../data/motion/", &format!("{}/", shared("data/motion").display()));
        std::fs::write(&path, text).unwrap();
        let out = xrfusion(&["simulate", path.to_str().unwrap()]);
        assert!(!out.status.success(), "{key}: should fail");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(key), "{key}: {err}");
        assert!(err.contains(&format!(":{line}:")), "{key} at line {line}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn demo_runs_the_built_in_scenario() {
    let out = xrfusion(&["demo", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["scenario"], "demo");
}

/// The spooky-hands recordings are read as their data README describes them: its table (errors
/// against OptiTrack without alignment, frames 100-500) comes out of our reading, and every
/// frame of every hand gets a fused position.
#[test]
fn spooky_hands_reading_reproduces_the_data_readme() {
    let out = xrfusion(&["evaluate-spooky-hands", shared("data/spooky-hands").to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    for row in [
        "| test1 | L | 12.2 ± 3.9 | 24.7 ± 13.8 | 26.9 ± 12.4 |",
        "| test1 | R | 13.0 ± 3.2 | 20.3 ± 9.5 | 23.8 ± 9.0 |",
        "| test2 | L | 14.1 ± 4.6 | 23.8 ± 14.3 | 21.4 ± 8.2 |",
        "| test2 | R | 11.9 ± 2.6 | 26.9 ± 19.1 | 23.5 ± 9.9 |",
        "| balltest | L | 12.0 ± 2.0 | 32.2 ± 7.8 | 22.6 ± 5.1 |",
        "| balltest | R | 14.1 ± 4.3 | 38.0 ± 11.6 | 23.0 ± 14.3 |",
    ] {
        assert!(text.contains(row), "missing {row} in\n{text}");
    }
    for frames in ["696/696", "651/651", "752/752"] {
        assert_eq!(text.matches(frames).count(), 2, "{frames} in\n{text}");
    }
}
