//! A mock OpenXR runtime, loaded by the real Khronos loader, for end-to-end tests of OpenXR
//! apps (hello_xr), of our probe client and of the xrfusion API layer.
//!
//! # Contract
//! - **Loader interface.** The cdylib exports exactly one symbol,
//!   `xrNegotiateLoaderRuntimeInterface`, which accepts only the version-1 loader interface
//!   (struct types, versions and sizes checked; `XR_ERROR_INITIALIZATION_FAILED` otherwise) and
//!   hands out the runtime's `xrGetInstanceProcAddr`. Every other entry point is reached through
//!   it: with `XR_NULL_HANDLE` only the global functions; with an instance, the core functions
//!   and those of the enabled extensions (`XR_ERROR_FUNCTION_UNSUPPORTED` and NULL otherwise).
//!   The manifest comes from [`manifest`].
//! - **Extensions:** `XR_KHR_vulkan_enable`, `XR_KHR_vulkan_enable2`, `XR_MND_headless`,
//!   `XR_KHR_convert_timespec_time`, `XR_EXT_hand_tracking` when
//!   `XRFUSION_MOCK_NATIVE_HAND_TRACKING=1`, and the body tracking extensions
//!   `XRFUSION_MOCK_NATIVE_BODY_TRACKING` lists (`XR_FB_body_tracking`,
//!   `XR_META_body_tracking_full_body`, `XR_HTC_body_tracking`, `XR_BD_body_tracking`).
//! - **Validation:** handles (by type and parent), `type` fields, NULL pointers, the two-call
//!   idiom, paths and names, call order (session states, frame loop, swapchain images, action
//!   set attachment), with the XrResult codes the spec lists. Panics never cross the C boundary
//!   (`XR_ERROR_RUNTIME_FAILURE`).
//! - **System:** one HMD (`XR_FORM_FACTOR_HEAD_MOUNTED_DISPLAY`), PRIMARY_STEREO with two
//!   640×720 views, OPAQUE blending; reference spaces VIEW, LOCAL (gravity-aligned at the head's
//!   pose at scenario time 0) and STAGE (4 m × 4 m bounds).
//! - **Input:** interaction profiles `khr/simple_controller`, `oculus/touch_controller`,
//!   `htc/vive_controller`, `valve/index_controller`, `microsoft/motion_controller`; the current
//!   profile is the first of touch, simple, index, vive, microsoft with suggested bindings.
//!   Grip and aim poses follow the scenario's hand devices (aim = grip moved 5 cm along -Z);
//!   buttons, triggers and axes rest at 0/false. Actions are active only while FOCUSED.
//! - **Session lifecycle:** IDLE and READY are queued at `xrCreateSession`; the first
//!   `xrWaitFrame` after `xrBeginSession` queues SYNCHRONIZED, VISIBLE, FOCUSED (at once for a
//!   headless session). `xrRequestExitSession`, or `XRFUSION_MOCK_EXIT_AFTER_FRAMES`, walks down
//!   to STOPPING; `xrEndSession` then queues IDLE and EXITING.
//! - **Time:** `XrTime` is host `CLOCK_MONOTONIC` nanoseconds, the clock of
//!   `xrfusion_ipc::host_now_ns()`; `XR_KHR_convert_timespec_time` converts 1:1. `xrWaitFrame`
//!   sleeps to the next frame slot at `XRFUSION_MOCK_RATE_HZ` (90 Hz) and predicts the display
//!   one period after it wakes.
//! - **Motion:** the head and controllers move as the scenario's ground truth in real time
//!   ([`truth`]: the engine's simulator, scenario time 0 at the epoch), converted from the
//!   simulator's +Z-forward frames to OpenXR's -Z-forward frames in one place
//!   ([`truth::sim_from_xr`]).
//! - **Vulkan:** real `VkImage`s (3 per swapchain, bound device memory) created on the app's
//!   `VkDevice` with `ash`; formats B8G8R8A8_SRGB, R8G8B8A8_SRGB, B8G8R8A8_UNORM,
//!   R8G8B8A8_UNORM, D32_SFLOAT, D16_UNORM.
//!
//! # Environment variables (read at `xrCreateInstance`)
//! | variable | meaning | default |
//! |---|---|---|
//! | `XRFUSION_MOCK_SCENARIO` | scenario TOML whose runtime devices are the head and controllers | the built-in `tools/scenarios/demo.toml` |
//! | `XRFUSION_MOCK_SEED` | simulator seed | 1 |
//! | `XRFUSION_MOCK_EPOCH_NS` | host CLOCK_MONOTONIC ns at which scenario time 0 is (share one clock with a scenario player) | instance creation |
//! | `XRFUSION_MOCK_EXIT_AFTER_FRAMES` | after N `xrEndFrame`s the session goes to STOPPING, then EXITING | never |
//! | `XRFUSION_MOCK_NATIVE_HAND_TRACKING` | `1`: offer `XR_EXT_hand_tracking`, joints from the truth (hand segment + the engine's relaxed hand) | off |
//! | `XRFUSION_MOCK_NATIVE_BODY_TRACKING` | `1`: offer `XR_FB_body_tracking` (70 joints, `XR_BODY_JOINT_SET_DEFAULT_FB`); or a list of `fb`, `meta` (`XR_META_body_tracking_full_body`: 84 joints through FB's entry points; brings `fb`), `htc` (`XR_HTC_body_tracking`, 26 joints, skeleton generation 1), `bd` (`XR_BD_body_tracking`, 24 joints or the 16 without arms), e.g. `meta,htc,bd`. Every tracker: the truth's body through a simulated inside-out estimator (`engine::sim::native_body`: slow bias and jitter, joints now and then only inferred), mapped to its set by `skeleton::joint_sets` | off |
//! | `XRFUSION_MOCK_NATIVE_BODY_ERROR_MM` | RMS position error of a native body joint (rotation error scales alike; 0: the truth) | 28 |
//! | `XRFUSION_MOCK_NATIVE_BODY_UNTRACKED_PER_MIN` | gaps per joint and minute in which a native body joint is only inferred (valid, not tracked; mean 0.4 s, twice the error) | 4 |
//! | `XRFUSION_MOCK_NATIVE_FINGER_CURL` | `1`: the truth's fingers, and so the native joints, curl and open over time (`truth::curl_hand`) | off |
//! | `XRFUSION_MOCK_REPORT` | write JSON counters ([`report::Report`]: frames, calls per function, errors returned) at `xrDestroyInstance` | none |
//! | `XRFUSION_MOCK_RATE_HZ` | display rate of `xrWaitFrame` | 90 |
//!
//! # Layout
//! All `unsafe` code and FFI is in `abi` (entry points) and `abi::vulkan`; the state machine and
//! validation are safe Rust in [`runtime`], unit-tested without a loader.

mod abi;
pub mod config;
pub mod manifest;
pub mod paths;
pub mod report;
pub mod runtime;
pub mod truth;

pub use abi::{implemented, result_name};
