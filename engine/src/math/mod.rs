//! Rotation and rigid-pose math on SO(3) and SE(3), all in `f64`.
//!
//! # Types and frames
//! - A pose is an `Isometry3<f64>` named `a_from_b`: the pose of frame b expressed in frame a,
//!   mapping b coordinates into a (`p_in_a = a_from_b * p_in_b`). Translations are metres.
//! - A rotation is a `UnitQuaternion<f64>`, named the same way. Angles are radians, except in the
//!   `*_deg` helpers here, which are for configuration and display only.
//!
//! # Contract (used by every estimator in the engine)
//! - **Right perturbation**: `x ⊕ δ = x · Exp(δ)` and `a ⊖ b = Log(b⁻¹ · a)`, so
//!   `b ⊕ (a ⊖ b) = a`. A tangent vector at `a_from_b` is therefore expressed in frame b (local).
//! - **SO(3) tangent**: `Vector3` rotation vector (axis × angle). `Log` returns angles in `[0, π]`.
//! - **SE(3) tangent**: `Vector6` ordered `[ρ; θ]`: ρ (rows 0..3) the translational part,
//!   θ (rows 3..6) the rotational part; `Exp([ρ; θ]) = (Exp(θ), Jl(θ)·ρ)`.
//! - **Jacobians** are derivatives in the same right-perturbation sense: `jac_f_wrt_x` is the
//!   matrix `J` with `f(x ⊕ δ) ≈ f(x) ⊕ J·δ` when `f` returns a group element, and
//!   `f(x ⊕ δ) ≈ f(x) + J·δ` when it returns a vector (`minus`, the action on a point). Vector
//!   arguments (the δ of `plus`, the point of an action) are perturbed additively.
//!   `right_jacobian(τ)` is `d Exp(τ)/dτ` (`Exp(τ + δ) ≈ Exp(τ)·Exp(Jr δ)`), its inverse is
//!   `d Log(x)/dx` at `x = Exp(τ)`, and `left_jacobian(τ) = right_jacobian(-τ)`.
//! - **Adjoint**: `x · Exp(δ) = Exp(Ad_x · δ) · x`.
//!
//! Every function is total (no panics), and the closed forms switch to Taylor series near zero
//! angle, so tiny rotations (1e-9 rad) are as accurate as large ones.
//!
//! # Euler angles
//! [`rotation_from_euler_xyz_deg`] uses `R = Rx(rx) · Ry(ry) · Rz(rz)`: intrinsic rotations about
//! X, then the new Y, then the new Z. (nalgebra's `from_euler_angles` is the different
//! `Rz · Ry · Rx`.)

pub mod se3;
pub mod so3;

#[cfg(test)]
mod tests;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::{Distribution, UnitSphere};

/// `R = Rx(rx) · Ry(ry) · Rz(rz)` from `[rx, ry, rz]` in degrees (intrinsic X, then Y, then Z).
pub fn rotation_from_euler_xyz_deg(r: [f64; 3]) -> UnitQuaternion<f64> {
    let [rx, ry, rz] = r.map(f64::to_radians);
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), rx)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), ry)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rz)
}

/// The pose with translation `t` (metres) and rotation [`rotation_from_euler_xyz_deg`]`(r)`.
pub fn pose_from_translation_euler_deg(t: [f64; 3], r: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), rotation_from_euler_xyz_deg(r))
}

/// Inverse of [`rotation_from_euler_xyz_deg`]: `[rx, ry, rz]` in degrees with `ry ∈ [-90, 90]`
/// and `rx, rz ∈ (-180, 180]`. At gimbal lock (`|ry| = 90`) only `rx ± rz` is defined; we return
/// `rz = 0`.
pub fn euler_xyz_deg_from_rotation(q: &UnitQuaternion<f64>) -> [f64; 3] {
    // R = Rx Ry Rz has R02 = sin ry, R12 = -sin rx cos ry, R22 = cos rx cos ry,
    // R01 = -cos ry sin rz, R00 = cos ry cos rz.
    let m = q.to_rotation_matrix().into_inner();
    let sy = m[(0, 2)].clamp(-1.0, 1.0);
    let ry = sy.asin();
    let (rx, rz) = if sy.abs() < 1.0 - 1e-12 {
        ((-m[(1, 2)]).atan2(m[(2, 2)]), (-m[(0, 1)]).atan2(m[(0, 0)]))
    } else {
        // With rz = 0: R21 = sin rx and R11 = cos rx for both ry = ±90°.
        (m[(2, 1)].atan2(m[(1, 1)]), 0.0)
    };
    [rx.to_degrees(), ry.to_degrees(), rz.to_degrees()]
}

/// The rotation angle of `q` in `[0, π]` radians.
pub fn rotation_angle(q: &UnitQuaternion<f64>) -> f64 {
    so3::angle(q)
}

/// The angle in `[0, π]` radians of the rotation between `a` and `b`.
pub fn angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    so3::angle_between(a, b)
}

/// Interpolates `a` (s = 0) to `b` (s = 1): rotation along the shortest geodesic
/// (`a_R · Exp(s · (b_R ⊖ a_R))`, never panics at 180°), translation linearly. `s` outside
/// `[0, 1]` extrapolates the same way.
pub fn slerp_pose(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let rotation = so3::plus(&a.rotation, &(so3::minus(&b.rotation, &a.rotation) * s));
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    Isometry3::from_parts(Translation3::from(t), rotation)
}

/// A unit vector uniformly distributed on the sphere.
pub fn random_unit_vector(rng: &mut (impl Rng + ?Sized)) -> Vector3<f64> {
    let [x, y, z]: [f64; 3] = UnitSphere.sample(rng);
    Vector3::new(x, y, z)
}

/// A rotation about a uniformly random axis by an angle uniform in `[0, max_angle_rad]`
/// (identity when `max_angle_rad` is not positive).
pub fn random_rotation_up_to(
    rng: &mut (impl Rng + ?Sized),
    max_angle_rad: f64,
) -> UnitQuaternion<f64> {
    let axis = random_unit_vector(rng);
    let max = if max_angle_rad > 0.0 { max_angle_rad } else { 0.0 };
    let angle = rng.gen::<f64>() * max;
    so3::exp(&(axis * angle))
}
