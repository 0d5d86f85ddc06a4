//! The VMC protocol (Virtual Motion Capture), Performer → Marionette direction, over OSC/UDP.
//!
//! Read: `/VMC/Ext/Bone/Pos` (a Unity `HumanBodyBones` bone's *local* transform; turned into a
//! global pose through the humanoid hierarchy below, anchored at the root), `/VMC/Ext/Root/Pos`,
//! `/VMC/Ext/{Hmd,Con,Tra}/Pos` (devices scaled to the avatar, [`ReadingClass::ScaledDevice`]) and
//! their `/Local` variants (raw device poses, [`ReadingClass::Device`]), `/VMC/Ext/OK` (loaded,
//! calibration and tracking status) and `/VMC/Ext/T` (the sender's clock, used to refuse data that
//! goes back in time). Understood but unused (`messages_ignored`): blend shapes, camera, inputs,
//! MIDI, lights, settings and `/VMC/Thru/…`. Anything else is an unknown address.
//!
//! Globals: `root_from_bone = Π (translation(local_pos) · local_rot)` along the chain from Hips;
//! a bone never received contributes the identity (so a sender without `UpperChest` still
//! chains Neck to Chest). Bone readings are emitted at the end of each datagram for the bones
//! that datagram updated, as `space_from_bone = space_from_root · root_from_bone`, converted
//! from Unity's frame in [`crate::frame`] only.
//!
//! Time: a `/VMC/Ext/T` older than the previous one drops the rest of its datagram
//! (`time_backwards`), except a jump back of more than [`SENDER_RESTART_S`], which is a sender
//! restart and resets the clock. Bundle time tags other than "immediately" are checked the same
//! way.

use nalgebra::{Isometry3, Translation3};
use rosc::OscType;

use crate::frame::stage_from_unity_pose;
use crate::osc::{self, arg_i32, arg_str, floats, TimeTag};
use crate::{
    checked_quat, checked_vec, Counters, Decoder, DropReason, Reading, ReadingClass, Value,
};

/// A sender clock going back by more than this is a restarted sender, not a reordered packet.
pub const SENDER_RESTART_S: f64 = 5.0;

/// Unity `HumanBodyBones`, in Unity's order (index = the enum value), with each bone's parent.
pub const BONES: [(&str, Option<usize>); 55] = [
    ("Hips", None),                  // 0
    ("LeftUpperLeg", Some(0)),       // 1
    ("RightUpperLeg", Some(0)),      // 2
    ("LeftLowerLeg", Some(1)),       // 3
    ("RightLowerLeg", Some(2)),      // 4
    ("LeftFoot", Some(3)),           // 5
    ("RightFoot", Some(4)),          // 6
    ("Spine", Some(0)),              // 7
    ("Chest", Some(7)),              // 8
    ("Neck", Some(54)),              // 9 (UpperChest; identity if absent)
    ("Head", Some(9)),               // 10
    ("LeftShoulder", Some(54)),      // 11
    ("RightShoulder", Some(54)),     // 12
    ("LeftUpperArm", Some(11)),      // 13
    ("RightUpperArm", Some(12)),     // 14
    ("LeftLowerArm", Some(13)),      // 15
    ("RightLowerArm", Some(14)),     // 16
    ("LeftHand", Some(15)),          // 17
    ("RightHand", Some(16)),         // 18
    ("LeftToes", Some(5)),           // 19
    ("RightToes", Some(6)),          // 20
    ("LeftEye", Some(10)),           // 21
    ("RightEye", Some(10)),          // 22
    ("Jaw", Some(10)),               // 23
    ("LeftThumbProximal", Some(17)), // 24
    ("LeftThumbIntermediate", Some(24)),
    ("LeftThumbDistal", Some(25)),
    ("LeftIndexProximal", Some(17)), // 27
    ("LeftIndexIntermediate", Some(27)),
    ("LeftIndexDistal", Some(28)),
    ("LeftMiddleProximal", Some(17)), // 30
    ("LeftMiddleIntermediate", Some(30)),
    ("LeftMiddleDistal", Some(31)),
    ("LeftRingProximal", Some(17)), // 33
    ("LeftRingIntermediate", Some(33)),
    ("LeftRingDistal", Some(34)),
    ("LeftLittleProximal", Some(17)), // 36
    ("LeftLittleIntermediate", Some(36)),
    ("LeftLittleDistal", Some(37)),
    ("RightThumbProximal", Some(18)), // 39
    ("RightThumbIntermediate", Some(39)),
    ("RightThumbDistal", Some(40)),
    ("RightIndexProximal", Some(18)), // 42
    ("RightIndexIntermediate", Some(42)),
    ("RightIndexDistal", Some(43)),
    ("RightMiddleProximal", Some(18)), // 45
    ("RightMiddleIntermediate", Some(45)),
    ("RightMiddleDistal", Some(46)),
    ("RightRingProximal", Some(18)), // 48
    ("RightRingIntermediate", Some(48)),
    ("RightRingDistal", Some(49)),
    ("RightLittleProximal", Some(18)), // 51
    ("RightLittleIntermediate", Some(51)),
    ("RightLittleDistal", Some(52)),
    ("UpperChest", Some(8)), // 54
];

/// The index of a bone name in [`BONES`].
pub fn bone_index(name: &str) -> Option<usize> {
    BONES.iter().position(|(n, _)| *n == name)
}

/// What `/VMC/Ext/OK` said last.
#[derive(Clone, Copy, PartialEq, Debug, Default)]
pub struct VmcStatus {
    pub loaded: Option<i32>,
    pub calibration_state: Option<i32>,
    pub calibration_mode: Option<i32>,
    /// v2.7: 1 ok, 0 lost.
    pub tracking: Option<i32>,
    /// The sender's last `/VMC/Ext/T`, seconds.
    pub sender_time_s: Option<f64>,
}

/// Decoder state of one VMC sender.
#[derive(Debug)]
pub struct VmcDecoder {
    counters: Counters,
    /// Unity-frame local transform of every bone (identity until received).
    local: [Isometry3<f64>; 55],
    received: [bool; 55],
    /// Unity-frame `space_from_root`.
    root: Isometry3<f64>,
    status: VmcStatus,
    last_time_tag: Option<TimeTag>,
}

impl Default for VmcDecoder {
    fn default() -> Self {
        Self::new()
    }
}

enum Step {
    Ok,
    Ignored,
}

impl VmcDecoder {
    pub fn new() -> Self {
        VmcDecoder {
            counters: Counters::default(),
            local: [Isometry3::identity(); 55],
            received: [false; 55],
            root: Isometry3::identity(),
            status: VmcStatus::default(),
            last_time_tag: None,
        }
    }

    pub fn status(&self) -> VmcStatus {
        self.status
    }

    /// Unity-frame `root_from_bone` of bone `i` through the hierarchy.
    fn root_from_bone(&self, i: usize) -> Isometry3<f64> {
        let mut chain = [0usize; 16];
        let mut n = 0;
        let mut cur = Some(i);
        while let Some(b) = cur {
            if n == chain.len() {
                break; // cannot happen: the table's depth is < 16
            }
            chain[n] = b;
            n += 1;
            cur = BONES[b].1;
        }
        chain[..n].iter().rev().fold(Isometry3::identity(), |acc, &b| acc * self.local[b])
    }

    fn seven(args: &[OscType], from: usize) -> Result<Isometry3<f64>, DropReason> {
        let [px, py, pz, qx, qy, qz, qw] = floats::<7>(args, from)?;
        let p = checked_vec(px, py, pz)?;
        let q = checked_quat(qx, qy, qz, qw)?;
        Ok(Isometry3::from_parts(Translation3::from(p), q))
    }

    fn message(
        &mut self,
        addr: &str,
        args: &[OscType],
        bones: &mut [bool; 55],
        out: &mut Vec<Reading>,
    ) -> Result<Step, DropReason> {
        match addr {
            "/VMC/Ext/Bone/Pos" => {
                let name = arg_str(args.first().ok_or(DropReason::Malformed)?)?;
                let pose = Self::seven(args, 1)?;
                let Some(i) = bone_index(name) else {
                    return Err(DropReason::UnknownAddress);
                };
                self.local[i] = pose;
                self.received[i] = true;
                bones[i] = true;
                Ok(Step::Ok)
            }
            "/VMC/Ext/Root/Pos" => {
                let _ = arg_str(args.first().ok_or(DropReason::Malformed)?)?;
                self.root = Self::seven(args, 1)?;
                out.push(Reading {
                    name: "root".into(),
                    class: ReadingClass::Root,
                    value: Value::Pose(stage_from_unity_pose(&self.root)),
                });
                Ok(Step::Ok)
            }
            "/VMC/Ext/Hmd/Pos"
            | "/VMC/Ext/Con/Pos"
            | "/VMC/Ext/Tra/Pos"
            | "/VMC/Ext/Hmd/Pos/Local"
            | "/VMC/Ext/Con/Pos/Local"
            | "/VMC/Ext/Tra/Pos/Local" => {
                let serial = arg_str(args.first().ok_or(DropReason::Malformed)?)?;
                if serial.is_empty() || serial.len() > 128 {
                    return Err(DropReason::Malformed);
                }
                let pose = Self::seven(args, 1)?;
                let local = addr.ends_with("/Local");
                out.push(Reading {
                    name: if local { serial.to_string() } else { format!("scaled:{serial}") },
                    class: if local { ReadingClass::Device } else { ReadingClass::ScaledDevice },
                    value: Value::Pose(stage_from_unity_pose(&pose)),
                });
                Ok(Step::Ok)
            }
            "/VMC/Ext/OK" => {
                let loaded = arg_i32(args.first().ok_or(DropReason::Malformed)?)?;
                let opt = |i: usize| args.get(i).map(arg_i32).transpose();
                let (cs, cm, tr) = (opt(1)?, opt(2)?, opt(3)?);
                self.status.loaded = Some(loaded);
                self.status.calibration_state = cs;
                self.status.calibration_mode = cm;
                self.status.tracking = tr.or(self.status.tracking);
                Ok(Step::Ignored)
            }
            "/VMC/Ext/T" => {
                let [t] = floats::<1>(args, 0)?;
                if !t.is_finite() {
                    return Err(DropReason::NonFinite);
                }
                if let Some(prev) = self.status.sender_time_s {
                    if t < prev && prev - t <= SENDER_RESTART_S {
                        return Err(DropReason::TimeBackwards);
                    }
                }
                self.status.sender_time_s = Some(t);
                Ok(Step::Ignored)
            }
            a if a.starts_with("/VMC/Thru/") => Ok(Step::Ignored),
            "/VMC/Ext/Blend/Val"
            | "/VMC/Ext/Blend/Apply"
            | "/VMC/Ext/Cam"
            | "/VMC/Ext/Con"
            | "/VMC/Ext/Key"
            | "/VMC/Ext/Midi/Note"
            | "/VMC/Ext/Midi/CC/Val"
            | "/VMC/Ext/Midi/CC/Bit"
            | "/VMC/Ext/Rcv"
            | "/VMC/Ext/Light"
            | "/VMC/Ext/VRM"
            | "/VMC/Ext/Remote"
            | "/VMC/Ext/Opt"
            | "/VMC/Ext/Setting/Color"
            | "/VMC/Ext/Setting/Win"
            | "/VMC/Ext/Config" => Ok(Step::Ignored),
            _ => Err(DropReason::UnknownAddress),
        }
    }
}

impl Decoder for VmcDecoder {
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
        let mut bones = [false; 55];
        for (k, (tag, m)) in messages.iter().enumerate() {
            if let Some(t) = tag.filter(|&t| t > 1) {
                if let Some(prev) = self.last_time_tag {
                    let back_s = (prev.saturating_sub(t) >> 32) as f64;
                    if t < prev && back_s <= SENDER_RESTART_S {
                        // The rest of this datagram is older than what we have.
                        for _ in k..messages.len() {
                            self.counters.count(DropReason::TimeBackwards);
                        }
                        out.truncate(first);
                        return;
                    }
                }
                self.last_time_tag = Some(t);
            }
            match self.message(&m.addr, &m.args, &mut bones, out) {
                Ok(Step::Ok) => self.counters.messages_ok += 1,
                Ok(Step::Ignored) => self.counters.messages_ignored += 1,
                Err(DropReason::TimeBackwards) => {
                    for _ in k..messages.len() {
                        self.counters.count(DropReason::TimeBackwards);
                    }
                    out.truncate(first);
                    return;
                }
                Err(r) => self.counters.count(r),
            }
        }
        let space_from_root = self.root;
        for (i, _) in bones.iter().enumerate().filter(|(_, &b)| b) {
            let g = space_from_root * self.root_from_bone(i);
            let g = stage_from_unity_pose(&g);
            out.push(Reading {
                name: BONES[i].0.to_string(),
                class: ReadingClass::Bone,
                value: Value::Pose(g),
            });
        }
        self.counters.readings += (out.len() - first) as u64;
    }

    fn counters(&self) -> Counters {
        self.counters
    }
}

/// Encodes one VMC message with a name and a 7-float pose given in *our* frame (converted to
/// Unity's here, so senders and the decoder share [`crate::frame`]).
pub fn encode_pose_message(addr: &str, name: &str, pose: &Isometry3<f64>) -> rosc::OscMessage {
    let u = crate::frame::unity_from_stage_pose(pose);
    let t = u.translation.vector;
    let q = u.rotation.quaternion().coords;
    rosc::OscMessage {
        addr: addr.to_string(),
        args: vec![
            OscType::String(name.to_string()),
            OscType::Float(t.x as f32),
            OscType::Float(t.y as f32),
            OscType::Float(t.z as f32),
            OscType::Float(q.x as f32),
            OscType::Float(q.y as f32),
            OscType::Float(q.z as f32),
            OscType::Float(q.w as f32),
        ],
    }
}

/// A Unity-frame local bone message (for tests and senders that already have Unity locals).
pub fn encode_unity_bone(name: &str, local: &Isometry3<f64>) -> rosc::OscMessage {
    let t = local.translation.vector;
    let q = local.rotation.quaternion().coords;
    rosc::OscMessage {
        addr: "/VMC/Ext/Bone/Pos".to_string(),
        args: std::iter::once(OscType::String(name.to_string()))
            .chain(
                [t.x, t.y, t.z, q.x, q.y, q.z, q.w].into_iter().map(|v| OscType::Float(v as f32)),
            )
            .collect(),
    }
}
