//! The fake vrserver side and every `unsafe` of the stand-in: loading the driver library like
//! vrserver does, the host interfaces it hands the driver (`IVRDriverContext`,
//! `IVRServerDriverHost_006`, `IVRProperties_001`, `IVRSettings_003`, `IVRDriverLog_001`,
//! `IVRDriverInput_003`) with the real vtable layouts ([`xrfusion_driver::abi`]), and the calls
//! into the driver's provider and device vtables.
//!
//! The host state is one process-wide [`HostState`] behind a mutex (one vrserver per process).
//! No lock is held while calling into the driver: `TrackedDeviceAdded` calls the device's
//! `Activate`, which calls back into the properties and settings, as in vrserver.
//!
//! Device indices are vrserver's: 0 is the HMD; the scripted devices (HMD, controllers) are
//! registered first as another driver's, then the driver's trackers get the next indices.
//! Property containers are `index + 1` (0 is `k_ulInvalidPropertyContainer`).

#![allow(unsafe_code)]

use std::collections::{BTreeMap, HashMap};
use std::ffi::{c_char, c_void, CStr};
use std::path::Path;
use std::sync::{Mutex, MutexGuard};

use serde_json::Value;
use xrfusion_driver::abi::{
    self, DeviceVtable, DriverContextVtable, DriverInputVtable, DriverLogVtable, DriverPose,
    HmdDriverFactoryFn, Interface, PropertiesVtable, PropertyRead, PropertyWrite, ProviderVtable,
    ServerDriverHostVtable, SettingsVtable, TrackedDevicePose, VrEvent, MAX_TRACKED_DEVICES,
};

/// A stored property: its type tag and bytes (strings with their NUL).
#[derive(Clone, Debug, PartialEq)]
pub struct Prop {
    pub tag: u32,
    pub bytes: Vec<u8>,
}

impl Prop {
    /// The value as JSON, decoded by its tag.
    pub fn to_json(&self) -> Value {
        let b = &self.bytes;
        match self.tag {
            abi::tag::STRING => {
                let n = b.iter().position(|&c| c == 0).unwrap_or(b.len());
                Value::String(String::from_utf8_lossy(&b[..n]).into_owned())
            }
            abi::tag::INT32 if b.len() == 4 => {
                Value::from(i32::from_ne_bytes([b[0], b[1], b[2], b[3]]))
            }
            abi::tag::UINT64 if b.len() == 8 => {
                Value::from(u64::from_ne_bytes(b[..8].try_into().unwrap_or([0; 8])))
            }
            abi::tag::BOOL if b.len() == 1 => Value::Bool(b[0] != 0),
            abi::tag::FLOAT if b.len() == 4 => {
                Value::from(f32::from_ne_bytes([b[0], b[1], b[2], b[3]]) as f64)
            }
            _ => Value::String(format!("<tag {} {} bytes>", self.tag, b.len())),
        }
    }
}

/// One device vrserver knows.
#[derive(Clone, Debug)]
pub struct HostDevice {
    pub serial: String,
    pub class: i32,
    /// The driver's `ITrackedDeviceServerDriver*` (0 for the scripted devices).
    pub driver_object: usize,
    pub activate_result: Option<i32>,
}

/// One `TrackedDevicePoseUpdated`, with the host time of the call.
#[derive(Clone, Copy, Debug)]
pub struct PoseUpdate {
    pub index: u32,
    pub host_ns: i64,
    pub pose: DriverPose,
}

/// Everything the fake vrserver holds and records.
#[derive(Debug, Default)]
pub struct HostState {
    pub devices: Vec<HostDevice>,
    pub props: HashMap<(u64, u32), Prop>,
    /// `(section, key)` → value (JSON: bool, number or string).
    pub settings: BTreeMap<(String, String), Value>,
    pub settings_written: Vec<(String, String, String)>,
    pub raw: Vec<TrackedDevicePose>,
    pub poses: Vec<PoseUpdate>,
    /// Pose updates refused: wrong struct size, an index that is not the driver's.
    pub bad_pose_updates: u64,
    pub property_errors: u64,
    pub interfaces_requested: Vec<String>,
    pub interfaces_refused: Vec<String>,
    pub log: Vec<String>,
    pub events: Vec<VrEvent>,
    pub input_calls: u64,
    /// Echo the driver's log to stderr.
    pub echo_log: bool,
}

static HOST: Mutex<Option<HostState>> = Mutex::new(None);

fn host() -> MutexGuard<'static, Option<HostState>> {
    HOST.lock().unwrap_or_else(|p| p.into_inner())
}

/// Runs `f` on the host state (created on first use).
pub fn with_host<R>(f: impl FnOnce(&mut HostState) -> R) -> R {
    let mut g = host();
    f(g.get_or_insert_with(HostState::default))
}

/// Replaces the host state (a fresh vrserver).
pub fn reset_host(state: HostState) {
    *host() = Some(state);
}

/// Takes the host state out (at the end of a run).
pub fn take_host() -> HostState {
    host().take().unwrap_or_default()
}

fn cstr(p: *const c_char) -> String {
    if p.is_null() {
        return String::new();
    }
    // SAFETY: the driver passes NUL-terminated strings (the interfaces' contract).
    unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
}

/// Catches a panic in a host callback (it must never unwind into the driver).
fn guard<R>(default: R, f: impl FnOnce() -> R) -> R {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or(default)
}

// ---------------------------------------------------------------------------------------------
// IVRDriverContext.

const CONTEXT_VT: DriverContextVtable = DriverContextVtable {
    get_generic_interface: ctx_get_generic_interface,
    get_driver_handle: ctx_get_driver_handle,
};
static CONTEXT: Interface<DriverContextVtable> = Interface { vtable: &CONTEXT_VT };

unsafe extern "C" fn ctx_get_generic_interface(
    _this: *mut c_void,
    name: *const c_char,
    err: *mut i32,
) -> *mut c_void {
    guard(std::ptr::null_mut(), || {
        let n = cstr(name);
        let p: *const c_void = match n.as_str() {
            "IVRServerDriverHost_006" => &SERVER as *const _ as *const c_void,
            "IVRProperties_001" => &PROPERTIES as *const _ as *const c_void,
            "IVRSettings_003" => &SETTINGS as *const _ as *const c_void,
            "IVRDriverLog_001" => &LOG as *const _ as *const c_void,
            "IVRDriverInput_003" => &INPUT as *const _ as *const c_void,
            _ => std::ptr::null(),
        };
        let code = if p.is_null() { abi::init_error::INIT_INTERFACE_NOT_FOUND } else { 0 };
        with_host(|h| {
            if p.is_null() {
                h.interfaces_refused.push(n.clone());
            } else {
                h.interfaces_requested.push(n.clone());
            }
        });
        if !err.is_null() {
            // SAFETY: the driver passes a writable EVRInitError or NULL.
            unsafe { *err = code };
        }
        p as *mut c_void
    })
}

unsafe extern "C" fn ctx_get_driver_handle(_this: *mut c_void) -> u64 {
    0x1000
}

// ---------------------------------------------------------------------------------------------
// IVRServerDriverHost_006.

const SERVER_VT: ServerDriverHostVtable = ServerDriverHostVtable {
    tracked_device_added: sh_tracked_device_added,
    tracked_device_pose_updated: sh_pose_updated,
    vsync_event: sh_vsync_event,
    vendor_specific_event: sh_vendor_specific_event,
    is_exiting: sh_is_exiting,
    poll_next_event: sh_poll_next_event,
    get_raw_tracked_device_poses: sh_get_raw_poses,
    request_restart: sh_request_restart,
    get_frame_timings: sh_get_frame_timings,
    set_display_eye_to_head: sh_set_display_eye_to_head,
    set_display_projection_raw: sh_set_display_projection_raw,
    set_recommended_render_target_size: sh_set_recommended_render_target_size,
};
static SERVER: Interface<ServerDriverHostVtable> = Interface { vtable: &SERVER_VT };

unsafe extern "C" fn sh_tracked_device_added(
    _this: *mut c_void,
    serial: *const c_char,
    class: i32,
    driver: *mut c_void,
) -> bool {
    guard(false, || {
        let serial = cstr(serial);
        let index = with_host(|h| {
            // vrserver refuses a second device with the same serial, and a NULL driver.
            if driver.is_null()
                || serial.is_empty()
                || h.devices.iter().any(|d| d.serial == serial)
                || h.devices.len() >= MAX_TRACKED_DEVICES
            {
                return None;
            }
            h.devices.push(HostDevice {
                serial: serial.clone(),
                class,
                driver_object: driver as usize,
                activate_result: None,
            });
            Some(h.devices.len() as u32 - 1)
        });
        let Some(index) = index else { return false };
        // As vrserver: Activate(index) on the device, no host lock held.
        // SAFETY: `driver` is the driver's ITrackedDeviceServerDriver_005 object.
        let r = unsafe { (vtable::<DeviceVtable>(driver).activate)(driver, index) };
        with_host(|h| h.devices[index as usize].activate_result = Some(r));
        true
    })
}

unsafe extern "C" fn sh_pose_updated(
    _this: *mut c_void,
    index: u32,
    pose: *const DriverPose,
    size: u32,
) {
    guard((), || {
        let now = xrfusion_ipc::host_now_ns();
        with_host(|h| {
            let ours = h.devices.get(index as usize).is_some_and(|d| d.driver_object != 0);
            if pose.is_null() || size as usize != std::mem::size_of::<DriverPose>() || !ours {
                h.bad_pose_updates += 1;
                return;
            }
            // SAFETY: a DriverPose_t reference of the size checked above.
            let p = unsafe { *pose };
            h.poses.push(PoseUpdate { index, host_ns: now, pose: p });
        })
    })
}

unsafe extern "C" fn sh_vsync_event(_this: *mut c_void, _offset: f64) {}
unsafe extern "C" fn sh_vendor_specific_event(
    _this: *mut c_void,
    _device: u32,
    _event: u32,
    _data: *const c_void,
    _offset: f64,
) {
}
unsafe extern "C" fn sh_is_exiting(_this: *mut c_void) -> bool {
    false
}

unsafe extern "C" fn sh_poll_next_event(_this: *mut c_void, ev: *mut VrEvent, size: u32) -> bool {
    guard(false, || {
        if ev.is_null() || size as usize != std::mem::size_of::<VrEvent>() {
            return false;
        }
        match with_host(|h| h.events.pop()) {
            Some(e) => {
                // SAFETY: a writable VREvent_t of the size checked above.
                unsafe { *ev = e };
                true
            }
            None => false,
        }
    })
}

unsafe extern "C" fn sh_get_raw_poses(
    _this: *mut c_void,
    _predicted_s: f32,
    out: *mut TrackedDevicePose,
    count: u32,
) {
    guard((), || {
        if out.is_null() {
            return;
        }
        with_host(|h| {
            for i in 0..(count as usize).min(MAX_TRACKED_DEVICES) {
                let p = h.raw.get(i).copied().unwrap_or_default();
                // SAFETY: the driver passes an array of `count` poses.
                unsafe { *out.add(i) = p };
            }
        })
    })
}

unsafe extern "C" fn sh_request_restart(
    _this: *mut c_void,
    _a: *const c_char,
    _b: *const c_char,
    _c: *const c_char,
    _d: *const c_char,
) {
}
unsafe extern "C" fn sh_get_frame_timings(_this: *mut c_void, _t: *mut c_void, _n: u32) -> u32 {
    0
}
unsafe extern "C" fn sh_set_display_eye_to_head(
    _this: *mut c_void,
    _d: u32,
    _l: *const c_void,
    _r: *const c_void,
) {
}
unsafe extern "C" fn sh_set_display_projection_raw(
    _this: *mut c_void,
    _d: u32,
    _l: *const c_void,
    _r: *const c_void,
) {
}
unsafe extern "C" fn sh_set_recommended_render_target_size(
    _this: *mut c_void,
    _d: u32,
    _w: u32,
    _h: u32,
) {
}

// ---------------------------------------------------------------------------------------------
// IVRProperties_001.

const PROPERTIES_VT: PropertiesVtable = PropertiesVtable {
    read_property_batch: pr_read,
    write_property_batch: pr_write,
    get_prop_error_name_from_enum: pr_error_name,
    tracked_device_to_property_container: pr_container,
};
static PROPERTIES: Interface<PropertiesVtable> = Interface { vtable: &PROPERTIES_VT };

fn container_ok(h: &HostState, c: u64) -> bool {
    c >= 1 && (c as usize) <= h.devices.len()
}

unsafe extern "C" fn pr_read(
    _this: *mut c_void,
    container: u64,
    batch: *mut PropertyRead,
    n: u32,
) -> i32 {
    guard(abi::prop_error::INVALID_DEVICE, || {
        if batch.is_null() {
            return abi::prop_error::INVALID_DEVICE;
        }
        with_host(|h| {
            let valid = container_ok(h, container);
            for i in 0..n as usize {
                // SAFETY: the driver passes `n` PropertyRead_t entries.
                let e = unsafe { &mut *batch.add(i) };
                let Some(p) = h.props.get(&(container, e.prop)).filter(|_| valid) else {
                    e.error = if valid {
                        abi::prop_error::UNKNOWN_PROPERTY
                    } else {
                        abi::prop_error::INVALID_DEVICE
                    };
                    continue;
                };
                e.tag = p.tag;
                e.required_buffer_size = p.bytes.len() as u32;
                if e.buffer.is_null() || (e.buffer_size as usize) < p.bytes.len() {
                    e.error = abi::prop_error::BUFFER_TOO_SMALL;
                    continue;
                }
                // SAFETY: the entry's buffer holds `buffer_size` >= len bytes.
                unsafe {
                    std::ptr::copy_nonoverlapping(
                        p.bytes.as_ptr(),
                        e.buffer as *mut u8,
                        p.bytes.len(),
                    )
                };
                e.error = abi::prop_error::SUCCESS;
            }
            if valid {
                abi::prop_error::SUCCESS
            } else {
                abi::prop_error::INVALID_DEVICE
            }
        })
    })
}

unsafe extern "C" fn pr_write(
    _this: *mut c_void,
    container: u64,
    batch: *mut PropertyWrite,
    n: u32,
) -> i32 {
    guard(abi::prop_error::INVALID_DEVICE, || {
        if batch.is_null() {
            return abi::prop_error::INVALID_DEVICE;
        }
        with_host(|h| {
            let valid = container_ok(h, container);
            for i in 0..n as usize {
                // SAFETY: the driver passes `n` PropertyWrite_t entries.
                let e = unsafe { &mut *batch.add(i) };
                if !valid {
                    e.error = abi::prop_error::INVALID_DEVICE;
                    h.property_errors += 1;
                    continue;
                }
                if e.write_type != abi::PROPERTY_WRITE_SET {
                    h.props.remove(&(container, e.prop));
                    e.error = abi::prop_error::SUCCESS;
                    continue;
                }
                let bytes = if e.buffer.is_null() {
                    Vec::new()
                } else {
                    // SAFETY: the entry's buffer holds `buffer_size` bytes.
                    unsafe {
                        std::slice::from_raw_parts(e.buffer as *const u8, e.buffer_size as usize)
                    }
                    .to_vec()
                };
                let size_ok = match e.tag {
                    abi::tag::STRING => bytes.last() == Some(&0),
                    abi::tag::INT32 | abi::tag::FLOAT => bytes.len() == 4,
                    abi::tag::UINT64 | abi::tag::DOUBLE => bytes.len() == 8,
                    abi::tag::BOOL => bytes.len() == 1,
                    _ => !bytes.is_empty(),
                };
                if !size_ok {
                    e.error = abi::prop_error::WRONG_DATA_TYPE;
                    h.property_errors += 1;
                    continue;
                }
                h.props.insert((container, e.prop), Prop { tag: e.tag, bytes });
                e.error = abi::prop_error::SUCCESS;
            }
            if valid {
                abi::prop_error::SUCCESS
            } else {
                abi::prop_error::INVALID_DEVICE
            }
        })
    })
}

unsafe extern "C" fn pr_error_name(_this: *mut c_void, _e: i32) -> *const c_char {
    c"TrackedPropertyError".as_ptr()
}

unsafe extern "C" fn pr_container(_this: *mut c_void, index: u32) -> u64 {
    guard(0, || {
        with_host(|h| if (index as usize) < h.devices.len() { index as u64 + 1 } else { 0 })
    })
}

// ---------------------------------------------------------------------------------------------
// IVRSettings_003.

const SETTINGS_VT: SettingsVtable = SettingsVtable {
    get_settings_error_name_from_enum: st_error_name,
    set_bool: st_set_bool,
    set_int32: st_set_int32,
    set_float: st_set_float,
    set_string: st_set_string,
    get_bool: st_get_bool,
    get_int32: st_get_int32,
    get_float: st_get_float,
    get_string: st_get_string,
    remove_section: st_remove_section,
    remove_key_in_section: st_remove_key,
};
static SETTINGS: Interface<SettingsVtable> = Interface { vtable: &SETTINGS_VT };

fn set_err(err: *mut i32, code: i32) {
    if !err.is_null() {
        // SAFETY: the driver passes a writable EVRSettingsError or NULL.
        unsafe { *err = code };
    }
}

fn setting(s: *const c_char, k: *const c_char) -> Option<Value> {
    let key = (cstr(s), cstr(k));
    with_host(|h| h.settings.get(&key).cloned())
}

fn store_setting(s: *const c_char, k: *const c_char, v: Value) {
    let (s, k) = (cstr(s), cstr(k));
    with_host(|h| {
        let text = match &v {
            Value::String(t) => t.clone(),
            other => other.to_string(),
        };
        h.settings_written.push((s.clone(), k.clone(), text));
        h.settings.insert((s, k), v);
    })
}

unsafe extern "C" fn st_error_name(_this: *mut c_void, _e: i32) -> *const c_char {
    c"VRSettingsError".as_ptr()
}
unsafe extern "C" fn st_set_bool(
    _t: *mut c_void,
    s: *const c_char,
    k: *const c_char,
    v: bool,
    err: *mut i32,
) {
    guard((), || {
        store_setting(s, k, Value::Bool(v));
        set_err(err, abi::settings_error::NONE)
    })
}
unsafe extern "C" fn st_set_int32(
    _t: *mut c_void,
    s: *const c_char,
    k: *const c_char,
    v: i32,
    err: *mut i32,
) {
    guard((), || {
        store_setting(s, k, Value::from(v));
        set_err(err, abi::settings_error::NONE)
    })
}
unsafe extern "C" fn st_set_float(
    _t: *mut c_void,
    s: *const c_char,
    k: *const c_char,
    v: f32,
    err: *mut i32,
) {
    guard((), || {
        store_setting(s, k, Value::from(v as f64));
        set_err(err, abi::settings_error::NONE)
    })
}
unsafe extern "C" fn st_set_string(
    _t: *mut c_void,
    s: *const c_char,
    k: *const c_char,
    v: *const c_char,
    err: *mut i32,
) {
    guard((), || {
        store_setting(s, k, Value::String(cstr(v)));
        set_err(err, abi::settings_error::NONE)
    })
}
unsafe extern "C" fn st_get_bool(
    _t: *mut c_void,
    s: *const c_char,
    k: *const c_char,
    err: *mut i32,
) -> bool {
    guard(false, || match setting(s, k).and_then(|v| v.as_bool()) {
        Some(b) => {
            set_err(err, abi::settings_error::NONE);
            b
        }
        None => {
            set_err(err, abi::settings_error::UNSET_SETTING_HAS_NO_DEFAULT);
            false
        }
    })
}
unsafe extern "C" fn st_get_int32(
    _t: *mut c_void,
    s: *const c_char,
    k: *const c_char,
    err: *mut i32,
) -> i32 {
    guard(0, || match setting(s, k).and_then(|v| v.as_i64()) {
        Some(i) => {
            set_err(err, abi::settings_error::NONE);
            i as i32
        }
        None => {
            set_err(err, abi::settings_error::UNSET_SETTING_HAS_NO_DEFAULT);
            0
        }
    })
}
unsafe extern "C" fn st_get_float(
    _t: *mut c_void,
    s: *const c_char,
    k: *const c_char,
    err: *mut i32,
) -> f32 {
    guard(0.0, || match setting(s, k).and_then(|v| v.as_f64()) {
        Some(f) => {
            set_err(err, abi::settings_error::NONE);
            f as f32
        }
        None => {
            set_err(err, abi::settings_error::UNSET_SETTING_HAS_NO_DEFAULT);
            0.0
        }
    })
}
unsafe extern "C" fn st_get_string(
    _t: *mut c_void,
    s: *const c_char,
    k: *const c_char,
    buf: *mut c_char,
    len: u32,
    err: *mut i32,
) {
    guard((), || {
        let v = match setting(s, k) {
            Some(Value::String(t)) => Some(t),
            Some(Value::Bool(b)) => Some(b.to_string()),
            Some(Value::Number(n)) => Some(n.to_string()),
            _ => None,
        };
        let Some(v) = v else {
            set_err(err, abi::settings_error::UNSET_SETTING_HAS_NO_DEFAULT);
            if !buf.is_null() && len > 0 {
                // SAFETY: the buffer holds `len` > 0 bytes.
                unsafe { *buf = 0 };
            }
            return;
        };
        if buf.is_null() || len == 0 {
            set_err(err, abi::settings_error::READ_FAILED);
            return;
        }
        let n = v.len().min(len as usize - 1);
        // SAFETY: the buffer holds `len` bytes; we write n + 1 <= len.
        unsafe {
            std::ptr::copy_nonoverlapping(v.as_ptr() as *const c_char, buf, n);
            *buf.add(n) = 0;
        }
        set_err(err, abi::settings_error::NONE);
    })
}
unsafe extern "C" fn st_remove_section(_t: *mut c_void, s: *const c_char, err: *mut i32) {
    guard((), || {
        let s = cstr(s);
        with_host(|h| h.settings.retain(|(sec, _), _| *sec != s));
        set_err(err, abi::settings_error::NONE)
    })
}
unsafe extern "C" fn st_remove_key(
    _t: *mut c_void,
    s: *const c_char,
    k: *const c_char,
    err: *mut i32,
) {
    guard((), || {
        let key = (cstr(s), cstr(k));
        with_host(|h| h.settings.remove(&key));
        set_err(err, abi::settings_error::NONE)
    })
}

// ---------------------------------------------------------------------------------------------
// IVRDriverLog_001 and IVRDriverInput_003.

const LOG_VT: DriverLogVtable = DriverLogVtable { log: lg_log };
static LOG: Interface<DriverLogVtable> = Interface { vtable: &LOG_VT };

unsafe extern "C" fn lg_log(_this: *mut c_void, msg: *const c_char) {
    guard((), || {
        let m = cstr(msg).trim_end().to_string();
        with_host(|h| {
            if h.echo_log {
                eprintln!("[driver] {m}");
            }
            h.log.push(m);
        })
    })
}

const INPUT_VT: DriverInputVtable = DriverInputVtable {
    create_boolean_component: in_create_bool,
    update_boolean_component: in_update_bool,
    create_scalar_component: in_create_scalar,
    update_scalar_component: in_update_scalar,
    create_haptic_component: in_create_haptic,
    create_skeleton_component: in_create_skeleton,
    update_skeleton_component: in_update_skeleton,
};
static INPUT: Interface<DriverInputVtable> = Interface { vtable: &INPUT_VT };

fn count_input() -> i32 {
    with_host(|h| h.input_calls += 1);
    0
}
unsafe extern "C" fn in_create_bool(
    _t: *mut c_void,
    _c: u64,
    _n: *const c_char,
    _h: *mut u64,
) -> i32 {
    guard(0, count_input)
}
unsafe extern "C" fn in_update_bool(_t: *mut c_void, _c: u64, _v: bool, _o: f64) -> i32 {
    guard(0, count_input)
}
unsafe extern "C" fn in_create_scalar(
    _t: *mut c_void,
    _c: u64,
    _n: *const c_char,
    _h: *mut u64,
    _ty: i32,
    _u: i32,
) -> i32 {
    guard(0, count_input)
}
unsafe extern "C" fn in_update_scalar(_t: *mut c_void, _c: u64, _v: f32, _o: f64) -> i32 {
    guard(0, count_input)
}
unsafe extern "C" fn in_create_haptic(
    _t: *mut c_void,
    _c: u64,
    _n: *const c_char,
    _h: *mut u64,
) -> i32 {
    guard(0, count_input)
}
#[allow(clippy::too_many_arguments)]
unsafe extern "C" fn in_create_skeleton(
    _t: *mut c_void,
    _c: u64,
    _n: *const c_char,
    _s: *const c_char,
    _b: *const c_char,
    _l: i32,
    _g: *const c_void,
    _gn: u32,
    _h: *mut u64,
) -> i32 {
    guard(0, count_input)
}
unsafe extern "C" fn in_update_skeleton(
    _t: *mut c_void,
    _c: u64,
    _m: i32,
    _b: *const c_void,
    _n: u32,
) -> i32 {
    guard(0, count_input)
}

// ---------------------------------------------------------------------------------------------
// The driver side: loading it and calling its vtables.

/// The vtable of an object.
///
/// # Safety
/// `obj` must be a live object whose first word points to a `V`-shaped vtable.
unsafe fn vtable<V>(obj: *mut c_void) -> &'static V {
    // SAFETY: per the contract, the first word is the vtable pointer.
    unsafe { &**(obj as *const *const V) }
}

/// What `HmdDriverFactory` answered.
#[derive(Clone, Copy, Debug)]
pub struct FactoryAnswer {
    pub non_null: bool,
    pub code: i32,
}

/// The loaded driver library and its provider.
#[derive(Debug)]
pub struct LoadedDriver {
    _lib: libloading::Library,
    factory: HmdDriverFactoryFn,
    provider: *mut c_void,
}

impl LoadedDriver {
    /// Loads the library and asks for the provider, as vrserver does
    /// (`HmdDriverFactory("IServerTrackedDeviceProvider_004", &err)`).
    pub fn load(path: &Path) -> Result<LoadedDriver, String> {
        // SAFETY: loading a library runs its initialisers; the driver is ours and has none
        // beyond Rust's.
        let lib = unsafe { libloading::Library::new(path) }
            .map_err(|e| format!("cannot load {}: {e}", path.display()))?;
        // SAFETY: HmdDriverFactory has this C signature (openvr_driver.h).
        let factory: HmdDriverFactoryFn = unsafe {
            *lib.get::<HmdDriverFactoryFn>(b"HmdDriverFactory\0")
                .map_err(|e| format!("{} has no HmdDriverFactory: {e}", path.display()))?
        };
        let mut code = -1;
        // SAFETY: a C string and a writable code, as the factory takes them.
        let provider = unsafe { factory(abi::PROVIDER_VERSION.as_ptr(), &mut code) };
        if provider.is_null() || code != 0 {
            return Err(format!("HmdDriverFactory refused the provider (error {code})"));
        }
        Ok(LoadedDriver { _lib: lib, factory, provider })
    }

    /// Calls the factory with another interface name.
    pub fn ask(&self, name: &CStr) -> FactoryAnswer {
        let mut code = -1;
        // SAFETY: a C string and a writable code.
        let p = unsafe { (self.factory)(name.as_ptr(), &mut code) };
        FactoryAnswer { non_null: !p.is_null(), code }
    }

    fn vt(&self) -> &'static ProviderVtable {
        // SAFETY: the factory returned an IServerTrackedDeviceProvider_004.
        unsafe { vtable::<ProviderVtable>(self.provider) }
    }

    /// `Init` with our context.
    pub fn init(&self) -> i32 {
        let ctx = &CONTEXT as *const _ as *mut c_void;
        // SAFETY: the provider's Init with a context laid out as IVRDriverContext.
        unsafe { (self.vt().init)(self.provider, ctx) }
    }

    pub fn run_frame(&self) {
        // SAFETY: the provider's RunFrame.
        unsafe { (self.vt().run_frame)(self.provider) }
    }

    pub fn cleanup(&self) {
        // SAFETY: the provider's Cleanup.
        unsafe { (self.vt().cleanup)(self.provider) }
    }

    pub fn should_block_standby(&self) -> bool {
        // SAFETY: the provider's ShouldBlockStandbyMode.
        unsafe { (self.vt().should_block_standby_mode)(self.provider) }
    }

    pub fn enter_and_leave_standby(&self) {
        // SAFETY: the provider's EnterStandby / LeaveStandby.
        unsafe {
            (self.vt().enter_standby)(self.provider);
            (self.vt().leave_standby)(self.provider);
        }
    }

    /// `GetInterfaceVersions` (a NULL-terminated array of C strings).
    pub fn interface_versions(&self) -> Vec<String> {
        // SAFETY: the provider's GetInterfaceVersions.
        let list = unsafe { (self.vt().get_interface_versions)(self.provider) };
        let mut out = Vec::new();
        if list.is_null() {
            return out;
        }
        for i in 0..64 {
            // SAFETY: a NULL-terminated array (bounded at 64 entries).
            let p = unsafe { *list.add(i) };
            if p.is_null() {
                break;
            }
            out.push(cstr(p));
        }
        out
    }
}

/// `GetPose` on a device object the driver registered (`driver_object` of a [`HostDevice`]).
pub fn device_get_pose(driver_object: usize) -> DriverPose {
    let obj = driver_object as *mut c_void;
    // SAFETY: the object the driver passed to TrackedDeviceAdded; GetPose's return slot per
    // platform as in xrfusion_driver::abi.
    unsafe {
        let vt = vtable::<DeviceVtable>(obj);
        #[cfg(not(windows))]
        {
            (vt.get_pose)(obj)
        }
        #[cfg(windows)]
        {
            let mut p = std::mem::zeroed::<DriverPose>();
            (vt.get_pose)(obj, &mut p);
            p
        }
    }
}

/// `GetComponent` and `DebugRequest` on a device object.
pub fn device_component_and_debug(driver_object: usize) -> (bool, String) {
    let obj = driver_object as *mut c_void;
    let mut buf = [0 as c_char; 512];
    // SAFETY: the driver's ITrackedDeviceServerDriver_005 object; a buffer of the size passed.
    unsafe {
        let vt = vtable::<DeviceVtable>(obj);
        let comp = (vt.get_component)(obj, c"IVRDisplayComponent_003".as_ptr());
        (vt.debug_request)(obj, c"status".as_ptr(), buf.as_mut_ptr(), buf.len() as u32);
        (!comp.is_null(), cstr(buf.as_ptr()))
    }
}

/// `EnterStandby` then `Deactivate` on a device object (vrserver's shutdown order).
pub fn device_deactivate(driver_object: usize) {
    let obj = driver_object as *mut c_void;
    // SAFETY: the driver's ITrackedDeviceServerDriver_005 object.
    unsafe {
        let vt = vtable::<DeviceVtable>(obj);
        (vt.enter_standby)(obj);
        (vt.deactivate)(obj);
    }
}
