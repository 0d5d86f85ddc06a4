//! Identification: which external stream is rigidly attached to which runtime device.
//!
//! Every external stream is paired with every runtime device. For a rigid link
//! `stage_from_device · X = stage_from_ext · ext_from_sensor` (A X = Y B) with constant X
//! (`device_from_sensor`) and Y (`stage_from_ext`); its rotation part `R_A R_X = R_Y R_B` needs
//! no calibration first. Per pair:
//!
//! - **Samples** are taken at each external sample (time `arrival − latency`, the device
//!   interpolated there), but only when the device has turned by `min_rotation_step` since the
//!   pair's previous sample (device-triggered) or the stream has (stream-triggered). Still
//!   periods add nothing. No sample is taken within `JUMP_WINDOW` of a device jump (a recentred
//!   space, a looped clip: faster than `max_jump_speed` / `max_jump_omega`): which side of it
//!   the stream's sample was true on is known only to the latency's error. A stream-triggered
//!   sample can only count *against* the pair, so sensor noise on a still user can never build
//!   a link.
//! - **Fit**: Shah's rotation-only AX = YB. `K = Σ γ^(n−i) R_B,i ⊗ R_A,i` (9×9, with forgetting
//!   γ per sample) gives `vec(R_Y) ∝ K vec(R_X)`; the top singular pair of K, reshaped and
//!   projected onto SO(3), then one alternating Procrustes step, is the fit. The fit is trusted
//!   only when the relative gap `1 − σ₂/σ₁` shows rotation about several axes.
//! - **Known base**: once a committed link of a system with positions (a fixed base; an
//!   orientation-only system's drifts in yaw) has a trusted fit (not stale, not held through a
//!   base move), its Y is the system's base. A pair of another stream of the system
//!   (even one whose device turned about one axis only) is scored against
//!   `R_X = proj(Kᵀ vec(R_Y))`, which every sample determines alone, with the share of the base's
//!   error that X cannot absorb added to the noise (`(8/3) sin²(Δ/2)` of it, Δ the device's
//!   rotation from its mean one): after the first link, later ones are a test of a constant X,
//!   not a fresh AX = YB problem. A neighbour (the neck under the head) keeps no constant X
//!   once the body moves at all, and the margins below still compare it with the rigid stream
//!   on equal data.
//!   The rotation samples a pair took before the base was known (at most `MAX_UNSCORED`, since
//!   its last reset) are scored against it, in order, as soon as it is: the base is a constant
//!   of the system, so the motion before the first link is evidence too. Such a test needs no
//!   spread, only independent samples, so with the base known (and, for the samples kept for
//!   it, before) a pair samples at `known_base_rotation_step` (1°) instead of
//!   `min_rotation_step`; the noise rule (`step_noise_ratio` times the pair's noise) still
//!   holds, so a 3° skeleton joint samples as before. The pair's own AX = YB fit, whose memory
//!   is counted in samples, takes only the coarse steps.
//! - **Evidence**: each new sample's *predictive* residual `r = Log((R_A R_X)ᵀ R_Y R_B)` against
//!   the fit of the previous samples, so a fit cannot explain away the sample it is tested on.
//!   Linked: `r ~ N(0, s²/3·I)`, `s² = σ_A² + σ_B² + ‖ω_A‖²(σ_τ² + σ_jitter²) + floor²`
//!   (mean squared angles, from the samples' covariances, the latency's sigma and the stream's
//!   measured arrival jitter); "not attached": the same with `max(k·s, floor)`. The log-likelihood
//!   ratio (nats) is added with forgetting γ, bounded below per sample.
//! - **Positions**: position-only streams, and pose streams as a second invariant, use the
//!   point relation `p_A + R_A x = M b + t` (x the lever arm, M ≈ R_Y, all linear), accumulated
//!   as whitened normal equations with the same forgetting; the predictive residual's variance
//!   includes the fit's own uncertainty, and a fit scores only once that is at most
//!   `settled_fit_ratio` of the noise. Each invariant is sampled on its own steps
//!   (`min_rotation_step` of device rotation, `min_translation_step` of device translation), and
//!   a sample's evidence is the sum of the invariants it tested; their normalised residuals are
//!   kept apart (`χ̄_rot`, `χ̄_pos`).
//! - **Stage A gate**: a pair whose `‖ω‖` correlation at the latency is below
//!   `gate_min_correlation` times what a rigid pair could reach given both streams' noise is
//!   vetoed (never gains positive evidence); a noise-dominated stream is never vetoed.
//! - Samples that arrive before the system's latency is known wait (up to `max_pending`) and
//!   are scored once it is. Until a stream has a committed link itself, the samples already fed
//!   to it (the last `max_pending`) are kept, and fed again, every pair of the stream restarting,
//!   when the latency estimate moves from the values they were fed at by more than
//!   `refeed_sigmas` sigmas (of the difference before the system has a link, of the sigma they
//!   were scored with after it, when the links fuse the latency): a first estimate can be tens
//!   of ms off while claiming a frame-scale sigma, and the samples it placed would weigh on the
//!   fits for dozens of samples.
//! - A pair whose evidence falls below `reset_llr` restarts its fit (a moved sensor is fitted
//!   afresh instead of fighting its old data).
//!
//! Decisions per system every `decision_period`: the assignment of [`super::assignment`] over
//! the evidence plus each pair's name prior (`Identifier::name_prior`: `-name_prior_nats` for
//! an orientation-only stream that its system names for another body part than the device's,
//! a suit's upper arm against the controller, which turns with it while the arm is held; the
//! prior also enters the comparisons on equal data below, and such a stream cannot cap a
//! better-named one by a misfit), where a pair that another stream's pair on the same device
//! beats decisively on equal data (the likelihood ratio below, `paired_sigmas` standard
//! deviations under it, reaching `commit_margin`) counts at most that pair's evidence minus
//! that bound: raw evidence against "not attached" also grows with samples that do not tell a
//! neighbour from the rigid stream (a neck's positions), so a neighbour sampled more often
//! would hold the device. Likewise a
//! pair whose rotation fails the consistency check below while another stream's pair on the
//! same device passes it (both on at least `min_rotation_scored` rotation samples) counts at most
//! zero: it cannot be the rigid stream, and its positions must not hold the device off one that
//! can (kinect-skeleton seed 35: a Neck at χ̄ 2.3 over 9 rotation samples, ahead on raw
//! evidence from positions, held the Head at χ̄ 0.8 off for 2 s). A committed link's own pair is
//! not capped. A pair is committed ([`LinkState::Linked`]) when its margin
//! reaches `commit_margin`, the margin being the smaller of (a) its lead over the best assignment
//! without it, with every competitor on the same device credited, for data it was never
//! tested on, the leader's own mean evidence per sample, and (b) against each competitor tested
//! on the same device, the likelihood ratio on equal data `1.5 n (χ̄_other − χ̄_this)` per
//! invariant: no constant terms, so a neighbour (an elbow next to the hand, the neck under the
//! head) cannot win by a better-conditioned fit. It must also have scored `min_scored` samples
//! spread over at least `min_scored_span` (one fast swing is one relative pose of the body,
//! however many samples it yields), have residuals consistent with its noise model per
//! invariant (3σ of the mean χ²), and, for a pose stream, its rotation must have been tested
//! on `min_rotation_scored` samples (position alone does not tell co-moving body points apart). A committed link stays while the
//! assignment still gives it and its evidence stays above `keep_llr`; in the assignment another
//! stream's pair on its device counts at most the link's own evidence unless it is decisively
//! better on equal data (hysteresis: a lead on raw sums alone does not displace it). A committed
//! link is also watched at every stream sample (not only on its informative steps): the
//! short-memory means of its residual vectors in the stage frame, whose bias a moved base shows on
//! every link within a few samples (one stage-frame rotation shared by the system's links). When
//! `base_move_links` committed links of one system go stale together (short-memory χ̄ of the steps
//! or the watch's normalised bias above `stale_chi`, onsets within `base_move_window`), the base
//! moved: every pair of the system restarts and the links are held until fresh evidence decides. A
//! link that stays stale for `base_move_window` while another link of its system keeps fitting is a
//! moved sensor: it is dropped then, its pair restarted. The reported score is the margin.
//!
//! Time base: every comparison is on the runtime's host clock (external samples at
//! `arrival − latency`); units rad, m, s; evidence in nats.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Matrix3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector3};

use crate::history::Lookup;
use crate::motion::Segment;
use crate::pipeline::{
    EstimateState, IdentificationStage, LatencyEstimate, Link, LinkState, StepContext, Streams,
};
use crate::skeleton::{segment_for_name, segment_of_role};
use crate::stream::{Measurement, StreamId, StreamKind, StreamOrigin, SystemId};
use crate::time::{Duration, Timestamp};

use super::assignment::best_assignment;
use super::kinematics::{is_jump, GRID_NS};
use super::{CorrelationConfig, Gate, SharedLinks};

type Matrix9 = SMatrix<f64, 9, 9>;
type Matrix15 = SMatrix<f64, 15, 15>;
type Vector15 = SVector<f64, 15>;

/// How far either side of a stream sample's device time a device jump keeps the sample out.
const JUMP_WINDOW: Duration = Duration(50_000_000);

/// Weight of the newest sample in the short-memory residual means.
const RECENT: f64 = 0.3;

/// The nearest rotation to a 3×3 matrix (polar decomposition, determinant +1). Scaled Newton
/// iterations `X ← ½(γX + γ⁻¹X⁻ᵀ)` (quadratic convergence, a few 3×3 inverses) when the
/// determinant is positive; the SVD otherwise.
pub fn project_to_so3(m: &Matrix3<f64>) -> Matrix3<f64> {
    let det = m.determinant();
    if det > 1e-12 * m.norm_squared().powf(1.5) {
        let mut x = *m;
        for _ in 0..12 {
            let Some(inv) = x.try_inverse() else { break };
            let g = x.determinant().abs().powf(-1.0 / 3.0);
            let next = (x * g + inv.transpose() / g) * 0.5;
            let done = (next - x).norm_squared() < 1e-24;
            x = next;
            if done {
                return x;
            }
        }
    }
    project_to_so3_svd(m)
}

fn project_to_so3_svd(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { return Matrix3::identity() };
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    u * d * vt
}

fn quat(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(project_to_so3(m)))
}

/// `B ⊗ A`, so that `(B ⊗ A) vec(X) = vec(A X Bᵀ)` with column-major `vec`.
fn kron(b: &Matrix3<f64>, a: &Matrix3<f64>) -> Matrix9 {
    let mut k = Matrix9::zeros();
    for bj in 0..3 {
        for bi in 0..3 {
            let s = b[(bi, bj)];
            for aj in 0..3 {
                for ai in 0..3 {
                    k[(3 * bi + ai, 3 * bj + aj)] = s * a[(ai, aj)];
                }
            }
        }
    }
    k
}

/// Sequential rotation-only AX = YB fit (Shah's Kronecker method) with forgetting.
#[derive(Clone, Debug)]
pub struct RotationFit {
    k: Matrix9,
    w: f64,
    n: u32,
    /// `device_from_sensor` and `stage_from_ext` rotations of the current fit.
    pub x: UnitQuaternion<f64>,
    pub y: UnitQuaternion<f64>,
    /// `1 − σ₂/σ₁` of K (diagnostic).
    pub gap: f64,
    /// Scatter of the device's rotations (rotation vectors relative to the first one, with the
    /// same forgetting): `Σ v`, `Σ v vᵀ`.
    reference: Option<UnitQuaternion<f64>>,
    sum_v: Vector3<f64>,
    sum_vv: Matrix3<f64>,
    spread: f64,
}

impl Default for RotationFit {
    fn default() -> Self {
        RotationFit {
            k: Matrix9::zeros(),
            w: 0.0,
            n: 0,
            x: UnitQuaternion::identity(),
            y: UnitQuaternion::identity(),
            gap: 0.0,
            reference: None,
            sum_v: Vector3::zeros(),
            sum_vv: Matrix3::zeros(),
            spread: 0.0,
        }
    }
}

impl RotationFit {
    /// Adds one pair `(R_A, R_B)` after forgetting the old ones by `gamma`, and refits.
    pub fn add(&mut self, a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>, gamma: f64) {
        let (ra, rb) = (a.to_rotation_matrix().into_inner(), b.to_rotation_matrix().into_inner());
        self.k = self.k * gamma + kron(&rb, &ra);
        self.w = self.w * gamma + 1.0;
        self.n += 1;
        let v = self.device_vector(a);
        self.sum_v = self.sum_v * gamma + v;
        self.sum_vv = self.sum_vv * gamma + v * v.transpose();
        self.spread = self.compute_spread();
        self.refit();
    }

    fn device_vector(&mut self, a: &UnitQuaternion<f64>) -> Vector3<f64> {
        let r = *self.reference.get_or_insert(*a);
        (r.inverse() * a).scaled_axis()
    }

    /// The second-largest RMS spread (rad) of the device's rotations about their mean: rotation
    /// about at least two axes is what makes the rig's X observable.
    pub fn spread(&self) -> f64 {
        self.spread
    }

    fn compute_spread(&self) -> f64 {
        if self.w <= 1.0 {
            return 0.0;
        }
        let mean = self.sum_v / self.w;
        let cov = self.sum_vv / self.w - mean * mean.transpose();
        let mut e: Vec<f64> = cov.symmetric_eigenvalues().iter().copied().collect();
        e.sort_by(|a, b| b.total_cmp(a));
        e[1].max(0.0).sqrt()
    }

    /// Leverage factor of a new device rotation for the predictive variance of the fit:
    /// `(1 + d²/spread²) / W`, with d its distance from the mean rotation.
    pub fn leverage(&self, a: &UnitQuaternion<f64>) -> f64 {
        let Some(r) = self.reference else { return f64::INFINITY };
        if self.w <= 0.0 {
            return f64::INFINITY;
        }
        let v = (r.inverse() * a).scaled_axis();
        let d2 = (v - self.sum_v / self.w).norm_squared();
        let sp = self.spread().max(1e-3);
        (1.0 + d2 / (sp * sp)) / self.w
    }

    /// What share of a known base's error (mean squared angle) shows in the residual of a new
    /// device rotation when X is fitted given that base: X absorbs the error at the device's
    /// mean rotation, and a rotation Δ away from it leaves `(R_Δ − I) δθ`, of mean square
    /// `(8/3) sin²(Δ/2)` times the error's for an isotropic δθ. A head that hardly turns is thus
    /// not credited with a base error it cannot see, which would hide a neighbour's misfit.
    pub fn base_error_factor(&self, a: &UnitQuaternion<f64>) -> f64 {
        let Some(r) = self.reference.filter(|_| self.w > 0.0) else { return 1.0 };
        let d = ((r.inverse() * a).scaled_axis() - self.sum_v / self.w).norm();
        8.0 / 3.0 * (0.5 * d).sin().powi(2)
    }

    /// Samples added since the last reset.
    pub fn count(&self) -> u32 {
        self.n
    }

    fn refit(&mut self) {
        // The full 9×9 SVD while the fit is young (to leave a local
        // optimum); in between, alternating Procrustes steps warm-started from the last fit
        // (each the exact optimum of one rotation given the other), a tenth of the cost.
        if self.n < 3 {
            return; // never trusted this young; nothing to fit yet
        }
        if self.n > 4 && self.n != 8 && !self.n.is_multiple_of(64) {
            for _ in 0..2 {
                let rx = self.x.to_rotation_matrix().into_inner();
                let vy = self.k * SVector::<f64, 9>::from_column_slice(rx.as_slice());
                let ry = project_to_so3(&Matrix3::from_column_slice(vy.as_slice()));
                let vx = self.k.transpose() * SVector::<f64, 9>::from_column_slice(ry.as_slice());
                self.x = quat(&Matrix3::from_column_slice(vx.as_slice()));
                self.y = quat(&ry);
            }
            return;
        }
        let svd = self.k.svd(true, true);
        let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { return };
        let sv = svd.singular_values;
        let mut order: Vec<usize> = (0..9).collect();
        order.sort_by(|&i, &j| sv[j].total_cmp(&sv[i]));
        let (i1, i2) = (order[0], order[1]);
        self.gap = if sv[i1] > 0.0 { 1.0 - sv[i2] / sv[i1] } else { 0.0 };
        let mut x = Matrix3::from_column_slice(vt.row(i1).transpose().as_slice());
        let mut y = Matrix3::from_column_slice(u.column(i1).as_slice());
        if x.determinant() < 0.0 {
            x = -x;
            y = -y;
        }
        let _ = y;
        // One alternating Procrustes step polishes the projection of the relaxed solution.
        let rx = project_to_so3(&x);
        let vy = self.k * SVector::<f64, 9>::from_column_slice(rx.as_slice());
        let ry = project_to_so3(&Matrix3::from_column_slice(vy.as_slice()));
        let vx = self.k.transpose() * SVector::<f64, 9>::from_column_slice(ry.as_slice());
        self.x = quat(&Matrix3::from_column_slice(vx.as_slice()));
        self.y = quat(&ry);
    }

    /// The best `device_from_sensor` rotation given a known `stage_from_ext` rotation `y`: the
    /// Procrustes solution `proj(Kᵀ vec(R_Y))`. Each sample determines X on its own once Y is
    /// known, so this needs no spread of the device's rotations.
    pub fn x_given_y(&self, y: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        let ry = y.to_rotation_matrix().into_inner();
        let vx = self.k.transpose() * SVector::<f64, 9>::from_column_slice(ry.as_slice());
        quat(&Matrix3::from_column_slice(vx.as_slice()))
    }

    /// Forgotten number of samples behind the fit.
    pub fn weight(&self) -> f64 {
        self.w
    }

    /// Squared angle (rad²) of `(R_A R_X)ᵀ R_Y R_B` for a new pair under the current fit.
    pub fn residual_sq(&self, a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
        let e = (a * self.x).inverse() * (self.y * b);
        let ang = e.angle();
        ang * ang
    }

    /// RMS residual angle (rad) of the accumulated pairs under the current fit:
    /// `Σ w θ² ≈ ½ Σ w ‖R_A X − Y R_B‖²_F = 3W − vec(Y)ᵀ K vec(X)`.
    pub fn rms(&self) -> f64 {
        if self.w <= 0.0 {
            return 0.0;
        }
        let rx = self.x.to_rotation_matrix().into_inner();
        let ry = self.y.to_rotation_matrix().into_inner();
        let vx = SVector::<f64, 9>::from_column_slice(rx.as_slice());
        let vy = SVector::<f64, 9>::from_column_slice(ry.as_slice());
        ((3.0 * self.w - vy.dot(&(self.k * vx))) / self.w).max(0.0).sqrt()
    }
}

/// Sequential fit of the point relation `p_A + R_A x = M b + t` for a position-only stream
/// (unknowns `[vec(M); t; x]`), whitened, with forgetting, positions relative to the first pair.
#[derive(Clone, Debug, Default)]
pub struct PositionFit {
    n: Matrix15,
    g: Vector15,
    count: u32,
    theta: Option<(Vector15, Matrix15)>,
    origin: Option<(Vector3<f64>, Vector3<f64>)>,
}

impl PositionFit {
    fn rows(&self, ra: &Matrix3<f64>, b: &Vector3<f64>) -> SMatrix<f64, 3, 15> {
        let b = b - self.origin.map_or(Vector3::zeros(), |o| o.1);
        let mut j = SMatrix::<f64, 3, 15>::zeros();
        for r in 0..3 {
            for c in 0..3 {
                j[(r, 3 * c + r)] = b[c];
            }
            j[(r, 9 + r)] = 1.0;
            for c in 0..3 {
                j[(r, 12 + c)] = -ra[(r, c)];
            }
        }
        j
    }

    /// Predictive residual `(|r|², predictive variance of the fit)` for a new pair.
    fn predict(
        &self,
        ra: &Matrix3<f64>,
        pa: &Vector3<f64>,
        b: &Vector3<f64>,
    ) -> Option<(f64, f64)> {
        self.predict_vec(ra, pa, b).map(|(r, v)| (r.norm_squared(), v))
    }

    /// Predictive residual vector (stage frame, m) and the fit's predictive variance (m²), or
    /// `None` before the fit exists.
    fn predict_vec(
        &self,
        ra: &Matrix3<f64>,
        pa: &Vector3<f64>,
        b: &Vector3<f64>,
    ) -> Option<(Vector3<f64>, f64)> {
        let (theta, cov) = self.theta.as_ref()?;
        let j = self.rows(ra, b);
        let p = pa - self.origin.map_or(Vector3::zeros(), |o| o.0);
        Some((p - j * theta, (j * cov * j.transpose()).trace()))
    }

    fn add(&mut self, ra: &Matrix3<f64>, pa: &Vector3<f64>, b: &Vector3<f64>, s2: f64, gamma: f64) {
        if self.origin.is_none() {
            self.origin = Some((*pa, *b));
        }
        let j = self.rows(ra, b);
        let p = pa - self.origin.map_or(Vector3::zeros(), |o| o.0);
        self.n = self.n * gamma + j.transpose() * j / s2;
        self.g = self.g * gamma + j.transpose() * p / s2;
        self.count += 1;
        // Weak priors: M near any rotation is unknown (tiny ridge), the lever arm is ~0 ± 0.5 m.
        let mut n = self.n;
        for i in 0..12 {
            n[(i, i)] += 1e-6;
        }
        for i in 12..15 {
            n[(i, i)] += 4.0;
        }
        self.theta = n.cholesky().map(|c| (c.solve(&self.g), c.inverse()));
    }
}

#[derive(Clone, Debug)]
struct Pair {
    device: StreamId,
    rot: RotationFit,
    /// Every rotation sample the pair took (at the known-base step where that applies), for
    /// the constant X given a known base; `rot` takes the coarse steps only.
    xfit: RotationFit,
    pos: PositionFit,
    /// Device and stream poses at the pair's previous rotation / position sample.
    last_a: Option<Isometry3<f64>>,
    last_b: Option<Isometry3<f64>>,
    /// Device and stream poses at the pair's previous rotation sample of any kind, including
    /// those kept only for a base (at the known-base step).
    last_a_fine: Option<Isometry3<f64>>,
    last_b_fine: Option<Isometry3<f64>>,
    last_a_pos: Option<Isometry3<f64>>,
    last_b_pos: Option<Isometry3<f64>>,
    llr: f64,
    /// Samples scored since the last reset.
    scored: u32,
    /// Device times of the first and the latest sample scored since the last reset.
    scored_span: Option<(Timestamp, Timestamp)>,
    /// Forgotten sums of the normalised predictive residuals `|r|²/s²` and of their weights:
    /// about 1 for a rigid link whatever the noise, more for a neighbour that only mostly
    /// follows the device (a wrist).
    chi: f64,
    chi_w: f64,
    /// The same for the position residuals of a pose stream (its rotation ones are above).
    chi_pos: f64,
    chi_pos_w: f64,
    /// Short-memory means of the normalised residuals (rotation, position): a fit that was
    /// right and suddenly is not (a bumped base, a moved sensor) shows here within samples.
    recent_rot: f64,
    recent_pos: f64,
    /// Forgotten count of the samples scored since the last reset (the weight behind `llr`).
    w: f64,
    /// Stage A vetoed the pair's latest sample.
    vetoed: bool,
    /// Forgotten count of every sample this pair was tested on, by a fit or by the stage-A gate,
    /// kept across resets: a pair reset for failing was tested. What it lacks against another
    /// stream's pair on the same device is data it was never tested on.
    tested: f64,
    /// Rotation samples not yet scored, waiting for the system's base.
    unscored: VecDeque<Unscored>,
    /// The residuals at every sample while the pair is a committed link (reset when it becomes
    /// one, and with the pair).
    watch: Watch,
}

impl Pair {
    fn new(device: StreamId) -> Self {
        Pair {
            device,
            rot: RotationFit::default(),
            xfit: RotationFit::default(),
            pos: PositionFit::default(),
            last_a: None,
            last_b: None,
            last_a_fine: None,
            last_b_fine: None,
            last_a_pos: None,
            last_b_pos: None,
            llr: 0.0,
            scored: 0,
            scored_span: None,
            chi: 0.0,
            chi_w: 0.0,
            chi_pos: 0.0,
            chi_pos_w: 0.0,
            recent_rot: 1.0,
            recent_pos: 1.0,
            w: 0.0,
            tested: 0.0,
            vetoed: false,
            unscored: VecDeque::new(),
            watch: Watch::default(),
        }
    }

    fn reset(&mut self) {
        let tested = self.tested;
        *self = Pair::new(self.device);
        self.tested = tested;
    }

    /// Adds one sample's evidence `l` (nats, the sum over the invariants it tested), taken at
    /// device time `t`.
    fn record(&mut self, l: f64, t: Timestamp, gamma: f64) {
        self.llr = self.llr * gamma + l;
        self.w = self.w * gamma + 1.0;
        self.tested = self.tested * gamma + 1.0;
        self.scored += 1;
        let first = self.scored_span.map_or(t, |s| s.0);
        self.scored_span = Some((first, t));
    }

    /// The evidence of one rotation residual `r2` (rad²) against its predicted variance `s2`,
    /// kept in the rotation residual means. A stream-triggered sample only counts against.
    fn score_rotation(
        &mut self,
        cfg: &CorrelationConfig,
        r2: f64,
        s2: f64,
        device_triggered: bool,
    ) -> f64 {
        let null2 =
            (cfg.null_scale * cfg.null_scale * s2).max(cfg.null_floor_rot * cfg.null_floor_rot);
        let mut l = sample_llr(r2, s2, null2).max(cfg.min_sample_llr);
        if !device_triggered {
            l = l.min(0.0);
        }
        self.chi = self.chi * cfg.forgetting + r2 / s2;
        self.chi_w = self.chi_w * cfg.forgetting + 1.0;
        self.recent_rot = (1.0 - RECENT) * self.recent_rot + RECENT * r2 / s2;
        l
    }

    /// Keeps a rotation sample for the system's base (the newest `MAX_UNSCORED`).
    fn keep_unscored(&mut self, u: Unscored) {
        if self.unscored.len() == MAX_UNSCORED {
            self.unscored.pop_front();
        }
        self.unscored.push_back(u);
    }

    /// Scores, in order, the rotation samples the pair took before its system's base was known,
    /// as they would have been scored had it been known then: each against the X of the samples
    /// before it. The base is a constant of the system (a moved base restarts every pair), so
    /// it holds for them too, and the motion before the first link is evidence like the motion
    /// after it.
    fn replay_unscored(&mut self, cfg: &CorrelationConfig, base: &KnownBase) {
        let mut fit = RotationFit::default();
        for u in std::mem::take(&mut self.unscored) {
            if fit.count() > 0 {
                let x = fit.x_given_y(&base.y);
                let r = (u.a * x).angle_to(&(base.y * u.b));
                let s2 =
                    (u.s2 + base.var * fit.base_error_factor(&u.a)) * (1.0 + 1.0 / fit.weight());
                let l = self.score_rotation(cfg, r * r, s2, u.device_triggered);
                self.record(l, u.time, cfg.forgetting);
            }
            fit.add(&u.a, &u.b, cfg.forgetting);
        }
    }
}

/// The most unscored samples a pair keeps for its base: with forgetting 0.97 a sample older
/// than ~1/(1 − γ) ≈ 33 samples weighs little.
const MAX_UNSCORED: usize = 32;

/// A rotation sample a pair added to its fit before it could score it (no trusted fit of its
/// own and no known base): device and stream rotations, the base-less predicted variance
/// (rad²), whether the device triggered it, and its device time.
#[derive(Clone, Copy, Debug)]
struct Unscored {
    a: UnitQuaternion<f64>,
    b: UnitQuaternion<f64>,
    s2: f64,
    device_triggered: bool,
    time: Timestamp,
}

#[derive(Clone, Copy, Debug)]
struct Pending {
    time: Timestamp,
    pose: Isometry3<f64>,
    /// Mean squared rotation / position error of the sample (rad², m²).
    var_rot: f64,
    var_pos: f64,
}

#[derive(Clone, Debug)]
struct ExtStream {
    id: StreamId,
    system: SystemId,
    kind: StreamKind,
    /// The body part an orientation-only stream's own name says it is on (`segment_for_name`),
    /// if any: the name prior of [`Identifier::name_prior`].
    segment: Option<Segment>,
    pairs: Vec<Pair>,
    pending: VecDeque<Pending>,
    /// Samples already fed to the pairs while the system had no committed link (the last
    /// `max_pending` of them), with the range of latencies they were fed at and the smallest
    /// sigma claimed for those: if the latency then moves by more than that sigma allows, they
    /// were compared with the wrong device poses and are fed again.
    fed: VecDeque<Pending>,
    fed_at: Option<FedAt>,
    linked: Option<StreamId>,
    link: Link,
    last_arrival: Option<Timestamp>,
    interval_mean: f64,
    interval_var: f64,
    /// When this stream's committed link's fit went stale (onset, device time; cleared when it
    /// fits again).
    stale_at: Option<Timestamp>,
    /// The link is held through a base move until fresh evidence confirms or refutes it.
    held: bool,
}

impl ExtStream {
    /// A stream just registered: one fresh pair per device in `pairs`, nothing fed, no link.
    fn new(id: StreamId, system: SystemId, kind: StreamKind, pairs: Vec<Pair>) -> Self {
        ExtStream {
            id,
            system,
            kind,
            segment: None,
            pairs,
            pending: VecDeque::new(),
            fed: VecDeque::new(),
            fed_at: None,
            linked: None,
            link: Link {
                stream: id,
                device: None,
                state: LinkState::Candidate,
                score: 0.0,
                device_from_sensor: None,
            },
            last_arrival: None,
            interval_mean: 0.0,
            interval_var: 0.0,
            stale_at: None,
            held: false,
        }
    }
}

/// Weight of the newest sample in a committed link's [`Watch`].
const WATCH: f64 = 0.3;

/// Samples a [`Watch`] needs before its bias test counts.
const WATCH_MIN: u32 = 5;

/// The residuals of a committed link at *every* stream sample (not only on the informative
/// steps that feed the fits), as short-memory means of the residual vectors in the stage frame
/// (rad, m). A moved base shifts every sample of every link of the system by one constant
/// stage-frame rotation `R_Y Δ R_Yᵀ` (and a shift of the positions), which a mean of the
/// vectors shows within a few samples, long before the squared residuals of the steps exceed
/// the noise: an 8° bump under 3° of noise is 8° of bias against about 1.4° of noise in the
/// mean. Each mean is tested against its own variance: the noise part shrinks with averaging,
/// the systematic part (timing, the fit's own error, the model floor) does not.
#[derive(Clone, Copy, Debug, Default)]
struct Watch {
    rot: Vector3<f64>,
    rot_noise: f64,
    rot_sys: f64,
    n_rot: u32,
    pos: Vector3<f64>,
    pos_noise: f64,
    pos_sys: f64,
    n_pos: u32,
    /// Device times of the first and the latest sample watched.
    first: Option<Timestamp>,
    last: Option<Timestamp>,
}

impl Watch {
    /// Adds one residual vector `r` of noise variance `noise` (its independent part, mean
    /// squared norm) and systematic variance `sys`.
    fn add(
        m: &mut Vector3<f64>,
        vn: &mut f64,
        vs: &mut f64,
        n: &mut u32,
        r: Vector3<f64>,
        noise: f64,
        sys: f64,
    ) {
        *m = *m * (1.0 - WATCH) + r * WATCH;
        *vn = *vn * (1.0 - WATCH).powi(2) + noise * WATCH * WATCH;
        *vs = *vs * (1.0 - WATCH) + sys * WATCH;
        *n += 1;
    }

    fn add_rot(&mut self, r: Vector3<f64>, noise: f64, sys: f64) {
        Self::add(
            &mut self.rot,
            &mut self.rot_noise,
            &mut self.rot_sys,
            &mut self.n_rot,
            r,
            noise,
            sys,
        );
    }

    fn add_pos(&mut self, r: Vector3<f64>, noise: f64, sys: f64) {
        Self::add(
            &mut self.pos,
            &mut self.pos_noise,
            &mut self.pos_sys,
            &mut self.n_pos,
            r,
            noise,
            sys,
        );
    }

    /// The larger of the normalised squared means, rotation and position (about 1 or less for
    /// a link that still fits; 0 until enough samples).
    fn bias_chi(&self) -> f64 {
        // Under the noise alone the mean's squared norm is about its noise variance (the
        // squared weights' sum times the samples' variance) plus what systematic errors
        // (weighted like the samples, not averaged down) add: about 1, and a bias shows above.
        let z = |m: &Vector3<f64>, vn: f64, vs: f64, n: u32| {
            if n < WATCH_MIN || vn + vs <= 0.0 {
                0.0
            } else {
                m.norm_squared() / (vn + vs)
            }
        };
        z(&self.rot, self.rot_noise, self.rot_sys, self.n_rot).max(z(
            &self.pos,
            self.pos_noise,
            self.pos_sys,
            self.n_pos,
        ))
    }
}

/// The latencies (s) a stream's retained samples were fed at: lowest, highest, and the smallest
/// sigma (s) the estimate claimed for any of them.
#[derive(Clone, Copy, Debug)]
struct FedAt {
    lo: f64,
    hi: f64,
    sigma: f64,
}

impl FedAt {
    fn with(self, latency: f64, sigma: f64) -> Self {
        FedAt { lo: self.lo.min(latency), hi: self.hi.max(latency), sigma: self.sigma.min(sigma) }
    }

    /// Whether the samples must be fed again now that the estimate is `latency` ± `sigma` (s).
    /// Before the system has a link: when it moved by more than `refeed_sigmas` sigmas of the
    /// difference (or a grid step). After it (for a stream not linked itself): when it moved by
    /// more than `refeed_sigmas` of the sigma the samples were *scored* with, or a grid step.
    /// The system's links then fuse the latency, so the estimate is the better one, and the
    /// samples' residuals hold a timing error their noise model did not allow for: a 30 Hz
    /// head fed at 59.2 ± 0.98 ms while the truth is 65 ms fails the consistency check for
    /// seconds after the hands linked.
    fn moved_beyond(
        &self,
        latency: f64,
        sigma: f64,
        system_linked: bool,
        refeed_sigmas: f64,
    ) -> bool {
        let moved = (latency - self.lo).abs().max((latency - self.hi).abs());
        let scale = if system_linked { self.sigma } else { self.sigma.hypot(sigma) };
        moved > (refeed_sigmas * scale).min(GRID_NS as f64 * 1e-9)
    }
}

/// A system's `stage_from_ext` rotation as a committed link's trusted fit gives it: the other
/// streams of the system are then tested for a constant `device_from_sensor` alone.
#[derive(Clone, Copy, Debug)]
struct KnownBase {
    system: SystemId,
    /// The stream whose link gave it (its own pairs keep their own fits).
    source: StreamId,
    y: UnitQuaternion<f64>,
    /// Mean squared angle of its error (rad²): the fit's RMS residual over its weight.
    var: f64,
}

/// What one external sample is scored against besides the devices: the system's latency sigma,
/// its known base (if any) and the stage-A gates.
struct SystemView<'a> {
    sigma_tau_s: f64,
    base: Option<KnownBase>,
    gates: &'a [Gate],
}

/// The identification stage.
#[derive(Debug)]
pub struct Identifier {
    cfg: CorrelationConfig,
    shared: SharedLinks,
    ext: Vec<ExtStream>,
    devices: Vec<(StreamId, StreamKind)>,
    /// The body part each device is on (head and hands; a generic tracker: none).
    device_segments: Vec<(StreamId, Option<Segment>)>,
    next_decision: Option<Timestamp>,
    bases: Vec<KnownBase>,
}

pub(super) fn variances(m: &Measurement) -> (f64, f64) {
    match m {
        Measurement::Pose { cov, .. } => {
            (cov[(3, 3)] + cov[(4, 4)] + cov[(5, 5)], cov[(0, 0)] + cov[(1, 1)] + cov[(2, 2)])
        }
        Measurement::Position { cov, .. } => (0.0, cov.trace()),
        Measurement::Orientation { cov, .. } => (cov.trace(), 0.0),
    }
}

/// The mean squared rotation and position error a runtime device's samples carry.
fn device_variances(streams: &Streams, id: StreamId) -> (f64, f64) {
    streams.get(id).and_then(|s| s.latest).map_or((0.0, 0.0), |s| variances(&s.value))
}

impl Identifier {
    pub fn new(cfg: CorrelationConfig, shared: SharedLinks) -> Self {
        Identifier {
            cfg,
            shared,
            ext: Vec::new(),
            devices: Vec::new(),
            device_segments: Vec::new(),
            next_decision: None,
            bases: Vec::new(),
        }
    }

    fn sync_registry(&mut self, streams: &Streams) {
        for (id, s) in streams.runtime() {
            if !self.devices.iter().any(|d| d.0 == id) && s.info.kind == StreamKind::Pose {
                self.devices.push((id, s.info.kind));
                let segment = match s.info.origin {
                    StreamOrigin::Runtime { role } => segment_of_role(role),
                    StreamOrigin::External { .. } => None,
                };
                self.device_segments.push((id, segment));
                for e in &mut self.ext {
                    e.pairs.push(Pair::new(id));
                }
            }
        }
        for (id, s) in streams.all() {
            let Some(system) = s.info.system() else { continue };
            if self.ext.iter().any(|e| e.id == id) {
                continue;
            }
            let pairs = self.devices.iter().map(|d| Pair::new(d.0)).collect();
            let mut e = ExtStream::new(id, system, s.info.kind, pairs);
            // Only an orientation-only stream's name is a prior: its rotation is all there is
            // to tell a limb held still from a rigid attachment, while streams with positions
            // have the lever arm (measured on kinect-skeleton: the prior there only moved the
            // Head's link times, both ways, through the early latency).
            if s.info.kind == StreamKind::Orientation {
                e.segment = segment_for_name(&s.info.name);
            }
            self.ext.push(e);
        }
    }

    /// Feeds one external sample, already on the runtime's time base (`t_dev`), to all pairs.
    fn process(
        cfg: &CorrelationConfig,
        streams: &Streams,
        e: &mut ExtStream,
        p: &Pending,
        t_dev: Timestamp,
        view: &SystemView<'_>,
    ) {
        let (sigma_tau_s, gates) = (view.sigma_tau_s, view.gates);
        let base = view.base.filter(|b| b.source != e.id);
        let jitter_var = (e.interval_var / 2.0).max(0.0);
        // The noise variance of this stream's and the devices' speed series (the symmetric
        // difference over ±h of two independent noisy samples, per axis).
        let h2 = (2.0 * cfg.speed_half_span.as_secs_f64()).powi(2);
        let var = if e.kind.has_rotation() { p.var_rot } else { p.var_pos };
        let noise_speed = |device: StreamId| {
            let (dr, dp) = device_variances(streams, device);
            let dvar = if e.kind.has_rotation() { dr } else { dp };
            (2.0 * var / (3.0 * h2), 2.0 * dvar / (3.0 * h2))
        };
        for pair in &mut e.pairs {
            // Stage A: angular speeds that do not even correlate cannot be one rigid body.
            let gated = gates.iter().any(|g| {
                g.stream == e.id
                    && g.device == pair.device
                    && g.correlation < cfg.gate_min_correlation * rigid_correlation(g, noise_speed)
            });
            if gated && e.linked != Some(pair.device) {
                // Stage A vetoes: no positive evidence survives it.
                pair.llr = pair.llr.min(0.0);
                pair.tested = pair.tested * cfg.forgetting + 1.0;
                pair.vetoed = true;
                continue;
            }
            pair.vetoed = false;
            let Some(hist) = streams.get(pair.device).map(|s| &s.history) else { continue };
            let Some(a) = hist.query(t_dev, Duration(-1)).into_value() else { continue };
            // A device that jumped near `t_dev` (a recentred space, a looped clip): the stream's
            // sample, true on one side of the jump to within the timing's error, cannot be
            // paired with the device's pose there (interpolated across the jump, or on the other
            // side), and one such sample cost a rigid head link its evidence.
            if jumped_near(hist, t_dev, cfg) {
                continue;
            }
            let (var_a_rot, var_a_pos) = device_variances(streams, pair.device);
            // Device angular and linear speed, for the timing part of the residual.
            let dt = Duration::from_millis(10);
            let (omega, speed) = match (
                hist.query(t_dev - dt, Duration(-1)),
                hist.query(t_dev + dt, Duration(-1)),
            ) {
                (x, y) if !matches!(x, Lookup::Empty) && !matches!(y, Lookup::Empty) => {
                    let (x, y) = (x.into_value().unwrap_or(a), y.into_value().unwrap_or(a));
                    (
                        x.rotation.angle_to(&y.rotation) / 0.02,
                        (y.translation.vector - x.translation.vector).norm() / 0.02,
                    )
                }
                _ => (0.0, 0.0),
            };
            let timing = sigma_tau_s * sigma_tau_s + jitter_var;
            if e.linked == Some(pair.device) {
                let dev_var = (var_a_rot, var_a_pos);
                Self::watch_link(cfg, e.kind, pair, base, &a, p, dev_var, (omega, speed, timing));
                pair.watch.first.get_or_insert(t_dev);
                pair.watch.last = Some(t_dev);
            }
            // Each invariant the stream carries is tested on its own informative steps: a pose
            // stream's rotation and its position are two measurements of one rigid link, so a
            // head that translates a lot but turns little still gathers evidence.
            let mut l_sum: Option<f64> = None;
            if e.kind.has_rotation() {
                let angle = |l: Option<Isometry3<f64>>, r: &UnitQuaternion<f64>| {
                    l.map_or(f64::INFINITY, |l| l.rotation.angle_to(r))
                };
                let (da, db) =
                    (angle(pair.last_a, &a.rotation), angle(pair.last_b, &p.pose.rotation));
                let dfa = angle(pair.last_a_fine, &a.rotation);
                let dfb = angle(pair.last_b_fine, &p.pose.rotation);
                let noise = (var_a_rot + p.var_rot).sqrt();
                let young = pair.rot.count() < cfg.min_fit_samples;
                // A pair of a system whose base is known is tested for a constant X alone,
                // which one axis of motion already shows and one earlier sample already
                // fits; its own AX = YB fit, which needs rotation about two axes and is then
                // still less certain, is not used.
                let known = base.filter(|_| pair.xfit.count() > 0);
                let own = !young
                    && known.is_none()
                    && pair.rot.spread() >= cfg.min_fit_spread.max(cfg.spread_noise_ratio * noise);
                // Device and stream steps for a floor: at least `step_noise_ratio` times the
                // pair's noise, and a stream-triggered one 4σ of the stream's own.
                let steps = |floor: f64| {
                    let step_a = floor.max(cfg.step_noise_ratio * noise);
                    (step_a, step_a.max(4.0 * p.var_rot.sqrt()))
                };
                let (step_a, step_b) = steps(cfg.min_rotation_step);
                let (fine_a, fine_b) = steps(cfg.known_base_rotation_step);
                // The pair's own AX = YB fit takes the coarse steps only (its memory is counted
                // in samples, and its spread decides which link gives the base).
                let coarse = da >= step_a || db >= step_b;
                // A constant-X test against a known base, and the samples a pair of a system
                // with positions (which gets a base at its first link) keeps for one, take the
                // known-base step: a smaller turn is already a new test of the constant X, and
                // a head that turns slowly before the hand's link brings more samples to it.
                let fine = known.is_some() || (!own && e.kind.has_position());
                let (take, device_triggered) = if fine {
                    (dfa >= fine_a || dfb >= fine_b, dfa >= fine_a)
                } else {
                    (coarse, da >= step_a)
                };
                if take {
                    let s2 = var_a_rot
                        + p.var_rot
                        + omega * omega * timing
                        + cfg.model_floor_rot * cfg.model_floor_rot;
                    // The fit's own error adds to the prediction's (regression leverage; with Y
                    // known every sample tells X alike, so it is 1/W), and so does the known
                    // base's.
                    let scored = match known {
                        Some(b) => {
                            pair.replay_unscored(cfg, &b);
                            let x = pair.xfit.x_given_y(&b.y);
                            let r = (a.rotation * x).angle_to(&(b.y * p.pose.rotation));
                            let base_var = b.var * pair.xfit.base_error_factor(&a.rotation);
                            Some(((s2 + base_var) * (1.0 + 1.0 / pair.xfit.weight()), r * r))
                        }
                        None if own => {
                            pair.unscored.clear();
                            Some((
                                s2 * (1.0 + pair.rot.leverage(&a.rotation).min(4.0)),
                                pair.rot.residual_sq(&a.rotation, &p.pose.rotation),
                            ))
                        }
                        None => {
                            pair.keep_unscored(Unscored {
                                a: a.rotation,
                                b: p.pose.rotation,
                                s2,
                                device_triggered,
                                time: t_dev,
                            });
                            None
                        }
                    };
                    if let Some((s2, r2)) = scored {
                        *l_sum.get_or_insert(0.0) +=
                            pair.score_rotation(cfg, r2, s2, device_triggered);
                    }
                    pair.xfit.add(&a.rotation, &p.pose.rotation, cfg.forgetting);
                    pair.last_a_fine = Some(a);
                    pair.last_b_fine = Some(p.pose);
                }
                if coarse {
                    pair.rot.add(&a.rotation, &p.pose.rotation, cfg.forgetting);
                    pair.last_a = Some(a);
                    pair.last_b = Some(p.pose);
                }
            }
            if e.kind.has_position() {
                let da = pair.last_a_pos.map_or(f64::INFINITY, |l| {
                    (l.translation.vector - a.translation.vector).norm()
                });
                let step_b = cfg.min_translation_step.max(4.0 * p.var_pos.sqrt());
                let db = pair.last_b_pos.map_or(f64::INFINITY, |l| {
                    (l.translation.vector - p.pose.translation.vector).norm()
                });
                let device_triggered = da >= cfg.min_translation_step;
                if device_triggered || db >= step_b {
                    let ra = a.rotation.to_rotation_matrix().into_inner();
                    let s2 = var_a_pos
                        + p.var_pos
                        + speed * speed * timing
                        + cfg.model_floor_pos * cfg.model_floor_pos;
                    if let Some((r2, fit_var)) =
                        pair.pos.predict(&ra, &a.translation.vector, &p.pose.translation.vector)
                    {
                        // Scored only once the fit predicts well within the noise: an early
                        // fit still settling scores its own error, not the link.
                        if pair.pos.count >= 6 && fit_var <= cfg.settled_fit_ratio * s2 {
                            let s2p = s2 + fit_var;
                            let null2 = (cfg.null_scale * cfg.null_scale * s2p)
                                .max(cfg.null_floor_pos * cfg.null_floor_pos);
                            let mut l = sample_llr(r2, s2p, null2).max(cfg.min_sample_llr);
                            if !device_triggered {
                                l = l.min(0.0);
                            }
                            *l_sum.get_or_insert(0.0) += l;
                            pair.recent_pos = (1.0 - RECENT) * pair.recent_pos + RECENT * r2 / s2p;
                            if e.kind.has_rotation() {
                                pair.chi_pos = pair.chi_pos * cfg.forgetting + r2 / s2p;
                                pair.chi_pos_w = pair.chi_pos_w * cfg.forgetting + 1.0;
                            } else {
                                pair.chi = pair.chi * cfg.forgetting + r2 / s2p;
                                pair.chi_w = pair.chi_w * cfg.forgetting + 1.0;
                            }
                        }
                    }
                    pair.pos.add(
                        &ra,
                        &a.translation.vector,
                        &p.pose.translation.vector,
                        s2,
                        cfg.forgetting,
                    );
                    pair.last_a_pos = Some(a);
                    pair.last_b_pos = Some(p.pose);
                }
            }
            if let Some(l) = l_sum {
                pair.record(l, t_dev, cfg.forgetting);
            }
            if e.linked == Some(pair.device) {
                // The onset of staleness: when the fit stopped explaining the samples.
                if pair.recent_rot.max(pair.recent_pos).max(pair.watch.bias_chi()) > cfg.stale_chi {
                    e.stale_at.get_or_insert(t_dev);
                } else {
                    e.stale_at = None;
                }
            }
            if pair.llr < cfg.reset_llr {
                pair.reset();
            }
        }
    }

    /// Adds a committed link's residuals at this sample to its [`Watch`], against the fit the
    /// pair is scored with (the known base's X given Y, or its own trusted AX = YB fit) and its
    /// settled position fit. Nothing is added to the fits.
    #[allow(clippy::too_many_arguments)]
    fn watch_link(
        cfg: &CorrelationConfig,
        kind: StreamKind,
        pair: &mut Pair,
        base: Option<KnownBase>,
        a: &Isometry3<f64>,
        p: &Pending,
        (var_a_rot, var_a_pos): (f64, f64),
        (omega, speed, timing): (f64, f64, f64),
    ) {
        if kind.has_rotation() {
            let noise = var_a_rot + p.var_rot;
            let fit = match base.filter(|_| pair.rot.count() > 0) {
                Some(b) => Some((
                    pair.rot.x_given_y(&b.y),
                    b.y,
                    b.var * pair.rot.base_error_factor(&a.rotation) + noise / pair.rot.weight(),
                )),
                None if pair.rot.count() >= cfg.min_fit_samples
                    && pair.rot.spread() >= cfg.min_fit_spread =>
                {
                    Some((pair.rot.x, pair.rot.y, noise * pair.rot.leverage(&a.rotation).min(4.0)))
                }
                None => None,
            };
            if let Some((x, y, fit_var)) = fit {
                let sys = omega * omega * timing + cfg.model_floor_rot.powi(2) + fit_var;
                let r = ((a.rotation * x) * (y * p.pose.rotation).inverse()).scaled_axis();
                pair.watch.add_rot(r, noise, sys);
            }
        }
        if kind.has_position() && pair.pos.count >= 6 {
            let ra = a.rotation.to_rotation_matrix().into_inner();
            let b = &p.pose.translation.vector;
            if let Some((r, fit_var)) = pair.pos.predict_vec(&ra, &a.translation.vector, b) {
                let noise = var_a_pos + p.var_pos;
                let sys = speed * speed * timing + cfg.model_floor_pos.powi(2);
                // Only a settled fit, as for scoring: one still settling watches its own error.
                if fit_var <= cfg.settled_fit_ratio * (noise + sys) {
                    pair.watch.add_pos(r, noise, sys + fit_var);
                }
            }
        }
    }

    /// A moved base (a bumped camera) changes `stage_from_ext` for every stream of the system
    /// at once: every committed link's fit goes stale together (its recent normalised residuals
    /// jump above `stale_chi`). When at least `base_move_links` committed links of one system go
    /// stale with onsets within `base_move_window` of the latest, that is the base, not the
    /// sensors: every pair of the system restarts from scratch (no pair keeps a stale fit, none
    /// gets a head start), and the links are held until fresh evidence confirms or refutes each.
    /// One stale link alone is a moved sensor ([`Self::drop_moved_sensors`]). Onsets come from
    /// each link's [`Watch`] at every sample, so a bump shows on all links within a few samples
    /// of each other, not at each link's next informative step (0.5 s apart and more on a
    /// skeleton whose hands and head step at different times).
    fn detect_base_move(&mut self) {
        let cfg = &self.cfg;
        let mut systems: Vec<SystemId> = self.ext.iter().map(|e| e.system).collect();
        systems.sort();
        systems.dedup();
        for sys in systems {
            let stale: Vec<Timestamp> = self
                .ext
                .iter()
                .filter(|e| e.system == sys && e.linked.is_some())
                .filter_map(|e| e.stale_at)
                .collect();
            let Some(&hi) = stale.iter().max() else { continue };
            let recent = |t: &Timestamp| hi - *t <= cfg.base_move_window;
            if stale.iter().filter(|t| recent(t)).count() < cfg.base_move_links {
                Self::drop_moved_sensors(cfg, &mut self.ext, sys);
                continue;
            }
            for e in self.ext.iter_mut().filter(|e| e.system == sys) {
                // A link that went stale well before the others is a sensor that moved on its
                // own: not held (its restarted pair then drops it).
                e.held = e.linked.is_some() && e.stale_at.is_none_or(|t| recent(&t));
                e.stale_at = None;
                for p in &mut e.pairs {
                    *p = Pair::new(p.device);
                }
            }
        }
    }

    /// A committed link that has stayed stale at every sample for `base_move_window` while
    /// another committed link of its system kept fitting over the same time is a sensor that
    /// moved on its own, not the base (which would have shown in every link's [`Watch`] within
    /// that window): it is dropped now, and its pair restarts, instead of waiting for the
    /// forgotten evidence to fall below `keep_llr`. A system with one committed link cannot
    /// tell the two apart and keeps the usual way.
    fn drop_moved_sensors(cfg: &CorrelationConfig, ext: &mut [ExtStream], sys: SystemId) {
        // The first and latest samples a committed link's watch has seen.
        let watched = |e: &ExtStream| {
            e.linked.and_then(|d| e.pairs.iter().find(|p| p.device == d)).and_then(|p| {
                let w = &p.watch;
                Some((w.first?, w.last?)).filter(|_| w.n_rot.max(w.n_pos) >= WATCH_MIN)
            })
        };
        let fresh: Vec<(StreamId, Timestamp, Timestamp)> = ext
            .iter()
            .filter(|e| e.system == sys && !e.held && e.stale_at.is_none())
            .filter_map(|e| watched(e).map(|(first, last)| (e.id, first, last)))
            .collect();
        for e in ext.iter_mut().filter(|e| e.system == sys && !e.held) {
            let (Some(t0), Some((_, last))) = (e.stale_at, watched(e)) else { continue };
            let since = t0 + cfg.base_move_window;
            // Another link must have fitted over the whole time: one committed since the onset
            // (a moved tracker relinked meanwhile) says nothing about the base then.
            let kept_fitting = |&(id, first, l): &(StreamId, Timestamp, Timestamp)| {
                id != e.id && first <= t0 && l >= since
            };
            if last < since || !fresh.iter().any(kept_fitting) {
                continue;
            }
            if let Some(p) = e.linked.and_then(|d| e.pairs.iter_mut().find(|p| p.device == d)) {
                p.reset();
            }
            e.linked = None;
            e.stale_at = None;
        }
    }

    /// Each system's base from its best committed link: one whose own rotation fit is trusted
    /// and still explains its samples (not held through a base move, not stale), the one with
    /// the least uncertain Y. Only for systems with positions (a camera, lighthouses): an
    /// orientation-only system's base drifts in yaw, so one link's Y does not hold for another
    /// stream's samples, and with a drifting base an upper arm beside a hand looked rigid.
    fn update_bases(&mut self) {
        let cfg = &self.cfg;
        self.bases.clear();
        for e in self.ext.iter().filter(|e| e.kind.has_position()) {
            let Some(p) = e.linked.filter(|_| !e.held && e.stale_at.is_none()).and_then(|d| {
                e.pairs.iter().find(|p| {
                    p.device == d
                        && p.rot.count() >= cfg.min_fit_samples
                        && p.rot.spread() >= cfg.min_fit_spread
                })
            }) else {
                continue;
            };
            // Its error: the fit's leverage a radian from the mean rotation, `(1 + 1/spread²)/W`,
            // times its mean squared residual (a base fitted on little spread is less certain).
            let spread = p.rot.spread();
            let var = p.rot.rms().powi(2) * (1.0 + 1.0 / (spread * spread)) / p.rot.weight();
            let b = KnownBase { system: e.system, source: e.id, y: p.rot.y, var };
            match self.bases.iter_mut().find(|k| k.system == e.system) {
                Some(k) if k.var > var => *k = b,
                Some(_) => {}
                None => self.bases.push(b),
            }
        }
        // The samples taken before a base was known are scored as soon as it is, not at each
        // pair's next sample: a head that stops turning when the hand's link comes still has
        // its earlier turns.
        for e in &mut self.ext {
            let Some(b) = self.bases.iter().find(|b| b.system == e.system && b.source != e.id)
            else {
                continue;
            };
            for p in &mut e.pairs {
                p.replay_unscored(cfg, b);
            }
        }
    }

    fn decide(&mut self) {
        self.detect_base_move();
        let cfg = &self.cfg;
        let mut systems: Vec<SystemId> = self.ext.iter().map(|e| e.system).collect();
        systems.sort();
        systems.dedup();
        for sys in systems {
            let idx: Vec<usize> =
                (0..self.ext.len()).filter(|&i| self.ext[i].system == sys).collect();
            let scores = self.equal_data_scores(&idx);
            let (assigned, _) = best_assignment(&scores);
            let margin = self.paired_margins(&idx, &scores, &assigned);
            let assigned_dev: Vec<Option<StreamId>> = assigned
                .iter()
                .enumerate()
                .map(|(k, a)| a.map(|j| self.ext[idx[k]].pairs[j].device))
                .collect();
            for (k, &i) in idx.iter().enumerate() {
                let e = &mut self.ext[i];
                let best = assigned[k].map(|j| (e.pairs[j].device, margin[k].unwrap_or(0.0), j));
                let keep = e.linked.and_then(|d| {
                    let j = e.pairs.iter().position(|p| p.device == d)?;
                    (assigned[k] == Some(j) && e.pairs[j].llr >= cfg.keep_llr).then_some(d)
                });
                // Commit only a pair that has been tested on a few samples and whose residuals are
                // as small as its noise model says (3σ bound of the mean of χ²₃/3 over them).
                // Each invariant on its own: a rigid-looking position must not hide a rotation
                // that does not fit (a neighbour joint), nor the other way round.
                let consistent = |chi: f64, w: f64| consistent_mean(chi, w, cfg.consistency_sigmas);
                // A pose stream's position alone does not tell body points apart (a translating
                // body carries an elbow and the head alike, and the lever arm is unobservable
                // while the device hardly turns): its rotation must have been tested too.
                let rotation_tested =
                    |p: &Pair| e.kind != StreamKind::Pose || p.chi_w >= cfg.min_rotation_scored;
                let min_span = if e.kind == StreamKind::Orientation {
                    cfg.min_orientation_span
                } else {
                    cfg.min_scored_span
                };
                let committable = |p: &Pair| {
                    p.scored >= cfg.min_scored
                        && p.scored_span.is_some_and(|s| s.1 - s.0 >= min_span)
                        && rotation_tested(p)
                        && consistent(p.chi, p.chi_w)
                        && consistent(p.chi_pos, p.chi_pos_w)
                };
                // A link held through a base move stays until its fresh evidence is either
                // enough to keep it the usual way or clearly against it, or another stream takes
                // the device.
                let held = e.held.then_some(()).and(e.linked).filter(|&d| {
                    let Some(p) = e.pairs.iter().find(|p| p.device == d) else { return false };
                    let taken =
                        assigned_dev.iter().enumerate().any(|(k2, a)| k2 != k && *a == Some(d));
                    p.llr > -cfg.keep_llr && p.llr < cfg.keep_llr && !taken
                });
                let was = e.linked;
                e.linked = match best {
                    Some((d, m, j)) if m >= cfg.commit_margin && committable(&e.pairs[j]) => {
                        Some(d)
                    }
                    _ => keep.or(held),
                };
                e.held &= held.is_some() && e.linked == held;
                if e.linked != was {
                    // A new link's watch starts with it (a pair linked before may carry one).
                    if let Some(p) =
                        e.linked.and_then(|d| e.pairs.iter_mut().find(|p| p.device == d))
                    {
                        p.watch = Watch::default();
                    }
                    e.stale_at = None;
                }
                let (device, score) = match (e.linked, best) {
                    (Some(d), Some((bd, m, _))) if bd == d => (Some(d), m),
                    (Some(d), _) => (Some(d), 0.0),
                    (None, Some((bd, m, _))) => (Some(bd), m),
                    (None, None) => (None, 0.0),
                };
                e.link = Link {
                    stream: e.id,
                    device,
                    state: if e.linked.is_some() {
                        LinkState::Linked
                    } else {
                        LinkState::Candidate
                    },
                    score,
                    device_from_sensor: None,
                };
            }
        }
        self.update_bases();
    }

    /// The evidence of a system's pairs (`idx` its streams) for the assignment: each pair's
    /// accumulated log-likelihood ratio, except that a pair which another stream's pair on the
    /// same device beats decisively on equal data ([`decisive_lead`]: the lower bound of the
    /// paired term [`paired_term`] reaches `commit_margin`) counts at most that pair's evidence
    /// minus that bound. Every pair's evidence is against "not attached",
    /// which a neighbour joint (the neck under the head) is not: it follows the device, so its
    /// position samples, which do not tell co-moving body points apart, gain as much as the rigid
    /// stream's, and a neighbour sampled more often (its own motion triggers samples, its fit
    /// restarted less) out-scores it on raw sums while its rotation misfits. Between two streams
    /// tested on one device the likelihood ratio on equal data is the one that discriminates.
    /// A pair whose rotation misfits where another stream's fits ([`rotation_misfit_against`])
    /// counts at most zero, for the same reason.
    /// A committed link's own pair is not capped: keeping it is decided by its own evidence
    /// (`keep_llr`) and by the assignment, and the paired term of two nearly rigid streams (a
    /// hand and its elbow) fluctuates by several nats.
    fn equal_data_scores(&self, idx: &[usize]) -> Vec<Vec<f64>> {
        let mut scores: Vec<Vec<f64>> = idx
            .iter()
            .map(|&i| {
                self.ext[i].pairs.iter().map(|p| p.llr + self.name_prior(i, p.device)).collect()
            })
            .collect();
        for (k2, &i2) in idx.iter().enumerate() {
            let e2 = &self.ext[i2];
            for (j, other) in e2.pairs.iter().enumerate() {
                if other.vetoed || e2.linked == Some(other.device) {
                    continue;
                }
                for (k, &i) in idx.iter().enumerate() {
                    if k == k2 {
                        continue;
                    }
                    let Some(lead) = self.ext[i].pairs.iter().find(|p| p.device == other.device)
                    else {
                        continue;
                    };
                    let priors =
                        (self.name_prior(i, other.device), self.name_prior(i2, other.device));
                    if let Some(cap) = equal_data_cap(&self.cfg, lead, other, priors) {
                        scores[k2][j] = scores[k2][j].min(cap);
                    }
                    // Hysteresis: a committed link that its own evidence keeps loses its device
                    // only to a stream decisively better on equal data, not to one ahead on raw
                    // sums alone.
                    let incumbent =
                        self.ext[i].linked == Some(other.device) && lead.llr >= self.cfg.keep_llr;
                    if incumbent
                        && decisive_lead(&self.cfg, other, lead, priors.1 - priors.0).is_none()
                    {
                        scores[k2][j] = scores[k2][j].min(lead.llr + priors.0 - INCUMBENT_EDGE);
                    }
                }
            }
        }
        scores
    }

    /// The prior log-odds of stream `ext[i]` on `device` from their names: `-name_prior_nats`
    /// when the stream's name and the device's role put them on different body parts, else 0.
    fn name_prior(&self, i: usize, device: StreamId) -> f64 {
        let on = self.device_segments.iter().find(|d| d.0 == device).and_then(|d| d.1);
        match (self.ext[i].segment, on) {
            (Some(a), Some(b)) if a != b => -self.cfg.name_prior_nats,
            _ => 0.0,
        }
    }

    /// The margin of each assigned pair `(s, d)` as a likelihood ratio against streams tested on
    /// the same data: another stream's pair on `d` that was tested on less data than `(s, d)`
    /// scored (it started later, or its fit was not yet trusted) is credited, on the samples it
    /// lacks, with `(s, d)`'s own mean evidence per sample, so the margin only counts what the
    /// leader has shown over the competitor on equal data. Absence of evidence against a
    /// neighbour (the Neck against the Head joint for the headset) is then no margin.
    fn paired_margins(
        &self,
        idx: &[usize],
        scores: &[Vec<f64>],
        assigned: &[Option<usize>],
    ) -> Vec<Option<f64>> {
        assigned
            .iter()
            .enumerate()
            .map(|(k, a)| {
                let j = (*a)?;
                let lead = &self.ext[idx[k]].pairs[j];
                let per_sample = if lead.w > 0.0 { (lead.llr / lead.w).max(0.0) } else { 0.0 };
                let min_n = self.cfg.min_rotation_scored;
                let mut s = scores.to_vec();
                for (k2, &i2) in idx.iter().enumerate() {
                    if k2 == k {
                        continue;
                    }
                    if let Some(p) = self.ext[i2].pairs.iter().position(|p| p.device == lead.device)
                    {
                        // A competitor the leader beats on equal data (capped in
                        // `equal_data_scores`) counts at most as the leader on the leader's data,
                        // less what it lost on the data both have: the credit does not lift it
                        // above that.
                        let other = &self.ext[i2].pairs[p];
                        s[k2][p] += (lead.w - other.tested).max(0.0) * per_sample;
                        let linked = self.ext[i2].linked == Some(lead.device);
                        let priors = (
                            self.name_prior(idx[k], lead.device),
                            self.name_prior(i2, lead.device),
                        );
                        if let Some(cap) =
                            equal_data_cap(&self.cfg, lead, other, priors).filter(|_| !linked)
                        {
                            s[k2][p] = s[k2][p].min(cap);
                        }
                    }
                }
                let (_, with) = best_assignment(&s);
                s[k][j] = f64::NEG_INFINITY;
                let (_, without) = best_assignment(&s);
                let mut margin = with - without;
                // Against each competitor tested on the same device: the likelihood ratio of
                // "this stream is the rigid one" over "that one is", on equal amounts of data
                // and under the same noise model, `1.5 n (χ̄_other − χ̄_this)` per invariant
                // (χ̄ the mean normalised residual). It needs no constant terms, which depend on
                // each fit's conditioning and would let a neighbour with a better-conditioned
                // fit (an elbow beside the hand, the neck under the head) outscore the rigid one.
                for (k2, &i2) in idx.iter().enumerate() {
                    if k2 == k {
                        continue;
                    }
                    let Some(other) = self.ext[i2].pairs.iter().find(|p| p.device == lead.device)
                    else {
                        continue;
                    };
                    if other.vetoed {
                        continue;
                    }
                    if let Some((t, _)) = paired_term(lead, other, min_n) {
                        let priors =
                            self.name_prior(idx[k], lead.device) - self.name_prior(i2, lead.device);
                        margin = margin.min(t + priors);
                    }
                }
                Some(margin)
            })
            .collect()
    }

    /// The rotation-only fit of a pair (`device_from_sensor`, `stage_from_ext` rotations and
    /// RMS residual in rad), once it is trusted: a free starting point for calibration.
    pub fn rotation_fit(
        &self,
        stream: StreamId,
        device: StreamId,
    ) -> Option<(UnitQuaternion<f64>, UnitQuaternion<f64>, f64)> {
        let e = self.ext.iter().find(|e| e.id == stream)?;
        let p = e.pairs.iter().find(|p| p.device == device)?;
        (p.rot.count() >= self.cfg.min_fit_samples && p.rot.spread() >= self.cfg.min_fit_spread)
            .then(|| (p.rot.x, p.rot.y, p.rot.rms()))
    }

    /// The evidence of every pair of a stream, by device (a development and test aid).
    pub fn evidence(&self, stream: StreamId) -> Vec<PairEvidence> {
        self.ext
            .iter()
            .find(|e| e.id == stream)
            .map(|e| {
                e.pairs
                    .iter()
                    .map(|p| PairEvidence {
                        device: p.device,
                        llr: p.llr,
                        scored: p.scored,
                        chi_rot: p.chi / p.chi_w.max(1.0),
                        n_rot: p.chi_w,
                        chi_pos: p.chi_pos / p.chi_pos_w.max(1.0),
                        n_pos: p.chi_pos_w,
                        weight: p.w,
                        tested: p.tested,
                        recent_rot: p.recent_rot,
                        recent_pos: p.recent_pos,
                    })
                    .collect()
            })
            .unwrap_or_default()
    }
}

/// One pair's evidence as [`Identifier::evidence`] reports it.
#[derive(Clone, Copy, Debug)]
pub struct PairEvidence {
    pub device: StreamId,
    /// Accumulated log-likelihood ratio against "not attached" (nats, with forgetting).
    pub llr: f64,
    /// Samples scored since the pair's last reset.
    pub scored: u32,
    /// Mean normalised rotation residual (of the position for a position-only stream) and its
    /// forgotten sample count.
    pub chi_rot: f64,
    pub n_rot: f64,
    /// Mean normalised position residual of a pose stream and its forgotten sample count.
    pub chi_pos: f64,
    pub n_pos: f64,
    /// Forgotten count of the samples behind `llr`, and of every sample the pair was tested on.
    pub weight: f64,
    pub tested: f64,
    /// Short-memory means of the normalised rotation and position residuals.
    pub recent_rot: f64,
    pub recent_pos: f64,
}

/// The likelihood ratio (nats) of "`lead`'s stream is the rigid one on this device" over
/// "`other`'s is", on equal amounts of data and under the same noise model: `1.5 n (χ̄_other −
/// χ̄_lead)` per invariant (χ̄ the mean normalised residual, n the smaller sample weight), summed
/// over the invariants both were tested on at least `min_n` times; `None` if none. It has no
/// constant terms, which depend on each fit's conditioning. With it, its standard deviation
/// from the spread of the two means: a sample's normalised residual is a non-central `χ²₃/3`
/// of mean m, whose variance is `(4m − 2)/3` (2/3 for a rigid stream, more for a neighbour whose
/// bend biases its residuals), the mean of w of them varies by `1/w` of that; m is taken as at
/// least 1, the rigid case, so a lucky low mean does not claim precision.
fn paired_term(lead: &Pair, other: &Pair, min_n: f64) -> Option<(f64, f64)> {
    let term = |a: f64, aw: f64, b: f64, bw: f64| {
        let n = aw.min(bw);
        let var = |m: f64, w: f64| (4.0 * (m / w).max(1.0) - 2.0) / (3.0 * w);
        (n >= min_n)
            .then(|| (1.5 * n * (b / bw - a / aw), 2.25 * n * n * (var(a, aw) + var(b, bw))))
    };
    let rot = term(lead.chi, lead.chi_w, other.chi, other.chi_w);
    let pos = term(lead.chi_pos, lead.chi_pos_w, other.chi_pos, other.chi_pos_w);
    let (t, var) = match (rot, pos) {
        (None, None) => return None,
        (a, b) => {
            let (a, b) = (a.unwrap_or((0.0, 0.0)), b.unwrap_or((0.0, 0.0)));
            (a.0 + b.0, a.1 + b.1)
        }
    };
    Some((t, var.sqrt()))
}

/// How far below a committed link's evidence a competitor that is not decisively better on
/// equal data is held ([`Identifier::equal_data_scores`]), nats: enough to break the tie.
const INCUMBENT_EDGE: f64 = 0.5;

/// Whether the device of `hist` moved faster than any body part between two of its poses within
/// [`JUMP_WINDOW`] of `t` (`max_jump_omega`, `max_jump_speed` over their time apart).
fn jumped_near(hist: &crate::history::PoseHistory, t: Timestamp, cfg: &CorrelationConfig) -> bool {
    let (lo, hi) = (t - JUMP_WINDOW, t + JUMP_WINDOW);
    let mut prev: Option<(Timestamp, &Isometry3<f64>)> = None;
    for (ts, pose) in hist.range(lo, hi) {
        if prev.is_some_and(|p| is_jump(p, (ts, pose), 1e-3, (true, true), cfg)) {
            return true;
        }
        prev = Some((ts, pose));
    }
    false
}

/// Whether a mean normalised residual `chi / w` is within `sigmas` standard deviations of a
/// rigid pair's (the 3σ bound of the mean of χ²₃/3 over `w` samples).
fn consistent_mean(chi: f64, w: f64, sigmas: f64) -> bool {
    let n = w.max(1.0);
    chi / n <= 1.0 + sigmas * (2.0 / (3.0 * n)).sqrt()
}

/// Whether `other`'s rotation fails the consistency check on at least `min_n` samples while
/// `lead`'s, on the same device and as many samples, passes it: `other` cannot be the rigid
/// stream there, however much position evidence (which does not tell co-moving body points
/// apart) it gathered, so it must not hold the device against `lead` in the assignment.
fn rotation_misfit_against(cfg: &CorrelationConfig, lead: &Pair, other: &Pair) -> bool {
    let min_n = cfg.min_rotation_scored;
    !lead.vetoed
        && lead.chi_w >= min_n
        && other.chi_w >= min_n
        && consistent_mean(lead.chi, lead.chi_w, cfg.consistency_sigmas)
        && consistent_mean(lead.chi_pos, lead.chi_pos_w, cfg.consistency_sigmas)
        && !consistent_mean(other.chi, other.chi_w, cfg.consistency_sigmas)
}

/// The most `other`'s pair may count in the assignment against `lead`'s on the same device
/// (see [`Identifier::equal_data_scores`]): `lead`'s evidence less its decisive lead on equal
/// data ([`decisive_lead`]), and zero if `other`'s rotation misfits where `lead`'s fits
/// ([`rotation_misfit_against`]); `None` if neither applies.
/// `priors` are the two pairs' name priors ([`Identifier::name_prior`]): they add to the lead on
/// equal data, and a stream named for another body part cannot cap one named for the device's
/// by a misfit.
fn equal_data_cap(
    cfg: &CorrelationConfig,
    lead: &Pair,
    other: &Pair,
    priors: (f64, f64),
) -> Option<f64> {
    let (pl, po) = priors;
    let decisive = decisive_lead(cfg, lead, other, pl - po).map(|t| lead.llr + pl - t);
    let misfit = (pl >= po && rotation_misfit_against(cfg, lead, other)).then_some(po);
    match (decisive, misfit) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// `lead`'s lead over `other` on equal data when it is decisive: the lower bound
/// `T − paired_sigmas · σ_T` of [`paired_term`], if that reaches `commit_margin`. The raw
/// evidence of the two is then not compared (see [`Identifier::equal_data_scores`]).
fn decisive_lead(cfg: &CorrelationConfig, lead: &Pair, other: &Pair, prior: f64) -> Option<f64> {
    if lead.vetoed || other.vetoed {
        return None;
    }
    let (t, sd) = paired_term(lead, other, cfg.min_rotation_scored)?;
    Some(t + prior - cfg.paired_sigmas * sd).filter(|&t| t >= cfg.commit_margin)
}

/// The highest correlation a rigid pair's speed series can reach when both carry white noise
/// of the given variances (`noise(device) = (stream, device)` noise variances): the product of
/// each series' signal-to-total ratio, `√(1 − σ²_noise / σ²_series)`.
fn rigid_correlation(g: &Gate, noise: impl Fn(StreamId) -> (f64, f64)) -> f64 {
    let (ns, nd) = noise(g.device);
    let part = |noise: f64, total: f64| {
        if total > 0.0 {
            (1.0 - noise / total).max(0.0).sqrt()
        } else {
            0.0
        }
    };
    part(ns, g.stream_var) * part(nd, g.device_var)
}

/// Log-likelihood ratio (nats) of a residual with mean squared angle `r2` under an isotropic
/// 3-D Gaussian of mean square `s2` (linked) against one of mean square `null2`.
pub fn sample_llr(r2: f64, s2: f64, null2: f64) -> f64 {
    1.5 * (null2 / s2).ln() - 1.5 * r2 * (1.0 / s2 - 1.0 / null2)
}

impl IdentificationStage for Identifier {
    fn step(&mut self, ctx: &StepContext<'_>, latency: &[LatencyEstimate]) -> Vec<Link> {
        self.sync_registry(ctx.streams);
        for s in ctx.fresh {
            let Some(e) = self.ext.iter_mut().find(|e| e.id == s.stream) else { continue };
            if let Some(last) = e.last_arrival {
                let d = (s.arrival - last).as_secs_f64();
                // Arrival intervals tell the jitter (σ_interval² = 2 σ_jitter²); dropouts and
                // bursts beyond 3× the mean interval are not jitter.
                if e.interval_mean == 0.0 {
                    e.interval_mean = d;
                } else if d > 0.0 && d < 3.0 * e.interval_mean {
                    let dm = d - e.interval_mean;
                    e.interval_mean += 0.02 * dm;
                    e.interval_var = 0.98 * (e.interval_var + 0.02 * dm * dm);
                }
            }
            e.last_arrival = Some(s.arrival);
            let (var_rot, var_pos) = variances(&s.value);
            let mut pose = s.value.as_pose();
            pose.rotation = UnitQuaternion::new_normalize(pose.rotation.into_inner());
            e.pending.push_back(Pending { time: s.time(), pose, var_rot, var_pos });
        }
        let device_latest = self
            .devices
            .iter()
            .filter_map(|d| ctx.streams.get(d.0)?.history.latest().map(|x| x.0))
            .min();
        let cfg = &self.cfg;
        let gates = self.shared.lock().map(|s| s.gates.clone()).unwrap_or_default();
        let mut linked_systems: Vec<SystemId> =
            self.ext.iter().filter(|e| e.linked.is_some()).map(|e| e.system).collect();
        linked_systems.sort();
        linked_systems.dedup();
        for e in &mut self.ext {
            let lat = latency.iter().find(|l| l.system == e.system);
            let usable = |l: &&LatencyEstimate| {
                l.state != EstimateState::Unknown && l.sigma <= cfg.max_latency_sigma
            };
            let system_linked = linked_systems.contains(&e.system);
            // A stream linked itself rests on its samples; one not yet linked keeps them.
            let own_unlinked = e.linked.is_none();
            if !own_unlinked {
                e.fed.clear();
                e.fed_at = None;
            }
            // Samples fed at a latency the estimate has since left (its first values, from a
            // few windows, can be tens of ms off while claiming frame-scale sigmas) were
            // compared with the wrong device poses: their residuals hold `‖ω‖ Δτ`, which the
            // noise model did not allow for, and they would weigh on the fits for dozens of
            // samples. While the stream is not linked itself (nothing committed rests on its
            // pairs), every pair of the stream restarts and they are fed again at the new
            // latency (see `FedAt::moved_beyond` for when). A linked stream's samples are not
            // kept: a later move is a real change, which the links' staleness handles.
            if let (Some(l), Some(at)) = (lat.filter(usable), e.fed_at) {
                let (tau, sigma) = (l.latency.as_secs_f64(), l.sigma.as_secs_f64());
                if own_unlinked && at.moved_beyond(tau, sigma, system_linked, cfg.refeed_sigmas) {
                    for p in &mut e.pairs {
                        *p = Pair::new(p.device);
                    }
                    for p in std::mem::take(&mut e.fed).into_iter().rev() {
                        e.pending.push_front(p);
                    }
                    e.fed_at = None;
                }
            }
            // Until the latency is known, samples wait (the motion before it is evidence too);
            // only the last `max_pending` of them, which the device histories still cover.
            let newest = e.pending.back().map(|p| p.time);
            if let Some(newest) = newest {
                while e.pending.front().is_some_and(|p| newest - p.time > cfg.max_pending) {
                    e.pending.pop_front();
                }
            }
            let Some(lat) = lat.filter(usable) else { continue };
            let Some(dev_t) = device_latest else {
                e.pending.clear();
                continue;
            };
            if let Some(newest) = newest {
                while e.fed.front().is_some_and(|p| newest - p.time > cfg.max_pending) {
                    e.fed.pop_front();
                }
            }
            if e.fed.is_empty() {
                e.fed_at = None;
            }
            let (tau, sigma) = (lat.latency.as_secs_f64(), lat.sigma.as_secs_f64());
            while let Some(p) = e.pending.front().copied() {
                let t_dev = p.time - lat.latency;
                if t_dev > dev_t {
                    break;
                }
                e.pending.pop_front();
                if own_unlinked {
                    e.fed.push_back(p);
                    e.fed_at = Some(
                        e.fed_at.map_or(FedAt { lo: tau, hi: tau, sigma }, |f| f.with(tau, sigma)),
                    );
                }
                let view = SystemView {
                    sigma_tau_s: lat.sigma.as_secs_f64(),
                    base: self.bases.iter().find(|b| b.system == e.system).copied(),
                    gates: &gates,
                };
                Self::process(cfg, ctx.streams, e, &p, t_dev, &view);
            }
        }
        if self.next_decision.is_none_or(|t| ctx.now >= t) {
            self.next_decision = Some(ctx.now + self.cfg.decision_period);
            self.decide();
        }
        let links: Vec<Link> = self.ext.iter().map(|e| e.link).collect();
        if let Ok(mut s) = self.shared.lock() {
            s.links.clone_from(&links);
        }
        links
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::random_rotation_up_to;
    use rand::SeedableRng;

    #[test]
    fn kronecker_fit_recovers_x_and_y_and_scores_zero() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let x = random_rotation_up_to(&mut rng, 3.0);
        let y = random_rotation_up_to(&mut rng, 3.0);
        let mut fit = RotationFit::default();
        for _ in 0..10 {
            let a = random_rotation_up_to(&mut rng, 3.0);
            // A X = Y B  =>  B = Y⁻¹ A X.
            let b = y.inverse() * a * x;
            fit.add(&a, &b, 1.0);
        }
        assert!(fit.x.angle_to(&x) < 1e-9, "{}", fit.x.angle_to(&x));
        assert!(fit.y.angle_to(&y) < 1e-9);
        assert!(fit.rms() < 1e-6 && fit.spread() > 0.3, "{} {}", fit.rms(), fit.spread());
        let a = random_rotation_up_to(&mut rng, 3.0);
        assert!(fit.residual_sq(&a, &(y.inverse() * a * x)) < 1e-16);
        // A rotation about one axis only leaves X undetermined: the gap says so.
        let mut single = RotationFit::default();
        for k in 0..10 {
            let a = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3 * k as f64);
            single.add(&a, &(y.inverse() * a * x), 1.0);
        }
        assert!(single.gap < 0.05 && single.spread() < 1e-6, "{} {}", single.gap, single.spread());
    }

    /// A device turning about z by `step` per sample, `n` samples 0.1 s apart, and a stream on it
    /// (`b = Y⁻¹ a X`) that also bends about x by `bend_per_sample` per sample, with `noise` rad.
    struct Turning {
        x: UnitQuaternion<f64>,
        y: UnitQuaternion<f64>,
        n: usize,
        step: f64,
        noise: f64,
        bend_per_sample: f64,
    }

    /// A pair that took `truth`'s samples before its base was known, then scored against `base`.
    fn replayed_against(
        cfg: &CorrelationConfig,
        base: &KnownBase,
        truth: &Turning,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Pair {
        let Turning { x, y, n, step, noise, bend_per_sample } = *truth;
        let mut pair = Pair::new(StreamId(0));
        for i in 0..n {
            let a = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), step * i as f64);
            let bend =
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), bend_per_sample * i as f64);
            let b = y.inverse() * a * x * bend * random_rotation_up_to(rng, noise);
            pair.unscored.push_back(Unscored {
                a,
                b,
                s2: 2.0 * noise * noise,
                device_triggered: true,
                time: Timestamp::from_secs_f64(0.1 * i as f64),
            });
        }
        pair.replay_unscored(cfg, base);
        pair
    }

    /// Samples a pair took before its system's base was known are scored once it is, each
    /// against the X of the samples before it: a rigid stream gains evidence from a rotation
    /// about one axis, a neighbour whose offset changes (a joint that bends) loses it.
    #[test]
    fn samples_before_the_base_are_scored_against_it() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let cfg = CorrelationConfig::default();
        let x = random_rotation_up_to(&mut rng, 3.0);
        let y = random_rotation_up_to(&mut rng, 3.0);
        let noise = 0.1f64.to_radians();
        let base = KnownBase { system: SystemId(0), source: StreamId(9), y, var: noise * noise };
        let replayed = |bend_per_sample: f64, rng: &mut rand_chacha::ChaCha8Rng| {
            let truth = Turning { x, y, n: 12, step: 0.09, noise, bend_per_sample };
            replayed_against(&cfg, &base, &truth, rng)
        };
        let rigid = replayed(0.0, &mut rng);
        assert!(rigid.unscored.is_empty());
        assert_eq!(rigid.scored, 11, "the first sample only gives X");
        assert_eq!(
            rigid.scored_span,
            Some((Timestamp::from_secs_f64(0.1), Timestamp::from_secs_f64(1.1)))
        );
        assert!(rigid.llr > cfg.commit_margin, "rigid: {}", rigid.llr);
        assert!(rigid.chi / rigid.chi_w < 3.0, "rigid: {}", rigid.chi / rigid.chi_w);
        let bent = replayed(2f64.to_radians(), &mut rng);
        assert!(bent.llr < 0.0, "bending neighbour: {}", bent.llr);
    }

    /// A base's error shows in a stream's rotation residuals only as far as the device turns
    /// from its mean rotation (X absorbs the rest): scored with that share of the error, a rigid
    /// stream under a 4° base error stays consistent while a neighbour bending 1° per sample
    /// stands out, which the whole base error added to every sample would hide.
    #[test]
    fn a_base_error_is_counted_only_where_the_device_turns() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let cfg = CorrelationConfig::default();
        let x = random_rotation_up_to(&mut rng, 3.0);
        let y = random_rotation_up_to(&mut rng, 3.0);
        let noise = 0.5f64.to_radians();
        let error = 4f64.to_radians();
        let wrong_y =
            UnitQuaternion::from_scaled_axis(crate::math::random_unit_vector(&mut rng) * error) * y;
        let base =
            KnownBase { system: SystemId(0), source: StreamId(9), y: wrong_y, var: error * error };
        let replayed = |bend_per_sample: f64, rng: &mut rand_chacha::ChaCha8Rng| {
            let truth = Turning { x, y, n: 16, step: 0.05, noise, bend_per_sample };
            let pair = replayed_against(&cfg, &base, &truth, rng);
            pair.chi / pair.chi_w
        };
        let rigid = replayed(0.0, &mut rng);
        assert!(rigid < 2.0, "rigid: {rigid}");
        let bent = replayed(1f64.to_radians(), &mut rng);
        assert!(bent > 3.0, "bending neighbour: {bent}");
        // The share is that of `(R_Δ − I) δθ`: none at the mean rotation, 8/3 sin²(Δ/2) away.
        let mut fit = RotationFit::default();
        for k in [-1.0, 1.0] {
            fit.add(&UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.2 * k), &y, 1.0);
        }
        assert!(fit.base_error_factor(&UnitQuaternion::identity()) < 1e-12);
        let f = fit.base_error_factor(&UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.6));
        assert!((f - 8.0 / 3.0 * 0.3f64.sin().powi(2)).abs() < 1e-9, "{f}");
    }

    #[test]
    fn a_noisy_stream_is_not_vetoed_for_a_low_speed_correlation() {
        let gate = |stream_var: f64| Gate {
            stream: StreamId(1),
            device: StreamId(0),
            correlation: 0.15,
            stream_var,
            device_var: 1.0,
        };
        // Noise variance 0.9 of the stream's 1.0: a rigid pair could only reach ~0.3.
        let noise = |_| (0.9, 0.001);
        let noisy = rigid_correlation(&gate(1.0), noise);
        assert!(noisy > 0.25 && noisy < 0.35, "{noisy}");
        // A clean stream could reach ~1, so 0.15 is far below a rigid pair's correlation.
        let clean = rigid_correlation(&gate(1.0), |_| (0.001, 0.001));
        assert!(clean > 0.99, "{clean}");
        let cfg = CorrelationConfig::default();
        assert!(0.15 >= cfg.gate_min_correlation * noisy, "noisy stream: no veto");
        assert!(0.15 < cfg.gate_min_correlation * clean, "clean stream: veto");
    }

    /// A pose stream of one system with one pair per device, for the decision tests.
    fn ext_stream(id: u32, pairs: Vec<Pair>) -> ExtStream {
        ExtStream::new(StreamId(id), SystemId(0), StreamKind::Pose, pairs)
    }

    /// A pair on `device` scored as a pose stream would be: `n_rot` rotation samples whose
    /// normalised residuals have mean `m_rot` (`|z + b|²/3`, z standard normal in 3-D, b a bias
    /// of the size that gives that mean: a neighbour's bend, none for a rigid stream), then
    /// `n_pos` position samples of mean `m_pos`, 0.1 s apart (3° and 15 mm of noise, the nulls
    /// of the default configuration).
    fn scored_pair(
        cfg: &CorrelationConfig,
        device: u32,
        (n_rot, m_rot): (usize, f64),
        (n_pos, m_pos): (usize, f64),
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Pair {
        use rand_distr::{Distribution, StandardNormal};
        let mut normalised = |m: f64| {
            let z = Vector3::from_fn(|_, _| StandardNormal.sample(&mut *rng));
            let b = Vector3::new((3.0 * (m - 1.0)).max(0.0).sqrt(), 0.0, 0.0);
            (z + b).norm_squared() / 3.0
        };
        let mut pair = Pair::new(StreamId(device));
        let s2_rot = 2.0 * 3f64.to_radians().powi(2);
        let s2_pos = 2.0 * 0.015f64.powi(2);
        for i in 0..n_rot + n_pos {
            let t = Timestamp::from_secs_f64(0.1 * i as f64);
            let l = if i < n_rot {
                let r2 = normalised(m_rot) * s2_rot;
                pair.score_rotation(cfg, r2, s2_rot, true)
            } else {
                let r2 = normalised(m_pos) * s2_pos;
                let null2 = (cfg.null_scale.powi(2) * s2_pos).max(cfg.null_floor_pos.powi(2));
                pair.chi_pos = pair.chi_pos * cfg.forgetting + r2 / s2_pos;
                pair.chi_pos_w = pair.chi_pos_w * cfg.forgetting + 1.0;
                sample_llr(r2, s2_pos, null2).max(cfg.min_sample_llr)
            };
            pair.record(l, t, cfg.forgetting);
        }
        pair
    }

    /// A pair on device 100 scored on `n_rot` rotation samples and then `n_pos` position ones,
    /// 0.1 s apart, every sample's normalised residual at its invariant's mean `m` exactly
    /// (the means themselves, without their noise; 3° and 15 mm of noise).
    fn steady_pair(cfg: &CorrelationConfig, rot: (usize, f64), pos: (usize, f64)) -> Pair {
        steady_pair_every(cfg, rot, pos, 0.1)
    }

    /// [`steady_pair`] with its samples `dt_s` apart.
    fn steady_pair_every(
        cfg: &CorrelationConfig,
        (n_rot, m_rot): (usize, f64),
        (n_pos, m_pos): (usize, f64),
        dt_s: f64,
    ) -> Pair {
        let mut pair = Pair::new(StreamId(100));
        let s2 = 2.0 * 3f64.to_radians().powi(2);
        let s2_pos = 2.0 * 0.015f64.powi(2);
        for i in 0..n_rot + n_pos {
            let t = Timestamp::from_secs_f64(dt_s * i as f64);
            let l = if i < n_rot {
                pair.score_rotation(cfg, m_rot * s2, s2, true)
            } else {
                let null2 = (cfg.null_scale.powi(2) * s2_pos).max(cfg.null_floor_pos.powi(2));
                pair.chi_pos = pair.chi_pos * cfg.forgetting + m_pos;
                pair.chi_pos_w = pair.chi_pos_w * cfg.forgetting + 1.0;
                sample_llr(m_pos * s2_pos, s2_pos, null2).max(cfg.min_sample_llr)
            };
            pair.record(l, t, cfg.forgetting);
        }
        pair
    }

    fn decide_on(cfg: &CorrelationConfig, streams: Vec<ExtStream>) -> Identifier {
        let mut id = Identifier::new(cfg.clone(), SharedLinks::default());
        id.devices = vec![(StreamId(100), StreamKind::Pose)];
        id.ext = streams;
        id.decide();
        id
    }

    /// The head under a barely turning headset against the neck below it: the neck's rotation
    /// misfits (χ̄ 4.5 against 1), but it was sampled more often and its position samples,
    /// which do not tell the two apart, give it more raw evidence than the head. On equal data
    /// the head wins decisively, so it takes the device and is committed; the neck never is.
    /// (On raw evidence the neck held the device and neither was committed.)
    #[test]
    fn a_neighbour_sampled_more_often_does_not_hold_off_the_rigid_stream() {
        let cfg = CorrelationConfig::default();
        let mut linked = 0;
        for seed in 0..20 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let head = scored_pair(&cfg, 100, (10, 1.0), (4, 1.0), &mut rng);
            let neck = scored_pair(&cfg, 100, (14, 4.5), (20, 0.6), &mut rng);
            assert!(neck.llr > head.llr, "seed {seed}: {} {}", neck.llr, head.llr);
            let id = decide_on(&cfg, vec![ext_stream(0, vec![head]), ext_stream(1, vec![neck])]);
            assert_eq!(id.ext[1].linked, None, "seed {seed}");
            linked += usize::from(id.ext[0].linked == Some(StreamId(100)));
        }
        // The bound is conservative: a head whose own few residuals came out high waits.
        assert!(linked >= 18, "head linked on {linked} of 20");
    }

    /// An elbow nearly rigid with the hand, whose pair restarted and has a few lucky samples
    /// (χ̄ 0.3 over 12) against the hand's 25 ordinary ones: its lead on equal data, above the
    /// commit margin, is within its noise, so it is not decisive, the raw evidence still decides
    /// and the elbow is not linked (kinect-skeleton seed 11 linked ElbowLeft at 3.8 s when any
    /// positive lead capped the other pair).
    #[test]
    fn a_lucky_neighbour_on_few_samples_is_not_linked() {
        let cfg = CorrelationConfig::default();
        let steady = |n: usize, m: f64| steady_pair(&cfg, (n, m), (0, 0.0));
        let (hand, elbow) = (steady(25, 1.0), steady(12, 0.3));
        let (t, _) = paired_term(&elbow, &hand, 4.0).unwrap();
        assert!(t > cfg.commit_margin, "{t}");
        let id = decide_on(&cfg, vec![ext_stream(0, vec![hand]), ext_stream(1, vec![elbow])]);
        assert_eq!(id.ext[1].linked, None, "{:?}", id.ext[1].link);
        assert_eq!(id.ext[0].link.device, Some(StreamId(100)));
    }

    /// kinect-skeleton seed 35 at 6 s: the Neck has more samples on the head device than the
    /// Head (9 rotation ones at χ̄ 2.3, failing the consistency check, and 6 position ones that
    /// fit, since positions do not tell co-moving body points apart) and leads on raw evidence;
    /// the Head's lead on equal data (8 rotation samples at χ̄ 0.77) is not decisive under its
    /// 2σ bound, so on raw evidence the Neck held the device (the Head linked at 8 s). A stream
    /// whose rotation misfits must not hold the device against one whose fits: the Head links,
    /// the Neck does not.
    #[test]
    fn a_neighbour_whose_rotation_misfits_does_not_hold_off_the_rigid_stream() {
        let cfg = CorrelationConfig::default();
        let steady = |rot, pos| steady_pair(&cfg, rot, pos);
        let (head, neck) = (steady((8, 0.77), (1, 0.63)), steady((9, 2.3), (6, 0.5)));
        assert!(neck.llr > head.llr, "{} {}", neck.llr, head.llr);
        assert!(decisive_lead(&cfg, &head, &neck, 0.0).is_none());
        assert!(rotation_misfit_against(&cfg, &head, &neck));
        assert!(!rotation_misfit_against(&cfg, &neck, &head));
        let id = decide_on(&cfg, vec![ext_stream(0, vec![head]), ext_stream(1, vec![neck])]);
        assert_eq!(id.ext[0].linked, Some(StreamId(100)), "{:?}", id.ext[0].link);
        assert_eq!(id.ext[1].linked, None);
    }

    /// kinect-skeleton seed 4 at 5.8 s: the Head is committed to the headset (6 rotation samples
    /// at χ̄ 0.84, 3 position ones), the Neck below it leads on raw evidence (9 rotation samples
    /// at χ̄ 1.6, which passes the consistency check, and 5 position ones that fit), and neither
    /// is decisively better on equal data. The committed Head keeps the device (it lost it to
    /// the uncommitted Neck for 2 s), and a Neck that *is* decisively better on equal data (its
    /// rotation at χ̄ 0.9 against a Head at 3) still takes it.
    #[test]
    fn a_committed_link_is_not_displaced_by_a_neighbour_ahead_on_raw_sums_alone() {
        let cfg = CorrelationConfig::default();
        let steady = |rot, pos| steady_pair(&cfg, rot, pos);
        let decide = |head: Pair, neck: Pair| {
            let mut h = ext_stream(0, vec![head]);
            h.linked = Some(StreamId(100));
            decide_on(&cfg, vec![h, ext_stream(1, vec![neck])])
        };
        let (head, neck) = (steady((6, 0.84), (3, 0.73)), steady((9, 1.6), (5, 0.5)));
        assert!(neck.llr > head.llr + cfg.commit_margin, "{} {}", neck.llr, head.llr);
        assert!(decisive_lead(&cfg, &head, &neck, 0.0).is_none());
        assert!(decisive_lead(&cfg, &neck, &head, 0.0).is_none());
        assert!(!rotation_misfit_against(&cfg, &head, &neck));
        let id = decide(head, neck);
        assert_eq!(id.ext[0].linked, Some(StreamId(100)), "{:?}", id.ext[0].link);
        assert_eq!(id.ext[1].link.device, None, "{:?}", id.ext[1].link);

        let (head, neck) = (steady((10, 3.0), (3, 0.73)), steady((12, 0.9), (5, 0.5)));
        assert!(decisive_lead(&cfg, &neck, &head, 0.0).is_some());
        let id = decide(head, neck);
        assert_eq!(id.ext[1].link.device, Some(StreamId(100)), "{:?}", id.ext[1].link);
        assert_eq!(id.ext[0].linked, None);
    }

    /// kinect-skeleton seed 4 at 5.0 s: the Head, alone on the headset, has 6 rotation samples
    /// at χ̄ 0.95 and a margin past `commit_margin`; it is committed then (at 8 samples it waited
    /// until 5.5 s, 5.4 s from the first motion). On one sample fewer it is not.
    #[test]
    fn a_clear_pair_is_committed_on_min_scored_samples() {
        let cfg = CorrelationConfig::default();
        let head = |n| steady_pair(&cfg, (n, 0.95), (0, 0.0));
        let id = decide_on(&cfg, vec![ext_stream(0, vec![head(cfg.min_scored as usize)])]);
        assert_eq!(id.ext[0].linked, Some(StreamId(100)), "{:?}", id.ext[0].link);
        let id = decide_on(&cfg, vec![ext_stream(0, vec![head(cfg.min_scored as usize - 1)])]);
        assert_eq!(id.ext[0].linked, None, "{:?}", id.ext[0].link);
        assert!(
            cfg.min_scored <= 6,
            "a 30 Hz head that turns little needs 6 samples to link by 5 s"
        );
    }

    /// An unnamed suit's upper arm turning with its hand through one swing: 24 rotation samples
    /// that fit the controller over 0.3 s. A pose stream's pair would be committed on them; an
    /// orientation-only stream's waits until its samples span `min_orientation_span`.
    #[test]
    fn an_orientation_stream_is_not_committed_on_one_swing() {
        let cfg = CorrelationConfig::default();
        let decide = |kind, dt| {
            let pair = steady_pair_every(&cfg, (24, 1.0), (0, 0.0), dt);
            let stream = ExtStream::new(StreamId(0), SystemId(0), kind, vec![pair]);
            decide_on(&cfg, vec![stream]).ext[0].linked
        };
        let swing = 0.3 / 23.0;
        assert!(cfg.min_scored_span.as_secs_f64() < 0.3);
        assert_eq!(decide(StreamKind::Pose, swing), Some(StreamId(100)));
        assert_eq!(decide(StreamKind::Orientation, swing), None);
        let spread = 1.2 * cfg.min_orientation_span.as_secs_f64() / 23.0;
        assert_eq!(decide(StreamKind::Orientation, spread), Some(StreamId(100)));
    }

    #[test]
    fn llr_favours_small_residuals() {
        let s2 = 1e-4;
        assert!(sample_llr(s2, s2, 9.0 * s2) > 1.5);
        assert!(sample_llr(25.0 * s2, s2, 9.0 * s2) < -10.0);
    }

    /// A committed link's watch: residual vectors of 3° RMS noise about zero never look like a
    /// bias over 2000 samples, and a constant 8° shift of them (a bumped base) does within six
    /// samples, although the squared residual alone (8² + 3² against 3²) is hardly twice the
    /// usual spread of one sample's.
    #[test]
    fn a_watch_sees_an_eight_degree_bias_under_three_degrees_of_noise_within_six_samples() {
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let sigma = 3f64.to_radians();
        let normal = Normal::new(0.0, sigma / 3f64.sqrt()).unwrap();
        let mut noise = move || {
            Vector3::new(normal.sample(&mut rng), normal.sample(&mut rng), normal.sample(&mut rng))
        };
        let floor = 0.3f64.to_radians().powi(2);
        let mut w = Watch::default();
        let mut worst: f64 = 0.0;
        for _ in 0..2000 {
            w.add_rot(noise(), sigma * sigma, floor);
            worst = worst.max(w.bias_chi());
        }
        let stale = CorrelationConfig::default().stale_chi;
        assert!(worst < stale, "noise alone reached {worst}");
        let bias = Vector3::new(0.0, 8f64.to_radians(), 0.0);
        let n = (1..=30)
            .find(|_| {
                w.add_rot(bias + noise(), sigma * sigma, floor);
                w.bias_chi() > stale
            })
            .expect("the bias is seen");
        assert!(n <= 6, "seen after {n} samples");
    }

    /// Before the system has a link, samples fed at 59.2 ± 0.98 ms are not fed again for a move
    /// to 62.5 ± 3.2 ms (3.3 ms, within 3σ of the difference); once the system has a link (the
    /// latency then fused over it) they are, the move being over 3× the sigma they were scored
    /// with; a move within it never, and a grid step always.
    #[test]
    fn a_latency_move_refeeds_an_unlinked_stream_after_the_first_link() {
        let at = FedAt { lo: 59.2e-3, hi: 59.2e-3, sigma: 0.98e-3 };
        assert!(!at.moved_beyond(62.5e-3, 3.2e-3, false, 3.0));
        assert!(at.moved_beyond(62.5e-3, 3.2e-3, true, 3.0));
        assert!(!at.moved_beyond(61.5e-3, 3.2e-3, true, 3.0));
        let wide = FedAt { lo: 59.2e-3, hi: 59.2e-3, sigma: 5e-3 };
        assert!(wide.moved_beyond(69.5e-3, 5e-3, false, 3.0));
        assert!(wide.moved_beyond(69.5e-3, 5e-3, true, 3.0));
    }
}
