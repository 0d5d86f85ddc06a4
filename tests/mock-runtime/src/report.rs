//! Counters of every call the runtime answered, written as JSON at `xrDestroyInstance` when
//! `XRFUSION_MOCK_REPORT` names a file.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The report file's content.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Successful `xrEndFrame` calls.
    pub frames: u64,
    /// `xrEndFrame` calls that submitted at least one composition layer.
    pub frames_with_layers: u64,
    /// Swapchain images released (rendered) by the app.
    pub images_released: u64,
    /// Calls per function name.
    pub calls: BTreeMap<String, u64>,
    /// Error codes returned, per function name, then per `XrResult` name.
    pub errors: BTreeMap<String, BTreeMap<String, u64>>,
    /// Total error codes returned.
    pub errors_total: u64,
    /// Panics caught at the FFI boundary (returned as `XR_ERROR_RUNTIME_FAILURE`).
    pub panics: u64,
    /// Instance extensions the app enabled.
    pub enabled_extensions: Vec<String>,
    /// Session states in the order they were queued.
    pub session_states: Vec<String>,
    /// Configuration problems (e.g. an unreadable scenario, which fails `xrCreateInstance`).
    pub config_errors: Vec<String>,
}

impl Report {
    pub fn call(&mut self, name: &str) {
        *self.calls.entry(name.to_string()).or_default() += 1;
    }
    pub fn error(&mut self, name: &str, code: &str) {
        *self.errors.entry(name.to_string()).or_default().entry(code.to_string()).or_default() += 1;
        self.errors_total += 1;
    }
    pub fn calls_to(&self, name: &str) -> u64 {
        self.calls.get(name).copied().unwrap_or(0)
    }
    /// Writes the report as pretty JSON (temp file, then rename).
    pub fn write(&self, path: &std::path::Path) -> std::io::Result<()> {
        let tmp = path.with_extension("tmp");
        let json = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(&tmp, json)?;
        std::fs::rename(tmp, path)
    }
}
