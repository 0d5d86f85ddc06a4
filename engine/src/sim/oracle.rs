//! Oracle stages: stages that report the simulation's truth, exactly or with a known error.
//! They exist to test the evaluator (a perfect oracle must score zero error, a wrong one its
//! known error) and to give later stages a ceiling to compare with.

use std::sync::Arc;

use nalgebra::{Isometry3, Matrix6, Vector3};

use super::Simulation;
use crate::motion::Segment;
use crate::pipeline::{
    CalibrationMethod, CalibrationStage, CalibrationState, EstimateState, FusedJoint, FusionStage,
    IdentificationStage, JointId, JointSource, LatencyEstimate, LatencyStage, Link, LinkState,
    Skeleton, Stages, StepContext, SystemCalibration,
};
use crate::stream::StreamId;
use crate::time::Duration;

/// The known errors an oracle adds to the truth.
#[derive(Clone, Debug, Default)]
pub struct OracleErrors {
    /// Added to every latency.
    pub latency: Duration,
    /// Right-multiplied onto every `stage_from_ext`: `estimate = truth · calibration_error`.
    pub calibration: Option<Isometry3<f64>>,
    /// Links these external streams to this device instead of the truth.
    pub wrong_links: Vec<(StreamId, StreamId)>,
    /// Added (stage frame) to every fused joint's position.
    pub joint_offset: Vector3<f64>,
}

#[derive(Debug)]
struct Oracle {
    sim: Arc<Simulation>,
    errors: OracleErrors,
}

/// Stages that report the truth of `sim`, plus `errors`.
pub fn oracle_stages(sim: Arc<Simulation>, errors: OracleErrors) -> Stages {
    let o = || Oracle { sim: sim.clone(), errors: errors.clone() };
    Stages {
        latency: Box::new(o()),
        identification: Box::new(o()),
        calibration: Box::new(o()),
        fusion: Box::new(o()),
    }
}

impl LatencyStage for Oracle {
    fn step(&mut self, _: &StepContext<'_>) -> Vec<LatencyEstimate> {
        self.sim
            .systems
            .iter()
            .map(|s| LatencyEstimate {
                system: s.id,
                latency: s.true_latency() + self.errors.latency,
                sigma: Duration::from_millis_f64(0.1),
                state: EstimateState::Confident,
            })
            .collect()
    }
}

impl IdentificationStage for Oracle {
    fn step(&mut self, ctx: &StepContext<'_>, _: &[LatencyEstimate]) -> Vec<Link> {
        let t = ctx.now.as_secs_f64();
        let mut links = Vec::new();
        for sys in &self.sim.systems {
            for s in &sys.sensors {
                let wrong = self.errors.wrong_links.iter().find(|(x, _)| *x == s.stream);
                let device = match wrong {
                    Some((_, d)) => Some(*d),
                    None => self.sim.true_device_of(s, t).map(|d| d.stream),
                };
                links.push(Link {
                    stream: s.stream,
                    device,
                    state: LinkState::Linked,
                    score: 100.0,
                    device_from_sensor: None,
                });
            }
        }
        links
    }
}

impl CalibrationStage for Oracle {
    fn step(
        &mut self,
        ctx: &StepContext<'_>,
        _: &[LatencyEstimate],
        _: &[Link],
    ) -> Vec<SystemCalibration> {
        let t = ctx.now.as_secs_f64();
        self.sim
            .systems
            .iter()
            .map(|s| {
                let truth = s.stage_from_ext(t);
                SystemCalibration {
                    system: s.id,
                    state: CalibrationState::Calibrated,
                    stage_from_ext: truth
                        * self.errors.calibration.unwrap_or_else(Isometry3::identity),
                    covariance: Matrix6::identity() * 1e-8,
                    fault: s.moves.iter().any(|m| m.at_s <= t),
                    degenerate: None,
                    links: Vec::new(),
                    store: None,
                    method: CalibrationMethod::Links,
                }
            })
            .collect()
    }
}

impl FusionStage for Oracle {
    fn step(
        &mut self,
        ctx: &StepContext<'_>,
        _: &[LatencyEstimate],
        _: &[Link],
        _: &[SystemCalibration],
    ) -> Option<Skeleton> {
        let t = ctx.now.as_secs_f64();
        let joints = Segment::ALL
            .iter()
            .map(|&seg| {
                let mut pose = self.sim.motion.segment_pose(seg, t);
                pose.translation.vector += self.errors.joint_offset;
                FusedJoint {
                    id: JointId::Body { segment: seg },
                    segment: seg,
                    stage_from_joint: pose,
                    linear_velocity: Vector3::zeros(),
                    angular_velocity: Vector3::zeros(),
                    position_sigma: 0.001,
                    rotation_sigma: 0.001,
                    valid: true,
                    tracked: true,
                    source: JointSource::Fused,
                    radius: 0.0,
                }
            })
            .collect();
        Some(Skeleton { time: ctx.now, joints })
    }
}
