//! The FFI boundary: every `unsafe` of the layer lives here (and only here).
//!
//! - [`xrNegotiateLoaderApiLayerInterface`], the only exported symbol, checks the loader's and
//!   the request's headers strictly and hands out [`get_instance_proc_addr`] and
//!   [`create_api_layer_instance`].
//! - [`create_api_layer_instance`] strips the extensions the layer emulates from the create info,
//!   adds XR_KHR_convert_timespec_time when the runtime has it, calls down, fills the
//!   per-instance dispatch table ([`next::Next`]) and registers the instance *before* returning
//!   (the loader resolves its core table through us right after).
//! - [`get_instance_proc_addr`] returns the layer's hooks ([`hooks`]) and emulated functions
//!   ([`emulated`], only for extensions the app enabled; otherwise `XR_ERROR_FUNCTION_UNSUPPORTED`)
//!   and forwards every other name untouched, so `xrLocateSpace`, `xrLocateViews`, `xrEndFrame`
//!   and the rest cost the app nothing. A runtime's own XR_EXT_hand_tracking, when the app
//!   enabled it, goes through [`native`]: forwarded, its joints fed to the hub and answered fused.
//!
//! Contract of every entry point: it catches panics ([`entry`], [`catch`]); a panic switches
//! its instance to bypass (hooks forward untouched, joints inactive) and is logged once; the
//! panicking call returns `XR_ERROR_RUNTIME_FAILURE` unless it can still forward the app's
//! original call. Pointers from the app are checked, turned into references or slices at once,
//! and never kept past the call. Threads: any; state is in [`crate::state`]'s maps.
#![allow(unsafe_code)]

pub mod emulated;
pub mod hooks;
pub mod native;
pub mod next;

use std::ffi::{c_char, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::Ordering;
use std::sync::Mutex;

use openxr_sys as sys;
use sys::loader::{
    ApiLayerCreateInfo, LoaderInterfaceStructureType as Lis, XrApiLayerNextInfo,
    XrNegotiateApiLayerRequest, XrNegotiateLoaderInfo,
};
use sys::pfn;
#[allow(unused_imports)]
use sys::Handle as _;
use xrfusion_engine::skeleton::HAND_JOINT_COUNT;

use crate::ext::{self, Ext};
use crate::hub::HubLink;
use crate::state::{self, InstanceState};
use crate::LAYER_NAME;

/// A hook as the loader's generic function pointer, `Some(..)`; the caller casts it back to `$t`,
/// the type of the name it asked for.
macro_rules! void_fn {
    ($f:expr, $t:ty) => {{
        let f: $t = $f;
        // SAFETY: function pointers all have the generic pointer's size; the caller casts it
        // back to the type of the name it asked for.
        Some(unsafe { std::mem::transmute::<$t, sys::pfn::VoidFunction>(f) })
    }};
}
pub(crate) use void_fn;

/// Runs an entry point's body; a panic becomes `XR_ERROR_RUNTIME_FAILURE` (and is logged).
pub(crate) fn entry(hook: &str, f: impl FnOnce() -> sys::Result) -> sys::Result {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|_| {
        crate::log(&format!("internal error in {hook}; returning XR_ERROR_RUNTIME_FAILURE"));
        sys::Result::ERROR_RUNTIME_FAILURE
    })
}

/// Runs the layer's own work inside a hook; a panic switches `inst` to bypass (logged once)
/// and gives `None`, so the hook can still forward the app's call untouched.
pub(crate) fn catch<T>(inst: &InstanceState, hook: &str, f: impl FnOnce() -> T) -> Option<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(v) => Some(v),
        Err(_) => {
            if !inst.bypass.swap(true, Ordering::Relaxed) {
                crate::log(&format!(
                    "internal error in {hook}; the layer passes through for this instance from now on"
                ));
            }
            None
        }
    }
}

/// The loader's negotiation entry point: the layer's only exported symbol.
///
/// # Safety
/// The loader passes valid pointers or NULL; NULLs and wrong headers are rejected.
#[no_mangle]
pub unsafe extern "system" fn xrNegotiateLoaderApiLayerInterface(
    loader_info: *const XrNegotiateLoaderInfo,
    layer_name: *const c_char,
    request: *mut XrNegotiateApiLayerRequest,
) -> sys::Result {
    entry("xrNegotiateLoaderApiLayerInterface", || {
        if loader_info.is_null() || request.is_null() || layer_name.is_null() {
            return sys::Result::ERROR_INITIALIZATION_FAILED;
        }
        // SAFETY: non-null (checked) and provided by the loader for this call.
        let (info, req, name) =
            unsafe { (&*loader_info, &mut *request, CStr::from_ptr(layer_name)) };
        if name.to_bytes() != LAYER_NAME.as_bytes() {
            return sys::Result::ERROR_INITIALIZATION_FAILED;
        }
        let iface = sys::loader::CURRENT_LOADER_API_LAYER_VERSION;
        let api = sys::CURRENT_API_VERSION;
        let info_ok = info.ty == Lis::LOADER_INFO
            && info.struct_version == XrNegotiateLoaderInfo::VERSION
            && info.struct_size == std::mem::size_of::<XrNegotiateLoaderInfo>()
            && info.min_interface_version <= iface
            && info.max_interface_version >= iface
            && info.min_api_version.major() <= 1
            && info.max_api_version.major() >= 1;
        let req_ok = req.ty == Lis::API_LAYER_REQUEST
            && req.struct_version == XrNegotiateApiLayerRequest::VERSION
            && req.struct_size == std::mem::size_of::<XrNegotiateApiLayerRequest>();
        if !info_ok || !req_ok {
            return sys::Result::ERROR_INITIALIZATION_FAILED;
        }
        // The newest 1.x we know, clamped into the loader's range.
        let mut version = api;
        if version.into_raw() > info.max_api_version.into_raw() {
            version = info.max_api_version;
        }
        req.layer_interface_version = iface;
        req.layer_api_version = version;
        req.get_instance_proc_addr = Some(get_instance_proc_addr);
        req.create_api_layer_instance = Some(create_api_layer_instance);
        sys::Result::SUCCESS
    })
}

/// Reads `n` C strings.
///
/// # Safety
/// `names` must point to `n` valid NUL-terminated strings (or be NULL with `n == 0`).
unsafe fn read_names(names: *const *const c_char, n: u32) -> Option<Vec<String>> {
    if n == 0 {
        return Some(Vec::new());
    }
    if names.is_null() {
        return None;
    }
    // SAFETY: the caller guarantees `n` entries.
    let slice = unsafe { std::slice::from_raw_parts(names, n as usize) };
    slice
        .iter()
        .map(|&p| {
            // SAFETY: each non-null entry is a NUL-terminated string (caller).
            (!p.is_null()).then(|| unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
        })
        .collect()
}

/// A fixed-size C char array as a string.
fn fixed_str(a: &[c_char]) -> String {
    let bytes: Vec<u8> = a.iter().take_while(|&&c| c != 0).map(|&c| c as u8).collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// Writes `s` into a fixed C char array, truncated and NUL-terminated.
pub(crate) fn write_fixed(dst: &mut [c_char], s: &str) {
    let n = s.len().min(dst.len().saturating_sub(1));
    for (d, b) in dst.iter_mut().zip(s.bytes().take(n)) {
        *d = b as c_char;
    }
    for d in dst.iter_mut().skip(n) {
        *d = 0;
    }
}

/// The runtime's (and lower layers') instance extensions through `gipa`, or `None`.
///
/// # Safety
/// `gipa` must be a valid `xrGetInstanceProcAddr`.
unsafe fn lower_extensions(
    gipa: pfn::GetInstanceProcAddr,
    layer: *const c_char,
) -> Result<Vec<sys::ExtensionProperties>, sys::Result> {
    // SAFETY: forwarded contract.
    unsafe { lower_extensions_of(gipa, sys::Instance::NULL, layer) }
}

/// As [`lower_extensions`], resolving the function for `instance`.
///
/// # Safety
/// `gipa` must be a valid `xrGetInstanceProcAddr` and `instance` NULL or one it created.
unsafe fn lower_extensions_of(
    gipa: pfn::GetInstanceProcAddr,
    instance: sys::Instance,
    layer: *const c_char,
) -> Result<Vec<sys::ExtensionProperties>, sys::Result> {
    // SAFETY: forwarded contract; the name is the type's.
    let f: Option<pfn::EnumerateInstanceExtensionProperties> =
        unsafe { next::resolve(gipa, instance, b"xrEnumerateInstanceExtensionProperties\0") };
    let f = f.ok_or(sys::Result::ERROR_FUNCTION_UNSUPPORTED)?;
    for _ in 0..4 {
        let mut n = 0u32;
        // SAFETY: two-call idiom, first call with capacity 0 and a valid count pointer.
        let r = unsafe { f(layer, 0, &mut n, std::ptr::null_mut()) };
        if r.into_raw() < 0 {
            return Err(r);
        }
        let mut v = vec![empty_ext_props(); n as usize];
        let mut m = 0u32;
        // SAFETY: `v` holds `n` initialised entries with their type set.
        let r = unsafe { f(layer, n, &mut m, v.as_mut_ptr()) };
        if r == sys::Result::ERROR_SIZE_INSUFFICIENT {
            continue; // the list grew between the calls
        }
        if r.into_raw() < 0 {
            return Err(r);
        }
        v.truncate(m as usize);
        return Ok(v);
    }
    Err(sys::Result::ERROR_SIZE_INSUFFICIENT)
}

fn empty_ext_props() -> sys::ExtensionProperties {
    sys::ExtensionProperties {
        ty: sys::ExtensionProperties::TYPE,
        next: std::ptr::null_mut(),
        extension_name: [0; sys::MAX_EXTENSION_NAME_SIZE],
        extension_version: 0,
    }
}

fn our_ext_props() -> Vec<sys::ExtensionProperties> {
    Ext::ALL
        .iter()
        .map(|e| {
            let mut p = empty_ext_props();
            write_fixed(&mut p.extension_name, e.name());
            p.extension_version = e.version();
            p
        })
        .collect()
}

/// `xrEnumerateInstanceExtensionProperties` as a layer above us (or a test) sees it: our name
/// gives our list; NULL gives the lower list with ours appended (the lower version wins for a
/// duplicate name); another layer's name is forwarded.
unsafe extern "system" fn enumerate_instance_extension_properties(
    layer_name: *const c_char,
    capacity: u32,
    count: *mut u32,
    props: *mut sys::ExtensionProperties,
) -> sys::Result {
    entry("xrEnumerateInstanceExtensionProperties", || {
        if count.is_null() || (capacity > 0 && props.is_null()) {
            return sys::Result::ERROR_VALIDATION_FAILURE;
        }
        let list = if layer_name.is_null() {
            let mut lower = match state::last_next_gipa() {
                // SAFETY: a gipa the loader gave an earlier instance creation; still loaded.
                Some(g) => unsafe { lower_extensions(g, std::ptr::null()) }.unwrap_or_default(),
                None => Vec::new(),
            };
            for ours in our_ext_props() {
                let name = fixed_str(&ours.extension_name);
                if !lower.iter().any(|l| fixed_str(&l.extension_name) == name) {
                    lower.push(ours);
                }
            }
            lower
        } else {
            // SAFETY: non-null, NUL-terminated (the API's contract for layerName).
            let name = unsafe { CStr::from_ptr(layer_name) };
            if name.to_bytes() == LAYER_NAME.as_bytes() {
                our_ext_props()
            } else {
                match state::last_next_gipa() {
                    // SAFETY: as above; `layer_name` is forwarded unchanged.
                    Some(g) => match unsafe { lower_extensions(g, layer_name) } {
                        Ok(v) => v,
                        Err(e) => return e,
                    },
                    None => return sys::Result::ERROR_API_LAYER_NOT_PRESENT,
                }
            }
        };
        // SAFETY: checked non-null.
        unsafe { *count = list.len() as u32 };
        if capacity == 0 {
            return sys::Result::SUCCESS;
        }
        if (capacity as usize) < list.len() {
            return sys::Result::ERROR_SIZE_INSUFFICIENT;
        }
        // SAFETY: the app provides `capacity` entries (checked non-null).
        let out = unsafe { std::slice::from_raw_parts_mut(props, list.len()) };
        if out.iter().any(|p| p.ty != sys::ExtensionProperties::TYPE) {
            return sys::Result::ERROR_VALIDATION_FAILURE;
        }
        for (o, l) in out.iter_mut().zip(&list) {
            o.extension_name = l.extension_name;
            o.extension_version = l.extension_version;
        }
        sys::Result::SUCCESS
    })
}

/// Creates the instance through the rest of the chain.
///
/// # Safety
/// Called by the loader (or a layer above) with valid pointers; NULLs and wrong headers are
/// rejected.
pub unsafe extern "system" fn create_api_layer_instance(
    info: *const sys::InstanceCreateInfo,
    layer_info: *const ApiLayerCreateInfo,
    instance: *mut sys::Instance,
) -> sys::Result {
    entry("xrCreateApiLayerInstance", || {
        if info.is_null() || layer_info.is_null() || instance.is_null() {
            return sys::Result::ERROR_INITIALIZATION_FAILED;
        }
        // SAFETY: non-null, valid for this call (loader contract).
        let (ci, li) = unsafe { (&*info, &*layer_info) };
        if li.ty != Lis::API_LAYER_CREATE_INFO
            || li.struct_version != ApiLayerCreateInfo::VERSION
            || li.struct_size != std::mem::size_of::<ApiLayerCreateInfo>()
            || li.next_info.is_null()
        {
            return sys::Result::ERROR_INITIALIZATION_FAILED;
        }
        // SAFETY: non-null (checked), loader-owned for this call.
        let ni = unsafe { &*li.next_info };
        if ni.ty != Lis::API_LAYER_NEXT_INFO
            || ni.struct_version != XrApiLayerNextInfo::VERSION
            || ni.struct_size != std::mem::size_of::<XrApiLayerNextInfo>()
            || fixed_str(&ni.layer_name) != LAYER_NAME
        {
            return sys::Result::ERROR_INITIALIZATION_FAILED;
        }
        let gipa = ni.next_get_instance_proc_addr;
        // SAFETY: the API's contract for the create info's name array.
        let Some(requested) =
            (unsafe { read_names(ci.enabled_extension_names, ci.enabled_extension_count) })
        else {
            return sys::Result::ERROR_VALIDATION_FAILURE;
        };
        let mut li2 = *li;
        li2.next_info = ni.next;
        // SAFETY: the next layer's gipa, valid while the layer chain exists.
        let lower = unsafe { lower_extensions(gipa, std::ptr::null()) }.or_else(|_| {
            // Layers below (Debian's core validation layer) may not answer an instance-less
            // query: ask through a throw-away instance instead (mbucchia's template does the
            // same).
            // SAFETY: the chain below us, with a minimal copy of the app's create info.
            unsafe { lower_extensions_via_instance(ni, &li2, ci) }
        });
        let lower_names: Option<Vec<String>> = match &lower {
            Ok(v) => Some(v.iter().map(|p| fixed_str(&p.extension_name)).collect()),
            Err(e) => {
                crate::log(&format!(
                    "could not list the runtime's extensions ({e:?}); emulating all of ours"
                ));
                None
            }
        };
        let mut plan = ext::plan(&requested, lower_names.as_deref());
        let mut r = sys::Result::ERROR_RUNTIME_FAILURE;
        for attempt in 0..2 {
            let c_names: Vec<CString> =
                plan.down.iter().filter_map(|n| CString::new(n.as_str()).ok()).collect();
            let ptrs: Vec<*const c_char> = c_names.iter().map(|c| c.as_ptr()).collect();
            let mut ci2 = *ci;
            ci2.enabled_extension_count = ptrs.len() as u32;
            ci2.enabled_extension_names =
                if ptrs.is_empty() { std::ptr::null() } else { ptrs.as_ptr() };
            // SAFETY: the next layer's create function with our copies, which outlive the call.
            r = unsafe { (ni.next_create_api_layer_instance)(&ci2, &li2, instance) };
            let added_timespec =
                plan.timespec && !requested.iter().any(|n| n == "XR_KHR_convert_timespec_time");
            if r == sys::Result::ERROR_EXTENSION_NOT_PRESENT && added_timespec && attempt == 0 {
                plan.down.retain(|n| n != "XR_KHR_convert_timespec_time");
                plan.timespec = false;
                continue;
            }
            break;
        }
        if r.into_raw() < 0 {
            return r;
        }
        // SAFETY: the next create succeeded and wrote the handle.
        let handle = unsafe { *instance };
        // SAFETY: gipa and the instance it just created.
        let table = unsafe { next::Next::load(gipa, handle) };
        if plan.timespec
            && (table.convert_time_to_timespec.is_none()
                || table.convert_timespec_to_time.is_none())
        {
            plan.timespec = false;
        }
        let runtime_name = runtime_name(&table, handle);
        let app_name = fixed_str(&ci.application_info.application_name);
        if !plan.timespec {
            crate::log(&format!(
                "{runtime_name} lacks XR_KHR_convert_timespec_time: assuming its XrTime is CLOCK_MONOTONIC nanoseconds"
            ));
        }
        if plan.native_fb_body {
            crate::log(&format!(
                "{runtime_name} has XR_FB_body_tracking: the app's body trackers are the runtime's; their joints feed the hub and the app gets the fused body while the hub has one"
            ));
        }
        if plan.native_hand_tracking {
            crate::log(&format!(
                "{runtime_name} has XR_EXT_hand_tracking: the app's hand trackers are the runtime's; their joints feed the hub and the app gets the fused hands while the hub has them"
            ));
        }
        state::add_instance(InstanceState {
            handle,
            next: table,
            plan,
            bypass: Default::default(),
            hub: HubLink::start(&runtime_name, &app_name),
            runtime_name,
            actions: Mutex::new(None),
            app_profiles: Mutex::new(Vec::new()),
            panic_in: Mutex::new(None),
            panic_armed: Default::default(),
        });
        r
    })
}

/// Creates an instance below us with no extensions, lists the extensions through it, and
/// destroys it.
///
/// # Safety
/// `ni` and `li` are the loader's next info and our advanced copy of its create info; `ci` the
/// app's create info.
unsafe fn lower_extensions_via_instance(
    ni: &XrApiLayerNextInfo,
    li: &ApiLayerCreateInfo,
    ci: &sys::InstanceCreateInfo,
) -> Result<Vec<sys::ExtensionProperties>, sys::Result> {
    let mut tmp_ci = *ci;
    tmp_ci.next = std::ptr::null();
    tmp_ci.enabled_extension_count = 0;
    tmp_ci.enabled_extension_names = std::ptr::null();
    let mut tmp = sys::Instance::NULL;
    // SAFETY: the next layer's create function with valid structs.
    let r = unsafe { (ni.next_create_api_layer_instance)(&tmp_ci, li, &mut tmp) };
    if r.into_raw() < 0 {
        return Err(r);
    }
    let gipa = ni.next_get_instance_proc_addr;
    // SAFETY: the instance was just created through `gipa`'s chain.
    let list = unsafe { lower_extensions_of(gipa, tmp, std::ptr::null()) };
    // SAFETY: as above; the name is the type's.
    let destroy: Option<pfn::DestroyInstance> =
        unsafe { next::resolve(gipa, tmp, b"xrDestroyInstance\0") };
    if let Some(d) = destroy {
        // SAFETY: destroying the throw-away instance we created.
        let _ = unsafe { d(tmp) };
    }
    list
}

fn runtime_name(next: &next::Next, instance: sys::Instance) -> String {
    let Some(f) = next.get_instance_properties else { return "unknown".into() };
    let mut p = sys::InstanceProperties {
        ty: sys::InstanceProperties::TYPE,
        next: std::ptr::null_mut(),
        runtime_version: sys::Version::from_raw(0),
        runtime_name: [0; sys::MAX_RUNTIME_NAME_SIZE],
    };
    // SAFETY: the next layer's function for this instance, with a valid out struct.
    let r = unsafe { f(instance, &mut p) };
    if r == sys::Result::SUCCESS {
        fixed_str(&p.runtime_name)
    } else {
        "unknown".into()
    }
}

/// The layer's `xrGetInstanceProcAddr`.
///
/// # Safety
/// `name` must be NUL-terminated and `function` writable, or NULL (rejected).
pub unsafe extern "system" fn get_instance_proc_addr(
    instance: sys::Instance,
    name: *const c_char,
    function: *mut Option<pfn::VoidFunction>,
) -> sys::Result {
    entry("xrGetInstanceProcAddr", || {
        if name.is_null() || function.is_null() {
            return sys::Result::ERROR_VALIDATION_FAILURE;
        }
        // SAFETY: non-null and NUL-terminated (the API's contract).
        let cname = unsafe { CStr::from_ptr(name) };
        let Ok(s) = cname.to_str() else {
            // SAFETY: checked non-null.
            unsafe { *function = None };
            return sys::Result::ERROR_FUNCTION_UNSUPPORTED;
        };
        let (r, f) = lookup(instance, s, name);
        // SAFETY: checked non-null.
        unsafe { *function = f };
        r
    })
}

fn lookup(
    instance: sys::Instance,
    s: &str,
    name: *const c_char,
) -> (sys::Result, Option<pfn::VoidFunction>) {
    macro_rules! ours {
        ($f:expr, $t:ty) => {{
            let f: $t = $f;
            // SAFETY: every function pointer has the size of the generic one; the caller casts
            // it back to the type of the name it asked for.
            (sys::Result::SUCCESS, Some(unsafe { std::mem::transmute::<$t, pfn::VoidFunction>(f) }))
        }};
    }
    match s {
        "xrGetInstanceProcAddr" => return ours!(get_instance_proc_addr, pfn::GetInstanceProcAddr),
        "xrEnumerateInstanceExtensionProperties" => {
            return ours!(
                enumerate_instance_extension_properties,
                pfn::EnumerateInstanceExtensionProperties
            )
        }
        _ => {}
    }
    if instance == sys::Instance::NULL {
        return match state::last_next_gipa() {
            Some(g) => {
                let mut f = None;
                // SAFETY: forwarding the query unchanged to a live next gipa.
                let r = unsafe { g(instance, name, &mut f) };
                (r, f)
            }
            None => (sys::Result::ERROR_HANDLE_INVALID, None),
        };
    }
    let Some(inst) = state::instance(instance) else {
        return (sys::Result::ERROR_HANDLE_INVALID, None);
    };
    if let Some(e) = emulated::owner(s) {
        if inst.plan.emulated.contains(e) {
            if !inst.ext_enabled(e) {
                return (sys::Result::ERROR_FUNCTION_UNSUPPORTED, None);
            }
            if let Some(f) = emulated::function(s) {
                return (sys::Result::SUCCESS, Some(f));
            }
        } else if (e == Ext::HandTracking && inst.plan.native_hand_tracking)
            || (e == Ext::FbBody && inst.plan.native_fb_body)
            || (e == Ext::HtcBody && inst.plan.native_htc_body)
            || (e == Ext::BdBody && inst.plan.native_bd_body)
        {
            // xrGetBodySkeletonHTC is not among them: the runtime's own, untouched
            // (xrGetBodySkeletonFB is, for the META trackers the layer may serve itself).
            if let Some(f) = native::function(s) {
                return (sys::Result::SUCCESS, Some(f));
            }
        }
    } else if let Some(f) = hooks::function(s) {
        return (sys::Result::SUCCESS, Some(f));
    }
    let mut f = None;
    // SAFETY: forwarding unchanged to this instance's next gipa.
    let r = unsafe { (inst.next.get_instance_proc_addr)(instance, name, &mut f) };
    (r, f)
}

/// Walks an output next chain and returns the first struct of type `ty`.
///
/// # Safety
/// `next` must be NULL or a valid chain of OpenXR output structs.
pub(crate) unsafe fn find_out(
    mut next: *mut std::ffi::c_void,
    ty: sys::StructureType,
) -> Option<*mut sys::BaseOutStructure> {
    let mut guard = 0;
    while !next.is_null() && guard < 64 {
        let b = next.cast::<sys::BaseOutStructure>();
        // SAFETY: each link is a valid OpenXR struct starting with the base header (caller).
        let h = unsafe { &*b };
        if h.ty == ty {
            return Some(b);
        }
        next = h.next.cast();
        guard += 1;
    }
    None
}

/// The 26 joint velocities an `XrHandJointVelocitiesEXT` in the output chain `next` asks for:
/// `Ok(None)` without one, `Err(())` when it is there with a wrong count or a NULL array (the
/// spec's validation error).
///
/// # Safety
/// `next` must be NULL or a valid chain of OpenXR output structs, whose velocity array (if any)
/// is valid for this call.
pub(crate) unsafe fn hand_velocities<'a>(
    next: *mut std::ffi::c_void,
) -> Result<Option<&'a mut [sys::HandJointVelocityEXT]>, ()> {
    // SAFETY: the caller's chain.
    let Some(p) = (unsafe { find_out(next, sys::StructureType::HAND_JOINT_VELOCITIES_EXT) }) else {
        return Ok(None);
    };
    // SAFETY: the node's type says it is this struct.
    let v = unsafe { &mut *p.cast::<sys::HandJointVelocitiesEXT>() };
    if v.joint_count as usize != HAND_JOINT_COUNT || v.joint_velocities.is_null() {
        return Err(());
    }
    // SAFETY: the app's array of 26 velocities (count checked).
    Ok(Some(unsafe { std::slice::from_raw_parts_mut(v.joint_velocities, HAND_JOINT_COUNT) }))
}

/// Walks an input next chain and returns the first struct of type `ty`.
///
/// # Safety
/// `next` must be NULL or a valid chain of OpenXR input structs.
pub(crate) unsafe fn find_in(
    mut next: *const std::ffi::c_void,
    ty: sys::StructureType,
) -> Option<*const sys::BaseInStructure> {
    let mut guard = 0;
    while !next.is_null() && guard < 64 {
        let b = next.cast::<sys::BaseInStructure>();
        // SAFETY: each link is a valid OpenXR struct starting with the base header (caller).
        let h = unsafe { &*b };
        if h.ty == ty {
            return Some(b);
        }
        next = h.next.cast();
        guard += 1;
    }
    None
}
