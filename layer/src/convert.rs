//! Conversions between OpenXR's types and the engine's, in one place.
//!
//! - Poses: `XrPosef` (f32, quaternion `x, y, z, w`, right-handed, +Y up, -Z forward, metres)
//!   ⇄ `Isometry3<f64>` (nalgebra's quaternion is built `new(w, x, y, z)`). A pose returned by
//!   `xrLocateSpace(space = b, baseSpace = a)` is `a_from_b`.
//! - Time: `XrTime` is nanoseconds on the runtime's clock. With XR_KHR_convert_timespec_time
//!   the layer converts through `CLOCK_MONOTONIC` timespecs; without it the layer assumes the
//!   runtime's XrTime *is* `CLOCK_MONOTONIC` ns (true of Monado and the mock runtime) and says so
//!   once on stderr. Host time is `CLOCK_MONOTONIC` ns, the engine's clock.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use openxr_sys as sys;

/// `XrPosef` → isometry; `None` for non-finite values or a quaternion far from unit length.
pub fn pose_from_xr(p: &sys::Posef) -> Option<Isometry3<f64>> {
    let o = p.orientation;
    let q = Quaternion::new(o.w as f64, o.x as f64, o.y as f64, o.z as f64);
    let t = Vector3::new(p.position.x as f64, p.position.y as f64, p.position.z as f64);
    let n = q.norm();
    if !n.is_finite() || !t.iter().all(|v| v.is_finite()) || (n - 1.0).abs() > 0.01 {
        return None;
    }
    Some(Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_quaternion(q)))
}

/// Isometry → `XrPosef`.
#[inline]
pub fn pose_to_xr(p: &Isometry3<f64>) -> sys::Posef {
    let q = p.rotation.quaternion();
    sys::Posef {
        orientation: sys::Quaternionf {
            x: q.i as f32,
            y: q.j as f32,
            z: q.k as f32,
            w: q.w as f32,
        },
        position: vec_to_xr(&p.translation.vector),
    }
}

#[inline]
pub fn vec_to_xr(v: &Vector3<f64>) -> sys::Vector3f {
    sys::Vector3f { x: v.x as f32, y: v.y as f32, z: v.z as f32 }
}

/// A `CLOCK_MONOTONIC` timespec as nanoseconds.
pub fn timespec_to_ns(sec: i64, nsec: i64) -> i64 {
    sec.saturating_mul(1_000_000_000).saturating_add(nsec)
}

/// Nanoseconds as a `(tv_sec, tv_nsec)` pair with `0 <= tv_nsec < 1e9`.
pub fn ns_to_timespec(ns: i64) -> (i64, i64) {
    (ns.div_euclid(1_000_000_000), ns.rem_euclid(1_000_000_000))
}

/// The identity pose.
pub const IDENTITY: sys::Posef = sys::Posef {
    orientation: sys::Quaternionf { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
    position: sys::Vector3f { x: 0.0, y: 0.0, z: 0.0 },
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_round_trip() {
        for i in 0..50 {
            let a = i as f64 * 0.37;
            let iso = Isometry3::from_parts(
                Translation3::new(a.sin(), 1.5 - a.cos(), -0.3 * a),
                UnitQuaternion::from_euler_angles(a, 0.5 * a, -0.2 * a),
            );
            let back = pose_from_xr(&pose_to_xr(&iso)).unwrap();
            assert!((back.translation.vector - iso.translation.vector).norm() < 1e-5);
            assert!(back.rotation.angle_to(&iso.rotation) < 1e-5);
        }
    }

    #[test]
    fn quaternion_order_is_xyzw() {
        // 90° about +Y maps -Z (forward) to -X.
        let iso = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2),
        );
        let xr = pose_to_xr(&iso);
        assert!(xr.orientation.y > 0.7 && xr.orientation.x.abs() < 1e-6);
        assert!((xr.orientation.w - xr.orientation.y).abs() < 1e-6);
    }

    #[test]
    fn rejects_bad_poses() {
        let mut p = IDENTITY;
        p.orientation.w = 0.0;
        assert!(pose_from_xr(&p).is_none());
        let mut p = IDENTITY;
        p.position.x = f32::NAN;
        assert!(pose_from_xr(&p).is_none());
        assert!(pose_from_xr(&IDENTITY).is_some());
    }

    #[test]
    fn timespec_round_trip() {
        for ns in [0, 1, 999_999_999, 1_000_000_000, 123_456_789_012, -1, -1_500_000_000] {
            let (s, n) = ns_to_timespec(ns);
            assert!((0..1_000_000_000).contains(&n));
            assert_eq!(timespec_to_ns(s, n), ns);
        }
    }
}
