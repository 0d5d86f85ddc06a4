//! The fused skeleton in and out of the shared layout, and its prediction to the time a consumer
//! asks for.
//!
//! The hub writes an engine [`Skeleton`] with [`write_skeleton`]; the layer and the driver read it
//! back with [`read_skeleton`], which drops (and counts) joints with an unknown id or
//! non-finite values instead of trusting the bytes, then [`predict`] it to their frame's time.
//! Frames and units are the layout's (stage space, metres, host-clock nanoseconds).
//!
//! [`native_hand_sample`] validates a consumer's [`NativeHand`] and turns it into the engine's
//! [`HandSample`]; [`native_body_sample`] does the same for a [`NativeBody`], keeping the joints
//! that its set maps one to one onto a body segment (`skeleton::joint_sets`, the mapping the
//! fused skeleton is reported through, read backwards) as the engine's [`BodySample`].

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use xrfusion_engine::motion::{Segment, SEGMENT_COUNT};
use xrfusion_engine::pipeline::{FusedJoint, JointId, JointSource, Skeleton};
use xrfusion_engine::skeleton::{HandJoint, Side, HAND_JOINT_COUNT};
use xrfusion_engine::time::Timestamp;

use xrfusion_engine::skeleton::joint_sets::{JointSet, JointSourceRef};
use xrfusion_engine::skeleton::{hand_segment_from_xr_wrist, segment_from_xr_body_joint};
use xrfusion_engine::stream::{BodyJointSample, BodySample, HandJointSample, HandSample};

use crate::control::{BodyJointSet, HandSide, NativeBody, NativeHand, NATIVE_HAND_JOINTS};
use crate::layout::{self, Joint, SnapshotData};

/// Why a [`NativeHand`] was refused.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum HandRejection {
    /// Not [`NATIVE_HAND_JOINTS`] joints.
    JointCount,
    /// A NaN or infinite value, or a negative radius.
    NonFinite,
    /// A zero or far-from-unit quaternion (norm outside `1 ± 0.01`; runtimes hand out f32).
    BadRotation,
}

/// Checks a consumer's native hand without converting it (what a consumer runs before
/// sending): `Ok` exactly when [`native_hand_sample`] would accept it.
pub fn validate_native_hand(h: &NativeHand) -> Result<(), HandRejection> {
    if h.joints.len() != NATIVE_HAND_JOINTS {
        return Err(HandRejection::JointCount);
    }
    for j in &h.joints {
        let finite =
            j.position.iter().chain(&j.orientation).chain([&j.radius]).all(|v| v.is_finite());
        if !finite || j.radius < 0.0 {
            return Err(HandRejection::NonFinite);
        }
        let [x, y, z, w] = j.orientation;
        if (Quaternion::new(w, x, y, z).norm() - 1.0).abs() > 0.01 {
            return Err(HandRejection::BadRotation);
        }
    }
    Ok(())
}

/// Checks a consumer's native body without converting it (what a consumer runs before
/// sending): `Ok` exactly when [`native_body_sample`] would accept it. The same rules as a hand:
/// the set's joint count, finite values, unit quaternions (invalid joints included: they carry
/// the identity).
pub fn validate_native_body(b: &NativeBody) -> Result<(), HandRejection> {
    if b.joints.len() != engine_set(b.set).count() {
        return Err(HandRejection::JointCount);
    }
    for j in &b.joints {
        if !j.position.iter().chain(&j.orientation).all(|v| v.is_finite()) {
            return Err(HandRejection::NonFinite);
        }
        let [x, y, z, w] = j.orientation;
        if (Quaternion::new(w, x, y, z).norm() - 1.0).abs() > 0.01 {
            return Err(HandRejection::BadRotation);
        }
    }
    Ok(())
}

/// The engine's joint set of an IPC [`BodyJointSet`].
pub fn engine_set(set: BodyJointSet) -> JointSet {
    match set {
        BodyJointSet::FbBody => JointSet::FbBody,
        BodyJointSet::MetaFullBody => JointSet::MetaFullBody,
        BodyJointSet::HtcBody => JointSet::HtcBody,
        BodyJointSet::BdBody => JointSet::BdBody,
    }
}

/// A consumer's native body as the engine's sample, arrived at `arrival_ns`: each valid joint
/// that stands for a whole segment, turned from the extension's joint frame into the segment's
/// (the inverse of `joint_sets::locate_joint`; a hand's wrist joint stands for the hand
/// segment); interpolated joints (twist, scapula, extra spine), the root and the other hand
/// joints are left out. A malformed body
/// ([`validate_native_body`]) is refused whole.
pub fn native_body_sample(b: &NativeBody, arrival_ns: i64) -> Result<BodySample, HandRejection> {
    validate_native_body(b)?;
    let xr_from_segment = segment_from_xr_body_joint().inverse();
    let mut joints = [None; SEGMENT_COUNT];
    for (def, j) in engine_set(b.set).joints().iter().zip(&b.joints) {
        let (seg, joint_from_segment) = match def.source {
            JointSourceRef::Segment(seg) => (seg, xr_from_segment),
            // The FB/META sets' hands: the wrist joint is the hand segment's, in the
            // XR_EXT_hand_tracking frame.
            JointSourceRef::Hand(side, HandJoint::Wrist) => {
                (side.hand_segment(), hand_segment_from_xr_wrist(side).inverse())
            }
            _ => continue,
        };
        if j.flags & layout::JOINT_VALID == 0 {
            continue;
        }
        let [x, y, z, w] = j.orientation;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        joints[seg.index()] = Some(BodyJointSample {
            stage_from_segment: Isometry3::from_parts(
                Translation3::from(Vector3::from(j.position)),
                q * joint_from_segment,
            ),
            tracked: j.flags & layout::JOINT_TRACKED != 0,
        });
    }
    Ok(BodySample { time: Timestamp(b.time_ns), arrival: Timestamp(arrival_ns), joints })
}

/// A consumer's native hand as the engine's sample (rotations normalised), arrived at
/// `arrival_ns`; a malformed hand ([`validate_native_hand`]) is refused whole, never partly
/// trusted.
pub fn native_hand_sample(h: &NativeHand, arrival_ns: i64) -> Result<HandSample, HandRejection> {
    validate_native_hand(h)?;
    let joints = std::array::from_fn(|k| {
        let j = &h.joints[k];
        let [x, y, z, w] = j.orientation;
        HandJointSample {
            stage_from_joint: Isometry3::from_parts(
                Translation3::from(Vector3::from(j.position)),
                UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
            ),
            radius: j.radius,
            valid: j.flags & layout::JOINT_VALID != 0,
            tracked: j.flags & layout::JOINT_VALID != 0 && j.flags & layout::JOINT_TRACKED != 0,
        }
    });
    let side = match h.side {
        HandSide::Left => Side::Left,
        HandSide::Right => Side::Right,
    };
    Ok(HandSample { side, time: Timestamp(h.time_ns), arrival: Timestamp(arrival_ns), joints })
}

/// The layout's code of a joint id ([`Joint::id`]).
pub fn joint_id_code(id: JointId) -> u32 {
    match id {
        JointId::Body { segment } => segment.index() as u32,
        JointId::Hand { side: Side::Left, joint } => {
            layout::JOINT_ID_LEFT_HAND + joint.index() as u32
        }
        JointId::Hand { side: Side::Right, joint } => {
            layout::JOINT_ID_RIGHT_HAND + joint.index() as u32
        }
    }
}

/// The joint id of a layout code, `None` for a code no joint has.
pub fn joint_id_from_code(code: u32) -> Option<JointId> {
    let hand =
        |side, i: u32| HandJoint::ALL.get(i as usize).map(|&joint| JointId::Hand { side, joint });
    match code {
        c if (c as usize) < SEGMENT_COUNT => {
            Some(JointId::Body { segment: Segment::ALL[c as usize] })
        }
        c if (layout::JOINT_ID_LEFT_HAND..layout::JOINT_ID_LEFT_HAND + HAND_JOINT_COUNT as u32)
            .contains(&c) =>
        {
            hand(Side::Left, c - layout::JOINT_ID_LEFT_HAND)
        }
        c if (layout::JOINT_ID_RIGHT_HAND
            ..layout::JOINT_ID_RIGHT_HAND + HAND_JOINT_COUNT as u32)
            .contains(&c) =>
        {
            hand(Side::Right, c - layout::JOINT_ID_RIGHT_HAND)
        }
        _ => None,
    }
}

fn source_code(s: JointSource) -> u32 {
    match s {
        JointSource::Runtime => layout::SOURCE_RUNTIME,
        JointSource::Fused => layout::SOURCE_FUSED,
        JointSource::Model => layout::SOURCE_MODEL,
        JointSource::Controller => layout::SOURCE_CONTROLLER,
        JointSource::NativeHand => layout::SOURCE_NATIVE_HAND,
    }
}

fn source_from_code(c: u32) -> Option<JointSource> {
    Some(match c {
        layout::SOURCE_RUNTIME => JointSource::Runtime,
        layout::SOURCE_FUSED => JointSource::Fused,
        layout::SOURCE_MODEL => JointSource::Model,
        layout::SOURCE_CONTROLLER => JointSource::Controller,
        layout::SOURCE_NATIVE_HAND => JointSource::NativeHand,
        _ => return None,
    })
}

/// Writes `sk` into the snapshot's joints (at most [`layout::MAX_JOINTS`]) and sets
/// `skeleton_time_ns`, `joint_count` and [`layout::HAS_SKELETON`].
pub fn write_skeleton(sk: &Skeleton, d: &mut SnapshotData) {
    d.stages |= layout::HAS_SKELETON;
    d.skeleton_time_ns = sk.time.nanos();
    for (j, f) in d.joints.iter_mut().zip(&sk.joints) {
        let t = f.stage_from_joint.translation.vector;
        let q = f.stage_from_joint.rotation.coords;
        *j = Joint {
            id: joint_id_code(f.id),
            flags: flag(f.valid, layout::JOINT_VALID) | flag(f.tracked, layout::JOINT_TRACKED),
            position: [t.x, t.y, t.z],
            orientation: [q.x, q.y, q.z, q.w],
            linear_velocity: [f.linear_velocity.x, f.linear_velocity.y, f.linear_velocity.z],
            angular_velocity: [f.angular_velocity.x, f.angular_velocity.y, f.angular_velocity.z],
            position_sigma: f.position_sigma,
            rotation_sigma: f.rotation_sigma,
            source: source_code(f.source),
            _pad: 0,
            radius: f.radius,
        };
    }
    d.joint_count = sk.joints.len().min(layout::MAX_JOINTS) as u32;
}

fn flag(b: bool, f: u32) -> u32 {
    if b {
        f
    } else {
        0
    }
}

/// What [`read_skeleton`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct ReadSkeleton {
    pub skeleton: Skeleton,
    /// Joints dropped: unknown id or source, non-finite values, a zero quaternion, a duplicate.
    pub dropped: usize,
}

/// The snapshot's skeleton, `None` when it has none. Joints that do not decode are dropped and
/// counted, never trusted.
pub fn read_skeleton(d: &SnapshotData) -> Option<ReadSkeleton> {
    if !d.has_skeleton() {
        return None;
    }
    let mut joints = Vec::with_capacity(d.joints().len());
    let mut seen = [false; 3 * 0x100];
    let mut dropped = 0;
    for j in d.joints() {
        match decode(j) {
            Some(f) if !std::mem::replace(&mut seen[slot(j.id)], true) => joints.push(f),
            _ => dropped += 1,
        }
    }
    Some(ReadSkeleton {
        skeleton: Skeleton { time: Timestamp(d.skeleton_time_ns), joints },
        dropped,
    })
}

/// A unique slot per valid code (codes are < 0x300 once decoded).
fn slot(code: u32) -> usize {
    (code as usize).min(3 * 0x100 - 1)
}

fn decode(j: &Joint) -> Option<FusedJoint> {
    let id = joint_id_from_code(j.id)?;
    let source = source_from_code(j.source)?;
    let finite = j
        .position
        .iter()
        .chain(&j.orientation)
        .chain(&j.linear_velocity)
        .chain(&j.angular_velocity)
        .chain([&j.position_sigma, &j.rotation_sigma, &j.radius])
        .all(|v| v.is_finite());
    if !finite {
        return None;
    }
    let [x, y, z, w] = j.orientation;
    let q = Quaternion::new(w, x, y, z);
    if q.norm() < 0.5 {
        return None;
    }
    let segment = match id {
        JointId::Body { segment } => segment,
        JointId::Hand { side, .. } => side.hand_segment(),
    };
    Some(FusedJoint {
        id,
        segment,
        stage_from_joint: Isometry3::from_parts(
            Translation3::new(j.position[0], j.position[1], j.position[2]),
            UnitQuaternion::from_quaternion(q),
        ),
        linear_velocity: Vector3::from(j.linear_velocity),
        angular_velocity: Vector3::from(j.angular_velocity),
        position_sigma: j.position_sigma,
        rotation_sigma: j.rotation_sigma,
        valid: j.flags & layout::JOINT_VALID != 0,
        tracked: j.flags & layout::JOINT_TRACKED != 0,
        source,
        radius: j.radius,
    })
}

/// The longest a consumer extrapolates a snapshot: past this the hub is late and the pose is
/// held rather than flung along its last velocity.
pub const MAX_PREDICTION_NS: i64 = 100_000_000;

/// The horizon [`predict`] extrapolates a skeleton true at `from` to `to`: seconds, clamped to
/// ±[`MAX_PREDICTION_NS`].
pub fn prediction_dt(from: Timestamp, to: Timestamp) -> f64 {
    (to.nanos() - from.nanos()).clamp(-MAX_PREDICTION_NS, MAX_PREDICTION_NS) as f64 * 1e-9
}

/// One stage-space pose moved `dt` seconds along constant stage-frame velocities: what
/// [`predict`] does to every joint (consumers predicting only the joints they need use it too).
#[inline]
pub fn predict_pose(
    pose: &Isometry3<f64>,
    linear_velocity: &Vector3<f64>,
    angular_velocity: &Vector3<f64>,
    dt: f64,
) -> Isometry3<f64> {
    let r = rotation_of(&(angular_velocity * dt)) * pose.rotation;
    let t = pose.translation.vector + linear_velocity * dt;
    Isometry3::from_parts(Translation3::from(t), r)
}

/// The rotation of a scaled axis `v` (axis times angle, radians), as
/// [`UnitQuaternion::from_scaled_axis`] but without its square root, division and `sincos` for
/// angles up to 90° (every prediction of a frame or two): `(cos h, v sin(h) / 2h)` with
/// `h = |v| / 2`, both series in `h²` cut where the next term is below 1e-16.
#[inline]
pub fn rotation_of(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    let x = v.norm_squared() * 0.25; // h²
    if x > std::f64::consts::FRAC_PI_4 * std::f64::consts::FRAC_PI_4 {
        return UnitQuaternion::from_scaled_axis(*v);
    }
    // cos h = Σ (-x)^k / (2k)!, sin(h) / h = Σ (-x)^k / (2k + 1)!, in powers of x = h².
    const COS: [f64; 9] = [
        1.0,
        -1.0 / 2.0,
        1.0 / 24.0,
        -1.0 / 720.0,
        1.0 / 40_320.0,
        -1.0 / 3_628_800.0,
        1.0 / 479_001_600.0,
        -1.0 / 87_178_291_200.0,
        1.0 / 20_922_789_888_000.0,
    ];
    const SINC: [f64; 8] = [
        1.0,
        -1.0 / 6.0,
        1.0 / 120.0,
        -1.0 / 5_040.0,
        1.0 / 362_880.0,
        -1.0 / 39_916_800.0,
        1.0 / 6_227_020_800.0,
        -1.0 / 1_307_674_368_000.0,
    ];
    let (x2, x4) = (x * x, x * x * x * x);
    let c = series7(&COS, x, x2, x4) + COS[8] * x4 * x4;
    let s = series7(&SINC, x, x2, x4) * 0.5;
    UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(c, v.x * s, v.y * s, v.z * s))
}

/// `k[0] + k[1] x + … + k[7] x⁷` given `x²` and `x⁴`, grouped in pairs (Estrin's scheme) so the
/// multiplications do not wait on one another as Horner's chain of seven would.
#[inline]
fn series7(k: &[f64], x: f64, x2: f64, x4: f64) -> f64 {
    let low = (k[0] + k[1] * x) + (k[2] + k[3] * x) * x2;
    let high = (k[4] + k[5] * x) + (k[6] + k[7] * x) * x2;
    low + high * x4
}

/// `sk` predicted to `to` (host ns) at constant stage-frame velocities, the horizon clamped to
/// ±[`MAX_PREDICTION_NS`]. Velocities, flags and uncertainties are carried unchanged.
pub fn predict(sk: &Skeleton, to: Timestamp) -> Skeleton {
    let dt = prediction_dt(sk.time, to);
    let joints = sk
        .joints
        .iter()
        .map(|j| FusedJoint {
            stage_from_joint: predict_pose(
                &j.stage_from_joint,
                &j.linear_velocity,
                &j.angular_velocity,
                dt,
            ),
            ..*j
        })
        .collect();
    Skeleton { time: Timestamp(sk.time.nanos() + (dt * 1e9).round() as i64), joints }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_of_a_scaled_axis_matches_nalgebras_to_rounding() {
        let mut state = 7u64;
        let mut rnd = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        };
        let mut worst: f64 = 0.0;
        for i in 0..20_000 {
            let axis = Vector3::new(rnd(), rnd(), rnd());
            if axis.norm() < 1e-3 {
                continue;
            }
            // Angles from nothing through the series' limit (π/2) to a full turn and beyond.
            let angle = match i % 4 {
                0 => rnd().abs() * 1e-6,
                1 => rnd().abs() * 0.2,
                2 => std::f64::consts::FRAC_PI_2 * (1.0 + 0.02 * rnd()),
                _ => rnd() * 7.0,
            };
            let v = axis.normalize() * angle;
            let (a, b) = (rotation_of(&v), UnitQuaternion::from_scaled_axis(v));
            let d = (a.coords - b.coords).amax();
            worst = worst.max(d);
            assert!((a.coords.norm() - 1.0).abs() < 1e-15, "{v:?}: not unit");
        }
        assert!(worst < 1e-15, "worst difference {worst}");
    }

    fn joint(id: JointId, x: f64) -> FusedJoint {
        FusedJoint {
            id,
            segment: match id {
                JointId::Body { segment } => segment,
                JointId::Hand { side, .. } => side.hand_segment(),
            },
            stage_from_joint: Isometry3::from_parts(
                Translation3::new(x, 1.0, -2.0),
                UnitQuaternion::from_euler_angles(0.1, x, 0.3),
            ),
            linear_velocity: Vector3::new(1.0, 0.0, 0.0),
            angular_velocity: Vector3::new(0.0, 2.0, 0.0),
            position_sigma: 0.01,
            rotation_sigma: 0.02,
            valid: true,
            tracked: x > 0.5,
            source: JointSource::Fused,
            radius: 0.005,
        }
    }

    fn full() -> Skeleton {
        let mut joints: Vec<FusedJoint> = Segment::ALL
            .iter()
            .enumerate()
            .map(|(i, &segment)| joint(JointId::Body { segment }, i as f64 * 0.1))
            .collect();
        for side in Side::BOTH {
            for joint_ in HandJoint::ALL {
                joints.push(joint(JointId::Hand { side, joint: joint_ }, 0.7));
            }
        }
        Skeleton { time: Timestamp(5_000_000_000), joints }
    }

    fn native_hand() -> NativeHand {
        NativeHand {
            side: HandSide::Right,
            time_ns: 7,
            joints: (0..NATIVE_HAND_JOINTS)
                .map(|i| crate::control::NativeHandJoint {
                    position: [i as f64 * 0.01, 1.0, -0.3],
                    orientation: [0.0, 0.6, 0.0, 0.8],
                    radius: 0.01,
                    flags: if i == 5 { layout::JOINT_VALID } else { 3 },
                })
                .collect(),
        }
    }

    /// A body as a consumer would push it: `sk` located through `set`'s joints, the left
    /// elbow's joint invalid (identity pose, no flags).
    fn native_body(sk: &Skeleton, set: crate::BodyJointSet) -> NativeBody {
        use xrfusion_engine::skeleton::joint_sets::locate_body;
        let mut locs = Vec::new();
        assert!(locate_body(Some(sk), engine_set(set), &mut locs));
        let elbow = engine_set(set)
            .joints()
            .iter()
            .position(|d| d.source == JointSourceRef::Segment(Segment::LeftLowerArm))
            .unwrap();
        let joints = locs
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let q = l.pose.rotation.coords;
                let valid = i != elbow;
                crate::NativeBodyJoint {
                    position: if valid { l.pose.translation.vector.into() } else { [0.0; 3] },
                    orientation: if valid { [q.x, q.y, q.z, q.w] } else { [0.0, 0.0, 0.0, 1.0] },
                    flags: match (valid, l.position_tracked) {
                        (false, _) => 0,
                        (true, false) => layout::JOINT_VALID,
                        (true, true) => layout::JOINT_VALID | layout::JOINT_TRACKED,
                    },
                }
            })
            .collect();
        NativeBody { set, time_ns: 11, joints }
    }

    /// Every body set's joints go back to the segments they were located from (frames
    /// included), with the runtime's tracked flags; the invalid elbow is left out, and bodies
    /// with a wrong joint count, a NaN or a bad quaternion are refused whole.
    #[test]
    fn a_native_body_becomes_segment_poses_and_bad_ones_are_refused() {
        use crate::BodyJointSet as B;
        let sk = full();
        for set in [B::FbBody, B::MetaFullBody, B::HtcBody, B::BdBody] {
            let s = native_body_sample(&native_body(&sk, set), 13).unwrap();
            assert_eq!((s.time, s.arrival), (Timestamp(11), Timestamp(13)));
            let mapped = |seg: Segment| {
                engine_set(set).joints().iter().any(|d| match d.source {
                    JointSourceRef::Segment(s) => s == seg,
                    JointSourceRef::Hand(side, HandJoint::Wrist) => side.hand_segment() == seg,
                    _ => false,
                })
            };
            for seg in Segment::ALL {
                let got = s.joints[seg.index()];
                if !mapped(seg) {
                    // The FB set has no legs.
                    assert!(got.is_none() && set == B::FbBody, "{set:?} {seg:?}");
                    continue;
                }
                if seg == Segment::LeftLowerArm {
                    assert!(got.is_none(), "{set:?}: the invalid elbow");
                    continue;
                }
                let j = got.unwrap_or_else(|| panic!("{set:?}: {seg:?} missing"));
                let want = match sk.body(seg) {
                    // The FB/META hands come from the wrist joint, the hand joints' flags.
                    Some(w)
                        if matches!(set, B::FbBody | B::MetaFullBody)
                            && matches!(seg, Segment::LeftHand | Segment::RightHand) =>
                    {
                        let side = if seg == Segment::LeftHand { Side::Left } else { Side::Right };
                        let wrist = sk.hand(side, HandJoint::Wrist).unwrap();
                        let mut w = *w;
                        w.tracked = wrist.tracked;
                        w.stage_from_joint = wrist.stage_from_joint
                            * Isometry3::from_parts(
                                Translation3::identity(),
                                hand_segment_from_xr_wrist(side).inverse(),
                            );
                        w
                    }
                    w => *w.unwrap(),
                };
                let d = j.stage_from_segment.inverse() * want.stage_from_joint;
                assert!(
                    d.translation.vector.norm() < 1e-12 && d.rotation.angle() < 1e-9,
                    "{seg:?}"
                );
                assert_eq!(j.tracked, want.tracked, "{set:?} {seg:?}");
            }
            let m = crate::Message::BodyJoints { body: native_body(&sk, set) };
            let back: crate::Message =
                serde_json::from_slice(&serde_json::to_vec(&m).unwrap()).unwrap();
            let crate::Message::BodyJoints { body } = back else { panic!("{back:?}") };
            assert_eq!((body.set, body.joints.len()), (set, engine_set(set).count()));
            assert!(native_body_sample(&body, 0).is_ok());
        }
        type Corrupt = fn(&mut NativeBody);
        let cases: [(Corrupt, HandRejection); 6] = [
            (|b| b.joints.truncate(69), HandRejection::JointCount),
            (|b| b.set = B::HtcBody, HandRejection::JointCount),
            (|b| b.joints[4].position[1] = f64::INFINITY, HandRejection::NonFinite),
            (|b| b.joints[8].orientation[3] = f64::NAN, HandRejection::NonFinite),
            (|b| b.joints[0].orientation = [0.0; 4], HandRejection::BadRotation),
            (|b| b.joints[9].orientation = [0.0, 0.0, 0.5, 0.5], HandRejection::BadRotation),
        ];
        for (corrupt, why) in cases {
            let mut b = native_body(&sk, B::FbBody);
            corrupt(&mut b);
            assert_eq!(validate_native_body(&b), Err(why));
            assert_eq!(native_body_sample(&b, 0).map(|_| ()), Err(why));
        }
    }

    #[test]
    fn a_native_hand_becomes_an_engine_sample_and_bad_ones_are_refused() {
        let s = native_hand_sample(&native_hand(), 9).unwrap();
        assert_eq!((s.side, s.time, s.arrival), (Side::Right, Timestamp(7), Timestamp(9)));
        assert!(s.joints.iter().all(|j| j.valid));
        assert_eq!(s.joints.iter().filter(|j| j.tracked).count(), NATIVE_HAND_JOINTS - 1);
        assert!((s.joints[3].stage_from_joint.translation.vector.x - 0.03).abs() < 1e-12);
        // The JSON a consumer sends decodes back to the same hand.
        let m = crate::Message::HandJoints { hand: native_hand() };
        let back: crate::Message =
            serde_json::from_slice(&serde_json::to_vec(&m).unwrap()).unwrap();
        assert_eq!(back, m);
        type Corrupt = fn(&mut NativeHand);
        let cases: [(Corrupt, HandRejection); 6] = [
            (|h| h.joints.truncate(25), HandRejection::JointCount),
            (|h| h.joints.push(h.joints[0]), HandRejection::JointCount),
            (|h| h.joints[4].position[2] = f64::NAN, HandRejection::NonFinite),
            (|h| h.joints[25].radius = -0.01, HandRejection::NonFinite),
            (|h| h.joints[0].orientation = [0.0; 4], HandRejection::BadRotation),
            (|h| h.joints[9].orientation = [0.0, 0.0, 0.0, 1.5], HandRejection::BadRotation),
        ];
        for (corrupt, why) in cases {
            let mut h = native_hand();
            corrupt(&mut h);
            assert_eq!(native_hand_sample(&h, 0), Err(why));
            assert_eq!(validate_native_hand(&h), Err(why));
        }
        // A flag without VALID is never tracked.
        let mut h = native_hand();
        h.joints[2].flags = layout::JOINT_TRACKED;
        let s = native_hand_sample(&h, 0).unwrap();
        assert!(!s.joints[2].valid && !s.joints[2].tracked);
    }

    #[test]
    fn every_joint_id_round_trips_and_other_codes_are_refused() {
        let sk = full();
        assert_eq!(sk.joints.len(), SEGMENT_COUNT + 2 * HAND_JOINT_COUNT);
        for j in &sk.joints {
            assert_eq!(joint_id_from_code(joint_id_code(j.id)), Some(j.id));
        }
        for bad in [SEGMENT_COUNT as u32, 0xff, 0x100 + 26, 0x200 + 26, 0x300, u32::MAX] {
            assert_eq!(joint_id_from_code(bad), None, "{bad:#x}");
        }
    }

    #[test]
    fn a_full_skeleton_with_hands_round_trips_through_the_layout() {
        let sk = full();
        let mut d: SnapshotData = bytemuck::Zeroable::zeroed();
        write_skeleton(&sk, &mut d);
        let back = read_skeleton(&d).unwrap();
        assert_eq!(back.dropped, 0);
        assert_eq!(back.skeleton.time, sk.time);
        assert_eq!(back.skeleton.joints.len(), sk.joints.len());
        for (a, b) in sk.joints.iter().zip(&back.skeleton.joints) {
            assert_eq!(a.id, b.id);
            assert_eq!(
                (a.valid, a.tracked, a.source, a.radius),
                (b.valid, b.tracked, b.source, b.radius)
            );
            assert!(
                (a.stage_from_joint.translation.vector - b.stage_from_joint.translation.vector)
                    .norm()
                    < 1e-12
            );
            assert!(a.stage_from_joint.rotation.angle_to(&b.stage_from_joint.rotation) < 1e-9);
        }
    }

    #[test]
    fn corrupt_joints_are_dropped_and_counted() {
        let mut d: SnapshotData = bytemuck::Zeroable::zeroed();
        write_skeleton(&full(), &mut d);
        d.joints[0].position[1] = f64::NAN;
        d.joints[1].id = 0xdead;
        d.joints[2].orientation = [0.0; 4];
        d.joints[3].source = 99;
        d.joints[4].id = d.joints[5].id;
        let back = read_skeleton(&d).unwrap();
        assert_eq!(back.dropped, 5);
        assert_eq!(back.skeleton.joints.len(), SEGMENT_COUNT + 2 * HAND_JOINT_COUNT - 5);
        let empty: SnapshotData = bytemuck::Zeroable::zeroed();
        assert!(read_skeleton(&empty).is_none());
    }

    #[test]
    fn prediction_follows_the_velocities_and_stops_at_the_horizon() {
        let sk = full();
        let j = &sk.joints[3];
        let p = predict(&sk, Timestamp(sk.time.nanos() + 20_000_000));
        let q = &p.joints[3];
        let moved = q.stage_from_joint.translation.vector - j.stage_from_joint.translation.vector;
        assert!((moved - Vector3::new(0.02, 0.0, 0.0)).norm() < 1e-9, "{moved:?}");
        assert!(
            (j.stage_from_joint.rotation.angle_to(&q.stage_from_joint.rotation) - 0.04).abs()
                < 1e-9
        );
        let far = predict(&sk, Timestamp(sk.time.nanos() + 10_000_000_000));
        let moved = far.joints[3].stage_from_joint.translation.vector
            - j.stage_from_joint.translation.vector;
        assert!((moved.x - 0.1).abs() < 1e-9, "clamped to 100 ms: {moved:?}");
        assert_eq!(far.time.nanos(), sk.time.nanos() + MAX_PREDICTION_NS);
    }
}
