//! The xrfusion layer end to end: installed as an implicit layer (its real manifest template)
//! above Debian's core validation layer, between real loaders and the mock runtime.

use std::path::PathBuf;
use std::time::Duration;

use serde_json::Value;
use xrfusion_harness::{cargo_build, profile_dir, workspace_root, XrEnv, DEBIAN_LOADER};

const PROBE: &str = env!("CARGO_BIN_EXE_xrfusion-probe");
const LAYER_EXTS: [&str; 6] = [
    "XR_EXT_hand_tracking",
    "XR_EXT_hand_tracking_data_source",
    "XR_FB_body_tracking",
    "XR_META_body_tracking_full_body",
    "XR_HTC_body_tracking",
    "XR_BD_body_tracking",
];

/// The layer library, built (or brought up to date) for this profile.
fn layer_library() -> PathBuf {
    cargo_build("xrfusion-layer").unwrap_or_else(|e| panic!("{e}"));
    let lib = profile_dir().join("libxrfusion_layer.so");
    assert!(lib.exists(), "{} missing", lib.display());
    lib
}

/// A hermetic environment with the core validation layer and our layer installed from
/// `manifests/` (the same template `xrfusion install` writes), its hub pointed at an empty
/// private directory: no hub.
fn env_with_layer() -> XrEnv {
    let mut env = XrEnv::new();
    env.enable_core_validation();
    let template = std::fs::read_to_string(
        workspace_root().join("manifests/XR_APILAYER_XRFUSION_fusion.json.in"),
    )
    .expect("manifest template");
    let lib = layer_library();
    let manifest = template.replace("@LIBRARY_PATH@", &lib.to_string_lossy());
    env.add_implicit_layer("XR_APILAYER_XRFUSION_fusion.json", &manifest);
    let hub_dir = env.dir().join("hub");
    std::fs::create_dir_all(&hub_dir).unwrap();
    let _ = std::fs::set_permissions(&hub_dir, std::os::unix::fs::PermissionsExt::from_mode(0o700));
    env.set("XRFUSION_HUB_DIR", hub_dir.to_string_lossy());
    env.set("XRFUSION_RUNTIME_DIR", hub_dir.to_string_lossy());
    env
}

#[test]
fn hello_xr_vulkan_with_the_layer_runs_300_frames_with_no_validation_errors() {
    let mut env = env_with_layer();
    env.set("XRFUSION_MOCK_EXIT_AFTER_FRAMES", "300");
    let out = env.run(env.hello_xr("Vulkan"), Duration::from_secs(180));
    assert!(!out.timed_out, "timed out\n{}", out.log());
    assert!(out.status.success(), "hello_xr: {}\n{}", out.status, out.log());
    let all = format!("{}{}", out.stdout, out.stderr);
    assert!(
        all.contains("Core Validation output type: text"),
        "validation layer not loaded\n{}",
        out.log()
    );
    let errors = env.validation_errors();
    assert!(errors.is_empty(), "{} validation errors:\n{}", errors.len(), env.validation_output());
    assert!(!all.contains("internal error"), "{}", out.log());
    let r = env.report().unwrap_or_else(|e| panic!("{e}\n{}", out.log()));
    assert!(r.frames >= 300 && r.frames_with_layers >= 300, "{} frames", r.frames);
    assert_eq!(r.panics, 0);
    assert_eq!(r.session_states.last().map(String::as_str), Some("EXITING"));
    // The layer was there: it added XR_KHR_convert_timespec_time and its own action set, and
    // rode on hello_xr's syncs instead of adding its own.
    assert!(
        r.enabled_extensions.iter().any(|e| e == "XR_KHR_convert_timespec_time"),
        "{:?}\n{}",
        r.enabled_extensions,
        out.log()
    );
    let calls = |f: &str| r.calls.get(f).copied().unwrap_or(0);
    assert_eq!(calls("xrCreateActionSet"), 2, "hello_xr's set and the layer's: {:?}", r.calls);
    assert_eq!(calls("xrAttachSessionActionSets"), 1, "one attach");
    assert!(
        calls("xrSyncActions") <= calls("xrWaitFrame") + 2,
        "never a second sync: {:?}",
        r.calls
    );
    assert!(calls("xrCreateActionSpace") >= 2 + 2, "hello_xr's two hand spaces and our two grips");
    let other: Vec<_> = r.errors.iter().filter(|(f, _)| *f != "xrGetInstanceProcAddr").collect();
    assert!(other.is_empty(), "errors returned: {other:?}");
    eprintln!("hello_xr -g Vulkan with the layer: {} frames, calls {:?}", r.frames, r.calls);
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .map(|a| a.iter().filter_map(|s| s.as_str().map(String::from)).collect())
        .unwrap_or_default()
}

#[test]
fn the_probe_gets_emulated_trackers_passing_through_without_a_hub_through_both_loaders() {
    for loader in ["static", DEBIAN_LOADER] {
        let env = env_with_layer();
        let mut env = env;
        env.set("XRFUSION_MOCK_EPOCH_NS", xrfusion_ipc::host_now_ns().to_string());
        let out_file = env.dir().join("probe.json");
        let mut cmd = env.command(PROBE);
        cmd.args(["--loader", loader, "--duration", "2", "--out"]).arg(&out_file);
        let out = env.run(cmd, Duration::from_secs(60));
        assert!(
            !out.timed_out && out.status.success(),
            "probe --loader {loader}: {}\n{}",
            out.status,
            out.log()
        );
        let j: Value = serde_json::from_str(&std::fs::read_to_string(&out_file).unwrap()).unwrap();
        assert!(j["fatal"].is_null(), "{}", j["fatal"]);
        assert_eq!(j["errors_total"], 0, "{loader}: {}", j["errors"]);
        let offered = strings(&j["extensions_offered"]);
        let enabled = strings(&j["extensions_enabled"]);
        for e in LAYER_EXTS {
            assert!(offered.iter().any(|o| o == e), "{loader}: {e} not offered: {offered:?}");
        }
        for e in [
            "XR_EXT_hand_tracking",
            "XR_FB_body_tracking",
            "XR_META_body_tracking_full_body",
            "XR_HTC_body_tracking",
            "XR_BD_body_tracking",
        ] {
            assert!(enabled.iter().any(|o| o == e), "{loader}: {e} not enabled: {enabled:?}");
        }
        let sets = j["sets"].as_object().unwrap();
        for name in ["hand_left", "hand_right", "fb_body", "meta_full_body", "htc_body", "bd_body"]
        {
            let s = &sets[name];
            assert_eq!(s["created"], true, "{loader}: {name}: {s}");
            assert!(s["frames_located"].as_u64().unwrap() > 100, "{loader}: {name}: {s}");
            assert_eq!(
                s["frames_active"].as_u64().unwrap(),
                0,
                "{loader}: {name} active without a hub: {s}"
            );
        }
        let errors = env.validation_errors();
        assert!(
            errors.is_empty(),
            "validation errors through {loader}:\n{}",
            env.validation_output()
        );
        let r = env.report().unwrap();
        // Stripped before the runtime: it never saw the emulated names.
        for e in LAYER_EXTS {
            assert!(
                !r.enabled_extensions.iter().any(|x| x == e),
                "{loader}: {e} reached the runtime"
            );
        }
        assert_eq!(r.panics, 0);
        assert!(
            out.stderr.contains("[xrfusion layer] no hub running"),
            "{loader}: one log line\n{}",
            out.stderr
        );
        assert_eq!(
            out.stderr.matches("[xrfusion layer] no hub running").count(),
            1,
            "{}",
            out.stderr
        );
    }
}

#[test]
fn disable_environment_turns_the_layer_off() {
    let mut env = env_with_layer();
    env.set("DISABLE_XRFUSION_LAYER", "1");
    env.set("XRFUSION_MOCK_EPOCH_NS", xrfusion_ipc::host_now_ns().to_string());
    let out_file = env.dir().join("probe.json");
    let mut cmd = env.command(PROBE);
    cmd.args(["--loader", DEBIAN_LOADER, "--duration", "1", "--out"]).arg(&out_file);
    let out = env.run(cmd, Duration::from_secs(60));
    assert!(out.status.success(), "{}", out.log());
    let j: Value = serde_json::from_str(&std::fs::read_to_string(&out_file).unwrap()).unwrap();
    let offered = strings(&j["extensions_offered"]);
    assert!(!offered.iter().any(|o| o == "XR_FB_body_tracking"), "{offered:?}");
    assert!(!out.stderr.contains("[xrfusion layer]"), "{}", out.stderr);
}
