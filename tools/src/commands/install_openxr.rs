//! Registering the openxr part (see [`super::install`]). Filled in by the openxr issue.

use std::path::Path;

/// Registers it; returns what was written, for the user.
pub fn install(_prefix: Option<&Path>) -> Result<String, String> {
    Err("installing the openxr part is not built yet".into())
}

/// Removes the registration; returns what was removed.
pub fn uninstall(_prefix: Option<&Path>) -> Result<String, String> {
    Err("uninstalling the openxr part is not built yet".into())
}
