//! The scenario's ground truth in OpenXR terms: what the mock runtime reports and what a test
//! client (the probe) compares against. Safe Rust, no FFI.
//!
//! # Time
//! `XrTime` is host `CLOCK_MONOTONIC` nanoseconds (the clock of `xrfusion_ipc::host_now_ns`).
//! Scenario time `s` (seconds) is `(t_ns - epoch_ns) / 1e9`, where `epoch_ns` is the host time at
//! which the scenario starts ([`Truth::epoch_ns`]).
//!
//! # Frames: the one conversion
//! Stage space is the simulator's stage (right-handed, +Y up, metres). The simulator's device and
//! segment frames face **+Z** with +X to the user's **left** (the BVH convention of
//! `xrfusion_engine::motion`), while OpenXR's view and controller poses face **-Z** with +X to the
//! right. [`sim_from_xr`] is that half turn about +Y; every OpenXR pose the mock reports for a
//! runtime device is `stage_from_sim_device · sim_from_xr` ([`Truth::device_pose`]). Hand
//! joints are built in the XR_EXT_hand_tracking frames directly: the wrist is the hand *segment*
//! composed with `skeleton::hand_segment_from_xr_wrist`, the fingers the engine's relaxed hand
//! ([`skeleton::relaxed_hand`] at [`HAND_SCALE`]), curled over time when
//! [`Truth::with_finger_curl`] is on (`XRFUSION_MOCK_NATIVE_FINGER_CURL=1`), so that a hand
//! following the native joints is distinguishable from the relaxed model. Body joints follow
//! `skeleton::joint_sets`.

use std::path::Path;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use xrfusion_engine::motion::{Segment, SegmentPoses, SEGMENT_COUNT};
use xrfusion_engine::pipeline::{FusedJoint, JointId, JointSource, Skeleton};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::native_body::NativeBodySim;
use xrfusion_engine::sim::Simulation;
use xrfusion_engine::skeleton::{
    hand_segment_from_xr_wrist, relaxed_hand, HandJoint, Side, HAND_JOINT_COUNT, HAND_JOINT_RADII_M,
};
use xrfusion_engine::stream::DeviceRole;
use xrfusion_engine::time::Timestamp;

/// The built-in scenario (`tools/scenarios/demo.toml`), used when `XRFUSION_MOCK_SCENARIO` is unset.
pub const DEFAULT_SCENARIO: &str = include_str!("../../../tools/scenarios/demo.toml");

/// Scale of the relaxed hand the mock reports as native hand tracking (1.0: the engine's adult hand).
pub const HAND_SCALE: f64 = 1.0;

/// `sim_device_from_xr_device`: a half turn about +Y (sim frames face +Z, X left; OpenXR's face
/// -Z, X right). The only place this conversion is written.
pub fn sim_from_xr() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI)
}

/// Loads a scenario: from `path`, or the built-in demo when `None`.
pub fn load_scenario(path: Option<&Path>) -> Result<Scenario, String> {
    match path {
        Some(p) => Scenario::load(p).map_err(|e| e.to_string()),
        None => Scenario::parse(DEFAULT_SCENARIO, Path::new("<built-in demo.toml>"))
            .map_err(|e| e.to_string()),
    }
}

/// Period of the procedural finger curl (s): open, fist, open.
pub const CURL_PERIOD_S: f64 = 1.5;
/// Flexion of each finger joint at the fist (rad); three joints per finger make ~2 rad.
pub const CURL_MAX_RAD: f64 = 0.7;

/// The finger chains in `XrHandJointEXT` indices, from the metacarpal to the tip.
const FINGERS: [&[usize]; 5] = [
    &[2, 3, 4, 5],
    &[6, 7, 8, 9, 10],
    &[11, 12, 13, 14, 15],
    &[16, 17, 18, 19, 20],
    &[21, 22, 23, 24, 25],
];

/// `local` (wrist-frame joints) with every finger flexed by `angle` at each joint past the
/// metacarpal: about the joint's own X axis, towards the palm (-Y; the tip lies along -Z).
pub fn curl_hand(local: &mut [Isometry3<f64>; HAND_JOINT_COUNT], angle: f64) {
    let orig = *local;
    let bend = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -angle);
    for chain in FINGERS {
        for k in 1..chain.len() {
            let (parent, child) = (chain[k - 1], chain[k]);
            let rel = orig[parent].inverse() * orig[child];
            let b = if k >= 2 { bend } else { UnitQuaternion::identity() };
            local[child] = local[parent] * Isometry3::from_parts(Translation3::identity(), b) * rel;
        }
    }
}

/// A scenario played on the host clock.
#[derive(Debug)]
pub struct Truth {
    sim: Simulation,
    epoch_ns: i64,
    finger_curl: bool,
}

impl Truth {
    /// Plays `scenario` with `seed`, scenario time 0 at host time `epoch_ns`.
    pub fn new(scenario: &Scenario, seed: u64, epoch_ns: i64) -> Result<Truth, String> {
        let sim = Simulation::new(scenario, seed).map_err(|e| e.to_string())?;
        Ok(Truth { sim, epoch_ns, finger_curl: false })
    }

    /// Curls the fingers procedurally over time ([`curl_hand`], period [`CURL_PERIOD_S`]).
    pub fn with_finger_curl(mut self, on: bool) -> Truth {
        self.finger_curl = on;
        self
    }

    /// The flexion of each finger joint at `t_ns` (0 without the curl).
    pub fn curl_angle(&self, t_ns: i64) -> f64 {
        if !self.finger_curl {
            return 0.0;
        }
        let phase = self.scenario_s(t_ns) / CURL_PERIOD_S * std::f64::consts::TAU;
        CURL_MAX_RAD * (0.5 - 0.5 * phase.cos())
    }

    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }

    /// Host time (ns) of scenario time 0.
    pub fn epoch_ns(&self) -> i64 {
        self.epoch_ns
    }

    /// Scenario seconds at host time `t_ns`.
    pub fn scenario_s(&self, t_ns: i64) -> f64 {
        (t_ns - self.epoch_ns) as f64 * 1e-9
    }

    /// Whether the scenario has a runtime device of this role.
    pub fn has_device(&self, role: DeviceRole) -> bool {
        self.sim.devices.iter().any(|d| d.role == role)
    }

    /// `stage_from_xr_device` of the first runtime device with `role` at host time `t_ns`, in
    /// OpenXR's device frame convention (-Z forward, +Y up, +X right).
    pub fn device_pose(&self, role: DeviceRole, t_ns: i64) -> Option<Isometry3<f64>> {
        let d = self.sim.devices.iter().find(|d| d.role == role)?;
        let mut p = self.sim.device_truth(d, self.scenario_s(t_ns));
        p.rotation *= sim_from_xr();
        Some(p)
    }

    /// The XR_EXT_hand_tracking wrist frame of `side` at `t_ns`: the hand segment turned by
    /// `hand_segment_from_xr_wrist`.
    pub fn wrist_pose(&self, side: Side, t_ns: i64) -> Isometry3<f64> {
        let seg = self.sim.motion.segment_pose(side.hand_segment(), self.scenario_s(t_ns));
        seg * Isometry3::from_parts(Translation3::identity(), hand_segment_from_xr_wrist(side))
    }

    /// Every XR_EXT_hand_tracking joint of `side` at `t_ns` (`stage_from_joint`, `XrHandJointEXT`
    /// order) with its radius.
    pub fn hand_joints(&self, side: Side, t_ns: i64) -> [(Isometry3<f64>, f64); HAND_JOINT_COUNT] {
        let wrist = self.wrist_pose(side, t_ns);
        let mut local = relaxed_hand(side, HAND_SCALE);
        curl_hand(&mut local, self.curl_angle(t_ns));
        let mut out = [(Isometry3::identity(), 0.0); HAND_JOINT_COUNT];
        for j in HandJoint::ALL {
            out[j.index()] = (wrist * local[j.index()], HAND_JOINT_RADII_M[j.index()] * HAND_SCALE);
        }
        out
    }

    /// The truth as an engine [`Skeleton`] (every segment, then both hands), so the OpenXR joint
    /// sets of `skeleton::joint_sets` map it exactly as they map the fused skeleton.
    pub fn skeleton(&self, t_ns: i64) -> Skeleton {
        let t_s = self.scenario_s(t_ns);
        let mut poses = SegmentPoses::new();
        self.sim.motion.all_segment_poses(t_s, &mut poses);
        let joint = |id: JointId, segment: Segment, pose: Isometry3<f64>, radius: f64| FusedJoint {
            id,
            segment,
            stage_from_joint: pose,
            linear_velocity: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
            position_sigma: 0.0,
            rotation_sigma: 0.0,
            valid: true,
            tracked: true,
            source: JointSource::Fused,
            radius,
        };
        let mut joints: Vec<FusedJoint> = Segment::ALL
            .iter()
            .map(|&s| joint(JointId::Body { segment: s }, s, poses[s], 0.0))
            .collect();
        for side in Side::BOTH {
            for (j, (pose, r)) in HandJoint::ALL.iter().zip(self.hand_joints(side, t_ns)) {
                joints.push(joint(JointId::Hand { side, joint: *j }, side.hand_segment(), pose, r));
            }
        }
        Skeleton { time: Timestamp(t_ns - self.epoch_ns), joints }
    }

    /// What a native body tracker reports at `t_ns`: [`Truth::skeleton`] with every segment
    /// replaced by `estimator`'s estimate of it (pose and tracked flag); the hands stay the
    /// truth's. The runtime's native body trackers and the tests' offline references both go
    /// through this.
    pub fn estimated_skeleton(&self, estimator: &mut NativeBodySim, t_ns: i64) -> Skeleton {
        let mut sk = self.skeleton(t_ns);
        let segments: [Isometry3<f64>; SEGMENT_COUNT] =
            std::array::from_fn(|i| sk.joints[i].stage_from_joint);
        let est = estimator.estimate(&segments, self.scenario_s(t_ns));
        for (j, e) in sk.joints.iter_mut().zip(est) {
            j.stage_from_joint = e.stage_from_segment;
            j.tracked = e.tracked;
        }
        sk
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> Truth {
        Truth::new(&load_scenario(None).unwrap(), 1, 1_000_000_000).unwrap()
    }

    #[test]
    fn the_head_looks_along_the_simulated_heading_as_openxr_minus_z() {
        let t = truth();
        let sim = t.simulation();
        let head = sim.devices.iter().find(|d| d.role == DeviceRole::Head).unwrap();
        for k in 0..20 {
            let t_ns = 1_000_000_000 + k * 250_000_000;
            let sim_pose = sim.device_truth(head, t.scenario_s(t_ns));
            let xr = t.device_pose(DeviceRole::Head, t_ns).unwrap();
            // Same position; OpenXR's -Z is the simulated +Z, OpenXR's +X the simulated -X.
            assert!((xr.translation.vector - sim_pose.translation.vector).norm() < 1e-12);
            let fwd_xr = xr.rotation * -Vector3::z();
            let fwd_sim = sim_pose.rotation * Vector3::z();
            assert!((fwd_xr - fwd_sim).norm() < 1e-9, "{fwd_xr} vs {fwd_sim}");
            let right_xr = xr.rotation * Vector3::x();
            let left_sim = sim_pose.rotation * Vector3::x();
            assert!((right_xr + left_sim).norm() < 1e-9);
            assert!(
                ((xr.rotation * Vector3::y()) - sim_pose.rotation * Vector3::y()).norm() < 1e-9
            );
        }
    }

    #[test]
    fn the_head_is_at_eye_height_and_the_right_eye_side_is_the_users_right() {
        let t = truth();
        let sim = t.simulation();
        let head = t.device_pose(DeviceRole::Head, t.epoch_ns()).unwrap();
        assert!(head.translation.y > 1.3 && head.translation.y < 2.0, "{}", head.translation);
        // The user's right is the simulated body's -X (BVH: +X is the left); OpenXR's +X must
        // point there, so the right eye (view +X) sits on the right shoulder's side.
        let t_s = 0.0;
        let r = sim.motion.segment_pose(Segment::RightShoulder, t_s).translation.vector;
        let l = sim.motion.segment_pose(Segment::LeftShoulder, t_s).translation.vector;
        let right_dir = head.rotation * Vector3::x();
        assert!(right_dir.dot(&(r - l).normalize()) > 0.5, "view +X {right_dir} vs shoulders");
    }

    #[test]
    fn curled_fingers_keep_their_bone_lengths_and_close_towards_the_palm() {
        let open = truth();
        let curled = truth().with_finger_curl(true);
        let quarter = open.epoch_ns() + (CURL_PERIOD_S * 0.5e9) as i64;
        assert_eq!(open.curl_angle(quarter), 0.0);
        assert!((curled.curl_angle(quarter) - CURL_MAX_RAD).abs() < 1e-9);
        assert!(curled.curl_angle(open.epoch_ns()).abs() < 1e-12, "open at scenario time 0");
        let (a, b) =
            (open.hand_joints(Side::Left, quarter), curled.hand_joints(Side::Left, quarter));
        for chain in FINGERS {
            for w in chain.windows(2) {
                let len = |h: &[(Isometry3<f64>, f64)]| {
                    (h[w[1]].0.translation.vector - h[w[0]].0.translation.vector).norm()
                };
                assert!((len(&a) - len(&b)).abs() < 1e-9, "bone {w:?}");
            }
        }
        // A small flexion moves the middle tip towards the palm side (-Y of the wrist frame);
        // the fist brings it several cm closer to the wrist.
        let tip = HandJoint::MiddleTip.index();
        let relaxed = relaxed_hand(Side::Left, HAND_SCALE);
        let mut bent = relaxed;
        curl_hand(&mut bent, 0.2);
        let d = bent[tip].translation.vector - relaxed[tip].translation.vector;
        assert!(d.y < -0.01, "{d}");
        let reach = |h: &[(Isometry3<f64>, f64)]| {
            (h[tip].0.translation.vector - h[HandJoint::Wrist.index()].0.translation.vector).norm()
        };
        assert!(reach(&a) - reach(&b) > 0.03, "{} -> {}", reach(&a), reach(&b));
    }

    #[test]
    fn the_scenario_clock_starts_at_the_epoch() {
        let t = truth();
        assert_eq!(t.scenario_s(1_000_000_000), 0.0);
        assert!((t.scenario_s(3_500_000_000) - 2.5).abs() < 1e-12);
    }

    #[test]
    fn the_hand_joints_sit_at_the_hand_segment_and_the_skeleton_holds_them() {
        let t = truth();
        let t_ns = 2_000_000_000;
        for side in Side::BOTH {
            let joints = t.hand_joints(side, t_ns);
            let seg = t.simulation().motion.segment_pose(side.hand_segment(), t.scenario_s(t_ns));
            let wrist = joints[HandJoint::Wrist.index()].0;
            assert!((wrist.translation.vector - seg.translation.vector).norm() < 1e-12);
            let tip = joints[HandJoint::MiddleTip.index()].0;
            let d = (tip.translation.vector - wrist.translation.vector).norm();
            assert!(d > 0.1 && d < 0.25, "middle tip {d} m from the wrist");
            let sk = t.skeleton(t_ns);
            let h = sk.hand(side, HandJoint::MiddleTip).unwrap();
            assert_eq!(h.stage_from_joint, tip);
        }
    }
}
