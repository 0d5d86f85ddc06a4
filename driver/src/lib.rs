//! xrfusion's SteamVR driver (cdylib).
//!
//! Not built yet: the SteamVR issue fills it. Contract when it is: all `unsafe` and the C++ ABI
//! layout live in `src/abi/`, only `HmdDriverFactory` is exported, every entry point catches
//! panics.
