//! Fuzzes the BVH parser: `Clip::parse` must never panic on any UTF-8 text, and whatever it
//! accepts must survive forward kinematics and a write/parse round trip.
#![no_main]

use libfuzzer_sys::fuzz_target;
use xrfusion_engine::motion::bvh::Clip;

fuzz_target!(|text: &str| {
    let Ok(clip) = Clip::parse(text) else { return };
    let mut poses = Vec::new();
    for t in [-1.0, 0.0, clip.duration_s() * 0.5, clip.duration_s(), f64::NAN] {
        clip.world_poses_at(t, 0.01, &mut poses);
        assert_eq!(poses.len(), clip.joints.len());
    }
    let _ = clip.joint_world_at(clip.joints.len() - 1, 0.25, 1.0);
    let _ = clip.end_site_world(0, &poses, 1.0);
    // Small clips only: the round trip is quadratic-free but writing megabytes is slow.
    if text.len() < 4096 {
        let back = Clip::parse(&clip.to_bvh()).expect("a written clip parses");
        assert_eq!(back.joints, clip.joints);
    }
});
