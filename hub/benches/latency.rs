//! Packet-in to snapshot-visible latency: one VMC datagram sent over loopback UDP until a
//! consumer's lock-free read of the shared snapshot shows it accepted (`samples_accepted`
//! incremented), with the hub's default config and the engine's standard stages. Criterion
//! reports the mean; the p50/p99 over all iterations are printed at the end. Target: p99 < 1 ms.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Isometry3;
use xrfusion_hub::{Hub, HubConfig, SourceConfig};
use xrfusion_ipc::layout::SnapshotData;
use xrfusion_ipc::{transport, ReadStatus, SnapshotReader};
use xrfusion_protocols::osc::encode_bundle;
use xrfusion_protocols::vmc::encode_pose_message;
use xrfusion_protocols::Protocol;

fn latency(c: &mut Criterion) {
    let dir = std::env::temp_dir().join(format!("xrfusion-bench-hub-{}", std::process::id()));
    let mut vmc = SourceConfig::new("vmc", Protocol::Vmc);
    vmc.port = 0;
    let cfg = HubConfig {
        runtime_dir: Some(dir.clone()),
        store: None,
        sources: vec![vmc],
        ..HubConfig::default()
    };
    let hub = Hub::start(cfg).unwrap();
    let addr = hub.source_addrs()[0].1;
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut reader = SnapshotReader::new(&transport::snapshot_path(&dir));
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    let t = Instant::now();
    while reader.read(&mut out) != ReadStatus::Fresh {
        assert!(t.elapsed() < Duration::from_secs(3));
        std::thread::sleep(Duration::from_millis(5));
    }
    let packet = encode_bundle(vec![encode_pose_message(
        "/VMC/Ext/Tra/Pos/Local",
        "T",
        &Isometry3::identity(),
    )]);
    let mut all = Vec::new();
    let one = |reader: &mut SnapshotReader, out: &mut SnapshotData| -> Duration {
        reader.read(out);
        let before = out.samples_accepted;
        let t0 = Instant::now();
        sock.send_to(&packet, addr).unwrap();
        loop {
            reader.read(out);
            if out.samples_accepted > before {
                return t0.elapsed();
            }
            if t0.elapsed() > Duration::from_secs(1) {
                return t0.elapsed();
            }
            std::hint::spin_loop();
        }
    };
    c.bench_function("packet_in_to_snapshot_visible", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let d = one(&mut reader, &mut out);
                all.push(d.as_secs_f64() * 1e6);
                total += d;
                // Space packets like a 1 kHz source would, so each is a fresh arrival.
                std::thread::sleep(Duration::from_micros(200));
            }
            total
        })
    });
    all.sort_by(f64::total_cmp);
    let p = |q: f64| all[((all.len() - 1) as f64 * q).round() as usize];
    println!(
        "packet_in_to_snapshot_visible over {} packets: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
        all.len(),
        p(0.5),
        p(0.99),
        all[all.len() - 1]
    );
    hub.shutdown();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(Duration::from_secs(5));
    targets = latency
}
criterion_main!(benches);
