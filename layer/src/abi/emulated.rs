//! The functions of the emulated extensions: XR_EXT_hand_tracking (+ _data_source),
//! XR_FB_body_tracking (+ XR_META_body_tracking_full_body's joint set), XR_HTC_body_tracking
//! and XR_BD_body_tracking. The layer's own tracker handles never reach the runtime.
//!
//! Validation follows the specs (platform.md 2.4-2.8): a bad or destroyed handle (or one of
//! another tracker type) is `XR_ERROR_HANDLE_INVALID`; NULL pointers, wrong struct types, wrong
//! joint sets and joint counts are `XR_ERROR_VALIDATION_FAILURE`; a non-positive time is
//! `XR_ERROR_TIME_INVALID`; a bad base space is the runtime's own answer to `xrLocateSpace`.
//! Joints answer from the newest snapshot predicted to the query's time (converted to host
//! time), in the query's base space (the layer's STAGE space located in it at that time), and
//! only while the session is FOCUSED.

use openxr_sys as sys;
use sys::pfn;
#[allow(unused_imports)]
use sys::Handle as _;
use xrfusion_engine::skeleton::joint_sets::{
    JointSet, BD_BODY_JOINT_COUNT, FB_BODY_JOINT_COUNT, HTC_BODY_JOINT_COUNT,
    META_FULL_BODY_JOINT_COUNT,
};
use xrfusion_engine::skeleton::{Side, HAND_JOINT_COUNT};

use super::hooks::{locate, xr_to_host};
use super::{entry, find_in, find_out, hand_velocities};
use crate::ext::Ext;
use crate::joints;
use crate::prepared::JointsAt;
use crate::state::{self, InstanceState, SessionState, TrackerKind, TrackerState};

const VALIDATION: sys::Result = sys::Result::ERROR_VALIDATION_FAILURE;
const HANDLE: sys::Result = sys::Result::ERROR_HANDLE_INVALID;
/// `XR_BODY_JOINT_SET_FULL_BODY_META` (openxr-sys 0.13.1 names it `FULL_BODY_M`, a generator
/// bug; the raw value is unambiguous).
pub(super) const FULL_BODY_META: i32 = 1_000_274_000;
/// The BD joint set without arms has the first 16 joints.
const BD_WITHOUT_ARM_COUNT: usize = 16;

/// Which extension an emulated function belongs to.
pub(crate) fn owner(name: &str) -> Option<Ext> {
    match name {
        "xrCreateHandTrackerEXT" | "xrDestroyHandTrackerEXT" | "xrLocateHandJointsEXT" => {
            Some(Ext::HandTracking)
        }
        "xrCreateBodyTrackerFB"
        | "xrDestroyBodyTrackerFB"
        | "xrLocateBodyJointsFB"
        | "xrGetBodySkeletonFB" => Some(Ext::FbBody),
        "xrCreateBodyTrackerHTC"
        | "xrDestroyBodyTrackerHTC"
        | "xrLocateBodyJointsHTC"
        | "xrGetBodySkeletonHTC" => Some(Ext::HtcBody),
        "xrCreateBodyTrackerBD" | "xrDestroyBodyTrackerBD" | "xrLocateBodyJointsBD" => {
            Some(Ext::BdBody)
        }
        _ => None,
    }
}

pub(crate) fn function(name: &str) -> Option<pfn::VoidFunction> {
    use super::void_fn as f;
    match name {
        "xrCreateHandTrackerEXT" => f!(create_hand_tracker, pfn::CreateHandTrackerEXT),
        "xrDestroyHandTrackerEXT" => f!(destroy_hand_tracker, pfn::DestroyHandTrackerEXT),
        "xrLocateHandJointsEXT" => f!(locate_hand_joints, pfn::LocateHandJointsEXT),
        "xrCreateBodyTrackerFB" => f!(create_body_tracker_fb, pfn::CreateBodyTrackerFB),
        "xrDestroyBodyTrackerFB" => f!(destroy_body_tracker_fb, pfn::DestroyBodyTrackerFB),
        "xrLocateBodyJointsFB" => f!(locate_body_joints_fb, pfn::LocateBodyJointsFB),
        "xrGetBodySkeletonFB" => f!(get_body_skeleton_fb, pfn::GetBodySkeletonFB),
        "xrCreateBodyTrackerHTC" => f!(create_body_tracker_htc, pfn::CreateBodyTrackerHTC),
        "xrDestroyBodyTrackerHTC" => f!(destroy_body_tracker_htc, pfn::DestroyBodyTrackerHTC),
        "xrLocateBodyJointsHTC" => f!(locate_body_joints_htc, pfn::LocateBodyJointsHTC),
        "xrGetBodySkeletonHTC" => f!(get_body_skeleton_htc, pfn::GetBodySkeletonHTC),
        "xrCreateBodyTrackerBD" => f!(create_body_tracker_bd, pfn::CreateBodyTrackerBD),
        "xrDestroyBodyTrackerBD" => f!(destroy_body_tracker_bd, pfn::DestroyBodyTrackerBD),
        "xrLocateBodyJointsBD" => f!(locate_body_joints_bd, pfn::LocateBodyJointsBD),
        _ => None,
    }
}

/// Runs an emulated function's body; a panic switches the tracker's instance to bypass.
fn guarded(inst: &InstanceState, hook: &str, f: impl FnOnce() -> sys::Result) -> sys::Result {
    super::catch(inst, hook, || {
        inst.maybe_test_panic(hook);
        f()
    })
    .unwrap_or(sys::Result::ERROR_RUNTIME_FAILURE)
}

/// The session of a create call, checked.
fn session_for(
    session: sys::Session,
    ext: Ext,
) -> Result<std::sync::Arc<SessionState>, sys::Result> {
    let s = state::session(session).ok_or(HANDLE)?;
    if !s.instance.ext_enabled(ext) {
        return Err(sys::Result::ERROR_FUNCTION_UNSUPPORTED);
    }
    Ok(s)
}

/// Runs `f` on the snapshot's joints at `time` and `base_from_stage`, each `None` when
/// unavailable (no hub, bypass, a base space the runtime cannot locate now).
fn query<R>(
    t: &TrackerState,
    base: sys::Space,
    time: sys::Time,
    f: impl FnOnce(Option<&mut JointsAt>, Option<&nalgebra::Isometry3<f64>>) -> R,
) -> Result<R, sys::Result> {
    let inst = &t.session.instance;
    if time.as_nanos() <= 0 {
        return Err(sys::Result::ERROR_TIME_INVALID);
    }
    if base == sys::Space::NULL {
        return Err(HANDLE);
    }
    if inst.bypassed()
        || t.session.stage == sys::Space::NULL
        || !t.session.focused.load(std::sync::atomic::Ordering::Relaxed)
    {
        return Ok(f(None, None));
    }
    let Some(base_from_stage) = locate(inst, t.session.stage, base, time)?.map(|(p, _)| p) else {
        return Ok(f(None, None));
    };
    Ok(inst
        .hub
        .with_joints_at(xr_to_host(inst, time), |mut j| f(j.as_mut(), Some(&base_from_stage))))
}

/// The current time as XrTime (for skeleton calls that take none).
fn now(inst: &InstanceState) -> sys::Time {
    super::hooks::host_to_xr(inst, xrfusion_ipc::host_now_ns())
}

// ---- XR_EXT_hand_tracking --------------------------------------------------------------------

unsafe extern "system" fn create_hand_tracker(
    session: sys::Session,
    info: *const sys::HandTrackerCreateInfoEXT,
    out: *mut sys::HandTrackerEXT,
) -> sys::Result {
    entry("xrCreateHandTrackerEXT", || {
        let s = match session_for(session, Ext::HandTracking) {
            Ok(s) => s,
            Err(e) => return e,
        };
        let inst = s.instance.clone();
        guarded(&inst, "xrCreateHandTrackerEXT", || {
            if info.is_null() || out.is_null() {
                return VALIDATION;
            }
            // SAFETY: non-null; the app's struct for this call.
            let i = unsafe { &*info };
            if i.ty != sys::HandTrackerCreateInfoEXT::TYPE
                || i.hand_joint_set != sys::HandJointSetEXT::DEFAULT
            {
                return VALIDATION;
            }
            let Some(side) = joints::side_of(i.hand) else { return VALIDATION };
            let mut data_sources = None;
            if inst.ext_enabled(Ext::HandTrackingDataSource) {
                // SAFETY: the app's input chain.
                if let Some(p) = unsafe {
                    find_in(i.next, sys::StructureType::HAND_TRACKING_DATA_SOURCE_INFO_EXT)
                } {
                    // SAFETY: the node's type says it is this struct.
                    let d = unsafe { &*p.cast::<sys::HandTrackingDataSourceInfoEXT>() };
                    let n = d.requested_data_source_count as usize;
                    if n == 0 || d.requested_data_sources.is_null() {
                        return VALIDATION;
                    }
                    // SAFETY: the app's array of `n` sources.
                    let v: Vec<i32> =
                        unsafe { std::slice::from_raw_parts(d.requested_data_sources, n) }
                            .iter()
                            .map(|s| s.into_raw())
                            .collect();
                    let known = [
                        sys::HandTrackingDataSourceEXT::UNOBSTRUCTED.into_raw(),
                        sys::HandTrackingDataSourceEXT::CONTROLLER.into_raw(),
                    ];
                    if v.iter().any(|x| !known.contains(x)) {
                        return VALIDATION;
                    }
                    data_sources = Some(v);
                }
            }
            let h = state::add_tracker(TrackerState::new(
                TrackerKind::Hand(side),
                s.clone(),
                data_sources,
            ));
            // SAFETY: non-null (checked).
            unsafe { *out = sys::HandTrackerEXT::from_raw(h) };
            sys::Result::SUCCESS
        })
    })
}

unsafe extern "system" fn destroy_hand_tracker(t: sys::HandTrackerEXT) -> sys::Result {
    entry("xrDestroyHandTrackerEXT", || destroy(t.into_raw(), TrackerKind::Hand(Side::Left)))
}

fn destroy(raw: u64, kind: TrackerKind) -> sys::Result {
    if state::remove_tracker(raw, kind) {
        sys::Result::SUCCESS
    } else {
        HANDLE
    }
}

unsafe extern "system" fn locate_hand_joints(
    tracker: sys::HandTrackerEXT,
    info: *const sys::HandJointsLocateInfoEXT,
    locations: *mut sys::HandJointLocationsEXT,
) -> sys::Result {
    entry("xrLocateHandJointsEXT", || {
        let Some(t) = state::tracker(tracker.into_raw(), TrackerKind::Hand(Side::Left)) else {
            return HANDLE;
        };
        let TrackerKind::Hand(side) = t.kind else { return HANDLE };
        let inst = t.session.instance.clone();
        guarded(&inst, "xrLocateHandJointsEXT", || {
            if info.is_null() || locations.is_null() {
                return VALIDATION;
            }
            // SAFETY: non-null; the app's structs for this call.
            let (i, l) = unsafe { (&*info, &mut *locations) };
            if i.ty != sys::HandJointsLocateInfoEXT::TYPE
                || l.ty != sys::HandJointLocationsEXT::TYPE
                || l.joint_count as usize != HAND_JOINT_COUNT
                || l.joint_locations.is_null()
            {
                return VALIDATION;
            }
            // SAFETY: the app's output chain for this call.
            let Ok(vel_slice) = (unsafe { hand_velocities(l.next) }) else { return VALIDATION };
            let source_state = if inst.ext_enabled(Ext::HandTrackingDataSource) {
                // SAFETY: the app's output chain.
                unsafe { find_out(l.next, sys::StructureType::HAND_TRACKING_DATA_SOURCE_STATE_EXT) }
                    .map(|p| p.cast::<sys::HandTrackingDataSourceStateEXT>())
            } else {
                None
            };
            // SAFETY: the app's array of 26 joints (count checked).
            let out =
                unsafe { std::slice::from_raw_parts_mut(l.joint_locations, HAND_JOINT_COUNT) };
            let sources = t.data_sources.as_deref();
            let r = match query(&t, i.base_space, i.time, |j, base| {
                joints::fill_hand_at(j, side, base, sources, out, vel_slice)
            }) {
                Ok(r) => r,
                Err(e) => return e,
            };
            l.is_active = r.active.into();
            if let Some(st) = source_state {
                // SAFETY: the node's type says it is this struct.
                let st = unsafe { &mut *st };
                st.is_active = r.active.into();
                st.data_source = r.data_source;
            }
            sys::Result::SUCCESS
        })
    })
}

// ---- XR_FB_body_tracking / XR_META_body_tracking_full_body ------------------------------------

unsafe extern "system" fn create_body_tracker_fb(
    session: sys::Session,
    info: *const sys::BodyTrackerCreateInfoFB,
    out: *mut sys::BodyTrackerFB,
) -> sys::Result {
    entry("xrCreateBodyTrackerFB", || match session_for(session, Ext::FbBody) {
        // SAFETY: the app's pointers for this call.
        Ok(s) => unsafe { create_fb_tracker(s, info, out) },
        Err(e) => e,
    })
}

/// The layer's own FB body tracker on `s` (the app's create call, validated): for an emulated
/// XR_FB_body_tracking, and for XR_META_body_tracking_full_body's set the layer emulates on a
/// runtime whose own FB trackers lack it (`abi::native`).
///
/// # Safety
/// `info` and `out` are the app's pointers of an `xrCreateBodyTrackerFB` call (NULL or valid).
pub(super) unsafe fn create_fb_tracker(
    s: std::sync::Arc<SessionState>,
    info: *const sys::BodyTrackerCreateInfoFB,
    out: *mut sys::BodyTrackerFB,
) -> sys::Result {
    let inst = s.instance.clone();
    guarded(&inst, "xrCreateBodyTrackerFB", || {
        if info.is_null() || out.is_null() {
            return VALIDATION;
        }
        // SAFETY: non-null; the app's struct for this call.
        let i = unsafe { &*info };
        if i.ty != sys::BodyTrackerCreateInfoFB::TYPE {
            return VALIDATION;
        }
        let set = match i.body_joint_set {
            sys::BodyJointSetFB::DEFAULT => JointSet::FbBody,
            s if s.into_raw() == FULL_BODY_META && inst.ext_enabled(Ext::MetaFullBody) => {
                JointSet::MetaFullBody
            }
            _ => return VALIDATION,
        };
        let h = state::add_tracker(TrackerState::new(TrackerKind::Fb(set), s.clone(), None));
        // SAFETY: non-null (checked).
        unsafe { *out = sys::BodyTrackerFB::from_raw(h) };
        sys::Result::SUCCESS
    })
}

/// Whether `raw` is one of the layer's own FB body trackers.
pub(super) fn is_layer_fb_tracker(raw: u64) -> bool {
    state::tracker(raw, TrackerKind::Fb(JointSet::FbBody)).is_some()
}

pub(super) unsafe extern "system" fn destroy_body_tracker_fb(t: sys::BodyTrackerFB) -> sys::Result {
    entry("xrDestroyBodyTrackerFB", || destroy(t.into_raw(), TrackerKind::Fb(JointSet::FbBody)))
}

fn fb_count(set: JointSet) -> usize {
    match set {
        JointSet::MetaFullBody => META_FULL_BODY_JOINT_COUNT,
        _ => FB_BODY_JOINT_COUNT,
    }
}

pub(super) unsafe extern "system" fn locate_body_joints_fb(
    tracker: sys::BodyTrackerFB,
    info: *const sys::BodyJointsLocateInfoFB,
    locations: *mut sys::BodyJointLocationsFB,
) -> sys::Result {
    entry("xrLocateBodyJointsFB", || {
        let Some(t) = state::tracker(tracker.into_raw(), TrackerKind::Fb(JointSet::FbBody)) else {
            return HANDLE;
        };
        let TrackerKind::Fb(set) = t.kind else { return HANDLE };
        let inst = t.session.instance.clone();
        guarded(&inst, "xrLocateBodyJointsFB", || {
            if info.is_null() || locations.is_null() {
                return VALIDATION;
            }
            // SAFETY: non-null; the app's structs for this call.
            let (i, l) = unsafe { (&*info, &mut *locations) };
            let n = fb_count(set);
            if i.ty != sys::BodyJointsLocateInfoFB::TYPE
                || l.ty != sys::BodyJointLocationsFB::TYPE
                || l.joint_count as usize != n
                || l.joint_locations.is_null()
            {
                return VALIDATION;
            }
            // SAFETY: the app's array of `n` joints (count checked).
            let out = unsafe { std::slice::from_raw_parts_mut(l.joint_locations, n) };
            let fill = |mut j: Option<&mut JointsAt>, b: Option<&nalgebra::Isometry3<f64>>| {
                let height = joints::standing_eye_height_at(j.as_deref());
                (joints::fill_fb_at(j.as_deref_mut(), set, b, out), t.proportions_of_height(height))
            };
            let (active, proportions) = match query(&t, i.base_space, i.time, fill) {
                Ok(r) => r,
                Err(e) => return e,
            };
            l.is_active = active.into();
            l.confidence = if active { 1.0 } else { 0.0 };
            l.skeleton_changed_count = proportions.generation;
            l.time = i.time;
            sys::Result::SUCCESS
        })
    })
}

pub(super) unsafe extern "system" fn get_body_skeleton_fb(
    tracker: sys::BodyTrackerFB,
    skeleton: *mut sys::BodySkeletonFB,
) -> sys::Result {
    entry("xrGetBodySkeletonFB", || {
        let Some(t) = state::tracker(tracker.into_raw(), TrackerKind::Fb(JointSet::FbBody)) else {
            return HANDLE;
        };
        let TrackerKind::Fb(set) = t.kind else { return HANDLE };
        let inst = t.session.instance.clone();
        guarded(&inst, "xrGetBodySkeletonFB", || {
            if skeleton.is_null() {
                return VALIDATION;
            }
            // SAFETY: non-null; the app's struct for this call.
            let s = unsafe { &mut *skeleton };
            let n = fb_count(set);
            if s.ty != sys::BodySkeletonFB::TYPE
                || s.joint_count as usize != n
                || s.joints.is_null()
            {
                return VALIDATION;
            }
            let sk = if inst.bypassed() {
                None
            } else {
                inst.hub.skeleton_at(xrfusion_ipc::host_now_ns())
            };
            // SAFETY: the app's array of `n` joints (count checked).
            let out = unsafe { std::slice::from_raw_parts_mut(s.joints, n) };
            joints::fill_fb_skeleton(t.proportions(sk.as_ref()).eye_height_m, set, out);
            sys::Result::SUCCESS
        })
    })
}

// ---- XR_HTC_body_tracking --------------------------------------------------------------------

unsafe extern "system" fn create_body_tracker_htc(
    session: sys::Session,
    info: *const sys::BodyTrackerCreateInfoHTC,
    out: *mut sys::BodyTrackerHTC,
) -> sys::Result {
    entry("xrCreateBodyTrackerHTC", || {
        let s = match session_for(session, Ext::HtcBody) {
            Ok(s) => s,
            Err(e) => return e,
        };
        let inst = s.instance.clone();
        guarded(&inst, "xrCreateBodyTrackerHTC", || {
            if info.is_null() || out.is_null() {
                return VALIDATION;
            }
            // SAFETY: non-null; the app's struct for this call.
            let i = unsafe { &*info };
            if i.ty != sys::BodyTrackerCreateInfoHTC::TYPE
                || i.body_joint_set != sys::BodyJointSetHTC::FULL
            {
                return VALIDATION;
            }
            let h = state::add_tracker(TrackerState::new(TrackerKind::Htc, s.clone(), None));
            // SAFETY: non-null (checked).
            unsafe { *out = sys::BodyTrackerHTC::from_raw(h) };
            sys::Result::SUCCESS
        })
    })
}

unsafe extern "system" fn destroy_body_tracker_htc(t: sys::BodyTrackerHTC) -> sys::Result {
    entry("xrDestroyBodyTrackerHTC", || destroy(t.into_raw(), TrackerKind::Htc))
}

unsafe extern "system" fn locate_body_joints_htc(
    tracker: sys::BodyTrackerHTC,
    info: *const sys::BodyJointsLocateInfoHTC,
    locations: *mut sys::BodyJointLocationsHTC,
) -> sys::Result {
    entry("xrLocateBodyJointsHTC", || {
        let Some(t) = state::tracker(tracker.into_raw(), TrackerKind::Htc) else { return HANDLE };
        let inst = t.session.instance.clone();
        guarded(&inst, "xrLocateBodyJointsHTC", || {
            if info.is_null() || locations.is_null() {
                return VALIDATION;
            }
            // SAFETY: non-null; the app's structs for this call.
            let (i, l) = unsafe { (&*info, &mut *locations) };
            if i.ty != sys::BodyJointsLocateInfoHTC::TYPE
                || l.ty != sys::BodyJointLocationsHTC::TYPE
                || l.joint_location_count as usize != HTC_BODY_JOINT_COUNT
                || l.joint_locations.is_null()
            {
                return VALIDATION;
            }
            // SAFETY: the app's array of 26 joints (count checked).
            let out =
                unsafe { std::slice::from_raw_parts_mut(l.joint_locations, HTC_BODY_JOINT_COUNT) };
            let fill = |mut j: Option<&mut JointsAt>, b: Option<&nalgebra::Isometry3<f64>>| {
                let height = joints::standing_eye_height_at(j.as_deref());
                (joints::fill_htc_at(j.as_deref_mut(), b, out), t.proportions_of_height(height))
            };
            let ((_, combined, confidence), proportions) =
                match query(&t, i.base_space, i.time, fill) {
                    Ok(r) => r,
                    Err(e) => return e,
                };
            l.combined_location_flags = combined;
            l.confidence_level = confidence;
            l.skeleton_generation_id = proportions.generation;
            sys::Result::SUCCESS
        })
    })
}

unsafe extern "system" fn get_body_skeleton_htc(
    tracker: sys::BodyTrackerHTC,
    base_space: sys::Space,
    generation: u32,
    skeleton: *mut sys::BodySkeletonHTC,
) -> sys::Result {
    entry("xrGetBodySkeletonHTC", || {
        let Some(t) = state::tracker(tracker.into_raw(), TrackerKind::Htc) else { return HANDLE };
        let inst = t.session.instance.clone();
        guarded(&inst, "xrGetBodySkeletonHTC", || {
            // Only the generation the last locate reported: an older one's skeleton is gone.
            let current = t.proportions(None);
            if skeleton.is_null() || generation != current.generation {
                return VALIDATION;
            }
            // SAFETY: non-null; the app's struct for this call.
            let s = unsafe { &mut *skeleton };
            if s.ty != sys::BodySkeletonHTC::TYPE
                || s.joint_count as usize != HTC_BODY_JOINT_COUNT
                || s.joints.is_null()
            {
                return VALIDATION;
            }
            // SAFETY: the app's array of 26 joints (count checked).
            let out = unsafe { std::slice::from_raw_parts_mut(s.joints, HTC_BODY_JOINT_COUNT) };
            if let Err(e) = query(&t, base_space, now(&inst), |_, b| {
                joints::fill_htc_skeleton(current.eye_height_m, b, out)
            }) {
                return e;
            }
            sys::Result::SUCCESS
        })
    })
}

// ---- XR_BD_body_tracking ---------------------------------------------------------------------

unsafe extern "system" fn create_body_tracker_bd(
    session: sys::Session,
    info: *const sys::BodyTrackerCreateInfoBD,
    out: *mut sys::BodyTrackerBD,
) -> sys::Result {
    entry("xrCreateBodyTrackerBD", || {
        let s = match session_for(session, Ext::BdBody) {
            Ok(s) => s,
            Err(e) => return e,
        };
        let inst = s.instance.clone();
        guarded(&inst, "xrCreateBodyTrackerBD", || {
            if info.is_null() || out.is_null() {
                return VALIDATION;
            }
            // SAFETY: non-null; the app's struct for this call.
            let i = unsafe { &*info };
            if i.ty != sys::BodyTrackerCreateInfoBD::TYPE {
                return VALIDATION;
            }
            let count = match i.joint_set {
                sys::BodyJointSetBD::BODY_WITHOUT_ARM => BD_WITHOUT_ARM_COUNT,
                sys::BodyJointSetBD::FULL_BODY_JOINTS => BD_BODY_JOINT_COUNT,
                _ => return VALIDATION,
            };
            let h = state::add_tracker(TrackerState::new(TrackerKind::Bd(count), s.clone(), None));
            // SAFETY: non-null (checked).
            unsafe { *out = sys::BodyTrackerBD::from_raw(h) };
            sys::Result::SUCCESS
        })
    })
}

unsafe extern "system" fn destroy_body_tracker_bd(t: sys::BodyTrackerBD) -> sys::Result {
    entry("xrDestroyBodyTrackerBD", || destroy(t.into_raw(), TrackerKind::Bd(0)))
}

unsafe extern "system" fn locate_body_joints_bd(
    tracker: sys::BodyTrackerBD,
    info: *const sys::BodyJointsLocateInfoBD,
    locations: *mut sys::BodyJointLocationsBD,
) -> sys::Result {
    entry("xrLocateBodyJointsBD", || {
        let Some(t) = state::tracker(tracker.into_raw(), TrackerKind::Bd(0)) else { return HANDLE };
        let TrackerKind::Bd(n) = t.kind else { return HANDLE };
        let inst = t.session.instance.clone();
        guarded(&inst, "xrLocateBodyJointsBD", || {
            if info.is_null() || locations.is_null() {
                return VALIDATION;
            }
            // SAFETY: non-null; the app's structs for this call.
            let (i, l) = unsafe { (&*info, &mut *locations) };
            if i.ty != sys::BodyJointsLocateInfoBD::TYPE
                || l.ty != sys::BodyJointLocationsBD::TYPE
                || l.joint_location_count as usize != n
                || l.joint_locations.is_null()
            {
                return VALIDATION;
            }
            // SAFETY: the app's array of `n` joints (count checked).
            let out = unsafe { std::slice::from_raw_parts_mut(l.joint_locations, n) };
            let all = match query(&t, i.base_space, i.time, |j, b| joints::fill_bd_at(j, b, out)) {
                Ok(a) => a,
                Err(e) => return e,
            };
            l.all_joint_poses_tracked = all.into();
            sys::Result::SUCCESS
        })
    })
}
