//! One engine step with the full fused output: XR_META_body_tracking_full_body (84 joints) and
//! both XR_EXT_hand_tracking hands (52), fed by a 25-joint Kinect-class skeleton system plus 3
//! runtime devices (head, two controllers), on real motion (CMU 01_01). Latency, identification
//! and calibration are the simulator's oracles, so this times fusion (and the engine around it).
//! Besides criterion's mean, it prints the p99 of single steps.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion};
use xrfusion_engine::fusion::SkeletonFusion;
use xrfusion_engine::pipeline::{Engine, EngineConfig};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::{oracle_stages, OracleErrors, SimSample, Simulation};
use xrfusion_engine::skeleton::joint_sets::{locate_body, locate_hand, JointLocation, JointSet};
use xrfusion_engine::skeleton::Side;
use xrfusion_engine::time::Timestamp;

const KINECT_25: [(&str, &str); 25] = [
    ("SpineBase", "hips"),
    ("SpineMid", "spine"),
    ("Neck", "neck"),
    ("Head", "head"),
    ("ShoulderLeft", "left_upper_arm"),
    ("ElbowLeft", "left_lower_arm"),
    ("WristLeft", "left_hand"),
    ("HandLeft", "left_hand"),
    ("ShoulderRight", "right_upper_arm"),
    ("ElbowRight", "right_lower_arm"),
    ("WristRight", "right_hand"),
    ("HandRight", "right_hand"),
    ("HipLeft", "left_upper_leg"),
    ("KneeLeft", "left_lower_leg"),
    ("AnkleLeft", "left_foot"),
    ("FootLeft", "left_toes"),
    ("HipRight", "right_upper_leg"),
    ("KneeRight", "right_lower_leg"),
    ("AnkleRight", "right_foot"),
    ("FootRight", "right_toes"),
    ("SpineShoulder", "chest"),
    ("HandTipLeft", "left_hand"),
    ("ThumbLeft", "left_hand"),
    ("HandTipRight", "right_hand"),
    ("ThumbRight", "right_hand"),
];

fn scenario() -> Simulation {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared");
    let mut text = String::from(
        r#"name = "bench-kinect25"
duration_s = 30.0
seed = 1
[motion]
source = "bvh"
path = "data/motion/cmu_01_01.bvh"
units_to_m = 0.0564
[runtime]
rate_hz = 90.0
position_noise_mm = 0.5
rotation_noise_deg = 0.1
[[runtime.devices]]
role = "head"
segment = "head"
offset = { translation = [0.0, 0.09, 0.11], rotation_deg = [0.0, 0.0, 0.0] }
[[runtime.devices]]
role = "left_hand"
segment = "left_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[runtime.devices]]
role = "right_hand"
segment = "right_hand"
offset = { random_mm = 60.0, random_deg = 40.0 }
[[systems]]
name = "kinect"
kind = "skeleton"
rate_hz = 30.0
latency_ms = 65.0
jitter_ms = 3.0
position_noise_mm = 15.0
rotation_noise_deg = 3.0
base = { translation = [0.3, 0.8, -2.5], rotation_deg = [5.0, 170.0, 0.0] }
"#,
    );
    for (n, s) in KINECT_25 {
        text += &format!("[[systems.sensors]]\nname = \"{n}\"\nsegment = \"{s}\"\n");
    }
    let sc = Scenario::parse(&text, &shared.join("bench.toml")).expect("bench scenario parses");
    Simulation::new(&sc, 1).expect("bench scenario runs")
}

struct Run {
    engine: Engine,
    samples: Arc<Vec<SimSample>>,
    next: usize,
    frame: usize,
    body: Vec<JointLocation>,
}

impl Run {
    fn new(sim: &Arc<Simulation>, samples: Arc<Vec<SimSample>>) -> Run {
        let mut st = oracle_stages(sim.clone(), OracleErrors::default());
        st.fusion = Box::new(SkeletonFusion::default());
        let mut engine = Engine::new(EngineConfig::default(), st);
        sim.register(&mut engine);
        Run { engine, samples, next: 0, frame: 0, body: Vec::with_capacity(84) }
    }

    /// One frame: push what arrived, step, and locate the 84 body and 52 hand joints.
    fn frame(&mut self) -> bool {
        let now = Timestamp::from_secs_f64(self.frame as f64 / 90.0);
        while self.next < self.samples.len() && self.samples[self.next].sample.arrival <= now {
            let _ = self.engine.push(self.samples[self.next].sample);
            self.next += 1;
        }
        let snap = self.engine.step(now);
        let sk = snap.skeleton.as_ref();
        let active = locate_body(sk, JointSet::MetaFullBody, &mut self.body);
        let (l, _) = locate_hand(sk, Side::Left);
        let (r, _) = locate_hand(sk, Side::Right);
        self.frame += 1;
        std::hint::black_box((active, l, r));
        self.next < self.samples.len()
    }
}

fn bench(c: &mut Criterion) {
    let sim = Arc::new(scenario());
    let samples = Arc::new(sim.generate());
    // Warm up past the start (initialisation, learning) so the steady state is timed.
    let mut run = Run::new(&sim, samples.clone());
    for _ in 0..450 {
        run.frame();
    }
    c.bench_function("engine_step_full_body_84_and_hands_52_kinect25_plus_3_devices", |b| {
        b.iter(|| {
            if !run.frame() {
                run = Run::new(&sim, samples.clone());
                for _ in 0..450 {
                    run.frame();
                }
            }
        })
    });
    // p99 of single steps over one pass of the recording (after the warm-up).
    let mut run = Run::new(&sim, samples.clone());
    let mut us = Vec::new();
    let mut k = 0;
    loop {
        let t0 = Instant::now();
        let more = run.frame();
        let dt = t0.elapsed().as_secs_f64() * 1e6;
        if k >= 450 {
            us.push(dt);
        }
        k += 1;
        if !more {
            break;
        }
    }
    us.sort_by(f64::total_cmp);
    let mean = us.iter().sum::<f64>() / us.len() as f64;
    let p99 = us[((us.len() as f64 * 0.99) as usize).min(us.len() - 1)];
    println!("single steps: mean {mean:.1} us, p99 {p99:.1} us over {} frames", us.len());
}

criterion_group!(benches, bench);
criterion_main!(benches);
