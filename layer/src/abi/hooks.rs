//! The core functions the layer intercepts, and the calls it makes down the chain for itself.
//!
//! - `xrDestroyInstance`, `xrCreateSession`, `xrDestroySession`: bookkeeping (the layer's own
//!   STAGE and VIEW reference spaces per session, its grip action spaces, its trackers).
//! - `xrGetSystemProperties`: unlinks the emulated extensions' property structs from the chain
//!   before calling down (a validation layer below rejects structs of extensions the runtime
//!   was not asked for), relinks them in their original order, then fills them.
//! - `xrSuggestInteractionProfileBindings`, `xrAttachSessionActionSets`, `xrSyncActions`: the
//!   layer's grip-pose action rides on the app's calls (bindings appended for the same profile,
//!   set appended to the attach and to every sync; never a second sync). An app that has not
//!   attached after [`ATTACH_ALONE_AFTER_FRAMES`] frames gets the layer's set attached alone,
//!   synced after each `xrWaitFrame`.
//! - `xrPollEvent`: watches the session's state (joints are only active while FOCUSED).
//! - `xrWaitFrame`: after it returns, the layer locates VIEW and the grips in STAGE at the
//!   current time and pushes them to the hub (host time, `Consumer::push`, never blocking).
//!
//! If anything the layer adds makes a call fail, the app's original call is retried untouched.

use std::sync::atomic::Ordering;

use nalgebra::Isometry3;
use openxr_sys as sys;
use sys::pfn;
#[allow(unused_imports)]
use sys::Handle as _;
use xrfusion_ipc::{DevicePose, Role};

use super::{catch, entry, write_fixed};
use crate::convert::{self, IDENTITY};
use crate::ext::Ext;
use crate::state::{
    self, Attach, InstanceState, LayerActions, SessionState, CORE_PROFILES, PROFILES,
};

pub(crate) fn function(name: &str) -> Option<pfn::VoidFunction> {
    use super::void_fn as f;
    match name {
        "xrDestroyInstance" => f!(destroy_instance, pfn::DestroyInstance),
        "xrGetSystemProperties" => f!(get_system_properties, pfn::GetSystemProperties),
        "xrCreateSession" => f!(create_session, pfn::CreateSession),
        "xrDestroySession" => f!(destroy_session, pfn::DestroySession),
        "xrSuggestInteractionProfileBindings" => {
            f!(suggest_interaction_profile_bindings, pfn::SuggestInteractionProfileBindings)
        }
        "xrAttachSessionActionSets" => f!(attach_session_action_sets, pfn::AttachSessionActionSets),
        "xrSyncActions" => f!(sync_actions, pfn::SyncActions),
        "xrWaitFrame" => f!(wait_frame, pfn::WaitFrame),
        "xrBeginFrame" => f!(begin_frame, pfn::BeginFrame),
        "xrPollEvent" => f!(poll_event, pfn::PollEvent),
        _ => None,
    }
}

const MISSING: sys::Result = sys::Result::ERROR_FUNCTION_UNSUPPORTED;

// ---- calls the layer makes for itself --------------------------------------------------------

/// `base_from_space` at `time` from the runtime: `Ok(None)` when not both VALID bits are set;
/// errors (a bad base space, a bad time) are the runtime's.
pub(crate) fn locate(
    inst: &InstanceState,
    space: sys::Space,
    base: sys::Space,
    time: sys::Time,
) -> Result<Option<(Isometry3<f64>, sys::SpaceLocationFlags)>, sys::Result> {
    let f = inst.next.locate_space.ok_or(MISSING)?;
    let mut loc = sys::SpaceLocation {
        ty: sys::SpaceLocation::TYPE,
        next: std::ptr::null_mut(),
        location_flags: sys::SpaceLocationFlags::EMPTY,
        pose: IDENTITY,
    };
    // SAFETY: the runtime's xrLocateSpace with a valid out struct.
    let r = unsafe { f(space, base, time, &mut loc) };
    if r.into_raw() < 0 {
        return Err(r);
    }
    let valid =
        sys::SpaceLocationFlags::ORIENTATION_VALID | sys::SpaceLocationFlags::POSITION_VALID;
    if !loc.location_flags.contains(valid) {
        return Ok(None);
    }
    Ok(convert::pose_from_xr(&loc.pose).map(|p| (p, loc.location_flags)))
}

/// An XrTime as host `CLOCK_MONOTONIC` ns.
pub(crate) fn xr_to_host(inst: &InstanceState, t: sys::Time) -> i64 {
    if let (true, Some(f)) = (inst.plan.timespec, inst.next.convert_time_to_timespec) {
        let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: the runtime's conversion function with a valid out pointer.
        if unsafe { f(inst.handle, t, &mut ts) } == sys::Result::SUCCESS {
            return convert::timespec_to_ns(ts.tv_sec, ts.tv_nsec);
        }
    }
    t.as_nanos()
}

/// A host `CLOCK_MONOTONIC` ns time as XrTime.
pub(crate) fn host_to_xr(inst: &InstanceState, ns: i64) -> sys::Time {
    if let (true, Some(f)) = (inst.plan.timespec, inst.next.convert_timespec_to_time) {
        let (s, n) = convert::ns_to_timespec(ns);
        let ts = libc::timespec { tv_sec: s, tv_nsec: n };
        let mut t = sys::Time::from_nanos(0);
        // SAFETY: the runtime's conversion function with valid pointers.
        if unsafe { f(inst.handle, &ts, &mut t) } == sys::Result::SUCCESS {
            return t;
        }
    }
    sys::Time::from_nanos(ns)
}

fn path(inst: &InstanceState, s: &str) -> Option<sys::Path> {
    let f = inst.next.string_to_path?;
    let c = std::ffi::CString::new(s).ok()?;
    let mut p = sys::Path::NULL;
    // SAFETY: the runtime's xrStringToPath with a NUL-terminated string and a valid out pointer.
    (unsafe { f(inst.handle, c.as_ptr(), &mut p) } == sys::Result::SUCCESS).then_some(p)
}

/// The layer's action set and grip action on `inst`, created on first need.
fn ensure_actions(inst: &InstanceState) -> Option<LayerActions> {
    let mut slot = inst.actions.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(a) = *slot {
        return Some(a);
    }
    let create_set = inst.next.create_action_set?;
    let create_action = inst.next.create_action?;
    let hands = [path(inst, "/user/hand/left")?, path(inst, "/user/hand/right")?];
    let mut profiles = [(sys::Path::NULL, [sys::Path::NULL; 2]); PROFILES.len()];
    for (p, name) in profiles.iter_mut().zip(PROFILES) {
        *p = (
            path(inst, name)?,
            [
                path(inst, "/user/hand/left/input/grip/pose")?,
                path(inst, "/user/hand/right/input/grip/pose")?,
            ],
        );
    }
    let mut info = sys::ActionSetCreateInfo {
        ty: sys::ActionSetCreateInfo::TYPE,
        next: std::ptr::null(),
        action_set_name: [0; sys::MAX_ACTION_SET_NAME_SIZE],
        localized_action_set_name: [0; sys::MAX_LOCALIZED_ACTION_SET_NAME_SIZE],
        priority: 0,
    };
    write_fixed(&mut info.action_set_name, "xrfusion_layer");
    write_fixed(&mut info.localized_action_set_name, "xrfusion layer (device poses)");
    let mut set = sys::ActionSet::NULL;
    // SAFETY: the runtime's xrCreateActionSet with a valid create info and out pointer.
    if unsafe { create_set(inst.handle, &info, &mut set) } != sys::Result::SUCCESS {
        return None;
    }
    let mut ainfo = sys::ActionCreateInfo {
        ty: sys::ActionCreateInfo::TYPE,
        next: std::ptr::null(),
        action_name: [0; sys::MAX_ACTION_NAME_SIZE],
        action_type: sys::ActionType::POSE_INPUT,
        count_subaction_paths: 2,
        subaction_paths: hands.as_ptr(),
        localized_action_name: [0; sys::MAX_LOCALIZED_ACTION_NAME_SIZE],
    };
    write_fixed(&mut ainfo.action_name, "xrfusion_grip");
    write_fixed(&mut ainfo.localized_action_name, "xrfusion grip pose");
    let mut grip = sys::Action::NULL;
    // SAFETY: as above; `hands` outlives the call.
    if unsafe { create_action(set, &ainfo, &mut grip) } != sys::Result::SUCCESS {
        return None;
    }
    let a = LayerActions { set, grip, hands, profiles };
    *slot = Some(a);
    Some(a)
}

fn suggest_alone(
    inst: &InstanceState,
    a: &LayerActions,
    profile: sys::Path,
    paths: [sys::Path; 2],
) {
    let Some(f) = inst.next.suggest_interaction_profile_bindings else { return };
    let b = [
        sys::ActionSuggestedBinding { action: a.grip, binding: paths[0] },
        sys::ActionSuggestedBinding { action: a.grip, binding: paths[1] },
    ];
    let s = sys::InteractionProfileSuggestedBinding {
        ty: sys::InteractionProfileSuggestedBinding::TYPE,
        next: std::ptr::null(),
        interaction_profile: profile,
        count_suggested_bindings: 2,
        suggested_bindings: b.as_ptr(),
    };
    // SAFETY: the runtime's function with a valid struct whose array outlives the call.
    let _ = unsafe { f(inst.handle, &s) };
}

/// Creates the grip action spaces once our set is attached.
fn create_grips(s: &SessionState, a: &LayerActions) {
    let Some(f) = s.instance.next.create_action_space else { return };
    let mut spaces = [sys::Space::NULL; 2];
    for (sp, hand) in spaces.iter_mut().zip(a.hands) {
        let info = sys::ActionSpaceCreateInfo {
            ty: sys::ActionSpaceCreateInfo::TYPE,
            next: std::ptr::null(),
            action: a.grip,
            subaction_path: hand,
            pose_in_action_space: IDENTITY,
        };
        // SAFETY: the runtime's xrCreateActionSpace with valid pointers.
        if unsafe { f(s.handle, &info, sp) } != sys::Result::SUCCESS {
            *sp = sys::Space::NULL;
        }
    }
    *s.grips.lock().unwrap_or_else(|e| e.into_inner()) = Some(spaces);
}

fn reference_space(
    inst: &InstanceState,
    session: sys::Session,
    ty: sys::ReferenceSpaceType,
) -> sys::Space {
    let Some(f) = inst.next.create_reference_space else { return sys::Space::NULL };
    let info = sys::ReferenceSpaceCreateInfo {
        ty: sys::ReferenceSpaceCreateInfo::TYPE,
        next: std::ptr::null(),
        reference_space_type: ty,
        pose_in_reference_space: IDENTITY,
    };
    let mut sp = sys::Space::NULL;
    // SAFETY: the runtime's xrCreateReferenceSpace with valid pointers.
    if unsafe { f(session, &info, &mut sp) } == sys::Result::SUCCESS {
        sp
    } else {
        sys::Space::NULL
    }
}

fn destroy_space(inst: &InstanceState, sp: sys::Space) {
    if let (Some(f), false) = (inst.next.destroy_space, sp == sys::Space::NULL) {
        // SAFETY: a space the layer created and still owns.
        let _ = unsafe { f(sp) };
    }
}

fn release_session(s: &SessionState) {
    let inst = &s.instance;
    destroy_space(inst, s.stage);
    destroy_space(inst, s.view);
    if let Some(g) = *s.grips.lock().unwrap_or_else(|e| e.into_inner()) {
        g.into_iter().for_each(|sp| destroy_space(inst, sp));
    }
}

/// Locates the head and grips in STAGE now and queues them for the hub.
fn push_poses(s: &SessionState) {
    let inst = &s.instance;
    if s.stage == sys::Space::NULL {
        return;
    }
    let now = xrfusion_ipc::host_now_ns();
    let t = host_to_xr(inst, now);
    let tracked =
        sys::SpaceLocationFlags::ORIENTATION_TRACKED | sys::SpaceLocationFlags::POSITION_TRACKED;
    let grips = *s.grips.lock().unwrap_or_else(|e| e.into_inner());
    let [l, r] = grips.unwrap_or([sys::Space::NULL; 2]);
    let mut poses = Vec::with_capacity(3);
    for (sp, device, role) in [
        (s.view, "head", Role::Head),
        (l, "left_hand", Role::LeftHand),
        (r, "right_hand", Role::RightHand),
    ] {
        if sp == sys::Space::NULL {
            continue;
        }
        if let Ok(Some((p, flags))) = locate(inst, sp, s.stage, t) {
            if flags.contains(tracked) {
                let q = p.rotation.quaternion();
                poses.push(DevicePose {
                    device: device.into(),
                    role,
                    time_ns: now,
                    position: p.translation.vector.into(),
                    orientation: [q.i, q.j, q.k, q.w],
                });
            }
        }
    }
    if !poses.is_empty() {
        inst.hub.push(poses);
    }
}

// ---- hooks -----------------------------------------------------------------------------------

unsafe extern "system" fn destroy_instance(instance: sys::Instance) -> sys::Result {
    entry("xrDestroyInstance", || {
        let Some(inst) = state::instance(instance) else {
            return sys::Result::ERROR_HANDLE_INVALID;
        };
        let sessions = state::remove_instance(instance);
        let _ =
            catch(&inst, "xrDestroyInstance", || sessions.iter().for_each(|s| release_session(s)));
        match inst.next.destroy_instance {
            // SAFETY: forwarding the app's call.
            Some(f) => unsafe { f(instance) },
            None => MISSING,
        }
    })
}

/// Struct types of the emulated extensions' system properties.
fn property_ext(ty: sys::StructureType) -> Option<Ext> {
    match ty {
        sys::StructureType::SYSTEM_HAND_TRACKING_PROPERTIES_EXT => Some(Ext::HandTracking),
        sys::StructureType::SYSTEM_BODY_TRACKING_PROPERTIES_FB => Some(Ext::FbBody),
        sys::StructureType::SYSTEM_PROPERTIES_BODY_TRACKING_FULL_BODY_META => {
            Some(Ext::MetaFullBody)
        }
        sys::StructureType::SYSTEM_BODY_TRACKING_PROPERTIES_HTC => Some(Ext::HtcBody),
        sys::StructureType::SYSTEM_BODY_TRACKING_PROPERTIES_BD => Some(Ext::BdBody),
        _ => None,
    }
}

unsafe extern "system" fn get_system_properties(
    instance: sys::Instance,
    system: sys::SystemId,
    props: *mut sys::SystemProperties,
) -> sys::Result {
    entry("xrGetSystemProperties", || {
        let Some(inst) = state::instance(instance) else {
            return sys::Result::ERROR_HANDLE_INVALID;
        };
        let Some(f) = inst.next.get_system_properties else { return MISSING };
        if props.is_null() || inst.bypassed() {
            // SAFETY: forwarding the app's call untouched.
            return unsafe { f(instance, system, props) };
        }
        // The chain, in order, as (node, its original next).
        let mut chain: Vec<*mut sys::BaseOutStructure> = Vec::new();
        // SAFETY: the app's chain of output structs (API contract); bounded walk.
        unsafe {
            let mut n = (*props).next.cast::<sys::BaseOutStructure>();
            while !n.is_null() && chain.len() < 64 {
                chain.push(n);
                n = (*n).next;
            }
        }
        let ours = |n: *mut sys::BaseOutStructure| {
            // SAFETY: a node of the chain walked above.
            let ty = unsafe { (*n).ty };
            property_ext(ty).filter(|e| inst.plan.emulated.contains(*e))
        };
        let kept: Vec<_> = chain.iter().copied().filter(|&n| ours(n).is_none()).collect();
        // SAFETY: relinking valid nodes of the app's chain among themselves.
        unsafe {
            (*props).next = kept.first().map_or(std::ptr::null_mut(), |n| n.cast());
            for w in kept.windows(2) {
                (*w[0]).next = w[1];
            }
            if let Some(&last) = kept.last() {
                (*last).next = std::ptr::null_mut();
            }
        }
        // SAFETY: forwarding with the app's struct minus our nodes.
        let r = unsafe { f(instance, system, props) };
        // SAFETY: restoring the app's original chain exactly.
        unsafe {
            (*props).next = chain.first().map_or(std::ptr::null_mut(), |n| n.cast());
            for w in chain.windows(2) {
                (*w[0]).next = w[1];
            }
            if let Some(&last) = chain.last() {
                (*last).next = std::ptr::null_mut();
            }
        }
        if r.into_raw() < 0 {
            return r;
        }
        for &n in &chain {
            let Some(e) = ours(n) else { continue };
            // Supported whenever the app enabled it: the hub may start at any time, and an
            // absent hub is reported through isActive = false (platform.md 2.2).
            let v = sys::Bool32::from(inst.ext_enabled(e));
            // SAFETY: the node's type says which struct it is; each has the Bool32 right
            // after the header.
            unsafe {
                match e {
                    Ext::HandTracking => {
                        (*n.cast::<sys::SystemHandTrackingPropertiesEXT>()).supports_hand_tracking =
                            v
                    }
                    Ext::FbBody => {
                        (*n.cast::<sys::SystemBodyTrackingPropertiesFB>()).supports_body_tracking =
                            v
                    }
                    Ext::MetaFullBody => {
                        (*n.cast::<sys::SystemPropertiesBodyTrackingFullBodyMETA>())
                            .supports_full_body_tracking = v
                    }
                    Ext::HtcBody => {
                        (*n.cast::<sys::SystemBodyTrackingPropertiesHTC>()).supports_body_tracking =
                            v
                    }
                    Ext::BdBody => {
                        (*n.cast::<sys::SystemBodyTrackingPropertiesBD>()).supports_body_tracking =
                            v
                    }
                    Ext::HandTrackingDataSource => {}
                }
            }
        }
        r
    })
}

unsafe extern "system" fn create_session(
    instance: sys::Instance,
    info: *const sys::SessionCreateInfo,
    session: *mut sys::Session,
) -> sys::Result {
    entry("xrCreateSession", || {
        let Some(inst) = state::instance(instance) else {
            return sys::Result::ERROR_HANDLE_INVALID;
        };
        let Some(f) = inst.next.create_session else { return MISSING };
        // SAFETY: forwarding the app's call.
        let r = unsafe { f(instance, info, session) };
        if r.into_raw() < 0 {
            return r;
        }
        // SAFETY: success means the runtime wrote the handle.
        let handle = unsafe { *session };
        let _ = catch(&inst, "xrCreateSession", || {
            inst.maybe_test_panic("xrCreateSession");
            let mut stage = reference_space(&inst, handle, sys::ReferenceSpaceType::STAGE);
            if stage == sys::Space::NULL {
                crate::log("the runtime has no STAGE space; joints and poses use LOCAL");
                stage = reference_space(&inst, handle, sys::ReferenceSpaceType::LOCAL);
            }
            let view = reference_space(&inst, handle, sys::ReferenceSpaceType::VIEW);
            state::add_session(SessionState {
                handle,
                instance: inst.clone(),
                stage,
                view,
                attach: Default::default(),
                grips: Default::default(),
                frames: Default::default(),
                focused: Default::default(),
            });
        });
        r
    })
}

unsafe extern "system" fn destroy_session(session: sys::Session) -> sys::Result {
    entry("xrDestroySession", || {
        let Some(s) = state::remove_session(session) else {
            return match state::any_instance().and_then(|i| i.next.destroy_session) {
                // SAFETY: a session we never registered: forwarded untouched.
                Some(f) => unsafe { f(session) },
                None => sys::Result::ERROR_HANDLE_INVALID,
            };
        };
        let inst = s.instance.clone();
        let _ = catch(&inst, "xrDestroySession", || release_session(&s));
        match inst.next.destroy_session {
            // SAFETY: forwarding the app's call.
            Some(f) => unsafe { f(session) },
            None => MISSING,
        }
    })
}

unsafe extern "system" fn suggest_interaction_profile_bindings(
    instance: sys::Instance,
    suggested: *const sys::InteractionProfileSuggestedBinding,
) -> sys::Result {
    entry("xrSuggestInteractionProfileBindings", || {
        let Some(inst) = state::instance(instance) else {
            return sys::Result::ERROR_HANDLE_INVALID;
        };
        let Some(f) = inst.next.suggest_interaction_profile_bindings else { return MISSING };
        // SAFETY: forwarding the app's call untouched (also the fallback below).
        let forward = || unsafe { f(instance, suggested) };
        if suggested.is_null() || inst.bypassed() {
            return forward();
        }
        let extended = catch(&inst, "xrSuggestInteractionProfileBindings", || {
            inst.maybe_test_panic("xrSuggestInteractionProfileBindings");
            // SAFETY: non-null; the app's struct for this call.
            let s = unsafe { &*suggested };
            if s.ty != sys::InteractionProfileSuggestedBinding::TYPE
                || s.suggested_bindings.is_null()
                || s.count_suggested_bindings == 0
            {
                return None;
            }
            inst.app_profiles
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(s.interaction_profile.into_raw());
            let a = ensure_actions(&inst)?;
            let (_, paths) = *a.profiles.iter().find(|(p, _)| *p == s.interaction_profile)?;
            // SAFETY: the app's array of `count` bindings.
            let app = unsafe {
                std::slice::from_raw_parts(
                    s.suggested_bindings,
                    s.count_suggested_bindings as usize,
                )
            };
            let mut v = app.to_vec();
            v.extend(paths.map(|binding| sys::ActionSuggestedBinding { action: a.grip, binding }));
            Some((*s, v))
        })
        .flatten();
        let Some((mut s2, v)) = extended else { return forward() };
        s2.count_suggested_bindings = v.len() as u32;
        s2.suggested_bindings = v.as_ptr();
        // SAFETY: the app's struct with our longer array, which outlives the call.
        let r = unsafe { f(instance, &s2) };
        if r.into_raw() < 0 {
            return forward();
        }
        r
    })
}

unsafe extern "system" fn attach_session_action_sets(
    session: sys::Session,
    info: *const sys::SessionActionSetsAttachInfo,
) -> sys::Result {
    entry("xrAttachSessionActionSets", || {
        let Some(s) = state::session(session) else {
            return match state::any_instance().and_then(|i| i.next.attach_session_action_sets) {
                // SAFETY: a session we never registered: forwarded untouched.
                Some(f) => unsafe { f(session, info) },
                None => sys::Result::ERROR_HANDLE_INVALID,
            };
        };
        let inst = &s.instance;
        let Some(f) = inst.next.attach_session_action_sets else { return MISSING };
        // SAFETY: forwarding the app's call untouched (also the fallback below).
        let forward = || unsafe { f(session, info) };
        if info.is_null() || inst.bypassed() || s.attach() != Attach::None {
            return forward();
        }
        let extended = catch(inst, "xrAttachSessionActionSets", || {
            inst.maybe_test_panic("xrAttachSessionActionSets");
            // SAFETY: non-null; the app's struct for this call.
            let i = unsafe { &*info };
            if i.ty != sys::SessionActionSetsAttachInfo::TYPE || i.action_sets.is_null() {
                return None;
            }
            let a = ensure_actions(inst)?;
            suggest_missing_profiles(inst, &a);
            // SAFETY: the app's array of `count` sets.
            let app =
                unsafe { std::slice::from_raw_parts(i.action_sets, i.count_action_sets as usize) };
            let mut v = app.to_vec();
            v.push(a.set);
            Some((*i, v, a))
        })
        .flatten();
        let Some((mut i2, v, a)) = extended else {
            let r = forward();
            if r.into_raw() >= 0 {
                *s.attach.lock().unwrap_or_else(|e| e.into_inner()) = Attach::AppOnly;
            }
            return r;
        };
        i2.count_action_sets = v.len() as u32;
        i2.action_sets = v.as_ptr();
        // SAFETY: the app's struct with our longer array, which outlives the call.
        let r = unsafe { f(session, &i2) };
        if r.into_raw() < 0 {
            let r = forward();
            if r.into_raw() >= 0 {
                *s.attach.lock().unwrap_or_else(|e| e.into_inner()) = Attach::AppOnly;
            }
            return r;
        }
        *s.attach.lock().unwrap_or_else(|e| e.into_inner()) = Attach::WithApp;
        let _ = catch(inst, "xrAttachSessionActionSets", || create_grips(&s, &a));
        r
    })
}

/// Suggests the layer's bindings alone for the known profiles the app did not suggest (a
/// suggestion replaces earlier ones for its profile, so never for the app's own profiles).
fn suggest_missing_profiles(inst: &InstanceState, a: &LayerActions) {
    let app = inst.app_profiles.lock().unwrap_or_else(|e| e.into_inner()).clone();
    for (p, paths) in a.profiles.into_iter().take(CORE_PROFILES) {
        if !app.contains(&p.into_raw()) {
            suggest_alone(inst, a, p, paths);
        }
    }
}

/// Active sets on the stack for the common case (an app with a handful of sets).
const INLINE_SETS: usize = 15;

unsafe extern "system" fn sync_actions(
    session: sys::Session,
    info: *const sys::ActionsSyncInfo,
) -> sys::Result {
    entry("xrSyncActions", || {
        let Some(s) = state::session(session) else {
            return match state::any_instance().and_then(|i| i.next.sync_actions) {
                // SAFETY: a session we never registered: forwarded untouched.
                Some(f) => unsafe { f(session, info) },
                None => sys::Result::ERROR_HANDLE_INVALID,
            };
        };
        let inst = &s.instance;
        let Some(f) = inst.next.sync_actions else { return MISSING };
        // SAFETY: forwarding the app's call untouched (also the fallback below).
        let forward = || unsafe { f(session, info) };
        if info.is_null() || inst.bypassed() || s.attach() != Attach::WithApp {
            return forward();
        }
        let Some(a) = inst.actions() else { return forward() };
        // SAFETY: non-null; the app's struct for this call.
        let i = unsafe { &*info };
        let n = i.count_active_action_sets as usize;
        if i.ty != sys::ActionsSyncInfo::TYPE || (n > 0 && i.active_action_sets.is_null()) {
            return forward();
        }
        let ours = sys::ActiveActionSet { action_set: a.set, subaction_path: sys::Path::NULL };
        let app = if n == 0 {
            &[][..]
        } else {
            // SAFETY: the app's array of `n` active sets (non-null, checked above).
            unsafe { std::slice::from_raw_parts(i.active_action_sets, n) }
        };
        let mut inline = [ours; INLINE_SETS + 1];
        let heap: Vec<sys::ActiveActionSet>;
        let sets: &[sys::ActiveActionSet] = if n <= INLINE_SETS {
            inline[..n].copy_from_slice(app);
            &inline[..=n]
        } else {
            heap = app.iter().copied().chain([ours]).collect();
            &heap
        };
        let mut i2 = *i;
        i2.count_active_action_sets = sets.len() as u32;
        i2.active_action_sets = sets.as_ptr();
        // SAFETY: the app's struct with our longer array, which outlives the call.
        let r = unsafe { f(session, &i2) };
        if r.into_raw() < 0 && r != sys::Result::ERROR_SESSION_LOST {
            return forward();
        }
        r
    })
}

unsafe extern "system" fn wait_frame(
    session: sys::Session,
    info: *const sys::FrameWaitInfo,
    frame_state: *mut sys::FrameState,
) -> sys::Result {
    entry("xrWaitFrame", || {
        let Some(s) = state::session(session) else {
            return match state::any_instance().and_then(|i| i.next.wait_frame) {
                // SAFETY: a session we never registered: forwarded untouched.
                Some(f) => unsafe { f(session, info, frame_state) },
                None => sys::Result::ERROR_HANDLE_INVALID,
            };
        };
        let inst = &s.instance;
        let Some(f) = inst.next.wait_frame else { return MISSING };
        // SAFETY: forwarding the app's call.
        let r = unsafe { f(session, info, frame_state) };
        if r.into_raw() < 0 || inst.bypassed() {
            return r;
        }
        let _ = catch(inst, "xrWaitFrame", || {
            inst.maybe_test_panic("xrWaitFrame");
            s.frames.fetch_add(1, Ordering::Relaxed);
            if s.attach() == Attach::LayerAlone {
                sync_alone(&s);
            }
            push_poses(&s);
        });
        r
    })
}

fn sync_alone(s: &SessionState) {
    let inst = &s.instance;
    let (Some(f), Some(a)) = (inst.next.sync_actions, inst.actions()) else { return };
    let set = [sys::ActiveActionSet { action_set: a.set, subaction_path: sys::Path::NULL }];
    let info = sys::ActionsSyncInfo {
        ty: sys::ActionsSyncInfo::TYPE,
        next: std::ptr::null(),
        count_active_action_sets: 1,
        active_action_sets: set.as_ptr(),
    };
    // SAFETY: the runtime's xrSyncActions with a valid struct; the app never syncs (it never
    // attached), so this is the session's only sync.
    let _ = unsafe { f(s.handle, &info) };
}

unsafe extern "system" fn poll_event(
    instance: sys::Instance,
    buffer: *mut sys::EventDataBuffer,
) -> sys::Result {
    entry("xrPollEvent", || {
        let Some(inst) = state::instance(instance) else {
            return sys::Result::ERROR_HANDLE_INVALID;
        };
        let Some(f) = inst.next.poll_event else { return MISSING };
        // SAFETY: forwarding the app's call.
        let r = unsafe { f(instance, buffer) };
        if r != sys::Result::SUCCESS || buffer.is_null() {
            return r;
        }
        // SAFETY: the runtime filled the app's buffer; its header says which event it holds.
        let ty = unsafe { (*buffer).ty };
        if ty == sys::StructureType::EVENT_DATA_SESSION_STATE_CHANGED {
            // SAFETY: the type says it is this struct (the buffer is large enough for any).
            let e = unsafe { &*buffer.cast::<sys::EventDataSessionStateChanged>() };
            if let Some(s) = state::session(e.session) {
                s.focused.store(e.state == sys::SessionState::FOCUSED, Ordering::Relaxed);
            }
        }
        r
    })
}

/// Frames (`xrWaitFrame`s) an app gets to attach its own action sets before the layer decides
/// it uses none and attaches its set alone (an attach after that would fail for the app, so
/// leave lazy apps a second at 90 Hz).
pub const ATTACH_ALONE_AFTER_FRAMES: u64 = 90;

unsafe extern "system" fn begin_frame(
    session: sys::Session,
    info: *const sys::FrameBeginInfo,
) -> sys::Result {
    entry("xrBeginFrame", || {
        let Some(s) = state::session(session) else {
            return match state::any_instance().and_then(|i| i.next.begin_frame) {
                // SAFETY: a session we never registered: forwarded untouched.
                Some(f) => unsafe { f(session, info) },
                None => sys::Result::ERROR_HANDLE_INVALID,
            };
        };
        let inst = &s.instance;
        let Some(f) = inst.next.begin_frame else { return MISSING };
        if !inst.bypassed()
            && s.attach() == Attach::None
            && s.frames.load(Ordering::Relaxed) > ATTACH_ALONE_AFTER_FRAMES
        {
            // The app has not attached in its first second of frames: it does not use actions.
            let _ = catch(inst, "xrBeginFrame", || attach_alone(&s));
        }
        // SAFETY: forwarding the app's call.
        unsafe { f(session, info) }
    })
}

fn attach_alone(s: &SessionState) {
    let inst = &s.instance;
    let mut st = s.attach.lock().unwrap_or_else(|e| e.into_inner());
    if *st != Attach::None {
        return;
    }
    // Decided once: whatever happens, the layer does not try again.
    *st = Attach::AppOnly;
    let (Some(f), Some(a)) = (inst.next.attach_session_action_sets, ensure_actions(inst)) else {
        return;
    };
    suggest_missing_profiles(inst, &a);
    let sets = [a.set];
    let info = sys::SessionActionSetsAttachInfo {
        ty: sys::SessionActionSetsAttachInfo::TYPE,
        next: std::ptr::null(),
        count_action_sets: 1,
        action_sets: sets.as_ptr(),
    };
    // SAFETY: the runtime's function with a valid struct whose array outlives the call.
    if unsafe { f(s.handle, &info) } == sys::Result::SUCCESS {
        *st = Attach::LayerAlone;
        drop(st);
        create_grips(s, &a);
    }
}
