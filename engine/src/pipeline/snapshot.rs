//! What the engine believes at one step: links, latencies, calibrations and the fused skeleton,
//! each with its uncertainty and a state, so that the next stage, the user and the reports can
//! trust or refuse it.
//!
//! Frames and units as everywhere: `stage_from_ext` maps an external system's coordinates into
//! stage space; lengths in metres, angles in radians, times on the host clock.

use nalgebra::{Isometry3, Matrix6, Vector3};
use serde::{Deserialize, Serialize};

use crate::motion::Segment;
use crate::skeleton::{HandJoint, Side};
use crate::stream::{StreamId, SystemId};
use crate::time::{Duration, Timestamp};

/// Which stages were built into the engine that made a snapshot.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default, Serialize, Deserialize)]
pub struct StagePresence {
    pub latency: bool,
    pub identification: bool,
    pub calibration: bool,
    pub fusion: bool,
}

/// How far a stage trusts one of its estimates.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimateState {
    /// Not enough informative data yet.
    Unknown,
    /// An estimate exists but is not yet trusted.
    Tentative,
    /// Trusted.
    Confident,
}

/// Latency of one external system: `host_time = source_time + latency`.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct LatencyEstimate {
    pub system: SystemId,
    pub latency: Duration,
    /// 1σ uncertainty.
    pub sigma: Duration,
    pub state: EstimateState,
}

/// State of one external stream's link hypothesis.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkState {
    /// The leading hypothesis, not yet committed; never counts as a link.
    Candidate,
    /// Committed: the stream is rigidly attached to `device`.
    Linked,
}

/// One external stream's belief: rigidly attached to a runtime device, or to nothing.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct Link {
    /// The external stream.
    pub stream: StreamId,
    /// The runtime device stream it is attached to; `None` means "attached to nothing".
    pub device: Option<StreamId>,
    pub state: LinkState,
    /// The hypothesis's score (log-likelihood ratio against the runner-up; higher is surer).
    pub score: f64,
    /// The rigid offset `device_from_sensor`, when the stage has one.
    pub device_from_sensor: Option<Isometry3<f64>>,
}

impl Link {
    /// The device this stream is committed to, if any.
    pub fn linked_device(&self) -> Option<StreamId> {
        match self.state {
            LinkState::Linked => self.device,
            LinkState::Candidate => None,
        }
    }
}

/// Calibration state of one external system.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CalibrationState {
    Uncalibrated,
    Refining,
    Calibrated,
}

impl CalibrationState {
    pub fn name(self) -> &'static str {
        match self {
            CalibrationState::Uncalibrated => "uncalibrated",
            CalibrationState::Refining => "refining",
            CalibrationState::Calibrated => "calibrated",
        }
    }
}

/// One external system's calibration.
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct SystemCalibration {
    pub system: SystemId,
    pub state: CalibrationState,
    /// The answer currently served (blended while a correction is applied).
    pub stage_from_ext: Isometry3<f64>,
    /// Covariance of `stage_from_ext` in its right tangent space `[ρ; θ]` (m², rad²).
    pub covariance: Matrix6<f64>,
    /// Set while the stage believes the system was moved and a new answer is being built.
    pub fault: bool,
    /// Why the motion so far cannot calibrate this system (single-axis rotation, ...), if so.
    pub degenerate: Option<String>,
    /// Per committed link: the rigid offset X and the residuals of recent samples against the
    /// current answer (empty when the stage has no per-link estimates).
    #[serde(default)]
    pub links: Vec<LinkCalibration>,
    /// Whether this answer came from a calibration store, and what validation made of it.
    #[serde(default)]
    pub store: Option<StoreUse>,
    /// How the answer was found.
    #[serde(default)]
    pub method: CalibrationMethod,
}

/// How a system's calibration was found.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CalibrationMethod {
    /// From rigid links to runtime devices (AX = YB).
    #[default]
    Links,
    /// From the body's kinematics: an orientation suit's posture against the headset
    /// ([`crate::calibrate::kinematic`]).
    Kinematics,
}

impl CalibrationMethod {
    pub fn name(self) -> &'static str {
        match self {
            CalibrationMethod::Links => "links",
            CalibrationMethod::Kinematics => "kinematics",
        }
    }
}

/// One link's part of a system calibration.
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct LinkCalibration {
    /// The external stream.
    pub stream: StreamId,
    /// What it is attached to: a runtime device, or (chained) another system's stream.
    pub reference: StreamId,
    /// `reference_from_sensor`; for a position-only stream its translation is the lever arm and
    /// its rotation identity; for an orientation-only stream its translation is zero.
    pub reference_from_sensor: Isometry3<f64>,
    /// Covariance of X in its right tangent space `[ρ; θ]` (unused blocks zero).
    pub covariance: Matrix6<f64>,
    /// RMS residual of the samples used, translation (m) and rotation (rad).
    pub rms_position: f64,
    pub rms_rotation: f64,
    /// Samples in the solve.
    pub samples: usize,
    /// The solve's posterior variance factor (χ²/dof against the noise model; ≈ 1 is right).
    pub noise_scale: f64,
}

/// What became of a calibration loaded from a store.
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "status")]
pub enum StoreUse {
    /// Served since start, being checked against fresh data.
    Validating,
    /// Fresh data agreed with it.
    Validated { at: Timestamp },
    /// Fresh data contradicted it (the system moved between runs); it was dropped.
    Discarded { at: Timestamp },
}

/// Which joint a [`FusedJoint`] is: a canonical body segment or one of the 26 OpenXR hand joints.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "type")]
pub enum JointId {
    Body { segment: Segment },
    Hand { side: Side, joint: HandJoint },
}

/// Where a fused joint's pose comes from.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JointSource {
    /// The runtime's own device (head, controllers): the anchor, copied exactly.
    Runtime,
    /// The articulated filter, from external sensors and the anchors.
    Fused,
    /// No sensor of its own: the model's plausible pose, carried by its neighbours.
    Model,
    /// A hand with no finger source: a relaxed hand anchored at the controller.
    Controller,
    /// A hand joint from the runtime's own hand tracking (XR_EXT_hand_tracking), fresh.
    NativeHand,
}

/// One fused joint, in stage space, at the snapshot's skeleton time.
///
/// Body joints use the segment frame (the BVH/VMC joint frame: in the rest pose every segment
/// frame is the body frame, X to the user's left, Y up, Z forward); hand joints use the
/// XR_EXT_hand_tracking joint frame (+Z back along the bone, +Y out of the back of the hand).
#[derive(Clone, Copy, PartialEq, Debug, Serialize, Deserialize)]
pub struct FusedJoint {
    pub id: JointId,
    /// The body segment this joint belongs to (for hand joints: the hand).
    pub segment: Segment,
    pub stage_from_joint: Isometry3<f64>,
    /// Stage-frame velocities (m/s, rad/s).
    pub linear_velocity: Vector3<f64>,
    pub angular_velocity: Vector3<f64>,
    /// 1σ position uncertainty (m) and rotation uncertainty (rad).
    pub position_sigma: f64,
    pub rotation_sigma: f64,
    /// The pose is usable (OpenXR `VALID`).
    pub valid: bool,
    /// A sensor really observed it recently (OpenXR `TRACKED`).
    pub tracked: bool,
    pub source: JointSource,
    /// Distance from the joint to the skin (m), as XR_EXT_hand_tracking reports it.
    pub radius: f64,
}

impl FusedJoint {
    /// The body segment, if this is a body joint.
    pub fn body_segment(&self) -> Option<Segment> {
        match self.id {
            JointId::Body { segment } => Some(segment),
            JointId::Hand { .. } => None,
        }
    }
}

/// The fused skeleton: every body segment, then both hands (left first) when fusion provides
/// them.
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct Skeleton {
    pub time: Timestamp,
    pub joints: Vec<FusedJoint>,
}

impl Skeleton {
    /// The body joint of `segment`, if present.
    pub fn body(&self, segment: Segment) -> Option<&FusedJoint> {
        self.joints.iter().find(|j| j.id == JointId::Body { segment })
    }
    /// A hand joint, if present.
    pub fn hand(&self, side: Side, joint: HandJoint) -> Option<&FusedJoint> {
        self.joints.iter().find(|j| j.id == JointId::Hand { side, joint })
    }
}

/// Counters of the engine's input.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default, Serialize, Deserialize)]
pub struct EngineStats {
    pub accepted: u64,
    pub rejected_unknown_stream: u64,
    pub rejected_wrong_kind: u64,
    pub rejected_non_finite: u64,
    pub rejected_too_old: u64,
    /// Native body joints (a runtime's own body tracking) the fusion's gate refused as
    /// outliers. Absent in snapshots stored before it existed.
    #[serde(default)]
    pub native_body_gated: u64,
}

/// Everything the engine believes at one step.
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct Snapshot {
    pub time: Timestamp,
    pub stages: StagePresence,
    pub latency: Vec<LatencyEstimate>,
    pub links: Vec<Link>,
    pub calibrations: Vec<SystemCalibration>,
    pub skeleton: Option<Skeleton>,
    /// Where the fusion has placed each unnamed, unlinked tracker it put on a segment (from the
    /// user's movement), in stream-id order; trackers on no segment are absent. Absent in
    /// snapshots stored before it existed.
    #[serde(default)]
    pub assignments: Vec<TrackerAssignment>,
    pub stats: EngineStats,
}

/// One tracker's segment as the fusion's assignment has committed it.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Serialize, Deserialize)]
pub struct TrackerAssignment {
    pub stream: StreamId,
    pub segment: Segment,
}

impl Snapshot {
    pub fn empty(stages: StagePresence) -> Self {
        Snapshot {
            time: Timestamp::ZERO,
            stages,
            latency: Vec::new(),
            links: Vec::new(),
            calibrations: Vec::new(),
            skeleton: None,
            assignments: Vec::new(),
            stats: EngineStats::default(),
        }
    }

    pub fn link_of(&self, stream: StreamId) -> Option<&Link> {
        self.links.iter().find(|l| l.stream == stream)
    }
    pub fn latency_of(&self, system: SystemId) -> Option<&LatencyEstimate> {
        self.latency.iter().find(|l| l.system == system)
    }
    pub fn calibration_of(&self, system: SystemId) -> Option<&SystemCalibration> {
        self.calibrations.iter().find(|c| c.system == system)
    }
}
