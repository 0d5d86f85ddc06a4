//! Two-bone inverse kinematics for a limb measured only at its end (a foot tracker with no knee
//! tracker): where the middle joint (the knee) sits, given the limb's root joint, the measured
//! end joint and the two bone lengths.
//!
//! # Contract
//! All points are in one frame (stage space in the fusion stage), metres. The middle joint
//! lies in the plane of the root-to-end line and `bend` (the direction the joint bends
//! towards: for a knee, the foot's forward axis), on the side `bend` points to. A target out of
//! reach is met as closely as the bones allow: the limb straight towards it, or folded.
//! Used by the fusion stage to turn a foot measurement into rotation measurements of the upper
//! and lower leg, so the leg between the hips and a foot tracker follows without a knee
//! tracker (a linearised position update over the whole leg cannot tell which way the knee
//! bends, and a straight leg makes it singular). [`fuse_two_bones`] fuses the two bones'
//! rotations that put them onto the joints found (the foot trackers' legs and the controller-only
//! arms of [`super::arm_ik`]).

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::filter::{Body, UpdateOutcome};

/// The quantile of the root-to-end distance taken as the straight limb's length: a standing
/// or striding leg is nearly straight for a good part of the time, and never longer.
pub const REACH_QUANTILE: f64 = 0.9;
/// The share of the full length the limb reaches at that quantile (a standing knee is a few
/// degrees bent, and the tracker sits a few cm off the joint).
pub const REACH_AT_QUANTILE: f64 = 0.97;
/// Samples before a learned length is used, and the bounds of its ratio to the template's.
const MIN_SAMPLES: f64 = 240.0;
const SCALE_RANGE: (f64, f64) = (0.85, 1.2);
/// Step of the quantile per sample (in ratio units).
const QUANTILE_STEP: f64 = 0.001;

/// A limb's length learned from the distances between its root joint and its measured end, as
/// a ratio to the template's length.
#[derive(Clone, Copy, Debug, Default)]
pub struct LimbLength {
    quantile: f64,
    n: f64,
}

impl LimbLength {
    /// Adds one root-to-end distance as a ratio to the template's limb length (non-finite or
    /// absurd ratios are ignored).
    pub fn add(&mut self, ratio: f64) {
        if !(ratio.is_finite() && ratio > 0.0 && ratio < 2.0) {
            return;
        }
        if self.n == 0.0 {
            self.quantile = ratio;
        } else {
            let below = if ratio < self.quantile { 1.0 } else { 0.0 };
            self.quantile += QUANTILE_STEP * (REACH_QUANTILE - below);
        }
        self.n += 1.0;
    }

    /// The limb's length as a ratio to the template's, once enough samples came.
    pub fn scale(&self) -> Option<f64> {
        (self.n >= MIN_SAMPLES)
            .then(|| (self.quantile / REACH_AT_QUANTILE).clamp(SCALE_RANGE.0, SCALE_RANGE.1))
    }
}

/// The middle joint and the end joint the bones actually reach (the target when it is within
/// reach). `None` for degenerate input (zero-length bones, a non-finite point).
pub fn middle_joint(
    root: &Vector3<f64>,
    target: &Vector3<f64>,
    upper_len: f64,
    lower_len: f64,
    bend: &Vector3<f64>,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    if !(upper_len > 1e-6 && lower_len > 1e-6) {
        return None;
    }
    let d = target - root;
    if !d.iter().chain(bend.iter()).all(|v| v.is_finite()) {
        return None;
    }
    // The along-limb direction; a target on the root points the limb down the bend's normal.
    let u = d.try_normalize(1e-9)?;
    // Reachable distances: strictly inside, so the triangle is never flat (the knee's side
    // would be undefined).
    let min = (upper_len - lower_len).abs() + 1e-6;
    let max = (upper_len + lower_len) * (1.0 - 1e-9);
    let dist = d.norm().clamp(min, max);
    let side = (bend - u * u.dot(bend))
        .try_normalize(1e-9)
        .or_else(|| u.cross(&Vector3::x()).try_normalize(1e-9))?;
    // Law of cosines: the middle joint's distance along the limb and off it.
    let along = (upper_len * upper_len - lower_len * lower_len + dist * dist) / (2.0 * dist);
    let off = (upper_len * upper_len - along * along).max(0.0).sqrt();
    let middle = root + u * along + side * off;
    Some((middle, root + u * dist))
}

/// Fuses a two-bone limb, bone `upper` and its child `lower` (bone vectors `upper_bone`,
/// `lower_bone` in their own frames), as the rotations that turn them onto `middle` and `end`
/// (stage, metres): each a rotation measurement with `sigma` across the bone and `twist_sigma`
/// about it (rad; the twist is not observed), the variance scaled by `inflate`, never gated
/// (the kinematics are the model). Each bone is turned from where the update before left it, so
/// a partial correction of the upper bone is taken up by the lower. Returns the worst
/// Mahalanobis² of the two updates.
#[allow(clippy::too_many_arguments)]
pub fn fuse_two_bones(
    body: &mut Body,
    (upper, lower): (usize, usize),
    (upper_bone, lower_bone): (Vector3<f64>, Vector3<f64>),
    middle: &Vector3<f64>,
    end: &Vector3<f64>,
    (sigma, twist_sigma): (f64, f64),
    inflate: f64,
) -> UpdateOutcome {
    let cov = |bone: &Vector3<f64>| {
        let a = bone.normalize();
        (Matrix3::identity() * sigma.powi(2) + a * a.transpose() * twist_sigma.powi(2)) * inflate
    };
    let mut worst = 0.0f64;
    for (j, bone, to) in [(upper, upper_bone, *middle), (lower, lower_bone, *end)] {
        let from = body.world[j].translation.vector;
        let cur = body.world[j].rotation * bone;
        let Some(turn) = UnitQuaternion::rotation_between(&cur, &(to - from)) else {
            return UpdateOutcome::Gated { mahalanobis2: f64::INFINITY };
        };
        let z = turn * body.world[j].rotation;
        let id = UnitQuaternion::identity();
        match body.update_rotation(j, &id, &z, &cov(&bone), 1, None, f64::INFINITY) {
            UpdateOutcome::Gated { mahalanobis2 } => return UpdateOutcome::Gated { mahalanobis2 },
            UpdateOutcome::Applied { mahalanobis2 } => worst = worst.max(mahalanobis2),
        }
    }
    UpdateOutcome::Applied { mahalanobis2: worst }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reachable_target_is_met_with_the_bone_lengths_and_the_bend_side() {
        let root = Vector3::new(0.1, 0.9, 0.0);
        let target = Vector3::new(0.1, 0.2, 0.3);
        let fwd = Vector3::z();
        let (m, end) = middle_joint(&root, &target, 0.42, 0.40, &fwd).unwrap();
        assert!((end - target).norm() < 1e-9);
        assert!(((m - root).norm() - 0.42).abs() < 1e-9);
        assert!(((end - m).norm() - 0.40).abs() < 1e-9);
        // The knee is in front of the root-to-foot line.
        let u = (target - root).normalize();
        let off = (m - root) - u * u.dot(&(m - root));
        assert!(off.dot(&fwd) > 0.05, "{off:?}");
        // And in the plane of that line and the bend direction.
        assert!(off.dot(&u.cross(&fwd)).abs() < 1e-9);
    }

    #[test]
    fn a_limb_length_is_learned_from_its_reach() {
        // A leg 10 % longer than the template's, straight a third of the time, bent otherwise.
        let mut l = LimbLength::default();
        for k in 0..3000 {
            assert!(k >= 240 || l.scale().is_none());
            let bend = if k % 3 == 0 { 1.0 } else { 0.8 + 0.05 * ((k % 7) as f64) / 7.0 };
            l.add(1.1 * REACH_AT_QUANTILE * bend);
        }
        let s = l.scale().unwrap();
        assert!((s - 1.1).abs() < 0.02, "{s}");
        l.add(f64::NAN);
        assert_eq!(l.scale(), Some(s));
    }

    #[test]
    fn a_target_out_of_reach_straightens_the_limb_towards_it() {
        let root = Vector3::zeros();
        let target = Vector3::new(0.0, -2.0, 0.0);
        let (m, end) = middle_joint(&root, &target, 0.42, 0.40, &Vector3::z()).unwrap();
        assert!((end - Vector3::new(0.0, -0.82, 0.0)).norm() < 1e-6);
        assert!((m - Vector3::new(0.0, -0.42, 0.0)).norm() < 1e-3);
        assert!(middle_joint(&root, &root, 0.42, 0.40, &Vector3::z()).is_none());
        assert!(middle_joint(&root, &target, 0.0, 0.40, &Vector3::z()).is_none());
    }
}
