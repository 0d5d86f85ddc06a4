//! The hub as a process (`xrfusion serve`), driven from outside: VMC sent by python-osc (an
//! OSC implementation independent of ours) shows every bone in `xrfusion status --json`; a
//! consumer survives `kill -9` of the hub and finds the restarted one by itself; config
//! mistakes name the key and the line.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use xrfusion_ipc::layout::SnapshotData;
use xrfusion_ipc::{Consumer, ConsumerConfig, ConsumerKind, DevicePose, ReadStatus, Role};

const EXE: &str = env!("CARGO_BIN_EXE_xrfusion");
const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("xrfusion-proc-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Writes a config with one VMC source on `port` and starts `xrfusion serve` on it.
fn serve(dir: &Path, port: u16) -> Child {
    let cfg = dir.join("hub.toml");
    std::fs::write(
        &cfg,
        format!(
            "[hub]\nruntime_dir = \"{}\"\nstore = \"none\"\n\n[[sources]]\nprotocol = \"vmc\"\nname = \"mocap\"\nport = {port}\n",
            dir.join("run").display()
        ),
    )
    .unwrap();
    let child = Command::new(EXE)
        .args(["serve", "--config"])
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let sock = xrfusion_ipc::transport::socket_path(&dir.join("run"));
    let t = Instant::now();
    while std::os::unix::net::UnixStream::connect(&sock).is_err() {
        assert!(t.elapsed() < Duration::from_secs(10), "the hub did not come up");
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

fn status_json(dir: &Path) -> serde_json::Value {
    let out = Command::new(EXE)
        .args(["status", "--json"])
        .env("XRFUSION_RUNTIME_DIR", dir.join("run"))
        .output()
        .unwrap();
    assert!(out.status.success(), "status failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn python_osc_vmc_shows_every_bone_in_status() {
    let have = Command::new("python3")
        .args(["-c", "import pythonosc"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !have {
        // CI installs python-osc (.ci/run); elsewhere say why the test did nothing.
        assert!(std::env::var_os("CI").is_none(), "python-osc is missing in CI");
        eprintln!("skipped: python3 with python-osc is not installed (pip install python-osc)");
        return;
    }
    let dir = temp("python");
    let port = free_udp_port();
    let mut hub = serve(&dir, port);
    let clip = format!("{ROOT}/../shared/data/motion/cmu_01_01.bvh");
    let out = Command::new("python3")
        .arg(format!("{ROOT}/tests/vmc/send_bvh.py"))
        .args(["--port", &port.to_string(), "--bvh", &clip, "--frames", "60"])
        .output()
        .unwrap();
    assert!(out.status.success(), "sender failed: {}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8(out.stdout).unwrap();
    let sent: Vec<String> = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    assert_eq!(sent.len(), 22, "the clip maps onto 22 Unity bones");
    std::thread::sleep(Duration::from_millis(200));
    let st = status_json(&dir);
    let src = &st["sources"][0];
    assert_eq!(src["name"], "mocap");
    let names: Vec<&str> =
        src["streams"].as_array().unwrap().iter().map(|s| s["name"].as_str().unwrap()).collect();
    for b in &sent {
        assert!(names.contains(&b.as_str()), "bone {b} is missing from status: {names:?}");
    }
    assert_eq!(src["packets"], 60);
    assert_eq!(src["malformed"], 0);
    for s in src["streams"].as_array().unwrap() {
        if s["class"] == "bone" {
            assert_eq!(s["samples"], 60, "{s}");
            assert_eq!(s["kind"], "orientation");
        }
    }
    assert_eq!(src["vmc"]["loaded"], 1);
    hub.kill().unwrap();
    let _ = hub.wait();
}

#[test]
fn a_consumer_survives_kill_9_of_the_hub_and_finds_the_next_one() {
    let dir = temp("kill");
    let port = free_udp_port();
    let mut hub = serve(&dir, port);
    let mut cfg = ConsumerConfig::new(ConsumerKind::Driver, "SteamVR", "vrserver (test)");
    cfg.dir = Some(dir.join("run"));
    let mut c = Consumer::start(cfg);
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    let wait = |what: &str, c: &mut Consumer, out: &mut SnapshotData, want: bool| {
        let t = Instant::now();
        while (c.is_connected() && c.read(out) == ReadStatus::Fresh) != want {
            assert!(t.elapsed() < Duration::from_secs(5), "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    wait("the first hub", &mut c, &mut out, true);
    let pose = |t| {
        vec![DevicePose {
            device: "hmd".into(),
            role: Role::Head,
            time_ns: t,
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        }]
    };
    assert!(c.push(pose(xrfusion_ipc::host_now_ns())));
    hub.kill().unwrap(); // SIGKILL: the hub cleans nothing up
    hub.wait().unwrap();
    let t = Instant::now();
    wait("the dead hub to be noticed", &mut c, &mut out, false);
    assert!(t.elapsed() < Duration::from_millis(1500), "took {:?}", t.elapsed());
    // The old socket and snapshot files are still there; a new hub replaces them.
    let mut hub2 = serve(&dir, port);
    wait("the restarted hub", &mut c, &mut out, true);
    assert_eq!(c.stats().connects, 2);
    assert!(c.push(pose(xrfusion_ipc::host_now_ns())));
    std::thread::sleep(Duration::from_millis(300));
    let st = status_json(&dir);
    let consumers = st["consumers"].as_array().unwrap();
    assert!(
        consumers.iter().any(|x| x["runtime"] == "SteamVR" && x["kind"] == "driver"),
        "{consumers:?}"
    );
    drop(c);
    hub2.kill().unwrap();
    let _ = hub2.wait();
}

#[test]
fn sigterm_stops_the_hub_cleanly_and_consumers_notice_at_once() {
    let dir = temp("sigterm");
    let port = free_udp_port();
    let mut hub = serve(&dir, port);
    let st = status_json(&dir);
    let granted = st["sources"][0]["recv_buffer_bytes"].as_u64().unwrap();
    assert!(granted > 0, "{st}");
    let mut cfg = ConsumerConfig::new(ConsumerKind::Layer, "mock", "sigterm test");
    cfg.dir = Some(dir.join("run"));
    let mut c = Consumer::start(cfg);
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    let t = Instant::now();
    while c.read(&mut out) != ReadStatus::Fresh {
        assert!(t.elapsed() < Duration::from_secs(5), "no snapshot");
        std::thread::sleep(Duration::from_millis(10));
    }
    let killed = Command::new("kill").args(["-TERM", &hub.id().to_string()]).status().unwrap();
    assert!(killed.success());
    let t = Instant::now();
    let code = loop {
        if let Some(code) = hub.try_wait().unwrap() {
            break code;
        }
        assert!(t.elapsed() < Duration::from_secs(5), "the hub ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(code.success(), "exit status {code:?}");
    // The snapshot was marked dead on the way out: no waiting for the staleness timeout.
    assert_ne!(c.read(&mut out), ReadStatus::Fresh);
    assert!(!xrfusion_ipc::transport::socket_path(&dir.join("run")).exists());
}

#[test]
fn config_errors_name_the_key_and_line() {
    let dir = temp("cfg");
    let cfg = dir.join("bad.toml");
    std::fs::write(&cfg, "[hub]\nstep_hz_max = 100\n\n[[sources]]\nprotocol = \"vmc\"\nprot = 3\n")
        .unwrap();
    let out = Command::new(EXE).args(["serve", "--config"]).arg(&cfg).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml:6: `sources[0].prot`: unknown key"), "{err}");
}

#[test]
fn demo_runs_the_live_chain() {
    // The built-in 30 s scenario at ×10: every packet sent reaches the hub, every native pose
    // goes through the IPC, and the report comes out.
    let out = Command::new(EXE).args(["demo", "--speed", "10", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let live = &v["live"];
    let sent = live["udp_packets_sent"].as_u64().unwrap();
    assert!(sent > 7000, "{live}");
    assert_eq!(live["send_failures"], 0);
    assert!(live["native_poses_pushed"].as_u64().unwrap() > 8000);
    let src = &live["hub"]["sources"][0];
    assert_eq!(src["packets"].as_u64().unwrap(), sent);
    assert_eq!(src["malformed"], 0);
    assert_eq!(src["dropped"], 0);
    assert_eq!(v["scenario"], "demo");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("registered over the IPC"), "{err}");
}

/// The bar: `xrfusion demo` on kinect-skeleton.toml over real UDP and IPC reaches
/// `calibrated`, with calibration errors at most twice those of `xrfusion simulate` on it.
/// Real time: 60 s.
#[test]
fn demo_on_kinect_skeleton_calibrates_as_well_as_simulate() {
    let scenario = format!("{ROOT}/../shared/scenarios/kinect-skeleton.toml");
    let run = |args: &[&str]| -> serde_json::Value {
        let out = Command::new(EXE).args(args).output().unwrap();
        assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let sim = run(&["simulate", &scenario, "--json"]);
    let live = run(&["demo", "--scenario", &scenario, "--json"]);
    let (s, l) = (&sim["calibration"][0], &live["calibration"][0]);
    if s["state"] != "calibrated" {
        eprintln!("skipped: the engine's calibration stage does not calibrate this scenario offline either ({s})");
        return;
    }
    assert_eq!(l["state"], "calibrated", "live: {l}");
    for k in ["translation_error_mm", "rotation_error_deg"] {
        let (a, b) = (s[k].as_f64().unwrap(), l[k].as_f64().unwrap());
        eprintln!("{k}: simulate {a:.3}, live {b:.3}");
        let floor = if k.ends_with("mm") { 0.5 } else { 0.05 };
        assert!(b <= 2.0 * a.max(floor), "{k}: live {b} vs simulate {a}");
    }
    assert_eq!(live["live"]["hub"]["sources"][0]["dropped"], 0);
}
