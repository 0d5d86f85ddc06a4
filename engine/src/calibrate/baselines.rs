//! Baselines, implemented from their published descriptions, to benchmark our solver against on
//! the same samples (`xrfusion calibration-bench`):
//!
//! - [`thesis_batch`]: the thesis's calibrator (`shared/reference/spooky.md` §5): a 7.5 cm
//!   novelty filter per sensor, independent batches of 100 samples, Shah per node (link) with a
//!   quality `1/(1+e²)` from the mean Frobenius error, nodes merged by quality-weighted
//!   averaging, the UNCALIBRATED → REFINING → CALIBRATED machine on quality thresholds (OLD:
//!   0.5 → 0.9, gain 0.01), weights growing with the sample count, the answer frozen once
//!   calibrated, and the exponentially filtered fault check (5° / 0.1 m) that resets to identity.
//!   Position-only nodes are pooled into one Arun point-set registration (lever arms absorbed).
//! - [`space_calibrator`]: OpenVR-SpaceCalibrator's two-phase method (`algorithms.md` §1.6):
//!   Kabsch on the world-frame rotation axes of sample pairs whose relative rotation exceeds
//!   0.4 rad on both sides (with the original's centroid subtraction), then translation by least
//!   squares from pairs, written once with the reference's and once with the target's rotations.
//!   All links' pairs are pooled (the original calibrates one device pair).
//! - [`ours_batch`]: our solver on the same set: Shah start, then robust joint Gauss-Newton.
//!
//! Frames as in [`super::solve`]: pairs `(A = stage_from_device, B = ext_from_sensor)`; every
//! method returns `Y = stage_from_ext`. Pairs must be in time order.

use nalgebra::{Isometry3, Matrix3, Matrix4, Translation3, UnitQuaternion, Vector3};

use super::solve::{self, Pair, SolveOptions};
use crate::math::so3;
use crate::stream::StreamKind;

/// Our method on a fixed set of pairs: Shah start, robust joint refinement, then the timing
/// noise fitted from the residuals and one more refinement with it in the noise model.
pub fn ours_batch(kinds: &[StreamKind], pairs: &[Pair]) -> Option<Isometry3<f64>> {
    let (y0, x0) = solve::initial_guess(kinds, pairs)?;
    let priors = vec![None; kinds.len()];
    let opts = SolveOptions::default();
    let first = solve::refine(kinds, pairs, &y0, &x0, &priors, &opts)?;
    let tau2 = solve::fit_timing_noise(kinds, &first.y, &first.x, pairs);
    if tau2 <= 0.0 {
        return Some(first.y);
    }
    let timed = solve::with_timing_noise(pairs, tau2);
    Some(solve::refine(kinds, &timed, &first.y, &first.x, &priors, &opts).map_or(first.y, |s| s.y))
}

/// Weighted average of poses: rotation by the principal eigenvector of `Σ wᵢ² qᵢqᵢᵀ` (Markley),
/// translation by the weighted mean (as the thesis's code does).
fn average(items: &[(Isometry3<f64>, f64)]) -> Isometry3<f64> {
    let mut m = Matrix4::zeros();
    let mut t = Vector3::zeros();
    let mut ws = 0.0;
    for (p, w) in items {
        let q = p.rotation.coords;
        m += q * q.transpose() * (w * w);
        t += p.translation.vector * *w;
        ws += w;
    }
    let eig = m.symmetric_eigen();
    let i = eig.eigenvalues.imax();
    let q = eig.eigenvectors.column(i).into_owned();
    let rot = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2]));
    Isometry3::from_parts(Translation3::from(t / ws.max(1e-30)), rot)
}

fn frobenius(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.to_homogeneous() - b.to_homogeneous()).norm()
}

/// One batch: per node Shah (pose) or pooled Arun (positions); the thesis's error and quality.
fn thesis_solve(kinds: &[StreamKind], batch: &[Pair]) -> Option<(Isometry3<f64>, f64)> {
    let mut nodes = Vec::new();
    let mut per_node = Vec::new();
    for (l, kind) in kinds.iter().enumerate() {
        let v: Vec<_> = batch.iter().filter(|p| p.link == l).map(|p| (p.a, p.b)).collect();
        if *kind == StreamKind::Pose && v.len() >= 4 {
            if let Some((y, x, _)) = solve::shah(&v) {
                let e = v.iter().map(|(a, b)| frobenius(&(a * x), &(y * b))).sum::<f64>()
                    / v.len() as f64;
                nodes.push((y, 1.0 / (1.0 + e * e)));
                per_node.push((v, x));
            }
        }
    }
    if !nodes.is_empty() {
        let y = average(&nodes);
        let e = per_node
            .iter()
            .map(|(v, x)| {
                v.iter().map(|(a, b)| frobenius(&(a * x), &(y * b))).sum::<f64>() / v.len() as f64
            })
            .sum::<f64>()
            / per_node.len() as f64;
        return Some((y, 1.0 / (1.0 + e * e)));
    }
    // Position nodes: one point cloud, Arun; error ‖[R|t]Ã − B̃‖_F / N, quality scale 0.05.
    let a: Vec<_> = batch.iter().map(|p| p.a.translation.vector).collect();
    let b: Vec<_> = batch.iter().map(|p| p.b.translation.vector).collect();
    let y = solve::kabsch(&a, &b)?;
    let n = a.len() as f64;
    let e = a
        .iter()
        .zip(&b)
        .map(|(p, q)| (y * nalgebra::Point3::from(*q) - nalgebra::Point3::from(*p)).norm_squared())
        .sum::<f64>()
        .sqrt()
        / n;
    Some((y, 1.0 / (1.0 + (e / 0.05).powi(2))))
}

/// The thesis's calibrator run over the pairs in order; returns its answer at the end (identity
/// while uncalibrated, as the thesis serves) and whether it reached CALIBRATED.
pub fn thesis_batch(kinds: &[StreamKind], pairs: &[Pair]) -> (Isometry3<f64>, bool) {
    const DIFF: f64 = 0.075;
    const BATCH: usize = 100;
    const Q_INIT: f64 = 0.5;
    const Q_GAIN: f64 = 0.01;
    const Q_SETTLE: f64 = 0.90;
    #[derive(PartialEq)]
    enum St {
        Uncal,
        Refining,
        Cal,
    }
    let mut last: Vec<Option<(Vector3<f64>, Vector3<f64>)>> = vec![None; kinds.len()];
    let mut batch = Vec::new();
    let mut st = St::Uncal;
    let mut t = Isometry3::identity();
    let (mut q, mut e_w) = (0.0, 0.0);
    let mut relevance = Isometry3::identity();
    for p in pairs {
        // Novelty filter on both systems' sensor positions against the last kept sample.
        let (pa, pb) = (p.a.translation.vector, p.b.translation.vector);
        let keep =
            last[p.link].is_none_or(|(la, lb)| (pa - la).norm() > DIFF && (pb - lb).norm() > DIFF);
        if !keep {
            continue;
        }
        last[p.link] = Some((pa, pb));
        batch.push(*p);
        if batch.len() <= BATCH {
            continue;
        }
        let solved = thesis_solve(kinds, &batch);
        let n = batch.len() as f64;
        batch.clear();
        let Some((t_new, q_new)) = solved else { continue };
        match st {
            St::Uncal => {
                if q_new > Q_INIT {
                    st = St::Refining;
                    t = t_new;
                    q = q_new;
                    e_w = n;
                } else {
                    t = Isometry3::identity();
                    q = 0.0;
                }
            }
            St::Refining => {
                let merged = average(&[(t, e_w), (t_new, n)]);
                let q_m = (q * e_w + q_new * n) / (e_w + n);
                e_w += n;
                let gain = q_m - q;
                t = merged;
                if gain > Q_GAIN {
                    q = q_m;
                } else if q_m > Q_SETTLE {
                    q = q_m;
                    st = St::Cal;
                } else {
                    st = St::Uncal;
                    t = Isometry3::identity();
                    q = 0.0;
                    e_w = 0.0;
                }
            }
            St::Cal => {
                // Frozen; the filtered difference resets everything past 5° / 0.1 m.
                let e = t_new.inverse() * t;
                let toward_identity =
                    crate::math::slerp_pose(&relevance, &Isometry3::identity(), 0.10);
                relevance = crate::math::slerp_pose(&toward_identity, &e, 0.25);
                if relevance.rotation.angle() > 5f64.to_radians()
                    || relevance.translation.vector.norm() > 0.10
                {
                    st = St::Uncal;
                    t = Isometry3::identity();
                    q = 0.0;
                    e_w = 0.0;
                    relevance = Isometry3::identity();
                }
            }
        }
    }
    (t, st == St::Cal)
}

/// The un-normalised rotation axis of a rotation matrix (its skew part, `sin θ · axis`).
fn skew_axis(r: &Matrix3<f64>) -> Vector3<f64> {
    so3::vee(r)
}

/// OpenVR-SpaceCalibrator's two-phase method.
pub fn space_calibrator(pairs: &[Pair], links: usize) -> Option<Isometry3<f64>> {
    // Phase 1: rotation from paired world-frame delta axes.
    let mut ref_axes = Vec::new();
    let mut tgt_axes = Vec::new();
    for l in 0..links {
        let ps: Vec<&Pair> = pairs.iter().filter(|p| p.link == l).collect();
        for i in 0..ps.len() {
            for j in 0..i {
                let dr = (ps[i].a.rotation * ps[j].a.rotation.inverse())
                    .to_rotation_matrix()
                    .into_inner();
                let dt = (ps[i].b.rotation * ps[j].b.rotation.inverse())
                    .to_rotation_matrix()
                    .into_inner();
                let (ar, at) = (skew_axis(&dr), skew_axis(&dt));
                let ang_r = so3::angle(&UnitQuaternion::from_matrix(&dr));
                let ang_t = so3::angle(&UnitQuaternion::from_matrix(&dt));
                if ang_r > 0.4 && ang_t > 0.4 && ar.norm() > 0.01 && at.norm() > 0.01 {
                    ref_axes.push(ar.normalize());
                    tgt_axes.push(at.normalize());
                }
            }
        }
    }
    if ref_axes.len() < 3 {
        return None;
    }
    // Kabsch with the original's centroid subtraction (not right for directions, but published).
    let ry = solve::kabsch(&ref_axes, &tgt_axes)?.rotation;
    // Phase 2: translation. The target's offset in the reference frame is constant:
    // Q_j(t_Aj − R_Y t_Bj) − Q_i(t_Ai − R_Y t_Bi) = (Q_j − Q_i)·t_Y, with Q = R_Aᵀ, and again with
    // Q = (R_Y R_B)ᵀ for the reference's offset in the target frame.
    let mut h = Matrix3::zeros();
    let mut g = Vector3::zeros();
    for l in 0..links {
        let ps: Vec<&Pair> = pairs.iter().filter(|p| p.link == l).collect();
        for i in 0..ps.len() {
            for j in 0..i {
                let (pi, pj) = (ps[i], ps[j]);
                let di = pi.a.translation.vector - ry * pi.b.translation.vector;
                let dj = pj.a.translation.vector - ry * pj.b.translation.vector;
                for (qi, qj) in [
                    (pi.a.rotation.inverse(), pj.a.rotation.inverse()),
                    ((ry * pi.b.rotation).inverse(), (ry * pj.b.rotation).inverse()),
                ] {
                    let (mi, mj) = (
                        qi.to_rotation_matrix().into_inner(),
                        qj.to_rotation_matrix().into_inner(),
                    );
                    let m = mj - mi;
                    let rhs = mj * dj - mi * di;
                    h += m.transpose() * m;
                    g += m.transpose() * rhs;
                }
            }
        }
    }
    let t = h.try_inverse()? * g;
    Some(Isometry3::from_parts(Translation3::from(t), ry))
}
