//! Procedural (synthetic) human motion, built as ordinary [`Clip`]s so the same forward
//! kinematics and [`SegmentMap`](super::SegmentMap) serve them.
//!
//! # Contract
//!
//! - [`generate`] builds a humanoid of about 1.75 m whose 22 joints carry the canonical
//!   segment names (`hips`, `left_upper_arm`, …), so a clip maps onto segments one to one.
//!   Lengths are metres (`units_to_m = 1.0`), frames are 120 Hz, the clip lasts `duration_s`
//!   (rounded to whole frames, plus the frame at 0). Stage frame as everywhere: +Y up, the
//!   figure starts facing +Z with its left towards +X, hips at about 0.98 m, feet on y ≈ 0.
//! - The rest pose has the arms hanging down. Every non-root joint has channels
//!   `Yrotation Xrotation Zrotation` (R = Ry·Rx·Rz); the root adds X/Y/Z position first.
//! - Channel values are smooth sums of sinusoids with incommensurate frequencies; `seed`
//!   draws their phases and a ±10 % frequency jitter, so the same seed gives the same clip.
//! - Generators ([`GENERATORS`]):
//!   - `reach`: reaching with both arms in varied directions, looking around (head yaw,
//!     pitch and roll), torso twist and bend, small steps and turns. Head and hands rotate
//!     substantially about all three of their local axes, with peak angular speeds of a few
//!     rad/s, like real play.
//!   - `idle`: a still standing user with breathing-scale sway only (every segment stays
//!     within a few millimetres and a fraction of a degree), to check that nothing gets linked
//!     when nobody moves.
//!   - `single_axis`: the whole body turns about the vertical axis through the hips and
//!     nothing else moves relative to the torso: a degenerate motion for calibration tests.

use std::f64::consts::TAU;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::bvh::{BvhError, Channel, Clip, Joint};

/// The names [`generate`] accepts.
pub const GENERATORS: &[&str] = &["reach", "idle", "single_axis"];

/// Frame rate of generated clips.
pub const RATE_HZ: f64 = 120.0;

/// Longest clip [`generate`] builds (memory grows with length: about 1.6 MB per minute).
pub const MAX_DURATION_S: f64 = 3600.0;

/// Why [`generate`] failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProceduralError {
    #[error("unknown procedural motion `{name}`; the generators are: {}", GENERATORS.join(", "))]
    UnknownGenerator { name: String },
    #[error(
        "procedural motion duration must be positive and at most {MAX_DURATION_S} s, found {0}"
    )]
    InvalidDuration(f64),
    /// Cannot happen for the built-in skeleton; kept so that nothing here panics.
    #[error("internal error building the procedural clip: {0}")]
    Clip(#[from] BvhError),
}

/// (name, parent, offset in m, End Site).
type BoneSpec = (&'static str, Option<&'static str>, [f64; 3], Option<[f64; 3]>);

/// The skeleton, depth-first, parents first.
const SKELETON: [BoneSpec; 22] = [
    ("hips", None, [0.0, 0.0, 0.0], None),
    ("spine", Some("hips"), [0.0, 0.10, 0.0], None),
    ("chest", Some("spine"), [0.0, 0.12, 0.0], None),
    ("upper_chest", Some("chest"), [0.0, 0.12, 0.0], None),
    ("neck", Some("upper_chest"), [0.0, 0.15, 0.0], None),
    ("head", Some("neck"), [0.0, 0.10, 0.01], Some([0.0, 0.18, 0.02])),
    ("left_shoulder", Some("upper_chest"), [0.03, 0.11, 0.0], None),
    ("left_upper_arm", Some("left_shoulder"), [0.15, -0.02, 0.0], None),
    ("left_lower_arm", Some("left_upper_arm"), [0.0, -0.29, 0.0], None),
    ("left_hand", Some("left_lower_arm"), [0.0, -0.26, 0.0], Some([0.0, -0.18, 0.0])),
    ("right_shoulder", Some("upper_chest"), [-0.03, 0.11, 0.0], None),
    ("right_upper_arm", Some("right_shoulder"), [-0.15, -0.02, 0.0], None),
    ("right_lower_arm", Some("right_upper_arm"), [0.0, -0.29, 0.0], None),
    ("right_hand", Some("right_lower_arm"), [0.0, -0.26, 0.0], Some([0.0, -0.18, 0.0])),
    ("left_upper_leg", Some("hips"), [0.09, -0.07, 0.0], None),
    ("left_lower_leg", Some("left_upper_leg"), [0.0, -0.43, 0.0], None),
    ("left_foot", Some("left_lower_leg"), [0.0, -0.41, 0.0], None),
    ("left_toes", Some("left_foot"), [0.0, -0.05, 0.13], Some([0.0, 0.0, 0.06])),
    ("right_upper_leg", Some("hips"), [-0.09, -0.07, 0.0], None),
    ("right_lower_leg", Some("right_upper_leg"), [0.0, -0.43, 0.0], None),
    ("right_foot", Some("right_lower_leg"), [0.0, -0.41, 0.0], None),
    ("right_toes", Some("right_foot"), [0.0, -0.05, 0.13], Some([0.0, 0.0, 0.06])),
];

/// Standing height of the hips joint, metres.
const HIPS_Y: f64 = 0.98;

const ROOT_CHANNELS: [Channel; 6] = [
    Channel::Xposition,
    Channel::Yposition,
    Channel::Zposition,
    Channel::Yrotation,
    Channel::Xrotation,
    Channel::Zrotation,
];
const JOINT_CHANNELS: [Channel; 3] = [Channel::Yrotation, Channel::Xrotation, Channel::Zrotation];

/// One channel's motion: `base + Σ amp · sin(2π f t + φ)`; degrees or metres.
struct Track {
    joint: &'static str,
    channel: Channel,
    base: f64,
    /// (amplitude, frequency in Hz)
    waves: &'static [(f64, f64)],
}

const fn tr(
    joint: &'static str,
    channel: Channel,
    base: f64,
    waves: &'static [(f64, f64)],
) -> Track {
    Track { joint, channel, base, waves }
}

use Channel::{
    Xposition as PX, Xrotation as RX, Yposition as PY, Yrotation as RY, Zposition as PZ,
    Zrotation as RZ,
};

/// Left-side tracks are mirrored onto the right (`left_` → `right_`, Y/Z rotations negated)
/// with phases of their own, so the arms move independently.
const REACH: &[Track] = &[
    tr("hips", PX, 0.0, &[(0.12, 0.071), (0.05, 0.23)]),
    tr("hips", PY, HIPS_Y, &[(0.012, 0.37), (0.008, 0.61)]),
    tr("hips", PZ, 0.0, &[(0.12, 0.053), (0.05, 0.19)]),
    tr("hips", RY, 0.0, &[(50.0, 0.043), (25.0, 0.13), (8.0, 0.41)]),
    tr("hips", RX, 0.0, &[(4.0, 0.17), (2.0, 0.43)]),
    tr("hips", RZ, 0.0, &[(3.0, 0.21), (2.0, 0.5)]),
    tr("spine", RY, 0.0, &[(8.0, 0.11), (5.0, 0.29)]),
    tr("spine", RX, 3.0, &[(7.0, 0.09), (4.0, 0.31)]),
    tr("spine", RZ, 0.0, &[(4.0, 0.13), (3.0, 0.37)]),
    tr("chest", RY, 0.0, &[(8.0, 0.12), (5.0, 0.27)]),
    tr("chest", RX, 3.0, &[(7.0, 0.1), (4.0, 0.33)]),
    tr("chest", RZ, 0.0, &[(4.0, 0.14), (3.0, 0.39)]),
    tr("upper_chest", RY, 0.0, &[(6.0, 0.1), (4.0, 0.31)]),
    tr("upper_chest", RX, 0.0, &[(5.0, 0.11), (3.0, 0.35)]),
    tr("upper_chest", RZ, 0.0, &[(3.0, 0.15), (2.0, 0.41)]),
    tr("neck", RY, 0.0, &[(10.0, 0.19)]),
    tr("neck", RX, 0.0, &[(8.0, 0.23)]),
    tr("neck", RZ, 0.0, &[(5.0, 0.29)]),
    tr("head", RY, 0.0, &[(35.0, 0.13), (15.0, 0.47), (5.0, 0.8)]),
    tr("head", RX, 0.0, &[(18.0, 0.17), (8.0, 0.53), (3.0, 0.9)]),
    tr("head", RZ, 0.0, &[(12.0, 0.21), (6.0, 0.61), (2.0, 1.0)]),
    tr("left_shoulder", RY, 0.0, &[(5.0, 0.17)]),
    tr("left_shoulder", RX, 0.0, &[(3.0, 0.23)]),
    tr("left_shoulder", RZ, 0.0, &[(5.0, 0.2)]),
    tr("left_upper_arm", RY, 0.0, &[(25.0, 0.13), (10.0, 0.37)]),
    tr("left_upper_arm", RX, -50.0, &[(45.0, 0.11), (20.0, 0.25), (6.0, 0.6)]),
    tr("left_upper_arm", RZ, 25.0, &[(20.0, 0.12), (8.0, 0.3)]),
    tr("left_lower_arm", RY, 0.0, &[(35.0, 0.15), (12.0, 0.45)]),
    tr("left_lower_arm", RX, -60.0, &[(30.0, 0.15), (10.0, 0.4)]),
    tr("left_hand", RY, 0.0, &[(15.0, 0.25), (6.0, 0.6)]),
    tr("left_hand", RX, 0.0, &[(25.0, 0.2), (10.0, 0.55)]),
    tr("left_hand", RZ, 0.0, &[(12.0, 0.25), (6.0, 0.6)]),
    tr("left_upper_leg", RY, 0.0, &[(5.0, 0.13)]),
    tr("left_upper_leg", RX, -5.0, &[(12.0, 0.21), (6.0, 0.53)]),
    tr("left_upper_leg", RZ, 0.0, &[(4.0, 0.17)]),
    tr("left_lower_leg", RX, 15.0, &[(12.0, 0.21)]),
    tr("left_foot", RX, 0.0, &[(8.0, 0.25)]),
    tr("left_toes", RX, 0.0, &[(5.0, 0.3)]),
];

/// Breathing and postural sway: millimetres and hundredths of a degree.
const IDLE: &[Track] = &[
    tr("hips", PX, 0.0, &[(0.002, 0.11)]),
    tr("hips", PY, HIPS_Y, &[(0.0015, 0.25)]),
    tr("hips", PZ, 0.0, &[(0.002, 0.09)]),
    tr("hips", RY, 0.0, &[(0.08, 0.07)]),
    tr("hips", RX, 0.0, &[(0.06, 0.25)]),
    tr("hips", RZ, 0.0, &[(0.06, 0.13)]),
    tr("spine", RX, 1.0, &[(0.05, 0.25)]),
    tr("chest", RX, 1.0, &[(0.05, 0.25)]),
    tr("upper_chest", RX, 0.0, &[(0.05, 0.25)]),
    tr("neck", RY, 0.0, &[(0.05, 0.1)]),
    tr("neck", RX, 0.0, &[(0.05, 0.12)]),
    tr("head", RY, 0.0, &[(0.06, 0.08)]),
    tr("head", RX, -2.0, &[(0.06, 0.11)]),
    tr("head", RZ, 0.0, &[(0.04, 0.14)]),
    tr("left_upper_arm", RX, -5.0, &[(0.05, 0.25)]),
    tr("left_upper_arm", RZ, 8.0, &[(0.04, 0.2)]),
    tr("left_lower_arm", RX, -15.0, &[(0.05, 0.3)]),
    tr("left_hand", RX, 0.0, &[(0.05, 0.35)]),
    tr("left_lower_leg", RX, 2.0, &[(0.02, 0.25)]),
];

/// A fixed "holding controllers" pose turned about the vertical only.
const SINGLE_AXIS: &[Track] = &[
    tr("hips", PY, HIPS_Y, &[]),
    tr("hips", RY, 0.0, &[(70.0, 0.09), (30.0, 0.23), (10.0, 0.5)]),
    tr("spine", RX, 2.0, &[]),
    tr("head", RX, -5.0, &[]),
    tr("head", RY, 10.0, &[]),
    tr("left_upper_arm", RX, -30.0, &[]),
    tr("left_upper_arm", RZ, 20.0, &[]),
    tr("left_upper_arm", RY, 10.0, &[]),
    tr("left_lower_arm", RX, -70.0, &[]),
    tr("left_lower_arm", RY, 30.0, &[]),
    tr("left_hand", RX, 15.0, &[]),
    tr("left_hand", RZ, -10.0, &[]),
    tr("left_lower_leg", RX, 3.0, &[]),
];

/// Builds the named procedural clip. `duration_s` must be in `(0, MAX_DURATION_S]`.
pub fn generate(name: &str, duration_s: f64, seed: u64) -> Result<Clip, ProceduralError> {
    let tracks = match name {
        "reach" => REACH,
        "idle" => IDLE,
        "single_axis" => SINGLE_AXIS,
        _ => return Err(ProceduralError::UnknownGenerator { name: name.to_string() }),
    };
    if !(duration_s > 0.0 && duration_s <= MAX_DURATION_S) {
        return Err(ProceduralError::InvalidDuration(duration_s));
    }
    let joints = skeleton();
    // Where each joint's channels start in a frame.
    let mut first = Vec::with_capacity(joints.len());
    let mut per_frame = 0;
    for j in &joints {
        first.push(per_frame);
        per_frame += j.channels.len();
    }
    let slot = |joint: &str, ch: Channel| -> Option<usize> {
        let ji = joints.iter().position(|j| j.name == joint)?;
        let ci = joints[ji].channels.iter().position(|&c| c == ch)?;
        Some(first[ji] + ci)
    };

    // Expand tracks: left ones are mirrored onto the right. Phases come from the seed in a
    // fixed order, so a clip depends only on (name, seed) and its length.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5851_f42d_4c95_7f2d);
    struct Live {
        slot: usize,
        base: f64,
        waves: Vec<(f64, f64, f64)>,
    }
    let mut live = Vec::new();
    for t in tracks {
        let mut variants = vec![(t.joint.to_string(), 1.0)];
        if let Some(rest) = t.joint.strip_prefix("left_") {
            // Mirroring across the YZ plane flips rotations about Y and Z and X positions.
            let sign = if matches!(t.channel, RX | PY | PZ) { 1.0 } else { -1.0 };
            variants.push((format!("right_{rest}"), sign));
        }
        for (joint, sign) in variants {
            let Some(slot) = slot(&joint, t.channel) else { continue };
            let waves = t
                .waves
                .iter()
                .map(|&(amp, f)| {
                    let f = f * (1.0 + rng.gen_range(-0.1..0.1));
                    (sign * amp, TAU * f, rng.gen_range(0.0..TAU))
                })
                .collect();
            live.push(Live { slot, base: sign * t.base, waves });
        }
    }

    let frames = (duration_s * RATE_HZ).round().max(1.0) as usize + 1;
    let mut values = vec![0.0; frames * per_frame];
    for (f, row) in values.chunks_exact_mut(per_frame).enumerate() {
        let t = f as f64 / RATE_HZ;
        for l in &live {
            row[l.slot] =
                l.base + l.waves.iter().map(|&(a, w, p)| a * (w * t + p).sin()).sum::<f64>();
        }
    }
    Ok(Clip::new(joints, 1.0 / RATE_HZ, frames, values)?)
}

fn skeleton() -> Vec<Joint> {
    SKELETON
        .iter()
        .map(|&(name, parent, offset, end)| Joint {
            name: name.to_string(),
            parent: parent.and_then(|p| SKELETON.iter().position(|s| s.0 == p)),
            offset: Vector3::from(offset),
            channels: if parent.is_none() {
                ROOT_CHANNELS.to_vec()
            } else {
                JOINT_CHANNELS.to_vec()
            },
            end_site: end.map(Vector3::from),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{Segment, SegmentMap};
    use nalgebra::Isometry3;
    use std::collections::BTreeMap;

    /// World poses of every segment at every frame: `[segment][frame]`.
    fn tracks(clip: &Clip) -> Vec<Vec<Isometry3<f64>>> {
        let map = SegmentMap::for_clip(clip, &BTreeMap::new()).unwrap();
        let mut out = Vec::new();
        let mut per_seg = vec![Vec::with_capacity(clip.frame_count()); Segment::ALL.len()];
        for f in 0..clip.frame_count() {
            clip.world_poses_at_frame(f, 1.0, &mut out);
            for s in Segment::ALL {
                per_seg[s.index()].push(out[map.joint(s)]);
            }
        }
        per_seg
    }

    /// Angular velocity in the segment's own frame between consecutive frames, rad/s.
    fn local_omegas(poses: &[Isometry3<f64>]) -> Vec<Vector3<f64>> {
        poses
            .windows(2)
            .map(|w| (w[0].rotation.inverse() * w[1].rotation).scaled_axis() * RATE_HZ)
            .collect()
    }

    #[test]
    fn every_generator_builds_a_plausible_clip() {
        for name in GENERATORS {
            let clip = generate(name, 2.5, 11).unwrap();
            assert_eq!(clip.frame_count(), 301, "{name}");
            assert!((clip.frame_time_s - 1.0 / 120.0).abs() < 1e-15);
            assert!((clip.duration_s() - 2.5).abs() < 1e-9);
            assert_eq!(clip.joints.len(), 22);
            let map = SegmentMap::for_clip(&clip, &BTreeMap::new()).unwrap();
            assert!(map.fallbacks().is_empty(), "{name}");
            let mut poses = Vec::new();
            for f in [0, 150, 300] {
                clip.world_poses_at_frame(f, 1.0, &mut poses);
                let y = |s: Segment| poses[map.joint(s)].translation.y;
                let top = clip.end_site_world(map.joint(Segment::Head), &poses, 1.0).unwrap().y;
                assert!((1.5..1.8).contains(&top), "{name} frame {f}: head top at {top}");
                assert!(y(Segment::Hips) > 0.8 && y(Segment::Hips) < 1.1, "{name}");
                for foot in [Segment::LeftFoot, Segment::RightFoot] {
                    assert!(
                        (-0.05..0.25).contains(&y(foot)),
                        "{name} frame {f}: {foot} at {}",
                        y(foot)
                    );
                }
                let lx = (poses[0].inverse() * poses[map.joint(Segment::LeftHand)]).translation.x;
                let rx = (poses[0].inverse() * poses[map.joint(Segment::RightHand)]).translation.x;
                assert!(lx > rx, "{name}: left hand must be on the figure's left");
            }
            // The clip survives a round trip through BVH text.
            let back = Clip::parse(&clip.to_bvh()).unwrap();
            assert_eq!(back.joints, clip.joints);
        }
    }

    #[test]
    fn reach_rotates_head_and_hands_about_all_three_axes() {
        let clip = generate("reach", 60.0, 5).unwrap();
        let all = tracks(&clip);
        for seg in [Segment::Head, Segment::LeftHand, Segment::RightHand] {
            let w = local_omegas(&all[seg.index()]);
            let mut energy = [0.0; 3];
            for v in &w {
                for k in 0..3 {
                    energy[k] += v[k] * v[k] / w.len() as f64;
                }
            }
            let total: f64 = energy.iter().sum();
            for (k, e) in energy.iter().enumerate() {
                assert!(
                    e / total > 0.15,
                    "{seg}: axis {k} has only {:.0} % of the energy",
                    100.0 * e / total
                );
                assert!(e.sqrt() > 0.3, "{seg}: axis {k} rms {:.2} rad/s", e.sqrt());
            }
            let peak = w.iter().map(|v| v.norm()).fold(0.0, f64::max);
            assert!((1.0..4.5).contains(&peak), "{seg}: peak {peak:.2} rad/s");
        }
        // And the user walks about a little and turns.
        let hips = &all[Segment::Hips.index()];
        let travel =
            hips.iter().map(|p| (p.translation.vector - hips[0].translation.vector).norm());
        assert!(travel.fold(0.0, f64::max) > 0.1);
    }

    #[test]
    fn idle_moves_less_than_a_centimetre_and_a_degree() {
        let clip = generate("idle", 60.0, 2).unwrap();
        let all = tracks(&clip);
        for seg in Segment::ALL {
            let poses = &all[seg.index()];
            let mut moved = false;
            for p in poses {
                let d = (p.translation.vector - poses[0].translation.vector).norm();
                let a = p.rotation.angle_to(&poses[0].rotation).to_degrees();
                assert!(d < 0.01 && a < 1.0, "{seg}: {d} m, {a}°");
                moved |= d > 1e-4;
            }
            // It breathes: not a frozen clip.
            assert!(moved, "{seg} never moves");
        }
    }

    #[test]
    fn single_axis_rotates_only_about_world_vertical() {
        let clip = generate("single_axis", 30.0, 9).unwrap();
        let all = tracks(&clip);
        for seg in Segment::ALL {
            let poses = &all[seg.index()];
            let mut max_angle: f64 = 0.0;
            for p in poses {
                let rel = p.rotation * poses[0].rotation.inverse();
                if let Some((axis, angle)) = rel.axis_angle() {
                    if angle > 1e-6 {
                        assert!(axis.y.abs() > 1.0 - 1e-9, "{seg}: axis {axis:?}");
                    }
                    max_angle = max_angle.max(angle);
                }
                // Turning about the vertical through the hips keeps every height.
                assert!((p.translation.y - poses[0].translation.y).abs() < 1e-9, "{seg}");
            }
            assert!(max_angle.to_degrees() > 90.0, "{seg} turns only {max_angle}");
        }
    }

    #[test]
    fn seeds_are_deterministic_and_matter() {
        let a = generate("reach", 1.0, 42).unwrap();
        let b = generate("reach", 1.0, 42).unwrap();
        let c = generate("reach", 1.0, 43).unwrap();
        assert_eq!(a.frame(60), b.frame(60));
        assert_ne!(a.frame(60), c.frame(60));
    }

    #[test]
    fn errors() {
        let err = generate("dance", 10.0, 1).unwrap_err();
        let shown = err.to_string();
        assert!(
            shown.contains("`dance`") && GENERATORS.iter().all(|g| shown.contains(g)),
            "{shown}"
        );
        for d in [0.0, -1.0, f64::NAN, f64::INFINITY, MAX_DURATION_S * 2.0] {
            assert!(
                matches!(generate("idle", d, 1), Err(ProceduralError::InvalidDuration(_))),
                "{d}"
            );
        }
    }
}
