//! Kinematic calibration of an orientation-only body suit that no rigid link ties to the
//! runtime (an IMU suit whose sensors sit on the torso and limbs, none on the headset or a
//! controller): its base rotation `stage_from_ext`, found from the torso's motion against the
//! headset, with no T-pose ritual.
//!
//! # Model
//! A torso sensor reports `Q(t) = ext_from_sensor = S⁻¹ · G(t) · M`, with `S = stage_from_ext`
//! (a rotation: an orientation system has no meaningful translation), `G = stage_from_segment`
//! and `M = segment_from_sensor`, a strap's small unknown rotation.
//! - **Tilt** (where stage +Y points in the suit's frame): when the user turns, the torso turns
//!   with the head about the vertical, so the rotation from one torso sample to another,
//!   `Q(t₂)·Q(t₁)⁻¹ = S⁻¹·(G(t₂)·G(t₁)⁻¹)·S`, has its axis along `S⁻¹·ŷ`, the mount cancelling.
//!   The axes of such increments, signed by the headset's heading change, are averaged; bending
//!   and swaying average out. Without turns the suit's own vertical is kept (IMU suits align to
//!   gravity: the tilt prior).
//! - **Yaw**: over ordinary movement the torso faces where the head does (the neck's yaw
//!   averages out), so the base's yaw is the circular mean of the head's heading minus the
//!   torso sensor's, over every torso sensor and sample. The heading of the body is the
//!   headset's yaw turned onto the body by the controllers (their left-minus-right direction,
//!   averaged, is the body's left); without controllers the headset's -X is the user's left
//!   (OpenXR). What the strap's yaw and the neck's mean yaw add is not observable: they are the
//!   answer's error, and the fusion's drifting-orientation yaw state absorbs what it can.
//!
//! The yaw drift of a suit is followed by forgetting: only a window of recent samples is kept.
//!
//! # Time and units
//! Host clock, ns; a sample was true at `arrival − latency`, and the headset is looked up there.
//! Radians. The answer's covariance: the yaw from the spread of its samples (about one
//! independent sample per second) plus a strap prior (`mount_sigma_rad`) shrinking with the
//! number of torso sensors; the tilt from the spread of the turn axes, or the prior without
//! turns; the translation block is 1 km σ: translation is not defined for this system.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3};

use crate::math::so3;
use crate::motion::Segment;
use crate::pipeline::StepContext;
use crate::skeleton::segment_for_name;
use crate::stream::{DeviceRole, Measurement, StreamId, StreamOrigin, SystemId};
use crate::time::{Duration, Timestamp};

/// Tunables of the kinematic calibration.
#[derive(Clone, Debug)]
pub struct KinematicConfig {
    /// Least time between two kept samples of one sensor (s).
    pub decimate_s: f64,
    /// Samples kept per sensor (the window; older ones are forgotten so yaw drift is followed).
    pub window: usize,
    /// Data needed before an answer is served (s of kept samples).
    pub min_span_s: f64,
    /// Least heading change between two samples for their increment to count as a turn (rad),
    /// and the longest time between them (s).
    pub min_turn_rad: f64,
    pub max_turn_gap_s: f64,
    /// Turns needed before the tilt is taken from them instead of the prior.
    pub min_turns: usize,
    /// 1σ of the tilt prior (rad) and of a strap's yaw (rad).
    pub tilt_prior_rad: f64,
    pub mount_sigma_rad: f64,
    /// Headset speed (m/s) at which a sample's yaw weight halves: the torso faces the head best
    /// when the user stands or walks straight, worst in fast turns.
    pub still_speed: f64,
    /// Headset yaw rate (rad/s) at which a sample's yaw weight halves.
    pub still_yaw_rate: f64,
    /// Calibrated once 3σ of the rotation is below this (rad); refining before.
    pub calibrated_rad: f64,
}

impl Default for KinematicConfig {
    fn default() -> Self {
        KinematicConfig {
            decimate_s: 0.05,
            window: 1200,
            min_span_s: 0.5,
            min_turn_rad: 30f64.to_radians(),
            max_turn_gap_s: 3.0,
            min_turns: 20,
            tilt_prior_rad: 5f64.to_radians(),
            mount_sigma_rad: 10f64.to_radians(),
            still_speed: 1.0,
            still_yaw_rate: 0.3,
            calibrated_rad: 15f64.to_radians(),
        }
    }
}

/// One kept sample: the sensor's orientation and the body's heading when it was true.
#[derive(Clone, Copy, Debug)]
struct Kept {
    t: Timestamp,
    q: UnitQuaternion<f64>,
    /// The headset's heading (rad about stage +Y).
    head_heading: f64,
    w: f64,
}

#[derive(Clone, Debug)]
struct Sensor {
    stream: StreamId,
    kept: VecDeque<Kept>,
}

/// The answer of a kinematic calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct KinematicAnswer {
    /// `stage_from_ext` (rotation; translation zero).
    pub stage_from_ext: Isometry3<f64>,
    /// Covariance in the right tangent space `[ρ; θ]`.
    pub covariance: Matrix6<f64>,
}

/// Kinematic calibration of one orientation-only system.
#[derive(Clone, Debug)]
pub struct KinematicCalibration {
    cfg: KinematicConfig,
    system: SystemId,
    sensors: Vec<Sensor>,
    /// Sum of the signed turn axes in the suit's frame, their count, and the sum of their
    /// squared unit vectors (for the spread).
    up_sum: Vector3<f64>,
    turns: usize,
    /// Votes (±1 per sample) for the user's left being the headset's +X (from the controllers).
    left_in_head: Vector3<f64>,
    first: Option<Timestamp>,
    last: Option<Timestamp>,
}

/// Rotation about stage +Y by `a`.
fn yaw_rot(a: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), a)
}

/// Heading of a rotation: the yaw about +Y of its +Z axis (atan2(z.x, z.z)).
fn heading_of(q: &UnitQuaternion<f64>) -> f64 {
    let z = q * Vector3::z();
    z.x.atan2(z.z)
}

/// `a − b` wrapped to (-π, π].
fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

/// Segments that turn with the body and stay upright: they carry the base.
fn is_torso(s: Segment) -> bool {
    matches!(s, Segment::Hips | Segment::Spine | Segment::Chest | Segment::UpperChest)
}

impl KinematicCalibration {
    pub fn new(cfg: KinematicConfig, system: SystemId) -> Self {
        KinematicCalibration {
            cfg,
            system,
            sensors: Vec::new(),
            up_sum: Vector3::zeros(),
            turns: 0,
            left_in_head: Vector3::zeros(),
            first: None,
            last: None,
        }
    }

    /// Takes this step's fresh samples of the system's torso sensors (true at
    /// `arrival − latency`).
    pub fn step(&mut self, ctx: &StepContext<'_>, latency: Duration) {
        let mut head = None;
        let mut hands = [None, None];
        for (id, st) in ctx.streams.runtime() {
            match st.info.origin {
                StreamOrigin::Runtime { role: DeviceRole::Head } => head = Some(id),
                StreamOrigin::Runtime { role: DeviceRole::LeftHand } => hands[0] = Some(id),
                StreamOrigin::Runtime { role: DeviceRole::RightHand } => hands[1] = Some(id),
                _ => {}
            }
        }
        let Some(head) = head else { return };
        let at = |id: StreamId, t: Timestamp| {
            ctx.streams.query_at(id, t, Duration::ZERO, Duration::from_millis(40)).into_value()
        };
        for sample in ctx.fresh {
            let Some(st) = ctx.streams.get(sample.stream) else { continue };
            if st.info.system() != Some(self.system) {
                continue;
            }
            let Measurement::Orientation { rotation, .. } = sample.value else { continue };
            if !segment_for_name(&st.info.name).is_some_and(is_torso) {
                continue;
            }
            let t = sample.time() - latency;
            let si = match self.sensors.iter().position(|s| s.stream == sample.stream) {
                Some(i) => i,
                None => {
                    self.sensors.push(Sensor { stream: sample.stream, kept: VecDeque::new() });
                    self.sensors.len() - 1
                }
            };
            if let Some(last) = self.sensors[si].kept.back() {
                if t <= last.t || (t - last.t).as_secs_f64() < self.cfg.decimate_s {
                    continue;
                }
            }
            let (Some(h), Some(h_before)) = (at(head, t), at(head, t - Duration::from_millis(100)))
            else {
                continue;
            };
            let head_heading = heading_of(&h.rotation);
            if let (Some(l), Some(r)) =
                (hands[0].and_then(|id| at(id, t)), hands[1].and_then(|id| at(id, t)))
            {
                let d = yaw_rot(-head_heading) * (l.translation.vector - r.translation.vector);
                if d.x.hypot(d.z) > 0.1 {
                    self.left_in_head.x += d.x.signum();
                }
            }
            let speed = (h.translation.vector - h_before.translation.vector).norm() / 0.1;
            let yaw_rate = wrap(head_heading - heading_of(&h_before.rotation)).abs() / 0.1;
            // The head leads the torso into every turn: samples taken while turning weigh less.
            let w = 1.0
                / (1.0 + (speed / self.cfg.still_speed).powi(2))
                / (1.0 + (yaw_rate / self.cfg.still_yaw_rate).powi(2));
            let kept = Kept { t, q: rotation, head_heading, w };
            // Turns: increments from earlier samples of this sensor across a large heading change.
            let s = &mut self.sensors[si];
            for k in s.kept.iter().rev() {
                if (t - k.t).as_secs_f64() > self.cfg.max_turn_gap_s {
                    break;
                }
                let dh = wrap(head_heading - k.head_heading);
                if dh.abs() < self.cfg.min_turn_rad || dh.abs() > 150f64.to_radians() {
                    continue;
                }
                if let Some(axis) = so3::log(&(rotation * k.q.inverse())).try_normalize(1e-9) {
                    self.up_sum += axis * dh.signum();
                    self.turns += 1;
                }
                // One increment per new sample: the nearest qualifying one.
                break;
            }
            s.kept.push_back(kept);
            while s.kept.len() > self.cfg.window {
                s.kept.pop_front();
            }
            self.first.get_or_insert(t);
            self.last = Some(t);
        }
    }

    /// The yaw from the headset's heading (its +Z) to the body's: a half turn or none. Which
    /// one the controllers say (the headset's X axis points to the user's left when the left
    /// controller is mostly on its +X side, as in a +Z-forward frame), else OpenXR's
    /// convention (+X is the user's right, the headset looks along -Z). The controllers'
    /// direction itself is no heading: one hand is often ahead of the other.
    fn head_to_body_yaw(&self) -> f64 {
        if self.left_in_head.x > 0.0 {
            0.0
        } else {
            std::f64::consts::PI
        }
    }

    /// The suit's tilt correction (maps its idea of the vertical onto stage +Y) and its
    /// variance per axis (rad²).
    fn tilt(&self) -> (UnitQuaternion<f64>, f64) {
        let prior = self.cfg.tilt_prior_rad.powi(2);
        if self.turns < self.cfg.min_turns {
            return (UnitQuaternion::identity(), prior);
        }
        let n = self.turns as f64;
        let Some(up) = self.up_sum.try_normalize(1e-9) else {
            return (UnitQuaternion::identity(), prior);
        };
        // Mean resultant length → angular spread of the axes; one turn every ~10 samples is
        // independent.
        let r = (self.up_sum.norm() / n).clamp(1e-6, 1.0);
        let spread2 = 2.0 * (1.0 - r);
        let var = spread2 / (n / 10.0).max(1.0);
        let t = UnitQuaternion::rotation_between(&up, &Vector3::y())
            .unwrap_or_else(UnitQuaternion::identity);
        // Combine with the prior (the suit's own vertical) as two Gaussian estimates.
        let k = prior / (prior + var);
        let t = UnitQuaternion::identity().slerp(&t, k);
        (t, var * prior / (var + prior))
    }

    /// The current answer, if enough data supports one.
    pub fn answer(&self) -> Option<KinematicAnswer> {
        let (first, last) = (self.first?, self.last?);
        if (last - first).as_secs_f64() < self.cfg.min_span_s {
            return None;
        }
        let (tilt, tilt_var) = self.tilt();
        let c = self.head_to_body_yaw();
        // Circular mean of head heading − torso heading, over every torso sensor and sample.
        let (mut sx, mut sz, mut wsum, mut n) = (0.0, 0.0, 0.0, 0usize);
        for k in self.sensors.iter().flat_map(|s| s.kept.iter()) {
            let psi = k.head_heading + c - heading_of(&(tilt * k.q));
            sx += k.w * psi.sin();
            sz += k.w * psi.cos();
            wsum += k.w;
            n += 1;
        }
        if wsum <= 0.0 {
            return None;
        }
        let psi = sx.atan2(sz);
        let r = ((sx * sx + sz * sz).sqrt() / wsum).clamp(1e-6, 1.0);
        // Circular variance of the samples; about one independent sample per second.
        let per_second = 1.0 / self.cfg.decimate_s.max(1e-3);
        let indep = (n as f64 / per_second).max(1.0);
        let yaw_var = -2.0 * r.ln() / indep
            + self.cfg.mount_sigma_rad.powi(2) / self.sensors.len().max(1) as f64;
        let s = yaw_rot(psi) * tilt;
        let mut covariance = Matrix6::zeros();
        covariance.fixed_view_mut::<3, 3>(0, 0).copy_from(&(Matrix3::identity() * 1e6));
        // Right tangent space of S = Ry(ψ)·T: the yaw axis there is S⁻¹·ŷ.
        let a = s.inverse() * Vector3::y();
        let rot = Matrix3::identity() * tilt_var + a * a.transpose() * yaw_var;
        covariance.fixed_view_mut::<3, 3>(3, 3).copy_from(&rot);
        Some(KinematicAnswer {
            stage_from_ext: Isometry3::from_parts(Translation3::identity(), s),
            covariance,
        })
    }

    /// Whether `answer`'s rotation is known well enough to call the system calibrated.
    pub fn is_calibrated(&self, answer: &KinematicAnswer) -> bool {
        let s = (answer.covariance.fixed_view::<3, 3>(3, 3).trace()).max(0.0).sqrt();
        3.0 * s <= self.cfg.calibrated_rad && self.turns >= self.cfg.min_turns
    }
}
