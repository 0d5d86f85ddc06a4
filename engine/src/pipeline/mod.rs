//! The engine pipeline: samples in, beliefs out.
//!
//! The caller pushes [`Sample`]s in arrival order, tagged with their stream, and steps the engine
//! with its own clock ([`Engine::step`]); the engine never reads the wall clock. Each step runs the
//! four stages in order, each behind a stable trait:
//!
//! 1. [`LatencyStage`]: how late each external system is (`host = source + latency`);
//! 2. [`IdentificationStage`]: which external stream is rigidly attached to which runtime device;
//! 3. [`CalibrationStage`]: where each external system's space sits in stage space;
//! 4. [`FusionStage`]: one skeleton from everything.
//!
//! A stage reads the shared [`Streams`] (every stream's recent history) and what the earlier
//! stages believe in this step, and returns its own part of the [`Snapshot`]. A missing stage is
//! a `Null*` stage whose `is_present()` is false, so reports can say `null` instead of inventing
//! a number.

mod snapshot;
mod streams;

pub use snapshot::*;
pub use streams::*;

use crate::stream::{
    BodySample, HandSample, Rejection, Sample, StreamId, StreamInfo, SystemId, SystemInfo,
};
use crate::time::Timestamp;

/// What every stage sees in a step.
#[derive(Debug)]
pub struct StepContext<'a> {
    pub now: Timestamp,
    pub streams: &'a Streams,
    /// Samples accepted since the previous step, in arrival order.
    pub fresh: &'a [Sample],
}

/// Estimates each external system's latency.
pub trait LatencyStage: Send {
    fn is_present(&self) -> bool {
        true
    }
    fn step(&mut self, ctx: &StepContext<'_>) -> Vec<LatencyEstimate>;
}

/// Decides which external stream is rigidly linked to which runtime device.
pub trait IdentificationStage: Send {
    fn is_present(&self) -> bool {
        true
    }
    fn step(&mut self, ctx: &StepContext<'_>, latency: &[LatencyEstimate]) -> Vec<Link>;
}

/// Solves and maintains each external system's calibration.
pub trait CalibrationStage: Send {
    fn is_present(&self) -> bool {
        true
    }
    fn step(
        &mut self,
        ctx: &StepContext<'_>,
        latency: &[LatencyEstimate],
        links: &[Link],
    ) -> Vec<SystemCalibration>;
}

/// Fuses everything into one skeleton.
pub trait FusionStage: Send {
    fn is_present(&self) -> bool {
        true
    }
    fn step(
        &mut self,
        ctx: &StepContext<'_>,
        latency: &[LatencyEstimate],
        links: &[Link],
        calibrations: &[SystemCalibration],
    ) -> Option<Skeleton>;
    /// Native body joints the stage's gate refused so far (for the engine's stats).
    fn native_body_gated(&self) -> u64 {
        0
    }
    /// The segments the stage has placed unnamed trackers on (stream-id order).
    fn tracker_assignments(&self) -> Vec<TrackerAssignment> {
        Vec::new()
    }
}

/// Placeholder for a stage that is not built: reports nothing and says so.
#[derive(Debug, Default, Clone, Copy)]
pub struct NullStage;

impl LatencyStage for NullStage {
    fn is_present(&self) -> bool {
        false
    }
    fn step(&mut self, _: &StepContext<'_>) -> Vec<LatencyEstimate> {
        Vec::new()
    }
}
impl IdentificationStage for NullStage {
    fn is_present(&self) -> bool {
        false
    }
    fn step(&mut self, _: &StepContext<'_>, _: &[LatencyEstimate]) -> Vec<Link> {
        Vec::new()
    }
}
impl CalibrationStage for NullStage {
    fn is_present(&self) -> bool {
        false
    }
    fn step(
        &mut self,
        _: &StepContext<'_>,
        _: &[LatencyEstimate],
        _: &[Link],
    ) -> Vec<SystemCalibration> {
        Vec::new()
    }
}
impl FusionStage for NullStage {
    fn is_present(&self) -> bool {
        false
    }
    fn step(
        &mut self,
        _: &StepContext<'_>,
        _: &[LatencyEstimate],
        _: &[Link],
        _: &[SystemCalibration],
    ) -> Option<Skeleton> {
        None
    }
}

/// The stages an engine runs.
pub struct Stages {
    pub latency: Box<dyn LatencyStage>,
    pub identification: Box<dyn IdentificationStage>,
    pub calibration: Box<dyn CalibrationStage>,
    pub fusion: Box<dyn FusionStage>,
}

impl std::fmt::Debug for Stages {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stages").field("present", &self.presence()).finish()
    }
}

impl Stages {
    /// No stage built: the engine only keeps histories.
    pub fn null() -> Self {
        Stages {
            latency: Box::new(NullStage),
            identification: Box::new(NullStage),
            calibration: Box::new(NullStage),
            fusion: Box::new(NullStage),
        }
    }

    /// The engine's own stages, as far as they are built.
    pub fn standard() -> Self {
        let (latency, identification) =
            crate::correlate::correlation_stages(crate::correlate::CorrelationConfig::default());
        Stages {
            latency: Box::new(latency),
            identification: Box::new(identification),
            calibration: Box::new(crate::calibrate::Calibrator::default()),
            fusion: Box::new(crate::fusion::SkeletonFusion::default()),
        }
    }

    pub fn presence(&self) -> StagePresence {
        StagePresence {
            latency: self.latency.is_present(),
            identification: self.identification.is_present(),
            calibration: self.calibration.is_present(),
            fusion: self.fusion.is_present(),
        }
    }
}

/// Tunables of the engine itself (not of a stage).
#[derive(Clone, Copy, Debug)]
pub struct EngineConfig {
    /// Samples kept per stream.
    pub history_capacity: usize,
}

impl Default for EngineConfig {
    fn default() -> Self {
        // 20 s at 120 Hz: enough for latency search windows and calibration sample choice.
        EngineConfig { history_capacity: 2400 }
    }
}

/// The engine: a registry of systems and streams, their histories, and the stages.
#[derive(Debug)]
pub struct Engine {
    streams: Streams,
    stages: Stages,
    fresh: Vec<Sample>,
    snapshot: Snapshot,
}

impl Engine {
    pub fn new(config: EngineConfig, stages: Stages) -> Self {
        let presence = stages.presence();
        Engine {
            streams: Streams::new(config.history_capacity),
            stages,
            fresh: Vec::new(),
            snapshot: Snapshot::empty(presence),
        }
    }

    pub fn register_system(&mut self, info: SystemInfo) -> SystemId {
        self.streams.register_system(info)
    }

    pub fn register_stream(&mut self, info: StreamInfo) -> StreamId {
        self.streams.register_stream(info)
    }

    pub fn streams(&self) -> &Streams {
        &self.streams
    }

    /// Feeds one sample. Bad samples are dropped, counted in the snapshot's stats, and reported.
    pub fn push(&mut self, sample: Sample) -> Result<(), Rejection> {
        match self.streams.push(&sample) {
            Ok(()) => {
                self.fresh.push(sample);
                Ok(())
            }
            Err(r) => Err(r),
        }
    }

    /// Feeds one hand of the runtime's own hand tracking (see [`Streams::push_hand`]).
    pub fn push_hand(&mut self, sample: &HandSample) -> Result<(), Rejection> {
        self.streams.push_hand(sample)
    }

    /// Feeds the runtime's own body tracking at one time (see [`Streams::push_body`]).
    pub fn push_body(&mut self, sample: &BodySample) -> Result<(), Rejection> {
        self.streams.push_body(sample)
    }

    /// Runs every stage at `now` (host clock) and returns the new snapshot.
    pub fn step(&mut self, now: Timestamp) -> &Snapshot {
        let ctx = StepContext { now, streams: &self.streams, fresh: &self.fresh };
        let latency = self.stages.latency.step(&ctx);
        let links = self.stages.identification.step(&ctx, &latency);
        let calibrations = self.stages.calibration.step(&ctx, &latency, &links);
        let skeleton = self.stages.fusion.step(&ctx, &latency, &links, &calibrations);
        self.snapshot = Snapshot {
            time: now,
            stages: self.stages.presence(),
            latency,
            links,
            calibrations,
            skeleton,
            assignments: self.stages.fusion.tracker_assignments(),
            stats: EngineStats {
                native_body_gated: self.stages.fusion.native_body_gated(),
                ..self.streams.stats()
            },
        };
        self.fresh.clear();
        &self.snapshot
    }

    /// The newest snapshot (from the last step).
    pub fn snapshot(&self) -> &Snapshot {
        &self.snapshot
    }
}

#[cfg(test)]
mod tests;
