//! The C++ ABI of the OpenVR driver interfaces (openvr_driver.h v2.12.1) and every `unsafe` of
//! the driver: the `#[repr(C)]` structs, the vtables in declaration order, the exported
//! `HmdDriverFactory`, the thunks vrserver calls, and the calls into vrserver's interfaces.
//!
//! How a C++ interface is laid out here: an object is a pointer to a vtable, a `#[repr(C)]`
//! struct of `unsafe extern "C" fn(this, ...)` entries in the header's declaration order (none
//! of these interfaces has a virtual destructor, so there are no extra slots, under Itanium or
//! MSVC). We implement `IServerTrackedDeviceProvider_004` and `ITrackedDeviceServerDriver_005`
//! as statics whose first field is the vtable pointer; we call vrserver's interfaces by reading
//! the vtable pointer out of the object it gave us.
//!
//! ABI per platform:
//! - **Linux x86-64 (Itanium C++ ABI, System V)**: `this` is the first integer argument, so
//!   `extern "C" fn(this, ...)` is a virtual call. `GetPose()` returns the 280-byte
//!   `DriverPose_t` by value: the caller passes a hidden return-slot pointer *before* `this`,
//!   which is exactly what `extern "C" fn(this) -> DriverPose` compiles to.
//! - **Windows x64 (MSVC)**: member functions pass the hidden return slot *after* `this` (and
//!   return it in RAX), unlike free functions; so under `cfg(windows)` `GetPose` is declared as
//!   `fn(this, ret: *mut DriverPose) -> *mut DriverPose`. Everything else is the Microsoft x64
//!   convention, which `extern "C"` is there.
//! - **32-bit Windows** would need `extern "thiscall"` for every method: not supported (a
//!   compile error below).
//!
//! Every entry point catches panics (since Rust 1.81 an unwinding panic out of an `extern "C"`
//! function aborts vrserver) and answers a safe default. No lock is held while calling into
//! vrserver, because vrserver may call us back from inside (`TrackedDeviceAdded` calls
//! `Activate`).
//!
//! Frames, units and time: see [`crate::logic`] (stage = the HMD driver's raw space, metres,
//! host `CLOCK_MONOTONIC` ns; `poseTimeOffset` in seconds relative to the update call).

#![allow(unsafe_code)]

use std::ffi::{c_char, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Mutex, MutexGuard};

use crate::logic::{self, DeviceInfo, Driver, PoseOut, PropValue, RawDevice};

#[cfg(all(windows, target_arch = "x86"))]
compile_error!("32-bit Windows needs extern \"thiscall\" vtables; not supported");

// ---------------------------------------------------------------------------------------------
// Versions, enums and tags.

pub const PROVIDER_VERSION: &CStr = c"IServerTrackedDeviceProvider_004";
pub const DEVICE_DRIVER_VERSION: &CStr = c"ITrackedDeviceServerDriver_005";
pub const SERVER_DRIVER_HOST_VERSION: &CStr = c"IVRServerDriverHost_006";
pub const PROPERTIES_VERSION: &CStr = c"IVRProperties_001";
pub const SETTINGS_VERSION: &CStr = c"IVRSettings_003";
pub const DRIVER_LOG_VERSION: &CStr = c"IVRDriverLog_001";
/// The oldest driver-input version with what trackers could need (none of it is called yet).
pub const DRIVER_INPUT_VERSION: &CStr = c"IVRDriverInput_003";

/// `EVRInitError`.
pub mod init_error {
    pub const NONE: i32 = 0;
    pub const INIT_INTERFACE_NOT_FOUND: i32 = 105;
    pub const DRIVER_FAILED: i32 = 200;
}

/// `PropertyTypeTag_t`.
pub mod tag {
    pub const FLOAT: u32 = 1;
    pub const INT32: u32 = 2;
    pub const UINT64: u32 = 3;
    pub const BOOL: u32 = 4;
    pub const STRING: u32 = 5;
    pub const DOUBLE: u32 = 7;
}

/// `EPropertyWriteType`.
pub const PROPERTY_WRITE_SET: i32 = 0;

/// `ETrackedPropertyError` (the ones we use).
pub mod prop_error {
    pub const SUCCESS: i32 = 0;
    pub const WRONG_DATA_TYPE: i32 = 1;
    pub const BUFFER_TOO_SMALL: i32 = 3;
    pub const UNKNOWN_PROPERTY: i32 = 4;
    pub const INVALID_DEVICE: i32 = 5;
}

/// `EVRSettingsError` (the ones we use).
pub mod settings_error {
    pub const NONE: i32 = 0;
    pub const READ_FAILED: i32 = 3;
    pub const UNSET_SETTING_HAS_NO_DEFAULT: i32 = 5;
}

/// `k_unMaxTrackedDeviceCount`.
pub const MAX_TRACKED_DEVICES: usize = 64;

// ---------------------------------------------------------------------------------------------
// Structs.

/// `HmdQuaternion_t`: w, x, y, z.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct HmdQuaternion {
    pub w: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl HmdQuaternion {
    pub const IDENTITY: HmdQuaternion = HmdQuaternion { w: 1.0, x: 0.0, y: 0.0, z: 0.0 };
}

/// `DriverPose_t`.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Debug)]
pub struct DriverPose {
    pub pose_time_offset: f64,
    pub q_world_from_driver_rotation: HmdQuaternion,
    pub vec_world_from_driver_translation: [f64; 3],
    pub q_driver_from_head_rotation: HmdQuaternion,
    pub vec_driver_from_head_translation: [f64; 3],
    pub vec_position: [f64; 3],
    pub vec_velocity: [f64; 3],
    pub vec_acceleration: [f64; 3],
    pub q_rotation: HmdQuaternion,
    pub vec_angular_velocity: [f64; 3],
    pub vec_angular_acceleration: [f64; 3],
    pub result: i32,
    pub pose_is_valid: bool,
    pub will_drift_in_yaw: bool,
    pub should_apply_head_model: bool,
    pub device_is_connected: bool,
}

/// `HmdMatrix34_t`: row-major 3×4 floats.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Debug, Default)]
pub struct HmdMatrix34 {
    pub m: [[f32; 4]; 3],
}

/// `HmdVector3_t`.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Debug, Default)]
pub struct HmdVector3 {
    pub v: [f32; 3],
}

/// `TrackedDevicePose_t` (what `GetRawTrackedDevicePoses` fills).
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Debug, Default)]
pub struct TrackedDevicePose {
    pub device_to_absolute_tracking: HmdMatrix34,
    pub velocity: HmdVector3,
    pub angular_velocity: HmdVector3,
    pub tracking_result: i32,
    pub pose_is_valid: bool,
    pub device_is_connected: bool,
}

/// `PropertyWrite_t`.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct PropertyWrite {
    pub prop: u32,
    pub write_type: i32,
    pub set_error: i32,
    pub buffer: *mut c_void,
    pub buffer_size: u32,
    pub tag: u32,
    pub error: i32,
}

/// `PropertyRead_t`.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct PropertyRead {
    pub prop: u32,
    pub buffer: *mut c_void,
    pub buffer_size: u32,
    pub tag: u32,
    pub required_buffer_size: u32,
    pub error: i32,
}

/// `VREvent_t`: the header, with the 48-byte `VREvent_Data_t` union kept opaque.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct VrEvent {
    pub event_type: u32,
    pub tracked_device_index: u32,
    pub event_age_seconds: f32,
    pub data: [u64; 6],
}

// The header's sizes and offsets (x86-64, both ABIs agree for these PODs).
const _: () = {
    use std::mem::{offset_of, size_of};
    assert!(size_of::<HmdQuaternion>() == 32);
    assert!(size_of::<DriverPose>() == 280);
    assert!(offset_of!(DriverPose, q_world_from_driver_rotation) == 8);
    assert!(offset_of!(DriverPose, q_driver_from_head_rotation) == 64);
    assert!(offset_of!(DriverPose, vec_position) == 120);
    assert!(offset_of!(DriverPose, vec_velocity) == 144);
    assert!(offset_of!(DriverPose, q_rotation) == 192);
    assert!(offset_of!(DriverPose, vec_angular_velocity) == 224);
    assert!(offset_of!(DriverPose, result) == 272);
    assert!(offset_of!(DriverPose, pose_is_valid) == 276);
    assert!(offset_of!(DriverPose, device_is_connected) == 279);
    assert!(size_of::<TrackedDevicePose>() == 80);
    assert!(offset_of!(TrackedDevicePose, tracking_result) == 72);
    assert!(offset_of!(TrackedDevicePose, pose_is_valid) == 76);
    assert!(size_of::<PropertyWrite>() == 40);
    assert!(offset_of!(PropertyWrite, buffer) == 16);
    assert!(offset_of!(PropertyWrite, error) == 32);
    assert!(size_of::<PropertyRead>() == 32);
    assert!(offset_of!(PropertyRead, buffer_size) == 16);
    assert!(offset_of!(PropertyRead, error) == 28);
    assert!(size_of::<VrEvent>() == 64);
};

// ---------------------------------------------------------------------------------------------
// Vtables, in declaration order. `this` is the object pointer.

type This = *mut c_void;

/// `IServerTrackedDeviceProvider` (implemented by us).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct ProviderVtable {
    pub init: unsafe extern "C" fn(This, *mut c_void) -> i32,
    pub cleanup: unsafe extern "C" fn(This),
    pub get_interface_versions: unsafe extern "C" fn(This) -> *const *const c_char,
    pub run_frame: unsafe extern "C" fn(This),
    pub should_block_standby_mode: unsafe extern "C" fn(This) -> bool,
    pub enter_standby: unsafe extern "C" fn(This),
    pub leave_standby: unsafe extern "C" fn(This),
}

/// `GetPose` (see the module docs for the return slot).
#[cfg(not(windows))]
pub type GetPoseFn = unsafe extern "C" fn(This) -> DriverPose;
#[cfg(windows)]
pub type GetPoseFn = unsafe extern "C" fn(This, *mut DriverPose) -> *mut DriverPose;

/// `ITrackedDeviceServerDriver` (implemented by us).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct DeviceVtable {
    pub activate: unsafe extern "C" fn(This, u32) -> i32,
    pub deactivate: unsafe extern "C" fn(This),
    pub enter_standby: unsafe extern "C" fn(This),
    pub get_component: unsafe extern "C" fn(This, *const c_char) -> *mut c_void,
    pub debug_request: unsafe extern "C" fn(This, *const c_char, *mut c_char, u32),
    pub get_pose: GetPoseFn,
}

/// `IVRDriverContext` (vrserver's).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct DriverContextVtable {
    pub get_generic_interface: unsafe extern "C" fn(This, *const c_char, *mut i32) -> *mut c_void,
    pub get_driver_handle: unsafe extern "C" fn(This) -> u64,
}

/// `IVRServerDriverHost_006` (vrserver's).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct ServerDriverHostVtable {
    pub tracked_device_added: unsafe extern "C" fn(This, *const c_char, i32, *mut c_void) -> bool,
    pub tracked_device_pose_updated: unsafe extern "C" fn(This, u32, *const DriverPose, u32),
    pub vsync_event: unsafe extern "C" fn(This, f64),
    pub vendor_specific_event: unsafe extern "C" fn(This, u32, u32, *const c_void, f64),
    pub is_exiting: unsafe extern "C" fn(This) -> bool,
    pub poll_next_event: unsafe extern "C" fn(This, *mut VrEvent, u32) -> bool,
    pub get_raw_tracked_device_poses: unsafe extern "C" fn(This, f32, *mut TrackedDevicePose, u32),
    pub request_restart:
        unsafe extern "C" fn(This, *const c_char, *const c_char, *const c_char, *const c_char),
    pub get_frame_timings: unsafe extern "C" fn(This, *mut c_void, u32) -> u32,
    pub set_display_eye_to_head: unsafe extern "C" fn(This, u32, *const c_void, *const c_void),
    pub set_display_projection_raw: unsafe extern "C" fn(This, u32, *const c_void, *const c_void),
    pub set_recommended_render_target_size: unsafe extern "C" fn(This, u32, u32, u32),
}

/// `IVRProperties_001` (vrserver's).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct PropertiesVtable {
    pub read_property_batch: unsafe extern "C" fn(This, u64, *mut PropertyRead, u32) -> i32,
    pub write_property_batch: unsafe extern "C" fn(This, u64, *mut PropertyWrite, u32) -> i32,
    pub get_prop_error_name_from_enum: unsafe extern "C" fn(This, i32) -> *const c_char,
    pub tracked_device_to_property_container: unsafe extern "C" fn(This, u32) -> u64,
}

/// `IVRSettings_003` (vrserver's). The trailing `EVRSettingsError*` is the header's defaulted
/// `peError` (an ordinary parameter at the ABI level).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct SettingsVtable {
    pub get_settings_error_name_from_enum: unsafe extern "C" fn(This, i32) -> *const c_char,
    pub set_bool: unsafe extern "C" fn(This, *const c_char, *const c_char, bool, *mut i32),
    pub set_int32: unsafe extern "C" fn(This, *const c_char, *const c_char, i32, *mut i32),
    pub set_float: unsafe extern "C" fn(This, *const c_char, *const c_char, f32, *mut i32),
    pub set_string:
        unsafe extern "C" fn(This, *const c_char, *const c_char, *const c_char, *mut i32),
    pub get_bool: unsafe extern "C" fn(This, *const c_char, *const c_char, *mut i32) -> bool,
    pub get_int32: unsafe extern "C" fn(This, *const c_char, *const c_char, *mut i32) -> i32,
    pub get_float: unsafe extern "C" fn(This, *const c_char, *const c_char, *mut i32) -> f32,
    pub get_string:
        unsafe extern "C" fn(This, *const c_char, *const c_char, *mut c_char, u32, *mut i32),
    pub remove_section: unsafe extern "C" fn(This, *const c_char, *mut i32),
    pub remove_key_in_section: unsafe extern "C" fn(This, *const c_char, *const c_char, *mut i32),
}

/// `IVRDriverLog_001` (vrserver's).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct DriverLogVtable {
    pub log: unsafe extern "C" fn(This, *const c_char),
}

/// `IVRDriverInput_003` (vrserver's). Trackers need none of it (`/pose/raw` comes from the
/// pose); the layout is here for the stand-in host and a future skeletal input.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct DriverInputVtable {
    pub create_boolean_component: unsafe extern "C" fn(This, u64, *const c_char, *mut u64) -> i32,
    pub update_boolean_component: unsafe extern "C" fn(This, u64, bool, f64) -> i32,
    pub create_scalar_component:
        unsafe extern "C" fn(This, u64, *const c_char, *mut u64, i32, i32) -> i32,
    pub update_scalar_component: unsafe extern "C" fn(This, u64, f32, f64) -> i32,
    pub create_haptic_component: unsafe extern "C" fn(This, u64, *const c_char, *mut u64) -> i32,
    pub create_skeleton_component: unsafe extern "C" fn(
        This,
        u64,
        *const c_char,
        *const c_char,
        *const c_char,
        i32,
        *const c_void,
        u32,
        *mut u64,
    ) -> i32,
    pub update_skeleton_component: unsafe extern "C" fn(This, u64, i32, *const c_void, u32) -> i32,
}

/// Any C++ interface object: a pointer to its vtable.
#[repr(C)]
#[derive(Debug)]
pub struct Interface<V: 'static> {
    pub vtable: &'static V,
}

/// `HmdDriverFactory`'s signature, for hosts loading the library.
pub type HmdDriverFactoryFn = unsafe extern "C" fn(*const c_char, *mut i32) -> *mut c_void;

// ---------------------------------------------------------------------------------------------
// Conversions (safe).

/// A [`PoseOut`] as `DriverPose_t`: identity world-from-driver and driver-from-head (both
/// quaternions valid, as SteamVR requires), no head model, no yaw drift.
pub fn driver_pose(p: &PoseOut) -> DriverPose {
    let [w, x, y, z] = p.rotation;
    DriverPose {
        pose_time_offset: p.time_offset_s,
        q_world_from_driver_rotation: HmdQuaternion::IDENTITY,
        vec_world_from_driver_translation: [0.0; 3],
        q_driver_from_head_rotation: HmdQuaternion::IDENTITY,
        vec_driver_from_head_translation: [0.0; 3],
        vec_position: p.position,
        vec_velocity: p.velocity,
        vec_acceleration: [0.0; 3],
        q_rotation: HmdQuaternion { w, x, y, z },
        vec_angular_velocity: p.angular_velocity,
        vec_angular_acceleration: [0.0; 3],
        result: p.result,
        pose_is_valid: p.valid,
        will_drift_in_yaw: false,
        should_apply_head_model: false,
        device_is_connected: p.connected,
    }
}

fn cstring(s: &str) -> CString {
    CString::new(s.replace('\0', " ")).unwrap_or_default()
}

// ---------------------------------------------------------------------------------------------
// vrserver's interfaces, called through their vtables.

/// The interfaces vrserver handed us in `Init`.
#[derive(Clone, Copy, Debug)]
struct Host {
    server: *mut c_void,
    properties: *mut c_void,
    settings: *mut c_void,
    log: *mut c_void,
    /// Optional (asked for, not required: trackers need no input components).
    input: *mut c_void,
}

// SAFETY: the pointers are vrserver's interface singletons, valid from `Init` to `Cleanup` and
// callable from any thread (vrserver's driver interfaces are thread-safe); we only copy them.
unsafe impl Send for Host {}

/// The vtable of a vrserver object.
///
/// # Safety
/// `obj` must be a live object whose first word points to a `V`-shaped vtable.
unsafe fn vtable<V>(obj: *mut c_void) -> &'static V {
    // SAFETY: per the contract, the first word of the object is the vtable pointer.
    unsafe { &**(obj as *const *const V) }
}

impl Host {
    /// Fetches the interfaces from the context; the `EVRInitError` when a required one is
    /// missing.
    ///
    /// # Safety
    /// `ctx` must be vrserver's `IVRDriverContext`.
    unsafe fn from_context(ctx: *mut c_void) -> Result<Host, (i32, &'static CStr)> {
        if ctx.is_null() {
            return Err((init_error::DRIVER_FAILED, c"(no context)"));
        }
        // SAFETY: ctx is an IVRDriverContext (caller's contract).
        let vt = unsafe { vtable::<DriverContextVtable>(ctx) };
        let get = |name: &'static CStr| -> Result<*mut c_void, (i32, &'static CStr)> {
            let mut err = init_error::NONE;
            // SAFETY: a C string and an out-parameter, as GetGenericInterface takes them.
            let p = unsafe { (vt.get_generic_interface)(ctx, name.as_ptr(), &mut err) };
            if p.is_null() {
                let code = if err == init_error::NONE {
                    init_error::INIT_INTERFACE_NOT_FOUND
                } else {
                    err
                };
                Err((code, name))
            } else {
                Ok(p)
            }
        };
        Ok(Host {
            server: get(SERVER_DRIVER_HOST_VERSION)?,
            properties: get(PROPERTIES_VERSION)?,
            settings: get(SETTINGS_VERSION)?,
            log: get(DRIVER_LOG_VERSION)?,
            input: get(DRIVER_INPUT_VERSION).unwrap_or(std::ptr::null_mut()),
        })
    }

    fn log(&self, msg: &str) {
        let c = cstring(&format!("{msg}\n"));
        // SAFETY: self.log is the IVRDriverLog_001 from Init; `c` outlives the call.
        unsafe { (vtable::<DriverLogVtable>(self.log).log)(self.log, c.as_ptr()) }
    }

    fn get_string(&self, section: &str, key: &str) -> Option<String> {
        let (s, k) = (cstring(section), cstring(key));
        let mut buf = vec![0 as c_char; 4096];
        let mut err = settings_error::NONE;
        // SAFETY: IVRSettings_003::GetString with a buffer of the length passed.
        unsafe {
            (vtable::<SettingsVtable>(self.settings).get_string)(
                self.settings,
                s.as_ptr(),
                k.as_ptr(),
                buf.as_mut_ptr(),
                buf.len() as u32,
                &mut err,
            )
        };
        if err != settings_error::NONE {
            return None;
        }
        *buf.last_mut()? = 0;
        // SAFETY: the buffer is NUL-terminated (last byte forced to 0).
        let v = unsafe { CStr::from_ptr(buf.as_ptr()) };
        Some(v.to_string_lossy().into_owned())
    }

    fn get_bool(&self, section: &str, key: &str) -> Option<bool> {
        let (s, k) = (cstring(section), cstring(key));
        let mut err = settings_error::NONE;
        // SAFETY: IVRSettings_003::GetBool with C strings and an out-parameter.
        let v = unsafe {
            (vtable::<SettingsVtable>(self.settings).get_bool)(
                self.settings,
                s.as_ptr(),
                k.as_ptr(),
                &mut err,
            )
        };
        (err == settings_error::NONE).then_some(v)
    }

    fn set_string(&self, section: &str, key: &str, value: &str) -> i32 {
        let (s, k, v) = (cstring(section), cstring(key), cstring(value));
        let mut err = settings_error::NONE;
        // SAFETY: IVRSettings_003::SetString with C strings and an out-parameter.
        unsafe {
            (vtable::<SettingsVtable>(self.settings).set_string)(
                self.settings,
                s.as_ptr(),
                k.as_ptr(),
                v.as_ptr(),
                &mut err,
            )
        };
        err
    }

    fn tracked_device_added(&self, serial: &str, class: i32, device: &'static DeviceObj) -> bool {
        let s = cstring(serial);
        // SAFETY: IVRServerDriverHost_006::TrackedDeviceAdded; `device` is a static object with
        // the ITrackedDeviceServerDriver_005 layout, valid for the life of the library.
        unsafe {
            (vtable::<ServerDriverHostVtable>(self.server).tracked_device_added)(
                self.server,
                s.as_ptr(),
                class,
                device as *const DeviceObj as *mut c_void,
            )
        }
    }

    fn pose_updated(&self, index: u32, pose: &DriverPose) {
        // SAFETY: IVRServerDriverHost_006::TrackedDevicePoseUpdated with a pose reference and
        // its size.
        unsafe {
            (vtable::<ServerDriverHostVtable>(self.server).tracked_device_pose_updated)(
                self.server,
                index,
                pose,
                std::mem::size_of::<DriverPose>() as u32,
            )
        }
    }

    fn raw_poses(&self, out: &mut [TrackedDevicePose]) {
        // SAFETY: IVRServerDriverHost_006::GetRawTrackedDevicePoses into a buffer of the length
        // passed.
        unsafe {
            (vtable::<ServerDriverHostVtable>(self.server).get_raw_tracked_device_poses)(
                self.server,
                0.0,
                out.as_mut_ptr(),
                out.len() as u32,
            )
        }
    }

    /// Drains vrserver's event queue (nothing in it concerns trackers yet); returns the count.
    fn drain_events(&self) -> usize {
        let mut n = 0;
        let mut ev = VrEvent::default();
        // SAFETY: PollNextEvent with an event buffer and its size; bounded loop.
        while n < 256
            && unsafe {
                (vtable::<ServerDriverHostVtable>(self.server).poll_next_event)(
                    self.server,
                    &mut ev,
                    std::mem::size_of::<VrEvent>() as u32,
                )
            }
        {
            n += 1;
        }
        n
    }

    fn container(&self, index: u32) -> u64 {
        // SAFETY: IVRProperties_001::TrackedDeviceToPropertyContainer.
        unsafe {
            (vtable::<PropertiesVtable>(self.properties).tracked_device_to_property_container)(
                self.properties,
                index,
            )
        }
    }

    /// Writes the properties (one batch); returns the entries vrserver refused, with the error.
    fn write_properties(&self, container: u64, props: &[(u32, PropValue)]) -> Vec<(u32, i32)> {
        // Owned buffers that outlive the call.
        let mut bufs: Vec<Vec<u8>> = props
            .iter()
            .map(|(_, v)| match v {
                PropValue::String(s) => cstring(s).into_bytes_with_nul(),
                PropValue::Int32(i) => i.to_ne_bytes().to_vec(),
                PropValue::Uint64(u) => u.to_ne_bytes().to_vec(),
                PropValue::Bool(b) => vec![*b as u8],
                PropValue::Float(f) => f.to_ne_bytes().to_vec(),
            })
            .collect();
        let mut batch: Vec<PropertyWrite> = props
            .iter()
            .zip(bufs.iter_mut())
            .map(|((id, v), buf)| PropertyWrite {
                prop: *id,
                write_type: PROPERTY_WRITE_SET,
                set_error: prop_error::SUCCESS,
                buffer: buf.as_mut_ptr() as *mut c_void,
                buffer_size: buf.len() as u32,
                tag: match v {
                    PropValue::String(_) => tag::STRING,
                    PropValue::Int32(_) => tag::INT32,
                    PropValue::Uint64(_) => tag::UINT64,
                    PropValue::Bool(_) => tag::BOOL,
                    PropValue::Float(_) => tag::FLOAT,
                },
                error: prop_error::SUCCESS,
            })
            .collect();
        // SAFETY: IVRProperties_001::WritePropertyBatch over `batch`, whose buffers (`bufs`)
        // live until after the call.
        unsafe {
            (vtable::<PropertiesVtable>(self.properties).write_property_batch)(
                self.properties,
                container,
                batch.as_mut_ptr(),
                batch.len() as u32,
            )
        };
        drop(bufs);
        batch.iter().filter(|w| w.error != prop_error::SUCCESS).map(|w| (w.prop, w.error)).collect()
    }

    /// Class, role hint, serial and universe of another driver's device.
    fn device_info(&self, index: u32) -> DeviceInfo {
        let container = self.container(index);
        let mut class = [0u8; 4];
        let mut role = [0u8; 4];
        let mut universe = [0u8; 8];
        let mut serial = vec![0u8; 256];
        let entry = |prop, buf: &mut [u8]| PropertyRead {
            prop,
            buffer: buf.as_mut_ptr() as *mut c_void,
            buffer_size: buf.len() as u32,
            tag: 0,
            required_buffer_size: 0,
            error: prop_error::SUCCESS,
        };
        let mut batch = [
            entry(logic::prop::DEVICE_CLASS_INT32, &mut class),
            entry(logic::prop::CONTROLLER_ROLE_HINT_INT32, &mut role),
            entry(logic::prop::SERIAL_NUMBER_STRING, &mut serial),
            entry(logic::prop::CURRENT_UNIVERSE_ID_UINT64, &mut universe),
        ];
        // SAFETY: IVRProperties_001::ReadPropertyBatch over `batch`, whose buffers are the
        // local arrays above, alive and of the sizes given.
        unsafe {
            (vtable::<PropertiesVtable>(self.properties).read_property_batch)(
                self.properties,
                container,
                batch.as_mut_ptr(),
                batch.len() as u32,
            )
        };
        let ok = |r: &PropertyRead, t: u32| r.error == prop_error::SUCCESS && r.tag == t;
        let [bc, br, bs, bu] = batch;
        DeviceInfo {
            class: if ok(&bc, tag::INT32) { i32::from_ne_bytes(class) } else { 0 },
            role_hint: if ok(&br, tag::INT32) { i32::from_ne_bytes(role) } else { 0 },
            serial: if ok(&bs, tag::STRING) {
                let n = serial.iter().position(|&b| b == 0).unwrap_or(serial.len());
                String::from_utf8_lossy(&serial[..n]).into_owned()
            } else {
                String::new()
            },
            universe: ok(&bu, tag::UINT64).then(|| u64::from_ne_bytes(universe)),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Our objects and the global state.

/// The provider object vrserver holds.
#[repr(C)]
#[derive(Debug)]
struct Provider {
    vtable: &'static ProviderVtable,
}

/// A tracker object: the vtable and the tracker's slot in [`Driver::trackers`]. These are
/// statics (never freed), so a late call from vrserver can never touch freed memory.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct DeviceObj {
    vtable: &'static DeviceVtable,
    slot: usize,
}

struct State {
    host: Host,
    driver: Driver<xrfusion_ipc::Consumer>,
}

/// At most this many trackers (one per role today).
const MAX_TRACKERS: usize = 16;

const PROVIDER_VTABLE: ProviderVtable = ProviderVtable {
    init: provider_init,
    cleanup: provider_cleanup,
    get_interface_versions: provider_get_interface_versions,
    run_frame: provider_run_frame,
    should_block_standby_mode: provider_should_block_standby_mode,
    enter_standby: provider_enter_standby,
    leave_standby: provider_leave_standby,
};

const DEVICE_VTABLE: DeviceVtable = DeviceVtable {
    activate: device_activate,
    deactivate: device_deactivate,
    enter_standby: device_enter_standby,
    get_component: device_get_component,
    debug_request: device_debug_request,
    get_pose: device_get_pose,
};

static PROVIDER: Provider = Provider { vtable: &PROVIDER_VTABLE };

static DEVICES: [DeviceObj; MAX_TRACKERS] = {
    let mut a = [DeviceObj { vtable: &DEVICE_VTABLE, slot: 0 }; MAX_TRACKERS];
    let mut i = 0;
    while i < MAX_TRACKERS {
        a[i].slot = i;
        i += 1;
    }
    a
};

static STATE: Mutex<Option<State>> = Mutex::new(None);

/// A NULL-terminated list of C strings, shareable as a static.
#[repr(transparent)]
struct VersionList([*const c_char; 4]);
// SAFETY: the pointers are to 'static C string literals, never written.
unsafe impl Sync for VersionList {}

/// `GetInterfaceVersions`: the versions this driver implements and uses, NULL-terminated.
static INTERFACE_VERSIONS: VersionList = VersionList([
    SETTINGS_VERSION.as_ptr(),
    DEVICE_DRIVER_VERSION.as_ptr(),
    PROVIDER_VERSION.as_ptr(),
    std::ptr::null(),
]);

fn state() -> MutexGuard<'static, Option<State>> {
    STATE.lock().unwrap_or_else(|p| p.into_inner())
}

/// Runs `f` on the state (`None` before `Init` / after `Cleanup`); the lock is released before
/// returning, so the caller can call vrserver.
fn with_state<R>(f: impl FnOnce(&mut State) -> R) -> Option<R> {
    state().as_mut().map(f)
}

/// Catches a panic and answers `default` instead (logged through vrserver when possible).
fn guard<R>(what: &str, default: R, f: impl FnOnce() -> R) -> R {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(_) => {
            let host = catch_unwind(|| with_state(|s| s.host)).ok().flatten();
            if let Some(h) = host {
                let _ = catch_unwind(|| h.log(&format!("xrfusion: internal error in {what}")));
            }
            default
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The export.

/// The driver's only export. vrserver calls it for every interface it wants; we answer
/// `IServerTrackedDeviceProvider_004` with the provider and everything else with NULL and
/// `VRInitError_Init_InterfaceNotFound`.
///
/// # Safety
/// `interface_name` must be NULL or a NUL-terminated string; `return_code` NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn HmdDriverFactory(
    interface_name: *const c_char,
    return_code: *mut i32,
) -> *mut c_void {
    guard("HmdDriverFactory", std::ptr::null_mut(), || {
        // SAFETY: a NUL-terminated string when not NULL (caller's contract).
        let ours = !interface_name.is_null()
            && unsafe { CStr::from_ptr(interface_name) } == PROVIDER_VERSION;
        let (ptr, code) = if ours {
            (&PROVIDER as *const Provider as *mut c_void, init_error::NONE)
        } else {
            (std::ptr::null_mut(), init_error::INIT_INTERFACE_NOT_FOUND)
        };
        if !return_code.is_null() {
            // SAFETY: writable when not NULL (caller's contract).
            unsafe { *return_code = code };
        }
        ptr
    })
}

// ---------------------------------------------------------------------------------------------
// IServerTrackedDeviceProvider thunks.

unsafe extern "C" fn provider_init(_this: This, ctx: *mut c_void) -> i32 {
    guard("Init", init_error::DRIVER_FAILED, || {
        // SAFETY: vrserver passes its IVRDriverContext.
        let host = match unsafe { Host::from_context(ctx) } {
            Ok(h) => h,
            Err((code, name)) => {
                eprintln!("xrfusion: vrserver has no {name:?} (error {code})");
                return code;
            }
        };
        let (cfg, warnings) = logic::Config::from_settings(
            |k| host.get_string(logic::SETTINGS_SECTION, k),
            |k| host.get_bool(logic::SETTINGS_SECTION, k),
        );
        for w in warnings {
            host.log(&format!("xrfusion: settings: {w}"));
        }
        let cfg =
            logic::Config { roles: cfg.roles.into_iter().take(MAX_TRACKERS).collect(), ..cfg };
        let mut ccfg = xrfusion_ipc::ConsumerConfig::new(
            xrfusion_ipc::ConsumerKind::Driver,
            logic::RUNTIME_NAME,
            "vrserver (xrfusion driver)",
        );
        ccfg.dir = cfg.hub_dir.clone();
        host.log(&format!(
            "xrfusion driver {} init: trackers {:?}, hub {}, native poses {}, {} {}",
            env!("CARGO_PKG_VERSION"),
            cfg.roles.iter().map(|r| logic::role_key(*r)).collect::<Vec<_>>(),
            cfg.hub_dir.as_ref().map(|d| d.display().to_string()).unwrap_or("default".into()),
            if cfg.push_native { "pushed" } else { "not pushed" },
            DRIVER_INPUT_VERSION.to_string_lossy(),
            if host.input.is_null() { "absent (not needed)" } else { "available" },
        ));
        let driver = Driver::new(cfg, xrfusion_ipc::Consumer::start(ccfg));
        let old = state().replace(State { host, driver });
        drop(old);
        init_error::NONE
    })
}

unsafe extern "C" fn provider_cleanup(_this: This) {
    guard("Cleanup", (), || {
        let old = state().take();
        if let Some(s) = old {
            s.host.log(&format!("xrfusion driver cleanup: {:?}", s.driver.stats));
            // Dropping the consumer says goodbye to the hub and joins its thread.
            drop(s);
        }
    })
}

unsafe extern "C" fn provider_get_interface_versions(_this: This) -> *const *const c_char {
    guard("GetInterfaceVersions", INTERFACE_VERSIONS.0.as_ptr(), || INTERFACE_VERSIONS.0.as_ptr())
}

unsafe extern "C" fn provider_run_frame(_this: This) {
    guard("RunFrame", (), || {
        let Some(host) = with_state(|s| s.host) else { return };
        host.drain_events();
        let mut raw = [TrackedDevicePose::default(); MAX_TRACKED_DEVICES];
        host.raw_poses(&mut raw);
        let now = xrfusion_ipc::host_now_ns();
        let devices: Vec<RawDevice> = raw
            .iter()
            .enumerate()
            .filter(|(_, p)| p.device_is_connected)
            .map(|(i, p)| RawDevice {
                index: i as u32,
                matrix: p.device_to_absolute_tracking.m,
                valid: p.pose_is_valid,
                connected: p.device_is_connected,
            })
            .collect();
        let needed: Vec<u32> = with_state(|s| {
            devices.iter().map(|d| d.index).filter(|&i| s.driver.info_needed(i, now)).collect()
        })
        .unwrap_or_default();
        for i in needed {
            let info = host.device_info(i);
            with_state(|s| s.driver.set_info(i, info, now));
        }
        let Some((out, log, serials)) = with_state(|s| {
            let out = s.driver.frame(now, &devices);
            let serials: Vec<String> =
                out.add.iter().map(|&i| s.driver.trackers[i].serial.clone()).collect();
            (out, s.driver.take_log(), serials)
        }) else {
            return;
        };
        for l in log {
            host.log(&format!("xrfusion: {l}"));
        }
        for (&slot, serial) in out.add.iter().zip(&serials) {
            if let Some(dev) = DEVICES.get(slot) {
                if !host.tracked_device_added(serial, logic::device_class::GENERIC_TRACKER, dev) {
                    host.log(&format!("xrfusion: vrserver refused tracker {serial}"));
                }
            }
        }
        for (index, p) in &out.updates {
            host.pose_updated(*index, &driver_pose(p));
        }
    })
}

unsafe extern "C" fn provider_should_block_standby_mode(_this: This) -> bool {
    // Trackers never need to keep the headset awake.
    guard("ShouldBlockStandbyMode", false, || false)
}

unsafe extern "C" fn provider_enter_standby(_this: This) {
    guard("EnterStandby", (), || ())
}

unsafe extern "C" fn provider_leave_standby(_this: This) {
    guard("LeaveStandby", (), || ())
}

// ---------------------------------------------------------------------------------------------
// ITrackedDeviceServerDriver thunks.

/// The slot of a device object.
///
/// # Safety
/// `this` must be one of [`DEVICES`] (vrserver calls us with the pointer we gave it).
unsafe fn slot_of(this: This) -> Option<usize> {
    if this.is_null() {
        return None;
    }
    // SAFETY: `this` is one of our static DeviceObj (caller's contract).
    Some(unsafe { (*(this as *const DeviceObj)).slot })
}

unsafe extern "C" fn device_activate(this: This, object_id: u32) -> i32 {
    guard("Activate", init_error::DRIVER_FAILED, || {
        // SAFETY: vrserver passes the object we registered.
        let Some(slot) = (unsafe { slot_of(this) }) else { return init_error::DRIVER_FAILED };
        let Some((host, Some(act))) = with_state(|s| (s.host, s.driver.activate(slot, object_id)))
        else {
            return init_error::DRIVER_FAILED;
        };
        let container = host.container(object_id);
        for (prop, err) in host.write_properties(container, &act.properties) {
            host.log(&format!("xrfusion: property {prop} refused (error {err})"));
        }
        for (section, key, value) in &act.settings {
            let err = host.set_string(section, key, value);
            if err != settings_error::NONE {
                host.log(&format!("xrfusion: setting {section}/{key} refused (error {err})"));
            }
        }
        if let Some(log) = with_state(|s| s.driver.take_log()) {
            for l in log {
                host.log(&format!("xrfusion: {l}"));
            }
        }
        init_error::NONE
    })
}

unsafe extern "C" fn device_deactivate(this: This) {
    guard("Deactivate", (), || {
        // SAFETY: vrserver passes the object we registered.
        if let Some(slot) = unsafe { slot_of(this) } {
            with_state(|s| s.driver.deactivate(slot));
        }
    })
}

unsafe extern "C" fn device_enter_standby(_this: This) {
    guard("EnterStandby", (), || ())
}

unsafe extern "C" fn device_get_component(_this: This, _name: *const c_char) -> *mut c_void {
    // Trackers have no display, camera or virtual-display component.
    guard("GetComponent", std::ptr::null_mut(), std::ptr::null_mut)
}

unsafe extern "C" fn device_debug_request(
    this: This,
    _request: *const c_char,
    response: *mut c_char,
    size: u32,
) {
    guard("DebugRequest", (), || {
        if response.is_null() || size == 0 {
            return;
        }
        // SAFETY: vrserver passes the object we registered.
        let slot = unsafe { slot_of(this) };
        let text = slot
            .and_then(|s| {
                with_state(|st| {
                    let t = st.driver.trackers.get(s)?;
                    Some(format!("{} {:?} {:?}", t.serial, st.driver.hub_state, t.pose))
                })
                .flatten()
            })
            .unwrap_or_default();
        let n = text.len().min(size as usize - 1);
        // SAFETY: `response` has room for `size` bytes (caller's contract); we write n + 1 <= size.
        unsafe {
            std::ptr::copy_nonoverlapping(text.as_ptr() as *const c_char, response, n);
            *response.add(n) = 0;
        }
    })
}

fn pose_of(this: This) -> DriverPose {
    guard("GetPose", driver_pose(&PoseOut::none()), || {
        // SAFETY: vrserver passes the object we registered.
        let p = unsafe { slot_of(this) }
            .and_then(|slot| with_state(|s| s.driver.pose_of(slot)))
            .unwrap_or_else(PoseOut::none);
        driver_pose(&p)
    })
}

#[cfg(not(windows))]
unsafe extern "C" fn device_get_pose(this: This) -> DriverPose {
    pose_of(this)
}

#[cfg(windows)]
unsafe extern "C" fn device_get_pose(this: This, ret: *mut DriverPose) -> *mut DriverPose {
    let p = pose_of(this);
    if !ret.is_null() {
        // SAFETY: MSVC passes a writable return slot after `this`.
        unsafe { ret.write(p) };
    }
    ret
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_factory_answers_only_our_provider_version() {
        let mut code = -1;
        // SAFETY: C strings and a writable code.
        let p = unsafe { HmdDriverFactory(PROVIDER_VERSION.as_ptr(), &mut code) };
        assert!(!p.is_null());
        assert_eq!(code, init_error::NONE);
        for bad in [
            c"IServerTrackedDeviceProvider_003",
            c"IServerTrackedDeviceProvider_0045",
            c"IVRWatchdogProvider_001",
            c"",
        ] {
            let mut code = -1;
            // SAFETY: as above.
            let p = unsafe { HmdDriverFactory(bad.as_ptr(), &mut code) };
            assert!(p.is_null(), "{bad:?}");
            assert_eq!(code, init_error::INIT_INTERFACE_NOT_FOUND);
        }
        // SAFETY: NULL name and NULL code are tolerated.
        assert!(unsafe { HmdDriverFactory(std::ptr::null(), std::ptr::null_mut()) }.is_null());
    }

    #[test]
    fn driver_pose_keeps_the_fields_and_identity_transforms() {
        let p = PoseOut {
            time_offset_s: -0.012,
            position: [1.0, 2.0, 3.0],
            rotation: [0.5, 0.5, -0.5, 0.5],
            velocity: [0.1, 0.2, 0.3],
            angular_velocity: [-1.0, 0.0, 2.0],
            result: logic::tracking_result::RUNNING_OUT_OF_RANGE,
            valid: true,
            connected: true,
        };
        let d = driver_pose(&p);
        assert_eq!(d.pose_time_offset, -0.012);
        assert_eq!(d.vec_position, [1.0, 2.0, 3.0]);
        assert_eq!(d.q_rotation, HmdQuaternion { w: 0.5, x: 0.5, y: -0.5, z: 0.5 });
        assert_eq!(d.vec_velocity, [0.1, 0.2, 0.3]);
        assert_eq!(d.vec_angular_velocity, [-1.0, 0.0, 2.0]);
        assert_eq!(d.result, 201);
        assert!(d.pose_is_valid && d.device_is_connected);
        assert!(!d.should_apply_head_model && !d.will_drift_in_yaw);
        assert_eq!(d.q_world_from_driver_rotation, HmdQuaternion::IDENTITY);
        assert_eq!(d.q_driver_from_head_rotation, HmdQuaternion::IDENTITY);
        assert_eq!(d.vec_world_from_driver_translation, [0.0; 3]);
        assert_eq!(d.vec_driver_from_head_translation, [0.0; 3]);
    }

    #[test]
    fn interface_versions_are_null_terminated_and_list_the_provider() {
        // SAFETY: the thunk ignores `this`.
        let list = unsafe { provider_get_interface_versions(std::ptr::null_mut()) };
        let mut names = Vec::new();
        for i in 0.. {
            // SAFETY: a NULL-terminated static array of C strings.
            let p = unsafe { *list.add(i) };
            if p.is_null() {
                break;
            }
            // SAFETY: each entry is a C string literal.
            names.push(unsafe { CStr::from_ptr(p) }.to_str().unwrap().to_string());
        }
        assert!(names.contains(&"IServerTrackedDeviceProvider_004".to_string()), "{names:?}");
        assert!(names.contains(&"ITrackedDeviceServerDriver_005".to_string()));
    }

    #[test]
    fn device_calls_before_init_are_harmless() {
        let dev = &DEVICES[3] as *const DeviceObj as This;
        // SAFETY: a registered device object; no state yet.
        unsafe {
            assert_eq!(device_activate(dev, 7), init_error::DRIVER_FAILED);
            let p = pose_of(dev);
            assert!(!p.pose_is_valid && !p.device_is_connected);
            assert_eq!(p.q_world_from_driver_rotation, HmdQuaternion::IDENTITY);
            assert_eq!(p.q_rotation, HmdQuaternion::IDENTITY);
            let mut buf = [1 as c_char; 8];
            device_debug_request(dev, c"x".as_ptr(), buf.as_mut_ptr(), 8);
            assert_eq!(buf[0], 0);
        }
    }
}
