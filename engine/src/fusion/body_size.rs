//! The torso's and the legs' lengths of an orientation-only body, learned from the head's
//! motion over a planted foot and the floor under it ([`BodySize`]).
//!
//! # Why
//! An IMU suit gives every segment's rotation but no position; the headset gives the head's.
//! The bones between them come from the eye-height template, whose proportions need not be the
//! user's (cmu_131_02: head-to-hips 0.38 m in the truth against 0.48-0.50 m in the template,
//! legs longer): the hips and everything below them sit a fixed 7-12 cm off.
//!
//! While a foot stands still on the floor, the chain from its ankle up to the head is rigid
//! bones turned by known rotations, so `head − ankle = s_t·T(t) + F(t) + s_l·L(t)`:
//! `T` the hips-to-head bones (spine, chest, upper chest, neck, head) at the template's
//! lengths, `F` the hips-to-hip-joint lever (kept), `L` the hip joint-to-ankle bones (thigh,
//! shin) at the template's lengths, all turned by the filter's segment rotations, and
//! `s_t`, `s_l` the unknown scales. Two kinds of rows, linear in `(s_t, s_l, h)`:
//! - the ankle does not move during one stance: `Δhead − ΔF = s_t·ΔT + s_l·ΔL` (3 rows per
//!   sample against the stance's first sample); the legs' swing over the planted foot (an
//!   inverted pendulum) separates the leg's length from the torso's;
//! - the ankle is at its height `h` above the floor (stage `y = 0`):
//!   `head_y − F_y = s_t·T_y + s_l·L_y + h`, which fixes the sum.
//!
//! A planted foot is the lower ankle whose segment turns slower than [`STILL_RAD_S`] (over
//! [`SPEED_BASE_S`]): a foot rolling over heel or toes turns, a planted one does not. Priors
//! keep the answer at the template where the motion says little: `s_t` at 1
//! ([`PRIOR_SCALE_SIGMA`]), `s_l` close to 1 ([`PRIOR_LEG_SIGMA`]: measured, a free leg scale
//! trades against the legs' tilt from the start layout and made the fusion worse) and `h` at
//! the template's ankle height ([`PRIOR_ANKLE_SIGMA_M`]). An answer whose ankle height no human
//! has ([`ANKLE_RANGE_M`]) is withheld: the chain as laid out then misses the floor for another
//! reason (tilted bones), and rescaling would trade one error for another.
//!
//! What it does not fix: where a clip puts its hips joint on the pelvis (cmu_131_02's is on
//! the spine joint) is a convention no rotation shows.
//!
//! # Contract
//! - [`BodySize::observe`] takes the filter's body (stage space, metres; segment rotations
//!   from the suit, the head joint from the headset) at time `t` (seconds, any monotonic base)
//!   and the template's bone lengths; it subsamples itself ([`EVERY_S`]).
//! - [`BodySize::scales`] gives `(s_t, s_l)` once [`MIN_STANCE_ROWS`] stance rows were seen,
//!   clamped to [`SCALE_RANGE`]; `None` before.
//! - Deterministic, no clock of its own; non-finite input is ignored.

use std::collections::VecDeque;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::filter::Body;
use crate::motion::{Segment, SEGMENT_COUNT};

/// Least time between two used samples (s).
pub const EVERY_S: f64 = 0.02;
/// The foot's turn rate is measured over this long (s).
pub const SPEED_BASE_S: f64 = 0.1;
/// A foot segment turning slower than this (rad/s) may be planted.
pub const STILL_RAD_S: f64 = 0.8;
/// A stance row is taken at most this long after the stance's first sample (s): longer
/// stances are restarted, so a slow slide does not accumulate.
pub const MAX_STANCE_S: f64 = 0.8;
/// 1σ of one row (m): the unmodelled slide and roll of a planted foot, the head joint's offset.
pub const ROW_SIGMA_M: f64 = 0.03;
/// Prior 1σ of the two scales around the template's proportions.
pub const PRIOR_SCALE_SIGMA: f64 = 0.1;
/// Prior 1σ of the legs' scale: kept near the template's, because a leg's length trades
/// against its tilt from the start layout (measured: free leg scales of 1.07-1.11 made three of
/// four clips worse, the torso's alone helped).
pub const PRIOR_LEG_SIGMA: f64 = 0.01;
/// Plausible heights of the ankle joint above the floor for the template's eye height (m).
pub const ANKLE_RANGE_M: (f64, f64) = (0.03, 0.15);
/// Prior 1σ of the ankle's height above the floor around the template's (m).
pub const PRIOR_ANKLE_SIGMA_M: f64 = 0.015;
/// Stance rows before an answer is given.
pub const MIN_STANCE_ROWS: usize = 300;
/// The answer is kept within these scales (a plausible human).
pub const SCALE_RANGE: (f64, f64) = (0.75, 1.25);

/// The hips-to-head chain the torso scale applies to (each bone's joint is its segment's).
const TORSO: [Segment; 5] =
    [Segment::Spine, Segment::Chest, Segment::UpperChest, Segment::Neck, Segment::Head];
/// Per side: hip joint (upper leg), knee (lower leg), ankle (foot).
const LEGS: [[Segment; 3]; 2] = [
    [Segment::LeftUpperLeg, Segment::LeftLowerLeg, Segment::LeftFoot],
    [Segment::RightUpperLeg, Segment::RightLowerLeg, Segment::RightFoot],
];

/// One sample's chain parts for one foot (stage space).
#[derive(Clone, Copy, Debug)]
struct Parts {
    head: Vector3<f64>,
    torso: Vector3<f64>,
    lever: Vector3<f64>,
    leg: Vector3<f64>,
}

#[derive(Clone, Copy, Debug)]
struct Stance {
    side: usize,
    t0: f64,
    first: Parts,
}

/// The least-squares estimate of the torso's and the legs' scales (see the module docs).
#[derive(Clone, Debug)]
pub struct BodySize {
    ata: Matrix3<f64>,
    atb: Vector3<f64>,
    stance: Option<Stance>,
    /// The feet's rotations of the last [`SPEED_BASE_S`] of samples (time, left, right).
    recent: VecDeque<(f64, [UnitQuaternion<f64>; 2])>,
    last_t: f64,
    stance_rows: usize,
    /// The template's scale (the user's eye height over the template user's).
    scale: f64,
}

impl BodySize {
    /// A new estimate with the template's ankle height `ankle_height_m` as the prior.
    pub fn new(ankle_height_m: f64, scale: f64) -> BodySize {
        let ws = PRIOR_SCALE_SIGMA.powi(-2);
        let wl = PRIOR_LEG_SIGMA.powi(-2);
        let wh = PRIOR_ANKLE_SIGMA_M.powi(-2);
        BodySize {
            ata: Matrix3::from_diagonal(&Vector3::new(ws, wl, wh)),
            atb: Vector3::new(ws, wl, wh * ankle_height_m),
            stance: None,
            recent: VecDeque::new(),
            last_t: f64::NEG_INFINITY,
            stance_rows: 0,
            scale,
        }
    }

    /// Forgets the running stance (the body restarted): the learned rows stay.
    pub fn restart(&mut self) {
        self.stance = None;
        self.recent.clear();
    }

    fn add(&mut self, row: Vector3<f64>, rhs: f64) {
        let w = ROW_SIGMA_M.powi(-2);
        self.ata += row * row.transpose() * w;
        self.atb += row * rhs * w;
    }

    /// Adds the body at time `t` (s); `len` are the template's bone lengths per segment.
    pub fn observe(&mut self, t: f64, body: &Body, len: &[f64; SEGMENT_COUNT]) {
        if !t.is_finite() || t - self.last_t < EVERY_S {
            return;
        }
        let feet = [LEGS[0][2], LEGS[1][2]].map(|s| body.world[s.index()].rotation);
        if t - self.last_t > 0.2 {
            self.recent.clear();
            self.stance = None;
        }
        self.last_t = t;
        self.recent.push_back((t, feet));
        while self.recent.len() > 2 && t - self.recent[1].0 >= SPEED_BASE_S {
            self.recent.pop_front();
        }
        // The foot's turn rate over a tenth of a second: differences of single samples would be
        // the sensors' noise (1° per sample is ~1 rad/s at 50 Hz).
        let (tp, fp) = self.recent[0];
        let dt = t - tp;
        if dt < SPEED_BASE_S {
            return;
        }
        let ankle_y = |side: usize| body.world[LEGS[side][2].index()].translation.y;
        let side = usize::from(ankle_y(1) < ankle_y(0));
        let speed = (fp[side].inverse() * feet[side]).angle() / dt;
        let Some(p) = parts(body, side, len) else { return };
        if speed > STILL_RAD_S {
            self.stance = None;
            return;
        }
        // The floor row.
        self.add(Vector3::new(p.torso.y, p.leg.y, 1.0), p.head.y - p.lever.y);
        match self.stance {
            Some(s) if s.side == side && t - s.t0 <= MAX_STANCE_S => {
                let (dt_, dl) = (p.torso - s.first.torso, p.leg - s.first.leg);
                let rhs = (p.head - s.first.head) - (p.lever - s.first.lever);
                for i in 0..3 {
                    self.add(Vector3::new(dt_[i], dl[i], 0.0), rhs[i]);
                }
                self.stance_rows += 3;
            }
            _ => self.stance = Some(Stance { side, t0: t, first: p }),
        }
    }

    /// `(s_t, s_l)`: the torso's and the legs' lengths over the template's, once known.
    pub fn scales(&self) -> Option<(f64, f64)> {
        if self.stance_rows < MIN_STANCE_ROWS {
            return None;
        }
        let x = self.ata.cholesky()?.solve(&self.atb);
        let c = |v: f64| v.clamp(SCALE_RANGE.0, SCALE_RANGE.1);
        // An ankle height no human has says the body's chain does not reach the floor as
        // laid out (its bones tilted from a wrong start layout or calibration), not that its
        // lengths are off: the lengths would only trade one error for another.
        let ankle_ok =
            (ANKLE_RANGE_M.0 * self.scale..=ANKLE_RANGE_M.1 * self.scale).contains(&x[2]);
        (ankle_ok && x[0].is_finite() && x[1].is_finite()).then(|| (c(x[0]), c(x[1])))
    }
}

/// Unit vector of bone `s` in its parent's frame times the template length `l`.
fn scaled_bone(body: &Body, s: Segment, l: f64) -> Option<Vector3<f64>> {
    let b = &body.bones[s.index()];
    let p = b.parent?;
    Some(body.world[p].rotation * b.offset.try_normalize(1e-9)? * l)
}

fn parts(body: &Body, side: usize, len: &[f64; SEGMENT_COUNT]) -> Option<Parts> {
    // The torso's bones turned by the measured segments only (the hips' sensor for the
    // lower two, the chest's for the upper three), not by the filter's unmeasured spine
    // segments: those are bent by the head's pull itself, which would explain the head's
    // motion by the torso whatever its length. The start pose lays each unmeasured segment out
    // in its parent's frame, so each bone vector is in that measured frame at the start.
    let mut torso = Vector3::zeros();
    for (i, s) in TORSO.into_iter().enumerate() {
        let frame = if i < 2 { Segment::Hips } else { Segment::Chest };
        let b = &body.bones[s.index()];
        torso +=
            body.world[frame.index()].rotation * (b.offset.try_normalize(1e-9)? * len[s.index()]);
    }
    let [hip, knee, ankle] = LEGS[side];
    let lever = -(body.world[Segment::Hips.index()].rotation * body.bones[hip.index()].offset);
    let leg = -(scaled_bone(body, knee, len[knee.index()])?
        + scaled_bone(body, ankle, len[ankle.index()])?);
    let head = body.world[Segment::Head.index()].translation.vector;
    let ok = [head, torso, lever, leg].iter().all(|v| v.iter().all(|x| x.is_finite()));
    ok.then_some(Parts { head, torso, lever, leg })
}

/// Sets the torso's and the legs' bone lengths of `body` to the template's `len` times
/// `(s_t, s_l)`, keeping every bone's direction.
pub fn apply(body: &mut Body, len: &[f64; SEGMENT_COUNT], scales: (f64, f64)) {
    let mut set = |s: Segment, k: f64| {
        let b = &mut body.bones[s.index()];
        if let Some(d) = b.offset.try_normalize(1e-9) {
            b.offset = d * len[s.index()] * k;
        }
    };
    for s in TORSO {
        set(s, scales.0);
    }
    for leg in LEGS {
        set(leg[1], scales.1);
        set(leg[2], scales.1);
    }
    body.forward();
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Translation3};

    use super::*;
    use crate::fusion::tests::template_body;
    use crate::skeleton::BodyTemplate;

    /// Runs a user whose torso is `torso` times and whose legs `legs` times the template's,
    /// standing on the left foot (ankle `ankle_m` above the floor) and swinging over it, for
    /// `secs` seconds, and returns the estimate.
    fn run(torso: f64, legs: f64, ankle_m: f64, secs: f64) -> Option<(f64, f64)> {
        let t = BodyTemplate::scaled(1.63);
        let len: [f64; SEGMENT_COUNT] = std::array::from_fn(|i| t.bones[i].norm());
        let prior_ankle: f64 = [Segment::Hips, LEGS[0][0], LEGS[0][1], LEGS[0][2]]
            .iter()
            .map(|s| t.bones[s.index()].y)
            .sum();
        let mut est = BodySize::new(prior_ankle, t.scale);
        let mut body = template_body(&t, 30.0);
        let rx = |a: f64| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a);
        let rz = |a: f64| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a);
        let ankle = Vector3::new(0.09, ankle_m, 0.0);
        let bone = |s: Segment| t.bones[s.index()];
        let mut time = 0.0;
        while time < secs {
            let w = 2.0 * std::f64::consts::PI * 0.7 * time;
            // The stance leg swings forward and sideways over the planted foot, the knee
            // flexing a little; the torso leans on its own rhythm.
            let shin = rx(0.3 * w.sin()) * rz(0.08 * (0.5 * w).cos());
            let thigh = shin * rx(-0.15 * (1.0 + (2.0 * w).sin()));
            let hips = rx(0.12 * (w + 1.0).sin()) * rz(0.06 * (0.3 * w).sin());
            let chest = hips * rx(0.2 * (0.6 * w + 2.0).sin());
            let knee = ankle - shin * bone(LEGS[0][2]) * legs;
            let hip = knee - thigh * bone(LEGS[0][1]) * legs;
            let root = hip - hips * bone(LEGS[0][0]);
            let spine_top = root + hips * (bone(Segment::Spine) + bone(Segment::Chest)) * torso;
            let upper = bone(Segment::UpperChest) + bone(Segment::Neck) + bone(Segment::Head);
            let head = spine_top + chest * upper * torso;
            let set = |b: &mut Body, s: Segment, q: UnitQuaternion<f64>, p: Vector3<f64>| {
                b.world[s.index()] = Isometry3::from_parts(Translation3::from(p), q);
            };
            set(&mut body, Segment::Hips, hips, root);
            set(&mut body, Segment::Chest, chest, root);
            set(&mut body, Segment::Head, chest, head);
            set(&mut body, LEGS[0][0], thigh, hip);
            set(&mut body, LEGS[0][1], shin, knee);
            set(&mut body, LEGS[0][2], UnitQuaternion::identity(), ankle);
            // The other foot in the air, turning.
            set(&mut body, LEGS[1][2], rx(w), ankle + Vector3::new(-0.18, 0.25, 0.0));
            est.observe(time, &body, &len);
            time += 0.01;
        }
        est.scales()
    }

    #[test]
    fn a_short_torso_is_learned_from_the_head_over_a_planted_foot() {
        let (torso, legs) = run(0.85, 1.0, 0.09, 30.0).expect("an answer after 30 s");
        assert!((torso - 0.85).abs() < 0.02, "torso scale {torso}");
        assert!((legs - 1.0).abs() < 0.02, "leg scale {legs}");
        let (torso, _) = run(1.1, 1.0, 0.07, 30.0).expect("an answer after 30 s");
        assert!((torso - 1.1).abs() < 0.02, "torso scale {torso}");
    }

    #[test]
    fn no_answer_before_enough_stance_nor_for_a_chain_that_misses_the_floor() {
        assert_eq!(run(0.85, 1.0, 0.09, 1.0), None);
        // An ankle 0.3 m above the floor: the chain as laid out cannot stand on it.
        assert_eq!(run(1.0, 1.0, 0.3, 30.0), None);
    }
}
