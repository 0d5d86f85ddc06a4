//! Filling the emulated extensions' joint arrays from the fused skeleton (safe code: the ABI
//! module turns the app's pointers into slices and calls these).
//!
//! The `_at` functions read a snapshot's joints at the query's time ([`JointsAt`]: each set
//! located once per snapshot, only its joints predicted per query); the others take a skeleton
//! already predicted to the query's time. Both are in stage space (metres); each pose is moved
//! into the app's base space with `base_from_stage` (from `xrLocateSpace(stage, base)` at the
//! same time), velocities rotated with it (the base space's own motion is not added). Mapping
//! from the skeleton and the flags come from [`xrfusion_engine::skeleton::joint_sets`]: while a
//! set is active every joint has both VALID bits and TRACKED only where the fused joint is
//! tracked; while inactive every flag is clear.

use std::sync::OnceLock;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use openxr_sys as sys;
#[allow(unused_imports)]
use sys::Handle as _;
use xrfusion_engine::motion::{Segment, SEGMENT_COUNT};
use xrfusion_engine::pipeline::{FusedJoint, JointId, JointSource, Skeleton};
use xrfusion_engine::skeleton::joint_sets::{JointLocation, JointSet};
use xrfusion_engine::skeleton::{
    hand_segment_from_xr_wrist, relaxed_hand, BodyTemplate, HandJoint, Side, HAND_JOINT_COUNT,
    HAND_JOINT_RADII_M, TEMPLATE_EYE_HEIGHT_M,
};
use xrfusion_engine::time::Timestamp;

use crate::convert::{vec_to_xr, IDENTITY};
use crate::prepared::{JointsAt, Output, Prepared};

#[inline]
fn flags(l: &JointLocation) -> sys::SpaceLocationFlags {
    sys::SpaceLocationFlags::from_raw(l.location_flags())
}

/// Runs `f` on an already predicted skeleton as a query at its own time (no further
/// prediction).
fn at_own_time<R>(sk: Option<&Skeleton>, f: impl FnOnce(Option<&mut JointsAt>) -> R) -> R {
    match sk {
        Some(sk) => {
            let mut p = Prepared::default();
            f(Some(&mut JointsAt::new(sk, &mut p, sk.time.nanos())))
        }
        None => f(None),
    }
}

/// What a hand query found.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct HandResult {
    pub active: bool,
    /// XR_EXT_hand_tracking_data_source's source of the data (meaningful when active).
    pub data_source: sys::HandTrackingDataSourceEXT,
}

/// Fills one hand (26 joints, and the velocities if given) from a snapshot's joints at the
/// query's time. `joints = None` or a missing base space gives an inactive hand. `allowed` is
/// the data-source filter: a hand whose source is not among them is reported inactive.
pub fn fill_hand_at(
    joints: Option<&mut JointsAt>,
    side: Side,
    base_from_stage: Option<&Isometry3<f64>>,
    allowed: Option<&[i32]>,
    out: &mut [sys::HandJointLocationEXT],
    mut vel: Option<&mut [sys::HandJointVelocityEXT]>,
) -> HandResult {
    debug_assert_eq!(out.len(), HAND_JOINT_COUNT);
    let joints = if base_from_stage.is_some() { joints } else { None };
    let b = base_from_stage.copied().unwrap_or_else(Isometry3::identity);
    let mut active = false;
    // A hand modelled from a held controller is "controller" data; anything else is the fused,
    // unobstructed hand.
    let mut source = sys::HandTrackingDataSourceEXT::UNOBSTRUCTED;
    if let Some(j) = joints {
        if let Some(wrist) = j.hand_source(side) {
            if wrist == JointSource::Controller {
                source = sys::HandTrackingDataSourceEXT::CONTROLLER;
            }
            active = allowed.is_none_or(|a| a.contains(&source.into_raw()));
        }
        let mut poses = [IDENTITY; HAND_JOINT_COUNT];
        let located = if active { j.locate_in(Output::Hand(side), &b, &mut poses) } else { None };
        if let Some(locs) = located {
            for ((o, l), pose) in out.iter_mut().zip(locs).zip(poses) {
                *o = sys::HandJointLocationEXT {
                    location_flags: flags(l),
                    pose,
                    radius: l.radius as f32,
                };
            }
            if let Some(vel) = vel.as_deref_mut() {
                for (v, l) in vel.iter_mut().zip(locs) {
                    *v = if l.velocity_valid {
                        sys::HandJointVelocityEXT {
                            velocity_flags: sys::SpaceVelocityFlags::LINEAR_VALID
                                | sys::SpaceVelocityFlags::ANGULAR_VALID,
                            linear_velocity: vec_to_xr(&(b.rotation * l.linear_velocity)),
                            angular_velocity: vec_to_xr(&(b.rotation * l.angular_velocity)),
                        }
                    } else {
                        NO_VELOCITY
                    };
                }
            }
        }
    }
    if !active {
        out.fill(sys::HandJointLocationEXT {
            location_flags: sys::SpaceLocationFlags::EMPTY,
            pose: IDENTITY,
            radius: 0.0,
        });
        if let Some(v) = vel {
            v.fill(NO_VELOCITY);
        }
    }
    HandResult { active, data_source: source }
}

const NO_VELOCITY: sys::HandJointVelocityEXT = sys::HandJointVelocityEXT {
    velocity_flags: sys::SpaceVelocityFlags::EMPTY,
    linear_velocity: sys::Vector3f { x: 0.0, y: 0.0, z: 0.0 },
    angular_velocity: sys::Vector3f { x: 0.0, y: 0.0, z: 0.0 },
};

/// Hands each of the first `count` joints of a body set (or the inactive placeholder) to `put`
/// in order, from the snapshot's joints at the query's time. Returns `(active, all joints
/// tracked)`.
fn body_at(
    joints: Option<&mut JointsAt>,
    set: JointSet,
    count: usize,
    base_from_stage: Option<&Isometry3<f64>>,
    mut put: impl FnMut(usize, sys::SpaceLocationFlags, sys::Posef),
) -> (bool, bool) {
    let joints = if base_from_stage.is_some() { joints } else { None };
    let b = base_from_stage.copied().unwrap_or_else(Isometry3::identity);
    let mut poses = [IDENTITY; MAX_BODY_JOINTS];
    let poses = poses.get_mut(..count);
    let mut all_tracked = true;
    let mut active = false;
    if let (Some(j), Some(poses)) = (joints, poses) {
        if let Some(locs) = j.locate_in(Output::Body(set), &b, poses) {
            active = true;
            for (i, (l, p)) in locs.iter().zip(&*poses).enumerate() {
                all_tracked &= l.orientation_tracked && l.position_tracked;
                put(i, flags(l), *p);
            }
        }
    }
    if !active {
        for i in 0..count {
            put(i, sys::SpaceLocationFlags::EMPTY, IDENTITY);
        }
    }
    (active, active && all_tracked)
}

/// The most joints a body set has (META's full body).
const MAX_BODY_JOINTS: usize = xrfusion_engine::skeleton::joint_sets::META_FULL_BODY_JOINT_COUNT;

/// XR_FB_body_tracking / XR_META_body_tracking_full_body from a snapshot's joints at the
/// query's time. Returns `active`.
pub fn fill_fb_at(
    joints: Option<&mut JointsAt>,
    set: JointSet,
    base_from_stage: Option<&Isometry3<f64>>,
    out: &mut [sys::BodyJointLocationFB],
) -> bool {
    body_at(joints, set, out.len(), base_from_stage, |i, f, p| {
        out[i] = sys::BodyJointLocationFB { location_flags: f, pose: p };
    })
    .0
}

/// [`fill_fb_at`] for a runtime's own answer: `out` is written only when the fused body is
/// active, so the runtime's joints stand otherwise.
pub fn fill_fb_if_active_at(
    joints: Option<&mut JointsAt>,
    set: JointSet,
    base_from_stage: Option<&Isometry3<f64>>,
    out: &mut [sys::BodyJointLocationFB],
) -> bool {
    // An active joint is always valid: only an inactive body puts empty flags.
    body_at(joints, set, out.len(), base_from_stage, |i, f, p| {
        if f != sys::SpaceLocationFlags::EMPTY {
            out[i] = sys::BodyJointLocationFB { location_flags: f, pose: p };
        }
    })
    .0
}

/// XR_HTC_body_tracking from a snapshot's joints at the query's time: returns `(active,
/// combined flags, confidence)`.
pub fn fill_htc_at(
    joints: Option<&mut JointsAt>,
    base_from_stage: Option<&Isometry3<f64>>,
    out: &mut [sys::BodyJointLocationHTC],
) -> (bool, sys::SpaceLocationFlags, sys::BodyJointConfidenceHTC) {
    let mut combined = 0u64;
    let (active, all_tracked) =
        body_at(joints, JointSet::HtcBody, out.len(), base_from_stage, |i, f, p| {
            combined |= f.into_raw();
            out[i] = sys::BodyJointLocationHTC { location_flags: f, pose: p };
        });
    let confidence = match (active, all_tracked) {
        (false, _) => sys::BodyJointConfidenceHTC::NONE,
        (true, false) => sys::BodyJointConfidenceHTC::LOW,
        (true, true) => sys::BodyJointConfidenceHTC::HIGH,
    };
    (active, sys::SpaceLocationFlags::from_raw(combined), confidence)
}

/// XR_BD_body_tracking (16 or 24 joints) from a snapshot's joints at the query's time:
/// returns `allJointPosesTracked`.
pub fn fill_bd_at(
    joints: Option<&mut JointsAt>,
    base_from_stage: Option<&Isometry3<f64>>,
    out: &mut [sys::BodyJointLocationBD],
) -> bool {
    body_at(joints, JointSet::BdBody, out.len(), base_from_stage, |i, f, p| {
        out[i] = sys::BodyJointLocationBD { location_flags: f, pose: p };
    })
    .1
}

/// Parent of each XrFullBodyJointMETA joint (the first 70 are XrBodyJointFB's); -1 = none.
pub fn fb_parent(joint: usize) -> i32 {
    const HIPS: i32 = 1;
    const CHEST: i32 = 5;
    match joint {
        0 => -1,
        1 => 0,
        2..=7 => joint as i32 - 1,
        8 | 13 => CHEST,
        9..=12 | 14..=17 => joint as i32 - 1,
        18..=69 => {
            // 26 hand joints per side, XrHandJointEXT order: palm, wrist, 4 thumb, 4 x 5 fingers.
            let (first, forearm) = if joint < 44 { (18, 11) } else { (44, 16) };
            let h = joint - first;
            let wrist = (first + 1) as i32;
            match h {
                0 => wrist,
                1 => forearm,
                2 | 6 | 11 | 16 | 21 => wrist,
                _ => joint as i32 - 1,
            }
        }
        70 | 77 => HIPS,
        71..=76 | 78..=83 => joint as i32 - 1,
        _ => -1,
    }
}

/// The chain whose bone lengths give the user's standing height: head down the spine to the
/// hips, then one leg to the ankle (each segment's bone runs from its parent's joint to its own).
const HEIGHT_CHAIN: [Segment; 5] =
    [Segment::Head, Segment::Neck, Segment::UpperChest, Segment::Chest, Segment::Spine];
const LEG_CHAINS: [[Segment; 3]; 2] = [
    [Segment::LeftUpperLeg, Segment::LeftLowerLeg, Segment::LeftFoot],
    [Segment::RightUpperLeg, Segment::RightLowerLeg, Segment::RightFoot],
];

/// The standing eye height (m) of the user behind `sk`, from its proportions rather than its
/// posture: the length of the head-to-ankle chain of the fused joints (averaged over both legs),
/// times the template's eye height over the same chain. A crouching or seated user keeps their
/// height, so the skeleton an app reads does not shrink with them. `None` without a body.
pub fn standing_eye_height(sk: Option<&Skeleton>) -> Option<f64> {
    let sk = sk?;
    eye_height_from(|s| sk.body(s).map(|j| j.stage_from_joint.translation.vector))
}

/// [`standing_eye_height`] of a snapshot's joints at the query's time.
pub fn standing_eye_height_at(joints: Option<&JointsAt>) -> Option<f64> {
    let j = joints?;
    eye_height_from(|s| j.body_position(s))
}

/// [`standing_eye_height`] given each body segment's joint position.
fn eye_height_from(pos: impl Fn(Segment) -> Option<Vector3<f64>>) -> Option<f64> {
    let fused = chain_length(|s| Some((pos(s)? - pos(s.parent()?)?).norm()))?;
    let h = fused / template_chain_length()? * TEMPLATE_EYE_HEIGHT_M;
    h.is_finite().then_some(h)
}

/// The template's head-to-ankle length (its bone vectors run from each parent's joint to the
/// segment's own), computed once.
fn template_chain_length() -> Option<f64> {
    static LENGTH: OnceLock<Option<f64>> = OnceLock::new();
    *LENGTH.get_or_init(|| {
        let t = BodyTemplate::scaled(TEMPLATE_EYE_HEIGHT_M);
        chain_length(|s| Some(t.bones[s.index()].norm()))
    })
}

/// The head-to-ankle length given each segment's bone length: the spine plus the mean of the
/// two legs. `None` if a bone is missing.
fn chain_length(bone: impl Fn(Segment) -> Option<f64>) -> Option<f64> {
    let spine: f64 = HEIGHT_CHAIN.iter().map(|s| bone(*s)).sum::<Option<f64>>()?;
    let legs: f64 = LEG_CHAINS
        .iter()
        .map(|leg| leg.iter().map(|s| bone(*s)).sum::<Option<f64>>())
        .sum::<Option<f64>>()?;
    Some(spine + legs / 2.0)
}

/// How much the estimated standing eye height must move before the skeleton an app reads is
/// replaced (a new generation): the fused bones are re-learnt continuously, and apps that
/// rebuild their avatar on every change should not do so for millimetres.
pub const PROPORTIONS_STEP_M: f64 = 0.02;

/// The skeleton a body tracker hands out: the T-pose's scale and its generation, reported as
/// XR_FB_body_tracking's `skeletonChangedCount` and XR_HTC_body_tracking's
/// `skeletonGenerationId`. The generation changes only when the user's standing eye height
/// moves by more than [`PROPORTIONS_STEP_M`] from the one last handed out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Proportions {
    pub eye_height_m: f64,
    pub generation: u32,
}

impl Default for Proportions {
    fn default() -> Self {
        Proportions { eye_height_m: TEMPLATE_EYE_HEIGHT_M, generation: 1 }
    }
}

impl Proportions {
    /// Takes in the proportions of `sk` (if it has a body) and returns the current ones.
    pub fn observe(&mut self, sk: Option<&Skeleton>) -> Proportions {
        self.observe_height(standing_eye_height(sk))
    }

    /// Takes in a standing eye height ([`standing_eye_height`], if there is a body) and
    /// returns the current proportions.
    pub fn observe_height(&mut self, height: Option<f64>) -> Proportions {
        if let Some(h) = height {
            if (h - self.eye_height_m).abs() > PROPORTIONS_STEP_M {
                self.eye_height_m = h;
                // Never 0: HTC's generation 0 is what an app passes before it has one.
                self.generation = self.generation.checked_add(1).unwrap_or(1);
            }
        }
        *self
    }
}

/// The body template (scaled to `eye_height_m`) in T-pose as a skeleton, standing at the stage
/// origin on the floor, facing -Z (the extensions' T-pose: +Y up, +X to the body's right), arms
/// straight out, hands relaxed. Every joint valid, none tracked.
pub fn t_pose(eye_height_m: f64) -> Skeleton {
    let t = BodyTemplate::scaled(eye_height_m);
    // The template's body frame faces +Z with +X to its left: a half turn puts it facing -Z.
    let stage_from_body = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI),
    );
    let mut pos = [Vector3::zeros(); SEGMENT_COUNT];
    for seg in Segment::ALL {
        let b = t.bones[seg.index()];
        // Forearms and hands hang down in the template: straighten them along the upper arm.
        let bone = match seg {
            Segment::LeftLowerArm | Segment::LeftHand => Vector3::new(b.norm(), 0.0, 0.0),
            Segment::RightLowerArm | Segment::RightHand => Vector3::new(-b.norm(), 0.0, 0.0),
            _ => b,
        };
        pos[seg.index()] = seg.parent().map_or(Vector3::zeros(), |p| pos[p.index()]) + bone;
    }
    let joint = |id: JointId, segment: Segment, pose: Isometry3<f64>, radius: f64| FusedJoint {
        id,
        segment,
        stage_from_joint: pose,
        linear_velocity: Vector3::zeros(),
        angular_velocity: Vector3::zeros(),
        position_sigma: 0.0,
        rotation_sigma: 0.0,
        valid: true,
        tracked: false,
        source: JointSource::Model,
        radius,
    };
    let mut joints: Vec<FusedJoint> = Segment::ALL
        .iter()
        .map(|&segment| {
            let p = Isometry3::from_parts(
                Translation3::from(pos[segment.index()]),
                UnitQuaternion::identity(),
            );
            joint(JointId::Body { segment }, segment, stage_from_body * p, 0.0)
        })
        .collect();
    for side in Side::BOTH {
        let seg = side.hand_segment();
        let wrist = stage_from_body
            * Isometry3::from_parts(
                Translation3::from(pos[seg.index()]),
                hand_segment_from_xr_wrist(side),
            );
        let local = relaxed_hand(side, t.scale);
        for j in HandJoint::ALL {
            joints.push(joint(
                JointId::Hand { side, joint: j },
                seg,
                wrist * local[j.index()],
                HAND_JOINT_RADII_M[j.index()] * t.scale,
            ));
        }
    }
    Skeleton { time: Timestamp(0), joints }
}

/// The joints of `set` for `xrGetBodySkeletonFB`: the T-pose of the template scaled to the
/// user's standing eye height (the tracker's current [`Proportions`]), at the stage origin.
pub fn fill_fb_skeleton(eye_height_m: f64, set: JointSet, out: &mut [sys::BodySkeletonJointFB]) {
    let id = Isometry3::identity();
    let tp = t_pose(eye_height_m);
    at_own_time(Some(&tp), |j| {
        body_at(j, set, out.len(), Some(&id), |i, _, p| {
            out[i] =
                sys::BodySkeletonJointFB { joint: i as i32, parent_joint: fb_parent(i), pose: p };
        })
    });
}

/// The joints for `xrGetBodySkeletonHTC`: the T-pose scaled to the user's standing eye height
/// (the tracker's current [`Proportions`]) at the stage origin, in the base space.
pub fn fill_htc_skeleton(
    eye_height_m: f64,
    base_from_stage: Option<&Isometry3<f64>>,
    out: &mut [sys::BodySkeletonJointHTC],
) {
    let tp = t_pose(eye_height_m);
    at_own_time(Some(&tp), |j| {
        body_at(j, JointSet::HtcBody, out.len(), base_from_stage, |i, _, p| {
            out[i] = sys::BodySkeletonJointHTC { pose: p };
        })
    });
}

/// The runtime's own located joints (`located`, in the query's base space, as its
/// `xrLocateHandJointsEXT` returned them) as the hub's native hand in stage space, true at
/// `host_ns`. A joint without both VALID bits (or with an unusable pose) goes as invalid at the
/// identity, so the hand as a whole still validates.
pub fn native_hand(
    side: Side,
    host_ns: i64,
    base_from_stage: &Isometry3<f64>,
    located: &[sys::HandJointLocationEXT],
) -> xrfusion_ipc::NativeHand {
    use xrfusion_ipc::layout::{JOINT_TRACKED, JOINT_VALID};
    let valid =
        sys::SpaceLocationFlags::ORIENTATION_VALID | sys::SpaceLocationFlags::POSITION_VALID;
    let tracked =
        sys::SpaceLocationFlags::ORIENTATION_TRACKED | sys::SpaceLocationFlags::POSITION_TRACKED;
    let stage_from_base = base_from_stage.inverse();
    let joints = located
        .iter()
        .map(|l| {
            let pose = crate::convert::pose_from_xr(&l.pose)
                .filter(|_| l.location_flags.contains(valid) && l.radius.is_finite());
            let Some(p) = pose else {
                return xrfusion_ipc::NativeHandJoint {
                    position: [0.0; 3],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                    radius: 0.0,
                    flags: 0,
                };
            };
            let p = stage_from_base * p;
            let q = p.rotation.quaternion();
            let mut flags = JOINT_VALID;
            if l.location_flags.contains(tracked) {
                flags |= JOINT_TRACKED;
            }
            xrfusion_ipc::NativeHandJoint {
                position: p.translation.vector.into(),
                orientation: [q.i, q.j, q.k, q.w],
                radius: (l.radius as f64).max(0.0),
                flags,
            }
        })
        .collect();
    let side = match side {
        Side::Left => xrfusion_ipc::HandSide::Left,
        Side::Right => xrfusion_ipc::HandSide::Right,
    };
    xrfusion_ipc::NativeHand { side, time_ns: host_ns, joints }
}

/// A located native body as the hub's [`xrfusion_ipc::NativeBody`]: every joint of `set` moved
/// from the query's base space into the layer's STAGE (`base_from_stage`); a joint without both
/// VALID bits (or with a non-finite pose) carries the identity and no flags, a joint with both
/// TRACKED bits is marked tracked. `located` holds `(flags, pose)` in the set's order.
pub fn native_body(
    set: xrfusion_ipc::BodyJointSet,
    host_ns: i64,
    base_from_stage: &Isometry3<f64>,
    located: impl Iterator<Item = (sys::SpaceLocationFlags, sys::Posef)>,
) -> xrfusion_ipc::NativeBody {
    use xrfusion_ipc::layout::{JOINT_TRACKED, JOINT_VALID};
    let valid =
        sys::SpaceLocationFlags::ORIENTATION_VALID | sys::SpaceLocationFlags::POSITION_VALID;
    let tracked =
        sys::SpaceLocationFlags::ORIENTATION_TRACKED | sys::SpaceLocationFlags::POSITION_TRACKED;
    let stage_from_base = base_from_stage.inverse();
    let joints = located
        .map(|(f, pose)| {
            let Some(p) = crate::convert::pose_from_xr(&pose).filter(|_| f.contains(valid)) else {
                return xrfusion_ipc::NativeBodyJoint {
                    position: [0.0; 3],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                    flags: 0,
                };
            };
            let p = stage_from_base * p;
            let q = p.rotation.quaternion();
            let flags = if f.contains(tracked) { JOINT_VALID | JOINT_TRACKED } else { JOINT_VALID };
            xrfusion_ipc::NativeBodyJoint {
                position: p.translation.vector.into(),
                orientation: [q.i, q.j, q.k, q.w],
                flags,
            }
        })
        .collect();
    xrfusion_ipc::NativeBody { set, time_ns: host_ns, joints }
}

/// Whether the hub's body is a measured one, worth answering a native body query with: its
/// hips are valid and were observed recently (tracked) by some sensor, the runtime's own body
/// included. A body of head and controllers only (the hips the template's guess) is not.
pub fn has_measured_body(sk: &Skeleton) -> bool {
    sk.body(xrfusion_engine::motion::Segment::Hips)
        .is_some_and(|h| h.valid && h.tracked && h.source == JointSource::Fused)
}

/// Whether the skeleton's `side` hand comes from a fresh native hand (every joint present,
/// valid, with a radius, the wrist's source [`JointSource::NativeHand`]): then the layer
/// answers the app's native query with it; otherwise the runtime's answer stands.
pub fn has_native_hand(sk: &Skeleton, side: Side) -> bool {
    let mut n = 0;
    for j in &sk.joints {
        if let JointId::Hand { side: s, joint } = j.id {
            if s == side {
                if !j.valid || j.radius <= 0.0 {
                    return false;
                }
                if joint == HandJoint::Wrist && j.source != JointSource::NativeHand {
                    return false;
                }
                n += 1;
            }
        }
    }
    n == HAND_JOINT_COUNT
}

/// Which hand a `XrHandEXT` names.
pub fn side_of(hand: sys::HandEXT) -> Option<Side> {
    match hand {
        sys::HandEXT::LEFT => Some(Side::Left),
        sys::HandEXT::RIGHT => Some(Side::Right),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(j: &sys::BodySkeletonJointFB) -> Vector3<f64> {
        Vector3::new(j.pose.position.x as f64, j.pose.position.y as f64, j.pose.position.z as f64)
    }

    #[test]
    fn the_skeleton_is_a_t_pose_facing_minus_z_scaled_to_the_user() {
        let mut out =
            vec![sys::BodySkeletonJointFB { joint: 0, parent_joint: 0, pose: IDENTITY }; 84];
        fill_fb_skeleton(TEMPLATE_EYE_HEIGHT_M, JointSet::MetaFullBody, &mut out);
        // FB indices: 7 HEAD, 10/15 LEFT/RIGHT_ARM_UPPER, 19/45 LEFT/RIGHT_HAND_WRIST,
        // 73/80 LEFT/RIGHT_FOOT_ANKLE.
        let (head, lw, rw) = (p(&out[7]), p(&out[19]), p(&out[45]));
        assert!(head.y > 1.4 && head.y < 1.7, "template head at {head:?}");
        // Arms straight out at shoulder height: wrists level with the upper arms, left at -X.
        assert!(lw.x < -0.5 && rw.x > 0.5, "{lw:?} {rw:?}");
        assert!((lw.y - p(&out[10]).y).abs() < 0.05 && (rw.y - p(&out[15]).y).abs() < 0.05);
        assert!((lw.x + rw.x).abs() < 1e-6, "symmetric");
        assert!(p(&out[73]).y < 0.2 && p(&out[80]).y < 0.2, "feet near the floor");
        // A taller user gets a bigger skeleton.
        let mut tall = out.clone();
        fill_fb_skeleton(TEMPLATE_EYE_HEIGHT_M * 1.2, JointSet::MetaFullBody, &mut tall);
        assert!(p(&tall[7]).y > head.y * 1.1, "{} vs {}", p(&tall[7]).y, head.y);
    }

    /// `sk` moved as a whole: every joint by `offset`, then turned by `turn` about the origin.
    fn moved(sk: &Skeleton, offset: Vector3<f64>, turn: UnitQuaternion<f64>) -> Skeleton {
        let mut sk = sk.clone();
        let m = Isometry3::from_parts(Translation3::identity(), turn) * Translation3::from(offset);
        for j in &mut sk.joints {
            j.stage_from_joint = m * j.stage_from_joint;
        }
        sk
    }

    #[test]
    fn the_standing_height_comes_from_proportions_not_posture() {
        let tall = t_pose(TEMPLATE_EYE_HEIGHT_M * 1.2);
        let h = standing_eye_height(Some(&tall)).unwrap();
        assert!((h - TEMPLATE_EYE_HEIGHT_M * 1.2).abs() < 0.01, "{h}");
        // Lower (seated, crouching) or lying down: the same person, the same height.
        let lying = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 1.4);
        for sk in [
            moved(&tall, Vector3::new(0.0, -0.5, 0.0), UnitQuaternion::identity()),
            moved(&tall, Vector3::zeros(), lying),
        ] {
            let e = standing_eye_height(Some(&sk)).unwrap();
            assert!((e - h).abs() < 1e-9, "{e} vs {h}");
        }
        let mut headless = tall.clone();
        headless.joints.retain(|j| j.body_segment() != Some(Segment::Neck));
        assert_eq!(standing_eye_height(Some(&headless)), None);
        assert_eq!(standing_eye_height(None), None);
    }

    #[test]
    fn the_generation_changes_only_when_the_height_moves_materially() {
        let mut p = Proportions::default();
        let template = t_pose(TEMPLATE_EYE_HEIGHT_M);
        assert_eq!(p.observe(Some(&template)).generation, 1, "the template is the first skeleton");
        assert_eq!(p.observe(None).generation, 1);
        let tall = p.observe(Some(&t_pose(TEMPLATE_EYE_HEIGHT_M * 1.1)));
        assert_eq!(tall.generation, 2);
        assert!((tall.eye_height_m - TEMPLATE_EYE_HEIGHT_M * 1.1).abs() < 0.01);
        // Millimetres of re-learning do not make apps rebuild their avatar.
        let nearly = t_pose(TEMPLATE_EYE_HEIGHT_M * 1.1 + 0.01);
        assert_eq!(p.observe(Some(&nearly)), tall);
        assert_eq!(p.observe(Some(&template)).generation, 3);
    }

    #[test]
    fn fb_parents_form_a_tree_rooted_at_root_without_cycles() {
        for j in 0..84usize {
            let mut k = j as i32;
            let mut steps = 0;
            while k != -1 {
                let p = fb_parent(k as usize);
                assert!(p != k && p < 84, "joint {k}'s parent {p}");
                k = p;
                steps += 1;
                assert!(steps < 20);
            }
        }
        assert_eq!(fb_parent(19), 11, "left wrist under the left forearm");
        assert_eq!(fb_parent(20), 19, "thumb metacarpal under the wrist");
    }
}
