//! Evaluation: the engine's beliefs over a run, compared with the truth, summed up as the report
//! of `shared/scenarios/SCHEMA.md`.
//!
//! The evaluator is fed, at each step, the engine's [`Snapshot`] and a [`TruthFrame`] for the
//! same host time, and knows the run's set-up ([`EvalSetup`]). It never looks inside a stage, so
//! any engine (or an oracle in tests) can be scored the same way. Definitions follow SCHEMA.md:
//!
//! - A link counts once it is *committed* ([`LinkState::Linked`]); candidates never count.
//!   `wrong_links` counts sensors ever committed to a device other than the true one, except,
//!   for [`REATTACH_GRACE_S`] after a reattach event of the sensor, to the device it was on just
//!   before (the old link is allowed that long to be dropped).
//! - `first_correct_s` is measured from the **first motion**: the first host time at which any
//!   runtime device's true angular speed exceeds [`FIRST_MOTION_OMEGA`] or its true linear speed
//!   exceeds [`FIRST_MOTION_SPEED`], both measured over the last [`FIRST_MOTION_BASELINE_S`]
//!   (long enough that capture jitter in a clip does not count as motion). A link already right
//!   before that counts as 0. `first_motion_s` in the report says when it was, and each link's
//!   `device_first_motion_s` when its own (true) device first moved: a head tracker cannot be
//!   identified while only the hands move.
//! - Calibration error: `E = truth⁻¹ · estimate` (both `stage_from_ext`); its translation is
//!   measured at the working-volume centroid, `|E·c − c|` with `c` the centroid in ext
//!   coordinates, and its rotation is the angle of `E`.
//! - `converged_s`, `recovered_s`: the first time after which the error stays under the bounds
//!   until the next base move or the end.
//! - Fusion errors: every fused joint against the true pose of its segment, over the frames after
//!   every calibrated system converged (all frames if no system converges).
//! - The external-only baseline is scored like the fused joints, against the truth at the
//!   frame's time: each calibrated sensor's newest sample, as a consumer without fusion would
//!   show it now (SCHEMA.md: "the same measure"). Its latency is therefore part of its error.
//!   The same samples against the truth at their own (past) times are reported as
//!   `external_only_at_sample_time_mean_error_mm`: the streams' noise floor, not something
//!   any output at the present can reach. `fused_on_external_joints_mean_error_mm` scores the
//!   fused joints of only the segments that baseline covers in that frame, so that the two are
//!   compared on the same joints.

mod report;

pub use report::*;

use nalgebra::{Isometry3, Vector3};

use crate::motion::Segment;
use crate::pipeline::{CalibrationState, LinkState, Snapshot, StoreUse};
use crate::stream::{Measurement, StreamId, StreamKind, SystemId};
use crate::time::Timestamp;

/// Radius around the working centroid over which a calibration's frame-to-frame step is
/// measured (a body's joints are within about a metre of its centre).
pub const CALIBRATION_STEP_RADIUS_M: f64 = 1.0;

/// How long after a reattach the old link may linger without counting as wrong.
pub const REATTACH_GRACE_S: f64 = 3.0;

/// The user has started moving once a runtime device turns faster than this (rad/s, about
/// 11°/s) ...
pub const FIRST_MOTION_OMEGA: f64 = 0.2;
/// ... or moves faster than this (m/s) ...
pub const FIRST_MOTION_SPEED: f64 = 0.1;
/// ... averaged over this long (s).
pub const FIRST_MOTION_BASELINE_S: f64 = 0.1;

#[derive(Clone, Debug)]
pub struct EvalDevice {
    pub stream: StreamId,
    pub name: String,
}

#[derive(Clone, Debug)]
pub struct EvalSystem {
    pub id: SystemId,
    pub name: String,
    pub kind: StreamKind,
    pub true_latency_ms: f64,
    /// Times of base moves (seconds), ascending.
    pub move_events_s: Vec<f64>,
    /// Times of sensor reattachments in this system (seconds).
    pub reattach_events_s: Vec<f64>,
}

#[derive(Clone, Debug)]
pub struct EvalSensor {
    pub stream: StreamId,
    pub system: SystemId,
    pub name: String,
    pub decoy: bool,
}

/// What the evaluator knows before the run.
#[derive(Clone, Debug)]
pub struct EvalSetup {
    pub scenario: String,
    pub seed: u64,
    pub duration_s: f64,
    pub devices: Vec<EvalDevice>,
    pub systems: Vec<EvalSystem>,
    pub sensors: Vec<EvalSensor>,
    /// Centroid of the user's working volume in stage space.
    pub working_centroid: Vector3<f64>,
    pub translation_bound_m: f64,
    pub rotation_bound_rad: f64,
}

/// The newest sample the engine has of one external sensor, and where that sensor really was.
#[derive(Clone, Copy, Debug)]
pub struct SensorObservation {
    pub measured: Measurement,
    /// The sensor's true position in stage space at the time the sample was true.
    pub true_point_in_stage: Vector3<f64>,
    /// The sensor's true position in stage space at the frame's time (the present).
    pub true_point_now_in_stage: Vector3<f64>,
    /// The segment the sensor sits on, if it is one of the canonical segments.
    pub segment: Option<Segment>,
}

/// The truth at one host time.
#[derive(Clone, Debug)]
pub struct TruthFrame {
    pub time: Timestamp,
    /// `stage_from_segment` of every canonical segment.
    pub segments: Vec<(Segment, Isometry3<f64>)>,
    /// `stage_from_ext` per system (indexed like [`EvalSetup::systems`]).
    pub stage_from_ext: Vec<Isometry3<f64>>,
    /// The true device of each sensor (indexed like [`EvalSetup::sensors`]).
    pub sensor_device: Vec<Option<StreamId>>,
    /// The newest sample of each sensor (indexed like [`EvalSetup::sensors`]).
    pub sensor_latest: Vec<Option<SensorObservation>>,
    /// The true, noise-free `stage_from_device` of each runtime device (indexed like
    /// [`EvalSetup::devices`]), for the first-motion time.
    pub device_poses: Vec<Isometry3<f64>>,
}

#[derive(Clone, Debug, Default)]
struct SensorTrack {
    ever_expected: bool,
    first_correct: Option<f64>,
    time_after_first: f64,
    correct_after_first: f64,
    wrong: bool,
    decoy_linked: bool,
    last_truth: Option<StreamId>,
    /// The truth before the most recent change, and when it changed.
    previous_truth: Option<(Option<StreamId>, f64)>,
    final_device: Option<StreamId>,
    final_truth: Option<StreamId>,
    /// The latest move of the sensor from one device to another: (time, old, new).
    moved: Option<(f64, StreamId, StreamId)>,
    relinked_after: Option<f64>,
    old_dropped_after: Option<f64>,
    /// The fusion's segment assignment: ever made, the current one and since when, the first
    /// time it was the true segment, and the time spent on another segment.
    ever_assigned: bool,
    assigned: Option<(Segment, f64)>,
    first_right_assignment: Option<f64>,
    wrong_assignment_s: f64,
    /// The sensor's true segment in the newest frame that had a sample of it.
    true_segment: Option<Segment>,
}

/// Tracks "first time after which the error stays under the bounds" over one interval.
#[derive(Clone, Copy, Debug, Default)]
struct Settling {
    since: Option<f64>,
}

impl Settling {
    fn observe(&mut self, t: f64, within: bool) {
        match (within, self.since) {
            (true, None) => self.since = Some(t),
            (false, _) => self.since = None,
            _ => {}
        }
    }
}

#[derive(Clone, Debug, Default)]
struct SystemTrack {
    seen_calibration: bool,
    /// Settling per interval between base moves: index 0 before the first move.
    settling: Vec<Settling>,
    detected: Vec<Option<f64>>,
    final_error: Option<(f64, f64)>,
    final_sigma: Option<(f64, f64)>,
    final_state: Option<CalibrationState>,
    final_method: Option<&'static str>,
    final_degenerate: Option<String>,
    final_latency: Option<(f64, f64)>,
    /// Max fused-joint jump per interval after a move ([`jump_beyond_motion`]).
    max_jump: Vec<Option<f64>>,
    /// Max fused-joint step beyond the true step alone per interval after a move (the first
    /// implementation of `max_jump_mm`, kept for comparison).
    max_beyond_truth: Vec<Option<f64>>,
    /// Max frame-to-frame step of the served calibration per interval after a move.
    max_step: Vec<Option<f64>>,
    previous_served: Option<Isometry3<f64>>,
    store: Option<String>,
    store_discarded: Option<f64>,
}

#[derive(Clone, Debug)]
struct FusionFrame {
    t: f64,
    position_errors: Vec<f64>,
    rotation_errors: Vec<f64>,
    external_errors: Vec<f64>,
    external_errors_at_sample_time: Vec<f64>,
    fused_on_external: Vec<f64>,
}

type JointPositions = Vec<(Segment, Vector3<f64>)>;

/// Scores a run.
#[derive(Debug)]
pub struct Evaluator {
    setup: EvalSetup,
    sensors: Vec<SensorTrack>,
    systems: Vec<SystemTrack>,
    fusion_frames: Vec<FusionFrame>,
    /// The previous frame's fused and true joint positions.
    previous_joints: Option<(JointPositions, JointPositions)>,
    /// The previous frame's fused step per joint (fused position minus the one before).
    previous_steps: JointPositions,
    last_t: Option<f64>,
    any_link_stage: bool,
    any_latency_stage: bool,
    any_calibration_stage: bool,
    any_fusion: bool,
    joint_count: Option<usize>,
    /// Recent true device poses (time, poses), for the first-motion test.
    recent_devices: std::collections::VecDeque<(f64, Vec<Isometry3<f64>>)>,
    first_motion: Option<f64>,
    /// The first motion of each device (indexed like [`EvalSetup::devices`]).
    device_first_motion: Vec<Option<f64>>,
}

/// How far one frame-to-frame step of a fused joint (`step`, m) jumps beyond the motion itself:
/// what it differs by from the true step of the same joint *and* from the joint's own previous
/// step (the smaller of the two). A step that follows the truth is motion; so is one that
/// continues the joint's own motion (a joint that lost its sensor and coasts, or lags a fast
/// kick it never saw, is inaccurate, not jumping: its error counts in the fusion errors). What
/// remains is a step neither explains: a correction snapping into the output. Without a previous
/// step (the first scored frame) the true step alone is the reference.
pub fn jump_beyond_motion(
    step: &Vector3<f64>,
    true_step: &Vector3<f64>,
    previous_step: Option<&Vector3<f64>>,
) -> f64 {
    let beyond_truth = (step - true_step).norm();
    previous_step.map_or(beyond_truth, |p| beyond_truth.min((step - p).norm()))
}

/// Calibration error of `estimate` against `truth` (both `stage_from_ext`), as (metres at the
/// centroid, radians).
pub fn calibration_error(
    truth: &Isometry3<f64>,
    estimate: &Isometry3<f64>,
    centroid_in_stage: &Vector3<f64>,
) -> (f64, f64) {
    let e = truth.inverse() * estimate;
    let c = truth.inverse_transform_point(&(*centroid_in_stage).into());
    let moved = e.transform_point(&c);
    ((moved - c).norm(), e.rotation.angle())
}

impl Evaluator {
    pub fn new(setup: EvalSetup) -> Self {
        let moves: Vec<usize> = setup.systems.iter().map(|s| s.move_events_s.len()).collect();
        Evaluator {
            sensors: vec![SensorTrack::default(); setup.sensors.len()],
            systems: moves
                .iter()
                .map(|&m| SystemTrack {
                    settling: vec![Settling::default(); m + 1],
                    detected: vec![None; m],
                    max_jump: vec![None; m],
                    max_beyond_truth: vec![None; m],
                    max_step: vec![None; m],
                    ..Default::default()
                })
                .collect(),
            setup,
            fusion_frames: Vec::new(),
            previous_joints: None,
            previous_steps: Vec::new(),
            last_t: None,
            any_link_stage: false,
            any_latency_stage: false,
            any_calibration_stage: false,
            any_fusion: false,
            joint_count: None,
            recent_devices: std::collections::VecDeque::new(),
            first_motion: None,
            device_first_motion: Vec::new(),
        }
    }

    /// A system's name in the setup (empty if the setup has none by that id).
    fn system_name(&self, id: SystemId) -> String {
        self.setup.systems.iter().find(|x| x.id == id).map_or(String::new(), |x| x.name.clone())
    }

    fn device_name(&self, id: Option<StreamId>) -> Option<String> {
        let id = id?;
        self.setup.devices.iter().find(|d| d.stream == id).map(|d| d.name.clone())
    }

    /// Feeds one step: the engine's snapshot and the truth at the same host time.
    pub fn observe(&mut self, snap: &Snapshot, truth: &TruthFrame) {
        let t = truth.time.as_secs_f64();
        let dt = self.last_t.map_or(0.0, |l| (t - l).max(0.0));
        self.last_t = Some(t);
        self.any_link_stage |= snap.stages.identification;
        self.any_latency_stage |= snap.stages.latency;
        self.any_calibration_stage |= snap.stages.calibration;
        self.observe_motion(truth, t);
        self.observe_links(snap, truth, t, dt);
        self.observe_systems(snap, truth, t);
        self.observe_fusion(snap, truth, t);
        self.observe_assignments(snap, truth, t, dt);
    }

    /// The fusion's tracker assignments against each sensor's true segment (none for a decoy:
    /// it is on no segment of this user).
    fn observe_assignments(&mut self, snap: &Snapshot, truth: &TruthFrame, t: f64, dt: f64) {
        for (i, s) in self.setup.sensors.iter().enumerate() {
            let tr = &mut self.sensors[i];
            if let Some(obs) = truth.sensor_latest.get(i).copied().flatten() {
                tr.true_segment = obs.segment.filter(|_| !s.decoy);
            }
            let now = snap.assignments.iter().find(|a| a.stream == s.stream).map(|a| a.segment);
            if now != tr.assigned.map(|a| a.0) {
                tr.assigned = now.map(|seg| (seg, t));
            }
            let Some(seg) = now else { continue };
            tr.ever_assigned = true;
            if Some(seg) == tr.true_segment {
                tr.first_right_assignment.get_or_insert(t);
            } else {
                tr.wrong_assignment_s += dt;
            }
        }
    }

    /// Finds the first motion: a device's true speed over the last baseline above the thresholds
    /// (per device, and the first of them).
    fn observe_motion(&mut self, truth: &TruthFrame, t: f64) {
        let n = truth.device_poses.len();
        if n == 0 {
            return;
        }
        self.device_first_motion.resize(n, None);
        if self.device_first_motion.iter().all(Option::is_some) {
            return;
        }
        while self.recent_devices.len() > 1
            && self.recent_devices.get(1).is_some_and(|r| t - r.0 >= FIRST_MOTION_BASELINE_S)
        {
            self.recent_devices.pop_front();
        }
        if let Some((t0, old)) = self.recent_devices.front() {
            let dt = t - t0;
            if dt >= FIRST_MOTION_BASELINE_S {
                for (i, (a, b)) in old.iter().zip(&truth.device_poses).enumerate() {
                    let moving = a.rotation.angle_to(&b.rotation) / dt > FIRST_MOTION_OMEGA
                        || (b.translation.vector - a.translation.vector).norm() / dt
                            > FIRST_MOTION_SPEED;
                    if moving && self.device_first_motion[i].is_none() {
                        self.device_first_motion[i] = Some(t);
                        self.first_motion.get_or_insert(t);
                    }
                }
            }
        }
        self.recent_devices.push_back((t, truth.device_poses.clone()));
    }

    fn observe_links(&mut self, snap: &Snapshot, truth: &TruthFrame, t: f64, dt: f64) {
        for (i, s) in self.setup.sensors.iter().enumerate() {
            let tr = &mut self.sensors[i];
            let true_dev = truth.sensor_device.get(i).copied().flatten();
            if true_dev != tr.last_truth {
                if tr.ever_expected || tr.last_truth.is_some() {
                    tr.previous_truth = Some((tr.last_truth, t));
                }
                if let (Some(old), Some(new)) = (tr.last_truth, true_dev) {
                    tr.moved = Some((t, old, new));
                    tr.relinked_after = None;
                    tr.old_dropped_after = None;
                }
                tr.last_truth = true_dev;
            }
            tr.ever_expected |= true_dev.is_some();
            let linked = snap
                .link_of(s.stream)
                .filter(|l| l.state == LinkState::Linked)
                .and_then(|l| l.device);
            if let Some(dev) = linked {
                if s.decoy {
                    tr.decoy_linked = true;
                } else if Some(dev) != true_dev {
                    let grace = tr
                        .previous_truth
                        .is_some_and(|(prev, at)| prev == Some(dev) && t - at <= REATTACH_GRACE_S);
                    if !grace {
                        tr.wrong = true;
                    }
                }
            }
            if let Some((at, old, new)) = tr.moved {
                if tr.old_dropped_after.is_none() && linked != Some(old) {
                    tr.old_dropped_after = Some(t - at);
                }
                if tr.relinked_after.is_none() && linked == Some(new) {
                    tr.relinked_after = Some(t - at);
                }
            }
            if tr.first_correct.is_none() && true_dev.is_some() && linked == true_dev {
                tr.first_correct = Some(t);
            } else if tr.first_correct.is_some() {
                tr.time_after_first += dt;
                if linked == true_dev {
                    tr.correct_after_first += dt;
                }
            }
            tr.final_device = linked;
            tr.final_truth = true_dev;
        }
    }

    fn observe_systems(&mut self, snap: &Snapshot, truth: &TruthFrame, t: f64) {
        for (i, sys) in self.setup.systems.iter().enumerate() {
            let tr = &mut self.systems[i];
            if let Some(l) = snap.latency_of(sys.id) {
                tr.final_latency = Some((l.latency.as_millis_f64(), l.sigma.as_millis_f64()));
            }
            let interval = sys.move_events_s.iter().filter(|&&m| m <= t).count();
            let cal = snap.calibration_of(sys.id);
            let error = cal.filter(|c| c.state != CalibrationState::Uncalibrated).map(|c| {
                calibration_error(
                    &truth.stage_from_ext[i],
                    &c.stage_from_ext,
                    &self.setup.working_centroid,
                )
            });
            if let Some(c) = cal {
                tr.seen_calibration = true;
                tr.final_state = Some(c.state);
                tr.final_method = Some(c.method.name());
                tr.final_degenerate = c.degenerate.clone();
                // The 1σ of the same two quantities as the error: translation at the centroid.
                let (ts, rs) = crate::calibrate::sigmas_at(
                    &c.stage_from_ext,
                    &c.covariance,
                    &self.setup.working_centroid,
                );
                tr.final_sigma = Some((ts, rs));
                tr.store = c.store.map(|u| match u {
                    StoreUse::Validating => "validating".to_string(),
                    StoreUse::Validated { .. } => "validated".to_string(),
                    StoreUse::Discarded { .. } => "discarded".to_string(),
                });
                if let Some(StoreUse::Discarded { at }) = c.store {
                    tr.store_discarded = Some(at.as_secs_f64());
                }
                // How far the served answer moved points of the working volume (within
                // CALIBRATION_STEP_RADIUS_M of its centroid) since the previous frame.
                if c.state != CalibrationState::Uncalibrated {
                    if let (Some(prev), true) = (tr.previous_served, interval > 0) {
                        let ce = prev.inverse_transform_point(&self.setup.working_centroid.into());
                        let d = (c.stage_from_ext * ce - prev * ce).norm()
                            + (prev.rotation.inverse() * c.stage_from_ext.rotation).angle()
                                * CALIBRATION_STEP_RADIUS_M;
                        let slot = &mut tr.max_step[interval - 1];
                        *slot = Some(slot.map_or(d, |m: f64| m.max(d)));
                    }
                    tr.previous_served = Some(c.stage_from_ext);
                }
                if interval > 0 && c.fault && tr.detected[interval - 1].is_none() {
                    tr.detected[interval - 1] = Some(t);
                }
            }
            tr.final_error = error;
            let within = error.is_some_and(|(et, er)| {
                et <= self.setup.translation_bound_m && er <= self.setup.rotation_bound_rad
            });
            tr.settling[interval].observe(t, within);
        }
    }

    fn observe_fusion(&mut self, snap: &Snapshot, truth: &TruthFrame, t: f64) {
        let Some(sk) = &snap.skeleton else {
            self.previous_joints = None;
            self.previous_steps.clear();
            return;
        };
        self.any_fusion = true;
        // Body joints only: hand joints have no ground truth of their own in the simulator.
        self.joint_count =
            Some(sk.joints.iter().filter(|j| j.valid && j.body_segment().is_some()).count());
        let truth_of = |seg: Segment| truth.segments.iter().find(|(s, _)| *s == seg).map(|x| x.1);
        let mut frame = FusionFrame {
            t,
            position_errors: Vec::new(),
            rotation_errors: Vec::new(),
            external_errors: Vec::new(),
            external_errors_at_sample_time: Vec::new(),
            fused_on_external: Vec::new(),
        };
        let mut fused = Vec::new();
        let mut real = Vec::new();
        for j in sk.joints.iter().filter(|j| j.valid) {
            let Some(seg) = j.body_segment() else { continue };
            let Some(tp) = truth_of(seg) else { continue };
            frame
                .position_errors
                .push((j.stage_from_joint.translation.vector - tp.translation.vector).norm());
            frame
                .rotation_errors
                .push((tp.rotation.inverse() * j.stage_from_joint.rotation).angle());
            fused.push((seg, j.stage_from_joint.translation.vector));
            real.push((seg, tp.translation.vector));
        }
        // The external-only baseline: each calibrated sensor's newest sample mapped to stage.
        let mut covered: Vec<Segment> = Vec::new();
        for (i, s) in self.setup.sensors.iter().enumerate() {
            let Some(obs) = truth.sensor_latest.get(i).copied().flatten() else { continue };
            if obs.segment.is_none() {
                continue;
            }
            let Some(cal) = snap.calibration_of(s.system) else { continue };
            if cal.state == CalibrationState::Uncalibrated {
                continue;
            }
            let p = match obs.measured {
                Measurement::Pose { pose, .. } => pose.translation.vector,
                Measurement::Position { position, .. } => position,
                Measurement::Orientation { .. } => continue,
            };
            let in_stage = cal.stage_from_ext.transform_point(&p.into()).coords;
            frame.external_errors.push((in_stage - obs.true_point_now_in_stage).norm());
            frame.external_errors_at_sample_time.push((in_stage - obs.true_point_in_stage).norm());
            if let Some(seg) = obs.segment {
                if !covered.contains(&seg) {
                    covered.push(seg);
                }
            }
        }
        for (seg, f) in &fused {
            if covered.contains(seg) {
                if let Some(tp) = truth_of(*seg) {
                    frame.fused_on_external.push((f - tp.translation.vector).norm());
                }
            }
        }
        // Jumps (`jump_beyond_motion`), per joint, charged to the interval after the latest base
        // move of any system.
        let mut steps = Vec::with_capacity(fused.len());
        if let Some((pf, pr)) = &self.previous_joints {
            let (mut jump, mut beyond_truth): (f64, f64) = (0.0, 0.0);
            for ((seg, f), (_, r)) in fused.iter().zip(real.iter()) {
                let prev = pf.iter().zip(pr.iter()).find(|((s, _), _)| s == seg);
                if let Some(((_, f0), (_, r0))) = prev {
                    let step = f - f0;
                    let own = self.previous_steps.iter().find(|(s, _)| s == seg).map(|x| x.1);
                    jump = jump.max(jump_beyond_motion(&step, &(r - r0), own.as_ref()));
                    beyond_truth = beyond_truth.max((step - (r - r0)).norm());
                    steps.push((*seg, step));
                }
            }
            for (i, sys) in self.setup.systems.iter().enumerate() {
                let interval = sys.move_events_s.iter().filter(|&&m| m <= t).count();
                if interval > 0 {
                    let tr = &mut self.systems[i];
                    for (slot, v) in [
                        (&mut tr.max_jump[interval - 1], jump),
                        (&mut tr.max_beyond_truth[interval - 1], beyond_truth),
                    ] {
                        *slot = Some(slot.map_or(v, |m: f64| m.max(v)));
                    }
                }
            }
        }
        self.previous_steps = steps;
        self.previous_joints = Some((fused, real));
        self.fusion_frames.push(frame);
    }

    /// The report; `timing` is the caller's (the engine never reads the wall clock).
    pub fn finish(self, timing: TimingReport) -> Report {
        let setup = &self.setup;
        let links = setup
            .sensors
            .iter()
            .zip(self.sensors.iter())
            .filter(|(_, tr)| tr.ever_expected || tr.wrong || tr.decoy_linked)
            .map(|(s, tr)| LinkReport {
                system: self.system_name(s.system),
                sensor: s.name.clone(),
                device: self.device_name(tr.final_device),
                truth: self.device_name(tr.final_truth),
                first_correct_s: tr
                    .first_correct
                    .map(|t| (t - self.first_motion.unwrap_or(0.0)).max(0.0)),
                device_first_motion_s: tr
                    .final_truth
                    .and_then(|d| setup.devices.iter().position(|x| x.stream == d))
                    .and_then(|i| self.device_first_motion.get(i).copied().flatten()),
                relinked_after_s: tr.relinked_after,
                old_dropped_after_s: tr.old_dropped_after,
                correct_fraction: tr.first_correct.map(|_| {
                    if tr.time_after_first > 0.0 {
                        tr.correct_after_first / tr.time_after_first
                    } else {
                        1.0
                    }
                }),
            })
            .collect();
        let has_links = self.any_link_stage;
        let identification = IdentificationReport {
            expected_links: self.sensors.iter().filter(|t| t.ever_expected).count(),
            correct_links: has_links.then(|| {
                self.sensors
                    .iter()
                    .filter(|t| t.final_truth.is_some() && t.final_device == t.final_truth)
                    .count()
            }),
            wrong_links: has_links.then(|| self.sensors.iter().filter(|t| t.wrong).count()),
            decoys_linked: has_links
                .then(|| self.sensors.iter().filter(|t| t.decoy_linked).count()),
            links,
            first_motion_s: self.first_motion,
        };

        let latency = setup
            .systems
            .iter()
            .zip(self.systems.iter())
            .map(|(s, tr)| {
                let est = tr.final_latency.filter(|_| self.any_latency_stage);
                LatencyReport {
                    system: s.name.clone(),
                    true_ms: s.true_latency_ms,
                    estimated_ms: est.map(|e| e.0),
                    error_ms: est.map(|e| (e.0 - s.true_latency_ms).abs()),
                    sigma_ms: est.map(|e| e.1),
                }
            })
            .collect();

        let calibration = setup
            .systems
            .iter()
            .zip(self.systems.iter())
            .map(|(s, tr)| {
                let present = self.any_calibration_stage;
                CalibrationReport {
                    system: s.name.clone(),
                    state: tr.final_state.filter(|_| present).map(|x| x.name().to_string()),
                    method: tr.final_method.filter(|_| present).map(str::to_string),
                    converged_s: tr.settling[0].since.filter(|_| present),
                    translation_error_mm: tr.final_error.map(|e| e.0 * 1e3),
                    rotation_error_deg: tr.final_error.map(|e| e.1.to_degrees()),
                    translation_sigma_mm: tr.final_sigma.map(|e| e.0 * 1e3),
                    rotation_sigma_deg: tr.final_sigma.map(|e| e.1.to_degrees()),
                    degenerate: tr.final_degenerate.clone(),
                    store: tr.store.clone(),
                    store_discarded_s: tr.store_discarded,
                }
            })
            .collect();

        let mut faults = Vec::new();
        for (s, tr) in setup.systems.iter().zip(self.systems.iter()) {
            for (k, &at) in s.move_events_s.iter().enumerate() {
                let present = self.any_calibration_stage;
                faults.push(FaultReport {
                    system: s.name.clone(),
                    at_s: at,
                    detected_s: tr.detected[k].filter(|_| present),
                    recovered_s: tr.settling[k + 1].since.filter(|_| present),
                    max_jump_mm: tr.max_jump[k].map(|m| m * 1e3),
                    max_step_beyond_truth_mm: tr.max_beyond_truth[k].map(|m| m * 1e3),
                    max_calibration_step_mm: tr.max_step[k].filter(|_| present).map(|m| m * 1e3),
                });
            }
        }

        let assignments: Vec<AssignmentReport> = setup
            .sensors
            .iter()
            .zip(self.sensors.iter())
            .filter(|(_, tr)| tr.ever_assigned)
            .map(|(s, tr)| AssignmentReport {
                system: self.system_name(s.system),
                sensor: s.name.clone(),
                segment: tr.assigned.map(|a| a.0.name().to_string()),
                truth: tr.true_segment.map(|x| x.name().to_string()),
                assigned_s: tr.assigned.map(|a| a.1),
                first_right_s: tr.first_right_assignment,
                wrong_s: tr.wrong_assignment_s,
            })
            .collect();
        let fusion = if self.any_fusion {
            // Frames after every system that converged had converged.
            let start =
                self.systems.iter().filter_map(|tr| tr.settling[0].since).fold(0.0_f64, f64::max);
            let frames: Vec<&FusionFrame> =
                self.fusion_frames.iter().filter(|f| f.t >= start).collect();
            let mut pos: Vec<f64> =
                frames.iter().flat_map(|f| f.position_errors.iter().copied()).collect();
            let rot: Vec<f64> =
                frames.iter().flat_map(|f| f.rotation_errors.iter().copied()).collect();
            let ext: Vec<f64> =
                frames.iter().flat_map(|f| f.external_errors.iter().copied()).collect();
            let ext_past: Vec<f64> = frames
                .iter()
                .flat_map(|f| f.external_errors_at_sample_time.iter().copied())
                .collect();
            let fused_ext: Vec<f64> =
                frames.iter().flat_map(|f| f.fused_on_external.iter().copied()).collect();
            pos.sort_by(f64::total_cmp);
            FusionReport {
                joints: self.joint_count,
                mean_error_mm: mean(&pos).map(|m| m * 1e3),
                p95_error_mm: percentile_sorted(&pos, 0.95).map(|m| m * 1e3),
                external_only_mean_error_mm: mean(&ext).map(|m| m * 1e3),
                external_only_at_sample_time_mean_error_mm: mean(&ext_past).map(|m| m * 1e3),
                fused_on_external_joints_mean_error_mm: mean(&fused_ext).map(|m| m * 1e3),
                runtime_only_mean_error_mm: None,
                mean_rotation_error_deg: mean(&rot).map(f64::to_degrees),
                assignments,
            }
        } else {
            FusionReport { assignments, ..FusionReport::default() }
        };

        Report {
            scenario: setup.scenario.clone(),
            seed: setup.seed,
            duration_s: setup.duration_s,
            identification,
            latency,
            calibration,
            faults,
            fusion,
            timing,
        }
    }
}

pub fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The `q` quantile of sorted values (nearest rank).
pub fn percentile_sorted(v: &[f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let idx = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    Some(v[idx])
}

#[cfg(test)]
mod tests;
