//! Scenario files: a simulated user, the VR runtime's own devices and the external tracking
//! systems around them, with the ground truth that the engine never sees.
//!
//! This module is the *contract* between a hand-written TOML file, in the format of
//! `shared/scenarios/SCHEMA.md` (the `shared` folder beside the repository checkout), and the
//! simulator. It only parses and validates: the result is pure data, and nothing here computes
//! a pose, draws a random number or opens a motion clip (except to check that it exists,
//! [`Scenario::check_files`]).
//!
//! # Entry points
//!
//! - [`Scenario::load`] reads a file, parses and validates it, and checks that the BVH clip it
//!   names exists.
//! - [`Scenario::parse`] does the same from text without touching the file system; the path is
//!   used for messages and to resolve relative paths.
//! - [`ScenarioError::at`] (or [`Scenario::error_at`] with a [`Located`] value) builds an error
//!   for a later stage, e.g. a segment name the clip cannot map, so that the user sees the same
//!   `file:line: `key`: message` form for every mistake in the file.
//!
//! # Units
//!
//! The structs keep the *user's* units, and every field whose unit is not metres or seconds
//! says so in its name, exactly like the keys of the file: `_deg` (degrees), `_mm`
//! (millimetres), `_ms` (milliseconds), `_hz`, `_per_min`. Plain `translation` is metres,
//! plain `_s` is seconds. The simulator converts to the engine's metres, radians and
//! nanoseconds.
//!
//! # Rotations
//!
//! `rotation_deg = [rx, ry, rz]` means `R = Rx(rx) · Ry(ry) · Rz(rz)`: intrinsic rotations about
//! X, then the new Y, then the new Z. A transform `{ translation, rotation_deg }` named
//! `a_from_b` maps b coordinates into a: `p_in_a = R · p_in_b + translation`. This module does
//! not compute them; the simulator does, with this convention.
//!
//! # Errors
//!
//! Every error names the file, the 1-based line and the dotted key path with array indices
//! (`systems[1].sensors[2].segment`), e.g.
//! ``scenarios/foo.toml:12: `systems[0].rate_hz`: must be > 0 (got -5)``.
//! Unknown keys are errors (with the keys allowed there, and a suggestion for a likely typo),
//! and so are wrong types, missing required keys and out-of-range values.
//!
//! Values that only a later stage can check (segment names need the clip, generator names need
//! the generator table) are [`Located`]: they carry their line and key path, so that stage can
//! report through [`Scenario::error_at`].

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

mod error;
mod parse;
mod tree;

#[cfg(test)]
mod tests;

pub use error::ScenarioError;

/// The canonical humanoid segment vocabulary: the snake_case form of the humanoid bone names
/// that VMC and Unity use. `[motion.segments]` keys must be one of these; device and sensor
/// `segment` values may also be a clip's own joint name, so the simulator checks those.
pub const CANONICAL_SEGMENTS: [&str; 22] = [
    "hips",
    "spine",
    "chest",
    "upper_chest",
    "neck",
    "head",
    "left_shoulder",
    "left_upper_arm",
    "left_lower_arm",
    "left_hand",
    "left_upper_leg",
    "left_lower_leg",
    "left_foot",
    "left_toes",
    "right_shoulder",
    "right_upper_arm",
    "right_lower_arm",
    "right_hand",
    "right_upper_leg",
    "right_lower_leg",
    "right_foot",
    "right_toes",
];

/// The segment of the second person that a decoy (`attached = "none"`) follows when the
/// sensor gives no `segment`.
pub const DEFAULT_DECOY_SEGMENT: &str = "hips";

/// A value together with where it was written, for checks that a later stage makes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Located<T> {
    /// The parsed value.
    pub value: T,
    /// 1-based line of the value in the scenario file.
    pub line: usize,
    /// Dotted key path of the value, e.g. `systems[0].sensors[3].segment`.
    pub key: String,
}

impl<T> Located<T> {
    /// The value, borrowed.
    pub fn get(&self) -> &T {
        &self.value
    }
}

/// A parsed and validated scenario file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scenario {
    /// `name`: shown in reports.
    pub name: String,
    /// `duration_s`: simulated length of the run, > 0.
    pub duration_s: f64,
    /// `seed`: the default seed (`--seed N` overrides). Same seed, same result.
    pub seed: u64,
    /// `[motion]`: what the user's body does (ground truth).
    pub motion: MotionSpec,
    /// `[runtime]`: the VR runtime's own tracked devices.
    pub runtime: RuntimeSpec,
    /// `[[systems]]`: the external tracking systems, in file order, at least one.
    pub systems: Vec<SystemSpec>,
    /// `[expect]`: bounds the project's own tests assert (all `None` when the table is absent).
    pub expect: Expect,
    /// The scenario file, as given to [`Scenario::load`] / [`Scenario::parse`] (for messages).
    pub path: PathBuf,
    /// The folder relative paths in the file are resolved against (the file's parent).
    pub base_dir: PathBuf,
}

/// Where the motion comes from (`motion.source`).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "source")]
pub enum MotionSource {
    /// `source = "bvh"`, `path = "..."`: a BVH clip. The path is already resolved relative to
    /// the scenario file's folder; [`Scenario::load`] checked that it exists.
    Bvh {
        /// The resolved clip path (line and key of `motion.path`).
        path: Located<PathBuf>,
    },
    /// `source = "procedural"`, `procedural = "name"`: a built-in generator by name (the
    /// simulator checks the name).
    Procedural {
        /// The generator's name (line and key of `motion.procedural`).
        generator: Located<String>,
    },
}

/// `[motion]`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MotionSpec {
    /// `source` with `path` or `procedural`.
    pub source: MotionSource,
    /// `start_s`: offset into the clip, >= 0 (default 0).
    pub start_s: f64,
    /// `loop`: play again from `start_s` when the clip ends (default true).
    pub looped: bool,
    /// `units_to_m`: the BVH length unit in metres, > 0 (default `None`: from the clip's
    /// README). Only with `source = "bvh"`.
    pub units_to_m: Option<f64>,
    /// `[motion.segments]`: canonical segment name → the clip's own joint name, overriding
    /// the simulator's mapping. Keys are checked against [`CANONICAL_SEGMENTS`]; the values
    /// need the clip and are checked by the simulator.
    pub segments: BTreeMap<String, Located<String>>,
}

/// `[runtime]`: the VR runtime's own tracked devices.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RuntimeSpec {
    /// `rate_hz`: sample rate of every device, > 0.
    pub rate_hz: f64,
    /// `position_noise_mm`: white noise, standard deviation per axis, >= 0.
    pub position_noise_mm: f64,
    /// `rotation_noise_deg`: white noise, standard deviation of the rotation angle, >= 0.
    pub rotation_noise_deg: f64,
    /// `[[runtime.devices]]`, in file order, at least one; at most one each of `head`,
    /// `left_hand` and `right_hand`, any number of `tracker`s.
    pub devices: Vec<DeviceSpec>,
}

/// `role` of a runtime device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceRole {
    /// `"head"`: the headset.
    Head,
    /// `"left_hand"`: the left controller.
    LeftHand,
    /// `"right_hand"`: the right controller.
    RightHand,
    /// `"tracker"`: a generic runtime tracker (several allowed).
    Tracker,
}

impl DeviceRole {
    /// Every role, in schema order.
    pub const ALL: [DeviceRole; 4] =
        [DeviceRole::Head, DeviceRole::LeftHand, DeviceRole::RightHand, DeviceRole::Tracker];

    /// The name used in scenario files and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            DeviceRole::Head => "head",
            DeviceRole::LeftHand => "left_hand",
            DeviceRole::RightHand => "right_hand",
            DeviceRole::Tracker => "tracker",
        }
    }

    /// The role with this file name, if any.
    pub fn from_name(name: &str) -> Option<DeviceRole> {
        DeviceRole::ALL.into_iter().find(|r| r.as_str() == name)
    }

    /// Whether a scenario may have several devices with this role (only `tracker`).
    pub fn may_repeat(self) -> bool {
        self == DeviceRole::Tracker
    }
}

impl fmt::Display for DeviceRole {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `[[runtime.devices]]`: one device of the VR runtime.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DeviceSpec {
    /// `role`.
    pub role: DeviceRole,
    /// `segment`: the body segment the device is rigidly fixed to (canonical name or the
    /// clip's own joint name; the simulator checks it).
    pub segment: Located<String>,
    /// `offset`: `segment_from_device` (default identity).
    pub offset: OffsetSpec,
}

/// An `offset` (`segment_from_device` / `segment_from_sensor`): a fixed transform, or a
/// random one drawn once per run from the seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OffsetSpec {
    /// `{ translation = [x, y, z], rotation_deg = [rx, ry, rz] }`; either key may be omitted
    /// (then zero). Metres and degrees, `R = Rx·Ry·Rz`.
    Fixed {
        /// Metres.
        translation: [f64; 3],
        /// Degrees, `R = Rx(rx)·Ry(ry)·Rz(rz)`.
        rotation_deg: [f64; 3],
    },
    /// `{ random_mm = a, random_deg = b }`: a translation in a uniformly random direction with
    /// length uniform in [0, a] mm, and a rotation about a uniformly random axis by an angle
    /// uniform in [0, b] degrees; either key may be omitted (then 0). `a >= 0`, `0 <= b <= 180`.
    Random {
        /// Largest translation length, millimetres.
        random_mm: f64,
        /// Largest rotation angle, degrees.
        random_deg: f64,
    },
}

impl OffsetSpec {
    /// The identity offset, the default when `offset` is absent.
    pub const IDENTITY: OffsetSpec =
        OffsetSpec::Fixed { translation: [0.0; 3], rotation_deg: [0.0; 3] };
}

impl Default for OffsetSpec {
    fn default() -> Self {
        OffsetSpec::IDENTITY
    }
}

/// `kind` of an external system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SystemKind {
    /// `"skeleton"`: named joints, each a pose in the system's frame.
    Skeleton,
    /// `"trackers"`: anonymous 6DoF trackers named by index.
    Trackers,
    /// `"positions"`: named points, position only.
    Positions,
    /// `"orientations"`: named IMUs, rotation only (may drift).
    Orientations,
}

impl SystemKind {
    /// Every kind, in schema order.
    pub const ALL: [SystemKind; 4] = [
        SystemKind::Skeleton,
        SystemKind::Trackers,
        SystemKind::Positions,
        SystemKind::Orientations,
    ];

    /// The name used in scenario files and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            SystemKind::Skeleton => "skeleton",
            SystemKind::Trackers => "trackers",
            SystemKind::Positions => "positions",
            SystemKind::Orientations => "orientations",
        }
    }

    /// The kind with this file name, if any.
    pub fn from_name(name: &str) -> Option<SystemKind> {
        SystemKind::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// Whether samples of this kind carry a position.
    pub fn has_position(self) -> bool {
        self != SystemKind::Orientations
    }

    /// Whether samples of this kind carry a rotation.
    pub fn has_rotation(self) -> bool {
        self != SystemKind::Positions
    }
}

impl fmt::Display for SystemKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `dropout = { rate_per_min, mean_duration_s }`: gaps in a stream.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Dropout {
    /// `rate_per_min`: mean number of gaps per minute, >= 0.
    pub rate_per_min: f64,
    /// `mean_duration_s`: mean length of a gap, > 0.
    pub mean_duration_s: f64,
}

/// `base`: `ext_from_world`, the pose of the system's space, never shown to the engine.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BaseSpec {
    /// `{ random = true }`: yaw uniform in [0°, 360°), pitch and roll uniform in [-10°, 10°],
    /// translation uniform in a 6 m × 2 m × 6 m box (x, y, z) centred on the user's start.
    Random,
    /// `{ translation = [x, y, z], rotation_deg = [rx, ry, rz] }`; either key may be omitted
    /// (then zero), not both.
    Fixed {
        /// Metres.
        translation: [f64; 3],
        /// Degrees, `R = Rx·Ry·Rz`.
        rotation_deg: [f64; 3],
    },
}

/// `[[systems]]`: one external tracking system.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SystemSpec {
    /// `name`: unique among the systems.
    pub name: String,
    /// `kind`.
    pub kind: SystemKind,
    /// `rate_hz`: sample rate, > 0.
    pub rate_hz: f64,
    /// `latency_ms`: true delay between the motion and its sample's arrival, >= 0.
    pub latency_ms: f64,
    /// `jitter_ms`: standard deviation of arrival-time jitter, >= 0 (default 0). Jitter never
    /// reorders samples within a stream.
    pub jitter_ms: f64,
    /// `position_noise_mm`: white noise, standard deviation per axis, >= 0 (default 0).
    pub position_noise_mm: f64,
    /// `rotation_noise_deg`: white noise, standard deviation of the angle, >= 0 (default 0).
    pub rotation_noise_deg: f64,
    /// `drift_deg_per_min`: yaw drift of orientations about gravity (default 0). Signed: the
    /// sign gives the direction of the drift.
    pub drift_deg_per_min: f64,
    /// `dropout`: optional gaps in the stream.
    pub dropout: Option<Dropout>,
    /// `base`: `ext_from_world`.
    pub base: BaseSpec,
    /// `[[systems.sensors]]`, in file order, at least one, names unique within the system.
    pub sensors: Vec<SensorSpec>,
    /// `[[systems.events]]`, in file order (not sorted by time).
    pub events: Vec<EventSpec>,
    /// 1-based line of the `[[systems]]` header (or of the inline table).
    pub line: usize,
}

impl SystemSpec {
    /// The sensor with this name, if any.
    pub fn sensor(&self, name: &str) -> Option<&SensorSpec> {
        self.sensors.iter().find(|s| s.name == name)
    }
}

/// `attached`: whether a sensor is on the user's body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Attachment {
    /// No `attached` key: the sensor is fixed to the user's `segment`.
    Segment,
    /// `attached = "none"`: a decoy, fixed to nothing the runtime tracks. It moves like
    /// `segment` (default [`DEFAULT_DECOY_SEGMENT`]) of a second person: the same clip played
    /// from another time (`decoy_offset_s`). It must never be linked.
    None,
}

/// `[[systems.sensors]]`: one stream of a system.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SensorSpec {
    /// `name`: the label the system itself publishes; unique within the system.
    pub name: String,
    /// `segment`: where it is on the body (truth). Always `Some` unless the sensor is a decoy;
    /// for a decoy it names the segment of the second person it follows (`None`: use
    /// [`DEFAULT_DECOY_SEGMENT`], see [`SensorSpec::segment_name`]).
    pub segment: Option<Located<String>>,
    /// `offset`: `segment_from_sensor` (default identity).
    pub offset: OffsetSpec,
    /// `attached`: [`Attachment::None`] for a decoy.
    pub attached: Attachment,
    /// `decoy_offset_s`: for a decoy, how far (seconds, >= 0) ahead in the clip the second
    /// person is. `None`: half the clip (the simulator knows its length). Only with
    /// `attached = "none"`.
    pub decoy_offset_s: Option<f64>,
    /// 1-based line of the `[[systems.sensors]]` header (or of the inline table).
    pub line: usize,
}

impl SensorSpec {
    /// Whether this sensor is a decoy (`attached = "none"`).
    pub fn is_decoy(&self) -> bool {
        self.attached == Attachment::None
    }

    /// The segment this sensor moves with: its `segment`, or for a decoy without one,
    /// [`DEFAULT_DECOY_SEGMENT`].
    pub fn segment_name(&self) -> &str {
        self.segment.as_ref().map_or(DEFAULT_DECOY_SEGMENT, |s| s.value.as_str())
    }
}

/// `[[systems.events]]`: something that happens to a system at `at_s`. At least one action is
/// given; several may be (they apply together).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EventSpec {
    /// `at_s`: when, in [0, duration_s].
    pub at_s: f64,
    /// `move_base`: the system was bumped by this transform (metres, degrees). How it composes
    /// with `base` is the simulator's to define and document; the value is as written.
    pub move_base: Option<Transform>,
    /// `reattach`: a sensor was moved to another segment.
    pub reattach: Option<Reattach>,
    /// `stop = true`: the system stops sending.
    pub stop: bool,
    /// 1-based line of the `[[systems.events]]` header (or of the inline table).
    pub line: usize,
}

/// `reattach = { sensor, segment, offset }`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Reattach {
    /// `sensor`: a sensor of the same system (checked).
    pub sensor: Located<String>,
    /// `segment`: its new segment (the simulator checks the name).
    pub segment: Located<String>,
    /// `offset`: its new `segment_from_sensor` (default identity).
    pub offset: OffsetSpec,
}

/// A transform written as `{ translation = [x, y, z], rotation_deg = [rx, ry, rz] }`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Transform {
    /// Metres.
    pub translation: [f64; 3],
    /// Degrees, `R = Rx(rx)·Ry(ry)·Rz(rz)`.
    pub rotation_deg: [f64; 3],
}

impl Transform {
    /// No translation, no rotation.
    pub const IDENTITY: Transform = Transform { translation: [0.0; 3], rotation_deg: [0.0; 3] };
}

/// `[expect]`: the bounds the project's own tests assert on a scenario. All optional; the
/// meaning of each is the report field of the same name (SCHEMA.md, "The report"). In the
/// standard files `detected_s` and `recovered_s` are delays after the event
/// (kinect-bumped: event at 30 s, `detected_s = 3.0`), `converged_s` is from the start.
/// Every value is finite and >= 0.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Expect {
    /// `translation_error_mm`.
    pub translation_error_mm: Option<f64>,
    /// `rotation_error_deg`.
    pub rotation_error_deg: Option<f64>,
    /// `converged_s`.
    pub converged_s: Option<f64>,
    /// `latency_error_ms`.
    pub latency_error_ms: Option<f64>,
    /// `fusion_mean_error_mm`.
    pub fusion_mean_error_mm: Option<f64>,
    /// `detected_s`.
    pub detected_s: Option<f64>,
    /// `recovered_s`.
    pub recovered_s: Option<f64>,
    /// `max_jump_mm`.
    pub max_jump_mm: Option<f64>,
}

impl Scenario {
    /// Reads, parses and validates a scenario file, and checks that the files it names exist.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ScenarioError::new(path, format!("cannot read the scenario file: {e}")))?;
        let scenario = Scenario::parse(&text, path)?;
        scenario.check_files()?;
        Ok(scenario)
    }

    /// Parses and validates scenario text. `path` is the file the text came from: it is used
    /// in messages and its parent folder resolves relative paths. Does not touch the file
    /// system (see [`Scenario::check_files`]).
    pub fn parse(text: &str, path: &Path) -> Result<Scenario, ScenarioError> {
        parse::parse(text, path)
    }

    /// Checks that the files the scenario names (the BVH clip) exist.
    pub fn check_files(&self) -> Result<(), ScenarioError> {
        if let MotionSource::Bvh { path } = &self.motion.source {
            if !path.value.is_file() {
                let what = if path.value.exists() { "is not a file" } else { "does not exist" };
                return Err(self.error_at(
                    path,
                    format!(
                        "the BVH clip {} {what} (paths are relative to the scenario's folder {})",
                        path.value.display(),
                        self.base_dir.display()
                    ),
                ));
            }
        }
        Ok(())
    }

    /// An error about a value of this scenario, at its line and key.
    pub fn error_at<T>(&self, at: &Located<T>, message: impl Into<String>) -> ScenarioError {
        ScenarioError::at(&self.path, at.line, &at.key, message)
    }

    /// The system with this name, if any.
    pub fn system(&self, name: &str) -> Option<&SystemSpec> {
        self.systems.iter().find(|s| s.name == name)
    }
}
