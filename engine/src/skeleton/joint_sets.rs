//! The joint sets of the OpenXR body and hand extensions and the SteamVR tracker roles, mapped
//! from the fused [`Skeleton`]: pure data and functions, used by the engine's tests, the OpenXR
//! layer and the SteamVR driver alike.
//!
//! - XR_EXT_hand_tracking: 26 joints per hand, `XrHandJointEXT` order, with radii.
//! - XR_FB_body_tracking: 70 joints (`XrBodyJointFB`); 18-43 and 44-69 are the two hands' 26.
//! - XR_META_body_tracking_full_body: 84 joints (`XrFullBodyJointMETA`), the FB 70 plus legs.
//! - XR_HTC_body_tracking: 26 joints (`XrBodyJointHTC`).
//! - XR_BD_body_tracking: 24 joints (`XrBodyJointBD`, SMPL order).
//! - SteamVR: tracker roles (`TrackerRole_*` settings values and `vive_tracker_*` types).
//!
//! Poses are in stage space, metres. Body joint frames are converted from the segment frame
//! (body facing +Z) to the extensions' convention (T-pose: +Y up, facing -Z, +X to the body's
//! right) by [`super::segment_from_xr_body_joint`]; hand joints are already in the
//! XR_EXT_hand_tracking frame. Flags follow the specs: while a set is active every joint has
//! both VALID bits; the TRACKED bits only where a sensor really observed the joint recently.

use nalgebra::{Isometry3, Translation3, Vector3};

use super::{HandJoint, Side, HAND_JOINT_COUNT};
use crate::motion::{Segment, SEGMENT_COUNT};
use crate::pipeline::{FusedJoint, JointId, JointSource, Skeleton};

/// Where an output joint's pose comes from in the fused skeleton.
#[derive(Clone, Copy, PartialEq, Debug)]
pub enum JointSourceRef {
    /// The segment's own joint.
    Segment(Segment),
    /// A point a fraction of the way from the first segment's joint to the second's (its child),
    /// with the first segment's orientation: twist joints, the extra spine joints.
    Between(Segment, Segment, f64),
    /// A hand joint.
    Hand(Side, HandJoint),
    /// The hips projected onto the floor, upright, with the hips' heading (FB/META `ROOT`).
    Root,
}

/// One joint of an output set.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct XrJointDef {
    /// `<NAME>` of the C enumerant (`XR_BODY_JOINT_<NAME>_FB`, ...).
    pub name: &'static str,
    pub source: JointSourceRef,
}

/// The output joint sets.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum JointSet {
    /// `XR_BODY_JOINT_SET_DEFAULT_FB` (70).
    FbBody,
    /// `XR_BODY_JOINT_SET_FULL_BODY_META` (84).
    MetaFullBody,
    /// `XR_BODY_JOINT_SET_FULL_HTC` (26).
    HtcBody,
    /// `XR_BODY_JOINT_SET_FULL_BODY_JOINTS_BD` (24).
    BdBody,
}

impl JointSet {
    pub fn joints(self) -> &'static [XrJointDef] {
        match self {
            JointSet::FbBody => &META_FULL_BODY[..FB_BODY_JOINT_COUNT],
            JointSet::MetaFullBody => &META_FULL_BODY,
            JointSet::HtcBody => &HTC_BODY,
            JointSet::BdBody => &BD_BODY,
        }
    }
    pub fn count(self) -> usize {
        self.joints().len()
    }
}

/// `XR_BODY_JOINT_COUNT_FB`.
pub const FB_BODY_JOINT_COUNT: usize = 70;
/// `XR_FULL_BODY_JOINT_COUNT_META`.
pub const META_FULL_BODY_JOINT_COUNT: usize = 84;
/// `XR_BODY_JOINT_COUNT_HTC`.
pub const HTC_BODY_JOINT_COUNT: usize = 26;
/// `XR_BODY_JOINT_COUNT_BD`.
pub const BD_BODY_JOINT_COUNT: usize = 24;
/// Index of the left hand's PALM in the FB/META sets (the right hand's is 44).
pub const FB_LEFT_HAND_FIRST: usize = 18;

const fn seg(name: &'static str, s: Segment) -> XrJointDef {
    XrJointDef { name, source: JointSourceRef::Segment(s) }
}
const fn between(name: &'static str, a: Segment, b: Segment, f: f64) -> XrJointDef {
    XrJointDef { name, source: JointSourceRef::Between(a, b, f) }
}
const fn hand(name: &'static str, side: Side, j: HandJoint) -> XrJointDef {
    XrJointDef { name, source: JointSourceRef::Hand(side, j) }
}

use HandJoint as H;
use Segment as S;

macro_rules! hand26 {
    ($side:expr, $p:literal) => {
        [
            hand(concat!($p, "PALM"), $side, H::Palm),
            hand(concat!($p, "WRIST"), $side, H::Wrist),
            hand(concat!($p, "THUMB_METACARPAL"), $side, H::ThumbMetacarpal),
            hand(concat!($p, "THUMB_PROXIMAL"), $side, H::ThumbProximal),
            hand(concat!($p, "THUMB_DISTAL"), $side, H::ThumbDistal),
            hand(concat!($p, "THUMB_TIP"), $side, H::ThumbTip),
            hand(concat!($p, "INDEX_METACARPAL"), $side, H::IndexMetacarpal),
            hand(concat!($p, "INDEX_PROXIMAL"), $side, H::IndexProximal),
            hand(concat!($p, "INDEX_INTERMEDIATE"), $side, H::IndexIntermediate),
            hand(concat!($p, "INDEX_DISTAL"), $side, H::IndexDistal),
            hand(concat!($p, "INDEX_TIP"), $side, H::IndexTip),
            hand(concat!($p, "MIDDLE_METACARPAL"), $side, H::MiddleMetacarpal),
            hand(concat!($p, "MIDDLE_PROXIMAL"), $side, H::MiddleProximal),
            hand(concat!($p, "MIDDLE_INTERMEDIATE"), $side, H::MiddleIntermediate),
            hand(concat!($p, "MIDDLE_DISTAL"), $side, H::MiddleDistal),
            hand(concat!($p, "MIDDLE_TIP"), $side, H::MiddleTip),
            hand(concat!($p, "RING_METACARPAL"), $side, H::RingMetacarpal),
            hand(concat!($p, "RING_PROXIMAL"), $side, H::RingProximal),
            hand(concat!($p, "RING_INTERMEDIATE"), $side, H::RingIntermediate),
            hand(concat!($p, "RING_DISTAL"), $side, H::RingDistal),
            hand(concat!($p, "RING_TIP"), $side, H::RingTip),
            hand(concat!($p, "LITTLE_METACARPAL"), $side, H::LittleMetacarpal),
            hand(concat!($p, "LITTLE_PROXIMAL"), $side, H::LittleProximal),
            hand(concat!($p, "LITTLE_INTERMEDIATE"), $side, H::LittleIntermediate),
            hand(concat!($p, "LITTLE_DISTAL"), $side, H::LittleDistal),
            hand(concat!($p, "LITTLE_TIP"), $side, H::LittleTip),
        ]
    };
}

const LEFT_HAND_26: [XrJointDef; 26] = hand26!(Side::Left, "LEFT_HAND_");
const RIGHT_HAND_26: [XrJointDef; 26] = hand26!(Side::Right, "RIGHT_HAND_");

const fn build_meta() -> [XrJointDef; META_FULL_BODY_JOINT_COUNT] {
    let head: [XrJointDef; 18] = [
        XrJointDef { name: "ROOT", source: JointSourceRef::Root },
        seg("HIPS", S::Hips),
        seg("SPINE_LOWER", S::Spine),
        between("SPINE_MIDDLE", S::Spine, S::Chest, 0.5),
        seg("SPINE_UPPER", S::Chest),
        seg("CHEST", S::UpperChest),
        seg("NECK", S::Neck),
        seg("HEAD", S::Head),
        seg("LEFT_SHOULDER", S::LeftShoulder),
        between("LEFT_SCAPULA", S::LeftShoulder, S::LeftUpperArm, 0.5),
        seg("LEFT_ARM_UPPER", S::LeftUpperArm),
        seg("LEFT_ARM_LOWER", S::LeftLowerArm),
        between("LEFT_HAND_WRIST_TWIST", S::LeftLowerArm, S::LeftHand, 0.8),
        seg("RIGHT_SHOULDER", S::RightShoulder),
        between("RIGHT_SCAPULA", S::RightShoulder, S::RightUpperArm, 0.5),
        seg("RIGHT_ARM_UPPER", S::RightUpperArm),
        seg("RIGHT_ARM_LOWER", S::RightLowerArm),
        between("RIGHT_HAND_WRIST_TWIST", S::RightLowerArm, S::RightHand, 0.8),
    ];
    let legs: [XrJointDef; 14] = [
        seg("LEFT_UPPER_LEG", S::LeftUpperLeg),
        seg("LEFT_LOWER_LEG", S::LeftLowerLeg),
        between("LEFT_FOOT_ANKLE_TWIST", S::LeftLowerLeg, S::LeftFoot, 0.8),
        seg("LEFT_FOOT_ANKLE", S::LeftFoot),
        between("LEFT_FOOT_SUBTALAR", S::LeftFoot, S::LeftToes, 0.15),
        between("LEFT_FOOT_TRANSVERSE", S::LeftFoot, S::LeftToes, 0.55),
        seg("LEFT_FOOT_BALL", S::LeftToes),
        seg("RIGHT_UPPER_LEG", S::RightUpperLeg),
        seg("RIGHT_LOWER_LEG", S::RightLowerLeg),
        between("RIGHT_FOOT_ANKLE_TWIST", S::RightLowerLeg, S::RightFoot, 0.8),
        seg("RIGHT_FOOT_ANKLE", S::RightFoot),
        between("RIGHT_FOOT_SUBTALAR", S::RightFoot, S::RightToes, 0.15),
        between("RIGHT_FOOT_TRANSVERSE", S::RightFoot, S::RightToes, 0.55),
        seg("RIGHT_FOOT_BALL", S::RightToes),
    ];
    let mut out = [head[0]; META_FULL_BODY_JOINT_COUNT];
    let mut i = 0;
    while i < 18 {
        out[i] = head[i];
        i += 1;
    }
    let mut k = 0;
    while k < 26 {
        out[18 + k] = LEFT_HAND_26[k];
        out[44 + k] = RIGHT_HAND_26[k];
        k += 1;
    }
    let mut l = 0;
    while l < 14 {
        out[70 + l] = legs[l];
        l += 1;
    }
    out
}

/// `XrFullBodyJointMETA` (84); its first 70 are `XrBodyJointFB` with the same names and order.
pub const META_FULL_BODY: [XrJointDef; META_FULL_BODY_JOINT_COUNT] = build_meta();

/// `XrBodyJointHTC` (26).
pub const HTC_BODY: [XrJointDef; HTC_BODY_JOINT_COUNT] = [
    seg("PELVIS", S::Hips),
    seg("LEFT_HIP", S::LeftUpperLeg),
    seg("LEFT_KNEE", S::LeftLowerLeg),
    seg("LEFT_ANKLE", S::LeftFoot),
    seg("LEFT_FEET", S::LeftToes),
    seg("RIGHT_HIP", S::RightUpperLeg),
    seg("RIGHT_KNEE", S::RightLowerLeg),
    seg("RIGHT_ANKLE", S::RightFoot),
    seg("RIGHT_FEET", S::RightToes),
    between("WAIST", S::Hips, S::Spine, 0.5),
    seg("SPINE_LOWER", S::Spine),
    between("SPINE_MIDDLE", S::Spine, S::Chest, 0.5),
    seg("SPINE_HIGH", S::Chest),
    seg("CHEST", S::UpperChest),
    seg("NECK", S::Neck),
    seg("HEAD", S::Head),
    seg("LEFT_CLAVICLE", S::LeftShoulder),
    between("LEFT_SCAPULA", S::LeftShoulder, S::LeftUpperArm, 0.5),
    seg("LEFT_ARM", S::LeftUpperArm),
    seg("LEFT_ELBOW", S::LeftLowerArm),
    seg("LEFT_WRIST", S::LeftHand),
    seg("RIGHT_CLAVICLE", S::RightShoulder),
    between("RIGHT_SCAPULA", S::RightShoulder, S::RightUpperArm, 0.5),
    seg("RIGHT_ARM", S::RightUpperArm),
    seg("RIGHT_ELBOW", S::RightLowerArm),
    seg("RIGHT_WRIST", S::RightHand),
];

/// `XrBodyJointBD` (24, SMPL order).
pub const BD_BODY: [XrJointDef; BD_BODY_JOINT_COUNT] = [
    seg("PELVIS", S::Hips),
    seg("LEFT_HIP", S::LeftUpperLeg),
    seg("RIGHT_HIP", S::RightUpperLeg),
    seg("SPINE1", S::Spine),
    seg("LEFT_KNEE", S::LeftLowerLeg),
    seg("RIGHT_KNEE", S::RightLowerLeg),
    seg("SPINE2", S::Chest),
    seg("LEFT_ANKLE", S::LeftFoot),
    seg("RIGHT_ANKLE", S::RightFoot),
    seg("SPINE3", S::UpperChest),
    seg("LEFT_FOOT", S::LeftToes),
    seg("RIGHT_FOOT", S::RightToes),
    seg("NECK", S::Neck),
    seg("LEFT_COLLAR", S::LeftShoulder),
    seg("RIGHT_COLLAR", S::RightShoulder),
    seg("HEAD", S::Head),
    seg("LEFT_SHOULDER", S::LeftUpperArm),
    seg("RIGHT_SHOULDER", S::RightUpperArm),
    seg("LEFT_ELBOW", S::LeftLowerArm),
    seg("RIGHT_ELBOW", S::RightLowerArm),
    seg("LEFT_WRIST", S::LeftHand),
    seg("RIGHT_WRIST", S::RightHand),
    hand("LEFT_HAND", Side::Left, H::Palm),
    hand("RIGHT_HAND", Side::Right, H::Palm),
];

/// One located output joint, with the OpenXR flags.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct JointLocation {
    pub pose: Isometry3<f64>,
    pub linear_velocity: Vector3<f64>,
    pub angular_velocity: Vector3<f64>,
    /// Skin radius (m); positive whenever the position is valid (hand joints; body joints 0).
    pub radius: f64,
    pub orientation_valid: bool,
    pub position_valid: bool,
    pub orientation_tracked: bool,
    pub position_tracked: bool,
    /// Both velocities are computed (XR `LINEAR_VALID` | `ANGULAR_VALID`).
    pub velocity_valid: bool,
    pub source: JointSource,
}

/// `XrSpaceLocationFlags` bits: ORIENTATION_VALID, POSITION_VALID, ORIENTATION_TRACKED,
/// POSITION_TRACKED.
pub const XR_ORIENTATION_VALID: u64 = 1 << 0;
pub const XR_POSITION_VALID: u64 = 1 << 1;
pub const XR_ORIENTATION_TRACKED: u64 = 1 << 2;
pub const XR_POSITION_TRACKED: u64 = 1 << 3;

impl JointLocation {
    /// An inactive joint: every flag cleared (what the specs require when `isActive` is false).
    pub fn inactive() -> JointLocation {
        JointLocation {
            pose: Isometry3::identity(),
            linear_velocity: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
            radius: 0.0,
            orientation_valid: false,
            position_valid: false,
            orientation_tracked: false,
            position_tracked: false,
            velocity_valid: false,
            source: JointSource::Model,
        }
    }

    /// The `XrSpaceLocationFlags` of this joint.
    pub fn location_flags(&self) -> u64 {
        let mut f = 0;
        if self.orientation_valid {
            f |= XR_ORIENTATION_VALID;
        }
        if self.position_valid {
            f |= XR_POSITION_VALID;
        }
        if self.orientation_tracked {
            f |= XR_ORIENTATION_TRACKED;
        }
        if self.position_tracked {
            f |= XR_POSITION_TRACKED;
        }
        f
    }

    fn from_joint(j: &FusedJoint, pose: Isometry3<f64>) -> JointLocation {
        JointLocation {
            pose,
            linear_velocity: j.linear_velocity,
            angular_velocity: j.angular_velocity,
            radius: j.radius,
            orientation_valid: j.valid,
            position_valid: j.valid,
            orientation_tracked: j.valid && j.tracked,
            position_tracked: j.valid && j.tracked,
            velocity_valid: j.valid,
            source: j.source,
        }
    }
}

/// Index of a joint in a skeleton made by the fusion stage (body segments, then left and right
/// hands), checked, with a search as fallback for skeletons in another order.
fn find(sk: &Skeleton, id: JointId) -> Option<&FusedJoint> {
    let guess = match id {
        JointId::Body { segment } => segment.index(),
        JointId::Hand { side, joint } => {
            SEGMENT_COUNT
                + match side {
                    Side::Left => 0,
                    Side::Right => HAND_JOINT_COUNT,
                }
                + joint.index()
        }
    };
    match sk.joints.get(guess) {
        Some(j) if j.id == id => Some(j),
        _ => sk.joints.iter().find(|j| j.id == id),
    }
}

/// One output joint from the skeleton; `None` if the skeleton lacks what it needs.
pub fn locate_joint(sk: &Skeleton, source: JointSourceRef) -> Option<JointLocation> {
    let body_rot = super::segment_from_xr_body_joint();
    match source {
        JointSourceRef::Segment(s) => {
            let j = find(sk, JointId::Body { segment: s })?;
            let mut pose = j.stage_from_joint;
            pose.rotation *= body_rot;
            Some(JointLocation::from_joint(j, pose))
        }
        JointSourceRef::Between(a, b, f) => {
            let ja = find(sk, JointId::Body { segment: a })?;
            let jb = find(sk, JointId::Body { segment: b })?;
            let p = ja
                .stage_from_joint
                .translation
                .vector
                .lerp(&jb.stage_from_joint.translation.vector, f);
            let pose = Isometry3::from_parts(
                Translation3::from(p),
                ja.stage_from_joint.rotation * body_rot,
            );
            let mut loc = JointLocation::from_joint(ja, pose);
            loc.linear_velocity = ja.linear_velocity.lerp(&jb.linear_velocity, f);
            let tracked = ja.tracked && jb.tracked && ja.valid && jb.valid;
            loc.orientation_tracked = tracked;
            loc.position_tracked = tracked;
            Some(loc)
        }
        JointSourceRef::Hand(side, joint) => {
            let j = find(sk, JointId::Hand { side, joint })?;
            Some(JointLocation::from_joint(j, j.stage_from_joint))
        }
        JointSourceRef::Root => {
            let j = find(sk, JointId::Body { segment: Segment::Hips })?;
            let mut p = j.stage_from_joint.translation.vector;
            // The floor under the hips: the lowest foot joint's height, else y = 0.
            let floor =
                [Segment::LeftToes, Segment::RightToes, Segment::LeftFoot, Segment::RightFoot]
                    .iter()
                    .filter_map(|s| find(sk, JointId::Body { segment: *s }))
                    .map(|f| f.stage_from_joint.translation.y)
                    .fold(f64::INFINITY, f64::min);
            p.y = if floor.is_finite() { floor } else { 0.0 };
            // Upright, with the hips' heading (their forward, +Z, projected on the floor).
            let fwd = j.stage_from_joint.rotation * Vector3::z();
            let yaw = fwd.x.atan2(fwd.z);
            let r = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw) * body_rot;
            let mut loc =
                JointLocation::from_joint(j, Isometry3::from_parts(Translation3::from(p), r));
            loc.angular_velocity = Vector3::new(0.0, j.angular_velocity.y, 0.0);
            Some(loc)
        }
    }
}

/// Locates a whole body set into `out` (cleared first; `set.count()` entries). Returns
/// `isActive`: false (and every joint inactive) when the skeleton lacks a joint the set needs.
pub fn locate_body(sk: Option<&Skeleton>, set: JointSet, out: &mut Vec<JointLocation>) -> bool {
    out.clear();
    let defs = set.joints();
    if let Some(sk) = sk {
        for d in defs {
            match locate_joint(sk, d.source) {
                Some(l) if l.orientation_valid => out.push(l),
                _ => {
                    out.clear();
                    break;
                }
            }
        }
        if out.len() == defs.len() {
            return true;
        }
    }
    out.resize(defs.len(), JointLocation::inactive());
    false
}

/// Locates one XR_EXT_hand_tracking hand (indexable by `XrHandJointEXT`). Returns `isActive`.
pub fn locate_hand(sk: Option<&Skeleton>, side: Side) -> (bool, [JointLocation; HAND_JOINT_COUNT]) {
    let mut out = [JointLocation::inactive(); HAND_JOINT_COUNT];
    let Some(sk) = sk else { return (false, out) };
    for j in HandJoint::ALL {
        match locate_joint(sk, JointSourceRef::Hand(side, j)) {
            Some(l) if l.position_valid && l.radius > 0.0 => out[j.index()] = l,
            _ => return (false, [JointLocation::inactive(); HAND_JOINT_COUNT]),
        }
    }
    (true, out)
}

/// The SteamVR tracker roles the driver publishes (Valve's documented list, minus the non-body
/// roles Handed, Camera and Keyboard).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum TrackerRole {
    Waist,
    Chest,
    LeftFoot,
    RightFoot,
    LeftKnee,
    RightKnee,
    LeftElbow,
    RightElbow,
    LeftShoulder,
    RightShoulder,
}

impl TrackerRole {
    pub const ALL: [TrackerRole; 10] = [
        TrackerRole::Waist,
        TrackerRole::Chest,
        TrackerRole::LeftFoot,
        TrackerRole::RightFoot,
        TrackerRole::LeftKnee,
        TrackerRole::RightKnee,
        TrackerRole::LeftElbow,
        TrackerRole::RightElbow,
        TrackerRole::LeftShoulder,
        TrackerRole::RightShoulder,
    ];

    /// The value of the `steamvr.vrsettings` `trackers` key (`TrackerRole_Waist`, ...).
    pub fn setting(self) -> &'static str {
        match self {
            TrackerRole::Waist => "TrackerRole_Waist",
            TrackerRole::Chest => "TrackerRole_Chest",
            TrackerRole::LeftFoot => "TrackerRole_LeftFoot",
            TrackerRole::RightFoot => "TrackerRole_RightFoot",
            TrackerRole::LeftKnee => "TrackerRole_LeftKnee",
            TrackerRole::RightKnee => "TrackerRole_RightKnee",
            TrackerRole::LeftElbow => "TrackerRole_LeftElbow",
            TrackerRole::RightElbow => "TrackerRole_RightElbow",
            TrackerRole::LeftShoulder => "TrackerRole_LeftShoulder",
            TrackerRole::RightShoulder => "TrackerRole_RightShoulder",
        }
    }

    /// The `Prop_ControllerType_String` that identifies the role (`vive_tracker_waist`, ...).
    pub fn controller_type(self) -> &'static str {
        match self {
            TrackerRole::Waist => "vive_tracker_waist",
            TrackerRole::Chest => "vive_tracker_chest",
            TrackerRole::LeftFoot => "vive_tracker_left_foot",
            TrackerRole::RightFoot => "vive_tracker_right_foot",
            TrackerRole::LeftKnee => "vive_tracker_left_knee",
            TrackerRole::RightKnee => "vive_tracker_right_knee",
            TrackerRole::LeftElbow => "vive_tracker_left_elbow",
            TrackerRole::RightElbow => "vive_tracker_right_elbow",
            TrackerRole::LeftShoulder => "vive_tracker_left_shoulder",
            TrackerRole::RightShoulder => "vive_tracker_right_shoulder",
        }
    }

    /// The segment whose joint the tracker reports (a knee tracker is the knee joint, i.e. the
    /// lower leg's joint; a shoulder tracker the upper arm's).
    pub fn segment(self) -> Segment {
        match self {
            TrackerRole::Waist => Segment::Hips,
            TrackerRole::Chest => Segment::UpperChest,
            TrackerRole::LeftFoot => Segment::LeftFoot,
            TrackerRole::RightFoot => Segment::RightFoot,
            TrackerRole::LeftKnee => Segment::LeftLowerLeg,
            TrackerRole::RightKnee => Segment::RightLowerLeg,
            TrackerRole::LeftElbow => Segment::LeftLowerArm,
            TrackerRole::RightElbow => Segment::RightLowerArm,
            TrackerRole::LeftShoulder => Segment::LeftUpperArm,
            TrackerRole::RightShoulder => Segment::RightUpperArm,
        }
    }
}

/// A tracker the SteamVR driver publishes: pose in stage space (OpenVR convention: -Z forward),
/// and whether it is tracked (`DriverPose_t::result` OK and `poseIsValid`) or only predicted.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct TrackerPose {
    pub role: TrackerRole,
    pub location: JointLocation,
}

/// Every tracker role's pose from the skeleton (empty when there is no skeleton).
pub fn steamvr_trackers(sk: Option<&Skeleton>) -> Vec<TrackerPose> {
    let Some(sk) = sk else { return Vec::new() };
    TrackerRole::ALL
        .iter()
        .filter_map(|&role| {
            locate_joint(sk, JointSourceRef::Segment(role.segment()))
                .map(|location| TrackerPose { role, location })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sets_have_the_spec_counts_and_names() {
        assert_eq!(JointSet::FbBody.count(), 70);
        assert_eq!(JointSet::MetaFullBody.count(), 84);
        assert_eq!(JointSet::HtcBody.count(), 26);
        assert_eq!(JointSet::BdBody.count(), 24);
        let m = &META_FULL_BODY;
        assert_eq!(m[0].name, "ROOT");
        assert_eq!(m[7].name, "HEAD");
        assert_eq!(m[12].name, "LEFT_HAND_WRIST_TWIST");
        assert_eq!(m[17].name, "RIGHT_HAND_WRIST_TWIST");
        assert_eq!(m[18].name, "LEFT_HAND_PALM");
        assert_eq!(m[43].name, "LEFT_HAND_LITTLE_TIP");
        assert_eq!(m[44].name, "RIGHT_HAND_PALM");
        assert_eq!(m[69].name, "RIGHT_HAND_LITTLE_TIP");
        assert_eq!(m[70].name, "LEFT_UPPER_LEG");
        assert_eq!(m[76].name, "LEFT_FOOT_BALL");
        assert_eq!(m[83].name, "RIGHT_FOOT_BALL");
        // FB hands map 1:1 onto XrHandJointEXT with an offset.
        for j in HandJoint::ALL {
            assert_eq!(
                m[FB_LEFT_HAND_FIRST + j.index()].source,
                JointSourceRef::Hand(Side::Left, j)
            );
            assert_eq!(m[44 + j.index()].source, JointSourceRef::Hand(Side::Right, j));
            assert!(m[44 + j.index()].name.ends_with(j.xr_name()));
        }
        assert_eq!(HTC_BODY[4].name, "LEFT_FEET");
        assert_eq!(HTC_BODY[25].name, "RIGHT_WRIST");
        assert_eq!(BD_BODY[15].name, "HEAD");
        assert_eq!(BD_BODY[23].name, "RIGHT_HAND");
        // Names are unique within each set.
        for set in [JointSet::MetaFullBody, JointSet::HtcBody, JointSet::BdBody] {
            let mut names: Vec<_> = set.joints().iter().map(|d| d.name).collect();
            names.sort_unstable();
            names.dedup();
            assert_eq!(names.len(), set.count());
        }
        assert_eq!(TrackerRole::LeftKnee.setting(), "TrackerRole_LeftKnee");
    }

    #[test]
    fn no_skeleton_means_inactive_with_cleared_flags() {
        let mut out = Vec::new();
        assert!(!locate_body(None, JointSet::MetaFullBody, &mut out));
        assert_eq!(out.len(), 84);
        assert!(out.iter().all(|l| l.location_flags() == 0));
        let (active, hand) = locate_hand(None, Side::Left);
        assert!(!active);
        assert!(hand.iter().all(|l| l.location_flags() == 0 && !l.velocity_valid));
        assert!(steamvr_trackers(None).is_empty());
    }
}
