//! Any datagram into the Vmc decoder: never panics, never emits non-finite or non-unit
//! values, and counts the datagram.
#![no_main]

use libfuzzer_sys::fuzz_target;
use xrfusion_protocols::{Protocol, Value};

fuzz_target!(|data: &[u8]| {
    let mut d = Protocol::Vmc.decoder();
    let mut out = Vec::new();
    // Twice, so the second datagram meets the state the first left.
    d.decode(data, &mut out);
    d.decode(data, &mut out);
    assert_eq!(d.counters().datagrams, 2);
    for r in &out {
        match r.value {
            Value::Pose(p) => {
                assert!(p.translation.vector.iter().all(|v| v.is_finite()));
                assert!((p.rotation.norm() - 1.0).abs() < 1e-9);
            }
            Value::Orientation(q) => assert!((q.norm() - 1.0).abs() < 1e-9),
            Value::Position(p) => assert!(p.iter().all(|v| v.is_finite())),
        }
    }
});
