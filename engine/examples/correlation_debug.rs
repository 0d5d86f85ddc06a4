//! Prints the evolution of every pair's evidence for one scenario and seed (a development aid):
//! `cargo run -p xrfusion-engine --release --example correlation_debug FILE SEED [PERIOD_S [SENSORS]]`
//! (SENSORS: a comma-separated list of the sensor names to print; all by default).

use xrfusion_engine::correlate::{correlation_stages, CorrelationConfig};
use xrfusion_engine::pipeline::{IdentificationStage, LatencyStage, StepContext, Streams};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::Simulation;
use xrfusion_engine::time::Timestamp;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let sc = Scenario::load(std::path::Path::new(&args[1])).expect("scenario");
    let seed: u64 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(1);
    let period: f64 = args.get(3).and_then(|a| a.parse().ok()).unwrap_or(1.0);
    let only: Vec<String> =
        args.get(4).map(|a| a.split(',').map(str::to_owned).collect()).unwrap_or_default();
    let sim = Simulation::new(&sc, seed).expect("sim");
    let mut streams = Streams::new(2400);
    for s in &sim.system_infos {
        streams.register_system(s.clone());
    }
    for s in &sim.streams {
        streams.register_stream(s.clone());
    }
    let (mut lat, mut id) = correlation_stages(CorrelationConfig::default());
    let samples = sim.generate();
    let frames = (sim.duration_s * sim.runtime_rate_hz).floor() as usize;
    let mut next = 0;
    let mut next_print = 0.0;
    for k in 0..=frames {
        let now = Timestamp::from_secs_f64(k as f64 / sim.runtime_rate_hz);
        let mut fresh = Vec::new();
        while next < samples.len() && samples[next].sample.arrival <= now {
            if streams.push(&samples[next].sample).is_ok() {
                fresh.push(samples[next].sample);
            }
            next += 1;
        }
        let ctx = StepContext { now, streams: &streams, fresh: &fresh };
        let l = lat.step(&ctx);
        let links = id.step(&ctx, &l);
        let t = now.as_secs_f64();
        if t >= next_print {
            next_print += period;
            let lats: Vec<String> = l
                .iter()
                .map(|x| {
                    format!(
                        "{:.2}±{:.2}{:?}",
                        x.latency.as_millis_f64(),
                        x.sigma.as_millis_f64(),
                        x.state
                    )
                })
                .collect();
            println!("t={t:.1} latency {}", lats.join(" "));
            for sys in &sim.systems {
                for s in sys.sensors.iter().filter(|s| only.is_empty() || only.contains(&s.name)) {
                    let truth =
                        sim.true_device_of(s, t).map(|d| d.name.clone()).unwrap_or("-".into());
                    let ev: Vec<String> = id
                        .evidence(s.stream)
                        .iter()
                        .map(|p| {
                            let fit = id
                                .rotation_fit(s.stream, p.device)
                                .map_or("".into(), |f| format!("/{:.1}", f.2.to_degrees()));
                            format!(
                                "{}:{:.1}({},{:.2}x{:.0},{:.2}x{:.0},t{:.0},r{:.1}/{:.1}){}",
                                sim.streams[p.device.0 as usize].name,
                                p.llr,
                                p.scored,
                                p.chi_rot,
                                p.n_rot,
                                p.chi_pos,
                                p.n_pos,
                                p.tested,
                                p.recent_rot,
                                p.recent_pos,
                                fit
                            )
                        })
                        .collect();
                    let link = links.iter().find(|x| x.stream == s.stream).unwrap();
                    println!(
                        "   {:<14} truth {:<10} link {:?} {:?} {:.1} | {}",
                        s.name,
                        truth,
                        link.device.map(|d| sim.streams[d.0 as usize].name.clone()),
                        link.state,
                        link.score,
                        ev.join(" ")
                    );
                }
            }
        }
    }
}
