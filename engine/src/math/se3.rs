//! SE(3): rigid poses as `Isometry3<f64>` (`a_from_b` maps b coordinates into a; translation in
//! metres), tangent vectors as `Vector6<f64>` ordered **`[ρ; θ]`**: `ρ` (rows 0..3) is the
//! translational part in metres, `θ` (rows 3..6) the rotation vector in radians.
//!
//! Convention (see [`crate::math`]): right perturbation, `x ⊕ ξ = x · Exp(ξ)`,
//! `a ⊖ b = Log(b⁻¹ · a)`; so `ξ` is expressed in the local (b) frame of `a_from_b`.
//! `Exp([ρ; θ]) = (R = Exp(θ), t = Jl(θ)·ρ)`, i.e. `ρ` is *not* the translation unless θ = 0.
//!
//! Every `jac_*` function returns `J` with `f(x ⊕ ξ) ≈ f(x) ⊕ J·ξ` (group-valued `f`) or
//! `f(x ⊕ ξ) ≈ f(x) + J·ξ` (vector-valued `f`), after Solà et al., *A micro Lie theory* (2018);
//! the off-diagonal `Q` block is Barfoot's closed form with series near θ = 0.

use super::so3;
use nalgebra::{
    Isometry3, Matrix3, Matrix3x6, Matrix4, Matrix6, Point3, Translation3, Vector3, Vector6,
};

/// Below this angle (rad) the `Q` coefficients use their Taylor series. Their closed forms lose
/// ~1/θ⁴ of precision, so the threshold is larger than SO(3)'s; series error < 1e-17 here.
const SMALL_ANGLE: f64 = 0.1;

fn rho(xi: &Vector6<f64>) -> Vector3<f64> {
    xi.fixed_rows::<3>(0).into_owned()
}

fn theta(xi: &Vector6<f64>) -> Vector3<f64> {
    xi.fixed_rows::<3>(3).into_owned()
}

fn stack(rho: &Vector3<f64>, theta: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(rho.x, rho.y, rho.z, theta.x, theta.y, theta.z)
}

/// 6×6 block matrix `[[a, b], [c, d]]` from 3×3 blocks.
fn blocks(a: &Matrix3<f64>, b: &Matrix3<f64>, c: &Matrix3<f64>, d: &Matrix3<f64>) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(a);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(b);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(c);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(d);
    m
}

/// The 4×4 twist matrix `[[θ×, ρ], [0, 0]]`.
pub fn hat(xi: &Vector6<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&so3::hat(&theta(xi)));
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&rho(xi));
    m
}

/// Inverse of [`hat`].
pub fn vee(m: &Matrix4<f64>) -> Vector6<f64> {
    let w = so3::vee(&m.fixed_view::<3, 3>(0, 0).into_owned());
    let v = m.fixed_view::<3, 1>(0, 3).into_owned();
    stack(&v, &w)
}

/// Exponential map `[ρ; θ] ↦ (Exp(θ), Jl(θ)·ρ)`.
pub fn exp(xi: &Vector6<f64>) -> Isometry3<f64> {
    let th = theta(xi);
    let t = so3::left_jacobian(&th) * rho(xi);
    Isometry3::from_parts(Translation3::from(t), so3::exp(&th))
}

/// Logarithmic map, rotation angle in `[0, π]`: `θ = Log(R)`, `ρ = Jl(θ)⁻¹·t`.
pub fn log(x: &Isometry3<f64>) -> Vector6<f64> {
    let th = so3::log(&x.rotation);
    let r = so3::left_jacobian_inv(&th) * x.translation.vector;
    stack(&r, &th)
}

/// `x ⊕ ξ = x · Exp(ξ)`.
pub fn plus(x: &Isometry3<f64>, xi: &Vector6<f64>) -> Isometry3<f64> {
    x * exp(xi)
}

/// `a ⊖ b = Log(b⁻¹ · a)`.
pub fn minus(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Vector6<f64> {
    log(&(b.inverse() * a))
}

/// Adjoint for the `[ρ; θ]` ordering: `Ad_x = [[R, [t]× R], [0, R]]`, so that
/// `x · Exp(ξ) = Exp(Ad_x·ξ) · x`.
pub fn adjoint(x: &Isometry3<f64>) -> Matrix6<f64> {
    let r = so3::adjoint(&x.rotation);
    let tr = so3::hat(&x.translation.vector) * r;
    blocks(&r, &tr, &Matrix3::zeros(), &r)
}

/// `x · p`, the action of a pose on a point.
pub fn act(x: &Isometry3<f64>, p: &Point3<f64>) -> Point3<f64> {
    x * p
}

/// Barfoot's `Q(ρ, θ)`, the upper-right block of the SE(3) *left* Jacobian.
fn q_block(rho: &Vector3<f64>, theta: &Vector3<f64>) -> Matrix3<f64> {
    let angle = theta.norm();
    let a2 = angle * angle;
    let (c1, c2, c3) = if angle < SMALL_ANGLE {
        let a4 = a2 * a2;
        let a6 = a4 * a2;
        (
            1.0 / 6.0 - a2 / 120.0 + a4 / 5040.0 - a6 / 362_880.0,
            1.0 / 24.0 - a2 / 720.0 + a4 / 40_320.0 - a6 / 3_628_800.0,
            1.0 / 120.0 - a2 / 2520.0 + a4 / 120_960.0 - a6 / 9_979_200.0,
        )
    } else {
        let (s, c) = angle.sin_cos();
        let a4 = a2 * a2;
        (
            (angle - s) / (a2 * angle),
            (a2 + 2.0 * c - 2.0) / (2.0 * a4),
            (2.0 * angle - 3.0 * s + angle * c) / (2.0 * a4 * angle),
        )
    };
    let p = so3::hat(rho);
    let t = so3::hat(theta);
    let tp = t * p;
    let pt = p * t;
    let tpt = tp * t;
    p * 0.5 + (tp + pt + tpt) * c1 + (t * tp + pt * t - tpt * 3.0) * c2 + (tpt * t + t * tpt) * c3
}

/// Right Jacobian `Jr(ξ) = [[Jr(θ), Q(-ρ,-θ)], [0, Jr(θ)]]`:
/// `Exp(ξ + δ) ≈ Exp(ξ) · Exp(Jr(ξ)·δ)`.
pub fn right_jacobian(xi: &Vector6<f64>) -> Matrix6<f64> {
    let th = theta(xi);
    let j = so3::right_jacobian(&th);
    let q = q_block(&-rho(xi), &-th);
    blocks(&j, &q, &Matrix3::zeros(), &j)
}

/// Inverse right Jacobian `[[Jr⁻¹, -Jr⁻¹ Q Jr⁻¹], [0, Jr⁻¹]]` (θ block finite for |θ| ≤ π):
/// `Log(Exp(ξ) · Exp(δ)) ≈ ξ + Jr⁻¹(ξ)·δ`.
pub fn right_jacobian_inv(xi: &Vector6<f64>) -> Matrix6<f64> {
    let th = theta(xi);
    let ji = so3::right_jacobian_inv(&th);
    let q = q_block(&-rho(xi), &-th);
    blocks(&ji, &(-ji * q * ji), &Matrix3::zeros(), &ji)
}

/// Left Jacobian `Jl(ξ) = Jr(-ξ)`: `Exp(ξ + δ) ≈ Exp(Jl(ξ)·δ) · Exp(ξ)`.
pub fn left_jacobian(xi: &Vector6<f64>) -> Matrix6<f64> {
    right_jacobian(&-xi)
}

/// Inverse left Jacobian `Jl⁻¹(ξ) = Jr⁻¹(-ξ)`.
pub fn left_jacobian_inv(xi: &Vector6<f64>) -> Matrix6<f64> {
    right_jacobian_inv(&-xi)
}

/// d(x ⊕ ξ)/dx `= Ad_{Exp(ξ)}⁻¹`.
pub fn jac_plus_wrt_x(xi: &Vector6<f64>) -> Matrix6<f64> {
    adjoint(&exp(xi).inverse())
}

/// d(x ⊕ ξ)/dξ `= Jr(ξ)`.
pub fn jac_plus_wrt_delta(xi: &Vector6<f64>) -> Matrix6<f64> {
    right_jacobian(xi)
}

/// d(a ⊖ b)/da `= Jr⁻¹(a ⊖ b)`.
pub fn jac_minus_wrt_a(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Matrix6<f64> {
    right_jacobian_inv(&minus(a, b))
}

/// d(a ⊖ b)/db `= -Jl⁻¹(a ⊖ b)`.
pub fn jac_minus_wrt_b(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Matrix6<f64> {
    -left_jacobian_inv(&minus(a, b))
}

/// d(a · b)/da `= Ad_b⁻¹`. Only `b` matters.
pub fn jac_compose_wrt_a(b: &Isometry3<f64>) -> Matrix6<f64> {
    adjoint(&b.inverse())
}

/// d(a · b)/db `= I`.
pub fn jac_compose_wrt_b() -> Matrix6<f64> {
    Matrix6::identity()
}

/// d(x⁻¹)/dx `= -Ad_x`.
pub fn jac_inverse(x: &Isometry3<f64>) -> Matrix6<f64> {
    -adjoint(x)
}

/// d(x·p)/dx `= [R, -R [p]×]` (3×6, columns in `[ρ; θ]` order).
pub fn jac_act_wrt_pose(x: &Isometry3<f64>, p: &Point3<f64>) -> Matrix3x6<f64> {
    let r = so3::adjoint(&x.rotation);
    let mut m = Matrix3x6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-r * so3::hat(&p.coords)));
    m
}

/// d(x·p)/dp `= R`.
pub fn jac_act_wrt_point(x: &Isometry3<f64>) -> Matrix3<f64> {
    so3::adjoint(&x.rotation)
}
