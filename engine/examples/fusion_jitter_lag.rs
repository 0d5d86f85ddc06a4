//! Jitter at rest and lag in motion of the fused joints against the One Euro baseline, with the
//! whole pipeline (real correlation and calibration in front):
//!
//! ```sh
//! cargo run --release -p xrfusion-engine --example fusion_jitter_lag [-- FIRST_SEED LAST_SEED [joints]]
//! ```
//!
//! - The baseline is a One Euro filter (`min_cutoff` 1 Hz, `beta` 0.5 s/m, `d_cutoff` 1 Hz,
//!   the paper's tuning: a low cutoff for rest, the speed term for motion) over each calibrated
//!   external joint, fed every sample as it arrives and shown until the next, as an app without
//!   fusion would show it.
//! - Joints compared: the segments the external system measures that the runtime does not
//!   (every Kinect joint but head and hands, which fusion copies from the runtime).
//! - Jitter: RMS of the part above ~5 Hz (`one_euro::high_pass_rms`) of the output over 90 Hz
//!   frames, on a scenario of the kinect-skeleton form whose user stands still (procedural
//!   `idle`, written here; a still user gives calibration nothing to work with, so that run
//!   uses the simulator's true latency, links and calibration, as a user calibrated earlier
//!   and restored from the store would have them). Lag: the delay that best aligns the output with the truth
//!   (`one_euro::lag_s`), on kinect-skeleton itself (a walking clip), over the frames after 10 s,
//!   per stretch of continuous motion (the clip's loop, a teleport, splits them), weighted by
//!   length.
//! - `joints` also prints each joint's jitter at rest, fused / One Euro (mm).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::Vector3;
use xrfusion_engine::fusion::one_euro::{high_pass_rms, lag_s, OneEuro};
use xrfusion_engine::fusion::SkeletonFusion;
use xrfusion_engine::motion::{Segment, SEGMENT_COUNT};
use xrfusion_engine::pipeline::{CalibrationState, Snapshot, Stages};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::{
    oracle_stages, segment_of_joint, OracleErrors, RunHooks, SimSample, Simulation,
};
use xrfusion_engine::stream::Measurement;

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/scenarios")
}

#[derive(Default)]
struct Series {
    fused: Vec<Vector3<f64>>,
    euro: Vec<Vector3<f64>>,
    truth: Vec<Vector3<f64>>,
}

struct Hooks {
    sim: Arc<Simulation>,
    filters: HashMap<u32, OneEuro>,
    held: [Option<Vector3<f64>>; SEGMENT_COUNT],
    pending: Vec<SimSample>,
    series: Vec<Series>,
    start_s: f64,
}

impl RunHooks for Hooks {
    fn sample(&mut self, s: &SimSample) {
        self.pending.push(*s);
    }
    fn frame_end(&mut self, snap: &Snapshot) {
        let t = snap.time.as_secs_f64();
        // The baseline sees each new external sample through the served calibration.
        for s in std::mem::take(&mut self.pending) {
            let Some((sys, sen)) = self.sim.systems.iter().find_map(|y| {
                y.sensors.iter().find(|x| x.stream == s.sample.stream).map(|x| (y, x))
            }) else {
                continue;
            };
            let Some(cal) =
                snap.calibration_of(sys.id).filter(|c| c.state != CalibrationState::Uncalibrated)
            else {
                continue;
            };
            let Measurement::Pose { pose, .. } = s.sample.value else { continue };
            let Some(m) = sen.mount_at(s.true_time.as_secs_f64()) else { continue };
            let Some(seg) = segment_of_joint(&self.sim.motion, m.joint) else { continue };
            let p = cal.stage_from_ext.transform_point(&pose.translation.vector.into()).coords;
            let f = self.filters.entry(sen.stream.0).or_insert_with(|| OneEuro::new(1.0, 0.5, 1.0));
            self.held[seg.index()] = Some(f.filter(s.sample.arrival.as_secs_f64(), p));
        }
        if t < self.start_s {
            return;
        }
        let Some(sk) = &snap.skeleton else { return };
        for s in Segment::ALL {
            let (Some(e), Some(j)) = (self.held[s.index()], sk.body(s)) else { continue };
            let x = &mut self.series[s.index()];
            x.fused.push(j.stage_from_joint.translation.vector);
            x.euro.push(e);
            x.truth.push(self.sim.motion.segment_pose(s, t).translation.vector);
        }
    }
}

fn run(sc: &Scenario, seed: u64, oracle: bool) -> Vec<Series> {
    let sim = Arc::new(Simulation::new(sc, seed).expect("simulation"));
    let mut h = Hooks {
        sim: sim.clone(),
        filters: HashMap::new(),
        held: [None; SEGMENT_COUNT],
        pending: Vec::new(),
        series: (0..SEGMENT_COUNT).map(|_| Series::default()).collect(),
        start_s: 10.0,
    };
    let stages = if oracle {
        let mut st = oracle_stages(sim.clone(), OracleErrors::default());
        st.fusion = Box::new(SkeletonFusion::default());
        st
    } else {
        Stages::standard()
    };
    sim.run(stages, &mut h);
    h.series
}

/// The lag over stretches of continuous truth (steps under 0.1 m per frame), weighted by length.
fn lag_runs(truth: &[Vector3<f64>], ys: &[Vector3<f64>]) -> f64 {
    let (mut sum, mut n) = (0.0, 0.0);
    let mut start = 0;
    for i in 1..=truth.len() {
        if i == truth.len() || (truth[i] - truth[i - 1]).norm() > 0.1 {
            if i - start > 270 {
                let w = (i - start) as f64;
                sum += lag_s(&truth[start..i], &ys[start..i], 90.0, 0.4) * w;
                n += w;
            }
            start = i;
        }
    }
    if n > 0.0 {
        sum / n
    } else {
        f64::NAN
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

fn main() {
    let args: Vec<u64> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let (first, last) = (args.first().copied().unwrap_or(1), args.get(1).copied().unwrap_or(6));
    let per_joint = std::env::args().any(|a| a == "joints");
    let path = shared().join("kinect-skeleton.toml");
    let walking_text = std::fs::read_to_string(&path).expect("kinect-skeleton.toml");
    let walking = Scenario::parse(&walking_text, &path).expect("scenario");
    // The same set-up, the user standing still.
    let start = walking_text.find("[motion]").expect("[motion]");
    let end = start + walking_text[start..].find("\n[runtime]").expect("[runtime]");
    let still_text = format!(
        "{}[motion]\nsource = \"procedural\"\nprocedural = \"idle\"\n{}",
        &walking_text[..start],
        &walking_text[end..]
    );
    let still = Scenario::parse(&still_text, &path).expect("still scenario");
    let compared =
        |s: Segment| !matches!(s, Segment::Head | Segment::LeftHand | Segment::RightHand);
    println!("seed | jitter at rest fused / One Euro (mm) | lag in motion fused / One Euro (ms)");
    for seed in first..=last {
        let rest = run(&still, seed, true);
        let moving = run(&walking, seed, false);
        let (mut jf, mut je, mut lf, mut le) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for s in Segment::ALL.into_iter().filter(|s| compared(*s)) {
            let r = &rest[s.index()];
            if r.fused.len() > 200 {
                jf.push(high_pass_rms(&r.fused, 90.0));
                je.push(high_pass_rms(&r.euro, 90.0));
                if per_joint {
                    let (f, e) = (jf[jf.len() - 1], je[je.len() - 1]);
                    println!("  {s:?}: {:.2} / {:.2}", f * 1e3, e * 1e3);
                }
            }
            let m = &moving[s.index()];
            if m.fused.len() > 200 {
                lf.push(lag_runs(&m.truth, &m.fused));
                le.push(lag_runs(&m.truth, &m.euro));
            }
        }
        println!(
            "{seed} | {:.2} / {:.2} | {:.0} / {:.0}   ({} joints; medians over them)",
            median(jf.clone()) * 1e3,
            median(je.clone()) * 1e3,
            median(lf.clone()) * 1e3,
            median(le.clone()) * 1e3,
            lf.len()
        );
    }
}
