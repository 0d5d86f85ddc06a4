//! Cost of correlation: one update of one candidate pair, and a full step of the latency and
//! identification stages for 3 runtime devices against 25 external streams at 90 Hz.
//!
//! `cargo bench -p xrfusion-engine --bench identification`

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use xrfusion_engine::correlate::identify::RotationFit;
use xrfusion_engine::correlate::{correlation_stages, CorrelationConfig};
use xrfusion_engine::pipeline::{IdentificationStage, LatencyStage, StepContext, Streams};
use xrfusion_engine::stream::{
    DeviceRole, Measurement, Sample, StreamId, StreamInfo, StreamKind, StreamOrigin, SystemId,
    SystemInfo,
};
use xrfusion_engine::time::{Duration, Timestamp};

/// Smooth, rich rotation of body part `k` at time `t` (sums of sinusoids about three axes).
fn rotation(k: usize, t: f64) -> UnitQuaternion<f64> {
    let f = 0.3 + 0.07 * k as f64;
    let v = Vector3::new(
        (f * 6.0 * t).sin(),
        0.8 * (f * 4.3 * t + k as f64).sin(),
        0.6 * (f * 5.1 * t + 2.0 * k as f64).cos(),
    );
    UnitQuaternion::from_scaled_axis(v)
}

fn pose(k: usize, t: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.3 * t.sin(), 1.2, 0.2 * (k as f64 + t).cos()),
        rotation(k, t),
    )
}

fn pair_update(c: &mut Criterion) {
    let mut fit = RotationFit::default();
    let x = UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 0.5));
    let y = UnitQuaternion::from_scaled_axis(Vector3::new(-1.0, 0.4, 0.1));
    let mut t = 0.0;
    c.bench_function("pair update (predictive residual + Kronecker fit)", |b| {
        b.iter(|| {
            t += 0.05;
            let a = rotation(0, t);
            let bb = y.inverse() * a * x;
            let r = fit.residual_sq(&a, &bb);
            fit.add(&a, &bb, 0.97);
            black_box(r)
        })
    });
}

fn full_step(c: &mut Criterion) {
    let mut streams = Streams::new(2400);
    let system = streams.register_system(SystemInfo { name: "ext".into(), kind: StreamKind::Pose });
    let roles = [DeviceRole::Head, DeviceRole::LeftHand, DeviceRole::RightHand];
    let devices: Vec<StreamId> = roles
        .iter()
        .map(|&role| {
            streams.register_stream(StreamInfo {
                name: role.name().into(),
                origin: StreamOrigin::Runtime { role },
                kind: StreamKind::Pose,
            })
        })
        .collect();
    let ext: Vec<StreamId> = (0..25)
        .map(|i| {
            streams.register_stream(StreamInfo {
                name: format!("{i}"),
                origin: StreamOrigin::External { system: SystemId(system.0) },
                kind: StreamKind::Pose,
            })
        })
        .collect();
    let (mut lat, mut id) = correlation_stages(CorrelationConfig::default());
    let cov = Measurement::pose_cov(0.001, 0.003);
    let latency = Duration::from_millis(30);
    let mut frame = 0u64;
    let mut step = |streams: &mut Streams| {
        let t = frame as f64 / 90.0;
        frame += 1;
        let now = Timestamp::from_secs_f64(t);
        let mut fresh = Vec::new();
        for (k, &d) in devices.iter().enumerate() {
            let s = Sample {
                stream: d,
                arrival: now,
                source_time: Some(now),
                value: Measurement::Pose { pose: pose(k, t), cov },
            };
            if streams.push(&s).is_ok() {
                fresh.push(s);
            }
        }
        for (k, &e) in ext.iter().enumerate() {
            // The first three follow the devices; the rest are other body parts.
            let true_t = t - latency.as_secs_f64();
            let s = Sample {
                stream: e,
                arrival: now,
                source_time: None,
                value: Measurement::Pose { pose: pose(k, true_t), cov },
            };
            if streams.push(&s).is_ok() {
                fresh.push(s);
            }
        }
        let ctx = StepContext { now, streams, fresh: &fresh };
        let l = lat.step(&ctx);
        black_box(id.step(&ctx, &l));
    };
    for _ in 0..(90 * 10) {
        step(&mut streams);
    }
    c.bench_function("full step: latency + identification, 3 devices x 25 streams", |b| {
        b.iter(|| step(&mut streams))
    });
}

criterion_group!(benches, pair_update, full_step);
criterion_main!(benches);
