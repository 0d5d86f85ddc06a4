//! Fusion tests. Scenario tests run with ORACLE latency, identification and calibration (the
//! real stages are built in parallel) and the real fusion stage.

use std::path::PathBuf;
use std::sync::Arc;

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3};

use super::filter::{bone_transition, Body, Bone};
use super::*;
use crate::math::so3;
use crate::scenario::Scenario;
use crate::sim::{oracle_stages, OracleErrors, Simulation};
use crate::stream::DeviceRole;

pub(crate) fn shared() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared")
}

/// A body at `t`'s lengths standing in its rest pose (identity rotations), its world poses
/// computed; `rest_tau` is every bone's pull towards the rest pose (s).
pub(crate) fn template_body(t: &crate::skeleton::BodyTemplate, rest_tau: f64) -> Body {
    let bones = Segment::ALL
        .iter()
        .map(|s| Bone {
            parent: s.parent().map(|p| p.index()),
            offset: if s.parent().is_some() { t.bones[s.index()] } else { Vector3::zeros() },
            q: UnitQuaternion::identity(),
            w: Vector3::zeros(),
            cov: Matrix6::identity() * 0.05,
            q_c: 1.0,
            tau: 0.5,
            limit: 2.8,
            rest: UnitQuaternion::identity(),
            rest_tau,
        })
        .collect();
    let mut b = Body::new(bones);
    b.forward();
    b
}

fn chain_body() -> Body {
    let mut bones = Vec::new();
    let mut rng_q = [0.3, -0.5, 0.8, 0.1];
    for i in 0..4 {
        rng_q.rotate_left(1);
        bones.push(Bone {
            parent: if i == 0 { None } else { Some(i - 1) },
            offset: Vector3::new(0.1 * i as f64, 0.2, -0.05),
            q: so3::exp(&Vector3::new(rng_q[0], rng_q[1], rng_q[2])),
            w: Vector3::new(0.5, -1.0, 2.0),
            cov: Matrix6::identity() * 0.01,
            q_c: 1.0,
            tau: 0.5,
            limit: 3.0,
            rest: UnitQuaternion::identity(),
            rest_tau: f64::INFINITY,
        });
    }
    let mut b = Body::new(bones);
    b.p = Vector3::new(1.0, 2.0, 3.0);
    b.forward();
    b
}

/// Joint limits hold in the filter and can be switched off (the output's copy, whose pull onto
/// the anchors must stay continuous).
#[test]
fn joint_limits_hold_unless_switched_off() {
    for limits in [true, false] {
        let mut body = chain_body();
        body.limits = limits;
        body.bones[2].limit = 0.2;
        let k = 2;
        let zr = so3::exp(&Vector3::new(0.0, 1.5, 0.0)) * body.world[k].rotation;
        let _ = body.update_rotation(
            k,
            &UnitQuaternion::identity(),
            &zr,
            &(Matrix3::identity() * 1e-6),
            1,
            None,
            f64::INFINITY,
        );
        let from_rest = so3::minus(&body.bones[k].q, &body.bones[k].rest).norm();
        assert_eq!(from_rest <= 0.2 + 1e-9, limits, "limits {limits}: {from_rest}");
    }
}

/// A small tree: root 0 → 1 → 2 → 3, and a branch 1 → 4 → 5.
fn tree_body() -> Body {
    let mut body = chain_body();
    let mut bones = body.bones.clone();
    for (i, parent) in [(4, 1), (5, 4)] {
        let mut b = bones[i - 2].clone();
        b.parent = Some(parent);
        b.offset = Vector3::new(-0.1, 0.15 * i as f64, 0.05);
        bones.push(b);
    }
    let p = body.p;
    body = Body::new(bones);
    body.p = p;
    body.forward();
    body
}

/// The updates recompute only the moved subtree and limit only the bones that moved, with the
/// same result as recomputing and limiting everything: after every update `world` equals a full
/// forward kinematics, and no bone (in the chain or not) is past its limit.
#[test]
fn partial_forward_kinematics_and_limits_match_full_ones() {
    let mut body = tree_body();
    for b in body.bones.iter_mut().skip(1) {
        b.limit = 0.4;
    }
    let r = Matrix3::identity() * 1e-4;
    let check = |body: &Body, what: &str| {
        let mut full = body.clone();
        full.forward();
        assert_eq!(full.world, body.world, "{what}");
        for (i, b) in body.bones.iter().enumerate().skip(1) {
            let a = so3::minus(&b.q, &b.rest).norm();
            assert!(a <= b.limit + 1e-9, "{what}: bone {i} at {a} past its limit");
        }
    };
    for round in 0..4 {
        // The branch spins past its limit in the prediction; a chain elsewhere is updated.
        body.bones[4].w = Vector3::new(0.0, 3.0, 0.0);
        body.predict(0.5);
        let k = if round % 2 == 0 { 3 } else { 5 };
        let z = body.world[k].translation.vector + Vector3::new(0.05, -0.03, 0.02);
        for depth in [1, 2, 2 + filter::ROOT_POSITION, 6] {
            body.update_point(k, &Vector3::zeros(), &z, &r, depth, f64::INFINITY, 0.01);
            check(&body, &format!("round {round}: point on {k}, depth {depth}"));
        }
        let zr = body.world[2].rotation * so3::exp(&Vector3::new(0.0, 0.0, 0.9));
        body.update_rotation(2, &UnitQuaternion::identity(), &zr, &r, 2, None, f64::INFINITY);
        check(&body, &format!("round {round}: rotation on 2"));
        body.bones[4].offset *= 1.1;
        body.forward_subtree(4);
        check(&body, &format!("round {round}: offset of 4"));
    }
    // A bone the prediction pushed out is pulled back by an update of another chain.
    body.bones[4].w = Vector3::new(0.0, 3.0, 0.0);
    body.predict(0.5);
    assert!(so3::minus(&body.bones[4].q, &body.bones[4].rest).norm() > 0.5);
    let z = body.world[3].translation.vector;
    body.update_point(3, &Vector3::zeros(), &z, &r, 1, f64::INFINITY, 0.01);
    check(&body, "after the last prediction");
    assert!((so3::minus(&body.bones[4].q, &body.bones[4].rest).norm() - 0.4).abs() < 1e-9);
}

/// The prediction's covariance, propagated by 3×3 blocks, is the dense `F P Fᵀ + Q`.
#[test]
fn block_covariance_prediction_matches_dense() {
    let mut body = tree_body();
    for (i, b) in body.bones.iter_mut().enumerate() {
        let mut m = Matrix6::from_fn(|r, c| ((r * 7 + c * 3 + i) % 5) as f64 * 0.01);
        m = m * m.transpose() + Matrix6::identity() * 0.01;
        b.cov = m;
        b.w = Vector3::new(0.3 * i as f64, -1.0, 0.5);
    }
    let before = body.clone();
    let dt = 0.013;
    body.predict(dt);
    for (b0, b1) in before.bones.iter().zip(&body.bones) {
        let (f, q) = bone_transition(&b0.w, dt, b0.q_c, b0.tau);
        let dense = f * b0.cov * f.transpose() + q;
        assert!((dense - b1.cov).norm() < 1e-12 * dense.norm(), "{dense} vs {}", b1.cov);
    }
}

#[test]
fn point_and_rotation_jacobians_match_numeric() {
    let body = chain_body();
    let k = 3;
    let s = Vector3::new(0.03, -0.02, 0.07);
    let m = so3::exp(&Vector3::new(0.2, 0.1, -0.3));
    let z = so3::exp(&Vector3::new(0.4, 0.5, 0.6));
    let h0 = body.world[k].transform_point(&s.into()).coords;
    let r0 = so3::minus(&z, &(body.world[k].rotation * m));
    let eps = 1e-6;
    for j in 0..4 {
        let ja = body.point_jacobian(j, &h0);
        let jr = so3::left_jacobian_inv(&r0) * body.rotation_jacobian(j, k, &m);
        for a in 0..3 {
            let mut d = Vector3::zeros();
            d[a] = eps;
            let mut b2 = body.clone();
            b2.bones[j].q = so3::plus(&b2.bones[j].q, &d);
            b2.forward();
            let h1 = b2.world[k].transform_point(&s.into()).coords;
            let num = (h1 - h0) / eps;
            assert!(
                (num - ja.column(a)).norm() < 1e-5,
                "point j={j} a={a}: {num} vs {}",
                ja.column(a)
            );
            // Residual r = Log(h⁻¹ z) decreases by the Jacobian: r(δ) ≈ r0 - J δ.
            let r1 = so3::minus(&z, &(b2.world[k].rotation * m));
            let numr = -(r1 - r0) / eps;
            assert!(
                (numr - jr.column(a)).norm() < 1e-5,
                "rot j={j} a={a}: {numr} vs {}",
                jr.column(a)
            );
        }
    }
}

#[test]
fn transition_jacobian_matches_numeric() {
    let w = Vector3::new(0.7, -1.2, 2.5);
    let dt = 0.02;
    let (f, q) = bone_transition(&w, dt, 3.0, 0.5);
    let q0 = so3::exp(&Vector3::new(0.1, 0.2, 0.3));
    let prop = |q: &UnitQuaternion<f64>, w: &Vector3<f64>| so3::plus(q, &(w * dt));
    let base = prop(&q0, &w);
    let eps = 1e-6;
    for a in 0..6 {
        let mut d = nalgebra::Vector6::zeros();
        d[a] = eps;
        let q1 = so3::plus(&q0, &d.fixed_rows::<3>(0).into_owned());
        let w1 = w + d.fixed_rows::<3>(3);
        let num = so3::minus(&prop(&q1, &w1), &base) / eps;
        let ana = f.fixed_view::<3, 6>(0, 0).column(a).into_owned();
        assert!((num - ana).norm() < 1e-5, "col {a}: {num} vs {ana}");
    }
    assert!(q.symmetric_eigenvalues().iter().all(|&e| e >= 0.0));
}

#[test]
fn updates_pull_the_chain_and_shrink_uncertainty() {
    let mut body = chain_body();
    let k = 3;
    let z = body.world[k].translation.vector + Vector3::new(0.02, 0.0, -0.01);
    let before: f64 = body.bones.iter().map(|b| b.cov.trace()).sum();
    let r = Matrix3::identity() * 1e-6;
    let out = body.update_point(k, &Vector3::zeros(), &z, &r, 4, f64::INFINITY, f64::INFINITY);
    assert!(matches!(out, filter::UpdateOutcome::Applied { .. }));
    assert!((body.world[k].translation.vector - z).norm() < 2e-3);
    let after: f64 = body.bones.iter().map(|b| b.cov.trace()).sum();
    assert!(after < before);
    // A far outlier is gated.
    let far = z + Vector3::new(5.0, 0.0, 0.0);
    let out = body.update_point(k, &Vector3::zeros(), &far, &r, 4, 16.27, f64::INFINITY);
    assert!(matches!(out, filter::UpdateOutcome::Gated { .. }));
    // Rotation update reaches the target rotation.
    let zr = body.world[k].rotation * so3::exp(&Vector3::new(0.05, 0.0, 0.0));
    body.update_rotation(
        k,
        &UnitQuaternion::identity(),
        &zr,
        &(Matrix3::identity() * 1e-8),
        1,
        None,
        f64::INFINITY,
    );
    assert!(so3::angle_between(&body.world[k].rotation, &zr) < 1e-3);
    let _ = Isometry3::<f64>::from_parts(Translation3::identity(), zr);
}

/// On kinect-skeleton the fused head and hands are the runtime's poses through device offsets
/// learned from the Kinect joints (within 15 mm of the true segments after 5 s), and the output
/// sets are active with the spec's flags. Oracle latency/identification/calibration.
#[test]
fn anchors_match_the_runtime_and_sets_are_active() {
    use crate::skeleton::joint_sets::{locate_body, locate_hand, JointSet};
    let sc = Scenario::load(&shared().join("scenarios/kinect-skeleton.toml")).unwrap();
    let sim = Arc::new(Simulation::new(&sc, sc.seed).unwrap());
    let mut checked = 0;
    let mut out = Vec::new();
    run_with_oracle(&sim, 10.0, |now, engine, sk| {
        for d in &sim.devices {
            let seg = match d.role {
                crate::stream::DeviceRole::Head => Segment::Head,
                crate::stream::DeviceRole::LeftHand => Segment::LeftHand,
                crate::stream::DeviceRole::RightHand => Segment::RightHand,
                _ => continue,
            };
            let runtime = engine.streams().get(d.stream).unwrap().latest.unwrap().value.as_pose();
            let j = sk.body(seg).unwrap();
            assert_eq!(j.source, JointSource::Runtime);
            assert!(j.tracked && j.valid);
            // The runtime pose through the offset learned from the Kinect joints puts the
            // fused head and hands on the true segments (the runtime is the precise truth the user
            // sees; the offset is what fusion adds).
            let truth = sim.motion.segment_pose(seg, now);
            let dev_in_joint = j.stage_from_joint.inverse() * runtime;
            assert!(dev_in_joint.translation.vector.norm() < 0.5);
            if now > 5.0 {
                let e = (j.stage_from_joint.translation.vector - truth.translation.vector).norm();
                assert!(e < 0.015, "{seg} at {now} s: {e}");
            }
            checked += 1;
        }
        assert!(locate_body(Some(sk), JointSet::MetaFullBody, &mut out));
        assert_eq!(out.len(), 84);
        assert!(out.iter().all(|l| l.orientation_valid && l.position_valid));
        let (active, hand) = locate_hand(Some(sk), Side::Left);
        assert!(active);
        // No finger source: valid, never tracked, from the controller.
        assert!(hand.iter().all(|l| l.position_valid && !l.position_tracked && l.radius > 0.0));
        assert!(hand.iter().all(|l| l.source == JointSource::Controller));
    });
    assert!(checked > 2000, "{checked}");
}

/// kinect-skeleton with the Kinect stopping at 20 s: the joints only it observed lose their
/// tracked flag (head and hands keep theirs, from the runtime), every joint stays valid, and the
/// output never jumps: every joint's frame-to-frame step follows either the true motion or its
/// own previous step within 20 mm (the filter's correction when the Kinect's samples end is
/// blended in; a joint that lost its only sensor coasts instead of following the truth), and
/// the step beyond the true motion alone stays bounded too (looser: it also holds the coasting).
#[test]
fn a_stopped_system_loses_tracked_and_stays_valid() {
    let path = shared().join("scenarios/kinect-skeleton.toml");
    let text = std::fs::read_to_string(&path).unwrap()
        + "\n[[systems.events]]\nat_s = 20.0\nstop = true\n";
    let sc = Scenario::parse(&text, &path).unwrap();
    let sim = Arc::new(Simulation::new(&sc, sc.seed).unwrap());
    let (mut engine, samples) = oracle_engine(&sim);
    let mut next = 0;
    type Frame = (Vec<Vector3<f64>>, Vec<Vector3<f64>>);
    let mut prev: Option<Frame> = None;
    let mut prev_step: Option<Vec<Vector3<f64>>> = None;
    let mut worst: f64 = 0.0;
    let mut worst_own: f64 = 0.0;
    for k in (18 * 90)..(23 * 90) {
        let now = crate::time::Timestamp::from_secs_f64(k as f64 / 90.0);
        while next < samples.len() && samples[next].sample.arrival <= now {
            let _ = engine.push(samples[next].sample);
            next += 1;
        }
        // Catch up from the start without scoring.
        if k == 18 * 90 {
            continue;
        }
        let snap = engine.step(now);
        let Some(sk) = &snap.skeleton else { continue };
        let t = now.as_secs_f64();
        let fused: Vec<_> = Segment::ALL
            .iter()
            .map(|s| sk.body(*s).unwrap().stage_from_joint.translation.vector)
            .collect();
        let truth: Vec<_> = Segment::ALL
            .iter()
            .map(|s| sim.motion.segment_pose(*s, t).translation.vector)
            .collect();
        if let Some((pf, pt)) = &prev {
            let step: Vec<_> = fused.iter().zip(pf).map(|(a, b)| a - b).collect();
            if (19.5..21.5).contains(&t) {
                for i in 0..fused.len() {
                    let beyond = (step[i] - (truth[i] - pt[i])).norm();
                    worst = worst.max(beyond);
                    // A jump is a step that follows neither the true motion nor the joint's own
                    // previous motion (a joint that lost its sensor coasts: that is no jump).
                    if let Some(ps) = &prev_step {
                        worst_own = worst_own.max(beyond.min((step[i] - ps[i]).norm()));
                    }
                }
            }
            prev_step = Some(step);
        }
        prev = Some((fused, truth));
        assert!(sk.joints.iter().all(|j| j.valid));
        if t > 20.6 {
            assert!(!sk.body(Segment::LeftLowerLeg).unwrap().tracked, "{t}");
            assert!(!sk.body(Segment::Hips).unwrap().tracked);
            assert!(sk.body(Segment::Head).unwrap().tracked);
            assert!(sk.body(Segment::LeftHand).unwrap().tracked);
        }
    }
    println!(
        "around the stop: largest jump {:.1} mm, largest step beyond the true motion {:.1} mm",
        worst_own * 1e3,
        worst * 1e3
    );
    assert!(worst_own < 0.02, "{worst_own}");
    assert!(worst < 0.1, "{worst}");
}

/// A scenario of the kinect-skeleton form with frequent dropouts (20 per minute per joint, 0.6 s
/// on average): the joints whose sensor is silent or just came back do not jump (the definition
/// of the stopped-system test: every step follows the true motion or the joint's own previous
/// step), a joint whose only sensor has been silent for longer than the tracked window is not
/// tracked, and every joint stays valid.
#[test]
fn dropouts_never_make_a_joint_jump() {
    let path = shared().join("scenarios/kinect-skeleton.toml");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("duration_s = 60.0", "duration_s = 25.0")
        .replace(
            "dropout = { rate_per_min = 3.0, mean_duration_s = 0.4 }",
            "dropout = { rate_per_min = 20.0, mean_duration_s = 0.6 }",
        );
    let sc = Scenario::parse(&text, &path).unwrap();
    let sim = Arc::new(Simulation::new(&sc, 7).unwrap());
    let (mut engine, samples) = oracle_engine(&sim);
    let kinect = &sim.systems[0];
    let gap_of = |seg: Segment, t: f64| {
        kinect
            .sensors
            .iter()
            .find(|s| {
                s.mounts.first().and_then(|m| crate::sim::segment_of_joint(&sim.motion, m.joint))
                    == Some(seg)
            })
            .and_then(|s| s.gaps.iter().find(|g| g.0 <= t && t < g.1).copied())
    };
    let mut next = 0;
    type Frame = (Vec<Vector3<f64>>, Vec<Vector3<f64>>);
    let mut prev: Option<Frame> = None;
    let mut prev_step: Option<Vec<Vector3<f64>>> = None;
    let (mut worst, mut worst_affected, mut untracked_checked) = (0.0f64, 0.0f64, 0);
    for k in 0..(25 * 90) {
        let now = crate::time::Timestamp::from_secs_f64(k as f64 / 90.0);
        while next < samples.len() && samples[next].sample.arrival <= now {
            let _ = engine.push(samples[next].sample);
            next += 1;
        }
        let snap = engine.step(now);
        let Some(sk) = &snap.skeleton else { continue };
        let t = now.as_secs_f64();
        assert!(sk.joints.iter().all(|j| j.valid));
        let fused: Vec<_> = Segment::ALL
            .iter()
            .map(|s| sk.body(*s).unwrap().stage_from_joint.translation.vector)
            .collect();
        let truth: Vec<_> = Segment::ALL
            .iter()
            .map(|s| sim.motion.segment_pose(*s, t).translation.vector)
            .collect();
        // The clip loops at 22.9 s (the truth teleports): stop before.
        if t > 5.0 && t < 22.5 {
            if let Some((pf, pt)) = &prev {
                let step: Vec<_> = fused.iter().zip(pf).map(|(a, b)| a - b).collect();
                if let Some(ps) = &prev_step {
                    for i in 0..step.len() {
                        let beyond = (step[i] - (truth[i] - pt[i])).norm();
                        let jump = beyond.min((step[i] - ps[i]).norm());
                        // Joints whose sensor is silent, or came back less than 1 s ago.
                        let affected = (0..=9).any(|d| {
                            gap_of(Segment::ALL[i], t - kinect.latency_s - 0.1 * d as f64).is_some()
                        });
                        if affected {
                            worst_affected = worst_affected.max(jump);
                        }
                        worst = worst.max(jump);
                    }
                }
                prev_step = Some(step);
            }
            // A segment seen only by a sensor silent for over 0.3 s (latency included) is not
            // tracked. Hands and head are the runtime's: always tracked.
            for s in [Segment::LeftLowerLeg, Segment::RightLowerArm, Segment::Hips] {
                let lat = kinect.latency_s;
                if let Some(g) = gap_of(s, t - lat) {
                    if t - lat - g.0 > 0.3 {
                        assert!(!sk.body(s).unwrap().tracked, "{s} at {t}");
                        untracked_checked += 1;
                    }
                }
            }
        }
        prev = Some((fused, truth));
    }
    println!(
        "largest jump of a joint in or just after a dropout: {:.1} mm; of any joint: {:.1} mm \
         ({untracked_checked} untracked checks)",
        worst_affected * 1e3,
        worst * 1e3
    );
    // The target: no jump over 20 mm. Measured 13.7 mm, and 16 mm for any joint (29 and 33 mm
    // before the blend's glide turned round gradually: a foot whose ankle is silent chased the
    // filter's swinging estimate and reversed at full speed in one frame).
    assert!(worst_affected < 0.02, "{worst_affected}");
    assert!(untracked_checked > 20, "{untracked_checked}");
}

/// A runtime with head and controllers only, and its own hand tracking for the left hand from
/// 1 s to 3 s whose fingers curl (each joint moved by its own offset, varying in time): the
/// fused left hand becomes the native joints (tracked where the runtime said so, source
/// NativeHand), then falls back to the relaxed controller-anchored model when the samples
/// stop, losing tracked; no joint ever steps more than 20 mm in one 90 Hz engine step while the
/// controller stands still. The right hand, without native data, stays the model throughout.
#[test]
fn a_native_hand_drives_the_fingers_and_falls_back_smoothly() {
    use crate::pipeline::{Engine, EngineConfig, Stages};
    use crate::stream::{HandJointSample, HandSample, Rejection, Sample, StreamInfo, StreamOrigin};
    use crate::time::Timestamp;
    let mut st = Stages::null();
    st.fusion = Box::new(SkeletonFusion::default());
    let mut engine = Engine::new(EngineConfig::default(), st);
    let devices = [
        (DeviceRole::Head, Vector3::new(0.0, 1.6, 0.0)),
        (DeviceRole::LeftHand, Vector3::new(0.25, 1.0, -0.3)),
        (DeviceRole::RightHand, Vector3::new(-0.25, 1.0, -0.3)),
    ];
    let ids: Vec<_> = devices
        .iter()
        .map(|(role, _)| {
            engine.register_stream(StreamInfo {
                name: role.name().into(),
                origin: StreamOrigin::Runtime { role: *role },
                kind: StreamKind::Pose,
            })
        })
        .collect();
    let left = |sk: &Skeleton| -> Vec<FusedJoint> {
        HandJoint::ALL.iter().map(|j| *sk.hand(Side::Left, *j).unwrap()).collect()
    };
    let curl = |t: f64, k: usize| {
        // Fully curled when the samples stop, so the fall-back has the most to cover.
        let c = 0.5 - 0.5 * (1.5 * std::f64::consts::PI * (t - 1.0)).cos();
        Vector3::new(0.0, -0.04 * c * k as f64 / 25.0, 0.015 + 0.03 * c * (k % 5) as f64 / 4.0)
    };
    let mut model: Option<Vec<FusedJoint>> = None;
    let mut prev: Option<Vec<FusedJoint>> = None;
    let (mut worst_step, mut checked_native, mut checked_back) = (0.0f64, 0, 0);
    for k in 0..(5 * 90) {
        let t = k as f64 / 90.0;
        let now = Timestamp::from_secs_f64(t);
        for (id, (_, p)) in ids.iter().zip(&devices) {
            let pose = Isometry3::from_parts((*p).into(), UnitQuaternion::identity());
            let value = Measurement::Pose { pose, cov: Measurement::pose_cov(0.001, 0.001) };
            let s = Sample { stream: *id, arrival: now, source_time: Some(now), value };
            engine.push(s).unwrap();
        }
        let native = model.as_ref().filter(|_| (1.0..3.0).contains(&t)).map(|m| {
            let joints = std::array::from_fn(|j| HandJointSample {
                stage_from_joint: Translation3::from(curl(t, j)) * m[j].stage_from_joint,
                radius: 0.01,
                valid: true,
                // The runtime says it did not see the little finger's tip.
                tracked: j != HandJoint::LittleTip.index(),
            });
            HandSample { side: Side::Left, time: now, arrival: now, joints }
        });
        if let Some(n) = &native {
            engine.push_hand(n).unwrap();
            let mut bad = *n;
            bad.joints[3].stage_from_joint.translation.vector.x = f64::NAN;
            assert_eq!(engine.push_hand(&bad), Err(Rejection::NonFinite));
        }
        let sk = engine.step(now).skeleton.clone().expect("a body from head and controllers");
        let hand = left(&sk);
        if t < 1.0 {
            assert!(hand.iter().all(|j| j.source == JointSource::Controller && !j.tracked));
            model = Some(hand.clone());
        } else if t < 1.15 {
            // Blending in: still the model's, never claimed as observed.
            assert!(hand.iter().all(|j| j.source == JointSource::Controller && !j.tracked), "{t}");
        }
        if let Some(p) = &prev {
            for (a, b) in hand.iter().zip(p) {
                let d = (a.stage_from_joint.translation.vector
                    - b.stage_from_joint.translation.vector)
                    .norm();
                worst_step = worst_step.max(d);
            }
        }
        if let (Some(n), true) = (&native, t > 1.5) {
            for (j, (f, s)) in hand.iter().zip(&n.joints).enumerate() {
                let e = (f.stage_from_joint.translation.vector
                    - s.stage_from_joint.translation.vector)
                    .norm();
                assert!(e < 1e-3, "joint {j} at {t}: {e}");
                assert_eq!(f.source, JointSource::NativeHand);
                assert_eq!(f.tracked, s.tracked, "joint {j}");
                assert!(f.valid && f.radius > 0.0);
            }
            checked_native += 1;
        }
        if t > 3.6 {
            for (f, m) in hand.iter().zip(model.as_ref().unwrap()) {
                let e = (f.stage_from_joint.translation.vector
                    - m.stage_from_joint.translation.vector)
                    .norm();
                assert!(e < 1e-3, "{t}: {e}");
                assert!(!f.tracked && f.source == JointSource::Controller);
            }
            checked_back += 1;
        }
        let right: Vec<_> =
            HandJoint::ALL.iter().map(|j| *sk.hand(Side::Right, *j).unwrap()).collect();
        assert!(right.iter().all(|j| j.source == JointSource::Controller && !j.tracked));
        prev = Some(hand);
    }
    println!("largest step of a left-hand joint: {:.1} mm", worst_step * 1e3);
    assert!(checked_native > 100 && checked_back > 100, "{checked_native} {checked_back}");
    assert!(worst_step < 0.02, "{worst_step}");
    assert!(engine.snapshot().stats.rejected_non_finite > 100);
}

/// An engine with oracle latency, identification and calibration and the real fusion stage,
/// registered for `sim`, and the samples `sim` generates.
fn oracle_engine(sim: &Arc<Simulation>) -> (crate::pipeline::Engine, Vec<crate::sim::SimSample>) {
    oracle_engine_with(sim, FusionConfig::default())
}

/// [`oracle_engine`] with a fusion configuration.
fn oracle_engine_with(
    sim: &Arc<Simulation>,
    config: FusionConfig,
) -> (crate::pipeline::Engine, Vec<crate::sim::SimSample>) {
    use crate::pipeline::{Engine, EngineConfig};
    let mut st = oracle_stages(sim.clone(), OracleErrors::default());
    st.fusion = Box::new(SkeletonFusion::new(config));
    let mut engine = Engine::new(EngineConfig::default(), st);
    sim.register(&mut engine);
    (engine, sim.generate())
}

/// Runs `sim` through oracle latency, identification and calibration and the real fusion stage
/// at 90 Hz for `duration_s`, calling `each` with every frame's time (s), the engine and the
/// skeleton.
fn run_with_oracle(
    sim: &Arc<Simulation>,
    duration_s: f64,
    each: impl FnMut(f64, &crate::pipeline::Engine, &Skeleton),
) {
    run_with_oracle_config(sim, duration_s, FusionConfig::default(), each)
}

/// [`run_with_oracle`] with a fusion configuration.
fn run_with_oracle_config(
    sim: &Arc<Simulation>,
    duration_s: f64,
    config: FusionConfig,
    mut each: impl FnMut(f64, &crate::pipeline::Engine, &Skeleton),
) {
    let (mut engine, samples) = oracle_engine_with(sim, config);
    let mut next = 0;
    for k in 0..(duration_s * 90.0) as usize {
        let now = crate::time::Timestamp::from_secs_f64(k as f64 / 90.0);
        while next < samples.len() && samples[next].sample.arrival <= now {
            let _ = engine.push(samples[next].sample);
            next += 1;
        }
        if let Some(sk) = engine.step(now).skeleton.clone() {
            each(now.as_secs_f64(), &engine, &sk);
        }
    }
}

/// An arm seen at both ends stays on the truth: on the demo scenario (a Kinect-class skeleton
/// that sees the chest, the elbows and the hands, but not the shoulders; controllers in the
/// hands) the fused elbows stay within a few centimetres of the true ones. The elbow's bone
/// used to be "learned" in the chest's frame across the moving shoulder joint, which put the
/// elbows 11-15 cm off.
#[test]
fn an_arm_seen_at_both_ends_fuses_near_the_truth() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tools/scenarios/demo.toml");
    let sc = Scenario::load(&path).unwrap();
    let sim = Arc::new(Simulation::new(&sc, sc.seed).unwrap());
    let elbows = [Segment::LeftLowerArm, Segment::RightLowerArm];
    let (mut sum, mut n) = ([0.0; 2], 0.0);
    run_with_oracle(&sim, 20.0, |t, _, sk| {
        if t < 8.0 {
            return;
        }
        for (e, s) in sum.iter_mut().zip(elbows) {
            let fused = sk.body(s).unwrap().stage_from_joint.translation.vector;
            *e += (fused - sim.motion.segment_pose(s, t).translation.vector).norm();
        }
        n += 1.0;
    });
    assert!(n > 900.0, "{n}");
    let mean = sum.map(|s| s / n);
    println!("mean elbow error: left {:.1} mm, right {:.1} mm", mean[0] * 1e3, mean[1] * 1e3);
    // The Kinect's own elbow samples are 15 mm noisy and 65 ms late (about 30 mm at the
    // present); the bug gave 110-145 mm.
    assert!(mean.iter().all(|&e| e < 0.07), "{mean:?}");
}

/// The runtime's own body tracking as a measurement source: on the demo scenario with its
/// external system stopped from the start (a headset and two controllers only, so without it
/// legs and torso are the template's guess), a simulated inside-out estimator (about 3 cm off, joints inferred
/// now and then) brings the fused body joints that no device anchors near the truth, far closer
/// than without it and within twice the estimator's own error; a gross outlier injected every
/// second (the hips 0.8 m off) is gated, and a segment the runtime never tracks stays untracked.
#[test]
fn a_native_body_is_fused_gated_and_its_untracked_joints_are_not() {
    use crate::sim::native_body::{NativeBodyNoise, NativeBodySim};
    use crate::stream::{BodyJointSample, BodySample};
    use crate::time::Timestamp;
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tools/scenarios/demo.toml");
    let text =
        std::fs::read_to_string(&path).unwrap() + "\n[[systems.events]]\nat_s = 0.0\nstop = true\n";
    let sc = Scenario::parse(&text, &path).unwrap();
    let anchored = [Segment::Head, Segment::LeftHand, Segment::RightHand];
    let scored: Vec<Segment> = Segment::ALL
        .into_iter()
        .filter(|s| !anchored.contains(s) && *s != Segment::LeftToes)
        .collect();
    let mut result = Vec::new();
    for seed in [1, 2] {
        let sim = Arc::new(Simulation::new(&sc, seed).unwrap());
        for with_native in [false, true] {
            let (mut engine, samples) = oracle_engine(&sim);
            let mut est = NativeBodySim::new(NativeBodyNoise::default(), seed);
            let mut poses = crate::motion::SegmentPoses::new();
            let (mut fused_err, mut native_err, mut n, mut worst_hips) = (0.0, 0.0, 0.0, 0.0f64);
            let mut toes_tracked = false;
            let mut next = 0;
            for k in 0..(20 * 90) {
                let now = Timestamp::from_secs_f64(k as f64 / 90.0);
                while next < samples.len() && samples[next].sample.arrival <= now {
                    let _ = engine.push(samples[next].sample);
                    next += 1;
                }
                let t = now.as_secs_f64();
                sim.motion.all_segment_poses(t, &mut poses);
                let e = est.estimate(poses.as_array(), t);
                if with_native {
                    let mut joints = std::array::from_fn(|i| {
                        Some(BodyJointSample {
                            stage_from_segment: e[i].stage_from_segment,
                            // The runtime never sees the left toes.
                            tracked: e[i].tracked && i != Segment::LeftToes.index(),
                        })
                    });
                    if k % 90 == 45 {
                        let hips = joints[Segment::Hips.index()].as_mut().unwrap();
                        hips.stage_from_segment.translation.vector.x += 0.8;
                        hips.tracked = true;
                    }
                    let b = BodySample { time: now, arrival: now, joints };
                    engine.push_body(&b).unwrap();
                }
                let Some(sk) = engine.step(now).skeleton.clone() else { continue };
                if t < 4.0 {
                    continue;
                }
                for s in &scored {
                    let truth = poses[*s].translation.vector;
                    fused_err +=
                        (sk.body(*s).unwrap().stage_from_joint.translation.vector - truth).norm();
                    native_err +=
                        (e[s.index()].stage_from_segment.translation.vector - truth).norm();
                    n += 1.0;
                }
                let hips = sk.body(Segment::Hips).unwrap().stage_from_joint.translation.vector;
                worst_hips =
                    worst_hips.max((hips - poses[Segment::Hips].translation.vector).norm());
                toes_tracked |= sk.body(Segment::LeftToes).unwrap().tracked;
                if with_native && t > 5.0 {
                    assert!(sk.body(Segment::Hips).unwrap().tracked, "{t}");
                }
            }
            assert!(n > 1000.0);
            // The snapshot's stats count the gated native joints: at least the 16 outliers
            // after 4 s (when the worst hips error below is bounded), none without a body.
            let gated = engine.snapshot().stats.native_body_gated;
            assert!(if with_native { gated >= 16 } else { gated == 0 }, "{with_native}: {gated}");
            result.push((seed, with_native, fused_err / n, native_err / n, worst_hips));
            assert!(!toes_tracked, "a joint the runtime never tracked is never tracked");
        }
    }
    for (seed, with, fused, native, hips) in &result {
        println!(
            "seed {seed}, native body {with}: fused body joints {:.1} mm (the estimator alone \
             {:.1} mm), worst hips {:.1} mm",
            fused * 1e3,
            native * 1e3,
            hips * 1e3
        );
    }
    for pair in result.chunks(2) {
        let ((_, _, without, _, _), (_, _, with, native, hips)) = (pair[0], pair[1]);
        assert!(with < 0.4 * without, "{with} vs {without}");
        // Measured 32 and 41 mm against the estimator's 26: the filter's template-shaped body,
        // its bounded-rate output blend and the anchors' pull cost some of its precision.
        assert!(with < 2.0 * native, "{with} vs the estimator's {native}");
        assert!(hips < 0.15, "the 0.8 m outliers were gated: worst hips {hips}");
    }
}

/// Arms that only their controllers see are placed by inverse kinematics ([`super::arm_ik`]):
/// on a clip none of the shared scenarios uses (hips and feet trackers, no arm sensor), the
/// fused elbows come far closer to the truth than the chain the controllers' position updates
/// leave behind, and the fused hands stay the runtime's poses.
#[test]
fn controller_only_arms_are_placed_by_inverse_kinematics() {
    let sc = body_trackers_scenario(
        "cmu_131_02.bvh",
        &[("0", "hips"), ("1", "left_foot"), ("2", "right_foot")],
    );
    let elbows = [Segment::LeftLowerArm, Segment::RightLowerArm];
    for seed in [1, 2] {
        let sim = Arc::new(Simulation::new(&sc, seed).unwrap());
        let mut mean = [[0.0; 2]; 2];
        for (ik, m) in mean.iter_mut().enumerate() {
            let config = FusionConfig { arm_ik: ik == 1, ..FusionConfig::default() };
            let (mut sum, mut n) = ([0.0; 2], 0.0);
            run_with_oracle_config(&sim, 30.0, config, |t, engine, sk| {
                if t < 8.0 {
                    return;
                }
                for (e, s) in sum.iter_mut().zip(elbows) {
                    let fused = sk.body(s).unwrap().stage_from_joint.translation.vector;
                    *e += (fused - sim.motion.segment_pose(s, t).translation.vector).norm();
                }
                for d in sim.devices.iter().filter(|d| d.role != crate::stream::DeviceRole::Head) {
                    let seg = if d.role == crate::stream::DeviceRole::LeftHand {
                        Segment::LeftHand
                    } else {
                        Segment::RightHand
                    };
                    let rt = engine.streams().get(d.stream).unwrap().latest.unwrap().value;
                    let j = sk.body(seg).unwrap();
                    assert_eq!(j.source, JointSource::Runtime);
                    let dev_in_joint = j.stage_from_joint.inverse() * rt.as_pose();
                    assert!(dev_in_joint.translation.vector.norm() < 0.5);
                }
                n += 1.0;
            });
            *m = sum.map(|s| s / n);
        }
        println!(
            "seed {seed}: elbows without IK {:.1} / {:.1} mm, with {:.1} / {:.1} mm",
            mean[0][0] * 1e3,
            mean[0][1] * 1e3,
            mean[1][0] * 1e3,
            mean[1][1] * 1e3
        );
        let [without, with] = mean.map(|m| m[0] + m[1]);
        assert!(with < 0.9 * without, "seed {seed}: {mean:?}");
        assert!(mean[1].iter().all(|&e| e < 0.15), "seed {seed}: {mean:?}");
    }
}

/// The fusion stage behind a lock, so a test can look inside it while the engine runs it.
struct SharedFusion(Arc<std::sync::Mutex<SkeletonFusion>>);

impl FusionStage for SharedFusion {
    fn step(
        &mut self,
        ctx: &StepContext<'_>,
        latency: &[LatencyEstimate],
        links: &[Link],
        calibrations: &[SystemCalibration],
    ) -> Option<Skeleton> {
        self.0.lock().unwrap().step(ctx, latency, links, calibrations)
    }
}

/// A linked tracker moved to another device follows its new link: on tracker-moved-and-decoys
/// the tracker taken off the left hand and strapped to the right hand at 20 s is, by the end,
/// a source on the right hand linked to the right controller, its offset learned there. It used
/// to keep its first source (the left hand, through the left controller) for good.
#[test]
fn a_moved_linked_tracker_follows_its_new_device() {
    use crate::pipeline::{Engine, EngineConfig};
    let sc = Scenario::load(&shared().join("scenarios/tracker-moved-and-decoys.toml")).unwrap();
    let sim = Arc::new(Simulation::new(&sc, sc.seed).unwrap());
    let fusion = Arc::new(std::sync::Mutex::new(SkeletonFusion::default()));
    let mut st = oracle_stages(sim.clone(), OracleErrors::default());
    st.fusion = Box::new(SharedFusion(fusion.clone()));
    let mut engine = Engine::new(EngineConfig::default(), st);
    sim.register(&mut engine);
    let samples = sim.generate();
    let sensor = sim.systems[0].sensors.iter().find(|s| s.name == "1").unwrap().stream;
    let device = |role| sim.devices.iter().find(|d| d.role == role).unwrap().stream;
    let source_at = |f: &SkeletonFusion| {
        let s = f.sources.get(&sensor).cloned().flatten().unwrap();
        (s.semantics, s.segment, s.device)
    };
    let mut next = 0;
    for k in 0..(30.0 * 90.0) as usize {
        let now = crate::time::Timestamp::from_secs_f64(k as f64 / 90.0);
        while next < samples.len() && samples[next].sample.arrival <= now {
            let _ = engine.push(samples[next].sample);
            next += 1;
        }
        engine.step(now);
        if k == 19 * 90 {
            let before = source_at(&fusion.lock().unwrap());
            let left = Some(device(crate::stream::DeviceRole::LeftHand));
            assert_eq!(before, (Semantics::LinkedTracker, Segment::LeftHand, left));
        }
    }
    let f = fusion.lock().unwrap();
    let right = Some(device(crate::stream::DeviceRole::RightHand));
    assert_eq!(source_at(&f), (Semantics::LinkedTracker, Segment::RightHand, right));
    assert!(f.sources[&sensor].as_ref().unwrap().offset.n >= 30.0);
}

/// A named 6DoF joint of system 0 on `segment`, as the stage registers one.
fn named_joint_source(segment: Segment) -> Source {
    Source::new(SystemId(0), segment, StreamKind::Pose, Semantics::NamedJoint)
}

/// Two streams naming the same segment: the one with the lowest stream id names it, whatever
/// order the streams were registered in (a hash map's order differs between map instances and
/// processes, and decided it before).
#[test]
fn the_lowest_stream_id_names_a_segment() {
    let named = |id: u32, segment: Segment| (StreamId(id), Some(named_joint_source(segment)));
    for order in [[7, 3, 12], [12, 7, 3], [3, 12, 7]] {
        for _ in 0..8 {
            let mut f = SkeletonFusion::default();
            for id in order {
                let (k, v) = named(id, if id == 12 { Segment::Chest } else { Segment::Hips });
                f.sources.insert(k, v);
            }
            let n = f.named_streams();
            assert_eq!(n[Segment::Hips.index()], Some(StreamId(3)), "{order:?}");
            assert_eq!(n[Segment::Chest.index()], Some(StreamId(12)));
            assert_eq!(n[Segment::Head.index()], None);
        }
    }
}

/// The head joint is placed from the headset's own frame (the eyes are fixed on the head),
/// whichever way the head is turned at the start and whichever way the headset's X axis points
/// (the user's left, or OpenXR's right: the headset frame turned by 180° about Y): with only a
/// headset and controllers, the fused head stays within the template's head offset error of the
/// truth and its rotation on the truth's. Before, the offset was taken in the body's heading at
/// the start, so a head turned then stayed turned (11° and 30 mm on a CMU clip).
#[test]
fn the_head_joint_is_placed_in_the_headsets_frame() {
    for yaw_deg in [0.0, 180.0] {
        let text = format!(
            r#"
name = "headset-only"
duration_s = 12.0
seed = 1
[motion]
source = "bvh"
path = "../data/motion/cmu_131_02.bvh"
units_to_m = 1.0
[runtime]
rate_hz = 90.0
position_noise_mm = 0.5
rotation_noise_deg = 0.1
[[runtime.devices]]
role = "head"
segment = "head"
offset = {{ translation = [0.0, 0.09, 0.11], rotation_deg = [0.0, {yaw_deg}, 0.0] }}
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
[[systems]]
name = "lighthouse"
kind = "trackers"
rate_hz = 120.0
latency_ms = 18.0
position_noise_mm = 0.3
rotation_noise_deg = 0.05
base = {{ random = true }}
[[systems.sensors]]
name = "0"
segment = "head"
offset = {{ translation = [0.0, 0.17, 0.02] }}
"#
        );
        let sc = Scenario::parse(&text, &shared().join("scenarios/x.toml")).unwrap();
        let sim = Arc::new(Simulation::new(&sc, 1).unwrap());
        let (mut pos, mut rot, mut n) = (0.0f64, 0.0f64, 0.0);
        run_with_oracle(&sim, 12.0, |t, _, sk| {
            let truth = sim.motion.segment_pose(Segment::Head, t);
            let head = sk.body(Segment::Head).unwrap().stage_from_joint;
            pos = pos.max((head.translation.vector - truth.translation.vector).norm());
            rot = rot.max((truth.rotation.inverse() * head.rotation).angle());
            n += 1.0;
        });
        assert!(n > 900.0, "{n}");
        // The template's offset, scaled to the user's eye height, is a few cm from this one.
        assert!(pos < 0.04, "yaw {yaw_deg}: {pos}");
        assert!(rot < 2f64.to_radians(), "yaw {yaw_deg}: {}", rot.to_degrees());
    }
}

/// A scenario of precise (Lighthouse-class) unnamed trackers on the hips and both feet, with a
/// headset and controllers, on `clip`: 120 Hz, 20 ms late.
fn body_trackers_scenario(clip: &str, sensors: &[(&str, &str)]) -> Scenario {
    body_trackers_scenario_at(clip, sensors, 120.0, 20.0)
}

/// [`body_trackers_scenario`] with the trackers at `rate_hz`, `latency_ms` late.
fn body_trackers_scenario_at(
    clip: &str,
    sensors: &[(&str, &str)],
    rate_hz: f64,
    latency_ms: f64,
) -> Scenario {
    let mut text = format!(
        r#"
name = "body-trackers"
duration_s = 30.0
seed = 1
[motion]
source = "bvh"
path = "../data/motion/{clip}"
units_to_m = 1.0
[runtime]
rate_hz = 90.0
position_noise_mm = 0.5
rotation_noise_deg = 0.1
[[runtime.devices]]
role = "head"
segment = "head"
offset = {{ translation = [0.0, 0.09, 0.11] }}
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
offset = {{ random_mm = 60.0, random_deg = 40.0 }}
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = {{ random_mm = 60.0, random_deg = 40.0 }}
"#
    );
    let offset = "{ random_mm = 40.0, random_deg = 90.0 }";
    let sensors: Vec<_> = sensors.iter().map(|&(n, s)| (n, s, offset)).collect();
    text += &lighthouse_system(rate_hz, latency_ms, &sensors);
    Scenario::parse(&text, &shared().join("scenarios/body-trackers.toml")).unwrap()
}

/// A Lighthouse-class tracker system (0.3 mm, 0.05°, jitter 0.5 ms, a random base) at
/// `rate_hz`, `latency_ms` late, as scenario text: `sensors` are (name, segment, offset table).
fn lighthouse_system(rate_hz: f64, latency_ms: f64, sensors: &[(&str, &str, &str)]) -> String {
    let mut text = format!(
        "[[systems]]\nname = \"lighthouse\"\nkind = \"trackers\"\nrate_hz = {rate_hz:.1}\n\
         latency_ms = {latency_ms:.1}\njitter_ms = 0.5\nposition_noise_mm = 0.3\n\
         rotation_noise_deg = 0.05\nbase = {{ random = true }}\n"
    );
    for (name, segment, offset) in sensors {
        text += &format!(
            "[[systems.sensors]]\nname = \"{name}\"\nsegment = \"{segment}\"\n\
             offset = {offset}\n"
        );
    }
    text
}

/// Foot trackers are output anchors: on a clip none of the shared scenarios uses, the fused
/// feet stay within the trackers' unknown offsets (≤ 40 mm) plus a little of the truth now,
/// although the trackers' samples are 20 ms late (they are extrapolated to the present; the
/// leg follows by inverse kinematics). Before, the foot came out of the filter's leg chain
/// through the output blend and trailed a stepping foot (lighthouse seed 1: 78 / 119 mm).
#[test]
fn foot_trackers_place_the_feet_at_the_present() {
    let sensors = [("0", "hips"), ("1", "left_foot"), ("2", "right_foot")];
    feet_within(&body_trackers_scenario("cmu_131_02.bvh", &sensors), 0.05);
}

/// The same at 60 Hz and 45 ms: the extrapolation the latency needs is not held against the
/// trackers (a flat 50 ms bound, the latency included, let the feet go most of the time: 93-110
/// mm on lighthouse at 60 Hz / 45 ms).
#[test]
fn foot_trackers_of_a_slower_later_system_place_the_feet_at_the_present() {
    let sensors = [("0", "hips"), ("1", "left_foot"), ("2", "right_foot")];
    feet_within(&body_trackers_scenario_at("cmu_131_02.bvh", &sensors, 60.0, 45.0), 0.06);
}

/// A clip's loop teleports the user (as a recentred space does): the body restarts where the
/// headset now is, and a foot tracker whose newest sample is from before the teleport is no
/// anchor until one from after it arrives. It had held its foot where the user had been, 2.5 m
/// from the body, for the frames of the system's latency, and the restarted legs laid out
/// towards it (lighthouse seed 1: feet 46 / 26 → 42 / 18 mm over the run).
#[test]
fn foot_trackers_stay_with_the_body_across_a_teleport() {
    let sensors = [("0", "hips"), ("1", "left_foot"), ("2", "right_foot")];
    let sc = body_trackers_scenario_at("cmu_131_02.bvh", &sensors, 60.0, 45.0);
    let sim = Arc::new(Simulation::new(&sc, 1).unwrap());
    let feet = [Segment::LeftFoot, Segment::RightFoot];
    let (mut worst, mut loops, mut last_head): (f64, usize, Option<Vector3<f64>>) = (0.0, 0, None);
    let mut since_loop = f64::INFINITY;
    run_with_oracle(&sim, 30.0, |t, _, sk| {
        let head = sim.motion.segment_pose(Segment::Head, t).translation.vector;
        if last_head.is_some_and(|h| (head - h).norm() > 0.4) {
            loops += 1;
            since_loop = 0.0;
        }
        last_head = Some(head);
        since_loop += 1.0 / 90.0;
        if t < 8.0 || since_loop > 0.2 {
            return;
        }
        for s in feet {
            let fused = sk.body(s).unwrap().stage_from_joint.translation.vector;
            worst = worst.max((fused - sim.motion.segment_pose(s, t).translation.vector).norm());
        }
    });
    println!("{loops} loops, worst foot within 0.2 s after one: {:.0} mm", worst * 1e3);
    assert!(loops >= 2, "{loops}");
    assert!(worst < 0.3, "{worst}");
}

/// More sensors make the body better: the kinect-skeleton scenario with a Lighthouse system
/// added (a tracker glued to the headset and one beside the left controller, which calibrate
/// it, and unnamed belt and foot trackers whose places on their segments are unknown) fuses at
/// least 2 mm better than the Kinect alone, with the whole pipeline. As precise points of their
/// segments the belt and foot trackers pulled the body off the Kinect's joints (49.3 / 50.2 mm
/// on seeds 1 and 2 against the Kinect's 45.6 / 45.3), and the anchored feet re-placed the
/// Kinect's knees by inverse kinematics (44.9 / 43.7 with the first fixed).
#[test]
fn trackers_added_to_a_skeleton_make_it_better() {
    use crate::pipeline::Stages;
    use crate::sim::NoHooks;
    let path = shared().join("scenarios/kinect-skeleton.toml");
    let kinect = std::fs::read_to_string(&path).unwrap();
    let lighthouse = "\n".to_string()
        + &lighthouse_system(
            120.0,
            18.0,
            &[
                (
                    "0",
                    "head",
                    "{ translation = [0.0, 0.17, 0.02], rotation_deg = [0.0, 90.0, 0.0] }",
                ),
                ("1", "left_hand", "{ random_mm = 60.0, random_deg = 90.0 }"),
                ("2", "hips", "{ random_mm = 80.0, random_deg = 90.0 }"),
                ("3", "left_foot", "{ random_mm = 50.0, random_deg = 90.0 }"),
                ("4", "right_foot", "{ random_mm = 50.0, random_deg = 90.0 }"),
            ],
        );
    let mean_error = |text: &str, seed: u64| {
        let sc = Scenario::parse(text, &path).unwrap();
        let report = Simulation::new(&sc, seed).unwrap().run(Stages::standard(), &mut NoHooks);
        report.fusion.mean_error_mm.unwrap()
    };
    for seed in [1, 2] {
        let alone = mean_error(&kinect, seed);
        let with = mean_error(&(kinect.clone() + &lighthouse), seed);
        println!("seed {seed}: Kinect alone {alone:.1} mm, with the trackers {with:.1} mm");
        assert!(with < alone - 2.0, "seed {seed}: {with} against {alone}");
    }
}

/// Asserts that `sc`'s fused feet are within `bound` (m, mean from 8 s) of the truth on seeds
/// 1 and 2 (oracle latency, identification and calibration).
fn feet_within(sc: &Scenario, bound: f64) {
    for seed in [1, 2] {
        let sim = Arc::new(Simulation::new(sc, seed).unwrap());
        let feet = [Segment::LeftFoot, Segment::RightFoot];
        let (mut sum, mut n) = ([0.0; 2], 0.0);
        run_with_oracle(&sim, 30.0, |t, _, sk| {
            if t < 8.0 {
                return;
            }
            for (e, s) in sum.iter_mut().zip(feet) {
                let fused = sk.body(s).unwrap().stage_from_joint.translation.vector;
                *e += (fused - sim.motion.segment_pose(s, t).translation.vector).norm();
            }
            n += 1.0;
        });
        let mean = sum.map(|s| s / n);
        println!("seed {seed}: feet {:.1} / {:.1} mm", mean[0] * 1e3, mean[1] * 1e3);
        assert!(mean.iter().all(|&e| e < bound), "seed {seed}: {mean:?}");
    }
}

/// The mean distance (m) of each of `segments`' fused joints from the truth over a 30 s oracle
/// run with `config`, from 10 s on (after the learning has had its data).
fn mean_joint_errors_after_10_s<const N: usize>(
    sim: &Arc<Simulation>,
    config: FusionConfig,
    segments: [Segment; N],
) -> [f64; N] {
    let (errors, n) = mean_joint_errors(sim, (10.0, 30.0), config, segments);
    assert!(n > 1700.0, "{n}");
    errors
}

/// Runs `sim` from 10 s on with an option on and off (`config(on)`) and asserts that it helps
/// on `segments`' joints: their mean error under `mean_factor` times the one without it, and no
/// joint's above `each_factor` times its own without it. `what` names the joints.
fn assert_option_helps<const N: usize>(
    sim: &Arc<Simulation>,
    what: &str,
    segments: [Segment; N],
    config: impl Fn(bool) -> FusionConfig,
    (mean_factor, each_factor): (f64, f64),
) {
    let (with, without) = (
        mean_joint_errors_after_10_s(sim, config(true), segments),
        mean_joint_errors_after_10_s(sim, config(false), segments),
    );
    println!("mean {what} error (m): with {with:.3?}, without {without:.3?}");
    let mean = |e: [f64; N]| e.iter().sum::<f64>() / N as f64;
    assert!(mean(with) < mean_factor * mean(without), "with {with:?}, without {without:?}");
    for (w, o) in with.iter().zip(&without) {
        assert!(*w < each_factor * o, "with {with:?}, without {without:?}");
    }
}

/// The mean distance (m) of each of `segments`' fused joints from the truth over an oracle run
/// with `config` to `to_s`, scored from `from_s` on, and the number of frames scored.
fn mean_joint_errors<const N: usize>(
    sim: &Arc<Simulation>,
    (from_s, to_s): (f64, f64),
    config: FusionConfig,
    segments: [Segment; N],
) -> ([f64; N], f64) {
    let (mut sum, mut n) = ([0.0; N], 0.0);
    run_with_oracle_config(sim, to_s, config, |t, _, sk| {
        if t < from_s {
            return;
        }
        for (e, s) in sum.iter_mut().zip(segments) {
            let fused = sk.body(s).unwrap().stage_from_joint.translation.vector;
            *e += (fused - sim.motion.segment_pose(s, t).translation.vector).norm();
        }
        n += 1.0;
    });
    (sum.map(|s| s / n), n)
}

/// An orientation-only suit (IMUs on the torso, legs and upper arms, each strapped on at a
/// random angle; no forearm sensor) with a headset and controllers, on a real walk whose start
/// pose has the arms neither hanging nor still: the elbows laid out from the start pose were
/// up to 20 cm off for good; learned from the controllers' reach ([`super::arm_reach`]) the
/// badly laid-out elbow comes close (seed 3: left 218 → 56 mm) and a roughly right one stays
/// about where it was (right 113 → 118 mm).
/// An IMU suit (headset, controllers, ten orientation sensors with 20° random mounts, as the
/// shared imu-suit scenario) on BVH clip `clip`, `seconds` long.
fn imu_suit_on(
    clip: &str,
    seconds: f64,
    seed: u64,
    (hand_mm, hand_deg): (f64, f64),
    latency_ms: f64,
) -> Arc<Simulation> {
    let mut text = format!(
        r#"
name = "imu-suit-test"
duration_s = {seconds}
seed = {seed}
[motion]
source = "bvh"
path = "data/motion/{clip}.bvh"
units_to_m = 1.0
[runtime]
rate_hz = 90.0
position_noise_mm = 0.5
rotation_noise_deg = 0.1
[[runtime.devices]]
role = "head"
segment = "head"
offset = {{ translation = [0.0, 0.09, 0.11], rotation_deg = [0.0, 0.0, 0.0] }}
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
offset = {{ random_mm = {hand_mm}, random_deg = {hand_deg} }}
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = {{ random_mm = {hand_mm}, random_deg = {hand_deg} }}
[[systems]]
name = "suit"
kind = "orientations"
rate_hz = 100.0
latency_ms = {latency_ms}
rotation_noise_deg = 1.0
drift_deg_per_min = 1.0
base = {{ random = true }}
"#
    );
    for seg in [
        "chest",
        "hips",
        "left_upper_leg",
        "left_lower_leg",
        "left_foot",
        "right_upper_leg",
        "right_lower_leg",
        "right_foot",
        "left_upper_arm",
        "right_upper_arm",
    ] {
        text += &format!(
            "[[systems.sensors]]\nname = \"{seg}\"\nsegment = \"{seg}\"\noffset = {{ random_deg = 20.0 }}\n"
        );
    }
    let path = shared().join("scenario-in-test.toml");
    let sc = Scenario::parse(&text, &path).unwrap();
    Arc::new(Simulation::new(&sc, sc.seed).unwrap())
}

/// cmu_131_02 starts with both knees bent ~29° (the straightest they get: ~12° left, ~23°
/// right): laid out as straight legs from the start, knees and ankles stay off; the knee's
/// hinge, learned from the thigh and shin sensors, corrects the layout by the start's bend
/// above the straightest knee seen (a lower bound of the true bend, so never too far).
#[test]
fn an_imu_suit_corrects_a_bent_knee_start_from_the_knee_hinge() {
    let sim = imu_suit_on("cmu_131_02", 30.0, 3, (60.0, 40.0), 12.0);
    let joints =
        [Segment::LeftLowerLeg, Segment::LeftFoot, Segment::RightLowerLeg, Segment::RightFoot];
    // The hinge alone: the learned torso length ([`super::body_size`]) moves the hip joints,
    // and with them every leg joint, the same way with and without it.
    let config =
        |learn_knees| FusionConfig { learn_knees, learn_body_size: false, ..Default::default() };
    assert_option_helps(&sim, "knee/ankle (with the hinge)", joints, config, (0.92, 1.05));
}

#[test]
fn an_imu_suit_learns_its_elbows_from_the_controllers() {
    let sim = imu_suit_on("cmu_131_01", 30.0, 3, (40.0, 30.0), 10.0);
    let elbows = [Segment::LeftLowerArm, Segment::RightLowerArm];
    // With the controllers swinging the upper arms and clavicles, as this was measured: the
    // learning alone. With the default anchor that leaves an IMU's upper arm alone
    // (`imu_arm_anchor`) the laid-out elbows are better to begin with (here left 179, right
    // 64 mm) and learning gives left 75, right 84 mm; over four clips, seeds 1-6, learning
    // still helps there (e.g. cmu_131_03 86.5 -> 84.3 mm).
    let config = |learn_elbows| FusionConfig {
        learn_elbows,
        imu_arm_anchor: false,
        ..FusionConfig::default()
    };
    assert_option_helps(&sim, "elbow (learned)", elbows, config, (0.75, 1.2));
}

#[test]
fn an_imu_suit_bends_its_neck_with_the_head() {
    // cmu_131_02 looks down ~50° on its chest from 2.3 s to 8.5 s of every 10.4 s loop; a neck
    // kept at its start rotation leaves the torso, hung from the headset, a neck's bend behind.
    let sim = imu_suit_on("cmu_131_02", 30.0, 3, (60.0, 40.0), 12.0);
    let joints = [Segment::Hips, Segment::Chest, Segment::UpperChest, Segment::Neck];
    let config = |neck_share| FusionConfig { neck_share, ..FusionConfig::default() };
    assert_option_helps(
        &sim,
        "hips/chest/upper chest/neck (neck bent)",
        joints,
        config,
        (0.85, 1.05),
    );
}

#[test]
fn an_imu_suits_controllers_leave_the_upper_arms_to_their_imus() {
    // A controller the model arm does not reach exactly (bone lengths, the controller's offset
    // on the hand) swung the measured upper arm and the clavicle to close the gap.
    let sim = imu_suit_on("cmu_131_02", 30.0, 3, (60.0, 40.0), 12.0);
    let joints = [
        Segment::LeftUpperArm,
        Segment::RightUpperArm,
        Segment::LeftLowerArm,
        Segment::RightLowerArm,
    ];
    let config = |imu_arm_anchor| FusionConfig { imu_arm_anchor, ..FusionConfig::default() };
    assert_option_helps(&sim, "shoulder/elbow joint (arms kept)", joints, config, (0.85, 1.1));
}

#[test]
fn an_imu_suit_learns_a_short_torso_from_the_head_over_its_planted_feet() {
    // cmu_131_02's subject: head-to-hips 0.38 m against the template's 0.48-0.50 m, so the
    // template's hips and hip joints sit 7-12 cm low. The answer needs ~300 stance rows (10-20
    // s of walking), so the errors are taken over 30-60 s.
    let sim = imu_suit_on("cmu_131_02", 60.0, 3, (60.0, 40.0), 12.0);
    let joints = [Segment::Hips, Segment::Spine, Segment::LeftUpperLeg, Segment::RightUpperLeg];
    let run = |learn_body_size: bool| {
        let config = FusionConfig { learn_body_size, ..FusionConfig::default() };
        let (errors, n) = mean_joint_errors(&sim, (30.0, 60.0), config, joints);
        assert!(n > 2000.0, "{n}");
        errors
    };
    let (learned, template) = (run(true), run(false));
    println!("mean hips/spine/hip joint error (m): learned {learned:.3?}, template {template:.3?}");
    let mean = |e: [f64; 4]| e.iter().sum::<f64>() / 4.0;
    assert!(mean(learned) < 0.9 * mean(template), "learned {learned:?}, template {template:?}");
    assert!(learned[0] < template[0], "learned {learned:?}, template {template:?}");
}

/// A 15 Hz skeleton on a clip that loops (cmu_01_01 ends at 22.9 s and the user is back at its
/// start, 3 m away, so the body restarts): samples still true before the teleport, but stamped
/// within the timing's error after the restart, were fused into the body just laid out and
/// dragged it 0.4-0.7 m towards where the user had been, for the rest of the run (seed 2: 376
/// mm over the run, 60-75 cm after 23 s). With them held back the run is like any other.
#[test]
fn a_restart_after_a_teleport_takes_no_sample_from_before_it() {
    use crate::pipeline::Stages;
    use crate::sim::NoHooks;
    let path = shared().join("scenarios/kinect-skeleton.toml");
    let text = std::fs::read_to_string(&path).unwrap().replace("rate_hz = 30.0", "rate_hz = 15.0");
    assert!(text.contains("rate_hz = 15.0"));
    let sc = Scenario::parse(&text, &path).unwrap();
    let report = Simulation::new(&sc, 2).unwrap().run(Stages::standard(), &mut NoHooks);
    let mean = report.fusion.mean_error_mm.unwrap();
    assert!(mean < 120.0, "fused mean {mean} mm");
}

/// A joint the gate keeps refusing while its system is sound is trusted past the gate until
/// most of its samples pass again; an unsound system's joint never is.
#[test]
fn a_joint_refused_for_long_by_a_sound_system_is_trusted_until_it_fits() {
    let mut s = named_joint_source(Segment::LeftLowerArm);
    // Occasional outliers: never trusted.
    for k in 0..200 {
        note_gate(&mut s, k % 4 == 0, true);
        assert!(!s.trusted, "sample {k}: rate {}", s.gated_rate);
    }
    // Refused on and on: trusted once most of the recent samples were refused.
    let mut n = 0;
    while !s.trusted {
        note_gate(&mut s, true, true);
        n += 1;
        assert!(n < 40, "never trusted");
    }
    assert!(n > 5, "trusted after {n} refusals");
    // Passing again (it is trusted past the gate): trusted until the share falls low.
    let mut m = 0;
    while s.trusted {
        note_gate(&mut s, false, true);
        m += 1;
        assert!(m < 40, "trusted for ever");
    }
    assert!(m > 5 && s.gated_rate < TRUST_GATED_RATE.1, "{m} {}", s.gated_rate);
    // A system that is not sound: refusals do not make it trusted.
    for _ in 0..100 {
        note_gate(&mut s, true, false);
    }
    assert!(!s.trusted);
}

/// A bone sample no person has (a glitch, or a lookup that went wrong: a 60 Hz skeleton's knee
/// came 66 km from its hip once) does not reach the learned bone.
#[test]
fn an_impossible_bone_sample_is_not_learned() {
    let mut f = SkeletonFusion::default();
    let k = Segment::LeftLowerLeg.index();
    f.learn_bone(k, Segment::LeftUpperLeg, Vector3::new(0.0, -0.4, 0.0));
    f.learn_bone(k, Segment::LeftUpperLeg, Vector3::new(53306.7, -36298.2, 15505.8));
    f.learn_bone(k, Segment::LeftUpperLeg, Vector3::new(f64::NAN, 0.0, 0.0));
    let (a, v, n) = f.bone_learn[k].unwrap();
    assert_eq!((a, n), (Segment::LeftUpperLeg.index(), 1.0));
    assert_eq!(v, Vector3::new(0.0, -0.4, 0.0));
}
