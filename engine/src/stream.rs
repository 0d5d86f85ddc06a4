//! Streams and their samples: what the engine is fed.
//!
//! A *stream* is one sequence of measurements from one sensor: a runtime device (the headset,
//! a controller, a runtime tracker) or one sensor of an external system (a Kinect joint, an IMU,
//! a Lighthouse tracker). Every sample is tagged with its [`StreamId`].
//!
//! Frames: a runtime sample is `stage_from_device`; an external sample is `ext_from_sensor`, in
//! its own system's space, which the engine has to calibrate. Time: `arrival` is when the sample
//! reached the host (host clock); `source_time`, when the source stamped it and that stamp is
//! already on the host clock, else `None`. Covariances are in the tangent space of the value under
//! the right perturbation (`x ⊕ δ = x · Exp(δ)`), ordered `[ρ; θ]` for poses, in m² and rad².

use nalgebra::{Isometry3, Matrix3, Matrix6, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::fmt;

use crate::time::Timestamp;

/// Index of a stream in the engine's registry.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Debug, Serialize, Deserialize)]
#[serde(transparent)]
pub struct StreamId(pub u32);

/// Index of an external tracking system in the engine's registry.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Debug, Serialize, Deserialize)]
#[serde(transparent)]
pub struct SystemId(pub u32);

/// What a runtime device is, as the runtime tells it.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceRole {
    Head,
    LeftHand,
    RightHand,
    Tracker,
}

impl DeviceRole {
    pub fn name(self) -> &'static str {
        match self {
            DeviceRole::Head => "head",
            DeviceRole::LeftHand => "left_hand",
            DeviceRole::RightHand => "right_hand",
            DeviceRole::Tracker => "tracker",
        }
    }
}

/// What a stream measures.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StreamKind {
    /// Full 6DoF pose.
    Pose,
    /// Position only (a point; its rotation is unknown).
    Position,
    /// Orientation only (an IMU; its yaw may drift).
    Orientation,
}

impl StreamKind {
    pub fn has_position(self) -> bool {
        matches!(self, StreamKind::Pose | StreamKind::Position)
    }
    pub fn has_rotation(self) -> bool {
        matches!(self, StreamKind::Pose | StreamKind::Orientation)
    }
}

/// Where a stream comes from.
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "origin")]
pub enum StreamOrigin {
    /// A device of the VR runtime, in stage space, near-exact.
    Runtime { role: DeviceRole },
    /// A sensor of an external system, in that system's own space.
    External { system: SystemId },
}

/// A stream as registered with the engine.
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct StreamInfo {
    /// The label the source publishes ("HandLeft", "3", "left_hand", ...).
    pub name: String,
    pub origin: StreamOrigin,
    pub kind: StreamKind,
}

impl StreamInfo {
    pub fn is_runtime(&self) -> bool {
        matches!(self.origin, StreamOrigin::Runtime { .. })
    }
    pub fn system(&self) -> Option<SystemId> {
        match self.origin {
            StreamOrigin::External { system } => Some(system),
            StreamOrigin::Runtime { .. } => None,
        }
    }
}

/// An external system as registered with the engine.
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct SystemInfo {
    pub name: String,
    /// The kind of its streams.
    pub kind: StreamKind,
}

/// One measured value with its covariance.
// Samples are small `Copy` values kept by the thousand in histories and queues; boxing the pose
// covariance would cost an allocation per sample to save ~250 bytes on the other variants.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Measurement {
    Pose { pose: Isometry3<f64>, cov: Matrix6<f64> },
    Position { position: Vector3<f64>, cov: Matrix3<f64> },
    Orientation { rotation: UnitQuaternion<f64>, cov: Matrix3<f64> },
}

/// Why a sample was refused.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Rejection {
    UnknownStream,
    /// The sample's kind differs from the stream's registered kind.
    WrongKind,
    /// NaN or infinite values, a non-unit quaternion, or a covariance that is not usable.
    NonFinite,
    /// Older than what the stream's history still holds.
    TooOld,
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Rejection::UnknownStream => "unknown stream",
            Rejection::WrongKind => "measurement kind differs from the stream's kind",
            Rejection::NonFinite => "non-finite value, non-unit rotation or unusable covariance",
            Rejection::TooOld => "sample older than the stream's history",
        })
    }
}

impl Measurement {
    pub fn kind(&self) -> StreamKind {
        match self {
            Measurement::Pose { .. } => StreamKind::Pose,
            Measurement::Position { .. } => StreamKind::Position,
            Measurement::Orientation { .. } => StreamKind::Orientation,
        }
    }

    /// A pose view of the value: position-only values get the identity rotation, orientation-only
    /// values the zero translation. Check [`Measurement::kind`] before trusting the missing part.
    pub fn as_pose(&self) -> Isometry3<f64> {
        match self {
            Measurement::Pose { pose, .. } => *pose,
            Measurement::Position { position, .. } => {
                Isometry3::from_parts((*position).into(), UnitQuaternion::identity())
            }
            Measurement::Orientation { rotation, .. } => {
                Isometry3::from_parts(Vector3::zeros().into(), *rotation)
            }
        }
    }

    /// Whether the value is finite, its rotation unit length, and its covariance finite with a
    /// non-negative diagonal. Bad input is dropped and counted, never fused.
    pub fn is_valid(&self) -> bool {
        fn unit(q: &UnitQuaternion<f64>) -> bool {
            let n = q.as_ref().coords.norm();
            n.is_finite() && (n - 1.0).abs() < 1e-6
        }
        fn cov_ok<const N: usize>(c: &nalgebra::SMatrix<f64, N, N>) -> bool {
            c.iter().all(|v| v.is_finite()) && (0..N).all(|i| c[(i, i)] >= 0.0)
        }
        match self {
            Measurement::Pose { pose, cov } => {
                pose.translation.vector.iter().all(|v| v.is_finite())
                    && unit(&pose.rotation)
                    && cov_ok(cov)
            }
            Measurement::Position { position, cov } => {
                position.iter().all(|v| v.is_finite()) && cov_ok(cov)
            }
            Measurement::Orientation { rotation, cov } => unit(rotation) && cov_ok(cov),
        }
    }

    /// An isotropic covariance for a pose with the given per-axis position and rotation sigmas.
    pub fn pose_cov(position_sigma_m: f64, rotation_sigma_rad: f64) -> Matrix6<f64> {
        let p = position_sigma_m * position_sigma_m;
        let r = rotation_sigma_rad * rotation_sigma_rad;
        Matrix6::from_diagonal(&nalgebra::Vector6::new(p, p, p, r, r, r))
    }
}

/// One sample pushed into the engine.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct Sample {
    pub stream: StreamId,
    /// When it reached the host, on the host clock.
    pub arrival: Timestamp,
    /// When it was true, if the source stamped it on the host clock (runtime poses do).
    pub source_time: Option<Timestamp>,
    pub value: Measurement,
}

impl Sample {
    /// The best known time at which the value was true before any latency correction.
    pub fn time(&self) -> Timestamp {
        self.source_time.unwrap_or(self.arrival)
    }
}

/// One joint of a [`HandSample`]: `stage_from_joint` in the XR_EXT_hand_tracking joint frame.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct HandJointSample {
    pub stage_from_joint: Isometry3<f64>,
    /// Joint-to-skin distance (m).
    pub radius: f64,
    /// The runtime gave both VALID bits: the pose is usable.
    pub valid: bool,
    /// The runtime gave both TRACKED bits: the joint was really observed.
    pub tracked: bool,
}

/// One hand of the runtime's own hand tracking (XR_EXT_hand_tracking): its 26 joints, in
/// `XrHandJointEXT` order, in stage space. Like a runtime device pose it needs no calibration;
/// `time` is when the joints were true (host clock, from the query's XrTime), `arrival` when they
/// reached the host.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct HandSample {
    pub side: crate::skeleton::Side,
    pub time: Timestamp,
    pub arrival: Timestamp,
    pub joints: [HandJointSample; crate::skeleton::HAND_JOINT_COUNT],
}

impl HandSample {
    /// Whether every joint is finite with a unit rotation and a non-negative radius (the same
    /// tolerance as [`Measurement::is_valid`]).
    pub fn is_valid(&self) -> bool {
        self.joints.iter().all(|j| {
            let n = j.stage_from_joint.rotation.as_ref().coords.norm();
            j.stage_from_joint.translation.vector.iter().all(|v| v.is_finite())
                && n.is_finite()
                && (n - 1.0).abs() < 1e-6
                && j.radius.is_finite()
                && j.radius >= 0.0
        })
    }
}

/// One joint of a [`BodySample`]: the pose of a body segment's frame (the
/// [`crate::skeleton`] segment convention, not the extension's joint frame).
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct BodyJointSample {
    pub stage_from_segment: Isometry3<f64>,
    /// The runtime gave both TRACKED bits: the joint was really observed, not inferred.
    pub tracked: bool,
}

/// The runtime's own body tracking (XR_FB_body_tracking and its kin) at one time: per segment
/// (indexed by [`crate::motion::Segment::index`]) the pose its joint set reports for that
/// segment, where the runtime said it was valid (`None` elsewhere). Stage space; `time` when the
/// joints were true (host clock, from the query's XrTime), `arrival` when they reached the host.
/// Like a runtime device pose it needs no calibration.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct BodySample {
    pub time: Timestamp,
    pub arrival: Timestamp,
    pub joints: [Option<BodyJointSample>; crate::motion::SEGMENT_COUNT],
}

impl BodySample {
    /// Whether every present joint is finite with a unit rotation (the tolerance of
    /// [`Measurement::is_valid`]).
    pub fn is_valid(&self) -> bool {
        self.joints.iter().flatten().all(|j| {
            let n = j.stage_from_segment.rotation.as_ref().coords.norm();
            j.stage_from_segment.translation.vector.iter().all(|v| v.is_finite())
                && n.is_finite()
                && (n - 1.0).abs() < 1e-6
        })
    }
}
