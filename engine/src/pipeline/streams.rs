//! The engine's registry of systems and streams, and each stream's recent history.
//!
//! Histories are keyed by [`Sample::time`]: the source's host-clock stamp where there is one,
//! else the arrival time. External streams therefore sit `latency` late on the host clock; a
//! stage that wants them on the runtime's time base asks with [`Streams::query_at`] and the
//! system's latency, which looks up `t + latency`.
//!
//! The runtime's own hand tracking ([`HandSample`], 26 joints at once) is not a stream: its
//! newest two samples per side are kept ([`Streams::hand`]) for the fusion stage's finger path.
//! Its body tracking ([`BodySample`], one pose per segment at once) is not a stream either: the
//! newest [`BODY_SAMPLES_KEPT`] samples are kept in time order ([`Streams::bodies`]), and the
//! fusion stage takes those newer than the last one it fused.

use nalgebra::Isometry3;

use super::EngineStats;
use crate::history::{HistoryError, Lookup, PoseHistory};
use crate::skeleton::Side;
use crate::stream::{
    BodySample, HandSample, Measurement, Rejection, Sample, StreamId, StreamInfo, StreamKind,
    SystemId, SystemInfo,
};
use crate::time::{Duration, Timestamp};

/// One registered stream and what is known of it.
#[derive(Debug)]
pub struct StreamState {
    pub info: StreamInfo,
    /// Values as poses (see [`Measurement::as_pose`]), keyed by sample time.
    pub history: PoseHistory,
    /// The newest accepted measurement, with its covariance.
    pub latest: Option<Sample>,
    pub accepted: u64,
}

/// All systems and streams.
#[derive(Debug)]
pub struct Streams {
    capacity: usize,
    systems: Vec<SystemInfo>,
    streams: Vec<StreamState>,
    /// Per side (left, right): the newest native hand sample and the one before it.
    hands: [HandInput; 2],
    /// The newest native body samples, oldest first.
    bodies: std::collections::VecDeque<BodySample>,
    stats: EngineStats,
}

/// Native body samples kept: more than a 90 Hz runtime delivers between two engine steps.
pub const BODY_SAMPLES_KEPT: usize = 16;

/// The newest native hand samples of one side.
#[derive(Clone, Copy, Debug, Default)]
pub struct HandInput {
    pub latest: Option<HandSample>,
    /// The sample before `latest` (for velocities).
    pub previous: Option<HandSample>,
}

impl Streams {
    pub fn new(history_capacity: usize) -> Self {
        Streams {
            capacity: history_capacity.max(2),
            systems: Vec::new(),
            streams: Vec::new(),
            hands: [HandInput::default(); 2],
            bodies: std::collections::VecDeque::with_capacity(BODY_SAMPLES_KEPT),
            stats: EngineStats::default(),
        }
    }

    pub fn register_system(&mut self, info: SystemInfo) -> SystemId {
        self.systems.push(info);
        SystemId(self.systems.len() as u32 - 1)
    }

    pub fn register_stream(&mut self, info: StreamInfo) -> StreamId {
        self.streams.push(StreamState {
            info,
            history: PoseHistory::new(self.capacity),
            latest: None,
            accepted: 0,
        });
        StreamId(self.streams.len() as u32 - 1)
    }

    pub fn systems(&self) -> impl Iterator<Item = (SystemId, &SystemInfo)> {
        self.systems.iter().enumerate().map(|(i, s)| (SystemId(i as u32), s))
    }
    pub fn system(&self, id: SystemId) -> Option<&SystemInfo> {
        self.systems.get(id.0 as usize)
    }
    pub fn all(&self) -> impl Iterator<Item = (StreamId, &StreamState)> {
        self.streams.iter().enumerate().map(|(i, s)| (StreamId(i as u32), s))
    }
    pub fn get(&self, id: StreamId) -> Option<&StreamState> {
        self.streams.get(id.0 as usize)
    }
    /// Runtime device streams.
    pub fn runtime(&self) -> impl Iterator<Item = (StreamId, &StreamState)> {
        self.all().filter(|(_, s)| s.info.is_runtime())
    }
    /// The streams of one external system.
    pub fn of_system(&self, system: SystemId) -> impl Iterator<Item = (StreamId, &StreamState)> {
        self.all().filter(move |(_, s)| s.info.system() == Some(system))
    }
    pub fn len(&self) -> usize {
        self.streams.len()
    }
    pub fn is_empty(&self) -> bool {
        self.streams.is_empty()
    }
    pub fn stats(&self) -> EngineStats {
        self.stats
    }

    /// A stream's value at host time `t`, for a source whose samples are `latency` late:
    /// looks up `t + latency` in its history.
    pub fn query_at(
        &self,
        id: StreamId,
        t: Timestamp,
        latency: Duration,
        max_extrapolation: Duration,
    ) -> Lookup<Isometry3<f64>> {
        match self.get(id) {
            Some(s) => s.history.query(t + latency, max_extrapolation),
            None => Lookup::Empty,
        }
    }

    /// The native hand samples of `side`.
    pub fn hand(&self, side: Side) -> &HandInput {
        &self.hands[side as usize]
    }

    /// Validates and keeps one native hand sample: non-finite values or non-unit rotations are
    /// [`Rejection::NonFinite`], a sample older than the side's newest [`Rejection::TooOld`]
    /// (both counted like stream samples).
    pub fn push_hand(&mut self, sample: &HandSample) -> Result<(), Rejection> {
        let h = &mut self.hands[sample.side as usize];
        let r = if !sample.is_valid() {
            Err(Rejection::NonFinite)
        } else if h.latest.is_some_and(|l| sample.time < l.time) {
            Err(Rejection::TooOld)
        } else {
            let mut s = *sample;
            for j in s.joints.iter_mut() {
                let q = j.stage_from_joint.rotation.into_inner();
                j.stage_from_joint.rotation = nalgebra::UnitQuaternion::new_normalize(q);
            }
            h.previous = h.latest.replace(s);
            Ok(())
        };
        self.count(r);
        r
    }

    /// The newest native body samples, oldest first.
    pub fn bodies(&self) -> impl DoubleEndedIterator<Item = &BodySample> {
        self.bodies.iter()
    }

    /// Validates and keeps one native body sample, like [`Streams::push_hand`]: non-finite
    /// values or non-unit rotations are [`Rejection::NonFinite`], a sample older than the newest
    /// [`Rejection::TooOld`].
    pub fn push_body(&mut self, sample: &BodySample) -> Result<(), Rejection> {
        let r = if !sample.is_valid() {
            Err(Rejection::NonFinite)
        } else if self.bodies.back().is_some_and(|l| sample.time < l.time) {
            Err(Rejection::TooOld)
        } else {
            let mut s = *sample;
            for j in s.joints.iter_mut().flatten() {
                let q = j.stage_from_segment.rotation.into_inner();
                j.stage_from_segment.rotation = nalgebra::UnitQuaternion::new_normalize(q);
            }
            if self.bodies.len() == BODY_SAMPLES_KEPT {
                self.bodies.pop_front();
            }
            self.bodies.push_back(s);
            Ok(())
        };
        self.count(r);
        r
    }

    fn count(&mut self, r: Result<(), Rejection>) {
        match r {
            Ok(()) => self.stats.accepted += 1,
            Err(Rejection::UnknownStream) => self.stats.rejected_unknown_stream += 1,
            Err(Rejection::WrongKind) => self.stats.rejected_wrong_kind += 1,
            Err(Rejection::NonFinite) => self.stats.rejected_non_finite += 1,
            Err(Rejection::TooOld) => self.stats.rejected_too_old += 1,
        }
    }

    /// Validates and stores one sample; refused samples are counted by reason.
    pub fn push(&mut self, sample: &Sample) -> Result<(), Rejection> {
        let r = self.try_push(sample);
        self.count(r);
        r
    }

    fn try_push(&mut self, sample: &Sample) -> Result<(), Rejection> {
        let state =
            self.streams.get_mut(sample.stream.0 as usize).ok_or(Rejection::UnknownStream)?;
        if sample.value.kind() != state.info.kind {
            return Err(Rejection::WrongKind);
        }
        if !sample.value.is_valid() {
            return Err(Rejection::NonFinite);
        }
        let value = normalized(&sample.value);
        state.history.push(sample.time(), value).map_err(|e| match e {
            HistoryError::TooOld { .. } => Rejection::TooOld,
        })?;
        let newer = state.latest.is_none_or(|l| l.time() <= sample.time());
        if newer {
            state.latest = Some(*sample);
        }
        state.accepted += 1;
        Ok(())
    }
}

/// The pose view of a measurement with its rotation renormalised (validation allows 1e-6 slack).
fn normalized(m: &Measurement) -> Isometry3<f64> {
    let mut p = m.as_pose();
    p.rotation = nalgebra::UnitQuaternion::new_normalize(p.rotation.into_inner());
    if m.kind() == StreamKind::Position {
        p.rotation = nalgebra::UnitQuaternion::identity();
    }
    p
}
