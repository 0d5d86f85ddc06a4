//! The canonical humanoid segments and the mapping of a clip's joints onto them.
//!
//! # Contract
//!
//! - [`Segment`] is the vocabulary of `scenarios/SCHEMA.md`: the snake_case form of the
//!   humanoid bone names that VMC and Unity use (`hips`, `left_upper_arm`, …). It serialises as
//!   that name. [`Segment::parent`] gives the canonical tree: hips → spine → chest →
//!   upper_chest → neck → head; upper_chest → shoulder → upper_arm → lower_arm → hand;
//!   hips → upper_leg → lower_leg → foot → toes.
//! - A segment's pose is the world pose of the clip joint it maps to (`stage_from_segment` =
//!   `world_from_joint`); the segment's body is the bone from that joint to its child.
//! - [`SegmentMap::for_clip`] maps every segment to a joint, in this order:
//!   1. overrides from `[motion.segments]` (canonical segment name → clip joint name; an unknown
//!      segment or joint is an error naming it);
//!   2. joints literally named with the canonical names (procedural clips);
//!   3. a built-in table for the two naming schemes of `data/motion/` (CMU's MotionBuilder-
//!      and 3dsMax-friendly conversions), used when all of the table's joints exist;
//!   4. name heuristics (prefixes and suffixes `Left`/`left_`/`L_`/`l_`/`.L`/`_L`/`mixamorig:`,
//!      any case, synonyms such as Thigh/Shin/Calf/UpperArm/ForeArm/Clavicle/Pelvis) checked
//!      against the hierarchy: a limb's roles are read along the chain from the torso to the
//!      hand or foot, so an ambiguous `LeftShoulder` is the upper arm when an elbow/forearm
//!      joint follows it or a collar precedes it, and the clavicle when an upper-arm joint
//!      follows it;
//!   5. structure alone where names say nothing: hierarchy position (the neck is the head's
//!      parent, the torso joints split into spine/chest/upper_chest) and, for limbs with no
//!      recognisable names at all, the two longest consecutive bones are the upper and lower
//!      limb. Sides without names come from the rest pose (a BVH figure's left is +X).
//! - Required segments (hips, spine, chest, neck, head, upper/lower arm, hand, upper/lower
//!   leg, foot) must map or [`MapError::Unmapped`] names the first one missing, says why, and
//!   lists the clip's joints. Optional ones (upper_chest, shoulders, toes) that cannot be
//!   mapped use their nearest mapped ancestor's joint and are listed by
//!   [`SegmentMap::fallbacks`].

use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Serialize};

use super::bvh::Clip;

/// Number of canonical segments.
pub const SEGMENT_COUNT: usize = 22;

/// A canonical humanoid body segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Segment {
    Hips,
    Spine,
    Chest,
    UpperChest,
    Neck,
    Head,
    LeftShoulder,
    LeftUpperArm,
    LeftLowerArm,
    LeftHand,
    LeftUpperLeg,
    LeftLowerLeg,
    LeftFoot,
    LeftToes,
    RightShoulder,
    RightUpperArm,
    RightLowerArm,
    RightHand,
    RightUpperLeg,
    RightLowerLeg,
    RightFoot,
    RightToes,
}

use Segment::*;

impl Segment {
    /// Every segment; `ALL[s.index()] == s`, parents before children.
    pub const ALL: [Segment; SEGMENT_COUNT] = [
        Hips,
        Spine,
        Chest,
        UpperChest,
        Neck,
        Head,
        LeftShoulder,
        LeftUpperArm,
        LeftLowerArm,
        LeftHand,
        LeftUpperLeg,
        LeftLowerLeg,
        LeftFoot,
        LeftToes,
        RightShoulder,
        RightUpperArm,
        RightLowerArm,
        RightHand,
        RightUpperLeg,
        RightLowerLeg,
        RightFoot,
        RightToes,
    ];

    /// Position in [`Segment::ALL`], for arrays indexed by segment.
    pub fn index(self) -> usize {
        self as usize
    }

    /// The snake_case name used in scenario files.
    pub fn name(self) -> &'static str {
        match self {
            Hips => "hips",
            Spine => "spine",
            Chest => "chest",
            UpperChest => "upper_chest",
            Neck => "neck",
            Head => "head",
            LeftShoulder => "left_shoulder",
            LeftUpperArm => "left_upper_arm",
            LeftLowerArm => "left_lower_arm",
            LeftHand => "left_hand",
            LeftUpperLeg => "left_upper_leg",
            LeftLowerLeg => "left_lower_leg",
            LeftFoot => "left_foot",
            LeftToes => "left_toes",
            RightShoulder => "right_shoulder",
            RightUpperArm => "right_upper_arm",
            RightLowerArm => "right_lower_arm",
            RightHand => "right_hand",
            RightUpperLeg => "right_upper_leg",
            RightLowerLeg => "right_lower_leg",
            RightFoot => "right_foot",
            RightToes => "right_toes",
        }
    }

    /// Parses a snake_case segment name (exact).
    pub fn from_name(name: &str) -> Option<Segment> {
        Segment::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The parent in the canonical humanoid tree; `None` for the hips.
    pub fn parent(self) -> Option<Segment> {
        Some(match self {
            Hips => return None,
            Spine => Hips,
            Chest => Spine,
            UpperChest => Chest,
            Neck => UpperChest,
            Head => Neck,
            LeftShoulder | RightShoulder => UpperChest,
            LeftUpperArm => LeftShoulder,
            LeftLowerArm => LeftUpperArm,
            LeftHand => LeftLowerArm,
            RightUpperArm => RightShoulder,
            RightLowerArm => RightUpperArm,
            RightHand => RightLowerArm,
            LeftUpperLeg | RightUpperLeg => Hips,
            LeftLowerLeg => LeftUpperLeg,
            LeftFoot => LeftLowerLeg,
            LeftToes => LeftFoot,
            RightLowerLeg => RightUpperLeg,
            RightFoot => RightLowerLeg,
            RightToes => RightFoot,
        })
    }

    /// Whether a clip must provide this segment. Optional segments (upper_chest, shoulders,
    /// toes) fall back to their nearest mapped ancestor.
    pub fn is_required(self) -> bool {
        !matches!(self, UpperChest | LeftShoulder | RightShoulder | LeftToes | RightToes)
    }

    /// The same segment on the other side of the body (itself for central segments).
    pub fn mirrored(self) -> Segment {
        let i = self.index();
        match i {
            6..=13 => Segment::ALL[i + 8],
            14..=21 => Segment::ALL[i - 8],
            _ => self,
        }
    }
}

impl fmt::Display for Segment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a clip could not be mapped onto the canonical segments.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MapError {
    /// A required segment has no joint.
    #[error(
        "cannot map segment `{segment}`: {reason}; name its joint with \
         `[motion.segments] {segment} = \"JointName\"`; the clip's joints are: {}",
        joints.join(", ")
    )]
    Unmapped { segment: Segment, reason: String, joints: Vec<String> },
    /// An override key is not a canonical segment name.
    #[error(
        "[motion.segments] has unknown segment `{name}`; valid segments are: {}",
        Segment::ALL.map(Segment::name).join(", ")
    )]
    UnknownSegment { name: String },
    /// An override names a joint the clip does not have.
    #[error(
        "[motion.segments] {segment} = \"{joint}\": the clip has no joint named \"{joint}\"; \
         its joints are: {}",
        joints.join(", ")
    )]
    UnknownJoint { segment: Segment, joint: String, joints: Vec<String> },
}

/// Where a segment's joint came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MapSource {
    /// `[motion.segments]`.
    Override,
    /// A joint named with the canonical name.
    Canonical,
    /// The built-in table for the shared CMU clips.
    Table,
    /// Name heuristics checked against the hierarchy, or structure alone.
    Heuristic,
    /// An optional segment that uses its nearest mapped ancestor's joint.
    Fallback,
}

/// Each canonical segment's joint index in one clip.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentMap {
    joints: [usize; SEGMENT_COUNT],
    sources: [MapSource; SEGMENT_COUNT],
    /// (optional segment, the ancestor segment whose joint it uses).
    fallbacks: Vec<(Segment, Segment)>,
    joint_names: Vec<String>,
}

impl SegmentMap {
    /// Maps `clip` onto the canonical segments (see the module docs for the order).
    /// `overrides` maps canonical segment names to clip joint names.
    pub fn for_clip(
        clip: &Clip,
        overrides: &BTreeMap<String, String>,
    ) -> Result<SegmentMap, MapError> {
        let mut found: [Option<(usize, MapSource)>; SEGMENT_COUNT] = [None; SEGMENT_COUNT];
        let names = || clip.joints.iter().map(|j| j.name.clone()).collect::<Vec<_>>();
        for (seg_name, joint_name) in overrides {
            let segment = Segment::from_name(seg_name)
                .ok_or_else(|| MapError::UnknownSegment { name: seg_name.clone() })?;
            let joint = clip.joint_index(joint_name).ok_or_else(|| MapError::UnknownJoint {
                segment,
                joint: joint_name.clone(),
                joints: names(),
            })?;
            found[segment.index()] = Some((joint, MapSource::Override));
        }
        for s in Segment::ALL {
            if found[s.index()].is_none() {
                if let Some(j) = clip.joint_index(s.name()) {
                    found[s.index()] = Some((j, MapSource::Canonical));
                }
            }
        }
        if let Some(table) =
            TABLES.iter().find(|t| t.iter().all(|(_, n)| clip.joint_index(n).is_some()))
        {
            for (s, n) in table.iter() {
                if found[s.index()].is_none() {
                    found[s.index()] = clip.joint_index(n).map(|j| (j, MapSource::Table));
                }
            }
        }
        if found.iter().any(Option::is_none) {
            let guess = heuristic(clip);
            for s in Segment::ALL {
                if found[s.index()].is_none() {
                    found[s.index()] = guess.joints[s.index()].map(|j| (j, MapSource::Heuristic));
                }
            }
            return SegmentMap::finish(clip, found, &guess.reasons, &guess.primary);
        }
        SegmentMap::finish(clip, found, &Default::default(), &[false; SEGMENT_COUNT])
    }

    /// Maps by name heuristics and structure only (no overrides, canonical names or built-in
    /// table): for diagnostics and for testing the heuristics on clips the table covers.
    pub fn for_clip_heuristic(clip: &Clip) -> Result<SegmentMap, MapError> {
        let guess = heuristic(clip);
        let found = guess.joints.map(|j| j.map(|j| (j, MapSource::Heuristic)));
        SegmentMap::finish(clip, found, &guess.reasons, &guess.primary)
    }

    fn finish(
        clip: &Clip,
        found: [Option<(usize, MapSource)>; SEGMENT_COUNT],
        reasons: &[Option<String>; SEGMENT_COUNT],
        primary: &[bool; SEGMENT_COUNT],
    ) -> Result<SegmentMap, MapError> {
        // Report the segment whose own joint is missing rather than one missing only because
        // of it (a chain without a hand loses its forearm too, but the hand is the news).
        let missing = |s: &Segment| s.is_required() && found[s.index()].is_none();
        let report = Segment::ALL
            .iter()
            .find(|s| missing(s) && primary[s.index()])
            .or_else(|| Segment::ALL.iter().find(|s| missing(s)));
        if let Some(&s) = report {
            let reason = reasons[s.index()].clone().unwrap_or_else(|| "no joint found".into());
            return Err(MapError::Unmapped {
                segment: s,
                reason,
                joints: clip.joints.iter().map(|j| j.name.clone()).collect(),
            });
        }
        let mut joints = [0; SEGMENT_COUNT];
        let mut sources = [MapSource::Fallback; SEGMENT_COUNT];
        let mut fallbacks = Vec::new();
        // ALL lists parents first, so an ancestor is settled before its descendants.
        for s in Segment::ALL {
            if let Some((j, src)) = found[s.index()] {
                joints[s.index()] = j;
                sources[s.index()] = src;
            } else {
                // Optional: the parent is settled (mapped or itself fallen back).
                let mut a = s.parent().unwrap_or(Hips);
                while sources[a.index()] == MapSource::Fallback {
                    a = a.parent().unwrap_or(Hips);
                }
                joints[s.index()] = joints[a.index()];
                fallbacks.push((s, a));
            }
        }
        Ok(SegmentMap {
            joints,
            sources,
            fallbacks,
            joint_names: clip.joints.iter().map(|j| j.name.clone()).collect(),
        })
    }

    /// The clip joint index of a segment.
    pub fn joint(&self, seg: Segment) -> usize {
        self.joints[seg.index()]
    }

    /// All segments' joint indices, indexed by [`Segment::index`].
    pub fn joints(&self) -> &[usize; SEGMENT_COUNT] {
        &self.joints
    }

    /// How a segment was mapped.
    pub fn source(&self, seg: Segment) -> MapSource {
        self.sources[seg.index()]
    }

    /// Optional segments that could not be mapped, each with the ancestor whose joint it uses.
    pub fn fallbacks(&self) -> &[(Segment, Segment)] {
        &self.fallbacks
    }

    /// Human-readable notes about fallbacks, e.g. for a simulator's log.
    pub fn fallback_notes(&self) -> Vec<String> {
        self.fallbacks
            .iter()
            .map(|(s, a)| {
                format!(
                    "optional segment `{s}` has no joint of its own in this clip; it uses \
                     `{a}`'s joint \"{}\"",
                    self.joint_names.get(self.joint(*a)).map_or("?", |n| n.as_str())
                )
            })
            .collect()
    }

    /// Resolves a canonical segment name or, failing that, one of the clip's own joint names
    /// to a joint index.
    pub fn resolve(&self, name: &str) -> Option<usize> {
        match Segment::from_name(name) {
            Some(s) => Some(self.joint(s)),
            None => self.joint_names.iter().position(|n| n == name),
        }
    }
}

/// Built-in tables for the shared clips (see `data/motion/README.md`). The neck is the joint
/// at the base of the neck above the shoulder line (`Neck1` / `Neck`), the spine joints are
/// the three between the hips and the arms' branch point.
const TABLES: [[(Segment, &str); SEGMENT_COUNT]; 2] = [
    // cmu_01_01: MotionBuilder-friendly conversion.
    [
        (Hips, "Hips"),
        (Spine, "LowerBack"),
        (Chest, "Spine"),
        (UpperChest, "Spine1"),
        (Neck, "Neck1"),
        (Head, "Head"),
        (LeftShoulder, "LeftShoulder"),
        (LeftUpperArm, "LeftArm"),
        (LeftLowerArm, "LeftForeArm"),
        (LeftHand, "LeftHand"),
        (LeftUpperLeg, "LeftUpLeg"),
        (LeftLowerLeg, "LeftLeg"),
        (LeftFoot, "LeftFoot"),
        (LeftToes, "LeftToeBase"),
        (RightShoulder, "RightShoulder"),
        (RightUpperArm, "RightArm"),
        (RightLowerArm, "RightForeArm"),
        (RightHand, "RightHand"),
        (RightUpperLeg, "RightUpLeg"),
        (RightLowerLeg, "RightLeg"),
        (RightFoot, "RightFoot"),
        (RightToes, "RightToeBase"),
    ],
    // cmu_131_*: 3dsMax-friendly conversion; LeftShoulder is the upper arm here.
    [
        (Hips, "Hips"),
        (Spine, "lowerback"),
        (Chest, "Chest"),
        (UpperChest, "Chest2"),
        (Neck, "Neck"),
        (Head, "Head"),
        (LeftShoulder, "LeftCollar"),
        (LeftUpperArm, "LeftShoulder"),
        (LeftLowerArm, "LeftElbow"),
        (LeftHand, "LeftWrist"),
        (LeftUpperLeg, "LeftHip"),
        (LeftLowerLeg, "LeftKnee"),
        (LeftFoot, "LeftAnkle"),
        (LeftToes, "LeftToe"),
        (RightShoulder, "RightCollar"),
        (RightUpperArm, "RightShoulder"),
        (RightLowerArm, "RightElbow"),
        (RightHand, "RightWrist"),
        (RightUpperLeg, "RightHip"),
        (RightLowerLeg, "RightKnee"),
        (RightFoot, "RightAnkle"),
        (RightToes, "RightToe"),
    ],
];

// ---------------------------------------------------------------------------------------------
// Heuristics

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Left,
    Right,
    Center,
}

/// What a joint's name says it is, before the hierarchy has a say.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Class {
    Unknown,
    /// Fingers, twist/roll helpers and end markers: never part of a main limb chain.
    Ignore,
    Hips,
    Torso,
    Neck,
    Head,
    /// A side joint between the pelvis and the thigh (CMU's `LHipJoint`).
    HipJoint,
    Collar,
    /// `Shoulder`: the clavicle in some schemes, the upper arm in others.
    Shoulder,
    UpperArm,
    LowerArm,
    Hand,
    UpperLeg,
    LowerLeg,
    Foot,
    Toes,
}

/// Splits a joint name into lowercase words at separators, case changes and digit runs
/// ("mixamorig:LeftUpLeg" → left up leg, "Bip01 L Thigh" → l thigh, "thigh.L" → thigh l).
fn words(name: &str) -> Vec<String> {
    let name = name.rsplit(':').next().unwrap_or(name);
    let chars: Vec<char> = name.chars().collect();
    let mut out = Vec::new();
    let mut cur = String::new();
    for (i, &c) in chars.iter().enumerate() {
        if !c.is_alphanumeric() {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            continue;
        }
        if let Some(&prev) = i.checked_sub(1).and_then(|k| chars.get(k)) {
            let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
            let boundary = (prev.is_lowercase() && c.is_uppercase())
                || (prev.is_uppercase() && c.is_uppercase() && next_lower)
                || (prev.is_alphabetic() && c.is_numeric())
                || (prev.is_numeric() && c.is_alphabetic());
            if boundary && !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
        }
        cur.extend(c.to_lowercase());
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    // Rig prefixes that carry no meaning ("Bip01", "DEF-", "ORG-").
    if out.len() > 1 && matches!(out[0].as_str(), "bip" | "biped" | "def" | "org" | "mch") {
        out.remove(0);
        while out.first().is_some_and(|w| w.chars().all(|c| c.is_ascii_digit())) {
            out.remove(0);
        }
    }
    out
}

fn part_class(part: &str, side: Side) -> Class {
    match part {
        "hips" | "pelvis" | "hip" if side == Side::Center => Class::Hips,
        "root" | "" => Class::Unknown,
        "spine" | "chest" | "upperchest" | "lowerback" | "upperback" | "back" | "torso"
        | "abdomen" | "abdomenupper" | "abdomenlower" | "waist" | "thorax" | "lowerspine"
        | "upperspine" | "midspine" => Class::Torso,
        "neck" | "lowerneck" | "upperneck" | "necklower" | "neckupper" => Class::Neck,
        "head" | "skull" => Class::Head,
        "hipjoint" | "hipbone" => Class::HipJoint,
        "collar" | "clavicle" | "clav" | "collarbone" => Class::Collar,
        "shoulder" => Class::Shoulder,
        "arm" | "uparm" | "upperarm" | "humerus" | "armupper" => Class::UpperArm,
        "forearm" | "lowerarm" | "loarm" | "elbow" | "radius" | "armlower" => Class::LowerArm,
        "hand" | "wrist" | "palm" => Class::Hand,
        "upleg" | "upperleg" | "thigh" | "femur" | "hip" | "legupper" => Class::UpperLeg,
        "leg" | "lowerleg" | "loleg" | "knee" | "shin" | "calf" | "tibia" | "leglower" => {
            Class::LowerLeg
        }
        "foot" | "ankle" => Class::Foot,
        "toe" | "toes" | "toebase" | "ball" | "toebase1" => Class::Toes,
        _ => Class::Unknown,
    }
}

const IGNORE_WORDS: [&str; 16] = [
    "thumb",
    "index",
    "middle",
    "ring",
    "pinky",
    "pinkie",
    "little",
    "finger",
    "fingers",
    "carpal",
    "metacarpal",
    "twist",
    "roll",
    "end",
    "nub",
    "tip",
];

/// Classifies a name: its side from markers, its role from the remaining words.
fn classify(name: &str) -> (Option<Side>, Class) {
    let mut ws = words(name);
    let mut side = None;
    let mut rest = Vec::new();
    for w in ws.drain(..) {
        match w.as_str() {
            "left" | "l" | "lft" => side = Some(Side::Left),
            "right" | "r" | "rt" | "rgt" => side = Some(Side::Right),
            _ => rest.push(w),
        }
    }
    if rest.iter().any(|w| IGNORE_WORDS.iter().any(|i| w.starts_with(i))) {
        return (side, Class::Ignore);
    }
    // Digits carry no role ("Spine1", "Toe0").
    let part: String = rest
        .iter()
        .filter(|w| !w.chars().all(|c| c.is_ascii_digit()))
        .map(String::as_str)
        .collect();
    let mut class = part_class(&part, side.unwrap_or(Side::Center));
    // Glued prefixes: "lhand", "rthumb", "leftarm", "rightupleg".
    if class == Class::Unknown && side.is_none() {
        for (prefix, s) in
            [("left", Side::Left), ("right", Side::Right), ("l", Side::Left), ("r", Side::Right)]
        {
            if let Some(p) = part.strip_prefix(prefix) {
                let c = part_class(p, s);
                if c != Class::Unknown
                    && !matches!(c, Class::Hips | Class::Torso | Class::Neck | Class::Head)
                {
                    side = Some(s);
                    class = c;
                    break;
                }
                if IGNORE_WORDS.iter().any(|i| p.starts_with(i)) {
                    return (Some(s), Class::Ignore);
                }
            }
        }
    }
    (side, class)
}

/// The heuristic result: a joint per segment, and for each unmapped one why not.
struct Guess {
    joints: [Option<usize>; SEGMENT_COUNT],
    reasons: [Option<String>; SEGMENT_COUNT],
    /// The segments whose own joint is missing (others may be missing only as a consequence).
    primary: [bool; SEGMENT_COUNT],
}

struct Skeleton<'a> {
    clip: &'a Clip,
    children: Vec<Vec<usize>>,
    side: Vec<Side>,
    class: Vec<Class>,
    rest: Vec<nalgebra::Vector3<f64>>,
    /// Longest path (in joints) from each joint down to a leaf, for choosing main chains.
    height: Vec<usize>,
}

impl<'a> Skeleton<'a> {
    fn new(clip: &'a Clip) -> Skeleton<'a> {
        let n = clip.joints.len();
        let mut children = vec![Vec::new(); n];
        for (i, j) in clip.joints.iter().enumerate() {
            if let Some(p) = j.parent {
                children[p].push(i);
            }
        }
        let rest = clip.rest_positions();
        let mut height = vec![1usize; n];
        for i in (0..n).rev() {
            if let Some(p) = clip.joints[i].parent {
                height[p] = height[p].max(height[i] + 1);
            }
        }
        let named: Vec<(Option<Side>, Class)> =
            clip.joints.iter().map(|j| classify(&j.name)).collect();
        // Hips first, so that unnamed sides can be judged relative to it.
        let hips = named
            .iter()
            .enumerate()
            .filter(|(_, (s, c))| *c == Class::Hips && s.is_none())
            .map(|(i, _)| i)
            .min_by_key(|&i| depth(clip, i))
            .unwrap_or(0);
        let (lo, hi) = rest
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.y), hi.max(p.y)));
        let tol = 0.03 * (hi - lo).max(1e-9);
        let hx = rest.get(hips).map_or(0.0, |p| p.x);
        let side = named
            .iter()
            .enumerate()
            .map(|(i, (s, _))| match s {
                Some(s) => *s,
                None if rest[i].x > hx + tol => Side::Left,
                None if rest[i].x < hx - tol => Side::Right,
                None => Side::Center,
            })
            .collect();
        let class = named.iter().map(|(_, c)| *c).collect();
        Skeleton { clip, children, side, class, rest, height }
    }

    fn parent(&self, j: usize) -> Option<usize> {
        self.clip.joints[j].parent
    }

    fn is_ancestor(&self, a: usize, mut j: usize) -> bool {
        while let Some(p) = self.parent(j) {
            if p == a {
                return true;
            }
            j = p;
        }
        false
    }

    /// Path from `from` down to `to` inclusive (`to` must be a descendant or `from` itself).
    fn path(&self, from: usize, to: usize) -> Vec<usize> {
        let mut p = vec![to];
        let mut j = to;
        while j != from {
            match self.parent(j) {
                Some(q) => {
                    p.push(q);
                    j = q;
                }
                None => break,
            }
        }
        p.reverse();
        p
    }

    fn bone_len(&self, a: usize, b: usize) -> f64 {
        (self.rest[b] - self.rest[a]).norm()
    }

    /// Follows the main chain down from `j`: at each joint, the child that leads to a joint of
    /// class `goal` if any, else the tallest child that is not a finger/twist/end helper.
    fn main_chain(&self, j: usize, goal: &[Class]) -> Vec<usize> {
        let mut chain = vec![j];
        let mut cur = j;
        loop {
            let kids: Vec<usize> = self.children[cur]
                .iter()
                .copied()
                .filter(|&c| self.class[c] != Class::Ignore)
                .collect();
            let leads = |c: usize| {
                (0..self.clip.joints.len())
                    .any(|d| goal.contains(&self.class[d]) && (d == c || self.is_ancestor(c, d)))
            };
            let next =
                kids.iter().copied().find(|&c| leads(c)).or_else(|| {
                    kids.iter().copied().max_by_key(|&c| (self.height[c], usize::MAX - c))
                });
            match next {
                Some(n) => {
                    chain.push(n);
                    cur = n;
                }
                None => return chain,
            }
        }
    }
}

fn depth(clip: &Clip, mut j: usize) -> usize {
    let mut d = 0;
    while let Some(p) = clip.joints[j].parent {
        d += 1;
        j = p;
    }
    d
}

/// Limb roles found along one chain.
#[derive(Default)]
struct Limb {
    base: Option<usize>,
    upper: Option<usize>,
    lower: Option<usize>,
    end: Option<usize>,
    tip: Option<usize>,
    /// Why the first missing required role is missing.
    reason: Option<String>,
    /// That role.
    failed: Option<Role>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Upper,
    Lower,
    End,
}

impl Limb {
    fn fail(role: Role, reason: String) -> Limb {
        Limb { reason: Some(reason), failed: Some(role), ..Limb::default() }
    }
}

const ARM_CLASSES: [Class; 5] =
    [Class::Collar, Class::Shoulder, Class::UpperArm, Class::LowerArm, Class::Hand];
const LEG_CLASSES: [Class; 5] =
    [Class::HipJoint, Class::UpperLeg, Class::LowerLeg, Class::Foot, Class::Toes];

fn heuristic(clip: &Clip) -> Guess {
    let sk = Skeleton::new(clip);
    let n = clip.joints.len();
    let mut g = Guess {
        joints: [None; SEGMENT_COUNT],
        reasons: Default::default(),
        primary: [false; SEGMENT_COUNT],
    };
    let name = |j: usize| format!("\"{}\"", clip.joints[j].name);

    let hips = (0..n)
        .filter(|&i| sk.class[i] == Class::Hips && sk.side[i] == Side::Center)
        .min_by_key(|&i| depth(clip, i))
        .unwrap_or(0);
    g.joints[Hips.index()] = Some(hips);

    // Limb roots: side joints whose parent is central, below the hips.
    let roots: Vec<usize> = (0..n)
        .filter(|&i| {
            sk.side[i] != Side::Center
                && sk.class[i] != Class::Ignore
                && clip.joints[i].parent.is_some_and(|p| sk.side[p] == Side::Center)
                && (i == hips || sk.is_ancestor(hips, i))
        })
        .collect();
    let score = |r: usize, classes: &[Class]| {
        (0..n)
            .filter(|&d| (d == r || sk.is_ancestor(r, d)) && classes.contains(&sk.class[d]))
            .count()
    };

    let mut arm_parent = [None; 2];
    for (si, side) in [Side::Left, Side::Right].into_iter().enumerate() {
        let segs = |s: Segment| if si == 0 { s } else { s.mirrored() };
        let mine: Vec<usize> = roots.iter().copied().filter(|&r| sk.side[r] == side).collect();
        // Legs: the root with most leg-named joints, else one hanging off the hips.
        let leg_root = mine
            .iter()
            .copied()
            .filter(|&r| score(r, &LEG_CLASSES) > 0)
            .max_by_key(|&r| score(r, &LEG_CLASSES))
            .or_else(|| {
                mine.iter()
                    .copied()
                    .filter(|&r| score(r, &ARM_CLASSES) == 0 && clip.joints[r].parent == Some(hips))
                    .max_by_key(|&r| sk.height[r])
            });
        let arm_root = mine
            .iter()
            .copied()
            .filter(|&r| Some(r) != leg_root && score(r, &ARM_CLASSES) > 0)
            .max_by_key(|&r| score(r, &ARM_CLASSES))
            .or_else(|| {
                mine.iter()
                    .copied()
                    .filter(|&r| {
                        Some(r) != leg_root
                            && score(r, &LEG_CLASSES) == 0
                            && clip.joints[r].parent != Some(hips)
                            && clip.joints[r]
                                .parent
                                .is_some_and(|p| !matches!(sk.class[p], Class::Head | Class::Neck))
                    })
                    .max_by_key(|&r| sk.height[r])
            });
        let side_name = if si == 0 { "left" } else { "right" };
        let arm = match arm_root {
            Some(r) => {
                arm_parent[si] = clip.joints[r].parent;
                arm_roles(&sk, &sk.main_chain(r, &[Class::Hand]), &name)
            }
            None => Limb::fail(
                Role::End,
                format!("no {side_name} arm chain (no {side_name}-side joints above the hips)"),
            ),
        };
        let leg = match leg_root {
            Some(r) => leg_roles(&sk, &sk.main_chain(r, &[Class::Foot]), &name),
            None => Limb::fail(
                Role::End,
                format!("no {side_name} leg chain (no {side_name}-side joints under the hips)"),
            ),
        };
        for (limb, roles) in [
            (&arm, [LeftShoulder, LeftUpperArm, LeftLowerArm, LeftHand]),
            (&leg, [LeftUpperLeg, LeftLowerLeg, LeftFoot, LeftToes]),
        ] {
            let (values, role_of) = if roles[0] == LeftShoulder {
                (
                    [limb.base, limb.upper, limb.lower, limb.end],
                    [None, Some(Role::Upper), Some(Role::Lower), Some(Role::End)],
                )
            } else {
                (
                    [limb.upper, limb.lower, limb.end, limb.tip],
                    [Some(Role::Upper), Some(Role::Lower), Some(Role::End), None],
                )
            };
            for ((s, v), role) in roles.into_iter().zip(values).zip(role_of) {
                let k = segs(s).index();
                g.joints[k] = v;
                if v.is_none() {
                    g.reasons[k] = limb.reason.clone();
                    g.primary[k] = role.is_some() && role == limb.failed;
                }
            }
        }
    }

    // The central chain: hips → … → head.
    let head = (0..n)
        .filter(|&i| {
            sk.class[i] == Class::Head && sk.side[i] == Side::Center && sk.is_ancestor(hips, i)
        })
        .min_by_key(|&i| depth(clip, i))
        .or_else(|| {
            // Structure: the highest central joint of the rest pose (the head tops the body in
            // T-, A- and I-poses alike).
            (0..n)
                .filter(|&i| sk.side[i] == Side::Center && sk.class[i] != Class::Ignore)
                .filter(|&i| sk.is_ancestor(hips, i))
                .max_by(|&a, &b| sk.rest[a].y.total_cmp(&sk.rest[b].y))
        });
    let Some(head) = head else {
        g.reasons[Head.index()] = Some("no head joint (no central chain above the hips)".into());
        g.primary[Head.index()] = true;
        for s in [Spine, Chest, Neck] {
            g.reasons[s.index()] = g.reasons[Head.index()].clone();
        }
        return g;
    };
    g.joints[Head.index()] = Some(head);
    let s: Vec<usize> = {
        let p = sk.path(hips, head);
        p[1..p.len() - 1].to_vec()
    };
    // The arms' branch point splits the torso from the neck: the nearest joint of the central
    // chain above each arm root.
    let branch = arm_parent
        .iter()
        .flatten()
        .filter_map(|&p| {
            let mut j = Some(p);
            while let Some(k) = j {
                if let Some(i) = s.iter().position(|&x| x == k) {
                    return Some(i);
                }
                j = sk.parent(k);
            }
            None
        })
        .max();
    let neck_i = s
        .iter()
        .enumerate()
        .filter(|&(i, &j)| sk.class[j] == Class::Neck && branch.is_none_or_le(i))
        .map(|(i, _)| i)
        .next_back()
        .or_else(|| {
            let last = s.len().checked_sub(1)?;
            (branch.is_none_or_lt(last) && (branch.is_some() || last > 0)).then_some(last)
        });
    match neck_i {
        Some(i) => g.joints[Neck.index()] = Some(s[i]),
        None => {
            g.primary[Neck.index()] = true;
            g.reasons[Neck.index()] =
                Some(format!("no joint between the arms' branch point and the head {}", name(head)))
        }
    }
    let torso_end = branch.map(|b| b + 1).or(neck_i).unwrap_or(s.len());
    let torso: Vec<usize> = s[..torso_end.min(s.len())]
        .iter()
        .copied()
        .filter(|&j| sk.class[j] != Class::Neck)
        .collect();
    match torso.len() {
        0 => {
            let why = format!("no joints between the hips {} and the neck/arms", name(hips));
            g.reasons[Spine.index()] = Some(why.clone());
            g.reasons[Chest.index()] = Some(why);
            g.primary[Spine.index()] = true;
        }
        1 => {
            g.joints[Spine.index()] = Some(torso[0]);
            g.primary[Chest.index()] = true;
            g.reasons[Chest.index()] = Some(format!(
                "only one torso joint ({}) between the hips and the neck/arms",
                name(torso[0])
            ));
        }
        2 => {
            g.joints[Spine.index()] = Some(torso[0]);
            g.joints[Chest.index()] = Some(torso[1]);
        }
        k => {
            g.joints[Spine.index()] = Some(torso[0]);
            g.joints[Chest.index()] = Some(torso[k - 2]);
            g.joints[UpperChest.index()] = Some(torso[k - 1]);
        }
    }
    g
}

trait NoneOr {
    /// `None`, or `Some(b)` with `b < i`.
    fn is_none_or_lt(&self, i: usize) -> bool;
    /// `None`, or `Some(b)` with `b <= i`.
    fn is_none_or_le(&self, i: usize) -> bool;
}

impl NoneOr for Option<usize> {
    fn is_none_or_lt(&self, i: usize) -> bool {
        !matches!(self, Some(b) if *b >= i)
    }
    fn is_none_or_le(&self, i: usize) -> bool {
        !matches!(self, Some(b) if *b > i)
    }
}

/// What each role of a limb is called, for one kind of limb.
struct LimbKind {
    what: &'static str,
    /// Classes that may be the optional base (clavicle); empty for legs.
    base: &'static [Class],
    upper: Class,
    lower: Class,
    end: Class,
    /// The optional joint after the end (toes); `None` for arms.
    tip: Option<Class>,
    /// Names of the upper, lower and end roles, for messages.
    words: [&'static str; 3],
}

const ARM: LimbKind = LimbKind {
    what: "arm",
    base: &[Class::Collar],
    upper: Class::UpperArm,
    lower: Class::LowerArm,
    end: Class::Hand,
    tip: None,
    words: ["upper-arm", "forearm/elbow", "hand or wrist"],
};

const LEG: LimbKind = LimbKind {
    what: "leg",
    base: &[],
    upper: Class::UpperLeg,
    lower: Class::LowerLeg,
    end: Class::Foot,
    tip: Some(Class::Toes),
    words: ["thigh", "shin/knee", "foot or ankle"],
};

/// Roles along an arm chain from its first side joint outward: base = shoulder (clavicle),
/// upper arm, lower arm, end = hand.
fn arm_roles(sk: &Skeleton, chain: &[usize], name: &dyn Fn(usize) -> String) -> Limb {
    let mut cls: Vec<Class> = chain.iter().map(|&j| sk.class[j]).collect();
    // An ambiguous "Shoulder" is decided by its neighbours in the chain: MotionBuilder's
    // LeftShoulder → LeftArm is the clavicle, 3dsMax's LeftCollar → LeftShoulder → LeftElbow
    // and plain LeftShoulder → LeftElbow → LeftWrist make it the upper arm.
    let hand_at = cls.iter().position(|&c| c == Class::Hand);
    for i in 0..cls.len() {
        if cls[i] == Class::Shoulder {
            let next = cls.get(i + 1).copied();
            let prev = i.checked_sub(1).map(|k| cls[k]);
            cls[i] = if next == Some(Class::LowerArm) || prev == Some(Class::Collar) {
                Class::UpperArm
            } else if next == Some(Class::UpperArm) {
                Class::Collar
            } else if hand_at == Some(i + 2) {
                // shoulder, an unnamed elbow, hand
                Class::UpperArm
            } else {
                Class::Collar
            };
        }
    }
    limb_roles(sk, chain, &cls, &ARM, name)
}

/// Roles along a leg chain: upper leg, lower leg, end = foot, tip = toes.
fn leg_roles(sk: &Skeleton, chain: &[usize], name: &dyn Fn(usize) -> String) -> Limb {
    let cls: Vec<Class> = chain.iter().map(|&j| sk.class[j]).collect();
    limb_roles(sk, chain, &cls, &LEG, name)
}

/// Reads the roles along a chain: named joints where the names say, otherwise the unnamed
/// neighbour in the hierarchy (the joint above the hand is the forearm, and so on). A joint
/// named as something else never fills a role, so `LeftArm → LeftHand` has no forearm.
fn limb_roles(
    sk: &Skeleton,
    chain: &[usize],
    cls: &[Class],
    kind: &LimbKind,
    name: &dyn Fn(usize) -> String,
) -> Limb {
    if cls.iter().all(|&c| c == Class::Unknown) {
        return structural(sk, chain, kind.what, kind.tip.is_none());
    }
    let n = cls.len();
    let unnamed = |i: &usize| cls[*i] == Class::Unknown;
    let end = cls.iter().position(|&c| c == kind.end).or_else(|| {
        let l = cls.iter().rposition(|&c| c == kind.lower)?;
        Some(l + 1).filter(|i| *i < n && unnamed(i))
    });
    let limit = end.unwrap_or(n);
    let lower = cls[..limit]
        .iter()
        .rposition(|&c| c == kind.lower)
        .or_else(|| end.and_then(|e| e.checked_sub(1)).filter(unnamed));
    let upper = lower.and_then(|l| {
        cls[..l].iter().rposition(|&c| c == kind.upper).or_else(|| l.checked_sub(1).filter(unnamed))
    });
    let base = upper.and_then(|u| {
        if kind.base.is_empty() {
            return None;
        }
        cls[..u]
            .iter()
            .rposition(|c| kind.base.contains(c))
            .or_else(|| u.checked_sub(1).filter(unnamed))
    });
    let tip = match (end, kind.tip) {
        (Some(e), Some(t)) => cls[e + 1..]
            .iter()
            .position(|&c| c == t)
            .map(|i| i + e + 1)
            .or_else(|| Some(e + 1).filter(|i| *i < n && unnamed(i))),
        _ => None,
    };
    let mut limb = Limb {
        base: base.map(|i| chain[i]),
        upper: upper.map(|i| chain[i]),
        lower: lower.map(|i| chain[i]),
        end: end.map(|i| chain[i]),
        tip: tip.map(|i| chain[i]),
        reason: None,
        failed: None,
    };
    let [w_upper, w_lower, w_end] = kind.words;
    if end.is_none() {
        limb.failed = Some(Role::End);
        limb.reason = Some(format!(
            "the {} chain {} has no {w_end} joint",
            kind.what,
            chain.iter().map(|&j| name(j)).collect::<Vec<_>>().join(" → ")
        ));
    } else if let (Some(e), None) = (end, lower) {
        limb.failed = Some(Role::Lower);
        limb.reason = Some(format!("no {w_lower} joint above {}", name(chain[e])));
    } else if let (Some(l), None) = (lower, upper) {
        limb.failed = Some(Role::Upper);
        limb.reason = Some(format!("no {w_upper} joint above {}", name(chain[l])));
    }
    limb
}

/// A chain with no recognisable names: the two longest consecutive bones are the upper and
/// lower limb, the joint after them the hand/foot, and the joints around them the optional
/// clavicle or toes.
fn structural(sk: &Skeleton, chain: &[usize], what: &str, arm: bool) -> Limb {
    let mut limb = Limb::default();
    if chain.len() < 3 {
        return Limb::fail(
            Role::End,
            format!(
                "the {what} chain starting at \"{}\" has {} joint(s) and no recognisable names",
                sk.clip.joints[chain[0]].name,
                chain.len()
            ),
        );
    }
    let best = (0..chain.len() - 2)
        .max_by(|&a, &b| {
            let len = |i: usize| {
                sk.bone_len(chain[i], chain[i + 1]) + sk.bone_len(chain[i + 1], chain[i + 2])
            };
            len(a).total_cmp(&len(b))
        })
        .unwrap_or(0);
    limb.upper = Some(chain[best]);
    limb.lower = Some(chain[best + 1]);
    limb.end = Some(chain[best + 2]);
    if arm {
        limb.base = best.checked_sub(1).map(|b| chain[b]);
    } else {
        limb.tip = chain.get(best + 3).copied();
    }
    limb
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::bvh::{Channel, Joint};
    use crate::motion::procedural;
    use nalgebra::Vector3;

    type Spec = Vec<(String, String, [f64; 3])>;

    /// Adds `part` and its mirror image (x negated, names through `mirror`).
    fn both(spec: &mut Spec, part: &[(&str, &str, [f64; 3])], mirror: &dyn Fn(&str) -> String) {
        for (n, p, o) in part {
            spec.push((n.to_string(), p.to_string(), *o));
        }
        for (n, p, [x, y, z]) in part {
            let parent = if spec.iter().any(|(m, _, _)| *m == mirror(p)) {
                mirror(p)
            } else {
                p.to_string()
            };
            spec.push((mirror(n), parent, [-x, *y, *z]));
        }
    }

    fn one(spec: &mut Spec, part: &[(&str, &str, [f64; 3])]) {
        for (n, p, o) in part {
            spec.push((n.to_string(), p.to_string(), *o));
        }
    }

    /// A one-frame clip with the given skeleton (parent "" for the root), parents first.
    fn clip(spec: &Spec) -> Clip {
        let joints: Vec<Joint> = spec
            .iter()
            .map(|(n, p, o)| Joint {
                name: n.clone(),
                parent: spec.iter().position(|(m, _, _)| m == p),
                offset: Vector3::from(*o),
                channels: vec![Channel::Zrotation, Channel::Xrotation, Channel::Yrotation],
                end_site: None,
            })
            .collect();
        let n = joints.len() * 3;
        Clip::new(joints, 1.0 / 120.0, 1, vec![0.0; n]).unwrap()
    }

    fn assert_map(clip: &Clip, map: &SegmentMap, want: &[(Segment, &str)]) {
        for (s, name) in want {
            assert_eq!(clip.joints[map.joint(*s)].name, *name, "segment {s}");
        }
    }

    fn mixamo(with_left_hand: bool) -> Spec {
        let mut s = Spec::new();
        one(
            &mut s,
            &[
                ("mixamorig:Hips", "", [0.0, 100.0, 0.0]),
                ("mixamorig:Spine", "mixamorig:Hips", [0.0, 10.0, 0.0]),
                ("mixamorig:Spine1", "mixamorig:Spine", [0.0, 12.0, 0.0]),
                ("mixamorig:Spine2", "mixamorig:Spine1", [0.0, 12.0, 0.0]),
                ("mixamorig:Neck", "mixamorig:Spine2", [0.0, 15.0, 0.0]),
                ("mixamorig:Head", "mixamorig:Neck", [0.0, 10.0, 0.0]),
                ("mixamorig:HeadTop_End", "mixamorig:Head", [0.0, 18.0, 0.0]),
            ],
        );
        let lr = |n: &str| n.replace("Left", "Right");
        both(
            &mut s,
            &[
                ("mixamorig:LeftShoulder", "mixamorig:Spine2", [6.0, 10.0, 0.0]),
                ("mixamorig:LeftArm", "mixamorig:LeftShoulder", [12.0, 0.0, 0.0]),
                ("mixamorig:LeftForeArm", "mixamorig:LeftArm", [28.0, 0.0, 0.0]),
                ("mixamorig:LeftUpLeg", "mixamorig:Hips", [9.0, -7.0, 0.0]),
                ("mixamorig:LeftLeg", "mixamorig:LeftUpLeg", [0.0, -43.0, 0.0]),
                ("mixamorig:LeftFoot", "mixamorig:LeftLeg", [0.0, -41.0, 0.0]),
                ("mixamorig:LeftToeBase", "mixamorig:LeftFoot", [0.0, -5.0, 13.0]),
                ("mixamorig:LeftToe_End", "mixamorig:LeftToeBase", [0.0, 0.0, 6.0]),
            ],
            &lr,
        );
        let hand = [
            ("mixamorig:LeftHand", "mixamorig:LeftForeArm", [26.0, 0.0, 0.0]),
            ("mixamorig:LeftHandThumb1", "mixamorig:LeftHand", [2.0, 0.0, 2.0]),
            ("mixamorig:LeftHandIndex1", "mixamorig:LeftHand", [4.0, 0.0, 0.0]),
            ("mixamorig:LeftHandIndex2", "mixamorig:LeftHandIndex1", [3.0, 0.0, 0.0]),
            ("mixamorig:LeftHandIndex3", "mixamorig:LeftHandIndex2", [3.0, 0.0, 0.0]),
        ];
        if with_left_hand {
            both(&mut s, &hand, &lr);
        } else {
            let right: Vec<(String, String, [f64; 3])> =
                hand.iter().map(|(n, p, [x, y, z])| (lr(n), lr(p), [-x, *y, *z])).collect();
            s.extend(right);
        }
        s
    }

    #[test]
    fn names_parents_and_serde() {
        for (i, s) in Segment::ALL.into_iter().enumerate() {
            assert_eq!(s.index(), i);
            assert_eq!(Segment::from_name(s.name()), Some(s));
            let json = serde_json::to_string(&s).unwrap();
            assert_eq!(json, format!("\"{}\"", s.name()));
            assert_eq!(serde_json::from_str::<Segment>(&json).unwrap(), s);
            // Every chain of parents reaches the hips, and parents come first in ALL.
            if let Some(p) = s.parent() {
                assert!(p.index() < i, "{s}");
            }
            assert_eq!(s.mirrored().mirrored(), s);
        }
        assert_eq!(Segment::from_name("LeftHand"), None);
        assert!(serde_json::from_str::<Segment>("\"left_paw\"").is_err());
        assert_eq!(LeftUpperArm.mirrored(), RightUpperArm);
        assert_eq!(Head.mirrored(), Head);
        assert_eq!(LeftShoulder.parent(), Some(UpperChest));
        assert_eq!(RightToes.parent(), Some(RightFoot));
        let optional: Vec<_> = Segment::ALL.into_iter().filter(|s| !s.is_required()).collect();
        assert_eq!(optional, [UpperChest, LeftShoulder, LeftToes, RightShoulder, RightToes]);
    }

    #[test]
    fn word_splitting_and_classes() {
        assert_eq!(words("mixamorig:LeftUpLeg"), ["left", "up", "leg"]);
        assert_eq!(words("LHipJoint"), ["l", "hip", "joint"]);
        assert_eq!(words("Bip01 L Thigh"), ["l", "thigh"]);
        assert_eq!(words("thigh.L"), ["thigh", "l"]);
        assert_eq!(words("Spine1"), ["spine", "1"]);
        assert_eq!(classify("lhand"), (Some(Side::Left), Class::Hand));
        assert_eq!(classify("rhand"), (Some(Side::Right), Class::Hand));
        assert_eq!(classify("lowerback"), (None, Class::Torso));
        assert_eq!(classify("LeftHip"), (Some(Side::Left), Class::UpperLeg));
        assert_eq!(classify("Hips"), (None, Class::Hips));
        assert_eq!(classify("LThumb"), (Some(Side::Left), Class::Ignore));
        assert_eq!(classify("upperarm_twist_01_l"), (Some(Side::Left), Class::Ignore));
        assert_eq!(classify("L_UpperArm"), (Some(Side::Left), Class::UpperArm));
        assert_eq!(classify("left_forearm"), (Some(Side::Left), Class::LowerArm));
        assert_eq!(classify("Shin.R"), (Some(Side::Right), Class::LowerLeg));
        assert_eq!(classify("RIGHTCALF"), (Some(Side::Right), Class::LowerLeg));
        assert_eq!(classify("Clavicle_L"), (Some(Side::Left), Class::Collar));
        assert_eq!(classify("Pelvis"), (None, Class::Hips));
        assert_eq!(classify("mixamorig:HeadTop_End"), (None, Class::Ignore));
    }

    #[test]
    fn mixamo_names_map() {
        let c = clip(&mixamo(true));
        let m = SegmentMap::for_clip(&c, &BTreeMap::new()).unwrap();
        assert_map(
            &c,
            &m,
            &[
                (Hips, "mixamorig:Hips"),
                (Spine, "mixamorig:Spine"),
                (Chest, "mixamorig:Spine1"),
                (UpperChest, "mixamorig:Spine2"),
                (Neck, "mixamorig:Neck"),
                (Head, "mixamorig:Head"),
                (LeftShoulder, "mixamorig:LeftShoulder"),
                (LeftUpperArm, "mixamorig:LeftArm"),
                (LeftLowerArm, "mixamorig:LeftForeArm"),
                (LeftHand, "mixamorig:LeftHand"),
                (RightShoulder, "mixamorig:RightShoulder"),
                (RightUpperArm, "mixamorig:RightArm"),
                (RightLowerArm, "mixamorig:RightForeArm"),
                (RightHand, "mixamorig:RightHand"),
                (LeftUpperLeg, "mixamorig:LeftUpLeg"),
                (LeftLowerLeg, "mixamorig:LeftLeg"),
                (LeftFoot, "mixamorig:LeftFoot"),
                (LeftToes, "mixamorig:LeftToeBase"),
                (RightUpperLeg, "mixamorig:RightUpLeg"),
                (RightToes, "mixamorig:RightToeBase"),
            ],
        );
        assert!(m.fallbacks().is_empty());
        assert_eq!(m.source(LeftHand), MapSource::Heuristic);
        assert_eq!(m.resolve("left_hand"), c.joint_index("mixamorig:LeftHand"));
        assert_eq!(
            m.resolve("mixamorig:LeftHandIndex2"),
            c.joint_index("mixamorig:LeftHandIndex2")
        );
        assert_eq!(m.resolve("left_paw"), None);
    }

    #[test]
    fn shoulder_elbow_wrist_names_map_with_shoulder_as_upper_arm() {
        let mut s = Spec::new();
        one(
            &mut s,
            &[
                ("Hips", "", [0.0, 1.0, 0.0]),
                ("Spine", "Hips", [0.0, 0.15, 0.0]),
                ("Chest", "Spine", [0.0, 0.2, 0.0]),
                ("Neck", "Chest", [0.0, 0.15, 0.0]),
                ("Head", "Neck", [0.0, 0.1, 0.0]),
            ],
        );
        both(
            &mut s,
            &[
                ("LeftShoulder", "Chest", [0.18, 0.12, 0.0]),
                ("LeftElbow", "LeftShoulder", [0.0, -0.29, 0.0]),
                ("LeftWrist", "LeftElbow", [0.0, -0.26, 0.0]),
                ("LeftHip", "Hips", [0.09, -0.05, 0.0]),
                ("LeftKnee", "LeftHip", [0.0, -0.43, 0.0]),
                ("LeftAnkle", "LeftKnee", [0.0, -0.42, 0.0]),
                ("LeftToe", "LeftAnkle", [0.0, -0.05, 0.13]),
            ],
            &|n| n.replace("Left", "Right"),
        );
        let c = clip(&s);
        let m = SegmentMap::for_clip(&c, &BTreeMap::new()).unwrap();
        assert_map(
            &c,
            &m,
            &[
                (Spine, "Spine"),
                (Chest, "Chest"),
                (Neck, "Neck"),
                (LeftUpperArm, "LeftShoulder"),
                (LeftLowerArm, "LeftElbow"),
                (LeftHand, "LeftWrist"),
                (RightUpperArm, "RightShoulder"),
                (RightHand, "RightWrist"),
                (LeftUpperLeg, "LeftHip"),
                (LeftLowerLeg, "LeftKnee"),
                (LeftFoot, "LeftAnkle"),
                (LeftToes, "LeftToe"),
            ],
        );
        // No collar and no third torso joint: the optional segments fall back and say so.
        assert_eq!(
            m.fallbacks(),
            [(UpperChest, Chest), (LeftShoulder, Chest), (RightShoulder, Chest)]
        );
        assert_eq!(m.joint(LeftShoulder), m.joint(Chest));
        assert_eq!(m.source(LeftShoulder), MapSource::Fallback);
        assert!(
            m.fallback_notes()[1].contains("left_shoulder")
                && m.fallback_notes()[1].contains("\"Chest\"")
        );
    }

    #[test]
    fn other_schemes_map() {
        // Unreal mannequin: root above pelvis, suffix _l/_r, twist helpers, ball = toes.
        let mut s = Spec::new();
        one(
            &mut s,
            &[
                ("root", "", [0.0, 0.0, 0.0]),
                ("pelvis", "root", [0.0, 1.0, 0.0]),
                ("spine_01", "pelvis", [0.0, 0.1, 0.0]),
                ("spine_02", "spine_01", [0.0, 0.15, 0.0]),
                ("spine_03", "spine_02", [0.0, 0.15, 0.0]),
                ("neck_01", "spine_03", [0.0, 0.15, 0.0]),
                ("head", "neck_01", [0.0, 0.1, 0.0]),
            ],
        );
        let m_lr = |n: &str| n.strip_suffix("_l").map_or(n.to_string(), |b| format!("{b}_r"));
        both(
            &mut s,
            &[
                ("clavicle_l", "spine_03", [0.03, 0.1, 0.0]),
                ("upperarm_l", "clavicle_l", [0.15, 0.0, 0.0]),
                ("upperarm_twist_01_l", "upperarm_l", [0.1, 0.0, 0.0]),
                ("lowerarm_l", "upperarm_l", [0.29, 0.0, 0.0]),
                ("lowerarm_twist_01_l", "lowerarm_l", [0.1, 0.0, 0.0]),
                ("hand_l", "lowerarm_l", [0.26, 0.0, 0.0]),
                ("index_01_l", "hand_l", [0.05, 0.0, 0.0]),
                ("thigh_l", "pelvis", [0.09, -0.05, 0.0]),
                ("thigh_twist_01_l", "thigh_l", [0.0, -0.2, 0.0]),
                ("calf_l", "thigh_l", [0.0, -0.43, 0.0]),
                ("foot_l", "calf_l", [0.0, -0.42, 0.0]),
                ("ball_l", "foot_l", [0.0, -0.05, 0.13]),
            ],
            &m_lr,
        );
        let c = clip(&s);
        let m = SegmentMap::for_clip(&c, &BTreeMap::new()).unwrap();
        assert_map(
            &c,
            &m,
            &[
                (Hips, "pelvis"),
                (Spine, "spine_01"),
                (Chest, "spine_02"),
                (UpperChest, "spine_03"),
                (Neck, "neck_01"),
                (Head, "head"),
                (LeftShoulder, "clavicle_l"),
                (LeftUpperArm, "upperarm_l"),
                (LeftLowerArm, "lowerarm_l"),
                (LeftHand, "hand_l"),
                (RightHand, "hand_r"),
                (LeftUpperLeg, "thigh_l"),
                (LeftLowerLeg, "calf_l"),
                (LeftFoot, "foot_l"),
                (LeftToes, "ball_l"),
                (RightToes, "ball_r"),
            ],
        );

        // 3ds Max Biped: legs hang off the spine, arms off the neck, "L"/"R" words.
        let mut s = Spec::new();
        one(
            &mut s,
            &[
                ("Bip01", "", [0.0, 1.0, 0.0]),
                ("Bip01 Pelvis", "Bip01", [0.0, 0.0, 0.0]),
                ("Bip01 Spine", "Bip01 Pelvis", [0.0, 0.1, 0.0]),
                ("Bip01 Spine1", "Bip01 Spine", [0.0, 0.15, 0.0]),
                ("Bip01 Spine2", "Bip01 Spine1", [0.0, 0.15, 0.0]),
                ("Bip01 Neck", "Bip01 Spine2", [0.0, 0.15, 0.0]),
                ("Bip01 Head", "Bip01 Neck", [0.0, 0.1, 0.0]),
            ],
        );
        both(
            &mut s,
            &[
                ("Bip01 L Clavicle", "Bip01 Neck", [0.03, 0.0, 0.0]),
                ("Bip01 L UpperArm", "Bip01 L Clavicle", [0.15, 0.0, 0.0]),
                ("Bip01 L Forearm", "Bip01 L UpperArm", [0.29, 0.0, 0.0]),
                ("Bip01 L Hand", "Bip01 L Forearm", [0.26, 0.0, 0.0]),
                ("Bip01 L Finger0", "Bip01 L Hand", [0.03, 0.0, 0.02]),
                ("Bip01 L Thigh", "Bip01 Spine", [0.09, -0.15, 0.0]),
                ("Bip01 L Calf", "Bip01 L Thigh", [0.0, -0.43, 0.0]),
                ("Bip01 L Foot", "Bip01 L Calf", [0.0, -0.42, 0.0]),
                ("Bip01 L Toe0", "Bip01 L Foot", [0.0, -0.05, 0.13]),
            ],
            &|n| n.replace(" L ", " R "),
        );
        let c = clip(&s);
        let m = SegmentMap::for_clip(&c, &BTreeMap::new()).unwrap();
        assert_map(
            &c,
            &m,
            &[
                (Hips, "Bip01 Pelvis"),
                (Spine, "Bip01 Spine"),
                (Chest, "Bip01 Spine1"),
                (UpperChest, "Bip01 Spine2"),
                (Neck, "Bip01 Neck"),
                (Head, "Bip01 Head"),
                (LeftShoulder, "Bip01 L Clavicle"),
                (LeftUpperArm, "Bip01 L UpperArm"),
                (LeftHand, "Bip01 L Hand"),
                (RightLowerArm, "Bip01 R Forearm"),
                (LeftUpperLeg, "Bip01 L Thigh"),
                (RightFoot, "Bip01 R Foot"),
                (LeftToes, "Bip01 L Toe0"),
            ],
        );

        // Blender-style ".L" suffixes with rigify's shoulder → upper_arm.
        let mut s = Spec::new();
        one(
            &mut s,
            &[
                ("hips", "", [0.0, 1.0, 0.0]),
                ("spine", "hips", [0.0, 0.1, 0.0]),
                ("chest", "spine", [0.0, 0.2, 0.0]),
                ("neck", "chest", [0.0, 0.2, 0.0]),
                ("head", "neck", [0.0, 0.1, 0.0]),
            ],
        );
        both(
            &mut s,
            &[
                ("shoulder.L", "chest", [0.03, 0.15, 0.0]),
                ("upper_arm.L", "shoulder.L", [0.15, 0.0, 0.0]),
                ("forearm.L", "upper_arm.L", [0.29, 0.0, 0.0]),
                ("hand.L", "forearm.L", [0.26, 0.0, 0.0]),
                ("thigh.L", "hips", [0.09, -0.05, 0.0]),
                ("shin.L", "thigh.L", [0.0, -0.43, 0.0]),
                ("foot.L", "shin.L", [0.0, -0.42, 0.0]),
                ("toe.L", "foot.L", [0.0, -0.05, 0.13]),
            ],
            &|n| n.replace(".L", ".R"),
        );
        let c = clip(&s);
        let m = SegmentMap::for_clip(&c, &BTreeMap::new()).unwrap();
        assert_map(
            &c,
            &m,
            &[
                (LeftShoulder, "shoulder.L"),
                (LeftUpperArm, "upper_arm.L"),
                (LeftLowerArm, "forearm.L"),
                (RightHand, "hand.R"),
                (LeftLowerLeg, "shin.L"),
                (RightToes, "toe.R"),
                (Chest, "chest"),
            ],
        );
        assert_eq!(m.fallbacks(), [(UpperChest, Chest)]);
    }

    #[test]
    fn unnamed_skeleton_maps_by_structure() {
        // The procedural skeleton with meaningless names: sides from the rest pose, limbs from
        // bone lengths, the head as the highest central joint.
        let proc = procedural::generate("idle", 0.1, 1).unwrap();
        let mut joints = proc.joints.clone();
        for (i, j) in joints.iter_mut().enumerate() {
            j.name = format!("b{i:02}");
        }
        let n = proc.channels_per_frame();
        let frames: Vec<f64> =
            (0..proc.frame_count()).flat_map(|f| proc.frame(f).unwrap().to_vec()).collect();
        let c = Clip::new(joints, proc.frame_time_s, proc.frame_count(), frames).unwrap();
        assert_eq!(n, c.channels_per_frame());
        let m = SegmentMap::for_clip(&c, &BTreeMap::new()).unwrap();
        for s in Segment::ALL {
            let want = proc.joint_index(s.name()).unwrap();
            if matches!(s, LeftShoulder | RightShoulder) {
                // The procedural clavicles sit 3 cm off the midline: central by the rest pose,
                // so they fall back to the upper chest, which is where they hang anyway.
                assert_eq!(m.joint(s), m.joint(UpperChest), "{s}");
            } else {
                assert_eq!(m.joint(s), want, "{s}");
            }
        }
    }

    #[test]
    fn missing_hand_is_an_error_naming_left_hand() {
        let c = clip(&mixamo(false));
        let err = SegmentMap::for_clip(&c, &BTreeMap::new()).unwrap_err();
        match &err {
            MapError::Unmapped { segment, joints, .. } => {
                assert_eq!(*segment, LeftHand);
                assert_eq!(joints.len(), c.joints.len());
            }
            other => panic!("unexpected {other:?}"),
        }
        let shown = err.to_string();
        assert!(shown.contains("`left_hand`"), "{shown}");
        assert!(shown.contains("hand or wrist"), "{shown}");
        assert!(
            shown.contains("mixamorig:LeftForeArm") && shown.contains("mixamorig:Hips"),
            "{shown}"
        );
        // An override fills the gap, and the rest of the arm still maps by name.
        let ov = BTreeMap::from([("left_hand".to_string(), "mixamorig:LeftForeArm".to_string())]);
        let m = SegmentMap::for_clip(&c, &ov).unwrap();
        assert_eq!(m.joint(LeftHand), c.joint_index("mixamorig:LeftForeArm").unwrap());
        assert_eq!(m.source(LeftHand), MapSource::Override);
        assert_eq!(m.joint(LeftUpperArm), c.joint_index("mixamorig:LeftArm").unwrap());
    }

    #[test]
    fn overrides_and_bad_overrides() {
        let c = clip(&mixamo(true));
        let ov = BTreeMap::from([("head".to_string(), "mixamorig:HeadTop_End".to_string())]);
        let m = SegmentMap::for_clip(&c, &ov).unwrap();
        assert_eq!(m.joint(Head), c.joint_index("mixamorig:HeadTop_End").unwrap());
        assert_eq!(m.source(Head), MapSource::Override);
        assert_eq!(m.source(Neck), MapSource::Heuristic);

        let bad = BTreeMap::from([("left_paw".to_string(), "mixamorig:LeftHand".to_string())]);
        let err = SegmentMap::for_clip(&c, &bad).unwrap_err();
        assert_eq!(err, MapError::UnknownSegment { name: "left_paw".into() });
        assert!(err.to_string().contains("left_paw") && err.to_string().contains("left_hand"));

        let bad = BTreeMap::from([("left_hand".to_string(), "LeftWrist".to_string())]);
        let err = SegmentMap::for_clip(&c, &bad).unwrap_err();
        let shown = err.to_string();
        assert!(matches!(err, MapError::UnknownJoint { segment: LeftHand, .. }), "{err:?}");
        assert!(
            shown.contains("left_hand = \"LeftWrist\"") && shown.contains("mixamorig:LeftHand"),
            "{shown}"
        );
    }

    #[test]
    fn canonical_names_map_directly() {
        let c = procedural::generate("reach", 0.5, 3).unwrap();
        let m = SegmentMap::for_clip(&c, &BTreeMap::new()).unwrap();
        let h = SegmentMap::for_clip_heuristic(&c).unwrap();
        for s in Segment::ALL {
            assert_eq!(c.joints[m.joint(s)].name, s.name());
            assert_eq!(m.source(s), MapSource::Canonical);
            assert_eq!(h.joint(s), m.joint(s), "heuristic disagrees on {s}");
        }
    }

    #[test]
    fn hand_without_forearm_is_reported_as_forearm() {
        // LeftArm → LeftHand: a joint named as an upper arm never stands in for the forearm.
        let mut s = mixamo(true);
        s.retain(|(n, _, _)| n != "mixamorig:LeftForeArm");
        for e in s.iter_mut() {
            if e.1 == "mixamorig:LeftForeArm" {
                e.1 = "mixamorig:LeftArm".into();
            }
        }
        let c = clip(&s);
        let err = SegmentMap::for_clip(&c, &BTreeMap::new()).unwrap_err();
        assert!(matches!(err, MapError::Unmapped { segment: LeftLowerArm, .. }), "{err}");
    }

    proptest::proptest! {
        #[test]
        fn mapping_random_skeletons_never_panics(
            joints in proptest::collection::vec(
                (
                    proptest::sample::select(VOCAB.to_vec()),
                    proptest::num::usize::ANY,
                    (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
                ),
                1..40,
            ),
            ov_seg in proptest::sample::select(Segment::ALL.to_vec()),
            ov_joint in proptest::num::usize::ANY,
            use_override in proptest::bool::ANY,
        ) {
            let mut spec = Spec::new();
            for (i, (name, parent, (x, y, z))) in joints.iter().enumerate() {
                let parent = if i == 0 { String::new() } else { spec[parent % i].0.clone() };
                spec.push((format!("{name}{i}"), parent, [*x, *y, *z]));
            }
            // Half the time with the side words glued on without digits, as real rigs do.
            if joints.len() % 2 == 0 {
                for (i, e) in spec.iter_mut().enumerate() {
                    e.0 = format!("{}_{}", e.0.trim_end_matches(char::is_numeric), i);
                }
                for i in 0..spec.len() {
                    let p = joints[i].1 % i.max(1);
                    spec[i].1 = if i == 0 { String::new() } else { spec[p].0.clone() };
                }
            }
            let c = clip(&spec);
            let mut ov = BTreeMap::new();
            if use_override {
                ov.insert(ov_seg.name().to_string(), c.joints[ov_joint % c.joints.len()].name.clone());
            }
            for result in [SegmentMap::for_clip(&c, &ov), SegmentMap::for_clip_heuristic(&c)] {
                match result {
                    Ok(m) => {
                        for s in Segment::ALL {
                            proptest::prop_assert!(m.joint(s) < c.joints.len());
                        }
                    }
                    Err(e) => proptest::prop_assert!(!e.to_string().is_empty()),
                }
            }
        }
    }

    const VOCAB: [&str; 40] = [
        "Hips",
        "Pelvis",
        "root",
        "Spine",
        "Chest",
        "UpperChest",
        "LowerBack",
        "Neck",
        "Head",
        "HeadTop_End",
        "LeftShoulder",
        "LeftCollar",
        "LeftArm",
        "LeftForeArm",
        "LeftElbow",
        "LeftHand",
        "LeftWrist",
        "lhand",
        "LThumb",
        "LeftHandIndex",
        "RightShoulder",
        "RightArm",
        "RightForeArm",
        "RightHand",
        "LeftUpLeg",
        "LeftLeg",
        "LeftKnee",
        "LeftFoot",
        "LeftToeBase",
        "RightUpLeg",
        "RightLeg",
        "RightFoot",
        "RightToe",
        "LHipJoint",
        "thigh.L",
        "calf_r",
        "Bip01 L Clavicle",
        "joint",
        "mixamorig:LeftArm",
        "upperarm_twist_l",
    ];
}
