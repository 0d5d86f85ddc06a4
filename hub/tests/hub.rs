//! The hub in-process, over real loopback UDP and the real IPC: bones reach status, malformed
//! input is counted, a 100 000 packets/s flood leaves it responsive with every packet
//! accounted for, crashing and hanging consumers do not affect the others, a restarted hub is
//! found again, and the calibration store survives a killed hub.

use std::net::UdpSocket;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion};
use serde_json::Value;
use xrfusion_engine::motion::Segment;
use xrfusion_engine::pipeline::{
    CalibrationStage, CalibrationState, FusionStage, LatencyEstimate, Link, NullStage, Skeleton,
    Stages, StepContext, SystemCalibration, TrackerAssignment,
};
use xrfusion_engine::stream::SystemId;
use xrfusion_hub::{Hub, HubConfig, SourceConfig};
use xrfusion_ipc::layout::SnapshotData;
use xrfusion_ipc::{Consumer, ConsumerConfig, ConsumerKind, DevicePose, ReadStatus, Role};
use xrfusion_protocols::osc::encode_bundle;
use xrfusion_protocols::vmc::{encode_pose_message, encode_unity_bone, BONES};
use xrfusion_protocols::Protocol;

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("xrfusion-hubtest-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn config(dir: &std::path::Path) -> HubConfig {
    let mut vmc = SourceConfig::new("vmc", Protocol::Vmc);
    vmc.port = 0;
    HubConfig {
        runtime_dir: Some(dir.to_path_buf()),
        store: None,
        sources: vec![vmc],
        ..HubConfig::default()
    }
}

fn wait_for(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn source<'a>(st: &'a Value, name: &str) -> &'a Value {
    st["sources"].as_array().unwrap().iter().find(|s| s["name"] == name).unwrap()
}

fn consumer(dir: &std::path::Path, name: &str) -> Consumer {
    let mut c = ConsumerConfig::new(ConsumerKind::Layer, "test-runtime", name);
    c.dir = Some(dir.to_path_buf());
    Consumer::start(c)
}

fn head_pose(t: i64) -> Vec<DevicePose> {
    vec![DevicePose {
        device: "head".into(),
        role: Role::Head,
        time_ns: t,
        position: [0.0, 1.7, 0.0],
        orientation: [0.0, 0.0, 0.0, 1.0],
    }]
}

#[test]
fn vmc_bones_and_devices_reach_status_and_malformed_is_counted() {
    let dir = temp("bones");
    let hub = Hub::start(config(&dir)).unwrap();
    let addr = hub.source_addrs()[0].1;
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut msgs: Vec<_> =
        BONES.iter().map(|(n, _)| encode_unity_bone(n, &Isometry3::identity())).collect();
    msgs.push(encode_pose_message("/VMC/Ext/Tra/Pos/Local", "LHR-TEST", &Isometry3::identity()));
    msgs.push(encode_pose_message("/VMC/Ext/Root/Pos", "root", &Isometry3::identity()));
    sock.send_to(&encode_bundle(msgs), addr).unwrap();
    for garbage in [&b"#bundle\0"[..], b"\x00\x01", b"/VMC/Ext/Bone/Pos\0\0\0,ii\0\0\0\0\0\0\0\0\0"]
    {
        sock.send_to(garbage, addr).unwrap();
    }
    wait_for("bones in status", Duration::from_secs(3), || {
        source(&hub.status(), "vmc")["streams"].as_array().unwrap().len() == BONES.len() + 2
    });
    wait_for("malformed counted", Duration::from_secs(3), || {
        source(&hub.status(), "vmc")["malformed"] == 3
    });
    let st = hub.status();
    let names: Vec<&str> = source(&st, "vmc")["streams"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    for (b, _) in BONES {
        assert!(names.contains(&b), "{b} missing");
    }
    assert!(names.contains(&"LHR-TEST") && names.contains(&"root"));
    assert_eq!(source(&st, "vmc")["packets"], 4);
    assert!(st["stages"]["fusion"].as_str().is_some());
    hub.shutdown();
}

fn rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

#[test]
fn flood_of_100k_packets_per_second() {
    let dir = temp("flood");
    let hub = Hub::start(config(&dir)).unwrap();
    let addr = hub.source_addrs()[0].1;
    let mut reader = consumer(&dir, "reader");
    wait_for("consumer", Duration::from_secs(3), || reader.is_connected());
    let rss0 = rss_kb();
    let stop = Arc::new(AtomicBool::new(false));
    // The sender: 100 000 datagrams per second for 2 s, in 1 ms bursts of 100; 1 in 10 garbage.
    let sender = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
            let good: Vec<Vec<u8>> = (0..10)
                .map(|i| {
                    let p = Isometry3::from_parts(
                        Translation3::new(i as f64, 1.0, 0.0),
                        UnitQuaternion::identity(),
                    );
                    encode_bundle(vec![encode_pose_message(
                        "/VMC/Ext/Tra/Pos/Local",
                        &format!("T{i}"),
                        &p,
                    )])
                })
                .collect();
            let bad = b"/VMC/Ext/Tra/Pos/Local\0\0,sfff".to_vec();
            let t0 = Instant::now();
            let mut sent = 0u64;
            let mut k = 0u64;
            while t0.elapsed() < Duration::from_secs(2) && !stop.load(Ordering::Relaxed) {
                let due = t0 + Duration::from_micros(k * 1000);
                while Instant::now() < due {
                    std::hint::spin_loop();
                }
                for j in 0..100 {
                    let d = if j % 10 == 9 { &bad } else { &good[j % 10] };
                    if sock.send_to(d, addr).is_ok() {
                        sent += 1;
                    }
                }
                k += 1;
            }
            (sent, t0.elapsed().as_secs_f64())
        })
    };
    // Meanwhile: the consumer's reads stay fresh and status answers quickly.
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    let t0 = Instant::now();
    let mut worst_status = Duration::ZERO;
    let mut stale_reads = 0;
    let mut reads = 0;
    let mut last_status = Instant::now();
    while t0.elapsed() < Duration::from_millis(2200) {
        reads += 1;
        if reader.read(&mut out) != ReadStatus::Fresh {
            stale_reads += 1;
        }
        if last_status.elapsed() > Duration::from_millis(250) {
            let q = Instant::now();
            let st = xrfusion_ipc::query_status(&dir, Duration::from_secs(2))
                .expect("status during the flood");
            worst_status = worst_status.max(q.elapsed());
            assert!(st["sources"].is_array());
            last_status = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let (sent, secs) = sender.join().unwrap();
    stop.store(true, Ordering::Relaxed);
    std::thread::sleep(Duration::from_millis(500));
    let st = hub.status();
    let src = source(&st, "vmc");
    let packets = src["packets"].as_u64().unwrap();
    let kernel = src["dropped_by_reason"]["kernel_socket_drops"].as_u64().unwrap_or(0);
    let queue = src["dropped_by_reason"]["queue_full_datagrams"].as_u64().unwrap();
    let malformed = src["malformed"].as_u64().unwrap();
    eprintln!(
        "flood: sent {sent} in {secs:.2} s ({:.0}/s); hub received {packets}, kernel dropped {kernel}, queue dropped {queue}, malformed {malformed}; status worst {worst_status:?}; {stale_reads}/{reads} reads not fresh; RSS +{} kB",
        sent as f64 / secs,
        rss_kb().saturating_sub(rss0)
    );
    assert!(sent as f64 / secs > 50_000.0, "the sender could not flood ({sent} in {secs} s)");
    // Every datagram is accounted for: read by the hub or counted by the kernel as dropped on
    // this socket. (Loopback can also drop in the machine-wide softnet backlog, which no
    // per-socket counter sees; allow 0.5 % for that.)
    assert!(packets + kernel <= sent);
    assert!(
        (packets + kernel) as f64 >= sent as f64 * 0.995,
        "datagrams lost without being counted: sent {sent}, read {packets}, kernel drops {kernel}"
    );
    assert!(malformed > 0 && malformed <= packets / 10 + 1);
    assert!(worst_status < Duration::from_secs(1), "status took {worst_status:?} during the flood");
    assert!(stale_reads * 20 < reads, "{stale_reads} of {reads} snapshot reads were not fresh");
    assert!(reader.is_connected());
    assert!(rss_kb().saturating_sub(rss0) < 300_000, "memory grew by {} kB", rss_kb() - rss0);
    hub.shutdown();
}

fn raw_frame(json: &str) -> Vec<u8> {
    let mut f = (json.len() as u32).to_le_bytes().to_vec();
    f.extend_from_slice(json.as_bytes());
    f
}

#[test]
fn crashing_and_hanging_consumers_do_not_affect_others() {
    use std::io::Write;
    use std::os::unix::net::UnixStream;
    let dir = temp("consumers");
    let hub = Hub::start(config(&dir)).unwrap();
    let sock = xrfusion_ipc::transport::socket_path(&dir);
    let hello =
        r#"{"type":"hello","protocol":1,"kind":"driver","runtime":"hang","name":"hanger","pid":1}"#;
    // Hangs after registering: never reads, never writes.
    let mut hanger = UnixStream::connect(&sock).unwrap();
    hanger.write_all(&raw_frame(hello)).unwrap();
    // Connects and says nothing at all.
    let _silent = UnixStream::connect(&sock).unwrap();
    // Asks for status forever and never reads the answers (its socket buffer fills up).
    let mut deaf = UnixStream::connect(&sock).unwrap();
    deaf.write_all(&raw_frame(hello.replace("hanger", "deaf").as_str())).unwrap();
    deaf.set_nonblocking(true).unwrap();
    for _ in 0..2000 {
        let _ = deaf.write_all(&raw_frame(r#"{"type":"status_request"}"#));
    }
    // Crashes mid-frame, and one sends a broken frame.
    {
        let mut c = UnixStream::connect(&sock).unwrap();
        c.write_all(&raw_frame(hello)).unwrap();
        c.write_all(&raw_frame(r#"{"type":"poses","poses":[{"device":"x""#)[..20]).unwrap();
    }
    {
        let mut c = UnixStream::connect(&sock).unwrap();
        c.write_all(&[0xff, 0xff, 0xff, 0xff, b'{']).unwrap();
    }
    // The well-behaved consumer: pushes head poses and reads snapshots.
    let mut good = consumer(&dir, "good");
    wait_for("good consumer", Duration::from_secs(3), || good.is_connected());
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    for _ in 0..150 {
        assert!(good.push(head_pose(xrfusion_ipc::host_now_ns())));
        assert_eq!(good.read(&mut out), ReadStatus::Fresh);
        std::thread::sleep(Duration::from_millis(10));
    }
    let t = Instant::now();
    let st = xrfusion_ipc::query_status(&dir, Duration::from_secs(2)).unwrap();
    assert!(t.elapsed() < Duration::from_secs(1));
    let native = st["native"]["streams"].as_array().unwrap();
    let head = native.iter().find(|s| s["device"] == "head").expect("good consumer's head");
    assert!(head["samples"].as_u64().unwrap() >= 140, "{head}");
    let names: Vec<&str> =
        st["consumers"].as_array().unwrap().iter().map(|c| c["name"].as_str().unwrap()).collect();
    assert!(names.contains(&"good") && names.contains(&"hanger"), "{names:?}");
    assert!(good.is_connected());
    drop(hanger);
    drop(deaf);
    hub.shutdown();
}

#[test]
fn a_restarted_hub_is_found_again() {
    let dir = temp("restart");
    let hub = Hub::start(config(&dir)).unwrap();
    let mut c = consumer(&dir, "game");
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    wait_for("first connection", Duration::from_secs(3), || c.is_connected());
    assert_eq!(c.read(&mut out), ReadStatus::Fresh);
    hub.shutdown();
    wait_for("hub gone", Duration::from_secs(3), || {
        c.read(&mut out) != ReadStatus::Fresh && !c.is_connected()
    });
    assert!(!c.push(head_pose(1)), "pushes while the hub is away are refused and counted");
    let hub2 = Hub::start(config(&dir)).unwrap();
    wait_for("reconnection", Duration::from_secs(5), || {
        c.is_connected() && c.read(&mut out) == ReadStatus::Fresh
    });
    assert_eq!(c.stats().connects, 2);
    assert!(c.push(head_pose(xrfusion_ipc::host_now_ns())));
    hub2.shutdown();
}

/// A calibration stage that always reports one calibrated system (the real stage is not in
/// this crate's hands; the store only needs calibrations to exist).
struct FixedCalibration;
impl CalibrationStage for FixedCalibration {
    fn step(
        &mut self,
        _: &StepContext<'_>,
        _: &[LatencyEstimate],
        _: &[Link],
    ) -> Vec<SystemCalibration> {
        vec![SystemCalibration {
            system: SystemId(0),
            state: CalibrationState::Calibrated,
            stage_from_ext: Isometry3::from_parts(
                Translation3::new(1.0, 2.0, 3.0),
                UnitQuaternion::identity(),
            ),
            covariance: Matrix6::identity() * 1e-6,
            fault: false,
            degenerate: None,
            links: Vec::new(),
            store: None,
            method: Default::default(),
        }]
    }
}

fn fixed_stages() -> Stages {
    Stages {
        latency: Box::new(NullStage),
        identification: Box::new(NullStage),
        calibration: Box::new(FixedCalibration),
        fusion: Box::new(NullStage),
    }
}

/// A fusion stage that places every external stream named `LHR-*` on the hips (the real
/// stage places trackers from seconds of movement; status only needs placements to exist).
#[derive(Default)]
struct PlacesTrackers(Vec<TrackerAssignment>);
impl FusionStage for PlacesTrackers {
    fn step(
        &mut self,
        ctx: &StepContext<'_>,
        _: &[LatencyEstimate],
        _: &[Link],
        _: &[SystemCalibration],
    ) -> Option<Skeleton> {
        self.0 = ctx
            .streams
            .all()
            .filter(|(_, s)| !s.info.is_runtime() && s.info.name.starts_with("LHR-"))
            .map(|(stream, _)| TrackerAssignment { stream, segment: Segment::Hips })
            .collect();
        None
    }
    fn tracker_assignments(&self) -> Vec<TrackerAssignment> {
        self.0.clone()
    }
}

#[test]
fn placed_trackers_reach_status_under_their_system() {
    let dir = temp("placements");
    let stages = || Stages {
        latency: Box::new(NullStage),
        identification: Box::new(NullStage),
        calibration: Box::new(NullStage),
        fusion: Box::new(PlacesTrackers::default()),
    };
    let hub = Hub::start_with(config(&dir), Arc::new(stages)).unwrap();
    let addr = hub.source_addrs()[0].1;
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let msgs = vec![
        encode_pose_message("/VMC/Ext/Tra/Pos/Local", "LHR-WAIST", &Isometry3::identity()),
        encode_unity_bone("Head", &Isometry3::identity()),
    ];
    let placements = |st: &Value| st["systems"][0]["placements"].clone();
    wait_for("a placement in status", Duration::from_secs(3), || {
        sock.send_to(&encode_bundle(msgs.clone()), addr).unwrap();
        placements(&hub.status()).as_array().is_some_and(|a| !a.is_empty())
    });
    // Only the placed tracker, by its stream name and segment; the bone is not placed.
    assert_eq!(
        placements(&hub.status()),
        serde_json::json!([{ "stream": "LHR-WAIST", "segment": "hips" }])
    );
    hub.shutdown();
}

/// Not a test on its own: the child process of `store_survives_a_killed_hub`.
#[test]
fn store_child() {
    let Some(store) = std::env::var_os("XRFUSION_STORE_CHILD") else { return };
    let dir = PathBuf::from(std::env::var_os("XRFUSION_STORE_CHILD_DIR").unwrap());
    let mut cfg = config(&dir);
    cfg.store = Some(PathBuf::from(store));
    cfg.store_period_s = 0.002;
    let _hub = Hub::start_with(cfg, Arc::new(fixed_stages)).unwrap();
    std::thread::sleep(Duration::from_secs(30));
}

#[test]
fn store_survives_a_killed_hub() {
    let dir = temp("store");
    std::fs::create_dir_all(&dir).unwrap();
    let store = dir.join("calibrations");
    let exe = std::env::current_exe().unwrap();
    for i in 0..6 {
        let mut child = std::process::Command::new(&exe)
            .args(["--exact", "store_child", "--nocapture", "--test-threads=1"])
            .env("XRFUSION_STORE_CHILD", &store)
            .env("XRFUSION_STORE_CHILD_DIR", dir.join("run"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        wait_for("the child's first save", Duration::from_secs(10), || {
            !xrfusion_engine::calibrate::store::load_dir(&store).0.is_empty() || i > 0
        });
        std::thread::sleep(Duration::from_millis(150 + 37 * i));
        child.kill().unwrap(); // SIGKILL: no chance to clean up
        child.wait().unwrap();
        let (good, bad) = xrfusion_engine::calibrate::store::load_dir(&store);
        assert!(bad.is_empty(), "torn store after kill {i}: {bad:?}");
        assert_eq!(good.len(), 1);
        assert_eq!(good[0].system, "vmc");
        assert_eq!(
            good[0].stage_from_ext.translation.vector,
            nalgebra::Vector3::new(1.0, 2.0, 3.0)
        );
    }
    // The next hub loads it and hands it to the calibration stage.
    let mut cfg = config(&dir.join("run"));
    cfg.store = Some(store.clone());
    let hub = Hub::start(cfg).unwrap();
    wait_for("store status", Duration::from_secs(2), || hub.status()["hub"]["store"].is_object());
    assert_eq!(hub.status()["hub"]["store"]["loaded"], serde_json::json!(["vmc"]));
    hub.shutdown();
}

#[test]
fn native_poses_going_back_in_time_or_broken_are_dropped_and_counted() {
    let dir = temp("native");
    let hub = Hub::start(config(&dir)).unwrap();
    let c = consumer(&dir, "clock");
    wait_for("consumer", Duration::from_secs(3), || c.is_connected());
    let now = xrfusion_ipc::host_now_ns();
    let mut bad = head_pose(now + 1);
    bad[0].orientation = [0.0, 0.0, 0.0, 0.0];
    let mut nan = head_pose(now + 2);
    nan[0].position[1] = f64::NAN;
    for batch in [head_pose(now), head_pose(now - 1_000_000), bad, nan, head_pose(now + 3)] {
        assert!(c.push(batch));
    }
    wait_for("counted", Duration::from_secs(3), || {
        let st = hub.status();
        st["native"]["rejected"] == 1 && st["native"]["out_of_order"] == 1
    });
    let st = hub.status();
    let head = &st["native"]["streams"][0];
    assert_eq!(head["samples"], 2, "{head}");
    assert_eq!(head["rejected"], 2, "{head}");
    // NaN cannot travel as JSON: the client drops it before sending, and counts it.
    assert_eq!(c.stats().dropped_non_finite, 1);
    hub.shutdown();
}

fn native_hand(t: i64) -> xrfusion_ipc::NativeHand {
    xrfusion_ipc::NativeHand {
        side: xrfusion_ipc::HandSide::Left,
        time_ns: t,
        joints: (0..26)
            .map(|i| xrfusion_ipc::NativeHandJoint {
                position: [0.2 + i as f64 * 0.005, 1.0, -0.3],
                orientation: [0.0, 0.0, 0.0, 1.0],
                radius: 0.01,
                flags: xrfusion_ipc::layout::JOINT_VALID | xrfusion_ipc::layout::JOINT_TRACKED,
            })
            .collect(),
    }
}

/// Native hands from a consumer: malformed ones (a wrong joint count, a zero quaternion, a NaN
/// that JSON cannot carry) are dropped and counted, one going back in time is counted as out of
/// order, and the good ones drive the snapshot's left hand (source NATIVE_HAND, tracked).
#[test]
fn native_hands_are_validated_counted_and_drive_the_fused_hand() {
    use std::io::Write;
    use std::os::unix::net::UnixStream;
    use xrfusion_ipc::layout;
    let dir = temp("hands");
    let hub = Hub::start(config(&dir)).unwrap();
    let sock = xrfusion_ipc::transport::socket_path(&dir);
    let mut raw = UnixStream::connect(&sock).unwrap();
    let hello =
        r#"{"type":"hello","protocol":1,"kind":"layer","runtime":"rt","name":"raw","pid":1}"#;
    raw.write_all(&raw_frame(hello)).unwrap();
    let send = |raw: &mut UnixStream, h: &xrfusion_ipc::NativeHand| {
        let m = xrfusion_ipc::Message::HandJoints { hand: h.clone() };
        raw.write_all(&raw_frame(&serde_json::to_string(&m).unwrap())).unwrap();
    };
    let now = xrfusion_ipc::host_now_ns();
    let mut short = native_hand(now + 1);
    short.joints.pop();
    let mut zero = native_hand(now + 2);
    zero.joints[7].orientation = [0.0; 4];
    for h in [native_hand(now), short, zero, native_hand(now - 1_000_000)] {
        send(&mut raw, &h);
    }
    let nan = serde_json::to_string(&xrfusion_ipc::Message::HandJoints { hand: native_hand(now) })
        .unwrap()
        .replacen("0.01", "NaN", 1);
    raw.write_all(&raw_frame(&nan)).unwrap();
    // The malformed count reaches status with the next message.
    send(&mut raw, &native_hand(now + 3));
    wait_for("hands counted", Duration::from_secs(5), || {
        let st = hub.status();
        let c = st["consumers"].as_array().unwrap().iter().find(|c| c["name"] == "raw").cloned();
        c.is_some_and(|c| {
            c["hands"] == 3 && c["hands_rejected"] == 2 && c["malformed_messages"] == 1
        }) && st["native"]["hands"]["out_of_order"] == 1
    });
    assert_eq!(hub.status()["native"]["hands"]["accepted"], 2);
    // The client refuses a malformed hand before sending it.
    let mut good = consumer(&dir, "hands");
    wait_for("consumer", Duration::from_secs(3), || good.is_connected());
    let mut bad = native_hand(now);
    bad.joints[0].position[0] = f64::NAN;
    assert!(!good.push_hand(bad));
    assert_eq!(good.stats().dropped_invalid_hands, 1);
    // Head, controllers and the native left hand for a while: the fused left hand is native.
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    let t0 = Instant::now();
    let mut native_joints = 0;
    while t0.elapsed() < Duration::from_secs(3) && native_joints < 26 {
        let t = xrfusion_ipc::host_now_ns();
        let mut poses = head_pose(t);
        for (device, role, x) in
            [("left_hand", Role::LeftHand, 0.25), ("right_hand", Role::RightHand, -0.25)]
        {
            poses.push(DevicePose {
                device: device.into(),
                role,
                time_ns: t,
                position: [x, 1.0, -0.3],
                orientation: [0.0, 0.0, 0.0, 1.0],
            });
        }
        assert!(good.push(poses));
        assert!(good.push_hand(native_hand(t)));
        std::thread::sleep(Duration::from_millis(10));
        if good.read(&mut out) == ReadStatus::Fresh {
            native_joints = out
                .joints()
                .iter()
                .filter(|j| {
                    (layout::JOINT_ID_LEFT_HAND..layout::JOINT_ID_LEFT_HAND + 26).contains(&j.id)
                })
                .filter(|j| j.source == layout::SOURCE_NATIVE_HAND && j.flags == 3)
                .count();
        }
    }
    assert_eq!(native_joints, 26);
    let right = out.joints().iter().filter(|j| j.id >= layout::JOINT_ID_RIGHT_HAND);
    assert!(
        right.clone().count() == 26
            && right.into_iter().all(|j| j.source == layout::SOURCE_CONTROLLER)
    );
    hub.shutdown();
}

/// A native FB body (70 joints) at rest in front of the stage origin, every joint tracked.
fn native_body(t: i64) -> xrfusion_ipc::NativeBody {
    xrfusion_ipc::NativeBody {
        set: xrfusion_ipc::BodyJointSet::FbBody,
        time_ns: t,
        joints: (0..70)
            .map(|i| xrfusion_ipc::NativeBodyJoint {
                position: [0.0, 0.3 + i as f64 * 0.02, -0.3],
                orientation: [0.0, 1.0, 0.0, 0.0],
                flags: xrfusion_ipc::layout::JOINT_VALID | xrfusion_ipc::layout::JOINT_TRACKED,
            })
            .collect(),
    }
}

/// Native bodies from a consumer: malformed ones (a wrong joint count for the set, a bad
/// quaternion, a NaN that JSON cannot carry) are dropped and counted, one going back in time is
/// counted as out of order, and the client refuses a malformed body before sending it.
#[test]
fn native_bodies_are_validated_and_counted() {
    use std::io::Write;
    use std::os::unix::net::UnixStream;
    let dir = temp("bodies");
    let hub = Hub::start(config(&dir)).unwrap();
    let sock = xrfusion_ipc::transport::socket_path(&dir);
    let mut raw = UnixStream::connect(&sock).unwrap();
    let hello =
        r#"{"type":"hello","protocol":1,"kind":"layer","runtime":"rt","name":"raw","pid":1}"#;
    raw.write_all(&raw_frame(hello)).unwrap();
    let send = |raw: &mut UnixStream, b: &xrfusion_ipc::NativeBody| {
        let m = xrfusion_ipc::Message::BodyJoints { body: b.clone() };
        raw.write_all(&raw_frame(&serde_json::to_string(&m).unwrap())).unwrap();
    };
    let now = xrfusion_ipc::host_now_ns();
    let mut htc = native_body(now + 1);
    htc.set = xrfusion_ipc::BodyJointSet::HtcBody;
    let mut bad_q = native_body(now + 2);
    bad_q.joints[3].orientation = [0.0, 0.5, 0.0, 0.0];
    for b in [native_body(now), htc, bad_q, native_body(now - 1_000_000)] {
        send(&mut raw, &b);
    }
    let nan = serde_json::to_string(&xrfusion_ipc::Message::BodyJoints { body: native_body(now) })
        .unwrap()
        .replacen("-0.3", "NaN", 1);
    raw.write_all(&raw_frame(&nan)).unwrap();
    // The malformed count reaches status with the next message.
    send(&mut raw, &native_body(now + 3));
    wait_for("bodies counted", Duration::from_secs(5), || {
        let st = hub.status();
        let c = st["consumers"].as_array().unwrap().iter().find(|c| c["name"] == "raw").cloned();
        c.is_some_and(|c| {
            c["bodies"] == 3 && c["bodies_rejected"] == 2 && c["malformed_messages"] == 1
        }) && st["native"]["bodies"]["out_of_order"] == 1
    });
    assert_eq!(hub.status()["native"]["bodies"]["accepted"], 2);
    let good = consumer(&dir, "bodies");
    wait_for("consumer", Duration::from_secs(3), || good.is_connected());
    let mut bad = native_body(now);
    bad.joints.pop();
    assert!(!good.push_body(bad));
    assert_eq!(good.stats().dropped_invalid_bodies, 1);
    assert!(good.push_body(native_body(now + 4)));
    hub.shutdown();
}
