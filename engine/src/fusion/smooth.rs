//! Output blending: the filter's corrections reach the output gradually and at a bounded rate,
//! so no measurement (a large 30 Hz update, a joint
//! reacquired after a dropout, a calibration that was re-solved after a bump, a system that
//! stopped) can make an output joint jump, and the noise of a 30 Hz skeleton stream is smoothed
//! at rest.
//!
//! # Frames, units, time
//! Stage space, metres, radians; times are the output times passed in (host clock, seconds
//! between calls). Velocities are the stage-frame velocities the filter reports with each joint.
//!
//! # Model
//! The output is the filter's pose plus an offset, `y = o ⊕ x`, per body joint. Each step, the
//! caller gives the filter's output pose both *before* this step's new information (the old
//! state brought to the output time and pulled onto the anchors there) and after it. The motion
//! from the previous call's filter output to that *before* pose (the anchors' pull on the chain
//! as the head and hands move, the filter's own prediction) passes through as a velocity that
//! changes by at most `max_accel` (m/s²) or `max_rate_accel` (rad/s²); whatever
//! it does beyond that (near a stretched arm the pull onto a moving hand swings the elbow by
//! 26-44 mm in one frame), and the step's correction (after against before), are absorbed into
//! the offset. Up to `free_m` / `free_rad` of it passes through at once; the rest of the offset
//! then decays with time constant `τ / (1 + speed / speed_scale)` (the speed: the magnitude of
//! the joint's velocity, freed of its noise above 5 Hz, low-passed at 1 Hz: One Euro's idea,
//! applied to the corrections, which at rest are mostly noise and in motion mostly catching
//! up), never faster than `max_speed` (m/s) or `max_rate` (rad/s), and with a velocity that
//! changes by at most `max_accel` or `max_rate_accel`: a correction that reverses (the filter's
//! estimate of a joint it barely sees swinging back and forth) turns the glide round gradually
//! instead of reversing it at once. So a frame-to-frame step of the output is the passed motion
//! plus the glide: it differs from the output's previous step by at most
//! `free + 2·max_accel·dt²` (15 mm per 90 Hz frame), whatever the filter or the anchors do, as
//! long as the offset stays under `max_offset_m`.
//! Joints copied from the runtime (head, controllers) pass through untouched: they are the
//! anchors the user sees. Joints marked `exact` (a precise tracker's joint) are their device's
//! pose too, except just after they become exact: the way from the previous output to the
//! device glides away like any correction, then they pass through untouched.

use nalgebra::{Isometry3, Translation3, Vector3};

use crate::math::so3;
use crate::motion::SEGMENT_COUNT;
use crate::pipeline::{FusedJoint, JointSource};
use crate::time::Timestamp;

/// Tunables of the blending.
#[derive(Clone, Copy, Debug)]
pub struct BlendConfig {
    /// Time constant of the correction (s).
    pub tau_s: f64,
    /// Joint speed at which the time constant is halved (m/s).
    pub speed_scale: f64,
    /// Largest correction speed beyond the joint's own motion (m/s).
    pub max_speed: f64,
    /// Largest correction rate of the joint's rotation (rad/s).
    pub max_rate: f64,
    /// Largest change of the correction's velocity (m/s², rad/s²).
    pub max_accel: f64,
    pub max_rate_accel: f64,
    /// The part of a correction that passes through at once, per output (m, rad).
    pub free_m: f64,
    pub free_rad: f64,
    /// Largest offset kept (m, rad): beyond it a correction passes through, so the output never
    /// strays far from the filter.
    pub max_offset_m: f64,
    pub max_offset_rad: f64,
    /// Gaps longer than this restart the blending from the filter's pose (s).
    pub restart_after_s: f64,
}

impl Default for BlendConfig {
    fn default() -> Self {
        // At rest corrections are blended with the time constant of One Euro's 1 Hz minimum
        // cutoff (the baseline's own rest setting); at 0.3 m/s twice as fast, and so on. A
        // correction never slides a joint faster than 1.5 m/s beyond its motion (17 mm per
        // frame at 90 Hz), under the 20 mm per frame a user notices as a snap. Its velocity
        // changes by at most 60 m/s² (7 mm per frame at 90 Hz, so a glide turns round within
        // 50 ms): the rest of the 20 mm is left to the filter's own predicted motion.
        BlendConfig {
            tau_s: 0.16,
            max_speed: 1.5,
            speed_scale: 0.3,
            max_rate: 4.0,
            max_accel: 60.0,
            max_rate_accel: 160.0,
            free_m: 0.0,
            free_rad: 0.0,
            max_offset_m: 1.0,
            max_offset_rad: 1.5,
            restart_after_s: 0.5,
        }
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct JointBlend {
    /// Offset: output = (translation o_p + x.p, rotation Exp(o_r) · x.r).
    o_p: Vector3<f64>,
    o_r: Vector3<f64>,
    /// The velocity with which the offset currently decays (m/s, rad/s).
    v_p: Vector3<f64>,
    v_r: Vector3<f64>,
    /// The joint's velocity low-passed at 5 Hz, and its magnitude low-passed at 1 Hz (m/s).
    velocity: Vector3<f64>,
    speed: f64,
    /// The filter's output at the previous call (`None`: nothing to compare with yet).
    last_x: Option<Isometry3<f64>>,
    /// The velocity of the motion that passed through at the previous call (m/s, rad/s;
    /// `None`: no motion seen yet since a restart).
    u: Option<(Vector3<f64>, Vector3<f64>)>,
    /// Whether the joint was `exact` at the previous call.
    exact: bool,
}

/// The blending state of every body segment.
#[derive(Clone, Debug)]
pub struct OutputBlend {
    pub config: BlendConfig,
    /// Joints a precise tracker observes right now (set by the caller before each
    /// [`OutputBlend::apply`]): their glide may be as fast as they move.
    pub precise: [bool; SEGMENT_COUNT],
    /// Joints the caller reports exactly as a device shows them (precise trackers' joints):
    /// they pass through untouched, like the runtime's.
    pub exact: [bool; SEGMENT_COUNT],
    last: Option<Timestamp>,
    joints: [JointBlend; SEGMENT_COUNT],
}

impl Default for OutputBlend {
    fn default() -> Self {
        Self::new(BlendConfig::default())
    }
}

fn limit(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max {
        v * (max / n)
    } else {
        v
    }
}

/// One decay step of an offset `o` over `dt` > 0: towards `o · decay`, at a speed of at most
/// `max_speed`, with the previous decay velocity `v` changing by at most `max_accel · dt`.
/// Returns the new offset and decay velocity.
fn glide(
    o: Vector3<f64>,
    v: Vector3<f64>,
    decay: f64,
    max_speed: f64,
    max_accel: f64,
    dt: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    if dt <= 0.0 {
        return (o, v);
    }
    let wanted = limit(o * (1.0 - decay), max_speed * dt) / dt;
    let v = v + limit(wanted - v, max_accel * dt);
    (o - v * dt, v)
}

impl OutputBlend {
    pub fn new(config: BlendConfig) -> Self {
        OutputBlend {
            config,
            precise: [false; SEGMENT_COUNT],
            exact: [false; SEGMENT_COUNT],
            last: None,
            joints: [JointBlend::default(); SEGMENT_COUNT],
        }
    }

    /// Forgets the offsets: the next output is the filter's (a restarted body).
    pub fn reset(&mut self) {
        self.last = None;
        self.joints = [JointBlend::default(); SEGMENT_COUNT];
    }

    /// The largest position offset of any joint (m): how far the output is from the filter.
    pub fn max_offset(&self) -> f64 {
        self.joints.iter().map(|j| j.o_p.norm()).fold(0.0, f64::max)
    }

    /// Blends the body joints of `joints` (in place, the filter's poses after this step) at
    /// output time `t`; `before[segment]` is the filter's pose at `t` before this step's
    /// information (`None`: nothing to blend from, e.g. a restarted body).
    pub fn apply(
        &mut self,
        t: Timestamp,
        joints: &mut [FusedJoint],
        before: Option<&[Isometry3<f64>]>,
    ) {
        let dt = self.last.map(|l| (t - l).as_secs_f64());
        let Some(before) =
            before.filter(|_| dt.is_some_and(|d| (0.0..=self.config.restart_after_s).contains(&d)))
        else {
            self.reset();
            for j in joints.iter() {
                if let Some(seg) = j.body_segment().filter(|_| j.source != JointSource::Runtime) {
                    // A restart has no previous output to glide from: an exact joint is exact.
                    let i = seg.index();
                    self.joints[i].last_x = Some(j.stage_from_joint);
                    self.joints[i].exact = self.exact[i];
                }
            }
            self.last = Some(t);
            return;
        };
        let dt = dt.unwrap_or(0.0);
        let c = self.config;
        // First-order low-pass gains at `hz` over `dt`.
        let lp = |hz: f64| 1.0 - (-dt * 2.0 * std::f64::consts::PI * hz).exp();
        let (lp5, lp1) = (lp(5.0), lp(1.0));
        for j in joints.iter_mut() {
            let Some(seg) = j.body_segment() else { continue };
            let i = seg.index();
            if j.source == JointSource::Runtime {
                self.joints[i] = JointBlend::default();
                continue;
            }
            if self.exact[i] {
                let max_speed = c.max_speed + self.joints[i].speed;
                self.joints[i] =
                    Self::passed_through(&self.joints[i], j, dt, (lp5, lp1), max_speed, &c);
                continue;
            }
            let (Some(x0), x) = (before.get(i), j.stage_from_joint) else { continue };
            let prev = self.joints[i];
            // The motion since the previous call (the filter before this step's information
            // against its previous output: the pull of the moving anchors on the chain, the
            // filter's prediction) passes through with a velocity that changes by at most
            // `max_accel`; the rest of it is treated as a correction. Near a stretched arm the
            // pull onto a moving hand swings the elbow by 26-44 mm in one frame.
            let (u, passed) = match prev.last_x.filter(|_| dt > 0.0) {
                Some(l) => {
                    let m_p = (x0.translation.vector - l.translation.vector) / dt;
                    let m_r = so3::log(&(x0.rotation * l.rotation.inverse())) / dt;
                    // The first motion after a restart has nothing to be compared with.
                    let (u_p, u_r) = prev.u.map_or((m_p, m_r), |(u_p, u_r)| {
                        (
                            u_p + limit(m_p - u_p, c.max_accel * dt),
                            u_r + limit(m_r - u_r, c.max_rate_accel * dt),
                        )
                    });
                    let passed = Isometry3::from_parts(
                        Translation3::from(l.translation.vector + u_p * dt),
                        so3::exp(&(u_r * dt)) * l.rotation,
                    );
                    (Some((u_p, u_r)), passed)
                }
                None => (prev.u, *x0),
            };
            // The correction (against the motion that passed), less what passes through at once.
            let e_p = x.translation.vector - passed.translation.vector;
            let e_r = so3::log(&(x.rotation * passed.rotation.inverse()));
            let e_p = e_p - limit(e_p, c.free_m);
            let e_r = e_r - limit(e_r, c.free_rad);
            let o_p = limit(prev.o_p - e_p, c.max_offset_m);
            let o_r = limit(so3::log(&(so3::exp(&prev.o_r) * so3::exp(&(-e_r)))), c.max_offset_rad);
            // Decay, faster the faster the joint moves (One Euro's idea applied to the
            // corrections: at rest they are mostly noise, in motion mostly catching up), at a
            // bounded rate.
            // The joint's speed: the magnitude of the filter's velocity with its noise above
            // 5 Hz (the kicks of each 30 Hz update, what jitter is) removed first, low-passed at
            // 1 Hz like One Euro's derivative. The magnitude of the raw velocity would count
            // that noise as speed (a joint the filter barely sees is never still in it) and
            // shorten the time constant at rest; low-passing the vector at 1 Hz would average
            // out a limb's swing and lag it in motion.
            let velocity = prev.velocity + lp5 * (j.linear_velocity - prev.velocity);
            let speed = prev.speed + lp1 * (velocity.norm() - prev.speed);
            let tau = c.tau_s / (1.0 + speed / c.speed_scale);
            let decay = if tau > 0.0 { (-dt / tau).exp() } else { 0.0 };
            // A joint a precise tracker follows closely (a foot in a kick, 5 m/s): the glide's
            // speed bound grows with the joint's own speed, as One Euro's cutoff does (held at
            // the rest bound the output trailed such a foot by up to 0.8 m). Its acceleration
            // bound, which keeps a step within 15 mm of the previous one, does not.
            let max_speed = if self.precise[i] { c.max_speed + speed } else { c.max_speed };
            let (o_p, v_p) = glide(o_p, prev.v_p, decay, max_speed, c.max_accel, dt);
            let (o_r, v_r) = glide(o_r, prev.v_r, decay, c.max_rate, c.max_rate_accel, dt);
            let b = JointBlend {
                o_p,
                o_r,
                v_p,
                v_r,
                velocity,
                speed,
                last_x: Some(x),
                u,
                exact: false,
            };
            j.stage_from_joint = Isometry3::from_parts(
                Translation3::from(x.translation.vector + b.o_p),
                so3::exp(&b.o_r) * x.rotation,
            );
            self.joints[i] = b;
        }
        self.last = Some(t);
    }

    /// The state of an `exact` joint, reported as its device shows it: its pose and motion are
    /// kept as if they had been the output's glide, so that when it stops being exact (its
    /// tracker drops out) the filter's pose is blended in from where the joint was, not snapped
    /// to. The other way round likewise: a joint that becomes exact (a foot tracker placed on
    /// its foot, a tracker back after a dropout) starts from its previous output, and the
    /// distance to the device's pose glides away like any correction (same time constant and
    /// bounds, at the precise joint's speed bound); once it is gone, under 10 µm and 10 µrad,
    /// the joint is the device's pose untouched.
    fn passed_through(
        prev: &JointBlend,
        j: &mut FusedJoint,
        dt: f64,
        (lp5, lp1): (f64, f64),
        max_speed: f64,
        c: &BlendConfig,
    ) -> JointBlend {
        let x = j.stage_from_joint;
        let velocity = prev.velocity + lp5 * (j.linear_velocity - prev.velocity);
        let speed = prev.speed + lp1 * (velocity.norm() - prev.speed);
        let moved = |l: &Isometry3<f64>| {
            (
                (x.translation.vector - l.translation.vector) / dt,
                so3::log(&(x.rotation * l.rotation.inverse())) / dt,
            )
        };
        let (o_p, o_r, u) = match prev.last_x.filter(|_| dt > 0.0) {
            // Just became exact: the offset is the whole way from the previous output (the
            // filter's pose then plus its offset) to the device's pose; the motion that passed
            // is the glide's.
            Some(l) if !prev.exact => (
                l.translation.vector + prev.o_p - x.translation.vector,
                so3::log(&(so3::exp(&prev.o_r) * l.rotation * x.rotation.inverse())),
                prev.u,
            ),
            Some(l) => (prev.o_p, prev.o_r, Some(moved(&l))),
            None => (Vector3::zeros(), Vector3::zeros(), None),
        };
        let o_p = limit(o_p, c.max_offset_m);
        let o_r = limit(o_r, c.max_offset_rad);
        let tau = c.tau_s / (1.0 + speed / c.speed_scale);
        let decay = if tau > 0.0 { (-dt / tau).exp() } else { 0.0 };
        let (o_p, v_p) = glide(o_p, prev.v_p, decay, max_speed, c.max_accel, dt);
        let (o_r, v_r) = glide(o_r, prev.v_r, decay, c.max_rate, c.max_rate_accel, dt);
        let gone = |o: Vector3<f64>, v: Vector3<f64>| {
            if o.norm() < 1e-5 {
                (Vector3::zeros(), Vector3::zeros())
            } else {
                (o, v)
            }
        };
        let ((o_p, v_p), (o_r, v_r)) = (gone(o_p, v_p), gone(o_r, v_r));
        if o_p != Vector3::zeros() || o_r != Vector3::zeros() {
            j.stage_from_joint = Isometry3::from_parts(
                Translation3::from(x.translation.vector + o_p),
                so3::exp(&o_r) * x.rotation,
            );
        }
        JointBlend { o_p, o_r, v_p, v_r, velocity, speed, last_x: Some(x), u, exact: true }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::Segment;
    use crate::pipeline::JointId;

    fn joint(p: Vector3<f64>, v: Vector3<f64>) -> FusedJoint {
        FusedJoint {
            id: JointId::Body { segment: Segment::LeftFoot },
            segment: Segment::LeftFoot,
            stage_from_joint: Isometry3::from_parts(Translation3::from(p), Default::default()),
            linear_velocity: v,
            angular_velocity: Vector3::zeros(),
            position_sigma: 0.01,
            rotation_sigma: 0.01,
            valid: true,
            tracked: true,
            source: JointSource::Fused,
            radius: 0.0,
        }
    }

    /// One 90 Hz frame `k` of a foot whose filter pose is `before` without this step's
    /// information and `after` with it, reported moving at `v`; returns the output position.
    fn foot_frame(
        b: &mut OutputBlend,
        k: usize,
        before: Vector3<f64>,
        after: Vector3<f64>,
        v: Vector3<f64>,
    ) -> Vector3<f64> {
        let mut bs = vec![Isometry3::identity(); SEGMENT_COUNT];
        bs[Segment::LeftFoot.index()] =
            Isometry3::from_parts(Translation3::from(before), Default::default());
        let mut js = [joint(after, v)];
        b.apply(Timestamp::from_secs_f64(k as f64 / 90.0), &mut js, (k > 0).then_some(&bs[..]));
        js[0].stage_from_joint.translation.vector
    }

    /// A joint moving at 1 m/s whose filter estimate steps by 0.4 m at once (a calibration
    /// re-solved after a bump, a joint reacquired after a dropout): the output's step beyond the
    /// motion stays under 20 mm per 90 Hz frame, and it reaches the new estimate within 1 s.
    #[test]
    fn a_step_in_the_filter_reaches_the_output_gradually() {
        let mut b = OutputBlend::default();
        let idx = Segment::LeftFoot.index();
        let v = Vector3::new(1.0, 0.0, 0.0);
        let step = Vector3::new(0.0, 0.24, 0.32);
        let mut prev_out: Option<Vector3<f64>> = None;
        let mut worst: f64 = 0.0;
        for k in 0..200 {
            let t = k as f64 / 90.0;
            let pos =
                |k: usize| v * (k as f64 / 90.0) + if k >= 45 { step } else { Vector3::zeros() };
            // Before this step's information the filter would have said the old estimate.
            let mut before = vec![Isometry3::identity(); SEGMENT_COUNT];
            let x0 = if k == 45 { pos(k) - step } else { pos(k) };
            before[idx] = Isometry3::from_parts(Translation3::from(x0), Default::default());
            let mut js = [joint(pos(k), v)];
            b.apply(Timestamp::from_secs_f64(t), &mut js, (k > 0).then_some(&before[..]));
            let y = js[0].stage_from_joint.translation.vector;
            if let Some(p) = prev_out {
                worst = worst.max(((y - p) - v / 90.0).norm());
            }
            prev_out = Some(y);
            if t > 1.5 {
                assert!((y - pos(k)).norm() < 1e-3, "{t}: {}", (y - pos(k)).norm());
            }
        }
        assert!(worst < 0.02, "{worst}");
        assert!(worst > 0.005, "the step was blended, not hidden: {worst}");
    }

    /// A foot shown exactly as its tracker has it, moving at 1 m/s, whose tracker then drops
    /// out while the filter's foot is 60 mm away: the output glides from where the foot was to
    /// the filter's, its step never more than 20 mm beyond the motion, and reaches it within 1 s.
    #[test]
    fn an_exact_joint_that_stops_being_exact_glides_to_the_filter() {
        let mut b = OutputBlend::default();
        let idx = Segment::LeftFoot.index();
        let v = Vector3::new(1.0, 0.0, 0.0);
        let off = Vector3::new(0.0, 0.06, 0.0);
        let truth = |k: usize| v * (k as f64 / 90.0);
        let (mut prev, mut worst) = (None::<Vector3<f64>>, 0.0f64);
        for k in 0..200usize {
            b.exact[idx] = k < 45;
            // While exact the caller hands the tracker's pose; then the filter's, 60 mm away.
            let x = if k < 45 { truth(k) } else { truth(k) + off };
            let y = foot_frame(&mut b, k, x, x, v);
            if let Some(p) = prev {
                worst = worst.max(((y - p) - v / 90.0).norm());
            }
            prev = Some(y);
            if k < 45 {
                assert!((y - truth(k)).norm() < 1e-12, "exact joints pass through");
            }
            if k > 135 {
                assert!((y - x).norm() < 1e-3, "{k}: {}", (y - x).norm());
            }
        }
        assert!(worst < 0.02, "{worst}");
    }

    /// A joint that becomes exact 60 mm (and 20°) from where its output was (a foot tracker placed
    /// on its foot, or back after a dropout) glides onto the device's pose within the per-frame
    /// bound and then is that pose exactly; it had snapped there in one frame.
    #[test]
    fn a_joint_that_becomes_exact_glides_onto_its_device() {
        let mut b = OutputBlend::default();
        let idx = Segment::LeftFoot.index();
        let v = Vector3::new(1.0, 0.0, 0.0);
        let off = Vector3::new(0.0, 0.06, 0.0);
        let truth = |k: usize| v * (k as f64 / 90.0);
        let turn = nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.35));
        let (mut prev, mut worst) = (None::<Vector3<f64>>, 0.0f64);
        for k in 0..200usize {
            b.exact[idx] = k >= 45;
            // The filter's estimate 60 mm off until the tracker's pose is handed, exact.
            let x = if k < 45 { truth(k) + off } else { truth(k) };
            let mut bs = vec![Isometry3::identity(); SEGMENT_COUNT];
            let pose = |p: Vector3<f64>| {
                let r = if k < 45 { Default::default() } else { turn };
                Isometry3::from_parts(Translation3::from(p), r)
            };
            bs[idx] = pose(x);
            let mut js = [joint(x, v)];
            js[0].stage_from_joint = pose(x);
            let t = Timestamp::from_secs_f64(k as f64 / 90.0);
            b.apply(t, &mut js, (k > 0).then_some(&bs[..]));
            let y = js[0].stage_from_joint;
            let p = y.translation.vector;
            if let Some(q) = prev {
                worst = worst.max(((p - q) - v / 90.0).norm());
            }
            prev = Some(p);
            if k == 45 {
                assert!((p - truth(k)).norm() > 0.05, "no snap onto the device: {}", p - truth(k));
                assert!(y.rotation.angle_to(&turn) > 0.3, "nor in rotation");
            }
            if k > 135 {
                assert_eq!(y, pose(x), "{k}: the device's pose exactly once the glide is over");
            }
        }
        assert!(worst < 0.02, "{worst}");
    }

    /// A precisely tracked joint moving at 3 m/s whose filter estimate steps by 0.4 m: its
    /// glide is faster than the rest bound, and its step still never differs from the previous
    /// one by more than the acceleration bound allows.
    #[test]
    fn a_precise_fast_joint_glides_faster_within_the_acceleration_bound() {
        let run = |precise: bool| {
            let mut b = OutputBlend::default();
            b.precise[Segment::LeftFoot.index()] = precise;
            let v = Vector3::new(3.0, 0.0, 0.0);
            let step = Vector3::new(0.0, 0.24, 0.32);
            let pos =
                |k: usize| v * (k as f64 / 90.0) + if k >= 90 { step } else { Vector3::zeros() };
            let (mut prev, mut prev_step): (Option<Vector3<f64>>, Option<Vector3<f64>>) =
                (None, None);
            let (mut worst, mut caught_up_at) = (0.0f64, None);
            for k in 0..270usize {
                let before = if k == 90 { pos(k) - step } else { pos(k) };
                let y = foot_frame(&mut b, k, before, pos(k), v);
                if let Some(p) = prev {
                    if let Some(ps) = prev_step {
                        worst = worst.max(((y - p) - ps).norm());
                    }
                    prev_step = Some(y - p);
                }
                prev = Some(y);
                if k > 90 && caught_up_at.is_none() && (y - pos(k)).norm() < 0.01 {
                    caught_up_at = Some(k);
                }
            }
            (worst, caught_up_at.unwrap_or(usize::MAX))
        };
        let (worst_precise, precise_at) = run(true);
        let (_, rest_at) = run(false);
        let bound = 2.0 * OutputBlend::default().config.max_accel / (90.0 * 90.0);
        assert!(worst_precise <= bound + 1e-6, "{worst_precise} > {bound}");
        assert!(precise_at < rest_at, "{precise_at} vs {rest_at}");
    }

    /// A filter estimate that swings back and forth by 0.3 m at every 30 Hz update (a joint it
    /// barely sees): the output glides after it, and its step changes by no more than the
    /// acceleration bound allows from one frame to the next, never reversing at once.
    #[test]
    fn a_swinging_estimate_turns_the_glide_round_gradually() {
        let mut b = OutputBlend::default();
        let at =
            |k: usize| Vector3::new(if (k / 3).is_multiple_of(2) { 0.15 } else { -0.15 }, 0.0, 0.0);
        let (mut prev, mut prev_step): (Option<Vector3<f64>>, Option<Vector3<f64>>) = (None, None);
        let (mut worst, mut moved): (f64, f64) = (0.0, 0.0);
        for k in 0..180usize {
            let y = foot_frame(&mut b, k, at(k.saturating_sub(1)), at(k), Vector3::zeros());
            if let Some(p) = prev {
                let step = y - p;
                moved = moved.max(step.norm());
                if let Some(ps) = prev_step {
                    worst = worst.max((step - ps).norm());
                }
                prev_step = Some(step);
            }
            prev = Some(y);
        }
        let bound = b.config.max_accel / (90.0 * 90.0);
        assert!(worst <= bound + 1e-6, "{worst} > {bound}");
        assert!(moved > 0.005, "the output follows: {moved}");
    }

    /// Ordinary motion the filter predicts passes through without lag, and runtime joints are
    /// never changed.
    #[test]
    fn predicted_motion_and_runtime_joints_pass_through() {
        let mut b = OutputBlend::default();
        let v = Vector3::new(0.0, 2.0, 0.0);
        for k in 0..50 {
            let t = k as f64 / 90.0;
            let p = v * t;
            let before: Vec<_> = (0..SEGMENT_COUNT)
                .map(|_| Isometry3::from_parts(Translation3::from(p), Default::default()))
                .collect();
            let mut rt = joint(p + Vector3::new(0.1, 0.0, 0.0), v);
            rt.source = JointSource::Runtime;
            rt.id = JointId::Body { segment: Segment::Head };
            rt.segment = Segment::Head;
            let mut js = [joint(p, v), rt];
            b.apply(Timestamp::from_secs_f64(t), &mut js, (k > 0).then_some(&before[..]));
            assert!((js[0].stage_from_joint.translation.vector - p).norm() < 1e-12);
            assert!(
                (js[1].stage_from_joint.translation.vector
                    - rt.stage_from_joint.translation.vector)
                    .norm()
                    < 1e-15
            );
        }
    }

    /// A joint whose filter pose, before any correction, moves on in uneven bursts (the pull of
    /// a moving hand on the elbow of a stretched arm: 0, 40, 0, 35 mm... per frame, as
    /// `before`), with no correction of its own: the output's step changes by no more than the
    /// two acceleration bounds allow, and it ends where the filter is.
    #[test]
    fn uneven_motion_before_the_correction_is_smoothed_too() {
        let mut b = OutputBlend::default();
        let burst = |k: usize| match k % 4 {
            1 => 0.040,
            3 => 0.035,
            _ => 0.0,
        };
        let mut x = Vector3::zeros();
        let (mut prev, mut prev_step): (Option<Vector3<f64>>, Option<Vector3<f64>>) = (None, None);
        let mut worst: f64 = 0.0;
        for k in 0..270usize {
            if k < 180 {
                x += Vector3::new(burst(k), 0.0, 0.0);
            }
            let y = foot_frame(&mut b, k, x, x, Vector3::zeros());
            if let Some(p) = prev {
                if let Some(ps) = prev_step {
                    worst = worst.max(((y - p) - ps).norm());
                }
                prev_step = Some(y - p);
            }
            prev = Some(y);
        }
        let bound = 2.0 * b.config.max_accel / (90.0 * 90.0);
        assert!(worst <= bound + 1e-6, "{worst} > {bound}");
        assert!(worst < 0.030, "the bursts were smoothed: {worst}");
        assert!((prev.unwrap() - x).norm() < 1e-3, "{}", (prev.unwrap() - x).norm());
    }

    /// A joint at rest whose reported velocity is noise (±0.5 m/s, reversing every frame) is
    /// still at rest for the blend: a 10 mm correction decays with the rest time constant, not
    /// with the shorter one of a joint moving at 0.5 m/s.
    #[test]
    fn velocity_noise_at_rest_keeps_the_rest_time_constant() {
        let mut b = OutputBlend::default();
        let step = Vector3::new(0.0, 0.0, 0.01);
        let tau_frames = (b.config.tau_s * 90.0).round() as usize;
        // A second at rest first, then the correction at frame 90.
        let mut y = Vector3::zeros();
        for k in 0..=90 + tau_frames {
            let v = Vector3::new(if k % 2 == 0 { 0.5 } else { -0.5 }, 0.0, 0.0);
            let before = if k <= 90 { Vector3::zeros() } else { step };
            let after = if k < 90 { Vector3::zeros() } else { step };
            y = foot_frame(&mut b, k, before, after, v);
        }
        // After one time constant about e⁻¹ of the correction is left (at 0.5 m/s, e⁻²·⁷).
        let left = (step - y).norm() / step.norm();
        assert!(left > 0.25 && left < 0.5, "{left}");
    }
}
