//! Angular and linear speed of every stream on a regular time grid.
//!
//! Contract: for each stream, `‖ω‖` (rad/s) and `‖v‖` (m/s) on grid points `g · GRID_NS` of the
//! stream's *own* time base (the host stamp for runtime devices, the arrival time for external
//! streams, which is `latency` late). Each value is a symmetric difference over `±half`:
//! `‖ω(t)‖ = angle(R(t−h)ᵀ R(t+h)) / 2h`, `‖v(t)‖ = ‖p(t+h) − p(t−h)‖ / 2h`, from the
//! interpolated history. `‖ω‖` is invariant to both unknown frames of AX = YB (the device offset
//! X and the system's base Y), so it needs no calibration; the symmetric operator has no phase
//! shift, and applying the *same* operator (same `h`) to every stream gives every stream the same
//! low-pass, so a cross-correlation peak is not biased by different sample rates. `‖v‖` is not
//! invariant to X (the lever arm adds `ω × x`), which only lowers its correlation; it serves the
//! position-only systems. A value bracketed by a sampling gap longer than `max_gap` (a dropout)
//! is missing (NaN), never invented; so is a value whose span contains a jump between two
//! consecutive samples faster than any body moves (`max_jump_omega` rad/s or `max_jump_speed`
//! m/s: a recentred space, a looped clip). Such a spike is no motion, and it would dominate a
//! correlation: its edges sit where each stream's samples happen to fall around the jump, not
//! at the latency.

use std::collections::VecDeque;

use nalgebra::Isometry3;

use crate::history::{Lookup, PoseHistory};
use crate::time::{Duration, Timestamp};

use super::CorrelationConfig;

/// Grid step (ns): 10 ms.
pub const GRID_NS: i64 = 10_000_000;

/// One grid value; a component is NaN when unknown (no rotation, no position, or a gap).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kin {
    /// ‖ω‖, rad/s.
    pub omega: f64,
    /// ‖v‖, m/s.
    pub speed: f64,
}

impl Kin {
    const MISSING: Kin = Kin { omega: f64::NAN, speed: f64::NAN };
    /// The component used for correlation: ‖ω‖ when `rotation`, else ‖v‖.
    pub fn field(&self, rotation: bool) -> f64 {
        if rotation {
            self.omega
        } else {
            self.speed
        }
    }
}

/// The grid series of one stream (a bounded ring, oldest first).
#[derive(Clone, Debug)]
pub struct KinSeries {
    first: i64,
    values: VecDeque<Kin>,
    next: Option<i64>,
    capacity: usize,
    has_rotation: bool,
    has_position: bool,
    /// Jumps found in the history not yet behind the grid: (time before, time after), ns.
    jumps: VecDeque<(i64, i64)>,
    /// The newest sample already checked for a jump.
    scanned: Option<Timestamp>,
}

fn ceil_div(a: i64, b: i64) -> i64 {
    -((-a).div_euclid(b))
}

/// Whether the step between two poses of one stream, `(time, pose)`, is faster than any body
/// moves (`max_jump_omega` rad/s if `rotation`, `max_jump_speed` m/s if `position`), over at
/// least `min_dt_s`: a jump of the space (a recentred runtime, a looped clip), not motion.
pub(super) fn is_jump(
    (ta, a): (Timestamp, &Isometry3<f64>),
    (tb, b): (Timestamp, &Isometry3<f64>),
    min_dt_s: f64,
    (rotation, position): (bool, bool),
    cfg: &CorrelationConfig,
) -> bool {
    let dt = (tb - ta).as_secs_f64().max(min_dt_s);
    let omega = a.rotation.angle_to(&b.rotation) / dt;
    let speed = (b.translation.vector - a.translation.vector).norm() / dt;
    (rotation && omega > cfg.max_jump_omega) || (position && speed > cfg.max_jump_speed)
}

impl KinSeries {
    pub fn new(capacity: usize, has_rotation: bool, has_position: bool) -> Self {
        KinSeries {
            first: 0,
            values: VecDeque::with_capacity(capacity + 1),
            next: None,
            capacity: capacity.max(4),
            has_rotation,
            has_position,
            jumps: VecDeque::new(),
            scanned: None,
        }
    }

    /// Records the jumps between consecutive samples newer than the last scan.
    fn scan_jumps(&mut self, hist: &PoseHistory, cfg: &CorrelationConfig) {
        let Some((t1, _)) = hist.latest() else { return };
        let from = self.scanned.unwrap_or(Timestamp(i64::MIN));
        let mut prev: Option<(Timestamp, &Isometry3<f64>)> = None;
        for (t, p) in hist.range(from, t1) {
            if let Some((tp, pp)) = prev {
                // Over at least one grid step: samples bunched by arrival jitter carry their
                // noise over a tiny interval, which is no speed.
                let min_dt_s = GRID_NS as f64 * 1e-9;
                let fields = (self.has_rotation, self.has_position);
                if is_jump((tp, pp), (t, p), min_dt_s, fields, cfg) {
                    self.jumps.push_back((tp.0, t.0));
                }
            }
            prev = Some((t, p));
        }
        self.scanned = Some(t1);
    }

    /// Extends the series with every grid point the history now covers on both sides.
    pub fn update(&mut self, hist: &PoseHistory, cfg: &CorrelationConfig) {
        let (Some((t0, _)), Some((t1, _))) = (hist.oldest(), hist.latest()) else { return };
        self.scan_jumps(hist, cfg);
        let (half, max_gap) = (cfg.speed_half_span, cfg.max_sample_gap);
        let h = half.0.max(1);
        let mut g = ceil_div(t0.0 + h, GRID_NS);
        if let Some(n) = self.next {
            g = g.max(n);
        }
        // Never fill more than the capacity in one go (a long-silent stream restarting).
        let last = (t1.0 - h).div_euclid(GRID_NS);
        if last - g > self.capacity as i64 {
            g = last - self.capacity as i64;
        }
        while g * GRID_NS + h <= t1.0 {
            let c = g * GRID_NS;
            let a = hist.query(Timestamp(c - h), Duration(-1));
            let b = hist.query(Timestamp(c + h), Duration(-1));
            let ok = |l: &Lookup<_>| l.gap().is_some_and(|gp| gp <= max_gap);
            while self.jumps.front().is_some_and(|j| j.1 <= c - h) {
                self.jumps.pop_front();
            }
            let jumped = self.jumps.iter().any(|j| j.0 < c + h);
            let kin = match (a.value(), b.value()) {
                (Some(pa), Some(pb)) if ok(&a) && ok(&b) && !jumped => {
                    let dt = 2.0 * h as f64 * 1e-9;
                    Kin {
                        omega: if self.has_rotation {
                            pa.rotation.angle_to(&pb.rotation) / dt
                        } else {
                            f64::NAN
                        },
                        speed: if self.has_position {
                            (pb.translation.vector - pa.translation.vector).norm() / dt
                        } else {
                            f64::NAN
                        },
                    }
                }
                _ => Kin::MISSING,
            };
            self.push(g, kin);
            g += 1;
        }
        self.next = Some(g);
    }

    fn push(&mut self, g: i64, kin: Kin) {
        if self.values.is_empty() || g < self.first {
            self.values.clear();
            self.first = g;
        }
        while self.first + (self.values.len() as i64) < g {
            self.values.push_back(Kin::MISSING);
        }
        if self.first + (self.values.len() as i64) == g {
            self.values.push_back(kin);
        }
        while self.values.len() > self.capacity {
            self.values.pop_front();
            self.first += 1;
        }
    }

    /// First and last grid index held.
    pub fn span(&self) -> Option<(i64, i64)> {
        (!self.values.is_empty()).then(|| (self.first, self.first + self.values.len() as i64 - 1))
    }

    /// The value at grid index `g`.
    pub fn get(&self, g: i64) -> Option<&Kin> {
        let i = g - self.first;
        if i < 0 {
            return None;
        }
        self.values.get(i as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    #[test]
    fn constant_rotation_rate_gives_its_speed_and_gaps_are_missing() {
        let mut h = PoseHistory::new(1000);
        for k in 0..300 {
            if (100..130).contains(&k) {
                continue; // a 0.3 s dropout
            }
            let t = k as f64 / 100.0;
            let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 2.0 * t);
            let p = Isometry3::from_parts(Translation3::new(0.5 * t, 0.0, 0.0), q);
            h.push(Timestamp::from_secs_f64(t), p).unwrap();
        }
        let mut s = KinSeries::new(1000, true, true);
        let cfg = CorrelationConfig {
            max_sample_gap: Duration::from_millis(100),
            ..CorrelationConfig::default()
        };
        s.update(&h, &cfg);
        let (g0, g1) = s.span().unwrap();
        assert!(g0 >= 5 && g1 <= 295, "{g0} {g1}");
        let v = s.get(50).unwrap();
        assert!((v.omega - 2.0).abs() < 1e-9 && (v.speed - 0.5).abs() < 1e-9, "{v:?}");
        assert!(s.get(115).unwrap().omega.is_nan());
        assert!((s.get(200).unwrap().omega - 2.0).abs() < 1e-9);
    }

    #[test]
    fn a_jump_no_body_makes_is_missing_and_fast_motion_is_not() {
        // 100 Hz, turning at 15 rad/s (a fast wrist), with a 1 m, 60° jump at t = 1.505 s.
        let mut h = PoseHistory::new(1000);
        for k in 0..300 {
            let t = k as f64 / 100.0;
            let jumped = if k > 150 { 1.0 } else { 0.0 };
            let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 15.0 * t)
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), jumped * 60f64.to_radians());
            let p = Isometry3::from_parts(Translation3::new(jumped, 0.0, 0.0), q);
            h.push(Timestamp::from_secs_f64(t), p).unwrap();
        }
        let mut s = KinSeries::new(1000, true, true);
        // Fed in pieces, as the histories grow: a jump found in one update still removes the
        // grid points of later ones.
        let mut part = PoseHistory::new(1000);
        for (t, p) in h.iter() {
            part.push(t, *p).unwrap();
            if part.len().is_multiple_of(7) {
                s.update(&part, &CorrelationConfig::default());
            }
        }
        s.update(&part, &CorrelationConfig::default());
        // Grid points whose ±50 ms span contains the jump (1.50-1.51 s) are missing.
        for g in 146..=155 {
            assert!(s.get(g).unwrap().omega.is_nan(), "{g}: {:?}", s.get(g));
        }
        for g in [100, 144, 157, 250] {
            let v = s.get(g).unwrap();
            assert!((v.omega - 15.0).abs() < 1e-6 && v.speed < 1e-9, "{g}: {v:?}");
        }
    }
}
