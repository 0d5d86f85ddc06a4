//! SO(3): rotations as `UnitQuaternion<f64>`, tangent vectors as `Vector3<f64>` (axis × angle,
//! radians).
//!
//! Convention (see [`crate::math`]): right perturbation, `x ⊕ δ = x · Exp(δ)`,
//! `a ⊖ b = Log(b⁻¹ · a)`. A rotation `a_from_b` maps b coordinates into a, so `δ` lives in the
//! tangent space at `x` expressed in the *local* (b) frame.
//!
//! Every `jac_*` function returns the 3×3 matrix `J` with `f(x ⊕ δ) ≈ f(x) ⊕ J·δ` for group-valued
//! `f`, or `f(x ⊕ δ) ≈ f(x) + J·δ` for vector-valued `f` (minus, action on a vector). Formulas
//! follow Solà, Deray, Atchuthan, *A micro Lie theory for state estimation in robotics* (2018).
//!
//! All functions are total: small-angle cases use Taylor series instead of dividing by θ, and
//! `log` returns an angle in `[0, π]` for both `q` and `-q`.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Below this angle (rad) the Jacobian coefficients use their Taylor series: the closed forms
/// cancel catastrophically (e.g. `θ - sin θ`), and the series truncation error is < 1e-20 here.
const SMALL_ANGLE: f64 = 1e-2;

/// Skew-symmetric matrix `[v]×` such that `[v]× · w = v × w`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Inverse of [`hat`]: the vector of a skew-symmetric matrix. Only the antisymmetric part of `m`
/// is read (averaged), so a slightly non-skew input still gives the nearest answer.
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(m[(2, 1)] - m[(1, 2)], m[(0, 2)] - m[(2, 0)], m[(1, 0)] - m[(0, 1)]) * 0.5
}

/// Exponential map: the rotation by angle `|θ|` about axis `θ/|θ|`.
pub fn exp(theta: &Vector3<f64>) -> UnitQuaternion<f64> {
    let angle = theta.norm();
    // q = (cos(θ/2), sin(θ/2)/θ · θ⃗); sin(θ/2)/θ via Taylor near zero avoids 0/0.
    let k = if angle < 1e-4 {
        let a2 = angle * angle;
        0.5 - a2 / 48.0 + a2 * a2 / 3840.0
    } else {
        (0.5 * angle).sin() / angle
    };
    let v = theta * k;
    UnitQuaternion::new_normalize(Quaternion::new((0.5 * angle).cos(), v.x, v.y, v.z))
}

/// Logarithmic map: the rotation vector of `q`, with angle in `[0, π]`. `q` and `-q` give the same
/// answer. Stable near zero (series) and near π (`atan2`, no `acos`).
pub fn log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    // Pick the hemisphere w ≥ 0 so that the angle is in [0, π].
    let (w, v) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let n = v.norm();
    let scale = if n < 1e-8 {
        // 2·atan(n/w)/n = (2/w)(1 - (n/w)²/3 + …); w ≈ 1 here.
        (2.0 / w) * (1.0 - n * n / (3.0 * w * w))
    } else {
        2.0 * n.atan2(w) / n
    };
    v * scale
}

/// The rotation angle of `q` in `[0, π]`.
pub fn angle(q: &UnitQuaternion<f64>) -> f64 {
    let q = q.quaternion();
    2.0 * q.imag().norm().atan2(q.w.abs())
}

/// The angle in `[0, π]` of the rotation that takes `a` to `b` (`|b ⊖ a|`).
pub fn angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    angle(&(a.inverse() * b))
}

/// Coefficients `(1 - cos θ)/θ²` and `(θ - sin θ)/θ³` of the SO(3) Jacobians.
fn jacobian_coeffs(angle: f64) -> (f64, f64) {
    if angle < SMALL_ANGLE {
        let a2 = angle * angle;
        (0.5 - a2 / 24.0 + a2 * a2 / 720.0, 1.0 / 6.0 - a2 / 120.0 + a2 * a2 / 5040.0)
    } else {
        let a2 = angle * angle;
        // 2 sin²(θ/2) is the cancellation-free form of 1 - cos θ.
        let s = (0.5 * angle).sin();
        (2.0 * s * s / a2, (angle - angle.sin()) / (a2 * angle))
    }
}

/// Coefficient `1/θ² - (1 + cos θ)/(2 θ sin θ)` of the inverse Jacobians, written with
/// `cot(θ/2)` so it stays finite at θ = π (it is singular only at θ = 2π).
fn inv_jacobian_coeff(angle: f64) -> f64 {
    if angle < SMALL_ANGLE {
        let a2 = angle * angle;
        1.0 / 12.0 + a2 / 720.0 + a2 * a2 / 30240.0
    } else {
        let half = 0.5 * angle;
        (1.0 - half * half.cos() / half.sin()) / (angle * angle)
    }
}

/// Right Jacobian `Jr(θ)`: `Exp(θ + δ) ≈ Exp(θ) · Exp(Jr(θ)·δ)`.
pub fn right_jacobian(theta: &Vector3<f64>) -> Matrix3<f64> {
    let (a, b) = jacobian_coeffs(theta.norm());
    let k = hat(theta);
    Matrix3::identity() - k * a + k * k * b
}

/// Inverse right Jacobian `Jr⁻¹(θ)`: `Log(Exp(θ) · Exp(δ)) ≈ θ + Jr⁻¹(θ)·δ`. Finite for |θ| ≤ π.
pub fn right_jacobian_inv(theta: &Vector3<f64>) -> Matrix3<f64> {
    let c = inv_jacobian_coeff(theta.norm());
    let k = hat(theta);
    Matrix3::identity() + k * 0.5 + k * k * c
}

/// Left Jacobian `Jl(θ) = Jr(-θ)`: `Exp(θ + δ) ≈ Exp(Jl(θ)·δ) · Exp(θ)`. It is also the `V`
/// matrix of the SE(3) exponential.
pub fn left_jacobian(theta: &Vector3<f64>) -> Matrix3<f64> {
    right_jacobian(&-theta)
}

/// Inverse left Jacobian `Jl⁻¹(θ) = Jr⁻¹(-θ)`.
pub fn left_jacobian_inv(theta: &Vector3<f64>) -> Matrix3<f64> {
    right_jacobian_inv(&-theta)
}

/// `x ⊕ δ = x · Exp(δ)`.
pub fn plus(x: &UnitQuaternion<f64>, delta: &Vector3<f64>) -> UnitQuaternion<f64> {
    x * exp(delta)
}

/// `a ⊖ b = Log(b⁻¹ · a)`: the local increment that takes `b` to `a`.
pub fn minus(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> Vector3<f64> {
    log(&(b.inverse() * a))
}

/// Adjoint `Ad_q = R(q)`: `q · Exp(δ) = Exp(Ad_q·δ) · q`.
pub fn adjoint(q: &UnitQuaternion<f64>) -> Matrix3<f64> {
    q.to_rotation_matrix().into_inner()
}

/// `R · v`, the action of a rotation on a vector (or point).
pub fn act(q: &UnitQuaternion<f64>, v: &Vector3<f64>) -> Vector3<f64> {
    q * v
}

/// d(x ⊕ δ)/dx `= Ad_{Exp(δ)}⁻¹ = R(δ)ᵀ`.
pub fn jac_plus_wrt_x(delta: &Vector3<f64>) -> Matrix3<f64> {
    adjoint(&exp(delta)).transpose()
}

/// d(x ⊕ δ)/dδ `= Jr(δ)`.
pub fn jac_plus_wrt_delta(delta: &Vector3<f64>) -> Matrix3<f64> {
    right_jacobian(delta)
}

/// d(a ⊖ b)/da `= Jr⁻¹(a ⊖ b)`.
pub fn jac_minus_wrt_a(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> Matrix3<f64> {
    right_jacobian_inv(&minus(a, b))
}

/// d(a ⊖ b)/db `= -Jl⁻¹(a ⊖ b)`.
pub fn jac_minus_wrt_b(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> Matrix3<f64> {
    -left_jacobian_inv(&minus(a, b))
}

/// d(a · b)/da `= Ad_b⁻¹ = R(b)ᵀ`. Only `b` matters.
pub fn jac_compose_wrt_a(b: &UnitQuaternion<f64>) -> Matrix3<f64> {
    adjoint(b).transpose()
}

/// d(a · b)/db `= I`.
pub fn jac_compose_wrt_b() -> Matrix3<f64> {
    Matrix3::identity()
}

/// d(x⁻¹)/dx `= -Ad_x = -R(x)`.
pub fn jac_inverse(x: &UnitQuaternion<f64>) -> Matrix3<f64> {
    -adjoint(x)
}

/// d(R·v)/dR `= -R [v]×` (perturbing R on the right).
pub fn jac_act_wrt_rotation(q: &UnitQuaternion<f64>, v: &Vector3<f64>) -> Matrix3<f64> {
    -adjoint(q) * hat(v)
}

/// d(R·v)/dv `= R`.
pub fn jac_act_wrt_point(q: &UnitQuaternion<f64>) -> Matrix3<f64> {
    adjoint(q)
}
