//! A knee's hinge learned from the thigh and shin IMUs' relative rotation ([`KneeHinge`]), and
//! the start pose's knee bend it reveals.
//!
//! # Why
//! The bones of an IMU-only leg are laid out from the start pose (see `SkeletonFusion::init`):
//! the knee straight below the hip and the ankle straight below the knee, in whatever frames
//! the straps give the sensors. A user who starts with the knees bent by θ₀ keeps the thigh
//! and the shin each off by part of θ₀ for good (cmu_131_02 starts at ~29°: knees 6-8 cm
//! behind the truth, ankles 11-14 cm ahead, even with an oracle calibration).
//!
//! The knee is a hinge. With `Q` a sensor's stage rotation and `M` its unknown mount, the
//! thigh-to-shin rotation `R(t) = Q_thigh⁻¹ · Q_shin = M_t⁻¹ · Rot(x, θ(t)) · M_s`, so the
//! increment `R(t₂)·R(t₁)⁻¹ = Rot(M_t⁻¹·x, θ₂ − θ₁)` turns about the hinge axis fixed in the
//! thigh sensor's frame, and `R(t₁)⁻¹·R(t₂)` about the same axis in the shin sensor's frame:
//! the mounts and the suit's yaw drift (one base for both sensors) cancel. The flexion is the
//! twist of `R(t)` about that axis; the straightest knee seen (a low percentile, robust to the
//! sensors' noise) is its zero, so the start's bend is `θ₀ = θ(start) − θ_min`.
//!
//! The start layout is then corrected about the hinge: the thigh turned forward by `φ_t` and
//! the shin back by `φ_s`, `φ_t + φ_s = θ₀`, with the ankle kept below the hip
//! (`L_t·sin φ_t = L_s·sin φ_s`): a user who stands with bent knees keeps the feet under the
//! body. The straight knee then lays thigh and shin on one line, as the start layout did.
//!
//! # Contract
//! - [`KneeHinge::add`] takes one relative rotation `Q_thigh⁻¹ · Q_shin` of two samples of one
//!   system true at (nearly) the same time. Non-finite input is ignored.
//! - [`KneeHinge::start`] records the relative rotation of a start pose, the sign priors (the
//!   body's left in each sensor's frame at the start, which only signs the axes) and the two
//!   bone vectors laid out there (the knee in the thigh's frame, the ankle in the shin's).
//! - [`KneeHinge::corrected`] gives the two bone vectors corrected for the start's bend, once
//!   the hinge is learned ([`MIN_TOTAL_RAD`] of hinge motion, [`MIN_CONSISTENCY`]); `None`
//!   before, or when the answer is implausible (the bend outside `0..MAX_BEND_RAD`).
//! - Frames: sensor frames as the samples give them; radians. Pure, deterministic, no clock.

use nalgebra::{Unit, UnitQuaternion, Vector3};

/// Least rotation between two relative rotations for their increment to give the axis (rad):
/// well above the two sensors' noise (1° each).
pub const MIN_STEP_RAD: f64 = 0.15;
/// Hinge motion accumulated (rad, summed over increments) before the axis is trusted.
pub const MIN_TOTAL_RAD: f64 = 4.0;
/// Length of the signed sum of increment axes over their summed angles: 1 for a perfect hinge;
/// below this the two sensors do not share a hinge (not a knee, or a slipping strap).
pub const MIN_CONSISTENCY: f64 = 0.8;
/// Least time between two kept relative rotations (s) and how many are kept for the flexion's
/// zero (about two minutes).
pub const KEEP_EVERY_S: f64 = 0.02;
pub const KEEP_MAX: usize = 6000;
/// The percentile of the flexion taken as the straight knee (robust to the sensors' noise).
pub const STRAIGHT_PERCENTILE: f64 = 0.01;
/// A start bend beyond this (rad) is not a standing start: no correction.
pub const MAX_BEND_RAD: f64 = 1.2;
/// Thigh and shin samples at most this far apart (s) are paired.
pub const PAIR_S: f64 = 0.006;
/// [`KneeHinge::sensor`] offers a correction every this many pairs.
pub const OFFER_EVERY: usize = 100;

/// The start pose one correction refers to.
#[derive(Clone, Copy, Debug)]
struct Start {
    rel: UnitQuaternion<f64>,
    knee: Vector3<f64>,
    ankle: Vector3<f64>,
}

/// One knee's hinge (see the module documentation).
#[derive(Clone, Debug, Default)]
pub struct KneeHinge {
    /// The relative rotation the next increment is measured from.
    base: Option<UnitQuaternion<f64>>,
    /// Signed sums of increment rotation vectors, in the thigh's and the shin's frame.
    sum_t: Vector3<f64>,
    sum_s: Vector3<f64>,
    /// Summed increment angles.
    total: f64,
    /// Sign priors: the body's left in the thigh's and the shin's frame.
    prior_t: Option<Vector3<f64>>,
    prior_s: Option<Vector3<f64>>,
    /// Kept relative rotations (for the flexion's zero), with the time of the last one kept.
    kept: Vec<UnitQuaternion<f64>>,
    next_keep: usize,
    last_keep_s: f64,
    start: Option<Start>,
    /// The newest thigh and shin samples (time s, stage rotation), and pairs since the last
    /// offer.
    newest: [Option<(f64, UnitQuaternion<f64>)>; 2],
    pairs: usize,
}

/// Twist angle of `q` about unit axis `a` (swing-twist decomposition), in (−π, π].
fn twist(q: &UnitQuaternion<f64>, a: &Vector3<f64>) -> f64 {
    let q = q.as_ref();
    let along = q.imag().dot(a);
    let mut ang = 2.0 * along.atan2(q.w);
    if ang > std::f64::consts::PI {
        ang -= 2.0 * std::f64::consts::PI;
    } else if ang <= -std::f64::consts::PI {
        ang += 2.0 * std::f64::consts::PI;
    }
    ang
}

impl KneeHinge {
    /// An empty hinge.
    pub fn new() -> KneeHinge {
        KneeHinge::default()
    }

    /// One sample of the thigh (`shin == false`) or the shin sensor: its stage rotation true
    /// at `t_s`. Paired with the other sensor's newest sample when they are at most
    /// [`PAIR_S`] apart; every [`OFFER_EVERY`] pairs, the [`KneeHinge::corrected`] bones.
    pub fn sensor(
        &mut self,
        t_s: f64,
        shin: bool,
        q: &UnitQuaternion<f64>,
    ) -> Option<(Vector3<f64>, Vector3<f64>)> {
        self.newest[usize::from(shin)] = Some((t_s, *q));
        let (Some((tt, qt)), Some((ts, qs))) = (self.newest[0], self.newest[1]) else {
            return None;
        };
        if (tt - ts).abs() > PAIR_S {
            return None;
        }
        self.add(t_s, &(qt.inverse() * qs));
        // Each sample pairs once.
        self.newest = [None, None];
        self.pairs += 1;
        if !self.pairs.is_multiple_of(OFFER_EVERY) {
            return None;
        }
        self.corrected()
    }

    /// Adds the relative rotation `rel = Q_thigh⁻¹ · Q_shin` true at `t_s` (seconds, any
    /// monotonic base).
    pub fn add(&mut self, t_s: f64, rel: &UnitQuaternion<f64>) {
        if !rel.coords.iter().all(|c| c.is_finite()) || !t_s.is_finite() {
            return;
        }
        if self.kept.is_empty() || t_s - self.last_keep_s >= KEEP_EVERY_S {
            if self.kept.len() < KEEP_MAX {
                self.kept.push(*rel);
            } else {
                self.kept[self.next_keep] = *rel;
                self.next_keep = (self.next_keep + 1) % KEEP_MAX;
            }
            self.last_keep_s = t_s;
        }
        let Some(base) = self.base else {
            self.base = Some(*rel);
            return;
        };
        let inc_t = rel * base.inverse();
        if inc_t.angle() < MIN_STEP_RAD {
            return;
        }
        let inc_s = base.inverse() * rel;
        let (vt, vs) = (inc_t.scaled_axis(), inc_s.scaled_axis());
        // Signed onto the running sum (or the prior) so that back-and-forth bending adds up.
        let sign_t = match (self.sum_t.norm() > 0.0, self.prior_t) {
            (true, _) => self.sum_t.dot(&vt).signum(),
            (false, Some(p)) => p.dot(&vt).signum(),
            (false, None) => 1.0,
        };
        // The shin's increment turns by the same angle in the same sense about its axis.
        self.sum_t += sign_t * vt;
        self.sum_s += sign_t * vs;
        self.total += inc_t.angle();
        self.base = Some(*rel);
    }

    /// Records a start pose: its relative rotation, the body's left in the thigh's and the
    /// shin's frame there (signs only), and the bones laid out there (the knee in the thigh's
    /// frame, the ankle in the shin's).
    pub fn start(
        &mut self,
        rel: &UnitQuaternion<f64>,
        left_t: &Vector3<f64>,
        left_s: &Vector3<f64>,
        knee: &Vector3<f64>,
        ankle: &Vector3<f64>,
    ) {
        self.prior_t = Some(*left_t);
        self.prior_s = Some(*left_s);
        self.start = Some(Start { rel: *rel, knee: *knee, ankle: *ankle });
    }

    /// The hinge axes in the thigh's and the shin's frame (unit), signed so that a positive
    /// turn about them is flexion (the prior's left: the shin swings back), once learned.
    pub fn axes(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        if self.total < MIN_TOTAL_RAD || self.sum_t.norm() < MIN_CONSISTENCY * self.total {
            return None;
        }
        let (at, as_) = (self.sum_t.try_normalize(1e-9)?, self.sum_s.try_normalize(1e-9)?);
        let p = self.prior_t?;
        let sign = at.dot(&p);
        if sign.abs() < 0.3 * p.norm() {
            return None;
        }
        let s = sign.signum();
        Some((s * at, s * as_))
    }

    /// The flexion of `rel` above the straightest knee kept (rad), once learned.
    pub fn bend(&self, rel: &UnitQuaternion<f64>) -> Option<f64> {
        let (at, _) = self.axes()?;
        let reference = *self.kept.first()?;
        let flex = |q: &UnitQuaternion<f64>| twist(&(q * reference.inverse()), &at);
        let mut all: Vec<f64> = self.kept.iter().map(flex).collect();
        let k = ((all.len() as f64 * STRAIGHT_PERCENTILE) as usize).min(all.len() - 1);
        let (_, straight, _) = all.select_nth_unstable_by(k, f64::total_cmp);
        Some(flex(rel) - *straight)
    }

    /// The start's bone vectors (knee in the thigh's frame, ankle in the shin's) corrected for
    /// the start's knee bend, keeping their lengths; `None` until learned or when implausible.
    pub fn corrected(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let st = self.start?;
        let (at, as_) = self.axes()?;
        let bend = self.bend(&st.rel)?;
        if !(0.0..MAX_BEND_RAD).contains(&bend) {
            return None;
        }
        let (lt, ls) = (st.knee.norm(), st.ankle.norm());
        // The ankle below the hip: lt·sin φt = ls·sin(θ₀ − φt).
        let phi_t = (ls * bend.sin()).atan2(lt + ls * bend.cos());
        let phi_s = bend - phi_t;
        // Flexion turns the shin back about +axis: the thigh was forward of the layout (−φt),
        // the shin behind it (+φs).
        let knee = UnitQuaternion::from_axis_angle(&Unit::new_unchecked(at), -phi_t) * st.knee;
        let ankle = UnitQuaternion::from_axis_angle(&Unit::new_unchecked(as_), phi_s) * st.ankle;
        Some((knee, ankle))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_rotation(rng: &mut ChaCha8Rng, max_rad: f64) -> UnitQuaternion<f64> {
        let v = Vector3::new(
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
        );
        UnitQuaternion::from_scaled_axis(v.normalize() * rng.gen_range(0.0..max_rad))
    }

    /// A leg whose thigh turns about the hip and whose knee bends about the thigh's X (the
    /// body's left), seen by two sensors with random mounts; the start is a bent-knee stance
    /// with the ankle below the hip. The corrected layout must put knee and ankle where the
    /// truth has them at every later time, and much closer than the uncorrected layout.
    #[test]
    fn a_bent_knee_start_is_corrected_from_the_hinge() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mt, ms) = (random_rotation(&mut rng, 0.35), random_rotation(&mut rng, 0.35));
        let yaw0 = random_rotation(&mut rng, 3.0);
        let x = Vector3::x_axis();
        let (lt, ls) = (0.42, 0.40);
        let down = -Vector3::y();
        // Truth segment rotations (stage) for hip pitch `h` and knee flexion `k`.
        let pose = |h: f64, k: f64, yaw: f64| {
            let base = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw);
            let gt = base * UnitQuaternion::from_axis_angle(&x, -h);
            let gs = gt * UnitQuaternion::from_axis_angle(&x, k);
            (gt, gs)
        };
        // The start: knee bent 0.5 rad, ankle below the hip (split for these lengths).
        let k0: f64 = 0.5;
        let h0 = (ls * k0.sin()).atan2(lt + ls * k0.cos());
        let (gt0, gs0) = pose(h0, k0, 0.3);
        let (qt0, qs0) = (gt0 * mt, gs0 * ms);
        let body = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3);
        let knee0 = qt0.inverse() * (body * down) * lt;
        let ankle0 = qs0.inverse() * (body * down) * ls;
        let mut hinge = KneeHinge::new();
        let left = body * Vector3::x();
        hinge.start(
            &(qt0.inverse() * qs0),
            &(qt0.inverse() * left),
            &(qs0.inverse() * left),
            &knee0,
            &ankle0,
        );
        assert!(hinge.corrected().is_none(), "nothing learned yet");
        // Gait-like motion: knee 0.05-1.2 rad, hip ±0.5 rad, the body turning, 1° noise; the
        // yaw drift of the suit's base is common to both sensors.
        let noise = |rng: &mut ChaCha8Rng| random_rotation(rng, 1f64.to_radians());
        for i in 0..3000 {
            let t = i as f64 * 0.01;
            let k = 0.05 + 0.575 * (1.0 - (t * 5.0).cos());
            let h = 0.5 * (t * 2.5).sin();
            let (gt, gs) = pose(h, k, 0.3 + 0.2 * t);
            let drift =
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw0.angle() + t * 0.01);
            let (qt, qs) = (drift * gt * mt * noise(&mut rng), drift * gs * ms * noise(&mut rng));
            hinge.add(t, &(qt.inverse() * qs));
        }
        let (knee, ankle) = hinge.corrected().expect("learned");
        let (at, _) = hinge.axes().unwrap();
        assert!((at - mt.inverse() * Vector3::x()).norm() < 0.03, "thigh axis {at:?}");
        // Score the layouts over the motion (hip at the origin).
        let (mut err_new, mut err_old) = (0.0f64, 0.0f64);
        for i in 0..100 {
            let t = i as f64 * 0.3;
            let k = 0.05 + 0.575 * (1.0 - (t * 5.0).cos());
            let (gt, gs) = pose(0.5 * (t * 2.5).sin(), k, 0.3);
            let true_knee = gt * down * lt;
            let true_ankle = true_knee + gs * down * ls;
            let (qt, qs) = (gt * mt, gs * ms);
            let fk = |kn: &Vector3<f64>, an: &Vector3<f64>| (qt * kn, qt * kn + qs * an);
            let (k_new, a_new) = fk(&knee, &ankle);
            let (k_old, a_old) = fk(&knee0, &ankle0);
            err_new = err_new.max((k_new - true_knee).norm()).max((a_new - true_ankle).norm());
            err_old = err_old.max((k_old - true_knee).norm()).max((a_old - true_ankle).norm());
        }
        // The straightest knee seen is 0.05 rad: the zero is off by about that (2 cm).
        assert!(err_new < 0.035, "corrected layout off by {err_new} m");
        assert!(err_old > 0.09, "the uncorrected layout was off by {err_old} m");
        assert!(err_new < err_old / 3.0, "{err_new} against {err_old} m");
    }

    #[test]
    fn two_unhinged_sensors_give_no_axis() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut hinge = KneeHinge::new();
        for i in 0..3000 {
            hinge.add(i as f64 * 0.01, &random_rotation(&mut rng, 3.0));
        }
        assert!(hinge.axes().is_none());
    }
}
