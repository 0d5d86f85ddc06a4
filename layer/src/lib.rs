//! xrfusion's implicit OpenXR API layer (cdylib).
//!
//! Not built yet: the OpenXR issue fills it. Contract when it is: all `unsafe` lives in
//! `src/abi/`, every exported function catches panics, and the layer degrades to pure
//! pass-through when the hub is absent.
