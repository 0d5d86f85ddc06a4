//! Calibration tests: solvers against synthetic truth (analytic Jacobians checked numerically),
//! and the stage on the shared scenarios with the oracle latency and identification stages.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::solve::{self, Pair};
use super::*;
use crate::eval::Report;
use crate::math::{random_rotation_up_to, random_unit_vector, se3, so3};
use crate::pipeline::NullStage;
use crate::scenario::Scenario;
use crate::sim::{oracle_stages, NoHooks, OracleErrors, Simulation};

pub(crate) fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/scenarios")
}

pub(crate) fn run_with(sim: Arc<Simulation>, cal: Calibrator) -> Report {
    let mut st = oracle_stages(sim.clone(), OracleErrors::default());
    st.calibration = Box::new(cal);
    st.fusion = Box::new(NullStage);
    sim.run(st, &mut NoHooks)
}

pub(crate) fn load(name: &str, seed: u64) -> Arc<Simulation> {
    let sc = Scenario::load(&shared().join(name)).expect("scenario");
    Arc::new(Simulation::new(&sc, seed).expect("sim"))
}

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn random_pose(r: &mut ChaCha8Rng, t: f64, deg: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(random_unit_vector(r) * t * r.gen::<f64>()),
        random_rotation_up_to(r, deg.to_radians()),
    )
}

fn noisy(p: &Isometry3<f64>, r: &mut ChaCha8Rng, sp: f64, sr: f64) -> Isometry3<f64> {
    let n = rand_distr::Normal::new(0.0, 1.0).unwrap();
    let mut d = Vector6::zeros();
    for i in 0..3 {
        d[i] = sp * r.sample::<f64, _>(n);
        d[3 + i] = sr * r.sample::<f64, _>(n);
    }
    // Noise as the measurement covariance says: right perturbation, translation in the parent.
    let mut q = *p;
    q.translation.vector += Vector3::new(d[0], d[1], d[2]);
    q.rotation *= so3::exp(&Vector3::new(d[3], d[4], d[5]));
    q
}

fn cov(sp: f64, sr: f64) -> Matrix6<f64> {
    crate::stream::Measurement::pose_cov(sp, sr)
}

/// Synthetic AX=YB pairs: `links` links, device poses spread over ±90° about every axis and a
/// 1 m volume. Returns (pairs, true Y, true Xs).
fn synthetic(
    seed: u64,
    kinds: &[StreamKind],
    n: usize,
    noise_a: (f64, f64),
    noise_b: (f64, f64),
) -> (Vec<Pair>, Isometry3<f64>, Vec<Isometry3<f64>>) {
    let mut r = rng(seed);
    let y = random_pose(&mut r, 3.0, 180.0);
    let xs: Vec<Isometry3<f64>> = kinds
        .iter()
        .map(|k| {
            let x = random_pose(&mut r, 0.1, 60.0);
            match k {
                StreamKind::Pose => x,
                StreamKind::Position => {
                    Isometry3::from_parts(x.translation, UnitQuaternion::identity())
                }
                StreamKind::Orientation => {
                    Isometry3::from_parts(Translation3::identity(), x.rotation)
                }
            }
        })
        .collect();
    let mut pairs = Vec::new();
    for i in 0..n {
        let l = i % kinds.len();
        let a = Isometry3::from_parts(
            Translation3::new(
                r.gen_range(-0.5..0.5),
                1.0 + r.gen_range(-0.5..0.5),
                r.gen_range(-0.5..0.5),
            ),
            random_rotation_up_to(&mut r, 1.6),
        );
        let b = y.inverse() * a * xs[l];
        let an = noisy(&a, &mut r, noise_a.0, noise_a.1);
        let mut bn = noisy(&b, &mut r, noise_b.0, noise_b.1);
        let mut bc = cov(noise_b.0, noise_b.1);
        match kinds[l] {
            StreamKind::Position => {
                bn.rotation = UnitQuaternion::identity();
                for k in 3..6 {
                    bc[(k, k)] = 0.0;
                }
            }
            StreamKind::Orientation => {
                bn.translation = Translation3::identity();
                for k in 0..3 {
                    bc[(k, k)] = 0.0;
                }
            }
            StreamKind::Pose => {}
        }
        pairs.push(Pair {
            link: l,
            a: an,
            a_cov: cov(noise_a.0, noise_a.1),
            b: bn,
            b_cov: bc,
            weight: 1.0,
            twist: Vector6::zeros(),
        });
    }
    (pairs, y, xs)
}

#[test]
fn jacobians_match_numeric_differences() {
    let mut r = rng(7);
    for kind in [StreamKind::Pose, StreamKind::Position, StreamKind::Orientation] {
        let (pairs, y, xs) = synthetic(3, &[kind], 5, (0.01, 0.05), (0.01, 0.05));
        // Evaluate away from the solution so residuals are not zero.
        let y = se3::plus(&y, &Vector6::from_fn(|_, _| r.gen_range(-0.1..0.1)));
        let x = xs[0];
        for p in &pairs {
            let lin = solve::linearize(kind, &y, &x, p);
            let h = 1e-6;
            for j in 0..6 {
                let mut d = Vector6::zeros();
                d[j] = h;
                let lp = solve::linearize(kind, &se3::plus(&y, &d), &x, p);
                let lm = solve::linearize(kind, &se3::plus(&y, &(-d)), &x, p);
                for i in 0..lin.r.len() {
                    let num = (lp.r[i] - lm.r[i]) / (2.0 * h);
                    assert!(
                        (num - lin.jy[(i, j)]).abs() < 1e-5,
                        "{kind:?} dY[{i},{j}]: {num} vs {}",
                        lin.jy[(i, j)]
                    );
                }
            }
            let dl = solve::link_dims(kind);
            for j in 0..dl {
                let perturb = |s: f64| -> Isometry3<f64> {
                    match kind {
                        StreamKind::Pose => {
                            let mut d = Vector6::zeros();
                            d[j] = s;
                            se3::plus(&x, &d)
                        }
                        StreamKind::Position => {
                            let mut v = x;
                            v.translation.vector[j] += s;
                            v
                        }
                        StreamKind::Orientation => {
                            let mut d = Vector3::zeros();
                            d[j] = s;
                            Isometry3::from_parts(x.translation, so3::plus(&x.rotation, &d))
                        }
                    }
                };
                let lp = solve::linearize(kind, &y, &perturb(h), p);
                let lm = solve::linearize(kind, &y, &perturb(-h), p);
                for i in 0..lin.r.len() {
                    let num = (lp.r[i] - lm.r[i]) / (2.0 * h);
                    assert!(
                        (num - lin.jx[(i, j)]).abs() < 1e-5,
                        "{kind:?} dX[{i},{j}]: {num} vs {}",
                        lin.jx[(i, j)]
                    );
                }
            }
        }
    }
}

#[test]
fn shah_and_kabsch_are_exact_without_noise() {
    let (pairs, y, xs) = synthetic(11, &[StreamKind::Pose], 20, (0.0, 0.0), (0.0, 0.0));
    let v: Vec<_> = pairs.iter().map(|p| (p.a, p.b)).collect();
    let (ys, xsol, ratio) = solve::shah(&v).unwrap();
    assert!(se3::minus(&ys, &y).norm() < 1e-9, "{ys:?} vs {y:?}");
    assert!(se3::minus(&xsol, &xs[0]).norm() < 1e-9);
    assert!(ratio < 0.9);
    let a: Vec<_> = pairs.iter().map(|p| p.a.translation.vector).collect();
    let b: Vec<_> = a.iter().map(|p| y.inverse_transform_point(&(*p).into()).coords).collect();
    let k = solve::kabsch(&a, &b).unwrap();
    assert!(se3::minus(&k, &y).norm() < 1e-9);
}

#[test]
fn joint_refinement_is_accurate_and_its_sigma_is_honest() {
    // 40 trials of 3 pose links with Kinect-class noise on B; the true Y error must be within
    // 2σ (translation at a point 1.5 m out, and rotation) in at least 90% of trials.
    let mut inside = 0;
    let trials = 40;
    for seed in 0..trials {
        let kinds = [StreamKind::Pose; 3];
        let (pairs, y, xs) = synthetic(100 + seed, &kinds, 240, (0.0005, 0.002), (0.015, 0.03));
        let (y0, x0) = solve::initial_guess(&kinds, &pairs).unwrap();
        let sol = solve::refine(&kinds, &pairs, &y0, &x0, &[None; 3], &Default::default()).unwrap();
        let c = y * nalgebra::Point3::new(0.0, 1.0, 1.5);
        let (et, er) = crate::eval::calibration_error(&y, &sol.y, &c.coords);
        let (st, sr) = sigmas_at(&sol.y, &sol.y_cov, &c.coords);
        assert!(et < 0.02 && er < 1f64.to_radians(), "seed {seed}: {et} m {er} rad");
        for (x, t) in sol.x.iter().zip(&xs) {
            assert!(x.translation.vector.metric_distance(&t.translation.vector) < 0.02);
        }
        if et <= 2.0 * st && er <= 2.0 * sr {
            inside += 1;
        }
        assert!(sol.s2 > 0.5 && sol.s2 < 2.0, "noise model matches: s² = {}", sol.s2);
    }
    assert!(inside * 10 >= trials * 9, "{inside}/{trials} within 2σ");
}

#[test]
fn gross_outliers_are_downweighted() {
    let kinds = [StreamKind::Pose; 2];
    let (mut pairs, y, _) = synthetic(5, &kinds, 200, (0.0005, 0.002), (0.002, 0.005));
    let mut r = rng(9);
    for p in pairs.iter_mut().step_by(10) {
        p.b.translation.vector += random_unit_vector(&mut r) * 0.3;
    }
    let (y0, x0) = solve::initial_guess(&kinds, &pairs).unwrap();
    let sol = solve::refine(&kinds, &pairs, &y0, &x0, &[None; 2], &Default::default()).unwrap();
    let (et, er) = crate::eval::calibration_error(&y, &sol.y, &(y * Vector3::new(0.0, 1.0, 0.0)));
    assert!(et < 0.01 && er < 0.3f64.to_radians(), "{et} {er}");
    assert!(sol.outlier_fraction > 0.08);
}

#[test]
fn position_streams_estimate_the_lever_arm() {
    let kinds = [StreamKind::Position; 3];
    let (pairs, y, xs) = synthetic(21, &kinds, 300, (0.0005, 0.002), (0.01, 0.0));
    let (y0, x0) = solve::initial_guess(&kinds, &pairs).unwrap();
    // The closed-form start ignores the lever arms; the refinement must recover them.
    let c = y * Vector3::new(0.0, 1.0, 0.0);
    let start = crate::eval::calibration_error(&y, &y0, &c);
    let sol = solve::refine(&kinds, &pairs, &y0, &x0, &[None; 3], &Default::default()).unwrap();
    let (et, er) = crate::eval::calibration_error(&y, &sol.y, &c);
    assert!(et < 0.005 && er < 0.3f64.to_radians(), "{et} {er} (start {start:?})");
    for (x, t) in sol.x.iter().zip(&xs) {
        assert!(x.translation.vector.metric_distance(&t.translation.vector) < 0.01, "{x:?} {t:?}");
    }
}

#[test]
fn orientation_streams_calibrate_rotation_and_gravity_prior_pins_tilt() {
    let kinds = [StreamKind::Orientation; 2];
    let (pairs, y, _) = synthetic(31, &kinds, 200, (0.0, 0.002), (0.0, 0.02));
    let (y0, x0) = solve::initial_guess(&kinds, &pairs).unwrap();
    let sol = solve::refine(&kinds, &pairs, &y0, &x0, &[None; 2], &Default::default()).unwrap();
    let er = so3::angle_between(&sol.y.rotation, &y.rotation);
    assert!(er < 0.3f64.to_radians(), "{er}");
    assert!(sol.y_cov[(0, 0)] > 1.0, "translation is reported unknown");

    // Barely rotating devices against a level external system: the tilt of Y is poorly
    // determined from the data alone; the soft gravity prior pins it to about its σ.
    let mut r = rng(3);
    let y = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 2.0),
    );
    let x = Isometry3::from_parts(Translation3::identity(), random_rotation_up_to(&mut r, 0.5));
    let mut pairs = Vec::new();
    for _ in 0..60 {
        let a =
            Isometry3::from_parts(Translation3::identity(), random_rotation_up_to(&mut r, 0.08));
        let b = noisy(&(y.inverse() * a * x), &mut r, 0.0, 0.02);
        pairs.push(Pair {
            link: 0,
            a,
            a_cov: cov(0.0, 0.001),
            b,
            b_cov: cov(0.0, 0.02),
            weight: 1.0,
            twist: Vector6::zeros(),
        });
    }
    let k = [StreamKind::Orientation];
    let (y0, x0) = solve::initial_guess(&k, &pairs).unwrap();
    let free = solve::refine(&k, &pairs, &y0, &x0, &[None], &Default::default()).unwrap();
    let opts =
        solve::SolveOptions { gravity_sigma: Some(0.5f64.to_radians()), ..Default::default() };
    let prior = solve::refine(&k, &pairs, &y0, &x0, &[None], &opts).unwrap();
    // Variance of Y's up vector in stage space: J = −R_Y [e_y]×.
    let tilt_var = |s: &solve::Solution| {
        let j = -s.y.rotation.to_rotation_matrix().into_inner() * so3::hat(&Vector3::y());
        (j * s.y_cov.fixed_view::<3, 3>(3, 3) * j.transpose()).trace()
    };
    assert!(
        tilt_var(&free) > 4.0 * tilt_var(&prior),
        "{} vs {}",
        tilt_var(&free),
        tilt_var(&prior)
    );
    assert!(tilt_var(&prior).sqrt() < 1f64.to_radians());
    let up_err = |s: &solve::Solution| ((s.y.rotation * Vector3::y()) - Vector3::y()).norm();
    assert!(up_err(&prior) < up_err(&free) + 1e-3);
}

#[test]
fn degenerate_motion_is_named() {
    let mk = |a: Isometry3<f64>| Pair {
        link: 0,
        a,
        a_cov: Matrix6::zeros(),
        b: a,
        b_cov: Matrix6::zeros(),
        weight: 1.0,
        twist: Vector6::zeros(),
    };
    let yaw: Vec<_> = (0..40)
        .map(|i| {
            mk(Isometry3::from_parts(
                Translation3::new(0.0, 1.0, 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), i as f64 * 0.1),
            ))
        })
        .collect();
    assert!(select::degeneracy(&yaw, 1).unwrap().contains("single-axis"));
    let slide: Vec<_> =
        (0..40).map(|i| mk(Isometry3::translation(i as f64 * 0.05, 1.0, 0.0))).collect();
    assert!(select::degeneracy(&slide, 1).unwrap().contains("pure translation"));
    let still: Vec<_> = (0..40).map(|_| mk(Isometry3::translation(0.0, 1.0, 0.0))).collect();
    assert!(select::degeneracy(&still, 1).unwrap().contains("too little rotation"));
    let mut r = rng(1);
    let rich: Vec<_> = (0..40)
        .map(|_| {
            mk(Isometry3::from_parts(Translation3::identity(), random_rotation_up_to(&mut r, 1.5)))
        })
        .collect();
    assert_eq!(select::degeneracy(&rich, 1), None);
}

fn cal(r: &Report) -> &crate::eval::CalibrationReport {
    &r.calibration[0]
}

/// A shared scenario calibrates within the issue's bounds on seeds 1 and 2.
fn assert_meets_bounds(file: &str, translation_mm: f64, rotation_deg: f64, converged_s: f64) {
    for seed in [1, 2] {
        let r = run_with(load(file, seed), Calibrator::default());
        let c = cal(&r);
        assert_eq!(c.state.as_deref(), Some("calibrated"), "{file} seed {seed}");
        assert!(
            c.translation_error_mm.unwrap() <= translation_mm
                && c.rotation_error_deg.unwrap() <= rotation_deg,
            "{file} seed {seed}: {c:?}"
        );
        assert!(c.converged_s.is_some_and(|t| t <= converged_s), "{file} seed {seed}: {c:?}");
    }
}

#[test]
fn lighthouse_trackers_meet_their_bounds() {
    assert_meets_bounds("headset-and-lighthouse-trackers.toml", 3.0, 0.2, 10.0);
}

#[test]
fn kinect_skeleton_meets_its_bounds() {
    assert_meets_bounds("kinect-skeleton.toml", 20.0, 1.0, 15.0);
}

#[test]
fn kinect_bump_is_detected_resolved_in_the_shadow_and_blended_in() {
    for seed in [1, 2] {
        let r = run_with(load("kinect-bumped.toml", seed), Calibrator::default());
        let f = &r.faults[0];
        assert!(f.detected_s.is_some_and(|t| t - f.at_s <= 3.0), "seed {seed}: {f:?}");
        assert!(f.recovered_s.is_some_and(|t| t - f.at_s <= 10.0), "seed {seed}: {f:?}");
        assert!(f.max_calibration_step_mm.is_some_and(|m| m <= 20.0), "seed {seed}: {f:?}");
        let c = cal(&r);
        assert_eq!(c.state.as_deref(), Some("calibrated"));
    }
}

/// Oracle identification that, between `from_s` and `to_s`, reports every link but `keep`'s
/// as a mere candidate: what the identification does while it re-decides links after a base
/// move.
struct DroppingIdentification {
    sim: Arc<Simulation>,
    inner: Box<dyn crate::pipeline::IdentificationStage>,
    keep: &'static str,
    from_s: f64,
    to_s: f64,
}

impl crate::pipeline::IdentificationStage for DroppingIdentification {
    fn step(
        &mut self,
        ctx: &crate::pipeline::StepContext<'_>,
        lat: &[crate::pipeline::LatencyEstimate],
    ) -> Vec<Link> {
        let mut links = self.inner.step(ctx, lat);
        let t = ctx.now.as_secs_f64();
        if (self.from_s..self.to_s).contains(&t) {
            let kept = self.sim.systems[0].sensors.iter().find(|s| s.name == self.keep);
            for l in &mut links {
                if kept.is_none_or(|s| s.stream != l.stream) {
                    l.state = crate::pipeline::LinkState::Candidate;
                }
            }
        }
        links
    }
}

#[test]
fn links_dropped_for_a_while_after_a_bump_do_not_undo_the_recovery() {
    // After the shadow answer took over, the hands' links are dropped for 10 s and only the
    // Head joint is left: its post-fault pool alone does not pin Y down, and the answer it gives
    // is centimetres off. The calibrated answer keeps serving: the error stays within bounds.
    for seed in [1, 2] {
        let sim = load("kinect-bumped.toml", seed);
        let mut st = oracle_stages(sim.clone(), OracleErrors::default());
        st.identification = Box::new(DroppingIdentification {
            sim: sim.clone(),
            inner: st.identification,
            keep: "Head",
            from_s: 35.0,
            to_s: 45.0,
        });
        st.calibration = Box::new(Calibrator::default());
        st.fusion = Box::new(NullStage);
        let r = sim.run(st, &mut NoHooks);
        let f = &r.faults[0];
        assert!(f.recovered_s.is_some_and(|t| t - f.at_s <= 5.0), "seed {seed}: {f:?}");
        assert_eq!(cal(&r).state.as_deref(), Some("calibrated"), "seed {seed}");
    }
}

/// Degenerate (single-axis) motion, shared with the calibration_sweep example.
const SINGLE_AXIS: &str = include_str!("../../tests/data/scenarios/single-axis-trackers.toml");

#[test]
fn single_axis_motion_never_calibrates_and_says_why() {
    for seed in [1, 2] {
        let sc = Scenario::parse(SINGLE_AXIS, Path::new("single-axis.toml")).unwrap();
        let sim = Arc::new(Simulation::new(&sc, seed).unwrap());
        let mut st = oracle_stages(sim.clone(), OracleErrors::default());
        st.calibration = Box::new(Calibrator::default());
        st.fusion = Box::new(NullStage);
        let mut tr = StateTrace::default();
        let r = sim.run(st, &mut tr);
        assert!(!tr.ever_calibrated, "seed {seed}");
        let c = cal(&r);
        assert!(
            c.degenerate.as_deref().is_some_and(|d| d.contains("single-axis")),
            "seed {seed}: {c:?}"
        );
    }
}

#[derive(Default)]
struct StateTrace {
    ever_calibrated: bool,
}
impl crate::sim::RunHooks for StateTrace {
    fn frame_end(&mut self, s: &crate::pipeline::Snapshot) {
        self.ever_calibrated |=
            s.calibrations.iter().any(|c| c.state == CalibrationState::Calibrated);
    }
}

/// Keeps the newest snapshot's calibrations.
#[derive(Default)]
struct Last(Vec<crate::pipeline::SystemCalibration>);
impl crate::sim::RunHooks for Last {
    fn frame_end(&mut self, s: &crate::pipeline::Snapshot) {
        self.0.clone_from(&s.calibrations);
    }
}

fn run_store(
    sim: &Arc<Simulation>,
    stored: Vec<StoredCalibration>,
) -> (Report, Vec<StoredCalibration>) {
    let mut st = oracle_stages(sim.clone(), OracleErrors::default());
    st.calibration = Box::new(Calibrator::with_store(CalibratorConfig::default(), stored));
    st.fusion = Box::new(NullStage);
    let mut last = Last::default();
    let r = sim.run(st, &mut last);
    let entries = store::entries_from_snapshot(
        &last.0,
        &sim.system_infos,
        &sim.streams,
        Some(sim.working_centroid),
    );
    (r, entries)
}

#[test]
fn store_round_trips_and_refuses_corrupt_or_foreign_files() {
    let c = StoredCalibration {
        system: "kinect v2 / living room".into(),
        kind: StreamKind::Pose,
        stage_from_ext: crate::math::pose_from_translation_euler_deg(
            [0.3, 0.8, -2.5],
            [5.0, 170.0, 0.0],
        ),
        covariance: Matrix6::identity() * 1e-6,
        s2: 1.2,
        working_centroid: Some(Vector3::new(0.0, 1.0, 0.0)),
        links: vec![store::StoredLink {
            sensor: "HandLeft".into(),
            reference: "left_hand".into(),
            reference_from_sensor: Isometry3::translation(0.01, 0.02, 0.03),
            covariance: Matrix6::identity() * 1e-8,
        }],
    };
    // Deserialising renormalises the quaternion (last-bit changes); after that it is exact.
    let c = store::decode(&store::encode(&c)).unwrap();
    let bytes = store::encode(&c);
    assert_eq!(store::decode(&bytes).unwrap(), c);
    // Every single-byte corruption and every truncation is refused, never accepted wrongly.
    for i in (0..bytes.len()).step_by(7) {
        let mut b = bytes.clone();
        b[i] ^= 0x01;
        if let Ok(d) = store::decode(&b) {
            assert_eq!(d, c, "a flipped byte at {i} changed the content silently");
        }
    }
    for n in [0, 1, 10, bytes.len() / 2, bytes.len() - 2] {
        assert!(store::decode(&bytes[..n]).is_err(), "truncated to {n}");
    }
    assert!(matches!(
        store::decode(b"{\"format\":\"other\",\"version\":1,\"length\":0,\"checksum\":\"0\"}\n\n"),
        Err(store::StoreError::Foreign(_))
    ));
    let text = String::from_utf8(bytes.clone()).unwrap().replace("\"version\":1", "\"version\":99");
    assert!(matches!(store::decode(text.as_bytes()), Err(store::StoreError::Version(99))));
    assert!(store::decode(b"\x00\xffgarbage").is_err());

    let dir = std::env::temp_dir().join(format!("xrfusion-store-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path = store::save(&dir, &c).unwrap();
    std::fs::write(dir.join("pose-broken-00000000.xrcal"), b"half a fi").unwrap();
    // A valid file under another system's name is foreign to that name.
    std::fs::write(dir.join("pose-other-00000000.xrcal"), &bytes).unwrap();
    let (good, bad) = store::load_dir(&dir);
    assert_eq!(good, vec![c.clone()]);
    assert_eq!(bad.len(), 2, "{bad:?}");
    // No temporary file is left behind, and saving again replaces atomically.
    store::save(&dir, &c).unwrap();
    let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names.len(), 3, "{names:?}");
    assert!(path.exists());
    let _ = std::fs::remove_dir_all(&dir);
    assert!(store::load_dir(&dir).0.is_empty(), "a missing store is empty");
}

#[test]
fn a_stored_calibration_starts_calibrated_and_a_stale_one_is_dropped() {
    let sim = load("kinect-skeleton.toml", 3);
    let (first, entries) = run_store(&sim, Vec::new());
    assert_eq!(entries.len(), 1, "{:?}", first.calibration);
    assert_eq!(entries[0].links.len(), 3);
    // Through the file format, as a real second start would.
    let entries: Vec<_> =
        entries.iter().map(|e| store::decode(&store::encode(e)).unwrap()).collect();
    let (second, _) = run_store(&sim, entries.clone());
    let c = cal(&second);
    assert!(c.converged_s.is_some_and(|t| t <= 1.0), "{c:?}");
    assert_eq!(c.store.as_deref(), Some("validated"), "{c:?}");
    assert!(c.translation_error_mm.unwrap() <= 20.0 && c.rotation_error_deg.unwrap() <= 1.0);

    // The camera was moved between runs: the stored answer must be dropped within 5 s.
    let text = std::fs::read_to_string(shared().join("kinect-skeleton.toml")).unwrap();
    let moved = text.replace(
        "base = { translation = [0.3, 0.8, -2.5], rotation_deg = [5.0, 170.0, 0.0] }",
        "base = { translation = [0.6, 0.8, -2.4], rotation_deg = [5.0, 160.0, 0.0] }",
    );
    assert_ne!(moved, text);
    let sc = Scenario::parse(&moved, &shared().join("kinect-skeleton.toml")).unwrap();
    let sim = Arc::new(Simulation::new(&sc, 3).unwrap());
    let (third, _) = run_store(&sim, entries);
    let c = cal(&third);
    assert_eq!(c.store.as_deref(), Some("discarded"), "{c:?}");
    assert!(c.store_discarded_s.is_some_and(|t| t <= 5.0), "{c:?}");
    assert!(
        c.translation_error_mm.unwrap() <= 20.0 && c.rotation_error_deg.unwrap() <= 1.0,
        "{c:?}"
    );
    assert_eq!(c.state.as_deref(), Some("calibrated"));
}

const CHAIN: &str = r#"
name = "chain"
duration_s = 40.0
seed = 1
[motion]
source = "bvh"
path = "../data/motion/cmu_131_01.bvh"
units_to_m = 1.0
[runtime]
rate_hz = 90.0
position_noise_mm = 0.5
rotation_noise_deg = 0.1
[[runtime.devices]]
role = "head"
segment = "head"
offset = { translation = [0.0, 0.09, 0.11], rotation_deg = [0.0, 0.0, 0.0] }
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[systems]]
name = "a"
kind = "trackers"
rate_hz = 90.0
latency_ms = 20.0
position_noise_mm = 0.5
rotation_noise_deg = 0.1
base = { random = true }
[[systems.sensors]]
name = "head"
segment = "head"
offset = { random_mm = 60.0, random_deg = 60.0 }
[[systems.sensors]]
name = "lhand"
segment = "left_hand"
offset = { random_mm = 60.0, random_deg = 60.0 }
[[systems.sensors]]
name = "hips"
segment = "hips"
offset = { random_mm = 80.0, random_deg = 90.0 }
[[systems.sensors]]
name = "lfoot"
segment = "left_foot"
offset = { random_mm = 50.0, random_deg = 90.0 }
[[systems]]
name = "b"
kind = "trackers"
rate_hz = 60.0
latency_ms = 35.0
position_noise_mm = 1.0
rotation_noise_deg = 0.2
base = { random = true }
[[systems.sensors]]
name = "hips"
segment = "hips"
offset = { random_mm = 80.0, random_deg = 90.0 }
[[systems.sensors]]
name = "lfoot"
segment = "left_foot"
offset = { random_mm = 50.0, random_deg = 90.0 }
"#;

/// Oracle identification, plus links from a sensor worn where no runtime device is to another
/// system's sensor on the same segment (what identification reports for shared trackers).
struct ChainedIdentification {
    sim: Arc<Simulation>,
    inner: Box<dyn crate::pipeline::IdentificationStage>,
}

impl crate::pipeline::IdentificationStage for ChainedIdentification {
    fn step(
        &mut self,
        ctx: &crate::pipeline::StepContext<'_>,
        lat: &[crate::pipeline::LatencyEstimate],
    ) -> Vec<Link> {
        let mut links = self.inner.step(ctx, lat);
        let joint_of = |id: StreamId| {
            self.sim
                .systems
                .iter()
                .flat_map(|s| s.sensors.iter().map(move |x| (s.id, x)))
                .find(|(_, x)| x.stream == id)
                .and_then(|(sys, x)| x.mounts.first().map(|m| (sys, m.joint)))
        };
        let extra: Vec<Link> = links
            .iter()
            .filter(|l| l.device.is_none())
            .filter_map(|l| {
                let (sys, joint) = joint_of(l.stream)?;
                if sys.0 != 1 {
                    return None;
                }
                let other =
                    self.sim.systems[0].sensors.iter().find(|x| x.mounts[0].joint == joint)?;
                Some(Link { device: Some(other.stream), ..*l })
            })
            .collect();
        links.retain(|l| l.device.is_some());
        links.extend(extra);
        links
    }
}

#[test]
fn a_system_seen_only_through_another_is_chained_and_several_paths_solve_as_one() {
    // Variant 2: b also wears a tracker next to the right controller, so b is reached both
    // directly and through a; all of b's links enter one weighted solve.
    let direct = format!("{CHAIN}[[systems.sensors]]\nname = \"rhand\"\nsegment = \"right_hand\"\noffset = {{ random_mm = 60.0, random_deg = 60.0 }}\n");
    for (text, seed) in [(CHAIN.to_string(), 1), (CHAIN.to_string(), 2), (direct, 1)] {
        let sc = Scenario::parse(&text, &shared().join("chain.toml")).unwrap();
        let sim = Arc::new(Simulation::new(&sc, seed).unwrap());
        let mut st = oracle_stages(sim.clone(), OracleErrors::default());
        st.identification =
            Box::new(ChainedIdentification { sim: sim.clone(), inner: st.identification });
        st.calibration = Box::new(Calibrator::default());
        st.fusion = Box::new(NullStage);
        let r = sim.run(st, &mut NoHooks);
        for c in &r.calibration {
            assert_eq!(c.state.as_deref(), Some("calibrated"), "seed {seed}: {c:?}");
            assert!(
                c.translation_error_mm.unwrap() <= 5.0 && c.rotation_error_deg.unwrap() <= 0.3,
                "seed {seed}: {c:?}"
            );
            // Honest: B's reported σ includes A's uncertainty, so its error is within 3σ.
            assert!(
                c.translation_error_mm.unwrap() <= 3.0 * c.translation_sigma_mm.unwrap() + 0.5,
                "seed {seed}: {c:?}"
            );
        }
    }
}

#[test]
fn a_slipped_link_is_relearned_without_disturbing_the_system() {
    // Tracker 1 is taken off the left hand and strapped back on it at another offset at 20 s:
    // the same link, a new X. Y must stay put and X must be relearned.
    let text = std::fs::read_to_string(shared().join("tracker-moved-and-decoys.toml")).unwrap();
    let slip = text.replace(
        r#"reattach = { sensor = "1", segment = "right_hand""#,
        r#"reattach = { sensor = "1", segment = "left_hand""#,
    );
    assert_ne!(slip, text);
    let sc = Scenario::parse(&slip, &shared().join("tracker-moved-and-decoys.toml")).unwrap();
    let sim = Arc::new(Simulation::new(&sc, 1).unwrap());
    let mut st = oracle_stages(sim.clone(), OracleErrors::default());
    st.calibration = Box::new(Calibrator::default());
    st.fusion = Box::new(NullStage);
    let mut last = Last::default();
    let r = sim.run(st, &mut last);
    let c = cal(&r);
    assert!(
        c.converged_s.is_some_and(|t| t <= 10.0),
        "Y stayed within bounds through the slip: {c:?}"
    );
    let sensor = &sim.systems[0].sensors[1];
    let dev = sim.true_device_of(sensor, sim.duration_s).unwrap();
    let truth = dev.segment_from_device.inverse() * sensor.mounts[1].segment_from_sensor;
    let l = last.0[0].links.iter().find(|l| l.stream == sensor.stream).expect("link kept");
    let e = se3::minus(&l.reference_from_sensor, &truth);
    assert!(
        e.fixed_rows::<3>(0).norm() < 0.005 && e.fixed_rows::<3>(3).norm() < 0.5f64.to_radians(),
        "{e:?}"
    );
}

const IMU_DRIFT: &str = r#"
name = "imu-drift"
duration_s = 120.0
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
offset = { translation = [0.0, 0.09, 0.11], rotation_deg = [0.0, 0.0, 0.0] }
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[systems]]
name = "imu"
kind = "orientations"
rate_hz = 100.0
latency_ms = 12.0
rotation_noise_deg = 1.0
drift_deg_per_min = 1.0
base = { random = true }
[[systems.sensors]]
name = "head"
segment = "head"
offset = { random_deg = 20.0 }
[[systems.sensors]]
name = "lhand"
segment = "left_hand"
offset = { random_deg = 20.0 }
[expect]
translation_error_mm = 100000.0
rotation_error_deg = 1.0
"#;

#[test]
fn orientation_only_system_follows_yaw_drift() {
    // An IMU pair drifting 1°/min in yaw for two minutes: forgetting keeps the rotation right.
    // (Translation is not observable from orientations; the report's bound on it is lifted.)
    let sc = Scenario::parse(IMU_DRIFT, &shared().join("imu-drift.toml")).unwrap();
    for seed in [1, 2] {
        let sim = Arc::new(Simulation::new(&sc, seed).unwrap());
        let r = run_with(sim, Calibrator::default());
        let c = cal(&r);
        assert!(c.rotation_error_deg.unwrap() <= 0.5, "seed {seed}: {c:?}");
        assert!(c.converged_s.is_some_and(|t| t <= 10.0), "seed {seed}: {c:?}");
        assert!(c.translation_sigma_mm.unwrap() > 1e5, "translation reported unknown: {c:?}");
    }
}

/// An IMU suit on the playground clip (jumps and turns; not a shared scenario's suit), orientation only, with no sensor on a
/// runtime device; `{SENSORS}` is replaced by the sensor tables.
const SUIT: &str = r#"
name = "suit-walk"
duration_s = 40.0
seed = 1
[motion]
source = "bvh"
path = "../data/motion/cmu_01_01.bvh"
units_to_m = 0.0564
[runtime]
rate_hz = 90.0
position_noise_mm = 0.5
rotation_noise_deg = 0.1
[[runtime.devices]]
role = "head"
segment = "head"
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[systems]]
name = "suit"
kind = "orientations"
rate_hz = 60.0
latency_ms = 20.0
rotation_noise_deg = 1.0
drift_deg_per_min = 2.0
base = { random = true }
{SENSORS}
"#;

fn suit(sensors: &[&str]) -> Scenario {
    let tables: String = sensors
        .iter()
        .map(|s| {
            format!("[[systems.sensors]]\nname = \"{s}\"\nsegment = \"{s}\"\noffset = {{ random_deg = 15.0 }}\n")
        })
        .collect();
    Scenario::parse(&SUIT.replace("{SENSORS}", &tables), &shared().join("suit-walk.toml")).unwrap()
}

/// When the calibration was first served by kinematics (s).
#[derive(Default)]
struct FirstKinematic(Option<f64>);

impl crate::sim::RunHooks for FirstKinematic {
    fn frame_end(&mut self, snap: &crate::pipeline::Snapshot) {
        let served = snap.calibrations.iter().any(|c| {
            c.method == CalibrationMethod::Kinematics && c.state != CalibrationState::Uncalibrated
        });
        if served && self.0.is_none() {
            self.0 = Some(snap.time.as_secs_f64());
        }
    }
}

#[test]
fn an_imu_suit_without_links_is_calibrated_by_kinematics() {
    // Torso and legs, no arm sensor, random base (any yaw, tilt up to 10°): the base comes from
    // the torso against the headset within a second, to the straps' unobservable yaw.
    let sc = suit(&["hips", "chest", "left_upper_leg", "right_upper_leg", "left_lower_leg"]);
    for seed in [1, 2, 3] {
        let sim = Arc::new(Simulation::new(&sc, seed).unwrap());
        let mut st = oracle_stages(sim.clone(), OracleErrors::default());
        st.calibration = Box::new(Calibrator::default());
        st.fusion = Box::new(NullStage);
        let mut first = FirstKinematic::default();
        let r = sim.run(st, &mut first);
        let c = cal(&r);
        assert_eq!(c.method.as_deref(), Some("kinematics"), "seed {seed}: {c:?}");
        assert_ne!(c.state.as_deref(), Some("uncalibrated"), "seed {seed}: {c:?}");
        assert!(first.0.is_some_and(|t| t <= 1.5), "seed {seed}: served at {:?}", first.0);
        // Straps up to 15° on two torso sensors: their mean yaw is the floor of the error.
        assert!(c.rotation_error_deg.unwrap() <= 15.0, "seed {seed}: {c:?}");
        // The error is within the reported uncertainty (3σ).
        assert!(
            c.rotation_error_deg.unwrap() <= 3.0 * c.rotation_sigma_deg.unwrap(),
            "seed {seed}: {c:?}"
        );
    }
}

#[test]
fn a_suit_without_torso_sensors_stays_uncalibrated() {
    // Limbs alone give no heading to hold the base to: nothing is served, nothing is invented.
    let sc = suit(&["left_lower_leg", "right_lower_leg"]);
    let sim = Arc::new(Simulation::new(&sc, 1).unwrap());
    let r = run_with(sim, Calibrator::default());
    assert_eq!(cal(&r).state.as_deref(), Some("uncalibrated"), "{:?}", cal(&r));
}

#[test]
fn the_kinematic_calibration_makes_the_suit_count_in_the_fusion() {
    // The same suit fused with and without its kinematic calibration (disabled by never having
    // enough data): with it the suit's orientations are fused and the body is closer to the
    // truth.
    let sc = suit(&[
        "hips",
        "chest",
        "left_upper_leg",
        "right_upper_leg",
        "left_lower_leg",
        "right_lower_leg",
    ]);
    let sim = Arc::new(Simulation::new(&sc, 2).unwrap());
    let run = |cfg: CalibratorConfig| {
        let mut st = oracle_stages(sim.clone(), OracleErrors::default());
        st.calibration = Box::new(Calibrator::new(cfg));
        st.fusion = Box::new(crate::fusion::SkeletonFusion::default());
        sim.run(st, &mut NoHooks).fusion.mean_error_mm.unwrap()
    };
    let with = run(CalibratorConfig::default());
    let mut off = CalibratorConfig::default();
    off.kinematic.min_span_s = f64::INFINITY;
    let without = run(off);
    assert!(with < without - 5.0, "with {with:.1} mm, without {without:.1} mm");
}
