//! The runtime's state and validation, in safe Rust: handles, the session state machine, the
//! frame loop, actions and input, spaces and their poses. The FFI module ([`crate::abi`])
//! decodes the C structs, calls these methods, and encodes the answers; everything that can be
//! wrong about a call (a stale handle, a call out of order, a bad path) is decided here.
//!
//! Results: `Ok(code)` carries a success code (`SUCCESS` or a qualified one such as
//! `SESSION_NOT_FOCUSED`, `FRAME_DISCARDED`, `EVENT_UNAVAILABLE`); `Err(code)` an error code.
//! One process-wide [`Runtime`] sits behind a mutex ([`with`]); `xrWaitFrame` sleeps with the lock
//! released ([`wait_frame`]).

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, LazyLock, Mutex};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use openxr_sys as xr;
use xrfusion_engine::sim::native_body::NativeBodySim;
use xrfusion_engine::skeleton::joint_sets::{locate_body, JointSet, JointSourceRef};
use xrfusion_engine::skeleton::{HandJoint, Side, HAND_JOINT_COUNT};
use xrfusion_engine::stream::DeviceRole;

use crate::config::Config;
use crate::paths::{self, Source};
use crate::report::Report;
use crate::truth::{load_scenario, Truth};

pub type XrResult<T> = Result<T, xr::Result>;

/// The system id the mock hands out (one HMD).
pub const SYSTEM_ID: u64 = 1;
pub const SYSTEM_NAME: &str = "xrfusion mock HMD";
pub const RUNTIME_NAME: &str = "xrfusion mock runtime";
pub const VENDOR_ID: u32 = 0x0F05;
/// Recommended per-eye image size (small, so lavapipe renders quickly) and the maximum.
pub const RECOMMENDED_WIDTH: u32 = 640;
pub const RECOMMENDED_HEIGHT: u32 = 720;
pub const MAX_IMAGE_SIZE: u32 = 2048;
pub const MAX_LAYERS: u32 = 16;
/// Images per swapchain.
pub const SWAPCHAIN_IMAGES: usize = 3;
/// Distance between the eyes, metres.
pub const IPD_M: f64 = 0.063;
/// Half field of view of each eye, radians (45°).
pub const HALF_FOV_RAD: f32 = std::f32::consts::FRAC_PI_4;
/// The aim pose relative to the grip pose: 5 cm forward along grip -Z.
pub const AIM_FROM_GRIP_FORWARD_M: f64 = 0.05;
/// Half size of the stage bounds rectangle, metres.
pub const STAGE_HALF_EXTENT_M: f32 = 2.0;

/// Vulkan formats offered for colour and depth swapchains (hello_xr's order of preference first).
pub const VULKAN_FORMATS: [i64; 6] = [50, 43, 44, 37, 126, 124];

/// An instance extension the mock offers, with its spec version.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Extension {
    pub name: &'static str,
    pub version: u32,
}

pub const EXT_VULKAN: &str = "XR_KHR_vulkan_enable";
pub const EXT_VULKAN2: &str = "XR_KHR_vulkan_enable2";
pub const EXT_HEADLESS: &str = "XR_MND_headless";
pub const EXT_TIMESPEC: &str = "XR_KHR_convert_timespec_time";
pub const EXT_HAND: &str = "XR_EXT_hand_tracking";
pub const EXT_FB_BODY: &str = "XR_FB_body_tracking";
pub const EXT_META_BODY: &str = "XR_META_body_tracking_full_body";
pub const EXT_HTC_BODY: &str = "XR_HTC_body_tracking";
pub const EXT_BD_BODY: &str = "XR_BD_body_tracking";
/// `XR_BODY_JOINT_SET_FULL_BODY_META` = 1000274000 (openxr-sys 0.13.1 names it `FULL_BODY_M`, a
/// generator bug).
pub const FULL_BODY_META: xr::BodyJointSetFB = xr::BodyJointSetFB::FULL_BODY_M;
/// Joints of `XR_BODY_JOINT_SET_BODY_WITHOUT_ARM_BD`: the first 16 of the full BD set.
pub const BD_WITHOUT_ARM_COUNT: usize = 16;
/// The `skeletonGenerationId` of every HTC body (the mock's body never changes size).
pub const HTC_SKELETON_GENERATION: u32 = 1;

/// The instance extensions offered under `config` (hand tracking only when asked for).
pub fn offered_extensions(config: &Config) -> Vec<Extension> {
    let mut v = vec![
        Extension { name: EXT_VULKAN, version: 8 },
        Extension { name: EXT_VULKAN2, version: 2 },
        Extension { name: EXT_HEADLESS, version: 2 },
        Extension { name: EXT_TIMESPEC, version: 1 },
    ];
    if config.native_hand_tracking {
        v.push(Extension { name: EXT_HAND, version: 4 });
    }
    let b = config.native_bodies;
    for (on, name) in
        [(b.fb, EXT_FB_BODY), (b.meta, EXT_META_BODY), (b.htc, EXT_HTC_BODY), (b.bd, EXT_BD_BODY)]
    {
        if on {
            v.push(Extension { name, version: 1 });
        }
    }
    v
}

/// What the app enabled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Enabled {
    pub vulkan: bool,
    pub vulkan2: bool,
    pub headless: bool,
    pub timespec: bool,
    pub hand_tracking: bool,
    pub fb_body: bool,
    pub meta_body: bool,
    pub htc_body: bool,
    pub bd_body: bool,
}

/// The decoded `XrInstanceCreateInfo`.
#[derive(Clone, Debug, PartialEq)]
pub struct InstanceInfo {
    pub application_name: String,
    pub api_version: xr::Version,
    pub extensions: Vec<String>,
}

/// A queued event.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Event {
    SessionState { session: u64, state: xr::SessionState, time: i64 },
    InteractionProfileChanged { session: u64 },
}

/// The graphics a session was created with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Graphics {
    Headless,
    /// Raw Vulkan handles from `XrGraphicsBindingVulkanKHR`.
    Vulkan {
        instance: u64,
        physical_device: u64,
        device: u64,
        queue_family: u32,
        queue_index: u32,
    },
}

/// What the runtime needs to create a swapchain's images.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SwapchainParams {
    pub create_flags: u64,
    pub usage_flags: u64,
    pub format: i64,
    pub sample_count: u32,
    pub width: u32,
    pub height: u32,
    pub face_count: u32,
    pub array_size: u32,
    pub mip_count: u32,
}

/// Creates and destroys swapchain images on the app's graphics device (Vulkan in the FFI module;
/// a fake in the unit tests).
pub trait ImageAllocator: Send + std::fmt::Debug {
    fn create(&mut self, params: &SwapchainParams, count: usize) -> XrResult<Vec<u64>>;
    fn destroy(&mut self, images: &[u64]);
}

/// A composition layer as `xrEndFrame` received it.
#[derive(Clone, Debug, PartialEq)]
pub enum Layer {
    Projection {
        space: u64,
        views: Vec<SubImage>,
    },
    Quad {
        space: u64,
        image: SubImage,
    },
    /// A layer struct type the mock does not support.
    Unsupported(i32),
}

/// `XrSwapchainSubImage`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SubImage {
    pub swapchain: u64,
    pub x: i32,
    pub y: i32,
    pub width: i32,
    pub height: i32,
    pub array_index: u32,
}

/// A located space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Location {
    /// `XrSpaceLocationFlags` (0 when not locatable).
    pub flags: u64,
    pub pose: Isometry3<f64>,
    /// Linear and angular velocity in the base space, if locatable.
    pub velocity: Option<(Vector3<f64>, Vector3<f64>)>,
}

const LOCATED: u64 = 0b1111; // ORIENTATION_VALID | POSITION_VALID | ORIENTATION_TRACKED | POSITION_TRACKED

/// One view of `xrLocateViews`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewOut {
    pub pose: Isometry3<f64>,
    pub fov: xr::Fovf,
}

/// The answer of `xrWaitFrame`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameTiming {
    pub predicted_display_time: i64,
    pub predicted_display_period: i64,
    pub should_render: bool,
}

/// One joint of `xrLocateHandJointsEXT`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandJointOut {
    pub flags: u64,
    pub pose: Isometry3<f64>,
    pub radius: f64,
    pub linear_velocity: Vector3<f64>,
    pub angular_velocity: Vector3<f64>,
}

#[derive(Debug)]
struct Instance {
    enabled: Enabled,
    config: Config,
    truth: Arc<Truth>,
    stage_from_local: Isometry3<f64>,
    events: VecDeque<Event>,
    paths: Vec<String>,
    path_ids: HashMap<String, u64>,
    graphics_requirements_called: bool,
    vulkan_physical_device: Option<u64>,
    vulkan_instance: Option<u64>,
    /// Suggested bindings per interaction profile: (action, binding path string).
    bindings: HashMap<String, Vec<(u64, String)>>,
    any_attached: bool,
}

#[derive(Debug, Default)]
struct FrameLoop {
    pending_waits: u32,
    begun: bool,
    next_wake_ns: i64,
    last_predicted_ns: i64,
    frames: u64,
    stop_queued: bool,
}

#[derive(Debug)]
struct Session {
    instance: u64,
    graphics: Graphics,
    allocator: Option<Box<dyn ImageAllocator>>,
    state: xr::SessionState,
    running: bool,
    exit_requested: bool,
    frame: FrameLoop,
    attached: Option<Vec<u64>>,
    profile: Option<String>,
    /// Action sets active at the last successful `xrSyncActions` while focused, with their
    /// subaction path filter (0 = all).
    synced: Vec<(u64, u64)>,
}

#[derive(Clone, Copy, Debug)]
enum SpaceKind {
    Reference(xr::ReferenceSpaceType),
    Action { action: u64, subaction: u64 },
}

#[derive(Debug)]
struct Space {
    session: u64,
    kind: SpaceKind,
    offset: Isometry3<f64>,
}

#[derive(Debug)]
struct ActionSet {
    instance: u64,
    name: String,
    localized: String,
    attached: bool,
}

#[derive(Debug)]
struct Action {
    set: u64,
    name: String,
    localized: String,
    ty: xr::ActionType,
    subactions: Vec<u64>,
}

#[derive(Debug)]
struct Swapchain {
    session: u64,
    params: SwapchainParams,
    images: Vec<u64>,
    next: usize,
    /// Acquired images, oldest first, with whether they were waited on.
    acquired: VecDeque<(usize, bool)>,
    released_once: bool,
}

#[derive(Debug)]
struct HandTracker {
    session: u64,
    side: Side,
}

/// The body tracking extension a native body tracker belongs to (its handle type).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyExt {
    /// XR_FB_body_tracking, either joint set (XR_META_body_tracking_full_body's included).
    Fb,
    Htc,
    Bd,
}

/// A native body tracker: its joint set (the first `count` joints of `set`) and the simulated
/// estimator's state.
#[derive(Debug)]
struct BodyTracker {
    session: u64,
    ext: BodyExt,
    set: JointSet,
    count: usize,
    estimator: NativeBodySim,
}

/// One joint of a located native body (`pose` in the query's base space).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyJointOut {
    pub flags: u64,
    pub pose: Isometry3<f64>,
}

/// All runtime state.
#[derive(Debug, Default)]
pub struct Runtime {
    next_handle: u64,
    instances: HashMap<u64, Instance>,
    sessions: HashMap<u64, Session>,
    spaces: HashMap<u64, Space>,
    action_sets: HashMap<u64, ActionSet>,
    actions: HashMap<u64, Action>,
    swapchains: HashMap<u64, Swapchain>,
    hand_trackers: HashMap<u64, HandTracker>,
    body_trackers: HashMap<u64, BodyTracker>,
    /// Counters since the library was loaded.
    pub report: Report,
}

static RUNTIME: LazyLock<Mutex<Runtime>> = LazyLock::new(|| Mutex::new(Runtime::default()));

/// Runs `f` on the process-wide runtime (a poisoned lock is recovered: every method leaves the
/// state consistent before it can panic).
pub fn with<R>(f: impl FnOnce(&mut Runtime) -> R) -> R {
    let mut g = RUNTIME.lock().unwrap_or_else(|p| p.into_inner());
    f(&mut g)
}

/// Host CLOCK_MONOTONIC nanoseconds (the `XrTime` base).
pub fn now_ns() -> i64 {
    xrfusion_ipc::host_now_ns()
}

/// `xrWaitFrame`: reserves the next frame slot under the lock, sleeps until it without the
/// lock, then finishes the frame state.
pub fn wait_frame(session: u64) -> XrResult<FrameTiming> {
    let wake = with(|rt| rt.wait_frame_reserve(session))?;
    let now = now_ns();
    if wake > now {
        std::thread::sleep(std::time::Duration::from_nanos((wake - now) as u64));
    }
    with(|rt| rt.wait_frame_finish(session, wake))
}

fn period_ns(config: &Config) -> i64 {
    (1e9 / config.rate_hz).round() as i64
}

fn state_name(s: xr::SessionState) -> String {
    format!("{s:?}")
}

fn unit_quat(q: xr::Quaternionf) -> XrResult<UnitQuaternion<f64>> {
    let v = nalgebra::Quaternion::new(q.w as f64, q.x as f64, q.y as f64, q.z as f64);
    let n = v.norm();
    if !n.is_finite() || (n - 1.0).abs() > 0.01 {
        return Err(xr::Result::ERROR_POSE_INVALID);
    }
    Ok(UnitQuaternion::from_quaternion(v))
}

/// `XrPosef` to an isometry; `ERROR_POSE_INVALID` for a non-unit quaternion or a non-finite position.
pub fn pose_from_xr(p: &xr::Posef) -> XrResult<Isometry3<f64>> {
    let r = unit_quat(p.orientation)?;
    let t = Vector3::new(p.position.x as f64, p.position.y as f64, p.position.z as f64);
    if !t.iter().all(|x| x.is_finite()) {
        return Err(xr::Result::ERROR_POSE_INVALID);
    }
    Ok(Isometry3::from_parts(Translation3::from(t), r))
}

/// An isometry to `XrPosef`.
pub fn pose_to_xr(p: &Isometry3<f64>) -> xr::Posef {
    let q = p.rotation.coords;
    let t = p.translation.vector;
    xr::Posef {
        orientation: xr::Quaternionf { x: q.x as f32, y: q.y as f32, z: q.z as f32, w: q.w as f32 },
        position: xr::Vector3f { x: t.x as f32, y: t.y as f32, z: t.z as f32 },
    }
}

impl Runtime {
    fn handle(&mut self) -> u64 {
        self.next_handle += 1;
        // Distinctive values, never 0, so a stale or foreign number is unlikely to be valid.
        0x5800_0000_0000 + self.next_handle * 0x10
    }

    fn inst(&self, h: u64) -> XrResult<&Instance> {
        self.instances.get(&h).ok_or(xr::Result::ERROR_HANDLE_INVALID)
    }
    fn inst_mut(&mut self, h: u64) -> XrResult<&mut Instance> {
        self.instances.get_mut(&h).ok_or(xr::Result::ERROR_HANDLE_INVALID)
    }
    fn sess(&self, h: u64) -> XrResult<&Session> {
        self.sessions.get(&h).ok_or(xr::Result::ERROR_HANDLE_INVALID)
    }
    fn sess_mut(&mut self, h: u64) -> XrResult<&mut Session> {
        self.sessions.get_mut(&h).ok_or(xr::Result::ERROR_HANDLE_INVALID)
    }

    /// Whether `instance` is a live instance handle.
    pub fn instance_valid(&self, instance: u64) -> bool {
        self.instances.contains_key(&instance)
    }

    /// The extensions `instance` enabled.
    pub fn enabled(&self, instance: u64) -> XrResult<Enabled> {
        Ok(self.inst(instance)?.enabled)
    }

    /// The instance a session belongs to.
    pub fn session_instance(&self, session: u64) -> XrResult<u64> {
        Ok(self.sess(session)?.instance)
    }

    // ---- instance and system ------------------------------------------------------------

    /// `xrCreateInstance`.
    pub fn create_instance(&mut self, info: &InstanceInfo, config: Config) -> XrResult<u64> {
        if info.api_version.major() != 1 || info.api_version.minor() > 1 {
            return Err(xr::Result::ERROR_API_VERSION_UNSUPPORTED);
        }
        if info.application_name.is_empty() {
            return Err(xr::Result::ERROR_NAME_INVALID);
        }
        let offered = offered_extensions(&config);
        let mut enabled = Enabled::default();
        for e in &info.extensions {
            if !offered.iter().any(|o| o.name == e) {
                return Err(xr::Result::ERROR_EXTENSION_NOT_PRESENT);
            }
            match e.as_str() {
                EXT_VULKAN => enabled.vulkan = true,
                EXT_VULKAN2 => enabled.vulkan2 = true,
                EXT_HEADLESS => enabled.headless = true,
                EXT_TIMESPEC => enabled.timespec = true,
                EXT_HAND => enabled.hand_tracking = true,
                EXT_FB_BODY => enabled.fb_body = true,
                EXT_META_BODY => enabled.meta_body = true,
                EXT_HTC_BODY => enabled.htc_body = true,
                EXT_BD_BODY => enabled.bd_body = true,
                _ => {}
            }
        }
        let scenario = load_scenario(config.scenario.as_deref()).map_err(|e| {
            self.report.config_errors.push(e.clone());
            eprintln!("xrfusion mock runtime: {e}");
            xr::Result::ERROR_RUNTIME_FAILURE
        })?;
        let epoch = config.epoch_ns.unwrap_or_else(now_ns);
        let truth = Truth::new(&scenario, config.seed, epoch)
            .map(|t| t.with_finger_curl(config.finger_curl))
            .map_err(|e| {
                self.report.config_errors.push(e.clone());
                eprintln!("xrfusion mock runtime: {e}");
                xr::Result::ERROR_RUNTIME_FAILURE
            })?;
        // LOCAL: gravity aligned at the head's pose at scenario time 0, with the head's heading.
        let head0 = truth
            .device_pose(DeviceRole::Head, epoch)
            .unwrap_or_else(|| Isometry3::translation(0.0, 1.6, 0.0));
        let fwd = head0.rotation * -Vector3::z();
        let yaw = (-fwd.x).atan2(-fwd.z);
        let stage_from_local = Isometry3::from_parts(
            head0.translation,
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw),
        );
        self.report.enabled_extensions = info.extensions.clone();
        let h = self.handle();
        self.instances.insert(
            h,
            Instance {
                enabled,
                config,
                truth: Arc::new(truth),
                stage_from_local,
                events: VecDeque::new(),
                paths: Vec::new(),
                path_ids: HashMap::new(),
                graphics_requirements_called: false,
                vulkan_physical_device: None,
                vulkan_instance: None,
                bindings: HashMap::new(),
                any_attached: false,
            },
        );
        Ok(h)
    }

    /// `xrDestroyInstance`: destroys every child and writes the report if configured.
    pub fn destroy_instance(&mut self, instance: u64) -> XrResult<()> {
        let inst = self.instances.remove(&instance).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        let sessions: Vec<u64> =
            self.sessions.iter().filter(|(_, s)| s.instance == instance).map(|(h, _)| *h).collect();
        for s in sessions {
            self.destroy_session_inner(s);
        }
        let sets: Vec<u64> = self
            .action_sets
            .iter()
            .filter(|(_, s)| s.instance == instance)
            .map(|(h, _)| *h)
            .collect();
        for s in sets {
            self.action_sets.remove(&s);
            self.actions.retain(|_, a| a.set != s);
        }
        if let Some(path) = &inst.config.report {
            if let Err(e) = self.report.write(path) {
                eprintln!("xrfusion mock runtime: cannot write the report {}: {e}", path.display());
            }
        }
        Ok(())
    }

    /// The config an instance was created with.
    pub fn config(&self, instance: u64) -> XrResult<Config> {
        Ok(self.inst(instance)?.config.clone())
    }

    /// The truth an instance plays.
    pub fn truth(&self, instance: u64) -> XrResult<Arc<Truth>> {
        Ok(self.inst(instance)?.truth.clone())
    }

    /// `xrGetSystem`.
    pub fn get_system(&self, instance: u64, form_factor: xr::FormFactor) -> XrResult<u64> {
        self.inst(instance)?;
        match form_factor {
            xr::FormFactor::HEAD_MOUNTED_DISPLAY => Ok(SYSTEM_ID),
            xr::FormFactor::HANDHELD_DISPLAY => Err(xr::Result::ERROR_FORM_FACTOR_UNSUPPORTED),
            _ => Err(xr::Result::ERROR_VALIDATION_FAILURE),
        }
    }

    /// Checks an instance and a system id.
    pub fn check_system(&self, instance: u64, system: u64) -> XrResult<()> {
        self.inst(instance)?;
        if system != SYSTEM_ID {
            return Err(xr::Result::ERROR_SYSTEM_INVALID);
        }
        Ok(())
    }

    /// `xrEnumerateViewConfigurations`.
    pub fn view_configurations(
        &self,
        instance: u64,
        system: u64,
    ) -> XrResult<Vec<xr::ViewConfigurationType>> {
        self.check_system(instance, system)?;
        Ok(vec![xr::ViewConfigurationType::PRIMARY_STEREO])
    }

    /// Checks a view configuration type for `xrGetViewConfigurationProperties` and friends.
    pub fn check_view_configuration(
        &self,
        instance: u64,
        system: u64,
        ty: xr::ViewConfigurationType,
    ) -> XrResult<()> {
        self.check_system(instance, system)?;
        match ty {
            xr::ViewConfigurationType::PRIMARY_STEREO => Ok(()),
            xr::ViewConfigurationType::PRIMARY_MONO
            | xr::ViewConfigurationType::PRIMARY_STEREO_WITH_FOVEATED_INSET
            | xr::ViewConfigurationType::SECONDARY_MONO_FIRST_PERSON_OBSERVER_MSFT => {
                Err(xr::Result::ERROR_VIEW_CONFIGURATION_TYPE_UNSUPPORTED)
            }
            _ => Err(xr::Result::ERROR_VALIDATION_FAILURE),
        }
    }

    /// `xrEnumerateEnvironmentBlendModes`.
    pub fn blend_modes(
        &self,
        instance: u64,
        system: u64,
        ty: xr::ViewConfigurationType,
    ) -> XrResult<Vec<xr::EnvironmentBlendMode>> {
        self.check_view_configuration(instance, system, ty)?;
        Ok(vec![xr::EnvironmentBlendMode::OPAQUE])
    }

    /// Whether the system supports body tracking of `ext` (XrSystemBodyTrackingProperties
    /// FB/HTC/BD): when the app enabled it.
    pub fn supports_body_tracking(&self, instance: u64, ext: BodyExt) -> XrResult<bool> {
        let e = self.inst(instance)?.enabled;
        Ok(match ext {
            BodyExt::Fb => e.fb_body,
            BodyExt::Htc => e.htc_body,
            BodyExt::Bd => e.bd_body,
        })
    }

    /// Whether the system supports META's full body (XrSystemPropertiesBodyTrackingFullBodyMETA).
    pub fn supports_full_body_tracking(&self, instance: u64) -> XrResult<bool> {
        let e = self.inst(instance)?.enabled;
        Ok(e.fb_body && e.meta_body)
    }

    /// Whether the system supports hand tracking (XrSystemHandTrackingPropertiesEXT).
    pub fn supports_hand_tracking(&self, instance: u64) -> XrResult<bool> {
        Ok(self.inst(instance)?.enabled.hand_tracking)
    }

    // ---- Vulkan bookkeeping ---------------------------------------------------------------

    /// `xrGetVulkanGraphicsRequirements(2)KHR`: (min, max) Vulkan API versions.
    pub fn vulkan_requirements(
        &mut self,
        instance: u64,
        system: u64,
    ) -> XrResult<(xr::Version, xr::Version)> {
        self.check_system(instance, system)?;
        let inst = self.inst_mut(instance)?;
        if !(inst.enabled.vulkan || inst.enabled.vulkan2) {
            return Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED);
        }
        inst.graphics_requirements_called = true;
        Ok((xr::Version::new(1, 0, 0), xr::Version::new(1, 3, 0)))
    }

    /// Remembers the physical device `xrGetVulkanGraphicsDevice(2)KHR` returned.
    pub fn note_vulkan_physical_device(&mut self, instance: u64, device: u64) -> XrResult<()> {
        self.inst_mut(instance)?.vulkan_physical_device = Some(device);
        Ok(())
    }

    /// Remembers the app's VkInstance (from `xrCreateVulkanInstanceKHR` or a device query).
    pub fn note_vulkan_instance(&mut self, instance: u64, vk_instance: u64) -> XrResult<()> {
        self.inst_mut(instance)?.vulkan_instance = Some(vk_instance);
        Ok(())
    }

    /// The app's VkInstance, if known.
    pub fn vulkan_instance(&self, instance: u64) -> XrResult<Option<u64>> {
        Ok(self.inst(instance)?.vulkan_instance)
    }

    /// The physical device handed out, if any.
    pub fn vulkan_physical_device(&self, instance: u64) -> XrResult<Option<u64>> {
        Ok(self.inst(instance)?.vulkan_physical_device)
    }

    // ---- paths ----------------------------------------------------------------------------

    /// `xrStringToPath`.
    pub fn string_to_path(&mut self, instance: u64, s: &str) -> XrResult<u64> {
        let inst = self.inst_mut(instance)?;
        if !paths::well_formed(s) {
            return Err(xr::Result::ERROR_PATH_FORMAT_INVALID);
        }
        Ok(intern(inst, s))
    }

    /// `xrPathToString`.
    pub fn path_to_string(&self, instance: u64, path: u64) -> XrResult<String> {
        path_str(self.inst(instance)?, path).map(str::to_string)
    }

    // ---- events ---------------------------------------------------------------------------

    /// `xrPollEvent`.
    pub fn poll_event(&mut self, instance: u64) -> XrResult<Option<Event>> {
        Ok(self.inst_mut(instance)?.events.pop_front())
    }

    fn set_state(&mut self, session: u64, state: xr::SessionState) {
        let Some(s) = self.sessions.get_mut(&session) else { return };
        s.state = state;
        let inst = s.instance;
        self.report.session_states.push(state_name(state));
        if let Some(i) = self.instances.get_mut(&inst) {
            i.events.push_back(Event::SessionState { session, state, time: now_ns() });
        }
    }

    // ---- sessions -------------------------------------------------------------------------

    /// `xrCreateSession`. `binding` is the decoded graphics binding (`None`: none chained);
    /// `allocator` creates the images for a Vulkan session.
    pub fn create_session(
        &mut self,
        instance: u64,
        system: u64,
        binding: Option<Graphics>,
        allocator: Option<Box<dyn ImageAllocator>>,
    ) -> XrResult<u64> {
        self.check_system(instance, system)?;
        let inst = self.inst(instance)?;
        let graphics = match binding {
            None if inst.enabled.headless => Graphics::Headless,
            None => return Err(xr::Result::ERROR_GRAPHICS_DEVICE_INVALID),
            Some(Graphics::Headless) => Graphics::Headless,
            Some(g @ Graphics::Vulkan { instance: vi, physical_device, device, .. }) => {
                if !(inst.enabled.vulkan || inst.enabled.vulkan2) {
                    return Err(xr::Result::ERROR_VALIDATION_FAILURE);
                }
                if !inst.graphics_requirements_called {
                    return Err(xr::Result::ERROR_GRAPHICS_REQUIREMENTS_CALL_MISSING);
                }
                if vi == 0 || physical_device == 0 || device == 0 {
                    return Err(xr::Result::ERROR_GRAPHICS_DEVICE_INVALID);
                }
                if inst.vulkan_physical_device.is_some_and(|p| p != physical_device) {
                    return Err(xr::Result::ERROR_GRAPHICS_DEVICE_INVALID);
                }
                g
            }
        };
        if self.sessions.values().any(|s| s.instance == instance) {
            return Err(xr::Result::ERROR_LIMIT_REACHED);
        }
        let h = self.handle();
        self.sessions.insert(
            h,
            Session {
                instance,
                graphics,
                allocator,
                state: xr::SessionState::UNKNOWN,
                running: false,
                exit_requested: false,
                frame: FrameLoop::default(),
                attached: None,
                profile: None,
                synced: Vec::new(),
            },
        );
        self.set_state(h, xr::SessionState::IDLE);
        self.set_state(h, xr::SessionState::READY);
        Ok(h)
    }

    /// The graphics of a session.
    pub fn session_graphics(&self, session: u64) -> XrResult<Graphics> {
        Ok(self.sess(session)?.graphics)
    }

    /// The session's current state (the last one queued).
    pub fn session_state(&self, session: u64) -> XrResult<xr::SessionState> {
        Ok(self.sess(session)?.state)
    }

    fn destroy_session_inner(&mut self, session: u64) {
        let Some(mut s) = self.sessions.remove(&session) else { return };
        let chains: Vec<u64> =
            self.swapchains.iter().filter(|(_, c)| c.session == session).map(|(h, _)| *h).collect();
        for c in chains {
            if let Some(sc) = self.swapchains.remove(&c) {
                if let Some(a) = s.allocator.as_mut() {
                    a.destroy(&sc.images);
                }
            }
        }
        self.spaces.retain(|_, sp| sp.session != session);
        self.hand_trackers.retain(|_, t| t.session != session);
        self.body_trackers.retain(|_, t| t.session != session);
    }

    /// `xrDestroySession`.
    pub fn destroy_session(&mut self, session: u64) -> XrResult<()> {
        self.sess(session)?;
        self.destroy_session_inner(session);
        Ok(())
    }

    /// `xrBeginSession`.
    pub fn begin_session(&mut self, session: u64, view: xr::ViewConfigurationType) -> XrResult<()> {
        let s = self.sess(session)?;
        if s.running {
            return Err(xr::Result::ERROR_SESSION_RUNNING);
        }
        if s.state != xr::SessionState::READY {
            return Err(xr::Result::ERROR_SESSION_NOT_READY);
        }
        let headless = s.graphics == Graphics::Headless;
        if !headless {
            let inst = s.instance;
            self.check_view_configuration(inst, SYSTEM_ID, view)?;
        }
        let s = self.sess_mut(session)?;
        s.running = true;
        s.frame = FrameLoop::default();
        if headless {
            self.set_state(session, xr::SessionState::SYNCHRONIZED);
            self.set_state(session, xr::SessionState::VISIBLE);
            self.set_state(session, xr::SessionState::FOCUSED);
        }
        Ok(())
    }

    /// Walks a running session down to STOPPING.
    fn stop(&mut self, session: u64) {
        loop {
            let Ok(s) = self.sess(session) else { return };
            let next = match s.state {
                xr::SessionState::FOCUSED => xr::SessionState::VISIBLE,
                xr::SessionState::VISIBLE => xr::SessionState::SYNCHRONIZED,
                xr::SessionState::SYNCHRONIZED | xr::SessionState::READY => {
                    xr::SessionState::STOPPING
                }
                _ => return,
            };
            self.set_state(session, next);
            if next == xr::SessionState::STOPPING {
                return;
            }
        }
    }

    /// `xrRequestExitSession`.
    pub fn request_exit_session(&mut self, session: u64) -> XrResult<()> {
        let s = self.sess_mut(session)?;
        if !s.running {
            return Err(xr::Result::ERROR_SESSION_NOT_RUNNING);
        }
        s.exit_requested = true;
        self.stop(session);
        Ok(())
    }

    /// `xrEndSession`.
    pub fn end_session(&mut self, session: u64) -> XrResult<()> {
        let s = self.sess(session)?;
        if !s.running {
            return Err(xr::Result::ERROR_SESSION_NOT_RUNNING);
        }
        if s.state != xr::SessionState::STOPPING {
            return Err(xr::Result::ERROR_SESSION_NOT_STOPPING);
        }
        let exit = s.exit_requested;
        let s = self.sess_mut(session)?;
        s.running = false;
        s.synced.clear();
        self.set_state(session, xr::SessionState::IDLE);
        if exit {
            self.set_state(session, xr::SessionState::EXITING);
        }
        Ok(())
    }

    // ---- frames ---------------------------------------------------------------------------

    fn wait_frame_reserve(&mut self, session: u64) -> XrResult<i64> {
        let s = self.sess(session)?;
        if !s.running {
            return Err(xr::Result::ERROR_SESSION_NOT_RUNNING);
        }
        let period = period_ns(&self.inst(s.instance)?.config);
        let s = self.sess_mut(session)?;
        let now = now_ns();
        let wake = if s.frame.next_wake_ns == 0 { now } else { s.frame.next_wake_ns.max(now) };
        s.frame.next_wake_ns = wake + period;
        Ok(wake)
    }

    fn wait_frame_finish(&mut self, session: u64, wake: i64) -> XrResult<FrameTiming> {
        let s = self.sess(session)?;
        if !s.running {
            return Err(xr::Result::ERROR_SESSION_NOT_RUNNING);
        }
        let period = period_ns(&self.inst(s.instance)?.config);
        if s.state == xr::SessionState::READY {
            self.set_state(session, xr::SessionState::SYNCHRONIZED);
            self.set_state(session, xr::SessionState::VISIBLE);
            self.set_state(session, xr::SessionState::FOCUSED);
        }
        let s = self.sess_mut(session)?;
        let mut predicted = wake + period;
        if predicted <= s.frame.last_predicted_ns {
            predicted = s.frame.last_predicted_ns + 1;
        }
        s.frame.last_predicted_ns = predicted;
        s.frame.pending_waits += 1;
        let visible = matches!(s.state, xr::SessionState::VISIBLE | xr::SessionState::FOCUSED);
        Ok(FrameTiming {
            predicted_display_time: predicted,
            predicted_display_period: period,
            should_render: visible && s.graphics != Graphics::Headless,
        })
    }

    /// `xrBeginFrame`: `FRAME_DISCARDED` when the previous frame was begun but not ended.
    pub fn begin_frame(&mut self, session: u64) -> XrResult<xr::Result> {
        let s = self.sess_mut(session)?;
        if !s.running {
            return Err(xr::Result::ERROR_SESSION_NOT_RUNNING);
        }
        if s.frame.pending_waits == 0 {
            return Err(xr::Result::ERROR_CALL_ORDER_INVALID);
        }
        s.frame.pending_waits -= 1;
        let discarded = s.frame.begun;
        s.frame.begun = true;
        Ok(if discarded { xr::Result::FRAME_DISCARDED } else { xr::Result::SUCCESS })
    }

    fn check_sub_image(&self, session: u64, im: &SubImage) -> XrResult<()> {
        let sc = self.swapchains.get(&im.swapchain).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        if sc.session != session {
            return Err(xr::Result::ERROR_HANDLE_INVALID);
        }
        if !sc.released_once {
            return Err(xr::Result::ERROR_LAYER_INVALID);
        }
        let (w, h) = (sc.params.width as i64, sc.params.height as i64);
        let (x, y, rw, rh) = (im.x as i64, im.y as i64, im.width as i64, im.height as i64);
        if x < 0 || y < 0 || rw <= 0 || rh <= 0 || x + rw > w || y + rh > h {
            return Err(xr::Result::ERROR_SWAPCHAIN_RECT_INVALID);
        }
        if im.array_index >= sc.params.array_size {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        Ok(())
    }

    fn check_space_of(&self, session: u64, space: u64) -> XrResult<()> {
        match self.spaces.get(&space) {
            Some(sp) if sp.session == session => Ok(()),
            _ => Err(xr::Result::ERROR_HANDLE_INVALID),
        }
    }

    /// `xrEndFrame`.
    pub fn end_frame(
        &mut self,
        session: u64,
        display_time: i64,
        blend: xr::EnvironmentBlendMode,
        layers: &[Layer],
    ) -> XrResult<()> {
        let s = self.sess(session)?;
        if !s.running {
            return Err(xr::Result::ERROR_SESSION_NOT_RUNNING);
        }
        if !s.frame.begun {
            return Err(xr::Result::ERROR_CALL_ORDER_INVALID);
        }
        if display_time <= 0 {
            return Err(xr::Result::ERROR_TIME_INVALID);
        }
        match blend {
            xr::EnvironmentBlendMode::OPAQUE => {}
            xr::EnvironmentBlendMode::ADDITIVE | xr::EnvironmentBlendMode::ALPHA_BLEND => {
                return Err(xr::Result::ERROR_ENVIRONMENT_BLEND_MODE_UNSUPPORTED)
            }
            _ => return Err(xr::Result::ERROR_VALIDATION_FAILURE),
        }
        if layers.len() > MAX_LAYERS as usize {
            return Err(xr::Result::ERROR_LAYER_LIMIT_EXCEEDED);
        }
        for l in layers {
            match l {
                Layer::Projection { space, views } => {
                    self.check_space_of(session, *space)?;
                    if views.len() != 2 {
                        return Err(xr::Result::ERROR_VALIDATION_FAILURE);
                    }
                    for v in views {
                        self.check_sub_image(session, v)?;
                    }
                }
                Layer::Quad { space, image } => {
                    self.check_space_of(session, *space)?;
                    self.check_sub_image(session, image)?;
                }
                Layer::Unsupported(_) => return Err(xr::Result::ERROR_LAYER_INVALID),
            }
        }
        let inst = s.instance;
        let exit_after = self.inst(inst)?.config.exit_after_frames;
        let s = self.sess_mut(session)?;
        s.frame.begun = false;
        s.frame.frames += 1;
        let frames = s.frame.frames;
        let stop = exit_after.is_some_and(|n| frames >= n) && !s.frame.stop_queued;
        if stop {
            s.frame.stop_queued = true;
            s.exit_requested = true;
        }
        self.report.frames += 1;
        if !layers.is_empty() {
            self.report.frames_with_layers += 1;
        }
        if stop {
            self.stop(session);
        }
        Ok(())
    }

    /// Frames ended in a session.
    pub fn frames(&self, session: u64) -> XrResult<u64> {
        Ok(self.sess(session)?.frame.frames)
    }

    // ---- swapchains -----------------------------------------------------------------------

    /// `xrEnumerateSwapchainFormats` (none for a headless session).
    pub fn swapchain_formats(&self, session: u64) -> XrResult<Vec<i64>> {
        Ok(match self.sess(session)?.graphics {
            Graphics::Headless => Vec::new(),
            Graphics::Vulkan { .. } => VULKAN_FORMATS.to_vec(),
        })
    }

    /// `xrCreateSwapchain`.
    pub fn create_swapchain(&mut self, session: u64, p: &SwapchainParams) -> XrResult<u64> {
        let formats = self.swapchain_formats(session)?;
        if !formats.contains(&p.format) {
            return Err(xr::Result::ERROR_SWAPCHAIN_FORMAT_UNSUPPORTED);
        }
        if p.width == 0 || p.height == 0 || p.array_size == 0 || p.mip_count == 0 {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        if p.face_count != 1 && p.face_count != 6 {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        if p.sample_count != 1 {
            return Err(xr::Result::ERROR_FEATURE_UNSUPPORTED);
        }
        if p.width > MAX_IMAGE_SIZE || p.height > MAX_IMAGE_SIZE {
            return Err(xr::Result::ERROR_SIZE_INSUFFICIENT);
        }
        const KNOWN_USAGE: u64 = 0xff;
        if p.usage_flags & !KNOWN_USAGE != 0 {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        let s = self.sess_mut(session)?;
        let alloc = s.allocator.as_mut().ok_or(xr::Result::ERROR_RUNTIME_FAILURE)?;
        let images = alloc.create(p, SWAPCHAIN_IMAGES)?;
        let h = self.handle();
        self.swapchains.insert(
            h,
            Swapchain {
                session,
                params: *p,
                images,
                next: 0,
                acquired: VecDeque::new(),
                released_once: false,
            },
        );
        Ok(h)
    }

    /// `xrDestroySwapchain`.
    pub fn destroy_swapchain(&mut self, swapchain: u64) -> XrResult<()> {
        let sc = self.swapchains.remove(&swapchain).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        if let Some(a) = self.sessions.get_mut(&sc.session).and_then(|s| s.allocator.as_mut()) {
            a.destroy(&sc.images);
        }
        Ok(())
    }

    /// The images of a swapchain and its session's graphics.
    pub fn swapchain_images(&self, swapchain: u64) -> XrResult<(Vec<u64>, Graphics)> {
        let sc = self.swapchains.get(&swapchain).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        Ok((sc.images.clone(), self.sess(sc.session)?.graphics))
    }

    /// `xrAcquireSwapchainImage`.
    pub fn acquire_image(&mut self, swapchain: u64) -> XrResult<u32> {
        let sc = self.swapchains.get_mut(&swapchain).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        if sc.acquired.len() >= sc.images.len() {
            return Err(xr::Result::ERROR_CALL_ORDER_INVALID);
        }
        let i = sc.next;
        sc.next = (sc.next + 1) % sc.images.len();
        sc.acquired.push_back((i, false));
        Ok(i as u32)
    }

    /// `xrWaitSwapchainImage` (never times out: the mock has no compositor holding images).
    pub fn wait_image(&mut self, swapchain: u64, timeout_ns: i64) -> XrResult<()> {
        let sc = self.swapchains.get_mut(&swapchain).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        let _ = timeout_ns;
        match sc.acquired.iter_mut().find(|(_, w)| !*w) {
            Some(e) => {
                e.1 = true;
                Ok(())
            }
            None => Err(xr::Result::ERROR_CALL_ORDER_INVALID),
        }
    }

    /// `xrReleaseSwapchainImage`: the oldest acquired image, which must have been waited on.
    pub fn release_image(&mut self, swapchain: u64) -> XrResult<()> {
        let sc = self.swapchains.get_mut(&swapchain).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        match sc.acquired.front() {
            Some((_, true)) => {
                sc.acquired.pop_front();
                sc.released_once = true;
                self.report.images_released += 1;
                Ok(())
            }
            _ => Err(xr::Result::ERROR_CALL_ORDER_INVALID),
        }
    }

    // ---- spaces ---------------------------------------------------------------------------

    /// `xrEnumerateReferenceSpaces`.
    pub fn reference_spaces(&self, session: u64) -> XrResult<Vec<xr::ReferenceSpaceType>> {
        self.sess(session)?;
        Ok(vec![
            xr::ReferenceSpaceType::VIEW,
            xr::ReferenceSpaceType::LOCAL,
            xr::ReferenceSpaceType::STAGE,
        ])
    }

    /// `xrCreateReferenceSpace`.
    pub fn create_reference_space(
        &mut self,
        session: u64,
        ty: xr::ReferenceSpaceType,
        pose: &xr::Posef,
    ) -> XrResult<u64> {
        self.sess(session)?;
        match ty {
            xr::ReferenceSpaceType::VIEW
            | xr::ReferenceSpaceType::LOCAL
            | xr::ReferenceSpaceType::STAGE => {}
            _ => return Err(xr::Result::ERROR_REFERENCE_SPACE_UNSUPPORTED),
        }
        let offset = pose_from_xr(pose)?;
        let h = self.handle();
        self.spaces.insert(h, Space { session, kind: SpaceKind::Reference(ty), offset });
        Ok(h)
    }

    /// `xrGetReferenceSpaceBoundsRect`: STAGE has a 4 m x 4 m rectangle, the others none.
    pub fn reference_space_bounds(
        &self,
        session: u64,
        ty: xr::ReferenceSpaceType,
    ) -> XrResult<Option<(f32, f32)>> {
        self.sess(session)?;
        match ty {
            xr::ReferenceSpaceType::STAGE => {
                Ok(Some((2.0 * STAGE_HALF_EXTENT_M, 2.0 * STAGE_HALF_EXTENT_M)))
            }
            xr::ReferenceSpaceType::VIEW | xr::ReferenceSpaceType::LOCAL => Ok(None),
            _ => Err(xr::Result::ERROR_REFERENCE_SPACE_UNSUPPORTED),
        }
    }

    /// `xrCreateActionSpace`.
    pub fn create_action_space(
        &mut self,
        session: u64,
        action: u64,
        subaction: u64,
        pose: &xr::Posef,
    ) -> XrResult<u64> {
        let s = self.sess(session)?;
        let a = self.actions.get(&action).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        let set = self.action_sets.get(&a.set).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        if set.instance != s.instance {
            return Err(xr::Result::ERROR_HANDLE_INVALID);
        }
        if a.ty != xr::ActionType::POSE_INPUT {
            return Err(xr::Result::ERROR_ACTION_TYPE_MISMATCH);
        }
        if subaction != 0 && !a.subactions.contains(&subaction) {
            return Err(xr::Result::ERROR_PATH_UNSUPPORTED);
        }
        let offset = pose_from_xr(pose)?;
        let h = self.handle();
        self.spaces
            .insert(h, Space { session, kind: SpaceKind::Action { action, subaction }, offset });
        Ok(h)
    }

    /// `xrDestroySpace`.
    pub fn destroy_space(&mut self, space: u64) -> XrResult<()> {
        self.spaces.remove(&space).map(|_| ()).ok_or(xr::Result::ERROR_HANDLE_INVALID)
    }

    fn head(truth: &Truth, t: i64) -> Isometry3<f64> {
        truth
            .device_pose(DeviceRole::Head, t)
            .unwrap_or_else(|| Isometry3::translation(0.0, 1.6, 0.0))
    }

    /// `stage_from_grip` or `stage_from_aim` of a hand's controller.
    fn controller(truth: &Truth, side: Side, source: Source, t: i64) -> Option<Isometry3<f64>> {
        let role = match side {
            Side::Left => DeviceRole::LeftHand,
            Side::Right => DeviceRole::RightHand,
        };
        let grip = truth.device_pose(role, t)?;
        Some(match source {
            Source::Aim => grip * Isometry3::translation(0.0, 0.0, -AIM_FROM_GRIP_FORWARD_M),
            _ => grip,
        })
    }

    /// The bound pose source of an action space: (side, grip or aim), if its action is active.
    fn action_space_source(
        &self,
        session: u64,
        action: u64,
        subaction: u64,
    ) -> Option<(Side, Source)> {
        let s = self.sessions.get(&session)?;
        let inst = self.instances.get(&s.instance)?;
        if !self.action_active(s, action, subaction) {
            return None;
        }
        let profile = s.profile.as_ref()?;
        let sub = if subaction == 0 { None } else { path_str(inst, subaction).ok() };
        inst.bindings.get(profile)?.iter().find_map(|(a, b)| {
            if *a != action {
                return None;
            }
            let top = paths::top_level_of(b)?;
            if sub.is_some_and(|s| s != top) {
                return None;
            }
            let side = match top {
                "/user/hand/left" => Side::Left,
                "/user/hand/right" => Side::Right,
                _ => return None,
            };
            match paths::source_of(b) {
                src @ (Source::Grip | Source::Aim) => Some((side, src)),
                _ => None,
            }
        })
    }

    /// `stage_from_space` at `t`, `None` if not locatable.
    fn stage_from_space(&self, space: u64, t: i64) -> XrResult<Option<Isometry3<f64>>> {
        let sp = self.spaces.get(&space).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        let s = self.sess(sp.session)?;
        let inst = self.inst(s.instance)?;
        let base = match sp.kind {
            SpaceKind::Reference(xr::ReferenceSpaceType::VIEW) => Some(Self::head(&inst.truth, t)),
            SpaceKind::Reference(xr::ReferenceSpaceType::LOCAL) => Some(inst.stage_from_local),
            SpaceKind::Reference(_) => Some(Isometry3::identity()),
            SpaceKind::Action { action, subaction } => self
                .action_space_source(sp.session, action, subaction)
                .and_then(|(side, src)| Self::controller(&inst.truth, side, src, t)),
        };
        Ok(base.map(|b| b * sp.offset))
    }

    /// `xrLocateSpace`: `space` in `base` at `time`, with velocities by central differences.
    pub fn locate_space(&self, space: u64, base: u64, time: i64) -> XrResult<Location> {
        let a = self.spaces.get(&space).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        let b = self.spaces.get(&base).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        if a.session != b.session {
            return Err(xr::Result::ERROR_HANDLE_INVALID);
        }
        if time <= 0 {
            return Err(xr::Result::ERROR_TIME_INVALID);
        }
        let at = |t: i64| -> XrResult<Option<Isometry3<f64>>> {
            Ok(match (self.stage_from_space(space, t)?, self.stage_from_space(base, t)?) {
                (Some(s), Some(b)) => Some(b.inverse() * s),
                _ => None,
            })
        };
        let Some(pose) = at(time)? else {
            return Ok(Location { flags: 0, pose: Isometry3::identity(), velocity: None });
        };
        const H: i64 = 1_000_000;
        let velocity = match (at(time - H)?, at(time + H)?) {
            (Some(p0), Some(p1)) => Some(velocity_between(&p0, &p1, 2e-3)),
            _ => None,
        };
        Ok(Location { flags: LOCATED, pose, velocity })
    }

    /// `xrLocateViews`: (view state flags, views).
    pub fn locate_views(
        &self,
        session: u64,
        view: xr::ViewConfigurationType,
        time: i64,
        space: u64,
    ) -> XrResult<(u64, Vec<ViewOut>)> {
        let s = self.sess(session)?;
        self.check_view_configuration(s.instance, SYSTEM_ID, view)?;
        self.check_space_of(session, space)?;
        if time <= 0 {
            return Err(xr::Result::ERROR_TIME_INVALID);
        }
        let inst = self.inst(s.instance)?;
        let Some(stage_from_base) = self.stage_from_space(space, time)? else {
            return Ok((0, vec![ViewOut { pose: Isometry3::identity(), fov: fov() }; 2]));
        };
        let head = stage_from_base.inverse() * Self::head(&inst.truth, time);
        let views = [-0.5, 0.5]
            .iter()
            .map(|sgn| ViewOut {
                pose: head * Isometry3::translation(sgn * IPD_M, 0.0, 0.0),
                fov: fov(),
            })
            .collect();
        Ok((LOCATED, views))
    }

    // ---- actions --------------------------------------------------------------------------

    /// `xrCreateActionSet`.
    pub fn create_action_set(
        &mut self,
        instance: u64,
        name: &str,
        localized: &str,
        _priority: u32,
    ) -> XrResult<u64> {
        self.inst(instance)?;
        if !paths::valid_name(name) {
            return Err(xr::Result::ERROR_PATH_FORMAT_INVALID);
        }
        if localized.is_empty() {
            return Err(xr::Result::ERROR_LOCALIZED_NAME_INVALID);
        }
        for s in self.action_sets.values().filter(|s| s.instance == instance) {
            if s.name == name {
                return Err(xr::Result::ERROR_NAME_DUPLICATED);
            }
            if s.localized == localized {
                return Err(xr::Result::ERROR_LOCALIZED_NAME_DUPLICATED);
            }
        }
        let h = self.handle();
        self.action_sets.insert(
            h,
            ActionSet { instance, name: name.into(), localized: localized.into(), attached: false },
        );
        Ok(h)
    }

    /// `xrDestroyActionSet` (its actions go with it).
    pub fn destroy_action_set(&mut self, set: u64) -> XrResult<()> {
        self.action_sets.remove(&set).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        self.actions.retain(|_, a| a.set != set);
        Ok(())
    }

    /// `xrCreateAction`.
    pub fn create_action(
        &mut self,
        set: u64,
        name: &str,
        ty: xr::ActionType,
        subactions: &[u64],
        localized: &str,
    ) -> XrResult<u64> {
        let s = self.action_sets.get(&set).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        if s.attached {
            return Err(xr::Result::ERROR_ACTIONSETS_ALREADY_ATTACHED);
        }
        match ty {
            xr::ActionType::BOOLEAN_INPUT
            | xr::ActionType::FLOAT_INPUT
            | xr::ActionType::VECTOR2F_INPUT
            | xr::ActionType::POSE_INPUT
            | xr::ActionType::VIBRATION_OUTPUT => {}
            _ => return Err(xr::Result::ERROR_VALIDATION_FAILURE),
        }
        if !paths::valid_name(name) {
            return Err(xr::Result::ERROR_PATH_FORMAT_INVALID);
        }
        if localized.is_empty() {
            return Err(xr::Result::ERROR_LOCALIZED_NAME_INVALID);
        }
        for a in self.actions.values().filter(|a| a.set == set) {
            if a.name == name {
                return Err(xr::Result::ERROR_NAME_DUPLICATED);
            }
            if a.localized == localized {
                return Err(xr::Result::ERROR_LOCALIZED_NAME_DUPLICATED);
            }
        }
        let inst = self.inst(s.instance)?;
        for (i, p) in subactions.iter().enumerate() {
            let ps = path_str(inst, *p)?;
            if !paths::TOP_LEVEL.contains(&ps) || subactions[..i].contains(p) {
                return Err(xr::Result::ERROR_PATH_UNSUPPORTED);
            }
        }
        let h = self.handle();
        self.actions.insert(
            h,
            Action {
                set,
                name: name.into(),
                localized: localized.into(),
                ty,
                subactions: subactions.to_vec(),
            },
        );
        Ok(h)
    }

    /// `xrDestroyAction`.
    pub fn destroy_action(&mut self, action: u64) -> XrResult<()> {
        self.actions.remove(&action).map(|_| ()).ok_or(xr::Result::ERROR_HANDLE_INVALID)
    }

    /// `xrSuggestInteractionProfileBindings`.
    pub fn suggest_bindings(
        &mut self,
        instance: u64,
        profile: u64,
        bindings: &[(u64, u64)],
    ) -> XrResult<()> {
        let inst = self.inst(instance)?;
        let profile = path_str(inst, profile)?.to_string();
        if !paths::known_profile(&profile) {
            return Err(xr::Result::ERROR_PATH_UNSUPPORTED);
        }
        if inst.any_attached {
            return Err(xr::Result::ERROR_ACTIONSETS_ALREADY_ATTACHED);
        }
        if bindings.is_empty() {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        let mut list = Vec::new();
        for (action, path) in bindings {
            let a = self.actions.get(action).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
            let set = self.action_sets.get(&a.set).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
            if set.instance != instance {
                return Err(xr::Result::ERROR_HANDLE_INVALID);
            }
            let b = path_str(inst, *path)?;
            if !paths::valid_binding(&profile, b) {
                return Err(xr::Result::ERROR_PATH_UNSUPPORTED);
            }
            list.push((*action, b.to_string()));
        }
        self.inst_mut(instance)?.bindings.insert(profile, list);
        Ok(())
    }

    /// `xrAttachSessionActionSets`.
    pub fn attach_action_sets(&mut self, session: u64, sets: &[u64]) -> XrResult<()> {
        let s = self.sess(session)?;
        if s.attached.is_some() {
            return Err(xr::Result::ERROR_ACTIONSETS_ALREADY_ATTACHED);
        }
        if sets.is_empty() {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        let instance = s.instance;
        for h in sets {
            match self.action_sets.get(h) {
                Some(set) if set.instance == instance => {}
                _ => return Err(xr::Result::ERROR_HANDLE_INVALID),
            }
        }
        for h in sets {
            if let Some(set) = self.action_sets.get_mut(h) {
                set.attached = true;
            }
        }
        let inst = self.instances.get_mut(&instance).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        inst.any_attached = true;
        // The current interaction profile: the first of the mock's preferred profiles with
        // bindings for an attached action.
        let actions = &self.actions;
        let profile = paths::PROFILES
            .iter()
            .find(|p| {
                inst.bindings.get(**p).is_some_and(|l| {
                    l.iter().any(|(a, _)| actions.get(a).is_some_and(|a| sets.contains(&a.set)))
                })
            })
            .map(|p| p.to_string());
        if let Some(p) = &profile {
            intern(inst, p);
        }
        let changed = profile.is_some();
        if changed {
            inst.events.push_back(Event::InteractionProfileChanged { session });
        }
        let s = self.sess_mut(session)?;
        s.attached = Some(sets.to_vec());
        s.profile = profile;
        Ok(())
    }

    /// `xrGetCurrentInteractionProfile`: the profile path, or 0 (`XR_NULL_PATH`).
    pub fn current_interaction_profile(&self, session: u64, top: u64) -> XrResult<u64> {
        let s = self.sess(session)?;
        let inst = self.inst(s.instance)?;
        let t = path_str(inst, top)?;
        if !paths::TOP_LEVEL.contains(&t) {
            return Err(xr::Result::ERROR_PATH_UNSUPPORTED);
        }
        if s.attached.is_none() {
            return Err(xr::Result::ERROR_ACTIONSET_NOT_ATTACHED);
        }
        Ok(match (&s.profile, t.starts_with("/user/hand/")) {
            (Some(p), true) => inst.path_ids.get(p.as_str()).copied().unwrap_or(0),
            _ => 0,
        })
    }

    /// `xrSyncActions`: `SESSION_NOT_FOCUSED` (and every action inactive) unless focused.
    pub fn sync_actions(&mut self, session: u64, active: &[(u64, u64)]) -> XrResult<xr::Result> {
        let s = self.sess(session)?;
        let inst = self.inst(s.instance)?;
        let attached = s.attached.as_deref().unwrap_or(&[]);
        for (set, sub) in active {
            if !self.action_sets.contains_key(set) {
                return Err(xr::Result::ERROR_HANDLE_INVALID);
            }
            if !attached.contains(set) {
                return Err(xr::Result::ERROR_ACTIONSET_NOT_ATTACHED);
            }
            if *sub != 0 && !paths::TOP_LEVEL.contains(&path_str(inst, *sub)?) {
                return Err(xr::Result::ERROR_PATH_UNSUPPORTED);
            }
        }
        let focused = s.state == xr::SessionState::FOCUSED;
        let s = self.sess_mut(session)?;
        if focused {
            s.synced = active.to_vec();
            Ok(xr::Result::SUCCESS)
        } else {
            s.synced.clear();
            Ok(xr::Result::SESSION_NOT_FOCUSED)
        }
    }

    fn action_active(&self, s: &Session, action: u64, subaction: u64) -> bool {
        let Some(a) = self.actions.get(&action) else { return false };
        if s.state != xr::SessionState::FOCUSED {
            return false;
        }
        let synced = s
            .synced
            .iter()
            .any(|(set, sub)| *set == a.set && (*sub == 0 || subaction == 0 || *sub == subaction));
        synced && !self.bound_sources(s, action, subaction).is_empty()
    }

    /// Binding path strings of `action` in the session's current profile, filtered by `subaction`.
    fn bound_sources(&self, s: &Session, action: u64, subaction: u64) -> Vec<String> {
        let Some(inst) = self.instances.get(&s.instance) else { return Vec::new() };
        let Some(profile) = &s.profile else { return Vec::new() };
        let sub = if subaction == 0 { None } else { path_str(inst, subaction).ok() };
        inst.bindings
            .get(profile)
            .map(|l| {
                l.iter()
                    .filter(|(a, b)| {
                        *a == action && (sub.is_none() || paths::top_level_of(b) == sub)
                    })
                    .map(|(_, b)| b.clone())
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Validates an action state query; returns whether the action is active.
    pub fn action_state(
        &self,
        session: u64,
        action: u64,
        subaction: u64,
        expected: xr::ActionType,
    ) -> XrResult<bool> {
        let s = self.sess(session)?;
        let a = self.actions.get(&action).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        if !s.attached.as_deref().unwrap_or(&[]).contains(&a.set) {
            return Err(xr::Result::ERROR_ACTIONSET_NOT_ATTACHED);
        }
        if a.ty != expected {
            return Err(xr::Result::ERROR_ACTION_TYPE_MISMATCH);
        }
        if subaction != 0 && !a.subactions.contains(&subaction) {
            return Err(xr::Result::ERROR_PATH_UNSUPPORTED);
        }
        Ok(self.action_active(s, action, subaction))
    }

    /// `xrApplyHapticFeedback` / `xrStopHapticFeedback`.
    pub fn haptic(&self, session: u64, action: u64, subaction: u64) -> XrResult<xr::Result> {
        let focused = self.sess(session)?.state == xr::SessionState::FOCUSED;
        self.action_state(session, action, subaction, xr::ActionType::VIBRATION_OUTPUT)?;
        Ok(if focused { xr::Result::SUCCESS } else { xr::Result::SESSION_NOT_FOCUSED })
    }

    /// `xrEnumerateBoundSourcesForAction`: path ids of the action's bindings.
    pub fn enumerate_bound_sources(&mut self, session: u64, action: u64) -> XrResult<Vec<u64>> {
        let s = self.sess(session)?;
        let a = self.actions.get(&action).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        if !s.attached.as_deref().unwrap_or(&[]).contains(&a.set) {
            return Err(xr::Result::ERROR_ACTIONSET_NOT_ATTACHED);
        }
        let sources = self.bound_sources(s, action, 0);
        let instance = s.instance;
        let inst = self.inst_mut(instance)?;
        Ok(sources.iter().map(|b| intern(inst, b)).collect())
    }

    /// `xrGetInputSourceLocalizedName`.
    pub fn localized_source_name(&self, session: u64, source: u64, which: u64) -> XrResult<String> {
        let s = self.sess(session)?;
        let inst = self.inst(s.instance)?;
        let path = path_str(inst, source)?;
        if which == 0 || which & !0b111 != 0 {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        if s.attached.is_none() {
            return Err(xr::Result::ERROR_ACTIONSET_NOT_ATTACHED);
        }
        let mut parts = Vec::new();
        if which & 1 != 0 {
            parts.push(
                if path.starts_with("/user/hand/left") {
                    "Left Hand"
                } else if path.starts_with("/user/hand/right") {
                    "Right Hand"
                } else {
                    "Head"
                }
                .to_string(),
            );
        }
        if which & 2 != 0 {
            parts.push(match s.profile.as_deref() {
                Some(paths::TOUCH) => "Oculus Touch Controller".into(),
                Some(paths::SIMPLE) => "Simple Controller".into(),
                Some(p) => p.rsplit('/').next().unwrap_or(p).replace('_', " "),
                None => "Controller".into(),
            });
        }
        if which & 4 != 0 {
            let comp: Vec<&str> = path.split('/').skip(5).collect();
            parts.push(comp.join(" "));
        }
        Ok(parts.join(" "))
    }

    // ---- time -----------------------------------------------------------------------------

    /// `xrConvertTimespecTimeToTimeKHR`: CLOCK_MONOTONIC seconds and nanoseconds to `XrTime`.
    pub fn timespec_to_time(&self, instance: u64, sec: i64, nsec: i64) -> XrResult<i64> {
        if !self.inst(instance)?.enabled.timespec {
            return Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED);
        }
        if !(0..1_000_000_000).contains(&nsec) {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        let t = sec.checked_mul(1_000_000_000).and_then(|s| s.checked_add(nsec));
        match t {
            Some(t) if t > 0 => Ok(t),
            _ => Err(xr::Result::ERROR_TIME_INVALID),
        }
    }

    /// `xrConvertTimeToTimespecTimeKHR`.
    pub fn time_to_timespec(&self, instance: u64, time: i64) -> XrResult<(i64, i64)> {
        if !self.inst(instance)?.enabled.timespec {
            return Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED);
        }
        if time <= 0 {
            return Err(xr::Result::ERROR_TIME_INVALID);
        }
        Ok((time / 1_000_000_000, time % 1_000_000_000))
    }

    // ---- hand tracking --------------------------------------------------------------------

    /// `xrCreateHandTrackerEXT`.
    pub fn create_hand_tracker(
        &mut self,
        session: u64,
        hand: xr::HandEXT,
        joint_set: xr::HandJointSetEXT,
    ) -> XrResult<u64> {
        let s = self.sess(session)?;
        if !self.inst(s.instance)?.enabled.hand_tracking {
            return Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED);
        }
        let side = match hand {
            xr::HandEXT::LEFT => Side::Left,
            xr::HandEXT::RIGHT => Side::Right,
            _ => return Err(xr::Result::ERROR_VALIDATION_FAILURE),
        };
        if joint_set != xr::HandJointSetEXT::DEFAULT {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        let h = self.handle();
        self.hand_trackers.insert(h, HandTracker { session, side });
        Ok(h)
    }

    /// `xrDestroyHandTrackerEXT`.
    pub fn destroy_hand_tracker(&mut self, tracker: u64) -> XrResult<()> {
        self.hand_trackers.remove(&tracker).map(|_| ()).ok_or(xr::Result::ERROR_HANDLE_INVALID)
    }

    /// `xrLocateHandJointsEXT`: `None` when inactive (the session is not focused).
    pub fn locate_hand_joints(
        &self,
        tracker: u64,
        base: u64,
        time: i64,
        joint_count: u32,
    ) -> XrResult<Option<Vec<HandJointOut>>> {
        let ht = self.hand_trackers.get(&tracker).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        self.check_space_of(ht.session, base)?;
        if joint_count as usize != HAND_JOINT_COUNT {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        if time <= 0 {
            return Err(xr::Result::ERROR_TIME_INVALID);
        }
        let s = self.sess(ht.session)?;
        if s.state != xr::SessionState::FOCUSED {
            return Ok(None);
        }
        let truth = &self.inst(s.instance)?.truth;
        let (Some(b0), Some(b1), Some(b)) = (
            self.stage_from_space(base, time - 1_000_000)?,
            self.stage_from_space(base, time + 1_000_000)?,
            self.stage_from_space(base, time)?,
        ) else {
            return Ok(None);
        };
        let now = truth.hand_joints(ht.side, time);
        let j0 = truth.hand_joints(ht.side, time - 1_000_000);
        let j1 = truth.hand_joints(ht.side, time + 1_000_000);
        let mut out = Vec::with_capacity(HAND_JOINT_COUNT);
        for k in 0..HAND_JOINT_COUNT {
            let (lin, ang) =
                velocity_between(&(b0.inverse() * j0[k].0), &(b1.inverse() * j1[k].0), 2e-3);
            out.push(HandJointOut {
                flags: LOCATED,
                pose: b.inverse() * now[k].0,
                radius: now[k].1,
                linear_velocity: lin,
                angular_velocity: ang,
            });
        }
        Ok(Some(out))
    }

    // ---- XR_FB_body_tracking, XR_META_body_tracking_full_body, XR_HTC_body_tracking,
    // XR_BD_body_tracking ----------------------------------------------------------------------

    /// `xrCreateBodyTrackerFB`: `XR_BODY_JOINT_SET_DEFAULT_FB`, or
    /// `XR_BODY_JOINT_SET_FULL_BODY_META` when XR_META_body_tracking_full_body is enabled.
    pub fn create_body_tracker_fb(
        &mut self,
        session: u64,
        joint_set: xr::BodyJointSetFB,
    ) -> XrResult<u64> {
        let e = self.inst(self.sess(session)?.instance)?.enabled;
        if !e.fb_body {
            return Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED);
        }
        let set = match joint_set {
            xr::BodyJointSetFB::DEFAULT => JointSet::FbBody,
            FULL_BODY_META if e.meta_body => JointSet::MetaFullBody,
            _ => return Err(xr::Result::ERROR_VALIDATION_FAILURE),
        };
        self.add_body_tracker(session, BodyExt::Fb, set, set.count())
    }

    /// `xrCreateBodyTrackerHTC` (`XR_BODY_JOINT_SET_FULL_HTC`, the only set).
    pub fn create_body_tracker_htc(
        &mut self,
        session: u64,
        joint_set: xr::BodyJointSetHTC,
    ) -> XrResult<u64> {
        if !self.inst(self.sess(session)?.instance)?.enabled.htc_body {
            return Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED);
        }
        if joint_set != xr::BodyJointSetHTC::FULL {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        self.add_body_tracker(session, BodyExt::Htc, JointSet::HtcBody, JointSet::HtcBody.count())
    }

    /// `xrCreateBodyTrackerBD`: the 24-joint full set or the 16 joints without arms.
    pub fn create_body_tracker_bd(
        &mut self,
        session: u64,
        joint_set: xr::BodyJointSetBD,
    ) -> XrResult<u64> {
        if !self.inst(self.sess(session)?.instance)?.enabled.bd_body {
            return Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED);
        }
        let count = match joint_set {
            xr::BodyJointSetBD::FULL_BODY_JOINTS => JointSet::BdBody.count(),
            xr::BodyJointSetBD::BODY_WITHOUT_ARM => BD_WITHOUT_ARM_COUNT,
            _ => return Err(xr::Result::ERROR_VALIDATION_FAILURE),
        };
        self.add_body_tracker(session, BodyExt::Bd, JointSet::BdBody, count)
    }

    /// A new tracker running its own simulated estimator, seeded by the instance's seed (so
    /// trackers queried at the same times see the same estimated body, as one runtime
    /// estimator would show it in every joint set).
    fn add_body_tracker(
        &mut self,
        session: u64,
        ext: BodyExt,
        set: JointSet,
        count: usize,
    ) -> XrResult<u64> {
        let inst = self.inst(self.sess(session)?.instance)?;
        let estimator = NativeBodySim::new(inst.config.native_body_noise, inst.config.seed);
        let h = self.handle();
        self.body_trackers.insert(h, BodyTracker { session, ext, set, count, estimator });
        Ok(h)
    }

    /// The tracker `tracker` of `ext`: a handle of another tracker type is invalid.
    fn body_tracker(&self, ext: BodyExt, tracker: u64) -> XrResult<&BodyTracker> {
        self.body_trackers
            .get(&tracker)
            .filter(|t| t.ext == ext)
            .ok_or(xr::Result::ERROR_HANDLE_INVALID)
    }

    /// `xrDestroyBodyTracker{FB,HTC,BD}`.
    pub fn destroy_body_tracker(&mut self, ext: BodyExt, tracker: u64) -> XrResult<()> {
        self.body_tracker(ext, tracker)?;
        self.body_trackers.remove(&tracker);
        Ok(())
    }

    /// `xrLocateBodyJoints{FB,HTC,BD}`: `None` when inactive (the session is not focused). The
    /// truth's body through the tracker's simulated estimator ([`NativeBodySim`]: a few cm off,
    /// joints now and then only inferred), mapped to the tracker's joints as the engine maps
    /// its fused skeleton (`skeleton::joint_sets`); hand joints are the truth's. A
    /// `joint_count` other than the set's is `XR_ERROR_VALIDATION_FAILURE`.
    pub fn locate_body_joints(
        &mut self,
        ext: BodyExt,
        tracker: u64,
        base: u64,
        time: i64,
        joint_count: u32,
    ) -> XrResult<Option<Vec<BodyJointOut>>> {
        let bt = self.body_tracker(ext, tracker)?;
        let (session, set, count) = (bt.session, bt.set, bt.count);
        self.check_space_of(session, base)?;
        if joint_count as usize != count {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        if time <= 0 {
            return Err(xr::Result::ERROR_TIME_INVALID);
        }
        let s = self.sess(session)?;
        if s.state != xr::SessionState::FOCUSED {
            return Ok(None);
        }
        let truth = self.inst(s.instance)?.truth.clone();
        let Some(b) = self.stage_from_space(base, time)? else { return Ok(None) };
        let bt = self.body_trackers.get_mut(&tracker).ok_or(xr::Result::ERROR_HANDLE_INVALID)?;
        let sk = truth.estimated_skeleton(&mut bt.estimator, time);
        let mut locs = Vec::with_capacity(set.count());
        if !locate_body(Some(&sk), set, &mut locs) {
            return Ok(None);
        }
        let base_from_stage = b.inverse();
        Ok(Some(
            locs.iter()
                .take(count)
                .map(|l| BodyJointOut { flags: l.location_flags(), pose: base_from_stage * l.pose })
                .collect(),
        ))
    }

    /// The truth's body at scenario time 0 mapped to the tracker's joints, in stage space, each
    /// with its parent: the joint of its segment's parent (an interpolated joint's: its
    /// segment's; a hand joint's: its wrist; a wrist's: the forearm; the root: -1).
    fn body_at_epoch(&self, bt: &BodyTracker) -> XrResult<Vec<(i32, Isometry3<f64>)>> {
        let s = self.sess(bt.session)?;
        let truth = self.inst(s.instance)?.truth.clone();
        let mut locs = Vec::with_capacity(bt.set.count());
        locate_body(Some(&truth.skeleton(truth.epoch_ns())), bt.set, &mut locs);
        let defs = &bt.set.joints()[..bt.count];
        let index_of = |src: JointSourceRef| defs.iter().position(|d| d.source == src);
        let parent = |src: JointSourceRef| -> i32 {
            let p = match src {
                JointSourceRef::Root => None,
                JointSourceRef::Between(seg, _, _) => index_of(JointSourceRef::Segment(seg)),
                JointSourceRef::Segment(seg) => {
                    seg.parent().and_then(|p| index_of(JointSourceRef::Segment(p))).or(Some(0))
                }
                JointSourceRef::Hand(side, HandJoint::Wrist) => {
                    side.hand_segment().parent().and_then(|p| index_of(JointSourceRef::Segment(p)))
                }
                JointSourceRef::Hand(side, _) => {
                    index_of(JointSourceRef::Hand(side, HandJoint::Wrist))
                }
            };
            p.map_or(-1, |i| i as i32)
        };
        Ok(defs.iter().zip(&locs).map(|(d, l)| (parent(d.source), l.pose)).collect())
    }

    /// `xrGetBodySkeletonFB`: [`Runtime::body_at_epoch`] for the tracker's set (70 or 84
    /// joints).
    pub fn get_body_skeleton_fb(
        &self,
        tracker: u64,
        joint_count: u32,
    ) -> XrResult<Vec<(i32, Isometry3<f64>)>> {
        let bt = self.body_tracker(BodyExt::Fb, tracker)?;
        if joint_count as usize != bt.count {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        self.body_at_epoch(bt)
    }

    /// `xrGetBodySkeletonHTC`: [`Runtime::body_at_epoch`] in `base` (located at scenario time
    /// 0), for [`HTC_SKELETON_GENERATION`] only (the only id a locate returns).
    pub fn get_body_skeleton_htc(
        &self,
        tracker: u64,
        base: u64,
        generation: u32,
        joint_count: u32,
    ) -> XrResult<Vec<Isometry3<f64>>> {
        let bt = self.body_tracker(BodyExt::Htc, tracker)?;
        self.check_space_of(bt.session, base)?;
        if generation != HTC_SKELETON_GENERATION || joint_count as usize != bt.count {
            return Err(xr::Result::ERROR_VALIDATION_FAILURE);
        }
        let s = self.sess(bt.session)?;
        let epoch = self.inst(s.instance)?.truth.epoch_ns();
        let base_from_stage = self
            .stage_from_space(base, epoch.max(1))?
            .map_or_else(Isometry3::identity, |b| b.inverse());
        Ok(self.body_at_epoch(bt)?.into_iter().map(|(_, p)| base_from_stage * p).collect())
    }
}

fn fov() -> xr::Fovf {
    xr::Fovf {
        angle_left: -HALF_FOV_RAD,
        angle_right: HALF_FOV_RAD,
        angle_up: HALF_FOV_RAD,
        angle_down: -HALF_FOV_RAD,
    }
}

/// Linear and angular velocity (in the frame both poses are expressed in) between two poses
/// `dt_s` apart.
fn velocity_between(
    p0: &Isometry3<f64>,
    p1: &Isometry3<f64>,
    dt_s: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let lin = (p1.translation.vector - p0.translation.vector) / dt_s;
    let ang = (p1.rotation * p0.rotation.inverse()).scaled_axis() / dt_s;
    (lin, ang)
}

fn intern(inst: &mut Instance, s: &str) -> u64 {
    if let Some(id) = inst.path_ids.get(s) {
        return *id;
    }
    inst.paths.push(s.to_string());
    let id = inst.paths.len() as u64;
    inst.path_ids.insert(s.to_string(), id);
    id
}

fn path_str(inst: &Instance, path: u64) -> XrResult<&str> {
    if path == 0 {
        return Err(xr::Result::ERROR_PATH_INVALID);
    }
    inst.paths.get(path as usize - 1).map(String::as_str).ok_or(xr::Result::ERROR_PATH_INVALID)
}

#[cfg(test)]
mod tests;
