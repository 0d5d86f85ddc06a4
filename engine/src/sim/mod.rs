//! The scenario simulator: real (or procedural) human motion turned into the streams a VR
//! runtime and external trackers would produce, with the ground truth the engine never sees.
//!
//! Implements `shared/scenarios/SCHEMA.md`. Frames: the clip's world is the runtime's stage space
//! (+Y up, right-handed, metres). A runtime device sample is `stage_from_device`
//! = `stage_from_segment · segment_from_device`, plus noise. An external sample is
//! `ext_from_sensor = ext_from_stage(t) · stage_from_segment · segment_from_sensor`, plus noise,
//! where `ext_from_stage` is the system's base (piecewise constant over `move_base` events, and
//! turning about stage +Y at `drift_deg_per_min`).
//!
//! Time: simulated seconds from the scenario start map to [`Timestamp`] nanoseconds from zero.
//! A runtime sample is stamped with the time it was true (`source_time`) and arrives then. An
//! external sample carries only its arrival time: `true time + latency + N(0, jitter)`, never
//! reordering a stream. Each stream's sample phase is random.
//!
//! Noise: position noise is N(0, σ²) per axis; rotation noise is a rotation vector drawn from
//! N(0, σ²/3 · I), so the RMS rotation angle is σ. The covariances the samples carry are exactly
//! these. Events:
//! - `move_base`: the system's base moves by the given transform *in its own frame*
//!   (`stage_from_ext ← stage_from_ext · delta`): a camera bumped by 8° turns about its own axis.
//! - `reattach`: from `at_s` the sensor sits on the new segment with the new offset.
//! - `stop`: the system sends nothing from `at_s` on.
//!
//! Dropouts are per sensor: gaps start as a Poisson process of `rate_per_min` and last an
//! exponentially distributed time of mean `mean_duration_s`. Decoys (`attached = "none"`) follow
//! `segment` of a second person: the same clip played `decoy_offset_s` later (default: half the
//! clip), standing 1.5 m to the side.
//!
//! Determinism: every random draw comes from ChaCha8 streams derived from the seed, one per
//! purpose (set-up, each runtime device, each external sensor), so a run is the same for a seed.

pub mod native_body;
mod oracle;
mod run;
mod truth;

pub use oracle::*;
pub use run::*;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, Normal};

use crate::math::{
    pose_from_translation_euler_deg, random_rotation_up_to, random_unit_vector,
    rotation_from_euler_xyz_deg,
};
use crate::motion::bvh::Clip;
use crate::motion::{default_units_to_m, procedural, MapError, Motion, Segment, SegmentMap};
use crate::scenario::{
    Attachment, BaseSpec, DeviceRole as ScenarioRole, Located, MotionSource, OffsetSpec, Scenario,
    ScenarioError, SystemKind,
};
use crate::stream::{
    DeviceRole, Measurement, Sample, StreamId, StreamInfo, StreamKind, StreamOrigin, SystemId,
    SystemInfo,
};
use crate::time::{Duration, Timestamp};

/// Where the second person who wears the decoys stands, relative to the user.
const DECOY_DISPLACEMENT_M: [f64; 3] = [1.5, 0.0, 0.0];

/// A runtime device as simulated.
#[derive(Clone, Debug)]
pub struct SimDevice {
    pub role: DeviceRole,
    pub name: String,
    pub joint: usize,
    pub segment_from_device: Isometry3<f64>,
    pub stream: StreamId,
}

/// One attachment period of an external sensor.
#[derive(Clone, Debug)]
pub struct Mount {
    /// From this time on (seconds).
    pub from_s: f64,
    /// The clip joint it is fixed to.
    pub joint: usize,
    pub segment_from_sensor: Isometry3<f64>,
}

/// An external sensor as simulated.
#[derive(Clone, Debug)]
pub struct SimSensor {
    pub name: String,
    pub stream: StreamId,
    /// `None` for a decoy.
    pub mounts: Vec<Mount>,
    /// For a decoy: the joint of the second person it follows, and the time shift.
    pub decoy: Option<(usize, f64)>,
    /// Dropout gaps `[start, end)` in seconds.
    pub gaps: Vec<(f64, f64)>,
}

impl SimSensor {
    /// The mount in force at `t_s`, if the sensor is worn by the user.
    pub fn mount_at(&self, t_s: f64) -> Option<&Mount> {
        self.mounts.iter().rev().find(|m| m.from_s <= t_s)
    }
    fn in_gap(&self, t_s: f64) -> bool {
        self.gaps.iter().any(|&(a, b)| t_s >= a && t_s < b)
    }
}

/// A change of an external system's base at `at_s`: `stage_from_ext ← stage_from_ext · delta`.
#[derive(Clone, Debug)]
pub struct BaseMove {
    pub at_s: f64,
    pub delta: Isometry3<f64>,
}

/// An external system as simulated.
#[derive(Clone, Debug)]
pub struct SimSystem {
    pub name: String,
    pub id: SystemId,
    pub kind: StreamKind,
    pub rate_hz: f64,
    pub latency_s: f64,
    pub jitter_s: f64,
    pub position_noise_m: f64,
    pub rotation_noise_rad: f64,
    /// Signed yaw drift of the base about stage +Y, rad/s (the sign is the scenario's).
    pub drift_rad_per_s: f64,
    /// `ext_from_stage` at time zero.
    pub initial_ext_from_stage: Isometry3<f64>,
    pub moves: Vec<BaseMove>,
    pub stop_s: Option<f64>,
    pub sensors: Vec<SimSensor>,
}

impl SimSystem {
    /// The true `ext_from_stage` at `t_s`: base moves applied in order, then the drift.
    pub fn ext_from_stage(&self, t_s: f64) -> Isometry3<f64> {
        let mut stage_from_ext = self.initial_ext_from_stage.inverse();
        for m in self.moves.iter().filter(|m| m.at_s <= t_s) {
            stage_from_ext *= m.delta;
        }
        let drift = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), self.drift_rad_per_s * t_s);
        // The system's idea of the vertical axis stays; its heading turns about stage +Y.
        stage_from_ext.inverse() * Isometry3::from_parts(Translation3::identity(), drift)
    }
    pub fn stage_from_ext(&self, t_s: f64) -> Isometry3<f64> {
        self.ext_from_stage(t_s).inverse()
    }
    pub fn true_latency(&self) -> Duration {
        Duration::from_secs_f64(self.latency_s)
    }
}

/// One generated sample with its truth.
#[derive(Clone, Copy, Debug)]
pub struct SimSample {
    /// What the engine sees.
    pub sample: Sample,
    /// When the value was true.
    pub true_time: Timestamp,
    /// The noise-free value, in the same frame as the sample (`stage_from_device` or
    /// `ext_from_sensor`).
    pub truth: Isometry3<f64>,
}

/// A scenario made ready to run for one seed.
#[derive(Debug)]
pub struct Simulation {
    pub name: String,
    pub seed: u64,
    pub duration_s: f64,
    pub motion: Motion,
    pub runtime_rate_hz: f64,
    pub runtime_position_noise_m: f64,
    pub runtime_rotation_noise_rad: f64,
    pub devices: Vec<SimDevice>,
    pub systems: Vec<SimSystem>,
    /// Every stream in registration order (stream ids are indices).
    pub streams: Vec<StreamInfo>,
    pub system_infos: Vec<SystemInfo>,
    /// Centroid of the user's working volume (mean device position over the run), stage space.
    pub working_centroid: Vector3<f64>,
    pub expect: crate::scenario::Expect,
    decoy_displacement: Isometry3<f64>,
}

fn sub_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

fn draw_offset(spec: &OffsetSpec, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    match spec {
        OffsetSpec::Fixed { translation, rotation_deg } => {
            pose_from_translation_euler_deg(*translation, *rotation_deg)
        }
        OffsetSpec::Random { random_mm, random_deg } => {
            let dir = random_unit_vector(rng);
            let len = rng.gen_range(0.0..=1.0) * random_mm * 1e-3;
            let rot = random_rotation_up_to(rng, random_deg.to_radians());
            Isometry3::from_parts(Translation3::from(dir * len), rot)
        }
    }
}

fn scenario_role(r: ScenarioRole) -> DeviceRole {
    match r {
        ScenarioRole::Head => DeviceRole::Head,
        ScenarioRole::LeftHand => DeviceRole::LeftHand,
        ScenarioRole::RightHand => DeviceRole::RightHand,
        ScenarioRole::Tracker => DeviceRole::Tracker,
    }
}

fn stream_kind(k: SystemKind) -> StreamKind {
    match k {
        SystemKind::Skeleton | SystemKind::Trackers => StreamKind::Pose,
        SystemKind::Positions => StreamKind::Position,
        SystemKind::Orientations => StreamKind::Orientation,
    }
}

impl Simulation {
    /// Loads the motion, resolves segments and draws every random set-up value.
    pub fn new(sc: &Scenario, seed: u64) -> Result<Simulation, ScenarioError> {
        let err = |line: usize, key: &str, msg: String| ScenarioError::at(&sc.path, line, key, msg);
        let (clip, units_guess) = match &sc.motion.source {
            MotionSource::Bvh { path } => {
                let clip = Clip::load(&path.value)
                    .map_err(|e| sc.error_at(path, format!("cannot load BVH clip: {e}")))?;
                let u = default_units_to_m(&path.value, &clip);
                (clip, u)
            }
            MotionSource::Procedural { generator } => {
                let clip = procedural::generate(&generator.value, sc.duration_s + 1.0, seed)
                    .map_err(|e| sc.error_at(generator, e.to_string()))?;
                (clip, 1.0)
            }
        };
        let overrides =
            sc.motion.segments.iter().map(|(k, v)| (k.clone(), v.value.clone())).collect();
        let map = SegmentMap::for_clip(&clip, &overrides).map_err(|e| {
            // Point at the override the error is about, else at the clip that lacks the joint.
            let about = match &e {
                MapError::UnknownSegment { name } => sc.motion.segments.get(name),
                MapError::UnknownJoint { segment, .. } | MapError::Unmapped { segment, .. } => {
                    sc.motion.segments.get(segment.name())
                }
            };
            match (about, &sc.motion.source) {
                (Some(loc), _) => sc.error_at(loc, e.to_string()),
                (None, MotionSource::Bvh { path }) => sc.error_at(path, e.to_string()),
                (None, MotionSource::Procedural { generator }) => {
                    sc.error_at(generator, e.to_string())
                }
            }
        })?;
        let units = sc.motion.units_to_m.unwrap_or(units_guess);
        let motion = Motion::new(clip, map, units, sc.motion.start_s, sc.motion.looped)
            .map_err(|e| ScenarioError::at(&sc.path, 0, "motion", e.to_string()))?;
        let resolve = |seg: &Located<String>| -> Result<usize, ScenarioError> {
            motion.resolve(&seg.value).ok_or_else(|| {
                sc.error_at(
                    seg,
                    format!(
                        "unknown segment \"{}\": use a canonical segment ({}) or a joint of the clip",
                        seg.value,
                        Segment::ALL.iter().map(|s| s.name()).collect::<Vec<_>>().join(", ")
                    ),
                )
            })
        };

        let mut setup = sub_rng(seed, 0);
        let mut streams = Vec::new();
        let mut devices = Vec::new();
        let mut tracker_count = 0;
        for d in &sc.runtime.devices {
            let role = scenario_role(d.role);
            let joint = resolve(&d.segment)?;
            let name = if role == DeviceRole::Tracker {
                tracker_count += 1;
                format!("tracker{}", tracker_count - 1)
            } else {
                role.name().to_string()
            };
            let stream = StreamId(streams.len() as u32);
            streams.push(StreamInfo {
                name: name.clone(),
                origin: StreamOrigin::Runtime { role },
                kind: StreamKind::Pose,
            });
            devices.push(SimDevice {
                role,
                name,
                joint,
                segment_from_device: draw_offset(&d.offset, &mut setup),
                stream,
            });
        }

        let start_pos = motion.segment_pose(Segment::Hips, 0.0).translation.vector;
        let mut systems = Vec::new();
        let mut system_infos = Vec::new();
        for (si, s) in sc.systems.iter().enumerate() {
            let id = SystemId(si as u32);
            let kind = stream_kind(s.kind);
            system_infos.push(SystemInfo { name: s.name.clone(), kind });
            let initial_ext_from_stage = match &s.base {
                BaseSpec::Fixed { translation, rotation_deg } => {
                    pose_from_translation_euler_deg(*translation, *rotation_deg)
                }
                BaseSpec::Random => {
                    let yaw = setup.gen_range(0.0..360.0);
                    let pitch = setup.gen_range(-10.0..=10.0);
                    let roll = setup.gen_range(-10.0..=10.0);
                    let rot =
                        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), f64::to_radians(yaw))
                            * rotation_from_euler_xyz_deg([pitch, 0.0, roll]);
                    let t = start_pos
                        + Vector3::new(
                            setup.gen_range(-3.0..=3.0),
                            setup.gen_range(-1.0..=1.0),
                            setup.gen_range(-3.0..=3.0),
                        );
                    Isometry3::from_parts(Translation3::from(t), rot).inverse()
                }
            };
            let mut sensors = Vec::new();
            for (ni, n) in s.sensors.iter().enumerate() {
                let key = format!("systems[{si}].sensors[{ni}].segment");
                let stream = StreamId(streams.len() as u32);
                streams.push(StreamInfo {
                    name: n.name.clone(),
                    origin: StreamOrigin::External { system: id },
                    kind,
                });
                let offset = draw_offset(&n.offset, &mut setup);
                let (mounts, decoy) = match n.attached {
                    Attachment::Segment => {
                        let seg = n.segment.as_ref().ok_or_else(|| {
                            err(n.line, &key, "a worn sensor needs `segment`".into())
                        })?;
                        let joint = resolve(seg)?;
                        (vec![Mount { from_s: 0.0, joint, segment_from_sensor: offset }], None)
                    }
                    Attachment::None => {
                        let joint = match &n.segment {
                            Some(seg) => resolve(seg)?,
                            None => motion.map().joint(Segment::Hips),
                        };
                        let shift = n.decoy_offset_s.unwrap_or(0.5 * motion.duration_s());
                        (Vec::new(), Some((joint, shift)))
                    }
                };
                sensors.push(SimSensor {
                    name: n.name.clone(),
                    stream,
                    mounts,
                    decoy,
                    gaps: Vec::new(),
                });
            }
            let mut moves = Vec::new();
            let mut stop_s = None;
            for e in &s.events {
                if let Some(mb) = &e.move_base {
                    moves.push(BaseMove {
                        at_s: e.at_s,
                        delta: pose_from_translation_euler_deg(mb.translation, mb.rotation_deg),
                    });
                }
                if let Some(r) = &e.reattach {
                    let joint = resolve(&r.segment)?;
                    let offset = draw_offset(&r.offset, &mut setup);
                    let sensor = sensors
                        .iter_mut()
                        .find(|x| x.name == r.sensor.value)
                        .ok_or_else(|| sc.error_at(&r.sensor, "no such sensor in this system"))?;
                    sensor.mounts.push(Mount {
                        from_s: e.at_s,
                        joint,
                        segment_from_sensor: offset,
                    });
                    sensor.mounts.sort_by(|a, b| a.from_s.total_cmp(&b.from_s));
                }
                if e.stop {
                    stop_s = Some(stop_s.map_or(e.at_s, |s: f64| s.min(e.at_s)));
                }
            }
            moves.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
            systems.push(SimSystem {
                name: s.name.clone(),
                id,
                kind,
                rate_hz: s.rate_hz,
                latency_s: s.latency_ms * 1e-3,
                jitter_s: s.jitter_ms * 1e-3,
                position_noise_m: s.position_noise_mm * 1e-3,
                rotation_noise_rad: s.rotation_noise_deg.to_radians(),
                drift_rad_per_s: s.drift_deg_per_min.to_radians() / 60.0,
                initial_ext_from_stage,
                moves,
                stop_s,
                sensors,
            });
        }

        // Dropout gaps, per sensor, from each sensor's own stream of randomness.
        for (si, s) in sc.systems.iter().enumerate() {
            let Some(d) = &s.dropout else { continue };
            for (ni, sensor) in systems[si].sensors.iter_mut().enumerate() {
                let mut rng = sub_rng(seed, 1000 + (si as u64) * 1000 + ni as u64);
                sensor.gaps = draw_gaps(&mut rng, d.rate_per_min, d.mean_duration_s, sc.duration_s);
            }
        }

        let mut sim = Simulation {
            name: sc.name.clone(),
            seed,
            duration_s: sc.duration_s,
            motion,
            runtime_rate_hz: sc.runtime.rate_hz,
            runtime_position_noise_m: sc.runtime.position_noise_mm * 1e-3,
            runtime_rotation_noise_rad: sc.runtime.rotation_noise_deg.to_radians(),
            devices,
            systems,
            streams,
            system_infos,
            working_centroid: Vector3::zeros(),
            expect: sc.expect,
            decoy_displacement: Isometry3::translation(
                DECOY_DISPLACEMENT_M[0],
                DECOY_DISPLACEMENT_M[1],
                DECOY_DISPLACEMENT_M[2],
            ),
        };
        sim.working_centroid = sim.compute_working_centroid();
        Ok(sim)
    }

    fn compute_working_centroid(&self) -> Vector3<f64> {
        let mut sum = Vector3::zeros();
        let mut n = 0.0;
        let steps = (self.duration_s * 10.0).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let t = self.duration_s * k as f64 / steps as f64;
            for d in &self.devices {
                sum += self.device_truth(d, t).translation.vector;
                n += 1.0;
            }
        }
        if n > 0.0 {
            sum / n
        } else {
            self.motion.segment_pose(Segment::Hips, 0.0).translation.vector
        }
    }

    /// The true `stage_from_device` of a runtime device at `t_s`.
    pub fn device_truth(&self, d: &SimDevice, t_s: f64) -> Isometry3<f64> {
        joint_pose(&self.motion, d.joint, t_s) * d.segment_from_device
    }

    /// The true `stage_from_sensor` of an external sensor at `t_s`.
    pub fn sensor_stage_truth(&self, s: &SimSensor, t_s: f64) -> Isometry3<f64> {
        match (&s.decoy, s.mount_at(t_s)) {
            (Some((joint, shift)), _) => {
                self.decoy_displacement * joint_pose(&self.motion, *joint, t_s + shift)
            }
            (None, Some(m)) => joint_pose(&self.motion, m.joint, t_s) * m.segment_from_sensor,
            // Unreachable by construction (worn sensors have a mount from 0 s).
            (None, None) => Isometry3::identity(),
        }
    }

    /// The runtime device a sensor is rigidly attached to at `t_s`, by the truth.
    pub fn true_device_of(&self, s: &SimSensor, t_s: f64) -> Option<&SimDevice> {
        let m = s.mount_at(t_s)?;
        if s.decoy.is_some() {
            return None;
        }
        self.devices.iter().find(|d| d.joint == m.joint)
    }

    /// Generates every sample of the run, sorted by arrival time (ties: stream order).
    pub fn generate(&self) -> Vec<SimSample> {
        let mut out = Vec::new();
        for (di, d) in self.devices.iter().enumerate() {
            let mut rng = sub_rng(self.seed, 100 + di as u64);
            let dt = 1.0 / self.runtime_rate_hz;
            let n = (self.duration_s * self.runtime_rate_hz).floor() as usize;
            let cov = Measurement::pose_cov(
                self.runtime_position_noise_m,
                self.runtime_rotation_noise_rad / 3f64.sqrt(),
            );
            for k in 0..=n {
                let t_s = k as f64 * dt;
                let truth = self.device_truth(d, t_s);
                let pose = noisy_pose(
                    &truth,
                    self.runtime_position_noise_m,
                    self.runtime_rotation_noise_rad,
                    &mut rng,
                );
                let t = Timestamp::from_secs_f64(t_s);
                out.push(SimSample {
                    sample: Sample {
                        stream: d.stream,
                        arrival: t,
                        source_time: Some(t),
                        value: Measurement::Pose { pose, cov },
                    },
                    true_time: t,
                    truth,
                });
            }
        }
        for (si, sys) in self.systems.iter().enumerate() {
            for (ni, sensor) in sys.sensors.iter().enumerate() {
                let mut rng = sub_rng(self.seed, 10_000 + (si as u64) * 1000 + ni as u64);
                self.generate_sensor(sys, sensor, &mut rng, &mut out);
            }
        }
        out.sort_by_key(|s| (s.sample.arrival, s.sample.stream));
        out
    }

    fn generate_sensor(
        &self,
        sys: &SimSystem,
        sensor: &SimSensor,
        rng: &mut ChaCha8Rng,
        out: &mut Vec<SimSample>,
    ) {
        let dt = 1.0 / sys.rate_hz;
        let phase = rng.gen_range(0.0..dt);
        let jitter = Normal::new(0.0, sys.jitter_s.max(0.0)).ok();
        let sigma_rot = sys.rotation_noise_rad / 3f64.sqrt();
        let cov_pos = nalgebra::Matrix3::identity() * sys.position_noise_m.powi(2);
        let cov_rot = nalgebra::Matrix3::identity() * sigma_rot.powi(2);
        let mut last_arrival = Timestamp(i64::MIN);
        let end = sys.stop_s.unwrap_or(f64::INFINITY).min(self.duration_s);
        let mut k = 0usize;
        loop {
            let t_s = phase + k as f64 * dt;
            k += 1;
            if t_s >= end {
                break;
            }
            // Draw noise for every tick (also in gaps) so gaps do not shift later noise.
            let j = jitter.as_ref().map_or(0.0, |n| n.sample(rng));
            let stage_from_sensor = self.sensor_stage_truth(sensor, t_s);
            let truth = sys.ext_from_stage(t_s) * stage_from_sensor;
            let noisy = noisy_pose(&truth, sys.position_noise_m, sys.rotation_noise_rad, rng);
            if sensor.in_gap(t_s) {
                continue;
            }
            let mut arrival = Timestamp::from_secs_f64(t_s + sys.latency_s + j);
            if arrival <= last_arrival {
                arrival = last_arrival + Duration(1);
            }
            last_arrival = arrival;
            let value = match sys.kind {
                StreamKind::Pose => Measurement::Pose {
                    pose: noisy,
                    cov: Measurement::pose_cov(sys.position_noise_m, sigma_rot),
                },
                StreamKind::Position => {
                    Measurement::Position { position: noisy.translation.vector, cov: cov_pos }
                }
                StreamKind::Orientation => {
                    Measurement::Orientation { rotation: noisy.rotation, cov: cov_rot }
                }
            };
            out.push(SimSample {
                sample: Sample { stream: sensor.stream, arrival, source_time: None, value },
                true_time: Timestamp::from_secs_f64(t_s),
                truth,
            });
        }
    }
}

/// `stage_from_joint` of a clip joint (indices come from the clip's own map, so always valid).
pub fn joint_pose(motion: &Motion, joint: usize, t_s: f64) -> Isometry3<f64> {
    motion.joint_pose_by_index(joint, t_s).unwrap_or_else(Isometry3::identity)
}

/// The canonical segment a clip joint stands for, if any.
pub fn segment_of_joint(motion: &Motion, joint: usize) -> Option<Segment> {
    Segment::ALL.iter().copied().find(|&s| motion.map().joint(s) == joint)
}

/// The clip's own name of a joint.
pub fn joint_name(motion: &Motion, joint: usize) -> &str {
    motion.clip().joints.get(joint).map_or("", |j| j.name.as_str())
}

/// Adds the simulator's noise model to a pose.
fn noisy_pose(
    truth: &Isometry3<f64>,
    position_sigma: f64,
    rotation_rms: f64,
    rng: &mut ChaCha8Rng,
) -> Isometry3<f64> {
    let mut p = *truth;
    if position_sigma > 0.0 {
        let n = Normal::new(0.0, position_sigma).expect("sigma is positive");
        p.translation.vector += Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng));
    }
    if rotation_rms > 0.0 {
        let n = Normal::new(0.0, rotation_rms / 3f64.sqrt()).expect("sigma is positive");
        let v = Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng));
        p.rotation *= crate::math::so3::exp(&v);
    }
    p
}

/// Dropout gaps as `[start, end)` seconds over `[0, duration)`.
fn draw_gaps(
    rng: &mut ChaCha8Rng,
    rate_per_min: f64,
    mean_s: f64,
    duration_s: f64,
) -> Vec<(f64, f64)> {
    let mut gaps = Vec::new();
    if rate_per_min <= 0.0 || mean_s <= 0.0 {
        return gaps;
    }
    let next = Exp::new(rate_per_min / 60.0).expect("rate is positive");
    let len = Exp::new(1.0 / mean_s).expect("mean is positive");
    let mut t = 0.0;
    loop {
        t += next.sample(rng);
        if t >= duration_s {
            break;
        }
        let l: f64 = len.sample(rng);
        gaps.push((t, t + l));
        t += l;
    }
    gaps
}

#[cfg(test)]
mod tests;
