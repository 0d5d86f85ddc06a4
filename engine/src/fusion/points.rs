//! Position-only fusion of one point seen by a precise-but-intermittent tracker and an
//! always-on-but-drifting one (an optical hand tracker and an IMU glove), and the point-cloud
//! alignment used to calibrate one to the other.
//!
//! Frames: both streams must already be in one frame (calibrate the drifting stream into the
//! precise one's frame with [`crate::calibrate::solve::kabsch`] first). Units: whatever length unit the caller uses, as
//! long as the noise parameters use it too; time in seconds.
//!
//! A complementary filter: the drifting stream's motion is trusted, its offset is not. The state
//! is that offset `b` (`z_drift = p + b`, so the point is `p = z_drift - b`), a mean-reverting
//! (Ornstein-Uhlenbeck) process: the drifting stream's calibration is right on average and its
//! error wanders away and back. It decorrelates with time (correlation time `drift_tau_s`) and
//! with the distance the drifting stream travels (correlation length `drift_length`): between
//! two frames its correlation is `exp(-Δt/drift_tau_s - Δs/drift_length)`, `Δs` the drifting
//! stream's displacement. The second is for an IMU suit, whose error depends on the pose and on
//! how the body moved to it more than on the time passed; with both infinite the offset is a
//! constant. Each precise sample measures the offset as `z_drift - z_precise`, with a
//! confidence (`R / confidence`), gated by Mahalanobis distance. While it sees the point the offset is
//! learned; when it loses it the drifting stream carries the point on from where the precise one
//! left it, and the learned offset fades out as the time and the path since then grow instead
//! of being trusted forever.
//! Separating motion from offset needs nothing but this split: with the point's own motion in
//! the state too, a filter cannot tell the drifting stream's motion from its drift during a gap
//! when the drift is as fast as the motion.

use nalgebra::Vector3;

/// Noise parameters of [`PointFusion`] (in the caller's length unit).
#[derive(Clone, Copy, Debug)]
pub struct PointFusionConfig {
    /// Stationary variance of the drifting stream's offset per axis (unit²): its spread around
    /// the calibration, and its prior before the precise stream has seen the point.
    pub drift_variance: f64,
    /// Correlation time of that offset (s): it reverts to zero with this time constant.
    /// `f64::INFINITY`: time alone does not decorrelate it.
    pub drift_tau_s: f64,
    /// Correlation length of that offset along the drifting stream's path (unit): it also
    /// reverts with the distance the drifting stream moves. `f64::INFINITY`: motion alone does
    /// not decorrelate it.
    pub drift_length: f64,
    /// 1σ noise of the precise stream (unit), per axis.
    pub precise_sigma: f64,
    /// Mahalanobis² gate for the precise stream (χ²₃ 99.9 %: 16.27). The offset's prior must
    /// cover the real one: an offset beyond the gate of the prior is never learned.
    pub gate: f64,
    /// The fastest the applied offset may change at a hand-over (unit/s): the correction the
    /// precise stream brings when it finds the point again after a gap is blended in at this
    /// speed instead of in one frame (`f64::INFINITY`: no blending). Once the applied offset has
    /// caught up, the precise stream's corrections apply at once while it keeps tracking.
    pub max_offset_speed: f64,
}

/// The fused point.
#[derive(Clone, Debug)]
pub struct PointFusion {
    cfg: PointFusionConfig,
    /// The drifting stream's offset and its variance per axis (isotropic, as the noise is).
    b: Vector3<f64>,
    var: f64,
    t: Option<f64>,
    /// The previous drifting sample (for the path length).
    last_drifting: Option<Vector3<f64>>,
    /// The offset applied to the drifting stream: the estimate, or catching up with it at
    /// `max_offset_speed` during a hand-over.
    applied: Vector3<f64>,
    /// The precise stream was used in the previous step.
    was_seen: bool,
    /// A hand-over is being blended in.
    blending: bool,
    position: Vector3<f64>,
}

impl PointFusion {
    pub fn new(cfg: PointFusionConfig) -> Self {
        PointFusion {
            cfg,
            b: Vector3::zeros(),
            var: cfg.drift_variance,
            t: None,
            last_drifting: None,
            applied: Vector3::zeros(),
            was_seen: false,
            blending: false,
            position: Vector3::zeros(),
        }
    }

    /// The fused position.
    pub fn position(&self) -> Vector3<f64> {
        self.position
    }

    /// Advances the offset to `t` and the drifting stream's sample `drifting`; returns the time
    /// step.
    fn predict(&mut self, t: f64, drifting: Vector3<f64>) -> f64 {
        let dt = self.t.map_or(0.0, |t0| (t - t0).max(0.0));
        let ds = self.last_drifting.map_or(0.0, |d0| (drifting - d0).norm());
        self.t = Some(t);
        self.last_drifting = Some(drifting);
        // x / ∞ = 0: an infinite scale does not decorrelate.
        let decay = (-dt / self.cfg.drift_tau_s - ds / self.cfg.drift_length).exp();
        self.b *= decay;
        self.var = decay * decay * self.var + self.cfg.drift_variance * (1.0 - decay * decay);
        dt
    }

    /// One frame at `t` seconds: the drifting stream's sample (always), the precise stream's
    /// sample with its confidence in `(0, 1]` when it sees the point. Returns the fused position.
    pub fn step(
        &mut self,
        t: f64,
        drifting: Vector3<f64>,
        precise: Option<(Vector3<f64>, f64)>,
    ) -> Vector3<f64> {
        let dt = self.predict(t, drifting);
        let mut seen = false;
        if let Some((z, conf)) = precise {
            let r = self.cfg.precise_sigma.powi(2) / conf.clamp(0.05, 1.0);
            let y = drifting - z - self.b;
            let s = self.var + r;
            if y.norm_squared() / s <= self.cfg.gate {
                let k = self.var / s;
                self.b += k * y;
                self.var *= 1.0 - k;
                seen = true;
            }
        }
        self.blending |= seen && !self.was_seen;
        self.was_seen = seen;
        let step = self.b - self.applied;
        let max = self.cfg.max_offset_speed * dt;
        if self.blending && step.norm() > max {
            self.applied += step * (max / step.norm());
        } else {
            self.applied = self.b;
            self.blending = false;
        }
        self.position = drifting - self.applied;
        self.position
    }
}

/// Confidence of an optical hand tracker looking along `axis` from the origin: 1 on the axis,
/// falling with the angle off it to 0.1 at `half_fov_rad`, and falling near the end of its range.
pub fn optical_confidence(
    p: &Vector3<f64>,
    axis: &Vector3<f64>,
    half_fov_rad: f64,
    max_range: f64,
) -> f64 {
    let d = p.norm();
    if d <= 0.0 {
        return 0.1;
    }
    let angle = (p.dot(axis) / (d * axis.norm())).clamp(-1.0, 1.0).acos();
    let a = (1.0 - (angle / half_fov_rad).powi(2)).clamp(0.1, 1.0);
    let r = (1.0 - ((d / max_range) - 0.8).max(0.0) * 5.0).clamp(0.1, 1.0);
    a * r
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Metres: a 1 cm precise stream.
    fn config(drift_variance: f64, drift_tau_s: f64, drift_length: f64) -> PointFusionConfig {
        PointFusionConfig {
            drift_variance,
            drift_tau_s,
            drift_length,
            precise_sigma: 0.01,
            gate: 16.27,
            max_offset_speed: f64::INFINITY,
        }
    }

    #[test]
    fn drift_is_learned_and_carried_through_gaps() {
        // A constant offset (20 cm prior spread).
        let mut f = PointFusion::new(config(0.04, f64::INFINITY, f64::INFINITY));
        let bias = Vector3::new(0.1, -0.05, 0.02);
        let mut last = Vector3::zeros();
        for k in 0..600 {
            let t = k as f64 / 90.0;
            let p = Vector3::new((t * 2.0).sin() * 0.3, 0.1 * t, 0.0);
            let precise = (k < 300).then_some((p, 1.0));
            last = f.step(t, p + bias, precise) - p;
        }
        assert!(last.norm() < 0.01, "{last}");
    }

    #[test]
    fn a_mean_reverting_offset_is_forgotten_in_a_long_gap() {
        // The offset learned while the precise stream saw the point decays with drift_tau_s:
        // long after the precise stream is gone the output follows the drifting stream's own
        // (calibrated) position, shortly after it still carries the learned offset.
        // Stationary spread 10 cm: the 11 cm bias is within the gate of the prior.
        let mut f = PointFusion::new(config(0.01, 0.5, f64::INFINITY));
        let bias = Vector3::new(0.1, -0.05, 0.02);
        let mut offsets = Vec::new();
        for k in 0..900 {
            let t = k as f64 / 90.0;
            let p = Vector3::new((t * 2.0).sin() * 0.3, 0.0, 0.0);
            let precise = (k < 300).then_some((p, 1.0));
            offsets.push(p + bias - f.step(t, p + bias, precise));
        }
        assert!((offsets[299] - bias).norm() < 0.01, "{}", offsets[299]);
        assert!((offsets[310] - bias).norm() < 0.3 * bias.norm(), "{}", offsets[310]);
        assert!(offsets[899].norm() < 0.01, "{}", offsets[899]);
    }

    #[test]
    fn an_offset_that_decorrelates_with_motion_is_kept_while_still_and_forgotten_when_moving() {
        // Learned on a still point, then a gap: 2.2 s still, then 1.5 m of motion (five
        // correlation lengths). A time-only offset with a 0.5 s correlation time is gone after
        // the still part; the motion-driven one is kept there and fades only with the motion.
        let bias = Vector3::new(0.1, -0.05, 0.02);
        let offsets = |cfg: PointFusionConfig| {
            let mut f = PointFusion::new(cfg);
            (0..450)
                .map(|k| {
                    let t = k as f64 / 90.0;
                    let p = Vector3::new(0.3 + 0.01 * (k as f64 - 300.0).max(0.0), 0.0, 0.0);
                    let precise = (k < 100).then_some((p, 1.0));
                    p + bias - f.step(t, p + bias, precise)
                })
                .collect::<Vec<_>>()
        };
        let motion = offsets(config(0.01, f64::INFINITY, 0.3));
        let time = offsets(config(0.01, 0.5, f64::INFINITY));
        assert!((motion[99] - bias).norm() < 1e-3, "{}", motion[99]);
        assert!((motion[299] - bias).norm() < 1e-3, "{}", motion[299]);
        assert!(time[299].norm() < 0.05 * bias.norm(), "{}", time[299]);
        assert!(motion[449].norm() < 0.01 * bias.norm(), "{}", motion[449]);
    }

    #[test]
    fn a_hand_over_is_blended_at_the_offset_speed_limit() {
        // The drifting stream's bias changes during a gap; when the precise stream finds the
        // point again the correction is blended in at max_offset_speed, then tracks at once.
        let mut f = PointFusion::new(PointFusionConfig {
            max_offset_speed: 0.9, // 1 cm per frame at 90 Hz
            ..config(0.01, 10.0, f64::INFINITY)
        });
        let p = Vector3::new(0.4, 0.0, 0.0);
        let mut out = Vec::new();
        for k in 0..300 {
            let bias = if k < 150 { Vector3::zeros() } else { Vector3::new(0.0, 0.1, 0.0) };
            let precise = (!(100..200).contains(&k)).then_some((p, 1.0));
            out.push(f.step(k as f64 / 90.0, p + bias, precise));
        }
        let steps: Vec<f64> = out.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
        // The bias change itself passes through unseen (the drifting stream moved).
        assert!((steps[149] - 0.1).abs() < 1e-9, "{}", steps[149]);
        let handover = steps[199..].iter().copied().fold(0.0, f64::max);
        assert!(handover <= 0.01 + 1e-9, "{handover}");
        assert!((out[299] - p).norm() < 1e-3, "{}", out[299]);
    }
}
