//! VRChat-OSC tracker input: `/tracking/trackers/{1..8}/position` and `.../rotation`, and the
//! optional `/tracking/trackers/head/position|rotation`, each 3 floats: a world position in
//! metres and Unity Euler angles in degrees (`R = Ry · Rx · Rz`), both in Unity's left-handed
//! frame, converted in [`crate::frame`].
//!
//! A tracker's pose is emitted whenever its rotation or position arrives once both have been
//! seen (senders send both every frame; the newest of each is combined). Streams are named
//! `tracker1` … `tracker8` and `head` (class [`ReadingClass::Head`]).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::frame::{stage_from_unity_pose, unity_rotation_from_euler_deg};
use crate::osc::{self, floats};
use crate::{checked_vec, Counters, Decoder, DropReason, Reading, ReadingClass, Value};

/// Slot 0 is the head, 1..=8 the trackers.
const SLOTS: usize = 9;

#[derive(Debug, Default)]
pub struct VrchatDecoder {
    counters: Counters,
    position: [Option<Vector3<f64>>; SLOTS],
    rotation: [Option<UnitQuaternion<f64>>; SLOTS],
}

impl VrchatDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    fn message(
        &mut self,
        addr: &str,
        args: &[rosc::OscType],
        out: &mut Vec<Reading>,
    ) -> Result<(), DropReason> {
        let rest = addr.strip_prefix("/tracking/trackers/").ok_or(DropReason::UnknownAddress)?;
        let (slot, what) = rest.split_once('/').ok_or(DropReason::UnknownAddress)?;
        let slot = match slot {
            "head" => 0,
            s => match s.parse::<usize>() {
                Ok(n @ 1..=8) if !s.starts_with('0') && !s.starts_with('+') => n,
                _ => return Err(DropReason::UnknownAddress),
            },
        };
        let [x, y, z] = floats::<3>(args, 0)?;
        let v = checked_vec(x, y, z)?;
        match what {
            "position" => self.position[slot] = Some(v),
            "rotation" => {
                if v.iter().any(|a| a.abs() > 1e6) {
                    return Err(DropReason::NonFinite);
                }
                self.rotation[slot] = Some(unity_rotation_from_euler_deg(v.x, v.y, v.z));
            }
            _ => return Err(DropReason::UnknownAddress),
        }
        if let (Some(p), Some(q)) = (self.position[slot], self.rotation[slot]) {
            let unity = Isometry3::from_parts(Translation3::from(p), q);
            out.push(Reading {
                name: if slot == 0 { "head".into() } else { format!("tracker{slot}") },
                class: if slot == 0 { ReadingClass::Head } else { ReadingClass::Device },
                value: Value::Pose(stage_from_unity_pose(&unity)),
            });
        }
        Ok(())
    }
}

impl Decoder for VrchatDecoder {
    fn decode(&mut self, datagram: &[u8], out: &mut Vec<Reading>) {
        self.counters.datagrams += 1;
        let messages = match osc::decode(datagram) {
            Ok(m) => m,
            Err(r) => {
                self.counters.count(r);
                return;
            }
        };
        let first = out.len();
        for (_, m) in &messages {
            match self.message(&m.addr, &m.args, out) {
                Ok(()) => self.counters.messages_ok += 1,
                Err(r) => self.counters.count(r),
            }
        }
        self.counters.readings += (out.len() - first) as u64;
    }

    fn counters(&self) -> Counters {
        self.counters
    }
}

/// The two messages of one tracker pose given in *our* frame (for senders and tests).
pub fn encode_tracker(slot: &str, pose: &Isometry3<f64>) -> [rosc::OscMessage; 2] {
    let u = crate::frame::unity_from_stage_pose(pose);
    let (x, y, z) = crate::frame::unity_euler_deg_from_rotation(u.rotation);
    let t = u.translation.vector;
    let f = |v: f64| rosc::OscType::Float(v as f32);
    [
        rosc::OscMessage {
            addr: format!("/tracking/trackers/{slot}/position"),
            args: vec![f(t.x), f(t.y), f(t.z)],
        },
        rosc::OscMessage {
            addr: format!("/tracking/trackers/{slot}/rotation"),
            args: vec![f(x), f(y), f(z)],
        },
    ]
}
