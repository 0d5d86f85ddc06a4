//! The driver's logic in safe Rust, with no FFI: which trackers exist, when they are added,
//! their properties and poses, the hub connection, and the native poses pushed to the hub.
//! [`crate::abi`] calls into it from the vtable thunks; the tests drive it directly with a fake
//! hub ([`HubLink`]).
//!
//! - **Frames.** Tracker poses are the hub's fused joints in the runtime's stage space, which
//!   for SteamVR is the raw tracking space of the HMD's driver: the hub calibrates every
//!   external system against the raw HMD and controller poses this driver reads with
//!   `GetRawTrackedDevicePoses` and pushes ([`Driver::frame`]). So the trackers are reported with
//!   identity world-from-driver and driver-from-head transforms and line up with the HMD.
//!   Right-handed, +Y up, −Z forward (OpenVR's convention, the same as the layout's stage space).
//!   A tracker's orientation is the joint's XR body-joint frame
//!   ([`xrfusion_engine::skeleton::joint_sets::steamvr_trackers`]).
//! - **Units.** Metres, radians, m/s, rad/s (angular velocity as axis × rad/s in stage space).
//! - **Time.** Host `CLOCK_MONOTONIC` nanoseconds ([`xrfusion_ipc::host_now_ns`]), the hub's
//!   clock. A raw pose read with `fPredictedSecondsFromNow = 0` at host time `now` is true at
//!   `now`. A tracker pose is the skeleton at its own fused time `t_sk`, sent with
//!   `poseTimeOffset = (t_sk − now)` seconds (negative: the pose is slightly in the past), so
//!   SteamVR predicts it forward with the velocities, as it does for any driver.

use std::collections::HashMap;
use std::path::PathBuf;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use xrfusion_engine::skeleton::joint_sets::{steamvr_trackers, TrackerRole};
use xrfusion_ipc::layout::{self, SnapshotData};
use xrfusion_ipc::{DevicePose, ReadStatus, Role};

/// The driver's name: folder, manifest `name`, `driver_<name>.so`, settings section.
pub const DRIVER_NAME: &str = "xrfusion";
/// Our section in SteamVR's settings (`default.vrsettings`).
pub const SETTINGS_SECTION: &str = "driver_xrfusion";
/// SteamVR's section holding tracker roles (`k_pch_Trackers_Section`).
pub const TRACKERS_SECTION: &str = "trackers";
/// The runtime name the driver announces to the hub (native streams are keyed by it).
pub const RUNTIME_NAME: &str = "SteamVR";
/// A skeleton older than this (host time) is not shown: SteamVR extrapolates at most 100 ms.
pub const MAX_SKELETON_AGE_NS: i64 = 100_000_000;
/// How often a device's class, role and serial are re-read (roles can change at run time).
pub const DEVICE_INFO_REFRESH_NS: i64 = 2_000_000_000;

/// `ETrackingResult`.
pub mod tracking_result {
    pub const UNINITIALIZED: i32 = 1;
    pub const CALIBRATING_IN_PROGRESS: i32 = 100;
    pub const CALIBRATING_OUT_OF_RANGE: i32 = 101;
    pub const RUNNING_OK: i32 = 200;
    pub const RUNNING_OUT_OF_RANGE: i32 = 201;
    pub const FALLBACK_ROTATION_ONLY: i32 = 300;
}

/// `ETrackedDeviceClass`.
pub mod device_class {
    pub const INVALID: i32 = 0;
    pub const HMD: i32 = 1;
    pub const CONTROLLER: i32 = 2;
    pub const GENERIC_TRACKER: i32 = 3;
    pub const TRACKING_REFERENCE: i32 = 4;
}

/// `ETrackedControllerRole`.
pub mod controller_role {
    pub const INVALID: i32 = 0;
    pub const LEFT_HAND: i32 = 1;
    pub const RIGHT_HAND: i32 = 2;
    pub const OPT_OUT: i32 = 3;
}

/// `ETrackedDeviceProperty` values we write or read.
pub mod prop {
    pub const TRACKING_SYSTEM_NAME_STRING: u32 = 1000;
    pub const MODEL_NUMBER_STRING: u32 = 1001;
    pub const SERIAL_NUMBER_STRING: u32 = 1002;
    pub const RENDER_MODEL_NAME_STRING: u32 = 1003;
    pub const WILL_DRIFT_IN_YAW_BOOL: u32 = 1004;
    pub const MANUFACTURER_NAME_STRING: u32 = 1005;
    pub const DEVICE_PROVIDES_BATTERY_STATUS_BOOL: u32 = 1026;
    pub const DEVICE_CLASS_INT32: u32 = 1029;
    pub const IDENTIFIABLE_BOOL: u32 = 1030;
    pub const REGISTERED_DEVICE_TYPE_STRING: u32 = 1036;
    pub const INPUT_PROFILE_PATH_STRING: u32 = 1037;
    pub const NEVER_TRACKED_BOOL: u32 = 1038;
    pub const CURRENT_UNIVERSE_ID_UINT64: u32 = 2004;
    pub const CONTROLLER_ROLE_HINT_INT32: u32 = 3007;
    pub const CONTROLLER_TYPE_STRING: u32 = 7000;
}

/// A property value, as `CVRPropertyHelpers` would write it.
#[derive(Clone, PartialEq, Debug)]
pub enum PropValue {
    String(String),
    Int32(i32),
    Uint64(u64),
    Bool(bool),
    Float(f32),
}

/// The user-facing name of a role in our settings (`roles = "waist,chest,..."`).
pub fn role_key(role: TrackerRole) -> &'static str {
    match role {
        TrackerRole::Waist => "waist",
        TrackerRole::Chest => "chest",
        TrackerRole::LeftFoot => "left_foot",
        TrackerRole::RightFoot => "right_foot",
        TrackerRole::LeftKnee => "left_knee",
        TrackerRole::RightKnee => "right_knee",
        TrackerRole::LeftElbow => "left_elbow",
        TrackerRole::RightElbow => "right_elbow",
        TrackerRole::LeftShoulder => "left_shoulder",
        TrackerRole::RightShoulder => "right_shoulder",
    }
}

pub fn role_from_key(key: &str) -> Option<TrackerRole> {
    TrackerRole::ALL.iter().copied().find(|r| role_key(*r) == key)
}

/// The tracker's serial: a function of the role only, so it is the same across hub restarts,
/// vrserver restarts and machines (SteamVR keys the user's role assignment by it).
pub fn serial_of(role: TrackerRole) -> String {
    format!("XRF-{}", role_key(role))
}

/// `Prop_RegisteredDeviceType_String`, and the key of the tracker's role in the `trackers`
/// settings section is `/devices/` + this.
pub fn registered_device_type(role: TrackerRole) -> String {
    format!("{DRIVER_NAME}/{}", serial_of(role))
}

/// The role-independent input profile; its `tracker_types` map points each `TrackerRole_*` to
/// that role's profile (`manifests/steamvr/resources/input/`), for when the user changes a
/// tracker's role in SteamVR.
pub const INPUT_PROFILE: &str = "{xrfusion}/input/xrfusion_tracker_profile.json";

/// The file name of a role's input profile (`controller_type` = the role's `vive_tracker_*`).
pub fn input_profile_file(role: TrackerRole) -> String {
    format!("xrfusion_tracker_{}_profile.json", role_key(role))
}

/// `Prop_InputProfilePath_String` of a role's tracker.
pub fn input_profile_path(role: TrackerRole) -> String {
    format!("{{{DRIVER_NAME}}}/input/{}", input_profile_file(role))
}
/// The tracker render model (the stock Vive tracker model every SteamVR install has).
pub const RENDER_MODEL: &str = "{htc}vr_tracker_vive_1_0";

/// Everything written in `Activate` for a tracker (properties on its container).
pub fn tracker_properties(role: TrackerRole, universe: Option<u64>) -> Vec<(u32, PropValue)> {
    use PropValue as V;
    let s = |v: &str| V::String(v.to_string());
    let mut p = vec![
        (prop::TRACKING_SYSTEM_NAME_STRING, s(DRIVER_NAME)),
        (prop::MODEL_NUMBER_STRING, s("xrfusion fused body tracker")),
        (prop::SERIAL_NUMBER_STRING, V::String(serial_of(role))),
        (prop::MANUFACTURER_NAME_STRING, s(DRIVER_NAME)),
        (prop::RENDER_MODEL_NAME_STRING, s(RENDER_MODEL)),
        (prop::REGISTERED_DEVICE_TYPE_STRING, V::String(registered_device_type(role))),
        (prop::INPUT_PROFILE_PATH_STRING, V::String(input_profile_path(role))),
        (prop::CONTROLLER_TYPE_STRING, s(role.controller_type())),
        // A body tracker must never be picked as a hand.
        (prop::CONTROLLER_ROLE_HINT_INT32, V::Int32(controller_role::OPT_OUT)),
        (prop::NEVER_TRACKED_BOOL, V::Bool(false)),
        (prop::WILL_DRIFT_IN_YAW_BOOL, V::Bool(false)),
        (prop::DEVICE_PROVIDES_BATTERY_STATUS_BOOL, V::Bool(false)),
        (prop::IDENTIFIABLE_BOOL, V::Bool(false)),
    ];
    if let Some(u) = universe {
        // Same universe as the HMD whose raw space the poses are in.
        p.push((prop::CURRENT_UNIVERSE_ID_UINT64, V::Uint64(u)));
    }
    p
}

/// Settings written in `Activate`: the tracker's role in SteamVR's `trackers` section
/// (`/devices/xrfusion/XRF-waist = TrackerRole_Waist`), as SlimeVR and Amethyst do, so apps
/// that read roles from the settings (VRChat, SteamVR's "Manage trackers") see it.
pub fn tracker_settings(role: TrackerRole) -> Vec<(&'static str, String, String)> {
    vec![(
        TRACKERS_SECTION,
        format!("/devices/{}", registered_device_type(role)),
        role.setting().to_string(),
    )]
}

/// The driver's settings (section [`SETTINGS_SECTION`]).
#[derive(Clone, PartialEq, Debug)]
pub struct Config {
    /// Trackers to publish, in this order (`roles`, comma-separated role keys, or `all`).
    pub roles: Vec<TrackerRole>,
    /// The hub's runtime directory (`hub_dir`; empty = the default, see
    /// [`xrfusion_ipc::transport::runtime_dir`]).
    pub hub_dir: Option<PathBuf>,
    /// Push the HMD's and controllers' raw poses to the hub (`push_native_poses`).
    pub push_native: bool,
    /// Add trackers only once an external system is calibrated, and show them only while some
    /// calibration is served (calibrated or refining) (`require_calibration`; false shows the
    /// body in whatever frame the hub has, for debugging).
    pub require_calibration: bool,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            roles: TrackerRole::ALL.to_vec(),
            hub_dir: None,
            push_native: true,
            require_calibration: true,
        }
    }
}

impl Config {
    /// Reads the settings through the two getters (`None` = key absent). Returns the config
    /// and what was wrong (logged; bad values fall back to defaults).
    pub fn from_settings(
        get_string: impl Fn(&str) -> Option<String>,
        get_bool: impl Fn(&str) -> Option<bool>,
    ) -> (Config, Vec<String>) {
        let mut cfg = Config::default();
        let mut warnings = Vec::new();
        if let Some(r) = get_string("roles") {
            let r = r.trim();
            if !r.is_empty() && r != "all" {
                let mut roles = Vec::new();
                for k in r.split(',').map(str::trim).filter(|k| !k.is_empty()) {
                    match role_from_key(k) {
                        Some(role) if !roles.contains(&role) => roles.push(role),
                        Some(_) => {}
                        None => warnings.push(format!("unknown tracker role {k:?} ignored")),
                    }
                }
                cfg.roles = roles;
            }
        }
        if let Some(d) = get_string("hub_dir").filter(|d| !d.trim().is_empty()) {
            cfg.hub_dir = Some(PathBuf::from(d.trim()));
        }
        if let Some(b) = get_bool("push_native_poses") {
            cfg.push_native = b;
        }
        if let Some(b) = get_bool("require_calibration") {
            cfg.require_calibration = b;
        }
        (cfg, warnings)
    }
}

/// A pose for `TrackedDevicePoseUpdated`, in safe form ([`crate::abi`] converts it to
/// `DriverPose_t`; world-from-driver and driver-from-head are identity).
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct PoseOut {
    /// `poseTimeOffset`, seconds relative to the update call.
    pub time_offset_s: f64,
    pub position: [f64; 3],
    /// `(w, x, y, z)`, as `HmdQuaternion_t`.
    pub rotation: [f64; 4],
    pub velocity: [f64; 3],
    pub angular_velocity: [f64; 3],
    /// `ETrackingResult`.
    pub result: i32,
    pub valid: bool,
    pub connected: bool,
}

impl PoseOut {
    /// No pose: not valid, not connected, at rest (nothing for SteamVR to extrapolate).
    pub fn none() -> PoseOut {
        PoseOut {
            time_offset_s: 0.0,
            position: [0.0; 3],
            rotation: [1.0, 0.0, 0.0, 0.0],
            velocity: [0.0; 3],
            angular_velocity: [0.0; 3],
            result: tracking_result::UNINITIALIZED,
            valid: false,
            connected: false,
        }
    }
}

/// One raw device pose read from `GetRawTrackedDevicePoses`.
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct RawDevice {
    pub index: u32,
    /// `mDeviceToAbsoluteTracking`, row-major 3×4.
    pub matrix: [[f32; 4]; 3],
    pub valid: bool,
    pub connected: bool,
}

impl RawDevice {
    /// The pose as an isometry (the rotation re-orthonormalised: the matrix is f32).
    pub fn pose(&self) -> Option<Isometry3<f64>> {
        let m = &self.matrix;
        if m.iter().flatten().any(|v| !v.is_finite()) {
            return None;
        }
        let r = Matrix3::new(
            m[0][0] as f64,
            m[0][1] as f64,
            m[0][2] as f64,
            m[1][0] as f64,
            m[1][1] as f64,
            m[1][2] as f64,
            m[2][0] as f64,
            m[2][1] as f64,
            m[2][2] as f64,
        );
        if (r.determinant() - 1.0).abs() > 0.05 {
            return None;
        }
        let rot = Rotation3::from_matrix_eps(&r, 1e-9, 20, Rotation3::identity());
        Some(Isometry3::from_parts(
            Translation3::new(m[0][3] as f64, m[1][3] as f64, m[2][3] as f64),
            UnitQuaternion::from_rotation_matrix(&rot),
        ))
    }
}

/// What the driver knows about another device (read through `IVRProperties`).
#[derive(Clone, PartialEq, Debug, Default)]
pub struct DeviceInfo {
    /// `Prop_DeviceClass_Int32`.
    pub class: i32,
    /// `Prop_ControllerRoleHint_Int32`.
    pub role_hint: i32,
    pub serial: String,
    /// `Prop_CurrentUniverseId_Uint64`, when the device has one.
    pub universe: Option<u64>,
}

/// The hub as the driver sees it: the snapshot and the pose channel. [`xrfusion_ipc::Consumer`]
/// is the real one.
pub trait HubLink: Send {
    fn read(&mut self, out: &mut SnapshotData) -> ReadStatus;
    fn push(&self, poses: Vec<DevicePose>) -> bool;
}

impl HubLink for xrfusion_ipc::Consumer {
    fn read(&mut self, out: &mut SnapshotData) -> ReadStatus {
        xrfusion_ipc::Consumer::read(self, out)
    }
    fn push(&self, poses: Vec<DevicePose>) -> bool {
        xrfusion_ipc::Consumer::push(self, poses)
    }
}

/// One tracker the driver may publish.
#[derive(Clone, Debug)]
pub struct TrackerSlot {
    pub role: TrackerRole,
    pub serial: String,
    /// `TrackedDeviceAdded` was called (true: never again, whatever the hub does).
    pub added: bool,
    /// The object id SteamVR gave it in `Activate`.
    pub object_id: Option<u32>,
    /// The newest pose (also what `GetPose` answers).
    pub pose: PoseOut,
}

/// Where the hub stands.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum HubState {
    /// No live hub (none yet, killed, hung).
    Absent,
    /// A live hub; `calibrated` when some external system is calibrated, `refining` when some
    /// system has an answer that is not yet (or no longer) within its bounds: the hub still
    /// serves it, e.g. while it re-solves a bumped camera or after a restart.
    Present { calibrated: bool, refining: bool },
}

/// What a frame asks the ABI layer to do (outside any lock).
#[derive(Clone, Debug, Default)]
pub struct FrameOut {
    /// Slots to announce with `TrackedDeviceAdded` (class GenericTracker).
    pub add: Vec<usize>,
    /// `TrackedDevicePoseUpdated(object_id, pose)`.
    pub updates: Vec<(u32, PoseOut)>,
}

/// Counters, for the log and the tests.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default)]
pub struct DriverStats {
    pub frames: u64,
    pub native_batches_pushed: u64,
    pub native_batches_dropped: u64,
    pub native_poses: u64,
    pub hub_lost: u64,
    pub hub_found: u64,
}

/// The driver.
pub struct Driver<H: HubLink> {
    pub cfg: Config,
    hub: H,
    snap: Box<SnapshotData>,
    pub trackers: Vec<TrackerSlot>,
    infos: HashMap<u32, (DeviceInfo, i64)>,
    pub hub_state: HubState,
    log: Vec<String>,
    pub stats: DriverStats,
}

impl<H: HubLink> std::fmt::Debug for Driver<H> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Driver")
            .field("cfg", &self.cfg)
            .field("hub_state", &self.hub_state)
            .field("trackers", &self.trackers)
            .field("stats", &self.stats)
            .finish()
    }
}

impl<H: HubLink> Driver<H> {
    pub fn new(cfg: Config, hub: H) -> Self {
        let trackers = cfg
            .roles
            .iter()
            .map(|&role| TrackerSlot {
                role,
                serial: serial_of(role),
                added: false,
                object_id: None,
                pose: PoseOut::none(),
            })
            .collect();
        Driver {
            cfg,
            hub,
            snap: Box::new(bytemuck::Zeroable::zeroed()),
            trackers,
            infos: HashMap::new(),
            hub_state: HubState::Absent,
            log: Vec::new(),
            stats: DriverStats::default(),
        }
    }

    /// Log lines produced since the last call (the ABI sends them to `IVRDriverLog`).
    pub fn take_log(&mut self) -> Vec<String> {
        std::mem::take(&mut self.log)
    }

    /// Whether a device index is one of our trackers.
    pub fn is_ours(&self, index: u32) -> bool {
        self.trackers.iter().any(|t| t.object_id == Some(index))
    }

    /// Whether the device's properties should be (re)read now.
    pub fn info_needed(&self, index: u32, now_ns: i64) -> bool {
        !self.is_ours(index)
            && match self.infos.get(&index) {
                None => true,
                Some((_, at)) => now_ns - at >= DEVICE_INFO_REFRESH_NS,
            }
    }

    pub fn set_info(&mut self, index: u32, info: DeviceInfo, now_ns: i64) {
        self.infos.insert(index, (info, now_ns));
    }

    /// The HMD's universe, if known (trackers join it).
    fn hmd_universe(&self) -> Option<u64> {
        self.infos
            .values()
            .find(|(i, _)| i.class == device_class::HMD)
            .and_then(|(i, _)| i.universe)
    }

    /// `Activate(object_id)` on slot `slot`: what to write (properties, settings).
    pub fn activate(&mut self, slot: usize, object_id: u32) -> Option<Activation> {
        let universe = self.hmd_universe();
        let t = self.trackers.get_mut(slot)?;
        t.object_id = Some(object_id);
        self.log.push(format!(
            "tracker {} ({}) activated as device {object_id}",
            t.serial,
            t.role.setting()
        ));
        Some(Activation {
            properties: tracker_properties(t.role, universe),
            settings: tracker_settings(t.role),
        })
    }

    pub fn deactivate(&mut self, slot: usize) {
        if let Some(t) = self.trackers.get_mut(slot) {
            t.object_id = None;
            t.pose = PoseOut::none();
        }
    }

    /// `GetPose` of slot `slot`.
    pub fn pose_of(&self, slot: usize) -> PoseOut {
        self.trackers.get(slot).map(|t| t.pose).unwrap_or_else(PoseOut::none)
    }

    /// One `RunFrame` at host time `now_ns` with the raw poses read just before (read with a
    /// prediction of 0 s, so true at `now_ns`). Never blocks: the snapshot read is lock-free and
    /// the push only queues.
    pub fn frame(&mut self, now_ns: i64, raw: &[RawDevice]) -> FrameOut {
        self.stats.frames += 1;
        if self.cfg.push_native {
            self.push_native(now_ns, raw);
        }
        let status = self.hub.read(&mut self.snap);
        let state = match status {
            ReadStatus::Fresh => {
                let cals = self.snap.calibrations();
                HubState::Present {
                    calibrated: cals.iter().any(|c| c.state == layout::CALIB_CALIBRATED),
                    refining: cals.iter().any(|c| c.state == layout::CALIB_REFINING),
                }
            }
            ReadStatus::Stale | ReadStatus::NoHub => HubState::Absent,
        };
        match (self.hub_state, state) {
            (HubState::Absent, HubState::Present { .. }) => {
                self.stats.hub_found += 1;
                self.log.push("hub found".into());
            }
            (HubState::Present { .. }, HubState::Absent) => {
                self.stats.hub_lost += 1;
                self.log.push("hub lost: trackers disconnected".into());
            }
            _ => {}
        }
        self.hub_state = state;

        let mut out = FrameOut::default();
        let (poses, calibrated, refining) = match state {
            HubState::Absent => (Vec::new(), false, false),
            HubState::Present { calibrated, refining } => {
                let sk = xrfusion_ipc::skeleton::read_skeleton(&self.snap)
                    .map(|r| r.skeleton)
                    .filter(|sk| now_ns - sk.time.nanos() <= MAX_SKELETON_AGE_NS);
                let time = sk.as_ref().map(|s| s.time.nanos()).unwrap_or(now_ns);
                let poses = steamvr_trackers(sk.as_ref()).into_iter().map(|p| (p, time)).collect();
                (poses, calibrated, refining)
            }
        };
        // Trackers appear with a calibrated body; once there, they are shown while some answer
        // is served (calibrated or refining), never from an uncalibrated one.
        let ready = calibrated || !self.cfg.require_calibration;
        let shown = calibrated || refining || !self.cfg.require_calibration;
        for (slot, t) in self.trackers.iter_mut().enumerate() {
            let found = poses.iter().find(|(p, _)| p.role == t.role);
            if !t.added {
                if ready && found.is_some_and(|(p, _)| p.location.position_valid) {
                    t.added = true;
                    out.add.push(slot);
                    self.log.push(format!("adding tracker {} ({})", t.serial, t.role.setting()));
                }
                continue;
            }
            t.pose = match (state, found) {
                (HubState::Absent, _) => PoseOut::none(),
                (HubState::Present { .. }, None) => PoseOut { connected: true, ..PoseOut::none() },
                (HubState::Present { .. }, Some((p, time))) => {
                    let l = &p.location;
                    // A body the hub has no calibration for is not shown (it would sit wherever
                    // the external system's own frame puts it).
                    let valid = l.position_valid && l.orientation_valid && shown;
                    let tracked = l.position_tracked && l.orientation_tracked;
                    let q = l.pose.rotation.into_inner();
                    let v = if l.velocity_valid { l.linear_velocity } else { Default::default() };
                    let w = if l.velocity_valid { l.angular_velocity } else { Default::default() };
                    let tr = l.pose.translation.vector;
                    PoseOut {
                        time_offset_s: (*time - now_ns) as f64 * 1e-9,
                        position: [tr.x, tr.y, tr.z],
                        rotation: [q.w, q.i, q.j, q.k],
                        velocity: if valid { [v.x, v.y, v.z] } else { [0.0; 3] },
                        angular_velocity: if valid { [w.x, w.y, w.z] } else { [0.0; 3] },
                        result: if !calibrated {
                            tracking_result::CALIBRATING_IN_PROGRESS
                        } else if tracked {
                            tracking_result::RUNNING_OK
                        } else {
                            tracking_result::RUNNING_OUT_OF_RANGE
                        },
                        valid,
                        connected: true,
                    }
                }
            };
            if let Some(id) = t.object_id {
                out.updates.push((id, t.pose));
            }
        }
        out
    }

    /// The HMD's, the controllers' and other drivers' trackers' raw poses to the hub.
    fn push_native(&mut self, now_ns: i64, raw: &[RawDevice]) {
        let mut batch = Vec::new();
        for d in raw.iter().filter(|d| d.valid && d.connected && !self.is_ours(d.index)) {
            let Some((info, _)) = self.infos.get(&d.index) else { continue };
            let role = match (info.class, info.role_hint) {
                (device_class::HMD, _) => Role::Head,
                (device_class::CONTROLLER, controller_role::LEFT_HAND) => Role::LeftHand,
                (device_class::CONTROLLER, controller_role::RIGHT_HAND) => Role::RightHand,
                (device_class::CONTROLLER, _) | (device_class::GENERIC_TRACKER, _) => Role::Tracker,
                _ => continue,
            };
            let Some(pose) = d.pose() else { continue };
            let t = pose.translation.vector;
            let q = pose.rotation.coords;
            let device = if info.serial.is_empty() {
                format!("device-{}", d.index)
            } else {
                info.serial.clone()
            };
            batch.push(DevicePose {
                device,
                role,
                time_ns: now_ns,
                position: [t.x, t.y, t.z],
                orientation: [q.x, q.y, q.z, q.w],
            });
        }
        if batch.is_empty() {
            return;
        }
        let n = batch.len() as u64;
        if self.hub.push(batch) {
            self.stats.native_batches_pushed += 1;
            self.stats.native_poses += n;
        } else {
            self.stats.native_batches_dropped += 1;
        }
    }
}

/// What `Activate` writes.
#[derive(Clone, PartialEq, Debug)]
pub struct Activation {
    pub properties: Vec<(u32, PropValue)>,
    /// `(section, key, value)` string settings.
    pub settings: Vec<(&'static str, String, String)>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, Vector3};
    use std::sync::{Arc, Mutex};
    use xrfusion_engine::motion::Segment;
    use xrfusion_engine::pipeline::{FusedJoint, JointId, JointSource, Skeleton};
    use xrfusion_engine::time::Timestamp;

    #[derive(Clone, Default)]
    struct FakeHub {
        snap: Arc<Mutex<Option<(ReadStatus, SnapshotData)>>>,
        pushed: Arc<Mutex<Vec<Vec<DevicePose>>>>,
    }

    impl HubLink for FakeHub {
        fn read(&mut self, out: &mut SnapshotData) -> ReadStatus {
            match &*self.snap.lock().unwrap() {
                Some((s, d)) => {
                    *out = *d;
                    *s
                }
                None => ReadStatus::NoHub,
            }
        }
        fn push(&self, poses: Vec<DevicePose>) -> bool {
            self.pushed.lock().unwrap().push(poses);
            true
        }
    }

    fn skeleton(time_ns: i64, tracked: bool) -> Skeleton {
        let joints = Segment::ALL
            .iter()
            .enumerate()
            .map(|(i, &segment)| FusedJoint {
                id: JointId::Body { segment },
                segment,
                stage_from_joint: Isometry3::from_parts(
                    Translation3::new(i as f64 * 0.1, 1.0, -0.5),
                    UnitQuaternion::from_euler_angles(0.0, 0.3, 0.0),
                ),
                linear_velocity: Vector3::new(0.5, 0.0, 0.0),
                angular_velocity: Vector3::new(0.0, 1.0, 0.0),
                position_sigma: 0.01,
                rotation_sigma: 0.01,
                valid: true,
                tracked,
                source: JointSource::Fused,
                radius: 0.0,
            })
            .collect();
        Skeleton { time: Timestamp(time_ns), joints }
    }

    fn snapshot(sk: &Skeleton, calib: u32) -> SnapshotData {
        let mut d: SnapshotData = bytemuck::Zeroable::zeroed();
        xrfusion_ipc::skeleton::write_skeleton(sk, &mut d);
        d.calibration_count = 1;
        d.calibrations[0].state = calib;
        d.calibrations[0].set_name("kinect");
        d
    }

    fn raw(index: u32, x: f32) -> RawDevice {
        RawDevice {
            index,
            matrix: [[1.0, 0.0, 0.0, x], [0.0, 1.0, 0.0, 1.6], [0.0, 0.0, 1.0, 0.0]],
            valid: true,
            connected: true,
        }
    }

    #[test]
    fn raw_matrices_are_row_major_device_to_absolute() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.3, 1.6, -0.4),
            UnitQuaternion::from_euler_angles(0.2, -1.1, 0.4),
        );
        let r = truth.rotation.to_rotation_matrix();
        let t = truth.translation.vector;
        let mut m = [[0f32; 4]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().take(3).enumerate() {
                *v = r[(i, j)] as f32;
            }
            row[3] = t[i] as f32;
        }
        let d = RawDevice { index: 0, matrix: m, valid: true, connected: true };
        let p = d.pose().unwrap();
        assert!((p.translation.vector - t).norm() < 1e-6);
        assert!(p.rotation.angle_to(&truth.rotation) < 1e-6);
        // A point 1 m in front of the device (−Z) maps as the matrix says.
        let ahead = p.transform_point(&nalgebra::Point3::new(0.0, 0.0, -1.0));
        let want = truth.transform_point(&nalgebra::Point3::new(0.0, 0.0, -1.0));
        assert!((ahead - want).norm() < 1e-6);
        // A scaled or sheared matrix is refused.
        let mut bad = m;
        bad[0][0] *= 2.0;
        assert!(RawDevice { matrix: bad, ..d }.pose().is_none());
    }

    #[test]
    fn config_reads_roles_and_flags_and_reports_bad_roles() {
        let (c, w) = Config::from_settings(
            |k| match k {
                "roles" => Some(" waist, left_foot ,bogus,waist".into()),
                "hub_dir" => Some("/tmp/x".into()),
                _ => None,
            },
            |k| (k == "push_native_poses").then_some(false),
        );
        assert_eq!(c.roles, vec![TrackerRole::Waist, TrackerRole::LeftFoot]);
        assert_eq!(c.hub_dir, Some(PathBuf::from("/tmp/x")));
        assert!(!c.push_native);
        assert!(c.require_calibration);
        assert_eq!(w.len(), 1, "{w:?}");
        let (all, w) = Config::from_settings(|_| Some("all".into()), |_| None);
        assert_eq!(all.roles.len(), 10);
        assert!(w.is_empty());
    }

    #[test]
    fn serials_and_properties_follow_the_role() {
        assert_eq!(serial_of(TrackerRole::LeftKnee), "XRF-left_knee");
        let p = tracker_properties(TrackerRole::Waist, Some(7));
        let get = |id| p.iter().find(|(i, _)| *i == id).map(|(_, v)| v.clone());
        assert_eq!(
            get(prop::CONTROLLER_TYPE_STRING),
            Some(PropValue::String("vive_tracker_waist".into()))
        );
        assert_eq!(
            get(prop::CONTROLLER_ROLE_HINT_INT32),
            Some(PropValue::Int32(controller_role::OPT_OUT))
        );
        assert_eq!(get(prop::CURRENT_UNIVERSE_ID_UINT64), Some(PropValue::Uint64(7)));
        assert_eq!(
            tracker_settings(TrackerRole::Chest),
            vec![("trackers", "/devices/xrfusion/XRF-chest".into(), "TrackerRole_Chest".into())]
        );
        for r in TrackerRole::ALL {
            assert_eq!(role_from_key(role_key(r)), Some(r));
        }
    }

    #[test]
    fn trackers_appear_only_with_a_calibrated_body_and_follow_the_joints() {
        let hub = FakeHub::default();
        let mut d = Driver::new(Config::default(), hub.clone());
        let now = 10_000_000_000;
        // No hub: nothing.
        let out = d.frame(now, &[]);
        assert!(out.add.is_empty() && out.updates.is_empty());
        // A hub with a skeleton but no calibration: still nothing.
        *hub.snap.lock().unwrap() =
            Some((ReadStatus::Fresh, snapshot(&skeleton(now, true), layout::CALIB_REFINING)));
        assert!(d.frame(now, &[]).add.is_empty());
        assert_eq!(d.hub_state, HubState::Present { calibrated: false, refining: true });
        // Calibrated: every role is added once.
        *hub.snap.lock().unwrap() =
            Some((ReadStatus::Fresh, snapshot(&skeleton(now, true), layout::CALIB_CALIBRATED)));
        let out = d.frame(now, &[]);
        assert_eq!(out.add, (0..10).collect::<Vec<_>>());
        assert!(out.updates.is_empty(), "not activated yet");
        assert!(d.frame(now, &[]).add.is_empty(), "added once");
        for i in 0..10 {
            let a = d.activate(i, 3 + i as u32).unwrap();
            assert!(a.properties.len() >= 10);
        }
        let out = d.frame(now + 5_000_000, &[]);
        assert_eq!(out.updates.len(), 10);
        let (id, p) = out.updates[0];
        assert_eq!(id, 3);
        assert!(p.valid && p.connected && p.result == tracking_result::RUNNING_OK);
        assert!((p.time_offset_s + 0.005).abs() < 1e-9, "{}", p.time_offset_s);
        // Waist = hips, segment 0 at x = 0; left foot is segment 12 (x = 1.2).
        assert!((p.position[0] - 0.0).abs() < 1e-9);
        let foot = out.updates[2].1;
        assert!((foot.position[0] - Segment::LeftFoot.index() as f64 * 0.1).abs() < 1e-9);
        assert!((p.velocity[0] - 0.5).abs() < 1e-9 && (p.angular_velocity[1] - 1.0).abs() < 1e-9);
        assert_eq!(d.pose_of(0), p);
        // Refining (a bumped camera being re-solved while the old answer serves): shown, and
        // said so.
        *hub.snap.lock().unwrap() =
            Some((ReadStatus::Fresh, snapshot(&skeleton(now, true), layout::CALIB_REFINING)));
        let p = d.frame(now, &[]).updates[0].1;
        assert!(p.valid && p.connected && p.result == tracking_result::CALIBRATING_IN_PROGRESS);
        // Uncalibrated (a new hub with no stored answer): not shown until it is back.
        *hub.snap.lock().unwrap() =
            Some((ReadStatus::Fresh, snapshot(&skeleton(now, true), layout::CALIB_UNCALIBRATED)));
        let p = d.frame(now, &[]).updates[0].1;
        assert!(!p.valid && p.connected && p.result == tracking_result::CALIBRATING_IN_PROGRESS);
        assert_eq!(p.velocity, [0.0; 3]);
        // Untracked joints stay valid but say so.
        *hub.snap.lock().unwrap() =
            Some((ReadStatus::Fresh, snapshot(&skeleton(now, false), layout::CALIB_CALIBRATED)));
        let p = d.frame(now, &[]).updates[0].1;
        assert!(p.valid && p.result == tracking_result::RUNNING_OUT_OF_RANGE);
        // An old skeleton is not shown.
        let p = d.frame(now + 2 * MAX_SKELETON_AGE_NS, &[]).updates[0].1;
        assert!(!p.valid && p.connected);
        // The hub goes away: disconnected, not frozen, not removed.
        *hub.snap.lock().unwrap() =
            Some((ReadStatus::Stale, snapshot(&skeleton(now, true), layout::CALIB_CALIBRATED)));
        let out = d.frame(now + 10_000_000, &[]);
        assert_eq!(out.updates.len(), 10);
        assert!(out
            .updates
            .iter()
            .all(|(_, p)| !p.valid && !p.connected && p.velocity == [0.0; 3]));
        assert_eq!(d.hub_state, HubState::Absent);
        assert_eq!(d.stats.hub_lost, 1);
        // It comes back: the same slots and serials, no new devices.
        let later = now + 3_000_000_000;
        *hub.snap.lock().unwrap() =
            Some((ReadStatus::Fresh, snapshot(&skeleton(later, true), layout::CALIB_CALIBRATED)));
        let out = d.frame(later, &[]);
        assert!(out.add.is_empty());
        assert!(out.updates.iter().all(|(_, p)| p.valid && p.connected));
        assert_eq!(d.trackers[0].serial, "XRF-waist");
    }

    #[test]
    fn only_configured_roles_are_published() {
        let hub = FakeHub::default();
        let cfg = Config { roles: vec![TrackerRole::LeftFoot], ..Config::default() };
        let mut d = Driver::new(cfg, hub.clone());
        *hub.snap.lock().unwrap() =
            Some((ReadStatus::Fresh, snapshot(&skeleton(0, true), layout::CALIB_CALIBRATED)));
        assert_eq!(d.frame(0, &[]).add, vec![0]);
        assert_eq!(d.trackers[0].role, TrackerRole::LeftFoot);
    }

    #[test]
    fn native_poses_go_to_the_hub_with_roles_and_times_but_not_our_own() {
        let hub = FakeHub::default();
        let mut d = Driver::new(Config::default(), hub.clone());
        let now = 5_000;
        let info = |class, role_hint, serial: &str| DeviceInfo {
            class,
            role_hint,
            serial: serial.into(),
            universe: None,
        };
        assert!(d.info_needed(0, now));
        d.set_info(0, info(device_class::HMD, 0, "HMD-1"), now);
        d.set_info(1, info(device_class::CONTROLLER, controller_role::LEFT_HAND, "L"), now);
        d.set_info(2, info(device_class::CONTROLLER, controller_role::RIGHT_HAND, ""), now);
        d.set_info(3, info(device_class::TRACKING_REFERENCE, 0, "LHB"), now);
        d.set_info(4, info(device_class::GENERIC_TRACKER, 0, "VIVE-T"), now);
        assert!(!d.info_needed(0, now + 1));
        assert!(d.info_needed(0, now + DEVICE_INFO_REFRESH_NS));
        // Device 5 is one of ours.
        d.trackers[0].object_id = Some(5);
        let mut bad = raw(6, 0.0);
        bad.matrix[0][0] = f32::NAN;
        let mut invalid = raw(1, 0.0);
        invalid.valid = false;
        d.frame(
            now,
            &[raw(0, 0.5), raw(1, 0.1), raw(2, 0.2), raw(3, 0.0), raw(4, 0.4), raw(5, 9.0), bad],
        );
        d.frame(now, &[invalid]);
        let pushed = hub.pushed.lock().unwrap();
        assert_eq!(pushed.len(), 1, "an empty batch is not sent");
        let b = &pushed[0];
        let names: Vec<_> = b.iter().map(|p| (p.device.as_str(), p.role)).collect();
        assert_eq!(
            names,
            vec![
                ("HMD-1", Role::Head),
                ("L", Role::LeftHand),
                ("device-2", Role::RightHand),
                ("VIVE-T", Role::Tracker)
            ]
        );
        assert!(b.iter().all(|p| p.time_ns == now));
        assert!((b[0].position[0] - 0.5).abs() < 1e-6 && (b[0].position[1] - 1.6).abs() < 1e-6);
        assert!((b[0].orientation[3] - 1.0).abs() < 1e-9);
    }
}
