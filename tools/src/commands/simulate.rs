//! `xrfusion simulate FILE [--seed N] [--json] [--record OUT.jsonl] [--store DIR]`: runs a
//! scenario through the engine offline, as fast as the CPU allows, and prints the report of
//! SCHEMA.md. With `--store`, calibrations saved in DIR are used at the start (and validated
//! against fresh data), and the run's final calibrations are saved back.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::Instant;

use xrfusion_engine::calibrate::{store, Calibrator, CalibratorConfig};
use xrfusion_engine::eval::TimingReport;
use xrfusion_engine::pipeline::{Snapshot, Stages, SystemCalibration};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::{oracle_stages, OracleErrors, RunHooks, SimSample, Simulation};

use crate::record::Recorder;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The scenario file (TOML, see shared/scenarios/SCHEMA.md).
    pub file: PathBuf,
    /// Seed for every random draw; defaults to the scenario's `seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write every sample the engine saw, with its truth, as JSON lines (docs/recording.md).
    #[arg(long, value_name = "OUT.jsonl")]
    pub record: Option<PathBuf>,
    /// Use and update a calibration store (one file per external system) in this folder.
    #[arg(long, value_name = "DIR")]
    pub store: Option<PathBuf>,
    /// Use the simulator's truth for latency and identification (oracle stages), to measure
    /// the later stages on their own.
    #[arg(long)]
    pub oracle_correlation: bool,
}

/// Times each frame (push + step) on the wall clock, and records samples.
struct Hooks {
    frame_started: Option<Instant>,
    frame_us: Vec<f64>,
    recorder: Option<Recorder<BufWriter<File>>>,
    record_error: Option<std::io::Error>,
    last_calibrations: Vec<SystemCalibration>,
}

impl RunHooks for Hooks {
    fn frame_start(&mut self) {
        self.frame_started = Some(Instant::now());
    }
    fn frame_end(&mut self, snapshot: &Snapshot) {
        if let Some(t0) = self.frame_started.take() {
            self.frame_us.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        self.last_calibrations.clone_from(&snapshot.calibrations);
    }
    fn sample(&mut self, s: &SimSample) {
        if let (Some(r), None) = (self.recorder.as_mut(), self.record_error.as_ref()) {
            if let Err(e) = r.sample(s) {
                self.record_error = Some(e);
            }
        }
    }
}

pub fn run(args: Args) -> Result<(), String> {
    let scenario = Scenario::load(&args.file).map_err(|e| e.to_string())?;
    let opts = RunOptions {
        record: args.record.as_deref(),
        store: args.store.as_deref(),
        oracle_correlation: args.oracle_correlation,
    };
    run_scenario_with(&scenario, args.seed, args.json, &opts)
}

/// Options of one simulated run beyond the seed and the output format.
#[derive(Debug, Default, Clone, Copy)]
pub struct RunOptions<'a> {
    /// Write the recording here.
    pub record: Option<&'a std::path::Path>,
    /// Use and update the calibration store in this folder.
    pub store: Option<&'a std::path::Path>,
    /// Oracle latency and identification stages.
    pub oracle_correlation: bool,
}

/// Runs one parsed scenario and prints its report.
pub fn run_scenario(
    scenario: &Scenario,
    seed: Option<u64>,
    json: bool,
    record: Option<&std::path::Path>,
) -> Result<(), String> {
    run_scenario_with(scenario, seed, json, &RunOptions { record, ..RunOptions::default() })
}

/// [`run_scenario`] with all options.
pub fn run_scenario_with(
    scenario: &Scenario,
    seed: Option<u64>,
    json: bool,
    opts: &RunOptions<'_>,
) -> Result<(), String> {
    let (record, store_dir) = (opts.record, opts.store);
    let wall = Instant::now();
    let seed = seed.unwrap_or(scenario.seed);
    let sim = Simulation::new(scenario, seed).map_err(|e| e.to_string())?;
    let recorder = match record {
        Some(path) => {
            let f =
                File::create(path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
            let mut r = Recorder::new(BufWriter::new(f));
            r.header(&sim).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            Some(r)
        }
        None => None,
    };
    let mut hooks = Hooks {
        frame_started: None,
        frame_us: Vec::new(),
        recorder,
        record_error: None,
        last_calibrations: Vec::new(),
    };
    let sim = std::sync::Arc::new(sim);
    let mut stages = Stages::standard();
    if opts.oracle_correlation {
        let oracle = oracle_stages(sim.clone(), OracleErrors::default());
        stages.latency = oracle.latency;
        stages.identification = oracle.identification;
    }
    if let Some(dir) = store_dir {
        // A bad file is reported and ignored; it never stops the run.
        let (entries, bad) = store::load_dir(dir);
        for (path, e) in bad {
            eprintln!("xrfusion: ignoring calibration file {}: {e}", path.display());
        }
        stages.calibration = Box::new(Calibrator::with_store(CalibratorConfig::default(), entries));
    }
    let mut report = sim.run(stages, &mut hooks);
    if let Some(dir) = store_dir {
        let entries = store::entries_from_snapshot(
            &hooks.last_calibrations,
            &sim.system_infos,
            &sim.streams,
            Some(sim.working_centroid),
        );
        for e in &entries {
            store::save(dir, e).map_err(|e| format!("cannot save calibration: {e}"))?;
        }
    }
    if let Some(e) = hooks.record_error {
        return Err(format!("recording failed: {e}"));
    }
    if let Some(r) = hooks.recorder.take() {
        r.finish().map_err(|e| format!("recording failed: {e}"))?;
    }
    let mut us = hooks.frame_us;
    us.sort_by(f64::total_cmp);
    report.timing = TimingReport {
        engine_us_per_frame_mean: xrfusion_engine::eval::mean(&us),
        engine_us_per_frame_p99: xrfusion_engine::eval::percentile_sorted(&us, 0.99),
        wall_s: Some(wall.elapsed().as_secs_f64()),
    };
    let out = if json { report.to_json() } else { report.to_text() };
    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "{out}").map_err(|e| e.to_string())?;
    Ok(())
}
