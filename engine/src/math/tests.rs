//! Tests of the math contract: exp/log and plus/minus round trips, Jacobian identities, and every
//! Jacobian against central finite differences of its right-perturbation definition.
//!
//! Angles are drawn from a mix that includes 0, tiny angles (down to 1e-12 rad) and angles close
//! to π (up to 3.1 rad), because those are where closed forms break.

use super::*;
use nalgebra::{Matrix3, Matrix6, Point3, SMatrix, SVector, Vector6};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, PI};

/// Finite-difference step.
const H: f64 = 1e-6;
/// Relative tolerance of finite-difference checks.
const FD_TOL: f64 = 1e-5;

// ---------------------------------------------------------------------------------------------
// Strategies

fn magnitude() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), 1e-12..1e-8f64, 1e-8..1e-3f64, 1e-3..0.2f64, 0.0..3.1f64, 3.0..3.1f64,]
}

fn direction() -> impl Strategy<Value = Vector3<f64>> {
    (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64)
        .prop_map(|(x, y, z)| Vector3::new(x, y, z))
        .prop_filter("direction needs a length", |v| v.norm() > 0.1)
        .prop_map(|v| v.normalize())
}

/// A rotation vector with norm in [0, 3.1].
fn rot_vec() -> impl Strategy<Value = Vector3<f64>> {
    (direction(), magnitude()).prop_map(|(d, m)| d * m)
}

fn translation() -> impl Strategy<Value = Vector3<f64>> {
    (-3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

fn rotation() -> impl Strategy<Value = UnitQuaternion<f64>> {
    rot_vec().prop_map(|v| so3::exp(&v))
}

/// Any rotation, including exactly-π ones and both quaternion signs, from a normalized 4-vector.
fn any_quaternion() -> impl Strategy<Value = UnitQuaternion<f64>> {
    (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64)
        .prop_filter("needs a length", |(w, x, y, z)| w * w + x * x + y * y + z * z > 0.01)
        .prop_map(|(w, x, y, z)| {
            UnitQuaternion::new_normalize(nalgebra::Quaternion::new(w, x, y, z))
        })
}

fn twist() -> impl Strategy<Value = Vector6<f64>> {
    (translation(), rot_vec()).prop_map(|(r, t)| stack(&r, &t))
}

fn pose() -> impl Strategy<Value = Isometry3<f64>> {
    twist().prop_map(|xi| se3::exp(&xi))
}

fn point() -> impl Strategy<Value = Vector3<f64>> {
    translation()
}

// ---------------------------------------------------------------------------------------------
// Helpers

fn stack(rho: &Vector3<f64>, theta: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(rho.x, rho.y, rho.z, theta.x, theta.y, theta.z)
}

/// `|a - b|∞ ≤ tol · max(1, |b|∞)`.
fn close<const R: usize, const C: usize>(
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, R, C>,
    tol: f64,
) -> bool {
    (a - b).amax() <= tol * b.amax().max(1.0)
}

macro_rules! assert_close {
    ($a:expr, $b:expr, $tol:expr) => {{
        let (a, b) = (&$a, &$b);
        prop_assert!(close(a, b, $tol), "not close:\n{}\nvs\n{}\ndiff {:e}", a, b, (a - b).amax());
    }};
}

/// Central finite-difference Jacobian of `g` at 0, where `g(δ)` is the (tangent or vector)
/// change of the output when the input is perturbed by `δ` (`g(0) = 0`).
fn num_jac<const R: usize, const C: usize>(
    g: impl Fn(&SVector<f64, C>) -> SVector<f64, R>,
) -> SMatrix<f64, R, C> {
    let mut j = SMatrix::<f64, R, C>::zeros();
    for i in 0..C {
        let mut e = SVector::<f64, C>::zeros();
        e[i] = H;
        j.set_column(i, &((g(&e) - g(&-e)) / (2.0 * H)));
    }
    j
}

fn rot_close(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>, tol: f64) -> bool {
    so3::angle_between(a, b) <= tol
}

fn pose_close(a: &Isometry3<f64>, b: &Isometry3<f64>, tol: f64) -> bool {
    rot_close(&a.rotation, &b.rotation, tol)
        && (a.translation.vector - b.translation.vector).amax()
            <= tol * b.translation.vector.amax().max(1.0)
}

// ---------------------------------------------------------------------------------------------
// SO(3) properties

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn so3_hat_vee_round_trip(v in rot_vec()) {
        assert_close!(so3::vee(&so3::hat(&v)), v, 1e-15);
        let w = Vector3::new(0.3, -0.2, 0.9);
        assert_close!(so3::hat(&v) * w, v.cross(&w), 1e-15);
    }

    #[test]
    fn so3_log_exp_round_trip(v in rot_vec()) {
        let back = so3::log(&so3::exp(&v));
        // Relative to |v| so that tiny angles are checked at their own scale.
        prop_assert!((back - v).norm() <= 1e-12 * v.norm(), "{back} vs {v}");
    }

    #[test]
    fn so3_exp_log_round_trip(q in any_quaternion()) {
        let v = so3::log(&q);
        prop_assert!(v.norm() <= PI + 1e-12);
        prop_assert!(rot_close(&so3::exp(&v), &q, 1e-12));
        // q and -q are the same rotation.
        let neg = UnitQuaternion::new_unchecked(-q.into_inner());
        prop_assert!((so3::log(&neg) - v).norm() < 1e-12 || (v.norm() - PI).abs() < 1e-6);
        prop_assert!((so3::angle(&q) - v.norm()).abs() < 1e-12);
    }

    #[test]
    fn so3_plus_minus_round_trip(a in rotation(), b in rotation(), d in rot_vec()) {
        prop_assert!(rot_close(&so3::plus(&b, &so3::minus(&a, &b)), &a, 1e-12));
        assert_close!(so3::minus(&so3::plus(&a, &d), &a), d, 1e-12);
    }

    #[test]
    fn so3_jacobian_inverses(v in rot_vec()) {
        let i = Matrix3::identity();
        assert_close!(so3::right_jacobian(&v) * so3::right_jacobian_inv(&v), i, 1e-12);
        assert_close!(so3::left_jacobian(&v) * so3::left_jacobian_inv(&v), i, 1e-12);
        assert_close!(so3::left_jacobian(&v), so3::right_jacobian(&-v), 1e-15);
        assert_close!(so3::left_jacobian_inv(&v), so3::right_jacobian_inv(&-v), 1e-15);
        // The non-trivial relation: Jl(θ) = Ad_{Exp θ} · Jr(θ).
        assert_close!(so3::left_jacobian(&v), so3::adjoint(&so3::exp(&v)) * so3::right_jacobian(&v), 1e-12);
    }

    #[test]
    fn so3_adjoint_identity(x in rotation(), d in rot_vec()) {
        let lhs = x * so3::exp(&d);
        let rhs = so3::exp(&(so3::adjoint(&x) * d)) * x;
        prop_assert!(rot_close(&lhs, &rhs, 1e-12));
    }

    #[test]
    fn so3_exp_log_jacobians_match_fd(v in rot_vec()) {
        let x = so3::exp(&v);
        // Exp(v + δ) ≈ Exp(v) · Exp(Jr δ)
        let jr = num_jac(|d: &Vector3<f64>| so3::minus(&so3::exp(&(v + d)), &x));
        assert_close!(jr, so3::right_jacobian(&v), FD_TOL);
        // Exp(v + δ) ≈ Exp(Jl δ) · Exp(v)
        let jl = num_jac(|d: &Vector3<f64>| so3::log(&(so3::exp(&(v + d)) * x.inverse())));
        assert_close!(jl, so3::left_jacobian(&v), FD_TOL);
        // Log(Exp(v) · Exp(δ)) ≈ v + Jr⁻¹ δ
        let jri = num_jac(|d: &Vector3<f64>| so3::log(&so3::plus(&x, d)) - v);
        assert_close!(jri, so3::right_jacobian_inv(&v), FD_TOL);
        // Log(Exp(δ) · Exp(v)) ≈ v + Jl⁻¹ δ
        let jli = num_jac(|d: &Vector3<f64>| so3::log(&(so3::exp(d) * x)) - v);
        assert_close!(jli, so3::left_jacobian_inv(&v), FD_TOL);
    }

    #[test]
    fn so3_plus_jacobians_match_fd(x in rotation(), d in rot_vec()) {
        let f = so3::plus(&x, &d);
        let jx = num_jac(|e: &Vector3<f64>| so3::minus(&so3::plus(&so3::plus(&x, e), &d), &f));
        assert_close!(jx, so3::jac_plus_wrt_x(&d), FD_TOL);
        let jd = num_jac(|e: &Vector3<f64>| so3::minus(&so3::plus(&x, &(d + e)), &f));
        assert_close!(jd, so3::jac_plus_wrt_delta(&d), FD_TOL);
    }

    #[test]
    fn so3_minus_jacobians_match_fd(b in rotation(), tau in rot_vec()) {
        let a = so3::plus(&b, &tau);
        let m = so3::minus(&a, &b);
        let ja = num_jac(|e: &Vector3<f64>| so3::minus(&so3::plus(&a, e), &b) - m);
        assert_close!(ja, so3::jac_minus_wrt_a(&a, &b), FD_TOL);
        let jb = num_jac(|e: &Vector3<f64>| so3::minus(&a, &so3::plus(&b, e)) - m);
        assert_close!(jb, so3::jac_minus_wrt_b(&a, &b), FD_TOL);
    }

    #[test]
    fn so3_compose_inverse_act_jacobians_match_fd(a in rotation(), b in rotation(), p in point()) {
        let ab = a * b;
        let ja = num_jac(|e: &Vector3<f64>| so3::minus(&(so3::plus(&a, e) * b), &ab));
        assert_close!(ja, so3::jac_compose_wrt_a(&b), FD_TOL);
        let jb = num_jac(|e: &Vector3<f64>| so3::minus(&(a * so3::plus(&b, e)), &ab));
        assert_close!(jb, so3::jac_compose_wrt_b(), FD_TOL);

        let ai = a.inverse();
        let ji = num_jac(|e: &Vector3<f64>| so3::minus(&so3::plus(&a, e).inverse(), &ai));
        assert_close!(ji, so3::jac_inverse(&a), FD_TOL);

        let ap = so3::act(&a, &p);
        let jr = num_jac(|e: &Vector3<f64>| so3::act(&so3::plus(&a, e), &p) - ap);
        assert_close!(jr, so3::jac_act_wrt_rotation(&a, &p), FD_TOL);
        let jp = num_jac(|e: &Vector3<f64>| so3::act(&a, &(p + e)) - ap);
        assert_close!(jp, so3::jac_act_wrt_point(&a), FD_TOL);
    }
}

// ---------------------------------------------------------------------------------------------
// SE(3) properties

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn se3_hat_vee_round_trip(xi in twist()) {
        assert_close!(se3::vee(&se3::hat(&xi)), xi, 1e-15);
    }

    #[test]
    fn se3_log_exp_round_trip(xi in twist()) {
        assert_close!(se3::log(&se3::exp(&xi)), xi, 1e-10);
    }

    #[test]
    fn se3_exp_log_round_trip(q in any_quaternion(), t in translation()) {
        let x = Isometry3::from_parts(t.into(), q);
        prop_assert!(pose_close(&se3::exp(&se3::log(&x)), &x, 1e-10));
    }

    #[test]
    fn se3_exp_matches_matrix_exponential(xi in twist()) {
        // Independent check of the [ρ; θ] ordering: Exp(ξ) = expm(hat(ξ)).
        let m = se3::hat(&xi).exp();
        let x = se3::exp(&xi).to_homogeneous();
        prop_assert!((m - x).amax() < 1e-8, "{m} vs {x}");
    }

    #[test]
    fn se3_plus_minus_round_trip(a in pose(), b in pose(), d in twist()) {
        prop_assert!(pose_close(&se3::plus(&b, &se3::minus(&a, &b)), &a, 1e-10));
        assert_close!(se3::minus(&se3::plus(&a, &d), &a), d, 1e-10);
    }

    #[test]
    fn se3_jacobian_inverses(xi in twist()) {
        let i = Matrix6::identity();
        assert_close!(se3::right_jacobian(&xi) * se3::right_jacobian_inv(&xi), i, 1e-10);
        assert_close!(se3::left_jacobian(&xi) * se3::left_jacobian_inv(&xi), i, 1e-10);
        assert_close!(se3::left_jacobian(&xi), se3::right_jacobian(&-xi), 1e-15);
        assert_close!(se3::left_jacobian(&xi), se3::adjoint(&se3::exp(&xi)) * se3::right_jacobian(&xi), 1e-10);
    }

    #[test]
    fn se3_adjoint_identity(x in pose(), d in twist()) {
        let lhs = x * se3::exp(&d);
        let rhs = se3::exp(&(se3::adjoint(&x) * d)) * x;
        prop_assert!(pose_close(&lhs, &rhs, 1e-10));
    }

    #[test]
    fn se3_exp_log_jacobians_match_fd(xi in twist()) {
        let x = se3::exp(&xi);
        let jr = num_jac(|d: &Vector6<f64>| se3::minus(&se3::exp(&(xi + d)), &x));
        assert_close!(jr, se3::right_jacobian(&xi), FD_TOL);
        let jl = num_jac(|d: &Vector6<f64>| se3::log(&(se3::exp(&(xi + d)) * x.inverse())));
        assert_close!(jl, se3::left_jacobian(&xi), FD_TOL);
        let jri = num_jac(|d: &Vector6<f64>| se3::log(&se3::plus(&x, d)) - xi);
        assert_close!(jri, se3::right_jacobian_inv(&xi), FD_TOL);
        let jli = num_jac(|d: &Vector6<f64>| se3::log(&(se3::exp(d) * x)) - xi);
        assert_close!(jli, se3::left_jacobian_inv(&xi), FD_TOL);
    }

    #[test]
    fn se3_plus_jacobians_match_fd(x in pose(), d in twist()) {
        let f = se3::plus(&x, &d);
        let jx = num_jac(|e: &Vector6<f64>| se3::minus(&se3::plus(&se3::plus(&x, e), &d), &f));
        assert_close!(jx, se3::jac_plus_wrt_x(&d), FD_TOL);
        let jd = num_jac(|e: &Vector6<f64>| se3::minus(&se3::plus(&x, &(d + e)), &f));
        assert_close!(jd, se3::jac_plus_wrt_delta(&d), FD_TOL);
    }

    #[test]
    fn se3_minus_jacobians_match_fd(b in pose(), tau in twist()) {
        let a = se3::plus(&b, &tau);
        let m = se3::minus(&a, &b);
        let ja = num_jac(|e: &Vector6<f64>| se3::minus(&se3::plus(&a, e), &b) - m);
        assert_close!(ja, se3::jac_minus_wrt_a(&a, &b), FD_TOL);
        let jb = num_jac(|e: &Vector6<f64>| se3::minus(&a, &se3::plus(&b, e)) - m);
        assert_close!(jb, se3::jac_minus_wrt_b(&a, &b), FD_TOL);
    }

    #[test]
    fn se3_compose_inverse_act_jacobians_match_fd(a in pose(), b in pose(), p in point()) {
        let ab = a * b;
        let ja = num_jac(|e: &Vector6<f64>| se3::minus(&(se3::plus(&a, e) * b), &ab));
        assert_close!(ja, se3::jac_compose_wrt_a(&b), FD_TOL);
        let jb = num_jac(|e: &Vector6<f64>| se3::minus(&(a * se3::plus(&b, e)), &ab));
        assert_close!(jb, se3::jac_compose_wrt_b(), FD_TOL);

        let ai = a.inverse();
        let ji = num_jac(|e: &Vector6<f64>| se3::minus(&se3::plus(&a, e).inverse(), &ai));
        assert_close!(ji, se3::jac_inverse(&a), FD_TOL);

        let p = Point3::from(p);
        let ap = se3::act(&a, &p);
        let jx = num_jac(|e: &Vector6<f64>| se3::act(&se3::plus(&a, e), &p) - ap);
        assert_close!(jx, se3::jac_act_wrt_pose(&a, &p), FD_TOL);
        let jp = num_jac(|e: &Vector3<f64>| se3::act(&a, &(p + e)) - ap);
        assert_close!(jp, se3::jac_act_wrt_point(&a), FD_TOL);
    }

    #[test]
    fn euler_round_trip_away_from_gimbal_lock(
        rx in -179.9..179.9f64, ry in -89.0..89.0f64, rz in -179.9..179.9f64,
    ) {
        let q = rotation_from_euler_xyz_deg([rx, ry, rz]);
        let [bx, by, bz] = euler_xyz_deg_from_rotation(&q);
        prop_assert!((bx - rx).abs() < 1e-8 && (by - ry).abs() < 1e-8 && (bz - rz).abs() < 1e-8,
            "{:?} vs {:?}", [bx, by, bz], [rx, ry, rz]);
    }

    #[test]
    fn slerp_pose_follows_the_geodesic(a in pose(), b in pose(), s in 0.0..1.0f64) {
        let m = slerp_pose(&a, &b, s);
        let total = so3::angle_between(&a.rotation, &b.rotation);
        prop_assert!((so3::angle_between(&a.rotation, &m.rotation) - s * total).abs() < 1e-9);
        prop_assert!((so3::angle_between(&m.rotation, &b.rotation) - (1.0 - s) * total).abs() < 1e-9);
        prop_assert!(pose_close(&slerp_pose(&a, &b, 0.0), &a, 1e-12));
        prop_assert!(pose_close(&slerp_pose(&a, &b, 1.0), &b, 1e-10));
    }
}

// ---------------------------------------------------------------------------------------------
// Unit tests

#[test]
fn euler_axes_follow_the_right_hand_rule() {
    let x = Vector3::x();
    let y = Vector3::y();
    let z = Vector3::z();
    let near = |a: Vector3<f64>, b: Vector3<f64>| (a - b).norm() < 1e-12;
    // Rx(90°) maps +Y to +Z, Ry(90°) maps +Z to +X, Rz(90°) maps +X to +Y.
    assert!(near(rotation_from_euler_xyz_deg([90.0, 0.0, 0.0]) * y, z));
    assert!(near(rotation_from_euler_xyz_deg([0.0, 90.0, 0.0]) * z, x));
    assert!(near(rotation_from_euler_xyz_deg([0.0, 0.0, 90.0]) * x, y));
}

#[test]
fn euler_order_is_rx_ry_rz() {
    // R = Rx(90)·Ry(90): +Z → (Ry) +X → (Rx) +X. The other order Ry·Rx would give -Y.
    let q = rotation_from_euler_xyz_deg([90.0, 90.0, 0.0]);
    assert!((q * Vector3::z() - Vector3::x()).norm() < 1e-12);
    // And with all three: equal to the explicit product, not to nalgebra's Rz·Ry·Rx.
    let (rx, ry, rz) = (10f64, -35f64, 70f64);
    let q = rotation_from_euler_xyz_deg([rx, ry, rz]);
    let explicit = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), rx.to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), ry.to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rz.to_radians());
    assert!(so3::angle_between(&q, &explicit) < 1e-12);
    let nalgebra_order =
        UnitQuaternion::from_euler_angles(rx.to_radians(), ry.to_radians(), rz.to_radians());
    assert!(so3::angle_between(&q, &nalgebra_order) > 0.1);
}

#[test]
fn euler_at_gimbal_lock_reproduces_the_rotation() {
    for r in [[30.0, 90.0, 20.0], [-50.0, -90.0, 10.0], [0.0, 90.0, 0.0]] {
        let q = rotation_from_euler_xyz_deg(r);
        let back = euler_xyz_deg_from_rotation(&q);
        assert!(so3::angle_between(&rotation_from_euler_xyz_deg(back), &q) < 1e-6, "{r:?}");
    }
}

#[test]
fn pose_from_translation_euler() {
    let x = pose_from_translation_euler_deg([1.0, 2.0, 3.0], [90.0, 0.0, 0.0]);
    let p = x * Point3::new(0.0, 1.0, 0.0);
    assert!((p - Point3::new(1.0, 2.0, 4.0)).norm() < 1e-12);
}

#[test]
fn log_near_and_at_pi() {
    let axis = Vector3::new(1.0, -2.0, 0.5).normalize();
    for angle in [PI - 1e-3, PI - 1e-9, PI] {
        let q = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle);
        let v = so3::log(&q);
        assert!((v.norm() - angle).abs() < 1e-9, "{angle}: {}", v.norm());
        assert!(v.normalize().dot(&axis).abs() > 1.0 - 1e-9);
        assert!(so3::angle_between(&so3::exp(&v), &q) < 1e-12);
        let neg = UnitQuaternion::new_unchecked(-q.into_inner());
        assert!((so3::log(&neg).norm() - angle).abs() < 1e-9);
        assert!((rotation_angle(&q) - angle).abs() < 1e-9);
    }
    // Just past π the log wraps to the other side of the axis.
    let v = so3::log(&so3::exp(&(axis * (PI + 1e-6))));
    assert!((v + axis * (PI - 1e-6)).norm() < 1e-9);
    // The Jacobian inverses stay finite at π.
    assert!(so3::right_jacobian_inv(&(axis * PI)).iter().all(|x| x.is_finite()));
}

#[test]
fn tiny_angles_keep_full_relative_precision() {
    let v = Vector3::new(1e-9, -2e-9, 3e-10);
    let back = so3::log(&so3::exp(&v));
    assert!((back - v).norm() < 1e-15 * v.norm() * 10.0);
    assert!(so3::log(&UnitQuaternion::identity()).norm() == 0.0);
    assert!(se3::log(&Isometry3::identity()).norm() == 0.0);
    assert!((so3::angle(&so3::exp(&v)) - v.norm()).abs() < 1e-22);
}

#[test]
fn angle_between_is_symmetric_and_bounded() {
    let a = rotation_from_euler_xyz_deg([10.0, 20.0, 30.0]);
    let b = rotation_from_euler_xyz_deg([-40.0, 5.0, 170.0]);
    assert!((angle_between(&a, &b) - angle_between(&b, &a)).abs() < 1e-12);
    let flip = a * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI);
    assert!((angle_between(&a, &flip) - PI).abs() < 1e-9);
    let quarter = a * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), FRAC_PI_2);
    assert!((angle_between(&a, &quarter) - FRAC_PI_2).abs() < 1e-12);
}

#[test]
fn slerp_pose_midpoint_and_half_turn() {
    let a = pose_from_translation_euler_deg([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]);
    let b = pose_from_translation_euler_deg([2.0, 0.0, -4.0], [0.0, 90.0, 0.0]);
    let m = slerp_pose(&a, &b, 0.5);
    assert!(
        so3::angle_between(&m.rotation, &rotation_from_euler_xyz_deg([0.0, 45.0, 0.0])) < 1e-12
    );
    assert!((m.translation.vector - Vector3::new(1.0, 0.0, -2.0)).norm() < 1e-12);
    // A half turn has two geodesics; either is fine, but it must not panic or produce NaN.
    let c = pose_from_translation_euler_deg([0.0, 0.0, 0.0], [180.0, 0.0, 0.0]);
    let h = slerp_pose(&a, &c, 0.5);
    assert!((rotation_angle(&h.rotation) - FRAC_PI_2).abs() < 1e-9);
}

#[test]
fn random_helpers_have_the_stated_distributions() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let n = 20_000;
    let mut mean = Vector3::zeros();
    for _ in 0..n {
        let u = random_unit_vector(&mut rng);
        assert!((u.norm() - 1.0).abs() < 1e-12);
        mean += u / n as f64;
    }
    // Uniform on the sphere: mean ≈ 0 (std of each component ≈ 1/sqrt(3n) ≈ 0.004).
    assert!(mean.norm() < 0.03, "{mean}");

    let max = 0.5;
    let mut mean_angle = 0.0;
    for _ in 0..n {
        let a = rotation_angle(&random_rotation_up_to(&mut rng, max));
        assert!(a <= max + 1e-12);
        mean_angle += a / n as f64;
    }
    assert!((mean_angle - max / 2.0).abs() < 0.01, "{mean_angle}");
    assert_eq!(rotation_angle(&random_rotation_up_to(&mut rng, -1.0)), 0.0);
}

#[test]
fn series_and_closed_forms_agree_at_the_switch_points() {
    // Each small-angle series must join its closed form without a step, or a filter crossing the
    // threshold would see a jump. Thresholds: so3 exp 1e-4, so3 Jacobians 1e-2, se3 Q 0.1.
    let axis = Vector3::new(0.3, -0.8, 0.5).normalize();
    let rho = Vector3::new(0.7, 1.9, -1.3);
    for th in [1e-4, 1e-2, 0.1] {
        let (lo, hi) = (axis * (th * (1.0 - 1e-14)), axis * (th * (1.0 + 1e-14)));
        let d = so3::angle_between(&so3::exp(&lo), &so3::exp(&hi));
        assert!(d < 1e-14, "{th}: {d:e}");
        assert!((so3::right_jacobian(&lo) - so3::right_jacobian(&hi)).amax() < 1e-13);
        assert!((so3::right_jacobian_inv(&lo) - so3::right_jacobian_inv(&hi)).amax() < 1e-13);
        let (xl, xh) = (stack(&rho, &lo), stack(&rho, &hi));
        assert!((se3::right_jacobian(&xl) - se3::right_jacobian(&xh)).amax() < 1e-13);
        assert!((se3::right_jacobian_inv(&xl) - se3::right_jacobian_inv(&xh)).amax() < 1e-13);
    }
}
