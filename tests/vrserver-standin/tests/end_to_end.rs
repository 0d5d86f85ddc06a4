//! End to end, in real time: a hub on a private directory, the `kinect-skeleton` scenario's
//! external system played as VMC over loopback UDP (as `xrfusion demo` does), and the
//! stand-in vrserver (a separate process) running the built driver from an assembled SteamVR
//! driver folder, serving the scenario's HMD and controllers as raw poses with the same clock.
//! The driver pushes those native poses to the hub (so the hub calibrates the Kinect into
//! SteamVR's space) and publishes the fused body as trackers.
//!
//! Checked: the factory and interface versions; ten trackers with the roles' properties and
//! settings; their poses against the scenario's truth per role, within 2× the errors of the
//! same scenario run offline through the engine (what `xrfusion simulate` does) over the same
//! window; the hub (its own process) killed with SIGKILL mid-run → trackers invalid and
//! disconnected while updates keep coming (not frozen, no crash); the hub restarted → the same
//! trackers (same serials, no new devices) valid again; the hub hung (SIGSTOP) → invalid and
//! disconnected again, resumed (SIGCONT) → valid again.
//!
//! Wall time: ~46 s (41 s of scenario in real time, ~1.5 s start, ~2-3 s offline baseline).

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use xrfusion_driver::logic::{self, prop, tracking_result};
use xrfusion_engine::motion::SegmentPoses;
use xrfusion_engine::pipeline::{Snapshot, Stages};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::RunHooks;
use xrfusion_engine::sim::Simulation;
use xrfusion_engine::skeleton::joint_sets::{steamvr_trackers, TrackerRole};
use xrfusion_engine::stream::StreamOrigin;
use xrfusion_ipc::sleep_until;
use xrfusion_vrserver_standin::{tracker_error, RoleErrors};

/// Scenario seconds played.
const DURATION_S: f64 = 41.0;
/// The hub is shut down here and started again here (scenario seconds).
const KILL_S: f64 = 29.0;
const RESTART_S: f64 = 31.5;
/// The restarted hub is then hung (SIGSTOP) and resumed (SIGCONT).
const HANG_S: f64 = 35.5;
const RESUME_S: f64 = 37.5;

fn scenario_path() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/scenarios/kinect-skeleton.toml");
    assert!(p.is_file(), "the shared scenarios must be beside the checkout: {}", p.display());
    p
}

/// Starts `xrfusion-standin-hub` (a hub process for the scenario) and waits for its ports.
fn start_hub(dir: &Path, seed: u64, ports: Option<&[u16]>) -> (Child, Vec<u16>) {
    let out = dir.join("ports");
    let _ = std::fs::remove_file(&out);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_xrfusion-standin-hub"));
    cmd.arg("--scenario").arg(scenario_path()).arg("--dir").arg(dir).arg("--ports-out").arg(&out);
    cmd.args(["--seed", &seed.to_string()]);
    if let Some(p) = ports {
        let list: Vec<String> = p.iter().map(|p| p.to_string()).collect();
        cmd.arg("--ports").arg(list.join(","));
    }
    let mut child = cmd.stdin(Stdio::piped()).stdout(Stdio::null()).spawn().unwrap();
    let t = std::time::Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(&out) {
            return (child, text.split(',').map(|p| p.parse().unwrap()).collect());
        }
        if let Some(code) = child.try_wait().unwrap() {
            panic!("the hub process exited: {code}");
        }
        assert!(t.elapsed() < Duration::from_secs(10), "the hub process did not start");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The engine offline on the same scenario (as `xrfusion simulate`), scoring the trackers the
/// driver would publish from each snapshot, with the same truth function, over `[from, to)`.
struct Baseline {
    sim: Arc<Simulation>,
    from_s: f64,
    to_s: f64,
    scratch: SegmentPoses,
    errors: Vec<(TrackerRole, f64, f64)>,
}

impl RunHooks for Baseline {
    fn frame_end(&mut self, snap: &Snapshot) {
        let Some(sk) = &snap.skeleton else { return };
        let t = sk.time.as_secs_f64();
        if !(self.from_s..self.to_s).contains(&t) {
            return;
        }
        if !snap
            .calibrations
            .iter()
            .any(|c| c.state == xrfusion_engine::pipeline::CalibrationState::Calibrated)
        {
            return;
        }
        for tp in steamvr_trackers(Some(sk)) {
            if !(tp.location.position_valid && tp.location.orientation_valid) {
                continue;
            }
            let (e, r) = tracker_error(&self.sim, tp.role, t, &tp.location.pose, &mut self.scratch);
            self.errors.push((tp.role, e, r));
        }
    }
}

#[test]
fn the_driver_publishes_the_fused_body_as_trackers_and_survives_a_hub_restart() {
    let wall = std::time::Instant::now();
    let dir = std::env::temp_dir().join(format!("xrfusion-e2e-driver-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();

    let mut scenario = Scenario::load(&scenario_path()).unwrap();
    scenario.duration_s = DURATION_S;
    let seed = scenario.seed;
    let sim = Arc::new(Simulation::new(&scenario, seed).unwrap());
    let samples = sim.generate();

    // The driver folder, as `xrfusion install --steamvr` lays it out.
    let exe = std::env::current_exe().unwrap();
    let lib = xrfusion_driver::files::find_built_library(exe.parent().unwrap())
        .expect("the driver cdylib is built with the stand-in (a dependency)");
    let folder = xrfusion_driver::files::assemble(&dir.join("drivers"), &lib).unwrap();

    let (mut hub, ports) = start_hub(&dir, seed, None);
    let addrs: Vec<std::net::SocketAddr> =
        ports.iter().map(|p| std::net::SocketAddr::from(([127, 0, 0, 1], *p))).collect();

    let epoch = xrfusion_ipc::host_now_ns() + 1_500_000_000;
    let report_path = dir.join("report.json");
    let mut standin = Command::new(env!("CARGO_BIN_EXE_xrfusion-vrserver-standin"))
        .arg("--driver")
        .arg(&folder)
        .arg("--scenario")
        .arg(scenario_path())
        .args(["--seed", &seed.to_string(), "--epoch-ns", &epoch.to_string()])
        .args(["--duration", &DURATION_S.to_string()])
        .arg("--setting")
        .arg(format!("driver_xrfusion.hub_dir={}", dir.join("hub").display()))
        .arg("--report")
        .arg(&report_path)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();

    // The external system as VMC packets, in real time on the shared clock.
    let player = {
        let sim = sim.clone();
        std::thread::spawn(move || {
            let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
            let mut sent = 0u64;
            for s in &samples {
                let info = &sim.streams[s.sample.stream.0 as usize];
                let StreamOrigin::External { system } = info.origin else { continue };
                sleep_until(epoch + s.sample.arrival.nanos());
                let dgram = xrfusion_protocols::osc::encode_bundle(vec![
                    xrfusion_protocols::vmc::encode_pose_message(
                        "/VMC/Ext/Tra/Pos/Local",
                        &info.name,
                        &s.sample.value.as_pose(),
                    ),
                ]);
                if sock.send_to(&dgram, addrs[system.0 as usize]).is_ok() {
                    sent += 1;
                }
            }
            sent
        })
    };

    // Just before the kill: the hub sees SteamVR's devices through the driver, calibrated.
    sleep_until(epoch + ((KILL_S - 0.5) * 1e9) as i64);
    let status = xrfusion_ipc::query_status(&dir.join("hub"), Duration::from_secs(2)).unwrap();
    let native = status["native"]["streams"].as_array().cloned().unwrap_or_default();
    let natives: Vec<(String, String, u64)> = native
        .iter()
        .map(|s| {
            let f = |k: &str| s[k].as_str().unwrap_or_default().to_string();
            (f("runtime"), f("device"), s["samples"].as_u64().unwrap_or(0))
        })
        .collect();
    for d in ["STANDIN-head", "STANDIN-left_hand", "STANDIN-right_hand"] {
        assert!(
            natives.iter().any(|(r, n, samples)| r == "SteamVR" && n == d && *samples > 1000),
            "native stream {d} from SteamVR missing at the hub: {natives:?}"
        );
    }
    // Every native pose was accepted, in time order (stamped with the host time of the read).
    assert_eq!(status["native"]["rejected"], 0, "{}", status["native"]);
    assert_eq!(status["native"]["out_of_order"], 0, "{}", status["native"]);
    let driver_consumer =
        status["consumers"].as_array().into_iter().flatten().any(|c| c["kind"] == "driver");
    assert!(driver_consumer, "{}", status["consumers"]);
    // Calibrated into SteamVR's space (the trackers were added on "calibrated"; the hub may be
    // refining a served answer at this instant).
    let state =
        status["systems"][0]["calibration"]["state"].as_str().unwrap_or_default().to_string();
    assert!(state == "calibrated" || state == "refining", "{status}");

    // kill -9: no goodbye, a stale snapshot file and socket left behind.
    sleep_until(epoch + (KILL_S * 1e9) as i64);
    hub.kill().unwrap();
    hub.wait().unwrap();
    sleep_until(epoch + (RESTART_S * 1e9) as i64);
    let (mut hub, again) = start_hub(&dir, seed, Some(&ports));
    assert_eq!(again, ports);
    // A hung hub: alive but silent (its heartbeat goes stale).
    let signal = |sig: &str| {
        let ok = Command::new("kill").args([sig, &hub.id().to_string()]).status().unwrap();
        assert!(ok.success(), "kill {sig}");
    };
    sleep_until(epoch + (HANG_S * 1e9) as i64);
    signal("-STOP");
    sleep_until(epoch + (RESUME_S * 1e9) as i64);
    signal("-CONT");

    let sent = player.join().unwrap();
    let code = standin.wait().unwrap();
    let _ = hub.kill();
    let _ = hub.wait();
    assert!(code.success(), "the stand-in (and the driver in it) must not crash: {code}");
    assert!(sent > 10_000, "{sent} packets");
    let live_s = wall.elapsed().as_secs_f64();

    let report: xrfusion_vrserver_standin::Report =
        serde_json::from_str(&std::fs::read_to_string(&report_path).unwrap()).unwrap();

    // The factory and the lifecycle.
    assert_eq!(report.init_result, 0);
    for (name, non_null, code) in &report.factory_other_names {
        assert!(!non_null && *code == 105, "{name}: {non_null} {code}");
    }
    assert!(report.interface_versions.iter().any(|v| v == "IServerTrackedDeviceProvider_004"));
    for i in ["IVRServerDriverHost_006", "IVRProperties_001", "IVRSettings_003", "IVRDriverLog_001"]
    {
        assert!(report.interfaces_requested.iter().any(|r| r == i), "{i}");
    }
    assert!(report.frames as f64 > 0.9 * (DURATION_S + 1.5) * 90.0, "{} frames", report.frames);
    // RunFrame must never hold vrserver's frame: at p99 it stays under one 90 Hz frame period.
    // Its usual p99 (0.2-0.5 ms, README) is a measurement, not a test bound: on a 2-core machine
    // shared with the hub, the sender and other jobs the scheduler alone adds milliseconds
    // (2.7 ms seen under load); a RunFrame that waited on the hub would take whole frames.
    assert!(
        report.run_frame_us_p99 < 1e6 / 90.0,
        "RunFrame p99 {} µs: longer than a frame",
        report.run_frame_us_p99
    );
    assert_eq!(report.bad_pose_updates, 0);
    assert_eq!(report.property_errors, 0);
    assert!(
        report.get_pose_checks > 1000 && report.get_pose_mismatches == 0,
        "GetPose {} / {}",
        report.get_pose_mismatches,
        report.get_pose_checks
    );

    // Ten trackers, added once, with the roles' properties and settings.
    assert_eq!(
        report.devices.len(),
        10,
        "{:?}",
        report.devices.iter().map(|d| &d.serial).collect::<Vec<_>>()
    );
    for role in TrackerRole::ALL {
        let serial = logic::serial_of(role);
        let d = report.device(&serial).unwrap_or_else(|| panic!("no tracker {serial}"));
        assert_eq!(d.class, logic::device_class::GENERIC_TRACKER);
        assert_eq!(d.activate_result, Some(0));
        assert_eq!(report.role_of(d), Some(role));
        let p = |id: u32| d.properties.get(&id).cloned().unwrap_or_default();
        assert_eq!(p(prop::SERIAL_NUMBER_STRING), serial.as_str());
        assert_eq!(p(prop::CONTROLLER_ROLE_HINT_INT32), logic::controller_role::OPT_OUT);
        assert_eq!(p(prop::INPUT_PROFILE_PATH_STRING), logic::input_profile_path(role).as_str());
        assert_eq!(p(prop::REGISTERED_DEVICE_TYPE_STRING), format!("xrfusion/{serial}").as_str());
        assert_eq!(p(prop::TRACKING_SYSTEM_NAME_STRING), "xrfusion");
        assert_eq!(p(prop::RENDER_MODEL_NAME_STRING), logic::RENDER_MODEL);
        assert_eq!(p(prop::CURRENT_UNIVERSE_ID_UINT64), xrfusion_vrserver_standin::HMD_UNIVERSE);
        assert!(!d.has_display_component);
        assert!(d.debug_response.contains(&serial), "{}", d.debug_response);
        assert!(report.settings_written.contains(&(
            "trackers".into(),
            format!("/devices/xrfusion/{serial}"),
            role.setting().into()
        )));
    }
    assert!(report.poses.iter().all(|p| p.world_from_driver_identity));

    let call_time =
        |p: &xrfusion_vrserver_standin::PoseRecord| (p.host_ns - report.epoch_ns) as f64 * 1e-9;
    // When the trackers came: the first valid pose.
    let first_valid =
        report.poses.iter().filter(|p| p.valid).map(call_time).fold(f64::INFINITY, f64::min);
    assert!(first_valid < 20.0, "trackers valid only from {first_valid:.1} s");
    // Steady state: 5 s after the trackers came (the live chain calibrates a few seconds later
    // than the offline run, and the fused joints settle after that).
    let from_s = (first_valid + 5.0).max(15.0);

    // Before the kill: valid, tracked mostly, moving (not frozen), fresh.
    let observed: Vec<_> = sim
        .systems
        .iter()
        .flat_map(|s| &s.sensors)
        .filter_map(|s| {
            s.mount_at(0.0)
                .and_then(|m| xrfusion_engine::sim::segment_of_joint(&sim.motion, m.joint))
        })
        .collect();
    for d in &report.devices {
        let before: Vec<_> = report
            .poses_of(d.index)
            .filter(|p| (from_s..KILL_S - 0.2).contains(&call_time(p)))
            .collect();
        assert!(
            before.len() as f64 > 0.9 * (KILL_S - 0.2 - from_s) * 90.0,
            "{}: {} updates",
            d.serial,
            before.len()
        );
        let valid = before.iter().filter(|p| p.valid && p.connected).count();
        assert!(
            valid as f64 > 0.95 * before.len() as f64,
            "{}: {valid}/{} valid",
            d.serial,
            before.len()
        );
        // Running_OK while a sensor sees the joint, Running_OutOfRange while it is only
        // predicted (kinect-skeleton has no sensor on the upper chest).
        // (Frames while the hub refines its calibration say Calibrating_InProgress instead.)
        let ok = before.iter().filter(|p| p.result == tracking_result::RUNNING_OK).count();
        let calibrating =
            before.iter().filter(|p| p.result == tracking_result::CALIBRATING_IN_PROGRESS).count();
        assert!(
            calibrating * 2 < before.len(),
            "{}: calibrating {calibrating}/{}",
            d.serial,
            before.len()
        );
        let role = report.role_of(d).unwrap();
        if observed.contains(&role.segment()) {
            assert!(
                ok as f64 > 0.75 * (before.len() - calibrating) as f64,
                "{}: {ok}/{} Running_OK",
                d.serial,
                before.len() - calibrating
            );
        } else {
            assert_eq!(ok, 0, "{}: Running_OK though no sensor sees it", d.serial);
        }
        assert!(before.iter().all(|p| matches!(
            p.result,
            tracking_result::RUNNING_OK
                | tracking_result::RUNNING_OUT_OF_RANGE
                | tracking_result::CALIBRATING_IN_PROGRESS
                | tracking_result::UNINITIALIZED
        )));
        assert!(
            before.iter().all(|p| (-0.1..=0.01).contains(&p.offset_s)),
            "{}: poseTimeOffset out of range",
            d.serial
        );
        let xs: Vec<f64> = before.iter().map(|p| p.p[0]).collect();
        let spread = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - xs.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(spread > 0.02, "{}: frozen ({spread} m)", d.serial);
    }

    // The hub is gone: invalid and disconnected, still updated every frame.
    for d in &report.devices {
        let gap: Vec<_> = report
            .poses_of(d.index)
            .filter(|p| (KILL_S + 0.6..RESTART_S).contains(&call_time(p)))
            .collect();
        assert!(
            gap.len() as f64 > 0.8 * (RESTART_S - KILL_S - 0.6) * 90.0,
            "{}: {} updates while the hub was away",
            d.serial,
            gap.len()
        );
        assert!(
            gap.iter().all(|p| !p.valid && !p.connected),
            "{}: not invalid while the hub was away",
            d.serial
        );
        // Back after the restart, the same device (index and serial).
        let back = report
            .poses_of(d.index)
            .filter(|p| (RESTART_S..HANG_S).contains(&call_time(p)) && p.valid && p.connected)
            .count();
        assert!(back > 90, "{}: only {back} valid updates after the restart", d.serial);
        // Hung: invalid within 0.7 s (skeleton too old, then a stale heartbeat: disconnected),
        // still updated; resumed: valid again.
        let hung: Vec<_> = report
            .poses_of(d.index)
            .filter(|p| (HANG_S + 0.7..RESUME_S).contains(&call_time(p)))
            .collect();
        assert!(
            hung.len() as f64 > 0.8 * (RESUME_S - HANG_S - 0.7) * 90.0,
            "{}: {} updates while hung",
            d.serial,
            hung.len()
        );
        assert!(
            hung.iter().all(|p| !p.valid && !p.connected),
            "{}: shown while the hub hung",
            d.serial
        );
        let resumed = report
            .poses_of(d.index)
            .filter(|p| call_time(p) > RESUME_S + 1.0 && p.valid && p.connected)
            .count();
        assert!(resumed > 90, "{}: only {resumed} valid updates after the hub resumed", d.serial);
    }
    let back_at = report
        .devices
        .iter()
        .filter_map(|d| {
            report
                .poses_of(d.index)
                .filter(|p| call_time(p) > RESTART_S && p.valid)
                .map(call_time)
                .next()
        })
        .fold(0.0, f64::max);

    // Accuracy against the truth, and against the offline engine over the same window.
    let live = xrfusion_vrserver_standin::role_errors(&report, &sim, from_s, KILL_S - 0.2);
    let after = xrfusion_vrserver_standin::role_errors(&report, &sim, back_at + 2.0, HANG_S);
    let mut baseline = Baseline {
        sim: sim.clone(),
        from_s,
        to_s: KILL_S - 0.2,
        scratch: SegmentPoses::new(),
        errors: Vec::new(),
    };
    sim.run(Stages::standard(), &mut baseline);
    eprintln!(
        "end to end: live part {live_s:.1} s wall; trackers valid from {first_valid:.2} s, scored [{from_s:.1}, {:.1}) s; back after the restart at {back_at:.2} s",
        KILL_S - 0.2
    );
    eprintln!("role            live mean/median/p95 mm  mean/median deg | offline mean/median/p95 mm  mean/median deg | after restart mean mm");
    // Per role, the medians (a single fast movement can spike one role's mean in the live chain:
    // see the README); over all roles pooled, the means, as `xrfusion simulate` reports them.
    let (mut live_sum, mut off_sum) = ([0.0; 2], [0.0; 2]);
    let (mut live_n, mut off_n) = (0usize, 0usize);
    for role in TrackerRole::ALL {
        let key = logic::role_key(role);
        let l = &live[key];
        let (pos, rot): (Vec<f64>, Vec<f64>) =
            baseline.errors.iter().filter(|(r, _, _)| *r == role).map(|(_, e, r)| (*e, *r)).unzip();
        let o = RoleErrors::from_samples(pos, rot);
        let a = &after[key];
        eprintln!(
            "{key:<15} {:>6.1} / {:>5.1} / {:>5.1}  {:>5.1} / {:>5.1} | {:>6.1} / {:>5.1} / {:>5.1}  {:>5.1} / {:>5.1} | {:>6.1}",
            l.position_mean_m * 1e3,
            l.position_median_m * 1e3,
            l.position_p95_m * 1e3,
            l.rotation_mean_rad.to_degrees(),
            l.rotation_median_rad.to_degrees(),
            o.position_mean_m * 1e3,
            o.position_median_m * 1e3,
            o.position_p95_m * 1e3,
            o.rotation_mean_rad.to_degrees(),
            o.rotation_median_rad.to_degrees(),
            a.position_mean_m * 1e3
        );
        assert!(
            l.samples > 200 && o.samples > 200,
            "{key}: {} live, {} offline samples",
            l.samples,
            o.samples
        );
        assert!(
            l.position_median_m <= 2.0 * o.position_median_m,
            "{key}: live median {:.1} mm > 2 × offline {:.1} mm",
            l.position_median_m * 1e3,
            o.position_median_m * 1e3
        );
        assert!(
            l.rotation_median_rad <= 2.0 * o.rotation_median_rad,
            "{key}: live median {:.2}° > 2 × offline {:.2}°",
            l.rotation_median_rad.to_degrees(),
            o.rotation_median_rad.to_degrees()
        );
        live_sum[0] += l.position_sum_m;
        live_sum[1] += l.rotation_sum_rad;
        live_n += l.samples;
        off_sum[0] += o.position_sum_m;
        off_sum[1] += o.rotation_sum_rad;
        off_n += o.samples;
    }
    let (lp, lr) = (live_sum[0] / live_n as f64, live_sum[1] / live_n as f64);
    let (op, or) = (off_sum[0] / off_n as f64, off_sum[1] / off_n as f64);
    eprintln!(
        "all roles: live {:.1} mm {:.2}° | offline {:.1} mm {:.2}°",
        lp * 1e3,
        lr.to_degrees(),
        op * 1e3,
        or.to_degrees()
    );
    assert!(lp <= 2.0 * op, "all roles: live {:.1} mm > 2 × offline {:.1} mm", lp * 1e3, op * 1e3);
    assert!(
        lr <= 2.0 * or,
        "all roles: live {:.2}° > 2 × offline {:.2}°",
        lr.to_degrees(),
        or.to_degrees()
    );
    eprintln!("end to end: {:.1} s wall in all", wall.elapsed().as_secs_f64());
    // XRFUSION_E2E_KEEP=1 keeps the report and the hub's files for a look.
    if std::env::var_os("XRFUSION_E2E_KEEP").is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
}
