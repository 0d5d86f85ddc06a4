//! The cost of a consumer's snapshot read: the body alone (22 joints) and the body with both
//! hands (74 joints), 2 calibrations each; the layer does this in every xrLocate*Joints call.
//! Target: under 1 µs.

use criterion::{criterion_group, criterion_main, Criterion};
use xrfusion_ipc::layout::SnapshotData;
use xrfusion_ipc::{transport, ReadStatus, SnapshotReader, SnapshotWriter};

fn read(c: &mut Criterion) {
    let d = std::env::temp_dir().join(format!("xrfusion-bench-{}", std::process::id()));
    transport::ensure_private_dir(&d).unwrap();
    let path = transport::snapshot_path(&d);
    let mut w = SnapshotWriter::create(&path).unwrap();
    for joints in [22, 74] {
        let mut s: SnapshotData = bytemuck::Zeroable::zeroed();
        s.joint_count = joints;
        s.calibration_count = 2;
        w.publish(&s);
        let mut r = SnapshotReader::new(&path);
        let mut out: SnapshotData = bytemuck::Zeroable::zeroed();
        assert_eq!(r.read(&mut out), ReadStatus::Fresh);
        c.bench_function(&format!("snapshot_read_{joints}_joints"), |b| {
            b.iter(|| {
                let st = r.read(&mut out);
                std::hint::black_box((&out, st));
            })
        });
    }
    let _ = std::fs::remove_dir_all(&d);
}

criterion_group!(benches, read);
criterion_main!(benches);
