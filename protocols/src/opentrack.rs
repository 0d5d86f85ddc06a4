//! OpenTrack's "UDP over network" output: one datagram of exactly 48 bytes, six IEEE-754 f64 in
//! little-endian order (host order on x86 and ARM): X, Y, Z in centimetres, then yaw, pitch,
//! roll in degrees. No timestamp, no id: one 6-DoF object per port, named `opentrack`.
//!
//! Frame (OpenTrack documents none on the wire; this is the one place we fix it): a right-handed
//! frame with +Y up, yaw about +Y, pitch about +X, roll about +Z, applied as
//! `R = Ry(yaw) · Rx(pitch) · Rz(roll)`. Whatever the sender's true axes, the engine calibrates
//! the object's space to the runtime's, so only a consistent rigid convention matters.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::{checked_vec, Counters, Decoder, DropReason, Reading, ReadingClass, Value};

pub const DATAGRAM_LEN: usize = 48;

#[derive(Debug, Default)]
pub struct OpenTrackDecoder {
    counters: Counters,
}

impl OpenTrackDecoder {
    pub fn new() -> Self {
        Self::default()
    }
}

/// The six numbers to a pose in metres and our convention.
pub fn pose_from_values(v: [f64; 6]) -> Result<Isometry3<f64>, DropReason> {
    let p = checked_vec(v[0], v[1], v[2])? / 100.0;
    let [yaw, pitch, roll] = [v[3], v[4], v[5]];
    if ![yaw, pitch, roll].iter().all(|a| a.is_finite() && a.abs() <= 1e6) {
        return Err(DropReason::NonFinite);
    }
    let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw.to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch.to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll.to_radians());
    Ok(Isometry3::from_parts(Translation3::from(p), q))
}

/// Encodes a datagram (for senders and tests).
pub fn encode(v: [f64; 6]) -> [u8; DATAGRAM_LEN] {
    let mut out = [0u8; DATAGRAM_LEN];
    for (i, x) in v.iter().enumerate() {
        out[i * 8..i * 8 + 8].copy_from_slice(&x.to_le_bytes());
    }
    out
}

impl Decoder for OpenTrackDecoder {
    fn decode(&mut self, datagram: &[u8], out: &mut Vec<Reading>) {
        self.counters.datagrams += 1;
        if datagram.len() != DATAGRAM_LEN {
            self.counters.count(DropReason::Malformed);
            return;
        }
        let mut v = [0.0; 6];
        for (i, x) in v.iter_mut().enumerate() {
            let mut b = [0u8; 8];
            b.copy_from_slice(&datagram[i * 8..i * 8 + 8]);
            *x = f64::from_le_bytes(b);
        }
        match pose_from_values(v) {
            Ok(p) => {
                self.counters.messages_ok += 1;
                self.counters.readings += 1;
                out.push(Reading {
                    name: "opentrack".into(),
                    class: ReadingClass::Device,
                    value: Value::Pose(p),
                });
            }
            Err(r) => self.counters.count(r),
        }
    }

    fn counters(&self) -> Counters {
        self.counters
    }
}
