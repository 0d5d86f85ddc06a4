//! BVH (Biovision Hierarchy) motion clips: a strict parser, a writer, and forward kinematics.
//!
//! # Contract
//!
//! - **Frames.** The BVH world is the runtime's stage space: +Y up, right-handed, metres once
//!   lengths are multiplied by `units_to_m`. By the usual BVH convention a figure in its rest
//!   pose faces +Z, so its left is +X. Every joint has a local frame; [`Clip::world_poses_at`]
//!   returns `world_from_joint` for every joint.
//! - **Local transform** of a joint: `Translation(offset + position channels) · R`, where R is
//!   the product of the joint's rotation channels in the order they appear on its CHANNELS line
//!   (`Zrotation Xrotation Yrotation` ⇒ R = Rz·Rx·Ry), angles in degrees. All lengths (offsets,
//!   End Sites, position channels) are in the file's unit and are scaled by `units_to_m` on output.
//! - **Time** is `f64` seconds from the clip's first frame; frame `i` is at `i · frame_time_s`.
//!   The simulator converts to the engine's integer nanoseconds. Queries between frames
//!   interpolate each joint's local rotation by slerp and its translation linearly; queries
//!   outside `[0, duration_s]` are clamped (NaN counts as 0).
//! - **Joints** are kept in file order, so parents come before children; the root is index 0.
//!   A file must have exactly one root.
//! - **Grammar** (strict; each error names its 1-based line and what was expected):
//!   `HIERARCHY`, `ROOT name`, `{`, `OFFSET x y z`, `CHANNELS n names…` (0 ≤ n ≤ 6, any order,
//!   rotation channels may repeat for proper Euler angles, position channels may not), then any
//!   number of `JOINT name` blocks (same shape) and at most one `End Site { OFFSET x y z }`,
//!   then `}`. Then `MOTION`, `Frames: N` (N ≥ 1), `Frame Time: t` (t > 0), and exactly N
//!   non-blank lines of exactly the right number of finite numbers. A joint name is the rest of
//!   its line, trimmed (so names may contain spaces); a `{` at the end of a ROOT/JOINT/End Site
//!   line is accepted as the opening brace. Blank lines, tabs, runs of spaces, CRLF line ends
//!   and a UTF-8 byte-order mark are accepted; keywords are case-sensitive, channel names are
//!   not.
//! - **Never panics** on any input (fuzzed by `fuzz/fuzz_targets/bvh_parse.rs`, property-tested
//!   below).
//!
//! The public `joints` and `frame_time_s` fields are for reading: forward kinematics uses
//! private copies made when the clip was built, so editing them later has no effect on poses.
//! Build a new clip with [`Clip::new`] instead.

use std::fmt;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// A BVH channel: one animated degree of freedom of a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    /// All channels, in the conventional order.
    pub const ALL: [Channel; 6] = [
        Channel::Xposition,
        Channel::Yposition,
        Channel::Zposition,
        Channel::Xrotation,
        Channel::Yrotation,
        Channel::Zrotation,
    ];

    /// The channel's name as written in BVH files.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Xposition => "Xposition",
            Channel::Yposition => "Yposition",
            Channel::Zposition => "Zposition",
            Channel::Xrotation => "Xrotation",
            Channel::Yrotation => "Yrotation",
            Channel::Zrotation => "Zrotation",
        }
    }

    /// Parses a channel name, ignoring ASCII case (some exporters write `XROTATION`).
    pub fn from_name(name: &str) -> Option<Channel> {
        Channel::ALL.into_iter().find(|c| c.name().eq_ignore_ascii_case(name))
    }

    /// The axis index (0 = X, 1 = Y, 2 = Z).
    pub fn axis(self) -> usize {
        match self {
            Channel::Xposition | Channel::Xrotation => 0,
            Channel::Yposition | Channel::Yrotation => 1,
            Channel::Zposition | Channel::Zrotation => 2,
        }
    }

    /// Whether this is a rotation (as opposed to a position) channel.
    pub fn is_rotation(self) -> bool {
        matches!(self, Channel::Xrotation | Channel::Yrotation | Channel::Zrotation)
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One joint of a clip's skeleton. Lengths are in the file's unit.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// The name from the ROOT/JOINT line, trimmed.
    pub name: String,
    /// Index of the parent joint (always smaller than this joint's index); `None` for the root.
    pub parent: Option<usize>,
    /// Position of this joint in its parent's frame, in the rest pose.
    pub offset: Vector3<f64>,
    /// The joint's channels in CHANNELS-line order; a frame stores their values in this order.
    pub channels: Vec<Channel>,
    /// The End Site's offset in this joint's frame, if the joint has one.
    pub end_site: Option<Vector3<f64>>,
}

/// A parse, validation or I/O error for a BVH clip.
///
/// `line` is 1-based; 0 for errors that have no line (I/O, or a clip built in code).
/// An error at the end of the file names the line after the last one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BvhError {
    pub line: usize,
    pub message: String,
    /// The file, when the clip came from [`Clip::load`].
    pub path: Option<PathBuf>,
}

impl BvhError {
    fn at(line: usize, message: impl Into<String>) -> BvhError {
        BvhError { line, message: message.into(), path: None }
    }
}

impl fmt::Display for BvhError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(path) = &self.path {
            write!(f, "{}: ", path.display())?;
        }
        if self.line > 0 {
            write!(f, "line {}: ", self.line)?;
        }
        f.write_str(&self.message)
    }
}

impl std::error::Error for BvhError {}

/// What forward kinematics needs of a joint; a private copy so that the public fields can't
/// desynchronise it (and so that FK never indexes out of bounds).
#[derive(Debug, Clone)]
struct JointLayout {
    parent: Option<usize>,
    offset: Vector3<f64>,
    /// Index within a frame's values of the X/Y/Z position channel, if present.
    position: [Option<usize>; 3],
    /// Index within a frame's precomputed rotations; `None` for joints without rotation
    /// channels (always identity), so memory grows with the data, not with joints × frames.
    rotation: Option<usize>,
    end_site: Option<Vector3<f64>>,
}

/// A parsed motion clip: a skeleton and its frames.
#[derive(Clone)]
pub struct Clip {
    /// The skeleton in file order (parents before children, root at 0).
    pub joints: Vec<Joint>,
    /// Seconds between frames.
    pub frame_time_s: f64,
    /// Channel values, frame-major: `frames[f * channels_per_frame + c]`.
    frames: Vec<f64>,
    channels_per_frame: usize,
    frame_count: usize,
    frame_time: f64,
    layout: Vec<JointLayout>,
    /// Local rotation of every rotating joint at every frame, `rotations[f * rotating + slot]`,
    /// sign-aligned with the previous frame so that interpolation takes the short way.
    rotations: Vec<UnitQuaternion<f64>>,
    /// Joints with at least one rotation channel.
    rotating: usize,
}

impl fmt::Debug for Clip {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // The frame data is megabytes; show its shape only.
        f.debug_struct("Clip")
            .field("joints", &self.joint_names())
            .field("frame_time_s", &self.frame_time)
            .field("frame_count", &self.frame_count)
            .field("channels_per_frame", &self.channels_per_frame)
            .finish()
    }
}

impl Clip {
    /// Parses BVH text. See the module docs for the accepted grammar.
    pub fn parse(text: &str) -> Result<Clip, BvhError> {
        Parser::new(text).parse()
    }

    /// Reads and parses a BVH file; every error names the path.
    pub fn load(path: &Path) -> Result<Clip, BvhError> {
        let text = std::fs::read_to_string(path).map_err(|e| BvhError {
            line: 0,
            message: format!("cannot read BVH file: {e}"),
            path: Some(path.to_path_buf()),
        })?;
        Clip::parse(&text).map_err(|mut e| {
            e.path = Some(path.to_path_buf());
            e
        })
    }

    /// Builds a clip from a skeleton and flattened frame data (`frame_count` frames of
    /// `Σ joints[i].channels.len()` values each, in joint then channel order).
    ///
    /// Validates what the parser guarantees: one root at index 0, parents before children,
    /// unique non-empty names that survive a write/parse round trip, finite numbers, a
    /// positive frame time, at least one frame, and the right amount of data. Errors have
    /// line 0.
    pub fn new(
        joints: Vec<Joint>,
        frame_time_s: f64,
        frame_count: usize,
        frames: Vec<f64>,
    ) -> Result<Clip, BvhError> {
        let err = |m: String| Err(BvhError::at(0, m));
        if joints.is_empty() {
            return err("a clip needs at least one joint".into());
        }
        if !(frame_time_s.is_finite() && frame_time_s > 0.0) {
            return err(format!("expected a positive frame time, found {frame_time_s}"));
        }
        if frame_count == 0 {
            return err("a clip needs at least one frame".into());
        }
        let mut names = std::collections::HashSet::new();
        for (i, j) in joints.iter().enumerate() {
            match (i, j.parent) {
                (0, None) => {}
                (0, Some(_)) => return err("joint 0 must be the root (no parent)".into()),
                (_, None) => {
                    return err(format!("joint {i} ({:?}) is a second root", j.name));
                }
                (_, Some(p)) if p >= i => {
                    return err(format!("joint {i} ({:?}) has parent {p}, not before it", j.name));
                }
                _ => {}
            }
            let name_ok = !j.name.is_empty()
                && j.name.trim() == j.name
                && !j.name.chars().any(char::is_control)
                && j.name.split_whitespace().last() != Some("{");
            if !name_ok {
                return err(format!("invalid joint name {:?}", j.name));
            }
            if !names.insert(j.name.as_str()) {
                return err(format!("duplicate joint name {:?}", j.name));
            }
            if j.channels.len() > 6 {
                return err(format!(
                    "joint {:?} has {} channels, at most 6",
                    j.name,
                    j.channels.len()
                ));
            }
            let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite());
            if !finite(&j.offset) || !j.end_site.iter().all(finite) {
                return err(format!("joint {:?} has a non-finite offset", j.name));
            }
        }
        let channels_per_frame: usize = joints.iter().map(|j| j.channels.len()).sum();
        if frame_count.checked_mul(channels_per_frame) != Some(frames.len()) {
            return err(format!(
                "expected {frame_count} frames of {channels_per_frame} values, found {} values",
                frames.len()
            ));
        }
        if let Some(v) = frames.iter().find(|v| !v.is_finite()) {
            return err(format!("expected finite channel values, found {v}"));
        }
        Ok(Clip::build(joints, frame_time_s, frame_count, frames))
    }

    /// Precomputes the FK layout and per-frame rotations. Inputs must be valid.
    fn build(joints: Vec<Joint>, frame_time_s: f64, frame_count: usize, frames: Vec<f64>) -> Clip {
        let channels_per_frame: usize = joints.iter().map(|j| j.channels.len()).sum();
        let mut layout = Vec::with_capacity(joints.len());
        let mut first = Vec::with_capacity(joints.len());
        let mut next = 0;
        let mut rotating = 0;
        for j in &joints {
            let mut position = [None; 3];
            for (k, c) in j.channels.iter().enumerate() {
                if !c.is_rotation() {
                    position[c.axis()] = Some(next + k);
                }
            }
            let rotation = j.channels.iter().any(|c| c.is_rotation()).then(|| {
                rotating += 1;
                rotating - 1
            });
            first.push(next);
            next += j.channels.len();
            layout.push(JointLayout {
                parent: j.parent,
                offset: j.offset,
                position,
                rotation,
                end_site: j.end_site,
            });
        }
        let mut rotations: Vec<UnitQuaternion<f64>> = Vec::with_capacity(frame_count * rotating);
        // Only the rotating joints, so the work follows the data (a file may list thousands of
        // channel-less joints).
        let rotating_joints: Vec<usize> =
            (0..joints.len()).filter(|&j| layout[j].rotation.is_some()).collect();
        for f in 0..frame_count {
            let values = &frames[f * channels_per_frame..(f + 1) * channels_per_frame];
            for (slot, &ji) in rotating_joints.iter().enumerate() {
                let mut q = UnitQuaternion::identity();
                for (k, c) in joints[ji].channels.iter().enumerate() {
                    if c.is_rotation() {
                        q *= axis_rotation(c.axis(), values[first[ji] + k].to_radians());
                    }
                }
                // q and -q are the same rotation; keep consecutive frames in one hemisphere.
                if f > 0 && q.coords.dot(&rotations[(f - 1) * rotating + slot].coords) < 0.0 {
                    q = UnitQuaternion::new_unchecked(-q.into_inner());
                }
                rotations.push(q);
            }
        }
        Clip {
            joints,
            frame_time_s,
            frames,
            channels_per_frame,
            frame_count,
            frame_time: frame_time_s,
            layout,
            rotations,
            rotating,
        }
    }

    /// Number of frames (at least 1).
    pub fn frame_count(&self) -> usize {
        self.frame_count
    }

    /// Seconds from the first to the last frame: `(frame_count - 1) · frame_time_s`.
    pub fn duration_s(&self) -> f64 {
        (self.frame_count - 1) as f64 * self.frame_time
    }

    /// Channel values per frame (the sum of all joints' channel counts).
    pub fn channels_per_frame(&self) -> usize {
        self.channels_per_frame
    }

    /// The raw channel values of one frame (degrees and file units), or `None` past the end.
    pub fn frame(&self, index: usize) -> Option<&[f64]> {
        if index >= self.frame_count {
            return None;
        }
        let n = self.channels_per_frame;
        self.frames.get(index * n..(index + 1) * n)
    }

    /// Index of the joint with exactly this name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// All joint names in file order.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }

    /// Joint positions of the rest skeleton (all channels zero) in the clip's world, in file
    /// units. Used for structural guesses such as the length unit and left/right sides.
    pub fn rest_positions(&self) -> Vec<Vector3<f64>> {
        let mut out: Vec<Vector3<f64>> = Vec::with_capacity(self.layout.len());
        for l in &self.layout {
            let p = match l.parent {
                Some(p) => out[p] + l.offset,
                None => l.offset,
            };
            out.push(p);
        }
        out
    }

    /// `world_from_joint` of every joint at time `t_s` (seconds from the first frame, clamped
    /// to `[0, duration_s]`), interpolated between the neighbouring frames, with lengths
    /// scaled by `units_to_m`. `out` is cleared and refilled; it allocates only while it grows.
    pub fn world_poses_at(&self, t_s: f64, units_to_m: f64, out: &mut Vec<Isometry3<f64>>) {
        let (i0, i1, alpha) = self.frame_pair(t_s);
        self.fk(i0, i1, alpha, units_to_m, out);
    }

    /// Like [`Clip::world_poses_at`] at exactly frame `index` (clamped to the last frame).
    pub fn world_poses_at_frame(
        &self,
        index: usize,
        units_to_m: f64,
        out: &mut Vec<Isometry3<f64>>,
    ) {
        let i = index.min(self.frame_count - 1);
        self.fk(i, i, 0.0, units_to_m, out);
    }

    /// `world_from_joint` of one joint at time `t_s`, walking only its ancestors (no
    /// allocation). `None` if `joint` is out of range.
    pub fn joint_world_at(
        &self,
        joint: usize,
        t_s: f64,
        units_to_m: f64,
    ) -> Option<Isometry3<f64>> {
        if joint >= self.layout.len() {
            return None;
        }
        let (i0, i1, alpha) = self.frame_pair(t_s);
        let mut pose = self.local(joint, i0, i1, alpha, units_to_m);
        let mut parent = self.layout[joint].parent;
        while let Some(p) = parent {
            pose = self.local(p, i0, i1, alpha, units_to_m) * pose;
            parent = self.layout[p].parent;
        }
        Some(pose)
    }

    /// The world position of `joint`'s End Site, given the world poses from
    /// [`Clip::world_poses_at`] computed with the same `units_to_m`. `None` if the joint has
    /// no End Site or is out of range.
    pub fn end_site_world(
        &self,
        joint: usize,
        poses: &[Isometry3<f64>],
        units_to_m: f64,
    ) -> Option<Point3<f64>> {
        let end = self.layout.get(joint)?.end_site?;
        Some(poses.get(joint)? * Point3::from(end * units_to_m))
    }

    /// The frames around `t_s` and the interpolation weight of the second.
    fn frame_pair(&self, t_s: f64) -> (usize, usize, f64) {
        let last = self.frame_count - 1;
        let t = if t_s.is_nan() { 0.0 } else { t_s.clamp(0.0, self.duration_s()) };
        let u = t / self.frame_time;
        // `as usize` saturates, so even an absurd u cannot index out of bounds.
        let i0 = (u.floor() as usize).min(last);
        if i0 >= last {
            return (last, last, 0.0);
        }
        (i0, i0 + 1, (u - i0 as f64).clamp(0.0, 1.0))
    }

    fn local(&self, j: usize, i0: usize, i1: usize, alpha: f64, units_to_m: f64) -> Isometry3<f64> {
        let l = &self.layout[j];
        let q = match l.rotation {
            None => UnitQuaternion::identity(),
            Some(slot) => {
                let q0 = &self.rotations[i0 * self.rotating + slot];
                if i0 == i1 {
                    *q0
                } else {
                    slerp(q0, &self.rotations[i1 * self.rotating + slot], alpha)
                }
            }
        };
        let mut p = l.offset;
        for (axis, idx) in l.position.iter().enumerate() {
            if let Some(c) = idx {
                let v0 = self.frames[i0 * self.channels_per_frame + c];
                let v1 = self.frames[i1 * self.channels_per_frame + c];
                p[axis] += v0 + (v1 - v0) * alpha;
            }
        }
        Isometry3::from_parts(Translation3::from(p * units_to_m), q)
    }

    fn fk(&self, i0: usize, i1: usize, alpha: f64, units_to_m: f64, out: &mut Vec<Isometry3<f64>>) {
        out.clear();
        for j in 0..self.layout.len() {
            let local = self.local(j, i0, i1, alpha, units_to_m);
            // Parents precede children, so out[p] is already final.
            let world = match self.layout[j].parent {
                Some(p) => out[p] * local,
                None => local,
            };
            out.push(world);
        }
    }

    /// Writes the clip as BVH text (tabs, LF line ends) that [`Clip::parse`] reads back to the
    /// same skeleton and values: numbers use Rust's shortest round-trip formatting. Joints are
    /// written depth-first, which is their order already for any parsed clip.
    pub fn to_bvh(&self) -> String {
        use std::fmt::Write as _;
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); self.joints.len()];
        for (i, j) in self.joints.iter().enumerate() {
            if let Some(p) = j.parent {
                children[p].push(i);
            }
        }
        let v3 = |v: &Vector3<f64>| format!("{} {} {}", v.x, v.y, v.z);
        let mut s = String::from("HIERARCHY\n");
        let mut order = Vec::with_capacity(self.joints.len());
        // (joint, next child to write); iterative so a deep skeleton cannot overflow the stack.
        let mut stack: Vec<(usize, usize)> = Vec::new();
        let mut open = |s: &mut String, j: usize, depth: usize| {
            let tabs = "\t".repeat(depth);
            let joint = &self.joints[j];
            let kw = if depth == 0 { "ROOT" } else { "JOINT" };
            let _ = writeln!(s, "{tabs}{kw} {}\n{tabs}{{", joint.name);
            let _ = writeln!(s, "{tabs}\tOFFSET {}", v3(&joint.offset));
            let _ = write!(s, "{tabs}\tCHANNELS {}", joint.channels.len());
            for c in &joint.channels {
                let _ = write!(s, " {c}");
            }
            s.push('\n');
            order.push(j);
        };
        open(&mut s, 0, 0);
        stack.push((0, 0));
        while let Some(&(j, next)) = stack.last() {
            let depth = stack.len() - 1;
            if let Some(&c) = children[j].get(next) {
                if let Some(top) = stack.last_mut() {
                    top.1 += 1;
                }
                open(&mut s, c, depth + 1);
                stack.push((c, 0));
                continue;
            }
            let tabs = "\t".repeat(depth);
            if let Some(e) = &self.joints[j].end_site {
                let _ = writeln!(s, "{tabs}\tEnd Site\n{tabs}\t{{");
                let _ = writeln!(s, "{tabs}\t\tOFFSET {}\n{tabs}\t}}", v3(e));
            }
            let _ = writeln!(s, "{tabs}}}");
            stack.pop();
        }
        let mut first = Vec::with_capacity(self.joints.len());
        let mut next = 0;
        for j in &self.joints {
            first.push(next);
            next += j.channels.len();
        }
        let _ =
            writeln!(s, "MOTION\nFrames: {}\nFrame Time: {}", self.frame_count, self.frame_time);
        for f in 0..self.frame_count {
            let values = self.frame(f).unwrap_or(&[]);
            let mut sep = "";
            for &j in &order {
                for v in &values[first[j]..first[j] + self.joints[j].channels.len()] {
                    let _ = write!(s, "{sep}{v}");
                    sep = " ";
                }
            }
            s.push('\n');
        }
        s
    }
}

fn axis_rotation(axis: usize, angle_rad: f64) -> UnitQuaternion<f64> {
    // Direct construction: cheaper than from_axis_angle and exact for one axis.
    let (s, c) = (angle_rad * 0.5).sin_cos();
    let q = match axis {
        0 => Quaternion::new(c, s, 0.0, 0.0),
        1 => Quaternion::new(c, 0.0, s, 0.0),
        _ => Quaternion::new(c, 0.0, 0.0, s),
    };
    UnitQuaternion::new_unchecked(q)
}

/// Shortest-path spherical linear interpolation that never panics (nalgebra's `slerp`
/// panics on antipodal inputs); falls back to normalised lerp for nearly equal rotations,
/// where slerp's formula loses precision.
pub(crate) fn slerp(
    a: &UnitQuaternion<f64>,
    b: &UnitQuaternion<f64>,
    t: f64,
) -> UnitQuaternion<f64> {
    let (ca, mut cb) = (a.coords, b.coords);
    let mut dot = ca.dot(&cb);
    if dot < 0.0 {
        cb = -cb;
        dot = -dot;
    }
    let coords = if dot > 0.9995 {
        ca + (cb - ca) * t
    } else {
        let theta = dot.min(1.0).acos();
        let s = theta.sin();
        ca * (((1.0 - t) * theta).sin() / s) + cb * ((t * theta).sin() / s)
    };
    UnitQuaternion::new_normalize(Quaternion::from(coords))
}

// ---------------------------------------------------------------------------------------------
// Parser

/// Non-blank lines with their 1-based numbers.
struct Lines<'a> {
    inner: std::iter::Enumerate<std::str::Lines<'a>>,
    /// Number of the last line read (blank or not), for end-of-file errors.
    last: usize,
}

impl<'a> Lines<'a> {
    fn next_nonblank(&mut self) -> Option<(usize, &'a str)> {
        for (i, line) in self.inner.by_ref() {
            self.last = i + 1;
            let t = line.trim();
            if !t.is_empty() {
                return Some((i + 1, t));
            }
        }
        None
    }

    fn eof_line(&self) -> usize {
        self.last + 1
    }
}

struct Parser<'a> {
    lines: Lines<'a>,
    joints: Vec<Joint>,
    /// Line of each joint's ROOT/JOINT keyword, for messages.
    joint_lines: Vec<usize>,
    /// Joint names seen so far, for the duplicate check (a file may have many joints).
    names: std::collections::HashMap<String, usize>,
    /// Per joint: whether it already has an End Site.
    has_end: Vec<bool>,
    /// Rough size of the text, to bound allocations driven by a claimed frame count.
    text_len: usize,
}

/// Quotes a token for messages, shortened so that a megabyte-long line can't flood the error.
fn quote(tok: &str) -> String {
    let mut s: String = tok.chars().take(40).collect();
    if s.len() < tok.len() {
        s.push('…');
    }
    format!("{s:?}")
}

fn first_token(line: &str) -> &str {
    line.split_whitespace().next().unwrap_or("")
}

fn parse_number(tok: &str) -> Result<f64, String> {
    match tok.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("expected a finite number, found {}", quote(tok))),
        Err(_) => Err(format!("expected a number, found {}", quote(tok))),
    }
}

impl<'a> Parser<'a> {
    fn new(text: &'a str) -> Parser<'a> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        Parser {
            lines: Lines { inner: text.lines().enumerate(), last: 0 },
            joints: Vec::new(),
            joint_lines: Vec::new(),
            names: std::collections::HashMap::new(),
            has_end: Vec::new(),
            text_len: text.len(),
        }
    }

    /// The next non-blank line, or an error saying what was expected instead of end of file.
    fn expect_line(&mut self, expected: &str) -> Result<(usize, &'a str), BvhError> {
        let eof = self.lines.eof_line();
        self.lines
            .next_nonblank()
            .ok_or_else(|| BvhError::at(eof, format!("expected {expected}, found end of file")))
    }

    /// A line consisting of exactly `keyword`.
    fn expect_exact(&mut self, keyword: &str) -> Result<usize, BvhError> {
        let want = format!("{keyword:?}");
        let (ln, line) = self.expect_line(&want)?;
        if line != keyword {
            let found = if first_token(line) == keyword { line } else { first_token(line) };
            return Err(BvhError::at(ln, format!("expected {want}, found {}", quote(found))));
        }
        Ok(ln)
    }

    fn parse(mut self) -> Result<Clip, BvhError> {
        self.expect_exact("HIERARCHY")?;
        let (ln, line) = self.expect_line("\"ROOT\"")?;
        match first_token(line) {
            "ROOT" => self.open_joint(ln, line, "ROOT", None)?,
            other => {
                return Err(BvhError::at(ln, format!("expected \"ROOT\", found {}", quote(other))))
            }
        }
        let mut stack = vec![0usize];
        while let Some(&top) = stack.last() {
            let expected = "\"JOINT\", \"End Site\" or \"}\"";
            let eof = self.lines.eof_line();
            let Some((ln, line)) = self.lines.next_nonblank() else {
                return Err(BvhError::at(
                    eof,
                    format!(
                        "expected \"}}\" to close joint {} (opened at line {}), found end of file",
                        quote(&self.joints[top].name),
                        self.joint_lines[top]
                    ),
                ));
            };
            match first_token(line) {
                "JOINT" => {
                    self.open_joint(ln, line, "JOINT", Some(top))?;
                    stack.push(self.joints.len() - 1);
                }
                "End" => {
                    self.end_site(ln, line, top)?;
                }
                "}" if line == "}" => {
                    stack.pop();
                }
                "ROOT" => {
                    return Err(BvhError::at(
                        ln,
                        format!(
                            "expected {expected}, found \"ROOT\" inside joint {} (a BVH file \
                             has exactly one root)",
                            quote(&self.joints[top].name)
                        ),
                    ))
                }
                "MOTION" => {
                    return Err(BvhError::at(
                        ln,
                        format!(
                        "expected \"}}\" to close joint {} (opened at line {}), found \"MOTION\"",
                        quote(&self.joints[top].name),
                        self.joint_lines[top]
                    ),
                    ))
                }
                other => {
                    let found = if other == "}" { line } else { other };
                    return Err(BvhError::at(
                        ln,
                        format!("expected {expected}, found {}", quote(found)),
                    ));
                }
            }
        }
        let (ln, line) = self.expect_line("\"MOTION\"")?;
        if line != "MOTION" {
            let tok = first_token(line);
            let why = if tok == "ROOT" {
                " (multiple roots are not supported: a BVH file has exactly one root)"
            } else {
                ""
            };
            return Err(BvhError::at(
                ln,
                format!("expected \"MOTION\", found {}{why}", quote(tok)),
            ));
        }
        self.motion()
    }

    /// Parses a ROOT/JOINT line and the `{`, OFFSET and CHANNELS lines that must follow.
    fn open_joint(
        &mut self,
        ln: usize,
        line: &'a str,
        keyword: &str,
        parent: Option<usize>,
    ) -> Result<(), BvhError> {
        let mut name = line[keyword.len()..].trim();
        let mut brace = false;
        if let Some(rest) = name.strip_suffix('{') {
            if rest.is_empty() || rest.ends_with(char::is_whitespace) {
                name = rest.trim_end();
                brace = true;
            }
        }
        if name.is_empty() {
            return Err(BvhError::at(ln, format!("expected a joint name after {keyword:?}")));
        }
        // "JOINT A { {": a name may not itself end in a brace, or no writer could say it.
        if name.split_whitespace().last() == Some("{") {
            return Err(BvhError::at(
                ln,
                format!("expected one \"{{\" after the joint name, found {}", quote(line)),
            ));
        }
        if let Some(&i) = self.names.get(name) {
            return Err(BvhError::at(
                ln,
                format!(
                    "duplicate joint name {} (first defined at line {}); expected unique names",
                    quote(name),
                    self.joint_lines[i]
                ),
            ));
        }
        if !brace {
            self.expect_exact("{")?;
        }
        let offset = self.offset_line()?;
        let channels = self.channels_line()?;
        self.names.insert(name.to_string(), self.joints.len());
        self.joints.push(Joint {
            name: name.to_string(),
            parent,
            offset,
            channels,
            end_site: None,
        });
        self.joint_lines.push(ln);
        self.has_end.push(false);
        Ok(())
    }

    fn offset_line(&mut self) -> Result<Vector3<f64>, BvhError> {
        let (ln, line) = self.expect_line("\"OFFSET\"")?;
        let mut toks = line.split_whitespace();
        let kw = toks.next().unwrap_or("");
        if kw != "OFFSET" {
            return Err(BvhError::at(ln, format!("expected \"OFFSET\", found {}", quote(kw))));
        }
        let toks: Vec<&str> = toks.collect();
        if toks.len() != 3 {
            return Err(BvhError::at(
                ln,
                format!("expected 3 numbers after \"OFFSET\", found {}", toks.len()),
            ));
        }
        let mut v = Vector3::zeros();
        for (k, t) in toks.iter().enumerate() {
            v[k] = parse_number(t).map_err(|m| BvhError::at(ln, format!("OFFSET: {m}")))?;
        }
        Ok(v)
    }

    fn channels_line(&mut self) -> Result<Vec<Channel>, BvhError> {
        let (ln, line) = self.expect_line("\"CHANNELS\"")?;
        let mut toks = line.split_whitespace();
        let kw = toks.next().unwrap_or("");
        if kw != "CHANNELS" {
            return Err(BvhError::at(ln, format!("expected \"CHANNELS\", found {}", quote(kw))));
        }
        let count_tok = toks.next().unwrap_or("");
        let count = match count_tok.parse::<usize>() {
            Ok(n) if n <= 6 => n,
            _ => {
                return Err(BvhError::at(
                    ln,
                    format!("expected a channel count from 0 to 6, found {}", quote(count_tok)),
                ))
            }
        };
        let names: Vec<&str> = toks.collect();
        if names.len() != count {
            return Err(BvhError::at(
                ln,
                format!(
                    "expected {count} channel names after \"CHANNELS {count}\", found {}",
                    names.len()
                ),
            ));
        }
        let mut channels = Vec::with_capacity(count);
        for n in names {
            let c = Channel::from_name(n).ok_or_else(|| {
                BvhError::at(
                    ln,
                    format!(
                        "expected a channel name (Xposition, Yposition, Zposition, Xrotation, \
                         Yrotation or Zrotation), found {}",
                        quote(n)
                    ),
                )
            })?;
            // A repeated rotation is a proper Euler sequence (e.g. ZXZ); a repeated position
            // has no meaning.
            if !c.is_rotation() && channels.contains(&c) {
                return Err(BvhError::at(
                    ln,
                    format!("duplicate position channel \"{c}\"; expected each position once"),
                ));
            }
            channels.push(c);
        }
        Ok(channels)
    }

    fn end_site(&mut self, ln: usize, line: &str, owner: usize) -> Result<(), BvhError> {
        let mut toks = line.split_whitespace();
        let _end = toks.next();
        let rest: Vec<&str> = toks.collect();
        let brace = match rest.as_slice() {
            ["Site"] => false,
            ["Site", "{"] => true,
            _ => {
                return Err(BvhError::at(
                    ln,
                    format!("expected \"End Site\", found {}", quote(line)),
                ))
            }
        };
        if self.has_end[owner] {
            return Err(BvhError::at(
                ln,
                format!(
                    "joint {} already has an End Site; expected \"JOINT\" or \"}}\"",
                    quote(&self.joints[owner].name)
                ),
            ));
        }
        if !brace {
            self.expect_exact("{")?;
        }
        let offset = self.offset_line()?;
        self.expect_exact("}")?;
        self.joints[owner].end_site = Some(offset);
        self.has_end[owner] = true;
        Ok(())
    }

    fn motion(mut self) -> Result<Clip, BvhError> {
        // Frames: N
        let (ln, line) = self.expect_line("\"Frames: <count>\"")?;
        let value = line
            .strip_prefix("Frames")
            .map(|r| r.trim_start())
            .and_then(|r| r.strip_prefix(':'))
            .map(str::trim)
            .ok_or_else(|| {
                BvhError::at(ln, format!("expected \"Frames: <count>\", found {}", quote(line)))
            })?;
        let frame_count = match value.parse::<i64>() {
            Ok(n) if n >= 1 => n as u64,
            Ok(_) => {
                return Err(BvhError::at(
                    ln,
                    format!(
                        "expected a frame count of at least 1 after \"Frames:\", found {}",
                        quote(value)
                    ),
                ))
            }
            Err(_) => {
                return Err(BvhError::at(
                    ln,
                    format!(
                        "expected a whole number of frames after \"Frames:\", found {}",
                        quote(value)
                    ),
                ))
            }
        };
        // Frame Time: t
        let (ln, line) = self.expect_line("\"Frame Time: <seconds>\"")?;
        let value = line
            .strip_prefix("Frame")
            .map(|r| r.trim_start())
            .and_then(|r| r.strip_prefix("Time"))
            .map(|r| r.trim_start())
            .and_then(|r| r.strip_prefix(':'))
            .map(str::trim)
            .ok_or_else(|| {
                BvhError::at(
                    ln,
                    format!("expected \"Frame Time: <seconds>\", found {}", quote(line)),
                )
            })?;
        let frame_time =
            parse_number(value).map_err(|m| BvhError::at(ln, format!("Frame Time: {m}")))?;
        if frame_time <= 0.0 {
            return Err(BvhError::at(
                ln,
                format!("expected a positive frame time in seconds, found {}", quote(value)),
            ));
        }

        let per_frame: usize = self.joints.iter().map(|j| j.channels.len()).sum();
        // Every value takes at least two bytes of text, so this bounds the allocation by the
        // input size even when "Frames:" claims billions.
        let claimed = frame_count.saturating_mul(per_frame as u64);
        let cap = claimed.min(self.text_len as u64 / 2 + 1) as usize;
        let mut frames = Vec::with_capacity(cap);
        let frame_count_usize = usize::try_from(frame_count).unwrap_or(usize::MAX);
        if per_frame > 0 {
            for k in 0..frame_count_usize {
                let eof = self.lines.eof_line();
                let Some((ln, line)) = self.lines.next_nonblank() else {
                    return Err(BvhError::at(
                        eof,
                        format!(
                            "expected {frame_count} frame lines (Frames: {frame_count}), found {k}: \
                             the motion data is truncated"
                        ),
                    ));
                };
                let start = frames.len();
                for (vi, tok) in line.split_whitespace().enumerate() {
                    let v = parse_number(tok).map_err(|m| {
                        BvhError::at(ln, format!("frame {}, value {}: {m}", k + 1, vi + 1))
                    })?;
                    if vi < per_frame {
                        frames.push(v);
                    } else {
                        // Count the rest for the message without storing it.
                        let found = vi + line.split_whitespace().skip(vi + 1).count() + 1;
                        return Err(wrong_count(ln, k, per_frame, found));
                    }
                }
                let found = frames.len() - start;
                if found != per_frame {
                    return Err(wrong_count(ln, k, per_frame, found));
                }
            }
        }
        if let Some((ln, line)) = self.lines.next_nonblank() {
            return Err(BvhError::at(
                ln,
                format!(
                    "expected end of file after {frame_count} frames (Frames: {frame_count}), \
                     found more data: {}",
                    quote(line)
                ),
            ));
        }
        // Memory stays bounded by the text: frame values need text, and rotations are stored
        // only for joints that have rotation channels (at most one per value).
        Ok(Clip::build(self.joints, frame_time, frame_count_usize, frames))
    }
}

fn wrong_count(ln: usize, k: usize, per_frame: usize, found: usize) -> BvhError {
    BvhError::at(
        ln,
        format!("frame {}: expected {per_frame} values (one per channel), found {found}", k + 1),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    macro_rules! fixture {
        ($name:literal) => {
            include_str!(concat!("../../tests/data/bvh/", $name))
        };
    }

    const VALID: &str = fixture!("valid_small.bvh");
    const ODD: &str = fixture!("odd_valid_crlf.bvh");

    fn one_joint(channels: &str, values: &str) -> Clip {
        let text = format!(
            "HIERARCHY\nROOT J\n{{\nOFFSET 0 0 0\nCHANNELS 3 {channels}\n}}\n\
             MOTION\nFrames: 1\nFrame Time: 0.01\n{values}\n"
        );
        Clip::parse(&text).unwrap()
    }

    fn rot(axis: usize, deg: f64) -> UnitQuaternion<f64> {
        let a = [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()][axis];
        UnitQuaternion::from_axis_angle(&a, deg.to_radians())
    }

    fn root_rotation(clip: &Clip) -> UnitQuaternion<f64> {
        let mut out = Vec::new();
        clip.world_poses_at(0.0, 1.0, &mut out);
        out[0].rotation
    }

    #[test]
    fn rotation_channel_order_is_the_product_in_file_order() {
        let (a, b, c) = (30.0, -50.0, 70.0);
        // (channel line, axes in that order)
        let cases = [
            ("Zrotation Xrotation Yrotation", [2, 0, 1]),
            ("Xrotation Yrotation Zrotation", [0, 1, 2]),
            ("Yrotation Xrotation Zrotation", [1, 0, 2]),
            ("Zrotation Yrotation Xrotation", [2, 1, 0]),
        ];
        for (line, axes) in cases {
            let clip = one_joint(line, &format!("{a} {b} {c}"));
            let want = rot(axes[0], a) * rot(axes[1], b) * rot(axes[2], c);
            let got = root_rotation(&clip);
            assert!(got.angle_to(&want) < 1e-12, "{line}: {got:?} vs {want:?}");
            // The reverse product is different, so the test can tell orders apart.
            let reversed = rot(axes[2], c) * rot(axes[1], b) * rot(axes[0], a);
            assert!(got.angle_to(&reversed) > 0.1, "{line}");
        }
        // A single known rotation: Z by 90° takes +X to +Y (right-handed, degrees).
        let clip = one_joint("Zrotation Xrotation Yrotation", "90 0 0");
        let v = root_rotation(&clip) * Vector3::x();
        assert!((v - Vector3::y()).norm() < 1e-12, "{v:?}");
    }

    #[test]
    fn three_and_six_channel_joints_and_end_site() {
        let clip = Clip::parse(VALID).unwrap();
        assert_eq!(clip.joint_names(), ["Hips", "Head"]);
        assert_eq!(clip.joints[0].channels.len(), 6);
        assert_eq!(clip.joints[1].channels.len(), 3);
        assert_eq!(clip.joints[1].parent, Some(0));
        assert_eq!(clip.joints[1].end_site, Some(Vector3::new(0.0, 0.5, 0.0)));
        assert_eq!(clip.frame_count(), 3);
        assert_eq!(clip.channels_per_frame(), 9);
        assert!((clip.duration_s() - 2.0 * 0.0333333).abs() < 1e-15);
        assert_eq!(clip.joint_index("Head"), Some(1));
        assert_eq!(clip.joint_index("head"), None);

        // Frame 2: root Z 20°, head Z 10°, no translation; units 2 m per unit.
        let mut poses = Vec::new();
        clip.world_poses_at_frame(2, 2.0, &mut poses);
        let r0 = rot(2, 20.0);
        assert!(poses[0].rotation.angle_to(&r0) < 1e-12);
        let head_pos = r0 * Vector3::new(0.0, 2.0, 0.0);
        assert!((poses[1].translation.vector - head_pos).norm() < 1e-12);
        assert!(poses[1].rotation.angle_to(&(r0 * rot(2, 10.0))) < 1e-12);
        let tip = clip.end_site_world(1, &poses, 2.0).unwrap();
        let want = head_pos + r0 * rot(2, 10.0) * Vector3::new(0.0, 1.0, 0.0);
        assert!((tip.coords - want).norm() < 1e-12);
        assert_eq!(clip.end_site_world(0, &poses, 2.0), None);
        // The single-joint walk agrees with the full pass.
        let one = clip.joint_world_at(1, 2.0 * 0.0333333, 2.0).unwrap();
        assert!((one.translation.vector - poses[1].translation.vector).norm() < 1e-12);
        assert_eq!(clip.joint_world_at(7, 0.0, 1.0), None);
    }

    #[test]
    fn position_channels_add_to_the_offset_and_scale() {
        let text = "HIERARCHY\nROOT R\n{\nOFFSET 1 2 3\n\
                    CHANNELS 6 Yrotation Xposition Zposition Xrotation Yposition Zrotation\n}\n\
                    MOTION\nFrames: 1\nFrame Time: 0.1\n90 10 30 0 20 0\n";
        let clip = Clip::parse(text).unwrap();
        let mut out = Vec::new();
        clip.world_poses_at(0.0, 0.5, &mut out);
        assert!((out[0].translation.vector - Vector3::new(5.5, 11.0, 16.5)).norm() < 1e-12);
        assert!(out[0].rotation.angle_to(&rot(1, 90.0)) < 1e-12);
    }

    #[test]
    fn odd_but_valid_file_with_tabs_crlf_and_spaces() {
        assert!(ODD.contains("\r\n"), "fixture must keep its CRLF line ends");
        let clip = Clip::parse(ODD).unwrap();
        assert_eq!(clip.joint_names(), ["Hips", "Left Upper Arm", "Spine", "Marker"]);
        assert_eq!(clip.joints[3].parent, Some(2));
        assert!(clip.joints[3].channels.is_empty());
        assert_eq!(
            clip.joints[2].channels,
            [
                Channel::Zrotation,
                Channel::Xposition,
                Channel::Yrotation,
                Channel::Yposition,
                Channel::Xrotation,
                Channel::Zposition
            ]
        );
        assert_eq!(clip.joints[2].end_site, Some(Vector3::new(0.0, 1.0, 0.0)));
        assert_eq!(clip.frame_count(), 2);
        assert_eq!(clip.frame_time_s, 0.5);
        assert_eq!(clip.frame(1).unwrap()[3], 90.0);
        // Spine at frame 1: Rz(30) · Ry(0) · Rx(0), translated by offset + (0.1, 0.2, 0.3),
        // under a root rotated Rz(90), positioned at (1, 2, 3).
        let mut out = Vec::new();
        clip.world_poses_at(0.5, 1.0, &mut out);
        let r0 = rot(2, 90.0);
        let spine = Vector3::new(1.0, 2.0, 3.0) + r0 * Vector3::new(0.1, 1.2, 0.3);
        assert!((out[2].translation.vector - spine).norm() < 1e-12);
        assert!(out[2].rotation.angle_to(&(r0 * rot(2, 30.0))) < 1e-12);
        // The LF version of the same text gives the same clip.
        let lf = Clip::parse(&ODD.replace("\r\n", "\n")).unwrap();
        assert_eq!(lf.joints, clip.joints);
        assert_eq!(lf.frames, clip.frames);
        // And CRLF on the plain fixture too.
        let crlf = Clip::parse(&VALID.replace('\n', "\r\n")).unwrap();
        assert_eq!(crlf.frames, Clip::parse(VALID).unwrap().frames);
    }

    #[test]
    fn interpolation_halfway_is_slerp_and_lerp() {
        let text = "HIERARCHY\nROOT R\n{\nOFFSET 0 0 0\n\
                    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n}\n\
                    MOTION\nFrames: 2\nFrame Time: 0.1\n\
                    0 0 0 10 20 30\n1 -2 4 100 -40 60\n";
        let clip = Clip::parse(text).unwrap();
        let q = |z: f64, x: f64, y: f64| rot(2, z) * rot(0, x) * rot(1, y);
        let (q0, q1) = (q(10.0, 20.0, 30.0), q(100.0, -40.0, 60.0));
        let mut out = Vec::new();
        for (t, w) in [(0.05, 0.5), (0.025, 0.25), (0.0, 0.0), (0.1, 1.0)] {
            clip.world_poses_at(t, 1.0, &mut out);
            let want = q0.slerp(&q1, w);
            assert!(out[0].rotation.angle_to(&want) < 1e-9, "t = {t}");
            let p = Vector3::new(1.0, -2.0, 4.0) * w;
            assert!((out[0].translation.vector - p).norm() < 1e-12, "t = {t}");
        }
        // Clamped outside the clip, NaN at the start.
        clip.world_poses_at(-3.0, 1.0, &mut out);
        assert!(out[0].rotation.angle_to(&q0) < 1e-12);
        clip.world_poses_at(f64::NAN, 1.0, &mut out);
        assert!(out[0].rotation.angle_to(&q0) < 1e-12);
        clip.world_poses_at(99.0, 1.0, &mut out);
        assert!(out[0].rotation.angle_to(&q1) < 1e-12);
        clip.world_poses_at(f64::INFINITY, 1.0, &mut out);
        assert!(out[0].rotation.angle_to(&q1) < 1e-12);
    }

    #[test]
    fn slerp_never_panics_and_takes_the_short_way() {
        let a = UnitQuaternion::identity();
        let b = UnitQuaternion::new_unchecked(-a.into_inner());
        // Antipodal representations of the same rotation: nalgebra's slerp would panic.
        assert!(slerp(&a, &b, 0.5).angle() < 1e-12);
        let c = rot(1, 350.0);
        assert!((slerp(&a, &c, 0.5).angle() - 5f64.to_radians()).abs() < 1e-12);
    }

    /// Each broken fixture: (text, line, what the message must say).
    const BROKEN: &[(&str, &str, usize, &[&str])] = &[
        (
            "truncated",
            fixture!("broken_truncated.bvh"),
            21,
            &["expected 3 frame lines", "found 2", "truncated"],
        ),
        (
            "channel count",
            fixture!("broken_channel_count.bvh"),
            20,
            &["frame 2", "expected 9 values", "found 8"],
        ),
        (
            "unknown keyword",
            fixture!("broken_unknown_keyword.bvh"),
            6,
            &[r#"expected "JOINT", "End Site" or "}", found "JIONT""#],
        ),
        (
            "misspelt OFFSET",
            fixture!("broken_misspelt_offset.bvh"),
            8,
            &[r#"expected "OFFSET", found "OFSET""#],
        ),
        (
            "missing {",
            fixture!("broken_missing_brace.bvh"),
            7,
            &[r#"expected "{", found "OFFSET""#],
        ),
        (
            "non-numeric",
            fixture!("broken_non_numeric.bvh"),
            20,
            &["frame 2, value 5", r#"expected a number, found "abc""#],
        ),
        (
            "Frames: -1",
            fixture!("broken_negative_frames.bvh"),
            17,
            &["expected a frame count of at least 1", r#""-1""#],
        ),
        ("NaN", fixture!("broken_nan.bvh"), 20, &[r#"expected a finite number, found "NaN""#]),
        (
            "inf offset",
            fixture!("broken_inf_offset.bvh"),
            8,
            &["OFFSET", "expected a finite number"],
        ),
        (
            "zero frame time",
            fixture!("broken_zero_frame_time.bvh"),
            18,
            &["expected a positive frame time"],
        ),
        (
            "duplicate name",
            fixture!("broken_duplicate_name.bvh"),
            6,
            &[r#"duplicate joint name "Hips""#, "line 2"],
        ),
        (
            "extra data",
            fixture!("broken_extra_data.bvh"),
            22,
            &["expected end of file after 3 frames"],
        ),
        (
            "two roots",
            fixture!("broken_two_roots.bvh"),
            16,
            &[r#"expected "MOTION", found "ROOT""#, "multiple roots"],
        ),
        (
            "missing }",
            fixture!("broken_missing_close.bvh"),
            15,
            &[r#"expected "}" to close joint "Hips""#, "found \"MOTION\""],
        ),
        (
            "channel name",
            fixture!("broken_channel_name.bvh"),
            9,
            &["expected a channel name", r#"found "Wrotation""#],
        ),
        (
            "CHANNELS count",
            fixture!("broken_bad_channel_count.bvh"),
            9,
            &["expected 3 channel names", "found 2"],
        ),
    ];

    #[test]
    fn broken_fixtures_name_line_and_expectation() {
        for (what, text, line, needles) in BROKEN {
            let err = Clip::parse(text).expect_err(what);
            assert_eq!(err.line, *line, "{what}: {err}");
            for n in *needles {
                assert!(err.message.contains(n), "{what}: {err:?} lacks {n:?}");
            }
            assert!(err.to_string().starts_with(&format!("line {line}: ")), "{what}: {err}");
        }
        // The same errors survive CRLF line ends (line numbers count CRLF lines once).
        for (what, text, line, _) in BROKEN {
            let err = Clip::parse(&text.replace('\n', "\r\n")).expect_err(what);
            assert_eq!(err.line, *line, "{what} (CRLF): {err}");
        }
    }

    #[test]
    fn other_rejections() {
        let cases: &[(&str, usize, &str)] = &[
            ("", 1, r#"expected "HIERARCHY", found end of file"#),
            ("HIERARCHY\nJOINT A\n", 2, r#"expected "ROOT", found "JOINT""#),
            ("HIERARCHY\nROOT\n", 2, "expected a joint name"),
            ("HIERARCHY\nROOT A {\r{\n", 2, "expected one \"{\" after the joint name"),
            ("HIERARCHY\nROOT A { {\n", 2, "expected one \"{\" after the joint name"),
            ("HIERARCHY\nROOT A\n{\nOFFSET 0 0\n", 4, "expected 3 numbers after \"OFFSET\", found 2"),
            ("HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 7\n", 5, "from 0 to 6"),
            ("HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 2 Xposition Xposition\n", 5, "duplicate position channel"),
            ("HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n", 6, "found end of file"),
            (
                "HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\nEnd Site\n{\nOFFSET 0 0 0\n}\n\
                 End Site\n",
                10,
                "already has an End Site",
            ),
            ("HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: x\n", 8, "whole number"),
            ("HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 0\n", 8, "at least 1"),
            ("HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 1\nFrame Time: -1\n", 9, "positive"),
            ("HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 1\nTime: 1\n", 9, "Frame Time"),
            ("HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 1\nFrame Time: 1\n7\n", 10, "end of file"),
        ];
        for (text, line, needle) in cases {
            let err = Clip::parse(text).expect_err(text);
            assert_eq!(err.line, *line, "{text:?}: {err}");
            assert!(err.message.contains(needle), "{text:?}: {err}");
        }
        // Frames: claims far more than the file holds: a clean error, no huge allocation.
        let text = VALID.replace("Frames: 3", "Frames: 9000000000000000000");
        assert!(Clip::parse(&text).unwrap_err().message.contains("truncated"));
    }

    #[test]
    fn load_names_the_path() {
        let err = Clip::load(Path::new("/nonexistent/dir/clip.bvh")).unwrap_err();
        assert_eq!(err.line, 0);
        let shown = err.to_string();
        assert!(
            shown.contains("/nonexistent/dir/clip.bvh") && shown.contains("cannot read"),
            "{shown}"
        );
    }

    #[test]
    fn new_validates() {
        let good = Clip::parse(VALID).unwrap();
        let j = good.joints.clone();
        let f = good.frames.clone();
        assert!(Clip::new(j.clone(), 0.1, 3, f.clone()).is_ok());
        assert!(Clip::new(j.clone(), 0.0, 3, f.clone()).is_err());
        assert!(Clip::new(j.clone(), 0.1, 2, f.clone()).is_err());
        assert!(Clip::new(j.clone(), 0.1, 0, vec![]).is_err());
        let mut bad = j.clone();
        bad[1].parent = Some(1);
        assert!(Clip::new(bad, 0.1, 3, f.clone()).is_err());
        let mut bad = j.clone();
        bad[1].name = "Hips".into();
        assert!(Clip::new(bad, 0.1, 3, f.clone()).is_err());
        let mut bad = j.clone();
        bad[1].name = " padded".into();
        assert!(Clip::new(bad, 0.1, 3, f.clone()).is_err());
        let mut nan = f;
        nan[4] = f64::NAN;
        assert!(Clip::new(j, 0.1, 3, nan).is_err());
    }

    fn same(a: &Clip, b: &Clip) {
        assert_eq!(a.joints, b.joints);
        assert_eq!(a.frames, b.frames);
        assert_eq!(a.frame_count, b.frame_count);
        assert_eq!(a.frame_time, b.frame_time);
    }

    #[test]
    fn fuzz_regression_brace_at_end_of_name() {
        // Found by fuzz/bvh_parse: "JOINT Sp-ne {\r{" once parsed to a joint named "Sp-ne {",
        // which the writer could not express.
        let err = Clip::parse(fixture!("fuzz_brace_in_name.bvh")).unwrap_err();
        assert!(err.message.contains("expected one \"{\" after the joint name"), "{err}");
    }

    #[test]
    fn writer_round_trips() {
        for text in [VALID, ODD] {
            let clip = Clip::parse(text).unwrap();
            same(&clip, &Clip::parse(&clip.to_bvh()).unwrap());
        }
    }

    #[test]
    fn memory_follows_the_data_not_joints_times_frames() {
        let clip = Clip::parse(ODD).unwrap();
        // Hips, "Left Upper Arm" and Spine rotate; Marker has no channels.
        assert_eq!(clip.rotating, 3);
        assert_eq!(clip.rotations.len(), 2 * 3);
        // Many channel-less joints and many frames: a small file must stay small in memory
        // (and the duplicate-name check must not be quadratic).
        let mut text = String::from("HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n");
        for i in 0..20_000 {
            text.push_str(&format!("JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 0\n}}\n"));
        }
        text.push_str("}\nMOTION\nFrames: 50000\nFrame Time: 0.01\n");
        text.push_str(&"1\n".repeat(50_000));
        let clip = Clip::parse(&text).unwrap();
        assert_eq!(clip.joints.len(), 20_001);
        assert_eq!(clip.rotations.len(), 50_000);
    }

    /// Small mutations of a valid file: deleting, inserting or replacing characters, lines or
    /// tokens.
    #[derive(Debug, Clone)]
    enum Edit {
        DeleteChars(usize, usize),
        Insert(usize, String),
        DeleteLine(usize),
        DuplicateLine(usize),
        ReplaceToken(usize, String),
        Truncate(usize),
    }

    fn apply(text: &str, edits: &[Edit]) -> String {
        let mut s: Vec<char> = text.chars().collect();
        for e in edits {
            let n = s.len().max(1);
            match e {
                Edit::DeleteChars(at, len) => {
                    let at = at % n;
                    let end = (at + len).min(s.len());
                    s.drain(at.min(s.len())..end);
                }
                Edit::Insert(at, what) => {
                    let at = at % (s.len() + 1);
                    s.splice(at..at, what.chars());
                }
                Edit::Truncate(at) => s.truncate(at % n),
                Edit::DeleteLine(k) | Edit::DuplicateLine(k) => {
                    let text: String = s.iter().collect();
                    let mut lines: Vec<&str> = text.split('\n').collect();
                    let k = k % lines.len();
                    if matches!(e, Edit::DeleteLine(_)) {
                        lines.remove(k);
                    } else {
                        lines.insert(k, lines[k]);
                    }
                    s = lines.join("\n").chars().collect();
                }
                Edit::ReplaceToken(k, with) => {
                    let text: String = s.iter().collect();
                    let toks: Vec<&str> = text.split_inclusive(char::is_whitespace).collect();
                    let k = k % toks.len().max(1);
                    let out: String = toks
                        .iter()
                        .enumerate()
                        .map(|(i, t)| if i == k { format!("{with} ") } else { t.to_string() })
                        .collect();
                    s = out.chars().collect();
                }
            }
        }
        s.into_iter().collect()
    }

    fn edit() -> impl Strategy<Value = Edit> {
        let token = prop_oneof![
            Just("{".to_string()),
            Just("}".to_string()),
            Just("JOINT X".to_string()),
            Just("End Site".to_string()),
            Just("ROOT".to_string()),
            Just("MOTION".to_string()),
            Just("nan".to_string()),
            Just("-1".to_string()),
            Just("1e999".to_string()),
            Just("CHANNELS 6".to_string()),
            "[ -~\t\r\n]{0,8}",
        ];
        prop_oneof![
            (any::<usize>(), 0usize..20).prop_map(|(a, l)| Edit::DeleteChars(a, l)),
            (any::<usize>(), token.clone()).prop_map(|(a, t)| Edit::Insert(a, t)),
            any::<usize>().prop_map(Edit::DeleteLine),
            any::<usize>().prop_map(Edit::DuplicateLine),
            (any::<usize>(), token).prop_map(|(k, t)| Edit::ReplaceToken(k, t)),
            any::<usize>().prop_map(Edit::Truncate),
        ]
    }

    /// Whatever parses must also work in FK without panicking.
    fn exercise(clip: &Clip) {
        let mut out = Vec::new();
        for t in [-1.0, 0.0, clip.duration_s() * 0.37, clip.duration_s(), f64::NAN, 1e300] {
            clip.world_poses_at(t, 0.01, &mut out);
            assert_eq!(out.len(), clip.joints.len());
        }
        let _ = clip.joint_world_at(clip.joints.len() - 1, 0.5, 1.0);
        let _ = clip.end_site_world(0, &out, 1.0);
    }

    proptest! {
        #[test]
        fn arbitrary_text_never_panics(text in "\\PC*") {
            if let Ok(clip) = Clip::parse(&text) {
                exercise(&clip);
            }
        }

        #[test]
        fn bvh_like_text_never_panics(
            lines in proptest::collection::vec(
                prop_oneof![
                    Just("HIERARCHY".to_string()), Just("ROOT A".to_string()),
                    Just("JOINT B".to_string()), Just("{".to_string()), Just("}".to_string()),
                    Just("OFFSET 0 1 0".to_string()), Just("CHANNELS 3 Xrotation Yrotation Zrotation".to_string()),
                    Just("End Site".to_string()), Just("MOTION".to_string()),
                    Just("Frames: 2".to_string()), Just("Frame Time: 0.1".to_string()),
                    Just("0 0 0".to_string()), Just("1 2 3 4 5 6".to_string()), "[ -~]{0,12}",
                ],
                0..40,
            )
        ) {
            if let Ok(clip) = Clip::parse(&lines.join("\n")) {
                exercise(&clip);
            }
        }

        #[test]
        fn corrupted_valid_files_never_panic(
            which in 0usize..2,
            crlf in any::<bool>(),
            edits in proptest::collection::vec(edit(), 1..4),
        ) {
            let base = [VALID, ODD][which];
            let base = if crlf { base.to_string() } else { base.replace("\r\n", "\n") };
            let text = apply(&base, &edits);
            match Clip::parse(&text) {
                Ok(clip) => exercise(&clip),
                Err(e) => {
                    // An error always points into the file (or just past its end).
                    prop_assert!(e.line >= 1 && e.line <= text.lines().count() + 1, "{e}");
                    prop_assert!(!e.message.is_empty());
                }
            }
        }

        #[test]
        fn random_clips_round_trip(
            parents in proptest::collection::vec(any::<proptest::sample::Index>(), 0..8),
            chans in proptest::collection::vec(proptest::sample::subsequence(Channel::ALL.to_vec(), 0..=6), 9),
            frames in 1usize..4,
            seed in any::<u64>(),
        ) {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut joints = vec![Joint {
                name: "root".into(), parent: None, offset: Vector3::zeros(),
                channels: chans[0].clone(), end_site: None,
            }];
            for (i, p) in parents.iter().enumerate() {
                // Parents among the earlier joints; depth-first order holds when the parent
                // is the previous joint or one of its ancestors, so pick along that path.
                let mut path = vec![i];
                while let Some(q) = joints[*path.last().unwrap()].parent { path.push(q); }
                let parent = path[p.index(path.len())];
                joints.push(Joint {
                    name: format!("j {i}"), parent: Some(parent),
                    offset: Vector3::new(rng.gen(), rng.gen(), rng.gen()),
                    channels: chans[i + 1].clone(),
                    end_site: rng.gen_bool(0.5).then(|| Vector3::new(rng.gen(), -1.5, 0.0)),
                });
            }
            let per: usize = joints.iter().map(|j| j.channels.len()).sum();
            let values: Vec<f64> = (0..per * frames).map(|_| rng.gen_range(-720.0..720.0)).collect();
            let clip = Clip::new(joints, 1.0 / 120.0, frames, values).unwrap();
            let back = Clip::parse(&clip.to_bvh()).unwrap();
            same(&clip, &back);
            exercise(&back);
        }
    }
}
