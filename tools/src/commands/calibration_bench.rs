//! `xrfusion calibration-bench REC.jsonl... [--hz 20] [--json]`: our calibration solver against
//! the thesis's batch method and OpenVR-SpaceCalibrator's two-phase method, on the same samples
//! of `--record` recordings (docs/recording.md).
//!
//! Pairs are formed as the engine would with perfect correlation (the recording's truth gives
//! each sensor's device and the system's latency): every external sample of a worn sensor is
//! paired with its device's pose interpolated at `arrival − latency`, thinned to `--hz` per link
//! (SpaceCalibrator's 20 Hz tick), over the time before the system's first event (base move or
//! reattach). Each method gets exactly these pairs. Errors are those of the report: translation
//! of `truth⁻¹·estimate` at the working-volume centroid, and its rotation angle.

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::time::Instant;

use nalgebra::{Isometry3, Matrix6, Quaternion, Translation3, UnitQuaternion, Vector3, Vector6};
use serde_json::Value;
use xrfusion_engine::calibrate::baselines;
use xrfusion_engine::calibrate::solve::Pair;
use xrfusion_engine::eval::calibration_error;
use xrfusion_engine::history::PoseHistory;
use xrfusion_engine::math::se3;
use xrfusion_engine::stream::StreamKind;
use xrfusion_engine::time::{Duration, Timestamp};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Recordings written by `xrfusion simulate --record`.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Pair rate per link (Hz).
    #[arg(long, default_value_t = 20.0)]
    pub hz: f64,
    /// Print JSON lines instead of a Markdown table.
    #[arg(long)]
    pub json: bool,
}

fn pose(v: &Value) -> Option<Isometry3<f64>> {
    let t = v.get("t")?.as_array()?;
    let q = v.get("q")?.as_array()?;
    let f = |a: &Vec<Value>, i: usize| a.get(i).and_then(Value::as_f64);
    Some(Isometry3::from_parts(
        Translation3::new(f(t, 0)?, f(t, 1)?, f(t, 2)?),
        UnitQuaternion::from_quaternion(Quaternion::new(f(q, 3)?, f(q, 0)?, f(q, 1)?, f(q, 2)?)),
    ))
}

fn kind_of(v: &Value) -> StreamKind {
    match v.as_str() {
        Some("position") => StreamKind::Position,
        Some("orientation") => StreamKind::Orientation,
        _ => StreamKind::Pose,
    }
}

/// A sample's pose view and its tangent covariance `[ρ; θ]`.
fn measurement(v: &Value) -> Option<(Isometry3<f64>, Matrix6<f64>)> {
    let d: Vec<f64> = v.get("cov_diag")?.as_array()?.iter().filter_map(Value::as_f64).collect();
    let mut cov = Matrix6::zeros();
    let p = match v.get("kind")?.as_str()? {
        "pose" => {
            for (i, x) in d.iter().enumerate().take(6) {
                cov[(i, i)] = *x;
            }
            pose(v.get("pose")?)?
        }
        "position" => {
            for (i, x) in d.iter().enumerate().take(3) {
                cov[(i, i)] = *x;
            }
            let p = v.get("p")?.as_array()?;
            Isometry3::translation(p[0].as_f64()?, p[1].as_f64()?, p[2].as_f64()?)
        }
        _ => {
            for (i, x) in d.iter().enumerate().take(3) {
                cov[(3 + i, 3 + i)] = *x;
            }
            let q = v.get("q")?.as_array()?;
            Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_quaternion(Quaternion::new(
                    q[3].as_f64()?,
                    q[0].as_f64()?,
                    q[1].as_f64()?,
                    q[2].as_f64()?,
                )),
            )
        }
    };
    Some((p, cov))
}

/// One method's result: name, (translation m, rotation rad) error if it solved, solve time ms.
type MethodResult = (&'static str, Option<(f64, f64)>, f64);

struct Row {
    scenario: String,
    seed: u64,
    system: String,
    pairs: usize,
    results: Vec<MethodResult>,
}

fn bench_file(path: &PathBuf, hz: f64) -> Result<Vec<Row>, String> {
    let f =
        std::fs::File::open(path).map_err(|e| format!("cannot open {}: {e}", path.display()))?;
    let mut lines = BufReader::new(f).lines();
    let head: Value =
        serde_json::from_str(&lines.next().ok_or("empty recording")?.map_err(|e| e.to_string())?)
            .map_err(|e| format!("{}: bad header: {e}", path.display()))?;
    if head.get("format").and_then(Value::as_str) != Some("xrfusion-recording") {
        return Err(format!("{}: not an xrfusion recording", path.display()));
    }
    let centroid: Vec<f64> = head["working_centroid"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default();
    let centroid = Vector3::new(centroid[0], centroid[1], centroid[2]);
    let n_streams = head["streams"].as_array().map_or(0, Vec::len);
    let mut device_hist: Vec<PoseHistory> =
        (0..n_streams).map(|_| PoseHistory::new(1 << 20)).collect();
    let mut device_cov = vec![Matrix6::zeros(); n_streams];
    // External samples: (stream, arrival, pose, cov).
    let mut ext = Vec::new();
    for line in lines {
        let line = line.map_err(|e| e.to_string())?;
        let v: Value = serde_json::from_str(&line).map_err(|e| e.to_string())?;
        let s = v["stream"].as_u64().unwrap_or(u64::MAX) as usize;
        if s >= n_streams {
            continue;
        }
        let Some((p, c)) = measurement(&v["value"]) else { continue };
        match v["source_time_ns"].as_i64() {
            Some(t) => {
                let _ = device_hist[s].push(Timestamp(t), p);
                device_cov[s] = c;
            }
            None => ext.push((s, Timestamp(v["arrival_ns"].as_i64().unwrap_or(0)), p, c)),
        }
    }
    let mut rows = Vec::new();
    for sys in head["systems"].as_array().into_iter().flatten() {
        let latency = Duration::from_millis_f64(sys["latency_ms"].as_f64().unwrap_or(0.0));
        let kind = kind_of(&sys["kind"]);
        let truth = pose(&sys["stage_from_ext_initial"]).ok_or("bad stage_from_ext_initial")?;
        let mut end = f64::INFINITY;
        for m in sys["base_moves"].as_array().into_iter().flatten() {
            end = end.min(m["at_s"].as_f64().unwrap_or(f64::INFINITY));
        }
        if sys["drift_rad_per_s"].as_f64().unwrap_or(0.0) != 0.0 {
            continue; // the truth moves; a batch answer has no single truth to compare with
        }
        // Links: (sensor stream, device stream), only the first mount, before any reattach.
        let mut links = Vec::new();
        for sn in sys["sensors"].as_array().into_iter().flatten() {
            let mounts = sn["mounts"].as_array().cloned().unwrap_or_default();
            for m in mounts.iter().skip(1) {
                end = end.min(m["from_s"].as_f64().unwrap_or(f64::INFINITY));
            }
            if let (Some(stream), Some(dev)) =
                (sn["stream"].as_u64(), mounts.first().and_then(|m| m["device"].as_u64()))
            {
                links.push((stream as usize, dev as usize));
            }
        }
        if links.is_empty() {
            continue;
        }
        let end = Timestamp::from_secs_f64(end.min(1e6));
        let mut pairs = Vec::new();
        let mut last = vec![None::<Timestamp>; links.len()];
        for (s, arrival, b, b_cov) in &ext {
            let Some(li) = links.iter().position(|(x, _)| x == s) else { continue };
            let t = *arrival - latency;
            if t >= end || last[li].is_some_and(|l| (t - l).as_secs_f64() < 1.0 / hz) {
                continue;
            }
            let dev = links[li].1;
            let Some(a) = device_hist[dev].query(t, Duration::ZERO).into_value() else { continue };
            last[li] = Some(t);
            // The device's body twist from ±10 ms around the pair's time.
            let h = Duration::from_millis(10);
            let twist = match (
                device_hist[dev].query(t - h, Duration::ZERO).into_value(),
                device_hist[dev].query(t + h, Duration::ZERO).into_value(),
            ) {
                (Some(a0), Some(a1)) => se3::log(&(a0.inverse() * a1)) / 0.02,
                _ => Vector6::zeros(),
            };
            pairs.push(Pair {
                link: li,
                a,
                a_cov: device_cov[dev],
                b: *b,
                b_cov: *b_cov,
                weight: 1.0,
                twist,
            });
        }
        let kinds = vec![kind; links.len()];
        let err = |y: Option<Isometry3<f64>>| y.map(|y| calibration_error(&truth, &y, &centroid));
        let mut results = Vec::new();
        let t0 = Instant::now();
        let ours = baselines::ours_batch(&kinds, &pairs);
        results.push(("ours", err(ours), t0.elapsed().as_secs_f64() * 1e3));
        let t0 = Instant::now();
        let (thesis, _) = baselines::thesis_batch(&kinds, &pairs);
        results.push(("thesis", err(Some(thesis)), t0.elapsed().as_secs_f64() * 1e3));
        let t0 = Instant::now();
        let sc = if kind == StreamKind::Pose {
            baselines::space_calibrator(&pairs, links.len())
        } else {
            None
        };
        results.push(("spacecal", err(sc), t0.elapsed().as_secs_f64() * 1e3));
        rows.push(Row {
            scenario: head["scenario"].as_str().unwrap_or("").to_string(),
            seed: head["seed"].as_u64().unwrap_or(0),
            system: sys["name"].as_str().unwrap_or("").to_string(),
            pairs: pairs.len(),
            results,
        });
    }
    Ok(rows)
}

pub fn run(args: Args) -> Result<(), String> {
    let mut out = std::io::stdout().lock();
    let w = |out: &mut std::io::StdoutLock<'_>, s: String| {
        writeln!(out, "{s}").map_err(|e| e.to_string())
    };
    if !args.json {
        w(&mut out, "| scenario | seed | system | pairs | ours mm / deg (ms) | thesis batch mm / deg (ms) | SpaceCalibrator mm / deg (ms) |".into())?;
        w(&mut out, "|---|---|---|---|---|---|---|".into())?;
    }
    let mut all: Vec<Row> = Vec::new();
    for f in &args.files {
        for r in bench_file(f, args.hz)? {
            if args.json {
                let res: Vec<Value> = r
                    .results
                    .iter()
                    .map(|(m, e, ms)| {
                        serde_json::json!({
                        "method": m, "translation_error_mm": e.map(|e| e.0 * 1e3),
                        "rotation_error_deg": e.map(|e| e.1.to_degrees()), "solve_ms": ms })
                    })
                    .collect();
                w(&mut out, serde_json::json!({ "scenario": r.scenario, "seed": r.seed, "system": r.system, "pairs": r.pairs, "results": res }).to_string())?;
            } else {
                let cell = |e: &Option<(f64, f64)>, ms: f64| match e {
                    Some((t, a)) => format!("{:.2} / {:.3} ({:.1})", t * 1e3, a.to_degrees(), ms),
                    None => format!("failed ({ms:.1})"),
                };
                let cells: Vec<String> = r.results.iter().map(|(_, e, ms)| cell(e, *ms)).collect();
                w(
                    &mut out,
                    format!(
                        "| {} | {} | {} | {} | {} |",
                        r.scenario,
                        r.seed,
                        r.system,
                        r.pairs,
                        cells.join(" | ")
                    ),
                )?;
            }
            all.push(r);
        }
    }
    if args.json {
        return Ok(());
    }
    // Means per scenario and system over the recordings given (a failed solve counts as absent).
    w(&mut out, String::new())?;
    w(&mut out, "| scenario | system | runs | ours mean mm / deg (ms) | thesis batch mean mm / deg (ms) | SpaceCalibrator mean mm / deg (ms) |".into())?;
    w(&mut out, "|---|---|---|---|---|---|".into())?;
    let mut keys: Vec<(String, String)> =
        all.iter().map(|r| (r.scenario.clone(), r.system.clone())).collect();
    keys.sort();
    keys.dedup();
    for (sc, sy) in keys {
        let rows: Vec<&Row> = all.iter().filter(|r| r.scenario == sc && r.system == sy).collect();
        let mut cells = Vec::new();
        for m in 0..3 {
            let v: Vec<(f64, f64, f64)> = rows
                .iter()
                .filter_map(|r| r.results.get(m).and_then(|(_, e, ms)| e.map(|e| (e.0, e.1, *ms))))
                .collect();
            let n = v.len().max(1) as f64;
            let (t, a, ms) =
                v.iter().fold((0.0, 0.0, 0.0), |s, x| (s.0 + x.0, s.1 + x.1, s.2 + x.2));
            cells.push(format!(
                "{:.2} / {:.3} ({:.1}){}",
                t / n * 1e3,
                (a / n).to_degrees(),
                ms / n,
                if v.len() < rows.len() {
                    format!(", {} failed", rows.len() - v.len())
                } else {
                    String::new()
                }
            ));
        }
        w(&mut out, format!("| {sc} | {sy} | {} | {} |", rows.len(), cells.join(" | ")))?;
    }
    Ok(())
}
