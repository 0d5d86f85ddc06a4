//! The shared snapshot: round trip, no torn reads under a concurrent writer, staleness, a
//! replaced file picked up, privacy of the files, and the handshake.

use std::os::unix::fs::PermissionsExt;
use std::time::Duration;

use xrfusion_ipc::layout::*;
use xrfusion_ipc::transport::{self, Conn, Listener};
use xrfusion_ipc::{
    ConsumerConfig, ConsumerKind, ConsumerState, Message, ReadMark, ReadStatus, SnapshotReader,
    SnapshotWriter,
};

fn dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("xrfusion-ipc-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    transport::ensure_private_dir(&d).unwrap();
    d
}

fn data(k: u64) -> SnapshotData {
    let mut d: SnapshotData = bytemuck::Zeroable::zeroed();
    d.snapshot_time_ns = k as i64;
    d.joint_count = 22;
    d.calibration_count = 2;
    for j in 0..22 {
        d.joints[j].id = j as u32;
        d.joints[j].position = [k as f64; 3];
        d.joints[j].orientation = [0.0, 0.0, 0.0, 1.0];
        d.joints[j].position_sigma = k as f64;
    }
    d.calibrations[1].set_name("kinect");
    d.calibrations[1].latency_ns = k as i64;
    d
}

#[test]
fn round_trip_and_private() {
    let d = dir("rt");
    let path = transport::snapshot_path(&d);
    let mut w = SnapshotWriter::create(&path).unwrap();
    assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o600);
    assert_eq!(std::fs::metadata(&d).unwrap().permissions().mode() & 0o777, 0o700);
    w.publish(&data(7));
    let mut r = SnapshotReader::new(&path);
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    assert_eq!(r.read(&mut out), ReadStatus::Fresh);
    assert_eq!(out.snapshot_time_ns, 7);
    assert_eq!(out.joints().len(), 22);
    assert_eq!(out.joints()[21].position, [7.0; 3]);
    assert_eq!(out.calibrations()[1].name(), "kinect");
    assert_eq!(out.publish_count, 1);
    // A clean close makes readers see "stale" at once.
    w.close();
    assert_eq!(r.read(&mut out), ReadStatus::Stale);
    drop(w);
    // A new hub's file replaces the old one and is found without a new reader.
    let mut w2 = SnapshotWriter::create(&path).unwrap();
    w2.publish(&data(9));
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(r.read(&mut out), ReadStatus::Fresh);
    assert_eq!(out.snapshot_time_ns, 9);
}

#[test]
fn an_unchanged_snapshot_is_not_copied_again() {
    let d = dir("mark");
    let path = transport::snapshot_path(&d);
    let mut w = SnapshotWriter::create(&path).unwrap();
    w.publish(&data(3));
    let mut r = SnapshotReader::new(&path);
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    let mut mark = ReadMark::default();
    assert_eq!(r.read_if_changed(&mut out, &mut mark), ReadStatus::Fresh);
    assert_eq!(out.snapshot_time_ns, 3);
    // Scribble on the copy: a read with the same mark must leave it (nothing was published).
    out.snapshot_time_ns = -1;
    assert_eq!(r.read_if_changed(&mut out, &mut mark), ReadStatus::Fresh);
    assert_eq!(out.snapshot_time_ns, -1, "copied again without a publish");
    // Without the mark (a plain read), or after a publish, it is copied.
    assert_eq!(r.read_if_changed(&mut out, &mut ReadMark::default()), ReadStatus::Fresh);
    assert_eq!(out.snapshot_time_ns, 3);
    out.snapshot_time_ns = -1;
    w.publish(&data(4));
    assert_eq!(r.read_if_changed(&mut out, &mut mark), ReadStatus::Fresh);
    assert_eq!(out.snapshot_time_ns, 4);
    // A replacing hub with the same number of publishes (the same sequence number) is a new
    // snapshot all the same.
    drop(w);
    let mut w2 = SnapshotWriter::create(&path).unwrap();
    w2.publish(&data(8));
    w2.publish(&data(9));
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(r.read_if_changed(&mut out, &mut mark), ReadStatus::Fresh);
    assert_eq!(out.snapshot_time_ns, 9);
}

#[test]
fn no_torn_reads() {
    let d = dir("torn");
    let path = transport::snapshot_path(&d);
    let mut w = SnapshotWriter::create(&path).unwrap();
    w.publish(&data(1));
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let s2 = stop.clone();
    let writer = std::thread::spawn(move || {
        let mut k = 1;
        while !s2.load(std::sync::atomic::Ordering::Relaxed) {
            k += 1;
            w.publish(&data(k));
        }
    });
    let mut r = SnapshotReader::new(&path);
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    let mut fresh = 0;
    let mut mark = ReadMark::default();
    for i in 0..200_000 {
        // Half the reads keep their copy between calls (the layer's way), half copy every time.
        let status = if i % 2 == 0 {
            r.read_if_changed(&mut out, &mut mark)
        } else {
            mark = ReadMark::default();
            r.read(&mut out)
        };
        if status == ReadStatus::Fresh {
            fresh += 1;
            let k = out.snapshot_time_ns as f64;
            for j in out.joints() {
                assert_eq!(j.position, [k; 3], "torn read");
                assert_eq!(j.position_sigma, k);
            }
            assert_eq!(out.calibrations()[1].latency_ns as f64, k);
        }
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    writer.join().unwrap();
    // The writer publishes back to back here (the hub publishes at most a few kHz), so many
    // reads collide; what matters is that none is torn and reads still get through.
    assert!(fresh > 1000, "{fresh}");
}

#[test]
fn handshake_mismatch_is_told_why() {
    let d = dir("hs");
    let listener = Listener::bind(&d).unwrap();
    assert_eq!(
        std::fs::metadata(transport::socket_path(&d)).unwrap().permissions().mode() & 0o777,
        0o600
    );
    // A tiny hub that refuses every other protocol version.
    let hub = std::thread::spawn(move || {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < Duration::from_secs(3) {
            if let Ok(Some(mut c)) = listener.accept() {
                c.set_read_timeout(Some(Duration::from_millis(500))).unwrap();
                if let Ok(Some(Message::Hello { protocol, .. })) = c.recv() {
                    let _ = c.send(&Message::Refused {
                        reason: format!("hub speaks protocol 1, consumer {protocol}"),
                        hub_protocol: 1,
                    });
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    });
    let mut cfg = ConsumerConfig::new(ConsumerKind::Layer, "test", "t");
    cfg.dir = Some(d.clone());
    cfg.protocol = 99;
    let c = xrfusion_ipc::Consumer::start(cfg);
    let t0 = std::time::Instant::now();
    while !matches!(c.state(), ConsumerState::PassThrough { .. })
        && t0.elapsed() < Duration::from_secs(2)
    {
        std::thread::sleep(Duration::from_millis(10));
    }
    match c.state() {
        ConsumerState::PassThrough { reason } => {
            assert!(reason.contains("consumer 99"), "{reason}")
        }
        s => panic!("{s:?}"),
    }
    assert!(!c.push(vec![]));
    drop(c);
    hub.join().unwrap();
    let _ = Conn::connect(&d);
}
