//! The fixed `#[repr(C)]` layout of the shared snapshot, the contract with every consumer.
//!
//! The shared file is a [`Header`] followed by one [`SnapshotData`], both little-endian native
//! layout with no padding (checked at compile time). A consumer in another language can map the
//! same bytes: see the field docs. Times are `i64` nanoseconds on the host clock (Linux
//! `CLOCK_MONOTONIC`); poses are in the runtime's stage space (right-handed, +Y up, −Z forward),
//! metres, quaternions `(x, y, z, w)`.
//!
//! Concurrency: `Header::seq` is a sequence lock. The hub makes it odd, writes the data, makes it
//! even (release); a reader loads it (acquire), copies the data, loads it again, and retries on
//! an odd or changed value. Every word is accessed as an atomic `u64`, so neither side ever sees
//! a torn word or races in the language's sense. `Header::heartbeat_ns` is written by the hub at
//! least every [`HEARTBEAT_PERIOD_MS`]; a reader treats data older than [`STALE_AFTER_MS`] as "no
//! hub" (the hub was killed or hangs) and looks for a new file.

use bytemuck::{Pod, Zeroable};

/// `b"XRFUSHM\0"` as a little-endian u64.
pub const MAGIC: u64 = u64::from_le_bytes(*b"XRFUSHM\0");
/// Bumped on any change of this file's layout or of the meaning of its values (3: the
/// [`SOURCE_NATIVE_HAND`] source, which older readers would drop joint by joint).
pub const LAYOUT_VERSION: u32 = 3;
/// Joints a snapshot can hold: the canonical skeleton's 22 body joints and two 26-joint hands
/// (74), with room to grow.
pub const MAX_JOINTS: usize = 128;
/// External systems a snapshot can describe.
pub const MAX_SYSTEMS: usize = 16;
pub const HEARTBEAT_PERIOD_MS: i64 = 100;
pub const STALE_AFTER_MS: i64 = 500;

/// [`Joint::id`] of a hand joint: this base plus the `XrHandJointEXT` index (0..26). A body
/// joint's id is its canonical segment's index (0..22).
pub const JOINT_ID_LEFT_HAND: u32 = 0x100;
pub const JOINT_ID_RIGHT_HAND: u32 = 0x200;

/// [`Joint::source`]: where the pose comes from.
pub const SOURCE_RUNTIME: u32 = 0;
pub const SOURCE_FUSED: u32 = 1;
pub const SOURCE_MODEL: u32 = 2;
pub const SOURCE_CONTROLLER: u32 = 3;
/// A hand joint from the runtime's own hand tracking (a consumer pushed it), fresh.
pub const SOURCE_NATIVE_HAND: u32 = 4;

/// Joint flags (OpenXR's meaning).
pub const JOINT_VALID: u32 = 1;
pub const JOINT_TRACKED: u32 = 2;

/// Stage presence bits of [`SnapshotData::stages`].
pub const STAGE_LATENCY: u32 = 1;
pub const STAGE_IDENTIFICATION: u32 = 2;
pub const STAGE_CALIBRATION: u32 = 4;
pub const STAGE_FUSION: u32 = 8;
/// Set in [`SnapshotData::stages`] when `skeleton_time_ns` and the joints are meaningful.
pub const HAS_SKELETON: u32 = 1 << 16;

/// Calibration states of [`Calibration::state`].
pub const CALIB_UNCALIBRATED: u32 = 0;
pub const CALIB_REFINING: u32 = 1;
pub const CALIB_CALIBRATED: u32 = 2;
/// [`Calibration::flags`].
pub const CALIB_FAULT: u32 = 1;
pub const CALIB_DEGENERATE: u32 = 2;
pub const CALIB_HAS_LATENCY: u32 = 4;

/// The file's first bytes. Written once at creation except `seq` and `heartbeat_ns`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Header {
    pub magic: u64,
    pub layout_version: u32,
    /// The control protocol's version ([`crate::PROTOCOL_VERSION`]).
    pub protocol_version: u32,
    /// `size_of::<Header>() + size_of::<SnapshotData>()`.
    pub total_size: u64,
    /// The sequence lock (odd while writing).
    pub seq: u64,
    pub hub_pid: u32,
    pub _reserved: u32,
    /// When this hub started (host clock): changes when a new hub replaces the file.
    pub hub_start_ns: i64,
    /// Last time the hub proved alive (host clock).
    pub heartbeat_ns: i64,
    pub _pad: [u64; 3],
}

/// One fused joint in stage space at `SnapshotData::skeleton_time_ns`.
///
/// Body joints use the segment frame (X to the user's left, Y up, Z forward in the rest pose);
/// hand joints the XR_EXT_hand_tracking joint frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Joint {
    /// Which joint: a body joint's canonical segment index (`xrfusion_engine::motion::Segment::ALL`
    /// order: 0 hips, 1 spine, 2 chest, 3 upper_chest, 4 neck, 5 head, 6..=9 left
    /// shoulder..hand, 10..=13 left upper leg..toes, 14..=17 right arm, 18..=21 right leg), or
    /// [`JOINT_ID_LEFT_HAND`] / [`JOINT_ID_RIGHT_HAND`] plus an `XrHandJointEXT` index.
    pub id: u32,
    /// [`JOINT_VALID`] | [`JOINT_TRACKED`].
    pub flags: u32,
    pub position: [f64; 3],
    pub orientation: [f64; 4],
    /// m/s and rad/s in stage space.
    pub linear_velocity: [f64; 3],
    pub angular_velocity: [f64; 3],
    /// 1σ, metres and radians.
    pub position_sigma: f64,
    pub rotation_sigma: f64,
    /// `SOURCE_*`.
    pub source: u32,
    pub _pad: u32,
    /// Joint-to-skin distance (m), as XR_EXT_hand_tracking reports it; 0 for body joints.
    pub radius: f64,
}

/// One external system's calibration and latency.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Calibration {
    pub system: u32,
    /// [`CALIB_UNCALIBRATED`], [`CALIB_REFINING`] or [`CALIB_CALIBRATED`].
    pub state: u32,
    pub flags: u32,
    pub _pad: u32,
    /// The system's name, UTF-8, NUL-padded.
    pub name: [u8; 32],
    /// `stage_from_ext`.
    pub position: [f64; 3],
    pub orientation: [f64; 4],
    pub position_sigma: f64,
    pub rotation_sigma: f64,
    /// `host = source + latency`, when [`CALIB_HAS_LATENCY`].
    pub latency_ns: i64,
    pub latency_sigma_ns: i64,
}

/// Everything under the sequence lock.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct SnapshotData {
    /// Host time of the engine step that made this snapshot.
    pub snapshot_time_ns: i64,
    /// Host time the joints are true at.
    pub skeleton_time_ns: i64,
    /// Host time the hub published it.
    pub publish_ns: i64,
    /// Incremented on every publish.
    pub publish_count: u64,
    /// Samples the engine accepted / refused so far (all sources and consumers).
    pub samples_accepted: u64,
    pub samples_rejected: u64,
    /// `STAGE_*` bits and [`HAS_SKELETON`].
    pub stages: u32,
    pub joint_count: u32,
    pub calibration_count: u32,
    pub _pad: u32,
    pub joints: [Joint; MAX_JOINTS],
    pub calibrations: [Calibration; MAX_SYSTEMS],
}

/// Words of [`SnapshotData`] before the joints (read first, to learn the counts).
pub const PREFIX_WORDS: usize = 8;
pub const JOINT_WORDS: usize = std::mem::size_of::<Joint>() / 8;
pub const CALIBRATION_WORDS: usize = std::mem::size_of::<Calibration>() / 8;
pub const HEADER_WORDS: usize = std::mem::size_of::<Header>() / 8;
pub const DATA_WORDS: usize = std::mem::size_of::<SnapshotData>() / 8;
pub const TOTAL_SIZE: usize = std::mem::size_of::<Header>() + std::mem::size_of::<SnapshotData>();

/// Word index of `seq` and `heartbeat_ns` within the header.
pub const SEQ_WORD: usize = 3;
pub const HEARTBEAT_WORD: usize = 6;

const _: () = {
    assert!(std::mem::size_of::<Header>() == 80);
    assert!(std::mem::size_of::<Joint>() == 144);
    assert!(std::mem::size_of::<Calibration>() == 136);
    assert!(std::mem::size_of::<SnapshotData>() & 7 == 0);
    assert!(std::mem::offset_of!(Header, seq) == SEQ_WORD * 8);
    assert!(std::mem::offset_of!(Header, heartbeat_ns) == HEARTBEAT_WORD * 8);
    assert!(std::mem::offset_of!(SnapshotData, joints) == PREFIX_WORDS * 8);
};

impl SnapshotData {
    pub fn joints(&self) -> &[Joint] {
        &self.joints[..(self.joint_count as usize).min(MAX_JOINTS)]
    }
    pub fn calibrations(&self) -> &[Calibration] {
        &self.calibrations[..(self.calibration_count as usize).min(MAX_SYSTEMS)]
    }
    pub fn has_skeleton(&self) -> bool {
        self.stages & HAS_SKELETON != 0
    }
}

impl Calibration {
    pub fn name(&self) -> &str {
        let n = self.name.iter().position(|&b| b == 0).unwrap_or(self.name.len());
        std::str::from_utf8(&self.name[..n]).unwrap_or("")
    }
    pub fn set_name(&mut self, s: &str) {
        self.name = [0; 32];
        let mut n = s.len().min(31);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        self.name[..n].copy_from_slice(&s.as_bytes()[..n]);
    }
}
