//! The control channel's messages (JSON, one per frame; see [`crate::transport`]).
//!
//! A consumer opens the socket and sends [`Message::Hello`] first. The hub answers
//! [`Message::Welcome`] (then the consumer may push [`Message::Poses`] and
//! [`Message::HandJoints`] and ask [`Message::StatusRequest`]) or [`Message::Refused`] with the reason (a protocol mismatch, too
//! many consumers); a refused consumer stays pass-through. Unknown fields are ignored, so minor
//! additions do not need a version bump; anything incompatible bumps
//! [`crate::PROTOCOL_VERSION`]. A message type the peer does not know is skipped and counted as
//! malformed ([`crate::transport::Conn::malformed`]), so a new consumer message such as
//! [`Message::HandJoints`] or [`Message::BodyJoints`] needs no bump either: an older hub ignores it and the consumer keeps
//! its native data.

use serde::{Deserialize, Serialize};

/// What kind of consumer is talking.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConsumerKind {
    /// The OpenXR API layer inside an app.
    Layer,
    /// The SteamVR driver inside vrserver.
    Driver,
    /// A tool (`xrfusion status`, the demo's player, tests).
    Tool,
}

impl ConsumerKind {
    pub fn name(self) -> &'static str {
        match self {
            ConsumerKind::Layer => "layer",
            ConsumerKind::Driver => "driver",
            ConsumerKind::Tool => "tool",
        }
    }
}

/// A runtime device's role, as the engine knows roles.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Head,
    LeftHand,
    RightHand,
    Tracker,
}

/// One native device pose in the runtime's stage space, at a host time.
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct DevicePose {
    /// A stable name for the device within its runtime ("head", "left_hand", a serial).
    pub device: String,
    pub role: Role,
    /// When the pose was true, on the host clock (`CLOCK_MONOTONIC` ns).
    pub time_ns: i64,
    pub position: [f64; 3],
    /// `(x, y, z, w)`.
    pub orientation: [f64; 4],
}

/// Left or right.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HandSide {
    Left,
    Right,
}

/// One joint of a [`NativeHand`], in the runtime's stage space.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct NativeHandJoint {
    pub position: [f64; 3],
    /// `(x, y, z, w)`.
    pub orientation: [f64; 4],
    /// Joint-to-skin distance (m).
    pub radius: f64,
    /// [`crate::layout::JOINT_VALID`] (both VALID bits) | [`crate::layout::JOINT_TRACKED`]
    /// (both TRACKED bits), as the runtime reported the joint.
    pub flags: u32,
}

/// One hand of the runtime's own hand tracking (XR_EXT_hand_tracking), as a consumer located
/// it: [`NATIVE_HAND_JOINTS`] joints in `XrHandJointEXT` order. Validated by
/// [`crate::skeleton::native_hand_sample`] (on both sides of the socket).
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct NativeHand {
    pub side: HandSide,
    /// When the joints were true, on the host clock (`CLOCK_MONOTONIC` ns): the query's XrTime.
    pub time_ns: i64,
    pub joints: Vec<NativeHandJoint>,
}

/// Joints of a [`NativeHand`].
pub const NATIVE_HAND_JOINTS: usize = 26;

/// The body tracking extension a [`NativeBody`] comes from (its joint set and order).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BodyJointSet {
    /// XR_FB_body_tracking, `XR_BODY_JOINT_SET_DEFAULT_FB` (70 joints).
    FbBody,
    /// XR_META_body_tracking_full_body, `XR_BODY_JOINT_SET_FULL_BODY_META` (84).
    MetaFullBody,
    /// XR_HTC_body_tracking, `XR_BODY_JOINT_SET_FULL_HTC` (26).
    HtcBody,
    /// XR_BD_body_tracking, `XR_BODY_JOINT_SET_FULL_BODY_JOINTS_BD` (24).
    BdBody,
}

/// One joint of a [`NativeBody`], in the runtime's stage space, in the extension's joint frame.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct NativeBodyJoint {
    pub position: [f64; 3],
    /// `(x, y, z, w)`.
    pub orientation: [f64; 4],
    /// [`crate::layout::JOINT_VALID`] | [`crate::layout::JOINT_TRACKED`] as the runtime reported
    /// the joint; a joint without VALID carries the identity pose and is ignored.
    pub flags: u32,
}

/// One located body of the runtime's own body tracking, as a consumer located it: every joint
/// of `set`, in its order. Validated by [`crate::skeleton::native_body_sample`] (on both sides
/// of the socket).
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct NativeBody {
    pub set: BodyJointSet,
    /// When the joints were true, on the host clock (`CLOCK_MONOTONIC` ns): the query's XrTime.
    pub time_ns: i64,
    pub joints: Vec<NativeBodyJoint>,
}

#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Message {
    Hello {
        protocol: u32,
        kind: ConsumerKind,
        /// The runtime's name ("Monado", "SteamVR", ...).
        runtime: String,
        /// A human label (the app's name, "vrserver").
        name: String,
        pid: u32,
    },
    Welcome {
        protocol: u32,
        consumer_id: u64,
        /// Where the snapshot file is.
        snapshot_path: String,
        /// Always "CLOCK_MONOTONIC" on Linux.
        clock: String,
    },
    Refused {
        reason: String,
        hub_protocol: u32,
    },
    Poses {
        poses: Vec<DevicePose>,
    },
    /// One native hand (a consumer whose runtime has its own hand tracking).
    HandJoints {
        hand: NativeHand,
    },
    /// One native body (a consumer whose runtime has its own body tracking).
    BodyJoints {
        body: NativeBody,
    },
    StatusRequest,
    Status {
        status: serde_json::Value,
    },
    Bye,
}
