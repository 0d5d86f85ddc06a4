//! The probe (headless, `XR_MND_headless`) against the mock runtime through both loaders: the
//! current Khronos loader built into the probe, and Debian's 1.0.20 `libopenxr_loader.so.1`.

use std::time::Duration;

use serde_json::Value;
use xrfusion_harness::{XrEnv, DEBIAN_LOADER};

const PROBE: &str = env!("CARGO_BIN_EXE_xrfusion-probe");

struct Run {
    json: Value,
    env: XrEnv,
}

fn probe(loader: &str, native_hands: bool, extra: &[&str]) -> Run {
    let mut env = XrEnv::new();
    env.enable_core_validation();
    // One clock for the runtime and the probe's truth: scenario time 0 is now.
    env.set("XRFUSION_MOCK_EPOCH_NS", xrfusion_ipc::host_now_ns().to_string());
    if native_hands {
        env.set("XRFUSION_MOCK_NATIVE_HAND_TRACKING", "1");
    }
    let out_file = env.dir().join("probe.json");
    let mut cmd = env.command(PROBE);
    cmd.args(["--loader", loader, "--duration", "2", "--out"]).arg(&out_file).args(extra);
    let out = env.run(cmd, Duration::from_secs(60));
    assert!(!out.timed_out, "probe timed out\n{}", out.log());
    assert!(out.status.success(), "probe --loader {loader}: {}\n{}", out.status, out.log());
    let text = std::fs::read_to_string(&out_file).unwrap_or_else(|e| panic!("{e}\n{}", out.log()));
    let json: Value = serde_json::from_str(&text).expect("probe JSON");
    assert!(json["fatal"].is_null(), "{}", json["fatal"]);
    Run { json, env }
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .map(|a| a.iter().filter_map(|s| s.as_str().map(String::from)).collect())
        .unwrap_or_default()
}

/// What every clean run shows, whichever loader.
fn check_clean_run(r: &Run, loader: &str) {
    let j = &r.json;
    assert_eq!(j["runtime_name"], "xrfusion mock runtime");
    assert_eq!(j["errors_total"], 0, "errors: {}", j["errors"]);
    let frames = j["frames"].as_u64().unwrap();
    // 2 s at 90 Hz is 180 frames: never more (the runtime paces), fewer only if starved.
    assert!((120..=195).contains(&frames), "{frames} frames");
    // The head through the loader is the scenario's head, in OpenXR's frame convention.
    let head = &j["sets"]["head"];
    assert_eq!(head["frames_active"], head["frames_located"], "{head}");
    assert!(head["frames_active"].as_u64().unwrap() >= 100, "{head}");
    assert!(head["max_mm"].as_f64().unwrap() < 0.1, "{head}");
    let states = strings(&j["session_states"]);
    assert_eq!(states.first().map(String::as_str), Some("IDLE"));
    assert_eq!(states.last().map(String::as_str), Some("EXITING"), "{states:?}");
    let errors = r.env.validation_errors();
    assert!(
        errors.is_empty(),
        "validation errors through {loader}:\n{}",
        r.env.validation_output()
    );
    let report = r.env.report().expect("mock report");
    assert_eq!(report.frames, frames, "the runtime counted the probe's frames");
    assert_eq!(report.panics, 0);
    let accepts_11 = j["loader_accepts_api_1_1"].as_bool().unwrap();
    if loader == "static" {
        assert!(accepts_11, "the built-in loader is the current (1.1) Khronos loader");
    } else {
        assert!(!accepts_11, "Debian's 1.0.20 loader refuses OpenXR 1.1 apps");
    }
}

#[test]
fn probe_through_both_loaders_sees_no_hand_or_body_tracking_without_a_layer() {
    for loader in ["static", DEBIAN_LOADER] {
        let r = probe(loader, false, &[]);
        check_clean_run(&r, loader);
        let offered = strings(&r.json["extensions_offered"]);
        assert!(offered.iter().any(|e| e == "XR_MND_headless"), "{offered:?}");
        for e in [
            "XR_EXT_hand_tracking",
            "XR_FB_body_tracking",
            "XR_META_body_tracking_full_body",
            "XR_HTC_body_tracking",
            "XR_BD_body_tracking",
        ] {
            assert!(!offered.iter().any(|o| o == e), "{e} offered without a layer: {offered:?}");
        }
        assert_eq!(strings(&r.json["extensions_enabled"]), ["XR_MND_headless"]);
        let sets = r.json["sets"].as_object().unwrap();
        assert_eq!(sets.keys().collect::<Vec<_>>(), ["head"], "no hand or body set");
    }
}

#[test]
fn probe_through_both_loaders_measures_native_hand_joints_at_the_truth() {
    for loader in ["static", DEBIAN_LOADER] {
        let r = probe(loader, true, &[]);
        check_clean_run(&r, loader);
        assert!(strings(&r.json["extensions_enabled"]).iter().any(|e| e == "XR_EXT_hand_tracking"));
        for hand in ["hand_left", "hand_right"] {
            let s = &r.json["sets"][hand];
            assert_eq!(s["created"], true, "{hand}: {s}");
            let frames = s["frames_located"].as_u64().unwrap();
            assert_eq!(
                s["frames_active"].as_u64().unwrap(),
                frames,
                "{hand} active every focused frame"
            );
            assert_eq!(s["joints_compared"].as_u64().unwrap(), 26 * frames);
            // Same truth on both sides, so only float rounding remains: well within a few mm.
            let mean = s["mean_mm"].as_f64().unwrap();
            let p95 = s["p95_mm"].as_f64().unwrap();
            assert!(
                mean < 1.0 && p95 < 2.0,
                "{hand} through {loader}: mean {mean} mm, p95 {p95} mm"
            );
            assert!(s["first_active_s"].as_f64().unwrap() < 0.1, "{s}");
        }
    }
}

#[test]
fn the_hand_error_is_measured_not_assumed() {
    // The probe's truth runs 0.3 s ahead of the runtime's (`--epoch-ns` overrides the shared
    // epoch for the probe only): the moving hands must then be measurably off.
    let mut env = XrEnv::new();
    let epoch = xrfusion_ipc::host_now_ns();
    env.set("XRFUSION_MOCK_EPOCH_NS", epoch.to_string());
    env.set("XRFUSION_MOCK_NATIVE_HAND_TRACKING", "1");
    let out_file = env.dir().join("probe.json");
    let mut cmd = env.command(PROBE);
    cmd.args(["--duration", "2", "--epoch-ns", &(epoch - 300_000_000).to_string(), "--out"])
        .arg(&out_file);
    let out = env.run(cmd, Duration::from_secs(60));
    assert!(out.status.success(), "{}", out.log());
    let j: Value = serde_json::from_str(&std::fs::read_to_string(&out_file).unwrap()).unwrap();
    assert_eq!(j["epoch_ns"].as_i64(), Some(epoch - 300_000_000));
    for set in ["hand_left", "hand_right", "head"] {
        let mean = j["sets"][set]["mean_mm"].as_f64().unwrap();
        assert!(mean > 10.0, "{set}: {mean} mm with the truth 0.3 s off");
    }
}

#[test]
fn the_core_validation_layer_catches_a_deliberately_bad_call_before_the_runtime() {
    let r = probe(DEBIAN_LOADER, false, &["--provoke-validation-error"]);
    assert_eq!(r.json["provoked_result"], "XR_ERROR_VALIDATION_FAILURE");
    let errors = r.env.validation_errors();
    assert!(!errors.is_empty(), "no validation error recorded:\n{}", r.env.validation_output());
    assert!(
        errors.iter().any(|e| e.contains("VUID-XrSpaceLocation-type-type")),
        "{}",
        r.env.validation_output()
    );
    // The layer stopped the call: the runtime never saw a bad xrLocateSpace.
    let report = r.env.report().unwrap();
    assert!(!report.errors.contains_key("xrLocateSpace"), "{:?}", report.errors);
}

#[test]
fn an_implicit_layer_manifest_in_the_temp_data_home_is_loaded_and_its_disable_variable_works() {
    // The harness's implicit-layer path, exercised with a real layer: Debian's core validation
    // layer declared as an implicit layer of our own.
    let lib = "/usr/lib/x86_64-linux-gnu/openxr/1/api_layers/libXrApiLayer_core_validation.so";
    for disabled in [false, true] {
        let mut env = XrEnv::new();
        let manifest = xrfusion_harness::implicit_layer_manifest(
            "XR_APILAYER_LUNARG_core_validation",
            std::path::Path::new(lib),
            "DISABLE_XRFUSION_TEST_LAYER",
            &[],
        );
        let path = env.add_implicit_layer("test_layer.json", &manifest);
        assert!(path.starts_with(env.dir()));
        env.set("XR_CORE_VALIDATION_EXPORT_TYPE", "text");
        env.set("XR_CORE_VALIDATION_FILE_NAME", env.validation_file().to_string_lossy());
        if disabled {
            env.set("DISABLE_XRFUSION_TEST_LAYER", "1");
        }
        let mut cmd = env.command(PROBE);
        cmd.args(["--duration", "0.3", "--provoke-validation-error", "--out"])
            .arg(env.dir().join("p.json"));
        let out = env.run(cmd, Duration::from_secs(60));
        assert!(out.status.success(), "{}", out.log());
        let j: Value =
            serde_json::from_str(&std::fs::read_to_string(env.dir().join("p.json")).unwrap())
                .unwrap();
        let caught = !env.validation_errors().is_empty();
        assert_eq!(
            caught,
            !disabled,
            "layer loaded = {caught}, disabled = {disabled}\n{}",
            out.log()
        );
        assert_eq!(
            j["provoked_result"], "XR_ERROR_VALIDATION_FAILURE",
            "runtime or layer rejects it"
        );
        let runtime_saw_it = env.report().unwrap().errors.contains_key("xrLocateSpace");
        assert_eq!(runtime_saw_it, disabled);
    }
}
