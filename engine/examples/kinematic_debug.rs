//! Diagnostic of the kinematic calibration of an orientation suit
//! ([`xrfusion_engine::calibrate::kinematic`]) against the simulator's truth:
//!
//! ```sh
//! cargo run --release -p xrfusion-engine --example kinematic_debug -- SCENARIO.toml [SEED]
//! ```
//!
//! Prints the true mean posture of each sensor's segment relative to the headset's heading (the
//! model assumes the rest pose), then every few seconds the served base's error split into
//! yaw and tilt.

use std::path::Path;
use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector3};
use xrfusion_engine::math::so3;
use xrfusion_engine::motion::{Segment, SegmentPoses};
use xrfusion_engine::pipeline::{Snapshot, Stages};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::{RunHooks, SimSample, Simulation};

struct Hooks {
    sim: Arc<Simulation>,
    next_print: f64,
}

fn yaw_tilt(q: &UnitQuaternion<f64>) -> (f64, f64) {
    let up = q * Vector3::y();
    let tilt = up.y.clamp(-1.0, 1.0).acos();
    let z = q * Vector3::z();
    (z.x.atan2(z.z).to_degrees(), tilt.to_degrees())
}

impl RunHooks for Hooks {
    fn sample(&mut self, _: &SimSample) {}
    fn frame_end(&mut self, snap: &Snapshot) {
        let t = snap.time.as_secs_f64();
        if t >= self.next_print {
            self.next_print += if t < 10.0 { 2.0 } else { 10.0 };
            for sys in &self.sim.systems {
                if let Some(c) = snap.calibration_of(sys.id) {
                    let e = sys.stage_from_ext(t).rotation.inverse() * c.stage_from_ext.rotation;
                    let (y, ti) = yaw_tilt(&e);
                    println!(
                        "t={t:5.1} {} {} {}: error {:.1}° (yaw {:.1}°, tilt {:.1}°)",
                        sys.name,
                        c.state.name(),
                        c.method.name(),
                        e.angle().to_degrees(),
                        y,
                        ti
                    );
                }
            }
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).expect("usage: kinematic_debug SCENARIO.toml [SEED]");
    let seed = args.get(2).and_then(|s| s.parse().ok());
    let text = std::fs::read_to_string(path).expect("read scenario");
    let sc = Scenario::parse(&text, Path::new(path)).expect("scenario");
    let sim = Arc::new(Simulation::new(&sc, seed.unwrap_or(sc.seed)).expect("simulation"));
    // The true mean posture relative to the head's heading.
    let mut ps = SegmentPoses::new();
    println!("true mean posture (segment in the head's heading frame):");
    for s in Segment::ALL {
        let mut m = UnitQuaternion::identity();
        for _ in 0..3 {
            let (mut acc, mut n) = (Vector3::zeros(), 0.0);
            let mut t = 0.0;
            while t < sc.duration_s {
                sim.motion.all_segment_poses(t, &mut ps);
                let z = ps[Segment::Head].rotation * Vector3::z();
                let h = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), z.x.atan2(z.z));
                acc += so3::minus(&(h.inverse() * ps[s].rotation), &m);
                n += 1.0;
                t += 0.1;
            }
            m = so3::plus(&m, &(acc / n));
        }
        let l = so3::log(&m).map(|x| x.to_degrees());
        println!("  {:<16} {:5.1}° log {:.1?}", s.name(), m.angle().to_degrees(), l.as_slice());
    }
    let mut h = Hooks { sim: sim.clone(), next_print: 2.0 };
    sim.run(Stages::standard(), &mut h);
}
