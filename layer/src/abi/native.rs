//! XR_EXT_hand_tracking when the runtime has it natively and the app enabled it: the app's
//! trackers are the runtime's own handles and every call goes down the chain; on top of that,
//! each successful `xrLocateHandJointsEXT`
//!
//! 1. pushes the located joints to the hub (moved into the layer's STAGE space with
//!    `xrLocateSpace(stage, base)` at the query's time, the time converted to host time like the
//!    native device poses; never blocking: [`crate::hub::HubLink::push_hand`]), and
//! 2. when the hub's newest snapshot is fresh and its hand of that side comes from a fresh
//!    native hand ([`joints::has_native_hand`]), and the session is FOCUSED, overwrites the
//!    runtime's answer with the fused joints, predicted to the query's time, in its base space,
//!    with the spec's flags and the chained `XrHandJointVelocitiesEXT` filled.
//!
//! No hub, a dead hub, a stale snapshot or a hand the hub does not drive from the native data:
//! the runtime's answer is untouched. A runtime error is returned as it is, with nothing added.
//!
//! XR_FB_body_tracking (either FB joint set; META's on a runtime without
//! XR_META_body_tracking_full_body is the layer's own emulated tracker, its calls handed to
//! `abi::emulated`) the same way: each successful
//! `xrLocateBodyJointsFB` pushes the located body (valid joints in STAGE at the query's time,
//! tracked or not: [`crate::hub::HubLink::push_body`]), and while the hub's snapshot is fresh,
//! its body measured ([`joints::has_measured_body`]) and the session FOCUSED, the joints are the
//! fused ones, predicted to the query's time in its base space (the runtime's `confidence`,
//! `skeletonChangedCount` and `time` stay, as `xrGetBodySkeletonFB` stays the runtime's).
//!
//! XR_HTC_body_tracking and XR_BD_body_tracking (its 24-joint set) the same way, through the
//! same policy ([`answer_fused`]): each located body pushed, and the fused joints answered under
//! the same conditions, filled by the emulated extensions' own fillers
//! ([`joints::fill_htc_at`], [`joints::fill_bd_at`]) so the spec's flags are theirs: HTC's
//! `combinedLocationFlags` and `confidenceLevel` and BD's `allJointPosesTracked` then describe
//! the fused joints (HTC's `skeletonGenerationId` stays the runtime's, as
//! `xrGetBodySkeletonHTC` does). BD's 16-joint set (`BODY_WITHOUT_ARM`: joints 0-15 of the
//! 24, pelvis to head) is pushed as the 24-joint set with the arms (16-23) not valid, which the
//! hub leaves out, and answered with the fused body's first 16 joints
//! (`allJointPosesTracked` over those).

use std::sync::atomic::Ordering;

use openxr_sys as sys;
use sys::pfn;
#[allow(unused_imports)]
use sys::Handle as _;
use xrfusion_engine::skeleton::joint_sets::{BD_BODY_JOINT_COUNT, HTC_BODY_JOINT_COUNT};
use xrfusion_engine::skeleton::HAND_JOINT_COUNT;

use super::hooks::{locate, xr_to_host};
use super::{catch, entry, hand_velocities};
use crate::ext::Ext;
use crate::joints;
use crate::prepared::JointsAt;
use crate::state::{self, InstanceState, NativeBodyTracker, NativeHandTracker};

const MISSING: sys::Result = sys::Result::ERROR_FUNCTION_UNSUPPORTED;

/// XR_BD_body_tracking's `BODY_WITHOUT_ARM` set: the 24-joint set's first 16 (pelvis to head).
const BD_WITHOUT_ARM_JOINT_COUNT: usize = sys::BODY_JOINT_WITHOUT_ARM_COUNT_BD;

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
        "xrCreateBodyTrackerBD" => f!(create_body_tracker_bd, pfn::CreateBodyTrackerBD),
        "xrDestroyBodyTrackerBD" => f!(destroy_body_tracker_bd, pfn::DestroyBodyTrackerBD),
        "xrLocateBodyJointsBD" => f!(locate_body_joints_bd, pfn::LocateBodyJointsBD),
        _ => None,
    }
}

unsafe extern "system" fn create_hand_tracker(
    session: sys::Session,
    info: *const sys::HandTrackerCreateInfoEXT,
    out: *mut sys::HandTrackerEXT,
) -> sys::Result {
    entry("xrCreateHandTrackerEXT", || {
        let s = state::session(session);
        let Some(inst) = s.as_ref().map(|s| s.instance.clone()).or_else(state::any_instance) else {
            return sys::Result::ERROR_HANDLE_INVALID;
        };
        let Some(f) = inst.next.create_hand_tracker else { return MISSING };
        // SAFETY: the app's arguments, forwarded unchanged to the runtime's function.
        let r = unsafe { f(session, info, out) };
        if let (sys::Result::SUCCESS, Some(s), false) = (r, s, info.is_null() || out.is_null()) {
            catch(&inst, "xrCreateHandTrackerEXT", || {
                // SAFETY: non-null; the runtime accepted the struct and wrote the handle.
                let (hand, raw) = unsafe { ((*info).hand, (*out).into_raw()) };
                if let Some(side) = joints::side_of(hand) {
                    state::add_native_hand(raw, NativeHandTracker { side, session: s });
                }
            });
        }
        r
    })
}

unsafe extern "system" fn destroy_hand_tracker(t: sys::HandTrackerEXT) -> sys::Result {
    entry("xrDestroyHandTrackerEXT", || {
        let ours = state::native_hand(t.into_raw());
        let inst = ours.as_ref().map(|o| o.session.instance.clone()).or_else(state::any_instance);
        let Some(f) = inst.and_then(|i| i.next.destroy_hand_tracker) else { return MISSING };
        // SAFETY: the app's handle, forwarded unchanged.
        let r = unsafe { f(t) };
        if r == sys::Result::SUCCESS {
            state::remove_native_hand(t.into_raw());
        }
        r
    })
}

unsafe extern "system" fn locate_hand_joints(
    tracker: sys::HandTrackerEXT,
    info: *const sys::HandJointsLocateInfoEXT,
    locations: *mut sys::HandJointLocationsEXT,
) -> sys::Result {
    entry("xrLocateHandJointsEXT", || {
        let t = state::native_hand(tracker.into_raw());
        let Some(inst) =
            t.as_ref().map(|t| t.session.instance.clone()).or_else(state::any_instance)
        else {
            return sys::Result::ERROR_HANDLE_INVALID;
        };
        let Some(f) = inst.next.locate_hand_joints else { return MISSING };
        // SAFETY: the app's arguments, forwarded unchanged to the runtime's function.
        let r = unsafe { f(tracker, info, locations) };
        if let (sys::Result::SUCCESS, Some(t)) = (r, t) {
            if !info.is_null() && !locations.is_null() && !inst.bypassed() {
                catch(&inst, "xrLocateHandJointsEXT", || {
                    inst.maybe_test_panic("xrLocateHandJointsEXT");
                    // SAFETY: non-null, and valid: the runtime just answered the same call.
                    unsafe { feed_and_fuse(&inst, &t, &*info, &mut *locations) }
                });
            }
        }
        r
    })
}

/// Pushes the runtime's answer to the hub and overwrites it with the fused hand if the hub has
/// one from the native data.
///
/// # Safety
/// `l` is the app's output struct the runtime just filled successfully (its arrays and chain
/// valid for this call).
unsafe fn feed_and_fuse(
    inst: &InstanceState,
    t: &NativeHandTracker,
    i: &sys::HandJointsLocateInfoEXT,
    l: &mut sys::HandJointLocationsEXT,
) {
    let s = &t.session;
    if l.joint_count as usize != HAND_JOINT_COUNT
        || l.joint_locations.is_null()
        || s.stage == sys::Space::NULL
    {
        return;
    }
    let Ok(Some((base_from_stage, _))) = locate(inst, s.stage, i.base_space, i.time) else {
        return;
    };
    // SAFETY: the app's array of 26 joints (count checked), just written by the runtime.
    let out = unsafe { std::slice::from_raw_parts_mut(l.joint_locations, HAND_JOINT_COUNT) };
    let host = xr_to_host(inst, i.time);
    if l.is_active == sys::TRUE {
        inst.hub.push_hand(joints::native_hand(t.side, host, &base_from_stage, out));
    }
    if !s.focused.load(Ordering::Relaxed) {
        return;
    }
    // SAFETY: the app's output chain (valid: the runtime walked it); one the runtime accepted
    // has no wrong count.
    let vel = unsafe { hand_velocities(l.next) }.ok().flatten();
    let fused = inst.hub.with_joints_at(host, |j| match j {
        Some(mut j) if joints::has_native_hand(j.skeleton(), t.side) => {
            joints::fill_hand_at(Some(&mut j), t.side, Some(&base_from_stage), None, out, vel)
                .active
        }
        _ => false,
    });
    if fused {
        l.is_active = sys::TRUE;
    }
    inst.hub.note_native_answer(fused);
}

unsafe extern "system" fn create_body_tracker_fb(
    session: sys::Session,
    info: *const sys::BodyTrackerCreateInfoFB,
    out: *mut sys::BodyTrackerFB,
) -> sys::Result {
    entry("xrCreateBodyTrackerFB", || {
        // SAFETY: the app's struct, read only when non-null.
        let set = (!info.is_null()).then(|| unsafe { (*info).body_joint_set });
        let meta = set.is_some_and(|s| s.into_raw() == super::emulated::FULL_BODY_META);
        if meta {
            // A runtime without XR_META_body_tracking_full_body refuses its set: the layer
            // advertised it, so the layer serves that tracker itself.
            if let Some(s) = state::session(session) {
                let i = &s.instance;
                if i.plan.emulated.contains(Ext::MetaFullBody) && i.ext_enabled(Ext::MetaFullBody) {
                    // SAFETY: the app's pointers for this call.
                    return unsafe { super::emulated::create_fb_tracker(s, info, out) };
                }
            }
        }
        let set = match set {
            Some(sys::BodyJointSetFB::DEFAULT) => Some(whole(xrfusion_ipc::BodyJointSet::FbBody)),
            _ if meta => Some(whole(xrfusion_ipc::BodyJointSet::MetaFullBody)),
            _ => None,
        };
        let forward = |inst: &InstanceState| {
            let f = inst.next.create_body_tracker_fb?;
            // SAFETY: the app's arguments, forwarded unchanged to the runtime's function.
            let r = unsafe { f(session, info, out) };
            // SAFETY: non-null (checked); the runtime wrote the handle on success.
            let raw = (!out.is_null()).then(|| unsafe { (*out).into_raw() });
            Some((r, raw))
        };
        created_body_tracker("xrCreateBodyTrackerFB", session, forward, set)
    })
}

unsafe extern "system" fn destroy_body_tracker_fb(t: sys::BodyTrackerFB) -> sys::Result {
    if super::emulated::is_layer_fb_tracker(t.into_raw()) {
        // SAFETY: the app's handle, to the function that made it.
        return unsafe { super::emulated::destroy_body_tracker_fb(t) };
    }
    entry("xrDestroyBodyTrackerFB", || {
        destroyed_body_tracker(t.into_raw(), |inst| {
            // SAFETY: the app's handle, forwarded unchanged.
            inst.next.destroy_body_tracker_fb.map(|f| unsafe { f(t) })
        })
    })
}

unsafe extern "system" fn locate_body_joints_fb(
    tracker: sys::BodyTrackerFB,
    info: *const sys::BodyJointsLocateInfoFB,
    locations: *mut sys::BodyJointLocationsFB,
) -> sys::Result {
    if super::emulated::is_layer_fb_tracker(tracker.into_raw()) {
        // SAFETY: the app's arguments, to the layer's own tracker's function.
        return unsafe { super::emulated::locate_body_joints_fb(tracker, info, locations) };
    }
    entry("xrLocateBodyJointsFB", || {
        let t = state::native_body(tracker.into_raw());
        let Some(inst) =
            t.as_ref().map(|t| t.session.instance.clone()).or_else(state::any_instance)
        else {
            return sys::Result::ERROR_HANDLE_INVALID;
        };
        let Some(f) = inst.next.locate_body_joints_fb else { return MISSING };
        // SAFETY: the app's arguments, forwarded unchanged to the runtime's function.
        let r = unsafe { f(tracker, info, locations) };
        if let (sys::Result::SUCCESS, Some(t)) = (r, t) {
            if !info.is_null() && !locations.is_null() && !inst.bypassed() {
                catch(&inst, "xrLocateBodyJointsFB", || {
                    inst.maybe_test_panic("xrLocateBodyJointsFB");
                    // SAFETY: non-null, and valid: the runtime just answered the same call.
                    unsafe { feed_and_fuse_body(&inst, &t, &*info, &mut *locations) }
                });
            }
        }
        r
    })
}

/// `xrGetBodySkeletonFB`: the layer's own tracker's skeleton (META's set on a runtime without
/// it), otherwise the runtime's, untouched.
unsafe extern "system" fn get_body_skeleton_fb(
    tracker: sys::BodyTrackerFB,
    skeleton: *mut sys::BodySkeletonFB,
) -> sys::Result {
    if super::emulated::is_layer_fb_tracker(tracker.into_raw()) {
        // SAFETY: the app's arguments, to the layer's own tracker's function.
        return unsafe { super::emulated::get_body_skeleton_fb(tracker, skeleton) };
    }
    entry("xrGetBodySkeletonFB", || {
        let inst = state::native_body(tracker.into_raw())
            .map(|t| t.session.instance.clone())
            .or_else(state::any_instance);
        let Some(f) = inst.and_then(|i| i.next.get_body_skeleton_fb) else { return MISSING };
        // SAFETY: the app's arguments, forwarded unchanged to the runtime's function.
        unsafe { f(tracker, skeleton) }
    })
}

/// Pushes the runtime's body to the hub and overwrites it with the fused body if the hub has a
/// measured one.
///
/// # Safety
/// `l` is the app's output struct the runtime just filled successfully (its array valid for
/// `joint_count` joints).
unsafe fn feed_and_fuse_body(
    inst: &InstanceState,
    t: &NativeBodyTracker,
    i: &sys::BodyJointsLocateInfoFB,
    l: &mut sys::BodyJointLocationsFB,
) {
    let set = xrfusion_ipc::skeleton::engine_set(t.set);
    if l.joint_count as usize != set.count() || l.joint_locations.is_null() {
        return;
    }
    // SAFETY: the app's array of the set's joints (count checked), just written by the runtime.
    let out = unsafe { std::slice::from_raw_parts_mut(l.joint_locations, set.count()) };
    let active = l.is_active == sys::TRUE;
    let located = out.iter().map(|j| (j.location_flags, j.pose));
    let Some(at) = push_body(inst, t, i.base_space, i.time, active, located) else { return };
    answer_fused(inst, t, at, |j, base_from_stage| {
        let fused = joints::fill_fb_if_active_at(Some(j), set, Some(base_from_stage), out);
        if fused {
            l.is_active = sys::TRUE;
        }
        fused
    });
}

/// The fused answer to a native body query, the same for every body extension: while the
/// session is FOCUSED and the hub's snapshot is fresh with a measured body
/// ([`joints::has_measured_body`]) at `host` (the query's time), `fill` overwrites the app's
/// answer from it (the skeleton predicted to that time; the layer's STAGE in the query's base
/// space) and says whether it did (it leaves the runtime's answer when the fused body is
/// inactive). Notes which answer the app got (one log line per change).
fn answer_fused(
    inst: &InstanceState,
    t: &NativeBodyTracker,
    (base_from_stage, host): (nalgebra::Isometry3<f64>, i64),
    fill: impl FnOnce(&mut JointsAt, &nalgebra::Isometry3<f64>) -> bool,
) {
    if !t.session.focused.load(Ordering::Relaxed) {
        return;
    }
    let fused = inst.hub.with_joints_at(host, |j| match j {
        Some(mut j) if joints::has_measured_body(j.skeleton()) => fill(&mut j, &base_from_stage),
        _ => false,
    });
    inst.hub.note_native_body_answer(fused);
}

/// Pushes one located body of `t` (`located`: the set's joints in `base` at `time`, as the
/// runtime answered) to the hub when `active`; the layer's STAGE in `base` and the host time,
/// for the fused answer, or `None` when STAGE cannot be located there.
fn push_body(
    inst: &InstanceState,
    t: &NativeBodyTracker,
    base: sys::Space,
    time: sys::Time,
    active: bool,
    located: impl Iterator<Item = (sys::SpaceLocationFlags, sys::Posef)>,
) -> Option<(nalgebra::Isometry3<f64>, i64)> {
    let stage = t.session.stage;
    if stage == sys::Space::NULL {
        return None;
    }
    let Ok(Some((base_from_stage, _))) = locate(inst, stage, base, time) else { return None };
    let host = xr_to_host(inst, time);
    if active {
        inst.hub.push_body(joints::native_body(t.set, host, &base_from_stage, located));
    }
    Some((base_from_stage, host))
}

/// A hub joint set and all of its joints, for [`created_body_tracker`].
fn whole(set: xrfusion_ipc::BodyJointSet) -> (xrfusion_ipc::BodyJointSet, usize) {
    (set, xrfusion_ipc::skeleton::engine_set(set).count())
}

/// The forwarded create call of a native body tracker, recording the tracker when the runtime
/// made one the hub can be fed from (`set`: the hub's set and how many of its first joints the
/// tracker has; `None` for others).
fn created_body_tracker(
    name: &'static str,
    session: sys::Session,
    forward: impl FnOnce(&InstanceState) -> Option<(sys::Result, Option<u64>)>,
    set: Option<(xrfusion_ipc::BodyJointSet, usize)>,
) -> sys::Result {
    let s = state::session(session);
    let Some(inst) = s.as_ref().map(|s| s.instance.clone()).or_else(state::any_instance) else {
        return sys::Result::ERROR_HANDLE_INVALID;
    };
    let Some((r, raw)) = forward(&inst) else { return MISSING };
    if let (sys::Result::SUCCESS, Some(s), Some(raw), Some((set, joints))) = (r, s, raw, set) {
        let t = NativeBodyTracker { set, joints, session: s };
        catch(&inst, name, || state::add_native_body(raw, t));
    }
    r
}

/// The forwarded destroy call of a native body tracker.
fn destroyed_body_tracker(
    raw: u64,
    forward: impl FnOnce(&InstanceState) -> Option<sys::Result>,
) -> sys::Result {
    let ours = state::native_body(raw);
    let Some(inst) = ours.as_ref().map(|o| o.session.instance.clone()).or_else(state::any_instance)
    else {
        return MISSING;
    };
    let Some(r) = forward(&inst) else { return MISSING };
    if r == sys::Result::SUCCESS {
        state::remove_native_body(raw);
    }
    r
}

unsafe extern "system" fn create_body_tracker_htc(
    session: sys::Session,
    info: *const sys::BodyTrackerCreateInfoHTC,
    out: *mut sys::BodyTrackerHTC,
) -> sys::Result {
    entry("xrCreateBodyTrackerHTC", || {
        let forward = |inst: &InstanceState| {
            let f = inst.next.create_body_tracker_htc?;
            // SAFETY: the app's arguments, forwarded unchanged to the runtime's function.
            let r = unsafe { f(session, info, out) };
            // SAFETY: non-null (checked); the runtime wrote the handle on success.
            let raw = (!out.is_null()).then(|| unsafe { (*out).into_raw() });
            Some((r, raw))
        };
        let set = Some(whole(xrfusion_ipc::BodyJointSet::HtcBody));
        created_body_tracker("xrCreateBodyTrackerHTC", session, forward, set)
    })
}

unsafe extern "system" fn destroy_body_tracker_htc(t: sys::BodyTrackerHTC) -> sys::Result {
    entry("xrDestroyBodyTrackerHTC", || {
        destroyed_body_tracker(t.into_raw(), |inst| {
            // SAFETY: the app's handle, forwarded unchanged.
            inst.next.destroy_body_tracker_htc.map(|f| unsafe { f(t) })
        })
    })
}

unsafe extern "system" fn locate_body_joints_htc(
    tracker: sys::BodyTrackerHTC,
    info: *const sys::BodyJointsLocateInfoHTC,
    locations: *mut sys::BodyJointLocationsHTC,
) -> sys::Result {
    entry("xrLocateBodyJointsHTC", || {
        let t = state::native_body(tracker.into_raw());
        let Some(inst) =
            t.as_ref().map(|t| t.session.instance.clone()).or_else(state::any_instance)
        else {
            return sys::Result::ERROR_HANDLE_INVALID;
        };
        let Some(f) = inst.next.locate_body_joints_htc else { return MISSING };
        // SAFETY: the app's arguments, forwarded unchanged to the runtime's function.
        let r = unsafe { f(tracker, info, locations) };
        if let (sys::Result::SUCCESS, Some(t)) = (r, t) {
            if !info.is_null() && !locations.is_null() && !inst.bypassed() {
                catch(&inst, "xrLocateBodyJointsHTC", || {
                    inst.maybe_test_panic("xrLocateBodyJointsHTC");
                    // SAFETY: non-null, and valid: the runtime just answered the same call.
                    unsafe { feed_and_fuse_htc(&inst, &t, &*info, &mut *locations) }
                });
            }
        }
        r
    })
}

unsafe extern "system" fn create_body_tracker_bd(
    session: sys::Session,
    info: *const sys::BodyTrackerCreateInfoBD,
    out: *mut sys::BodyTrackerBD,
) -> sys::Result {
    entry("xrCreateBodyTrackerBD", || {
        // Both sets feed the hub's 24-joint one: the 16-joint set is its first 16 joints.
        // SAFETY: the app's struct, read only when non-null.
        let joints = match (!info.is_null()).then(|| unsafe { (*info).joint_set }) {
            Some(sys::BodyJointSetBD::FULL_BODY_JOINTS) => Some(BD_BODY_JOINT_COUNT),
            Some(sys::BodyJointSetBD::BODY_WITHOUT_ARM) => Some(BD_WITHOUT_ARM_JOINT_COUNT),
            _ => None,
        };
        let forward = |inst: &InstanceState| {
            let f = inst.next.create_body_tracker_bd?;
            // SAFETY: the app's arguments, forwarded unchanged to the runtime's function.
            let r = unsafe { f(session, info, out) };
            // SAFETY: non-null (checked); the runtime wrote the handle on success.
            let raw = (!out.is_null()).then(|| unsafe { (*out).into_raw() });
            Some((r, raw))
        };
        let set = joints.map(|n| (xrfusion_ipc::BodyJointSet::BdBody, n));
        created_body_tracker("xrCreateBodyTrackerBD", session, forward, set)
    })
}

unsafe extern "system" fn destroy_body_tracker_bd(t: sys::BodyTrackerBD) -> sys::Result {
    entry("xrDestroyBodyTrackerBD", || {
        destroyed_body_tracker(t.into_raw(), |inst| {
            // SAFETY: the app's handle, forwarded unchanged.
            inst.next.destroy_body_tracker_bd.map(|f| unsafe { f(t) })
        })
    })
}

unsafe extern "system" fn locate_body_joints_bd(
    tracker: sys::BodyTrackerBD,
    info: *const sys::BodyJointsLocateInfoBD,
    locations: *mut sys::BodyJointLocationsBD,
) -> sys::Result {
    entry("xrLocateBodyJointsBD", || {
        let t = state::native_body(tracker.into_raw());
        let Some(inst) =
            t.as_ref().map(|t| t.session.instance.clone()).or_else(state::any_instance)
        else {
            return sys::Result::ERROR_HANDLE_INVALID;
        };
        let Some(f) = inst.next.locate_body_joints_bd else { return MISSING };
        // SAFETY: the app's arguments, forwarded unchanged to the runtime's function.
        let r = unsafe { f(tracker, info, locations) };
        if let (sys::Result::SUCCESS, Some(t)) = (r, t) {
            if !info.is_null() && !locations.is_null() && !inst.bypassed() {
                catch(&inst, "xrLocateBodyJointsBD", || {
                    inst.maybe_test_panic("xrLocateBodyJointsBD");
                    // SAFETY: non-null, and valid: the runtime just answered the same call.
                    unsafe { feed_and_fuse_bd(&inst, &t, &*info, &mut *locations) }
                });
            }
        }
        r
    })
}

/// [`feed_and_fuse_body`] for XR_HTC_body_tracking: the fused joints are filled into a copy
/// first, so the runtime's answer stands whole when the fused body is inactive.
///
/// # Safety
/// `l` is the app's output struct the runtime just filled successfully (its array valid for
/// `joint_location_count` joints).
unsafe fn feed_and_fuse_htc(
    inst: &InstanceState,
    t: &NativeBodyTracker,
    i: &sys::BodyJointsLocateInfoHTC,
    l: &mut sys::BodyJointLocationsHTC,
) {
    let n = l.joint_location_count as usize;
    if n != HTC_BODY_JOINT_COUNT || l.joint_locations.is_null() {
        return;
    }
    // SAFETY: the app's array of 26 joints (count checked), just written by the runtime.
    let out = unsafe { std::slice::from_raw_parts_mut(l.joint_locations, n) };
    // HTC has no isActive: a body with no valid joint is not one.
    let active = !l.combined_location_flags.is_empty();
    let located = out.iter().map(|j| (j.location_flags, j.pose));
    let Some(at) = push_body(inst, t, i.base_space, i.time, active, located) else { return };
    answer_fused(inst, t, at, |j, base_from_stage| {
        let mut fused = [sys::BodyJointLocationHTC {
            location_flags: sys::SpaceLocationFlags::EMPTY,
            pose: crate::convert::IDENTITY,
        }; HTC_BODY_JOINT_COUNT];
        let (ok, combined, confidence) =
            joints::fill_htc_at(Some(j), Some(base_from_stage), &mut fused);
        if ok {
            out.copy_from_slice(&fused);
            l.combined_location_flags = combined;
            l.confidence_level = confidence;
        }
        ok
    });
}

/// [`feed_and_fuse_body`] for XR_BD_body_tracking, like [`feed_and_fuse_htc`], for either
/// set: the 16-joint set's body is pushed as the 24-joint set's with the arms not valid, and
/// answered with the fused body's first 16 joints.
///
/// # Safety
/// `l` is the app's output struct the runtime just filled successfully (its array valid for
/// `joint_location_count` joints).
unsafe fn feed_and_fuse_bd(
    inst: &InstanceState,
    t: &NativeBodyTracker,
    i: &sys::BodyJointsLocateInfoBD,
    l: &mut sys::BodyJointLocationsBD,
) {
    let n = t.joints;
    if l.joint_location_count as usize != n
        || n > BD_BODY_JOINT_COUNT
        || l.joint_locations.is_null()
    {
        return;
    }
    // SAFETY: the app's array of the tracker's joints (count checked), just written by the
    // runtime.
    let out = unsafe { std::slice::from_raw_parts_mut(l.joint_locations, n) };
    let valid = sys::SpaceLocationFlags::POSITION_VALID;
    let active = out.iter().any(|j| j.location_flags.contains(valid));
    let missing = (sys::SpaceLocationFlags::EMPTY, crate::convert::IDENTITY);
    let located = out
        .iter()
        .map(|j| (j.location_flags, j.pose))
        .chain((n..BD_BODY_JOINT_COUNT).map(|_| missing));
    let Some(at) = push_body(inst, t, i.base_space, i.time, active, located) else { return };
    answer_fused(inst, t, at, |j, base_from_stage| {
        let mut fused = [sys::BodyJointLocationBD {
            location_flags: sys::SpaceLocationFlags::EMPTY,
            pose: crate::convert::IDENTITY,
        }; BD_BODY_JOINT_COUNT];
        let fused = &mut fused[..n];
        // Any valid joint: the filler leaves every flag clear when the fused body is inactive.
        // Its allJointPosesTracked is over the `n` joints the app sees.
        let all_tracked = joints::fill_bd_at(Some(j), Some(base_from_stage), fused);
        let ok = fused[0].location_flags.contains(valid);
        if ok {
            out.copy_from_slice(fused);
            l.all_joint_poses_tracked = all_tracked.into();
        }
        ok
    });
}
