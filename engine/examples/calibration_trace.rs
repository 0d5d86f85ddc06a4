//! Prints one system's calibration over time in a run of the whole pipeline (a development aid):
//! `cargo run -p xrfusion-engine --release --example calibration_trace FILE SEED [FROM_S TO_S]`.
//! Each line: time, state, fault flag, the served answer's error at the working centroid (mm, °),
//! its reported σ, and each sensor's link.

use std::sync::Arc;

use xrfusion_engine::eval::calibration_error;
use xrfusion_engine::pipeline::{NullStage, Snapshot, Stages};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::{RunHooks, Simulation};

struct Hooks {
    sim: Arc<Simulation>,
    from: f64,
    to: f64,
}

impl RunHooks for Hooks {
    fn frame_end(&mut self, s: &Snapshot) {
        let t = s.time.as_secs_f64();
        if t < self.from || t > self.to {
            return;
        }
        for (k, sys) in self.sim.systems.iter().enumerate() {
            let Some(c) = s.calibrations.iter().find(|c| c.system.0 as usize == k) else {
                continue;
            };
            let truth = sys.stage_from_ext(t);
            let (et, er) = calibration_error(&truth, &c.stage_from_ext, &self.sim.working_centroid);
            let links: Vec<String> = sys
                .sensors
                .iter()
                .filter_map(|sn| {
                    let l = s.link_of(sn.stream)?;
                    let d = l.linked_device()?;
                    Some(format!("{}>{}", sn.name, self.sim.streams[d.0 as usize].name))
                })
                .collect();
            let sd = c.covariance.fixed_view::<3, 3>(0, 0).trace().sqrt() * 1e3;
            println!(
                "t={t:.3} {:<12} fault={} err {et_mm:6.1} mm {er_deg:5.2}° σρ {sd:5.1} mm | {}",
                c.state.name(),
                c.fault as u8,
                links.join(" "),
                et_mm = et * 1e3,
                er_deg = er.to_degrees()
            );
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let sc = Scenario::load(std::path::Path::new(&args[1])).expect("scenario");
    let seed: u64 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(1);
    let from: f64 = args.get(3).and_then(|a| a.parse().ok()).unwrap_or(0.0);
    let to: f64 = args.get(4).and_then(|a| a.parse().ok()).unwrap_or(f64::INFINITY);
    let sim = Arc::new(Simulation::new(&sc, seed).expect("sim"));
    let mut st = Stages::standard();
    st.fusion = Box::new(NullStage);
    let mut h = Hooks { sim: sim.clone(), from, to };
    sim.run(st, &mut h);
}
