//! The hub's use of the engine's calibration store (`xrfusion_engine::calibrate::store`: one
//! versioned, checksummed file per external system, written atomically). At start the hub loads
//! the directory and hands the entries to the calibration stage, which serves them at once and
//! validates them against fresh data; while running it saves every calibrated system every
//! `store_period_s`, so a hub killed at any moment leaves the previous complete files.

use std::path::PathBuf;

use xrfusion_engine::calibrate::store::{self, StoredCalibration};
use xrfusion_engine::pipeline::SystemCalibration;
use xrfusion_engine::stream::{StreamInfo, SystemInfo};

#[derive(Debug)]
pub struct Store {
    pub dir: PathBuf,
    /// What the directory held when the hub started.
    pub loaded: Vec<StoredCalibration>,
    /// Files ignored at start, with the reason.
    pub load_errors: Vec<String>,
    pub saves: u64,
    pub save_errors: u64,
    pub last_error: Option<String>,
}

impl Store {
    pub fn open(dir: PathBuf) -> Store {
        let (loaded, bad) = store::load_dir(&dir);
        let load_errors = bad.into_iter().map(|(p, e)| format!("{}: {e}", p.display())).collect();
        Store { dir, loaded, load_errors, saves: 0, save_errors: 0, last_error: None }
    }

    /// Saves every calibrated, fault-free system of a snapshot.
    pub fn save(
        &mut self,
        calibrations: &[SystemCalibration],
        systems: &[SystemInfo],
        streams: &[StreamInfo],
    ) {
        for e in store::entries_from_snapshot(calibrations, systems, streams, None) {
            match store::save(&self.dir, &e) {
                Ok(_) => self.saves += 1,
                Err(err) => {
                    self.save_errors += 1;
                    self.last_error = Some(err.to_string());
                }
            }
        }
    }
}
