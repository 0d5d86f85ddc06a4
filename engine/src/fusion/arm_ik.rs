//! Arms that nothing but the controllers sees: the elbow placed by two-bone inverse kinematics
//! ([`super::limb_ik`]) between the shoulder joint and the wrist.
//!
//! # Why
//! Without an arm sensor the only measurement of the arm is the controller, which the fusion
//! takes as a position of the hand joint pulled through the chain (hand, forearm, upper arm,
//! clavicle). A linearised position update at the end of a two-bone chain cannot tell which
//! way the elbow bends and leaves it wherever the last corrections pushed it: on the
//! Lighthouse and tracker scenarios the elbows were 150-220 mm off, swinging through the
//! body. Given the shoulder joint (from the filter's torso), the wrist (the controller) and the
//! two bone lengths, the elbow lies on a circle; a plausible rule picks the point on it.
//!
//! # The elbow's side (the swivel rule)
//! The elbow flexes forward, so it points back, and somewhat down and out to its own side, in
//! the torso's frame ([`bend_direction`]). Over the four CMU clips the true elbow's offset from
//! the shoulder-to-wrist line averages 0.9 back, 0.1-0.7 down, 0-0.5 out (unit vector in the
//! upper chest's frame), and stays near that mean (the mean of the unit offsets is 0.75-0.97
//! long). A first rule, mostly down (down 1, out 0.5, back 0.5), put one elbow 20-40 mm worse
//! on cmu_131_02 than no rule. The elbow is put in the plane of the shoulder-to-wrist line and
//! that direction, on its side (the component of the direction across the line): a hanging
//! arm's elbow behind the line, a hand reaching forward an elbow below it. The rule has no
//! memory and depends only on the torso and the two end points, so it never flips between
//! solutions from one frame to the next (the circle's point moves continuously with its
//! inputs, except for an arm exactly along the bend direction, where the arm is straight and
//! the elbow on the line).
//!
//! # Contract
//! Stage space, metres, radians; segment frames as in [`crate::skeleton`] (X the user's left,
//! Y up, Z forward). [`fuse_arm`] fuses the upper arm's and the forearm's rotations that put
//! the elbow and the wrist there as rotation measurements of the filter's bones (their twist
//! about the bone is not seen), so the filter keeps its own covariance bookkeeping and the
//! blend of the output stays in charge of how fast the output follows.

use nalgebra::{UnitQuaternion, Vector3};

use super::filter::{Body, UpdateOutcome};
use super::limb_ik;

/// Noise (rad) of the arm rotations the rule implies: a guess of the elbow's swivel, far less
/// certain than a leg's knee (which bends towards the foot's forward axis).
pub const ARM_IK_SIGMA_RAD: f64 = 0.15;
/// The twist about the bone is not observed at all.
pub const ARM_IK_TWIST_SIGMA_RAD: f64 = 1.0;

/// Weights of the bend direction in the torso's frame: down, out to the arm's own side, back
/// (the anatomical direction, rounded; checked against the clips' true elbows, see above).
const BEND_DOWN: f64 = 0.4;
const BEND_OUT: f64 = 0.3;
const BEND_BACK: f64 = 1.0;

/// The direction (stage, unit) an unobserved elbow of arm `side` (0 left, 1 right) bends
/// towards, given the torso segment's stage rotation (body frame: X the user's left).
pub fn bend_direction(torso: &UnitQuaternion<f64>, side: usize) -> Vector3<f64> {
    let out = if side == 0 { 1.0 } else { -1.0 };
    let local = Vector3::new(out * BEND_OUT, -BEND_DOWN, -BEND_BACK).normalize();
    torso * local
}

/// Fuses arm `hand_k`'s upper arm and forearm (the hand's parent and grandparent) as the
/// rotations that put the elbow where [`limb_ik::middle_joint`] places it between the filter's
/// shoulder joint and `wrist` (stage), bending towards `bend`, with the filter's bone lengths.
/// Noise [`ARM_IK_SIGMA_RAD`] scaled by `inflate` (variance factor); never gated (the rule is
/// the model, not a sensor that may glitch).
pub fn fuse_arm(
    body: &mut Body,
    hand_k: usize,
    wrist: &Vector3<f64>,
    bend: &Vector3<f64>,
    inflate: f64,
) -> UpdateOutcome {
    let invalid = UpdateOutcome::Gated { mahalanobis2: f64::INFINITY };
    let Some(lower) = body.bones[hand_k].parent else { return invalid };
    let Some(upper) = body.bones[lower].parent else { return invalid };
    let shoulder = body.world[upper].translation.vector;
    let (arm, forearm) = (body.bones[lower].offset, body.bones[hand_k].offset);
    let Some((elbow, _)) =
        limb_ik::middle_joint(&shoulder, wrist, arm.norm(), forearm.norm(), bend)
    else {
        return invalid;
    };
    limb_ik::fuse_two_bones(
        body,
        (upper, lower),
        (arm, forearm),
        &elbow,
        wrist,
        (ARM_IK_SIGMA_RAD, ARM_IK_TWIST_SIGMA_RAD),
        inflate,
    )
}
