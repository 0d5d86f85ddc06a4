//! The C ABI of the mock runtime: the one exported symbol `xrNegotiateLoaderRuntimeInterface`,
//! the `xrGetInstanceProcAddr` it hands out, and every OpenXR entry point behind it. This module
//! (and [`vulkan`]) is the only place with `unsafe`: each function checks and decodes its
//! pointers and structs (`XR_ERROR_VALIDATION_FAILURE` for a NULL required pointer or a wrong
//! `type`), calls the safe [`crate::runtime`], and encodes the answer. Every entry point runs
//! inside [`guard`], which catches panics (they become `XR_ERROR_RUNTIME_FAILURE`, never an
//! unwind into C) and counts calls and error codes for the report.
#![allow(unsafe_code)]

mod vulkan;

use std::ffi::{c_char, c_void, CStr};
use std::panic::{catch_unwind, AssertUnwindSafe};

use openxr_sys as xr;
use openxr_sys::loader::{
    LoaderInterfaceStructureType as LoaderTy, XrNegotiateLoaderInfo, XrNegotiateRuntimeRequest,
};
use openxr_sys::pfn;
use openxr_sys::Handle as _;

use crate::config::Config;
use crate::runtime::{
    self, offered_extensions, pose_from_xr, pose_to_xr, with, BodyExt, BodyJointOut, Event,
    Graphics, InstanceInfo, Layer, SubImage, SwapchainParams, XrResult, MAX_IMAGE_SIZE, MAX_LAYERS,
    RECOMMENDED_HEIGHT, RECOMMENDED_WIDTH, RUNTIME_NAME, SYSTEM_NAME, VENDOR_ID,
};

type R = XrResult<xr::Result>;
const OK: R = Ok(xr::Result::SUCCESS);
const INVALID: xr::Result = xr::Result::ERROR_VALIDATION_FAILURE;

/// Runs one entry point: counts the call (before it runs, so `xrDestroyInstance` is in the
/// report it writes), catches panics, and counts any error code.
fn guard(name: &'static str, f: impl FnOnce() -> R) -> xr::Result {
    let count = |code: Option<xr::Result>, panicked: bool| {
        catch_unwind(AssertUnwindSafe(|| {
            with(|rt| match code {
                None => rt.report.call(name),
                Some(code) => {
                    if panicked {
                        rt.report.panics += 1;
                    }
                    if code.into_raw() < 0 {
                        rt.report.error(name, &result_name(code));
                    }
                }
            })
        }))
        .is_ok()
    };
    if !count(None, false) {
        return xr::Result::ERROR_RUNTIME_FAILURE;
    }
    let (code, panicked) = match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(c)) => (c, false),
        Ok(Err(e)) => (e, false),
        Err(_) => (xr::Result::ERROR_RUNTIME_FAILURE, true),
    };
    if !count(Some(code), panicked) {
        return xr::Result::ERROR_RUNTIME_FAILURE;
    }
    code
}

/// `XR_ERROR_...` name of a result (`XR_UNKNOWN_FAILURE_n` / `XR_UNKNOWN_SUCCESS_n` if unknown).
pub fn result_name(r: xr::Result) -> String {
    let d = format!("{r:?}");
    if d.starts_with(|c: char| c.is_ascii_uppercase()) {
        format!("XR_{d}")
    } else if r.into_raw() < 0 {
        format!("XR_UNKNOWN_FAILURE_{}", r.into_raw())
    } else {
        format!("XR_UNKNOWN_SUCCESS_{}", r.into_raw())
    }
}

fn check_ty(actual: xr::StructureType, expected: xr::StructureType) -> XrResult<()> {
    if actual == expected {
        Ok(())
    } else {
        Err(INVALID)
    }
}

/// A required input struct.
///
/// # Safety
/// `p` is NULL or points to a valid `T` for the duration of the call (the caller's contract).
unsafe fn input<'a, T>(p: *const T) -> XrResult<&'a T> {
    // SAFETY: non-NULL pointers passed by the app point to valid structs (OpenXR valid usage).
    unsafe { p.as_ref() }.ok_or(INVALID)
}

/// A required output struct.
///
/// # Safety
/// `p` is NULL or points to a valid, writable `T`.
unsafe fn output<'a, T>(p: *mut T) -> XrResult<&'a mut T> {
    // SAFETY: as for `input`, and the app does not alias output structs during the call.
    unsafe { p.as_mut() }.ok_or(INVALID)
}

/// A NUL-terminated UTF-8 string argument.
///
/// # Safety
/// `p` is NULL or a NUL-terminated string.
unsafe fn c_string(p: *const c_char) -> XrResult<String> {
    if p.is_null() {
        return Err(INVALID);
    }
    // SAFETY: checked non-NULL; the caller guarantees termination.
    let s = unsafe { CStr::from_ptr(p) };
    s.to_str().map(str::to_string).map_err(|_| INVALID)
}

/// A string in a fixed-size `char` array (must hold its NUL).
fn fixed_string(a: &[c_char]) -> XrResult<String> {
    let bytes: Vec<u8> = a.iter().take_while(|c| **c != 0).map(|c| *c as u8).collect();
    if bytes.len() == a.len() {
        return Err(INVALID);
    }
    String::from_utf8(bytes).map_err(|_| INVALID)
}

fn write_fixed(dst: &mut [c_char], s: &str) {
    let n = s.len().min(dst.len().saturating_sub(1));
    for (d, b) in dst.iter_mut().zip(s.as_bytes()[..n].iter()) {
        *d = *b as c_char;
    }
    if let Some(z) = dst.get_mut(n) {
        *z = 0;
    }
}

/// The two-call idiom for arrays: writes the count, and the items when `cap` is large enough;
/// `fill` writes one element (checking its `type` where it has one).
///
/// # Safety
/// `count` is NULL or writable; `out` is NULL or points to `cap` writable elements.
unsafe fn two_call<T>(
    len: usize,
    cap: u32,
    count: *mut u32,
    out: *mut T,
    mut fill: impl FnMut(&mut T, usize) -> XrResult<()>,
) -> R {
    // SAFETY: forwarded contract.
    let count = unsafe { output(count) }?;
    *count = len as u32;
    if cap == 0 {
        return OK;
    }
    if (cap as usize) < len {
        return Err(xr::Result::ERROR_SIZE_INSUFFICIENT);
    }
    if out.is_null() {
        return Err(INVALID);
    }
    // SAFETY: `out` points to at least `cap >= len` elements.
    let items = unsafe { std::slice::from_raw_parts_mut(out, len) };
    for (i, it) in items.iter_mut().enumerate() {
        fill(it, i)?;
    }
    OK
}

/// The two-call idiom for strings (the count includes the NUL).
///
/// # Safety
/// As for [`two_call`].
unsafe fn two_call_str(s: &str, cap: u32, count: *mut u32, buf: *mut c_char) -> R {
    let bytes: Vec<u8> = s.bytes().chain(std::iter::once(0)).collect();
    // SAFETY: forwarded contract.
    unsafe {
        two_call(bytes.len(), cap, count, buf, |c, i| {
            *c = bytes[i] as c_char;
            Ok(())
        })
    }
}

/// Finds a struct of type `ty` in an input `next` chain.
///
/// # Safety
/// `next` is NULL or a valid chain of OpenXR structs.
unsafe fn find_in<T>(mut next: *const c_void, ty: xr::StructureType) -> Option<&'static T> {
    while !next.is_null() {
        // SAFETY: every chained struct starts with `type` and `next` (BaseInStructure layout).
        let base = unsafe { &*(next as *const xr::BaseInStructure) };
        if base.ty == ty {
            // SAFETY: the struct type identifies the struct, so `next` points to a `T`.
            return Some(unsafe { &*(next as *const T) });
        }
        next = base.next as *const c_void;
    }
    None
}

/// Finds a struct of type `ty` in an output `next` chain.
///
/// # Safety
/// `next` is NULL or a valid chain of writable OpenXR structs.
unsafe fn find_out<T>(mut next: *mut c_void, ty: xr::StructureType) -> Option<&'static mut T> {
    while !next.is_null() {
        // SAFETY: every chained struct starts with `type` and `next` (BaseOutStructure layout).
        let base = unsafe { &mut *(next as *mut xr::BaseOutStructure) };
        if base.ty == ty {
            // SAFETY: the struct type identifies the struct.
            return Some(unsafe { &mut *(next as *mut T) });
        }
        next = base.next as *mut c_void;
    }
    None
}

/// A handle argument: `XR_NULL_HANDLE` is invalid.
fn h(raw: u64) -> XrResult<u64> {
    if raw == 0 {
        Err(xr::Result::ERROR_HANDLE_INVALID)
    } else {
        Ok(raw)
    }
}

fn xr_bool(b: bool) -> xr::Bool32 {
    if b {
        xr::TRUE
    } else {
        xr::FALSE
    }
}

fn vec3(v: &nalgebra::Vector3<f64>) -> xr::Vector3f {
    xr::Vector3f { x: v.x as f32, y: v.y as f32, z: v.z as f32 }
}

// ---- negotiation and gipa -----------------------------------------------------------------

/// The runtime's only exported symbol. Strict: rejects any loader info or request header that
/// is not exactly the version-1 interface.
///
/// # Safety
/// Called by the OpenXR loader with valid pointers (checked for NULL anyway).
#[no_mangle]
pub unsafe extern "system" fn xrNegotiateLoaderRuntimeInterface(
    info: *const XrNegotiateLoaderInfo,
    request: *mut XrNegotiateRuntimeRequest,
) -> xr::Result {
    guard("xrNegotiateLoaderRuntimeInterface", || {
        // SAFETY: loader-provided pointers, NULL-checked by `input`/`output`.
        let info = unsafe { input(info) }.map_err(|_| xr::Result::ERROR_INITIALIZATION_FAILED)?;
        // SAFETY: as above.
        let req =
            unsafe { output(request) }.map_err(|_| xr::Result::ERROR_INITIALIZATION_FAILED)?;
        let fail = Err(xr::Result::ERROR_INITIALIZATION_FAILED);
        if info.ty != LoaderTy::LOADER_INFO
            || info.struct_version != XrNegotiateLoaderInfo::VERSION
            || info.struct_size != std::mem::size_of::<XrNegotiateLoaderInfo>()
        {
            return fail;
        }
        if req.ty != LoaderTy::RUNTIME_REQUEST
            || req.struct_version != XrNegotiateRuntimeRequest::VERSION
            || req.struct_size != std::mem::size_of::<XrNegotiateRuntimeRequest>()
        {
            return fail;
        }
        let iv = xr::loader::CURRENT_LOADER_RUNTIME_VERSION;
        if info.min_interface_version > iv || info.max_interface_version < iv {
            return fail;
        }
        let api = xr::Version::new(1, 0, 0);
        if info.min_api_version > xr::Version::new(1, 0x3ff, 0xfff) || info.max_api_version < api {
            return fail;
        }
        // 1.0 is what both the Debian 1.0.20 loader and current loaders accept from runtimes.
        let api = if info.max_api_version >= xr::Version::new(1, 1, 0) {
            xr::Version::new(1, 1, 0)
        } else {
            api
        };
        req.runtime_interface_version = iv;
        req.runtime_api_version = api;
        req.get_instance_proc_addr = Some(get_instance_proc_addr);
        OK
    })
}

/// Which instance extension a function needs (`None`: core, `Global`: callable without an instance).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Needs {
    Global,
    Core,
    Vulkan,
    Vulkan2,
    Timespec,
    Hand,
    FbBody,
    HtcBody,
    BdBody,
}

macro_rules! void {
    ($f:path as $t:ty) => {{
        let p: $t = $f;
        // SAFETY: function pointers share one size and representation; the caller casts it back
        // to `$t` (the type the name stands for) before calling it.
        unsafe { std::mem::transmute::<$t, pfn::VoidFunction>(p) }
    }};
}

fn lookup(name: &str) -> Option<(Needs, pfn::VoidFunction)> {
    use Needs::*;
    Some(match name {
        "xrGetInstanceProcAddr" => {
            (Core, void!(get_instance_proc_addr as pfn::GetInstanceProcAddr))
        }
        "xrEnumerateInstanceExtensionProperties" => (
            Global,
            void!(
                enumerate_instance_extension_properties
                    as pfn::EnumerateInstanceExtensionProperties
            ),
        ),
        "xrEnumerateApiLayerProperties" => {
            (Global, void!(enumerate_api_layer_properties as pfn::EnumerateApiLayerProperties))
        }
        "xrCreateInstance" => (Global, void!(create_instance as pfn::CreateInstance)),
        "xrDestroyInstance" => (Core, void!(destroy_instance as pfn::DestroyInstance)),
        "xrGetInstanceProperties" => {
            (Core, void!(get_instance_properties as pfn::GetInstanceProperties))
        }
        "xrPollEvent" => (Core, void!(poll_event as pfn::PollEvent)),
        "xrResultToString" => (Core, void!(result_to_string as pfn::ResultToString)),
        "xrStructureTypeToString" => {
            (Core, void!(structure_type_to_string as pfn::StructureTypeToString))
        }
        "xrGetSystem" => (Core, void!(get_system as pfn::GetSystem)),
        "xrGetSystemProperties" => (Core, void!(get_system_properties as pfn::GetSystemProperties)),
        "xrEnumerateEnvironmentBlendModes" => {
            (Core, void!(enumerate_blend_modes as pfn::EnumerateEnvironmentBlendModes))
        }
        "xrCreateSession" => (Core, void!(create_session as pfn::CreateSession)),
        "xrDestroySession" => (Core, void!(destroy_session as pfn::DestroySession)),
        "xrEnumerateReferenceSpaces" => {
            (Core, void!(enumerate_reference_spaces as pfn::EnumerateReferenceSpaces))
        }
        "xrCreateReferenceSpace" => {
            (Core, void!(create_reference_space as pfn::CreateReferenceSpace))
        }
        "xrGetReferenceSpaceBoundsRect" => {
            (Core, void!(get_reference_space_bounds_rect as pfn::GetReferenceSpaceBoundsRect))
        }
        "xrCreateActionSpace" => (Core, void!(create_action_space as pfn::CreateActionSpace)),
        "xrLocateSpace" => (Core, void!(locate_space as pfn::LocateSpace)),
        "xrDestroySpace" => (Core, void!(destroy_space as pfn::DestroySpace)),
        "xrEnumerateViewConfigurations" => {
            (Core, void!(enumerate_view_configurations as pfn::EnumerateViewConfigurations))
        }
        "xrGetViewConfigurationProperties" => {
            (Core, void!(get_view_configuration_properties as pfn::GetViewConfigurationProperties))
        }
        "xrEnumerateViewConfigurationViews" => (
            Core,
            void!(enumerate_view_configuration_views as pfn::EnumerateViewConfigurationViews),
        ),
        "xrEnumerateSwapchainFormats" => {
            (Core, void!(enumerate_swapchain_formats as pfn::EnumerateSwapchainFormats))
        }
        "xrCreateSwapchain" => (Core, void!(create_swapchain as pfn::CreateSwapchain)),
        "xrDestroySwapchain" => (Core, void!(destroy_swapchain as pfn::DestroySwapchain)),
        "xrEnumerateSwapchainImages" => {
            (Core, void!(enumerate_swapchain_images as pfn::EnumerateSwapchainImages))
        }
        "xrAcquireSwapchainImage" => {
            (Core, void!(acquire_swapchain_image as pfn::AcquireSwapchainImage))
        }
        "xrWaitSwapchainImage" => (Core, void!(wait_swapchain_image as pfn::WaitSwapchainImage)),
        "xrReleaseSwapchainImage" => {
            (Core, void!(release_swapchain_image as pfn::ReleaseSwapchainImage))
        }
        "xrBeginSession" => (Core, void!(begin_session as pfn::BeginSession)),
        "xrEndSession" => (Core, void!(end_session as pfn::EndSession)),
        "xrRequestExitSession" => (Core, void!(request_exit_session as pfn::RequestExitSession)),
        "xrWaitFrame" => (Core, void!(wait_frame as pfn::WaitFrame)),
        "xrBeginFrame" => (Core, void!(begin_frame as pfn::BeginFrame)),
        "xrEndFrame" => (Core, void!(end_frame as pfn::EndFrame)),
        "xrLocateViews" => (Core, void!(locate_views as pfn::LocateViews)),
        "xrStringToPath" => (Core, void!(string_to_path as pfn::StringToPath)),
        "xrPathToString" => (Core, void!(path_to_string as pfn::PathToString)),
        "xrCreateActionSet" => (Core, void!(create_action_set as pfn::CreateActionSet)),
        "xrDestroyActionSet" => (Core, void!(destroy_action_set as pfn::DestroyActionSet)),
        "xrCreateAction" => (Core, void!(create_action as pfn::CreateAction)),
        "xrDestroyAction" => (Core, void!(destroy_action as pfn::DestroyAction)),
        "xrSuggestInteractionProfileBindings" => (
            Core,
            void!(suggest_interaction_profile_bindings as pfn::SuggestInteractionProfileBindings),
        ),
        "xrAttachSessionActionSets" => {
            (Core, void!(attach_session_action_sets as pfn::AttachSessionActionSets))
        }
        "xrGetCurrentInteractionProfile" => {
            (Core, void!(get_current_interaction_profile as pfn::GetCurrentInteractionProfile))
        }
        "xrGetActionStateBoolean" => {
            (Core, void!(get_action_state_boolean as pfn::GetActionStateBoolean))
        }
        "xrGetActionStateFloat" => {
            (Core, void!(get_action_state_float as pfn::GetActionStateFloat))
        }
        "xrGetActionStateVector2f" => {
            (Core, void!(get_action_state_vector2f as pfn::GetActionStateVector2f))
        }
        "xrGetActionStatePose" => (Core, void!(get_action_state_pose as pfn::GetActionStatePose)),
        "xrSyncActions" => (Core, void!(sync_actions as pfn::SyncActions)),
        "xrEnumerateBoundSourcesForAction" => {
            (Core, void!(enumerate_bound_sources_for_action as pfn::EnumerateBoundSourcesForAction))
        }
        "xrGetInputSourceLocalizedName" => {
            (Core, void!(get_input_source_localized_name as pfn::GetInputSourceLocalizedName))
        }
        "xrApplyHapticFeedback" => (Core, void!(apply_haptic_feedback as pfn::ApplyHapticFeedback)),
        "xrStopHapticFeedback" => (Core, void!(stop_haptic_feedback as pfn::StopHapticFeedback)),
        "xrGetVulkanInstanceExtensionsKHR" => {
            (Vulkan, void!(vulkan::instance_extensions as pfn::GetVulkanInstanceExtensionsKHR))
        }
        "xrGetVulkanDeviceExtensionsKHR" => {
            (Vulkan, void!(vulkan::device_extensions as pfn::GetVulkanDeviceExtensionsKHR))
        }
        "xrGetVulkanGraphicsDeviceKHR" => {
            (Vulkan, void!(vulkan::graphics_device as pfn::GetVulkanGraphicsDeviceKHR))
        }
        "xrGetVulkanGraphicsRequirementsKHR" => {
            (Vulkan, void!(vulkan::requirements as pfn::GetVulkanGraphicsRequirementsKHR))
        }
        "xrGetVulkanGraphicsRequirements2KHR" => {
            (Vulkan2, void!(vulkan::requirements2 as pfn::GetVulkanGraphicsRequirements2KHR))
        }
        "xrCreateVulkanInstanceKHR" => {
            (Vulkan2, void!(vulkan::create_instance as pfn::CreateVulkanInstanceKHR))
        }
        "xrCreateVulkanDeviceKHR" => {
            (Vulkan2, void!(vulkan::create_device as pfn::CreateVulkanDeviceKHR))
        }
        "xrGetVulkanGraphicsDevice2KHR" => {
            (Vulkan2, void!(vulkan::graphics_device2 as pfn::GetVulkanGraphicsDevice2KHR))
        }
        "xrConvertTimespecTimeToTimeKHR" => {
            (Timespec, void!(convert_timespec_to_time as pfn::ConvertTimespecTimeToTimeKHR))
        }
        "xrConvertTimeToTimespecTimeKHR" => {
            (Timespec, void!(convert_time_to_timespec as pfn::ConvertTimeToTimespecTimeKHR))
        }
        "xrCreateHandTrackerEXT" => (Hand, void!(create_hand_tracker as pfn::CreateHandTrackerEXT)),
        "xrDestroyHandTrackerEXT" => {
            (Hand, void!(destroy_hand_tracker as pfn::DestroyHandTrackerEXT))
        }
        "xrLocateHandJointsEXT" => (Hand, void!(locate_hand_joints as pfn::LocateHandJointsEXT)),
        "xrCreateBodyTrackerFB" => {
            (FbBody, void!(create_body_tracker_fb as pfn::CreateBodyTrackerFB))
        }
        "xrDestroyBodyTrackerFB" => {
            (FbBody, void!(destroy_body_tracker_fb as pfn::DestroyBodyTrackerFB))
        }
        "xrLocateBodyJointsFB" => (FbBody, void!(locate_body_joints_fb as pfn::LocateBodyJointsFB)),
        "xrGetBodySkeletonFB" => (FbBody, void!(get_body_skeleton_fb as pfn::GetBodySkeletonFB)),
        "xrCreateBodyTrackerHTC" => {
            (HtcBody, void!(create_body_tracker_htc as pfn::CreateBodyTrackerHTC))
        }
        "xrDestroyBodyTrackerHTC" => {
            (HtcBody, void!(destroy_body_tracker_htc as pfn::DestroyBodyTrackerHTC))
        }
        "xrLocateBodyJointsHTC" => {
            (HtcBody, void!(locate_body_joints_htc as pfn::LocateBodyJointsHTC))
        }
        "xrGetBodySkeletonHTC" => {
            (HtcBody, void!(get_body_skeleton_htc as pfn::GetBodySkeletonHTC))
        }
        "xrCreateBodyTrackerBD" => {
            (BdBody, void!(create_body_tracker_bd as pfn::CreateBodyTrackerBD))
        }
        "xrDestroyBodyTrackerBD" => {
            (BdBody, void!(destroy_body_tracker_bd as pfn::DestroyBodyTrackerBD))
        }
        "xrLocateBodyJointsBD" => (BdBody, void!(locate_body_joints_bd as pfn::LocateBodyJointsBD)),
        _ => return None,
    })
}

/// The function names the runtime implements (for tests and documentation).
pub fn implemented(name: &str) -> bool {
    lookup(name).is_some()
}

unsafe extern "system" fn get_instance_proc_addr(
    instance: xr::Instance,
    name: *const c_char,
    function: *mut Option<pfn::VoidFunction>,
) -> xr::Result {
    guard("xrGetInstanceProcAddr", || {
        // SAFETY: the caller passes a writable pointer (NULL-checked).
        let function = unsafe { output(function) }?;
        *function = None;
        // SAFETY: a NUL-terminated name (NULL-checked).
        let name = unsafe { c_string(name) }?;
        let raw = instance.into_raw();
        let (needs, f) = lookup(&name).ok_or(xr::Result::ERROR_FUNCTION_UNSUPPORTED)?;
        if raw == 0 {
            if needs != Needs::Global {
                return Err(xr::Result::ERROR_HANDLE_INVALID);
            }
        } else {
            let enabled = with(|rt| rt.enabled(raw))?;
            let ok = match needs {
                Needs::Global | Needs::Core => true,
                Needs::Vulkan => enabled.vulkan,
                Needs::Vulkan2 => enabled.vulkan2,
                Needs::Timespec => enabled.timespec,
                Needs::Hand => enabled.hand_tracking,
                Needs::FbBody => enabled.fb_body,
                Needs::HtcBody => enabled.htc_body,
                Needs::BdBody => enabled.bd_body,
            };
            if !ok {
                return Err(xr::Result::ERROR_FUNCTION_UNSUPPORTED);
            }
        }
        *function = Some(f);
        OK
    })
}

// ---- instance -----------------------------------------------------------------------------

unsafe extern "system" fn enumerate_instance_extension_properties(
    layer: *const c_char,
    cap: u32,
    count: *mut u32,
    props: *mut xr::ExtensionProperties,
) -> xr::Result {
    guard("xrEnumerateInstanceExtensionProperties", || {
        if !layer.is_null() {
            return Err(xr::Result::ERROR_API_LAYER_NOT_PRESENT);
        }
        let exts = offered_extensions(&Config::from_env().unwrap_or_default());
        // SAFETY: two-call contract of the caller.
        unsafe {
            two_call(exts.len(), cap, count, props, |p, i| {
                check_ty(p.ty, xr::StructureType::EXTENSION_PROPERTIES)?;
                write_fixed(&mut p.extension_name, exts[i].name);
                p.extension_version = exts[i].version;
                Ok(())
            })
        }
    })
}

unsafe extern "system" fn enumerate_api_layer_properties(
    cap: u32,
    count: *mut u32,
    props: *mut xr::ApiLayerProperties,
) -> xr::Result {
    // SAFETY: two-call contract of the caller; the runtime has no layers.
    guard("xrEnumerateApiLayerProperties", || unsafe {
        two_call(0, cap, count, props, |_, _| Ok(()))
    })
}

unsafe extern "system" fn create_instance(
    info: *const xr::InstanceCreateInfo,
    out: *mut xr::Instance,
) -> xr::Result {
    guard("xrCreateInstance", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let info = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        check_ty(info.ty, xr::StructureType::INSTANCE_CREATE_INFO)?;
        if !info.create_flags.is_empty() {
            return Err(INVALID);
        }
        let mut extensions = Vec::new();
        if info.enabled_extension_count > 0 {
            if info.enabled_extension_names.is_null() {
                return Err(INVALID);
            }
            // SAFETY: `enabled_extension_count` valid pointers to names.
            let names = unsafe {
                std::slice::from_raw_parts(
                    info.enabled_extension_names,
                    info.enabled_extension_count as usize,
                )
            };
            for n in names {
                // SAFETY: each is a NUL-terminated string.
                extensions.push(unsafe { c_string(*n) }?);
            }
        }
        let decoded = InstanceInfo {
            application_name: fixed_string(&info.application_info.application_name)?,
            api_version: info.application_info.api_version,
            extensions,
        };
        let config = Config::from_env().map_err(|e| {
            eprintln!("xrfusion mock runtime: {e}");
            xr::Result::ERROR_RUNTIME_FAILURE
        })?;
        let inst = with(|rt| rt.create_instance(&decoded, config))?;
        *out = xr::Instance::from_raw(inst);
        OK
    })
}

unsafe extern "system" fn destroy_instance(instance: xr::Instance) -> xr::Result {
    guard("xrDestroyInstance", || {
        with(|rt| rt.destroy_instance(h(instance.into_raw())?))?;
        OK
    })
}

unsafe extern "system" fn get_instance_properties(
    instance: xr::Instance,
    props: *mut xr::InstanceProperties,
) -> xr::Result {
    guard("xrGetInstanceProperties", || {
        let raw = h(instance.into_raw())?;
        // SAFETY: app-provided pointer, NULL-checked.
        let p = unsafe { output(props) }?;
        check_ty(p.ty, xr::StructureType::INSTANCE_PROPERTIES)?;
        with(|rt| rt.enabled(raw))?;
        p.runtime_version = xr::Version::new(0, 1, 0);
        write_fixed(&mut p.runtime_name, RUNTIME_NAME);
        OK
    })
}

unsafe extern "system" fn poll_event(
    instance: xr::Instance,
    buf: *mut xr::EventDataBuffer,
) -> xr::Result {
    guard("xrPollEvent", || {
        let raw = h(instance.into_raw())?;
        if buf.is_null() {
            return Err(INVALID);
        }
        // SAFETY: the app passes a writable XrEventDataBuffer (4016 bytes).
        let ty = unsafe { (*buf).ty };
        check_ty(ty, xr::StructureType::EVENT_DATA_BUFFER)?;
        let Some(ev) = with(|rt| rt.poll_event(raw))? else {
            return Ok(xr::Result::EVENT_UNAVAILABLE);
        };
        match ev {
            Event::SessionState { session, state, time } => {
                let e = xr::EventDataSessionStateChanged {
                    ty: xr::StructureType::EVENT_DATA_SESSION_STATE_CHANGED,
                    next: std::ptr::null(),
                    session: xr::Session::from_raw(session),
                    state,
                    time: xr::Time::from_nanos(time),
                };
                // SAFETY: the buffer is larger than the event struct and suitably aligned (8).
                unsafe { std::ptr::write(buf as *mut xr::EventDataSessionStateChanged, e) };
            }
            Event::InteractionProfileChanged { session } => {
                let e = xr::EventDataInteractionProfileChanged {
                    ty: xr::StructureType::EVENT_DATA_INTERACTION_PROFILE_CHANGED,
                    next: std::ptr::null(),
                    session: xr::Session::from_raw(session),
                };
                // SAFETY: as above.
                unsafe { std::ptr::write(buf as *mut xr::EventDataInteractionProfileChanged, e) };
            }
        }
        OK
    })
}

unsafe extern "system" fn result_to_string(
    instance: xr::Instance,
    value: xr::Result,
    buf: *mut c_char,
) -> xr::Result {
    guard("xrResultToString", || {
        with(|rt| rt.enabled(h(instance.into_raw())?))?;
        if buf.is_null() {
            return Err(INVALID);
        }
        // SAFETY: the app passes XR_MAX_RESULT_STRING_SIZE writable chars.
        let dst = unsafe { std::slice::from_raw_parts_mut(buf, xr::MAX_RESULT_STRING_SIZE) };
        write_fixed(dst, &result_name(value));
        OK
    })
}

unsafe extern "system" fn structure_type_to_string(
    instance: xr::Instance,
    value: xr::StructureType,
    buf: *mut c_char,
) -> xr::Result {
    guard("xrStructureTypeToString", || {
        with(|rt| rt.enabled(h(instance.into_raw())?))?;
        if buf.is_null() {
            return Err(INVALID);
        }
        let d = format!("{value:?}");
        let s = if d.starts_with(|c: char| c.is_ascii_uppercase()) {
            format!("XR_TYPE_{d}")
        } else {
            format!("XR_UNKNOWN_STRUCTURE_TYPE_{}", value.into_raw())
        };
        // SAFETY: the app passes XR_MAX_STRUCTURE_NAME_SIZE writable chars.
        let dst = unsafe { std::slice::from_raw_parts_mut(buf, xr::MAX_STRUCTURE_NAME_SIZE) };
        write_fixed(dst, &s);
        OK
    })
}

unsafe extern "system" fn get_system(
    instance: xr::Instance,
    info: *const xr::SystemGetInfo,
    out: *mut xr::SystemId,
) -> xr::Result {
    guard("xrGetSystem", || {
        let raw = h(instance.into_raw())?;
        // SAFETY: app-provided pointers, NULL-checked.
        let info = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        check_ty(info.ty, xr::StructureType::SYSTEM_GET_INFO)?;
        let id = with(|rt| rt.get_system(raw, info.form_factor))?;
        *out = xr::SystemId::from_raw(id);
        OK
    })
}

unsafe extern "system" fn get_system_properties(
    instance: xr::Instance,
    system: xr::SystemId,
    props: *mut xr::SystemProperties,
) -> xr::Result {
    guard("xrGetSystemProperties", || {
        let raw = h(instance.into_raw())?;
        // SAFETY: app-provided pointer, NULL-checked.
        let p = unsafe { output(props) }?;
        check_ty(p.ty, xr::StructureType::SYSTEM_PROPERTIES)?;
        with(|rt| rt.check_system(raw, system.into_raw()))?;
        let hands = with(|rt| rt.supports_hand_tracking(raw))?;
        let body = |ext| with(|rt| rt.supports_body_tracking(raw, ext));
        let (fb, htc, bd) = (body(BodyExt::Fb)?, body(BodyExt::Htc)?, body(BodyExt::Bd)?);
        let full_body = with(|rt| rt.supports_full_body_tracking(raw))?;
        p.system_id = system;
        p.vendor_id = VENDOR_ID;
        write_fixed(&mut p.system_name, SYSTEM_NAME);
        p.graphics_properties = xr::SystemGraphicsProperties {
            max_swapchain_image_height: MAX_IMAGE_SIZE,
            max_swapchain_image_width: MAX_IMAGE_SIZE,
            max_layer_count: MAX_LAYERS,
        };
        p.tracking_properties = xr::SystemTrackingProperties {
            orientation_tracking: xr::TRUE,
            position_tracking: xr::TRUE,
        };
        // SAFETY: the app's output chain.
        if let Some(ht) = unsafe {
            find_out::<xr::SystemHandTrackingPropertiesEXT>(
                p.next,
                xr::StructureType::SYSTEM_HAND_TRACKING_PROPERTIES_EXT,
            )
        } {
            ht.supports_hand_tracking = xr_bool(hands);
        }
        // SAFETY: the app's output chain.
        if let Some(bt) = unsafe {
            find_out::<xr::SystemBodyTrackingPropertiesFB>(
                p.next,
                xr::StructureType::SYSTEM_BODY_TRACKING_PROPERTIES_FB,
            )
        } {
            bt.supports_body_tracking = xr_bool(fb);
        }
        // SAFETY: the app's output chain.
        if let Some(m) = unsafe {
            find_out::<xr::SystemPropertiesBodyTrackingFullBodyMETA>(
                p.next,
                xr::StructureType::SYSTEM_PROPERTIES_BODY_TRACKING_FULL_BODY_META,
            )
        } {
            m.supports_full_body_tracking = xr_bool(full_body);
        }
        // SAFETY: the app's output chain.
        if let Some(h) = unsafe {
            find_out::<xr::SystemBodyTrackingPropertiesHTC>(
                p.next,
                xr::StructureType::SYSTEM_BODY_TRACKING_PROPERTIES_HTC,
            )
        } {
            h.supports_body_tracking = xr_bool(htc);
        }
        // SAFETY: the app's output chain.
        if let Some(b) = unsafe {
            find_out::<xr::SystemBodyTrackingPropertiesBD>(
                p.next,
                xr::StructureType::SYSTEM_BODY_TRACKING_PROPERTIES_BD,
            )
        } {
            b.supports_body_tracking = xr_bool(bd);
        }
        OK
    })
}

unsafe extern "system" fn enumerate_blend_modes(
    instance: xr::Instance,
    system: xr::SystemId,
    view: xr::ViewConfigurationType,
    cap: u32,
    count: *mut u32,
    out: *mut xr::EnvironmentBlendMode,
) -> xr::Result {
    guard("xrEnumerateEnvironmentBlendModes", || {
        let modes = with(|rt| rt.blend_modes(h(instance.into_raw())?, system.into_raw(), view))?;
        // SAFETY: two-call contract of the caller.
        unsafe {
            two_call(modes.len(), cap, count, out, |m, i| {
                *m = modes[i];
                Ok(())
            })
        }
    })
}

unsafe extern "system" fn enumerate_view_configurations(
    instance: xr::Instance,
    system: xr::SystemId,
    cap: u32,
    count: *mut u32,
    out: *mut xr::ViewConfigurationType,
) -> xr::Result {
    guard("xrEnumerateViewConfigurations", || {
        let v = with(|rt| rt.view_configurations(h(instance.into_raw())?, system.into_raw()))?;
        // SAFETY: two-call contract of the caller.
        unsafe {
            two_call(v.len(), cap, count, out, |m, i| {
                *m = v[i];
                Ok(())
            })
        }
    })
}

unsafe extern "system" fn get_view_configuration_properties(
    instance: xr::Instance,
    system: xr::SystemId,
    view: xr::ViewConfigurationType,
    props: *mut xr::ViewConfigurationProperties,
) -> xr::Result {
    guard("xrGetViewConfigurationProperties", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let p = unsafe { output(props) }?;
        check_ty(p.ty, xr::StructureType::VIEW_CONFIGURATION_PROPERTIES)?;
        with(|rt| rt.check_view_configuration(h(instance.into_raw())?, system.into_raw(), view))?;
        p.view_configuration_type = view;
        p.fov_mutable = xr::FALSE;
        OK
    })
}

unsafe extern "system" fn enumerate_view_configuration_views(
    instance: xr::Instance,
    system: xr::SystemId,
    view: xr::ViewConfigurationType,
    cap: u32,
    count: *mut u32,
    out: *mut xr::ViewConfigurationView,
) -> xr::Result {
    guard("xrEnumerateViewConfigurationViews", || {
        with(|rt| rt.check_view_configuration(h(instance.into_raw())?, system.into_raw(), view))?;
        // SAFETY: two-call contract of the caller.
        unsafe {
            two_call(2, cap, count, out, |v, _| {
                check_ty(v.ty, xr::StructureType::VIEW_CONFIGURATION_VIEW)?;
                v.recommended_image_rect_width = RECOMMENDED_WIDTH;
                v.recommended_image_rect_height = RECOMMENDED_HEIGHT;
                v.max_image_rect_width = MAX_IMAGE_SIZE;
                v.max_image_rect_height = MAX_IMAGE_SIZE;
                v.recommended_swapchain_sample_count = 1;
                v.max_swapchain_sample_count = 1;
                Ok(())
            })
        }
    })
}

// ---- session ------------------------------------------------------------------------------

unsafe extern "system" fn create_session(
    instance: xr::Instance,
    info: *const xr::SessionCreateInfo,
    out: *mut xr::Session,
) -> xr::Result {
    guard("xrCreateSession", || {
        let raw = h(instance.into_raw())?;
        // SAFETY: app-provided pointers, NULL-checked.
        let info = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        check_ty(info.ty, xr::StructureType::SESSION_CREATE_INFO)?;
        if !info.create_flags.is_empty() {
            return Err(INVALID);
        }
        // SAFETY: the app's input chain.
        let vk = unsafe {
            find_in::<xr::GraphicsBindingVulkanKHR>(
                info.next,
                xr::StructureType::GRAPHICS_BINDING_VULKAN_KHR,
            )
        };
        let (binding, allocator) = match vk {
            None => (None, None),
            Some(b) => {
                let g = Graphics::Vulkan {
                    instance: b.instance as u64,
                    physical_device: b.physical_device as u64,
                    device: b.device as u64,
                    queue_family: b.queue_family_index,
                    queue_index: b.queue_index,
                };
                let alloc: Option<Box<dyn runtime::ImageAllocator>> = if b.instance.is_null()
                    || b.physical_device.is_null()
                    || b.device.is_null()
                {
                    None
                } else {
                    Some(Box::new(vulkan::Allocator::new(b.instance, b.physical_device, b.device)?))
                };
                (Some(g), alloc)
            }
        };
        let s = with(|rt| rt.create_session(raw, info.system_id.into_raw(), binding, allocator))?;
        *out = xr::Session::from_raw(s);
        OK
    })
}

unsafe extern "system" fn destroy_session(session: xr::Session) -> xr::Result {
    guard("xrDestroySession", || {
        with(|rt| rt.destroy_session(h(session.into_raw())?))?;
        OK
    })
}

unsafe extern "system" fn begin_session(
    session: xr::Session,
    info: *const xr::SessionBeginInfo,
) -> xr::Result {
    guard("xrBeginSession", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let info = unsafe { input(info) }?;
        check_ty(info.ty, xr::StructureType::SESSION_BEGIN_INFO)?;
        with(|rt| rt.begin_session(h(session.into_raw())?, info.primary_view_configuration_type))?;
        OK
    })
}

unsafe extern "system" fn end_session(session: xr::Session) -> xr::Result {
    guard("xrEndSession", || {
        with(|rt| rt.end_session(h(session.into_raw())?))?;
        OK
    })
}

unsafe extern "system" fn request_exit_session(session: xr::Session) -> xr::Result {
    guard("xrRequestExitSession", || {
        with(|rt| rt.request_exit_session(h(session.into_raw())?))?;
        OK
    })
}

// ---- spaces -------------------------------------------------------------------------------

unsafe extern "system" fn enumerate_reference_spaces(
    session: xr::Session,
    cap: u32,
    count: *mut u32,
    out: *mut xr::ReferenceSpaceType,
) -> xr::Result {
    guard("xrEnumerateReferenceSpaces", || {
        let v = with(|rt| rt.reference_spaces(h(session.into_raw())?))?;
        // SAFETY: two-call contract of the caller.
        unsafe {
            two_call(v.len(), cap, count, out, |m, i| {
                *m = v[i];
                Ok(())
            })
        }
    })
}

unsafe extern "system" fn create_reference_space(
    session: xr::Session,
    info: *const xr::ReferenceSpaceCreateInfo,
    out: *mut xr::Space,
) -> xr::Result {
    guard("xrCreateReferenceSpace", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let info = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        check_ty(info.ty, xr::StructureType::REFERENCE_SPACE_CREATE_INFO)?;
        let s = with(|rt| {
            rt.create_reference_space(
                h(session.into_raw())?,
                info.reference_space_type,
                &info.pose_in_reference_space,
            )
        })?;
        *out = xr::Space::from_raw(s);
        OK
    })
}

unsafe extern "system" fn get_reference_space_bounds_rect(
    session: xr::Session,
    ty: xr::ReferenceSpaceType,
    bounds: *mut xr::Extent2Df,
) -> xr::Result {
    guard("xrGetReferenceSpaceBoundsRect", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let b = unsafe { output(bounds) }?;
        match with(|rt| rt.reference_space_bounds(h(session.into_raw())?, ty))? {
            Some((w, d)) => {
                *b = xr::Extent2Df { width: w, height: d };
                OK
            }
            None => {
                *b = xr::Extent2Df { width: 0.0, height: 0.0 };
                Ok(xr::Result::SPACE_BOUNDS_UNAVAILABLE)
            }
        }
    })
}

unsafe extern "system" fn create_action_space(
    session: xr::Session,
    info: *const xr::ActionSpaceCreateInfo,
    out: *mut xr::Space,
) -> xr::Result {
    guard("xrCreateActionSpace", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let info = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        check_ty(info.ty, xr::StructureType::ACTION_SPACE_CREATE_INFO)?;
        let s = with(|rt| {
            rt.create_action_space(
                h(session.into_raw())?,
                h(info.action.into_raw())?,
                info.subaction_path.into_raw(),
                &info.pose_in_action_space,
            )
        })?;
        *out = xr::Space::from_raw(s);
        OK
    })
}

unsafe extern "system" fn locate_space(
    space: xr::Space,
    base: xr::Space,
    time: xr::Time,
    location: *mut xr::SpaceLocation,
) -> xr::Result {
    guard("xrLocateSpace", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let loc = unsafe { output(location) }?;
        check_ty(loc.ty, xr::StructureType::SPACE_LOCATION)?;
        let l =
            with(|rt| rt.locate_space(h(space.into_raw())?, h(base.into_raw())?, time.as_nanos()))?;
        loc.location_flags = xr::SpaceLocationFlags::from_raw(l.flags);
        loc.pose = pose_to_xr(&l.pose);
        // SAFETY: the app's output chain.
        if let Some(v) =
            unsafe { find_out::<xr::SpaceVelocity>(loc.next, xr::StructureType::SPACE_VELOCITY) }
        {
            match l.velocity {
                Some((lin, ang)) => {
                    v.velocity_flags = xr::SpaceVelocityFlags::from_raw(0b11);
                    v.linear_velocity = vec3(&lin);
                    v.angular_velocity = vec3(&ang);
                }
                None => v.velocity_flags = xr::SpaceVelocityFlags::EMPTY,
            }
        }
        OK
    })
}

unsafe extern "system" fn destroy_space(space: xr::Space) -> xr::Result {
    guard("xrDestroySpace", || {
        with(|rt| rt.destroy_space(h(space.into_raw())?))?;
        OK
    })
}

// ---- swapchains ---------------------------------------------------------------------------

unsafe extern "system" fn enumerate_swapchain_formats(
    session: xr::Session,
    cap: u32,
    count: *mut u32,
    out: *mut i64,
) -> xr::Result {
    guard("xrEnumerateSwapchainFormats", || {
        let v = with(|rt| rt.swapchain_formats(h(session.into_raw())?))?;
        // SAFETY: two-call contract of the caller.
        unsafe {
            two_call(v.len(), cap, count, out, |m, i| {
                *m = v[i];
                Ok(())
            })
        }
    })
}

unsafe extern "system" fn create_swapchain(
    session: xr::Session,
    info: *const xr::SwapchainCreateInfo,
    out: *mut xr::Swapchain,
) -> xr::Result {
    guard("xrCreateSwapchain", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        check_ty(i.ty, xr::StructureType::SWAPCHAIN_CREATE_INFO)?;
        let p = SwapchainParams {
            create_flags: i.create_flags.into_raw(),
            usage_flags: i.usage_flags.into_raw(),
            format: i.format,
            sample_count: i.sample_count,
            width: i.width,
            height: i.height,
            face_count: i.face_count,
            array_size: i.array_size,
            mip_count: i.mip_count,
        };
        let s = with(|rt| rt.create_swapchain(h(session.into_raw())?, &p))?;
        *out = xr::Swapchain::from_raw(s);
        OK
    })
}

unsafe extern "system" fn destroy_swapchain(swapchain: xr::Swapchain) -> xr::Result {
    guard("xrDestroySwapchain", || {
        with(|rt| rt.destroy_swapchain(h(swapchain.into_raw())?))?;
        OK
    })
}

unsafe extern "system" fn enumerate_swapchain_images(
    swapchain: xr::Swapchain,
    cap: u32,
    count: *mut u32,
    out: *mut xr::SwapchainImageBaseHeader,
) -> xr::Result {
    guard("xrEnumerateSwapchainImages", || {
        let (images, graphics) = with(|rt| rt.swapchain_images(h(swapchain.into_raw())?))?;
        if !matches!(graphics, Graphics::Vulkan { .. }) {
            return Err(xr::Result::ERROR_RUNTIME_FAILURE);
        }
        let out = out as *mut xr::SwapchainImageVulkanKHR;
        // SAFETY: a Vulkan session's app passes an array of XrSwapchainImageVulkanKHR.
        unsafe {
            two_call(images.len(), cap, count, out, |im, i| {
                check_ty(im.ty, xr::StructureType::SWAPCHAIN_IMAGE_VULKAN_KHR)?;
                im.image = images[i];
                Ok(())
            })
        }
    })
}

unsafe extern "system" fn acquire_swapchain_image(
    swapchain: xr::Swapchain,
    info: *const xr::SwapchainImageAcquireInfo,
    index: *mut u32,
) -> xr::Result {
    guard("xrAcquireSwapchainImage", || {
        // SAFETY: an optional app-provided pointer.
        if let Some(i) = unsafe { info.as_ref() } {
            check_ty(i.ty, xr::StructureType::SWAPCHAIN_IMAGE_ACQUIRE_INFO)?;
        }
        // SAFETY: app-provided pointer, NULL-checked.
        let index = unsafe { output(index) }?;
        *index = with(|rt| rt.acquire_image(h(swapchain.into_raw())?))?;
        OK
    })
}

unsafe extern "system" fn wait_swapchain_image(
    swapchain: xr::Swapchain,
    info: *const xr::SwapchainImageWaitInfo,
) -> xr::Result {
    guard("xrWaitSwapchainImage", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let i = unsafe { input(info) }?;
        check_ty(i.ty, xr::StructureType::SWAPCHAIN_IMAGE_WAIT_INFO)?;
        with(|rt| rt.wait_image(h(swapchain.into_raw())?, i.timeout.as_nanos()))?;
        OK
    })
}

unsafe extern "system" fn release_swapchain_image(
    swapchain: xr::Swapchain,
    info: *const xr::SwapchainImageReleaseInfo,
) -> xr::Result {
    guard("xrReleaseSwapchainImage", || {
        // SAFETY: an optional app-provided pointer.
        if let Some(i) = unsafe { info.as_ref() } {
            check_ty(i.ty, xr::StructureType::SWAPCHAIN_IMAGE_RELEASE_INFO)?;
        }
        with(|rt| rt.release_image(h(swapchain.into_raw())?))?;
        OK
    })
}

// ---- frames -------------------------------------------------------------------------------

unsafe extern "system" fn wait_frame(
    session: xr::Session,
    info: *const xr::FrameWaitInfo,
    state: *mut xr::FrameState,
) -> xr::Result {
    guard("xrWaitFrame", || {
        // SAFETY: an optional app-provided pointer.
        if let Some(i) = unsafe { info.as_ref() } {
            check_ty(i.ty, xr::StructureType::FRAME_WAIT_INFO)?;
        }
        // SAFETY: app-provided pointer, NULL-checked.
        let st = unsafe { output(state) }?;
        check_ty(st.ty, xr::StructureType::FRAME_STATE)?;
        let f = runtime::wait_frame(h(session.into_raw())?)?;
        st.predicted_display_time = xr::Time::from_nanos(f.predicted_display_time);
        st.predicted_display_period = xr::Duration::from_nanos(f.predicted_display_period);
        st.should_render = xr_bool(f.should_render);
        OK
    })
}

unsafe extern "system" fn begin_frame(
    session: xr::Session,
    info: *const xr::FrameBeginInfo,
) -> xr::Result {
    guard("xrBeginFrame", || {
        // SAFETY: an optional app-provided pointer.
        if let Some(i) = unsafe { info.as_ref() } {
            check_ty(i.ty, xr::StructureType::FRAME_BEGIN_INFO)?;
        }
        with(|rt| rt.begin_frame(h(session.into_raw())?))
    })
}

fn sub_image(s: &xr::SwapchainSubImage) -> SubImage {
    SubImage {
        swapchain: s.swapchain.into_raw(),
        x: s.image_rect.offset.x,
        y: s.image_rect.offset.y,
        width: s.image_rect.extent.width,
        height: s.image_rect.extent.height,
        array_index: s.image_array_index,
    }
}

unsafe extern "system" fn end_frame(
    session: xr::Session,
    info: *const xr::FrameEndInfo,
) -> xr::Result {
    guard("xrEndFrame", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let i = unsafe { input(info) }?;
        check_ty(i.ty, xr::StructureType::FRAME_END_INFO)?;
        let mut layers = Vec::new();
        if i.layer_count > 0 {
            if i.layers.is_null() {
                return Err(INVALID);
            }
            // SAFETY: `layer_count` layer pointers.
            let ptrs = unsafe { std::slice::from_raw_parts(i.layers, i.layer_count as usize) };
            for p in ptrs {
                // SAFETY: each is NULL or a composition layer struct.
                let base = unsafe { p.as_ref() }.ok_or(xr::Result::ERROR_LAYER_INVALID)?;
                layers.push(match base.ty {
                    xr::StructureType::COMPOSITION_LAYER_PROJECTION => {
                        // SAFETY: the type says it is a projection layer.
                        let l = unsafe { &*(*p as *const xr::CompositionLayerProjection) };
                        if l.view_count > 0 && l.views.is_null() {
                            return Err(INVALID);
                        }
                        let views = if l.view_count == 0 {
                            &[][..]
                        } else {
                            // SAFETY: `view_count` projection views.
                            unsafe { std::slice::from_raw_parts(l.views, l.view_count as usize) }
                        };
                        let mut v = Vec::new();
                        for view in views {
                            check_ty(
                                view.ty,
                                xr::StructureType::COMPOSITION_LAYER_PROJECTION_VIEW,
                            )?;
                            pose_from_xr(&view.pose)?;
                            v.push(sub_image(&view.sub_image));
                        }
                        Layer::Projection { space: l.space.into_raw(), views: v }
                    }
                    xr::StructureType::COMPOSITION_LAYER_QUAD => {
                        // SAFETY: the type says it is a quad layer.
                        let l = unsafe { &*(*p as *const xr::CompositionLayerQuad) };
                        pose_from_xr(&l.pose)?;
                        Layer::Quad { space: l.space.into_raw(), image: sub_image(&l.sub_image) }
                    }
                    other => Layer::Unsupported(other.into_raw()),
                });
            }
        }
        with(|rt| {
            rt.end_frame(
                h(session.into_raw())?,
                i.display_time.as_nanos(),
                i.environment_blend_mode,
                &layers,
            )
        })?;
        OK
    })
}

unsafe extern "system" fn locate_views(
    session: xr::Session,
    info: *const xr::ViewLocateInfo,
    state: *mut xr::ViewState,
    cap: u32,
    count: *mut u32,
    views: *mut xr::View,
) -> xr::Result {
    guard("xrLocateViews", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let st = unsafe { output(state) }?;
        check_ty(i.ty, xr::StructureType::VIEW_LOCATE_INFO)?;
        check_ty(st.ty, xr::StructureType::VIEW_STATE)?;
        let (flags, v) = with(|rt| {
            rt.locate_views(
                h(session.into_raw())?,
                i.view_configuration_type,
                i.display_time.as_nanos(),
                h(i.space.into_raw())?,
            )
        })?;
        st.view_state_flags = xr::ViewStateFlags::from_raw(flags);
        // SAFETY: two-call contract of the caller.
        unsafe {
            two_call(v.len(), cap, count, views, |out, k| {
                check_ty(out.ty, xr::StructureType::VIEW)?;
                out.pose = pose_to_xr(&v[k].pose);
                out.fov = v[k].fov;
                Ok(())
            })
        }
    })
}

// ---- paths and actions --------------------------------------------------------------------

unsafe extern "system" fn string_to_path(
    instance: xr::Instance,
    s: *const c_char,
    out: *mut xr::Path,
) -> xr::Result {
    guard("xrStringToPath", || {
        // SAFETY: a NUL-terminated string (NULL-checked).
        let s = unsafe { c_string(s) }.map_err(|_| xr::Result::ERROR_PATH_FORMAT_INVALID)?;
        // SAFETY: app-provided pointer, NULL-checked.
        let out = unsafe { output(out) }?;
        let p = with(|rt| rt.string_to_path(h(instance.into_raw())?, &s))?;
        *out = xr::Path::from_raw(p);
        OK
    })
}

unsafe extern "system" fn path_to_string(
    instance: xr::Instance,
    path: xr::Path,
    cap: u32,
    count: *mut u32,
    buf: *mut c_char,
) -> xr::Result {
    guard("xrPathToString", || {
        let s = with(|rt| rt.path_to_string(h(instance.into_raw())?, path.into_raw()))?;
        // SAFETY: two-call contract of the caller.
        unsafe { two_call_str(&s, cap, count, buf) }
    })
}

unsafe extern "system" fn create_action_set(
    instance: xr::Instance,
    info: *const xr::ActionSetCreateInfo,
    out: *mut xr::ActionSet,
) -> xr::Result {
    guard("xrCreateActionSet", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        check_ty(i.ty, xr::StructureType::ACTION_SET_CREATE_INFO)?;
        let name = fixed_string(&i.action_set_name)?;
        let loc = fixed_string(&i.localized_action_set_name)?;
        let s = with(|rt| rt.create_action_set(h(instance.into_raw())?, &name, &loc, i.priority))?;
        *out = xr::ActionSet::from_raw(s);
        OK
    })
}

unsafe extern "system" fn destroy_action_set(set: xr::ActionSet) -> xr::Result {
    guard("xrDestroyActionSet", || {
        with(|rt| rt.destroy_action_set(h(set.into_raw())?))?;
        OK
    })
}

unsafe extern "system" fn create_action(
    set: xr::ActionSet,
    info: *const xr::ActionCreateInfo,
    out: *mut xr::Action,
) -> xr::Result {
    guard("xrCreateAction", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        check_ty(i.ty, xr::StructureType::ACTION_CREATE_INFO)?;
        let name = fixed_string(&i.action_name)?;
        let loc = fixed_string(&i.localized_action_name)?;
        let subs: Vec<u64> = if i.count_subaction_paths == 0 {
            Vec::new()
        } else {
            if i.subaction_paths.is_null() {
                return Err(INVALID);
            }
            // SAFETY: `count_subaction_paths` paths.
            unsafe {
                std::slice::from_raw_parts(i.subaction_paths, i.count_subaction_paths as usize)
            }
            .iter()
            .map(|p| p.into_raw())
            .collect()
        };
        let a = with(|rt| rt.create_action(h(set.into_raw())?, &name, i.action_type, &subs, &loc))?;
        *out = xr::Action::from_raw(a);
        OK
    })
}

unsafe extern "system" fn destroy_action(action: xr::Action) -> xr::Result {
    guard("xrDestroyAction", || {
        with(|rt| rt.destroy_action(h(action.into_raw())?))?;
        OK
    })
}

unsafe extern "system" fn suggest_interaction_profile_bindings(
    instance: xr::Instance,
    info: *const xr::InteractionProfileSuggestedBinding,
) -> xr::Result {
    guard("xrSuggestInteractionProfileBindings", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let i = unsafe { input(info) }?;
        check_ty(i.ty, xr::StructureType::INTERACTION_PROFILE_SUGGESTED_BINDING)?;
        if i.count_suggested_bindings > 0 && i.suggested_bindings.is_null() {
            return Err(INVALID);
        }
        let b: Vec<(u64, u64)> = if i.count_suggested_bindings == 0 {
            Vec::new()
        } else {
            // SAFETY: `count_suggested_bindings` bindings.
            unsafe {
                std::slice::from_raw_parts(
                    i.suggested_bindings,
                    i.count_suggested_bindings as usize,
                )
            }
            .iter()
            .map(|s| (s.action.into_raw(), s.binding.into_raw()))
            .collect()
        };
        with(|rt| {
            rt.suggest_bindings(h(instance.into_raw())?, i.interaction_profile.into_raw(), &b)
        })?;
        OK
    })
}

unsafe extern "system" fn attach_session_action_sets(
    session: xr::Session,
    info: *const xr::SessionActionSetsAttachInfo,
) -> xr::Result {
    guard("xrAttachSessionActionSets", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let i = unsafe { input(info) }?;
        check_ty(i.ty, xr::StructureType::SESSION_ACTION_SETS_ATTACH_INFO)?;
        if i.count_action_sets == 0 || i.action_sets.is_null() {
            return Err(INVALID);
        }
        // SAFETY: `count_action_sets` handles.
        let sets: Vec<u64> =
            unsafe { std::slice::from_raw_parts(i.action_sets, i.count_action_sets as usize) }
                .iter()
                .map(|s| s.into_raw())
                .collect();
        with(|rt| rt.attach_action_sets(h(session.into_raw())?, &sets))?;
        OK
    })
}

unsafe extern "system" fn get_current_interaction_profile(
    session: xr::Session,
    top: xr::Path,
    state: *mut xr::InteractionProfileState,
) -> xr::Result {
    guard("xrGetCurrentInteractionProfile", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let st = unsafe { output(state) }?;
        check_ty(st.ty, xr::StructureType::INTERACTION_PROFILE_STATE)?;
        let p = with(|rt| rt.current_interaction_profile(h(session.into_raw())?, top.into_raw()))?;
        st.interaction_profile = xr::Path::from_raw(p);
        OK
    })
}

unsafe extern "system" fn sync_actions(
    session: xr::Session,
    info: *const xr::ActionsSyncInfo,
) -> xr::Result {
    guard("xrSyncActions", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let i = unsafe { input(info) }?;
        check_ty(i.ty, xr::StructureType::ACTIONS_SYNC_INFO)?;
        let active: Vec<(u64, u64)> = if i.count_active_action_sets == 0 {
            Vec::new()
        } else {
            if i.active_action_sets.is_null() {
                return Err(INVALID);
            }
            // SAFETY: `count_active_action_sets` entries.
            unsafe {
                std::slice::from_raw_parts(
                    i.active_action_sets,
                    i.count_active_action_sets as usize,
                )
            }
            .iter()
            .map(|a| (a.action_set.into_raw(), a.subaction_path.into_raw()))
            .collect()
        };
        with(|rt| rt.sync_actions(h(session.into_raw())?, &active))
    })
}

/// Decodes an `XrActionStateGetInfo` and asks whether the action is active.
///
/// # Safety
/// `info` is NULL or a valid struct.
unsafe fn action_active(
    session: xr::Session,
    info: *const xr::ActionStateGetInfo,
    ty: xr::ActionType,
) -> XrResult<bool> {
    // SAFETY: forwarded contract.
    let i = unsafe { input(info) }?;
    check_ty(i.ty, xr::StructureType::ACTION_STATE_GET_INFO)?;
    with(|rt| {
        rt.action_state(
            h(session.into_raw())?,
            h(i.action.into_raw())?,
            i.subaction_path.into_raw(),
            ty,
        )
    })
}

unsafe extern "system" fn get_action_state_boolean(
    session: xr::Session,
    info: *const xr::ActionStateGetInfo,
    state: *mut xr::ActionStateBoolean,
) -> xr::Result {
    guard("xrGetActionStateBoolean", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let st = unsafe { output(state) }?;
        check_ty(st.ty, xr::StructureType::ACTION_STATE_BOOLEAN)?;
        // SAFETY: app-provided pointer.
        let active = unsafe { action_active(session, info, xr::ActionType::BOOLEAN_INPUT) }?;
        st.current_state = xr::FALSE;
        st.changed_since_last_sync = xr::FALSE;
        st.last_change_time = xr::Time::from_nanos(0);
        st.is_active = xr_bool(active);
        OK
    })
}

unsafe extern "system" fn get_action_state_float(
    session: xr::Session,
    info: *const xr::ActionStateGetInfo,
    state: *mut xr::ActionStateFloat,
) -> xr::Result {
    guard("xrGetActionStateFloat", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let st = unsafe { output(state) }?;
        check_ty(st.ty, xr::StructureType::ACTION_STATE_FLOAT)?;
        // SAFETY: app-provided pointer.
        let active = unsafe { action_active(session, info, xr::ActionType::FLOAT_INPUT) }?;
        st.current_state = 0.0;
        st.changed_since_last_sync = xr::FALSE;
        st.last_change_time = xr::Time::from_nanos(0);
        st.is_active = xr_bool(active);
        OK
    })
}

unsafe extern "system" fn get_action_state_vector2f(
    session: xr::Session,
    info: *const xr::ActionStateGetInfo,
    state: *mut xr::ActionStateVector2f,
) -> xr::Result {
    guard("xrGetActionStateVector2f", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let st = unsafe { output(state) }?;
        check_ty(st.ty, xr::StructureType::ACTION_STATE_VECTOR2F)?;
        // SAFETY: app-provided pointer.
        let active = unsafe { action_active(session, info, xr::ActionType::VECTOR2F_INPUT) }?;
        st.current_state = xr::Vector2f { x: 0.0, y: 0.0 };
        st.changed_since_last_sync = xr::FALSE;
        st.last_change_time = xr::Time::from_nanos(0);
        st.is_active = xr_bool(active);
        OK
    })
}

unsafe extern "system" fn get_action_state_pose(
    session: xr::Session,
    info: *const xr::ActionStateGetInfo,
    state: *mut xr::ActionStatePose,
) -> xr::Result {
    guard("xrGetActionStatePose", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let st = unsafe { output(state) }?;
        check_ty(st.ty, xr::StructureType::ACTION_STATE_POSE)?;
        // SAFETY: app-provided pointer.
        let active = unsafe { action_active(session, info, xr::ActionType::POSE_INPUT) }?;
        st.is_active = xr_bool(active);
        OK
    })
}

unsafe extern "system" fn enumerate_bound_sources_for_action(
    session: xr::Session,
    info: *const xr::BoundSourcesForActionEnumerateInfo,
    cap: u32,
    count: *mut u32,
    out: *mut xr::Path,
) -> xr::Result {
    guard("xrEnumerateBoundSourcesForAction", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let i = unsafe { input(info) }?;
        check_ty(i.ty, xr::StructureType::BOUND_SOURCES_FOR_ACTION_ENUMERATE_INFO)?;
        let v =
            with(|rt| rt.enumerate_bound_sources(h(session.into_raw())?, h(i.action.into_raw())?))?;
        // SAFETY: two-call contract of the caller.
        unsafe {
            two_call(v.len(), cap, count, out, |p, k| {
                *p = xr::Path::from_raw(v[k]);
                Ok(())
            })
        }
    })
}

unsafe extern "system" fn get_input_source_localized_name(
    session: xr::Session,
    info: *const xr::InputSourceLocalizedNameGetInfo,
    cap: u32,
    count: *mut u32,
    buf: *mut c_char,
) -> xr::Result {
    guard("xrGetInputSourceLocalizedName", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let i = unsafe { input(info) }?;
        check_ty(i.ty, xr::StructureType::INPUT_SOURCE_LOCALIZED_NAME_GET_INFO)?;
        let s = with(|rt| {
            rt.localized_source_name(
                h(session.into_raw())?,
                i.source_path.into_raw(),
                i.which_components.into_raw(),
            )
        })?;
        // SAFETY: two-call contract of the caller.
        unsafe { two_call_str(&s, cap, count, buf) }
    })
}

unsafe extern "system" fn apply_haptic_feedback(
    session: xr::Session,
    info: *const xr::HapticActionInfo,
    feedback: *const xr::HapticBaseHeader,
) -> xr::Result {
    guard("xrApplyHapticFeedback", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let f = unsafe { input(feedback) }?;
        check_ty(i.ty, xr::StructureType::HAPTIC_ACTION_INFO)?;
        check_ty(f.ty, xr::StructureType::HAPTIC_VIBRATION)?;
        with(|rt| {
            rt.haptic(h(session.into_raw())?, h(i.action.into_raw())?, i.subaction_path.into_raw())
        })
    })
}

unsafe extern "system" fn stop_haptic_feedback(
    session: xr::Session,
    info: *const xr::HapticActionInfo,
) -> xr::Result {
    guard("xrStopHapticFeedback", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let i = unsafe { input(info) }?;
        check_ty(i.ty, xr::StructureType::HAPTIC_ACTION_INFO)?;
        with(|rt| {
            rt.haptic(h(session.into_raw())?, h(i.action.into_raw())?, i.subaction_path.into_raw())
        })
    })
}

// ---- XR_KHR_convert_timespec_time ---------------------------------------------------------

unsafe extern "system" fn convert_timespec_to_time(
    instance: xr::Instance,
    ts: *const libc::timespec,
    time: *mut xr::Time,
) -> xr::Result {
    guard("xrConvertTimespecTimeToTimeKHR", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let ts = unsafe { input(ts) }?;
        // SAFETY: as above.
        let out = unsafe { output(time) }?;
        let t = with(|rt| rt.timespec_to_time(h(instance.into_raw())?, ts.tv_sec, ts.tv_nsec))?;
        *out = xr::Time::from_nanos(t);
        OK
    })
}

unsafe extern "system" fn convert_time_to_timespec(
    instance: xr::Instance,
    time: xr::Time,
    ts: *mut libc::timespec,
) -> xr::Result {
    guard("xrConvertTimeToTimespecTimeKHR", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let out = unsafe { output(ts) }?;
        let (s, ns) = with(|rt| rt.time_to_timespec(h(instance.into_raw())?, time.as_nanos()))?;
        out.tv_sec = s;
        out.tv_nsec = ns;
        OK
    })
}

// ---- XR_EXT_hand_tracking -----------------------------------------------------------------

unsafe extern "system" fn create_hand_tracker(
    session: xr::Session,
    info: *const xr::HandTrackerCreateInfoEXT,
    out: *mut xr::HandTrackerEXT,
) -> xr::Result {
    guard("xrCreateHandTrackerEXT", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let out = unsafe { output(out) }?;
        check_ty(i.ty, xr::StructureType::HAND_TRACKER_CREATE_INFO_EXT)?;
        let t =
            with(|rt| rt.create_hand_tracker(h(session.into_raw())?, i.hand, i.hand_joint_set))?;
        *out = xr::HandTrackerEXT::from_raw(t);
        OK
    })
}

unsafe extern "system" fn destroy_hand_tracker(tracker: xr::HandTrackerEXT) -> xr::Result {
    guard("xrDestroyHandTrackerEXT", || {
        with(|rt| rt.destroy_hand_tracker(h(tracker.into_raw())?))?;
        OK
    })
}

unsafe extern "system" fn locate_hand_joints(
    tracker: xr::HandTrackerEXT,
    info: *const xr::HandJointsLocateInfoEXT,
    locations: *mut xr::HandJointLocationsEXT,
) -> xr::Result {
    guard("xrLocateHandJointsEXT", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let l = unsafe { output(locations) }?;
        check_ty(i.ty, xr::StructureType::HAND_JOINTS_LOCATE_INFO_EXT)?;
        check_ty(l.ty, xr::StructureType::HAND_JOINT_LOCATIONS_EXT)?;
        if l.joint_locations.is_null() {
            return Err(INVALID);
        }
        // SAFETY: the app's output chain.
        let vel = unsafe {
            find_out::<xr::HandJointVelocitiesEXT>(
                l.next,
                xr::StructureType::HAND_JOINT_VELOCITIES_EXT,
            )
        };
        if let Some(v) = &vel {
            if v.joint_count != l.joint_count || v.joint_velocities.is_null() {
                return Err(INVALID);
            }
        }
        let joints = with(|rt| {
            rt.locate_hand_joints(
                h(tracker.into_raw())?,
                h(i.base_space.into_raw())?,
                i.time.as_nanos(),
                l.joint_count,
            )
        })?;
        // SAFETY: `joint_count` (checked = 26) writable joint locations.
        let out =
            unsafe { std::slice::from_raw_parts_mut(l.joint_locations, l.joint_count as usize) };
        let vout = vel.map(|v| {
            // SAFETY: `joint_count` writable joint velocities (checked above).
            unsafe { std::slice::from_raw_parts_mut(v.joint_velocities, v.joint_count as usize) }
        });
        match joints {
            Some(js) => {
                l.is_active = xr::TRUE;
                for (o, j) in out.iter_mut().zip(&js) {
                    o.location_flags = xr::SpaceLocationFlags::from_raw(j.flags);
                    o.pose = pose_to_xr(&j.pose);
                    o.radius = j.radius as f32;
                }
                if let Some(vo) = vout {
                    for (o, j) in vo.iter_mut().zip(&js) {
                        o.velocity_flags = xr::SpaceVelocityFlags::from_raw(0b11);
                        o.linear_velocity = vec3(&j.linear_velocity);
                        o.angular_velocity = vec3(&j.angular_velocity);
                    }
                }
            }
            None => {
                l.is_active = xr::FALSE;
                for o in out.iter_mut() {
                    o.location_flags = xr::SpaceLocationFlags::EMPTY;
                }
                if let Some(vo) = vout {
                    for o in vo.iter_mut() {
                        o.velocity_flags = xr::SpaceVelocityFlags::EMPTY;
                    }
                }
            }
        }
        OK
    })
}

/// `xrCreateBodyTracker*` and `xrDestroyBodyTracker*` of one body extension: the three
/// extensions' pairs differ only in their types, names and joint-set field.
macro_rules! body_tracker_lifecycle {
    (
        $ext:expr, $handle:ty, $info:ty, $info_ty:expr, $set:ident,
        $create:ident $create_name:literal, $destroy:ident $destroy_name:literal
    ) => {
        /// The runtime's method of the same name makes the tracker.
        unsafe extern "system" fn $create(
            session: xr::Session,
            info: *const $info,
            out: *mut $handle,
        ) -> xr::Result {
            guard($create_name, || {
                // SAFETY: app-provided pointers, NULL-checked.
                let i = unsafe { input(info) }?;
                // SAFETY: as above.
                let out = unsafe { output(out) }?;
                check_ty(i.ty, $info_ty)?;
                let t = with(|rt| rt.$create(h(session.into_raw())?, i.$set))?;
                *out = <$handle>::from_raw(t);
                OK
            })
        }

        unsafe extern "system" fn $destroy(tracker: $handle) -> xr::Result {
            guard($destroy_name, || {
                with(|rt| rt.destroy_body_tracker($ext, h(tracker.into_raw())?))?;
                OK
            })
        }
    };
}

/// What `xrLocateBodyJoints*` of every body extension shares: the joint array's NULL check,
/// the located joints (`None`: inactive) and the app's array as a slice.
///
/// # Safety
/// `joints_out` is NULL or points to `count` writable `T` (the runtime checks `count` against
/// the tracker's joint set before the slice is made).
unsafe fn locate_body<'a, T>(
    ext: BodyExt,
    tracker: u64,
    base_space: xr::Space,
    time: xr::Time,
    count: u32,
    joints_out: *mut T,
) -> XrResult<(Option<Vec<BodyJointOut>>, &'a mut [T])> {
    if joints_out.is_null() {
        return Err(INVALID);
    }
    let joints = with(|rt| {
        rt.locate_body_joints(ext, h(tracker)?, h(base_space.into_raw())?, time.as_nanos(), count)
    })?;
    // SAFETY: `count` (checked = the set's) writable joint locations, as the caller vouches.
    let out = unsafe { std::slice::from_raw_parts_mut(joints_out, count as usize) };
    Ok((joints, out))
}

// ---- XR_FB_body_tracking ------------------------------------------------------------------

body_tracker_lifecycle!(
    BodyExt::Fb,
    xr::BodyTrackerFB,
    xr::BodyTrackerCreateInfoFB,
    xr::StructureType::BODY_TRACKER_CREATE_INFO_FB,
    body_joint_set,
    create_body_tracker_fb "xrCreateBodyTrackerFB",
    destroy_body_tracker_fb "xrDestroyBodyTrackerFB"
);

unsafe extern "system" fn locate_body_joints_fb(
    tracker: xr::BodyTrackerFB,
    info: *const xr::BodyJointsLocateInfoFB,
    locations: *mut xr::BodyJointLocationsFB,
) -> xr::Result {
    guard("xrLocateBodyJointsFB", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let l = unsafe { output(locations) }?;
        check_ty(i.ty, xr::StructureType::BODY_JOINTS_LOCATE_INFO_FB)?;
        check_ty(l.ty, xr::StructureType::BODY_JOINT_LOCATIONS_FB)?;
        let t = tracker.into_raw();
        // SAFETY: the app's `joint_count` joint locations.
        let (joints, out) = unsafe {
            locate_body(BodyExt::Fb, t, i.base_space, i.time, l.joint_count, l.joint_locations)
        }?;
        l.time = i.time;
        write_body_joints(out, joints.as_deref(), |o, flags, pose| {
            *o = xr::BodyJointLocationFB { location_flags: flags, pose }
        });
        l.is_active = xr_bool(joints.is_some());
        l.confidence = if joints.is_some() { 1.0 } else { 0.0 };
        OK
    })
}

unsafe extern "system" fn get_body_skeleton_fb(
    tracker: xr::BodyTrackerFB,
    skeleton: *mut xr::BodySkeletonFB,
) -> xr::Result {
    guard("xrGetBodySkeletonFB", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let s = unsafe { output(skeleton) }?;
        check_ty(s.ty, xr::StructureType::BODY_SKELETON_FB)?;
        if s.joints.is_null() {
            return Err(INVALID);
        }
        let joints = with(|rt| rt.get_body_skeleton_fb(h(tracker.into_raw())?, s.joint_count))?;
        // SAFETY: `joint_count` (checked = the set's) writable joints.
        let out = unsafe { std::slice::from_raw_parts_mut(s.joints, s.joint_count as usize) };
        for (k, (o, (parent, pose))) in out.iter_mut().zip(&joints).enumerate() {
            *o = xr::BodySkeletonJointFB {
                joint: k as i32,
                parent_joint: *parent,
                pose: pose_to_xr(pose),
            };
        }
        OK
    })
}

// ---- XR_HTC_body_tracking ------------------------------------------------------------------

body_tracker_lifecycle!(
    BodyExt::Htc,
    xr::BodyTrackerHTC,
    xr::BodyTrackerCreateInfoHTC,
    xr::StructureType::BODY_TRACKER_CREATE_INFO_HTC,
    body_joint_set,
    create_body_tracker_htc "xrCreateBodyTrackerHTC",
    destroy_body_tracker_htc "xrDestroyBodyTrackerHTC"
);

/// The spec's HTC confidence of a located body: NONE when inactive, HIGH when every joint is
/// tracked, LOW otherwise.
fn htc_confidence(joints: Option<&[BodyJointOut]>) -> xr::BodyJointConfidenceHTC {
    match joints {
        None => xr::BodyJointConfidenceHTC::NONE,
        Some(js) if js.iter().all(|j| j.flags & 0b1111 == 0b1111) => {
            xr::BodyJointConfidenceHTC::HIGH
        }
        Some(_) => xr::BodyJointConfidenceHTC::LOW,
    }
}

unsafe extern "system" fn locate_body_joints_htc(
    tracker: xr::BodyTrackerHTC,
    info: *const xr::BodyJointsLocateInfoHTC,
    locations: *mut xr::BodyJointLocationsHTC,
) -> xr::Result {
    guard("xrLocateBodyJointsHTC", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let l = unsafe { output(locations) }?;
        check_ty(i.ty, xr::StructureType::BODY_JOINTS_LOCATE_INFO_HTC)?;
        check_ty(l.ty, xr::StructureType::BODY_JOINT_LOCATIONS_HTC)?;
        let t = tracker.into_raw();
        let count = l.joint_location_count;
        // SAFETY: the app's `joint_location_count` joint locations.
        let (joints, out) = unsafe {
            locate_body(BodyExt::Htc, t, i.base_space, i.time, count, l.joint_locations)
        }?;
        let combined = write_body_joints(out, joints.as_deref(), |o, flags, pose| {
            *o = xr::BodyJointLocationHTC { location_flags: flags, pose }
        });
        l.combined_location_flags = combined;
        l.confidence_level = htc_confidence(joints.as_deref());
        l.skeleton_generation_id = runtime::HTC_SKELETON_GENERATION;
        OK
    })
}

/// Writes a located body (`None`: inactive, every flag clear) through `put`; returns the OR
/// of the written flags.
fn write_body_joints<T>(
    out: &mut [T],
    joints: Option<&[BodyJointOut]>,
    mut put: impl FnMut(&mut T, xr::SpaceLocationFlags, xr::Posef),
) -> xr::SpaceLocationFlags {
    let mut combined = 0;
    for (k, o) in out.iter_mut().enumerate() {
        match joints.and_then(|js| js.get(k)) {
            Some(j) => {
                combined |= j.flags;
                put(o, xr::SpaceLocationFlags::from_raw(j.flags), pose_to_xr(&j.pose));
            }
            None => put(o, xr::SpaceLocationFlags::EMPTY, xr::Posef::IDENTITY),
        }
    }
    xr::SpaceLocationFlags::from_raw(combined)
}

unsafe extern "system" fn get_body_skeleton_htc(
    tracker: xr::BodyTrackerHTC,
    base_space: xr::Space,
    generation: u32,
    skeleton: *mut xr::BodySkeletonHTC,
) -> xr::Result {
    guard("xrGetBodySkeletonHTC", || {
        // SAFETY: app-provided pointer, NULL-checked.
        let s = unsafe { output(skeleton) }?;
        check_ty(s.ty, xr::StructureType::BODY_SKELETON_HTC)?;
        if s.joints.is_null() {
            return Err(INVALID);
        }
        let joints = with(|rt| {
            rt.get_body_skeleton_htc(
                h(tracker.into_raw())?,
                h(base_space.into_raw())?,
                generation,
                s.joint_count,
            )
        })?;
        // SAFETY: `joint_count` (checked = 26) writable joints.
        let out = unsafe { std::slice::from_raw_parts_mut(s.joints, s.joint_count as usize) };
        for (o, pose) in out.iter_mut().zip(&joints) {
            o.pose = pose_to_xr(pose);
        }
        OK
    })
}

// ---- XR_BD_body_tracking -------------------------------------------------------------------

body_tracker_lifecycle!(
    BodyExt::Bd,
    xr::BodyTrackerBD,
    xr::BodyTrackerCreateInfoBD,
    xr::StructureType::BODY_TRACKER_CREATE_INFO_BD,
    joint_set,
    create_body_tracker_bd "xrCreateBodyTrackerBD",
    destroy_body_tracker_bd "xrDestroyBodyTrackerBD"
);

unsafe extern "system" fn locate_body_joints_bd(
    tracker: xr::BodyTrackerBD,
    info: *const xr::BodyJointsLocateInfoBD,
    locations: *mut xr::BodyJointLocationsBD,
) -> xr::Result {
    guard("xrLocateBodyJointsBD", || {
        // SAFETY: app-provided pointers, NULL-checked.
        let i = unsafe { input(info) }?;
        // SAFETY: as above.
        let l = unsafe { output(locations) }?;
        check_ty(i.ty, xr::StructureType::BODY_JOINTS_LOCATE_INFO_BD)?;
        check_ty(l.ty, xr::StructureType::BODY_JOINT_LOCATIONS_BD)?;
        let t = tracker.into_raw();
        let count = l.joint_location_count;
        // SAFETY: the app's `joint_location_count` joint locations.
        let (joints, out) =
            unsafe { locate_body(BodyExt::Bd, t, i.base_space, i.time, count, l.joint_locations) }?;
        write_body_joints(out, joints.as_deref(), |o, flags, pose| {
            *o = xr::BodyJointLocationBD { location_flags: flags, pose }
        });
        // The spec: true only when every joint has all four bits.
        let all = joints.as_deref().is_some_and(|js| js.iter().all(|j| j.flags & 0b1111 == 0b1111));
        l.all_joint_poses_tracked = xr_bool(all);
        OK
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loader_info() -> XrNegotiateLoaderInfo {
        XrNegotiateLoaderInfo {
            ty: LoaderTy::LOADER_INFO,
            struct_version: XrNegotiateLoaderInfo::VERSION,
            struct_size: std::mem::size_of::<XrNegotiateLoaderInfo>(),
            min_interface_version: 1,
            max_interface_version: 1,
            min_api_version: xr::Version::new(1, 0, 0),
            max_api_version: xr::Version::new(1, 0x3ff, 0xfff),
        }
    }

    fn request() -> XrNegotiateRuntimeRequest {
        XrNegotiateRuntimeRequest {
            ty: LoaderTy::RUNTIME_REQUEST,
            struct_version: XrNegotiateRuntimeRequest::VERSION,
            struct_size: std::mem::size_of::<XrNegotiateRuntimeRequest>(),
            runtime_interface_version: 0,
            runtime_api_version: xr::Version::new(0, 0, 0),
            get_instance_proc_addr: None,
        }
    }

    fn negotiate(info: &XrNegotiateLoaderInfo, req: &mut XrNegotiateRuntimeRequest) -> xr::Result {
        // SAFETY: valid pointers to live structs.
        unsafe { xrNegotiateLoaderRuntimeInterface(info, req) }
    }

    #[test]
    fn negotiation_accepts_exactly_the_version_1_interface() {
        let mut req = request();
        assert_eq!(negotiate(&loader_info(), &mut req), xr::Result::SUCCESS);
        assert_eq!(req.runtime_interface_version, 1);
        assert_eq!(req.runtime_api_version.major(), 1);
        assert!(req.get_instance_proc_addr.is_some());
        // A 1.0-only loader (Debian 1.0.20 style) gets a 1.0 runtime.
        let mut info = loader_info();
        info.max_api_version = xr::Version::new(1, 0, 0xfff);
        let mut req = request();
        assert_eq!(negotiate(&info, &mut req), xr::Result::SUCCESS);
        assert_eq!((req.runtime_api_version.major(), req.runtime_api_version.minor()), (1, 0));

        let bad_infos: [fn(&mut XrNegotiateLoaderInfo); 5] = [
            |i| i.ty = LoaderTy::RUNTIME_REQUEST,
            |i| i.struct_version = 2,
            |i| i.struct_size -= 8,
            |i| i.min_interface_version = 2,
            |i| i.max_api_version = xr::Version::new(0, 9, 0),
        ];
        for f in bad_infos {
            let mut info = loader_info();
            f(&mut info);
            let mut req = request();
            assert_eq!(negotiate(&info, &mut req), xr::Result::ERROR_INITIALIZATION_FAILED);
            assert!(req.get_instance_proc_addr.is_none(), "nothing handed out on failure");
        }
        let bad_reqs: [fn(&mut XrNegotiateRuntimeRequest); 3] = [
            |r| r.ty = LoaderTy::API_LAYER_REQUEST,
            |r| r.struct_version = 0,
            |r| r.struct_size = 0,
        ];
        for f in bad_reqs {
            let mut req = request();
            f(&mut req);
            assert_eq!(
                negotiate(&loader_info(), &mut req),
                xr::Result::ERROR_INITIALIZATION_FAILED
            );
        }
        // SAFETY: NULL pointers are what is being tested.
        let r =
            unsafe { xrNegotiateLoaderRuntimeInterface(std::ptr::null(), std::ptr::null_mut()) };
        assert_eq!(r, xr::Result::ERROR_INITIALIZATION_FAILED);
    }

    fn gipa(instance: u64, name: &CStr) -> (xr::Result, bool) {
        let mut f = None;
        // SAFETY: a valid name and output pointer.
        let r = unsafe {
            get_instance_proc_addr(xr::Instance::from_raw(instance), name.as_ptr(), &mut f)
        };
        (r, f.is_some())
    }

    #[test]
    fn get_instance_proc_addr_follows_the_instance_and_the_enabled_extensions() {
        assert_eq!(gipa(0, c"xrCreateInstance"), (xr::Result::SUCCESS, true));
        assert_eq!(gipa(0, c"xrEnumerateInstanceExtensionProperties"), (xr::Result::SUCCESS, true));
        assert_eq!(gipa(0, c"xrCreateSession"), (xr::Result::ERROR_HANDLE_INVALID, false));
        assert_eq!(gipa(0, c"xrNoSuchFunction"), (xr::Result::ERROR_FUNCTION_UNSUPPORTED, false));
        let info = InstanceInfo {
            application_name: "gipa".into(),
            api_version: xr::Version::new(1, 0, 0),
            extensions: vec!["XR_KHR_vulkan_enable".into()],
        };
        let inst = with(|rt| rt.create_instance(&info, Config::default())).unwrap();
        assert_eq!(gipa(inst, c"xrCreateSession"), (xr::Result::SUCCESS, true));
        assert_eq!(gipa(inst, c"xrGetVulkanGraphicsDeviceKHR"), (xr::Result::SUCCESS, true));
        assert_eq!(
            gipa(inst, c"xrCreateVulkanInstanceKHR"),
            (xr::Result::ERROR_FUNCTION_UNSUPPORTED, false),
            "XR_KHR_vulkan_enable2 was not enabled"
        );
        assert_eq!(
            gipa(inst, c"xrLocateHandJointsEXT"),
            (xr::Result::ERROR_FUNCTION_UNSUPPORTED, false)
        );
        assert_eq!(gipa(inst + 1, c"xrCreateSession"), (xr::Result::ERROR_HANDLE_INVALID, false));
        with(|rt| rt.destroy_instance(inst)).unwrap();
        assert_eq!(gipa(inst, c"xrCreateSession"), (xr::Result::ERROR_HANDLE_INVALID, false));
    }

    #[test]
    fn panics_become_runtime_failure_and_are_counted() {
        let before = with(|rt| rt.report.panics);
        let r = guard("xrTestPanic", || panic!("boom"));
        assert_eq!(r, xr::Result::ERROR_RUNTIME_FAILURE);
        with(|rt| {
            assert_eq!(rt.report.panics, before + 1);
            assert_eq!(rt.report.errors["xrTestPanic"]["XR_ERROR_RUNTIME_FAILURE"], 1);
        });
    }

    #[test]
    fn the_two_call_idiom_reports_counts_and_insufficient_capacity() {
        let mut count = 0u32;
        let mut buf = [0 as c_char; 4];
        // SAFETY: valid count pointer, NULL buffer with capacity 0.
        let r = unsafe { two_call_str("abc", 0, &mut count, std::ptr::null_mut()) };
        assert_eq!((r, count), (OK, 4));
        // SAFETY: a 4-char buffer with capacity 3: too small.
        let r = unsafe { two_call_str("abc", 3, &mut count, buf.as_mut_ptr()) };
        assert_eq!(r, Err(xr::Result::ERROR_SIZE_INSUFFICIENT));
        // SAFETY: a 4-char buffer with capacity 4.
        let r = unsafe { two_call_str("abc", 4, &mut count, buf.as_mut_ptr()) };
        assert_eq!(r, OK);
        assert_eq!(buf.map(|c| c as u8), *b"abc\0");
        // SAFETY: NULL count pointer is what is being tested.
        let r = unsafe { two_call_str("abc", 4, std::ptr::null_mut(), buf.as_mut_ptr()) };
        assert_eq!(r, Err(INVALID));
        assert_eq!(fixed_string(&[b'a' as c_char, b'b' as c_char]), Err(INVALID), "no NUL");
    }
}
