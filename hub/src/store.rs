//! The calibration store: the newest calibration of every external system, by name, written
//! atomically (temporary file, fsync, rename) so a hub killed at any moment leaves either the
//! old or the new file, never a torn one.
//!
//! The engine does not yet take a stored calibration as a starting point (no stage API for it
//! yet); the hub loads the file at start, reports it in status and keeps it up to date.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub const STORE_VERSION: u32 = 1;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredCalibration {
    pub system: String,
    pub state: String,
    /// `stage_from_ext`: translation (m) and quaternion `(x, y, z, w)`.
    pub translation: [f64; 3],
    pub rotation: [f64; 4],
    /// Diagonal of the tangent-space covariance `[ρ; θ]` (m², rad²).
    pub cov_diag: [f64; 6],
    /// Host-clock time of the snapshot it came from.
    pub time_ns: i64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoreFile {
    pub version: u32,
    pub calibrations: Vec<StoredCalibration>,
}

#[derive(Debug)]
pub struct Store {
    pub path: PathBuf,
    /// What was in the file when the hub started.
    pub loaded: Option<StoreFile>,
    pub load_error: Option<String>,
    pub saves: u64,
    pub save_errors: u64,
    pub last_error: Option<String>,
}

impl Store {
    pub fn new(path: PathBuf) -> Store {
        let (loaded, load_error) = match std::fs::read(&path) {
            Ok(b) => match serde_json::from_slice::<StoreFile>(&b) {
                Ok(f) if f.version == STORE_VERSION => (Some(f), None),
                Ok(f) => (
                    None,
                    Some(format!("store version {} (this hub reads {STORE_VERSION})", f.version)),
                ),
                Err(e) => (None, Some(format!("unreadable store: {e}"))),
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => (None, None),
            Err(e) => (None, Some(e.to_string())),
        };
        Store { path, loaded, load_error, saves: 0, save_errors: 0, last_error: None }
    }

    pub fn save(&mut self, file: &StoreFile) {
        match write_atomic(&self.path, &serde_json::to_vec_pretty(file).unwrap_or_default()) {
            Ok(()) => self.saves += 1,
            Err(e) => {
                self.save_errors += 1;
                self.last_error = Some(e.to_string());
            }
        }
    }
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    if let Some(dir) = path.parent() {
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}
