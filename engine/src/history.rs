//! Bounded, time-ordered histories of one stream's samples, with lookup at any time.
//!
//! A [`History<T>`] keeps the newest `capacity` samples `(Timestamp, T)` of one stream, sorted by
//! time, oldest first. Times are [`Timestamp`]s: i64 nanoseconds on the engine's host-monotonic
//! clock, already converted at the boundary (so a measurement's time is when it was *true*,
//! after latency correction, not when it arrived). Values keep whatever frame their stream uses;
//! a [`PoseHistory`] of `stage_from_hand` stays `stage_from_hand` at every time.
//!
//! [`History::query`] answers "what was the value at time t": exactly, by interpolating the two
//! bracketing samples, or by extrapolating a bounded distance past either end (at the velocity
//! of the last sample against one at least [`MIN_VELOCITY_BASE`] older); it says which and over
//! what time gap, so callers can weigh the answer. Lookups are binary searches, O(log n).
//!
//! Late samples (UDP reordering, streams whose latency estimate moved) are inserted in order as
//! long as they are not older than everything a full buffer still holds.

use crate::math::{slerp_pose, so3};
use crate::time::{Duration, Timestamp};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::collections::VecDeque;

/// Extrapolation takes its velocity over at least this long (and from at most
/// [`VELOCITY_BASE_SEARCH`] samples back).
pub const MIN_VELOCITY_BASE: Duration = Duration(5_000_000);
pub const VELOCITY_BASE_SEARCH: usize = 8;

/// Values that can be interpolated between two samples and extrapolated past the last one.
pub trait Interpolate: Clone {
    /// The value a fraction `s ∈ [0, 1]` of the way from `a` (s = 0) to `b` (s = 1).
    fn interpolate(a: &Self, b: &Self, s: f64) -> Self;
    /// Constant-velocity extrapolation past `last`: `s = (t - t_last) / (t_last - t_prev)`, so
    /// `s = 1` repeats the step from `prev` to `last` once more.
    fn extrapolate(prev: &Self, last: &Self, s: f64) -> Self;
}

impl Interpolate for Vector3<f64> {
    fn interpolate(a: &Self, b: &Self, s: f64) -> Self {
        a.lerp(b, s)
    }
    fn extrapolate(prev: &Self, last: &Self, s: f64) -> Self {
        last + (last - prev) * s
    }
}

impl Interpolate for UnitQuaternion<f64> {
    /// Shortest-geodesic slerp; total at 180° (unlike nalgebra's `slerp`, which panics there).
    fn interpolate(a: &Self, b: &Self, s: f64) -> Self {
        so3::plus(a, &(so3::minus(b, a) * s))
    }
    /// Constant body-frame angular velocity: `last · Exp(s · Log(prev⁻¹ · last))`.
    fn extrapolate(prev: &Self, last: &Self, s: f64) -> Self {
        so3::plus(last, &(so3::minus(last, prev) * s))
    }
}

impl Interpolate for Isometry3<f64> {
    /// Slerp of the rotation, lerp of the translation (see [`slerp_pose`]).
    fn interpolate(a: &Self, b: &Self, s: f64) -> Self {
        slerp_pose(a, b, s)
    }
    /// Rotation and translation extrapolated independently at constant velocity, matching
    /// [`Interpolate::interpolate`] (not a screw motion).
    fn extrapolate(prev: &Self, last: &Self, s: f64) -> Self {
        let rotation = UnitQuaternion::extrapolate(&prev.rotation, &last.rotation, s);
        let t = Vector3::extrapolate(&prev.translation.vector, &last.translation.vector, s);
        Isometry3::from_parts(Translation3::from(t), rotation)
    }
}

/// Why a sample was not stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum HistoryError {
    /// The buffer is full and the sample is older than its oldest sample.
    #[error("sample at {t} is older than the oldest retained sample at {oldest}")]
    TooOld { t: Timestamp, oldest: Timestamp },
}

/// The answer of [`History::query`].
#[derive(Debug, Clone, PartialEq)]
pub enum Lookup<T> {
    /// A sample has exactly the queried time.
    Exact(T),
    /// Interpolated between the two samples around the queried time; `gap` is the time between
    /// those two samples (how far apart the evidence is).
    Interpolated { value: T, gap: Duration },
    /// Past either end of the buffer, within the allowed distance; `gap` is the (positive)
    /// distance from the nearest sample. After the newest: constant velocity from the last two
    /// samples (hold if only one). Before the oldest: the oldest value held.
    Extrapolated { value: T, gap: Duration },
    /// No answer: the buffer is empty or the time is too far outside it.
    Empty,
}

impl<T> Lookup<T> {
    /// The value, if any.
    pub fn value(&self) -> Option<&T> {
        match self {
            Lookup::Exact(v)
            | Lookup::Interpolated { value: v, .. }
            | Lookup::Extrapolated { value: v, .. } => Some(v),
            Lookup::Empty => None,
        }
    }

    /// The value, if any, by value.
    pub fn into_value(self) -> Option<T> {
        match self {
            Lookup::Exact(v) | Lookup::Interpolated { value: v, .. } => Some(v),
            Lookup::Extrapolated { value: v, .. } => Some(v),
            Lookup::Empty => None,
        }
    }

    /// The time gap behind the answer: zero for `Exact`, `None` for `Empty`.
    pub fn gap(&self) -> Option<Duration> {
        match self {
            Lookup::Exact(_) => Some(Duration::ZERO),
            Lookup::Interpolated { gap, .. } | Lookup::Extrapolated { gap, .. } => Some(*gap),
            Lookup::Empty => None,
        }
    }

    /// Whether the answer lies outside the buffer's time span.
    pub fn is_extrapolated(&self) -> bool {
        matches!(self, Lookup::Extrapolated { .. })
    }
}

/// A bounded ring buffer of `(Timestamp, T)` samples, sorted by time, oldest first.
#[derive(Debug, Clone)]
pub struct History<T> {
    capacity: usize,
    samples: VecDeque<(Timestamp, T)>,
}

/// The history of one pose stream, e.g. `stage_from_hand` over time.
pub type PoseHistory = History<Isometry3<f64>>;

/// `b - a` without overflow, for timestamps anywhere in the i64 range.
fn span(a: Timestamp, b: Timestamp) -> Duration {
    Duration(b.0.saturating_sub(a.0))
}

/// `(t - a) / (b - a)` in f64 without overflow (i128 differences).
fn fraction(a: Timestamp, b: Timestamp, t: Timestamp) -> f64 {
    let num = i128::from(t.0) - i128::from(a.0);
    let den = i128::from(b.0) - i128::from(a.0);
    num as f64 / den as f64
}

impl<T> History<T> {
    /// An empty history holding at most `capacity` samples; capacities below 2 become 2 (the
    /// minimum that can interpolate).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(2);
        // Cap the up-front allocation so a huge capacity cannot abort; the deque grows on demand.
        Self { capacity, samples: VecDeque::with_capacity(capacity.min(1024) + 1) }
    }

    /// The maximum number of samples kept.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The number of samples held.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether no samples are held.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Removes every sample (the capacity stays).
    pub fn clear(&mut self) {
        self.samples.clear();
    }

    /// Stores a sample. In-order samples are appended; a late sample is inserted at its place; a
    /// sample with the time of a stored one replaces it. When full, the oldest sample is dropped,
    /// and a sample older than the oldest is refused with [`HistoryError::TooOld`] (it would be
    /// dropped at once). While not full, even a sample older than all others is kept.
    pub fn push(&mut self, t: Timestamp, value: T) -> Result<(), HistoryError> {
        // Fast path: the common in-order arrival.
        let in_order = match self.samples.back() {
            Some((last, _)) => *last < t,
            None => true,
        };
        if in_order {
            self.samples.push_back((t, value));
        } else {
            let i = self.lower_bound(t);
            if let Some(slot) = self.samples.get_mut(i).filter(|(ti, _)| *ti == t) {
                slot.1 = value;
                return Ok(());
            }
            if i == 0 && self.samples.len() >= self.capacity {
                return Err(HistoryError::TooOld { t, oldest: self.samples[0].0 });
            }
            self.samples.insert(i, (t, value));
        }
        while self.samples.len() > self.capacity {
            self.samples.pop_front();
        }
        Ok(())
    }

    /// The newest sample.
    pub fn latest(&self) -> Option<(Timestamp, &T)> {
        self.samples.back().map(|(t, v)| (*t, v))
    }

    /// The oldest sample.
    pub fn oldest(&self) -> Option<(Timestamp, &T)> {
        self.samples.front().map(|(t, v)| (*t, v))
    }

    /// All samples, oldest first.
    pub fn iter(&self) -> impl DoubleEndedIterator<Item = (Timestamp, &T)> + ExactSizeIterator {
        self.samples.iter().map(|(t, v)| (*t, v))
    }

    /// The samples with time in `[t0, t1]` (inclusive), oldest first; empty if `t0 > t1`.
    pub fn range(
        &self,
        t0: Timestamp,
        t1: Timestamp,
    ) -> impl DoubleEndedIterator<Item = (Timestamp, &T)> + ExactSizeIterator {
        let start = self.lower_bound(t0);
        let end = self.samples.partition_point(|(t, _)| *t <= t1).max(start);
        self.samples.range(start..end).map(|(t, v)| (*t, v))
    }

    /// Index of the first sample with time ≥ `t`.
    fn lower_bound(&self, t: Timestamp) -> usize {
        self.samples.partition_point(|(ti, _)| *ti < t)
    }
}

impl<T: Interpolate> History<T> {
    /// The value at time `t`: exact, interpolated inside the buffer, extrapolated up to
    /// `max_extrapolation` past either end (a negative bound disables extrapolation), otherwise
    /// [`Lookup::Empty`]. O(log n); never panics.
    pub fn query(&self, t: Timestamp, max_extrapolation: Duration) -> Lookup<T> {
        let (Some((first_t, first)), Some((last_t, last))) = (self.oldest(), self.latest()) else {
            return Lookup::Empty;
        };
        if t > last_t {
            let gap = span(last_t, t);
            if gap > max_extrapolation {
                return Lookup::Empty;
            }
            // The velocity's base: the newest earlier sample at least `MIN_VELOCITY_BASE`
            // before the last (two samples stamped back to back, a nanosecond apart when a
            // reordered packet is given the next free stamp, made any noise a velocity of
            // kilometres per second). None within the last few: hold.
            let base = self
                .samples
                .iter()
                .rev()
                .skip(1)
                .take(VELOCITY_BASE_SEARCH)
                .find(|(pt, _)| span(*pt, last_t) >= MIN_VELOCITY_BASE);
            let value = if let Some((prev_t, prev)) = base {
                // s = (t - t_last) / (t_last - t_prev), computed directly for precision.
                let s = (i128::from(t.0) - i128::from(last_t.0)) as f64
                    / (i128::from(last_t.0) - i128::from(prev_t.0)) as f64;
                T::extrapolate(prev, last, s)
            } else {
                last.clone()
            };
            return Lookup::Extrapolated { value, gap };
        }
        if t < first_t {
            let gap = span(t, first_t);
            return if gap > max_extrapolation {
                Lookup::Empty
            } else {
                Lookup::Extrapolated { value: first.clone(), gap }
            };
        }
        // first_t ≤ t ≤ last_t, so 0 ≤ i < n.
        let i = self.lower_bound(t);
        let (ti, vi) = &self.samples[i];
        if *ti == t {
            return Lookup::Exact(vi.clone());
        }
        // t < ti and i > 0 because samples[0].0 ≤ t.
        let (ta, va) = &self.samples[i - 1];
        Lookup::Interpolated {
            value: T::interpolate(va, vi, fraction(*ta, *ti, t)),
            gap: span(*ta, *ti),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::rotation_from_euler_xyz_deg;
    use proptest::prelude::*;

    fn ms(v: i64) -> Timestamp {
        Timestamp(v * 1_000_000)
    }

    fn scalar_history(times: &[i64]) -> History<Vector3<f64>> {
        let mut h = History::new(16);
        for &t in times {
            h.push(ms(t), Vector3::new(t as f64, 0.0, 0.0)).unwrap();
        }
        h
    }

    #[test]
    fn empty_history_answers_empty() {
        let h = PoseHistory::new(8);
        assert_eq!(h.query(ms(0), Duration::from_millis(1000)), Lookup::Empty);
        assert!(h.is_empty() && h.latest().is_none() && h.oldest().is_none());
        assert_eq!(Lookup::<f64>::Empty.value(), None);
    }

    #[test]
    fn exact_and_interpolated() {
        let h = scalar_history(&[0, 10, 30]);
        assert_eq!(h.query(ms(10), Duration::ZERO), Lookup::Exact(Vector3::new(10.0, 0.0, 0.0)));
        assert_eq!(h.query(ms(0), Duration::ZERO).gap(), Some(Duration::ZERO));
        match h.query(ms(25), Duration::ZERO) {
            Lookup::Interpolated { value, gap } => {
                assert!((value.x - 25.0).abs() < 1e-12);
                assert_eq!(gap, Duration::from_millis(20));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn extrapolation_is_bounded_on_both_sides() {
        let h = scalar_history(&[0, 10, 20]);
        let max = Duration::from_millis(15);
        match h.query(ms(30), max) {
            Lookup::Extrapolated { value, gap } => {
                assert!((value.x - 30.0).abs() < 1e-9, "constant velocity: {value}");
                assert_eq!(gap, Duration::from_millis(10));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(h.query(ms(36), max), Lookup::Empty);
        // Before the oldest: the oldest value is held.
        assert_eq!(
            h.query(ms(-5), max),
            Lookup::Extrapolated { value: Vector3::zeros(), gap: Duration::from_millis(5) }
        );
        assert_eq!(h.query(ms(-16), max), Lookup::Empty);
        // A negative bound disables extrapolation but not interpolation.
        assert_eq!(h.query(ms(21), Duration(-1)), Lookup::Empty);
        assert!(matches!(h.query(ms(15), Duration(-1)), Lookup::Interpolated { .. }));
    }

    /// Two samples stamped a nanosecond apart (a reordered packet given the next free stamp)
    /// with a millimetre of noise between them: the velocity comes from the sample before, not
    /// from a millimetre per nanosecond (which put a 60 Hz skeleton's knee 66 km away).
    #[test]
    fn back_to_back_stamps_do_not_make_a_velocity() {
        let mut h = History::new(16);
        for (t, x) in [(ms(0), 0.0), (ms(10), 0.01), (ms(20), 0.02), (ms(20) + Duration(1), 0.021)]
        {
            h.push(t, Vector3::new(x, 0.0, 0.0)).unwrap();
        }
        let Lookup::Extrapolated { value, .. } = h.query(ms(35), Duration::from_millis(20)) else {
            panic!("not extrapolated");
        };
        // About 1 m/s from 10 ms back: 0.021 + 0.015 (not 0.021 + 15 km).
        assert!((value.x - 0.0366).abs() < 0.002, "{value}");
        // Only back-to-back samples: held.
        let mut h = History::new(16);
        h.push(ms(0), Vector3::zeros()).unwrap();
        h.push(ms(0) + Duration(1), Vector3::new(0.001, 0.0, 0.0)).unwrap();
        let l = h.query(ms(10), Duration::from_millis(20));
        assert_eq!(l.into_value(), Some(Vector3::new(0.001, 0.0, 0.0)));
    }

    #[test]
    fn one_sample_extrapolates_by_holding() {
        let h = scalar_history(&[5]);
        let l = h.query(ms(8), Duration::from_millis(10));
        assert!(l.is_extrapolated());
        assert_eq!(l.into_value(), Some(Vector3::new(5.0, 0.0, 0.0)));
        assert_eq!(h.query(ms(5), Duration::ZERO), Lookup::Exact(Vector3::new(5.0, 0.0, 0.0)));
    }

    #[test]
    fn out_of_order_samples_are_inserted_in_order_and_duplicates_replace() {
        let mut h = scalar_history(&[0, 20, 40]);
        h.push(ms(30), Vector3::new(30.0, 0.0, 0.0)).unwrap();
        h.push(ms(10), Vector3::new(10.0, 0.0, 0.0)).unwrap();
        h.push(ms(20), Vector3::new(99.0, 0.0, 0.0)).unwrap();
        let times: Vec<_> = h.iter().map(|(t, _)| t).collect();
        assert_eq!(times, [ms(0), ms(10), ms(20), ms(30), ms(40)]);
        assert_eq!(h.query(ms(20), Duration::ZERO).value(), Some(&Vector3::new(99.0, 0.0, 0.0)));
        // Not full: even older than everything is kept.
        h.push(ms(-10), Vector3::zeros()).unwrap();
        assert_eq!(h.oldest().map(|(t, _)| t), Some(ms(-10)));
        assert_eq!(h.len(), 6);
    }

    #[test]
    fn bounded_size_drops_oldest_and_refuses_too_old() {
        let mut h = History::<Vector3<f64>>::new(3);
        for t in 0..10 {
            h.push(ms(t), Vector3::zeros()).unwrap();
            assert!(h.len() <= 3);
        }
        assert_eq!(h.len(), 3);
        assert_eq!(h.oldest().map(|(t, _)| t), Some(ms(7)));
        assert_eq!(h.latest().map(|(t, _)| t), Some(ms(9)));
        assert_eq!(
            h.push(ms(6), Vector3::zeros()),
            Err(HistoryError::TooOld { t: ms(6), oldest: ms(7) })
        );
        // A late sample inside the span is accepted; the oldest makes room.
        let mut h = History::<Vector3<f64>>::new(3);
        for t in [0, 10, 20] {
            h.push(ms(t), Vector3::zeros()).unwrap();
        }
        h.push(ms(15), Vector3::zeros()).unwrap();
        let times: Vec<_> = h.iter().map(|(t, _)| t).collect();
        assert_eq!(times, [ms(10), ms(15), ms(20)]);
        // The oldest time itself replaces rather than being refused.
        assert!(h.push(ms(10), Vector3::x()).is_ok());
        assert_eq!(h.len(), 3);
    }

    #[test]
    fn capacity_is_clamped() {
        assert_eq!(History::<Vector3<f64>>::new(0).capacity(), 2);
        assert_eq!(History::<Vector3<f64>>::new(usize::MAX).capacity(), usize::MAX);
        let mut h = History::<Vector3<f64>>::new(1);
        for t in 0..5 {
            h.push(ms(t), Vector3::zeros()).unwrap();
        }
        assert_eq!(h.len(), 2);
        h.clear();
        assert!(h.is_empty());
        assert_eq!(h.capacity(), 2);
    }

    #[test]
    fn range_is_inclusive() {
        let h = scalar_history(&[0, 10, 20, 30, 40]);
        let got: Vec<_> = h.range(ms(10), ms(30)).map(|(t, _)| t).collect();
        assert_eq!(got, [ms(10), ms(20), ms(30)]);
        assert_eq!(h.range(ms(11), ms(19)).count(), 0);
        assert_eq!(h.range(ms(30), ms(10)).count(), 0);
        assert_eq!(h.range(ms(-100), ms(100)).len(), 5);
    }

    #[test]
    fn pose_midpoint_is_slerp_and_lerp() {
        let mut h = PoseHistory::new(4);
        let a = Isometry3::from_parts(
            Translation3::new(0.0, 1.0, 0.0),
            rotation_from_euler_xyz_deg([0.0, 0.0, 0.0]),
        );
        let b = Isometry3::from_parts(
            Translation3::new(2.0, 1.0, -2.0),
            rotation_from_euler_xyz_deg([0.0, 0.0, 120.0]),
        );
        h.push(ms(0), a).unwrap();
        h.push(ms(10), b).unwrap();
        let m = *h.query(ms(5), Duration::ZERO).value().unwrap();
        let expected = a.rotation.slerp(&b.rotation, 0.5);
        assert!(so3::angle_between(&m.rotation, &expected) < 1e-12);
        assert!(
            so3::angle_between(&m.rotation, &rotation_from_euler_xyz_deg([0.0, 0.0, 60.0])) < 1e-12
        );
        assert!((m.translation.vector - Vector3::new(1.0, 1.0, -1.0)).norm() < 1e-12);
    }

    #[test]
    fn pose_extrapolation_keeps_constant_angular_velocity() {
        let mut h = PoseHistory::new(4);
        let step = rotation_from_euler_xyz_deg([10.0, 0.0, 0.0]);
        let start = rotation_from_euler_xyz_deg([0.0, 30.0, 0.0]);
        let a = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.0), start);
        let b = Isometry3::from_parts(Translation3::new(0.1, 0.0, 0.0), start * step);
        h.push(ms(0), a).unwrap();
        h.push(ms(10), b).unwrap();
        let x = *h.query(ms(25), Duration::from_millis(20)).value().unwrap();
        // 1.5 more steps of the body-frame rotation.
        let expected = start * step * so3::exp(&(so3::log(&step) * 1.5));
        assert!(so3::angle_between(&x.rotation, &expected) < 1e-12);
        assert!((x.translation.vector - Vector3::new(0.25, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn extreme_timestamps_do_not_overflow() {
        let mut h = scalar_history(&[]);
        h.push(Timestamp(i64::MIN), Vector3::zeros()).unwrap();
        h.push(Timestamp(i64::MAX), Vector3::x()).unwrap();
        assert!(matches!(h.query(Timestamp(0), Duration::ZERO), Lookup::Interpolated { .. }));
        assert_eq!(h.query(Timestamp(i64::MAX), Duration::ZERO), Lookup::Exact(Vector3::x()));
        let mut h = scalar_history(&[]);
        h.push(Timestamp(i64::MAX - 1), Vector3::zeros()).unwrap();
        assert!(matches!(
            h.query(Timestamp(i64::MIN), Duration(i64::MAX)),
            Lookup::Extrapolated { .. }
        ));
    }

    proptest! {
        #[test]
        fn query_never_panics_and_answers_inside_the_span(
            capacity in 0usize..20,
            samples in proptest::collection::vec((-1_000i64..1_000, -10.0..10.0f64), 0..40),
            queries in proptest::collection::vec(any::<i64>(), 1..20),
            inside in proptest::collection::vec(0.0..=1.0f64, 1..20),
            max_ext in any::<i64>(),
        ) {
            let mut h = History::new(capacity);
            for (t, v) in &samples {
                let _ = h.push(Timestamp(*t), Vector3::new(*v, 0.0, 0.0));
                prop_assert!(h.len() <= h.capacity());
                let times: Vec<_> = h.iter().map(|(t, _)| t).collect();
                prop_assert!(times.windows(2).all(|w| w[0] < w[1]), "sorted and unique");
            }
            for q in &queries {
                let _ = h.query(Timestamp(*q), Duration(max_ext));
            }
            if let (Some((t0, _)), Some((t1, _))) = (h.oldest(), h.latest()) {
                for s in &inside {
                    let t = Timestamp(t0.0 + ((t1.0 - t0.0) as f64 * s).round() as i64);
                    let l = h.query(t, Duration(max_ext));
                    prop_assert!(matches!(l, Lookup::Exact(_) | Lookup::Interpolated { .. }), "{t:?}: {l:?}");
                    // Interpolating a piecewise-linear signal stays within its samples' range.
                    let v = l.value().unwrap().x;
                    let (lo, hi) = h.iter().fold((f64::MAX, f64::MIN), |(lo, hi), (_, x)| (lo.min(x.x), hi.max(x.x)));
                    prop_assert!(v >= lo - 1e-9 && v <= hi + 1e-9);
                }
                for (t, _) in h.iter() {
                    prop_assert!(matches!(h.query(t, Duration::ZERO), Lookup::Exact(_)));
                }
            }
        }
    }
}
