//! A simulated inside-out body estimator: what a runtime's own body tracking
//! (XR_FB_body_tracking and its kin) reports for the true body, for the mock runtime and the
//! engine's tests.
//!
//! Frames and units: stage space, metres; per segment, the true `stage_from_segment` in, the
//! estimator's out. Time: scenario seconds, non-decreasing between calls.
//!
//! Error model (why): such an estimator fits a body model to camera views of the arms and torso
//! and infers the legs, so its error is mostly slow (a wrong fit persists for a fraction of a
//! second) with some frame-to-frame jitter. Per segment, position error = an Ornstein-Uhlenbeck
//! bias (stationary σ [`NativeBodyNoise::bias_m`] per axis, correlation time
//! [`NativeBodyNoise::bias_tau_s`]) + white N(0, [`NativeBodyNoise::white_m`]²) per axis;
//! rotation error a rotation vector N(0, σ²/3 · I) (RMS angle [`NativeBodyNoise::rotation_rad`]).
//! Each segment drops to *inferred* (not tracked, its pose still reported) in gaps starting as a
//! Poisson process of [`NativeBodyNoise::untracked_per_min`], lasting an exponentially distributed
//! time of mean [`NativeBodyNoise::untracked_mean_s`]; an inferred joint's bias doubles.

use nalgebra::{Isometry3, Translation3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, Normal};

use crate::math::so3;
use crate::motion::SEGMENT_COUNT;

/// The estimator's error model (see the module documentation).
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct NativeBodyNoise {
    pub bias_m: f64,
    pub bias_tau_s: f64,
    pub white_m: f64,
    pub rotation_rad: f64,
    pub untracked_per_min: f64,
    pub untracked_mean_s: f64,
}

impl Default for NativeBodyNoise {
    /// About 3 cm off per joint (RMS over the three axes), inferred a few times a minute.
    fn default() -> Self {
        NativeBodyNoise {
            bias_m: 0.015,
            bias_tau_s: 0.5,
            white_m: 0.006,
            rotation_rad: 5f64.to_radians(),
            untracked_per_min: 4.0,
            untracked_mean_s: 0.4,
        }
    }
}

/// One estimated segment.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct EstimatedSegment {
    pub stage_from_segment: Isometry3<f64>,
    pub tracked: bool,
}

/// The estimator's state over time (deterministic for a seed).
#[derive(Clone, Debug)]
pub struct NativeBodySim {
    noise: NativeBodyNoise,
    rng: ChaCha8Rng,
    bias: [Vector3<f64>; SEGMENT_COUNT],
    untracked_until: [f64; SEGMENT_COUNT],
    last_s: Option<f64>,
}

impl NativeBodySim {
    pub fn new(noise: NativeBodyNoise, seed: u64) -> NativeBodySim {
        NativeBodySim {
            noise,
            rng: super::sub_rng(seed, 0x6e61_7469_7665), // "native"
            bias: [Vector3::zeros(); SEGMENT_COUNT],
            untracked_until: [f64::NEG_INFINITY; SEGMENT_COUNT],
            last_s: None,
        }
    }

    /// The estimate at scenario time `t_s` of the true segments `truth` (indexed by
    /// `Segment::index`). A time before the previous call's is taken as the same time.
    pub fn estimate(
        &mut self,
        truth: &[Isometry3<f64>; SEGMENT_COUNT],
        t_s: f64,
    ) -> [EstimatedSegment; SEGMENT_COUNT] {
        let n = self.noise;
        let dt = self.last_s.map_or(f64::INFINITY, |l| (t_s - l).max(0.0));
        self.last_s = Some(self.last_s.map_or(t_s, |l| l.max(t_s)));
        // The OU bias's exact discretisation: keep e^{-dt/τ}, add the rest of the variance.
        let keep = if n.bias_tau_s > 0.0 { (-dt / n.bias_tau_s).exp() } else { 0.0 };
        let fresh =
            Normal::new(0.0, n.bias_m.max(0.0) * (1.0 - keep * keep).sqrt()).expect("finite σ");
        let white = Normal::new(0.0, n.white_m.max(0.0)).expect("finite σ");
        let rot = Normal::new(0.0, n.rotation_rad.max(0.0) / 3f64.sqrt()).expect("finite σ");
        let p_start = 1.0 - (-n.untracked_per_min / 60.0 * dt.min(60.0)).exp();
        let gap = Exp::new(1.0 / n.untracked_mean_s.max(1e-3)).expect("positive rate");
        let rng = &mut self.rng;
        std::array::from_fn(|i| {
            let mut draw = |d: &Normal<f64>| Vector3::from_fn(|_, _| d.sample(rng));
            self.bias[i] = self.bias[i] * keep + draw(&fresh);
            if t_s >= self.untracked_until[i] && rng.gen::<f64>() < p_start {
                self.untracked_until[i] = t_s + gap.sample(rng);
            }
            let tracked = t_s >= self.untracked_until[i];
            let scale = if tracked { 1.0 } else { 2.0 };
            let mut draw = |d: &Normal<f64>| Vector3::from_fn(|_, _| d.sample(rng));
            let dp = self.bias[i] * scale + draw(&white);
            let dr = so3::exp(&draw(&rot));
            let t = &truth[i];
            EstimatedSegment {
                stage_from_segment: Isometry3::from_parts(
                    Translation3::from(t.translation.vector + dp),
                    t.rotation * dr,
                ),
                tracked,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_error_has_the_modelled_size_and_joints_go_untracked_now_and_then() {
        let noise = NativeBodyNoise::default();
        let mut sim = NativeBodySim::new(noise, 3);
        let truth = [Isometry3::translation(0.1, 1.0, -0.2); SEGMENT_COUNT];
        let (mut sq, mut n, mut untracked, mut steps) = (0.0, 0.0, 0, 0.0f64);
        let mut prev: Option<[EstimatedSegment; SEGMENT_COUNT]> = None;
        for k in 0..(120 * 90) {
            let est = sim.estimate(&truth, k as f64 / 90.0);
            for (e, t) in est.iter().zip(&truth) {
                if e.tracked {
                    sq += (e.stage_from_segment.translation.vector - t.translation.vector)
                        .norm_squared();
                    n += 1.0;
                } else {
                    untracked += 1;
                }
            }
            if let Some(p) = prev {
                let d = (est[3].stage_from_segment.translation.vector
                    - p[3].stage_from_segment.translation.vector)
                    .norm();
                steps = steps.max(d);
            }
            prev = Some(est);
        }
        let rms = (sq / n).sqrt();
        let expect = 3f64.sqrt() * (noise.bias_m.powi(2) + noise.white_m.powi(2)).sqrt();
        assert!((rms - expect).abs() < 0.25 * expect, "rms {rms} vs {expect}");
        // 4 gaps of 0.4 s per minute: ~2.7 % of joint-frames.
        let share = untracked as f64 / (120.0 * 90.0 * SEGMENT_COUNT as f64);
        assert!((0.01..0.06).contains(&share), "{share}");
        // Slow error: one frame never jumps by more than the white noise allows.
        assert!(steps < 0.06, "{steps}");
        // Deterministic for a seed.
        let (mut a, mut b) = (NativeBodySim::new(noise, 5), NativeBodySim::new(noise, 5));
        assert_eq!(a.estimate(&truth, 1.0), b.estimate(&truth, 1.0));
    }
}
