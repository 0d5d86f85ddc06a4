//! Segment assignment of body trackers that carry no name and no runtime-device link: from the
//! user's ordinary movement, which body segment a calibrated external tracker sits on, or none.
//!
//! # Contract
//! Each sample is described in the user's body-heading frame at the headset: lateral (+ left)
//! and forward offsets from the eyes (metres divided by the user's template scale), its height
//! above the floor (stage `y = 0`) as a share of the current eye height (times the template's),
//! and its distance to each controller. The heading is the headset's (a headset is worn facing
//! forward; the fused body's own heading is what the trackers are needed for). Every
//! candidate segment has a nominal point
//! in the same terms from the [`BodyTemplate`]: where such a tracker is worn (the belt, the
//! sternum, the knee, the top of the foot, the middle of the other limbs' bones). The features are averaged
//! (exponentially, over the last [`EVIDENCE_TAU_S`]), because a limb's swing and the heading's
//! wobble make single samples ambiguous while their mean is not; the height is a low quantile
//! ([`HEIGHT_QUANTILE`]) instead, because a foot in a stride is lifted but regularly lands,
//! which a shin never does. Arm candidates also need the tracker to stay at their nominal
//! distance from the same side's controller (the forearm moves with the hand). A candidate's cost is the
//! squared normalised distance of the mean to its point, plus the spread of the tracker's
//! horizontal offset from the headset (the same for every candidate: a worn tracker stays near
//! the user, a decoy on a table or on another person drifts against them). The best
//! candidate is committed when it beats [`NOT_ON_BODY_COST`] (a tracker that is not near the
//! body point it would need, e.g. a decoy on a table or on another person, stays unassigned)
//! and the runner-up by [`COMMIT_MARGIN`]. The cost keeps being followed, so a tracker moved to
//! another body part is reassigned (once the new segment has been the clear best for
//! [`REASSIGN_HOLD_S`]: a belt's height dips onto the thighs for a moment when the user
//! crouches), and one taken off the body is dropped.

use nalgebra::Vector3;

use crate::motion::Segment;
use crate::skeleton::{BodyTemplate, TEMPLATE_EYE_HEIGHT_M};

/// Segments a tracker may be assigned to (the head and hands are the runtime's).
pub const CANDIDATES: [Segment; 12] = [
    Segment::Hips,
    Segment::Chest,
    Segment::LeftUpperLeg,
    Segment::RightUpperLeg,
    Segment::LeftLowerLeg,
    Segment::RightLowerLeg,
    Segment::LeftFoot,
    Segment::RightFoot,
    Segment::LeftUpperArm,
    Segment::RightUpperArm,
    Segment::LeftLowerArm,
    Segment::RightLowerArm,
];

/// Spread of a worn tracker's mean position around its nominal point (lateral, height,
/// forward; template m): strap offsets, body shape, the torso's lean.
const SIGMA: Vector3<f64> = Vector3::new(0.06, 0.08, 0.15);
/// Expected spread (m) of a worn tracker's horizontal offset from the headset (a foot in a
/// stride).
const SWING_SIGMA_M: f64 = 0.25;
/// How far above their joint trackers are worn (template m): the strap on top of the foot above
/// the ankle, a knee tracker above the knee.
const WORN_ABOVE_JOINT_M: f64 = 0.05;
/// How far above the template's hips joint a belt tracker is worn (template m): at the waist,
/// between the hip bones and the navel. At 5 cm a belt strapped a few cm high on a clip whose
/// hips joint sits high on the pelvis (tracker-moved seeds 2 and 7) went to the chest for 6-20 s.
const BELT_ABOVE_HIPS_M: f64 = 0.10;
/// The quantile of the height that is compared with the nominal height.
pub const HEIGHT_QUANTILE: f64 = 0.2;
/// Rate (template m/s) at which the height quantile follows: slow against a stride (a foot
/// lifted for a tenth of a second moves it 4 cm; at 2 m/s it moved 13 cm and a foot tracker
/// was taken for a knee tracker for a moment).
const QUANTILE_RATE: f64 = 0.5;
/// Spread of an arm tracker's distance to its controller (template m): the device's and the
/// strap's offsets, and the elbow's flexion for the upper arm.
const HAND_DISTANCE_SIGMA: f64 = 0.08;
/// Time constant of the evidence (s): long enough to average a gait cycle, short enough that a
/// moved tracker is reassigned within a few seconds.
pub const EVIDENCE_TAU_S: f64 = 3.0;
/// Evidence (s of samples) needed before anything is committed.
const MIN_EVIDENCE_S: f64 = 2.0;
/// Evidence (s) needed before a foot is committed: about one stride, after which a lifted
/// foot's height quantile has come down to the floor, which no other candidate's does (the
/// margin and "not on the body" tests still decide; a decoy is kept off by them, not by
/// waiting). Until a foot is placed its leg hangs from the template while the user walks:
/// 300-700 mm off on lighthouse seed 1 in the 2 s after calibration. Torso trackers keep
/// [`MIN_EVIDENCE_S`]: the belt and the chest differ by their mean height under the lean and the
/// heading's wobble, which takes longer to average (at 1 s the belt tracker of tracker-moved on
/// other clips went to the chest more often: seed 2 on cmu_01_01 79 -> 84 mm).
const MIN_FOOT_EVIDENCE_S: f64 = 1.0;
/// Cost of "not on the body": a tracker whose best mean squared normalised distance (three
/// dimensions) is above this is on none of the candidates.
pub const NOT_ON_BODY_COST: f64 = 16.0;
/// How much lower the committed candidate's cost must be than the runner-up's.
pub const COMMIT_MARGIN: f64 = 3.0;
/// How long (s) another candidate must stay the clear best before a placed tracker moves to it.
pub const REASSIGN_HOLD_S: f64 = 1.0;
/// How far above [`NOT_ON_BODY_COST`] the current assignment's cost must rise to be dropped.
pub const DROP_MARGIN: f64 = 8.0;

/// The candidate's nominal point in the body frame, relative to the eyes (template metres,
/// height above the floor for `y`).
/// Each candidate's nominal point ([`nominal_points`]) and, for arm candidates, its side's
/// index (0 left) and its nominal distance to that hand's joint (template m).
type Nominal = (Vector3<f64>, Option<(usize, f64)>);

fn nominal_points() -> [Nominal; CANDIDATES.len()] {
    let t = BodyTemplate::scaled(TEMPLATE_EYE_HEIGHT_M);
    // Rest joints: the hips' bone is its height above the floor.
    let mut joint = [Vector3::zeros(); crate::motion::SEGMENT_COUNT];
    for s in Segment::ALL {
        joint[s.index()] =
            s.parent().map_or(Vector3::zeros(), |p| joint[p.index()]) + t.bones[s.index()];
    }
    let eyes = joint[Segment::Head.index()] - t.head_from_eyes();
    CANDIDATES.map(|s| {
        let p = match (s, child_of(s)) {
            (_, Some(c)) => 0.5 * (joint[s.index()] + joint[c.index()]),
            // The sternum, not the chest segment's joint at the bottom of the ribs.
            (Segment::Chest, None) => joint[Segment::UpperChest.index()],
            (Segment::Hips, None) => joint[s.index()] + Vector3::y() * BELT_ABOVE_HIPS_M,
            _ => joint[s.index()] + Vector3::y() * WORN_ABOVE_JOINT_M,
        };
        let hand = match s {
            Segment::LeftUpperArm | Segment::LeftLowerArm => Some((0, Segment::LeftHand)),
            Segment::RightUpperArm | Segment::RightLowerArm => Some((1, Segment::RightHand)),
            _ => None,
        };
        let hand = hand.map(|(i, h)| (i, (joint[h.index()] - p).norm()));
        (Vector3::new(p.x - eyes.x, p.y, p.z - eyes.z), hand)
    })
}

/// The child whose joint ends the bone a limb tracker sits in the middle of (none: the tracker
/// sits at the segment's own joint; a lower leg's tracker is a knee tracker).
pub fn child_of(s: Segment) -> Option<Segment> {
    use Segment::*;
    Some(match s {
        LeftUpperLeg => LeftLowerLeg,
        RightUpperLeg => RightLowerLeg,
        LeftUpperArm => LeftLowerArm,
        RightUpperArm => RightLowerArm,
        LeftLowerArm => LeftHand,
        RightLowerArm => RightHand,
        _ => return None,
    })
}

/// The evidence of one tracker and its current assignment.
#[derive(Clone, Debug)]
pub struct Assigner {
    points: [Nominal; CANDIDATES.len()],
    /// Weighted means of the features and of their squares (the height: its quantile).
    mean: Vector3<f64>,
    mean_sq: Vector3<f64>,
    /// Per controller (left, right): weighted mean distance and mean square, if ever seen.
    hand: [Option<(f64, f64)>; 2],
    /// Seconds of evidence, saturating at the time constant, and the samples taken.
    evidence_s: f64,
    samples: u64,
    last_t: Option<f64>,
    assigned: Option<Segment>,
    /// A candidate clearly better than the assigned one, and since when (s).
    challenger: Option<(usize, f64)>,
}

impl Default for Assigner {
    fn default() -> Self {
        Assigner {
            points: nominal_points(),
            mean: Vector3::zeros(),
            mean_sq: Vector3::zeros(),
            hand: [None; 2],
            evidence_s: 0.0,
            samples: 0,
            last_t: None,
            assigned: None,
            challenger: None,
        }
    }
}

impl Assigner {
    /// The committed segment, if any.
    pub fn assigned(&self) -> Option<Segment> {
        self.assigned
    }

    /// Adds one sample at time `t_s` (s, any monotonic base): `tracker` and `eyes` in stage
    /// space (m, floor at `y = 0`), `left` the body's horizontal left axis (unit), `hands` the
    /// controllers' positions (left, right) at the same time, `scale` the user's template
    /// scale. Samples out of time order or with a degenerate geometry are ignored. Returns the
    /// assignment after the sample.
    pub fn add(
        &mut self,
        t_s: f64,
        tracker: &Vector3<f64>,
        eyes: &Vector3<f64>,
        left: &Vector3<f64>,
        hands: [Option<Vector3<f64>>; 2],
        scale: f64,
    ) -> Option<Segment> {
        let dt = match self.last_t {
            Some(l) if t_s > l => (t_s - l).min(0.1),
            Some(_) => return self.assigned,
            None => 0.0,
        };
        if !(scale > 0.0 && eyes.y > 0.2 && tracker.iter().all(|v| v.is_finite())) {
            return self.assigned;
        }
        self.last_t = Some(t_s);
        let fwd = left.cross(&Vector3::y());
        let d = tracker - eyes;
        // The height as a share of the current eye height, so a crouch does not lower the
        // hips onto the thighs.
        let h = tracker.y / eyes.y * TEMPLATE_EYE_HEIGHT_M;
        let f = Vector3::new(left.dot(&d) / scale, h, fwd.dot(&d) / scale);
        let first = self.samples == 0;
        self.samples += 1;
        // A plain mean of the samples so far until they span [`EVIDENCE_TAU_S`], then
        // exponential: an exponential mean started at the first sample still gave that one
        // sample 70 % of the weight after a second (e^(-1/3)), so a foot whose evidence began
        // with the foot lifted or far forward in a stride looked like no candidate for two
        // seconds (lighthouse seed 1: its feet placed 2 s after calibration instead of 1-1.5).
        // Counted in samples, not in the time each closes: the first closes none, and a
        // time-weighted mean let the second sample overwrite it.
        let w = if self.evidence_s + dt < EVIDENCE_TAU_S {
            1.0 / self.samples as f64
        } else {
            dt / EVIDENCE_TAU_S
        };
        let height = if first {
            f.y
        } else {
            let below = if f.y < self.mean.y { 1.0 } else { 0.0 };
            self.mean.y + QUANTILE_RATE * dt * (HEIGHT_QUANTILE - below)
        };
        self.mean += w * (f - self.mean);
        self.mean_sq += w * (f.component_mul(&f) - self.mean_sq);
        self.mean.y = height;
        for (acc, h) in self.hand.iter_mut().zip(hands) {
            let Some(h) = h.filter(|h| h.iter().all(|v| v.is_finite())) else { continue };
            let dist = (tracker - h).norm() / scale;
            let (m, m2) = acc.get_or_insert((dist, dist * dist));
            *m += w * (dist - *m);
            *m2 += w * (dist * dist - *m2);
        }
        self.evidence_s = (self.evidence_s + dt).min(EVIDENCE_TAU_S);
        if self.evidence_s < MIN_FOOT_EVIDENCE_S.min(EVIDENCE_TAU_S) {
            return self.assigned;
        }
        let cost = self.costs();
        let mut order: Vec<usize> = (0..CANDIDATES.len()).collect();
        order.sort_by(|a, b| cost[*a].total_cmp(&cost[*b]));
        let (best, second) = (order[0], order[1]);
        let foot = matches!(CANDIDATES[best], Segment::LeftFoot | Segment::RightFoot);
        if !foot && self.evidence_s < MIN_EVIDENCE_S.min(EVIDENCE_TAU_S) {
            return self.assigned;
        }
        let mut current = self.assigned.and_then(|s| CANDIDATES.iter().position(|c| *c == s));
        // Dropped only when clearly off the body: a foot's cost comes near the "not on the
        // body" cost in a stride, and each drop restarts the mount's learning. (A margin against
        // reassignment as well kept a belt tracker that first looked like a chest one on the
        // chest for good.)
        if current.is_some_and(|c| cost[c] > NOT_ON_BODY_COST + DROP_MARGIN) {
            self.assigned = None;
            current = None;
        }
        let clear = cost[best] < NOT_ON_BODY_COST && cost[second] - cost[best] >= COMMIT_MARGIN;
        // A placed tracker moves to another segment only once that one has been the clear
        // best for `REASSIGN_HOLD_S`: a belt's height quantile dips when the user crouches
        // (lighthouse seed 2: onto a thigh for 0.5 s at each of the clip's crouches), a moved
        // tracker stays moved.
        if !clear || current == Some(best) {
            self.challenger = None;
        } else if current.is_none() {
            self.assigned = Some(CANDIDATES[best]);
            self.challenger = None;
        } else {
            let since = match self.challenger {
                Some((c, since)) if c == best => since,
                _ => t_s,
            };
            self.challenger = Some((best, since));
            if t_s - since >= REASSIGN_HOLD_S {
                self.assigned = Some(CANDIDATES[best]);
                self.challenger = None;
            }
        }
        self.assigned
    }

    /// Each candidate's cost (see the module docs).
    pub fn costs(&self) -> [f64; CANDIDATES.len()] {
        let var = self.mean_sq - self.mean.component_mul(&self.mean);
        let spread = (var.x.max(0.0) + var.z.max(0.0)) / (SWING_SIGMA_M * SWING_SIGMA_M);
        self.points.map(|(p, hand)| {
            let mut c = (self.mean - p).component_div(&SIGMA).norm_squared();
            if let Some((side, nominal)) = hand {
                c += match self.hand[side] {
                    Some((m, m2)) => {
                        ((m - nominal).powi(2) + (m2 - m * m).max(0.0))
                            / (HAND_DISTANCE_SIGMA * HAND_DISTANCE_SIGMA)
                    }
                    None => f64::INFINITY,
                };
            }
            c + spread
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A user walking forward in a straight line at 1 m/s (stage +Z, their left stage +X), eye
    /// height 1.63 m, stepping with alternating feet; `at(t)` gives the worn trackers.
    struct Walk;

    impl Walk {
        fn eyes(t: f64) -> Vector3<f64> {
            Vector3::new(0.0, 1.63, t)
        }
        fn hands(t: f64) -> [Option<Vector3<f64>>; 2] {
            let swing = 0.2 * (std::f64::consts::TAU * t).sin();
            [
                Some(Vector3::new(0.2, 0.85, t - 0.05 + swing)),
                Some(Vector3::new(-0.2, 0.85, t - 0.05 - swing)),
            ]
        }
        /// Hips (belt), left foot, right foot.
        fn trackers(t: f64) -> [Vector3<f64>; 3] {
            let phase = std::f64::consts::TAU * t;
            let foot = |side: f64, ph: f64| {
                let lift = 0.12 * ph.sin().max(0.0);
                Vector3::new(side * 0.1, 0.09 + lift, t - 0.1 + 0.3 * ph.cos())
            };
            [
                Vector3::new(0.03, 1.0, t - 0.15),
                foot(1.0, phase),
                foot(-1.0, phase + std::f64::consts::PI),
            ]
        }
    }

    fn run(a: &mut [Assigner], from: f64, to: f64, tracker: impl Fn(f64) -> Vec<Vector3<f64>>) {
        let mut t = from;
        while t < to {
            let left = Vector3::x();
            for (a, p) in a.iter_mut().zip(tracker(t)) {
                a.add(t, &p, &Walk::eyes(t), &left, Walk::hands(t), 1.0);
            }
            t += 1.0 / 90.0;
        }
    }

    #[test]
    fn a_walk_places_hips_and_feet_and_never_a_static_decoy() {
        let mut a: Vec<Assigner> = (0..4).map(|_| Assigner::default()).collect();
        // The decoy lies on a table at the start of the walk.
        let decoy = Vector3::new(0.3, 0.8, 0.0);
        run(&mut a, 0.0, 10.0, |t| {
            let [h, l, r] = Walk::trackers(t);
            vec![h, l, r, decoy]
        });
        assert_eq!(a[0].assigned(), Some(Segment::Hips));
        assert_eq!(a[1].assigned(), Some(Segment::LeftFoot));
        assert_eq!(a[2].assigned(), Some(Segment::RightFoot));
        assert_eq!(a[3].assigned(), None);
    }

    #[test]
    fn a_walks_feet_are_placed_after_a_second_and_a_half() {
        // One and a half strides of this walk: a lifted foot's quantile has come down, the
        // evidence is clear ([`MIN_FOOT_EVIDENCE_S`]).
        let mut a: Vec<Assigner> = (0..4).map(|_| Assigner::default()).collect();
        let decoy = Vector3::new(0.3, 0.8, 0.0);
        run(&mut a, 0.0, 1.5, |t| {
            let [h, l, r] = Walk::trackers(t);
            vec![h, l, r, decoy]
        });
        assert_eq!(a[1].assigned(), Some(Segment::LeftFoot));
        assert_eq!(a[2].assigned(), Some(Segment::RightFoot));
        assert_eq!(a[3].assigned(), None);
        // The belt waits for the torso's evidence.
        assert_eq!(a[0].assigned(), None);
    }

    #[test]
    fn the_first_sample_does_not_outweigh_the_following_ones() {
        // The evidence's first sample lies 0.6 m to the side (an early calibration answer, the
        // tracker still in the hand); 1.5 s of the walk later the foot must be found from
        // those 1.5 s, not from that one sample (the exponential mean from the first sample
        // still gave it 60 % of the weight and placed nothing).
        let mut a = vec![Assigner::default()];
        run(&mut a, 0.0, 0.5 / 90.0, |t| vec![Walk::trackers(t)[1]]);
        let t = 1.0 / 90.0;
        let glitch = Walk::trackers(t)[1] + Vector3::new(0.6, 0.0, 0.0);
        a[0].add(t, &glitch, &Walk::eyes(t), &Vector3::x(), Walk::hands(t), 1.0);
        run(&mut a, 2.0 / 90.0, 1.5, |t| vec![Walk::trackers(t)[1]]);
        assert_eq!(a[0].assigned(), Some(Segment::LeftFoot));
    }

    #[test]
    fn the_first_sample_counts_like_the_others() {
        // Two samples 0.2 m apart: their plain mean, not the second alone.
        let mut a = Assigner::default();
        let t1 = 1.0 / 90.0;
        let p0 = Walk::trackers(0.0)[0];
        a.add(0.0, &p0, &Walk::eyes(0.0), &Vector3::x(), Walk::hands(0.0), 1.0);
        let p1 = p0 + Vector3::new(0.2, 0.0, 0.0);
        a.add(t1, &p1, &Walk::eyes(0.0), &Vector3::x(), Walk::hands(0.0), 1.0);
        // The left offset from the eyes, in the feature's own units (scale 1).
        let d = |p: &Vector3<f64>| Vector3::x().dot(&(p - Walk::eyes(0.0)));
        let want = 0.5 * (d(&p0) + d(&p1));
        assert!((a.mean.x - want).abs() < 1e-9, "mean {} against {want}", a.mean.x);
    }

    #[test]
    fn too_little_evidence_commits_nothing_and_a_moved_tracker_is_reassigned() {
        let mut a = vec![Assigner::default()];
        run(&mut a, 0.0, 1.0, |t| vec![Walk::trackers(t)[1]]);
        assert_eq!(a[0].assigned(), None);
        run(&mut a, 1.0, 10.0, |t| vec![Walk::trackers(t)[1]]);
        assert_eq!(a[0].assigned(), Some(Segment::LeftFoot));
        // Moved from the left foot to the belt.
        run(&mut a, 10.0, 25.0, |t| vec![Walk::trackers(t)[0]]);
        assert_eq!(a[0].assigned(), Some(Segment::Hips));
    }

    /// A belt worn 12 cm higher than this walk's (tracker-moved seed 2's strap offset on a clip
    /// whose hips joint sits high on the pelvis): it is on the hips, not the chest.
    #[test]
    fn a_belt_worn_high_is_on_the_hips() {
        let mut a = vec![Assigner::default()];
        run(&mut a, 0.0, 10.0, |t| vec![Walk::trackers(t)[0] + Vector3::new(0.0, 0.12, 0.0)]);
        assert_eq!(a[0].assigned(), Some(Segment::Hips));
        let c = a[0].costs();
        assert!(c[1] - c[0] > COMMIT_MARGIN, "hips {} chest {}", c[0], c[1]);
    }

    /// A belt worn low whose height dips for half a second each time the user crouches
    /// (lighthouse seed 2: a thigh was the clear best for 0.5 s at each crouch) stays on the
    /// hips; a dip that lasts is followed.
    #[test]
    fn a_placed_belt_stays_through_a_crouch() {
        let low = |t: f64| Walk::trackers(t)[0] - Vector3::new(0.0, 0.05, 0.0);
        let mut a = vec![Assigner::default()];
        run(&mut a, 0.0, 10.0, |t| vec![low(t)]);
        assert_eq!(a[0].assigned(), Some(Segment::Hips));
        let crouch = |t: f64| low(t) - Vector3::new(0.0, 0.3, 0.0);
        let mut moved_for: f64 = 0.0;
        let mut t = 10.0;
        while t < 10.6 {
            run(&mut a, t, t + 1.0 / 90.0, |t| vec![crouch(t)]);
            t += 1.0 / 90.0;
            let c = a[0].costs();
            let best = (0..CANDIDATES.len()).min_by(|&i, &j| c[i].total_cmp(&c[j])).unwrap();
            moved_for += f64::from(u8::from(CANDIDATES[best] != Segment::Hips)) / 90.0;
            assert_eq!(a[0].assigned(), Some(Segment::Hips), "at {t}");
        }
        assert!(moved_for > 0.1, "the dip made another candidate the best for {moved_for} s");
        run(&mut a, 10.6, 20.0, |t| vec![crouch(t)]);
        assert_ne!(a[0].assigned(), Some(Segment::Hips));
    }
}
