//! The finger-source path: the runtime's own hand tracking (XR_EXT_hand_tracking, pushed by the
//! layer as [`HandSample`]s) drives the fused hands.
//!
//! # Contract
//! Input: the newest two native samples of a side ([`HandInput`]), stage space, joints true at
//! the sample's `time` (host clock), and the fused skeleton's relaxed, controller-anchored hand
//! of that side at `t_out`. Output: that hand's 26 joints rewritten in place.
//!
//! # Which wins: the native wrist or the controller
//! While a native sample is fresh (it arrived at most [`FingerConfig::stale_after_s`] before
//! `now`), all 26 joints, wrist and palm included, are the native joints, moved from their time
//! to `t_out` with their own finite-difference velocities (at most
//! [`FingerConfig::max_shift_s`]). They measure the joints themselves, in the runtime's own space
//! and on its clock, exactly like the controller pose; the controller-anchored wrist is the
//! controller through a template offset, a guess of where the hand sits on the grip. The body's
//! hand segment stays on the controller (the arm chain is anchored there).
//!
//! # Continuity
//! Each joint is `W · slerp_pose(model_local, native_local, α)`, where `W` is the relaxed model's
//! wrist (on the controller) and `native_local = W⁻¹ · native`. α moves to 1 while the native
//! hand is fresh and to 0 once it is stale, at a rate bounded so that the blend alone moves no
//! joint faster than [`FingerConfig::max_blend_speed_mps`] (and takes at least
//! [`FingerConfig::min_blend_s`]); meanwhile the last native hand is held in `W`'s frame, so it
//! follows the controller. Joints are tracked only while fresh, fully blended in (α = 1) and
//! where the runtime said tracked; their source is [`JointSource::NativeHand`] then, and the
//! model's (controller or model) while blending: a consumer holding the native hand itself
//! (the layer on such a runtime) answers with the fused hand only from then on, so it never
//! sees the blend, only the native hand before and the fused one after.

use nalgebra::{Isometry3, Vector3};

use crate::math::{slerp_pose, so3};
use crate::pipeline::{FusedJoint, HandInput, JointId, JointSource};
use crate::skeleton::{HandJoint, Side, HAND_JOINT_COUNT};
use crate::stream::HandSample;
use crate::time::Timestamp;

/// Tunables of the finger-source path.
#[derive(Clone, Copy, Debug)]
pub struct FingerConfig {
    /// A native hand sample older than this (by arrival) no longer drives the hand (s).
    pub stale_after_s: f64,
    /// The shortest blend between the native hand and the model (s).
    pub min_blend_s: f64,
    /// The fastest any joint may move from the blend alone (m/s).
    pub max_blend_speed_mps: f64,
    /// The furthest a native sample is moved in time to the output time (s).
    pub max_shift_s: f64,
}

impl Default for FingerConfig {
    fn default() -> Self {
        // 150 ms: a few frames of a 60-90 Hz app that stopped asking, well above the gap between
        // two of its queries; 0.4 m/s keeps a 40 ms engine step under 16 mm of blend.
        FingerConfig {
            stale_after_s: 0.15,
            min_blend_s: 0.25,
            max_blend_speed_mps: 0.4,
            max_shift_s: 0.05,
        }
    }
}

/// 1σ of a native joint (m, rad): the runtime's hand tracking, a few millimetres.
const NATIVE_POSITION_SIGMA_M: f64 = 0.005;
const NATIVE_ROTATION_SIGMA_RAD: f64 = 0.05;

type Hand = [Isometry3<f64>; HAND_JOINT_COUNT];

/// One side's blend between the native hand and the model.
#[derive(Clone, Debug, Default)]
pub(crate) struct FingerBlend {
    /// 0 = the model, 1 = the native hand.
    alpha: f64,
    /// The last native hand in the model wrist's frame, and its radii.
    held: Option<(Hand, [f64; HAND_JOINT_COUNT])>,
    last: Option<Timestamp>,
}

/// A native sample moved to `t` with velocities from its predecessor: (poses, linear and
/// angular velocities in stage).
fn native_at(
    cfg: &FingerConfig,
    input: &HandInput,
    s: &HandSample,
    t: Timestamp,
) -> (Hand, [Vector3<f64>; HAND_JOINT_COUNT], [Vector3<f64>; HAND_JOINT_COUNT]) {
    let mut v = [Vector3::zeros(); HAND_JOINT_COUNT];
    let mut w = [Vector3::zeros(); HAND_JOINT_COUNT];
    if let Some(p) = input.previous {
        let dt = (s.time - p.time).as_secs_f64();
        if dt > 1e-4 && dt < 0.1 {
            for ((v, w), (a, b)) in
                v.iter_mut().zip(w.iter_mut()).zip(p.joints.iter().zip(&s.joints))
            {
                if a.valid && b.valid {
                    let (pa, pb) = (&a.stage_from_joint, &b.stage_from_joint);
                    *v = (pb.translation.vector - pa.translation.vector) / dt;
                    *w = so3::log(&(pb.rotation * pa.rotation.inverse())) / dt;
                }
            }
        }
    }
    let shift = (t - s.time).as_secs_f64().clamp(-cfg.max_shift_s, cfg.max_shift_s);
    let mut poses = [Isometry3::identity(); HAND_JOINT_COUNT];
    for (k, (o, j)) in poses.iter_mut().zip(&s.joints).enumerate() {
        let p = j.stage_from_joint;
        *o = Isometry3::from_parts(
            (p.translation.vector + v[k] * shift).into(),
            so3::exp(&(w[k] * shift)) * p.rotation,
        );
    }
    (poses, v, w)
}

impl FingerBlend {
    /// Rewrites `side`'s hand joints in `joints` (the relaxed model at `t_out`) from the native
    /// hand, if there is one or was one recently. `now` is the engine step's time.
    pub(crate) fn apply(
        &mut self,
        cfg: &FingerConfig,
        input: &HandInput,
        now: Timestamp,
        t_out: Timestamp,
        side: Side,
        joints: &mut [FusedJoint],
    ) {
        let dt = self.last.map_or(0.0, |l| (t_out - l).as_secs_f64().clamp(0.0, 0.1));
        self.last = Some(t_out);
        let Some(start) =
            joints.iter().position(|j| j.id == JointId::Hand { side, joint: HandJoint::Palm })
        else {
            return;
        };
        let Some(hand) = joints.get_mut(start..start + HAND_JOINT_COUNT) else { return };
        if !hand.iter().zip(HandJoint::ALL).all(|(j, h)| j.id == JointId::Hand { side, joint: h }) {
            return;
        }
        let wrist = hand[HandJoint::Wrist.index()].stage_from_joint;
        let to_local = wrist.inverse();
        let model: Hand = std::array::from_fn(|k| to_local * hand[k].stage_from_joint);
        let fresh = input
            .latest
            .filter(|s| (now - s.arrival).as_secs_f64() <= cfg.stale_after_s && s.side == side);
        let native = fresh.map(|s| native_at(cfg, input, &s, t_out));
        if let (Some(s), Some((poses, _, _))) = (&fresh, &native) {
            let local: Hand =
                std::array::from_fn(
                    |k| {
                        if s.joints[k].valid {
                            to_local * poses[k]
                        } else {
                            model[k]
                        }
                    },
                );
            let radii = std::array::from_fn(|k| {
                let n = &s.joints[k];
                if n.valid && n.radius > 0.0 {
                    n.radius
                } else {
                    hand[k].radius
                }
            });
            self.held = Some((local, radii));
        }
        let Some((target, radii)) = self.held else {
            self.alpha = 0.0;
            return;
        };
        // The blend's rate: bounded by the largest distance it has to cover.
        let dist = model
            .iter()
            .zip(&target)
            .map(|(a, b)| (a.translation.vector - b.translation.vector).norm())
            .fold(0.0, f64::max);
        let rate = (1.0 / cfg.min_blend_s).min(cfg.max_blend_speed_mps / dist.max(1e-6));
        let goal = if fresh.is_some() { 1.0 } else { 0.0 };
        self.alpha = if self.alpha < goal {
            (self.alpha + rate * dt).min(goal)
        } else {
            (self.alpha - rate * dt).max(goal)
        };
        let a = self.alpha;
        if a <= 0.0 && fresh.is_none() {
            self.held = None;
            return;
        }
        for (k, j) in hand.iter_mut().enumerate() {
            match (&fresh, &native) {
                (Some(s), Some((poses, v, w))) if a >= 1.0 && s.joints[k].valid => {
                    j.stage_from_joint = poses[k];
                    j.linear_velocity = v[k];
                    j.angular_velocity = w[k];
                }
                _ => j.stage_from_joint = wrist * slerp_pose(&model[k], &target[k], a),
            }
            j.radius += (radii[k] - j.radius) * a;
            j.position_sigma += (NATIVE_POSITION_SIGMA_M - j.position_sigma) * a;
            j.rotation_sigma += (NATIVE_ROTATION_SIGMA_RAD - j.rotation_sigma) * a;
            // Native only once fully blended in: a consumer that has the native hand itself
            // (the layer on such a runtime) keeps it until then, so it never sees the blend.
            if let (Some(s), true) = (&fresh, a >= 1.0) {
                let n = &s.joints[k];
                j.tracked = n.valid && n.tracked;
                j.source = JointSource::NativeHand;
            }
        }
    }
}
