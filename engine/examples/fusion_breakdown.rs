//! Per-joint breakdown of the fusion error with the whole pipeline (the diagnostic behind the
//! README's fusion numbers):
//!
//! ```sh
//! cargo run --release -p xrfusion-engine --example fusion_breakdown -- SCENARIO.toml [SEED]
//! ```
//!
//! For every body segment, over the frames after 10 s: the fused error at the output time
//! (mean, the mean error vector's norm = bias, the rest = noise), the fused error against the
//! truth one system latency earlier (to tell lag from bias), and the raw external sample of
//! the same segment scored at the present and at its own (past) time; plus the largest
//! frame-to-frame jump beyond the true motion and when it happened. `BIAS=1` also prints each
//! segment's mean error vector in its true frame and in stage space (Y up); `ORACLE=1` runs
//! the real fusion stage behind oracle latency, identification and calibration (to tell fusion
//! errors from theirs), `ORACLE=lat` behind the true latency only. `START=S` scores from S
//! seconds instead of 10 (the report scores from calibration's convergence, which the first
//! seconds' placement of the trackers weighs on);
//! `BINS=1` prints the hips', feet's and left knee's errors every ~0.26 s of the first 12 s;
//! `SECONDS=1` the all-segment mean error in each second of the run; `ARM=1` splits each
//! elbow's error into the shoulder's and the upper-arm bone's (the fused shoulder-to-elbow
//! vector against the truth's: mean error vector in the true upper-arm frame, mean angle,
//! length error) and prints the true elbow direction in the frame of an IMU on the upper arm
//! (sensor `left_upper_arm` / `right_upper_arm`, the frame `fusion::arm_reach` learns it in).
//! `NO=elbows,knees,...` turns fusion features off (see `fusion_config`); `FRAMES=A,B` prints
//! a few segments' errors on every frame from A to B seconds; `WIN=T` prints, on every frame
//! within `WHALF` seconds (0.15) of T, the segments `WSEG=a,b` names (the left knee and ankle
//! by default): their step beyond the truth's, error, and joint relative to the parent's joint,
//! fused and true.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use nalgebra::Vector3;
use xrfusion_engine::motion::{Segment, SegmentPoses, SEGMENT_COUNT};
use xrfusion_engine::pipeline::{CalibrationState, Snapshot, Stages};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::{RunHooks, SimSample, Simulation};
use xrfusion_engine::stream::Measurement;

#[derive(Default, Clone)]
struct Acc {
    n: f64,
    sum: f64,
    vec: Vector3<f64>,
    stage_vec: Vector3<f64>,
    past: f64,
    ext_now: f64,
    ext_past: f64,
    ext_n: f64,
    jump: f64,
    jump_t: f64,
    rot: f64,
}

/// Fused and true joint positions of one frame, by segment index.
type Frame = (Vec<Vector3<f64>>, Vec<Vector3<f64>>);

struct Hooks {
    sim: Arc<Simulation>,
    latest: HashMap<u32, SimSample>,
    acc: Vec<Acc>,
    prev: Option<Frame>,
    start_s: f64,
    /// `PHASE=P,A,B`: only frames whose time modulo `P` seconds (a clip's length) lies in
    /// `[A, B)` are scored, to tell which part of a looped clip the error comes from.
    phase: Option<[f64; 3]>,
    /// `SECONDS=1`: (sum of the all-segment mean error in mm, frames) per second of the run.
    per_second: bool,
    per_s: Vec<(f64, f64)>,
    /// `ARM=1`, per arm (left, right): the bone-vector accumulators, and the (system, sensor)
    /// indices of an IMU on that upper arm.
    split_arms: bool,
    arm: [ArmAcc; 2],
    arm_sensors: [Option<(usize, usize)>; 2],
}

/// `ARM=1`: one arm's shoulder-to-elbow vector, fused against true, summed over scored frames.
#[derive(Default, Clone, Copy)]
struct ArmAcc {
    n: f64,
    /// Fused minus true vector, in the true upper-arm frame (m).
    vec: Vector3<f64>,
    /// Norm of that difference (m), angle between the two (deg), length difference (m).
    err: f64,
    angle: f64,
    len: f64,
    /// The true elbow direction in the upper-arm IMU's frame (summed unit vectors).
    in_sensor: Vector3<f64>,
}

impl Hooks {
    /// Whether a frame at `t` is in the `PHASE` window (every frame without one).
    fn in_phase(&self, t: f64) -> bool {
        let Some([period, a, b]) = self.phase else { return true };
        let x = t.rem_euclid(period);
        x >= a && x < b
    }

    /// `ARM=1`: accumulates each arm's shoulder-to-elbow vector at `t`.
    fn arm_frame(
        &mut self,
        t: f64,
        now: &SegmentPoses,
        fused: &[Vector3<f64>],
        real: &[Vector3<f64>],
    ) {
        use Segment::*;
        let arms = [(LeftUpperArm, LeftLowerArm), (RightUpperArm, RightLowerArm)];
        for (side, (upper, lower)) in arms.into_iter().enumerate() {
            let r = now[upper].rotation.inverse();
            let f = r * (fused[lower.index()] - fused[upper.index()]);
            let tr = r * (real[lower.index()] - real[upper.index()]);
            let a = &mut self.arm[side];
            a.n += 1.0;
            a.vec += f - tr;
            a.err += (f - tr).norm();
            a.angle += f.angle(&tr).to_degrees();
            a.len += f.norm() - tr.norm();
            if let (Some((i, j)), Some(d)) = (self.arm_sensors[side], tr.try_normalize(1e-9)) {
                let q = self.sim.sensor_stage_truth(&self.sim.systems[i].sensors[j], t).rotation;
                a.in_sensor += q.inverse() * (now[upper].rotation * d);
            }
        }
    }
}

impl RunHooks for Hooks {
    fn sample(&mut self, s: &SimSample) {
        self.latest.insert(s.sample.stream.0, *s);
    }
    fn frame_end(&mut self, snap: &Snapshot) {
        let t = snap.time.as_secs_f64();
        let Some(sk) = &snap.skeleton else {
            self.prev = None;
            return;
        };
        let lat = self.sim.systems.iter().map(|s| s.latency_s).fold(0.0, f64::max);
        let mut now = SegmentPoses::new();
        let mut past = SegmentPoses::new();
        self.sim.motion.all_segment_poses(t, &mut now);
        self.sim.motion.all_segment_poses(t - lat, &mut past);
        let mut fused_r = vec![nalgebra::UnitQuaternion::identity(); SEGMENT_COUNT];
        let mut fused = vec![Vector3::zeros(); SEGMENT_COUNT];
        let mut real = vec![Vector3::zeros(); SEGMENT_COUNT];
        for j in &sk.joints {
            let Some(seg) = j.body_segment() else { continue };
            fused[seg.index()] = j.stage_from_joint.translation.vector;
            fused_r[seg.index()] = j.stage_from_joint.rotation;
            real[seg.index()] = now[seg].translation.vector;
        }
        let scoring = t >= self.start_s && self.in_phase(t);
        if let Some((pf, pr)) = &self.prev {
            for i in 0..SEGMENT_COUNT {
                if std::env::var("TRACE").is_ok() && (real[i] - pr[i]).norm() > 0.05 {
                    eprintln!(
                        "t={t:.3} TRUTH {} step {:.0} mm",
                        Segment::ALL[i].name(),
                        (real[i] - pr[i]).norm() * 1e3
                    );
                }
                let jmp = ((fused[i] - pf[i]) - (real[i] - pr[i])).norm();
                let win = std::env::var("WIN").ok().and_then(|w| w.parse::<f64>().ok());
                if win.is_some_and(|w| {
                    (t - w).abs()
                        < std::env::var("WHALF").ok().and_then(|v| v.parse().ok()).unwrap_or(0.15)
                }) && std::env::var("WSEG").map_or(i == 12 || i == 11, |v| {
                    v.split(',').any(|x| x == Segment::ALL[i].name())
                }) {
                    let e = (fused[i] - real[i]).norm();
                    eprintln!(
                        "W t={t:.3} {} jump {:.0} err {:.0} from parent fused {:.3?} true {:.3?}",
                        Segment::ALL[i].name(),
                        jmp * 1e3,
                        e * 1e3,
                        Segment::ALL[i]
                            .parent()
                            .map(|p| fused[i] - fused[p.index()])
                            .unwrap_or_default()
                            .as_slice(),
                        Segment::ALL[i]
                            .parent()
                            .map(|p| real[i] - real[p.index()])
                            .unwrap_or_default()
                            .as_slice(),
                    );
                }
                if scoring && jmp > 0.1 && std::env::var("TRACE").is_ok() {
                    let e = (fused[i] - real[i]).norm();
                    eprintln!(
                        "t={t:.3} {} jump {:.0} mm err {:.0} mm",
                        Segment::ALL[i].name(),
                        jmp * 1e3,
                        e * 1e3
                    );
                }
                if scoring && jmp > self.acc[i].jump {
                    self.acc[i].jump = jmp;
                    self.acc[i].jump_t = t;
                }
            }
        }
        if let Some((a, b)) = std::env::var("FRAMES").ok().and_then(|v| {
            let (a, b) = v.split_once(',')?;
            Some((a.parse::<f64>().ok()?, b.parse::<f64>().ok()?))
        }) {
            if t >= a && t < b {
                let e = |s: Segment| (fused[s.index()] - real[s.index()]).norm() * 1e3;
                let worst = Segment::ALL
                    .iter()
                    .map(|&s| (e(s), s.name()))
                    .fold((0.0, ""), |m, x| if x.0 > m.0 { x } else { m });
                eprintln!(
                    "F t={t:.3} hips {:.0} chest {:.0} lelbow {:.0} relbow {:.0} lfoot {:.0} worst {} {:.0}",
                    e(Segment::Hips),
                    e(Segment::Chest),
                    e(Segment::LeftLowerArm),
                    e(Segment::RightLowerArm),
                    e(Segment::LeftFoot),
                    worst.1,
                    worst.0
                );
            }
        }
        if std::env::var("BINS").is_ok() && t < 12.0 && (t * 90.0).round() as i64 % 23 == 0 {
            let e = |s: Segment| (fused[s.index()] - real[s.index()]).norm() * 1e3;
            eprintln!(
                "t={t:.2} hips {:.0} lfoot {:.0} rfoot {:.0} lknee {:.0}",
                e(Segment::Hips),
                e(Segment::LeftFoot),
                e(Segment::RightFoot),
                e(Segment::LeftLowerLeg)
            );
        }
        if self.per_second {
            let b = t as usize;
            if self.per_s.len() <= b {
                self.per_s.resize(b + 1, (0.0, 0.0));
            }
            let m = Segment::ALL
                .iter()
                .map(|s| (fused[s.index()] - real[s.index()]).norm())
                .sum::<f64>()
                / SEGMENT_COUNT as f64;
            self.per_s[b].0 += m * 1e3;
            self.per_s[b].1 += 1.0;
        }
        if scoring && self.split_arms {
            self.arm_frame(t, &now, &fused, &real);
        }
        if scoring {
            for s in Segment::ALL {
                let i = s.index();
                let tn = now[s];
                let e = fused[i] - tn.translation.vector;
                let a = &mut self.acc[i];
                a.n += 1.0;
                a.sum += e.norm();
                a.rot += (tn.rotation.inverse() * fused_r[i]).angle().to_degrees();
                a.vec += tn.rotation.inverse() * e;
                a.stage_vec += e;
                a.past += (fused[i] - past[s].translation.vector).norm();
            }
            // Raw external samples of sensors named after segments (identity offsets).
            for sys in &self.sim.systems {
                let Some(cal) = snap
                    .calibration_of(sys.id)
                    .filter(|c| c.state != CalibrationState::Uncalibrated)
                else {
                    continue;
                };
                for sen in &sys.sensors {
                    if sen.decoy.is_some() {
                        continue;
                    }
                    let Some(ls) = self.latest.get(&sen.stream.0) else { continue };
                    let p = match ls.sample.value {
                        Measurement::Pose { pose, .. } => pose.translation.vector,
                        Measurement::Position { position, .. } => position,
                        Measurement::Orientation { .. } => continue,
                    };
                    let ts = ls.true_time.as_secs_f64();
                    let Some(m) = sen.mount_at(ts) else { continue };
                    let Some(seg) =
                        xrfusion_engine::sim::segment_of_joint(&self.sim.motion, m.joint)
                    else {
                        continue;
                    };
                    let ps = cal.stage_from_ext.transform_point(&p.into()).coords;
                    let truth_past = self.sim.sensor_stage_truth(sen, ts).translation.vector;
                    let truth_now = self.sim.sensor_stage_truth(sen, t).translation.vector;
                    let a = &mut self.acc[seg.index()];
                    a.ext_n += 1.0;
                    a.ext_past += (ps - truth_past).norm();
                    a.ext_now += (ps - truth_now).norm();
                }
            }
        }
        self.prev = Some((fused, real));
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).expect("usage: fusion_breakdown SCENARIO.toml [SEED]");
    let seed = args.get(2).and_then(|s| s.parse().ok());
    let text = std::fs::read_to_string(path).expect("read scenario");
    let sc = Scenario::parse(&text, Path::new(path)).expect("scenario");
    let sim = Arc::new(Simulation::new(&sc, seed.unwrap_or(sc.seed)).expect("simulation"));
    let mut h = Hooks {
        sim: sim.clone(),
        latest: HashMap::new(),
        acc: vec![Acc::default(); SEGMENT_COUNT],
        prev: None,
        start_s: std::env::var("START").ok().and_then(|v| v.parse().ok()).unwrap_or(10.0),
        phase: std::env::var("PHASE").ok().and_then(|v| {
            let p: Vec<f64> = v.split(',').filter_map(|x| x.parse().ok()).collect();
            p[..].try_into().ok()
        }),
        per_second: std::env::var("SECONDS").is_ok(),
        per_s: Vec::new(),
        split_arms: std::env::var("ARM").is_ok(),
        arm: [ArmAcc::default(); 2],
        arm_sensors: [Segment::LeftUpperArm, Segment::RightUpperArm].map(|upper| {
            sim.systems.iter().enumerate().find_map(|(i, sys)| {
                sys.sensors.iter().position(|s| s.name == upper.name()).map(|j| (i, j))
            })
        }),
    };
    if std::env::var("BONES").is_ok() {
        let mut ps = SegmentPoses::new();
        for t in [0.0, 5.0, 10.0] {
            sim.motion.all_segment_poses(t, &mut ps);
            for s in Segment::ALL {
                if let Some(p) = s.parent() {
                    let v = ps[p].inverse_transform_point(&ps[s].translation.vector.into());
                    eprintln!("t={t} {} in {}: {:.3?}", s.name(), p.name(), v.coords.as_slice());
                }
            }
        }
    }
    if std::env::var("NECK").is_ok() {
        let mut ps = SegmentPoses::new();
        for k in 0..42 {
            let t = k as f64 * 0.25;
            sim.motion.all_segment_poses(t, &mut ps);
            let rel = |a: Segment, b: Segment| {
                (ps[a].rotation.inverse() * ps[b].rotation).scaled_axis().map(|x| x.to_degrees())
            };
            eprintln!(
                "t={t:.2} chest>uc {:.0?} uc>neck {:.0?} neck>head {:.0?} chest>head {:.0?}",
                rel(Segment::Chest, Segment::UpperChest).as_slice(),
                rel(Segment::UpperChest, Segment::Neck).as_slice(),
                rel(Segment::Neck, Segment::Head).as_slice(),
                rel(Segment::Chest, Segment::Head).as_slice()
            );
        }
    }
    if std::env::var("TRACE").is_ok() {
        for sys in &sim.systems {
            for sen in &sys.sensors {
                if !sen.gaps.is_empty() {
                    eprintln!("GAP {} {:?}", sen.name, sen.gaps);
                }
            }
        }
    }
    let oracle = std::env::var("ORACLE").ok();
    let mut stages = match oracle.as_deref() {
        // The true latency only; identification and calibration the standard ones.
        Some("lat") => Stages {
            latency: xrfusion_engine::sim::oracle_stages(sim.clone(), Default::default()).latency,
            ..Stages::standard()
        },
        Some(_) => xrfusion_engine::sim::oracle_stages(sim.clone(), Default::default()),
        None => Stages::standard(),
    };
    stages.fusion = Box::new(xrfusion_engine::fusion::SkeletonFusion::new(fusion_config()));
    let report = sim.run(stages, &mut h);

    println!(
        "{:<18} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8} {:>8} {:>6}",
        "segment", "mean", "bias", "noise", "vs past", "ext now", "ext pst", "jump", "at s"
    );
    println!("(rotation error deg in the last column)");
    let (mut tot, mut n) = (0.0, 0.0);
    for s in Segment::ALL {
        let a = &h.acc[s.index()];
        if a.n == 0.0 {
            continue;
        }
        let mean = a.sum / a.n * 1e3;
        let bias = (a.vec / a.n).norm() * 1e3;
        tot += mean;
        n += 1.0;
        let ext = |v: f64| {
            if a.ext_n > 0.0 {
                format!("{:8.1}", v / a.ext_n * 1e3)
            } else {
                format!("{:>8}", "-")
            }
        };
        println!(
            "{:<18} {:7.1} {:7.1} {:7.1} {:8.1} {} {} {:8.1} {:6.2} {:5.1}",
            s.name(),
            mean,
            bias,
            (mean * mean - bias * bias).max(0.0).sqrt(),
            a.past / a.n * 1e3,
            ext(a.ext_now),
            ext(a.ext_past),
            a.jump * 1e3,
            a.jump_t,
            a.rot / a.n
        );
        if std::env::var("BIAS").is_ok() {
            let b = a.vec / a.n * 1e3;
            let w = a.stage_vec / a.n * 1e3;
            eprintln!(
                "bias of {} in its true frame (mm): {:.0?}, in stage space: {:.0?}",
                s.name(),
                b.as_slice(),
                w.as_slice()
            );
        }
    }
    println!("mean over segments {:.1} mm", tot / n);
    if !h.per_s.is_empty() {
        let bins: Vec<String> = h
            .per_s
            .iter()
            .map(|(e, n)| if *n > 0.0 { format!("{:.0}", e / n) } else { "-".into() })
            .collect();
        println!("per second (all-segment mean, mm): {}", bins.join(" "));
    }
    for (side, a) in h.arm.iter().enumerate().filter(|(_, a)| a.n > 0.0) {
        println!(
            "{} elbow from the shoulder: error {:.0?} mm in the true upper-arm frame, mean {:.0} mm, \
             {:.1} deg, length {:+.0} mm; true direction in the upper-arm IMU's frame {:.3?}",
            ["left", "right"][side],
            (a.vec / a.n * 1e3).as_slice(),
            a.err / a.n * 1e3,
            a.angle / a.n,
            a.len / a.n * 1e3,
            a.in_sensor.try_normalize(1e-9).unwrap_or_default().as_slice()
        );
    }
    println!("report fusion: {}", serde_json::to_string(&report.fusion).unwrap_or_default());
}

/// The fusion's configuration with the features `NO=a,b` names turned off (`elbows`, `knees`,
/// `body_size`, `neck`, `arm_anchor`, `arm_ik`), to measure what each one gives.
fn fusion_config() -> xrfusion_engine::fusion::FusionConfig {
    let mut c = xrfusion_engine::fusion::FusionConfig::default();
    for f in std::env::var("NO").unwrap_or_default().split(',').filter(|f| !f.is_empty()) {
        match f {
            "elbows" => c.learn_elbows = false,
            "knees" => c.learn_knees = false,
            "body_size" => c.learn_body_size = false,
            "neck" => c.neck_share = false,
            "arm_anchor" => c.imu_arm_anchor = false,
            "arm_ik" => c.arm_ik = false,
            other => panic!("NO={other}: not a fusion feature"),
        }
    }
    c
}
