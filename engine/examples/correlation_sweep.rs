//! Runs the shared scenarios through the standard stages and prints the correlation numbers
//! (first-correct times are from the first motion, printed as `motion`):
//! `cargo run -p xrfusion-engine --release --example correlation_sweep [FIRST_SEED LAST_SEED [FILTER]]`
//! (FILTER: a part of the scenario file names, or the path of a scenario file of one's own).

use std::path::Path;

use xrfusion_engine::pipeline::Stages;
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::{NoHooks, Simulation};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let first: u64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(1);
    let last: u64 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(20);
    let filter = args.get(3).cloned().unwrap_or_default();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/scenarios");
    // FILTER may also name a scenario file of one's own (one written in the same form); a
    // plain FILTER is matched against the file names only (matched against the whole path, a
    // checkout whose folder name contains it selected every scenario).
    let mut files: Vec<_> = if Path::new(&filter).is_file() {
        vec![Path::new(&filter).to_path_buf()]
    } else {
        std::fs::read_dir(&dir)
            .expect("shared scenarios")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().contains(&filter)))
            .collect()
    };
    files.sort();
    for f in files {
        let sc = Scenario::load(&f).expect("scenario loads");
        for seed in first..=last {
            let sim = Simulation::new(&sc, seed).expect("simulation");
            let r = sim.run(Stages::standard(), &mut NoHooks);
            let id = &r.identification;
            let fc: Vec<String> = id
                .links
                .iter()
                .map(|l| {
                    let moved = match (l.relinked_after_s, l.old_dropped_after_s) {
                        (None, None) => String::new(),
                        (a, b) => format!(
                            "(moved: relinked {} dropped {})",
                            a.map_or("never".into(), |v| format!("{v:.2}")),
                            b.map_or("never".into(), |v| format!("{v:.2}"))
                        ),
                    };
                    let dev_motion = l
                        .device_first_motion_s
                        .map_or(String::new(), |v| format!("[device moved {v:.2}]"));
                    format!(
                        "{}:{}={}{dev_motion}{moved}",
                        l.sensor,
                        l.device.as_deref().unwrap_or("-"),
                        l.first_correct_s.map_or("never".into(), |v| format!("{v:.2}"))
                    )
                })
                .collect();
            let lat: Vec<String> = r
                .latency
                .iter()
                .map(|l| {
                    format!(
                        "{:.2}±{:.2}",
                        l.error_ms.unwrap_or(f64::NAN),
                        l.sigma_ms.unwrap_or(f64::NAN)
                    )
                })
                .collect();
            println!(
                "{:<34} seed {:>2}: exp {} ok {} wrong {} decoy {} | lat err {} | motion {} | {}",
                r.scenario,
                seed,
                id.expected_links,
                id.correct_links.unwrap_or(0),
                id.wrong_links.unwrap_or(0),
                id.decoys_linked.unwrap_or(0),
                lat.join(","),
                id.first_motion_s.map_or("-".into(), |v| format!("{v:.2}")),
                fc.join(" ")
            );
        }
    }
}
