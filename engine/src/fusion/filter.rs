//! The articulated error-state filter: one small filter per bone on SO(3), coupled through the
//! kinematic tree only inside each measurement's chain.
//!
//! # State, frames, units
//! - Bone `j` (one per canonical [`Segment`], parents first) has a nominal local rotation
//!   `q_j = parent_from_j` (for the hips: `stage_from_hips`), a local angular velocity `w_j`
//!   (rad/s, in frame j, `dq/dt = q · [w]×`), a constant bone vector `offset_j` (metres, the
//!   joint's position in the parent frame) and a 6×6 covariance of its error state
//!   `[δθ; δw]`, with the right perturbation `q_true = q · Exp(δθ)`.
//! - The root also has a stage position `p` and velocity `v` with their own 6×6 covariance.
//! - Time is seconds (`dt`), passed in. Cross-covariances between bones are not kept: each
//!   update is a small dense solve over the chain it touches, so a step costs O(bones).
//!
//! # Process model (continuous time)
//! Constant angular velocity with white angular acceleration (spectral density `q_c`,
//! rad²/s³), the velocity decaying with time constant `tau` so an unobserved bone coasts to a
//! stop instead of spinning; the root position likewise with white acceleration. The discrete
//! transition is `F = [[Exp(-w dt), Jr(w dt) dt], [0, a I]]` (`a = exp(-dt/tau)`).
//!
//! # Measurements
//! Residuals are tangent-space: `z - h` for points, `Log(h⁻¹ z)` for rotations. Jacobians are
//! analytic (checked against numeric ones in the tests): for a point `h = G_k · s` and bone `j`
//! on the chain, `∂h/∂δθ_j = -R_j [r]×` with `r` the point in frame j; for a rotation
//! `h = Y · R_k · M`, `∂r/∂δθ_j = Jl⁻¹(r) · (R_jᵀ R_k M)ᵀ`, and for the yaw offset `ψ` of a
//! drifting system (`Y = Exp(ψ e_y)`), `∂r/∂ψ = Jl⁻¹(r) · R_hᵀ e_y`.

use nalgebra::{Isometry3, Matrix3, Matrix6, SMatrix, Translation3, UnitQuaternion, Vector3};

use crate::math::so3;
use crate::motion::{Segment, SEGMENT_COUNT};

pub type Matrix3x6 = SMatrix<f64, 3, 6>;
pub type Matrix6x3 = SMatrix<f64, 6, 3>;

/// Added to a chain depth: the chain also moves the root position.
pub const ROOT_POSITION: usize = 1000;

/// One bone's filter.
#[derive(Clone, Debug)]
pub struct Bone {
    pub parent: Option<usize>,
    pub offset: Vector3<f64>,
    pub q: UnitQuaternion<f64>,
    pub w: Vector3<f64>,
    pub cov: Matrix6<f64>,
    /// Angular-acceleration spectral density, rad²/s³.
    pub q_c: f64,
    /// Velocity decay time constant, s.
    pub tau: f64,
    /// Largest allowed angle of the local rotation away from `rest` (a joint limit, rad).
    pub limit: f64,
    pub rest: UnitQuaternion<f64>,
    /// Time constant (s) of the slow pull of the local rotation back towards `rest`; 20 s or more
    /// means none (measured bones).
    pub rest_tau: f64,
}

/// The whole articulated state.
#[derive(Clone, Debug)]
pub struct Body {
    pub bones: Vec<Bone>,
    pub p: Vector3<f64>,
    pub v: Vector3<f64>,
    pub root_cov: Matrix6<f64>,
    /// Root acceleration spectral density, m²/s³.
    pub root_q: f64,
    pub root_tau: f64,
    /// Forward kinematics cache: `stage_from_bone` per bone.
    pub world: Vec<Isometry3<f64>>,
    /// Whether updates apply the joint limits ([`Body::apply_limits`]); off for the output's
    /// copy, see `SkeletonFusion::output_body`.
    pub limits: bool,
    /// Bones (bit `i` = bone `i`) whose rotation changed since the limits were last applied:
    /// only these can have left their limits, so only these are checked (a step runs dozens of
    /// updates that each touch a short chain). Set by [`Body::new`], [`Body::predict`] and the
    /// updates; a `q` set from outside is looked at after the next `predict`.
    unlimited: u64,
    /// Reused storage of an update's per-bone gains (no allocation or zeroing per update).
    scratch: Vec<Matrix6x3>,
}

/// A bone set as a bit mask (bit `i` = bone `i`).
fn bit(i: usize) -> u64 {
    1 << i
}

/// The discrete transition and process noise of one bone over `dt` (see the module docs).
pub fn bone_transition(
    w: &Vector3<f64>,
    dt: f64,
    q_c: f64,
    tau: f64,
) -> (Matrix6<f64>, Matrix6<f64>) {
    let wdt = w * dt;
    let t = Transition::new(&so3::exp(&wdt), &wdt, dt, (-dt / tau).exp());
    let mut f = Matrix6::zeros();
    f.fixed_view_mut::<3, 3>(0, 0).copy_from(&t.a);
    f.fixed_view_mut::<3, 3>(0, 3).copy_from(&t.b);
    f.fixed_view_mut::<3, 3>(3, 3).copy_from(&(Matrix3::identity() * t.c));
    (f, white_accel_noise(dt, q_c))
}

/// A bone's transition `F = [[a, b], [0, c I]]` by blocks (see the module docs), so the
/// covariance is propagated with 3×3 products instead of dense 6×6 ones.
struct Transition {
    a: Matrix3<f64>,
    b: Matrix3<f64>,
    c: f64,
}

impl Transition {
    /// `step = Exp(w dt)` (the caller needs it for the mean too), `wdt = w dt`, `decay =
    /// exp(-dt / τ)` (the same for most bones, so the caller computes it once).
    fn new(step: &UnitQuaternion<f64>, wdt: &Vector3<f64>, dt: f64, decay: f64) -> Transition {
        Transition {
            a: step.to_rotation_matrix().into_inner().transpose(),
            b: so3::right_jacobian(wdt) * dt,
            c: decay,
        }
    }

    /// `F P Fᵀ` (no symmetry assumed, as the dense product).
    fn propagate(&self, p: &Matrix6<f64>) -> Matrix6<f64> {
        let p11 = p.fixed_view::<3, 3>(0, 0);
        let p12 = p.fixed_view::<3, 3>(0, 3);
        let p21 = p.fixed_view::<3, 3>(3, 0);
        let p22 = p.fixed_view::<3, 3>(3, 3);
        let (at, bt) = (self.a.transpose(), self.b.transpose());
        // The top block row of F P.
        let top1 = self.a * p11 + self.b * p21;
        let top2 = self.a * p12 + self.b * p22;
        let mut out = Matrix6::zeros();
        out.fixed_view_mut::<3, 3>(0, 0).copy_from(&(top1 * at + top2 * bt));
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(top2 * self.c));
        out.fixed_view_mut::<3, 3>(3, 0).copy_from(&((p21 * at + p22 * bt) * self.c));
        out.fixed_view_mut::<3, 3>(3, 3).copy_from(&(p22 * (self.c * self.c)));
        out
    }
}

/// `Q` of a white-acceleration model over `dt`: `q_c · [[dt³/3, dt²/2], [dt²/2, dt]]` per axis.
pub fn white_accel_noise(dt: f64, q_c: f64) -> Matrix6<f64> {
    let mut q = Matrix6::zeros();
    let (a, b, c) = (dt * dt * dt / 3.0, dt * dt / 2.0, dt);
    for i in 0..3 {
        q[(i, i)] = a * q_c;
        q[(i, i + 3)] = b * q_c;
        q[(i + 3, i)] = b * q_c;
        q[(i + 3, i + 3)] = c * q_c;
    }
    q
}

/// The outcome of one measurement update.
#[derive(Clone, Copy, PartialEq, Debug)]
pub enum UpdateOutcome {
    Applied { mahalanobis2: f64 },
    Gated { mahalanobis2: f64 },
}

/// A chain of bones a measurement may change, from the measured bone upwards.
#[derive(Clone, Copy, Debug)]
pub struct Chain {
    pub bones: [usize; SEGMENT_COUNT],
    pub len: usize,
    /// The chain reaches the root: the root position is part of it.
    pub root: bool,
}

impl Body {
    pub fn new(bones: Vec<Bone>) -> Body {
        let n = bones.len();
        assert!(n <= 64, "a body of {n} bones does not fit the bone masks");
        let mut b = Body {
            bones,
            p: Vector3::zeros(),
            v: Vector3::zeros(),
            root_cov: Matrix6::identity(),
            root_q: 2.0,
            root_tau: 1.0,
            world: vec![Isometry3::identity(); n],
            limits: true,
            unlimited: u64::MAX,
            scratch: Vec::with_capacity(n),
        };
        b.forward();
        b
    }

    /// Recomputes `world` (stage_from_bone of every bone).
    pub fn forward(&mut self) {
        self.forward_changed(u64::MAX);
    }

    /// Recomputes `world` of bone `j` and its descendants, after its `offset` or `q` changed
    /// (the rest of the tree is unchanged).
    pub fn forward_subtree(&mut self, j: usize) {
        self.forward_changed(bit(j));
    }

    /// Recomputes `world` of the bones in `changed` (a bone mask: their `q` or `offset`, or for
    /// the root `p`, changed) and of all their descendants. The same arithmetic as a whole
    /// [`Body::forward`], so the results are identical.
    fn forward_changed(&mut self, changed: u64) {
        let mut dirty = 0u64;
        for i in 0..self.bones.len() {
            let b = &self.bones[i];
            let parent_dirty = b.parent.is_some_and(|p| dirty & bit(p) != 0);
            if changed & bit(i) == 0 && !parent_dirty {
                continue;
            }
            dirty |= bit(i);
            let local = Isometry3::from_parts(Translation3::from(b.offset), b.q);
            self.world[i] = match b.parent {
                Some(p) => self.world[p] * local,
                None => Isometry3::from_parts(Translation3::from(self.p), b.q),
            };
        }
    }

    /// Propagates every bone and the root over `dt` seconds (no-op for `dt <= 0`).
    pub fn predict(&mut self, dt: f64) {
        if dt <= 0.0 {
            return;
        }
        // exp(-dt / τ), recomputed only when τ differs from the previous bone's (they share a
        // few values): (τ, decay) of the velocity's and of the rest pull's.
        let decay = |tau: f64, memo: &mut (f64, f64)| {
            if memo.0 != tau {
                *memo = (tau, (-dt / tau).exp());
            }
            memo.1
        };
        let (mut velocity_decay, mut rest_decay) = ((f64::NAN, 0.0), (f64::NAN, 0.0));
        for b in &mut self.bones {
            let wdt = b.w * dt;
            let step = so3::exp(&wdt);
            let mut f = Transition::new(&step, &wdt, dt, decay(b.tau, &mut velocity_decay));
            b.q *= step;
            if b.parent.is_some() && b.rest_tau < 20.0 {
                // Mean reversion towards the rest pose (an Ornstein-Uhlenbeck drift): an
                // unobserved joint relaxes instead of wandering; it adds no information.
                let a = decay(b.rest_tau, &mut rest_decay);
                b.q = so3::plus(&b.rest, &(so3::minus(&b.q, &b.rest) * a));
                f.a *= a;
                f.b *= a;
            }
            b.w *= f.c;
            b.cov = f.propagate(&b.cov) + white_accel_noise(dt, b.q_c);
        }
        self.unlimited = u64::MAX;
        let a = (-dt / self.root_tau).exp();
        let mut f = Matrix6::identity();
        for i in 0..3 {
            f[(i, i + 3)] = dt;
            f[(i + 3, i + 3)] = a;
        }
        self.p += self.v * dt;
        self.v *= a;
        self.root_cov = f * self.root_cov * f.transpose() + white_accel_noise(dt, self.root_q);
        self.forward();
    }

    /// The chain of `k` and up to `depth - 1` ancestors; `depth` over [`ROOT_POSITION`] adds
    /// the root position even when the rotations stop short of the root.
    pub fn chain(&self, k: usize, depth: usize) -> Chain {
        let with_root = depth >= ROOT_POSITION;
        let depth = depth % ROOT_POSITION;
        let mut c = Chain { bones: [0; SEGMENT_COUNT], len: 0, root: false };
        let mut cur = Some(k);
        while let Some(i) = cur {
            if c.len >= depth {
                break;
            }
            c.bones[c.len] = i;
            c.len += 1;
            cur = self.bones[i].parent;
            if cur.is_none() {
                c.root = true;
            }
        }
        c.root |= with_root;
        c
    }

    /// `∂(G_k · s)/∂δθ_j` for bone `j` on the chain of `k` (`point` = `G_k · s` in stage).
    pub fn point_jacobian(&self, j: usize, point: &Vector3<f64>) -> Matrix3<f64> {
        let g = &self.world[j];
        let r = g.inverse_transform_point(&(*point).into()).coords;
        -(g.rotation.to_rotation_matrix().into_inner() * so3::hat(&r))
    }

    /// `∂Log(h⁻¹ z)/∂δθ_j` for `h = yaw · R_k · m` (without the `Jl⁻¹(r)` factor, applied by the
    /// caller) for bone `j` on the chain of `k`.
    pub fn rotation_jacobian(&self, j: usize, k: usize, m: &UnitQuaternion<f64>) -> Matrix3<f64> {
        let a = self.world[j].rotation.inverse() * self.world[k].rotation * m;
        a.to_rotation_matrix().into_inner().transpose()
    }

    /// Fuses a stage-space position of the point `s` (in frame `k`), noise `r_cov` (m²), over a
    /// chain of `depth` bones. `gate`: the Mahalanobis² threshold (`f64::INFINITY` for none);
    /// `max_step`: the largest move of the point one update may cause (m).
    // The arguments are the measurement model's parts; a struct would only rename them.
    #[allow(clippy::too_many_arguments)]
    pub fn update_point(
        &mut self,
        k: usize,
        s: &Vector3<f64>,
        z: &Vector3<f64>,
        r_cov: &Matrix3<f64>,
        depth: usize,
        gate: f64,
        max_step: f64,
    ) -> UpdateOutcome {
        let chain = self.chain(k, depth);
        let h = self.world[k].transform_point(&(*s).into()).coords;
        let resid = z - h;
        // Per chain bone `P Hᵀ` (6×3), kept for the update; `H P Hᵀ` summed over the chain.
        let mut phts = std::mem::take(&mut self.scratch);
        phts.clear();
        let mut s_chain = Matrix3::zeros();
        for &j in &chain.bones[..chain.len] {
            let hj = self.point_jacobian(j, &h);
            let pht: Matrix6x3 = self.bones[j].cov.fixed_view::<6, 3>(0, 0) * hj.transpose();
            s_chain += hj * pht.fixed_rows::<3>(0);
            phts.push(pht);
        }
        let root_pht: Matrix6x3 = self.root_cov.fixed_view::<6, 3>(0, 0).into_owned();
        if chain.root {
            s_chain += root_pht.fixed_rows::<3>(0);
        }
        let s_mat = r_cov + s_chain;
        let (s_inv, d2) = match mahalanobis_gate(&s_mat, &resid, gate) {
            Ok(g) => g,
            Err(mahalanobis2) => {
                self.scratch = phts;
                return UpdateOutcome::Gated { mahalanobis2 };
            }
        };
        let innov = s_inv * resid;
        // The point's predicted move `Σ H δθ` (the chain's `H P Hᵀ` times the innovation), to
        // cap the step (a reacquired joint glides back).
        let m = (s_chain * innov).norm();
        let scale = if m > max_step { max_step / m } else { 1.0 };
        for (pht, &j) in phts.iter().zip(&chain.bones[..chain.len]) {
            let b = &mut self.bones[j];
            let d = pht * innov * scale;
            b.q = so3::plus(&b.q, &d.fixed_rows::<3>(0).into_owned());
            b.w += d.fixed_rows::<3>(3);
            b.cov -= pht * s_inv * pht.transpose();
            symmetrize(&mut b.cov);
        }
        if chain.root {
            let d = root_pht * innov * scale;
            self.p += d.fixed_rows::<3>(0);
            self.v += d.fixed_rows::<3>(3);
            self.root_cov -= root_pht * s_inv * root_pht.transpose();
            symmetrize(&mut self.root_cov);
        }
        self.scratch = phts;
        self.chain_updated(&chain);
        UpdateOutcome::Applied { mahalanobis2: d2 }
    }

    /// Fuses a stage-space rotation `z` of frame `k · m` (a sensor mounted with rotation `m`),
    /// seen through a system whose heading is off by `yaw` (`Some((ψ, var ψ))`, estimated here
    /// too), noise `r_cov` (rad², right tangent of z), over a chain of `depth` bones.
    #[allow(clippy::too_many_arguments)]
    pub fn update_rotation(
        &mut self,
        k: usize,
        m: &UnitQuaternion<f64>,
        z: &UnitQuaternion<f64>,
        r_cov: &Matrix3<f64>,
        depth: usize,
        yaw: Option<&mut (f64, f64)>,
        gate: f64,
    ) -> UpdateOutcome {
        let chain = self.chain(k, depth);
        let yq = yaw.as_ref().map_or(UnitQuaternion::identity(), |y| {
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), y.0)
        });
        let h = yq * self.world[k].rotation * m;
        let resid = so3::minus(z, &h);
        let jl_inv = so3::left_jacobian_inv(&resid);
        // Per chain bone `P Hᵀ` (6×3), kept for the update.
        let mut phts = std::mem::take(&mut self.scratch);
        phts.clear();
        let mut s_mat = *r_cov;
        for &j in &chain.bones[..chain.len] {
            let hj = jl_inv * self.rotation_jacobian(j, k, m);
            let pht: Matrix6x3 = self.bones[j].cov.fixed_view::<6, 3>(0, 0) * hj.transpose();
            s_mat += hj * pht.fixed_rows::<3>(0);
            phts.push(pht);
        }
        let h_yaw = jl_inv * (h.inverse() * Vector3::y());
        if let Some(y) = yaw.as_ref() {
            s_mat += h_yaw * h_yaw.transpose() * y.1;
        }
        let (s_inv, d2) = match mahalanobis_gate(&s_mat, &resid, gate) {
            Ok(g) => g,
            Err(mahalanobis2) => {
                self.scratch = phts;
                return UpdateOutcome::Gated { mahalanobis2 };
            }
        };
        let innov = s_inv * resid;
        for (pht, &j) in phts.iter().zip(&chain.bones[..chain.len]) {
            let b = &mut self.bones[j];
            let d = pht * innov;
            b.q = so3::plus(&b.q, &d.fixed_rows::<3>(0).into_owned());
            b.w += d.fixed_rows::<3>(3);
            b.cov -= pht * s_inv * pht.transpose();
            symmetrize(&mut b.cov);
        }
        if let Some(y) = yaw {
            let k_yaw = (s_inv * h_yaw) * y.1;
            y.0 += k_yaw.dot(&resid);
            y.1 = (y.1 - y.1 * y.1 * h_yaw.dot(&(s_inv * h_yaw))).max(1e-12);
        }
        self.scratch = phts;
        // The root position is not part of a rotation update.
        self.chain_updated(&Chain { root: false, ..chain });
        UpdateOutcome::Applied { mahalanobis2: d2 }
    }

    /// After an update changed the chain's bones: the joint limits, then the forward kinematics
    /// of what moved (the chain's subtree; the whole tree when the root position moved).
    fn chain_updated(&mut self, chain: &Chain) {
        let mut changed = chain.bones[..chain.len].iter().fold(0, |m, &j| m | bit(j));
        self.unlimited |= changed;
        changed |= self.apply_limits();
        if chain.root {
            let root = self.bones.iter().position(|b| b.parent.is_none());
            changed |= root.map_or(0, bit);
        }
        self.forward_changed(changed);
    }

    /// Joint limits: a local rotation further than `limit` from its rest is pulled back onto the
    /// limit. Only the mean is projected; the covariance is left alone, so a limit never makes the
    /// filter more confident (Spooky re-added its limit as information on every update). Only
    /// the bones whose rotation changed since the last call are looked at (the others were
    /// within their limits then); returns the mask of the bones it moved. The caller brings
    /// `world` up to date.
    pub fn apply_limits(&mut self) -> u64 {
        if !self.limits {
            return 0;
        }
        let mut moved = 0;
        for (i, b) in self.bones.iter_mut().enumerate() {
            if self.unlimited & bit(i) == 0 || b.parent.is_none() {
                continue;
            }
            let d = so3::minus(&b.q, &b.rest);
            let a = d.norm();
            if a > b.limit {
                b.q = so3::plus(&b.rest, &(d * (b.limit / a)));
                moved |= bit(i);
            }
        }
        self.unlimited = 0;
        moved
    }

    /// Index of a segment's bone.
    pub fn idx(seg: Segment) -> usize {
        seg.index()
    }
}

/// The innovation covariance's inverse and the squared Mahalanobis distance of `resid`, or that
/// distance (infinite when `s_mat` is singular) as the error when it exceeds `gate`.
fn mahalanobis_gate(
    s_mat: &Matrix3<f64>,
    resid: &Vector3<f64>,
    gate: f64,
) -> Result<(Matrix3<f64>, f64), f64> {
    let s_inv = s_mat.try_inverse().ok_or(f64::INFINITY)?;
    let d2 = resid.dot(&(s_inv * resid));
    if d2 > gate {
        Err(d2)
    } else {
        Ok((s_inv, d2))
    }
}

fn symmetrize(m: &mut Matrix6<f64>) {
    let t = (*m + m.transpose()) * 0.5;
    *m = t;
    for i in 0..6 {
        if m[(i, i)] < 1e-12 {
            m[(i, i)] = 1e-12;
        }
    }
}

/// A 3×6 helper kept public for tests: the θ rows of a bone's covariance.
pub fn theta_rows(c: &Matrix6<f64>) -> Matrix3x6 {
    c.fixed_view::<3, 6>(0, 0).into_owned()
}
