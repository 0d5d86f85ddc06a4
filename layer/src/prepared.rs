//! The fused skeleton of one snapshot made ready for the per-frame joint queries.
//!
//! An app asks for its hands and body at a new predicted display time every frame, so what does
//! not depend on that time is done once per snapshot, for each output set when it is first
//! asked for ([`Prepared`]): mapping the skeleton onto the set's joints
//! ([`locate_joint`]: the extension frames, flags, radii, velocities) and whether the set is
//! active. A query ([`JointsAt`]) then only predicts the set's joints to its time.
//!
//! Predicting a mapped joint gives the mapped joint of the predicted skeleton
//! ([`xrfusion_ipc::skeleton::predict`]: constant stage-frame velocities) up to float rounding,
//! because every mapping but one is linear in the positions and right-multiplies a joint's
//! rotation by a constant: a segment's joint, a hand joint, and a twist or extra spine joint (a
//! lerp of two positions whose velocity is the same lerp, with the first segment's rotation and
//! angular velocity). The exception is ROOT (the hips on the floor under the lowest foot,
//! upright with the hips' heading): it is located per query from the hips and feet predicted to
//! the query's time. Validity, tracking, sources and radii do not change with prediction.
//!
//! Frames and units are the snapshot's: stage space, metres, host `CLOCK_MONOTONIC` ns.

use nalgebra::{Isometry3, Vector3};
use openxr_sys as sys;
use xrfusion_engine::motion::Segment;
use xrfusion_engine::pipeline::{FusedJoint, JointId, JointSource, Skeleton};
use xrfusion_engine::skeleton::joint_sets::{
    locate_joint, JointLocation, JointSet, JointSourceRef,
};
use xrfusion_engine::skeleton::{HandJoint, Side, HAND_JOINT_COUNT};
use xrfusion_engine::time::Timestamp;
use xrfusion_ipc::skeleton::{predict_pose, prediction_dt};

use crate::convert::pose_to_xr;

/// What a query reads. FB's body set is the first 70 joints of META's and BD's 16-joint set the
/// first 16 of its 24, so each is a prefix of one prepared set.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Output {
    Body(JointSet),
    Hand(Side),
}

impl Output {
    /// The prepared set this output reads a prefix of.
    fn slot(self) -> usize {
        match self {
            Output::Body(JointSet::FbBody | JointSet::MetaFullBody) => 0,
            Output::Body(JointSet::HtcBody) => 1,
            Output::Body(JointSet::BdBody) => 2,
            Output::Hand(Side::Left) => 3,
            Output::Hand(Side::Right) => 4,
        }
    }

    fn sources(self) -> Vec<JointSourceRef> {
        match self {
            Output::Body(JointSet::FbBody) => Output::Body(JointSet::MetaFullBody).sources(),
            Output::Body(set) => set.joints().iter().map(|d| d.source).collect(),
            Output::Hand(side) => {
                HandJoint::ALL.iter().map(|&j| JointSourceRef::Hand(side, j)).collect()
            }
        }
    }
}

/// The most joints an output set has (META's full body).
const MAX_SET_JOINTS: usize = xrfusion_engine::skeleton::joint_sets::META_FULL_BODY_JOINT_COUNT;

/// One output set located at the snapshot's time.
#[derive(Clone, Debug)]
struct PreparedSet {
    /// Every joint of the set; those past `located` are placeholders never read.
    joints: Vec<JointLocation>,
    /// How many leading joints were located (a body joint with a valid orientation, a hand
    /// joint with a valid position and a radius): a prefix of `n` joints is active when
    /// `located >= n`, as `joint_sets::locate_body` and `locate_hand` decide.
    located: usize,
    /// Index of ROOT, which is located per query from `root_base` predicted into `root_at`.
    root: Option<usize>,
    /// The hips and the feet as the snapshot has them.
    root_base: Vec<FusedJoint>,
    /// The same joints predicted to the latest query: a small skeleton for [`locate_joint`].
    root_at: Skeleton,
}

impl PreparedSet {
    fn new(sk: &Skeleton, out: Output) -> PreparedSet {
        let sources = out.sources();
        let mut joints = Vec::with_capacity(sources.len());
        let mut root = None;
        for (i, &s) in sources.iter().enumerate() {
            let usable = |l: &JointLocation| match out {
                Output::Body(_) => l.orientation_valid,
                Output::Hand(_) => l.position_valid && l.radius > 0.0,
            };
            match locate_joint(sk, s) {
                Some(l) if usable(&l) => joints.push(l),
                _ => break,
            }
            if s == JointSourceRef::Root {
                root = Some(i);
            }
        }
        let located = joints.len();
        joints.resize(sources.len(), JointLocation::inactive());
        let root_base: Vec<FusedJoint> = match root {
            Some(_) => {
                let hips_and_feet = [
                    Segment::Hips,
                    Segment::LeftToes,
                    Segment::RightToes,
                    Segment::LeftFoot,
                    Segment::RightFoot,
                ];
                hips_and_feet.iter().filter_map(|&s| body_joint(sk, s)).copied().collect()
            }
            None => Vec::new(),
        };
        let root_at = Skeleton { time: sk.time, joints: root_base.clone() };
        PreparedSet { joints, located, root, root_base, root_at }
    }
}

/// A body segment's joint: where the fusion stage puts it, else searched for.
fn body_joint(sk: &Skeleton, s: Segment) -> Option<&FusedJoint> {
    let id = JointId::Body { segment: s };
    match sk.joints.get(s.index()) {
        Some(j) if j.id == id => Some(j),
        _ => sk.joints.iter().find(|j| j.id == id),
    }
}

/// The output sets of one snapshot prepared so far (empty for a new snapshot).
#[derive(Clone, Debug, Default)]
pub struct Prepared {
    sets: [Option<PreparedSet>; 5],
}

impl Prepared {
    /// Forgets every prepared set (a new snapshot).
    pub fn clear(&mut self) {
        self.sets = Default::default();
    }
}

/// One snapshot's joints at one query's time: the snapshot's (unpredicted) skeleton, its
/// prepared sets, and the prediction horizon.
#[derive(Debug)]
pub struct JointsAt<'a> {
    skeleton: &'a Skeleton,
    prepared: &'a mut Prepared,
    dt: f64,
}

impl<'a> JointsAt<'a> {
    /// `skeleton` (the snapshot's, as decoded) at `host_ns`; `prepared` must be empty or
    /// prepared from this same skeleton.
    pub fn new(skeleton: &'a Skeleton, prepared: &'a mut Prepared, host_ns: i64) -> Self {
        JointsAt { skeleton, prepared, dt: prediction_dt(skeleton.time, Timestamp(host_ns)) }
    }

    /// The snapshot's skeleton, not predicted: for what does not depend on time (validity,
    /// tracking, sources).
    pub fn skeleton(&self) -> &Skeleton {
        self.skeleton
    }

    fn set(&mut self, out: Output) -> &mut PreparedSet {
        let sk = self.skeleton;
        self.prepared.sets[out.slot()].get_or_insert_with(|| PreparedSet::new(sk, out))
    }

    /// Whether the first `count` joints of `out` are active.
    pub fn active(&mut self, out: Output, count: usize) -> bool {
        let s = self.set(out);
        count <= s.joints.len() && s.located >= count
    }

    /// The source of `side`'s wrist when that hand is active.
    pub fn hand_source(&mut self, side: Side) -> Option<JointSource> {
        let out = Output::Hand(side);
        if !self.active(out, HAND_JOINT_COUNT) {
            return None;
        }
        Some(self.set(out).joints[HandJoint::Wrist.index()].source)
    }

    /// Writes the first `poses.len()` joints of `out` predicted to the query's time and moved
    /// into the base space into `poses`, and returns the same joints as the snapshot has them
    /// (for what prediction does not change: flags, radii, velocities; their poses are the
    /// snapshot's). `None`, with `poses` untouched, when they are not all active. No
    /// allocation: the set was prepared when first asked for.
    pub fn locate_in(
        &mut self,
        out: Output,
        base_from_stage: &Isometry3<f64>,
        poses: &mut [sys::Posef],
    ) -> Option<&[JointLocation]> {
        let count = poses.len();
        if count > MAX_SET_JOINTS || !self.active(out, count) {
            return None;
        }
        let dt = self.dt;
        let PreparedSet { joints, root, root_base, root_at, .. } = self.set(out);
        let joints = &joints[..count];
        // Two passes (predict, then move into the base space) keep each loop short enough that
        // the processor works on several joints at once.
        let mut stage = [Isometry3::identity(); MAX_SET_JOINTS];
        for ((l, s), i) in joints.iter().zip(&mut stage).zip(0..) {
            *s = if Some(i) == *root {
                for (at, base) in root_at.joints.iter_mut().zip(&*root_base) {
                    at.stage_from_joint = predict_pose(
                        &base.stage_from_joint,
                        &base.linear_velocity,
                        &base.angular_velocity,
                        dt,
                    );
                }
                // Located at prepare time from the same hips: always there.
                locate_joint(root_at, JointSourceRef::Root).map_or(l.pose, |r| r.pose)
            } else {
                predict_pose(&l.pose, &l.linear_velocity, &l.angular_velocity, dt)
            };
        }
        for (o, s) in poses.iter_mut().zip(&stage) {
            *o = pose_to_xr(&(base_from_stage * s));
        }
        Some(joints)
    }

    /// Where `s`'s joint is at the query's time (its position predicted as
    /// [`xrfusion_ipc::skeleton::predict`] does).
    pub fn body_position(&self, s: Segment) -> Option<Vector3<f64>> {
        let j = body_joint(self.skeleton, s)?;
        Some(j.stage_from_joint.translation.vector + j.linear_velocity * self.dt)
    }
}

#[cfg(test)]
mod tests {
    //! The prepared path pinned to the straightforward one it replaces: the whole skeleton
    //! predicted ([`xrfusion_ipc::skeleton::predict`]), mapped by `joint_sets::locate_body` /
    //! `locate_hand`, then moved into the base space.
    use nalgebra::{Translation3, UnitQuaternion};
    use xrfusion_engine::skeleton::joint_sets::{locate_body, locate_hand, BD_BODY};
    use xrfusion_engine::skeleton::TEMPLATE_EYE_HEIGHT_M;
    use xrfusion_ipc::skeleton::predict;

    use super::*;
    use crate::joints;

    /// A deterministic pseudo-random number in [-1, 1).
    fn rnd(state: &mut u64) -> f64 {
        *state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*state >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    fn v3(s: &mut u64, scale: f64) -> Vector3<f64> {
        Vector3::new(rnd(s), rnd(s), rnd(s)) * scale
    }

    /// The T-pose moved, every joint turned and given its own velocities (fast enough that the
    /// feet trade places as the lowest and the hips' heading swings), some tracked, the left
    /// hand from a controller.
    fn moving_skeleton(seed: u64) -> Skeleton {
        let mut s = seed;
        let mut sk = joints::t_pose(TEMPLATE_EYE_HEIGHT_M);
        sk.time = Timestamp(1_000_000_000);
        for j in &mut sk.joints {
            let turn = UnitQuaternion::from_scaled_axis(v3(&mut s, 1.5));
            j.stage_from_joint = Isometry3::from_parts(
                Translation3::from(j.stage_from_joint.translation.vector + v3(&mut s, 0.1)),
                turn * j.stage_from_joint.rotation,
            );
            j.linear_velocity = v3(&mut s, 2.0);
            j.angular_velocity = v3(&mut s, 8.0);
            j.tracked = rnd(&mut s) > -0.3;
            if j.id == (JointId::Hand { side: Side::Left, joint: HandJoint::Wrist }) {
                j.source = JointSource::Controller;
            }
        }
        sk
    }

    fn close(a: &sys::Posef, b: &sys::Posef) -> bool {
        let d = [
            a.position.x - b.position.x,
            a.position.y - b.position.y,
            a.position.z - b.position.z,
            a.orientation.x - b.orientation.x,
            a.orientation.y - b.orientation.y,
            a.orientation.z - b.orientation.z,
            a.orientation.w - b.orientation.w,
        ];
        // f32 rounding of values of a few metres (a few ulps).
        d.iter().all(|d| d.abs() < 2e-6)
    }

    fn base() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.3, -1.2, 2.0),
            UnitQuaternion::from_euler_angles(0.2, -0.7, 0.1),
        )
    }

    /// The body set as the reference computes it: `(active, [(flags, pose)])`.
    fn reference_body(
        sk: &Skeleton,
        set: JointSet,
        count: usize,
        to: i64,
    ) -> (bool, Vec<(u64, sys::Posef)>) {
        let p = predict(sk, Timestamp(to));
        let mut v = Vec::new();
        let active = if count == set.count() {
            locate_body(Some(&p), set, &mut v)
        } else {
            v = BD_BODY[..count]
                .iter()
                .map_while(|d| locate_joint(&p, d.source).filter(|l| l.orientation_valid))
                .collect();
            v.len() == count
        };
        let b = base();
        let joints = v
            .iter()
            .take(count)
            .map(|l| {
                if active {
                    (l.location_flags(), pose_to_xr(&(b * l.pose)))
                } else {
                    (0, crate::convert::IDENTITY)
                }
            })
            .collect();
        (active, if active { joints } else { vec![(0, crate::convert::IDENTITY); count] })
    }

    fn check_body(sk: &Skeleton, prepared: &mut Prepared, to: i64, what: &str) {
        let b = base();
        for (set, count) in [
            (JointSet::FbBody, 70),
            (JointSet::MetaFullBody, 84),
            (JointSet::HtcBody, 26),
            (JointSet::BdBody, 24),
            (JointSet::BdBody, 16),
        ] {
            let (active, want) = reference_body(sk, set, count, to);
            let mut got = vec![(0u64, crate::convert::IDENTITY); count];
            let mut j = JointsAt::new(sk, prepared, to);
            let (got_active, _) = match set {
                JointSet::FbBody | JointSet::MetaFullBody => {
                    let mut out = vec![
                        sys::BodyJointLocationFB {
                            location_flags: sys::SpaceLocationFlags::EMPTY,
                            pose: crate::convert::IDENTITY,
                        };
                        count
                    ];
                    let a = joints::fill_fb_at(Some(&mut j), set, Some(&b), &mut out);
                    for (g, o) in got.iter_mut().zip(&out) {
                        *g = (o.location_flags.into_raw(), o.pose);
                    }
                    (a, ())
                }
                JointSet::HtcBody => {
                    let mut out = vec![
                        sys::BodyJointLocationHTC {
                            location_flags: sys::SpaceLocationFlags::EMPTY,
                            pose: crate::convert::IDENTITY,
                        };
                        count
                    ];
                    let (a, combined, _) = joints::fill_htc_at(Some(&mut j), Some(&b), &mut out);
                    let want_combined = want.iter().fold(0, |c, (f, _)| c | f);
                    assert_eq!(combined.into_raw(), want_combined, "{what}: HTC combined flags");
                    for (g, o) in got.iter_mut().zip(&out) {
                        *g = (o.location_flags.into_raw(), o.pose);
                    }
                    (a, ())
                }
                JointSet::BdBody => {
                    let mut out = vec![
                        sys::BodyJointLocationBD {
                            location_flags: sys::SpaceLocationFlags::EMPTY,
                            pose: crate::convert::IDENTITY,
                        };
                        count
                    ];
                    let all = joints::fill_bd_at(Some(&mut j), Some(&b), &mut out);
                    let want_all = active && want.iter().all(|(f, _)| f & 0b1100 == 0b1100);
                    assert_eq!(all, want_all, "{what}: BD all tracked");
                    for (g, o) in got.iter_mut().zip(&out) {
                        *g = (o.location_flags.into_raw(), o.pose);
                    }
                    (JointsAt::new(sk, prepared, to).active(Output::Body(set), count), ())
                }
            };
            assert_eq!(got_active, active, "{what}: {set:?} ({count}) active");
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                assert_eq!(g.0, w.0, "{what}: {set:?} joint {i} flags");
                assert!(close(&g.1, &w.1), "{what}: {set:?} joint {i}: {:?} vs {:?}", g.1, w.1);
            }
        }
    }

    fn check_hands(sk: &Skeleton, prepared: &mut Prepared, to: i64, what: &str) {
        let b = base();
        let p = predict(sk, Timestamp(to));
        for side in Side::BOTH {
            let (active, want) = locate_hand(Some(&p), side);
            let want_source = if want[HandJoint::Wrist.index()].source == JointSource::Controller {
                sys::HandTrackingDataSourceEXT::CONTROLLER
            } else {
                sys::HandTrackingDataSourceEXT::UNOBSTRUCTED
            };
            for allowed in [None, Some(&[want_source.into_raw()][..]), Some(&[7][..])] {
                let mut out = [sys::HandJointLocationEXT {
                    location_flags: sys::SpaceLocationFlags::EMPTY,
                    pose: crate::convert::IDENTITY,
                    radius: -1.0,
                }; HAND_JOINT_COUNT];
                let mut vel = [sys::HandJointVelocityEXT {
                    velocity_flags: sys::SpaceVelocityFlags::EMPTY,
                    linear_velocity: sys::Vector3f { x: 9.0, y: 9.0, z: 9.0 },
                    angular_velocity: sys::Vector3f { x: 9.0, y: 9.0, z: 9.0 },
                }; HAND_JOINT_COUNT];
                let mut j = JointsAt::new(sk, prepared, to);
                let r = joints::fill_hand_at(
                    Some(&mut j),
                    side,
                    Some(&b),
                    allowed,
                    &mut out,
                    Some(&mut vel),
                );
                let want_active =
                    active && allowed.is_none_or(|a| a.contains(&want_source.into_raw()));
                assert_eq!(r.active, want_active, "{what}: {side:?} {allowed:?} active");
                assert_eq!(r.data_source, want_source, "{what}: {side:?} source");
                for (i, ((o, v), w)) in out.iter().zip(&vel).zip(&want).enumerate() {
                    if !want_active {
                        assert_eq!(o.location_flags, sys::SpaceLocationFlags::EMPTY);
                        assert_eq!((o.radius, v.linear_velocity.x), (0.0, 0.0));
                        continue;
                    }
                    assert_eq!(o.location_flags.into_raw(), w.location_flags(), "{what}: {i}");
                    assert_eq!(o.radius, w.radius as f32);
                    assert!(close(&o.pose, &pose_to_xr(&(b * w.pose))), "{what}: hand joint {i}");
                    let lin = b.rotation * w.linear_velocity;
                    assert!((v.linear_velocity.y - lin.y as f32).abs() < 1e-6);
                    let ang = b.rotation * w.angular_velocity;
                    assert!((v.angular_velocity.z - ang.z as f32).abs() < 1e-6);
                }
            }
        }
    }

    /// Query times around the snapshot's: the past, now, the usual frame ahead, and beyond the
    /// prediction limit both ways.
    fn times(sk: &Skeleton) -> impl Iterator<Item = i64> + '_ {
        [-250_000_000i64, -3_000_000, 0, 1, 11_111_111, 37_000_000, 99_999_999, 400_000_000]
            .into_iter()
            .map(|d| sk.time.nanos() + d)
    }

    #[test]
    fn every_set_matches_the_whole_skeleton_predicted_then_mapped() {
        for seed in 1..6 {
            let sk = moving_skeleton(seed);
            // One prepared cache for every query time, as the hub keeps it per snapshot.
            let mut prepared = Prepared::default();
            for to in times(&sk) {
                let what = format!("seed {seed}, {} ns", to - sk.time.nanos());
                check_body(&sk, &mut prepared, to, &what);
                check_hands(&sk, &mut prepared, to, &what);
                let height =
                    joints::standing_eye_height_at(Some(&JointsAt::new(&sk, &mut prepared, to)));
                let want = joints::standing_eye_height(Some(&predict(&sk, Timestamp(to))));
                assert_eq!(height, want, "{what}: eye height");
            }
        }
    }

    #[test]
    fn missing_or_invalid_joints_deactivate_exactly_the_sets_that_need_them() {
        let full = moving_skeleton(9);
        let no_leg = |sk: &mut Skeleton| {
            sk.joints.retain(|j| j.body_segment() != Some(Segment::LeftLowerLeg))
        };
        let invalid_hand = |sk: &mut Skeleton| {
            for j in &mut sk.joints {
                if j.id == (JointId::Hand { side: Side::Right, joint: HandJoint::IndexTip }) {
                    j.radius = 0.0;
                }
            }
        };
        let invalid_arm = |sk: &mut Skeleton| {
            for j in &mut sk.joints {
                if j.body_segment() == Some(Segment::RightLowerArm) {
                    j.valid = false;
                }
            }
        };
        let shuffled = |sk: &mut Skeleton| sk.joints.reverse();
        let no_feet = |sk: &mut Skeleton| {
            sk.joints.retain(|j| {
                !matches!(j.body_segment(), Some(Segment::LeftToes | Segment::RightToes))
            })
        };
        type Edit<'a> = (&'a str, &'a dyn Fn(&mut Skeleton));
        let edits: [Edit; 5] = [
            ("no left lower leg", &no_leg),
            ("a right hand joint without radius", &invalid_hand),
            ("an invalid right forearm", &invalid_arm),
            ("joints in another order", &shuffled),
            ("no toes", &no_feet),
        ];
        for (name, edit) in edits {
            let mut sk = full.clone();
            edit(&mut sk);
            let mut prepared = Prepared::default();
            for to in times(&sk) {
                check_body(&sk, &mut prepared, to, name);
                check_hands(&sk, &mut prepared, to, name);
            }
        }
        // The checks are not vacuous: each edit leaves some set active and makes some inactive.
        let mut sk = full.clone();
        no_leg(&mut sk);
        let mut p = Prepared::default();
        let mut j = JointsAt::new(&sk, &mut p, sk.time.nanos());
        assert!(j.active(Output::Body(JointSet::FbBody), 70), "FB has no legs");
        assert!(!j.active(Output::Body(JointSet::MetaFullBody), 84));
        assert!(!j.active(Output::Body(JointSet::BdBody), 16), "BD's first 16 have the knees");
        let mut sk = full.clone();
        invalid_arm(&mut sk);
        let mut p = Prepared::default();
        let mut j = JointsAt::new(&sk, &mut p, sk.time.nanos());
        assert!(j.active(Output::Body(JointSet::BdBody), 16), "BD without arms");
        assert!(!j.active(Output::Body(JointSet::BdBody), 24));
        assert!(!j.active(Output::Body(JointSet::FbBody), 70));
        let mut sk = full.clone();
        invalid_hand(&mut sk);
        let mut p = Prepared::default();
        let mut j = JointsAt::new(&sk, &mut p, sk.time.nanos());
        assert!(j.hand_source(Side::Right).is_none() && j.hand_source(Side::Left).is_some());
    }
}
