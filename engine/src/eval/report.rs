//! The report of `shared/scenarios/SCHEMA.md`: field names are fixed so reports compare across
//! versions. A field whose stage is not built is `null` (never a made-up number); extra fields
//! are allowed by the schema and marked as such here.

use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct Report {
    pub scenario: String,
    pub seed: u64,
    pub duration_s: f64,
    pub identification: IdentificationReport,
    pub latency: Vec<LatencyReport>,
    pub calibration: Vec<CalibrationReport>,
    pub faults: Vec<FaultReport>,
    pub fusion: FusionReport,
    pub timing: TimingReport,
}

#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct IdentificationReport {
    pub expected_links: usize,
    pub correct_links: Option<usize>,
    pub wrong_links: Option<usize>,
    pub decoys_linked: Option<usize>,
    pub links: Vec<LinkReport>,
    /// Extra: when the user first moved (host seconds; see [`crate::eval::FIRST_MOTION_OMEGA`]),
    /// the origin of every `first_correct_s`. `None` if nobody ever moved.
    #[serde(default)]
    pub first_motion_s: Option<f64>,
}

#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct LinkReport {
    pub system: String,
    pub sensor: String,
    /// The engine's committed device at the end of the run.
    pub device: Option<String>,
    /// The true device at the end of the run.
    pub truth: Option<String>,
    /// Seconds from the first motion (`IdentificationReport::first_motion_s`, or from the start
    /// if nobody ever moved) to the first time the committed link was the true one; 0 if it was
    /// already right before anyone moved.
    pub first_correct_s: Option<f64>,
    pub correct_fraction: Option<f64>,
    /// Extra: when the sensor's true device (at the end of the run) first moved (host seconds).
    #[serde(default)]
    pub device_first_motion_s: Option<f64>,
    /// Extra: after the sensor was moved to another device, how long until the engine linked it
    /// to the new one, and until it stopped linking it to the old one (seconds; the last move).
    #[serde(default)]
    pub relinked_after_s: Option<f64>,
    #[serde(default)]
    pub old_dropped_after_s: Option<f64>,
}

#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct LatencyReport {
    pub system: String,
    pub true_ms: f64,
    pub estimated_ms: Option<f64>,
    pub error_ms: Option<f64>,
    /// Extra: the engine's 1σ.
    pub sigma_ms: Option<f64>,
}

#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct CalibrationReport {
    pub system: String,
    pub state: Option<String>,
    pub converged_s: Option<f64>,
    pub translation_error_mm: Option<f64>,
    pub rotation_error_deg: Option<f64>,
    /// Extra: the engine's own 1σ for the same two quantities.
    pub translation_sigma_mm: Option<f64>,
    pub rotation_sigma_deg: Option<f64>,
    /// Extra: why the engine says the motion cannot calibrate it, if it does.
    pub degenerate: Option<String>,
    /// Extra: what became of a stored calibration: `validating`, `validated` or `discarded`.
    #[serde(default)]
    pub store: Option<String>,
    /// Extra: when a stored calibration was discarded (s).
    #[serde(default)]
    pub store_discarded_s: Option<f64>,
    /// Extra: how the answer was found: `links` (rigid links to runtime devices) or
    /// `kinematics` (an orientation suit's posture against the headset).
    #[serde(default)]
    pub method: Option<String>,
}

#[derive(Clone, PartialEq, Debug, Serialize, Deserialize)]
pub struct FaultReport {
    pub system: String,
    pub at_s: f64,
    pub detected_s: Option<f64>,
    pub recovered_s: Option<f64>,
    pub max_jump_mm: Option<f64>,
    /// Extra: the largest step of any fused joint beyond the true step alone (the first
    /// implementation of `max_jump_mm`: it also counts a joint that coasts or lags a fast motion
    /// it never saw, without any step of its own).
    #[serde(default)]
    pub max_step_beyond_truth_mm: Option<f64>,
    /// Extra: the largest frame-to-frame step of the served calibration, as the displacement of
    /// points within 1 m of the working centroid (what calibrated joints would jump).
    #[serde(default)]
    pub max_calibration_step_mm: Option<f64>,
}

#[derive(Clone, PartialEq, Debug, Default, Serialize, Deserialize)]
pub struct FusionReport {
    pub joints: Option<usize>,
    pub mean_error_mm: Option<f64>,
    pub p95_error_mm: Option<f64>,
    /// The newest calibrated external samples against the truth now (see [`crate::eval`]).
    pub external_only_mean_error_mm: Option<f64>,
    /// The same samples against the truth at their own (past) times: the noise floor.
    #[serde(default)]
    pub external_only_at_sample_time_mean_error_mm: Option<f64>,
    /// The fused joints of only the segments the external baseline covers.
    #[serde(default)]
    pub fused_on_external_joints_mean_error_mm: Option<f64>,
    pub runtime_only_mean_error_mm: Option<f64>,
    pub mean_rotation_error_deg: Option<f64>,
    /// Every sensor the fusion placed on a segment from the user's movement at some time.
    #[serde(default)]
    pub assignments: Vec<AssignmentReport>,
}

/// One unnamed tracker's segment assignment over the run (host seconds from the run's start).
#[derive(Clone, PartialEq, Debug, Default, Serialize, Deserialize)]
pub struct AssignmentReport {
    pub system: String,
    pub sensor: String,
    /// The segment at the end, if any.
    pub segment: Option<String>,
    /// The sensor's true segment at the end (none for a decoy).
    pub truth: Option<String>,
    /// Since when the final assignment has held.
    pub assigned_s: Option<f64>,
    /// The first time it was assigned to its true segment.
    pub first_right_s: Option<f64>,
    /// Time spent assigned to a segment other than its true one (s).
    pub wrong_s: f64,
}

#[derive(Clone, PartialEq, Debug, Default, Serialize, Deserialize)]
pub struct TimingReport {
    pub engine_us_per_frame_mean: Option<f64>,
    pub engine_us_per_frame_p99: Option<f64>,
    pub wall_s: Option<f64>,
}

fn opt(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) => format!("{x:.digits$}"),
        None => "-".into(),
    }
}

impl Report {
    /// The JSON of SCHEMA.md, pretty-printed.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a report always serialises")
    }

    /// Human-readable text.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "scenario {} (seed {}, {:.1} s)",
            self.scenario, self.seed, self.duration_s
        );
        let id = &self.identification;
        let n = |v: Option<usize>| v.map_or("-".to_string(), |x| x.to_string());
        let _ = writeln!(
            s,
            "identification: {} expected, {} correct, {} wrong, {} decoys linked",
            id.expected_links,
            n(id.correct_links),
            n(id.wrong_links),
            n(id.decoys_linked)
        );
        for l in &id.links {
            let _ = writeln!(
                s,
                "  {}/{:<14} -> {:<11} (truth {:<11}) first correct {} s, correct {}",
                l.system,
                l.sensor,
                l.device.as_deref().unwrap_or("-"),
                l.truth.as_deref().unwrap_or("-"),
                opt(l.first_correct_s, 2),
                opt(l.correct_fraction, 3)
            );
        }
        let _ = writeln!(s, "latency:");
        for l in &self.latency {
            let _ = writeln!(
                s,
                "  {:<16} true {:.1} ms, estimated {} ms (±{}), error {} ms",
                l.system,
                l.true_ms,
                opt(l.estimated_ms, 2),
                opt(l.sigma_ms, 2),
                opt(l.error_ms, 2)
            );
        }
        let _ = writeln!(s, "calibration:");
        for c in &self.calibration {
            let _ = writeln!(
                s,
                "  {:<16} {:<12} converged {} s, error {} mm / {} deg (1σ {} mm / {} deg){}",
                c.system,
                c.state.as_deref().unwrap_or("-"),
                opt(c.converged_s, 2),
                opt(c.translation_error_mm, 2),
                opt(c.rotation_error_deg, 3),
                opt(c.translation_sigma_mm, 2),
                opt(c.rotation_sigma_deg, 3),
                c.degenerate.as_ref().map(|d| format!(" [{d}]")).unwrap_or_default()
            );
            if let Some(st) = &c.store {
                let _ = writeln!(
                    s,
                    "  {:<16} stored calibration {st}{}",
                    "",
                    c.store_discarded_s.map(|t| format!(" at {t:.2} s")).unwrap_or_default()
                );
            }
        }
        if !self.faults.is_empty() {
            let _ = writeln!(s, "faults:");
        }
        for f in &self.faults {
            let _ = writeln!(
                s,
                "  {:<16} at {:.1} s: detected {} s, recovered {} s, max jump {} mm ({} mm beyond the true step), max calibration step {} mm",
                f.system,
                f.at_s,
                opt(f.detected_s, 2),
                opt(f.recovered_s, 2),
                opt(f.max_jump_mm, 1),
                opt(f.max_step_beyond_truth_mm, 1),
                opt(f.max_calibration_step_mm, 1)
            );
        }
        let fu = &self.fusion;
        let _ = writeln!(
            s,
            "fusion: {} joints, mean {} mm, p95 {} mm, rotation {} deg; external only {} mm now \
             ({} mm at sample time), fused on the same joints {} mm",
            n(fu.joints),
            opt(fu.mean_error_mm, 1),
            opt(fu.p95_error_mm, 1),
            opt(fu.mean_rotation_error_deg, 2),
            opt(fu.external_only_mean_error_mm, 1),
            opt(fu.external_only_at_sample_time_mean_error_mm, 1),
            opt(fu.fused_on_external_joints_mean_error_mm, 1)
        );
        let t = &self.timing;
        let _ = writeln!(
            s,
            "timing: engine {} us/frame mean, {} us p99, wall {} s",
            opt(t.engine_us_per_frame_mean, 1),
            opt(t.engine_us_per_frame_p99, 1),
            opt(t.wall_s, 2)
        );
        s
    }
}
