//! Ambient calibration: where each external system's space sits in stage space (Y,
//! `stage_from_ext`) and each rigid link's offset (X, `device_from_sensor`), found from ordinary
//! movement and kept right while the user plays.
//!
//! Frames and units: `A·X = Y·B` with `A = stage_from_device`, `B = ext_from_sensor`; metres,
//! radians; covariances in the right tangent space `[ρ; θ]`. Time: every pair is formed at the
//! time the external sample was true on the host clock, `t_sample − latency` (the latency stage's
//! sign: `host = source + latency`); the runtime device is interpolated there. The engine never
//! reads the wall clock: "now" is the step's time.
//!
//! Per system, each step:
//! 1. fresh samples of committed links (`LinkState::Linked`) are paired with their reference
//!    (a runtime device, or, to chain, another system's stream mapped through that system's
//!    current answer) once the reference's history covers their time;
//! 2. a pair is tested against the current answer (whitened residual → CUSUM and a windowed
//!    median, the private `Fault` state) and offered to the link's [`select::Pool`];
//! 3. every `solve_interval` the pools are solved jointly ([`solve::refine`]: Shah start, then
//!    robust weighted Gauss-Newton over Y and every X, covariance from the normal equations);
//! 4. the state follows the covariance and the residual statistics, never a sample count:
//!    uncalibrated → refining (3σ within coarse bounds) → calibrated (3σ within fine bounds,
//!    consistent residuals, non-degenerate motion); refinement continues while calibrated;
//! 5. the served answer moves towards the estimate at a limited rate, so the avatar never snaps.
//!
//! A fault (bumped base, origin reset, a stored answer that no longer fits) freezes the main
//! pools, builds a shadow solution from post-fault data with the known X's as priors, and blends
//! it in once it is trusted; the old answer serves meanwhile. If only some links of a system
//! disagree, those links slipped: their X is re-estimated and Y is kept.
//!
//! An orientation suit that no link calibrates (no sensor on a runtime device) is calibrated
//! from the body's kinematics instead ([`kinematic`]), reported with
//! [`CalibrationMethod::Kinematics`]; links, once they calibrate it, take over, blended.

pub mod baselines;
pub mod kinematic;
pub mod select;
pub mod solve;
pub mod store;

#[cfg(test)]
mod tests;

use std::collections::{HashMap, VecDeque};

use nalgebra::{Isometry3, Matrix6, Vector3};

use self::kinematic::KinematicAnswer;
use self::select::{Pool, PoolConfig};
use self::solve::{Pair, SolveOptions, XPrior};
use self::store::StoredCalibration;
use crate::history::Lookup;
use crate::math::{se3, so3};
use crate::pipeline::{
    CalibrationMethod, CalibrationStage, CalibrationState, LatencyEstimate, Link, LinkCalibration,
    StepContext, StoreUse, Streams, SystemCalibration,
};
use crate::stream::{Measurement, StreamId, StreamKind, SystemId};
use crate::time::{Duration, Timestamp};

/// Tunables of the calibrator. Bounds are on 3σ of the answer, so the state follows the
/// estimate's own uncertainty, not how many samples it used.
#[derive(Clone, Debug)]
pub struct CalibratorConfig {
    pub pool: PoolConfig,
    /// The shadow re-solve keeps (nearly) every post-fault pair: it must re-lock fast.
    pub shadow_pool: PoolConfig,
    pub solve: SolveOptions,
    /// Time between solves (s).
    pub solve_interval_s: f64,
    /// Forgetting time constant of sample weights (s): slow drift is followed.
    pub forgetting_tau_s: f64,
    /// Refining: 3σ translation at the working centroid and 3σ rotation below these.
    pub refine_m: f64,
    pub refine_rad: f64,
    /// Calibrated: 3σ below these, and the residuals consistent.
    pub calibrated_m: f64,
    pub calibrated_rad: f64,
    /// Largest acceptable posterior variance factor (χ²/dof) and Huber-downweighted fraction.
    pub max_s2: f64,
    pub max_outlier_fraction: f64,
    /// Blend limits of the served answer: speed at the working centroid (m/s), rotation rate
    /// (rad/s), and the time constant of the exponential approach (s).
    pub blend_speed: f64,
    pub blend_rate: f64,
    pub blend_tau_s: f64,
    /// Fault test: CUSUM allowance and threshold on the whitened χ²/dof of fresh pairs, and the
    /// median χ²/dof over the last `fault_window_s` that must also be exceeded.
    pub cusum_allowance: f64,
    pub cusum_threshold: f64,
    pub fault_median: f64,
    pub fault_window_s: f64,
    /// Shadow re-solve: least time of post-fault data before it may take over (s), and the time
    /// after which the old X priors are dropped if the shadow does not fit (s).
    pub shadow_min_s: f64,
    pub shadow_free_after_s: f64,
    /// A stored answer counts as validated after this long without a fault (s).
    pub validate_s: f64,
    /// Pending external samples wait at most this long for their reference (s).
    pub max_wait_s: f64,
    /// Kinematic calibration of orientation suits that no link calibrates.
    pub kinematic: kinematic::KinematicConfig,
}

impl Default for CalibratorConfig {
    fn default() -> Self {
        CalibratorConfig {
            pool: PoolConfig::default(),
            shadow_pool: PoolConfig { per_cell: 1000, min_spacing_s: 0.0, ..PoolConfig::default() },
            solve: SolveOptions::default(),
            solve_interval_s: 0.5,
            forgetting_tau_s: 120.0,
            refine_m: 0.15,
            refine_rad: 5f64.to_radians(),
            calibrated_m: 0.015,
            calibrated_rad: 0.75f64.to_radians(),
            max_s2: 25.0,
            max_outlier_fraction: 0.2,
            blend_speed: 0.3,
            blend_rate: 10f64.to_radians(),
            blend_tau_s: 0.3,
            cusum_allowance: 2.0,
            cusum_threshold: 60.0,
            fault_median: 4.0,
            fault_window_s: 0.5,
            shadow_min_s: 0.7,
            shadow_free_after_s: 3.0,
            validate_s: 3.0,
            max_wait_s: 1.0,
            kinematic: kinematic::KinematicConfig::default(),
        }
    }
}

#[derive(Clone, Debug)]
struct LinkTrack {
    stream: StreamId,
    reference: StreamId,
    kind: StreamKind,
    pool: Pool,
    shadow: Pool,
    x: Option<Isometry3<f64>>,
    x_cov: Matrix6<f64>,
    rms: (f64, f64),
    /// External samples waiting for the reference's history to cover them.
    pending: VecDeque<(Timestamp, Isometry3<f64>, Matrix6<f64>)>,
    /// Recent χ²/dof against the current answer.
    recent: VecDeque<(Timestamp, f64)>,
    seen: bool,
}

#[derive(Clone, Debug)]
struct Estimate {
    y: Isometry3<f64>,
    y_cov: Matrix6<f64>,
    s2: f64,
}

#[derive(Clone, Debug)]
struct Fault {
    since: Timestamp,
    /// The shadow solution was accepted; blending until the served answer reaches it.
    accepted: bool,
    /// The shadow with the old X's as priors did not fit the post-fault data.
    priors_failed: bool,
}

#[derive(Clone, Debug)]
struct SystemTrack {
    id: SystemId,
    kind: StreamKind,
    links: Vec<LinkTrack>,
    est: Option<Estimate>,
    served: Option<Isometry3<f64>>,
    state: CalibrationState,
    degenerate: Option<String>,
    fault: Option<Fault>,
    cusum: f64,
    recent: VecDeque<(Timestamp, f64)>,
    /// Recent pairs (for seeding a shadow with the data that tripped the test).
    recent_pairs: VecDeque<(Timestamp, usize, Pair)>,
    last_solve: Option<Timestamp>,
    last_step: Option<Timestamp>,
    centroid_sum: Vector3<f64>,
    centroid_n: f64,
    store: Option<StoreUse>,
    store_since: Option<Timestamp>,
    stored: Option<StoredCalibration>,
    /// Timing-noise variance (s²) fitted from the residuals (arrival jitter), fed back into the
    /// noise model along each pair's twist.
    tau2: f64,
    /// Orientation systems: the kinematic calibration (the base from the torso against the
    /// headset, served while no link calibrates the system).
    kin: Option<Box<kinematic::KinematicCalibration>>,
    /// The kinematic answer served (blended towards the newest one).
    kin_served: Option<Isometry3<f64>>,
    kin_last_step: Option<Timestamp>,
}

/// The calibration stage.
#[derive(Debug)]
pub struct Calibrator {
    cfg: CalibratorConfig,
    systems: Vec<SystemTrack>,
    stored: Vec<StoredCalibration>,
}

impl Default for Calibrator {
    fn default() -> Self {
        Calibrator::new(CalibratorConfig::default())
    }
}

fn meas_cov(m: &Measurement) -> Matrix6<f64> {
    match m {
        Measurement::Pose { cov, .. } => *cov,
        Measurement::Position { cov, .. } => {
            let mut c = Matrix6::zeros();
            c.fixed_view_mut::<3, 3>(0, 0).copy_from(cov);
            c
        }
        Measurement::Orientation { cov, .. } => {
            let mut c = Matrix6::zeros();
            c.fixed_view_mut::<3, 3>(3, 3).copy_from(cov);
            c
        }
    }
}

/// σ of translation at `centroid` (stage) and of rotation, from a Y covariance.
pub fn sigmas_at(y: &Isometry3<f64>, cov: &Matrix6<f64>, centroid: &Vector3<f64>) -> (f64, f64) {
    let c = y.inverse_transform_point(&(*centroid).into());
    let j = se3::jac_act_wrt_pose(y, &c);
    let ct = j * cov * j.transpose();
    (ct.trace().max(0.0).sqrt(), cov.fixed_view::<3, 3>(3, 3).trace().max(0.0).sqrt())
}

impl Calibrator {
    pub fn new(cfg: CalibratorConfig) -> Self {
        Calibrator { cfg, systems: Vec::new(), stored: Vec::new() }
    }

    /// A calibrator that starts from stored answers (matched by system name and kind) and
    /// validates them against fresh data.
    pub fn with_store(cfg: CalibratorConfig, stored: Vec<StoredCalibration>) -> Self {
        Calibrator { cfg, systems: Vec::new(), stored }
    }

    fn ensure_systems(&mut self, streams: &Streams, now: Timestamp) {
        for (id, info) in streams.systems() {
            if self.systems.iter().any(|s| s.id == id) {
                continue;
            }
            let stored =
                self.stored.iter().find(|s| s.system == info.name && s.kind == info.kind).cloned();
            let mut t = SystemTrack {
                id,
                kind: info.kind,
                links: Vec::new(),
                est: None,
                served: None,
                state: CalibrationState::Uncalibrated,
                degenerate: None,
                fault: None,
                cusum: 0.0,
                recent: VecDeque::new(),
                recent_pairs: VecDeque::new(),
                last_solve: None,
                last_step: None,
                centroid_sum: Vector3::zeros(),
                centroid_n: 0.0,
                store: None,
                store_since: None,
                stored: None,
                tau2: 0.0,
                kin: (info.kind == StreamKind::Orientation).then(|| {
                    Box::new(kinematic::KinematicCalibration::new(self.cfg.kinematic.clone(), id))
                }),
                kin_served: None,
                kin_last_step: None,
            };
            if let Some(s) = stored {
                t.est = Some(Estimate { y: s.stage_from_ext, y_cov: s.covariance, s2: s.s2 });
                t.served = Some(s.stage_from_ext);
                t.state = CalibrationState::Calibrated;
                t.store = Some(StoreUse::Validating);
                t.store_since = Some(now);
                if let Some(c) = s.working_centroid {
                    t.centroid_sum = c;
                    t.centroid_n = 1.0;
                }
                t.stored = Some(s);
            }
            self.systems.push(t);
        }
    }
}

impl SystemTrack {
    fn centroid(&self) -> Vector3<f64> {
        if self.centroid_n > 0.0 {
            self.centroid_sum / self.centroid_n
        } else {
            Vector3::zeros()
        }
    }

    fn kinds(&self) -> Vec<StreamKind> {
        self.links.iter().map(|l| l.kind).collect()
    }

    /// Brings the link list in line with the committed links of this system.
    fn sync_links(&mut self, streams: &Streams, links: &[Link]) {
        for l in &mut self.links {
            l.seen = false;
        }
        for link in links {
            let Some(reference) = link.linked_device() else { continue };
            let Some(st) = streams.get(link.stream) else { continue };
            if st.info.system() != Some(self.id) {
                continue;
            }
            // A reference in this same system cannot calibrate it.
            if streams.get(reference).and_then(|r| r.info.system()) == Some(self.id) {
                continue;
            }
            if let Some(t) =
                self.links.iter_mut().find(|t| t.stream == link.stream && t.reference == reference)
            {
                t.seen = true;
                continue;
            }
            let mut x = None;
            let mut x_cov = Matrix6::zeros();
            if let Some(s) = &self.stored {
                let sensor = &st.info.name;
                let dev = streams.get(reference).map(|r| r.info.name.clone()).unwrap_or_default();
                if let Some(sl) = s.links.iter().find(|l| &l.sensor == sensor && l.reference == dev)
                {
                    x = Some(sl.reference_from_sensor);
                    x_cov = sl.covariance;
                }
            }
            self.links.push(LinkTrack {
                stream: link.stream,
                reference,
                kind: st.info.kind,
                pool: Pool::default(),
                shadow: Pool::default(),
                x,
                x_cov,
                rms: (0.0, 0.0),
                pending: VecDeque::new(),
                recent: VecDeque::new(),
                seen: true,
            });
        }
        self.links.retain(|l| l.seen);
    }
}

/// Where a reference stream's pose comes from at pairing time.
enum RefPose<'a> {
    Runtime,
    /// Another external system: its latency and current answer.
    Chained(Duration, &'a Estimate),
}

impl CalibrationStage for Calibrator {
    fn step(
        &mut self,
        ctx: &StepContext<'_>,
        latency: &[LatencyEstimate],
        links: &[Link],
    ) -> Vec<SystemCalibration> {
        self.ensure_systems(ctx.streams, ctx.now);
        let lat_of = |id: SystemId| {
            latency.iter().find(|l| l.system == id).map_or(Duration::ZERO, |l| l.latency)
        };
        // Order: systems whose references are all runtime devices first, then chained ones.
        for s in &mut self.systems {
            s.sync_links(ctx.streams, links);
        }
        let mut order: Vec<usize> = (0..self.systems.len()).collect();
        let chained = |s: &SystemTrack| {
            s.links
                .iter()
                .any(|l| ctx.streams.get(l.reference).is_some_and(|r| !r.info.is_runtime()))
        };
        order.sort_by_key(|&i| chained(&self.systems[i]));
        for &i in &order {
            // Answers of other systems, for chained references.
            let others: HashMap<SystemId, (Duration, Estimate)> = self
                .systems
                .iter()
                .filter(|o| o.id != self.systems[i].id && o.state != CalibrationState::Uncalibrated)
                .filter_map(|o| o.est.clone().map(|e| (o.id, (lat_of(o.id), e))))
                .collect();
            let lat = lat_of(self.systems[i].id);
            let cfg = self.cfg.clone();
            step_system(&cfg, &mut self.systems[i], ctx, lat, &others);
            step_kinematic(&cfg, &mut self.systems[i], ctx, lat);
        }
        let mut out: Vec<SystemCalibration> = self.systems.iter().map(report).collect();
        out.sort_by_key(|c| c.system);
        out
    }
}

/// Whether a system is served by its kinematic calibration: no link calibrates it.
fn by_kinematics(s: &SystemTrack) -> bool {
    s.state == CalibrationState::Uncalibrated && s.kin_served.is_some()
}

/// Feeds an orientation system's kinematic calibration and blends its served answer (at the
/// calibrator's blend limits, so a re-solve never snaps the avatar). Rigid links, when the
/// system has any that calibrate it, take precedence.
fn step_kinematic(
    cfg: &CalibratorConfig,
    s: &mut SystemTrack,
    ctx: &StepContext<'_>,
    lat: Duration,
) {
    let Some(kin) = s.kin.as_mut() else { return };
    kin.step(ctx, lat);
    let dt = s.kin_last_step.map_or(0.0, |l| (ctx.now - l).as_secs_f64().max(0.0));
    s.kin_last_step = Some(ctx.now);
    if s.state != CalibrationState::Uncalibrated {
        // Links took over: their answer is blended in from the kinematic one, never snapped to.
        if let (Some(k), Some(sv)) = (s.kin_served.take(), s.served.as_mut()) {
            sv.rotation = k.rotation;
        }
        return;
    }
    let Some(answer) = kin.answer() else { return };
    s.kin_served = Some(match s.kin_served {
        None => answer.stage_from_ext,
        Some(served) => blend_step(
            &served,
            &answer.stage_from_ext,
            &Vector3::zeros(),
            dt,
            cfg.blend_speed,
            cfg.blend_rate,
            cfg.blend_tau_s,
        ),
    });
}

fn report(s: &SystemTrack) -> SystemCalibration {
    if by_kinematics(s) {
        let kin = s.kin.as_ref();
        if let (Some(served), Some(kin), Some(answer)) =
            (s.kin_served, kin, kin.and_then(|k| k.answer()))
        {
            let mut cov = answer.covariance;
            // The served answer lags the estimate while blending: the gap is part of its error.
            let gap = so3::minus(&answer.stage_from_ext.rotation, &served.rotation);
            let mut rot = cov.fixed_view_mut::<3, 3>(3, 3);
            rot += gap * gap.transpose();
            let calibrated = kin.is_calibrated(&KinematicAnswer { covariance: cov, ..answer });
            return SystemCalibration {
                system: s.id,
                state: if calibrated {
                    CalibrationState::Calibrated
                } else {
                    CalibrationState::Refining
                },
                stage_from_ext: served,
                covariance: cov,
                fault: false,
                degenerate: None,
                links: Vec::new(),
                store: None,
                method: CalibrationMethod::Kinematics,
            };
        }
    }
    let (y, mut cov) = match (&s.served, &s.est) {
        (Some(y), Some(e)) => (*y, e.y_cov),
        (Some(y), None) => (*y, Matrix6::identity()),
        _ => (Isometry3::identity(), Matrix6::identity() * 1e6),
    };
    // The served answer lags the estimate while blending: the gap is part of its error.
    if let (Some(sv), Some(e)) = (&s.served, &s.est) {
        let gap = se3::minus(&e.y, sv);
        cov += gap * gap.transpose();
    }
    SystemCalibration {
        system: s.id,
        state: s.state,
        stage_from_ext: y,
        covariance: cov,
        fault: s.fault.is_some(),
        degenerate: s.degenerate.clone(),
        links: s
            .links
            .iter()
            .filter_map(|l| {
                l.x.map(|x| LinkCalibration {
                    stream: l.stream,
                    reference: l.reference,
                    reference_from_sensor: x,
                    covariance: l.x_cov,
                    rms_position: l.rms.0,
                    rms_rotation: l.rms.1,
                    samples: l.pool.len(),
                    noise_scale: s.est.as_ref().map_or(1.0, |e| e.s2),
                })
            })
            .collect(),
        store: s.store,
        method: CalibrationMethod::Links,
    }
}

fn step_system(
    cfg: &CalibratorConfig,
    s: &mut SystemTrack,
    ctx: &StepContext<'_>,
    lat: Duration,
    others: &HashMap<SystemId, (Duration, Estimate)>,
) {
    let now = ctx.now;
    // 1. Queue fresh samples of linked streams.
    for sample in ctx.fresh {
        for l in s.links.iter_mut().filter(|l| l.stream == sample.stream) {
            l.pending.push_back((sample.time(), sample.value.as_pose(), meas_cov(&sample.value)));
        }
    }
    // 2. Pair those whose reference is covered.
    let mut new_pairs: Vec<(Timestamp, usize, Pair)> = Vec::new();
    for (li, l) in s.links.iter_mut().enumerate() {
        let Some(rs) = ctx.streams.get(l.reference) else { continue };
        let src = match rs.info.system() {
            None => RefPose::Runtime,
            Some(o) => match others.get(&o) {
                Some((ol, e)) => RefPose::Chained(*ol, e),
                None => {
                    l.pending.clear();
                    continue;
                }
            },
        };
        let ref_lat = match src {
            RefPose::Runtime => Duration::ZERO,
            RefPose::Chained(ol, _) => ol,
        };
        let ref_latest = rs.history.latest().map(|(t, _)| t);
        let ref_cov = rs.latest.as_ref().map(|x| meas_cov(&x.value)).unwrap_or_else(Matrix6::zeros);
        while let Some(&(t, b, b_cov)) = l.pending.front() {
            let t_true = t - lat;
            let Some(latest) = ref_latest else { break };
            if latest < t_true + ref_lat {
                if (now - t).as_secs_f64() > cfg.max_wait_s {
                    l.pending.pop_front();
                    continue;
                }
                break;
            }
            l.pending.pop_front();
            let look =
                ctx.streams.query_at(l.reference, t_true, ref_lat, Duration::from_millis(20));
            // A long gap in the reference means the interpolated pose is a guess: skip it.
            let ok = match &look {
                Lookup::Exact(_) => true,
                Lookup::Interpolated { gap, .. } => gap.as_secs_f64() < 0.1,
                _ => false,
            };
            let Some(rp) = look.into_value().filter(|_| ok) else { continue };
            // The reference's body twist around the pair's time (Y_o cancels for chained ones).
            let h = Duration::from_millis(10);
            let twist = match (
                ctx.streams.query_at(l.reference, t_true - h, ref_lat, Duration::ZERO).into_value(),
                ctx.streams.query_at(l.reference, t_true + h, ref_lat, Duration::ZERO).into_value(),
            ) {
                (Some(a0), Some(a1)) => se3::log(&(a0.inverse() * a1)) / (2.0 * h.as_secs_f64()),
                _ => nalgebra::Vector6::zeros(),
            };
            let (a, a_cov) = match &src {
                RefPose::Runtime => (rp, ref_cov),
                RefPose::Chained(_, e) => {
                    // A = Y_o·B_o: δA = Ad(B_o⁻¹)·δY_o + δB_o.
                    let ad = se3::adjoint(&rp.inverse());
                    (e.y * rp, ad * e.y_cov * ad.transpose() + ref_cov)
                }
            };
            new_pairs.push((t_true, li, Pair { link: li, a, a_cov, b, b_cov, weight: 1.0, twist }));
        }
    }
    // 3. Test each pair against the current answer, then keep it.
    for (t, li, p) in new_pairs {
        s.centroid_sum += p.a.translation.vector;
        s.centroid_n += 1.0;
        test_pair(cfg, s, t, li, &p);
        let l = &mut s.links[li];
        if s.fault.as_ref().is_some_and(|f| !f.accepted) {
            l.shadow.offer(t, p, &cfg.shadow_pool);
        } else {
            l.pool.offer(t, p, &cfg.pool);
        }
        s.recent_pairs.push_back((t, li, p));
    }
    while s.recent_pairs.front().is_some_and(|(t, _, _)| (now - *t).as_secs_f64() > 2.0) {
        s.recent_pairs.pop_front();
    }
    maybe_trip(cfg, s, now);
    // 4. Solve.
    let due = s.last_solve.is_none_or(|t| (now - t).as_secs_f64() >= cfg.solve_interval_s);
    if due && !s.links.is_empty() {
        s.last_solve = Some(now);
        if s.fault.as_ref().is_some_and(|f| !f.accepted) {
            solve_shadow(cfg, s, now);
        } else {
            solve_main(cfg, s, now);
        }
    }
    // Stored answer validated once it has served long enough without a fault.
    if s.store == Some(StoreUse::Validating)
        && s.store_since.is_some_and(|t0| (now - t0).as_secs_f64() >= cfg.validate_s)
        && s.fault.is_none()
        && s.links.iter().any(|l| l.recent.len() >= 5)
    {
        s.store = Some(StoreUse::Validated { at: now });
    }
    // 5. Blend the served answer towards the estimate.
    let dt = s.last_step.map_or(0.0, |t| (now - t).as_secs_f64().max(0.0));
    s.last_step = Some(now);
    if let Some(e) = &s.est {
        let target = e.y;
        let c = s.centroid();
        s.served = Some(match s.served {
            None => target,
            Some(sv) => blend(cfg, &sv, &target, &c, dt),
        });
        if let Some(f) = &s.fault {
            if f.accepted {
                let (et, er) =
                    crate::eval::calibration_error(&target, &s.served.unwrap_or(target), &c);
                if et < 1e-3 && er < 0.05f64.to_radians() {
                    s.fault = None;
                }
            }
        }
    }
}

/// One rate-limited step of the served answer towards the target: an exponential approach,
/// capped so that the working centroid moves at most `blend_speed` and the frame turns at most
/// `blend_rate`.
pub fn blend_step(
    served: &Isometry3<f64>,
    target: &Isometry3<f64>,
    centroid: &Vector3<f64>,
    dt: f64,
    speed: f64,
    rate: f64,
    tau: f64,
) -> Isometry3<f64> {
    let d = se3::minus(target, served);
    let rho = d.fixed_rows::<3>(0).into_owned();
    let th = d.fixed_rows::<3>(3).into_owned();
    let c = served.inverse_transform_point(&(*centroid).into()).coords;
    let move_c = (rho + th.cross(&c)).norm();
    let mut f = 1.0 - (-dt / tau.max(1e-6)).exp();
    if move_c > 0.0 {
        f = f.min(speed * dt / move_c);
    }
    if th.norm() > 0.0 {
        f = f.min(rate * dt / th.norm());
    }
    // Finish outright once the remaining gap is invisible.
    if move_c < 1e-4 && th.norm() < 1e-5 {
        f = 1.0;
    }
    se3::plus(served, &(d * f.clamp(0.0, 1.0)))
}

fn blend(
    cfg: &CalibratorConfig,
    served: &Isometry3<f64>,
    target: &Isometry3<f64>,
    centroid: &Vector3<f64>,
    dt: f64,
) -> Isometry3<f64> {
    blend_step(served, target, centroid, dt, cfg.blend_speed, cfg.blend_rate, cfg.blend_tau_s)
}

/// Whitened χ²/dof of one fresh pair against the current answer, fed to the fault test.
fn test_pair(cfg: &CalibratorConfig, s: &mut SystemTrack, t: Timestamp, li: usize, p: &Pair) {
    let (Some(e), Some(x)) = (&s.est, s.links[li].x) else { return };
    if s.state != CalibrationState::Calibrated {
        return;
    }
    let kind = s.links[li].kind;
    let p = &solve::with_timing_noise(std::slice::from_ref(p), s.tau2)[0];
    let (m2, dof) = solve::mahalanobis(kind, &e.y, &x, p, e.s2.max(1.0));
    let z = m2 / dof as f64;
    let l = &mut s.links[li];
    l.recent.push_back((t, z));
    while l.recent.front().is_some_and(|(t0, _)| (t - *t0).as_secs_f64() > cfg.fault_window_s) {
        l.recent.pop_front();
    }
    if s.fault.is_some() {
        return;
    }
    s.recent.push_back((t, z));
    while s.recent.front().is_some_and(|(t0, _)| (t - *t0).as_secs_f64() > cfg.fault_window_s) {
        s.recent.pop_front();
    }
    // Each pair adds its (capped) excess over the allowance: a glitch adds at most 25 − κ, a
    // moved base adds that on every pair.
    s.cusum = (s.cusum + z.min(25.0) - cfg.cusum_allowance).max(0.0);
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn maybe_trip(cfg: &CalibratorConfig, s: &mut SystemTrack, now: Timestamp) {
    if s.fault.is_some() || s.cusum < cfg.cusum_threshold || s.recent.len() < 5 {
        return;
    }
    let mut all: Vec<f64> = s.recent.iter().map(|x| x.1).collect();
    if median(&mut all) < cfg.fault_median {
        return;
    }
    s.cusum = 0.0;
    s.recent.clear();
    // Which links disagree? If some agree, the others slipped: re-learn their X, keep Y.
    let verdict: Vec<Option<bool>> = s
        .links
        .iter()
        .map(|l| {
            if l.recent.len() < 3 {
                return None;
            }
            let mut v: Vec<f64> = l.recent.iter().map(|x| x.1).collect();
            Some(median(&mut v) >= cfg.fault_median)
        })
        .collect();
    let good = verdict.iter().filter(|v| **v == Some(false)).count();
    let bad = verdict.iter().filter(|v| **v == Some(true)).count();
    if good >= 1 && bad >= 1 {
        for (l, v) in s.links.iter_mut().zip(&verdict) {
            if *v == Some(true) {
                l.pool.clear();
                l.x = None;
                l.recent.clear();
            }
        }
        return;
    }
    if s.store == Some(StoreUse::Validating) {
        s.store = Some(StoreUse::Discarded { at: now });
    }
    // The base (or the runtime's origin) moved: shadow re-solve from post-fault data.
    s.fault = Some(Fault { since: now, accepted: false, priors_failed: false });
    s.state = CalibrationState::Refining;
    let since = now - Duration::from_secs_f64(cfg.fault_window_s);
    for l in &mut s.links {
        l.shadow.clear();
    }
    for (t, li, p) in s.recent_pairs.iter() {
        if *t >= since {
            if let Some(l) = s.links.get_mut(*li) {
                l.shadow.offer(*t, *p, &cfg.shadow_pool);
            }
        }
    }
}

/// Gathers a set of pools into one problem: (kinds, pairs). Links without pairs stay in the
/// list (their X keeps its value) so indices match `s.links`.
fn gather(s: &SystemTrack, shadow: bool, now: Timestamp, tau: f64) -> Vec<Pair> {
    let mut pairs = Vec::new();
    for (li, l) in s.links.iter().enumerate() {
        let pool = if shadow { &l.shadow } else { &l.pool };
        pairs.extend(pool.pairs(li, now, tau));
    }
    pairs
}

/// The problem restricted to links that have pairs (a link with none would make H singular).
fn compact(kinds: &[StreamKind], pairs: &[Pair]) -> (Vec<usize>, Vec<StreamKind>, Vec<Pair>) {
    let mut used: Vec<usize> = pairs.iter().map(|p| p.link).collect();
    used.sort_unstable();
    used.dedup();
    let ks = used.iter().map(|&l| kinds[l]).collect();
    let ps = pairs
        .iter()
        .map(|p| Pair { link: used.iter().position(|&u| u == p.link).unwrap_or(0), ..*p })
        .collect();
    (used, ks, ps)
}

fn solve_main(cfg: &CalibratorConfig, s: &mut SystemTrack, now: Timestamp) {
    let kinds = s.kinds();
    let pairs = gather(s, false, now, cfg.forgetting_tau_s);
    let (used, ks, raw) = compact(&kinds, &pairs);
    if raw.len() < 8 {
        s.degenerate = Some("too few informative samples yet".into());
        return;
    }
    let ps = solve::with_timing_noise(&raw, s.tau2);
    s.degenerate = select::degeneracy(&ps, ks.len());
    // Warm start from the current answer when every used link has an X; else closed form.
    let warm = s.est.as_ref().and_then(|e| {
        let xs: Option<Vec<_>> = used.iter().map(|&l| s.links[l].x).collect();
        xs.map(|x| (e.y, x))
    });
    let warm = warm.or_else(|| {
        // Y known (e.g. from a store), some X missing: X given Y.
        s.est.as_ref().map(|e| {
            let x = used
                .iter()
                .enumerate()
                .map(|(k, &l)| {
                    s.links[l].x.unwrap_or_else(|| solve::x_given_y(ks[k], &ps, k, &e.y))
                })
                .collect();
            (e.y, x)
        })
    });
    let mut candidates = Vec::new();
    if let Some(w) = warm {
        candidates.push(w);
    }
    if s.state != CalibrationState::Calibrated || candidates.is_empty() {
        if let Some(g) = solve::initial_guess(&ks, &ps) {
            candidates.push(g);
        }
    }
    let priors = vec![None; ks.len()];
    let mut best: Option<solve::Solution> = None;
    for (y0, x0) in candidates {
        if let Some(sol) = solve::refine(&ks, &ps, &y0, &x0, &priors, &cfg.solve) {
            // Compare by robust cost proxy: s2 (same data for both candidates).
            if best.as_ref().is_none_or(|b| sol.s2 < b.s2) {
                best = Some(sol);
            }
        }
    }
    let Some(sol) = best else { return };
    s.tau2 = solve::fit_timing_noise(&ks, &sol.y, &sol.x, &raw);
    apply_solution(cfg, s, &used, sol);
}

fn apply_solution(
    cfg: &CalibratorConfig,
    s: &mut SystemTrack,
    used: &[usize],
    sol: solve::Solution,
) {
    let c = s.centroid();
    let (st, sr) = sigmas_at(&sol.y, &sol.y_cov, &c);
    let rotation_only = s.kind == StreamKind::Orientation;
    let st = if rotation_only { 0.0 } else { st };
    let ok_refine = 3.0 * st < cfg.refine_m && 3.0 * sr < cfg.refine_rad;
    let fits = sol.s2 < cfg.max_s2 && sol.outlier_fraction < cfg.max_outlier_fraction;
    let ok_cal = 3.0 * st < cfg.calibrated_m
        && 3.0 * sr < cfg.calibrated_rad
        && fits
        && s.degenerate.is_none();
    // Hysteresis: a calibrated system drops back only if it clearly lost its footing.
    let keep_cal = 3.0 * st < 2.0 * cfg.calibrated_m && 3.0 * sr < 2.0 * cfg.calibrated_rad && fits;
    let new_state = match s.state {
        CalibrationState::Calibrated if keep_cal => CalibrationState::Calibrated,
        _ if ok_cal => CalibrationState::Calibrated,
        _ if ok_refine => CalibrationState::Refining,
        _ => CalibrationState::Uncalibrated,
    };
    // A stored answer being validated is not overwritten by an unobservable early solve.
    if s.store == Some(StoreUse::Validating) && !ok_cal {
        return;
    }
    if new_state == CalibrationState::Uncalibrated && s.state != CalibrationState::Uncalibrated {
        // Keep serving what we had; the new solve is not informative enough.
        return;
    }
    // A calibrated answer whose fresh pairs still pass the fault test is not replaced by a solve
    // that is merely less certain while its residuals fit: that solve lost data, not accuracy.
    // It happens when the identification drops links for a while (re-deciding them after a
    // base move): the remaining pools, e.g. a head joint alone, no longer pin Y down and their
    // answer wanders by centimetres, while the data the current answer came from were not
    // wrong. Whether an answer stopped fitting is the fault test's to say, not a lack of data.
    if s.state == CalibrationState::Calibrated && s.fault.is_none() && fits && !keep_cal {
        return;
    }
    s.state = new_state;
    if new_state == CalibrationState::Uncalibrated {
        return;
    }
    for (k, &l) in used.iter().enumerate() {
        s.links[l].x = Some(sol.x[k]);
        s.links[l].x_cov = sol.x_cov[k];
        s.links[l].rms = sol.link_rms[k];
    }
    s.est = Some(Estimate { y: sol.y, y_cov: sol.y_cov, s2: sol.s2 });
}

fn solve_shadow(cfg: &CalibratorConfig, s: &mut SystemTrack, now: Timestamp) {
    let Some(f) = s.fault.clone() else { return };
    let kinds = s.kinds();
    let pairs = gather(s, true, now, cfg.forgetting_tau_s);
    let (used, ks, ps) = compact(&kinds, &pairs);
    if ps.len() < 6 {
        return;
    }
    let ps = solve::with_timing_noise(&ps, s.tau2);
    let elapsed = (now - f.since).as_secs_f64();
    // With the known X's as priors, every post-fault pair constrains all of Y: re-lock is fast.
    // If that does not fit (the X's are wrong too, e.g. sensors were remounted), solve freely.
    let free = f.priors_failed && elapsed > cfg.shadow_free_after_s;
    let x0: Option<Vec<_>> = used.iter().map(|&l| s.links[l].x).collect();
    let (y0, x0, priors) = match (x0, free) {
        (Some(x0), false) => {
            let y0 = solve::y_given_x(&ks, &ps, &x0).unwrap_or(Isometry3::identity());
            let priors = used
                .iter()
                .map(|&l| {
                    let mut cov = s.links[l].x_cov * 4.0;
                    for i in 0..3 {
                        cov[(i, i)] += 1e-3f64.powi(2);
                        cov[(3 + i, 3 + i)] += 0.1f64.to_radians().powi(2);
                    }
                    s.links[l].x.map(|mean| XPrior { mean, cov })
                })
                .collect();
            (y0, x0, priors)
        }
        _ => match solve::initial_guess(&ks, &ps) {
            Some((y0, x0)) => (y0, x0, vec![None; ks.len()]),
            None => return,
        },
    };
    let Some(sol) = solve::refine(&ks, &ps, &y0, &x0, &priors, &cfg.solve) else { return };
    let c = s.centroid();
    let (st, sr) = sigmas_at(&sol.y, &sol.y_cov, &c);
    let st = if s.kind == StreamKind::Orientation { 0.0 } else { st };
    let old_s2 = s.est.as_ref().map_or(1.0, |e| e.s2);
    let fits = sol.s2 < cfg.max_s2.min(4.0 * old_s2.max(1.0))
        && sol.outlier_fraction < cfg.max_outlier_fraction;
    if !fits && !free && elapsed > 1.0 {
        if let Some(f) = &mut s.fault {
            f.priors_failed = true;
        }
    }
    if elapsed < cfg.shadow_min_s || !fits {
        return;
    }
    let set_x = |s: &mut SystemTrack| {
        for (k, &l) in used.iter().enumerate() {
            s.links[l].x = Some(sol.x[k]);
            s.links[l].x_cov = sol.x_cov[k];
            s.links[l].rms = sol.link_rms[k];
        }
    };
    if 3.0 * st < cfg.calibrated_m && 3.0 * sr < cfg.calibrated_rad {
        // Take over: the shadow pools become the main pools; the blend finishes the fault.
        for l in &mut s.links {
            l.pool = std::mem::take(&mut l.shadow);
            l.recent.clear();
        }
        set_x(s);
        s.est = Some(Estimate { y: sol.y, y_cov: sol.y_cov, s2: sol.s2 });
        s.state = CalibrationState::Calibrated;
        s.fault = Some(Fault { accepted: true, ..f });
        s.cusum = 0.0;
        s.recent.clear();
        s.degenerate = None;
    } else if 3.0 * st < cfg.refine_m && 3.0 * sr < cfg.refine_rad {
        // Clearly better than the contradicted answer already: start moving towards it (the
        // blend limits the rate) while the shadow keeps collecting.
        s.est = Some(Estimate { y: sol.y, y_cov: sol.y_cov, s2: sol.s2 });
    }
}

/// Per-sample error statistics of a pair set against an answer: (RMS m, RMS rad).
pub fn rms_errors(
    kind: StreamKind,
    y: &Isometry3<f64>,
    x: &Isometry3<f64>,
    pairs: &[Pair],
) -> (f64, f64) {
    let mut et = 0.0;
    let mut er = 0.0;
    for p in pairs {
        let lin = solve::linearize(kind, y, x, p);
        match kind {
            StreamKind::Pose => {
                et += lin.r[0] * lin.r[0] + lin.r[1] * lin.r[1] + lin.r[2] * lin.r[2];
                er += lin.r[3] * lin.r[3] + lin.r[4] * lin.r[4] + lin.r[5] * lin.r[5];
            }
            StreamKind::Position => et += lin.r.iter().map(|v| v * v).sum::<f64>(),
            StreamKind::Orientation => er += lin.r.iter().map(|v| v * v).sum::<f64>(),
        }
    }
    let n = pairs.len().max(1) as f64;
    ((et / n).sqrt(), (er / n).sqrt())
}
