//! Running a simulation through the engine, offline and as fast as the CPU allows.
//!
//! The clock ticks at the runtime's frame rate. Before each tick every sample that has arrived by
//! then is pushed, in arrival order; then the engine steps at the tick's time and the evaluator
//! scores its snapshot against the truth at that time.

use super::{SimSample, Simulation};
use crate::eval::{Evaluator, Report, TimingReport};
use crate::pipeline::{Engine, EngineConfig, Snapshot, Stages};
use crate::time::Timestamp;

/// Callbacks around the run: timing (the engine never reads the wall clock; the caller may),
/// recording, progress.
pub trait RunHooks {
    /// Called before the samples of a frame are pushed.
    fn frame_start(&mut self) {}
    /// Called after the engine stepped.
    fn frame_end(&mut self, _snapshot: &Snapshot) {}
    /// Called for every sample the engine accepted or refused, in the order it saw them.
    fn sample(&mut self, _sample: &SimSample) {}
}

/// Hooks that do nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoHooks;
impl RunHooks for NoHooks {}

impl Simulation {
    /// Registers this simulation's systems and streams with an engine; stream and system ids
    /// are the simulation's indices.
    pub fn register(&self, engine: &mut Engine) {
        for s in &self.system_infos {
            engine.register_system(s.clone());
        }
        for s in &self.streams {
            engine.register_stream(s.clone());
        }
    }

    /// Runs the whole scenario through an engine with the given stages and returns the report
    /// (its `timing` left empty for the caller to fill).
    pub fn run(&self, stages: Stages, hooks: &mut dyn RunHooks) -> Report {
        let mut engine = Engine::new(EngineConfig::default(), stages);
        self.register(&mut engine);
        let samples = self.generate();
        let mut evaluator = Evaluator::new(self.eval_setup());
        let mut latest: Vec<Option<SimSample>> = vec![None; self.streams.len()];
        let frames = (self.duration_s * self.runtime_rate_hz).floor() as usize;
        let mut next = 0;
        for k in 0..=frames {
            let now = Timestamp::from_secs_f64(k as f64 / self.runtime_rate_hz);
            hooks.frame_start();
            while next < samples.len() && samples[next].sample.arrival <= now {
                let s = &samples[next];
                hooks.sample(s);
                if engine.push(s.sample).is_ok() {
                    latest[s.sample.stream.0 as usize] = Some(*s);
                }
                next += 1;
            }
            let snap = engine.step(now);
            hooks.frame_end(snap);
            let truth = self.truth_at(now, &latest);
            evaluator.observe(snap, &truth);
        }
        evaluator.finish(TimingReport::default())
    }
}
