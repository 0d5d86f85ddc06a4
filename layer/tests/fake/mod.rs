//! An in-process fake OpenXR runtime (xrizer's `fakexr` pattern): an `xrGetInstanceProcAddr`
//! and an `xrCreateApiLayerInstance` terminator that the layer's tests put below the layer
//! instead of a loader, with a control and inspection API for the tests.
//!
//! Spaces live in one world frame equal to STAGE; `xrLocateSpace(space, base)` returns
//! `base_from_space = inverse(world_from_base) * world_from_space` with all four flags. XrTime
//! is `CLOCK_MONOTONIC` ns; XR_KHR_convert_timespec_time works when enabled. Like Debian's core
//! validation layer, `xrGetSystemProperties` fails with `XR_ERROR_VALIDATION_FAILURE` when the
//! chain holds a struct of an extension the instance did not enable.
#![allow(unsafe_code, dead_code)]

use std::cell::RefCell;
use std::collections::HashMap;
use std::ffi::{c_char, CStr};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{LazyLock, Mutex};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use openxr_sys as sys;
use sys::pfn;
#[allow(unused_imports)]
use sys::Handle as _;

pub const RUNTIME_NAME: &str = "xrfusion fake runtime";

#[derive(Default, Debug)]
pub struct FakeInstance {
    pub extensions: Vec<String>,
    pub paths: HashMap<String, u64>,
    pub action_sets: Vec<u64>,
    /// (profile, [(action, binding path)]) per suggestion call, in order.
    pub suggested: Vec<(String, Vec<(u64, String)>)>,
}

#[derive(Default, Debug)]
pub struct FakeSession {
    pub instance: u64,
    pub attached: Option<Vec<u64>>,
    pub syncs: Vec<Vec<u64>>,
    pub waits: u64,
    pub begins: u64,
}

#[derive(Default, Debug)]
struct World {
    instances: HashMap<u64, FakeInstance>,
    sessions: HashMap<u64, FakeSession>,
    /// space -> (session, world_from_space)
    spaces: HashMap<u64, (u64, Isometry3<f64>)>,
    /// action -> action set
    actions: HashMap<u64, u64>,
    /// Queued session state changes: (instance, session, state).
    events: Vec<(u64, u64, sys::SessionState)>,
    /// The live native trackers, each with a handle of its own as a real runtime's: the layer
    /// keeps its native trackers in process-wide maps keyed by handle, so one fixed handle
    /// shared by the tests' instances let one test's tracker replace (and its destroy remove)
    /// another's.
    native_trackers: HashMap<u64, NativeTracker>,
}

/// What a native tracker of the fake is.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum NativeTracker {
    Hand,
    Fb,
    Htc,
    /// A BD tracker of this many joints (16 or 24, by its set).
    Bd(usize),
}

fn new_native_tracker(kind: NativeTracker) -> u64 {
    let h = HANDLES.fetch_add(1, Ordering::Relaxed);
    world().native_trackers.insert(h, kind);
    h
}

/// Whether `raw` is a live native tracker of `kind` the fake made.
pub fn is_native_tracker(raw: u64, kind: NativeTracker) -> bool {
    world().native_trackers.get(&raw) == Some(&kind)
}

fn destroy_native_tracker(raw: u64, kind: NativeTracker) -> sys::Result {
    let mut w = world();
    if w.native_trackers.get(&raw) == Some(&kind) {
        w.native_trackers.remove(&raw);
        sys::Result::SUCCESS
    } else {
        sys::Result::ERROR_HANDLE_INVALID
    }
}

static WORLD: LazyLock<Mutex<World>> = LazyLock::new(Default::default);
static HANDLES: AtomicU64 = AtomicU64::new(0x1000);

thread_local! {
    /// The runtime's extension list as seen from this thread's instance creations.
    static RUNTIME_EXTENSIONS: RefCell<Vec<String>> =
        RefCell::new(vec!["XR_KHR_convert_timespec_time".into(), "XR_MND_headless".into()]);
}

thread_local! {
    /// XrTime minus CLOCK_MONOTONIC ns, as the conversion functions see it (XR_KHR_convert_timespec_time).
    static TIME_OFFSET_NS: std::cell::Cell<i64> = const { std::cell::Cell::new(0) };
}

/// Makes this thread's XrTime run `ns` ahead of CLOCK_MONOTONIC in the conversion functions.
pub fn set_time_offset(ns: i64) {
    TIME_OFFSET_NS.with(|t| t.set(ns));
}

fn world() -> std::sync::MutexGuard<'static, World> {
    WORLD.lock().unwrap_or_else(|e| e.into_inner())
}

fn handle() -> u64 {
    HANDLES.fetch_add(1, Ordering::Relaxed)
}

/// Sets the extensions the fake runtime offers to instances created on this thread.
pub fn set_runtime_extensions(v: &[&str]) {
    RUNTIME_EXTENSIONS.with(|r| *r.borrow_mut() = v.iter().map(|s| s.to_string()).collect());
}

pub fn enabled_extensions(instance: sys::Instance) -> Vec<String> {
    world().instances.get(&instance.into_raw()).map(|i| i.extensions.clone()).unwrap_or_default()
}

pub fn instance_exists(instance: sys::Instance) -> bool {
    world().instances.contains_key(&instance.into_raw())
}

pub fn suggested(instance: sys::Instance) -> Vec<(String, Vec<(u64, String)>)> {
    world().instances.get(&instance.into_raw()).map(|i| i.suggested.clone()).unwrap_or_default()
}

pub fn action_sets(instance: sys::Instance) -> Vec<u64> {
    world().instances.get(&instance.into_raw()).map(|i| i.action_sets.clone()).unwrap_or_default()
}

pub fn attached(session: sys::Session) -> Option<Vec<u64>> {
    world().sessions.get(&session.into_raw()).and_then(|s| s.attached.clone())
}

pub fn syncs(session: sys::Session) -> Vec<Vec<u64>> {
    world().sessions.get(&session.into_raw()).map(|s| s.syncs.clone()).unwrap_or_default()
}

pub fn session_spaces(session: sys::Session) -> usize {
    world().spaces.values().filter(|(s, _)| *s == session.into_raw()).count()
}

/// The world (= STAGE) pose of each reference space type and of the grips.
pub fn view_pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.1, 1.7, -0.2),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3),
    )
}
pub fn local_pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.5, 0.0, 1.0),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2),
    )
}
pub fn grip_pose(left: bool) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(if left { -0.25 } else { 0.25 }, 1.1, -0.3),
        UnitQuaternion::identity(),
    )
}

fn iso(p: &sys::Posef) -> Isometry3<f64> {
    let o = p.orientation;
    Isometry3::from_parts(
        Translation3::new(p.position.x as f64, p.position.y as f64, p.position.z as f64),
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            o.w as f64, o.x as f64, o.y as f64, o.z as f64,
        )),
    )
}

fn posef(p: &Isometry3<f64>) -> sys::Posef {
    let q = p.rotation.quaternion();
    let t = p.translation.vector;
    sys::Posef {
        orientation: sys::Quaternionf {
            x: q.i as f32,
            y: q.j as f32,
            z: q.k as f32,
            w: q.w as f32,
        },
        position: sys::Vector3f { x: t.x as f32, y: t.y as f32, z: t.z as f32 },
    }
}

fn fixed(a: &[c_char]) -> String {
    let b: Vec<u8> = a.iter().take_while(|&&c| c != 0).map(|&c| c as u8).collect();
    String::from_utf8_lossy(&b).into_owned()
}

/// # Safety
/// `names` must hold `n` C strings.
unsafe fn names(names: *const *const c_char, n: u32) -> Vec<String> {
    (0..n as usize)
        // SAFETY: caller's contract.
        .map(|i| unsafe { CStr::from_ptr(*names.add(i)) }.to_string_lossy().into_owned())
        .collect()
}

// ---- entry points ----------------------------------------------------------------------------

/// The terminator of `xrCreateApiLayerInstance` (what the loader's would do).
pub unsafe extern "system" fn create(
    info: *const sys::InstanceCreateInfo,
    _layer_info: *const sys::loader::ApiLayerCreateInfo,
    instance: *mut sys::Instance,
) -> sys::Result {
    // SAFETY: the layer passes a valid create info.
    let ci = unsafe { &*info };
    // SAFETY: as above.
    let exts = unsafe { names(ci.enabled_extension_names, ci.enabled_extension_count) };
    let offered = RUNTIME_EXTENSIONS.with(|r| r.borrow().clone());
    if exts.iter().any(|e| !offered.contains(e)) {
        return sys::Result::ERROR_EXTENSION_NOT_PRESENT;
    }
    let h = handle();
    world().instances.insert(h, FakeInstance { extensions: exts, ..Default::default() });
    // SAFETY: valid out pointer.
    unsafe { *instance = sys::Instance::from_raw(h) };
    sys::Result::SUCCESS
}

pub unsafe extern "system" fn gipa(
    instance: sys::Instance,
    name: *const c_char,
    out: *mut Option<pfn::VoidFunction>,
) -> sys::Result {
    // SAFETY: the layer passes a NUL-terminated name.
    let name = unsafe { CStr::from_ptr(name) }.to_str().unwrap_or("");
    macro_rules! f {
        ($f:expr, $t:ty) => {{
            let f: $t = $f;
            // SAFETY: same-size function pointers; the caller casts back.
            Some(unsafe { std::mem::transmute::<$t, pfn::VoidFunction>(f) })
        }};
    }
    let timespec = world()
        .instances
        .get(&instance.into_raw())
        .is_some_and(|i| i.extensions.iter().any(|e| e == "XR_KHR_convert_timespec_time"));
    let native_hands = world()
        .instances
        .get(&instance.into_raw())
        .is_some_and(|i| i.extensions.iter().any(|e| e == "XR_EXT_hand_tracking"));
    let native_body = world()
        .instances
        .get(&instance.into_raw())
        .is_some_and(|i| i.extensions.iter().any(|e| e == "XR_FB_body_tracking"));
    let has = |ext: &str| {
        world()
            .instances
            .get(&instance.into_raw())
            .is_some_and(|i| i.extensions.iter().any(|e| e == ext))
    };
    let (native_htc, native_bd) = (has("XR_HTC_body_tracking"), has("XR_BD_body_tracking"));
    let f = match name {
        "xrEnumerateInstanceExtensionProperties" => {
            f!(enumerate_extensions, pfn::EnumerateInstanceExtensionProperties)
        }
        "xrDestroyInstance" => f!(destroy_instance, pfn::DestroyInstance),
        "xrGetInstanceProperties" => f!(get_instance_properties, pfn::GetInstanceProperties),
        "xrGetSystemProperties" => f!(get_system_properties, pfn::GetSystemProperties),
        "xrCreateSession" => f!(create_session, pfn::CreateSession),
        "xrDestroySession" => f!(destroy_session, pfn::DestroySession),
        "xrCreateReferenceSpace" => f!(create_reference_space, pfn::CreateReferenceSpace),
        "xrDestroySpace" => f!(destroy_space, pfn::DestroySpace),
        "xrLocateSpace" => f!(locate_space, pfn::LocateSpace),
        "xrLocateViews" => f!(locate_views, pfn::LocateViews),
        "xrStringToPath" => f!(string_to_path, pfn::StringToPath),
        "xrCreateActionSet" => f!(create_action_set, pfn::CreateActionSet),
        "xrCreateAction" => f!(create_action, pfn::CreateAction),
        "xrCreateActionSpace" => f!(create_action_space, pfn::CreateActionSpace),
        "xrSuggestInteractionProfileBindings" => {
            f!(suggest, pfn::SuggestInteractionProfileBindings)
        }
        "xrAttachSessionActionSets" => f!(attach, pfn::AttachSessionActionSets),
        "xrSyncActions" => f!(sync, pfn::SyncActions),
        "xrWaitFrame" => f!(wait_frame, pfn::WaitFrame),
        "xrBeginFrame" => f!(begin_frame, pfn::BeginFrame),
        "xrPollEvent" => f!(poll_event, pfn::PollEvent),
        "xrCreateHandTrackerEXT" if native_hands => {
            f!(native_create_hand_tracker, pfn::CreateHandTrackerEXT)
        }
        "xrDestroyHandTrackerEXT" if native_hands => {
            f!(native_destroy_hand_tracker, pfn::DestroyHandTrackerEXT)
        }
        "xrLocateHandJointsEXT" if native_hands => {
            f!(native_locate_hand_joints, pfn::LocateHandJointsEXT)
        }
        "xrCreateBodyTrackerFB" if native_body => {
            f!(native_create_body_tracker, pfn::CreateBodyTrackerFB)
        }
        "xrDestroyBodyTrackerFB" if native_body => {
            f!(native_destroy_body_tracker, pfn::DestroyBodyTrackerFB)
        }
        "xrLocateBodyJointsFB" if native_body => {
            f!(native_locate_body_joints, pfn::LocateBodyJointsFB)
        }
        "xrCreateBodyTrackerHTC" if native_htc => {
            f!(native_create_body_tracker_htc, pfn::CreateBodyTrackerHTC)
        }
        "xrLocateBodyJointsHTC" if native_htc => {
            f!(native_locate_body_joints_htc, pfn::LocateBodyJointsHTC)
        }
        "xrCreateBodyTrackerBD" if native_bd => {
            f!(native_create_body_tracker_bd, pfn::CreateBodyTrackerBD)
        }
        "xrLocateBodyJointsBD" if native_bd => {
            f!(native_locate_body_joints_bd, pfn::LocateBodyJointsBD)
        }
        "xrConvertTimeToTimespecTimeKHR" if timespec => {
            f!(time_to_timespec, pfn::ConvertTimeToTimespecTimeKHR)
        }
        "xrConvertTimespecTimeToTimeKHR" if timespec => {
            f!(timespec_to_time, pfn::ConvertTimespecTimeToTimeKHR)
        }
        _ => None,
    };
    // SAFETY: valid out pointer.
    unsafe { *out = f };
    if f.is_some() {
        sys::Result::SUCCESS
    } else {
        sys::Result::ERROR_FUNCTION_UNSUPPORTED
    }
}

unsafe extern "system" fn enumerate_extensions(
    layer: *const c_char,
    cap: u32,
    count: *mut u32,
    props: *mut sys::ExtensionProperties,
) -> sys::Result {
    if !layer.is_null() {
        return sys::Result::ERROR_API_LAYER_NOT_PRESENT;
    }
    let list = RUNTIME_EXTENSIONS.with(|r| r.borrow().clone());
    // SAFETY: valid count pointer (two-call idiom).
    unsafe { *count = list.len() as u32 };
    if cap == 0 {
        return sys::Result::SUCCESS;
    }
    if (cap as usize) < list.len() {
        return sys::Result::ERROR_SIZE_INSUFFICIENT;
    }
    for (i, name) in list.iter().enumerate() {
        // SAFETY: the caller's array has `cap` entries.
        let p = unsafe { &mut *props.add(i) };
        for (d, b) in p.extension_name.iter_mut().zip(name.bytes().chain([0])) {
            *d = b as c_char;
        }
        p.extension_version = 1;
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn destroy_instance(instance: sys::Instance) -> sys::Result {
    let mut w = world();
    if w.instances.remove(&instance.into_raw()).is_none() {
        return sys::Result::ERROR_HANDLE_INVALID;
    }
    let sessions: Vec<u64> = w
        .sessions
        .iter()
        .filter(|(_, s)| s.instance == instance.into_raw())
        .map(|(k, _)| *k)
        .collect();
    for s in sessions {
        w.sessions.remove(&s);
        w.spaces.retain(|_, (ss, _)| *ss != s);
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn get_instance_properties(
    instance: sys::Instance,
    p: *mut sys::InstanceProperties,
) -> sys::Result {
    if !world().instances.contains_key(&instance.into_raw()) {
        return sys::Result::ERROR_HANDLE_INVALID;
    }
    // SAFETY: valid out struct.
    let p = unsafe { &mut *p };
    for (d, b) in p.runtime_name.iter_mut().zip(RUNTIME_NAME.bytes().chain([0])) {
        *d = b as c_char;
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn get_system_properties(
    instance: sys::Instance,
    _system: sys::SystemId,
    p: *mut sys::SystemProperties,
) -> sys::Result {
    let exts = enabled_extensions(instance);
    let of = |ty: sys::StructureType| match ty {
        sys::StructureType::SYSTEM_HAND_TRACKING_PROPERTIES_EXT => Some("XR_EXT_hand_tracking"),
        sys::StructureType::SYSTEM_BODY_TRACKING_PROPERTIES_FB => Some("XR_FB_body_tracking"),
        sys::StructureType::SYSTEM_PROPERTIES_BODY_TRACKING_FULL_BODY_META => {
            Some("XR_META_body_tracking_full_body")
        }
        sys::StructureType::SYSTEM_BODY_TRACKING_PROPERTIES_HTC => Some("XR_HTC_body_tracking"),
        sys::StructureType::SYSTEM_BODY_TRACKING_PROPERTIES_BD => Some("XR_BD_body_tracking"),
        _ => None,
    };
    // SAFETY: valid chain of output structs.
    unsafe {
        let mut n = (*p).next.cast::<sys::BaseOutStructure>();
        while !n.is_null() {
            if let Some(e) = of((*n).ty) {
                if !exts.iter().any(|x| x == e) {
                    return sys::Result::ERROR_VALIDATION_FAILURE;
                }
                if e == "XR_EXT_hand_tracking" {
                    (*n.cast::<sys::SystemHandTrackingPropertiesEXT>()).supports_hand_tracking =
                        sys::TRUE;
                }
            }
            n = (*n).next;
        }
        for (d, b) in (*p).system_name.iter_mut().zip(b"fake\0") {
            *d = *b as c_char;
        }
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn create_session(
    instance: sys::Instance,
    _info: *const sys::SessionCreateInfo,
    out: *mut sys::Session,
) -> sys::Result {
    let mut w = world();
    if !w.instances.contains_key(&instance.into_raw()) {
        return sys::Result::ERROR_HANDLE_INVALID;
    }
    let h = handle();
    w.sessions.insert(h, FakeSession { instance: instance.into_raw(), ..Default::default() });
    w.events.push((instance.into_raw(), h, sys::SessionState::FOCUSED));
    // SAFETY: valid out pointer.
    unsafe { *out = sys::Session::from_raw(h) };
    sys::Result::SUCCESS
}

unsafe extern "system" fn destroy_session(session: sys::Session) -> sys::Result {
    let mut w = world();
    if w.sessions.remove(&session.into_raw()).is_none() {
        return sys::Result::ERROR_HANDLE_INVALID;
    }
    w.spaces.retain(|_, (s, _)| *s != session.into_raw());
    sys::Result::SUCCESS
}

unsafe extern "system" fn create_reference_space(
    session: sys::Session,
    info: *const sys::ReferenceSpaceCreateInfo,
    out: *mut sys::Space,
) -> sys::Result {
    // SAFETY: valid create info.
    let i = unsafe { &*info };
    let base = match i.reference_space_type {
        sys::ReferenceSpaceType::STAGE => Isometry3::identity(),
        sys::ReferenceSpaceType::LOCAL => local_pose(),
        sys::ReferenceSpaceType::VIEW => view_pose(),
        _ => return sys::Result::ERROR_REFERENCE_SPACE_UNSUPPORTED,
    };
    let mut w = world();
    if !w.sessions.contains_key(&session.into_raw()) {
        return sys::Result::ERROR_HANDLE_INVALID;
    }
    let h = handle();
    w.spaces.insert(h, (session.into_raw(), base * iso(&i.pose_in_reference_space)));
    // SAFETY: valid out pointer.
    unsafe { *out = sys::Space::from_raw(h) };
    sys::Result::SUCCESS
}

unsafe extern "system" fn destroy_space(space: sys::Space) -> sys::Result {
    if world().spaces.remove(&space.into_raw()).is_some() {
        sys::Result::SUCCESS
    } else {
        sys::Result::ERROR_HANDLE_INVALID
    }
}

unsafe extern "system" fn locate_space(
    space: sys::Space,
    base: sys::Space,
    time: sys::Time,
    loc: *mut sys::SpaceLocation,
) -> sys::Result {
    let w = world();
    let (Some((_, a)), Some((_, b))) =
        (w.spaces.get(&space.into_raw()), w.spaces.get(&base.into_raw()))
    else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    if time.as_nanos() <= 0 {
        return sys::Result::ERROR_TIME_INVALID;
    }
    // SAFETY: valid out struct.
    let l = unsafe { &mut *loc };
    l.pose = posef(&(b.inverse() * a));
    l.location_flags = sys::SpaceLocationFlags::ORIENTATION_VALID
        | sys::SpaceLocationFlags::POSITION_VALID
        | sys::SpaceLocationFlags::ORIENTATION_TRACKED
        | sys::SpaceLocationFlags::POSITION_TRACKED;
    sys::Result::SUCCESS
}

unsafe extern "system" fn locate_views(
    _session: sys::Session,
    _info: *const sys::ViewLocateInfo,
    state: *mut sys::ViewState,
    cap: u32,
    count: *mut u32,
    views: *mut sys::View,
) -> sys::Result {
    // SAFETY: valid out pointers (two-call idiom).
    unsafe {
        *count = 2;
        (*state).view_state_flags =
            sys::ViewStateFlags::ORIENTATION_VALID | sys::ViewStateFlags::POSITION_VALID;
        if cap >= 2 {
            for i in 0..2 {
                (*views.add(i)).pose = posef(&view_pose());
            }
        }
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn string_to_path(
    instance: sys::Instance,
    s: *const c_char,
    out: *mut sys::Path,
) -> sys::Result {
    // SAFETY: NUL-terminated string.
    let s = unsafe { CStr::from_ptr(s) }.to_string_lossy().into_owned();
    let mut w = world();
    let Some(i) = w.instances.get_mut(&instance.into_raw()) else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    let next = i.paths.len() as u64 + 1;
    let p = *i.paths.entry(s).or_insert(next);
    // SAFETY: valid out pointer.
    unsafe { *out = sys::Path::from_raw(p) };
    sys::Result::SUCCESS
}

fn path_name(instance: u64, p: sys::Path) -> String {
    world()
        .instances
        .get(&instance)
        .and_then(|i| i.paths.iter().find(|(_, v)| **v == p.into_raw()).map(|(k, _)| k.clone()))
        .unwrap_or_default()
}

unsafe extern "system" fn create_action_set(
    instance: sys::Instance,
    _info: *const sys::ActionSetCreateInfo,
    out: *mut sys::ActionSet,
) -> sys::Result {
    let h = handle();
    let mut w = world();
    let Some(i) = w.instances.get_mut(&instance.into_raw()) else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    i.action_sets.push(h);
    // SAFETY: valid out pointer.
    unsafe { *out = sys::ActionSet::from_raw(h) };
    sys::Result::SUCCESS
}

unsafe extern "system" fn create_action(
    set: sys::ActionSet,
    _info: *const sys::ActionCreateInfo,
    out: *mut sys::Action,
) -> sys::Result {
    let h = handle();
    world().actions.insert(h, set.into_raw());
    // SAFETY: valid out pointer.
    unsafe { *out = sys::Action::from_raw(h) };
    sys::Result::SUCCESS
}

unsafe extern "system" fn create_action_space(
    session: sys::Session,
    info: *const sys::ActionSpaceCreateInfo,
    out: *mut sys::Space,
) -> sys::Result {
    // SAFETY: valid create info.
    let i = unsafe { &*info };
    let Some(inst) = world().sessions.get(&session.into_raw()).map(|s| s.instance) else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    if attached(session).is_none() {
        return sys::Result::ERROR_ACTIONSET_NOT_ATTACHED;
    }
    let left = path_name(inst, i.subaction_path) == "/user/hand/left";
    let h = handle();
    world().spaces.insert(h, (session.into_raw(), grip_pose(left)));
    // SAFETY: valid out pointer.
    unsafe { *out = sys::Space::from_raw(h) };
    sys::Result::SUCCESS
}

unsafe extern "system" fn suggest(
    instance: sys::Instance,
    s: *const sys::InteractionProfileSuggestedBinding,
) -> sys::Result {
    // SAFETY: valid struct with its array.
    let s = unsafe { &*s };
    // SAFETY: as above.
    let b = unsafe {
        std::slice::from_raw_parts(s.suggested_bindings, s.count_suggested_bindings as usize)
    };
    let raw = instance.into_raw();
    let profile = path_name(raw, s.interaction_profile);
    let list: Vec<(u64, String)> =
        b.iter().map(|x| (x.action.into_raw(), path_name(raw, x.binding))).collect();
    if list.iter().any(|(_, p)| p.contains("/bogus")) {
        return sys::Result::ERROR_PATH_UNSUPPORTED;
    }
    let mut w = world();
    let Some(i) = w.instances.get_mut(&raw) else { return sys::Result::ERROR_HANDLE_INVALID };
    i.suggested.push((profile, list));
    sys::Result::SUCCESS
}

unsafe extern "system" fn attach(
    session: sys::Session,
    info: *const sys::SessionActionSetsAttachInfo,
) -> sys::Result {
    // SAFETY: valid struct with its array.
    let i = unsafe { &*info };
    // SAFETY: as above.
    let sets = unsafe { std::slice::from_raw_parts(i.action_sets, i.count_action_sets as usize) };
    let mut w = world();
    let Some(s) = w.sessions.get_mut(&session.into_raw()) else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    if s.attached.is_some() {
        return sys::Result::ERROR_ACTIONSETS_ALREADY_ATTACHED;
    }
    s.attached = Some(sets.iter().map(|a| a.into_raw()).collect());
    sys::Result::SUCCESS
}

unsafe extern "system" fn sync(
    session: sys::Session,
    info: *const sys::ActionsSyncInfo,
) -> sys::Result {
    // SAFETY: valid struct with its array.
    let i = unsafe { &*info };
    // SAFETY: as above.
    let sets = unsafe {
        std::slice::from_raw_parts(i.active_action_sets, i.count_active_action_sets as usize)
    };
    let mut w = world();
    let Some(s) = w.sessions.get_mut(&session.into_raw()) else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    let Some(att) = &s.attached else { return sys::Result::ERROR_ACTIONSET_NOT_ATTACHED };
    if sets.iter().any(|a| !att.contains(&a.action_set.into_raw())) {
        return sys::Result::ERROR_ACTIONSET_NOT_ATTACHED;
    }
    s.syncs.push(sets.iter().map(|a| a.action_set.into_raw()).collect());
    // Keep the record bounded for benchmarks.
    if s.syncs.len() > 1000 {
        s.syncs.drain(..500);
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn wait_frame(
    session: sys::Session,
    _info: *const sys::FrameWaitInfo,
    state: *mut sys::FrameState,
) -> sys::Result {
    let mut w = world();
    let Some(s) = w.sessions.get_mut(&session.into_raw()) else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    s.waits += 1;
    if !state.is_null() {
        // SAFETY: valid out struct.
        unsafe {
            (*state).predicted_display_time =
                sys::Time::from_nanos(xrfusion_ipc::host_now_ns() + 11_000_000);
            (*state).predicted_display_period = sys::Duration::from_nanos(11_111_111);
            (*state).should_render = sys::TRUE;
        }
    }
    sys::Result::SUCCESS
}

/// Queues a session state change for the app's next `xrPollEvent`.
pub fn queue_state(session: sys::Session, state: sys::SessionState) {
    let mut w = world();
    let Some(i) = w.sessions.get(&session.into_raw()).map(|s| s.instance) else { return };
    w.events.push((i, session.into_raw(), state));
}

unsafe extern "system" fn poll_event(
    instance: sys::Instance,
    buf: *mut sys::EventDataBuffer,
) -> sys::Result {
    let mut w = world();
    let Some(k) = w.events.iter().position(|e| e.0 == instance.into_raw()) else {
        return sys::Result::EVENT_UNAVAILABLE;
    };
    let (_, session, state) = w.events.remove(k);
    // SAFETY: the app's buffer is large enough for any event.
    unsafe {
        let e = buf.cast::<sys::EventDataSessionStateChanged>();
        (*e).ty = sys::StructureType::EVENT_DATA_SESSION_STATE_CHANGED;
        (*e).next = std::ptr::null();
        (*e).session = sys::Session::from_raw(session);
        (*e).state = state;
        (*e).time = sys::Time::from_nanos(xrfusion_ipc::host_now_ns());
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn begin_frame(
    session: sys::Session,
    _info: *const sys::FrameBeginInfo,
) -> sys::Result {
    let mut w = world();
    let Some(s) = w.sessions.get_mut(&session.into_raw()) else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    s.begins += 1;
    sys::Result::SUCCESS
}

unsafe extern "system" fn native_create_hand_tracker(
    _session: sys::Session,
    _info: *const sys::HandTrackerCreateInfoEXT,
    out: *mut sys::HandTrackerEXT,
) -> sys::Result {
    // SAFETY: valid out pointer.
    unsafe { *out = sys::HandTrackerEXT::from_raw(new_native_tracker(NativeTracker::Hand)) };
    sys::Result::SUCCESS
}

unsafe extern "system" fn native_destroy_hand_tracker(t: sys::HandTrackerEXT) -> sys::Result {
    destroy_native_tracker(t.into_raw(), NativeTracker::Hand)
}

/// Where the fake's native hand joint `j` is, in the world (= STAGE) frame.
pub fn native_joint_in_world(j: usize) -> Vector3<f64> {
    Vector3::new(0.1 + 0.01 * j as f64, 1.3, -0.4)
}

static NATIVE_HAND_ACTIVE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(true);

/// Whether the fake's native hand tracking sees the hand.
pub fn set_native_hand_active(on: bool) {
    NATIVE_HAND_ACTIVE.store(on, Ordering::Relaxed);
}

/// The fake's native hand: joints at [`native_joint_in_world`] with the identity rotation, all
/// four flags and a 1 cm radius while active (velocities 1 m/s along +Y if chained); every flag
/// cleared while inactive.
unsafe extern "system" fn native_locate_hand_joints(
    t: sys::HandTrackerEXT,
    info: *const sys::HandJointsLocateInfoEXT,
    locations: *mut sys::HandJointLocationsEXT,
) -> sys::Result {
    if !is_native_tracker(t.into_raw(), NativeTracker::Hand) {
        return sys::Result::ERROR_HANDLE_INVALID;
    }
    // SAFETY: the app's valid structs.
    let (i, l) = unsafe { (&*info, &mut *locations) };
    let Some((_, base)) = world().spaces.get(&i.base_space.into_raw()).copied() else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    let active = NATIVE_HAND_ACTIVE.load(Ordering::Relaxed);
    l.is_active = active.into();
    // SAFETY: the app's array of joint_count joints.
    let joints =
        unsafe { std::slice::from_raw_parts_mut(l.joint_locations, l.joint_count as usize) };
    for (j, o) in joints.iter_mut().enumerate() {
        let world_from_joint = Isometry3::from_parts(
            Translation3::from(native_joint_in_world(j)),
            UnitQuaternion::identity(),
        );
        o.pose = posef(&(base.inverse() * world_from_joint));
        o.radius = 0.01;
        o.location_flags = if active {
            sys::SpaceLocationFlags::ORIENTATION_VALID
                | sys::SpaceLocationFlags::POSITION_VALID
                | sys::SpaceLocationFlags::ORIENTATION_TRACKED
                | sys::SpaceLocationFlags::POSITION_TRACKED
        } else {
            sys::SpaceLocationFlags::EMPTY
        };
    }
    if !l.next.is_null() {
        // SAFETY: the tests chain only XrHandJointVelocitiesEXT.
        let v = unsafe { &mut *l.next.cast::<sys::HandJointVelocitiesEXT>() };
        // SAFETY: its array of joint_count velocities.
        let vs =
            unsafe { std::slice::from_raw_parts_mut(v.joint_velocities, v.joint_count as usize) };
        for o in vs {
            o.velocity_flags = sys::SpaceVelocityFlags::LINEAR_VALID;
            o.linear_velocity = sys::Vector3f { x: 0.0, y: 1.0, z: 0.0 };
            o.angular_velocity = sys::Vector3f::default();
        }
    }
    sys::Result::SUCCESS
}

/// The fake's native body joint the runtime only infers (valid, not tracked).
pub const NATIVE_BODY_INFERRED: usize = 5;
/// The fake's native body joint the runtime does not locate at all (no flags).
pub const NATIVE_BODY_INVALID: usize = 6;

unsafe extern "system" fn native_create_body_tracker(
    _session: sys::Session,
    _info: *const sys::BodyTrackerCreateInfoFB,
    out: *mut sys::BodyTrackerFB,
) -> sys::Result {
    // SAFETY: valid out pointer.
    unsafe { *out = sys::BodyTrackerFB::from_raw(new_native_tracker(NativeTracker::Fb)) };
    sys::Result::SUCCESS
}

unsafe extern "system" fn native_destroy_body_tracker(t: sys::BodyTrackerFB) -> sys::Result {
    destroy_native_tracker(t.into_raw(), NativeTracker::Fb)
}

/// Where the fake's native body joint `j` is, in the world (= STAGE) frame.
pub fn native_body_joint_in_world(j: usize) -> Vector3<f64> {
    Vector3::new(-0.2 + 0.005 * j as f64, 1.1, -0.3)
}

/// The fake's native FB body (any joint count): the joints of [`native_body_joint`]; always
/// active.
unsafe extern "system" fn native_locate_body_joints(
    t: sys::BodyTrackerFB,
    info: *const sys::BodyJointsLocateInfoFB,
    locations: *mut sys::BodyJointLocationsFB,
) -> sys::Result {
    if !is_native_tracker(t.into_raw(), NativeTracker::Fb) {
        return sys::Result::ERROR_HANDLE_INVALID;
    }
    // SAFETY: the app's valid structs.
    let (i, l) = unsafe { (&*info, &mut *locations) };
    let Some((_, base)) = world().spaces.get(&i.base_space.into_raw()).copied() else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    l.is_active = sys::TRUE;
    l.confidence = 0.75;
    l.time = i.time;
    // SAFETY: the app's array of joint_count joints.
    let joints =
        unsafe { std::slice::from_raw_parts_mut(l.joint_locations, l.joint_count as usize) };
    for (j, o) in joints.iter_mut().enumerate() {
        let (location_flags, pose) = native_body_joint(&base, j);
        *o = sys::BodyJointLocationFB { location_flags, pose };
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn native_create_body_tracker_htc(
    _session: sys::Session,
    _info: *const sys::BodyTrackerCreateInfoHTC,
    out: *mut sys::BodyTrackerHTC,
) -> sys::Result {
    // SAFETY: valid out pointer.
    unsafe { *out = sys::BodyTrackerHTC::from_raw(new_native_tracker(NativeTracker::Htc)) };
    sys::Result::SUCCESS
}

/// The fake's native BD tracker: 16 or 24 joints by its set, as the spec has them; another set
/// is a validation failure.
unsafe extern "system" fn native_create_body_tracker_bd(
    _session: sys::Session,
    info: *const sys::BodyTrackerCreateInfoBD,
    out: *mut sys::BodyTrackerBD,
) -> sys::Result {
    // SAFETY: the app's valid struct.
    let n = match unsafe { (*info).joint_set } {
        sys::BodyJointSetBD::BODY_WITHOUT_ARM => sys::BODY_JOINT_WITHOUT_ARM_COUNT_BD,
        sys::BodyJointSetBD::FULL_BODY_JOINTS => sys::BODY_JOINT_COUNT_BD,
        _ => return sys::Result::ERROR_VALIDATION_FAILURE,
    };
    // SAFETY: valid out pointer.
    unsafe { *out = sys::BodyTrackerBD::from_raw(new_native_tracker(NativeTracker::Bd(n))) };
    sys::Result::SUCCESS
}

/// The fake's native body joint `j` in `base`: at [`native_body_joint_in_world`] with the
/// identity rotation and all four flags, except [`NATIVE_BODY_INFERRED`] (valid only) and
/// [`NATIVE_BODY_INVALID`] (no flags).
fn native_body_joint(base: &Isometry3<f64>, j: usize) -> (sys::SpaceLocationFlags, sys::Posef) {
    let world_from_joint = Isometry3::from_parts(
        Translation3::from(native_body_joint_in_world(j)),
        UnitQuaternion::identity(),
    );
    let valid =
        sys::SpaceLocationFlags::ORIENTATION_VALID | sys::SpaceLocationFlags::POSITION_VALID;
    let flags = match j {
        NATIVE_BODY_INVALID => sys::SpaceLocationFlags::EMPTY,
        NATIVE_BODY_INFERRED => valid,
        _ => {
            valid
                | sys::SpaceLocationFlags::ORIENTATION_TRACKED
                | sys::SpaceLocationFlags::POSITION_TRACKED
        }
    };
    (flags, posef(&(base.inverse() * world_from_joint)))
}

/// The fake's native HTC body: the joints of [`native_body_joint`].
unsafe extern "system" fn native_locate_body_joints_htc(
    t: sys::BodyTrackerHTC,
    info: *const sys::BodyJointsLocateInfoHTC,
    locations: *mut sys::BodyJointLocationsHTC,
) -> sys::Result {
    if !is_native_tracker(t.into_raw(), NativeTracker::Htc) {
        return sys::Result::ERROR_HANDLE_INVALID;
    }
    // SAFETY: the app's valid structs.
    let (i, l) = unsafe { (&*info, &mut *locations) };
    let Some((_, base)) = world().spaces.get(&i.base_space.into_raw()).copied() else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    // SAFETY: the app's array of joint_location_count joints.
    let joints = unsafe {
        std::slice::from_raw_parts_mut(l.joint_locations, l.joint_location_count as usize)
    };
    let mut combined = 0;
    for (j, o) in joints.iter_mut().enumerate() {
        let (location_flags, pose) = native_body_joint(&base, j);
        combined |= location_flags.into_raw();
        *o = sys::BodyJointLocationHTC { location_flags, pose };
    }
    l.combined_location_flags = sys::SpaceLocationFlags::from_raw(combined);
    l.confidence_level = sys::BodyJointConfidenceHTC::HIGH;
    sys::Result::SUCCESS
}

/// The fake's native BD body: the joints of [`native_body_joint`]; a count other than the
/// tracker's set's is a validation failure.
unsafe extern "system" fn native_locate_body_joints_bd(
    t: sys::BodyTrackerBD,
    info: *const sys::BodyJointsLocateInfoBD,
    locations: *mut sys::BodyJointLocationsBD,
) -> sys::Result {
    let Some(NativeTracker::Bd(n)) = world().native_trackers.get(&t.into_raw()).copied() else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    // SAFETY: the app's valid structs.
    let (i, l) = unsafe { (&*info, &mut *locations) };
    if l.joint_location_count as usize != n {
        return sys::Result::ERROR_VALIDATION_FAILURE;
    }
    let Some((_, base)) = world().spaces.get(&i.base_space.into_raw()).copied() else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    // SAFETY: the app's array of joint_location_count joints.
    let joints = unsafe {
        std::slice::from_raw_parts_mut(l.joint_locations, l.joint_location_count as usize)
    };
    for (j, o) in joints.iter_mut().enumerate() {
        let (location_flags, pose) = native_body_joint(&base, j);
        *o = sys::BodyJointLocationBD { location_flags, pose };
    }
    l.all_joint_poses_tracked = sys::FALSE;
    sys::Result::SUCCESS
}

unsafe extern "system" fn time_to_timespec(
    _instance: sys::Instance,
    t: sys::Time,
    out: *mut libc::timespec,
) -> sys::Result {
    let ns = t.as_nanos() - TIME_OFFSET_NS.with(|o| o.get());
    // SAFETY: valid out pointer.
    unsafe {
        (*out).tv_sec = ns.div_euclid(1_000_000_000);
        (*out).tv_nsec = ns.rem_euclid(1_000_000_000);
    }
    sys::Result::SUCCESS
}

unsafe extern "system" fn timespec_to_time(
    _instance: sys::Instance,
    ts: *const libc::timespec,
    out: *mut sys::Time,
) -> sys::Result {
    let off = TIME_OFFSET_NS.with(|o| o.get());
    // SAFETY: valid pointers.
    unsafe { *out = sys::Time::from_nanos((*ts).tv_sec * 1_000_000_000 + (*ts).tv_nsec + off) };
    sys::Result::SUCCESS
}
pub mod harness;
