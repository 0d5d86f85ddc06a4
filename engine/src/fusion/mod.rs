//! Skeleton fusion: one articulated body and two hands from the runtime's devices and every
//! calibrated external stream ([`SkeletonFusion`], the engine's [`FusionStage`]).
//!
//! # Frames, units, time
//! Everything is in stage space (the runtime's), metres, radians; body segment frames follow
//! [`crate::skeleton`] (rest pose = body frame, X left, Y up, Z forward). An external sample
//! `ext_from_sensor` becomes `stage_from_sensor = stage_from_ext · ext_from_sensor` through its
//! system's served calibration. Time is the host clock passed in by [`StepContext::now`]: an
//! external sample was true at `sample.time() - latency` (the latency stage's estimate); a
//! runtime sample at its own stamp.
//!
//! # How a step works (why it is built this way)
//! - The filter ([`filter::Body`]) runs *behind* the present, at `now - max latency` of the
//!   active external systems, so the late external samples are fused at the time they were true,
//!   in time order, with the runtime's poses at those same times taken from their histories.
//!   Samples that still arrive behind the filter (jitter, reordering) are fused at the filter's
//!   time with their noise inflated by how stale they are.
//! - The output is a copy of the filter brought to the asked-for time without extrapolating its
//!   velocities (see `SkeletonFusion::output_body`), pulled onto the runtime's own head and hand
//!   poses at that time, the anchors; head and hands are then reported as exactly the runtime's
//!   poses composed with the learned device-to-segment offsets, so they match the runtime to
//!   rounding. The other joints' corrections reach the output through [`smooth`] (bounded-rate
//!   blending), so no update, reacquired joint or re-solved calibration makes them jump.
//! - A system whose calibration is in a fault state is not fused until the fault clears.
//! - Each external stream is put on a segment by its link (a tracker on a runtime device) or by
//!   its name (Kinect joints, VMC bones, IMU body parts; [`crate::skeleton::segment_for_name`]).
//!   Named skeleton joints define their segment's frame; orientation-only IMUs define theirs
//!   too, with their bones laid out from the start pose (an IMU leg's knee bend at the start
//!   corrected from the knee's hinge, [`knee_hinge`]; the torso's length, when the hips and
//!   legs are IMUs only, from the head's motion over a planted foot, [`body_size`]); a linked
//!   tracker's offset on its segment is learned from the data before it is fused. The runtime
//!   devices' offsets on head and hands are learned from named skeleton joints when there are
//!   any, else taken from the body template (the head joint below and behind the eyes, in the
//!   headset's own frame; hands at the controllers).
//! - A tracker with neither a name nor a link is placed by its movement ([`assign`]): the
//!   segment it is worn on, or none (a decoy). Its mount rotation on that segment is learned
//!   first (against the headset's heading for the torso and legs, whose rest frames face it on
//!   average; against the filter's own arm for the arms), then it is fused as a 6DoF
//!   measurement: the position of the segment's nominal point (the joint, or the middle of a
//!   limb's bone; for the hips the joint moved across the body by where the head's mean says
//!   the tracker sits, [`hips_lever`]) and the segment's rotation. A foot tracker places the
//!   whole leg: the knee by two-bone inverse kinematics ([`limb_ik`]) from the hip joint,
//!   bending towards the foot's forward axis, with the leg's length learned from the foot's
//!   reach, fused as rotation measurements of the upper and lower leg (on the output, a knee
//!   that a named joint measures stays, and the foot reaches its tracker by turning the shin
//!   and thigh). Beside a named joint of the same segment, an assigned tracker's noise carries
//!   its unknown place on the segment (`NOMINAL_POINT_SIGMA_M`).
//! - An arm that nothing but its controller sees (no arm sensor for a second) is placed by
//!   two-bone inverse kinematics between the filter's shoulder joint and the controller, the
//!   elbow pointing back from the torso ([`arm_ik`]), in the filter and on the output copy.
//! - Bone lengths come from the headset height (template scale) and are then learned from
//!   skeleton streams that see both ends of a bone.
//! - Outliers are gated by Mahalanobis distance; a stream gated many times in a row is let back
//!   with its noise inflated to the gate, so a real change is followed instead of refused
//!   forever. A named joint that the gate refuses most of the time while its system is sound
//!   (its joints on the runtime's devices agree with them) is trusted past the gate until it
//!   fits again: the body is what is wrong there (an arm folded the wrong way), and one inflated
//!   sample in sixteen could not bring it back as fast as the user moves. A joint's correction
//!   per update is capped, so a reacquired joint glides back.
//! - A teleport of the headset (a recentred space, a looping clip) restarts the body from the
//!   next samples, keeping what was learned of the user; samples true less than
//!   `RESTART_FRESH_MARGIN` after the restart are not fused (their true time is known only to
//!   the timing's error, and one from before the teleport drags the new body back).
//! - The hands are the relaxed hand model on the hand segment (the controller), unless the
//!   runtime's own hand tracking is a finger source ([`fingers`]): then they are its joints,
//!   blended in and out without jumps.
//! - The runtime's own body tracking ([`crate::stream::BodySample`], one pose per segment) is
//!   one more measurement source, like a named skeleton system that needs no calibration and no
//!   latency: each joint the runtime marked tracked is fused as the pose of its segment at the
//!   sample's own time, gated like any stream, with the noise of [`NativeBodyConfig`]; joints it
//!   only inferred are not fused. Its bone vectors are learned from the joints of one sample.
//!   Segments anchored on a runtime device (head, hands) are not fused from it (the runtime
//!   derives those joints from the same devices, less precisely than their poses): there it
//!   teaches where the device sits on the segment, as a named skeleton joint does.

pub mod arm_ik;
pub mod arm_reach;
pub mod assign;
pub mod body_size;
pub mod filter;
pub mod fingers;
pub mod hips_lever;
pub mod knee_hinge;
pub mod limb_ik;
pub mod neck;
pub mod one_euro;
pub mod points;
pub mod smooth;

#[cfg(test)]
mod tests;

use std::collections::{BTreeMap, HashMap};

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3};

use crate::math::so3;
use crate::motion::{Segment, SEGMENT_COUNT};
use crate::pipeline::{
    CalibrationState, FusedJoint, FusionStage, JointId, JointSource, LatencyEstimate, Link,
    Skeleton, StepContext, SystemCalibration, TrackerAssignment,
};
use crate::skeleton::{
    hand_segment_from_xr_wrist, relaxed_hand, segment_for_name, segment_of_role, BodyTemplate,
    HandJoint, Side, HAND_JOINT_RADII_M,
};
use crate::stream::{Measurement, StreamId, StreamKind, StreamOrigin, SystemId};
use crate::time::{Duration, Timestamp};
use filter::{Body, Bone, UpdateOutcome};

/// Position noise (m) with which the filter itself takes the anchors: the runtime is far more
/// precise, but the model (bone lengths, device offsets) is not; tighter values make each
/// correction kick the whole chain (measured: 5 mm gave 2x the error of 30 mm on kinect-skeleton).
const ANCHOR_FILTER_SIGMA_M: f64 = 0.03;

/// Samples of an assigned tracker averaged into its mount rotation before its rotation (and a
/// limb's position) is fused, and the cap on the running mean's count (it keeps following a
/// strap that slips, over about this many samples).
const MOUNT_MIN_SAMPLES: f64 = 60.0;
const MOUNT_CAP_SAMPLES: f64 = 2000.0;

/// Noise (rad) of the leg rotations a foot tracker implies through the knee's inverse
/// kinematics ([`limb_ik`]): the model's error (bone lengths, the hip joint, the mount), not
/// the tracker's. The twist about the bone is not seen at all.
const LEG_IK_SIGMA_RAD: f64 = 0.05;
const LEG_IK_TWIST_SIGMA_RAD: f64 = 1.0;
/// A foot tracker farther than this many leg lengths from the hip joint is an outlier.
const LEG_REACH_GATE: f64 = 1.5;
/// A measurement whose position noise (with the model floor and the calibration's) is under
/// this comes from a precise tracker (Lighthouse-class, not a camera skeleton).
const PRECISE_SIGMA_M: f64 = 0.01;
/// How far (m, per axis) an assigned tracker may sit from the nominal point of its segment (a
/// strap's place on the body), added to its noise where a named joint measures the segment.
const NOMINAL_POINT_SIGMA_M: f64 = 0.04;

/// A precise tracker's pose is extrapolated to the output time over its system's latency and at
/// most this much more (the age of its newest sample: a late or missing one); beyond that it is
/// not an output anchor. (A flat 50 ms, the latency included, held the feet of a 45 ms, 60 Hz
/// tracker system off their trackers most of the time: feet 46 -> 93-110 mm.)
const TRACKER_ANCHOR_MAX_EXTRAPOLATION: Duration = Duration(50_000_000);
/// Noise (m, rad) with which the output copy is pulled onto a tracker anchor (near-exact: the
/// joint is reported as the tracker's anyway; the pull places the chain next to it).
const TRACKER_ANCHOR_SIGMA_M: f64 = 0.002;
const TRACKER_ANCHOR_SIGMA_RAD: f64 = 0.01;
/// Faster than a body part moves (m/s): a kicking foot reaches about 10.
const TRACKER_MAX_SPEED_M_S: f64 = 15.0;

/// An arm nothing measured for this long is placed by the controller alone ([`arm_ik`]).
const ARM_UNSEEN_AFTER: Duration = Duration(1_000_000_000);
/// Noise (rad) with which the output copy takes the arm's inverse kinematics (near-exact: the
/// output's elbow is the rule's, the filter's a blend of it and its own chain).
const ARM_IK_OUTPUT_SIGMA_RAD: f64 = 0.01;

/// After a restart of the body, its filter takes only external samples true at least this long
/// after it: their true time is known only to the arrival jitter and the latency's error, and
/// one from before a teleport, fused into the body just laid out, dragged it towards where the
/// user had been for good (a 15 Hz skeleton on a looping clip: 60-75 cm for the rest of the
/// run). (The layout itself keeps taking samples from the restart on: measured, holding it
/// back too changed nothing there and moved kinect-bumped's largest step after the bump.)
const RESTART_FRESH_MARGIN: Duration = Duration(30_000_000);

/// A learned bone sample (a named joint from its nearest named ancestor) longer than this (m) is
/// dropped: the longest such span on a person, the hips to the head, is about 0.6 m.
const MAX_LEARNED_BONE_M: f64 = 1.5;

/// Gain of a source's running share of gated samples.
const GATED_RATE_GAIN: f64 = 0.1;
/// A named-joint system whose joints on the runtime's devices sit within this of them (m,
/// running mean) has a sound calibration: a joint of it that the gate then keeps refusing
/// shows where the body is wrong (an elbow on the wrong side, a layout from stale samples),
/// and is trusted ([`TRUST_GATED_RATE`]).
const AGREEING_SYSTEM_M: f64 = 0.15;
/// A named joint of a sound system whose share of refused samples passes the first is trusted
/// (fused without the gate) until the share falls under the second.
const TRUST_GATED_RATE: (f64, f64) = (0.8, 0.2);

/// Samples true less than this after the filter's time are fused at the filter's time.
const PREDICT_BUCKET: Duration = Duration(4_000_000);

/// Tunables of the fusion stage.
#[derive(Clone, Debug)]
pub struct FusionConfig {
    /// A joint counts as tracked this long after a sensor last observed it (s).
    pub tracked_window_s: f64,
    /// Extra lag of the filter behind `now - latency`, for arrival jitter (s).
    pub lag_margin_s: f64,
    /// Mahalanobis² gate for 3-D residuals (χ²₃ at 99.9 %).
    pub gate: f64,
    /// Consecutive gated samples after which a stream is let back in.
    pub regate_after: u32,
    /// Largest move of a measured point one external update may cause (m).
    pub max_step_m: f64,
    /// Model-error floor added to every external measurement (m, rad).
    pub position_floor_m: f64,
    pub rotation_floor_rad: f64,
    /// Bones a position measurement may move (external streams, anchors).
    pub external_depth: usize,
    pub anchor_depth: usize,
    /// How long to wait for every external stream's first sample before starting (s).
    pub start_wait_s: f64,
    /// Extrapolate the filter's velocities from its time to the output time (see
    /// `SkeletonFusion::output_body`; off by default).
    pub extrapolate_output: bool,
    /// How corrections are blended into the output.
    pub blend: smooth::BlendConfig,
    /// The runtime's hand tracking as a finger source.
    pub fingers: fingers::FingerConfig,
    /// The runtime's body tracking as a measurement source.
    pub native_body: NativeBodyConfig,
    /// Learn where the elbow sits in an upper-arm IMU's frame from the controller's reach
    /// ([`arm_reach`]; on by default).
    pub learn_elbows: bool,
    /// Correct an IMU leg's start layout for a bent-knee start from the knee's hinge
    /// ([`knee_hinge`]; on by default).
    pub learn_knees: bool,
    /// Learn an orientation-only body's torso and leg lengths from the head's motion over a
    /// planted foot and the floor ([`body_size`]; on by default).
    pub learn_body_size: bool,
    /// Give an unmeasured neck between the headset and a torso IMU its share of the head's
    /// turn on the torso ([`neck`]; on by default).
    pub neck_share: bool,
    /// Let a controller's anchor move only the hand and forearm when an IMU measures the upper
    /// arm (on by default; off: also the upper arm and the clavicle, as for any other body).
    pub imu_arm_anchor: bool,
    /// Place an arm nothing but its controller sees by two-bone inverse kinematics between the
    /// shoulder joint and the controller ([`arm_ik`]; on by default).
    pub arm_ik: bool,
}

/// The noise model of the runtime's own body tracking.
#[derive(Clone, Copy, Debug)]
pub struct NativeBodyConfig {
    /// 1σ per axis of a tracked joint's position (m).
    pub position_sigma_m: f64,
    /// 1σ per axis of a tracked joint's rotation (rad).
    pub rotation_sigma_rad: f64,
}

impl Default for NativeBodyConfig {
    fn default() -> Self {
        // Inside-out body estimators (a headset's cameras seeing arms and torso, legs inferred)
        // are 2-5 cm off per joint; their joint frames are a model's, so rotations are looser.
        NativeBodyConfig { position_sigma_m: 0.035, rotation_sigma_rad: 10f64.to_radians() }
    }
}

impl Default for FusionConfig {
    fn default() -> Self {
        FusionConfig {
            tracked_window_s: 0.25,
            lag_margin_s: 0.008,
            gate: 40.0,
            regate_after: 15,
            max_step_m: 0.2,
            position_floor_m: 0.004,
            rotation_floor_rad: 1.0f64.to_radians(),
            external_depth: 2,
            anchor_depth: 5,
            start_wait_s: 1.0,
            extrapolate_output: false,
            blend: smooth::BlendConfig::default(),
            fingers: fingers::FingerConfig::default(),
            native_body: NativeBodyConfig::default(),
            learn_elbows: true,
            learn_knees: true,
            learn_body_size: true,
            neck_share: true,
            imu_arm_anchor: true,
            arm_ik: true,
        }
    }
}

/// How an external stream contributes.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Semantics {
    /// A named joint of a skeleton system: its frame is the segment's frame.
    NamedJoint,
    /// An IMU on a named body part: its frame defines the segment's frame.
    NamedImu,
    /// A named point (position only).
    NamedPoint,
    /// A tracker linked to a runtime device: its offset on the segment is learned first.
    LinkedTracker,
    /// A tracker with no name and no link: its segment is found from the movement
    /// ([`assign`]) and it is fused as a position of that segment's nominal point.
    AssignedTracker,
    /// A joint of the runtime's own body tracking: the pose of its segment, in stage space.
    NativeJoint,
}

/// Where a pending measurement comes from.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Origin {
    Stream(StreamId),
    /// The runtime's own body tracking, for this segment.
    NativeBody(Segment),
}

/// The system of [`Semantics::NativeJoint`] sources: never registered, never calibrated.
const NATIVE_BODY_SYSTEM: SystemId = SystemId(u32::MAX);

/// A running mean of poses (translation mean, rotation mean by tangent increments).
#[derive(Clone, Copy, Debug)]
struct MeanPose {
    pose: Isometry3<f64>,
    n: f64,
}

impl MeanPose {
    fn new() -> Self {
        MeanPose { pose: Isometry3::identity(), n: 0.0 }
    }
    /// Adds a sample; the weight floors at `1/cap` so the mean keeps following slow changes.
    fn add(&mut self, x: &Isometry3<f64>, cap: f64) {
        self.n = (self.n + 1.0).min(cap);
        let w = 1.0 / self.n;
        let t = self.pose.translation.vector.lerp(&x.translation.vector, w);
        let r = so3::plus(&self.pose.rotation, &(so3::minus(&x.rotation, &self.pose.rotation) * w));
        self.pose = Isometry3::from_parts(Translation3::from(t), r);
    }
}

#[derive(Clone, Debug)]
struct Source {
    system: SystemId,
    segment: Segment,
    kind: StreamKind,
    semantics: Semantics,
    /// The device it is linked to (linked trackers).
    device: Option<StreamId>,
    /// Learned `segment_from_sensor` (linked trackers).
    offset: MeanPose,
    /// The segment assignment (assigned trackers).
    assigner: Option<Box<assign::Assigner>>,
    gated_in_a_row: u32,
    rejected: u64,
    /// Running share of its samples the gate refused (gain [`GATED_RATE_GAIN`]), and whether it
    /// is trusted past the gate for now ([`TRUST_GATED_RATE`]).
    gated_rate: f64,
    trusted: bool,
    /// Its last sample's position noise was under [`PRECISE_SIGMA_M`].
    precise: bool,
}

impl Source {
    /// A source not yet gated, placed or linked to a device.
    fn new(system: SystemId, segment: Segment, kind: StreamKind, semantics: Semantics) -> Self {
        Source {
            system,
            segment,
            kind,
            semantics,
            device: None,
            offset: MeanPose::new(),
            assigner: None,
            gated_in_a_row: 0,
            rejected: 0,
            gated_rate: 0.0,
            trusted: false,
            precise: false,
        }
    }
}

#[derive(Clone, Debug)]
struct Anchor {
    stream: StreamId,
    segment: Segment,
    /// `segment_from_device`.
    segment_from_device: Isometry3<f64>,
    /// Learned `device_from_segment` from named joints of the same segment.
    learned: MeanPose,
}

#[derive(Clone, Copy, Debug)]
struct Pending {
    t: Timestamp,
    from: Origin,
    /// `stage_from_sensor` (rotation meaningful for pose/orientation kinds).
    pose: Isometry3<f64>,
    pos_cov: Matrix3<f64>,
    rot_cov: Matrix3<f64>,
}

/// The fusion stage.
#[derive(Debug)]
pub struct SkeletonFusion {
    config: FusionConfig,
    body: Option<Body>,
    /// The filter's time.
    t_f: Timestamp,
    template: Option<BodyTemplate>,
    /// The relaxed hands at the template's scale (left, right), computed once.
    hands: Option<[[Isometry3<f64>; crate::skeleton::HAND_JOINT_COUNT]; 2]>,
    anchors: Vec<Anchor>,
    /// Ordered by stream id, so every rule that walks them (which stream names a segment) is
    /// the same in every process, unlike a hash map's order.
    sources: BTreeMap<StreamId, Option<Source>>,
    /// Heading offset per drifting (orientation) system: (ψ rad, variance rad²).
    yaw: HashMap<SystemId, (f64, f64)>,
    last_obs: [Option<Timestamp>; SEGMENT_COUNT],
    /// Learned bone vectors from named joints: (nearest measured ancestor, mean in its frame).
    bone_learn: [Option<(usize, Vector3<f64>, f64)>; SEGMENT_COUNT],
    pending: Vec<Pending>,
    first_head: Option<Timestamp>,
    /// Last arrival per external system (for "active").
    last_arrival: HashMap<SystemId, Timestamp>,
    last_anchor_t: Option<Timestamp>,
    /// This step's served calibration and latency per system.
    system_view: HashMap<SystemId, (Isometry3<f64>, Duration)>,
    /// The named-joint stream of each segment, if any.
    named_stream: [Option<StreamId>; SEGMENT_COUNT],
    /// The headset's previous position, to notice a teleport (a recentred space, a looped clip).
    last_head: Option<Vector3<f64>>,
    /// Per named-joint system: running mean distance (m) of its joints on anchored segments
    /// from where the runtime's devices put them, and when it was last updated.
    anchor_agreement: BTreeMap<SystemId, (f64, Timestamp)>,
    /// External samples true before this time are ignored (they predate a restart).
    reset_at: Option<Timestamp>,
    /// Bounded-rate blending of the filter's corrections into the output.
    blend: smooth::OutputBlend,
    /// Systems whose calibration is in a fault state (the calibrator believes the system was
    /// moved and is building a new answer): their samples are not fused meanwhile.
    faulted: Vec<SystemId>,
    /// Per side: the blend between the native hand tracking and the relaxed model.
    fingers: [fingers::FingerBlend; 2],
    /// Per segment: the runtime's body tracking as a source (gating state).
    native_sources: [Source; SEGMENT_COUNT],
    /// The time of the newest native body sample taken into `pending`.
    native_body_t: Option<Timestamp>,
    /// When a precise tracker (position noise under [`PRECISE_SIGMA_M`]) last placed each
    /// segment: the blend lets those follow at their own speed.
    precise_obs: [Option<Timestamp>; SEGMENT_COUNT],
    /// Per leg (left, right): its length learned from a foot tracker's reach.
    leg_length: [limb_ik::LimbLength; 2],
    /// Running mean of the sign of the headset's X axis along the user's left (negative: X is
    /// the user's right, as OpenXR defines it).
    head_x_left: f64,
    /// Per arm (left, right): the elbow's direction in an upper-arm IMU's frame, learned from
    /// the controller's reach ([`arm_reach`]); kept across restarts of the body.
    elbows: [Option<arm_reach::ElbowDirection>; 2],
    /// Per leg (left, right): the knee's hinge from its thigh and shin IMUs ([`knee_hinge`]),
    /// which corrects the start layout for a bent-knee start; kept across restarts.
    knees: [knee_hinge::KneeHinge; 2],
    /// Per hips tracker: where it sits on the hips, across the body ([`hips_lever::HipsLever`]).
    hips_levers: BTreeMap<StreamId, hips_lever::HipsLever>,
    /// The torso's and legs' lengths of a body whose hips and legs only IMUs see
    /// ([`body_size`]), with whether the present body is one; kept across restarts.
    body_size: Option<body_size::BodySize>,
    imu_body: bool,
    /// The neck's and head's layout rotations when an unmeasured neck takes its share of the
    /// head's turn on an IMU-measured torso ([`neck`]); `None` otherwise.
    neck_start: Option<neck::NeckStart>,
    /// Per arm (left, right): an orientation-only sensor measures the upper arm (set at the
    /// layout), so the controller's anchor reaches only the hand and forearm.
    imu_upper_arms: [bool; 2],
    /// The torso and leg scales the IMU body was last laid out at ([`Self::apply_body_size`]).
    applied_scales: Option<(f64, f64)>,
}

/// Books one gate decision on `s`: its running share of refused samples, and whether it is
/// trusted past the gate from its next sample on (a share above [`TRUST_GATED_RATE`]'s first
/// value while its system is `sound`; no longer once the share falls under the second, or the
/// system is not sound).
fn note_gate(s: &mut Source, gated: bool, sound: bool) {
    s.gated_rate += GATED_RATE_GAIN * (f64::from(u8::from(gated)) - s.gated_rate);
    if s.gated_rate > TRUST_GATED_RATE.0 && sound {
        s.trusted = true;
    } else if s.gated_rate < TRUST_GATED_RATE.1 || !sound {
        s.trusted = false;
    }
}

/// The body frame (X the user's left, Y up, Z forward) of a horizontal left axis (unit).
fn body_frame(left: &Vector3<f64>) -> UnitQuaternion<f64> {
    let up = Vector3::y();
    let fwd = left.cross(&up);
    UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
        Matrix3::from_columns(&[*left, up, fwd]),
    ))
}

fn is_arm(s: Segment) -> bool {
    use Segment::*;
    matches!(s, LeftUpperArm | RightUpperArm | LeftLowerArm | RightLowerArm)
}

/// Segments that barely move against their parent (the torso's inner joints, the clavicles):
/// a bone vector may be learned across them, as if they were rigid.
fn quasi_rigid(s: Segment) -> bool {
    use Segment::*;
    matches!(s, Spine | Chest | UpperChest | LeftShoulder | RightShoulder)
}

/// The ancestor of `s` in whose frame `s`'s joint may be learned as a fixed bone vector: the
/// nearest one for which `measured` holds, reached only across quasi-rigid segments (a moving
/// joint in between, such as the shoulder joint between the chest and the elbow, makes the
/// vector no bone).
fn bone_reference(s: Segment, measured: impl Fn(Segment) -> bool) -> Option<Segment> {
    let mut anc = s.parent();
    while let Some(a) = anc {
        if measured(a) {
            return Some(a);
        }
        if !quasi_rigid(a) {
            return None;
        }
        anc = a.parent();
    }
    None
}

/// Per side (left, right): the lower arm (its joint is the elbow) and the hand.
const ARMS: [(Segment, Segment); 2] =
    [(Segment::LeftLowerArm, Segment::LeftHand), (Segment::RightLowerArm, Segment::RightHand)];

/// Lays arm `side`'s upper-arm bone (the elbow from the shoulder joint) along `dir` in the
/// upper arm's frame, keeping its length.
fn set_elbow(body: &mut Body, side: usize, dir: &Vector3<f64>) {
    let j = ARMS[side].0.index();
    body.bones[j].offset = dir * body.bones[j].offset.norm();
    body.forward_subtree(j);
}

/// Per side (left, right): the upper leg, the lower leg (its joint is the knee) and the foot
/// (its joint is the ankle).
const LEGS: [(Segment, Segment, Segment); 2] = [
    (Segment::LeftUpperLeg, Segment::LeftLowerLeg, Segment::LeftFoot),
    (Segment::RightUpperLeg, Segment::RightLowerLeg, Segment::RightFoot),
];

/// Sets leg `side`'s knee (in the upper leg's frame) and ankle (in the lower leg's frame).
fn set_leg(body: &mut Body, side: usize, knee: &Vector3<f64>, ankle: &Vector3<f64>) {
    let (_, shin, foot) = LEGS[side];
    body.bones[shin.index()].offset = *knee;
    body.bones[foot.index()].offset = *ankle;
    body.forward_subtree(shin.index());
}

/// Process noise (angular-acceleration density, rad²/s³) per segment: the spine is stiff,
/// the extremities fast.
fn segment_process_noise(s: Segment) -> f64 {
    use Segment::*;
    match s {
        Hips => 2.0,
        Spine | Chest | UpperChest => 0.5,
        Neck => 2.0,
        Head => 20.0,
        LeftShoulder | RightShoulder => 0.5,
        LeftUpperArm | RightUpperArm => 30.0,
        LeftLowerArm | RightLowerArm => 60.0,
        LeftHand | RightHand => 100.0,
        LeftUpperLeg | RightUpperLeg => 20.0,
        LeftLowerLeg | RightLowerLeg => 40.0,
        LeftFoot | RightFoot => 40.0,
        LeftToes | RightToes => 5.0,
    }
}

impl Default for SkeletonFusion {
    fn default() -> Self {
        Self::new(FusionConfig::default())
    }
}

impl SkeletonFusion {
    pub fn new(config: FusionConfig) -> Self {
        SkeletonFusion {
            body: None,
            t_f: Timestamp::ZERO,
            template: None,
            hands: None,
            anchors: Vec::new(),
            sources: BTreeMap::new(),
            yaw: HashMap::new(),
            last_obs: [None; SEGMENT_COUNT],
            bone_learn: [None; SEGMENT_COUNT],
            pending: Vec::new(),
            first_head: None,
            last_arrival: HashMap::new(),
            last_anchor_t: None,
            system_view: HashMap::new(),
            named_stream: [None; SEGMENT_COUNT],
            last_head: None,
            anchor_agreement: BTreeMap::new(),
            reset_at: None,
            blend: smooth::OutputBlend::new(config.blend),
            faulted: Vec::new(),
            fingers: Default::default(),
            native_sources: std::array::from_fn(|i| {
                Source::new(
                    NATIVE_BODY_SYSTEM,
                    Segment::ALL[i],
                    StreamKind::Pose,
                    Semantics::NativeJoint,
                )
            }),
            native_body_t: None,
            head_x_left: 0.0,
            elbows: [None; 2],
            knees: Default::default(),
            hips_levers: BTreeMap::new(),
            body_size: None,
            imu_body: false,
            neck_start: None,
            imu_upper_arms: [false; 2],
            applied_scales: None,
            leg_length: Default::default(),
            precise_obs: [None; SEGMENT_COUNT],
            config,
        }
    }

    /// Samples refused by the gate so far, over all streams.
    pub fn rejected(&self) -> u64 {
        self.sources.values().flatten().map(|s| s.rejected).sum()
    }

    /// Native body joints refused by the gate so far.
    pub fn native_body_rejected(&self) -> u64 {
        self.native_sources.iter().map(|s| s.rejected).sum()
    }

    fn source_of(&self, from: Origin) -> Option<&Source> {
        match from {
            Origin::Stream(id) => self.sources.get(&id)?.as_ref(),
            Origin::NativeBody(seg) => Some(&self.native_sources[seg.index()]),
        }
    }

    fn source_of_mut(&mut self, from: Origin) -> Option<&mut Source> {
        source_in(&mut self.sources, &mut self.native_sources, from)
    }

    /// The runtime's body samples newer than the last one taken, as pending measurements of
    /// their tracked, unanchored segments (see the module documentation).
    fn take_native_bodies(&mut self, ctx: &StepContext<'_>) {
        let cfg = self.config.native_body;
        let pos_cov = Matrix3::identity() * cfg.position_sigma_m.powi(2);
        let rot_cov = Matrix3::identity() * cfg.rotation_sigma_rad.powi(2);
        let since = self.native_body_t;
        let fresh = ctx.streams.bodies().filter(|b| since.is_none_or(|t| b.time > t));
        let mut bones = Vec::new();
        for b in fresh {
            self.native_body_t = Some(b.time);
            let tracked = |s: Segment| b.joints[s.index()].filter(|j| j.tracked);
            for s in Segment::ALL {
                let Some(j) = tracked(s) else { continue };
                // The bone vector from the nearest tracked ancestor in the same sample: both ends
                // seen at one time, as a named skeleton's joints are.
                if let Some(a) = bone_reference(s, |a| tracked(a).is_some()) {
                    let pa = tracked(a).map(|j| j.stage_from_segment).unwrap_or_default();
                    let v = pa.rotation.inverse()
                        * (j.stage_from_segment.translation.vector - pa.translation.vector);
                    bones.push((s.index(), a, v));
                }
                self.pending.push(Pending {
                    t: b.time,
                    from: Origin::NativeBody(s),
                    pose: j.stage_from_segment,
                    pos_cov,
                    rot_cov,
                });
            }
        }
        for (k, a, v) in bones {
            self.learn_bone(k, a, v);
        }
    }

    /// The named-joint stream of each segment: when several name the same segment, the one
    /// with the lowest stream id (the first registered), whatever the order they were seen in.
    fn named_streams(&self) -> [Option<StreamId>; SEGMENT_COUNT] {
        let mut named = [None; SEGMENT_COUNT];
        for (id, src) in self.sources.iter() {
            if let Some(src) = src.as_ref().filter(|s| s.semantics == Semantics::NamedJoint) {
                named[src.segment.index()].get_or_insert(*id);
            }
        }
        named
    }

    /// The learned `segment_from_device` of the runtime device on `segment`.
    pub fn anchor_offset(&self, segment: Segment) -> Option<Isometry3<f64>> {
        self.anchors.iter().find(|a| a.segment == segment).map(|a| a.segment_from_device)
    }

    fn source_for(
        &mut self,
        ctx: &StepContext<'_>,
        links: &[Link],
        stream: StreamId,
    ) -> Option<Source> {
        let link_dev = links.iter().find(|l| l.stream == stream).and_then(|l| l.linked_device());
        match self.sources.get(&stream) {
            // A link formed since: the device says where the tracker is.
            Some(Some(s)) if s.semantics == Semantics::AssignedTracker && link_dev.is_some() => {}
            // The tracker was moved to another device (or its link dropped): its segment and
            // its offset on it are the old device's no more.
            Some(Some(s)) if s.semantics == Semantics::LinkedTracker && s.device != link_dev => {}
            Some(s) => return s.clone(),
            None => {}
        }
        let st = ctx.streams.get(stream)?;
        let StreamOrigin::External { system } = st.info.origin else { return None };
        let by_name = segment_for_name(&st.info.name);
        let kind = st.info.kind;
        let src = if let Some(seg) = by_name {
            Some(Source::new(
                system,
                seg,
                kind,
                match kind {
                    StreamKind::Pose => Semantics::NamedJoint,
                    StreamKind::Orientation => Semantics::NamedImu,
                    StreamKind::Position => Semantics::NamedPoint,
                },
            ))
        } else if let Some(dev) = link_dev {
            let role = match ctx.streams.get(dev).map(|d| &d.info.origin) {
                Some(StreamOrigin::Runtime { role }) => *role,
                _ => return None,
            };
            // A linked stream that is not a pose cannot be placed without a name; skip it.
            let seg = segment_of_role(role)?;
            (kind == StreamKind::Pose).then_some(Source {
                device: Some(dev),
                ..Source::new(system, seg, kind, Semantics::LinkedTracker)
            })
        } else if kind.has_position() {
            // Unnamed and (not yet) linked: placed by its movement until a link may exist.
            Some(Source {
                assigner: Some(Box::default()),
                ..Source::new(system, Segment::Hips, kind, Semantics::AssignedTracker)
            })
        } else {
            return None;
        };
        self.sources.insert(stream, src.clone());
        src
    }

    fn ensure_anchors(&mut self, ctx: &StepContext<'_>) {
        for (id, st) in ctx.streams.runtime() {
            if self.anchors.iter().any(|a| a.stream == id) {
                continue;
            }
            let StreamOrigin::Runtime { role } = st.info.origin else { continue };
            let Some(segment) = segment_of_role(role) else { continue };
            self.anchors.push(Anchor {
                stream: id,
                segment,
                segment_from_device: Isometry3::identity(),
                learned: MeanPose::new(),
            });
        }
    }

    fn device_pose(
        ctx: &StepContext<'_>,
        stream: StreamId,
        t: Timestamp,
    ) -> Option<Isometry3<f64>> {
        ctx.streams.query_at(stream, t, Duration::ZERO, Duration::from_millis(40)).into_value()
    }

    /// Converts one external sample to stage space, if its system is usable.
    fn to_stage(
        sample: &crate::stream::Sample,
        cal: &SystemCalibration,
        latency: Duration,
        cfg: &FusionConfig,
    ) -> Pending {
        let pose = cal.stage_from_ext * sample.value.as_pose();
        let r = cal.stage_from_ext.rotation.to_rotation_matrix().into_inner();
        let cal_p =
            (cal.covariance[(0, 0)] + cal.covariance[(1, 1)] + cal.covariance[(2, 2)]) / 3.0;
        let cal_r =
            (cal.covariance[(3, 3)] + cal.covariance[(4, 4)] + cal.covariance[(5, 5)]) / 3.0;
        let (pc, rc) = match sample.value {
            Measurement::Pose { cov, .. } => (
                cov.fixed_view::<3, 3>(0, 0).into_owned(),
                cov.fixed_view::<3, 3>(3, 3).into_owned(),
            ),
            Measurement::Position { cov, .. } => (cov, Matrix3::identity()),
            Measurement::Orientation { cov, .. } => (Matrix3::identity(), cov),
        };
        let pf = cfg.position_floor_m * cfg.position_floor_m + cal_p;
        let rf = cfg.rotation_floor_rad * cfg.rotation_floor_rad + cal_r;
        Pending {
            t: sample.time() - latency,
            from: Origin::Stream(sample.stream),
            pose,
            pos_cov: r * pc * r.transpose() + Matrix3::identity() * pf,
            rot_cov: rc + Matrix3::identity() * rf,
        }
    }

    /// Builds the body the first time: template bones scaled to the headset height, laid out in
    /// the start pose that the external orientations and the devices show.
    fn init(&mut self, ctx: &StepContext<'_>, links: &[Link], cals: &[SystemCalibration]) -> bool {
        let head = self.anchors.iter().find(|a| a.segment == Segment::Head).map(|a| a.stream);
        let Some(head) = head else { return false };
        let Some(hmd) = ctx.streams.get(head).and_then(|s| s.latest).map(|s| s.value.as_pose())
        else {
            return false;
        };
        let first = *self.first_head.get_or_insert(ctx.now);
        // Latest sample of every usable external stream, in stage space.
        let mut latest: [Option<(Isometry3<f64>, StreamKind)>; SEGMENT_COUNT] =
            [None; SEGMENT_COUNT];
        let mut missing = false;
        let ids: Vec<StreamId> =
            ctx.streams.all().filter(|(_, s)| !s.info.is_runtime()).map(|(i, _)| i).collect();
        for id in ids {
            let Some(src) = self.source_for(ctx, links, id) else { continue };
            if matches!(src.semantics, Semantics::LinkedTracker | Semantics::AssignedTracker) {
                continue;
            }
            let Some(cal) = cals
                .iter()
                .find(|c| c.system == src.system && c.state != CalibrationState::Uncalibrated)
            else {
                // An orientation suit is calibrated from the body's own motion within about a
                // second ([`crate::calibrate::kinematic`]); its orientations lay out the start
                // pose, so the start waits for it (at most `start_wait_s`).
                missing |= src.semantics == Semantics::NamedImu;
                continue;
            };
            let lat = self.system_view.get(&src.system).map_or(Duration::ZERO, |v| v.1);
            let fresh_enough =
                |s: &crate::stream::Sample| self.reset_at.is_none_or(|r| s.time() - lat >= r);
            match ctx.streams.get(id).and_then(|s| s.latest).filter(fresh_enough) {
                Some(s) => {
                    latest[src.segment.index()] =
                        Some((cal.stage_from_ext * s.value.as_pose(), src.kind))
                }
                None => missing = true,
            }
        }
        if missing && (ctx.now - first).as_secs_f64() < self.config.start_wait_s {
            return false;
        }
        let hand_pos = |seg: Segment| {
            self.anchors
                .iter()
                .find(|a| a.segment == seg)
                .and_then(|a| ctx.streams.get(a.stream))
                .and_then(|s| s.latest)
                .map(|s| s.value.as_pose())
        };
        let (lh, rh) = (hand_pos(Segment::LeftHand), hand_pos(Segment::RightHand));
        // The body frame: X to the user's left (from the controllers), Y up, Z forward.
        let left = match (lh, rh) {
            (Some(l), Some(r)) => {
                let d = l.translation.vector - r.translation.vector;
                Vector3::new(d.x, 0.0, d.z).try_normalize(1e-3)
            }
            _ => None,
        }
        .unwrap_or_else(|| {
            // No controllers: the headset's right (+X in OpenXR) is the user's right.
            let x = hmd.rotation * -Vector3::x();
            Vector3::new(x.x, 0.0, x.z).try_normalize(1e-6).unwrap_or(Vector3::x())
        });
        let body_frame = body_frame(&left);
        let template = BodyTemplate::scaled(hmd.translation.y);
        // The head segment in the headset's own frame: the eyes are fixed on the head, so the
        // head joint's offset (below and behind them) and the head's axes are constant there,
        // whichever way the head is turned at the start. Which way the headset's X axis points
        // (OpenXR: the user's right; some devices: the left) is read off the controllers.
        let hmd_x = hmd.rotation * Vector3::x();
        let x_left = match (lh, rh) {
            (Some(l), Some(r)) => hmd_x.dot(&(l.translation.vector - r.translation.vector)) > 0.0,
            _ => false,
        };
        let device_from_head = {
            let r = if x_left {
                UnitQuaternion::identity()
            } else {
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI)
            };
            Isometry3::from_parts(Translation3::from(r * template.head_from_eyes()), r)
        };
        let head_pose = hmd * device_from_head;
        // Global rotations of the start pose.
        let mut g = [body_frame; SEGMENT_COUNT];
        for s in Segment::ALL {
            let parent = s.parent().map(|p| g[p.index()]).unwrap_or(body_frame);
            g[s.index()] = match latest[s.index()] {
                Some((p, StreamKind::Pose | StreamKind::Orientation)) => p.rotation,
                _ => match s {
                    Segment::LeftHand => lh.map_or(parent, |p| p.rotation),
                    Segment::RightHand => rh.map_or(parent, |p| p.rotation),
                    _ => parent,
                },
            };
        }
        let mut bones = Vec::with_capacity(SEGMENT_COUNT);
        for s in Segment::ALL {
            let (parent, pq) = match s.parent() {
                Some(p) => (Some(p.index()), g[p.index()]),
                None => (None, UnitQuaternion::identity()),
            };
            let q = pq.inverse() * g[s.index()];
            let offset = if parent.is_some() {
                pq.inverse() * (body_frame * template.bones[s.index()])
            } else {
                Vector3::zeros()
            };
            let measured = latest[s.index()].is_some();
            let c0 = if measured { 0.05 } else { 0.1 };
            let mut cov = Matrix6::identity() * c0;
            for i in 3..6 {
                cov[(i, i)] = 1.0;
            }
            bones.push(Bone {
                parent,
                offset,
                q,
                w: Vector3::zeros(),
                cov,
                q_c: segment_process_noise(s),
                tau: 0.5,
                limit: 2.8,
                rest: q,
                rest_tau: if measured { 30.0 } else { 2.0 },
            });
        }
        let mut body = Body::new(bones);
        body.root_cov = Matrix6::identity() * 0.25;
        body.root_q = 30.0;
        let head_joint = head_pose.translation.vector;
        body.forward();
        body.p = match latest[Segment::Hips.index()] {
            Some((p, StreamKind::Pose | StreamKind::Position)) => p.translation.vector,
            _ => head_joint - body.world[Segment::Head.index()].translation.vector,
        };
        body.forward();
        // Head device offset from the template (the head joint below and behind the eyes),
        // until named joints teach it.
        for a in self.anchors.iter_mut().filter(|a| a.learned.n < 10.0) {
            a.segment_from_device = match a.segment {
                Segment::Head => device_from_head.inverse(),
                _ => Isometry3::identity(),
            };
        }
        // Bone vectors seen directly by named joints at the start.
        for s in Segment::ALL {
            let Some((pj, StreamKind::Pose | StreamKind::Position)) = latest[s.index()] else {
                continue;
            };
            let measured = |a: Segment| matches!(latest[a.index()], Some((_, StreamKind::Pose)));
            if let Some(a) = bone_reference(s, measured) {
                let Some((pa, _)) = latest[a.index()] else { continue };
                let v = pa.rotation.inverse() * (pj.translation.vector - pa.translation.vector);
                if self.bone_learn[s.index()].is_none() {
                    self.bone_learn[s.index()] = Some((a.index(), v, 1.0));
                }
            }
        }
        self.hands = Some([
            relaxed_hand(Side::Left, template.scale),
            relaxed_hand(Side::Right, template.scale),
        ]);
        self.template = Some(template);
        for (side, e) in self.elbows.iter().enumerate() {
            if let Some(e) = e {
                set_elbow(&mut body, side, &e.direction());
            }
        }
        // A leg laid out from two IMUs: the start the knee hinge's correction refers to.
        for (side, &(thigh, shin, foot)) in LEGS.iter().enumerate() {
            let imu = |s: Segment| matches!(latest[s.index()], Some((_, StreamKind::Orientation)));
            if self.config.learn_knees && imu(thigh) && imu(shin) {
                let (gt, gs) = (g[thigh.index()], g[shin.index()]);
                let left = body_frame * Vector3::x();
                let (knee, ankle) =
                    (body.bones[shin.index()].offset, body.bones[foot.index()].offset);
                self.knees[side].start(
                    &(gt.inverse() * gs),
                    &(gt.inverse() * left),
                    &(gs.inverse() * left),
                    &knee,
                    &ankle,
                );
                if let Some((k, a)) = self.knees[side].corrected() {
                    set_leg(&mut body, side, &k, &a);
                }
            }
        }
        // Hips, thighs and shins seen by orientations only (no position source for any of
        // them, nor for the torso): their lengths are the template's until [`body_size`] knows.
        let imu = |s: Segment| matches!(latest[s.index()], Some((_, StreamKind::Orientation)));
        let placed = |s: Segment| {
            matches!(latest[s.index()], Some((_, StreamKind::Pose | StreamKind::Position)))
        };
        self.imu_body = self.config.learn_body_size
            && [Segment::Hips, LEGS[0].0, LEGS[0].1, LEGS[1].0, LEGS[1].1].into_iter().all(imu)
            && !Segment::ALL.into_iter().any(placed);
        if let (true, Some(t)) = (self.imu_body, self.template.as_ref()) {
            let ankle = [Segment::Hips, LEGS[0].0, LEGS[0].1, LEGS[0].2]
                .iter()
                .map(|s| t.bones[s.index()].y)
                .sum::<f64>();
            self.body_size
                .get_or_insert_with(|| body_size::BodySize::new(ankle, t.scale))
                .restart();
        }
        // A neck between a headset and an IMU on the torso that nothing else measures.
        let torso_imu = [Segment::Chest, Segment::UpperChest]
            .into_iter()
            .any(|s| matches!(latest[s.index()], Some((_, StreamKind::Orientation))));
        let unmeasured = |s: Segment| latest[s.index()].is_none();
        self.neck_start = (self.config.neck_share
            && torso_imu
            && unmeasured(Segment::Neck)
            && unmeasured(Segment::Head))
        .then(|| neck::NeckStart::of(&body));
        self.imu_upper_arms = [Segment::LeftUpperArm, Segment::RightUpperArm].map(|s| {
            self.config.imu_arm_anchor
                && matches!(latest[s.index()], Some((_, StreamKind::Orientation)))
        });
        self.body = Some(body);
        self.apply_body_size(self.learned_scales());
        self.blend.reset();
        self.t_f = ctx.now;
        for s in Segment::ALL {
            self.apply_learned_bone(s.index());
        }
        true
    }

    /// The template's bone lengths per segment.
    fn template_lengths(&self) -> Option<[f64; SEGMENT_COUNT]> {
        let t = self.template.as_ref()?;
        Some(std::array::from_fn(|i| t.bones[i].norm()))
    }

    /// The torso and leg scales [`body_size`] learned; the template's lengths while there is no
    /// answer (or it was withdrawn).
    fn learned_scales(&self) -> (f64, f64) {
        self.body_size.as_ref().and_then(|b| b.scales()).unwrap_or((1.0, 1.0))
    }

    /// Lays the present IMU body's torso and legs out at `scales` (see [`Self::learned_scales`]).
    fn apply_body_size(&mut self, scales: (f64, f64)) {
        if !self.imu_body {
            return;
        }
        let Some(len) = self.template_lengths() else { return };
        if let Some(body) = self.body.as_mut() {
            body_size::apply(body, &len, scales);
            self.applied_scales = Some(scales);
        }
    }

    /// Learns `segment_from_device` of anchor `ai` from a measurement of its segment's joint;
    /// returns how far (m) the measurement was from where the device put that joint with the
    /// offset learned before it (once there was one).
    fn learn_anchor_offset(
        &mut self,
        ctx: &StepContext<'_>,
        ai: usize,
        m: &Pending,
    ) -> Option<f64> {
        let dpose = Self::device_pose(ctx, self.anchors[ai].stream, m.t)?;
        let a = &mut self.anchors[ai];
        let residual = (a.learned.n >= 10.0).then(|| {
            ((dpose * a.segment_from_device.inverse()).translation.vector
                - m.pose.translation.vector)
                .norm()
        });
        a.learned.add(&(dpose.inverse() * m.pose), 2000.0);
        if a.learned.n >= 10.0 {
            a.segment_from_device = a.learned.pose.inverse();
        }
        residual
    }

    /// Adds `d`, the distance of system `system`'s joint on an anchored segment from where the
    /// device puts it ([`Self::learn_anchor_offset`]), at `t` to the system's running agreement
    /// ([`AGREEING_SYSTEM_M`]).
    fn note_anchor_agreement(&mut self, system: SystemId, d: f64, t: Timestamp) {
        if !d.is_finite() {
            return;
        }
        let e = self.anchor_agreement.entry(system).or_insert((d, t));
        *e = (e.0 + 0.2 * (d - e.0), t);
    }

    /// Whether system `sys` is a named-joint system whose calibration is sound at `now`: not
    /// in a fault, served, and its joints on the runtime's devices agreeing with them
    /// ([`AGREEING_SYSTEM_M`]).
    fn sound_system(&self, sys: SystemId, now: Timestamp) -> bool {
        self.anchor_agreement.get(&sys).is_some_and(|&(d, at)| {
            d <= AGREEING_SYSTEM_M && now - at <= Duration::from_millis(1000)
        }) && !self.faulted.contains(&sys)
            && self.system_view.contains_key(&sys)
    }

    /// Starts the body again from the next samples, keeping what was learned of the user
    /// (bones, device offsets).
    fn restart_body(&mut self, now: Timestamp) {
        self.body = None;
        self.blend.reset();
        self.pending.clear();
        self.reset_at = Some(now);
        self.first_head = None;
        self.last_anchor_t = None;
        for s in self.sources.values_mut().flatten() {
            s.gated_rate = 0.0;
            s.trusted = false;
        }
    }

    /// Adds one measurement `v` of segment `k`'s joint in the frame of its measured ancestor `a`
    /// to the learned bone vector (a running mean, kept while the ancestor stays the same).
    fn learn_bone(&mut self, k: usize, a: Segment, v: Vector3<f64>) {
        // No joint sits this far from a named ancestor on a person: a glitch, not a bone.
        if !v.norm().is_finite() || v.norm() > MAX_LEARNED_BONE_M {
            return;
        }
        let e = self.bone_learn[k].get_or_insert((a.index(), v, 0.0));
        if e.0 == a.index() {
            e.2 = (e.2 + 1.0).min(600.0);
            e.1 += (v - e.1) / e.2;
        }
    }

    /// Sets bone `j`'s vector so that its joint sits where the learned vector (in its measured
    /// ancestor's frame) says, the intermediate unmeasured bones keeping their own vectors.
    fn apply_learned_bone(&mut self, j: usize) {
        let (Some(body), Some((a, v, n))) = (self.body.as_mut(), self.bone_learn[j]) else {
            return;
        };
        if n < 1.0 {
            return;
        }
        let mut target = body.world[a].rotation * v;
        let parent = body.bones[j].parent.unwrap_or(a);
        let mut cur = parent;
        while cur != a {
            let b = &body.bones[cur];
            let Some(pp) = b.parent else { break };
            target -= body.world[pp].rotation * b.offset;
            cur = pp;
        }
        body.bones[j].offset = body.world[parent].rotation.inverse() * target;
        body.forward_subtree(j);
    }

    fn apply_anchors(&mut self, ctx: &StepContext<'_>, t: Timestamp) {
        let unseen = self.unseen_arms(t);
        let Some(body) = self.body.as_mut() else { return };
        if let Some(start) = &self.neck_start {
            neck::share_head_turn(body, start);
        }
        for seg in apply_anchors_to(
            &self.anchors,
            ctx,
            t,
            body,
            self.config.anchor_depth,
            self.imu_upper_arms,
        ) {
            self.last_obs[seg.index()] = Some(t);
        }
        place_unseen_arms(&self.anchors, ctx, t, body, unseen, 1.0);
    }

    /// Per arm (left, right): nothing has measured its upper arm or forearm for
    /// [`ARM_UNSEEN_AFTER`] (or ever), so only the controller places it ([`arm_ik`]).
    fn unseen_arms(&self, t: Timestamp) -> [bool; 2] {
        if !self.config.arm_ik {
            return [false; 2];
        }
        let seen = |s: Segment| self.last_obs[s.index()].is_some_and(|o| t - o < ARM_UNSEEN_AFTER);
        [
            !(seen(Segment::LeftUpperArm) || seen(Segment::LeftLowerArm)),
            !(seen(Segment::RightUpperArm) || seen(Segment::RightLowerArm)),
        ]
    }

    fn fuse_pending(&mut self, ctx: &StepContext<'_>, m: &Pending, late_s: f64) {
        let cfg = self.config.clone();
        let Some(mut src) = self.source_of(m.from).cloned() else { return };
        // The headset's heading frame at the sample's time (assigned trackers).
        let mut heading = UnitQuaternion::identity();
        if src.semantics == Semantics::AssignedTracker {
            let Some((seg, h)) = self.assign_segment(ctx, m) else { return };
            heading = h;
            if seg != src.segment {
                // Placed (again): the mount on the new segment is learned from scratch.
                src.segment = seg;
                src.offset = MeanPose::new();
                if let Origin::Stream(id) = m.from {
                    self.hips_levers.remove(&id);
                }
                if let Some(s) = source_in(&mut self.sources, &mut self.native_sources, m.from) {
                    s.segment = seg;
                    s.offset = src.offset;
                }
            }
        }
        let k = src.segment.index();
        if self.body.is_none() {
            return;
        }
        // The runtime device pose at the time this sample was true (offset learning).
        let anchor_dev = self.anchors.iter().position(|a| a.segment == src.segment);
        let mut pos_cov = m.pos_cov;
        let mut rot_cov = m.rot_cov;
        if late_s > 0.0 {
            pos_cov += Matrix3::identity() * (1.0 * late_s).powi(2);
            rot_cov += Matrix3::identity() * (3.0 * late_s).powi(2);
        }
        // Judged on the sensor's own noise (what makes a tracker precise enough to anchor),
        // before any model uncertainty is added below.
        let precise = pos_cov.trace() / 3.0 < PRECISE_SIGMA_M.powi(2);
        let mut sensor_on_segment = Isometry3::identity();
        let mut mount_pending = false;
        match src.semantics {
            Semantics::LinkedTracker => {
                let Some(dev) = src.device else { return };
                let Some(dpose) = Self::device_pose(ctx, dev, m.t) else { return };
                let Some(ai) = anchor_dev else { return };
                let seg_pose = dpose * self.anchors[ai].segment_from_device.inverse();
                let mut off = src.offset;
                off.add(&(seg_pose.inverse() * m.pose), 500.0);
                if let Some(s) = self.source_of_mut(m.from) {
                    s.offset = off;
                }
                if off.n < 30.0 {
                    return;
                }
                sensor_on_segment = off.pose;
            }
            Semantics::AssignedTracker => {
                // Where a named joint measures the same segment, the tracker's nominal point is
                // the less certain of the two: where on the segment it is worn is unknown, so
                // that uncertainty is part of its noise (as a point of the segment it is
                // otherwise a precise, biased measurement that pulls the body off the named
                // joints: a Kinect plus foot and belt trackers fused 47-50 mm, the Kinect alone
                // 45). With nothing else on the segment the weight changes nothing but its
                // pull against the template's priors, which it should win.
                if self.named_stream[k].is_some() {
                    pos_cov += Matrix3::identity() * NOMINAL_POINT_SIGMA_M.powi(2);
                }
                let Some(body) = self.body.as_ref() else { return };
                // The nominal point: the joint, or the middle of the bone for a limb.
                if let Some(c) = assign::child_of(src.segment) {
                    sensor_on_segment.translation.vector = 0.5 * body.bones[c.index()].offset;
                }
                if src.kind.has_rotation() {
                    // The mount rotation: the torso's and the legs' rest frames are the body
                    // frame, so on average they face the headset's heading (a worn headset faces
                    // forward); the arms' rest is no such pose, their reference is the filter's
                    // own estimate (pulled by the controllers).
                    let reference =
                        if is_arm(src.segment) { body.world[k].rotation } else { heading };
                    let mut off = src.offset;
                    off.add(
                        &Isometry3::from_parts(
                            Translation3::identity(),
                            reference.inverse() * m.pose.rotation,
                        ),
                        MOUNT_CAP_SAMPLES,
                    );
                    if let Some(s) = source_in(&mut self.sources, &mut self.native_sources, m.from)
                    {
                        s.offset = off;
                    }
                    sensor_on_segment.rotation = off.pose.rotation;
                    if src.segment == Segment::Hips && off.n >= MOUNT_MIN_SAMPLES {
                        let hips = m.pose.rotation * off.pose.rotation.inverse();
                        if let Some(s) = self.hips_lever(ctx, m, &hips) {
                            sensor_on_segment.translation.vector = s;
                        }
                    }
                    // Until the mount is known, only a torso tracker's position is fused (a
                    // limb's needs the rotation to place it on its bone).
                    if off.n < MOUNT_MIN_SAMPLES {
                        if !matches!(src.segment, Segment::Hips | Segment::Chest) {
                            return;
                        }
                        mount_pending = true;
                    }
                }
            }
            Semantics::NamedImu
                if matches!(src.segment, Segment::LeftUpperArm | Segment::RightUpperArm) =>
            {
                self.learn_elbow(ctx, &src, m);
            }
            Semantics::NamedImu
                if self.config.learn_knees
                    && LEGS.iter().any(|l| src.segment == l.0 || src.segment == l.1) =>
            {
                let side = usize::from(LEGS[1].0 == src.segment || LEGS[1].1 == src.segment);
                let shin = src.segment == LEGS[side].1;
                let t_s = m.t.as_secs_f64();
                if let Some((k, a)) = self.knees[side].sensor(t_s, shin, &m.pose.rotation) {
                    if let Some(body) = self.body.as_mut() {
                        set_leg(body, side, &k, &a);
                    }
                    self.apply_body_size(self.learned_scales());
                }
            }
            Semantics::NativeJoint => {
                // An anchored segment: its device measures it better; the runtime's joint only
                // says where the device sits on the segment.
                if let Some(ai) = anchor_dev {
                    self.learn_anchor_offset(ctx, ai, m);
                    self.apply_learned_bone(k);
                    return;
                }
            }
            Semantics::NamedJoint => {
                // Learn the device offset of the runtime device on the same segment.
                if let Some(d) = anchor_dev.and_then(|ai| self.learn_anchor_offset(ctx, ai, m)) {
                    self.note_anchor_agreement(src.system, d, m.t);
                }
                // Learn the bone vector from the nearest named ancestor's own measurement at
                // the same time (interpolated in its history), never from the fused pose, which
                // would feed the estimate back into itself.
                let named = |a: Segment| self.named_stream[a.index()].is_some();
                let reference = bone_reference(src.segment, named)
                    .and_then(|a| Some((a, self.named_stream[a.index()]?)));
                if let (Some((a, sa)), Some((cal, lat))) =
                    (reference, self.system_view.get(&src.system))
                {
                    let raw =
                        ctx.streams.query_at(sa, m.t, *lat, Duration::from_millis(20)).into_value();
                    if let Some(ext) = raw {
                        let ga = cal * ext;
                        let v = ga.rotation.inverse()
                            * (m.pose.translation.vector - ga.translation.vector);
                        self.learn_bone(k, a, v);
                    }
                }
            }
            _ => {}
        }
        let template_leg = self.template_leg(k);
        let sound = src.semantics == Semantics::NamedJoint && self.sound_system(src.system, m.t);
        let Some(body) = self.body.as_mut() else { return };
        // A trusted joint (see `TRUST_GATED_RATE`) passes the gate; the step cap and the
        // output's blending still bound what it moves.
        let gate = if src.trusted && sound { f64::INFINITY } else { cfg.gate };
        let mut gated = false;
        let mut worst = 0.0f64;
        let depth = cfg.external_depth;
        // A foot tracker places the whole leg: the knee by inverse kinematics from the hip.
        let leg_ik = src.semantics == Semantics::AssignedTracker
            && matches!(src.segment, Segment::LeftFoot | Segment::RightFoot);
        let foot_rotation = (src.kind.has_rotation() && !mount_pending)
            .then(|| m.pose.rotation * sensor_on_segment.rotation.inverse());
        let side = usize::from(src.segment == Segment::RightFoot);
        let length = &mut self.leg_length[side];
        let mut leg = |body: &mut Body, inflate: f64, gate: f64| {
            let ankle = &m.pose.translation.vector;
            let foot = LegMeasurement { ankle, foot: foot_rotation, heading: &heading };
            fuse_leg(body, k, &foot, length, template_leg, inflate, gate)
        };
        if src.kind.has_position() {
            let s = sensor_on_segment.translation.vector;
            let out = if leg_ik {
                leg(body, 1.0, gate)
            } else {
                body.update_point(
                    k,
                    &s,
                    &m.pose.translation.vector,
                    &pos_cov,
                    depth,
                    gate,
                    cfg.max_step_m,
                )
            };
            if let UpdateOutcome::Gated { mahalanobis2 } = out {
                gated = true;
                worst = worst.max(mahalanobis2);
            }
        }
        // An assigned tracker's rotation is fused once its mount is learned.
        let use_rotation = src.kind.has_rotation() && !mount_pending;
        if use_rotation {
            let mr = sensor_on_segment.rotation;
            let mut yaw = (src.kind == StreamKind::Orientation)
                .then(|| *self.yaw.entry(src.system).or_insert((0.0, 2f64.to_radians().powi(2))));
            let out =
                body.update_rotation(k, &mr, &m.pose.rotation, &rot_cov, 1, yaw.as_mut(), gate);
            if let Some(y) = yaw {
                self.yaw.insert(src.system, y);
            }
            if let UpdateOutcome::Gated { mahalanobis2 } = out {
                gated = true;
                worst = worst.max(mahalanobis2);
            }
        }
        let regate = cfg.regate_after;
        if let Some(s) = source_in(&mut self.sources, &mut self.native_sources, m.from) {
            s.precise = precise;
            if gated {
                s.gated_in_a_row += 1;
                s.rejected += 1;
            } else {
                s.gated_in_a_row = 0;
            }
            note_gate(s, gated, sound);
            if s.gated_in_a_row > regate && worst.is_finite() {
                // A real change, not an outlier: let it in with its noise inflated to the gate.
                s.gated_in_a_row = 0;
                let inflate = worst / gate;
                if src.kind.has_position() && leg_ik {
                    leg(body, inflate, f64::INFINITY);
                } else if src.kind.has_position() {
                    body.update_point(
                        k,
                        &sensor_on_segment.translation.vector,
                        &m.pose.translation.vector,
                        &(pos_cov * inflate),
                        depth,
                        f64::INFINITY,
                        cfg.max_step_m,
                    );
                }
                if use_rotation {
                    body.update_rotation(
                        k,
                        &sensor_on_segment.rotation,
                        &m.pose.rotation,
                        &(rot_cov * inflate),
                        1,
                        None,
                        f64::INFINITY,
                    );
                }
                gated = false;
            }
        }
        if !gated {
            self.last_obs[k] = Some(m.t.max(self.last_obs[k].unwrap_or(m.t)));
            if leg_ik {
                // The knee and the hip joint's rotation were placed too, and the toes move
                // with the foot.
                let mut placed = vec![k];
                let mut p = body.bones[k].parent;
                for _ in 0..2 {
                    let Some(j) = p else { break };
                    self.last_obs[j] = Some(m.t.max(self.last_obs[j].unwrap_or(m.t)));
                    placed.push(j);
                    p = body.bones[j].parent;
                }
                placed.extend((0..body.bones.len()).filter(|&c| body.bones[c].parent == Some(k)));
                for j in placed.into_iter().filter(|_| precise) {
                    self.precise_obs[j] = Some(m.t.max(self.precise_obs[j].unwrap_or(m.t)));
                }
            }
            if matches!(src.semantics, Semantics::NamedJoint | Semantics::NativeJoint) {
                self.apply_learned_bone(k);
            }
        }
    }

    /// Learns the elbow's direction in an upper-arm IMU's frame from the controller's reach
    /// ([`arm_reach`]) and lays the bone out along it, when nothing measures the elbow or the
    /// forearm and a controller holds the hand.
    fn learn_elbow(&mut self, ctx: &StepContext<'_>, src: &Source, m: &Pending) {
        let side = usize::from(src.segment == Segment::RightUpperArm);
        let (lower, hand) = ARMS[side];
        let measured = |seg: Segment| self.sources.values().flatten().any(|s| s.segment == seg);
        if !self.config.learn_elbows || measured(lower) || measured(hand) {
            return;
        }
        let Some(a) = self.anchors.iter().find(|a| a.segment == hand) else { return };
        let Some(dev) = Self::device_pose(ctx, a.stream, m.t) else { return };
        let Some(body) = self.body.as_mut() else { return };
        // The measurement model is `yaw · segment` (`Body::update_rotation`): the segment's
        // stage rotation is the sample without the system's heading offset.
        let yaw = self.yaw.get(&src.system).map_or(0.0, |y| y.0);
        let sensor = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -yaw) * m.pose.rotation;
        // The shoulder joint with the clavicle at its rest: the filter's clavicle is dragged by
        // the controller through the very elbow being learned.
        let clavicle = src.segment.parent().map_or(src.segment.index(), |p| p.index());
        let torso = body.bones[clavicle].parent.map_or(clavicle, |p| p);
        let (cb, ub) = (&body.bones[clavicle], &body.bones[src.segment.index()]);
        let shoulder = body.world[torso].translation.vector
            + body.world[torso].rotation * (cb.offset + cb.rest * ub.offset);
        let upper = body.bones[lower.index()].offset;
        let forearm = body.bones[hand.index()].offset.norm();
        let e = self.elbows[side].get_or_insert_with(|| arm_reach::ElbowDirection::new(&upper));
        if e.update(&sensor, &shoulder, &dev, upper.norm(), forearm) && e.sigma_rad() < 0.1 {
            set_elbow(body, side, &e.direction());
        }
    }

    /// Learns where hips tracker `m` sits on the hips (across the body) from the head joint
    /// at the sample's time in the hips frame `hips` (stage rotation), and returns that
    /// position on the segment once known ([`hips_lever::HipsLever`]).
    fn hips_lever(
        &mut self,
        ctx: &StepContext<'_>,
        m: &Pending,
        hips: &UnitQuaternion<f64>,
    ) -> Option<Vector3<f64>> {
        let Origin::Stream(id) = m.from else { return None };
        let a = self.anchors.iter().find(|a| a.segment == Segment::Head)?;
        let dev = Self::device_pose(ctx, a.stream, m.t)?;
        let head = (dev * a.segment_from_device.inverse()).translation.vector;
        let lever = self.hips_levers.entry(id).or_default();
        lever.add(&(hips.inverse() * (head - m.pose.translation.vector)));
        lever.tracker_on_hips()
    }

    /// Feeds an unnamed, unlinked tracker's sample to its segment assignment (in the frame of
    /// the headset at the sample's time and the fused body's heading); its segment, if any.
    fn assign_segment(
        &mut self,
        ctx: &StepContext<'_>,
        m: &Pending,
    ) -> Option<(Segment, UnitQuaternion<f64>)> {
        let scale = self.template.as_ref()?.scale;
        let head = self.anchors.iter().find(|a| a.segment == Segment::Head)?;
        let hmd = Self::device_pose(ctx, head.stream, m.t)?;
        let eyes = hmd.translation.vector;
        let hand = |seg: Segment| {
            let a = self.anchors.iter().find(|a| a.segment == seg)?;
            Some(Self::device_pose(ctx, a.stream, m.t)?.translation.vector)
        };
        let hands = [hand(Segment::LeftHand), hand(Segment::RightHand)];
        // Which way the headset's X axis points on the user (OpenXR: right) is learned from
        // the controllers (left minus right), so a device frame convention cannot flip sides.
        let x = hmd.rotation * Vector3::x();
        let x = Vector3::new(x.x, 0.0, x.z).try_normalize(1e-3)?;
        if let [Some(l), Some(r)] = hands {
            self.head_x_left += 0.01 * (x.dot(&(l - r)).signum() - self.head_x_left);
        }
        let left = if self.head_x_left > 0.0 { x } else { -x };
        let src = self.source_of_mut(m.from)?;
        let a = src.assigner.as_mut()?;
        let t_s = m.t.as_secs_f64();
        let seg = a.add(t_s, &m.pose.translation.vector, &eyes, &left, hands, scale)?;
        Some((seg, body_frame(&left)))
    }

    /// Advances the filter to `t` (never backwards).
    fn advance(&mut self, t: Timestamp) {
        if t <= self.t_f {
            return;
        }
        let dt = (t - self.t_f).as_secs_f64();
        if let Some(b) = self.body.as_mut() {
            b.predict(dt);
        }
        for y in self.yaw.values_mut() {
            y.1 += 1e-5 * dt;
        }
        self.t_f = t;
    }

    /// The output anchors from precise foot trackers at `t`: each assigned, precise 6DoF foot
    /// tracker whose mount is learned, as its foot's pose at `t`, its newest samples
    /// extrapolated over the system's latency (a Lighthouse-class tracker's velocity is
    /// precise, unlike a camera skeleton's, and its 20-30 ms of latency were most of its error
    /// at the present). Only feet, the ends of their chains: snapping the hips onto their
    /// tracker (whose offset to the joint is unknown) moved both legs with it, the hip joints
    /// 78-96 -> 112-127 mm and the hips themselves 61 -> 66 mm on lighthouse seed 1.
    fn tracker_anchors(
        &self,
        ctx: &StepContext<'_>,
        t: Timestamp,
    ) -> Vec<(Segment, Isometry3<f64>)> {
        let mut out = Vec::new();
        for (id, src) in &self.sources {
            let Some(src) = src else { continue };
            let usable = src.semantics == Semantics::AssignedTracker
                && src.kind == StreamKind::Pose
                && src.precise
                && src.offset.n >= MOUNT_MIN_SAMPLES
                && matches!(src.segment, Segment::LeftFoot | Segment::RightFoot)
                && src.assigner.as_ref().and_then(|a| a.assigned()) == Some(src.segment)
                && !self.faulted.contains(&src.system)
                && !out.iter().any(|(s, _)| *s == src.segment);
            let Some((cal, lat)) = self.system_view.get(&src.system).filter(|_| usable) else {
                continue;
            };
            // After a teleport the body restarts where the headset now is; a tracker whose
            // newest sample was true before it would hold its foot where the user had been
            // (2.5 m from the body for the frames of a late system's latency).
            let newest = ctx.streams.get(*id).and_then(|s| s.latest).map(|s| s.time() - *lat);
            if self.reset_at.is_some_and(|r| newest.is_none_or(|n| n < r)) {
                continue;
            }
            let lookup =
                ctx.streams.query_at(*id, t, *lat, *lat + TRACKER_ANCHOR_MAX_EXTRAPOLATION);
            let Some(mut ext) = lookup.value().copied() else { continue };
            // A velocity no body part reaches (a glitch, a recentred space between the last
            // two samples) is not extrapolated.
            if let (Some(gap), Some((_, last))) =
                (lookup.gap(), ctx.streams.get(*id).and_then(|s| s.history.latest()))
            {
                let moved = (ext.translation.vector - last.translation.vector).norm();
                if lookup.is_extrapolated() && moved > TRACKER_MAX_SPEED_M_S * gap.as_secs_f64() {
                    ext = *last;
                }
            }
            let mount = Isometry3::from_parts(Translation3::identity(), src.offset.pose.rotation);
            out.push((src.segment, cal * ext * mount.inverse()));
        }
        out
    }

    /// The filter brought to `t` (its velocities kept but not extrapolated, unless
    /// [`FusionConfig::extrapolate_output`]) and pulled onto the anchors at `t` (a copy).
    fn output_body(
        &self,
        ctx: &StepContext<'_>,
        t: Timestamp,
        trackers: &[(Segment, Isometry3<f64>)],
    ) -> Option<Body> {
        let mut body = self.body.clone()?;
        // The filter's velocities are not extrapolated over the latency: measured with the
        // whole pipeline, constant-velocity extrapolation of bones seen only by a 30 Hz,
        // 15 mm skeleton stream over its 65-75 ms latency raised the mean error (kinect-skeleton
        // 46 mm with it, 39 without; kinect-bumped 114 against 96) and caused most of the large
        // frame-to-frame steps: those velocities are mostly noise. The present comes from the
        // runtime anchors at `t`, which pull the chains they reach.
        if !self.config.extrapolate_output {
            for b in &mut body.bones {
                b.w = Vector3::zeros();
            }
            body.v = Vector3::zeros();
        }
        body.predict((t - self.t_f).as_secs_f64());
        if !self.config.extrapolate_output {
            if let Some(src) = self.body.as_ref() {
                for (b, s) in body.bones.iter_mut().zip(src.bones.iter()) {
                    b.w = s.w;
                }
                body.v = src.v;
            }
        }
        // Anchors on the copy only: the filter itself keeps its own time. The copy is not held
        // to the joint limits: a limit projects a bone pushed past π from its rest onto the
        // opposite side, and a shoulder at its limit would swing the elbow by 100-170 mm in one
        // frame (measured on kinect-bumped and kinect-skeleton), more than the blend's
        // acceleration bound on the copy's motion should have to absorb. The filter keeps its
        // limits; what they change there reaches the output through the blend.
        body.limits = false;
        // The feet first (their legs), then the runtime's head and hands.
        self.apply_tracker_anchors(trackers, &mut body);
        apply_anchors_to(
            &self.anchors,
            ctx,
            t,
            &mut body,
            self.config.anchor_depth,
            self.imu_upper_arms,
        );
        let inflate = (ARM_IK_OUTPUT_SIGMA_RAD / arm_ik::ARM_IK_SIGMA_RAD).powi(2);
        place_unseen_arms(&self.anchors, ctx, t, &mut body, self.unseen_arms(t), inflate);
        Some(body)
    }

    /// Pulls the output copy `body` onto the tracker anchors (see [`Self::tracker_anchors`]):
    /// a foot places its leg by the knee's inverse kinematics (or, when a named joint measures
    /// the knee, reaches its tracker by turning its shin and thigh) and turns to its tracker.
    fn apply_tracker_anchors(&self, trackers: &[(Segment, Isometry3<f64>)], body: &mut Body) {
        let rot_cov = Matrix3::identity() * TRACKER_ANCHOR_SIGMA_RAD.powi(2);
        let id = UnitQuaternion::identity();
        for (seg, pose) in trackers {
            let k = seg.index();
            let ankle = &pose.translation.vector;
            // A knee that a named joint measures stays where the skeleton saw it: the foot
            // reaches its tracker by turning its shin and thigh (inverse kinematics from the
            // template's lengths re-placed that knee, 56 -> 102 mm on a Kinect plus foot
            // trackers).
            let knee_named =
                Segment::ALL[k].parent().is_some_and(|p| self.named_stream[p.index()].is_some());
            if knee_named {
                let cov = Matrix3::identity() * TRACKER_ANCHOR_SIGMA_M.powi(2);
                body.update_point(k, &Vector3::zeros(), ankle, &cov, 2, f64::INFINITY, 1.0);
            } else {
                let side = usize::from(*seg == Segment::RightFoot);
                // A copy of the learned length: the output never teaches the filter.
                let mut length = self.leg_length[side];
                let foot = LegMeasurement { ankle, foot: Some(pose.rotation), heading: &id };
                let inflate = (TRACKER_ANCHOR_SIGMA_RAD / LEG_IK_SIGMA_RAD).powi(2);
                let lengths = self.template_leg(k);
                fuse_leg(body, k, &foot, &mut length, lengths, inflate, f64::INFINITY);
            }
            body.update_rotation(k, &id, &pose.rotation, &rot_cov, 1, None, f64::INFINITY);
        }
    }

    /// The template's (thigh, shin) lengths of the leg whose foot is segment `foot_k`.
    fn template_leg(&self, foot_k: usize) -> (f64, f64) {
        self.template.as_ref().map_or((0.0, 0.0), |t| {
            let lower = Segment::ALL[foot_k].parent().unwrap_or(Segment::ALL[foot_k]);
            (t.bones[lower.index()].norm(), t.bones[foot_k].norm())
        })
    }

    /// The output: the filter predicted to `t`, pulled onto the anchors at `t` (the runtime's
    /// and `trackers`, from [`Self::tracker_anchors`] at `t`).
    fn output(
        &self,
        ctx: &StepContext<'_>,
        t: Timestamp,
        trackers: &[(Segment, Isometry3<f64>)],
    ) -> Option<Skeleton> {
        let body = self.output_body(ctx, t, trackers)?;
        let template = self.template.as_ref()?;
        let mut joints = Vec::with_capacity(SEGMENT_COUNT + 52);
        // Stage angular and linear velocities down the tree.
        let mut wg = [Vector3::zeros(); SEGMENT_COUNT];
        let mut vg = [Vector3::zeros(); SEGMENT_COUNT];
        let mut var_rot = [0.0; SEGMENT_COUNT];
        let mut var_pos = [0.0; SEGMENT_COUNT];
        for s in Segment::ALL {
            let i = s.index();
            let b = &body.bones[i];
            let gi = body.world[i];
            let own_var = (b.cov[(0, 0)] + b.cov[(1, 1)] + b.cov[(2, 2)]) / 3.0;
            match b.parent {
                Some(p) => {
                    wg[i] = wg[p] + gi.rotation * b.w;
                    let lever = gi.translation.vector - body.world[p].translation.vector;
                    vg[i] = vg[p] + wg[p].cross(&lever);
                    var_rot[i] = var_rot[p] + own_var;
                    var_pos[i] = var_pos[p] + var_rot[p] * lever.norm_squared();
                }
                None => {
                    wg[i] = gi.rotation * b.w;
                    vg[i] = body.v;
                    var_rot[i] = own_var;
                    var_pos[i] =
                        (body.root_cov[(0, 0)] + body.root_cov[(1, 1)] + body.root_cov[(2, 2)])
                            / 3.0;
                }
            }
        }
        let window = Duration::from_secs_f64(self.config.tracked_window_s);
        for s in Segment::ALL {
            let i = s.index();
            let mut pose = body.world[i];
            let mut source =
                if self.last_obs[i].is_some() { JointSource::Fused } else { JointSource::Model };
            let mut tracked = self.last_obs[i].is_some_and(|o| t - o <= window);
            let (mut ps, mut rs) = (var_pos[i].sqrt(), var_rot[i].sqrt());
            if let Some(a) = self.anchors.iter().find(|a| a.segment == s) {
                if let Some(z) = Self::device_pose(ctx, a.stream, t) {
                    // The runtime's pose, exactly, through the learned offset.
                    pose = z * a.segment_from_device.inverse();
                    source = JointSource::Runtime;
                    tracked = true;
                    ps = 0.0005;
                    rs = 0.1f64.to_radians();
                }
            } else if let Some((_, z)) = trackers.iter().find(|(seg, _)| *seg == s) {
                // A precise tracker's joint, as the tracker shows it now.
                pose = *z;
                tracked = true;
                ps = ps.min(TRACKER_ANCHOR_SIGMA_M);
                rs = rs.min(TRACKER_ANCHOR_SIGMA_RAD);
            }
            joints.push(FusedJoint {
                id: JointId::Body { segment: s },
                segment: s,
                stage_from_joint: pose,
                linear_velocity: vg[i],
                angular_velocity: wg[i],
                position_sigma: ps,
                rotation_sigma: rs,
                valid: true,
                tracked,
                source,
                radius: 0.0,
            });
        }
        for side in Side::BOTH {
            let seg = side.hand_segment();
            let hj = joints[seg.index()];
            let wrist = hj.stage_from_joint
                * Isometry3::from_parts(Translation3::identity(), hand_segment_from_xr_wrist(side));
            let src = if hj.source == JointSource::Runtime {
                JointSource::Controller
            } else {
                JointSource::Model
            };
            for (j, local) in HandJoint::ALL.iter().zip(self.hands.as_ref()?[side as usize]) {
                let pose = wrist * local;
                let lever = pose.translation.vector - hj.stage_from_joint.translation.vector;
                joints.push(FusedJoint {
                    id: JointId::Hand { side, joint: *j },
                    segment: seg,
                    stage_from_joint: pose,
                    linear_velocity: hj.linear_velocity + hj.angular_velocity.cross(&lever),
                    angular_velocity: hj.angular_velocity,
                    position_sigma: hj.position_sigma + 0.02,
                    rotation_sigma: hj.rotation_sigma + 0.3,
                    valid: true,
                    // No finger source: a plausible hand, never claimed as observed.
                    tracked: false,
                    source: src,
                    radius: HAND_JOINT_RADII_M[j.index()] * template.scale,
                });
            }
        }
        Some(Skeleton { time: t, joints })
    }

    /// Runs one step and returns the skeleton at `t_out` (usually `ctx.now`).
    pub fn step_to(
        &mut self,
        ctx: &StepContext<'_>,
        latency: &[LatencyEstimate],
        links: &[Link],
        cals: &[SystemCalibration],
        t_out: Timestamp,
    ) -> Option<Skeleton> {
        self.ensure_anchors(ctx);
        // A system whose calibration is in a fault state (bumped, moved, origin reset) maps its
        // samples through an answer the calibrator no longer believes: they are not fused until
        // the fault clears (the joints only it sees coast and lose `tracked`). Its samples still
        // waiting were mapped through that answer too and are dropped; its streams' gating
        // counts restart, so the wrong samples never force their way in.
        for c in cals {
            let was = self.faulted.contains(&c.system);
            if c.fault && !was {
                self.faulted.push(c.system);
                let sources = &self.sources;
                self.pending.retain(|p| match p.from {
                    Origin::Stream(id) => sources
                        .get(&id)
                        .and_then(|s| s.as_ref())
                        .is_none_or(|s| s.system != c.system),
                    Origin::NativeBody(_) => true,
                });
            } else if !c.fault && was {
                self.faulted.retain(|s| *s != c.system);
            }
            if c.fault != was {
                for s in self.sources.values_mut().flatten().filter(|s| s.system == c.system) {
                    s.gated_in_a_row = 0;
                }
            }
        }
        // Collect fresh external samples first (even before start, so none is lost).
        for s in ctx.fresh {
            let Some(st) = ctx.streams.get(s.stream) else { continue };
            let StreamOrigin::External { system } = st.info.origin else { continue };
            self.last_arrival.insert(system, s.arrival);
            let Some(src) = self.source_for(ctx, links, s.stream) else { continue };
            let Some(cal) = cals.iter().find(|c| {
                c.system == src.system && c.state != CalibrationState::Uncalibrated && !c.fault
            }) else {
                continue;
            };
            let lat =
                latency.iter().find(|l| l.system == system).map_or(Duration::ZERO, |l| l.latency);
            self.pending.push(Self::to_stage(s, cal, lat, &self.config));
        }
        self.take_native_bodies(ctx);
        self.system_view.clear();
        for c in cals.iter().filter(|c| c.state != CalibrationState::Uncalibrated) {
            let lat =
                latency.iter().find(|l| l.system == c.system).map_or(Duration::ZERO, |l| l.latency);
            self.system_view.insert(c.system, (c.stage_from_ext, lat));
        }
        self.named_stream = self.named_streams();
        // A teleport of the headset (the runtime recentred its space, or a simulated clip looped)
        // cannot be fused as motion: start the body again from the next samples, keeping what
        // was learned of the user (bones, device offsets).
        let head_now = self
            .anchors
            .iter()
            .find(|a| a.segment == Segment::Head)
            .and_then(|a| ctx.streams.get(a.stream))
            .and_then(|s| s.latest)
            .map(|s| s.value.as_pose().translation.vector);
        if let (Some(h), Some(l)) = (head_now, self.last_head) {
            if (h - l).norm() > 0.4 {
                self.restart_body(ctx.now);
            }
        }
        self.last_head = head_now.or(self.last_head);
        if let Some(r) = self.reset_at {
            self.pending.retain(|p| p.t >= r + RESTART_FRESH_MARGIN);
        }
        if self.body.is_none() && !self.init(ctx, links, cals) {
            self.pending.retain(|p| ctx.now - p.t < Duration::from_millis(500));
            return None;
        }
        // How far the filter may advance: behind every active system's latency.
        let mut lag = Duration::ZERO;
        for (sys, arr) in &self.last_arrival {
            if ctx.now - *arr < Duration::from_millis(500) {
                let l =
                    latency.iter().find(|l| l.system == *sys).map_or(Duration::ZERO, |l| l.latency);
                lag = lag.max(l + Duration::from_secs_f64(self.config.lag_margin_s));
            }
        }
        let t_adv = (ctx.now - lag).max(self.t_f);
        // The output as it would be without this step's information, to blend the step's
        // corrections in (`smooth`). Not advanced by the filter's own predicted motion over the
        // step: that let a coasting velocity (after a gated or reset stretch) reach the output
        // unlimited, 50 mm steps on every torso joint and 0.47 m on a foot on kinect-bumped.
        let trackers = self.tracker_anchors(ctx, t_out);
        let before = self.output_body(ctx, t_out, &trackers).map(|b| b.world);
        self.pending.sort_by_key(|p| p.t);
        let mut keep = Vec::new();
        let pending = std::mem::take(&mut self.pending);
        let anchor_every = Duration::from_millis(11);
        for m in pending {
            if m.t > t_adv {
                keep.push(m);
                continue;
            }
            if m.t >= self.t_f + PREDICT_BUCKET {
                if self.last_anchor_t.is_none_or(|a| m.t - a >= anchor_every) {
                    self.advance(m.t);
                    self.apply_anchors(ctx, m.t);
                    self.last_anchor_t = Some(m.t);
                } else {
                    self.advance(m.t);
                }
                self.fuse_pending(ctx, &m, 0.0);
            } else {
                // Within a few ms of the filter's time, or behind it: fused at the filter's time
                // with the noise of that time difference (a whole-body prediction per sample of
                // a 25-joint system with random phases would cost more than the updates).
                let late = (self.t_f - m.t).as_secs_f64().abs();
                if late < 0.3 {
                    self.fuse_pending(ctx, &m, late);
                }
            }
        }
        self.pending = keep;
        self.advance(t_adv);
        if self.last_anchor_t.is_none_or(|a| t_adv - a >= anchor_every) {
            self.apply_anchors(ctx, t_adv);
            self.last_anchor_t = Some(t_adv);
        }
        if self.imu_body {
            let len = self.template_lengths();
            if let (Some(b), Some(body), Some(len)) =
                (self.body_size.as_mut(), self.body.as_ref(), len)
            {
                b.observe(t_adv.as_secs_f64(), body, &len);
            }
            // Re-laid only when the answer moved: the layout keeps the lengths otherwise (the
            // knee hinge and a restart lay them out again themselves).
            let scales = self.learned_scales();
            if self.applied_scales != Some(scales) {
                self.apply_body_size(scales);
            }
        }
        // The tracker anchors after this step's information (a source may have become precise
        // or been assigned): the output and the blend's exact joints use the same ones.
        let trackers = self.tracker_anchors(ctx, t_out);
        let mut sk = self.output(ctx, t_out, &trackers)?;
        let unblended: Vec<(Segment, Isometry3<f64>)> = sk
            .joints
            .iter()
            .filter_map(|j| j.body_segment().map(|s| (s, j.stage_from_joint)))
            .collect();
        let window = Duration::from_secs_f64(self.config.tracked_window_s);
        for (p, o) in self.blend.precise.iter_mut().zip(self.precise_obs) {
            *p = o.is_some_and(|o| t_out - o <= window + lag);
        }
        self.blend.exact = [false; SEGMENT_COUNT];
        for (seg, _) in &trackers {
            self.blend.exact[seg.index()] = true;
        }
        self.blend.apply(t_out, &mut sk.joints, before.as_deref());
        // Hand joints move with their (blended) hand segment.
        let moved: Vec<(Segment, Isometry3<f64>)> = sk
            .joints
            .iter()
            .filter_map(|j| j.body_segment().map(|s| (s, j.stage_from_joint)))
            .zip(unblended.iter())
            .map(|((s, after), (_, b))| (s, after * b.inverse()))
            .collect();
        for j in sk.joints.iter_mut().filter(|j| j.body_segment().is_none()) {
            if let Some((_, d)) = moved.iter().find(|(s, _)| *s == j.segment) {
                j.stage_from_joint = d * j.stage_from_joint;
            }
        }
        // Last: the native hands are in stage already, not on the blended segments.
        for side in Side::BOTH {
            let input = ctx.streams.hand(side);
            let f = &mut self.fingers[side as usize];
            f.apply(&self.config.fingers, input, ctx.now, t_out, side, &mut sk.joints);
        }
        Some(sk)
    }
}

/// The source a pending measurement comes from (a free function, so the filter may stay
/// borrowed meanwhile).
fn source_in<'a>(
    sources: &'a mut BTreeMap<StreamId, Option<Source>>,
    native: &'a mut [Source; SEGMENT_COUNT],
    from: Origin,
) -> Option<&'a mut Source> {
    match from {
        Origin::Stream(id) => sources.get_mut(&id)?.as_mut(),
        Origin::NativeBody(seg) => Some(&mut native[seg.index()]),
    }
}

/// A foot tracker's sample for [`fuse_leg`]: the ankle's stage position, the foot's rotation if
/// its mount is known, the headset's heading frame.
struct LegMeasurement<'a> {
    ankle: &'a Vector3<f64>,
    foot: Option<UnitQuaternion<f64>>,
    heading: &'a UnitQuaternion<f64>,
}

/// Fuses a foot tracker as the leg's pose: its ankle at `ankle` (stage), its foot's rotation
/// `foot` if the mount is known (the knee bends towards the foot's forward axis, else the
/// heading's). The knee comes from [`limb_ik`] with the filter's hip joint and bone lengths;
/// the upper and lower leg's rotations that put it there are fused as rotation measurements
/// (their twist unseen); the foot's own rotation is the caller's. Noise is scaled by `inflate`; any part gated
/// gates the sample.
fn fuse_leg(
    body: &mut Body,
    foot_k: usize,
    z: &LegMeasurement<'_>,
    length: &mut limb_ik::LimbLength,
    (thigh_len, shin_len): (f64, f64),
    inflate: f64,
    gate: f64,
) -> UpdateOutcome {
    let invalid = UpdateOutcome::Gated { mahalanobis2: f64::INFINITY };
    let Some(lower) = body.bones[foot_k].parent else { return invalid };
    let Some(upper) = body.bones[lower].parent else { return invalid };
    let ankle = z.ankle;
    let bend = z.foot.unwrap_or(*z.heading) * Vector3::z();
    let hip = body.world[upper].translation.vector;
    // The gate is physical: a foot cannot be far beyond the leg's reach from the hip. The
    // rotations the knee's kinematics imply are not gated against the filter's prediction: in
    // a kick the leg turns faster than its process model expects, and a gated foot would coast
    // away on its velocity while the tracker still sees it exactly.
    let reach = (ankle - hip).norm() / (thigh_len + shin_len);
    if !(thigh_len > 0.0 && shin_len > 0.0 && reach.is_finite()) {
        return invalid;
    }
    if gate.is_finite() && reach > LEG_REACH_GATE {
        // Scaled so that the caller's re-admission inflates the noise by the excess.
        return UpdateOutcome::Gated { mahalanobis2: gate * reach / LEG_REACH_GATE };
    }
    // The leg's length from the foot's reach (against the template's lengths, so the learned
    // value never feeds back into itself).
    length.add(reach);
    if let Some(s) = length.scale() {
        for (j, len) in [(lower, thigh_len), (foot_k, shin_len)] {
            if let Some(dir) = body.bones[j].offset.try_normalize(1e-9) {
                body.bones[j].offset = dir * (len * s);
            }
        }
        // `foot_k` is `lower`'s child.
        body.forward_subtree(lower);
    }
    let (thigh, shin) = (body.bones[lower].offset, body.bones[foot_k].offset);
    let Some((knee, _)) = limb_ik::middle_joint(&hip, ankle, thigh.norm(), shin.norm(), &bend)
    else {
        return invalid;
    };
    limb_ik::fuse_two_bones(
        body,
        (upper, lower),
        (thigh, shin),
        &knee,
        ankle,
        (LEG_IK_SIGMA_RAD, LEG_IK_TWIST_SIGMA_RAD),
        inflate,
    )
}

/// Places the arms marked in `unseen` (left, right) between their shoulder joint and their
/// controller's wrist at `t` ([`arm_ik`]), the elbow by the torso-frame swivel rule.
fn place_unseen_arms(
    anchors: &[Anchor],
    ctx: &StepContext<'_>,
    t: Timestamp,
    body: &mut Body,
    unseen: [bool; 2],
    inflate: f64,
) {
    for (side, (_, hand)) in ARMS.iter().enumerate().filter(|(side, _)| unseen[*side]) {
        let Some(a) = anchors.iter().find(|a| a.segment == *hand) else { continue };
        let Some(z) = SkeletonFusion::device_pose(ctx, a.stream, t) else { continue };
        let wrist = (z * a.segment_from_device.inverse()).translation.vector;
        let bend = arm_ik::bend_direction(&body.world[Segment::UpperChest.index()].rotation, side);
        arm_ik::fuse_arm(body, hand.index(), &wrist, &bend, inflate);
    }
}

/// Pulls `body` onto every anchor's runtime pose at `t` (near-exact: the runtime's own noise);
/// returns the segments it anchored.
fn apply_anchors_to(
    anchors: &[Anchor],
    ctx: &StepContext<'_>,
    t: Timestamp,
    body: &mut Body,
    depth: usize,
    imu_upper_arms: [bool; 2],
) -> Vec<Segment> {
    let mut done = Vec::with_capacity(anchors.len());
    for a in anchors {
        let Some(z) = SkeletonFusion::device_pose(ctx, a.stream, t) else { continue };
        let k = a.segment.index();
        let s = a.segment_from_device.translation.vector;
        let m = a.segment_from_device.rotation;
        // The filter takes the anchors with a model-error allowance (the output copies the
        // runtime pose exactly anyway): near-zero noise would make every frame's correction a
        // violent kick through the whole chain.
        let pr = Matrix3::identity() * ANCHOR_FILTER_SIGMA_M.powi(2);
        // The head moves the spine and the root position, never the hips' rotation (that would
        // swing the legs); the hands move their arms.
        let depth = match a.segment {
            Segment::Head => depth + filter::ROOT_POSITION,
            // An upper arm an IMU measures keeps that rotation: a hand that its model arm
            // does not reach (a bone length, the controller's offset) bends the forearm only,
            // instead of swinging the measured upper arm and the clavicle off (shoulder
            // joints 11 cm off on imu-suit).
            Segment::LeftHand if imu_upper_arms[0] => depth.min(2),
            Segment::RightHand if imu_upper_arms[1] => depth.min(2),
            _ => depth.min(4),
        };
        body.update_point(k, &s, &z.translation.vector, &pr, depth, f64::INFINITY, f64::INFINITY);
        let rr = Matrix3::identity() * 0.5f64.to_radians().powi(2);
        body.update_rotation(k, &m, &z.rotation, &rr, 1, None, f64::INFINITY);
        done.push(a.segment);
    }
    done
}

impl FusionStage for SkeletonFusion {
    fn step(
        &mut self,
        ctx: &StepContext<'_>,
        latency: &[LatencyEstimate],
        links: &[Link],
        calibrations: &[SystemCalibration],
    ) -> Option<Skeleton> {
        self.step_to(ctx, latency, links, calibrations, ctx.now)
    }

    fn native_body_gated(&self) -> u64 {
        self.native_body_rejected()
    }

    fn tracker_assignments(&self) -> Vec<TrackerAssignment> {
        self.sources
            .iter()
            .filter_map(|(id, src)| {
                let src = src.as_ref().filter(|s| s.semantics == Semantics::AssignedTracker)?;
                let segment = src.assigner.as_ref()?.assigned()?;
                Some(TrackerAssignment { stream: *id, segment })
            })
            .collect()
    }
}
