//! The skeleton model shared by fusion and every consumer: hand joints, the body template the
//! filter starts from, the names external systems give their joints, and (in [`joint_sets`]) the
//! joint sets of the OpenXR extensions and the SteamVR tracker roles.
//!
//! # Frames and units
//! - **Body segment frames** follow the BVH/VMC convention of [`crate::motion`]: in the rest pose
//!   every segment frame equals the *body frame*, X to the user's left, Y up, Z forward. The
//!   template's bone vectors are written in that body frame, in metres, for a user whose eyes
//!   (headset) are at [`TEMPLATE_EYE_HEIGHT_M`]; [`BodyTemplate::scaled`] scales them.
//! - **Hand joint frames** are those of XR_EXT_hand_tracking: +Z points back along the bone,
//!   away from the fingertip, +Y out of the back of the hand; positions in the wrist frame, metres.
//!
//! Everything here is pure data and pure functions (no FFI), so the OpenXR layer and the SteamVR
//! driver use the same tables as the engine.

pub mod joint_sets;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::motion::Segment;
use crate::stream::DeviceRole;

/// Left or right.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];
    /// The hand segment of this side.
    pub fn hand_segment(self) -> Segment {
        match self {
            Side::Left => Segment::LeftHand,
            Side::Right => Segment::RightHand,
        }
    }
    /// +1 for left (body +X), -1 for right.
    pub fn sign(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
}

/// Number of joints of one XR_EXT_hand_tracking hand.
pub const HAND_JOINT_COUNT: usize = 26;

/// The 26 joints of `XrHandJointEXT`, in its order (`XR_HAND_JOINT_<NAME>_EXT` = index).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
#[allow(missing_docs)]
pub enum HandJoint {
    Palm,
    Wrist,
    ThumbMetacarpal,
    ThumbProximal,
    ThumbDistal,
    ThumbTip,
    IndexMetacarpal,
    IndexProximal,
    IndexIntermediate,
    IndexDistal,
    IndexTip,
    MiddleMetacarpal,
    MiddleProximal,
    MiddleIntermediate,
    MiddleDistal,
    MiddleTip,
    RingMetacarpal,
    RingProximal,
    RingIntermediate,
    RingDistal,
    RingTip,
    LittleMetacarpal,
    LittleProximal,
    LittleIntermediate,
    LittleDistal,
    LittleTip,
}

impl HandJoint {
    /// Every joint; `ALL[j.index()] == j`.
    pub const ALL: [HandJoint; HAND_JOINT_COUNT] = {
        use HandJoint::*;
        [
            Palm,
            Wrist,
            ThumbMetacarpal,
            ThumbProximal,
            ThumbDistal,
            ThumbTip,
            IndexMetacarpal,
            IndexProximal,
            IndexIntermediate,
            IndexDistal,
            IndexTip,
            MiddleMetacarpal,
            MiddleProximal,
            MiddleIntermediate,
            MiddleDistal,
            MiddleTip,
            RingMetacarpal,
            RingProximal,
            RingIntermediate,
            RingDistal,
            RingTip,
            LittleMetacarpal,
            LittleProximal,
            LittleIntermediate,
            LittleDistal,
            LittleTip,
        ]
    };

    /// The `XrHandJointEXT` value.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The C enumerant's `<NAME>` part (`XR_HAND_JOINT_<NAME>_EXT`).
    pub fn xr_name(self) -> &'static str {
        HAND_JOINT_NAMES[self.index()]
    }
}

/// `<NAME>` of `XR_HAND_JOINT_<NAME>_EXT`, by index.
pub const HAND_JOINT_NAMES: [&str; HAND_JOINT_COUNT] = [
    "PALM",
    "WRIST",
    "THUMB_METACARPAL",
    "THUMB_PROXIMAL",
    "THUMB_DISTAL",
    "THUMB_TIP",
    "INDEX_METACARPAL",
    "INDEX_PROXIMAL",
    "INDEX_INTERMEDIATE",
    "INDEX_DISTAL",
    "INDEX_TIP",
    "MIDDLE_METACARPAL",
    "MIDDLE_PROXIMAL",
    "MIDDLE_INTERMEDIATE",
    "MIDDLE_DISTAL",
    "MIDDLE_TIP",
    "RING_METACARPAL",
    "RING_PROXIMAL",
    "RING_INTERMEDIATE",
    "RING_DISTAL",
    "RING_TIP",
    "LITTLE_METACARPAL",
    "LITTLE_PROXIMAL",
    "LITTLE_INTERMEDIATE",
    "LITTLE_DISTAL",
    "LITTLE_TIP",
];

/// Skin radius (m) of each hand joint of an adult hand, by index (PALM .. LITTLE_TIP).
pub const HAND_JOINT_RADII_M: [f64; HAND_JOINT_COUNT] = [
    0.032, 0.028, // palm, wrist
    0.018, 0.013, 0.011, 0.009, // thumb
    0.016, 0.011, 0.010, 0.009, 0.008, // index
    0.016, 0.011, 0.010, 0.009, 0.008, // middle
    0.015, 0.010, 0.009, 0.008, 0.007, // ring
    0.014, 0.009, 0.008, 0.007, 0.006, // little
];

/// A relaxed right hand: each joint's position in the wrist's XR frame (+Z towards the forearm,
/// +Y back of the hand, +X towards the little finger side... for the right hand the thumb is at
/// -X). Metres, adult hand. Fingers slightly flexed; the left hand mirrors X.
const RELAXED_RIGHT_HAND: [[f64; 3]; HAND_JOINT_COUNT] = [
    [0.0, 0.0, -0.045],       // palm: centre of the middle metacarpal
    [0.0, 0.0, 0.0],          // wrist
    [-0.020, -0.010, -0.020], // thumb metacarpal
    [-0.040, -0.018, -0.045], // thumb proximal
    [-0.052, -0.024, -0.075], // thumb distal
    [-0.060, -0.030, -0.100], // thumb tip
    [-0.012, 0.0, -0.010],    // index metacarpal
    [-0.022, 0.0, -0.085],    // index proximal
    [-0.025, -0.012, -0.120], // index intermediate
    [-0.026, -0.028, -0.138], // index distal
    [-0.026, -0.045, -0.148], // index tip
    [0.0, 0.0, -0.010],       // middle metacarpal
    [0.0, 0.0, -0.090],       // middle proximal
    [0.0, -0.014, -0.130],    // middle intermediate
    [0.0, -0.032, -0.150],    // middle distal
    [0.0, -0.050, -0.160],    // middle tip
    [0.012, 0.0, -0.010],     // ring metacarpal
    [0.020, -0.002, -0.085],  // ring proximal
    [0.023, -0.016, -0.120],  // ring intermediate
    [0.024, -0.032, -0.138],  // ring distal
    [0.024, -0.048, -0.147],  // ring tip
    [0.022, -0.004, -0.012],  // little metacarpal
    [0.038, -0.008, -0.075],  // little proximal
    [0.042, -0.020, -0.102],  // little intermediate
    [0.044, -0.032, -0.116],  // little distal
    [0.045, -0.044, -0.125],  // little tip
];

/// The child of a hand joint along its finger (the next joint towards the tip), if any.
fn hand_child(j: HandJoint) -> Option<HandJoint> {
    use HandJoint::*;
    Some(match j {
        Palm => MiddleProximal,
        Wrist => MiddleMetacarpal,
        ThumbTip | IndexTip | MiddleTip | RingTip | LittleTip => return None,
        _ => HandJoint::ALL[j.index() + 1],
    })
}

/// The parent of a hand joint (the previous joint towards the wrist).
fn hand_parent(j: HandJoint) -> HandJoint {
    use HandJoint::*;
    match j {
        Palm | Wrist => Wrist,
        ThumbMetacarpal | IndexMetacarpal | MiddleMetacarpal | RingMetacarpal
        | LittleMetacarpal => Wrist,
        _ => HandJoint::ALL[j.index() - 1],
    }
}

/// A relaxed hand of `side`, scaled by `scale`: every joint's `wrist_from_joint` in the XR
/// wrist frame. Each joint's +Z points back along its bone (from its child towards it), +Y as
/// close to the back of the hand as that allows.
pub fn relaxed_hand(side: Side, scale: f64) -> [Isometry3<f64>; HAND_JOINT_COUNT] {
    let mirror = match side {
        Side::Right => 1.0,
        Side::Left => -1.0,
    };
    let pos = |j: HandJoint| {
        let p = RELAXED_RIGHT_HAND[j.index()];
        Vector3::new(p[0] * mirror, p[1], p[2]) * scale
    };
    let mut out = [Isometry3::identity(); HAND_JOINT_COUNT];
    for j in HandJoint::ALL {
        let p = pos(j);
        // The bone direction: from this joint to its child, or for tips from the parent.
        let along = match hand_child(j) {
            Some(c) => pos(c) - p,
            None => p - pos(hand_parent(j)),
        };
        let z = -along.try_normalize(1e-9).unwrap_or(Vector3::z());
        let up = Vector3::y();
        let x = up.cross(&z).try_normalize(1e-9).unwrap_or(Vector3::x());
        let y = z.cross(&x);
        let m = nalgebra::Matrix3::from_columns(&[x, y, z]);
        let r =
            UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(m));
        out[j.index()] = Isometry3::from_parts(Translation3::from(p), r);
    }
    out
}

/// `hand_segment_from_xr_wrist`: the rotation from the hand segment frame (body-frame convention:
/// in the rest T-pose the left hand's fingers point +X, the back of the hand +Y) to the XR wrist
/// frame (+Z back towards the forearm, +Y back of the hand).
pub fn hand_segment_from_xr_wrist(side: Side) -> UnitQuaternion<f64> {
    // Left: XR +Z = segment -X, so a -90° turn about Y; right: +90°.
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -side.sign() * std::f64::consts::FRAC_PI_2)
}

/// `segment_from_xr_body_joint`: from the segment frame (facing +Z) to the frame the OpenXR body
/// extensions use (T-pose: +Y up, the body facing -Z, +X to its right): a half turn about Y.
pub fn segment_from_xr_body_joint() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI)
}

/// Eye (headset) height of the template user, metres.
pub const TEMPLATE_EYE_HEIGHT_M: f64 = 1.63;

/// Height of the template's hips joint above the floor, metres.
pub const TEMPLATE_HIPS_HEIGHT_M: f64 = 0.95;

/// The template's bone vectors: each segment's joint relative to its parent's joint, in the body
/// frame (X left, Y up, Z forward), metres, standing relaxed with the arms hanging down. The
/// hips' entry is its height above the floor.
fn template_bone(seg: Segment) -> Vector3<f64> {
    use Segment::*;
    let side = |l: f64, x: f64, y: f64, z: f64| Vector3::new(l * x, y, z);
    let l = if seg.index() >= RightShoulder.index() { -1.0 } else { 1.0 };
    match seg {
        Hips => Vector3::new(0.0, TEMPLATE_HIPS_HEIGHT_M, 0.0),
        Spine => Vector3::new(0.0, 0.10, 0.0),
        Chest => Vector3::new(0.0, 0.12, 0.0),
        UpperChest => Vector3::new(0.0, 0.12, 0.0),
        Neck => Vector3::new(0.0, 0.12, 0.0),
        Head => Vector3::new(0.0, 0.10, 0.0),
        LeftShoulder | RightShoulder => side(l, 0.03, 0.08, 0.0),
        LeftUpperArm | RightUpperArm => side(l, 0.15, 0.0, 0.0),
        LeftLowerArm | RightLowerArm => side(l, 0.0, -0.28, 0.0),
        LeftHand | RightHand => side(l, 0.0, -0.26, 0.0),
        LeftUpperLeg | RightUpperLeg => side(l, 0.09, -0.06, 0.0),
        LeftLowerLeg | RightLowerLeg => Vector3::new(0.0, -0.42, 0.0),
        LeftFoot | RightFoot => Vector3::new(0.0, -0.42, 0.0),
        LeftToes | RightToes => Vector3::new(0.0, -0.05, 0.13),
    }
}

/// A user's body template: bone vectors in the body frame, scaled from the template user.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyTemplate {
    /// Bone vectors indexed by [`Segment::index`] (body frame, metres).
    pub bones: [Vector3<f64>; crate::motion::SEGMENT_COUNT],
    pub scale: f64,
}

impl BodyTemplate {
    /// The template scaled so that its eye height is `eye_height_m` (clamped to a plausible
    /// human range, 1.0-2.2 m, so one bad headset sample cannot make a giant).
    pub fn scaled(eye_height_m: f64) -> BodyTemplate {
        let h = if eye_height_m.is_finite() { eye_height_m.clamp(1.0, 2.2) } else { 1.63 };
        let scale = h / TEMPLATE_EYE_HEIGHT_M;
        let mut bones = [Vector3::zeros(); crate::motion::SEGMENT_COUNT];
        for s in Segment::ALL {
            bones[s.index()] = template_bone(s) * scale;
        }
        BodyTemplate { bones, scale }
    }

    /// Where the head joint sits relative to the eyes (headset), in the body frame: below and
    /// behind them.
    pub fn head_from_eyes(&self) -> Vector3<f64> {
        Vector3::new(0.0, -0.09, -0.10) * self.scale
    }
}

/// The segment a runtime device of `role` is on (head, hands); a generic tracker: none.
pub fn segment_of_role(role: DeviceRole) -> Option<Segment> {
    match role {
        DeviceRole::Head => Some(Segment::Head),
        DeviceRole::LeftHand => Some(Segment::LeftHand),
        DeviceRole::RightHand => Some(Segment::RightHand),
        DeviceRole::Tracker => None,
    }
}

/// The canonical segment an external system's joint or sensor name stands for, if it is one we
/// know: canonical names, Unity/VMC `HumanBodyBones`, Kinect v2 `JointType`s, SlimeVR and common
/// IMU-suit body-part names. Case, `_`, `-`, `.` and spaces are ignored.
pub fn segment_for_name(name: &str) -> Option<Segment> {
    use Segment::*;
    let n: String = name
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .map(|c| c.to_ascii_lowercase())
        .collect();
    if let Some(s) = Segment::ALL.into_iter().find(|s| s.name().replace('_', "") == n) {
        return Some(s);
    }
    Some(match n.as_str() {
        // Kinect v2
        "spinebase" | "pelvis" | "waist" | "hip" => Hips,
        "spinemid" | "abdomen" | "belly" => Spine,
        "spineshoulder" => Chest,
        "shoulderleft" | "leftarm" => LeftUpperArm,
        "shoulderright" | "rightarm" => RightUpperArm,
        "elbowleft" | "leftforearm" | "leftelbow" => LeftLowerArm,
        "elbowright" | "rightforearm" | "rightelbow" => RightLowerArm,
        "handleft" | "wristleft" | "leftwrist" => LeftHand,
        "handright" | "wristright" | "rightwrist" => RightHand,
        "hipleft" | "leftthigh" | "leftupleg" | "lefthip" => LeftUpperLeg,
        "hipright" | "rightthigh" | "rightupleg" | "righthip" => RightUpperLeg,
        "kneeleft" | "leftshin" | "leftknee" | "leftleg" | "leftcalf" => LeftLowerLeg,
        "kneeright" | "rightshin" | "rightknee" | "rightleg" | "rightcalf" => RightLowerLeg,
        "ankleleft" | "leftankle" => LeftFoot,
        "ankleright" | "rightankle" => RightFoot,
        "footleft" | "lefttoe" | "lefttoebase" => LeftToes,
        "footright" | "righttoe" | "righttoebase" => RightToes,
        "leftcollar" | "leftclavicle" => LeftShoulder,
        "rightcollar" | "rightclavicle" => RightShoulder,
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_tables_are_consistent() {
        for (i, j) in HandJoint::ALL.iter().enumerate() {
            assert_eq!(j.index(), i);
        }
        assert_eq!(HandJoint::LittleTip.xr_name(), "LITTLE_TIP");
        assert!(HAND_JOINT_RADII_M.iter().all(|&r| r > 0.0));
        for side in Side::BOTH {
            let h = relaxed_hand(side, 1.0);
            assert_eq!(h[HandJoint::Wrist.index()], Isometry3::identity());
            // Fingers point to -Z (away from the forearm) and +Z of each joint points back.
            for f in [HandJoint::IndexProximal, HandJoint::MiddleIntermediate] {
                let p = h[f.index()];
                let c = h[f.index() + 1];
                let back = p.rotation * Vector3::z();
                assert!(back.dot(&(p.translation.vector - c.translation.vector)) > 0.0);
            }
            let thumb = h[HandJoint::ThumbTip.index()].translation.x;
            // Right thumb at -X, left thumb at +X in the XR wrist frame.
            assert_eq!(thumb.signum(), side.sign());
        }
    }

    #[test]
    fn names_map_to_segments() {
        assert_eq!(segment_for_name("SpineBase"), Some(Segment::Hips));
        assert_eq!(segment_for_name("ElbowLeft"), Some(Segment::LeftLowerArm));
        assert_eq!(segment_for_name("left_thigh"), Some(Segment::LeftUpperLeg));
        assert_eq!(segment_for_name("LeftUpperArm"), Some(Segment::LeftUpperArm));
        assert_eq!(segment_for_name("upper_chest"), Some(Segment::UpperChest));
        assert_eq!(segment_for_name("3"), None);
        let t = BodyTemplate::scaled(1.63);
        assert!((t.scale - 1.0).abs() < 1e-12);
        let head: f64 = [Segment::Spine, Segment::Chest, Segment::UpperChest, Segment::Neck]
            .iter()
            .chain([Segment::Head].iter())
            .map(|s| t.bones[s.index()].y)
            .sum::<f64>()
            + TEMPLATE_HIPS_HEIGHT_M;
        assert!((head - t.head_from_eyes().y - TEMPLATE_EYE_HEIGHT_M).abs() < 0.05, "{head}");
    }
}
