//! Decoders: round trips through the wire formats, the bone hierarchy, and "every malformed
//! input is dropped and counted, never a panic".

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use rosc::{OscMessage, OscType};
use xrfusion_protocols::osc::{encode_bundle, encode_message};
use xrfusion_protocols::vmc::{encode_pose_message, encode_unity_bone, VmcDecoder, BONES};
use xrfusion_protocols::vrchat::{encode_tracker, VrchatDecoder};
use xrfusion_protocols::{opentrack, Decoder, DropReason, Protocol, Reading, ReadingClass, Value};

fn pose(v: &Value) -> Isometry3<f64> {
    match v {
        Value::Pose(p) => *p,
        other => panic!("not a pose: {other:?}"),
    }
}

fn close(a: &Isometry3<f64>, b: &Isometry3<f64>, tol: f64) -> bool {
    (a.translation.vector - b.translation.vector).norm() < tol
        && a.rotation.angle_to(&b.rotation) < tol
}

fn quat() -> impl Strategy<Value = UnitQuaternion<f64>> {
    (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64)
        .prop_filter("non-degenerate", |(x, y, z, w)| x * x + y * y + z * z + w * w > 0.01)
        .prop_map(|(x, y, z, w)| UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
}

fn iso() -> impl Strategy<Value = Isometry3<f64>> {
    (quat(), -3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64)
        .prop_map(|(q, x, y, z)| Isometry3::from_parts(Translation3::new(x, y, z), q))
}

fn decode(d: &mut dyn Decoder, bytes: &[u8]) -> Vec<Reading> {
    let mut out = Vec::new();
    d.decode(bytes, &mut out);
    out
}

proptest! {
    #[test]
    fn vmc_device_round_trip(p in iso()) {
        let mut d = VmcDecoder::new();
        let bytes = encode_bundle(vec![encode_pose_message("/VMC/Ext/Tra/Pos/Local", "LHR-1", &p)]);
        let r = decode(&mut d, &bytes);
        prop_assert_eq!(r.len(), 1);
        prop_assert_eq!(r[0].name.as_str(), "LHR-1");
        prop_assert_eq!(r[0].class, ReadingClass::Device);
        prop_assert!(close(&pose(&r[0].value), &p, 1e-5));
    }

    #[test]
    fn vrchat_round_trip(p in iso()) {
        let mut d = VrchatDecoder::new();
        let bytes = encode_bundle(encode_tracker("3", &p).to_vec());
        let r = decode(&mut d, &bytes);
        prop_assert_eq!(r.len(), 1);
        prop_assert_eq!(r[0].name.as_str(), "tracker3");
        prop_assert!(close(&pose(&r[0].value), &p, 1e-4));
    }

    #[test]
    fn opentrack_round_trip(v in prop::array::uniform6(-170.0..170.0f64)) {
        let mut d = Protocol::OpenTrack.decoder();
        let r = decode(d.as_mut(), &opentrack::encode(v));
        prop_assert_eq!(r.len(), 1);
        let p = pose(&r[0].value);
        prop_assert!((p.translation.vector - Vector3::new(v[0], v[1], v[2]) / 100.0).norm() < 1e-12);
    }

    /// Arbitrary bytes never panic any decoder, and every datagram is accounted for.
    #[test]
    fn garbage_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        for p in [Protocol::Vmc, Protocol::VrchatOsc, Protocol::OpenTrack] {
            let mut d = p.decoder();
            let r = decode(d.as_mut(), &bytes);
            let c = d.counters();
            prop_assert_eq!(c.datagrams, 1);
            prop_assert_eq!(c.readings as usize, r.len());
            for x in &r {
                if let Value::Pose(p) = x.value {
                    prop_assert!(p.translation.vector.iter().all(|v| v.is_finite()));
                    prop_assert!((p.rotation.norm() - 1.0).abs() < 1e-9);
                }
            }
        }
    }

    /// Mutations of a valid VMC frame (bit flips, truncation) never panic or emit non-finite
    /// values.
    #[test]
    fn mutated_vmc_frames(flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..8), cut in any::<prop::sample::Index>(), p in iso()) {
        let mut msgs: Vec<OscMessage> = BONES.iter().take(12).map(|(n, _)| encode_unity_bone(n, &p)).collect();
        msgs.push(encode_pose_message("/VMC/Ext/Root/Pos", "root", &p));
        let mut bytes = encode_bundle(msgs);
        for (i, b) in flips {
            let i = i.index(bytes.len());
            bytes[i] ^= b;
        }
        let n = cut.index(bytes.len() + 1);
        let mut d = VmcDecoder::new();
        for x in decode(&mut d, &bytes[..n]) {
            let p = pose(&x.value);
            prop_assert!(p.translation.vector.iter().all(|v| v.is_finite()));
        }
    }
}

#[test]
fn bone_hierarchy_chains_locals() {
    // Hips rotated 90° about Unity +Y at (0, 1, 0); Spine 0.1 up with no rotation; Chest rotated
    // 90° about X. Then Chest's global = root · hips · spine · chest in Unity space.
    let hips = Isometry3::from_parts(
        Translation3::new(0.0, 1.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2),
    );
    let spine = Isometry3::from_parts(Translation3::new(0.0, 0.1, 0.0), UnitQuaternion::identity());
    let chest = Isometry3::from_parts(
        Translation3::new(0.0, 0.2, 0.05),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.5),
    );
    let root = Isometry3::from_parts(Translation3::new(1.0, 0.0, 2.0), UnitQuaternion::identity());
    let msgs = vec![
        OscMessage {
            addr: "/VMC/Ext/Root/Pos".into(),
            args: std::iter::once(OscType::String("root".into()))
                .chain([1.0f32, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0].map(OscType::Float))
                .collect(),
        },
        encode_unity_bone("Hips", &hips),
        encode_unity_bone("Spine", &spine),
        encode_unity_bone("Chest", &chest),
    ];
    let mut d = VmcDecoder::new();
    let r = decode(&mut d, &encode_bundle(msgs));
    let chest_g = r.iter().find(|x| x.name == "Chest").unwrap();
    assert_eq!(chest_g.class, ReadingClass::Bone);
    let expect = xrfusion_protocols::frame::stage_from_unity_pose(&(root * hips * spine * chest));
    assert!(close(&pose(&chest_g.value), &expect, 1e-6));
    // Neck chains through the absent UpperChest (identity) to Chest.
    let r = decode(&mut d, &encode_bundle(vec![encode_unity_bone("Neck", &Isometry3::identity())]));
    assert_eq!(r.len(), 1);
    assert!(close(&pose(&r[0].value), &expect, 1e-6));
    assert_eq!(d.counters().readings, 5);
}

fn bone_msg(args: Vec<OscType>) -> Vec<u8> {
    encode_message("/VMC/Ext/Bone/Pos", args)
}

#[test]
fn malformed_vmc_is_counted_by_reason() {
    let f = OscType::Float;
    let s = |x: &str| OscType::String(x.into());
    let cases: Vec<(Vec<u8>, DropReason)> = vec![
        (bone_msg(vec![s("Hips"), f(0.0), f(0.0)]), DropReason::Malformed),
        (
            bone_msg(vec![OscType::Int(3), f(0.0), f(0.0), f(0.0), f(0.0), f(0.0), f(0.0), f(1.0)]),
            DropReason::Malformed,
        ),
        (
            bone_msg(vec![s("Hips"), f(f32::NAN), f(0.0), f(0.0), f(0.0), f(0.0), f(0.0), f(1.0)]),
            DropReason::NonFinite,
        ),
        (
            bone_msg(vec![
                s("Hips"),
                f(f32::INFINITY),
                f(0.0),
                f(0.0),
                f(0.0),
                f(0.0),
                f(0.0),
                f(1.0),
            ]),
            DropReason::NonFinite,
        ),
        (
            bone_msg(vec![s("Hips"), f(0.0), f(0.0), f(0.0), f(0.0), f(0.0), f(0.0), f(0.0)]),
            DropReason::BadQuaternion,
        ),
        (
            bone_msg(vec![s("Hips"), f(0.0), f(0.0), f(0.0), f(0.0), f(0.0), f(0.0), f(2.0)]),
            DropReason::BadQuaternion,
        ),
        (
            bone_msg(vec![s("Tail"), f(0.0), f(0.0), f(0.0), f(0.0), f(0.0), f(0.0), f(1.0)]),
            DropReason::UnknownAddress,
        ),
        (encode_message("/VMC/Ext/Nope", vec![]), DropReason::UnknownAddress),
        (b"/VMC/Ext/Bone/Pos\0\0\0,sff".to_vec(), DropReason::Malformed),
        (vec![0u8; 70_000], DropReason::TooLarge),
    ];
    for (bytes, reason) in cases {
        let mut d = VmcDecoder::new();
        let r = decode(&mut d, &bytes);
        assert!(r.is_empty(), "{reason:?}");
        assert_eq!(d.counters().get(reason), 1, "{reason:?}: {:?}", d.counters());
    }
    // Time going backwards drops the rest of that datagram; a big jump back is a restart.
    let mut d = VmcDecoder::new();
    let t = |x: f32| {
        encode_bundle(vec![
            OscMessage { addr: "/VMC/Ext/T".into(), args: vec![OscType::Float(x)] },
            encode_unity_bone("Hips", &Isometry3::identity()),
        ])
    };
    assert_eq!(decode(&mut d, &t(10.0)).len(), 1);
    assert_eq!(decode(&mut d, &t(9.0)).len(), 0);
    assert_eq!(d.counters().time_backwards, 2);
    assert_eq!(decode(&mut d, &t(10.5)).len(), 1);
    assert_eq!(decode(&mut d, &t(0.1)).len(), 1, "sender restart");
}

#[test]
fn malformed_vrchat_and_opentrack() {
    let mut d = VrchatDecoder::new();
    for addr in [
        "/tracking/trackers/9/position",
        "/tracking/trackers/01/position",
        "/tracking/trackers/1/scale",
        "/avatar/parameters/x",
    ] {
        decode(&mut d, &encode_message(addr, vec![OscType::Float(0.0); 3]));
    }
    assert_eq!(d.counters().unknown_address, 4);
    decode(&mut d, &encode_message("/tracking/trackers/1/position", vec![OscType::Float(0.0); 2]));
    decode(
        &mut d,
        &encode_message("/tracking/trackers/1/rotation", vec![OscType::Float(f32::NAN); 3]),
    );
    assert_eq!(d.counters().malformed, 1);
    assert_eq!(d.counters().non_finite, 1);
    let mut o = Protocol::OpenTrack.decoder();
    decode(o.as_mut(), &[0u8; 47]);
    decode(o.as_mut(), &opentrack::encode([0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]));
    assert_eq!(o.counters().malformed, 1);
    assert_eq!(o.counters().non_finite, 1);
}
