//! Test harnesses for xrfusion: the mock OpenXR runtime, the mock vrserver host and the
//! end-to-end tests. Filled by the OpenXR and SteamVR issues.
