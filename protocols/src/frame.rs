//! Unity's frame ↔ ours: the one place where VMC and VRChat-OSC coordinates change handedness.
//!
//! Unity is left-handed, +X right, +Y up, +Z forward; we (OpenXR, OpenVR, stage space) are
//! right-handed, +X right, +Y up, −Z forward. The map is the mirror `z ↦ −z`: a position
//! `(x, y, z)` becomes `(x, y, −z)` and a rotation quaternion `(x, y, z, w)` becomes
//! `(−x, −y, z, w)` (conjugating a rotation by the mirror keeps the axis component along the
//! mirror's normal and flips the two in its plane, and flips the sense). The map is its own
//! inverse, so [`stage_from_unity_pose`] and [`unity_from_stage_pose`] are the same function under
//! two names, kept apart so call sites say which way they go.
//!
//! Unity's Euler angles (`Transform.eulerAngles`, degrees; VRChat-OSC trackers) apply roll about
//! Z, then pitch about X, then yaw about Y, about fixed axes: `R = Ry(y) · Rx(x) · Rz(z)`, in the
//! Unity frame.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// A Unity position in ours.
pub fn stage_from_unity_position(p: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(p.x, p.y, -p.z)
}

/// A Unity rotation in ours (the mirror conjugation).
pub fn stage_from_unity_rotation(q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let c = q.quaternion().coords; // (x, y, z, w)
    UnitQuaternion::new_unchecked(Quaternion::new(c.w, -c.x, -c.y, c.z))
}

/// A Unity pose in ours.
pub fn stage_from_unity_pose(p: &Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(stage_from_unity_position(p.translation.vector)),
        stage_from_unity_rotation(p.rotation),
    )
}

/// One of ours in Unity's frame (the same mirror).
pub fn unity_from_stage_position(p: Vector3<f64>) -> Vector3<f64> {
    stage_from_unity_position(p)
}
pub fn unity_from_stage_rotation(q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    stage_from_unity_rotation(q)
}
pub fn unity_from_stage_pose(p: &Isometry3<f64>) -> Isometry3<f64> {
    stage_from_unity_pose(p)
}

/// Unity Euler angles in degrees `(x, y, z)` to a rotation in Unity's frame: `Ry · Rx · Rz`.
pub fn unity_rotation_from_euler_deg(x: f64, y: f64, z: f64) -> UnitQuaternion<f64> {
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), x.to_radians());
    let ry = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), y.to_radians());
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), z.to_radians());
    ry * rx * rz
}

/// The inverse of [`unity_rotation_from_euler_deg`]: degrees `(x, y, z)` with x in [−90, 90].
pub fn unity_euler_deg_from_rotation(q: UnitQuaternion<f64>) -> (f64, f64, f64) {
    // R = Ry Rx Rz. Row/column algebra: R[1][2] = −sin x; R[0][2] = cos x sin y;
    // R[2][2] = cos x cos y; R[1][0] = cos x sin z; R[1][1] = cos x cos z.
    let m = q.to_rotation_matrix();
    let m = m.matrix();
    let sx = (-m[(1, 2)]).clamp(-1.0, 1.0);
    let x = sx.asin();
    let (y, z) = if sx.abs() < 1.0 - 1e-9 {
        (m[(0, 2)].atan2(m[(2, 2)]), m[(1, 0)].atan2(m[(1, 1)]))
    } else {
        // Gimbal lock: only y ± z is defined; put it all in y.
        ((-m[(2, 0)]).atan2(m[(0, 0)]), 0.0)
    };
    (x.to_degrees(), y.to_degrees(), z.to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn quat() -> impl Strategy<Value = UnitQuaternion<f64>> {
        (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64)
            .prop_filter("non-degenerate", |(x, y, z, w)| x * x + y * y + z * z + w * w > 0.01)
            .prop_map(|(x, y, z, w)| UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
    }

    proptest! {
        #[test]
        fn mirror_round_trips(q in quat(), x in -5.0..5.0f64, y in -5.0..5.0f64, z in -5.0..5.0f64) {
            let p = Isometry3::from_parts(Translation3::new(x, y, z), q);
            let back = unity_from_stage_pose(&stage_from_unity_pose(&p));
            prop_assert!((back.translation.vector - p.translation.vector).norm() < 1e-12);
            prop_assert!(back.rotation.angle_to(&p.rotation) < 1e-9);
        }

        /// The mirror is a homomorphism: it commutes with composition and with acting on points,
        /// so a whole Unity scene converts consistently.
        #[test]
        fn mirror_is_consistent(a in quat(), b in quat(), x in -5.0..5.0f64, y in -5.0..5.0f64, z in -5.0..5.0f64) {
            let pa = Isometry3::from_parts(Translation3::new(x, y, z), a);
            let pb = Isometry3::from_parts(Translation3::new(z, x, y), b);
            let lhs = stage_from_unity_pose(&(pa * pb));
            let rhs = stage_from_unity_pose(&pa) * stage_from_unity_pose(&pb);
            prop_assert!((lhs.translation.vector - rhs.translation.vector).norm() < 1e-9);
            prop_assert!(lhs.rotation.angle_to(&rhs.rotation) < 1e-9);
            let v = Vector3::new(0.3, -0.2, 0.9);
            let moved = stage_from_unity_position(pa.transform_point(&v.into()).coords);
            let moved2 = stage_from_unity_pose(&pa).transform_point(&stage_from_unity_position(v).into()).coords;
            prop_assert!((moved - moved2).norm() < 1e-9);
        }

        #[test]
        fn euler_round_trips(q in quat()) {
            let (x, y, z) = unity_euler_deg_from_rotation(q);
            let back = unity_rotation_from_euler_deg(x, y, z);
            prop_assert!(back.angle_to(&q) < 1e-6, "{x} {y} {z}");
        }
    }

    #[test]
    fn handedness_examples() {
        // Forward in Unity (+Z) is forward in ours (−Z).
        assert_eq!(
            stage_from_unity_position(Vector3::new(0.0, 0.0, 1.0)),
            Vector3::new(0.0, 0.0, -1.0)
        );
        // Unity yaw +90° (about +Y, left-handed: turns +Z forward towards +X right) must turn our
        // forward (−Z) towards +X as well.
        let q = stage_from_unity_rotation(unity_rotation_from_euler_deg(0.0, 90.0, 0.0));
        let f = q * Vector3::new(0.0, 0.0, -1.0);
        assert!((f - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-9, "{f}");
        // Unity's Euler order: roll first, then pitch, then yaw.
        let r = unity_rotation_from_euler_deg(30.0, 40.0, 50.0);
        let manual = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 40f64.to_radians())
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 30f64.to_radians())
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 50f64.to_radians());
        assert!(r.angle_to(&manual) < 1e-12);
    }
}
