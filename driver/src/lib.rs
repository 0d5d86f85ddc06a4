//! xrfusion's SteamVR driver (`driver_xrfusion.so`).
//!
//! It publishes the hub's fused body as SteamVR trackers with roles (waist, chest, feet, knees,
//! elbows, shoulders; configurable) and gives the hub the raw poses SteamVR has for the HMD,
//! the controllers and other drivers' trackers, so the hub calibrates every external system
//! into SteamVR's own space.
//!
//! - [`abi`]: the C++ ABI (structs, vtables, `HmdDriverFactory`, thunks) and every `unsafe` of
//!   the crate. The only exported symbol is `HmdDriverFactory`.
//! - [`logic`]: the driver in safe Rust, testable without FFI: trackers, their properties and
//!   poses, the hub connection, the native poses.
//! - [`files`]: the SteamVR driver folder (manifest, settings, input profiles, library),
//!   assembled by `xrfusion install --steamvr` and the tests.
//!
//! Frames, units and time base: [`logic`]'s docs (stage space = the HMD driver's raw space,
//! metres, radians, host `CLOCK_MONOTONIC` nanoseconds).

pub mod abi;
pub mod files;
pub mod logic;
