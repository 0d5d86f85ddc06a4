//! `xrfusion-probe`: a headless OpenXR client that measures the hand and body joints a runtime
//! (plus whatever API layers the loader puts in front of it) reports, against the scenario's
//! ground truth.
//!
//! ```text
//! xrfusion-probe [--loader static|PATH] [--duration SECONDS] [--out FILE]
//!                [--epoch-ns NS] [--provoke-validation-error]
//! ```
//!
//! - `--loader static` (default): the current Khronos loader built into the binary (`openxr`
//!   feature `static`); `--loader PATH`: a loader library opened at run time, e.g. Debian's
//!   `/usr/lib/x86_64-linux-gnu/libopenxr_loader.so.1`.
//! - Enables `XR_MND_headless` (required) and, when offered, `XR_EXT_hand_tracking`,
//!   `XR_FB_body_tracking`, `XR_META_body_tracking_full_body`, `XR_HTC_body_tracking`,
//!   `XR_BD_body_tracking`; creates a tracker per joint set; runs the frame loop for `--duration`
//!   (default 3 s); every frame locates every set in STAGE space at the predicted display time
//!   and compares the joints that have POSITION_VALID with the truth.
//! - The truth: the scenario named by the same variables as the mock runtime
//!   (`XRFUSION_MOCK_SCENARIO`, `XRFUSION_MOCK_SEED`, `XRFUSION_MOCK_EPOCH_NS`; without an
//!   epoch, the probe's own `xrCreateInstance` time; `--epoch-ns` overrides it for the probe
//!   only), mapped to each joint set by
//!   `xrfusion_engine::skeleton::joint_sets` exactly as the layer maps the fused skeleton; hands
//!   are the hand segment plus the engine's relaxed hand. The set `head` is the runtime's VIEW
//!   space against the scenario's head device.
//! - Output (JSON, stdout or `--out`): extensions offered and enabled, per-set first-active time
//!   (seconds after the first frame, and in scenario time), per-set mean/p95/max position error
//!   in mm of active joints, frames, session states, errors returned per function. Per pair of
//!   body sets, `agreement_mm`: the mean distance between their joints that map the same point
//!   of the skeleton (same `joint_sets` source), over the frames both were active, joints with
//!   POSITION_VALID: near 0 when both answer from the same fused skeleton.
//! - `--provoke-validation-error` makes one deliberately invalid `xrLocateSpace` call (a wrong
//!   output struct type) so a test can check that the core validation layer reports it.
//!
//! Exit status: 0 when the run completed (whatever the errors), 1 on a fatal error (message on
//! stderr and in the JSON's `fatal`).

mod ffi;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use openxr as xr;
use serde::Serialize;
use xrfusion_engine::skeleton::joint_sets::{locate_body, locate_hand, JointSet};
use xrfusion_engine::skeleton::Side;
use xrfusion_engine::stream::DeviceRole;
use xrfusion_mock_runtime::config::Config;
use xrfusion_mock_runtime::result_name;
use xrfusion_mock_runtime::truth::{load_scenario, Truth};

use ffi::{BodyKind, BodyTracker};

#[derive(Debug)]
struct Args {
    loader: Option<PathBuf>,
    duration_s: f64,
    out: Option<PathBuf>,
    provoke: bool,
    epoch_ns: Option<i64>,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args { loader: None, duration_s: 3.0, out: None, provoke: false, epoch_ns: None };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{k} needs a value"));
        match k.as_str() {
            "--loader" => {
                let v = val()?;
                a.loader = if v == "static" { None } else { Some(PathBuf::from(v)) };
            }
            "--duration" => {
                let v = val()?;
                a.duration_s = v.parse().map_err(|_| format!("--duration {v}: not a number"))?;
            }
            "--out" => a.out = Some(PathBuf::from(val()?)),
            "--epoch-ns" => {
                let v = val()?;
                a.epoch_ns = Some(v.parse().map_err(|_| format!("--epoch-ns {v}: not a number"))?);
            }
            "--provoke-validation-error" => a.provoke = true,
            "-h" | "--help" => {
                println!("xrfusion-probe [--loader static|PATH] [--duration SECONDS] [--out FILE] [--epoch-ns NS] [--provoke-validation-error]");
                std::process::exit(0);
            }
            _ => return Err(format!("unknown argument {k}")),
        }
    }
    Ok(a)
}

/// One joint set's measurements.
#[derive(Debug, Default, Serialize)]
struct SetReport {
    joint_count: usize,
    created: bool,
    frames_located: u64,
    frames_active: u64,
    /// Seconds from the first frame's display time to the first active one.
    first_active_s: Option<f64>,
    /// The same instant in scenario seconds.
    first_active_scenario_s: Option<f64>,
    joints_compared: u64,
    mean_mm: Option<f64>,
    p95_mm: Option<f64>,
    max_mm: Option<f64>,
    /// Per other body set: the mean distance (mm) of the joints both sets map from the same
    /// skeleton point, over the frames both were active.
    agreement_mm: BTreeMap<String, f64>,
    #[serde(skip)]
    errors_mm: Vec<f64>,
    /// Per other body set: (sum of distances in mm, count), for `agreement_mm`.
    #[serde(skip)]
    agreement_sums: BTreeMap<String, (f64, u64)>,
}

impl SetReport {
    fn finish(&mut self) {
        let e = &mut self.errors_mm;
        if e.is_empty() {
            return;
        }
        e.sort_by(f64::total_cmp);
        self.joints_compared = e.len() as u64;
        self.mean_mm = Some(e.iter().sum::<f64>() / e.len() as f64);
        self.p95_mm = Some(e[((e.len() as f64 * 0.95).ceil() as usize).clamp(1, e.len()) - 1]);
        self.max_mm = e.last().copied();
        self.agreement_mm = self
            .agreement_sums
            .iter()
            .filter(|(_, (_, n))| *n > 0)
            .map(|(k, (sum, n))| (k.clone(), sum / *n as f64))
            .collect();
    }
}

#[derive(Debug, Default, Serialize)]
struct ProbeReport {
    loader: String,
    runtime_name: String,
    /// Whether the loader let an app ask for OpenXR 1.1 (the built-in 1.1 loader does, 1.0.20 not).
    loader_accepts_api_1_1: bool,
    extensions_offered: Vec<String>,
    extensions_enabled: Vec<String>,
    frames: u64,
    duration_s: f64,
    epoch_ns: i64,
    epoch_from_env: bool,
    session_states: Vec<String>,
    sets: BTreeMap<String, SetReport>,
    errors: BTreeMap<String, BTreeMap<String, u64>>,
    errors_total: u64,
    provoked_result: Option<String>,
    fatal: Option<String>,
}

impl ProbeReport {
    fn check<T>(&mut self, f: &str, r: xr::Result<T>) -> Option<T> {
        match r {
            Ok(v) => Some(v),
            Err(e) => {
                *self.errors.entry(f.into()).or_default().entry(result_name(e)).or_default() += 1;
                self.errors_total += 1;
                None
            }
        }
    }
}

fn names(set: &xr::ExtensionSet) -> Vec<String> {
    let mut v: Vec<String> = set
        .names()
        .iter()
        .map(|n| String::from_utf8_lossy(n.strip_suffix(b"\0").unwrap_or(n)).into_owned())
        .collect();
    v.sort();
    v
}

fn position_error_mm(pose: &xr::Posef, truth: &Vector3<f64>) -> f64 {
    let p = Vector3::new(pose.position.x as f64, pose.position.y as f64, pose.position.z as f64);
    (p - truth).norm() * 1e3
}

const POSITION_VALID: u64 = 1 << 1;

fn run(args: &Args, rep: &mut ProbeReport) -> Result<(), String> {
    let entry = match &args.loader {
        None => {
            rep.loader = "static".into();
            ffi::static_entry()
        }
        Some(p) => {
            rep.loader = p.display().to_string();
            ffi::load_entry(p)?
        }
    };
    let offered = entry
        .enumerate_extensions()
        .map_err(|e| format!("xrEnumerateInstanceExtensionProperties: {e}"))?;
    rep.extensions_offered = names(&offered);
    if !offered.mnd_headless {
        return Err("the runtime does not offer XR_MND_headless".into());
    }
    let mut want = xr::ExtensionSet::default();
    want.mnd_headless = true;
    want.ext_hand_tracking = offered.ext_hand_tracking;
    want.fb_body_tracking = offered.fb_body_tracking;
    want.meta_body_tracking_full_body =
        offered.meta_body_tracking_full_body && offered.fb_body_tracking;
    want.htc_body_tracking = offered.htc_body_tracking;
    want.bd_body_tracking = offered.bd_body_tracking;
    rep.extensions_enabled = names(&want);
    let app = xr::ApplicationInfo {
        application_name: "xrfusion-probe",
        application_version: 1,
        engine_name: "xrfusion",
        engine_version: 1,
        api_version: xr::Version::new(1, 0, 0),
    };
    // Which loader is this? Loaders before 1.1 (Debian's 1.0.20) refuse apps asking for 1.1.
    let app11 = xr::ApplicationInfo { api_version: xr::Version::new(1, 1, 0), ..app };
    rep.loader_accepts_api_1_1 = match entry.create_instance(&app11, &want, &[]) {
        Ok(i) => {
            drop(i);
            true
        }
        Err(_) => false,
    };
    let instance =
        entry.create_instance(&app, &want, &[]).map_err(|e| format!("xrCreateInstance: {e}"))?;
    let created_ns = xrfusion_ipc::host_now_ns();
    if let Some(p) = rep.check("xrGetInstanceProperties", instance.properties()) {
        rep.runtime_name = p.runtime_name;
    }

    let cfg = Config::from_env()?;
    rep.epoch_from_env = cfg.epoch_ns.is_some();
    rep.epoch_ns = args.epoch_ns.or(cfg.epoch_ns).unwrap_or(created_ns);
    let truth = Truth::new(&load_scenario(cfg.scenario.as_deref())?, cfg.seed, rep.epoch_ns)?
        .with_finger_curl(cfg.finger_curl);

    let system = instance
        .system(xr::FormFactor::HEAD_MOUNTED_DISPLAY)
        .map_err(|e| format!("xrGetSystem: {e}"))?;
    let (session, mut waiter, mut stream) =
        ffi::headless_session(&instance, system).map_err(|e| format!("xrCreateSession: {e}"))?;
    let stage = session
        .create_reference_space(xr::ReferenceSpaceType::STAGE, xr::Posef::IDENTITY)
        .map_err(|e| format!("xrCreateReferenceSpace: {e}"))?;

    // The head (VIEW in STAGE): the runtime's own pose, compared with the truth too, so a layer
    // that disturbs native poses shows up.
    let view = session
        .create_reference_space(xr::ReferenceSpaceType::VIEW, xr::Posef::IDENTITY)
        .map_err(|e| format!("xrCreateReferenceSpace: {e}"))?;
    let has_head = truth.has_device(DeviceRole::Head);
    if has_head {
        let set = rep.sets.entry("head".into()).or_default();
        set.joint_count = 1;
        set.created = true;
    }

    // Trackers.
    let mut hands = Vec::new();
    if want.ext_hand_tracking {
        for (name, hand, side) in [
            ("hand_left", xr::Hand::LEFT, Side::Left),
            ("hand_right", xr::Hand::RIGHT, Side::Right),
        ] {
            let set = rep.sets.entry(name.into()).or_default();
            set.joint_count = 26;
            let t = session.create_hand_tracker(hand);
            set.created = t.is_ok();
            if let Some(t) = rep.check("xrCreateHandTrackerEXT", t) {
                hands.push((name, side, t));
            }
        }
    }
    let mut bodies = Vec::new();
    for (on, name, kind, set) in [
        (want.fb_body_tracking, "fb_body", BodyKind::Fb, JointSet::FbBody),
        (
            want.meta_body_tracking_full_body,
            "meta_full_body",
            BodyKind::Meta,
            JointSet::MetaFullBody,
        ),
        (want.htc_body_tracking, "htc_body", BodyKind::Htc, JointSet::HtcBody),
        (want.bd_body_tracking, "bd_body", BodyKind::Bd, JointSet::BdBody),
    ] {
        if !on {
            continue;
        }
        let r = rep.sets.entry(name.into()).or_default();
        r.joint_count = kind.joint_count();
        let fn_name = match kind {
            BodyKind::Fb | BodyKind::Meta => "xrCreateBodyTrackerFB",
            BodyKind::Htc => "xrCreateBodyTrackerHTC",
            BodyKind::Bd => "xrCreateBodyTrackerBD",
        };
        let t = BodyTracker::create(&session, &instance, kind);
        r.created = t.is_ok();
        if let Some(t) = rep.check(fn_name, t) {
            bodies.push((name, kind, set, t));
        }
    }

    let mut buf = xr::EventDataBuffer::new();
    let mut running = false;
    let mut first_display: Option<i64> = None;
    let mut loop_start: Option<Instant> = None;
    let mut exit_requested = false;
    let deadline = Instant::now() + Duration::from_secs_f64(args.duration_s + 10.0);
    let mut body_out = Vec::new();
    // Per ordered pair of body sets (a, b): the (index in a, index in b) of the joints both map
    // from the same skeleton point.
    type SharedJoints = (usize, usize, Vec<(usize, usize)>);
    let shared: Vec<SharedJoints> = (0..bodies.len())
        .flat_map(|a| (0..bodies.len()).filter(move |b| *b != a).map(move |b| (a, b)))
        .map(|(a, b)| {
            let (ja, jb) = (bodies[a].2.joints(), bodies[b].2.joints());
            let pairs = (0..ja.len())
                .filter_map(|i| jb.iter().position(|d| d.source == ja[i].source).map(|k| (i, k)))
                .collect();
            (a, b, pairs)
        })
        .collect();
    let mut located: Vec<Option<Vec<(u64, xr::Posef)>>> = vec![None; bodies.len()];
    'main: loop {
        if Instant::now() > deadline {
            return Err("the session never reached EXITING".into());
        }
        while let Some(ev) = rep.check("xrPollEvent", instance.poll_event(&mut buf)).flatten() {
            if let xr::Event::SessionStateChanged(e) = ev {
                let st = e.state();
                rep.session_states.push(format!("{st:?}"));
                match st {
                    xr::SessionState::READY => {
                        rep.check(
                            "xrBeginSession",
                            session.begin(xr::ViewConfigurationType::PRIMARY_STEREO),
                        );
                        running = true;
                    }
                    xr::SessionState::STOPPING => {
                        rep.check("xrEndSession", session.end());
                        running = false;
                    }
                    xr::SessionState::EXITING | xr::SessionState::LOSS_PENDING => break 'main,
                    _ => {}
                }
            }
        }
        if !running {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        if loop_start.is_some_and(|s| s.elapsed().as_secs_f64() >= args.duration_s)
            && !exit_requested
        {
            exit_requested = true;
            rep.check("xrRequestExitSession", session.request_exit());
            continue;
        }
        let Some(fs) = rep.check("xrWaitFrame", waiter.wait()) else { continue };
        if rep.check("xrBeginFrame", stream.begin()).is_none() {
            continue;
        }
        let t = fs.predicted_display_time;
        let t_ns = t.as_nanos();
        loop_start.get_or_insert_with(Instant::now);
        let first = *first_display.get_or_insert(t_ns);
        let since = (t_ns - first) as f64 * 1e-9;
        if args.provoke && rep.provoked_result.is_none() {
            rep.provoked_result =
                Some(result_name(ffi::provoke_validation_error(&instance, &stage, t)));
        }
        let sk = truth.skeleton(t_ns);
        if has_head {
            if let Some(loc) = rep.check("xrLocateSpace", view.locate(&stage, t)) {
                let set = rep.sets.get_mut("head").expect("set");
                set.frames_located += 1;
                if loc.location_flags.contains(xr::SpaceLocationFlags::POSITION_VALID) {
                    set.frames_active += 1;
                    if set.first_active_s.is_none() {
                        set.first_active_s = Some(since);
                        set.first_active_scenario_s = Some(truth.scenario_s(t_ns));
                    }
                    if let Some(want) = truth.device_pose(DeviceRole::Head, t_ns) {
                        set.errors_mm.push(position_error_mm(&loc.pose, &want.translation.vector));
                    }
                }
            }
        }
        for (name, side, tracker) in &hands {
            let r = stage.locate_hand_joints(tracker, t);
            let Some(loc) = rep.check("xrLocateHandJointsEXT", r) else { continue };
            let set = rep.sets.get_mut(*name).expect("set");
            set.frames_located += 1;
            let Some(joints) = loc else { continue };
            set.frames_active += 1;
            if set.first_active_s.is_none() {
                set.first_active_s = Some(since);
                set.first_active_scenario_s = Some(truth.scenario_s(t_ns));
            }
            let (_, want) = locate_hand(Some(&sk), *side);
            for (j, w) in joints.iter().zip(want.iter()) {
                if j.location_flags.into_raw() & POSITION_VALID != 0 {
                    set.errors_mm.push(position_error_mm(&j.pose, &w.pose.translation.vector));
                }
            }
        }
        for (b, (name, kind, jset, tracker)) in bodies.iter().enumerate() {
            located[b] = None;
            let fn_name = match kind {
                BodyKind::Fb | BodyKind::Meta => "xrLocateBodyJointsFB",
                BodyKind::Htc => "xrLocateBodyJointsHTC",
                BodyKind::Bd => "xrLocateBodyJointsBD",
            };
            let r = tracker.locate(&instance, &stage, t);
            let Some((active, joints)) = rep.check(fn_name, r) else { continue };
            let set = rep.sets.get_mut(*name).expect("set");
            set.frames_located += 1;
            if !active {
                continue;
            }
            set.frames_active += 1;
            if set.first_active_s.is_none() {
                set.first_active_s = Some(since);
                set.first_active_scenario_s = Some(truth.scenario_s(t_ns));
            }
            locate_body(Some(&sk), *jset, &mut body_out);
            for ((flags, pose), w) in joints.iter().zip(body_out.iter()) {
                if flags & POSITION_VALID != 0 {
                    set.errors_mm.push(position_error_mm(pose, &w.pose.translation.vector));
                }
            }
            located[b] = Some(joints);
        }
        for (a, b, pairs) in &shared {
            let (Some(ja), Some(jb)) = (&located[*a], &located[*b]) else { continue };
            let (mut sum, mut n) = (0.0, 0);
            for &(i, k) in pairs {
                let ((fa, pa), (fb, pb)) = (ja[i], jb[k]);
                if fa & fb & POSITION_VALID != 0 {
                    let p = &pb.position;
                    let want = Vector3::new(p.x as f64, p.y as f64, p.z as f64);
                    sum += position_error_mm(&pa, &want);
                    n += 1;
                }
            }
            let set = rep.sets.get_mut(bodies[*a].0).expect("set");
            let e = set.agreement_sums.entry(bodies[*b].0.to_string()).or_default();
            (e.0, e.1) = (e.0 + sum, e.1 + n);
        }
        if rep.check("xrEndFrame", stream.end(t, xr::EnvironmentBlendMode::OPAQUE, &[])).is_some() {
            rep.frames += 1;
        }
    }
    rep.duration_s = loop_start.map_or(0.0, |s| s.elapsed().as_secs_f64());
    for (_, _, _, t) in bodies {
        let r = t.destroy(&instance);
        rep.check("xrDestroyBodyTracker", r);
    }
    drop(hands);
    drop(view);
    drop(stage);
    drop(stream);
    drop(waiter);
    drop(session);
    drop(instance);
    for s in rep.sets.values_mut() {
        s.finish();
    }
    Ok(())
}

fn main() {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("xrfusion-probe: {e}");
            std::process::exit(2);
        }
    };
    let mut rep = ProbeReport::default();
    let result = run(&args, &mut rep);
    if let Err(e) = &result {
        eprintln!("xrfusion-probe: {e}");
        rep.fatal = Some(e.clone());
    }
    let json =
        serde_json::to_string_pretty(&rep).unwrap_or_else(|e| format!("{{\"fatal\": \"{e}\"}}"));
    match &args.out {
        Some(p) => {
            if let Err(e) = std::fs::write(p, &json) {
                eprintln!("xrfusion-probe: {}: {e}", p.display());
                std::process::exit(1);
            }
        }
        None => println!("{json}"),
    }
    std::process::exit(if result.is_ok() { 0 } else { 1 });
}
