//! The xrfusion layer end to end: installed as an implicit layer (its real manifest template)
//! above Debian's core validation layer, between real loaders and the mock runtime.

use std::path::PathBuf;
use std::time::Duration;

use serde_json::Value;
use xrfusion_engine::skeleton::joint_sets::JointSet;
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

// ---- with a hub ------------------------------------------------------------------------------

mod hub {
    use std::net::UdpSocket;
    use std::path::Path;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;

    use xrfusion_engine::scenario::Scenario;
    use xrfusion_engine::sim::Simulation;
    use xrfusion_engine::stream::StreamOrigin;
    use xrfusion_hub::{Hub, HubConfig};

    pub fn scenario() -> (Scenario, std::path::PathBuf) {
        let path = xrfusion_harness::workspace_root().join("tools/scenarios/demo.toml");
        (Scenario::load(&path).expect("demo scenario"), path)
    }

    /// The hub as `xrfusion demo` configures it: one loopback VMC source per external system.
    /// The runtime's devices are not preregistered: they come from the layer.
    pub fn start(sim: &Simulation, dir: &Path) -> Hub {
        Hub::start(HubConfig::for_simulation(sim, dir.to_path_buf(), None)).expect("hub")
    }

    /// Plays the external systems' samples as VMC datagrams (what `xrfusion demo` sends) in
    /// real time, scenario time 0 at host `epoch_ns`, to `addrs()` (re-read each datagram, so a
    /// restarted hub's new ports are followed); stops when `stop` is set.
    pub fn play(
        sim: Arc<Simulation>,
        epoch_ns: i64,
        addrs: Arc<std::sync::Mutex<Vec<std::net::SocketAddr>>>,
        stop: Arc<AtomicBool>,
    ) -> std::thread::JoinHandle<u64> {
        std::thread::spawn(move || {
            let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
            let samples = sim.generate();
            let mut sent = 0;
            for s in &samples {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                let name = &sim.streams[s.sample.stream.0 as usize];
                let StreamOrigin::External { system } = name.origin else { continue };
                xrfusion_ipc::sleep_until(epoch_ns + s.sample.arrival.nanos());
                let pose = s.sample.value.as_pose();
                let msg = xrfusion_protocols::osc::encode_bundle(vec![
                    xrfusion_protocols::vmc::encode_pose_message(
                        "/VMC/Ext/Tra/Pos/Local",
                        &name.name,
                        &pose,
                    ),
                ]);
                let a = addrs.lock().unwrap().get(system.0 as usize).copied();
                if let Some(a) = a {
                    if sock.send_to(&msg, a).is_ok() {
                        sent += 1;
                    }
                }
            }
            sent
        })
    }

    pub fn addrs(h: &Hub) -> Vec<std::net::SocketAddr> {
        h.source_addrs().into_iter().map(|(_, a)| a).collect()
    }
}

/// What a probe run with a hub gives: the probe's JSON, its stderr, the environment, and the
/// (last) hub's status.
struct HubRun {
    json: Value,
    stderr: String,
    status: Value,
    /// The mock runtime's counters (calls that reached it).
    report: xrfusion_mock_runtime::report::Report,
}

/// Runs the probe through `loader` against the demo scenario with a hub fed by the scenario
/// player; `kill_at_s`: shut the hub down at that scenario time and restart it 3 s later;
/// `native_hands`: the mock runtime has its own hand tracking, whose fingers curl.
fn probe_with_hub(
    loader: &str,
    duration_s: f64,
    kill_at_s: Option<f64>,
    mock_env: &[(&str, &str)],
) -> HubRun {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};
    let mut env = env_with_layer();
    let hub_dir = PathBuf::from(&env.vars()["XRFUSION_HUB_DIR"]);
    let (scenario, path) = hub::scenario();
    let sim = Arc::new(xrfusion_engine::sim::Simulation::new(&scenario, scenario.seed).unwrap());
    // The probe starts within a second; scenario time 0 a little later for every party.
    let epoch = xrfusion_ipc::host_now_ns() + 1_500_000_000;
    env.set("XRFUSION_MOCK_EPOCH_NS", epoch.to_string());
    env.set("XRFUSION_MOCK_SCENARIO", path.to_string_lossy());
    env.set("XRFUSION_MOCK_SEED", scenario.seed.to_string());
    for (k, v) in mock_env {
        env.set(k, v);
    }
    let h = hub::start(&sim, &hub_dir);
    let addrs = Arc::new(Mutex::new(hub::addrs(&h)));
    let mut h = Some(h);
    let stop = Arc::new(AtomicBool::new(false));
    let player = hub::play(sim.clone(), epoch, addrs.clone(), stop.clone());
    let out_file = env.dir().join("probe.json");
    let mut cmd = env.command(PROBE);
    cmd.args(["--loader", loader, "--duration", &duration_s.to_string(), "--out"]).arg(&out_file);
    let killer = kill_at_s.map(|at| {
        let (sim, addrs, hub_dir) = (sim.clone(), addrs.clone(), hub_dir.clone());
        let h_killed = h.take().unwrap();
        std::thread::spawn(move || {
            let wait = |s: f64| {
                let due = epoch + (s * 1e9) as i64;
                while xrfusion_ipc::host_now_ns() < due {
                    std::thread::sleep(Duration::from_millis(10));
                }
            };
            wait(at);
            h_killed.shutdown();
            wait(at + 3.0);
            let h2 = hub::start(&sim, &hub_dir);
            *addrs.lock().unwrap() = hub::addrs(&h2);
            h2
        })
    });
    let out = env.run(cmd, Duration::from_secs_f64(duration_s + 90.0));
    stop.store(true, Ordering::Relaxed);
    let sent = player.join().unwrap_or(0);
    let status = match killer {
        Some(k) => {
            let h2 = k.join().unwrap();
            let st = h2.status();
            h2.shutdown();
            st
        }
        None => {
            let h = h.take().unwrap();
            let st = h.status();
            h.shutdown();
            st
        }
    };
    eprintln!("{loader}: player sent {sent} datagrams; hub status: {}", status);
    // The layer pushed the runtime's own head and grips, named by the runtime, in real time.
    let natives = status["native"]["streams"].as_array().cloned().unwrap_or_default();
    for device in ["head", "left_hand", "right_hand"] {
        let n = natives.iter().find(|s| s["device"] == device);
        let n =
            n.unwrap_or_else(|| panic!("{loader}: no native {device} from the layer: {natives:?}"));
        assert_eq!(n["runtime"], "xrfusion mock runtime");
        // At least 2 s of 90 Hz frames after the restart (or the whole run).
        assert!(n["samples"].as_u64().unwrap() > 180, "{loader}: {device}: {n}");
    }
    assert!(!out.timed_out && out.status.success(), "probe: {}\n{}", out.status, out.log());
    let j: Value = serde_json::from_str(&std::fs::read_to_string(&out_file).unwrap()).unwrap();
    assert!(j["fatal"].is_null(), "{}", j["fatal"]);
    let errors = env.validation_errors();
    assert!(errors.is_empty(), "validation errors:\n{}", env.validation_output());
    let report = env.report().unwrap_or_else(|e| panic!("{loader}: {e}"));
    HubRun { json: j, stderr: out.stderr, status, report }
}

/// `xrfusion simulate`'s fused-joint mean error on the demo scenario (mm) and its calibration
/// time (s), from the engine run offline exactly as `simulate` runs it.
fn simulate_reference() -> (f64, f64) {
    let bin = profile_dir().join("xrfusion");
    if !bin.exists() {
        cargo_build("xrfusion-tools").unwrap_or_else(|e| panic!("{e}"));
    }
    let (_, path) = hub::scenario();
    let out =
        std::process::Command::new(&bin).arg("simulate").arg(&path).arg("--json").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    let err = r["fusion"]["mean_error_mm"].as_f64().unwrap();
    let cal = r["calibration"][0]["converged_s"].as_f64().unwrap();
    (err, cal)
}

#[test]
fn the_probe_gets_active_fused_joints_from_a_hub_through_both_loaders() {
    let (sim_err_mm, cal_s) = simulate_reference();
    for loader in ["static", DEBIAN_LOADER] {
        let HubRun { json: j, stderr, .. } = probe_with_hub(loader, 14.0, None, &[]);
        let sets = &j["sets"];
        let names = ["hand_left", "hand_right", "fb_body", "meta_full_body", "htc_body", "bd_body"];
        for name in names {
            eprintln!("{loader}: {name}: {}", sets[name]);
        }
        for name in names {
            let s = &sets[name];
            assert!(
                s["frames_active"].as_u64().unwrap() > 0,
                "{loader}: {name} never active: {s}\n{stderr}"
            );
            let first = s["first_active_scenario_s"].as_f64().unwrap();
            assert!(
                first <= 2.0 * cal_s,
                "{loader}: {name} active at {first:.1} s, calibration {cal_s:.1} s"
            );
        }
        // `simulate` scores the 22 body joints; HTC's 26 are body joints only (no fingers),
        // the closest like-for-like set.
        let mean = sets["htc_body"]["mean_mm"].as_f64().unwrap();
        assert!(
            mean <= 2.0 * sim_err_mm,
            "{loader}: HTC body mean {mean:.1} mm > 2 x {sim_err_mm:.1} mm"
        );
        assert!(stderr.contains("[xrfusion layer] hub available"), "{stderr}");
    }
}

#[test]
fn killing_the_hub_mid_run_makes_joints_inactive_until_it_restarts() {
    let HubRun { json: j, stderr, .. } = probe_with_hub(DEBIAN_LOADER, 16.0, Some(9.0), &[]);
    // The app kept running to a clean exit (checked in probe_with_hub); the layer saw the hub
    // come, go and come back, one line each.
    let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("[xrfusion layer]")).collect();
    let up: Vec<usize> = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| l.contains("hub available"))
        .map(|(i, _)| i)
        .collect();
    let down: Vec<usize> = lines
        .iter()
        .enumerate()
        .filter(|(_, l)| l.contains("joints inactive"))
        .map(|(i, _)| i)
        .collect();
    assert!(up.len() >= 2, "{lines:#?}");
    assert!(
        down.iter().any(|d| *d > up[0] && *d < up[up.len() - 1]),
        "inactive between two actives: {lines:#?}"
    );
    let s = &j["sets"]["hand_left"];
    let (active, located) =
        (s["frames_active"].as_u64().unwrap(), s["frames_located"].as_u64().unwrap());
    assert!(active > 0 && active + 150 < located, "about 3 s of 90 Hz frames inactive: {s}");
}

/// The mean distance (mm) of the curled truth's hand joints from the same hand relaxed, over
/// the run's scenario times: what the relaxed model scores at best (placed on the true wrist).
fn relaxed_model_error_mm(duration_s: f64) -> f64 {
    use xrfusion_engine::skeleton::Side;
    use xrfusion_mock_runtime::truth::{load_scenario, Truth};
    let (_, path) = hub::scenario();
    let sc = load_scenario(Some(&path)).unwrap();
    let relaxed = Truth::new(&sc, sc.seed, 0).unwrap();
    let curled = Truth::new(&sc, sc.seed, 0).unwrap().with_finger_curl(true);
    let (mut sum, mut n) = (0.0, 0);
    for k in 0..(duration_s * 90.0) as i64 {
        let t = k * 1_000_000_000 / 90;
        for side in Side::BOTH {
            for (a, b) in relaxed.hand_joints(side, t).iter().zip(curled.hand_joints(side, t)) {
                sum += (a.0.translation.vector - b.0.translation.vector).norm();
                n += 1;
            }
        }
    }
    sum / n as f64 * 1e3
}

/// The mock runtime with its own hand tracking, fingers curling.
const NATIVE_HANDS: &[(&str, &str)] =
    &[("XRFUSION_MOCK_NATIVE_HAND_TRACKING", "1"), ("XRFUSION_MOCK_NATIVE_FINGER_CURL", "1")];

/// One native body extension of the mock runtime, for [`NATIVE_BODIES`].
struct NativeBody {
    /// The `XRFUSION_MOCK_NATIVE_BODY_TRACKING` value (`1` is FB alone; `meta` brings FB, which
    /// it depends on).
    mock: &'static str,
    /// The probe's set that is then the runtime's own, and its runtime function.
    set: &'static str,
    locate: &'static str,
    /// A set the layer emulates in that run from the same fused skeleton, sharing body joints.
    emulated: &'static str,
    emulated_set: JointSet,
}

/// Every body extension a runtime may have natively; each is the truth through the mock's
/// simulated inside-out estimator (about 28 mm RMS per joint, joints now and then inferred).
const NATIVE_BODIES: [NativeBody; 4] = [
    NativeBody {
        mock: "1",
        set: "fb_body",
        locate: "xrLocateBodyJointsFB",
        emulated: "htc_body",
        emulated_set: JointSet::HtcBody,
    },
    NativeBody {
        mock: "meta",
        set: "meta_full_body",
        locate: "xrLocateBodyJointsFB",
        emulated: "htc_body",
        emulated_set: JointSet::HtcBody,
    },
    NativeBody {
        mock: "htc",
        set: "htc_body",
        locate: "xrLocateBodyJointsHTC",
        emulated: "bd_body",
        emulated_set: JointSet::BdBody,
    },
    NativeBody {
        mock: "bd",
        set: "bd_body",
        locate: "xrLocateBodyJointsBD",
        emulated: "htc_body",
        emulated_set: JointSet::HtcBody,
    },
];

/// The mean distance (mm) from the truth of what the mock runtime's native body tracker of
/// `set` reports (its estimator, configured as the mock's default, through the same
/// `Truth::estimated_skeleton`) over the run's scenario times at 90 Hz: the runtime's own
/// answer, scored as the probe scores the app's joints.
fn native_estimator_error_mm(set: JointSet, duration_s: f64) -> f64 {
    use xrfusion_engine::skeleton::joint_sets::locate_body;
    use xrfusion_mock_runtime::truth::{load_scenario, Truth};
    let (_, path) = hub::scenario();
    let sc = load_scenario(Some(&path)).unwrap();
    let truth = Truth::new(&sc, sc.seed, 0).unwrap();
    let noise = xrfusion_mock_runtime::config::Config::default().native_body_noise;
    let mut estimator = xrfusion_engine::sim::native_body::NativeBodySim::new(noise, sc.seed);
    let (mut got, mut want) = (Vec::new(), Vec::new());
    let (mut sum, mut n) = (0.0, 0);
    for k in 0..(duration_s * 90.0) as i64 {
        let t = k * 1_000_000_000 / 90;
        assert!(locate_body(Some(&truth.estimated_skeleton(&mut estimator, t)), set, &mut got));
        assert!(locate_body(Some(&truth.skeleton(t)), set, &mut want));
        for (g, w) in got.iter().zip(&want) {
            sum += (g.pose.translation.vector - w.pose.translation.vector).norm();
            n += 1;
        }
    }
    sum / n as f64 * 1e3
}

/// A runtime with its own, imperfect, body tracking, for each body extension in turn
/// ([`NATIVE_BODIES`]): through the layer with a hub, the app's tracker of that set is the
/// runtime's (its locate calls reach the runtime), the hub counted the layer's bodies, and the
/// app's joints are the hub's fused ones: the layer says so, and they are where the set the
/// layer emulates from the same fused skeleton puts the same points (far closer than the
/// runtime's own estimate, whose error is the reference), active on every located frame and
/// within twice `simulate`'s error on the scenario. With the hub killed mid-run the app keeps
/// an active body every frame: the runtime's own joints.
#[test]
fn a_native_body_tracker_is_fused_and_the_app_gets_the_fused_body_for_every_extension() {
    let (sim_err_mm, _) = simulate_reference();
    for NativeBody { mock: value, set: name, locate, emulated, emulated_set } in NATIVE_BODIES {
        // The runtime's own body joints are this far from the truth, and so from the fused ones.
        let native_mm = native_estimator_error_mm(emulated_set, 14.0);
        let mock = [("XRFUSION_MOCK_NATIVE_BODY_TRACKING", value)];
        for loader in ["static", DEBIAN_LOADER] {
            let HubRun { json: j, stderr, status, report } =
                probe_with_hub(loader, 14.0, None, &mock);
            assert!(
                stderr.contains("answering with the hub's fused body"),
                "{loader}: {name}: the fused answer was never used\n{stderr}"
            );
            // Every body set the layer advertised is there, whichever are native (META's set
            // on a runtime with FB alone is the layer's own).
            for set in ["fb_body", "meta_full_body", "htc_body", "bd_body"] {
                assert_eq!(j["sets"][set]["created"], true, "{loader}: {value}: {set}: {j}");
            }
            let s = &j["sets"][name];
            eprintln!(
                "{loader}: {name} with the native body fused: {s} (simulate {sim_err_mm:.1} mm, \
                 the native estimator's {emulated} joints {native_mm:.1} mm)"
            );
            let located = s["frames_located"].as_u64().unwrap();
            assert!(located > 500, "{loader}: {name}: {s}");
            assert!(report.calls_to(locate) >= located, "{loader}: {name} is not the runtime's");
            let bodies = &status["native"]["bodies"];
            assert!(bodies["accepted"].as_u64().unwrap() > 500, "{status}");
            // Gated joints are counted (the engine's test checks the count on injected outliers).
            let gated = bodies["gated"].as_u64().unwrap_or_else(|| panic!("{status}"));
            eprintln!("{loader}: {name}: the hub gated {gated} native body joints");
            assert_eq!(s["frames_active"].as_u64().unwrap(), located, "{loader}: {name}: {s}");
            let mean = s["mean_mm"].as_f64().unwrap();
            assert!(
                mean <= 2.0 * sim_err_mm,
                "{loader}: {name} {mean:.1} mm vs simulate's {sim_err_mm:.1} mm"
            );
            let agree = s["agreement_mm"][emulated].as_f64();
            assert!(
                agree.is_some_and(|a| a < 0.2 * native_mm),
                "{loader}: {name} is {agree:?} mm from the emulated {emulated} (the runtime's \
                 own body is {native_mm:.1} mm off): {s}"
            );
        }
        let HubRun { json: j, stderr, .. } = probe_with_hub(DEBIAN_LOADER, 16.0, Some(9.0), &mock);
        let lines: Vec<&str> =
            stderr.lines().filter(|l| l.starts_with("[xrfusion layer]")).collect();
        let fused = lines.iter().position(|l| l.contains("the hub's fused body"));
        let own = lines.iter().rposition(|l| l.contains("the runtime's own body"));
        assert!(
            fused.zip(own).is_some_and(|(f, o)| o > f),
            "{name}: fused, then the runtime's own once the hub died: {lines:#?}"
        );
        let s = &j["sets"][name];
        eprintln!("hub killed at 9 s: {name} {s}");
        assert_eq!(s["frames_active"], s["frames_located"], "{name}: never inactive: {s}");
    }
}

/// A runtime with its own hand tracking whose fingers curl: through the layer with a hub the
/// app gets the hub's fused hands (the layer says so), they follow the curled native fingers
/// (error against the truth well below what the relaxed model would score), and the hub counted
/// the layer's native hands. With the hub killed mid-run the app keeps an active hand every
/// frame: the runtime's own joints, untouched.
#[test]
fn a_native_hand_tracker_is_fused_and_the_app_gets_the_curled_fingers() {
    let relaxed_mm = relaxed_model_error_mm(14.0);
    for loader in ["static", DEBIAN_LOADER] {
        let HubRun { json: j, stderr, status, .. } =
            probe_with_hub(loader, 14.0, None, NATIVE_HANDS);
        assert!(
            stderr.contains("answering with the hub's fused hands"),
            "{loader}: the fused answer was never used\n{stderr}"
        );
        assert!(status["native"]["hands"]["accepted"].as_u64().unwrap() > 500, "{status}");
        for hand in ["hand_left", "hand_right"] {
            let s = &j["sets"][hand];
            eprintln!("{loader}: {hand}: {s} (relaxed model at best {relaxed_mm:.1} mm)");
            let located = s["frames_located"].as_u64().unwrap();
            assert_eq!(s["frames_active"].as_u64().unwrap(), located, "{loader}: {hand}: {s}");
            let mean = s["mean_mm"].as_f64().unwrap();
            assert!(
                mean < 0.25 * relaxed_mm,
                "{loader}: {hand} {mean:.1} mm vs the relaxed model's {relaxed_mm:.1} mm"
            );
        }
    }
    let HubRun { json: j, stderr, .. } =
        probe_with_hub(DEBIAN_LOADER, 16.0, Some(9.0), NATIVE_HANDS);
    let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("[xrfusion layer]")).collect();
    let fused = lines.iter().position(|l| l.contains("the hub's fused hands"));
    let own = lines.iter().rposition(|l| l.contains("the runtime's own hands"));
    assert!(
        fused.zip(own).is_some_and(|(f, o)| o > f),
        "fused, then the runtime's own once the hub died: {lines:#?}"
    );
    let s = &j["sets"]["hand_left"];
    assert_eq!(s["frames_active"], s["frames_located"], "never inactive: {s}");
    assert!(s["mean_mm"].as_f64().unwrap() < 0.25 * relaxed_mm, "{s}");
}

#[test]
fn xrfusion_install_writes_a_manifest_the_loader_uses_and_uninstall_removes_it() {
    let lib = layer_library();
    cargo_build("xrfusion-tools").unwrap_or_else(|e| panic!("{e}"));
    let bin = profile_dir().join("xrfusion");
    let mut env = XrEnv::new();
    env.enable_core_validation();
    let data_home = PathBuf::from(&env.vars()["XDG_DATA_HOME"]);
    let hub_dir = env.dir().join("hub");
    std::fs::create_dir_all(&hub_dir).unwrap();
    env.set("XRFUSION_HUB_DIR", hub_dir.to_string_lossy());
    let run = |cmd: &str| {
        let out = std::process::Command::new(&bin)
            .args([cmd, "--prefix"])
            .arg(&data_home)
            .output()
            .unwrap();
        assert!(out.status.success(), "xrfusion {cmd}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let msg = run("install");
    assert!(msg.contains(&lib.to_string_lossy().into_owned()), "{msg}");
    let probe = |env: &XrEnv| {
        let out_file = env.dir().join("probe.json");
        let mut cmd = env.command(PROBE);
        cmd.args(["--loader", DEBIAN_LOADER, "--duration", "1", "--out"]).arg(&out_file);
        let out = env.run(cmd, Duration::from_secs(60));
        assert!(out.status.success(), "{}", out.log());
        let j: Value = serde_json::from_str(&std::fs::read_to_string(&out_file).unwrap()).unwrap();
        strings(&j["extensions_offered"])
    };
    env.set("XRFUSION_MOCK_EPOCH_NS", xrfusion_ipc::host_now_ns().to_string());
    assert!(probe(&env).iter().any(|e| e == "XR_FB_body_tracking"), "the installed layer is found");
    let msg = run("uninstall");
    assert!(msg.contains("removed"), "{msg}");
    assert!(!probe(&env).iter().any(|e| e == "XR_FB_body_tracking"), "and gone after uninstall");
}
