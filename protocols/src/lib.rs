//! Decoders for the tracking protocols xrfusion accepts as input, and the one place each of them
//! converts its frame into ours.
//!
//! Every decoder takes one UDP datagram and appends what it found to a `Vec<Reading>`: a named
//! stream (a VMC bone or device serial, a VRChat tracker index, the OpenTrack object) with a pose,
//! orientation or position in the protocol's *own space* converted to our right-handed,
//! +Y up, −Z forward convention, in metres. The decoders do no I/O and read no clock: the hub
//! stamps arrival times and owns the sockets, so the same code runs under tests, fuzzers and the
//! hub.
//!
//! Bad input never panics and is never passed on: each message that is truncated, mistyped,
//! non-finite, carries a zero or far-from-unit quaternion, goes back in time or sits in an
//! over-large bundle is dropped and counted in [`Counters`] under its [`DropReason`].
//!
//! Modules: [`frame`] (Unity's left-handed frame and Euler order ↔ ours, the only conversion),
//! [`osc`] (bounded OSC framing on top of the `rosc` crate), [`vmc`], [`vrchat`], [`opentrack`].
//! The crate is safe Rust and depends on no FFI crate; it does not depend on the engine either, so
//! the layer or the driver could reuse it without pulling the engine in.

#![forbid(unsafe_code)]

pub mod frame;
pub mod opentrack;
pub mod osc;
pub mod vmc;
pub mod vrchat;

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

/// A value read from the wire, already in our frame (right-handed, +Y up, metres).
#[derive(Clone, Copy, PartialEq, Debug)]
pub enum Value {
    /// `space_from_object`.
    Pose(Isometry3<f64>),
    /// Orientation only (`space_from_object` rotation), e.g. a VMC bone's global rotation.
    Orientation(UnitQuaternion<f64>),
    /// Position only.
    Position(Vector3<f64>),
}

/// What a reading is, so the hub can choose which to trust.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum ReadingClass {
    /// A humanoid bone (VMC `Bone/Pos`), global rotation through the hierarchy; its position is
    /// the avatar's proportions, not the user's.
    Bone,
    /// The model root (VMC `Root/Pos`).
    Root,
    /// A tracked device with its raw pose (VMC `…/Pos/Local`, VRChat trackers, OpenTrack).
    Device,
    /// A tracked device scaled to the avatar (VMC `…/Pos` without `/Local`).
    ScaledDevice,
    /// An alignment reference (VRChat `/tracking/trackers/head/...`).
    Head,
}

/// One reading from one datagram.
#[derive(Clone, PartialEq, Debug)]
pub struct Reading {
    /// The stream's name as the source publishes it (bone name, serial, tracker index).
    pub name: String,
    pub class: ReadingClass,
    pub value: Value,
}

/// Why a message (or a whole datagram) was dropped.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum DropReason {
    /// Not decodable: truncated, bad padding, bad type tags, wrong argument types or counts.
    Malformed,
    /// NaN or infinite values.
    NonFinite,
    /// A zero or far-from-unit quaternion (norm outside `1 ± QUAT_NORM_TOLERANCE`).
    BadQuaternion,
    /// A sender time or bundle time tag older than the previous one.
    TimeBackwards,
    /// A bundle nested too deeply or with too many elements, or a datagram too large.
    TooLarge,
    /// An address this protocol does not have (or we do not read); ignored, not an error.
    UnknownAddress,
}

impl DropReason {
    pub const ALL: [DropReason; 6] = [
        DropReason::Malformed,
        DropReason::NonFinite,
        DropReason::BadQuaternion,
        DropReason::TimeBackwards,
        DropReason::TooLarge,
        DropReason::UnknownAddress,
    ];
    pub fn name(self) -> &'static str {
        match self {
            DropReason::Malformed => "malformed",
            DropReason::NonFinite => "non_finite",
            DropReason::BadQuaternion => "bad_quaternion",
            DropReason::TimeBackwards => "time_backwards",
            DropReason::TooLarge => "too_large",
            DropReason::UnknownAddress => "unknown_address",
        }
    }
}

/// A quaternion is accepted (and renormalised) when its norm is within this of 1. Senders emit
/// f32 quaternions, which are unit to ~1e-6; anything further off is a bug or garbage.
pub const QUAT_NORM_TOLERANCE: f64 = 0.01;

/// Counters of one decoder. Every message is counted exactly once: as a reading-producing
/// message (`messages_ok`), as a message that was understood but carries nothing we use
/// (`messages_ignored`, e.g. VMC blend shapes), or under one drop reason.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Default)]
pub struct Counters {
    pub datagrams: u64,
    pub messages_ok: u64,
    pub messages_ignored: u64,
    pub readings: u64,
    pub malformed: u64,
    pub non_finite: u64,
    pub bad_quaternion: u64,
    pub time_backwards: u64,
    pub too_large: u64,
    pub unknown_address: u64,
}

impl Counters {
    pub fn count(&mut self, r: DropReason) {
        *self.slot(r) += 1;
    }
    pub fn get(&self, r: DropReason) -> u64 {
        match r {
            DropReason::Malformed => self.malformed,
            DropReason::NonFinite => self.non_finite,
            DropReason::BadQuaternion => self.bad_quaternion,
            DropReason::TimeBackwards => self.time_backwards,
            DropReason::TooLarge => self.too_large,
            DropReason::UnknownAddress => self.unknown_address,
        }
    }
    fn slot(&mut self, r: DropReason) -> &mut u64 {
        match r {
            DropReason::Malformed => &mut self.malformed,
            DropReason::NonFinite => &mut self.non_finite,
            DropReason::BadQuaternion => &mut self.bad_quaternion,
            DropReason::TimeBackwards => &mut self.time_backwards,
            DropReason::TooLarge => &mut self.too_large,
            DropReason::UnknownAddress => &mut self.unknown_address,
        }
    }
    /// Messages dropped for a real fault (everything but unknown addresses).
    pub fn faults(&self) -> u64 {
        self.malformed
            + self.non_finite
            + self.bad_quaternion
            + self.time_backwards
            + self.too_large
    }
}

/// A protocol decoder: one datagram in, readings out, counters kept.
pub trait Decoder: Send {
    /// Decodes one datagram, appending readings to `out`. Never panics on any input.
    fn decode(&mut self, datagram: &[u8], out: &mut Vec<Reading>);
    fn counters(&self) -> Counters;
}

/// The protocols the hub can listen to.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
pub enum Protocol {
    Vmc,
    VrchatOsc,
    OpenTrack,
}

impl Protocol {
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Vmc => "vmc",
            Protocol::VrchatOsc => "vrchat",
            Protocol::OpenTrack => "opentrack",
        }
    }
    pub fn from_name(s: &str) -> Option<Protocol> {
        [Protocol::Vmc, Protocol::VrchatOsc, Protocol::OpenTrack]
            .into_iter()
            .find(|p| p.name() == s)
    }
    /// The protocol's usual port.
    pub fn default_port(self) -> u16 {
        match self {
            Protocol::Vmc => 39539,
            Protocol::VrchatOsc => 9000,
            Protocol::OpenTrack => 4242,
        }
    }
    pub fn decoder(self) -> Box<dyn Decoder> {
        match self {
            Protocol::Vmc => Box::new(vmc::VmcDecoder::new()),
            Protocol::VrchatOsc => Box::new(vrchat::VrchatDecoder::new()),
            Protocol::OpenTrack => Box::new(opentrack::OpenTrackDecoder::new()),
        }
    }
}

/// A finite-checked, renormalised quaternion from `(x, y, z, w)`, or why not.
pub(crate) fn checked_quat(
    x: f64,
    y: f64,
    z: f64,
    w: f64,
) -> Result<UnitQuaternion<f64>, DropReason> {
    if ![x, y, z, w].iter().all(|v| v.is_finite()) {
        return Err(DropReason::NonFinite);
    }
    let q = nalgebra::Quaternion::new(w, x, y, z);
    let n = q.norm();
    if !n.is_finite() || (n - 1.0).abs() > QUAT_NORM_TOLERANCE {
        return Err(DropReason::BadQuaternion);
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

pub(crate) fn checked_vec(x: f64, y: f64, z: f64) -> Result<Vector3<f64>, DropReason> {
    if [x, y, z].iter().all(|v| v.is_finite()) {
        Ok(Vector3::new(x, y, z))
    } else {
        Err(DropReason::NonFinite)
    }
}
