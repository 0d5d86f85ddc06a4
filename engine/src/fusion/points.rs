//! Position-only fusion of one point seen by a precise-but-intermittent tracker and an
//! always-on-but-drifting one (an optical hand tracker and an IMU glove), and the point-cloud
//! alignment used to calibrate one to the other.
//!
//! Frames: both streams must already be in one frame (calibrate the drifting stream into the
//! precise one's frame with [`kabsch`] first). Units: whatever length unit the caller uses, as
//! long as the noise parameters use it too; time in seconds.
//!
//! The filter state is `[p; v; b]`: the point, its velocity and the drifting stream's offset
//! (`z_drift = p + b`), with white acceleration on `p` and a mean-reverting (Ornstein-Uhlenbeck)
//! offset `b`: the drifting stream's calibration is right on average, its error wanders away and
//! back with a correlation time `drift_tau_s` (a plain random walk when that is infinite). The precise
//! stream measures `p` with a confidence (`R / confidence`), gated by Mahalanobis distance; while
//! it sees the point the offset is learned, and when it loses it the drifting stream carries the
//! point on from where the precise one left it, instead of jumping to its own biased position.

use nalgebra::{Isometry3, Matrix3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};

type M9 = SMatrix<f64, 9, 9>;
type V9 = SVector<f64, 9>;
type M3x9 = SMatrix<f64, 3, 9>;

/// The rigid transform `T` minimising Σ |T·a_i - b_i|² (Kabsch/Umeyama without scale, with the
/// reflection case corrected). `None` with fewer than 3 pairs or a degenerate cloud.
pub fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<Isometry3<f64>> {
    let n = a.len().min(b.len());
    if n < 3 {
        return None;
    }
    let ca: Vector3<f64> = a[..n].iter().sum::<Vector3<f64>>() / n as f64;
    let cb: Vector3<f64> = b[..n].iter().sum::<Vector3<f64>>() / n as f64;
    let mut h = Matrix3::zeros();
    for i in 0..n {
        h += (a[i] - ca) * (b[i] - cb).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rot = UnitQuaternion::from_matrix(&r);
    let t = cb - rot * ca;
    Some(Isometry3::from_parts(Translation3::from(t), rot))
}

/// Noise parameters of [`PointFusion`] (in the caller's length unit).
#[derive(Clone, Copy, Debug)]
pub struct PointFusionConfig {
    /// White-acceleration density of the point (unit²/s³).
    pub accel_density: f64,
    /// Diffusion density of the drifting stream's offset (unit²/s).
    pub drift_density: f64,
    /// Correlation time of that offset (s): it reverts to zero with this time constant, so its
    /// stationary variance is `drift_density · drift_tau_s / 2`. `f64::INFINITY`: a random walk.
    pub drift_tau_s: f64,
    /// 1σ noise of the precise and the drifting stream (unit).
    pub precise_sigma: f64,
    pub drifting_sigma: f64,
    /// Mahalanobis² gate for the precise stream (χ²₃ 99.9 %).
    pub gate: f64,
}

/// The fused point.
#[derive(Clone, Debug)]
pub struct PointFusion {
    cfg: PointFusionConfig,
    x: V9,
    p: M9,
    t: Option<f64>,
    started: bool,
}

impl PointFusion {
    pub fn new(cfg: PointFusionConfig) -> Self {
        PointFusion { cfg, x: V9::zeros(), p: M9::identity() * 1e6, t: None, started: false }
    }

    /// The fused position.
    pub fn position(&self) -> Vector3<f64> {
        self.x.fixed_rows::<3>(0).into_owned()
    }

    fn predict(&mut self, t: f64) {
        let dt = self.t.map_or(0.0, |t0| (t - t0).max(0.0));
        self.t = Some(t);
        if dt == 0.0 {
            return;
        }
        let decay = (-dt / self.cfg.drift_tau_s).exp();
        let drift_q = if self.cfg.drift_tau_s.is_finite() {
            self.cfg.drift_density * self.cfg.drift_tau_s / 2.0 * (1.0 - decay * decay)
        } else {
            self.cfg.drift_density * dt
        };
        let mut f = M9::identity();
        for i in 0..3 {
            f[(i, i + 3)] = dt;
            f[(i + 6, i + 6)] = decay;
        }
        let mut q = M9::zeros();
        let qa = self.cfg.accel_density;
        for i in 0..3 {
            q[(i, i)] = qa * dt.powi(3) / 3.0;
            q[(i, i + 3)] = qa * dt.powi(2) / 2.0;
            q[(i + 3, i)] = q[(i, i + 3)];
            q[(i + 3, i + 3)] = qa * dt;
            q[(i + 6, i + 6)] = drift_q;
        }
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + q;
    }

    fn update(&mut self, h: &M3x9, z: &Vector3<f64>, r: f64, gate: f64) -> bool {
        let y = z - h * self.x;
        let s = h * self.p * h.transpose() + Matrix3::identity() * r;
        let Some(si) = s.try_inverse() else { return false };
        if y.dot(&(si * y)) > gate {
            return false;
        }
        let k = self.p * h.transpose() * si;
        self.x += k * y;
        self.p = (M9::identity() - k * h) * self.p;
        self.p = (self.p + self.p.transpose()) * 0.5;
        true
    }

    /// One frame at `t` seconds: the drifting stream's sample (always), the precise stream's
    /// sample with its confidence in `(0, 1]` when it sees the point. Returns the fused position.
    pub fn step(
        &mut self,
        t: f64,
        drifting: Vector3<f64>,
        precise: Option<(Vector3<f64>, f64)>,
    ) -> Vector3<f64> {
        if !self.started {
            let p0 = precise.map_or(drifting, |p| p.0);
            self.x.fixed_rows_mut::<3>(0).copy_from(&p0);
            self.x.fixed_rows_mut::<3>(6).copy_from(&(drifting - p0));
            self.p = M9::identity();
            // Without a precise sample the offset is only known to its prior: the stationary
            // spread of a mean-reverting drift, or a wide one for a random walk.
            let unseen = if self.cfg.drift_tau_s.is_finite() {
                self.cfg.drift_density * self.cfg.drift_tau_s / 2.0
            } else {
                100.0 * self.cfg.precise_sigma.powi(2)
            };
            for i in 0..3 {
                self.p[(i, i)] = self.cfg.precise_sigma.powi(2);
                self.p[(i + 3, i + 3)] = 1e2 * self.cfg.precise_sigma.powi(2);
                self.p[(i + 6, i + 6)] =
                    if precise.is_some() { 2.0 * self.cfg.precise_sigma.powi(2) } else { unseen };
            }
            self.started = true;
            self.t = Some(t);
            return self.position();
        }
        self.predict(t);
        let mut hd = M3x9::zeros();
        let mut hp = M3x9::zeros();
        for i in 0..3 {
            hd[(i, i)] = 1.0;
            hd[(i, i + 6)] = 1.0;
            hp[(i, i)] = 1.0;
        }
        self.update(&hd, &drifting, self.cfg.drifting_sigma.powi(2), f64::INFINITY);
        if let Some((z, conf)) = precise {
            let c = conf.clamp(0.05, 1.0);
            self.update(&hp, &z, self.cfg.precise_sigma.powi(2) / c, self.cfg.gate);
        }
        self.position()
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

    #[test]
    fn kabsch_recovers_a_rigid_transform() {
        let t = Isometry3::from_parts(
            Translation3::new(0.3, -1.0, 2.0),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0),
        );
        let a: Vec<_> = (0..20)
            .map(|i| Vector3::new((i as f64).sin(), (i as f64 * 0.7).cos(), i as f64 * 0.1))
            .collect();
        let b: Vec<_> = a.iter().map(|p| t.transform_point(&(*p).into()).coords).collect();
        let e = kabsch(&a, &b).unwrap();
        assert!((e.translation.vector - t.translation.vector).norm() < 1e-9);
        assert!(e.rotation.angle_to(&t.rotation) < 1e-9);
    }

    /// Metres: a 1 cm precise stream, a 3 mm drifting one.
    fn config(drift_density: f64, drift_tau_s: f64) -> PointFusionConfig {
        PointFusionConfig {
            accel_density: 1.0,
            drift_density,
            drift_tau_s,
            precise_sigma: 0.01,
            drifting_sigma: 0.003,
            gate: 16.27,
        }
    }

    #[test]
    fn drift_is_learned_and_carried_through_gaps() {
        let mut f = PointFusion::new(config(1e-4, f64::INFINITY));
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
        let mut f = PointFusion::new(config(2e-3, 0.5));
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
}
