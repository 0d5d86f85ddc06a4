//! Solvers for `A·X = Y·B`: closed-form starts and a weighted, robust Gauss-Newton/LM refinement
//! on SE(3) over Y and every link's X jointly, with a covariance from the normal equations.
//!
//! Frames: `A = stage_from_device` (a runtime device, or another calibrated system's sensor
//! mapped into stage space), `X = device_from_sensor` (the rigid link), `Y = stage_from_ext`
//! (the space calibration), `B = ext_from_sensor`. Units: metres, radians. Perturbations are on
//! the right (`Y ⊕ δ = Y·Exp(δ)`, `δ = [ρ; θ]`), as everywhere in [`crate::math`], so the
//! reported covariance of Y is in Y's right tangent space.
//!
//! Residuals, per observation kind:
//! - pose (6DoF vs 6DoF): `r = [t_AX − t_YB; Log(R_YBᵀ·R_AX)]` (stage-frame metres, then the
//!   local rotation vector), parameters Y (6) and X (6);
//! - position (a point measured by the external system vs a 6DoF device): `r = A·x − Y·p_B`,
//!   with the lever arm `x` (3, device frame) estimated, not absorbed into the error;
//! - orientation (an IMU vs a 6DoF device): `r = Log(R_YBᵀ·R_AX)`, parameters R_Y and R_X; Y's
//!   translation is unobservable and held (reported with a huge variance).
//!
//! Each residual is whitened by its own covariance, propagated from both measurements' noise
//! (including the lever-arm effect of rotation noise on translation), and robustified with Huber
//! weights by IRLS. The covariance is `s²·(JᵀWJ)⁻¹` with the posterior variance factor `s²`.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Matrix6, SMatrix, Translation3, UnitQuaternion, Vector3,
    Vector6,
};

use crate::math::{se3, so3};
use crate::stream::StreamKind;

/// One paired observation of a link at one time.
#[derive(Clone, Copy, Debug)]
pub struct Pair {
    /// Index of the link (into the problem's link list).
    pub link: usize,
    /// `stage_from_device` at the time B was true.
    pub a: Isometry3<f64>,
    /// Covariance of A in its right tangent space `[ρ; θ]`.
    pub a_cov: Matrix6<f64>,
    /// `ext_from_sensor` (position kinds: rotation identity; orientation kinds: zero translation).
    pub b: Isometry3<f64>,
    /// Covariance of B (`[ρ; θ]`; only the measured blocks are read).
    pub b_cov: Matrix6<f64>,
    /// Forgetting weight in (0, 1].
    pub weight: f64,
    /// A's body-frame twist `[v; ω]` at the pair's time (`A(t+δ) ≈ A(t)·Exp(twist·δ)`), m/s and
    /// rad/s: timing noise (arrival jitter) turns into pose noise along it.
    pub twist: Vector6<f64>,
}

/// Adds timing noise of variance `tau2` (s²) to each pair's A covariance along its twist: a
/// sample stamped `δ` late is `A·Exp(twist·δ)` away from where it is paired.
pub fn with_timing_noise(pairs: &[Pair], tau2: f64) -> Vec<Pair> {
    pairs
        .iter()
        .map(|p| Pair { a_cov: p.a_cov + p.twist * p.twist.transpose() * tau2, ..*p })
        .collect()
}

/// Estimates the timing-noise variance (s²) from the translation residuals of a solution:
/// least squares of `|r_t|² = c₀ + τ²·|v|²` over pose and position pairs (negative fits are 0).
/// Fast samples being worse than slow ones, by their speed, is the signature of time jitter.
pub fn fit_timing_noise(
    kinds: &[StreamKind],
    y: &Isometry3<f64>,
    x: &[Isometry3<f64>],
    pairs: &[Pair],
) -> f64 {
    let (mut n, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in pairs {
        let kind = kinds[p.link];
        if kind == StreamKind::Orientation {
            continue;
        }
        let lin = linearize(kind, y, &x[p.link], p);
        let r2 = lin.r[0] * lin.r[0] + lin.r[1] * lin.r[1] + lin.r[2] * lin.r[2];
        let v2 = p.twist.fixed_rows::<3>(0).norm_squared();
        n += 1.0;
        sx += v2;
        sy += r2;
        sxx += v2 * v2;
        sxy += v2 * r2;
    }
    let den = n * sxx - sx * sx;
    if n < 20.0 || den <= 0.0 {
        return 0.0;
    }
    ((n * sxy - sx * sy) / den).max(0.0)
}

/// The unknowns and their layout.
#[derive(Clone, Debug)]
pub struct Solution {
    pub y: Isometry3<f64>,
    /// One per link: `device_from_sensor` (position kind: translation = lever arm, rotation
    /// identity; orientation kind: rotation only).
    pub x: Vec<Isometry3<f64>>,
    /// Covariance of Y (`[ρ; θ]`, right tangent), X's marginalised.
    pub y_cov: Matrix6<f64>,
    /// Marginal covariance of each X in its own parameters (6×6; unused blocks zero).
    pub x_cov: Vec<Matrix6<f64>>,
    /// Posterior variance factor: weighted χ² per degree of freedom (≈ 1 if the noise model is right).
    pub s2: f64,
    /// Fraction of observations that Huber down-weighted.
    pub outlier_fraction: f64,
    /// Per link: RMS translation (m) and rotation (rad) residual.
    pub link_rms: Vec<(f64, f64)>,
    pub iterations: usize,
}

/// Solver options.
#[derive(Clone, Copy, Debug)]
pub struct SolveOptions {
    pub max_iterations: usize,
    /// Huber threshold on the whitened residual norm, added to `√dof`.
    pub huber_margin: f64,
    /// Soft prior on Y's tilt: σ (rad) of the angle between Y's up (ext +Y) and stage +Y.
    pub gravity_sigma: Option<f64>,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions { max_iterations: 12, huber_margin: 2.0, gravity_sigma: None }
    }
}

/// A soft prior on one link's X: `X ⊖ mean ~ N(0, cov)`.
#[derive(Clone, Copy, Debug)]
pub struct XPrior {
    pub mean: Isometry3<f64>,
    pub cov: Matrix6<f64>,
}

/// Parameters per link for a kind.
pub fn link_dims(kind: StreamKind) -> usize {
    match kind {
        StreamKind::Pose => 6,
        StreamKind::Position | StreamKind::Orientation => 3,
    }
}

/// Residual dimension per kind.
fn res_dims(kind: StreamKind) -> usize {
    match kind {
        StreamKind::Pose => 6,
        StreamKind::Position | StreamKind::Orientation => 3,
    }
}

/// The residual, its Jacobians w.r.t. δY (6) and δX (link dims), and its noise covariance.
#[derive(Debug)]
pub struct Linearized {
    pub r: Vec<f64>,
    pub jy: DMatrix<f64>,
    pub jx: DMatrix<f64>,
    pub cov: DMatrix<f64>,
}

fn put3(m: &mut DMatrix<f64>, r: usize, c: usize, b: &Matrix3<f64>) {
    for i in 0..3 {
        for j in 0..3 {
            m[(r + i, c + j)] = b[(i, j)];
        }
    }
}

fn block3(m: &Matrix6<f64>, r: usize, c: usize) -> Matrix3<f64> {
    m.fixed_view::<3, 3>(r, c).into_owned()
}

/// Linearises one observation at (Y, X). Jacobians follow from the right perturbations
/// `Y·Exp(δy)`, `X·Exp(δx)` (pose), `x + δx` (lever arm), `R_X·Exp(δθ)` (orientation):
/// - `∂t_AX/∂ρx = R_A R_X`, `∂t_YB/∂ρy = R_Y`, `∂t_YB/∂θy = −R_Y [t_B]×`;
/// - with `E = R_Bᵀ R_Yᵀ R_A R_X`, `r_R = Log E`: `∂r_R/∂θx = Jr⁻¹(r_R)`,
///   `∂r_R/∂θy = −Jr⁻¹(r_R)·Eᵀ·R_Bᵀ`.
pub fn linearize(kind: StreamKind, y: &Isometry3<f64>, x: &Isometry3<f64>, p: &Pair) -> Linearized {
    let ra = p.a.rotation.to_rotation_matrix().into_inner();
    let ry = y.rotation.to_rotation_matrix().into_inner();
    let rb = p.b.rotation.to_rotation_matrix().into_inner();
    let rx = x.rotation.to_rotation_matrix().into_inner();
    let tb = p.b.translation.vector;
    let tx = x.translation.vector;
    let ca = &p.a_cov;
    let cb = &p.b_cov;
    match kind {
        StreamKind::Pose => {
            let ax = p.a * x;
            let yb = y * p.b;
            let rt = ax.translation.vector - yb.translation.vector;
            let e = yb.rotation.inverse() * ax.rotation;
            let rr = so3::log(&e);
            let jri = so3::right_jacobian_inv(&rr);
            let em = e.to_rotation_matrix().into_inner();
            let mut jy = DMatrix::zeros(6, 6);
            put3(&mut jy, 0, 0, &(-ry));
            put3(&mut jy, 0, 3, &(ry * so3::hat(&tb)));
            put3(&mut jy, 3, 3, &(-jri * em.transpose() * rb.transpose()));
            let mut jx = DMatrix::zeros(6, 6);
            put3(&mut jx, 0, 0, &(ra * rx));
            put3(&mut jx, 3, 3, &jri);
            // Noise: A's right perturbation moves t_AX by R_A(ρa − [t_X]× θa) and E by
            // Exp(R_Xᵀ θa); B's moves t_YB by R_Y R_B ρb and E by Exp(−Eᵀ θb).
            let mut ja = SMatrix::<f64, 6, 6>::zeros();
            ja.fixed_view_mut::<3, 3>(0, 0).copy_from(&ra);
            ja.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-ra * so3::hat(&tx)));
            ja.fixed_view_mut::<3, 3>(3, 3).copy_from(&(jri * rx.transpose()));
            let mut jb = SMatrix::<f64, 6, 6>::zeros();
            jb.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-ry * rb));
            jb.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-jri * em.transpose()));
            let cov = ja * ca * ja.transpose() + jb * cb * jb.transpose();
            Linearized {
                r: vec![rt.x, rt.y, rt.z, rr.x, rr.y, rr.z],
                jy,
                jx,
                cov: DMatrix::from_iterator(6, 6, cov.iter().copied()),
            }
        }
        StreamKind::Position => {
            let pa = p.a * nalgebra::Point3::from(tx);
            let pb = y * nalgebra::Point3::from(tb);
            let r = pa - pb;
            let mut jy = DMatrix::zeros(3, 6);
            put3(&mut jy, 0, 0, &(-ry));
            put3(&mut jy, 0, 3, &(ry * so3::hat(&tb)));
            let mut jx = DMatrix::zeros(3, 3);
            put3(&mut jx, 0, 0, &ra);
            let ja_t = ra;
            let ja_r = -ra * so3::hat(&tx);
            let c = ja_t * block3(ca, 0, 0) * ja_t.transpose()
                + ja_r * block3(ca, 3, 3) * ja_r.transpose()
                + ja_t * block3(ca, 0, 3) * ja_r.transpose()
                + ja_r * block3(ca, 3, 0) * ja_t.transpose()
                + ry * block3(cb, 0, 0) * ry.transpose();
            Linearized {
                r: vec![r.x, r.y, r.z],
                jy,
                jx,
                cov: DMatrix::from_iterator(3, 3, c.iter().copied()),
            }
        }
        StreamKind::Orientation => {
            let e = (y.rotation * p.b.rotation).inverse() * (p.a.rotation * x.rotation);
            let rr = so3::log(&e);
            let jri = so3::right_jacobian_inv(&rr);
            let em = e.to_rotation_matrix().into_inner();
            let mut jy = DMatrix::zeros(3, 6);
            put3(&mut jy, 0, 3, &(-jri * em.transpose() * rb.transpose()));
            let mut jx = DMatrix::zeros(3, 3);
            put3(&mut jx, 0, 0, &jri);
            let j1 = jri * rx.transpose();
            let j2 = -jri * em.transpose();
            let c = j1 * block3(ca, 3, 3) * j1.transpose() + j2 * block3(cb, 3, 3) * j2.transpose();
            Linearized {
                r: vec![rr.x, rr.y, rr.z],
                jy,
                jx,
                cov: DMatrix::from_iterator(3, 3, c.iter().copied()),
            }
        }
    }
}

/// Applies a link's parameter step.
fn retract_x(kind: StreamKind, x: &Isometry3<f64>, d: &[f64]) -> Isometry3<f64> {
    match kind {
        StreamKind::Pose => se3::plus(x, &Vector6::from_column_slice(d)),
        StreamKind::Position => Isometry3::from_parts(
            Translation3::from(x.translation.vector + Vector3::new(d[0], d[1], d[2])),
            UnitQuaternion::identity(),
        ),
        StreamKind::Orientation => Isometry3::from_parts(
            Translation3::identity(),
            so3::plus(&x.rotation, &Vector3::new(d[0], d[1], d[2])),
        ),
    }
}

/// A small symmetric positive-definite inverse with a floor, so noise-free data still solves.
fn whiten(cov: &DMatrix<f64>) -> DMatrix<f64> {
    let n = cov.nrows();
    let floor = 1e-12 + 1e-9 * cov.trace() / n as f64;
    let c = cov + DMatrix::identity(n, n) * floor;
    c.clone().cholesky().map(|ch| ch.inverse()).unwrap_or_else(|| {
        DMatrix::from_diagonal(&DVector::from_iterator(
            n,
            (0..n).map(|i| 1.0 / c[(i, i)].max(1e-12)),
        ))
    })
}

/// Refines (Y, X) from `init` on `pairs` of links of the given kinds, with optional priors on X.
/// Returns `None` if there are not enough observations to define the unknowns.
pub fn refine(
    kinds: &[StreamKind],
    pairs: &[Pair],
    y0: &Isometry3<f64>,
    x0: &[Isometry3<f64>],
    priors: &[Option<XPrior>],
    opts: &SolveOptions,
) -> Option<Solution> {
    let nl = kinds.len();
    let mut offs = Vec::with_capacity(nl);
    let mut n = 6;
    for k in kinds {
        offs.push(n);
        n += link_dims(*k);
    }
    let rotation_only = kinds.iter().all(|k| *k == StreamKind::Orientation);
    let mut rows = 0usize;
    for p in pairs {
        rows += res_dims(kinds[p.link]);
    }
    if rows < n + 3 {
        return None;
    }
    let mut y = *y0;
    let mut x: Vec<Isometry3<f64>> = x0.to_vec();
    let mut lambda = 1e-6;
    // The normal equations at the current (y, x), once built: an accepted step's trial system
    // is the next iteration's, so each iteration builds once, not twice (the build over every
    // pair is the solve's cost).
    let mut last: Option<Normal> = None;
    let mut iterations = 0;
    // Each iteration: IRLS weights at the current point, normal equations, an LM step.
    for it in 0..opts.max_iterations.max(1) {
        iterations = it + 1;
        let sys = match last.take() {
            Some(s) => s,
            None => build(kinds, pairs, &y, &x, priors, &offs, n, rotation_only, opts),
        };
        let cost = sys.cost;
        let mut step_ok = false;
        for _ in 0..6 {
            let mut h = sys.h.clone();
            for i in 0..n {
                h[(i, i)] += lambda * (h[(i, i)].abs() + 1e-9);
            }
            let Some(ch) = h.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let d = ch.solve(&(-&sys.g));
            let ny = se3::plus(&y, &Vector6::from_column_slice(&d.as_slice()[0..6]));
            let nx: Vec<Isometry3<f64>> = (0..nl)
                .map(|l| {
                    retract_x(
                        kinds[l],
                        &x[l],
                        &d.as_slice()[offs[l]..offs[l] + link_dims(kinds[l])],
                    )
                })
                .collect();
            let nsys = build(kinds, pairs, &ny, &nx, priors, &offs, n, rotation_only, opts);
            if nsys.cost <= cost * (1.0 + 1e-12) {
                let small = d.norm() < 1e-10;
                y = ny;
                x = nx;
                lambda = (lambda * 0.3).max(1e-9);
                step_ok = true;
                last = Some(nsys);
                if small {
                    break;
                }
                break;
            }
            lambda *= 10.0;
        }
        if !step_ok {
            last = Some(sys);
            break;
        }
        if let Some(s) = &last {
            if (cost - s.cost).abs() <= 1e-10 * cost.max(1e-30) {
                break;
            }
        }
    }
    let sys =
        last.unwrap_or_else(|| build(kinds, pairs, &y, &x, priors, &offs, n, rotation_only, opts));
    let dof = (sys.eff_rows - n as f64).max(1.0);
    let s2 = (sys.chi2 / dof).max(1e-6);
    // Regularised inverse: an unobservable direction shows up as a huge variance, not a panic.
    let mut h = sys.h_data.clone();
    let reg = 1e-12 * (h.trace() / n as f64).max(1e-30);
    for i in 0..n {
        h[(i, i)] += reg;
    }
    let hinv = h.clone().cholesky().map(|c| c.inverse()).or_else(|| h.try_inverse())?;
    // The posterior factor is only allowed to inflate: a lucky small χ² must not make us overconfident.
    let scale = s2.max(1.0);
    let mut y_cov = Matrix6::zeros();
    for i in 0..6 {
        for j in 0..6 {
            y_cov[(i, j)] = hinv[(i, j)] * scale;
        }
    }
    if rotation_only {
        for i in 0..3 {
            y_cov[(i, i)] = 1e6;
        }
    }
    let x_cov = (0..nl)
        .map(|l| {
            let d = link_dims(kinds[l]);
            let mut c = Matrix6::zeros();
            for i in 0..d {
                for j in 0..d {
                    c[(i, j)] = hinv[(offs[l] + i, offs[l] + j)] * scale;
                }
            }
            c
        })
        .collect();
    Some(Solution {
        y,
        x,
        y_cov,
        x_cov,
        s2,
        outlier_fraction: sys.outliers as f64 / pairs.len().max(1) as f64,
        link_rms: sys.link_rms(),
        iterations,
    })
}

struct Normal {
    /// With priors and the gravity prior (for the step).
    h: DMatrix<f64>,
    /// Data information only, with priors (for the covariance).
    h_data: DMatrix<f64>,
    g: DVector<f64>,
    cost: f64,
    chi2: f64,
    eff_rows: f64,
    outliers: usize,
    rms: Vec<(f64, f64, f64)>,
}

impl Normal {
    fn link_rms(&self) -> Vec<(f64, f64)> {
        self.rms
            .iter()
            .map(|(t, r, w)| if *w > 0.0 { ((t / w).sqrt(), (r / w).sqrt()) } else { (0.0, 0.0) })
            .collect()
    }
}

#[allow(clippy::too_many_arguments)]
fn build(
    kinds: &[StreamKind],
    pairs: &[Pair],
    y: &Isometry3<f64>,
    x: &[Isometry3<f64>],
    priors: &[Option<XPrior>],
    offs: &[usize],
    n: usize,
    rotation_only: bool,
    opts: &SolveOptions,
) -> Normal {
    let mut h = DMatrix::zeros(n, n);
    let mut g = DVector::zeros(n);
    let mut cost = 0.0;
    let mut chi2 = 0.0;
    let mut eff_rows = 0.0;
    let mut outliers = 0;
    let mut rms = vec![(0.0, 0.0, 0.0); kinds.len()];
    for p in pairs {
        let kind = kinds[p.link];
        let lin = linearize(kind, y, &x[p.link], p);
        let m = lin.r.len();
        let r = DVector::from_column_slice(&lin.r);
        let w = whiten(&lin.cov);
        let m2 = (r.transpose() * &w * &r)[(0, 0)].max(0.0);
        let norm = m2.sqrt();
        let k = (m as f64).sqrt() + opts.huber_margin;
        let hub = if norm <= k { 1.0 } else { k / norm };
        if hub < 1.0 {
            outliers += 1;
        }
        let wt = p.weight * hub;
        // Huber cost: quadratic inside, linear outside.
        cost += p.weight * if norm <= k { 0.5 * m2 } else { k * norm - 0.5 * k * k };
        chi2 += wt * m2;
        eff_rows += p.weight * m as f64;
        let (rt, rr) = match kind {
            StreamKind::Pose => (
                lin.r[0] * lin.r[0] + lin.r[1] * lin.r[1] + lin.r[2] * lin.r[2],
                lin.r[3] * lin.r[3] + lin.r[4] * lin.r[4] + lin.r[5] * lin.r[5],
            ),
            StreamKind::Position => (r.norm_squared(), 0.0),
            StreamKind::Orientation => (0.0, r.norm_squared()),
        };
        let e = &mut rms[p.link];
        e.0 += p.weight * rt;
        e.1 += p.weight * rr;
        e.2 += p.weight;
        let dl = lin.jx.ncols();
        let o = offs[p.link];
        let ww = &w * wt;
        let jyw = lin.jy.transpose() * &ww;
        let jxw = lin.jx.transpose() * &ww;
        let hyy = &jyw * &lin.jy;
        let hyx = &jyw * &lin.jx;
        let hxx = &jxw * &lin.jx;
        let gy = &jyw * &r;
        let gx = &jxw * &r;
        for i in 0..6 {
            g[i] += gy[i];
            for j in 0..6 {
                h[(i, j)] += hyy[(i, j)];
            }
            for j in 0..dl {
                h[(i, o + j)] += hyx[(i, j)];
                h[(o + j, i)] += hyx[(i, j)];
            }
        }
        for i in 0..dl {
            g[o + i] += gx[i];
            for j in 0..dl {
                h[(o + i, o + j)] += hxx[(i, j)];
            }
        }
    }
    // Priors on X: r = X ⊖ mean (pose), the lever arm difference or the rotation difference.
    for (l, pr) in priors.iter().enumerate() {
        let Some(pr) = pr else { continue };
        let kind = kinds[l];
        let d = link_dims(kind);
        let o = offs[l];
        let (r, j, c): (DVector<f64>, DMatrix<f64>, DMatrix<f64>) = match kind {
            StreamKind::Pose => {
                let e = se3::minus(&x[l], &pr.mean);
                let j = se3::jac_minus_wrt_a(&x[l], &pr.mean);
                (
                    DVector::from_column_slice(e.as_slice()),
                    DMatrix::from_iterator(6, 6, j.iter().copied()),
                    DMatrix::from_iterator(6, 6, pr.cov.iter().copied()),
                )
            }
            StreamKind::Position => {
                let e = x[l].translation.vector - pr.mean.translation.vector;
                (
                    DVector::from_column_slice(e.as_slice()),
                    DMatrix::identity(3, 3),
                    DMatrix::from_iterator(3, 3, block3(&pr.cov, 0, 0).iter().copied()),
                )
            }
            StreamKind::Orientation => {
                let e = so3::minus(&x[l].rotation, &pr.mean.rotation);
                let j = so3::right_jacobian_inv(&e);
                (
                    DVector::from_column_slice(e.as_slice()),
                    DMatrix::from_iterator(3, 3, j.iter().copied()),
                    DMatrix::from_iterator(3, 3, block3(&pr.cov, 3, 3).iter().copied()),
                )
            }
        };
        let w = whiten(&c);
        let jw = j.transpose() * &w;
        let hp = &jw * &j;
        let gp = &jw * &r;
        cost += 0.5 * (r.transpose() * &w * &r)[(0, 0)];
        for i in 0..d {
            g[o + i] += gp[i];
            for k in 0..d {
                h[(o + i, o + k)] += hp[(i, k)];
            }
        }
    }
    // Orientation-only: Y's translation is not a parameter; pin it.
    if rotation_only {
        for i in 0..3 {
            h[(i, i)] += 1e12;
        }
    }
    // Soft gravity prior: Y maps ext up (+Y) onto stage up. r = (R_Y e_y) × e_y ≈ tilt vector.
    if let Some(sigma) = opts.gravity_sigma {
        let up = Vector3::y();
        let u = y.rotation * up;
        let r = u.cross(&up);
        // ∂(R_Y Exp(θ) e_y)/∂θ = −R_Y [e_y]×, so ∂r/∂θ = −[e_y]×ᵀ·(−R_Y [e_y]×) = −[up]× R_Y [e_y]×.
        let j =
            -so3::hat(&up) * y.rotation.to_rotation_matrix().into_inner() * so3::hat(&up) * -1.0;
        let w = 1.0 / (sigma * sigma);
        let hp = j.transpose() * j * w;
        let gp = j.transpose() * r * w;
        cost += 0.5 * w * r.norm_squared();
        for i in 0..3 {
            g[3 + i] += gp[i];
            for k in 0..3 {
                h[(3 + i, 3 + k)] += hp[(i, k)];
            }
        }
    }
    let h_data = h.clone();
    Normal { h, h_data, g, cost, chi2, eff_rows, outliers, rms }
}

/// Projects a 3×3 matrix onto SO(3) (SVD polar factor with the det sign fixed).
pub fn project_so3(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    let svd = m.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return UnitQuaternion::identity();
    };
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    UnitQuaternion::from_matrix(&(u * d * vt))
}

/// Shah (2013) rotation part: `K = Σ R_B ⊗ R_A`; the top singular pair gives vec(R_Y) (left)
/// and vec(R_X) (right). Also returns σ₂/σ₁ of K, a free observability indicator (0 is best).
pub fn shah_rotation(
    pairs: &[(UnitQuaternion<f64>, UnitQuaternion<f64>)],
) -> Option<(UnitQuaternion<f64>, UnitQuaternion<f64>, f64)> {
    if pairs.len() < 3 {
        return None;
    }
    let mut k = SMatrix::<f64, 9, 9>::zeros();
    for (ra, rb) in pairs {
        let a = ra.to_rotation_matrix().into_inner();
        let b = rb.to_rotation_matrix().into_inner();
        k += b.kronecker(&a);
    }
    let svd = k.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut idx: Vec<usize> = (0..9).collect();
    idx.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));
    let top = idx[0];
    let ratio = svd.singular_values[idx[1]] / svd.singular_values[top].max(1e-30);
    let uy = u.column(top);
    let vx = vt.row(top).transpose();
    let my = Matrix3::from_column_slice(uy.as_slice());
    let mx = Matrix3::from_column_slice(vx.as_slice());
    // The singular vectors have an arbitrary common sign; det must be positive for a rotation.
    let sy = my.determinant();
    let sx = mx.determinant();
    let my = my * sy.signum() / sy.abs().cbrt().max(1e-30);
    let mx = mx * sx.signum() / sx.abs().cbrt().max(1e-30);
    Some((project_so3(&my), project_so3(&mx), ratio))
}

/// Shah translation part: stacks `[R_A, −I]·[t_X; t_Y] = R_Y t_B − t_A` and solves by least
/// squares (6×6 normal equations).
pub fn shah_translation(
    poses: &[(Isometry3<f64>, Isometry3<f64>)],
    ry: &UnitQuaternion<f64>,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let mut h = Matrix6::<f64>::zeros();
    let mut g = Vector6::<f64>::zeros();
    for (a, b) in poses {
        let ra = a.rotation.to_rotation_matrix().into_inner();
        let mut j = SMatrix::<f64, 3, 6>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&ra);
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-Matrix3::identity()));
        let rhs = ry * b.translation.vector - a.translation.vector;
        h += j.transpose() * j;
        g += j.transpose() * rhs;
    }
    let sol = h.try_inverse()? * g;
    Some((sol.fixed_rows::<3>(0).into_owned(), sol.fixed_rows::<3>(3).into_owned()))
}

/// Shah's closed form for one link of 6DoF pairs `(A, B)`: `(Y, X, σ₂/σ₁)`.
pub fn shah(
    poses: &[(Isometry3<f64>, Isometry3<f64>)],
) -> Option<(Isometry3<f64>, Isometry3<f64>, f64)> {
    let rots: Vec<_> = poses.iter().map(|(a, b)| (a.rotation, b.rotation)).collect();
    let (ry, rx, ratio) = shah_rotation(&rots)?;
    let (tx, ty) = shah_translation(poses, &ry)?;
    Some((
        Isometry3::from_parts(Translation3::from(ty), ry),
        Isometry3::from_parts(Translation3::from(tx), rx),
        ratio,
    ))
}

/// Kabsch/Arun with the reflection fixed: the rigid `T` minimising `Σ |a_i − T·b_i|²`.
pub fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<Isometry3<f64>> {
    if a.len() < 3 || a.len() != b.len() {
        return None;
    }
    let n = a.len() as f64;
    let ca = a.iter().sum::<Vector3<f64>>() / n;
    let cb = b.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += (q - cb) * (p - ca).transpose();
    }
    // R maps b into a: R = V·D·Uᵀ of H = Σ (b−b̄)(a−ā)ᵀ = U S Vᵀ.
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let v = vt.transpose();
    let mut d = Matrix3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = UnitQuaternion::from_matrix(&(v * d * u.transpose()));
    let t = ca - r * cb;
    Some(Isometry3::from_parts(Translation3::from(t), r))
}

/// Chordal mean of rotations (projected arithmetic mean of matrices).
pub fn mean_rotation(qs: &[UnitQuaternion<f64>]) -> UnitQuaternion<f64> {
    let mut m = Matrix3::zeros();
    for q in qs {
        m += q.to_rotation_matrix().into_inner();
    }
    project_so3(&m)
}

/// The closed-form start for a whole problem: Shah per pose link (the link with the best
/// spectral gap gives Y), Kabsch for position links (lever arms start at zero), Shah's rotation
/// part for orientation links. The remaining links' X follow from Y by averaging `A⁻¹·Y·B`.
pub fn initial_guess(
    kinds: &[StreamKind],
    pairs: &[Pair],
) -> Option<(Isometry3<f64>, Vec<Isometry3<f64>>)> {
    let nl = kinds.len();
    let mut best: Option<(f64, Isometry3<f64>)> = None;
    for (l, kind) in kinds.iter().enumerate() {
        let ps: Vec<&Pair> = pairs.iter().filter(|p| p.link == l).collect();
        if ps.len() < 4 {
            continue;
        }
        let cand = match kind {
            StreamKind::Pose => {
                let v: Vec<_> = ps.iter().map(|p| (p.a, p.b)).collect();
                shah(&v).map(|(y, _, ratio)| (ratio, y))
            }
            StreamKind::Orientation => {
                let v: Vec<_> = ps.iter().map(|p| (p.a.rotation, p.b.rotation)).collect();
                shah_rotation(&v).map(|(ry, _, ratio)| {
                    (ratio, Isometry3::from_parts(Translation3::identity(), ry))
                })
            }
            StreamKind::Position => None,
        };
        if let Some((ratio, y)) = cand {
            if best.as_ref().is_none_or(|(r, _)| ratio < *r) {
                best = Some((ratio, y));
            }
        }
    }
    let y = match best {
        Some((_, y)) => y,
        None => {
            // Position links only: Kabsch on all points, lever arms ignored for the start.
            let a: Vec<_> = pairs.iter().map(|p| p.a.translation.vector).collect();
            let b: Vec<_> = pairs.iter().map(|p| p.b.translation.vector).collect();
            kabsch(&a, &b)?
        }
    };
    let x = (0..nl).map(|l| x_given_y(kinds[l], pairs, l, &y)).collect();
    Some((y, x))
}

/// X of one link given Y: the average of `A⁻¹·Y·B` (rotation: chordal mean; translation: mean;
/// position kind: the lever arm by least squares `R_A x = Y p_B − t_A`).
pub fn x_given_y(
    kind: StreamKind,
    pairs: &[Pair],
    link: usize,
    y: &Isometry3<f64>,
) -> Isometry3<f64> {
    let ps: Vec<&Pair> = pairs.iter().filter(|p| p.link == link).collect();
    if ps.is_empty() {
        return Isometry3::identity();
    }
    match kind {
        StreamKind::Pose | StreamKind::Orientation => {
            let xs: Vec<Isometry3<f64>> = ps.iter().map(|p| p.a.inverse() * y * p.b).collect();
            let r = mean_rotation(&xs.iter().map(|x| x.rotation).collect::<Vec<_>>());
            let t = if kind == StreamKind::Pose {
                xs.iter().map(|x| x.translation.vector).sum::<Vector3<f64>>() / xs.len() as f64
            } else {
                Vector3::zeros()
            };
            Isometry3::from_parts(Translation3::from(t), r)
        }
        StreamKind::Position => {
            // x = mean over samples of R_Aᵀ (Y p_B − t_A).
            let t = ps
                .iter()
                .map(|p| {
                    p.a.rotation.inverse()
                        * (y * nalgebra::Point3::from(p.b.translation.vector)
                            - nalgebra::Point3::from(p.a.translation.vector))
                })
                .sum::<Vector3<f64>>()
                / ps.len() as f64;
            Isometry3::from_parts(Translation3::from(t), UnitQuaternion::identity())
        }
    }
}

/// Y given known X's: the average of `A·X·B⁻¹` (used to re-lock quickly after a base move).
pub fn y_given_x(
    kinds: &[StreamKind],
    pairs: &[Pair],
    x: &[Isometry3<f64>],
) -> Option<Isometry3<f64>> {
    let pose_like: Vec<Isometry3<f64>> = pairs
        .iter()
        .filter(|p| kinds[p.link] != StreamKind::Position)
        .map(|p| p.a * x[p.link] * p.b.inverse())
        .collect();
    if !pose_like.is_empty() {
        let r = mean_rotation(&pose_like.iter().map(|y| y.rotation).collect::<Vec<_>>());
        let t = if kinds.iter().all(|k| *k == StreamKind::Orientation) {
            Vector3::zeros()
        } else {
            let v: Vec<_> = pairs
                .iter()
                .filter(|p| kinds[p.link] == StreamKind::Pose)
                .map(|p| (p.a * x[p.link]).translation.vector - r * p.b.translation.vector)
                .collect();
            if v.is_empty() {
                Vector3::zeros()
            } else {
                v.iter().sum::<Vector3<f64>>() / v.len() as f64
            }
        };
        return Some(Isometry3::from_parts(Translation3::from(t), r));
    }
    let a: Vec<_> = pairs
        .iter()
        .map(|p| (p.a * nalgebra::Point3::from(x[p.link].translation.vector)).coords)
        .collect();
    let b: Vec<_> = pairs.iter().map(|p| p.b.translation.vector).collect();
    kabsch(&a, &b)
}

/// Whitened squared residual (`rᵀ Σ⁻¹ r`) and its dimension, of one pair against an answer,
/// with the noise covariance scaled by `s2` (the solve's posterior variance factor).
pub fn mahalanobis(
    kind: StreamKind,
    y: &Isometry3<f64>,
    x: &Isometry3<f64>,
    p: &Pair,
    s2: f64,
) -> (f64, usize) {
    let lin = linearize(kind, y, x, p);
    let r = DVector::from_column_slice(&lin.r);
    let w = whiten(&(lin.cov * s2.max(1e-6)));
    ((r.transpose() * w * &r)[(0, 0)].max(0.0), lin.r.len())
}
