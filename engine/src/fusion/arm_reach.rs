//! Where the elbow sits in an upper-arm IMU's frame, learned from the controller's reach
//! ([`ElbowDirection`]).
//!
//! # Why
//! An orientation-only upper-arm sensor gives the arm's rotation but not the direction of the
//! bone in its own frame: the strap's mount is unknown, and laying the bone out from the start
//! pose assumes the user started with the arms hanging down (a clip that starts in a T-pose, or
//! arms bent, puts every elbow 10-20 cm off for good). The controller closes the chain: the
//! wrist (at the controller) is one forearm length from the elbow, whatever the forearm does,
//! so the elbow's direction `u` in the sensor frame must satisfy
//! `|wrist − shoulder − L_upper · R_sensor · u| = L_forearm` at every sample; as the arm moves
//! through different rotations, that fixes `u`.
//!
//! # Contract
//! - [`ElbowDirection::new`] starts from a unit direction (the start pose's layout) with
//!   [`START_SIGMA_RAD`] of uncertainty about it.
//! - [`ElbowDirection::update`] takes one sample: the sensor's stage rotation, the shoulder
//!   joint and the wrist (stage metres), the upper-arm and forearm lengths. It is an extended
//!   Kalman update of `u` on the sphere (two tangent parameters) with the reach residual as the
//!   measurement and [`REACH_SIGMA_M`] as its noise (the wrist's unknown offset from the
//!   controller, the shoulder's error, the lengths' error); residuals beyond
//!   [`GATE_SIGMAS`] of their predicted spread are skipped (a wrong shoulder, a glitch). A
//!   little process noise ([`DRIFT_RAD_PER_SAMPLE`]) lets a slipping strap be followed.
//! - [`ElbowDirection::direction`] is the current unit direction. Non-finite input is ignored.
//! - Pure: no clock, deterministic.

use nalgebra::{Isometry3, Point3, SMatrix, SVector, UnitQuaternion, Vector3};

/// Uncertainty of the start pose's layout (rad): the arms may start anywhere.
pub const START_SIGMA_RAD: f64 = 0.6;
/// Uncertainty of where the wrist sits in the controller's frame (m, per axis).
pub const WRIST_SIGMA_M: f64 = 0.05;
/// Uncertainty of the forearm's length against the given one (m).
pub const FOREARM_SIGMA_M: f64 = 0.03;
/// Noise of the reach residual (m): the shoulder and the upper arm's length are the model's.
pub const REACH_SIGMA_M: f64 = 0.03;
/// Residuals beyond this many predicted σ are not used.
pub const GATE_SIGMAS: f64 = 4.0;
/// Random walk of the direction per sample (rad).
pub const DRIFT_RAD_PER_SAMPLE: f64 = 2e-4;

/// Over (two tangent parameters of the direction, the wrist in the controller's frame, the
/// forearm's length error).
type State = SVector<f64, 6>;
type Cov = SMatrix<f64, 6, 6>;

/// The learned elbow direction of one arm (see the module documentation).
#[derive(Clone, Copy, Debug)]
pub struct ElbowDirection {
    u: Vector3<f64>,
    /// The wrist in the controller's frame.
    wrist: Vector3<f64>,
    /// The forearm's length minus the given one.
    forearm: f64,
    cov: Cov,
}

impl ElbowDirection {
    /// Starts from `u0` (any non-zero vector; its direction is used).
    pub fn new(u0: &Vector3<f64>) -> ElbowDirection {
        let sigmas =
            [START_SIGMA_RAD, START_SIGMA_RAD, WRIST_SIGMA_M, WRIST_SIGMA_M, WRIST_SIGMA_M];
        let mut cov = Cov::zeros();
        for (i, s) in sigmas.iter().chain(&[FOREARM_SIGMA_M]).enumerate() {
            cov[(i, i)] = s * s;
        }
        ElbowDirection {
            u: u0.try_normalize(1e-12).unwrap_or(-Vector3::y()),
            wrist: Vector3::zeros(),
            forearm: 0.0,
            cov,
        }
    }

    /// The current direction (unit, in the sensor's frame).
    pub fn direction(&self) -> Vector3<f64> {
        self.u
    }

    /// The direction's uncertainty (rad, RMS over both tangent axes).
    pub fn sigma_rad(&self) -> f64 {
        ((self.cov[(0, 0)] + self.cov[(1, 1)]) / 2.0).sqrt()
    }

    /// One sample (see the module documentation); whether it was used. `controller` is the
    /// hand device's stage pose.
    pub fn update(
        &mut self,
        sensor: &UnitQuaternion<f64>,
        shoulder: &Vector3<f64>,
        controller: &Isometry3<f64>,
        upper_len: f64,
        forearm_len: f64,
    ) -> bool {
        if !(upper_len > 0.0 && forearm_len > 0.0) {
            return false;
        }
        // A tangent basis at u.
        let helper = if self.u.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let b1 = self.u.cross(&helper).normalize();
        let b2 = self.u.cross(&b1);
        let elbow = shoulder + sensor * self.u * upper_len;
        let d = (controller * Point3::from(self.wrist)).coords - elbow;
        let Some(dn) = d.try_normalize(1e-6) else { return false };
        let e = d.norm() - (forearm_len + self.forearm);
        // ∂e/∂x: moving u by δ along b moves the elbow by L·R·b (the distance by −d̂ · that);
        // moving the wrist by c in the controller's frame moves it by R_c·c.
        let g = -(sensor.inverse() * dn) * upper_len;
        let gc = controller.rotation.inverse() * dn;
        let h =
            SMatrix::<f64, 1, 6>::from_row_slice(&[g.dot(&b1), g.dot(&b2), gc.x, gc.y, gc.z, -1.0]);
        for i in 0..2 {
            self.cov[(i, i)] += DRIFT_RAD_PER_SAMPLE.powi(2);
        }
        let s = (h * self.cov * h.transpose())[(0, 0)] + REACH_SIGMA_M.powi(2);
        if !(e.is_finite() && s.is_finite()) || e * e > GATE_SIGMAS.powi(2) * s {
            return false;
        }
        let k: State = self.cov * h.transpose() / s;
        let dx = -k * e;
        let Some(u) = (self.u + b1 * dx[0] + b2 * dx[1]).try_normalize(1e-12) else {
            return false;
        };
        self.u = u;
        self.wrist += Vector3::new(dx[2], dx[3], dx[4]);
        self.forearm += dx[5];
        self.cov -= k * h * self.cov;
        self.cov = (self.cov + self.cov.transpose()) * 0.5;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An arm moving through varied rotations with the elbow bent 20-100°: the truth `u` is
    /// 80° from the start guess (a T-pose start laid out as arms down).
    #[test]
    fn a_moving_arm_finds_its_elbow_from_a_wrong_start() {
        let truth = Vector3::new(0.3, -0.2, 0.93).normalize();
        let mut e = ElbowDirection::new(&-Vector3::y());
        assert!(e.direction().angle(&truth) > 1.2);
        let shoulder = Vector3::new(0.2, 1.4, 0.0);
        let (lu, lf) = (0.28, 0.26);
        let mut used = 0;
        for k in 0..9000 {
            let t = k as f64 / 90.0;
            let sensor = UnitQuaternion::from_euler_angles(
                0.8 * (0.7 * t).sin(),
                0.6 * (0.45 * t).cos(),
                0.9 * (0.3 * t).sin(),
            );
            let elbow = shoulder + sensor * truth * lu;
            // The forearm, anywhere in a cone, its wrist a few cm off the controller's guess.
            let bend = 0.4 + 1.3 * (0.5 + 0.5 * (1.3 * t).sin());
            let axis = sensor * Vector3::new((0.2 * t).cos(), 0.0, (0.2 * t).sin());
            let fore = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), bend)
                * (sensor * truth);
            let wrist = elbow + fore * lf;
            // The controller 4 cm from the wrist, turning with the arm and the wrist; the
            // forearm 2 cm longer than the model's.
            let ctrl_rot = UnitQuaternion::from_euler_angles(0.3 * t.sin(), 0.0, bend) * sensor;
            let controller = nalgebra::Isometry3::from_parts(
                (wrist - ctrl_rot * Vector3::new(0.0, -0.04, 0.01)).into(),
                ctrl_rot,
            );
            used += usize::from(e.update(&sensor, &shoulder, &controller, lu, lf - 0.02));
        }
        assert!(used > 1000, "{used}");
        let err = e.direction().angle(&truth).to_degrees();
        assert!(err < 8.0, "{err}°");
    }

    #[test]
    fn bad_input_changes_nothing() {
        let mut e = ElbowDirection::new(&Vector3::new(0.0, -2.0, 0.0));
        let before = e.direction();
        let q = UnitQuaternion::identity();
        let z = Vector3::zeros();
        let at = |p: Vector3<f64>| nalgebra::Isometry3::from_parts(p.into(), q);
        assert!(!e.update(&q, &z, &at(Vector3::new(f64::NAN, 0.0, 0.0)), 0.3, 0.25));
        assert!(!e.update(&q, &z, &at(Vector3::x()), 0.0, 0.25));
        // A wrist 2 m away from a 0.55 m arm: gated.
        assert!(!e.update(&q, &z, &at(Vector3::new(2.0, 0.0, 0.0)), 0.3, 0.25));
        assert_eq!(e.direction(), before);
        assert_eq!(ElbowDirection::new(&Vector3::zeros()).direction(), -Vector3::y());
    }
}
