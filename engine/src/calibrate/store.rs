//! The calibration store: one file per external system identity (system name + kind), so the
//! next start is calibrated at once and validated against fresh data.
//!
//! Format (version [`STORE_VERSION`]), UTF-8 text, two lines:
//! 1. a header `{"format":"xrfusion-calibration","version":1,"length":N,"checksum":"<16 hex>"}`,
//!    where `checksum` is FNV-1a 64 of the payload bytes and `length` their count;
//! 2. the payload: the JSON of [`StoredCalibration`] (metres, radians; `stage_from_ext` maps the
//!    system's coordinates into stage space; covariances in the right tangent space `[ρ; θ]`).
//!
//! A file that fails any check (truncated, edited, another format, another version, another
//! system) is reported as a [`StoreError`] and ignored: a store never stops the engine. Writes
//! are atomic: the bytes go to a temporary file in the same directory, are flushed to disk
//! (fsync), and the file is renamed over the old one, so a crash leaves the old or the new file,
//! never half of one. No wall clock is read here; callers may add their own notes.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix6, Vector3};
use serde::{Deserialize, Serialize};

use crate::pipeline::{CalibrationMethod, CalibrationState, SystemCalibration};
use crate::stream::{StreamInfo, StreamKind, SystemInfo};

pub const STORE_FORMAT: &str = "xrfusion-calibration";
pub const STORE_VERSION: u32 = 1;

/// One link's stored offset, keyed by the names the sources publish.
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct StoredLink {
    /// The external stream's name.
    pub sensor: String,
    /// The reference stream's name (a runtime device such as `left_hand`, or another system's).
    pub reference: String,
    pub reference_from_sensor: Isometry3<f64>,
    pub covariance: Matrix6<f64>,
}

/// One system's stored calibration.
#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct StoredCalibration {
    pub system: String,
    pub kind: StreamKind,
    pub stage_from_ext: Isometry3<f64>,
    pub covariance: Matrix6<f64>,
    /// The solve's posterior variance factor (scales the noise model in validation).
    pub s2: f64,
    /// Where the user worked (stage), for error and blending at the right place.
    pub working_centroid: Option<Vector3<f64>>,
    pub links: Vec<StoredLink>,
}

#[derive(Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    length: usize,
    checksum: String,
}

/// Why a stored file was ignored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StoreError {
    #[error("not a calibration file (format `{0}`)")]
    Foreign(String),
    #[error("calibration file version {0} is not supported (this build reads {STORE_VERSION})")]
    Version(u32),
    #[error("calibration file is corrupt: {0}")]
    Corrupt(String),
    #[error("calibration file holds system `{found}` but is named for `{expected}`")]
    WrongSystem { expected: String, found: String },
    #[error("{0}")]
    Io(String),
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The file's bytes.
pub fn encode(c: &StoredCalibration) -> Vec<u8> {
    let payload = serde_json::to_string(c).expect("a calibration always serialises");
    let header = Header {
        format: STORE_FORMAT.into(),
        version: STORE_VERSION,
        length: payload.len(),
        checksum: format!("{:016x}", fnv1a(payload.as_bytes())),
    };
    let mut out = serde_json::to_string(&header).expect("header serialises");
    out.push('\n');
    out.push_str(&payload);
    out.push('\n');
    out.into_bytes()
}

/// Parses and checks a file's bytes.
pub fn decode(bytes: &[u8]) -> Result<StoredCalibration, StoreError> {
    let text = std::str::from_utf8(bytes).map_err(|_| StoreError::Corrupt("not UTF-8".into()))?;
    let (head, rest) =
        text.split_once('\n').ok_or_else(|| StoreError::Corrupt("no header line".into()))?;
    let header: Header =
        serde_json::from_str(head).map_err(|_| StoreError::Foreign("unknown".into()))?;
    if header.format != STORE_FORMAT {
        return Err(StoreError::Foreign(header.format));
    }
    if header.version != STORE_VERSION {
        return Err(StoreError::Version(header.version));
    }
    let payload = rest.strip_suffix('\n').unwrap_or(rest);
    if payload.len() != header.length {
        return Err(StoreError::Corrupt(format!(
            "payload is {} bytes, header says {}",
            payload.len(),
            header.length
        )));
    }
    if format!("{:016x}", fnv1a(payload.as_bytes())) != header.checksum {
        return Err(StoreError::Corrupt("checksum mismatch".into()));
    }
    let c: StoredCalibration =
        serde_json::from_str(payload).map_err(|e| StoreError::Corrupt(e.to_string()))?;
    let finite = c.stage_from_ext.translation.vector.iter().all(|v| v.is_finite())
        && c.stage_from_ext.rotation.coords.iter().all(|v| v.is_finite())
        && (c.stage_from_ext.rotation.coords.norm() - 1.0).abs() < 1e-6
        && c.covariance.iter().all(|v| v.is_finite())
        && c.s2.is_finite();
    if !finite {
        return Err(StoreError::Corrupt("non-finite or non-unit values".into()));
    }
    Ok(c)
}

/// The file name for a system identity: `<kind>-<name>.xrcal`, the name reduced to
/// `[A-Za-z0-9_-]` (others become `_`) plus a hash of the exact name, so two names that reduce
/// alike never share a file.
pub fn file_name(system: &str, kind: StreamKind) -> String {
    let clean: String = system
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' })
        .take(64)
        .collect();
    let kind = match kind {
        StreamKind::Pose => "pose",
        StreamKind::Position => "position",
        StreamKind::Orientation => "orientation",
    };
    format!("{kind}-{clean}-{:08x}.xrcal", fnv1a(system.as_bytes()) as u32)
}

/// Builds store entries from a snapshot's calibrations (only calibrated systems not in a fault
/// are kept, and only answers from links: a suit calibrated by kinematics loses its base yaw at
/// every power-up and is found again within a second, while a stored one could never be
/// validated without links); `systems` and `streams` are the registries, indexed by id.
pub fn entries_from_snapshot(
    calibrations: &[SystemCalibration],
    systems: &[SystemInfo],
    streams: &[StreamInfo],
    working_centroid: Option<Vector3<f64>>,
) -> Vec<StoredCalibration> {
    calibrations
        .iter()
        .filter(|c| c.state == CalibrationState::Calibrated && !c.fault)
        .filter(|c| c.method == CalibrationMethod::Links)
        .filter_map(|c| {
            let info = systems.get(c.system.0 as usize)?;
            let name =
                |id: crate::stream::StreamId| streams.get(id.0 as usize).map(|s| s.name.clone());
            Some(StoredCalibration {
                system: info.name.clone(),
                kind: info.kind,
                stage_from_ext: c.stage_from_ext,
                covariance: c.covariance,
                s2: c.links.iter().map(|l| l.noise_scale).fold(1.0, f64::max),
                working_centroid,
                links: c
                    .links
                    .iter()
                    .filter_map(|l| {
                        Some(StoredLink {
                            sensor: name(l.stream)?,
                            reference: name(l.reference)?,
                            reference_from_sensor: l.reference_from_sensor,
                            covariance: l.covariance,
                        })
                    })
                    .collect(),
            })
        })
        .collect()
}

/// Writes one entry atomically into `dir` (created if missing).
pub fn save(dir: &Path, c: &StoredCalibration) -> Result<PathBuf, StoreError> {
    let io = |e: std::io::Error, what: &str, p: &Path| {
        StoreError::Io(format!("{what} {}: {e}", p.display()))
    };
    fs::create_dir_all(dir).map_err(|e| io(e, "cannot create", dir))?;
    let path = dir.join(file_name(&c.system, c.kind));
    let tmp = dir.join(format!(".{}.tmp", file_name(&c.system, c.kind)));
    {
        let mut f = fs::File::create(&tmp).map_err(|e| io(e, "cannot create", &tmp))?;
        f.write_all(&encode(c)).map_err(|e| io(e, "cannot write", &tmp))?;
        f.sync_all().map_err(|e| io(e, "cannot sync", &tmp))?;
    }
    fs::rename(&tmp, &path).map_err(|e| io(e, "cannot rename into", &path))?;
    // Make the rename itself durable (best effort: not every platform can sync a directory).
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(path)
}

/// Loads every `*.xrcal` file in `dir`. Files that fail are reported (path, reason) and
/// skipped; a missing directory is an empty store.
pub fn load_dir(dir: &Path) -> (Vec<StoredCalibration>, Vec<(PathBuf, StoreError)>) {
    let mut good = Vec::new();
    let mut bad = Vec::new();
    let Ok(rd) = fs::read_dir(dir) else { return (good, bad) };
    let mut paths: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "xrcal"))
        .collect();
    paths.sort();
    for p in paths {
        let res = fs::read(&p).map_err(|e| StoreError::Io(e.to_string())).and_then(|b| decode(&b));
        match res {
            Ok(c) => {
                let expected = file_name(&c.system, c.kind);
                if p.file_name().and_then(|n| n.to_str()) != Some(expected.as_str()) {
                    bad.push((
                        p.clone(),
                        StoreError::WrongSystem {
                            expected: p
                                .file_name()
                                .map(|n| n.to_string_lossy().into_owned())
                                .unwrap_or_default(),
                            found: c.system.clone(),
                        },
                    ));
                } else {
                    good.push(c);
                }
            }
            Err(e) => bad.push((p, e)),
        }
    }
    (good, bad)
}
