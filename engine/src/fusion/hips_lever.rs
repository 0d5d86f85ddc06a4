//! Where a hips tracker sits on the hips across the body ([`HipsLever`]), from the head's mean
//! position over it.
//!
//! # Why
//! An unnamed tracker assigned to the hips ([`super::assign`]) is on a belt somewhere around the
//! pelvis: its offset from the hips joint is unknown (up to ~8 cm in the shared scenarios), and
//! fusing it as the joint put the fused hips 50-60 mm off on lighthouse and tracker-moved, the
//! whole body with them. The headset sees the head joint precisely; a user's head is over the
//! pelvis's midline on average (left and right by the body's symmetry: over a 40 s CMU walk the
//! true head's mean left/right offset in the true hips frame is 5-24 mm). So in the hips frame
//! (the tracker's rotation through its learned mount), the head's mean left/right offset from
//! the tracker is the tracker's offset from the midline, reversed.
//!
//! Only the left/right part is taken. Front/back, the same mean was measured 70-90 mm off on
//! lighthouse seed 1: the mount's reference is the headset's heading (a yaw), so the mean hips
//! frame is upright, and a user who leans forward on average has the head forward of the hips
//! in it by the lean (0.39 m × sin 13° ≈ 90 mm). Taking it made the hips worse (61 → 81 mm).
//! The height trades against the torso's unknown length and is not observable this way either.
//!
//! # Contract
//! [`HipsLever::add`] takes the head joint's position relative to the tracker, in the hips
//! segment's frame (X the user's left, Y up, Z forward; metres); [`HipsLever::tracker_on_hips`]
//! is the tracker's position on the hips segment relative to its joint (same frame), left/right
//! only, once [`MIN_SAMPLES`] came. A running mean, its count capped at [`CAP_SAMPLES`] so a
//! strap that slips is followed. Non-finite input is ignored. Pure, deterministic.

use nalgebra::Vector3;

/// Samples (of a 90-120 Hz tracker: 5-7 s) before the lever is used.
pub const MIN_SAMPLES: f64 = 600.0;
/// The cap on the running mean's count (about a minute).
pub const CAP_SAMPLES: f64 = 6000.0;

/// A hips tracker's left/right offset from the hips joint (see the module documentation).
#[derive(Clone, Copy, Debug, Default)]
pub struct HipsLever {
    mean: Vector3<f64>,
    n: f64,
}

impl HipsLever {
    /// Adds the head joint's position relative to the tracker, in the hips frame (metres).
    pub fn add(&mut self, head_in_hips: &Vector3<f64>) {
        if !head_in_hips.iter().all(|v| v.is_finite()) {
            return;
        }
        self.n = (self.n + 1.0).min(CAP_SAMPLES);
        self.mean += (head_in_hips - self.mean) / self.n;
    }

    /// The tracker's position on the hips segment relative to the joint (hips frame), once
    /// enough samples came: the head's mean left/right offset, reversed; no front/back, no
    /// height.
    pub fn tracker_on_hips(&self) -> Option<Vector3<f64>> {
        (self.n >= MIN_SAMPLES).then(|| Vector3::new(-self.mean.x, 0.0, 0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_left_right_offset_is_the_heads_mean_reversed() {
        // A tracker 6 cm to the user's right of the joint and 5 cm behind it; the head sways
        // left and right about the midline, leans forward and back.
        let tracker = Vector3::new(-0.06, 0.0, -0.05);
        let mut l = HipsLever::default();
        for k in 0..3000 {
            assert!(k >= 600 || l.tracker_on_hips().is_none());
            let a = k as f64 * 0.01;
            let head = Vector3::new(0.08 * a.sin(), 0.45, 0.04 + 0.05 * (0.7 * a).cos());
            l.add(&(head - tracker));
        }
        let s = l.tracker_on_hips().unwrap();
        assert!((s.x - tracker.x).abs() < 0.005, "{s:?}");
        assert_eq!((s.y, s.z), (0.0, 0.0));
        l.add(&Vector3::new(f64::NAN, 0.0, 0.0));
        assert_eq!(l.tracker_on_hips(), Some(s));
    }
}
