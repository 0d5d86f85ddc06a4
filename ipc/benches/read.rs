//! The cost of a consumer's snapshot read (22 joints, 2 calibrations): the layer does this in
//! every xrLocate*Joints call. Target: under 1 µs.

use criterion::{criterion_group, criterion_main, Criterion};
use xrfusion_ipc::layout::SnapshotData;
use xrfusion_ipc::{transport, ReadStatus, SnapshotReader, SnapshotWriter};

fn read(c: &mut Criterion) {
    let d = std::env::temp_dir().join(format!("xrfusion-bench-{}", std::process::id()));
    transport::ensure_private_dir(&d).unwrap();
    let path = transport::snapshot_path(&d);
    let mut w = SnapshotWriter::create(&path).unwrap();
    let mut s: SnapshotData = bytemuck::Zeroable::zeroed();
    s.joint_count = 22;
    s.calibration_count = 2;
    w.publish(&s);
    let mut r = SnapshotReader::new(&path);
    let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
    assert_eq!(r.read(&mut out), ReadStatus::Fresh);
    c.bench_function("snapshot_read_22_joints", |b| {
        b.iter(|| {
            let st = r.read(&mut out);
            std::hint::black_box((&out, st));
        })
    });
    let _ = std::fs::remove_dir_all(&d);
}

criterion_group!(benches, read);
criterion_main!(benches);
