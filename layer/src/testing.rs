//! Hooks for the layer's own tests (reachable through the rlib only; the shared library exports
//! nothing but the negotiation function).

use std::sync::atomic::Ordering;

use openxr_sys as sys;
#[allow(unused_imports)]
use sys::Handle as _;

/// Makes the named hook (`"xrWaitFrame"`, `"xrLocateHandJointsEXT"`, ...) of `instance` panic
/// on its next call. Returns `false` for an unknown instance.
pub fn arm_panic(instance: sys::Instance, hook: &str) -> bool {
    let Some(inst) = crate::state::instance(instance) else { return false };
    *inst.panic_in.lock().unwrap_or_else(|e| e.into_inner()) = Some(hook.to_string());
    inst.panic_armed.store(true, Ordering::Relaxed);
    true
}

/// Whether `instance` switched to pass-through after a panic.
pub fn is_bypassed(instance: sys::Instance) -> Option<bool> {
    crate::state::instance(instance).map(|i| i.bypassed())
}
