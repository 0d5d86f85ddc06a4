//! The neck's share of the head's turn on the torso, for a neck that nothing measures.
//!
//! # Why
//! The headset gives the head's orientation and an IMU the chest's, but no sensor sits on the
//! neck: how the head's rotation against the upper chest splits between the neck's base
//! (the lower cervical spine, this model's neck joint) and the head joint (the upper cervical
//! spine) is not observed. Left to the filter, the neck stays at its start rotation and the
//! head joint takes the whole turn, so when the user looks down the chain from the headset to
//! the torso stays straight and the torso, and every joint hung from it, is placed one
//! neck-length times the neck's missed angle too far back (cmu_131_02 looks down by ~50° for
//! 6 s of its 10 s: neck and upper chest 25 → 66 mm, hips 54 → 121 mm).
//!
//! In flexion the lower cervical spine takes roughly 60 % of the head-on-trunk angle and the
//! upper (occiput to C2) roughly 40 %; in axial rotation the upper takes about half
//! (atlanto-axial joint). [`NECK_SHARE`] = 0.5 is that split rounded, one value for every
//! axis: a body-model prior, not fitted to a clip.
//!
//! # Contract
//! [`share_head_turn`] takes the filter's body (local rotations `parent_from_segment`) and
//! the neck's and head's local rotations at the layout (`start`); it sets the neck's local
//! rotation to [`NECK_SHARE`] of the change of the upper-chest-to-head rotation since the
//! layout (in the upper chest's frame) and the head's to the rest, so that rotation, hence
//! the head's orientation in stage space, is unchanged. Only the position of the head joint
//! against the torso moves. Radians, no time base (it is a constraint applied per step).

use nalgebra::UnitQuaternion;

use super::filter::Body;
use crate::motion::Segment;

/// The neck joint's share of the head's rotation on the upper chest (see the module docs).
pub const NECK_SHARE: f64 = 0.5;

/// The neck's and the head's local rotations at the layout, which the share refers to.
#[derive(Clone, Copy, Debug)]
pub struct NeckStart {
    pub neck: UnitQuaternion<f64>,
    pub head: UnitQuaternion<f64>,
}

impl NeckStart {
    /// The layout's rotations of `body`.
    pub fn of(body: &Body) -> NeckStart {
        NeckStart {
            neck: body.bones[Segment::Neck.index()].q,
            head: body.bones[Segment::Head.index()].q,
        }
    }
}

/// Splits the upper-chest-to-head rotation between the neck and the head joints (module docs)
/// and updates the head's and its subtree's world poses.
pub fn share_head_turn(body: &mut Body, start: &NeckStart) {
    let (n, h) = (Segment::Neck.index(), Segment::Head.index());
    let total = body.bones[n].q * body.bones[h].q;
    let total0 = start.neck * start.head;
    // The change since the layout, as a rotation of the head in the upper chest's frame.
    let change = total * total0.inverse();
    let neck = change.powf(NECK_SHARE) * start.neck;
    body.bones[n].q = neck;
    body.bones[h].q = neck.inverse() * total;
    body.forward_subtree(n);
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Vector3};

    use super::*;
    use crate::skeleton::BodyTemplate;

    fn template_body() -> Body {
        crate::fusion::tests::template_body(&BodyTemplate::scaled(1.7), 2.0)
    }

    /// The head's stage orientation is kept, the neck takes half the turn, and the head joint
    /// moves forward and down when the head pitches down on the torso.
    #[test]
    fn a_head_looking_down_bends_the_neck_by_half_and_keeps_its_orientation() {
        let mut body = template_body();
        let start = NeckStart::of(&body);
        let (n, h) = (Segment::Neck.index(), Segment::Head.index());
        // Looking down by 50° (about +X, the user's left: +Z forward turns towards -Y).
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 50f64.to_radians());
        body.bones[h].q = down;
        body.forward();
        let head_rot = body.world[h].rotation;
        let straight: Isometry3<f64> = body.world[h];
        share_head_turn(&mut body, &start);
        assert!((body.world[h].rotation.inverse() * head_rot).angle() < 1e-9);
        assert!((body.bones[n].q.angle().to_degrees() - 25.0).abs() < 1e-6);
        let moved = body.world[h].translation.vector - straight.translation.vector;
        assert!(moved.z > 0.01 && moved.y < 0.0, "head joint moved {moved:?}");
        // The torso stays.
        let uc = Segment::UpperChest.index();
        assert_eq!(body.world[uc], template_body().world[uc]);
    }

    /// The share refers to the layout: a head turned at the start keeps the neck where the
    /// layout put it until the head turns further.
    #[test]
    fn the_start_rotation_is_the_reference() {
        let mut body = template_body();
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.4);
        body.bones[Segment::Head.index()].q = tilt;
        body.forward();
        let start = NeckStart::of(&body);
        share_head_turn(&mut body, &start);
        assert!(body.bones[Segment::Neck.index()].q.angle() < 1e-12);
        assert!((body.bones[Segment::Head.index()].q.inverse() * tilt).angle() < 1e-12);
    }
}
