//! Every clip in the shared `data/motion/` folder loads, maps onto all canonical segments, and
//! gives plausible anatomy through forward kinematics.
//!
//! The folder sits beside the repository checkout (`../shared` from the workspace root); the
//! test fails, rather than skips, when it is missing, so that CI notices.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Vector3};
use xrfusion_engine::motion::{
    default_units_to_m, guess_units_to_m, Clip, MapSource, Motion, Segment, SegmentMap,
};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/motion");

const CMU_01: &str = "Hips LHipJoint LeftUpLeg LeftLeg LeftFoot LeftToeBase RHipJoint RightUpLeg \
    RightLeg RightFoot RightToeBase LowerBack Spine Spine1 Neck Neck1 Head LeftShoulder LeftArm \
    LeftForeArm LeftHand LeftFingerBase LFingers LThumb RightShoulder RightArm RightForeArm \
    RightHand RightFingerBase RFingers RThumb";
const CMU_131: &str = "Hips LHipJoint LeftHip LeftKnee LeftAnkle LeftToe RHipJoint RightHip \
    RightKnee RightAnkle RightToe lowerback Chest Chest2 lowerneck Neck Head LeftCollar \
    LeftShoulder LeftElbow LeftWrist lhand LFingers LThumb RightCollar RightShoulder RightElbow \
    RightWrist rhand RFingers RThumb";

/// (file, frames, joint names, units_to_m) from the folder's README.
const README: [(&str, usize, &str, f64); 4] = [
    ("cmu_01_01.bvh", 2752, CMU_01, 0.0564),
    ("cmu_131_01.bvh", 995, CMU_131, 1.0),
    ("cmu_131_02.bvh", 1248, CMU_131, 1.0),
    ("cmu_131_03.bvh", 1248, CMU_131, 1.0),
];

fn clip_paths() -> Vec<PathBuf> {
    let dir = Path::new(DIR);
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("bvh")))
        .collect();
    paths.sort();
    assert!(paths.len() >= README.len(), "expected the shared clips in {}", dir.display());
    paths
}

fn pos(poses: &[Isometry3<f64>], map: &SegmentMap, s: Segment) -> Vector3<f64> {
    poses[map.joint(s)].translation.vector
}

#[test]
fn shared_clips_match_their_readme() {
    let names: Vec<String> =
        clip_paths().iter().map(|p| p.file_name().unwrap().to_string_lossy().into()).collect();
    for (file, frames, joints, units) in README {
        assert!(names.iter().any(|n| n == file), "{file} missing from {DIR}");
        let path = Path::new(DIR).join(file);
        let clip = Clip::load(&path).unwrap();
        assert_eq!(clip.joint_names(), joints.split_whitespace().collect::<Vec<_>>(), "{file}");
        assert_eq!(clip.frame_count(), frames, "{file}");
        assert!((clip.frame_time_s - 1.0 / 120.0).abs() < 1e-5, "{file}: 120 Hz");
        let want = (frames - 1) as f64 * clip.frame_time_s;
        assert!((clip.duration_s() - want).abs() < 1e-12, "{file}");
        assert_eq!(default_units_to_m(&path, &clip), units, "{file}");
        // The rest-skeleton guess agrees with the README's unit to a few per cent.
        let guess = guess_units_to_m(&clip);
        assert!((guess / units - 1.0).abs() < 0.05, "{file}: guessed {guess}, README {units}");
        // The README says every channel line is ZYX or ZXY here, and joints are 3 or 6 channels.
        assert!(clip.joints.iter().all(|j| j.channels.len() == 3 || j.channels.len() == 6));
    }
}

#[test]
fn every_clip_maps_and_has_plausible_anatomy() {
    for path in clip_paths() {
        let file = path.file_name().unwrap().to_string_lossy().to_string();
        let clip = Clip::load(&path).unwrap();
        let units = default_units_to_m(&path, &clip);
        let map =
            SegmentMap::for_clip(&clip, &BTreeMap::new()).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert!(map.fallbacks().is_empty(), "{file}: {:?}", map.fallbacks());
        if README.iter().any(|r| r.0 == file) {
            assert!(Segment::ALL.iter().all(|&s| map.source(s) == MapSource::Table), "{file}");
        }
        // The name heuristics reach the same answer as the built-in table.
        let heuristic = SegmentMap::for_clip_heuristic(&clip).unwrap();
        for s in Segment::ALL {
            assert_eq!(
                clip.joints[heuristic.joint(s)].name,
                clip.joints[map.joint(s)].name,
                "{file}: heuristic and table disagree on {s}"
            );
        }

        let mut poses = Vec::new();
        clip.world_poses_at_frame(0, units, &mut poses);
        let p = |s| pos(&poses, &map, s);
        let hips = p(Segment::Hips);
        // The head joint is the base of the skull; the head's middle is halfway to its End
        // Site (the crown).
        let head = map.joint(Segment::Head);
        let crown = clip.end_site_world(head, &poses, units).expect("head End Site").coords;
        let head_mid = (p(Segment::Head) + crown) / 2.0;
        let rise = head_mid.y - hips.y;
        assert!((0.4..0.8).contains(&rise), "{file}: head {rise:.3} m above the hips");
        assert!(p(Segment::Head).y - hips.y > 0.35, "{file}");
        assert!(p(Segment::Neck).y > p(Segment::Chest).y, "{file}");
        for (foot, knee) in [
            (Segment::LeftFoot, Segment::LeftLowerLeg),
            (Segment::RightFoot, Segment::RightLowerLeg),
        ] {
            let drop = hips.y - p(foot).y;
            assert!((0.6..1.0).contains(&drop), "{file}: {foot} {drop:.3} m below the hips");
            assert!(p(knee).y < hips.y && p(knee).y > p(foot).y, "{file}: {knee}");
        }
        for (hand, elbow, shoulder) in [
            (Segment::LeftHand, Segment::LeftLowerArm, Segment::LeftUpperArm),
            (Segment::RightHand, Segment::RightLowerArm, Segment::RightUpperArm),
        ] {
            // CMU's skeletons have short forearms (0.185-0.196 m from elbow to wrist joint).
            let forearm = (p(hand) - p(elbow)).norm();
            assert!((0.15..0.35).contains(&forearm), "{file}: forearm {forearm:.3} m");
            let upper = (p(elbow) - p(shoulder)).norm();
            assert!((0.2..0.4).contains(&upper), "{file}: upper arm {upper:.3} m");
        }
        // Left is left: in the hips' frame (the figure's left is +X) the left hand, shoulder
        // and foot are on the +X side of their right counterparts.
        let in_hips = |s| (poses[0].inverse() * poses[map.joint(s)]).translation.vector;
        for (l, r) in [
            (Segment::LeftHand, Segment::RightHand),
            (Segment::LeftUpperArm, Segment::RightUpperArm),
            (Segment::LeftFoot, Segment::RightFoot),
        ] {
            // (cmu_131_01 starts in a crossed stance, right foot under the midline.)
            let (lx, rx) = (in_hips(l).x, in_hips(r).x);
            assert!(lx > 0.05 && lx - rx > 0.1, "{file}: {l} at x = {lx:.3}, {r} at {rx:.3}");
        }

        // Over the whole clip: finite poses, and rigid bones (a joint without position channels
        // stays at its offset's distance from its parent).
        let mut lens = Vec::new();
        for f in (0..clip.frame_count()).step_by(37) {
            clip.world_poses_at_frame(f, units, &mut poses);
            for (j, joint) in clip.joints.iter().enumerate() {
                let t = poses[j].translation.vector;
                assert!(t.iter().all(|v| v.is_finite()), "{file} frame {f}");
                if let Some(parent) = joint.parent {
                    let d = (t - poses[parent].translation.vector).norm();
                    if f == 0 {
                        lens.push(d);
                        assert!((d - joint.offset.norm() * units).abs() < 1e-9, "{file}");
                    } else {
                        assert!((d - lens[j - 1]).abs() < 1e-9, "{file}: {} stretches", joint.name);
                    }
                }
            }
        }
    }
}

#[test]
fn overrides_on_a_shared_clip() {
    let path = Path::new(DIR).join("cmu_131_01.bvh");
    let clip = Clip::load(&path).unwrap();
    let ov = BTreeMap::from([("left_hand".to_string(), "lhand".to_string())]);
    let map = SegmentMap::for_clip(&clip, &ov).unwrap();
    assert_eq!(map.joint(Segment::LeftHand), clip.joint_index("lhand").unwrap());
    assert_eq!(map.source(Segment::LeftHand), MapSource::Override);
    assert_eq!(map.joint(Segment::RightHand), clip.joint_index("RightWrist").unwrap());
    // Lookups take canonical names and the clip's own names.
    assert_eq!(map.resolve("left_upper_arm"), clip.joint_index("LeftShoulder"));
    assert_eq!(map.resolve("LeftShoulder"), clip.joint_index("LeftShoulder"));
    assert_eq!(map.resolve("left_shoulder"), clip.joint_index("LeftCollar"));
}

#[test]
fn motion_plays_a_shared_clip() {
    let path = Path::new(DIR).join("cmu_01_01.bvh");
    let m = Motion::from_bvh(&path, None, &BTreeMap::new(), 1.0, true).unwrap();
    assert_eq!(m.units_to_m(), 0.0564);
    let d = m.duration_s();
    assert!((d - (2751.0 * 0.0083333 - 1.0)).abs() < 1e-9);
    // Looping: one pass later the same pose.
    let a = m.segment_pose(Segment::LeftHand, 3.0);
    let b = m.segment_pose(Segment::LeftHand, 3.0 + d);
    assert!((a.translation.vector - b.translation.vector).norm() < 1e-6);
    // The jumping figure moves: hips travel more than a metre over the clip.
    let start = m.segment_pose(Segment::Hips, 0.0).translation.vector;
    let far = (0..100)
        .map(|i| {
            (m.segment_pose(Segment::Hips, d * i as f64 / 100.0).translation.vector - start).norm()
        })
        .fold(0.0, f64::max);
    assert!(far > 1.0, "hips travel only {far} m");
}
