//! Ground-truth human motion for the simulator: BVH clips, procedural clips, and the mapping
//! of their joints onto the canonical humanoid segments.
//!
//! # Contract
//!
//! - **Frames.** A clip's world *is* the runtime's stage space: +Y up, right-handed, metres
//!   after multiplying the clip's lengths by `units_to_m`. A BVH figure in its rest pose faces
//!   +Z with its left towards +X. Poses are `stage_from_segment` / `world_from_joint`
//!   ([`nalgebra::Isometry3<f64>`]), mapping segment coordinates into the stage.
//! - **Units.** BVH files use any length unit; [`default_units_to_m`] gives the factor for the
//!   shared clips (`data/motion/README.md`) and guesses it for others. Angles in files are
//!   degrees; everything returned here is metres and radians.
//! - **Time.** `f64` seconds. Clip functions take seconds from the clip's first frame;
//!   [`Motion`] takes seconds from the start of the scenario and maps them into the clip
//!   (`start_s` offset, looping or clamping). The simulator converts to the engine's i64
//!   nanoseconds at its boundary; nothing here reads a clock.
//! - **Modules.** [`bvh`]: parser, writer and forward kinematics. [`segments`]: the canonical
//!   segments and [`SegmentMap`]. [`procedural`]: synthetic clips with canonical joint names.

pub mod bvh;
pub mod procedural;
pub mod segments;

use std::collections::BTreeMap;
use std::ops::Index;
use std::path::Path;

use nalgebra::Isometry3;

pub use bvh::{BvhError, Channel, Clip, Joint};
pub use procedural::{generate, ProceduralError, GENERATORS};
pub use segments::{MapError, MapSource, Segment, SegmentMap, SEGMENT_COUNT};

/// Why a [`Motion`] could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error(transparent)]
    Bvh(#[from] BvhError),
    #[error(transparent)]
    Map(#[from] MapError),
    #[error(transparent)]
    Procedural(#[from] ProceduralError),
    #[error("units_to_m must be a positive number of metres per clip unit, found {0}")]
    Units(f64),
    #[error("start_s = {start_s} is outside the clip, which lasts {duration_s} s")]
    Start { start_s: f64, duration_s: f64 },
}

/// A clip played as a scenario's ground-truth body motion.
#[derive(Debug, Clone)]
pub struct Motion {
    clip: Clip,
    map: SegmentMap,
    units_to_m: f64,
    start_s: f64,
    looped: bool,
}

/// The stage poses of all segments at one time, from [`Motion::all_segment_poses`]. Reuse one
/// buffer across calls: it holds the joint scratch space so the hot path never allocates.
#[derive(Debug, Clone)]
pub struct SegmentPoses {
    segments: [Isometry3<f64>; SEGMENT_COUNT],
    joints: Vec<Isometry3<f64>>,
}

impl Default for SegmentPoses {
    fn default() -> Self {
        SegmentPoses { segments: [Isometry3::identity(); SEGMENT_COUNT], joints: Vec::new() }
    }
}

impl SegmentPoses {
    pub fn new() -> SegmentPoses {
        SegmentPoses::default()
    }

    /// `stage_from_segment` for one segment.
    pub fn get(&self, seg: Segment) -> &Isometry3<f64> {
        &self.segments[seg.index()]
    }

    /// All segments, indexed by [`Segment::index`].
    pub fn as_array(&self) -> &[Isometry3<f64>; SEGMENT_COUNT] {
        &self.segments
    }

    /// `world_from_joint` of every clip joint at the same time.
    pub fn joints(&self) -> &[Isometry3<f64>] {
        &self.joints
    }
}

impl Index<Segment> for SegmentPoses {
    type Output = Isometry3<f64>;
    fn index(&self, seg: Segment) -> &Isometry3<f64> {
        self.get(seg)
    }
}

impl Motion {
    /// Plays `clip` mapped by `map`. `start_s` is the offset into the clip of scenario time 0;
    /// with `looped` the clip plays again from `start_s` when it ends, otherwise it holds its
    /// last frame.
    pub fn new(
        clip: Clip,
        map: SegmentMap,
        units_to_m: f64,
        start_s: f64,
        looped: bool,
    ) -> Result<Motion, MotionError> {
        if !(units_to_m.is_finite() && units_to_m > 0.0) {
            return Err(MotionError::Units(units_to_m));
        }
        let duration_s = clip.duration_s();
        if !(start_s >= 0.0 && start_s <= duration_s) {
            return Err(MotionError::Start { start_s, duration_s });
        }
        Ok(Motion { clip, map, units_to_m, start_s, looped })
    }

    /// Loads a BVH file and maps it. `units_to_m: None` uses [`default_units_to_m`].
    pub fn from_bvh(
        path: &Path,
        units_to_m: Option<f64>,
        overrides: &BTreeMap<String, String>,
        start_s: f64,
        looped: bool,
    ) -> Result<Motion, MotionError> {
        let clip = Clip::load(path)?;
        let map = SegmentMap::for_clip(&clip, overrides)?;
        let units = units_to_m.unwrap_or_else(|| default_units_to_m(path, &clip));
        Motion::new(clip, map, units, start_s, looped)
    }

    /// A procedural clip ([`procedural::generate`]) of `duration_s` seconds, in metres.
    pub fn procedural(
        name: &str,
        duration_s: f64,
        seed: u64,
        overrides: &BTreeMap<String, String>,
        looped: bool,
    ) -> Result<Motion, MotionError> {
        let clip = generate(name, duration_s, seed)?;
        let map = SegmentMap::for_clip(&clip, overrides)?;
        Motion::new(clip, map, 1.0, 0.0, looped)
    }

    pub fn clip(&self) -> &Clip {
        &self.clip
    }

    pub fn map(&self) -> &SegmentMap {
        &self.map
    }

    pub fn units_to_m(&self) -> f64 {
        self.units_to_m
    }

    pub fn start_s(&self) -> f64 {
        self.start_s
    }

    pub fn looped(&self) -> bool {
        self.looped
    }

    /// Length of one pass: from `start_s` to the clip's end, seconds.
    pub fn duration_s(&self) -> f64 {
        self.clip.duration_s() - self.start_s
    }

    /// The clip time shown at scenario time `t_s`. Times before 0 (or NaN) show the first
    /// pose; past the end, a looped motion wraps into `[start_s, clip end)` and an unlooped
    /// one holds the last frame. Looping jumps back to `start_s`: clips are not blended.
    pub fn clip_time(&self, t_s: f64) -> f64 {
        let end = self.clip.duration_s();
        if t_s.is_nan() || t_s <= 0.0 {
            return self.start_s;
        }
        let span = end - self.start_s;
        if self.looped && span > 0.0 {
            self.start_s + t_s % span
        } else {
            (self.start_s + t_s).min(end)
        }
    }

    /// `stage_from_segment` at scenario time `t_s`. Walks only the segment's ancestors, no
    /// allocation; for many segments at once use [`Motion::all_segment_poses`].
    pub fn segment_pose(&self, seg: Segment, t_s: f64) -> Isometry3<f64> {
        self.clip
            .joint_world_at(self.map.joint(seg), self.clip_time(t_s), self.units_to_m)
            .unwrap_or_else(Isometry3::identity)
    }

    /// Every segment's pose at `t_s`, with one forward-kinematics pass over the skeleton.
    pub fn all_segment_poses(&self, t_s: f64, out: &mut SegmentPoses) {
        self.clip.world_poses_at(self.clip_time(t_s), self.units_to_m, &mut out.joints);
        for s in Segment::ALL {
            out.segments[s.index()] =
                out.joints.get(self.map.joint(s)).copied().unwrap_or_else(Isometry3::identity);
        }
    }

    /// `world_from_joint` of a clip joint by index at scenario time `t_s`; `None` if out of
    /// range.
    pub fn joint_pose_by_index(&self, joint: usize, t_s: f64) -> Option<Isometry3<f64>> {
        self.clip.joint_world_at(joint, self.clip_time(t_s), self.units_to_m)
    }

    /// Joint index for a canonical segment name or one of the clip's own joint names.
    pub fn resolve(&self, name: &str) -> Option<usize> {
        self.map.resolve(name)
    }
}

/// Leg length (hips joint to the lowest joint of the rest skeleton) assumed by the unit guess.
const ASSUMED_LEG_M: f64 = 0.9;

/// The BVH length unit in metres for a clip: the table of `data/motion/README.md` by file
/// name (`cmu_01_01` → 0.0564, `cmu_131_*` → 1.0), otherwise a guess from the rest skeleton's
/// hip-to-foot height assuming a ~0.9 m leg, rounded to metres, centimetres, inches or
/// millimetres when one is within 35 %, else the raw estimate to three significant digits
/// (CMU's own unit, 0.0564 m, is such a case).
pub fn default_units_to_m(path: &Path, clip: &Clip) -> f64 {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    if stem == "cmu_01_01" {
        return 0.0564;
    }
    if stem.starts_with("cmu_131_") {
        return 1.0;
    }
    guess_units_to_m(clip)
}

/// The rest-skeleton guess behind [`default_units_to_m`].
pub fn guess_units_to_m(clip: &Clip) -> f64 {
    let rest = clip.rest_positions();
    let hips_y = rest.first().map_or(0.0, |p| p.y);
    let lowest = rest.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
    let leg = hips_y - lowest;
    if !(leg.is_finite() && leg > 0.0) {
        return 1.0;
    }
    let raw = ASSUMED_LEG_M / leg;
    let best = [1.0, 0.01, 0.0254, 0.001]
        .into_iter()
        .min_by(|a, b| (raw / a).ln().abs().total_cmp(&(raw / b).ln().abs()))
        .unwrap_or(1.0);
    if (raw / best).ln().abs() < 1.35f64.ln() {
        return best;
    }
    let mag = 10f64.powf(raw.log10().floor() - 2.0);
    (raw / mag).round() * mag
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reach() -> Motion {
        Motion::procedural("reach", 2.0, 4, &BTreeMap::new(), true).unwrap()
    }

    #[test]
    fn clip_time_loops_or_clamps() {
        let clip = generate("idle", 2.0, 1).unwrap();
        let map = SegmentMap::for_clip(&clip, &BTreeMap::new()).unwrap();
        let looped = Motion::new(clip.clone(), map.clone(), 1.0, 0.5, true).unwrap();
        assert_eq!(looped.duration_s(), 1.5);
        assert_eq!(looped.clip_time(0.0), 0.5);
        assert!((looped.clip_time(1.0) - 1.5).abs() < 1e-12);
        assert!((looped.clip_time(1.6) - 0.6).abs() < 1e-12);
        assert!((looped.clip_time(1.5 * 7.0 + 0.25) - 0.75).abs() < 1e-9);
        assert_eq!(looped.clip_time(-3.0), 0.5);
        assert_eq!(looped.clip_time(f64::NAN), 0.5);
        let once = Motion::new(clip, map, 1.0, 0.5, false).unwrap();
        assert!((once.clip_time(1.0) - 1.5).abs() < 1e-12);
        assert_eq!(once.clip_time(100.0), 2.0);
        assert_eq!(once.clip_time(f64::INFINITY), 2.0);
        // The pose follows the clip time.
        let p = looped.segment_pose(Segment::Head, 1.6);
        let q = looped.clip().joint_world_at(looped.map().joint(Segment::Head), 0.6, 1.0).unwrap();
        assert!((p.translation.vector - q.translation.vector).norm() < 1e-12);
    }

    #[test]
    fn batch_single_and_by_index_agree() {
        let m = reach();
        let mut all = SegmentPoses::new();
        for t in [0.0, 0.3337, 1.9, 2.7] {
            m.all_segment_poses(t, &mut all);
            let cap = all.joints().len();
            for s in Segment::ALL {
                let one = m.segment_pose(s, t);
                let by_index = m.joint_pose_by_index(m.map().joint(s), t).unwrap();
                for other in [&one, &by_index] {
                    assert!((all[s].translation.vector - other.translation.vector).norm() < 1e-12);
                    assert!(all[s].rotation.angle_to(&other.rotation) < 1e-12);
                }
            }
            assert_eq!(all.joints().len(), cap);
        }
        assert_eq!(m.joint_pose_by_index(99, 0.0), None);
        assert_eq!(m.resolve("left_hand"), m.clip().joint_index("left_hand"));
        assert_eq!(m.resolve("nope"), None);
    }

    #[test]
    fn motion_rejects_bad_parameters() {
        let clip = generate("idle", 1.0, 1).unwrap();
        let map = SegmentMap::for_clip(&clip, &BTreeMap::new()).unwrap();
        for u in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = Motion::new(clip.clone(), map.clone(), u, 0.0, true).unwrap_err();
            assert!(matches!(e, MotionError::Units(_)));
        }
        for s in [-0.1, 1.5, f64::NAN] {
            let e = Motion::new(clip.clone(), map.clone(), 1.0, s, true).unwrap_err();
            assert!(e.to_string().contains("outside the clip"), "{e}");
        }
        let e = Motion::from_bvh(Path::new("/nonexistent.bvh"), None, &BTreeMap::new(), 0.0, true)
            .unwrap_err();
        assert!(e.to_string().contains("/nonexistent.bvh"), "{e}");
        let e = Motion::procedural("jump", 1.0, 1, &BTreeMap::new(), true).unwrap_err();
        assert!(e.to_string().contains("reach"), "{e}");
    }

    /// The procedural skeleton (metres) rescaled to another unit.
    fn scaled(metres_per_unit: f64) -> Clip {
        let c = generate("idle", 0.1, 1).unwrap();
        let mut joints = c.joints.clone();
        for j in &mut joints {
            j.offset /= metres_per_unit;
            j.end_site = j.end_site.map(|e| e / metres_per_unit);
        }
        let frames: Vec<f64> =
            (0..c.frame_count()).flat_map(|f| c.frame(f).unwrap().to_vec()).collect();
        Clip::new(joints, c.frame_time_s, c.frame_count(), frames).unwrap()
    }

    #[test]
    fn units_table_and_guess() {
        let any = scaled(1.0);
        assert_eq!(default_units_to_m(Path::new("x/cmu_01_01.bvh"), &any), 0.0564);
        assert_eq!(default_units_to_m(Path::new("cmu_131_03.bvh"), &any), 1.0);
        assert_eq!(default_units_to_m(Path::new("mine.bvh"), &any), 1.0);
        for unit in [0.01, 0.0254, 0.001] {
            assert_eq!(guess_units_to_m(&scaled(unit)), unit);
        }
        // CMU's own unit fits none of the common ones: the raw estimate, 3 digits.
        let g = guess_units_to_m(&scaled(0.0564));
        assert!((g - 0.0564).abs() < 0.004 && g != 0.0254, "{g}");
        assert_eq!(g, (g * 1e4).round() / 1e4);
    }
}
