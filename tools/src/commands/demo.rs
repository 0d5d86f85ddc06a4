//! `xrfusion demo`: the main job for a new user, on the built-in scenario, with no hardware.
//!
//! The live chain, all on this machine: it starts a hub (in this process, with a private IPC
//! directory so it never meets another hub), plays the scenario's external systems as real VMC
//! packets over loopback UDP (one source per system), plays the runtime's devices through the
//! real IPC as a layer or driver would push them, prints progress once a second while the
//! calibration converges, then the final report (the same report as `xrfusion simulate`,
//! scored from the hub's live snapshots against the scenario's truth) and the hub's counters,
//! and shuts everything down. `--offline` runs the old offline path instead.
//!
//! By default the runtime's devices come from a real OpenXR app: the mock OpenXR runtime
//! (`tests/mock-runtime`) moves the head and controllers as the scenario's truth, our implicit
//! layer inside the probe app (`xrfusion-probe`, through the Khronos loader) pushes them to the
//! hub and answers the app's hand and body joint queries, and the demo prints what the app saw
//! ([`super::demo_openxr`]). `--ipc-only` (or `--speed` other than 1, which a real-time runtime
//! cannot follow) plays the runtime's devices straight into the IPC instead, as a consumer would.
//!
//! Stream ids: the hub is told the scenario's streams up front (`HubConfig::prereg`), so the
//! engine's ids are the simulator's and the evaluator can read the live snapshots directly.

use std::net::UdpSocket;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use xrfusion_engine::eval::{Evaluator, TimingReport};
use xrfusion_engine::pipeline::{CalibrationState, Snapshot};
use xrfusion_engine::scenario::Scenario;
use xrfusion_engine::sim::{SimSample, Simulation};
use xrfusion_engine::stream::StreamOrigin;
use xrfusion_engine::time::{Duration as EDuration, Timestamp};
use xrfusion_hub::{Hub, HubConfig};
use xrfusion_ipc::{ConsumerConfig, ConsumerKind, DevicePose};

use super::replay::vmc_device_datagram;
use xrfusion_ipc::sleep_until;

/// The built-in scenario, compiled into the binary so the demo needs no files.
pub const DEMO_SCENARIO: &str = include_str!("../../scenarios/demo.toml");

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run this scenario instead of the built-in one.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Seed for every random draw; defaults to the scenario's `seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Play faster than real time (2 = twice as fast); 1 is real time.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Skip the live chain: run the scenario through the engine offline (as `simulate`).
    #[arg(long)]
    pub offline: bool,
    /// Play the runtime's devices into the IPC directly instead of through the mock OpenXR
    /// runtime, the layer and an OpenXR app.
    #[arg(long)]
    pub ipc_only: bool,
}

pub fn run(args: Args) -> Result<(), String> {
    let scenario = match &args.scenario {
        Some(p) => Scenario::load(p).map_err(|e| e.to_string())?,
        None => Scenario::parse(DEMO_SCENARIO, std::path::Path::new("<built-in demo.toml>"))
            .map_err(|e| format!("the built-in scenario is broken: {e}"))?,
    };
    eprintln!(
        "xrfusion demo: scenario \"{}\" ({:.0} s, {} external system(s))",
        scenario.name,
        scenario.duration_s,
        scenario.systems.len()
    );
    if args.offline {
        return super::simulate::run_scenario(&scenario, args.seed, args.json, None);
    }
    if !(args.speed > 0.0 && args.speed.is_finite()) {
        return Err(format!("--speed must be > 0 (got {})", args.speed));
    }
    if args.ipc_only || args.speed != 1.0 {
        if !args.ipc_only {
            eprintln!("xrfusion demo: --speed {} is faster than an OpenXR runtime runs: playing the runtime's devices into the IPC directly", args.speed);
        }
        return live(&scenario, &args, None);
    }
    match super::demo_openxr::prepare(args.scenario.as_deref(), args.seed.unwrap_or(scenario.seed))
    {
        Ok(app) => live(&scenario, &args, Some(app)),
        Err(e) => {
            eprintln!("xrfusion demo: the OpenXR chain is not available ({e}); playing the runtime's devices into the IPC directly");
            live(&scenario, &args, None)
        }
    }
}

fn shifted(s: &Snapshot, t0: i64) -> Snapshot {
    let mut s = s.clone();
    s.time = Timestamp(s.time.nanos() - t0);
    if let Some(sk) = s.skeleton.as_mut() {
        sk.time = Timestamp(sk.time.nanos() - t0);
    }
    s
}

fn role_of(r: xrfusion_engine::stream::DeviceRole) -> xrfusion_ipc::Role {
    use xrfusion_engine::stream::DeviceRole as D;
    match r {
        D::Head => xrfusion_ipc::Role::Head,
        D::LeftHand => xrfusion_ipc::Role::LeftHand,
        D::RightHand => xrfusion_ipc::Role::RightHand,
        D::Tracker => xrfusion_ipc::Role::Tracker,
    }
}

fn progress(t: f64, snap: &Snapshot, sim: &Simulation) -> String {
    let mut parts = vec![format!("t={t:>5.1} s")];
    for sys in &sim.systems {
        let cal = if !snap.stages.calibration {
            "calibration not built".to_string()
        } else {
            match snap.calibration_of(sys.id) {
                None => "no calibration yet".into(),
                Some(c) if c.state == CalibrationState::Uncalibrated => "uncalibrated".into(),
                Some(c) => {
                    let d = c.covariance.diagonal();
                    format!(
                        "{} (σ {:.1} mm, {:.2}°)",
                        c.state.name(),
                        d.rows(0, 3).max().max(0.0).sqrt() * 1e3,
                        d.rows(3, 3).max().max(0.0).sqrt().to_degrees()
                    )
                }
            }
        };
        let links = if snap.stages.identification {
            let n = snap.links.iter().filter(|l| l.linked_device().is_some()).count();
            format!("{n} linked")
        } else {
            "links not built".into()
        };
        let lat = match (snap.stages.latency, snap.latency_of(sys.id)) {
            (false, _) => "latency not built".into(),
            (true, None) => "latency ?".into(),
            (true, Some(l)) => format!("latency {:.1} ms", l.latency.as_millis_f64()),
        };
        parts.push(format!("{}: {cal}, {links}, {lat}", sys.name));
    }
    parts.push(format!("samples in {}", snap.stats.accepted));
    parts.join(" | ")
}

/// The live chain; with `app`, the runtime's devices come from the OpenXR app through the layer
/// instead of this process's own consumer.
fn live(
    scenario: &Scenario,
    args: &Args,
    app: Option<super::demo_openxr::OpenXrApp>,
) -> Result<(), String> {
    let seed = args.seed.unwrap_or(scenario.seed);
    let sim = Arc::new(Simulation::new(scenario, seed).map_err(|e| e.to_string())?);
    let samples = sim.generate();
    let dir = match &app {
        Some(a) => a.hub_dir(),
        None => xrfusion_ipc::transport::runtime_dir()
            .map_err(|e| format!("runtime directory: {e}"))?
            .join(format!("demo-{}", std::process::id())),
    };
    let runtime = if app.is_some() { super::demo_openxr::RUNTIME_NAME } else { "demo" };
    let hub = Hub::start(HubConfig::for_simulation(&sim, dir.clone(), Some(runtime)))?;
    let addrs: Vec<_> = hub.source_addrs().into_iter().map(|(_, a)| a).collect();
    for (s, a) in sim.systems.iter().zip(&addrs) {
        eprintln!("xrfusion demo: hub up; system {:?} plays as VMC packets to udp {a}", s.name);
    }
    let consumer = match &app {
        Some(_) => None,
        None => Some(ipc_consumer(&dir)?),
    };
    match &app {
        None => eprintln!(
            "xrfusion demo: runtime devices registered over the IPC as a consumer; playing in real time{}",
            if args.speed != 1.0 { format!(" ×{}", args.speed) } else { String::new() }
        ),
        Some(_) => eprintln!(
            "xrfusion demo: runtime devices come from the mock OpenXR runtime through the xrfusion layer inside the probe app"
        ),
    }

    let speed = args.speed;
    // The app needs a moment to start (loader, layer, runtime); scenario time 0 comes after it
    // for every party (the mock runtime is told the same epoch).
    let lead_ns = if app.is_some() { 1_500_000_000 } else { 200_000_000 };
    let t0 = xrfusion_ipc::host_now_ns() + lead_ns;
    let app_run = match app {
        Some(a) => Some(a.start(t0, sim.duration_s)?),
        None => None,
    };
    // Scenario time s ↦ host time t0 + s/speed. Under --speed the hub sees a faster world, so
    // the evaluator maps back with the same factor.
    let to_host = move |ns: i64| t0 + (ns as f64 / speed) as i64;
    let latest: Arc<Mutex<Vec<Option<SimSample>>>> =
        Arc::new(Mutex::new(vec![None; sim.streams.len()]));
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let player = {
        let sim = sim.clone();
        let latest = latest.clone();
        let done = done.clone();
        let sock = UdpSocket::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
        std::thread::spawn(move || -> (u64, u64, u64) {
            let (mut sent, mut pushed, mut failed) = (0u64, 0u64, 0u64);
            let mut i = 0;
            while i < samples.len() {
                let arrival = samples[i].sample.arrival.nanos();
                sleep_until(to_host(arrival));
                let mut batch = Vec::new();
                while i < samples.len() && samples[i].sample.arrival.nanos() == arrival {
                    let s = &samples[i];
                    let name = &sim.streams[s.sample.stream.0 as usize];
                    let pose = s.sample.value.as_pose();
                    match name.origin {
                        StreamOrigin::External { system } => {
                            match sock.send_to(
                                &vmc_device_datagram(&name.name, &pose),
                                addrs[system.0 as usize],
                            ) {
                                Ok(_) => sent += 1,
                                Err(_) => failed += 1,
                            }
                        }
                        StreamOrigin::Runtime { .. } if consumer.is_none() => {}
                        StreamOrigin::Runtime { role } => {
                            let t = pose.translation.vector;
                            let q = pose.rotation.coords;
                            batch.push(DevicePose {
                                device: name.name.clone(),
                                role: role_of(role),
                                time_ns: to_host(s.sample.time().nanos()),
                                position: [t.x, t.y, t.z],
                                orientation: [q.x, q.y, q.z, q.w],
                            });
                        }
                    }
                    if let Ok(mut l) = latest.lock() {
                        l[s.sample.stream.0 as usize] = Some(*s);
                    }
                    i += 1;
                }
                if let (false, Some(consumer)) = (batch.is_empty(), &consumer) {
                    let n = batch.len() as u64;
                    if consumer.push(batch) {
                        pushed += n;
                    } else {
                        failed += n;
                    }
                }
            }
            done.store(true, std::sync::atomic::Ordering::Release);
            // Let the last packets land before the consumer goes.
            std::thread::sleep(Duration::from_millis(100));
            drop(consumer);
            (sent, pushed, failed)
        })
    };

    // Score the hub's live snapshots against the truth at each runtime frame, like `simulate`.
    let mut evaluator = Evaluator::new(sim.eval_setup());
    let frame = EDuration::from_secs_f64(1.0 / sim.runtime_rate_hz).nanos();
    let frames = (sim.duration_s * sim.runtime_rate_hz).floor() as i64;
    let mut last_seen = Timestamp(i64::MIN);
    let mut next_progress = 0.0;
    let mut settled: Vec<Option<f64>> = vec![None; sim.systems.len()];
    let mut step_lag_ms = Vec::new();
    for k in 0..=frames {
        let tick = k * frame;
        sleep_until(to_host(tick) + 2_000_000);
        let snap = hub.snapshot();
        if snap.time == last_seen {
            continue;
        }
        last_seen = snap.time;
        let s = shifted(&snap, t0);
        // Snapshot time back to scenario time.
        let scen_ns = ((s.time.nanos()) as f64 * speed) as i64;
        let mut s = s;
        s.time = Timestamp(scen_ns);
        step_lag_ms.push((to_host(tick) + 2_000_000 - snap.time.nanos()) as f64 / 1e6);
        let truth = {
            let l = latest.lock().map(|l| l.clone()).unwrap_or_default();
            sim.truth_at(s.time, &l)
        };
        evaluator.observe(&s, &truth);
        let t_s = tick as f64 / 1e9;
        for (i, sys) in sim.systems.iter().enumerate() {
            if settled[i].is_none()
                && s.calibration_of(sys.id).is_some_and(|c| c.state == CalibrationState::Calibrated)
            {
                settled[i] = Some(t_s);
                eprintln!("xrfusion demo: t={t_s:.1} s: {} is calibrated", sys.name);
            }
        }
        if t_s >= next_progress {
            next_progress += 1.0;
            if !args.json {
                eprintln!("  {}", progress(t_s, &s, &sim));
            }
        }
    }
    let (sent, pushed, failed) =
        player.join().map_err(|_| "the demo's player thread failed".to_string())?;
    let app_seen = app_run.map(|r| r.finish());
    let status = hub.status();
    hub.shutdown();
    if app_seen.is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
    step_lag_ms.sort_by(f64::total_cmp);
    let report = evaluator.finish(TimingReport {
        engine_us_per_frame_mean: None,
        engine_us_per_frame_p99: None,
        wall_s: Some(sim.duration_s / speed),
    });
    let src_stats: Vec<String> = status["sources"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|s| {
            format!(
                "{}: {} packets, {} malformed, {} dropped",
                s["name"].as_str().unwrap_or(""),
                s["packets"],
                s["malformed"],
                s["dropped"]
            )
        })
        .collect();
    if args.json {
        let mut v: serde_json::Value =
            serde_json::from_str(&report.to_json()).map_err(|e| e.to_string())?;
        v["live"] = serde_json::json!({
            "udp_packets_sent": sent, "native_poses_pushed": pushed, "send_failures": failed,
            "hub": status,
        });
        if let Some(seen) = &app_seen {
            v["openxr_app"] = seen.json();
        }
        println!("{}", serde_json::to_string_pretty(&v).map_err(|e| e.to_string())?);
    } else {
        println!("{}", report.to_text());
        println!(
            "live chain: {sent} UDP packets sent, {pushed} native poses pushed over the IPC, {failed} failed; hub {}",
            src_stats.join("; ")
        );
        if let Some(p) = xrfusion_engine::eval::percentile_sorted(&step_lag_ms, 0.5) {
            println!("snapshot age when read: p50 {p:.2} ms");
        }
        if let Some(seen) = &app_seen {
            println!("{}", seen.text());
        }
    }
    match app_seen {
        Some(seen) => seen.verdict(),
        None => Ok(()),
    }
}

/// This process as the runtime's consumer (the `--ipc-only` chain).
fn ipc_consumer(dir: &std::path::Path) -> Result<xrfusion_ipc::Consumer, String> {
    let mut ccfg =
        ConsumerConfig::new(ConsumerKind::Tool, "demo", "xrfusion demo (runtime devices)");
    ccfg.dir = Some(dir.to_path_buf());
    ccfg.queue = 1024;
    let consumer = xrfusion_ipc::Consumer::start(ccfg);
    let t = std::time::Instant::now();
    while !consumer.is_connected() {
        if t.elapsed() > Duration::from_secs(3) {
            return Err(format!(
                "the demo's consumer could not register with the hub: {:?}",
                consumer.state()
            ));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(consumer)
}
