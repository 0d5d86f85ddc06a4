//! A vrserver stand-in: loads the built SteamVR driver like vrserver does and records what it
//! does, so the driver is tested end to end without SteamVR.
//!
//! [`run`] reads the driver folder (`driver.vrdrivermanifest`, `bin/linux64/driver_<name>.so`,
//! `resources/settings/default.vrsettings`), seeds the fake settings with the defaults and the
//! caller's overrides, registers the scenario's runtime devices (HMD at index 0, then the
//! controllers) as another driver's, loads the library, checks `HmdDriverFactory`, calls
//! `Init`, then `RunFrame` at 90 Hz in real time while serving the devices' raw poses, and
//! `Cleanup`. The fake host interfaces and all `unsafe` are in [`host`].
//!
//! - **Time.** Host `CLOCK_MONOTONIC` ns ([`xrfusion_ipc::host_now_ns`]). Scenario time `s` is
//!   host time `epoch_ns + s·1e9`, so a scenario player feeding the hub with the same epoch
//!   (and the same scenario and seed) shares the clock.
//! - **Frames.** The raw poses are the simulator's true device poses in stage space (the
//!   "HMD driver's raw space"), plus the scenario's runtime noise; metres, right-handed, +Y up.
//! - **Recorded**: devices added with their properties and `Activate` result, settings written,
//!   every `TrackedDevicePoseUpdated` with its host time, `GetPose` answers checked against the
//!   last update, `RunFrame` durations, the driver's log; [`Report`] (JSON).

pub mod host;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use xrfusion_driver::abi::{self, HmdMatrix34, TrackedDevicePose};
use xrfusion_driver::logic::{controller_role, device_class, prop};
use xrfusion_engine::motion::SegmentPoses;
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::Simulation;
use xrfusion_engine::skeleton::joint_sets::TrackerRole;
use xrfusion_engine::stream::DeviceRole;

use host::{HostDevice, HostState, LoadedDriver, Prop};

/// The stand-in's frame rate (vrserver's `RunFrame` follows the display; 90 Hz here).
pub const FRAME_HZ: f64 = 90.0;
/// The universe id the scripted HMD reports (the trackers should copy it).
pub const HMD_UNIVERSE: u64 = 42;

/// What to run.
#[derive(Clone, Debug)]
pub struct Options {
    /// The driver folder (holding `driver.vrdrivermanifest`) or the library itself.
    pub driver: PathBuf,
    pub scenario: PathBuf,
    /// Default: the scenario's seed.
    pub seed: Option<u64>,
    /// Host time of scenario time 0 (default: now + 1 s).
    pub epoch_ns: Option<i64>,
    /// Override the scenario's duration (s); the run ends at this scenario time.
    pub duration_s: Option<f64>,
    /// `(section, key, value)` settings on top of `default.vrsettings` (values parsed as JSON
    /// when they parse, else strings).
    pub settings: Vec<(String, String, String)>,
    /// Echo the driver's log to stderr.
    pub echo_log: bool,
}

/// One recorded pose update (host time of the call; the pose's own time is
/// `host_ns + offset_s`).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct PoseRecord {
    pub index: u32,
    pub host_ns: i64,
    pub offset_s: f64,
    pub p: [f64; 3],
    /// `(w, x, y, z)`.
    pub q: [f64; 4],
    pub v: [f64; 3],
    pub w: [f64; 3],
    pub result: i32,
    pub valid: bool,
    pub connected: bool,
    pub world_from_driver_identity: bool,
}

/// A device the driver added.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DeviceRecord {
    pub index: u32,
    pub serial: String,
    pub class: i32,
    pub activate_result: Option<i32>,
    /// Property id → value.
    pub properties: BTreeMap<u32, Value>,
    /// `GetComponent("IVRDisplayComponent_003")` returned non-NULL.
    pub has_display_component: bool,
    pub debug_response: String,
}

/// What the run saw.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Report {
    pub scenario: String,
    pub seed: u64,
    pub epoch_ns: i64,
    pub duration_s: f64,
    /// `HmdDriverFactory` with other names: (name, non-NULL, code).
    pub factory_other_names: Vec<(String, bool, i32)>,
    pub init_result: i32,
    pub interface_versions: Vec<String>,
    pub interfaces_requested: Vec<String>,
    pub interfaces_refused: Vec<String>,
    pub devices: Vec<DeviceRecord>,
    pub settings_written: Vec<(String, String, String)>,
    pub poses: Vec<PoseRecord>,
    pub bad_pose_updates: u64,
    pub property_errors: u64,
    pub frames: u64,
    pub frames_late: u64,
    pub run_frame_us_p50: f64,
    pub run_frame_us_p99: f64,
    pub run_frame_us_max: f64,
    pub get_pose_checks: u64,
    pub get_pose_mismatches: u64,
    pub should_block_standby: bool,
    pub log: Vec<String>,
}

impl Report {
    /// The pose updates of one device, in order.
    pub fn poses_of(&self, index: u32) -> impl Iterator<Item = &PoseRecord> {
        self.poses.iter().filter(move |p| p.index == index)
    }

    /// A device by serial.
    pub fn device(&self, serial: &str) -> Option<&DeviceRecord> {
        self.devices.iter().find(|d| d.serial == serial)
    }

    /// The tracker role a device reports through `Prop_ControllerType_String`.
    pub fn role_of(&self, d: &DeviceRecord) -> Option<TrackerRole> {
        let ct = d.properties.get(&prop::CONTROLLER_TYPE_STRING)?.as_str()?;
        TrackerRole::ALL.iter().copied().find(|r| r.controller_type() == ct)
    }
}

/// The library and default settings of a driver folder (or a bare library).
pub fn resolve_driver(path: &Path) -> Result<(PathBuf, Value), String> {
    if path.is_file() {
        return Ok((path.to_path_buf(), Value::Null));
    }
    let manifest_path = path.join("driver.vrdrivermanifest");
    let text = std::fs::read_to_string(&manifest_path)
        .map_err(|e| format!("{}: {e}", manifest_path.display()))?;
    let m: Value = serde_json::from_str(&text)
        .map_err(|e| format!("{}: invalid JSON: {e}", manifest_path.display()))?;
    let name = m["name"].as_str().ok_or("the manifest has no name")?;
    let folder = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if folder != name {
        return Err(format!(
            "folder {folder:?} and manifest name {name:?} differ (vrserver: FileNotFound)"
        ));
    }
    let lib = path
        .join(xrfusion_driver::files::BIN_DIR)
        .join(format!("driver_{name}.{}", if cfg!(windows) { "dll" } else { "so" }));
    let settings_path = path.join("resources/settings/default.vrsettings");
    let settings = match std::fs::read_to_string(&settings_path) {
        Ok(t) => serde_json::from_str(&t)
            .map_err(|e| format!("{}: invalid JSON: {e}", settings_path.display()))?,
        Err(_) => Value::Null,
    };
    Ok((lib, settings))
}

fn put_prop(h: &mut HostState, index: usize, id: u32, v: Prop) {
    h.props.insert((index as u64 + 1, id), v);
}

fn string_prop(s: &str) -> Prop {
    let mut b = s.as_bytes().to_vec();
    b.push(0);
    Prop { tag: abi::tag::STRING, bytes: b }
}

fn int_prop(i: i32) -> Prop {
    Prop { tag: abi::tag::INT32, bytes: i.to_ne_bytes().to_vec() }
}

/// `HmdMatrix34_t` of a pose.
pub fn matrix_of(pose: &Isometry3<f64>) -> HmdMatrix34 {
    let r = pose.rotation.to_rotation_matrix();
    let t = pose.translation.vector;
    let mut m = [[0f32; 4]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().take(3).enumerate() {
            *v = r[(i, j)] as f32;
        }
        row[3] = t[i] as f32;
    }
    HmdMatrix34 { m }
}

fn pose_of_record(p: &PoseRecord) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p.p[0], p.p[1], p.p[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(p.q[0], p.q[1], p.q[2], p.q[3])),
    )
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Runs the stand-in; see the crate docs.
pub fn run(opts: &Options) -> Result<Report, String> {
    let mut scenario = Scenario::load(&opts.scenario).map_err(|e| e.to_string())?;
    if let Some(d) = opts.duration_s {
        scenario.duration_s = d;
    }
    let seed = opts.seed.unwrap_or(scenario.seed);
    let sim = Simulation::new(&scenario, seed).map_err(|e| e.to_string())?;
    let epoch = opts.epoch_ns.unwrap_or_else(|| xrfusion_ipc::host_now_ns() + 1_000_000_000);
    let (lib_path, defaults) = resolve_driver(&opts.driver)?;

    // A fresh vrserver: settings, then the other driver's devices.
    let mut st = HostState {
        echo_log: opts.echo_log,
        raw: vec![TrackedDevicePose::default(); abi::MAX_TRACKED_DEVICES],
        ..HostState::default()
    };
    if let Some(obj) = defaults.as_object() {
        for (section, keys) in obj {
            for (k, v) in keys.as_object().into_iter().flatten() {
                st.settings.insert((section.clone(), k.clone()), v.clone());
            }
        }
    }
    for (s, k, v) in &opts.settings {
        let val = serde_json::from_str(v).unwrap_or_else(|_| Value::String(v.clone()));
        st.settings.insert((s.clone(), k.clone()), val);
    }
    for (i, d) in sim.devices.iter().enumerate() {
        let (class, hint) = match d.role {
            DeviceRole::Head => (device_class::HMD, controller_role::INVALID),
            DeviceRole::LeftHand => (device_class::CONTROLLER, controller_role::LEFT_HAND),
            DeviceRole::RightHand => (device_class::CONTROLLER, controller_role::RIGHT_HAND),
            DeviceRole::Tracker => (device_class::GENERIC_TRACKER, controller_role::OPT_OUT),
        };
        let serial = format!("STANDIN-{}", d.name);
        st.devices.push(HostDevice {
            serial: serial.clone(),
            class,
            driver_object: 0,
            activate_result: Some(0),
        });
        put_prop(&mut st, i, prop::DEVICE_CLASS_INT32, int_prop(class));
        put_prop(&mut st, i, prop::CONTROLLER_ROLE_HINT_INT32, int_prop(hint));
        put_prop(&mut st, i, prop::SERIAL_NUMBER_STRING, string_prop(&serial));
        put_prop(&mut st, i, prop::TRACKING_SYSTEM_NAME_STRING, string_prop("standin"));
        if class == device_class::HMD {
            put_prop(
                &mut st,
                i,
                prop::CURRENT_UNIVERSE_ID_UINT64,
                Prop { tag: abi::tag::UINT64, bytes: HMD_UNIVERSE.to_ne_bytes().to_vec() },
            );
        }
    }
    let scripted = sim.devices.len();
    host::reset_host(st);

    let drv = LoadedDriver::load(&lib_path)?;
    let mut factory_other_names = Vec::new();
    for name in [
        c"IServerTrackedDeviceProvider_003",
        c"IServerTrackedDeviceProvider_005",
        c"IVRWatchdogProvider_001",
        c"ITrackedDeviceServerDriver_005",
    ] {
        let a = drv.ask(name);
        factory_other_names.push((name.to_string_lossy().into_owned(), a.non_null, a.code));
    }
    let init_result = drv.init();
    let interface_versions = drv.interface_versions();

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x0053_5441_4e44_494e);
    let pos_noise =
        Normal::new(0.0, sim.runtime_position_noise_m.max(0.0)).map_err(|e| e.to_string())?;
    let rot_noise =
        Normal::new(0.0, sim.runtime_rotation_noise_rad.max(0.0)).map_err(|e| e.to_string())?;
    let period_ns = (1e9 / FRAME_HZ) as i64;
    let start = xrfusion_ipc::host_now_ns();
    let mut frame_us = Vec::new();
    let (mut frames, mut late, mut checks, mut mismatches) = (0u64, 0u64, 0u64, 0u64);
    let mut k: i64 = 0;
    if init_result == abi::init_error::NONE {
        loop {
            let due = start + k * period_ns;
            let now = xrfusion_ipc::host_now_ns();
            if due > now {
                std::thread::sleep(Duration::from_nanos((due - now) as u64));
            } else if now - due > period_ns {
                late += 1;
                k = (now - start) / period_ns;
            }
            k += 1;
            let now = xrfusion_ipc::host_now_ns();
            let t_s = (now - epoch) as f64 * 1e-9;
            if t_s > sim.duration_s {
                break;
            }
            // The raw poses vrserver would have now: the scripted devices from the truth, the
            // driver's own from their last update.
            let mut raw = vec![TrackedDevicePose::default(); abi::MAX_TRACKED_DEVICES];
            for (i, d) in sim.devices.iter().enumerate() {
                let in_range = (0.0..=sim.duration_s).contains(&t_s);
                let truth = sim.device_truth(d, t_s.clamp(0.0, sim.duration_s));
                let noise = Isometry3::from_parts(
                    Translation3::new(
                        pos_noise.sample(&mut rng),
                        pos_noise.sample(&mut rng),
                        pos_noise.sample(&mut rng),
                    ),
                    UnitQuaternion::from_scaled_axis(Vector3::new(
                        rot_noise.sample(&mut rng),
                        rot_noise.sample(&mut rng),
                        rot_noise.sample(&mut rng),
                    )),
                );
                raw[i] = TrackedDevicePose {
                    device_to_absolute_tracking: matrix_of(&(truth * noise)),
                    velocity: Default::default(),
                    angular_velocity: Default::default(),
                    tracking_result: if in_range { 200 } else { 1 },
                    pose_is_valid: in_range,
                    device_is_connected: true,
                };
            }
            let drivers: Vec<(usize, usize)> = host::with_host(|h| {
                let n = h.devices.len();
                for (i, slot) in raw.iter_mut().enumerate().take(n).skip(scripted) {
                    if let Some(u) = h.poses.iter().rev().find(|p| p.index as usize == i) {
                        let rec = record(u);
                        *slot = TrackedDevicePose {
                            device_to_absolute_tracking: matrix_of(&pose_of_record(&rec)),
                            velocity: Default::default(),
                            angular_velocity: Default::default(),
                            tracking_result: u.pose.result,
                            pose_is_valid: u.pose.pose_is_valid,
                            device_is_connected: u.pose.device_is_connected,
                        };
                    } else {
                        slot.device_is_connected = true;
                    }
                }
                h.raw = raw;
                h.devices
                    .iter()
                    .enumerate()
                    .skip(scripted)
                    .map(|(i, d)| (i, d.driver_object))
                    .collect()
            });
            let t0 = std::time::Instant::now();
            drv.run_frame();
            frame_us.push(t0.elapsed().as_secs_f64() * 1e6);
            frames += 1;
            // GetPose must answer what the frame just sent.
            if let Some(&(i, obj)) = drivers.first() {
                let got = host::device_get_pose(obj);
                let last = host::with_host(|h| {
                    h.poses.iter().rev().find(|p| p.index as usize == i).map(|p| p.pose)
                });
                if let Some(last) = last {
                    checks += 1;
                    if got != last {
                        mismatches += 1;
                    }
                }
            }
        }
    }
    let should_block_standby = drv.should_block_standby();
    drv.enter_and_leave_standby();
    let objects: Vec<usize> = host::with_host(|h| {
        h.devices.iter().map(|d| d.driver_object).filter(|&o| o != 0).collect()
    });
    let answers: Vec<(bool, String)> =
        objects.iter().map(|&o| host::device_component_and_debug(o)).collect();
    for &o in &objects {
        host::device_deactivate(o);
    }
    drv.cleanup();
    drop(drv);
    let h = host::take_host();

    let mut devices = Vec::new();
    let mut ai = answers.into_iter();
    for (i, d) in h.devices.iter().enumerate().filter(|(_, d)| d.driver_object != 0) {
        let properties = h
            .props
            .iter()
            .filter(|((c, _), _)| *c == i as u64 + 1)
            .map(|((_, id), v)| (*id, v.to_json()))
            .collect();
        let (has_display_component, debug_response) = ai.next().unwrap_or_default();
        devices.push(DeviceRecord {
            index: i as u32,
            serial: d.serial.clone(),
            class: d.class,
            activate_result: d.activate_result,
            properties,
            has_display_component,
            debug_response,
        });
    }
    Ok(Report {
        scenario: scenario.name.clone(),
        seed,
        epoch_ns: epoch,
        duration_s: sim.duration_s,
        factory_other_names,
        init_result,
        interface_versions,
        interfaces_requested: h.interfaces_requested.clone(),
        interfaces_refused: h.interfaces_refused.clone(),
        devices,
        settings_written: h.settings_written.clone(),
        poses: h.poses.iter().map(record).collect(),
        bad_pose_updates: h.bad_pose_updates,
        property_errors: h.property_errors,
        frames,
        frames_late: late,
        run_frame_us_p50: percentile(&mut frame_us.clone(), 0.5),
        run_frame_us_p99: percentile(&mut frame_us.clone(), 0.99),
        run_frame_us_max: frame_us.iter().copied().fold(0.0, f64::max),
        get_pose_checks: checks,
        get_pose_mismatches: mismatches,
        should_block_standby,
        log: h.log.clone(),
    })
}

fn record(u: &host::PoseUpdate) -> PoseRecord {
    let p = &u.pose;
    let id = abi::HmdQuaternion::IDENTITY;
    PoseRecord {
        index: u.index,
        host_ns: u.host_ns,
        offset_s: p.pose_time_offset,
        p: p.vec_position,
        q: [p.q_rotation.w, p.q_rotation.x, p.q_rotation.y, p.q_rotation.z],
        v: p.vec_velocity,
        w: p.vec_angular_velocity,
        result: p.result,
        valid: p.pose_is_valid,
        connected: p.device_is_connected,
        world_from_driver_identity: p.q_world_from_driver_rotation == id
            && p.vec_world_from_driver_translation == [0.0; 3]
            && p.q_driver_from_head_rotation == id
            && p.vec_driver_from_head_translation == [0.0; 3],
    }
}

/// Position and rotation errors of one role's valid poses against the truth.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct RoleErrors {
    pub samples: usize,
    pub position_mean_m: f64,
    pub position_median_m: f64,
    pub position_p95_m: f64,
    pub rotation_mean_rad: f64,
    pub rotation_median_rad: f64,
    /// The sums, to pool roles.
    pub position_sum_m: f64,
    pub rotation_sum_rad: f64,
}

impl RoleErrors {
    pub fn from_samples(mut pos: Vec<f64>, mut rot: Vec<f64>) -> RoleErrors {
        let n = pos.len();
        if n == 0 || rot.len() != n {
            return RoleErrors::default();
        }
        let (ps, rs) = (pos.iter().sum::<f64>(), rot.iter().sum::<f64>());
        RoleErrors {
            samples: n,
            position_mean_m: ps / n as f64,
            position_median_m: percentile(&mut pos, 0.5),
            position_p95_m: percentile(&mut pos, 0.95),
            rotation_mean_rad: rs / n as f64,
            rotation_median_rad: percentile(&mut rot, 0.5),
            position_sum_m: ps,
            rotation_sum_rad: rs,
        }
    }
}

/// The error of a tracker pose of `role` true at scenario time `t_s`, against the simulator's
/// segment (position, and rotation of the XR body-joint frame).
pub fn tracker_error(
    sim: &Simulation,
    role: TrackerRole,
    t_s: f64,
    pose: &Isometry3<f64>,
    scratch: &mut SegmentPoses,
) -> (f64, f64) {
    sim.motion.all_segment_poses(t_s, scratch);
    let truth = scratch[role.segment()];
    let truth_rot = truth.rotation * xrfusion_engine::skeleton::segment_from_xr_body_joint();
    (
        (pose.translation.vector - truth.translation.vector).norm(),
        truth_rot.angle_to(&pose.rotation),
    )
}

/// Per role, the errors of the valid poses whose own time (`host_ns + offset`) falls in
/// `[from_s, to_s)` scenario seconds.
pub fn role_errors(
    report: &Report,
    sim: &Simulation,
    from_s: f64,
    to_s: f64,
) -> BTreeMap<String, RoleErrors> {
    let mut scratch = SegmentPoses::new();
    let mut out = BTreeMap::new();
    for d in &report.devices {
        let Some(role) = report.role_of(d) else { continue };
        let (mut pos, mut rot) = (Vec::new(), Vec::new());
        for p in report.poses_of(d.index).filter(|p| p.valid && p.connected) {
            let t = (p.host_ns - report.epoch_ns) as f64 * 1e-9 + p.offset_s;
            if !(from_s..to_s).contains(&t) {
                continue;
            }
            let (e, r) = tracker_error(sim, role, t, &pose_of_record(p), &mut scratch);
            pos.push(e);
            rot.push(r);
        }
        out.insert(
            xrfusion_driver::logic::role_key(role).to_string(),
            RoleErrors::from_samples(pos, rot),
        );
    }
    out
}

/// The hub configuration for playing `sim`'s external systems: one loopback VMC source per
/// system (on `ports[i]`, or a free port), the runtime directory `dir/hub`, a calibration store
/// in `dir/store` written every second, and only the external streams registered up front
/// (the native ones arrive from the driver, named by SteamVR's serials).
pub fn scenario_hub_config(
    sim: &Simulation,
    dir: &Path,
    ports: Option<&[u16]>,
) -> xrfusion_hub::HubConfig {
    let mut cfg = xrfusion_hub::HubConfig::for_simulation(sim, dir.join("hub"), None);
    cfg.store = Some(dir.join("store"));
    cfg.store_period_s = 1.0;
    for (c, p) in cfg.sources.iter_mut().zip(ports.unwrap_or(&[])) {
        c.port = *p;
    }
    cfg
}
