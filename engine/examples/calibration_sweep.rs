//! The calibration "done means" sweep over seeds 1-20 (oracle latency and identification, our
//! calibration stage, no fusion):
//!
//! ```sh
//! cargo run --release -p xrfusion-engine --example calibration_sweep [-- FIRST LAST]
//! ```
//!
//! Prints, per scenario, the final errors, `converged_s`, fault detection and recovery, the
//! largest calibration step during a correction, how often the true error is within 2σ, the
//! store runs (second start; base moved between runs) and the degenerate-motion check.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use xrfusion_engine::calibrate::{store, Calibrator, CalibratorConfig};
use xrfusion_engine::eval::Report;
use xrfusion_engine::pipeline::{CalibrationState, NullStage, Snapshot, SystemCalibration};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::{oracle_stages, OracleErrors, RunHooks, Simulation};

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/scenarios")
}

#[derive(Default)]
struct Hooks {
    last: Vec<SystemCalibration>,
    ever_calibrated: bool,
}
impl RunHooks for Hooks {
    fn frame_end(&mut self, s: &Snapshot) {
        self.last.clone_from(&s.calibrations);
        self.ever_calibrated |=
            s.calibrations.iter().any(|c| c.state == CalibrationState::Calibrated);
    }
}

fn run(sim: &Arc<Simulation>, stored: Vec<store::StoredCalibration>) -> (Report, Hooks) {
    let mut st = oracle_stages(sim.clone(), OracleErrors::default());
    st.calibration = Box::new(Calibrator::with_store(CalibratorConfig::default(), stored));
    st.fusion = Box::new(NullStage);
    let mut h = Hooks::default();
    let r = sim.run(st, &mut h);
    (r, h)
}

fn sim_of(text: &str, file: &str, seed: u64) -> Arc<Simulation> {
    let sc = Scenario::parse(text, &shared().join(file)).expect("scenario");
    Arc::new(Simulation::new(&sc, seed).expect("simulation"))
}

/// Degenerate (single-axis) motion, shared with the calibration tests.
const SINGLE_AXIS: &str = include_str!("../tests/data/scenarios/single-axis-trackers.toml");

#[derive(Default)]
struct Stats {
    t: Vec<f64>,
    r: Vec<f64>,
    conv: Vec<Option<f64>>,
    within_2s: usize,
    n: usize,
    detected: Vec<Option<f64>>,
    recovered: Vec<Option<f64>>,
    step: Vec<Option<f64>>,
}

fn summary(v: &[f64]) -> String {
    if v.is_empty() {
        return "-".into();
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    format!("median {:.2}, max {:.2}", s[s.len() / 2], s[s.len() - 1])
}

fn opt_summary(v: &[Option<f64>]) -> String {
    let some: Vec<f64> = v.iter().flatten().copied().collect();
    format!("{} ({} of {} missing)", summary(&some), v.len() - some.len(), v.len())
}

fn main() {
    let args: Vec<u64> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let (first, last) = (args.first().copied().unwrap_or(1), args.get(1).copied().unwrap_or(20));
    let seeds: Vec<u64> = (first..=last).collect();
    for file in
        ["headset-and-lighthouse-trackers.toml", "kinect-skeleton.toml", "kinect-bumped.toml"]
    {
        let text = std::fs::read_to_string(shared().join(file)).expect("shared scenario");
        let reports: Vec<Report> = std::thread::scope(|s| {
            let chunks: Vec<Vec<u64>> = vec![
                seeds.iter().copied().filter(|x| x % 2 == 0).collect(),
                seeds.iter().copied().filter(|x| x % 2 == 1).collect(),
            ];
            let hs: Vec<_> = chunks
                .into_iter()
                .map(|ch| {
                    let text = text.clone();
                    s.spawn(move || {
                        ch.iter()
                            .map(|&seed| run(&sim_of(&text, file, seed), Vec::new()).0)
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            hs.into_iter().flat_map(|h| h.join().expect("worker")).collect()
        });
        let mut st = Stats::default();
        for r in &reports {
            let c = &r.calibration[0];
            let (et, er) = (
                c.translation_error_mm.unwrap_or(f64::NAN),
                c.rotation_error_deg.unwrap_or(f64::NAN),
            );
            st.t.push(et);
            st.r.push(er);
            st.conv.push(c.converged_s);
            st.n += 1;
            if et <= 2.0 * c.translation_sigma_mm.unwrap_or(0.0)
                && er <= 2.0 * c.rotation_sigma_deg.unwrap_or(0.0)
            {
                st.within_2s += 1;
            }
            for f in &r.faults {
                st.detected.push(f.detected_s.map(|t| t - f.at_s));
                st.recovered.push(f.recovered_s.map(|t| t - f.at_s));
                st.step.push(f.max_calibration_step_mm);
            }
        }
        println!("## {file} (seeds {first}-{last})");
        println!("  translation error mm: {}", summary(&st.t));
        println!("  rotation error deg:   {}", summary(&st.r));
        println!("  converged_s:          {}", opt_summary(&st.conv));
        println!("  true error within 2σ: {}/{}", st.within_2s, st.n);
        if !st.detected.is_empty() {
            println!("  fault detected after s:  {}", opt_summary(&st.detected));
            println!("  recovered after s:       {}", opt_summary(&st.recovered));
            println!("  max calibration step mm: {}", opt_summary(&st.step));
        }
    }

    // Store: a second start, and a start after the camera was moved between runs.
    let file = "kinect-skeleton.toml";
    let text = std::fs::read_to_string(shared().join(file)).expect("shared scenario");
    let moved = text.replace(
        "base = { translation = [0.3, 0.8, -2.5], rotation_deg = [5.0, 170.0, 0.0] }",
        "base = { translation = [0.6, 0.8, -2.4], rotation_deg = [5.0, 160.0, 0.0] }",
    );
    let mut second = Vec::new();
    let mut discarded = Vec::new();
    for &seed in &seeds {
        let sim = sim_of(&text, file, seed);
        let (_, h) = run(&sim, Vec::new());
        let entries = store::entries_from_snapshot(
            &h.last,
            &sim.system_infos,
            &sim.streams,
            Some(sim.working_centroid),
        );
        let (r2, _) = run(&sim, entries.clone());
        second.push(r2.calibration[0].converged_s);
        let (r3, _) = run(&sim_of(&moved, file, seed), entries);
        discarded.push(r3.calibration[0].store_discarded_s);
    }
    println!("## store ({file}, seeds {first}-{last})");
    println!("  second start converged_s: {}", opt_summary(&second));
    println!("  moved base: stored answer discarded at s: {}", opt_summary(&discarded));

    let mut calibrated = 0;
    let mut named = 0;
    for &seed in &seeds {
        let (r, h) = run(&sim_of(SINGLE_AXIS, "single-axis.toml", seed), Vec::new());
        calibrated += usize::from(h.ever_calibrated);
        named += usize::from(
            r.calibration[0].degenerate.as_deref().is_some_and(|d| d.contains("single-axis")),
        );
    }
    println!("## single-axis procedural motion (seeds {first}-{last})");
    println!(
        "  ever calibrated: {calibrated}/{}; degenerate reason says single-axis: {named}/{}",
        seeds.len(),
        seeds.len()
    );
}
