//! xrfusion's implicit OpenXR API layer (`XR_APILAYER_XRFUSION_fusion`, cdylib).
//!
//! Inside every OpenXR app it (1) forwards every call it does not need untouched, (2) reads the
//! runtime's own head and controller poses through its own action set riding on the app's
//! attach and sync, and pushes them to the hub, and (3) answers XR_EXT_hand_tracking,
//! XR_EXT_hand_tracking_data_source, XR_FB_body_tracking, XR_META_body_tracking_full_body,
//! XR_HTC_body_tracking and XR_BD_body_tracking from the hub's fused skeleton when the runtime
//! lacks them. (4) When the runtime has XR_EXT_hand_tracking itself, the app's calls still go to
//! it, the located joints become another source for the hub, and the app gets the fused hand
//! while the hub drives it from them ([`abi::native`]). It never hurts the app: a panic switches its instance to pass-through, and no
//! hub, a dead hub or a refused protocol only makes the joints inactive (one stderr line).
//!
//! Frames: joints and device poses are in the runtime's STAGE space (the layer's own STAGE
//! reference space per session), moved into each query's base space. Units: metres, radians,
//! seconds (velocities m/s and rad/s). Time: `XrTime` converted to host `CLOCK_MONOTONIC`
//! nanoseconds through XR_KHR_convert_timespec_time when the runtime has it, else assumed equal.
//!
//! Layout: all `unsafe` is in [`abi`] (negotiation, dispatch, hooks, emulated functions);
//! [`ext`], [`joints`], [`prepared`], [`hub`], [`state`] and [`convert`] are safe. Only
//! `xrNegotiateLoaderApiLayerInterface` is exported from the shared library.

pub mod abi;
pub mod convert;
pub mod ext;
pub mod hub;
pub mod joints;
pub mod manifest;
pub mod prepared;
pub mod state;
pub mod testing;

/// The layer's name, as in its manifest.
pub const LAYER_NAME: &str = "XR_APILAYER_XRFUSION_fusion";

/// The manifest's `disable_environment`: set (to anything) and the loader skips the layer.
pub const DISABLE_ENV: &str = "DISABLE_XRFUSION_LAYER";

/// One line on stderr, prefixed (the layer's only output; callers rate-limit themselves).
pub fn log(msg: &str) {
    eprintln!("[xrfusion layer] {msg}");
}
