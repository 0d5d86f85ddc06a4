//! The OpenXR part of `xrfusion demo`: a real OpenXR app, our layer and the mock runtime.
//!
//! The app is the headless probe (`xrfusion-probe`, through the Khronos loader built into it);
//! the runtime is the mock OpenXR runtime, moving the head and controllers as the scenario's
//! truth in real time from the same epoch as the demo's UDP player; our implicit layer sits
//! between them, installed into the harness's hermetic environment (temporary HOME and XDG
//! directories, so nothing of the user's OpenXR setup is touched or used) and pointed at the
//! demo's hub with `XRFUSION_HUB_DIR`. The layer pushes the runtime's head and grip poses to
//! the hub and answers the app's hand and body joint queries from the fused snapshot; the probe
//! scores what it got against the truth and the demo prints that.
//!
//! Missing pieces (the layer, the mock runtime, the probe) are built on first use with cargo
//! into the demo's own target directory; without cargo or the Debian OpenXR packages
//! [`prepare`] fails with the reason and the demo falls back to its IPC-only chain.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::Duration;

use serde_json::{json, Value};
use xrfusion_harness::{built_artifact, probe_binary, RunOutput, XrEnv};

/// The runtime name the layer reports for the mock runtime (the hub keys native streams by it).
pub const RUNTIME_NAME: &str = xrfusion_mock_runtime::runtime::RUNTIME_NAME;

/// The hand and body sets the probe reports, in print order.
const SETS: [&str; 6] =
    ["hand_left", "hand_right", "fb_body", "meta_full_body", "htc_body", "bd_body"];

/// A prepared app: environment, layer installed, not started.
#[derive(Debug)]
pub struct OpenXrApp {
    env: XrEnv,
    probe: PathBuf,
}

/// The app running in the background.
#[derive(Debug)]
pub struct AppRun {
    thread: JoinHandle<(XrEnv, RunOutput)>,
}

/// What the app saw, after it exited.
#[derive(Debug)]
pub struct AppSeen {
    out: Option<RunOutput>,
    probe: Option<Value>,
    error: Option<String>,
    _env: Option<XrEnv>,
}

/// A harness call that reports failure by panicking, as a `Result`.
fn guarded<T>(what: &str, f: impl FnOnce() -> T) -> Result<T, String> {
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let r = catch_unwind(AssertUnwindSafe(f));
    std::panic::set_hook(hook);
    r.map_err(|p| {
        let msg = p
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "unknown failure".into());
        format!("{what}: {}", msg.lines().next().unwrap_or(""))
    })
}

/// Builds the environment: mock runtime manifest, the layer's implicit manifest, the hub's
/// directory, the scenario for the runtime.
pub fn prepare(scenario: Option<&Path>, seed: u64) -> Result<OpenXrApp, String> {
    if !Path::new(xrfusion_harness::DEBIAN_LOADER).exists() {
        eprintln!("xrfusion demo: note: Debian's OpenXR loader is not installed; the probe uses its built-in one");
    }
    eprintln!("xrfusion demo: preparing the OpenXR chain (brings the layer, the mock runtime and the probe app up to date with cargo)");
    // Up to date first (a no-op when fresh): a stale library beside this binary would be a
    // silent lie. Without cargo, whatever was built is used.
    for package in ["xrfusion-layer", "xrfusion-mock-runtime", "xrfusion-harness"] {
        if let Err(e) = xrfusion_harness::cargo_build(package) {
            eprintln!(
                "xrfusion demo: note: could not rebuild {package}: {}",
                e.lines().next().unwrap_or("")
            );
        }
    }
    let layer =
        guarded("the xrfusion layer", || built_artifact("xrfusion-layer", "libxrfusion_layer.so"))?;
    let probe = guarded("the probe app", probe_binary)?;
    let mut env = guarded("the OpenXR environment", XrEnv::new)?;
    let data_home = PathBuf::from(&env.vars()["XDG_DATA_HOME"]);
    let lib_dir = layer.parent().ok_or("the layer library has no directory")?;
    super::install_openxr::install_to(
        &data_home.join(super::install_openxr::RELATIVE_DIR),
        lib_dir,
    )?;
    let hub_dir = env.dir().join("hub");
    xrfusion_ipc::transport::ensure_private_dir(&hub_dir)
        .map_err(|e| format!("hub directory {}: {e}", hub_dir.display()))?;
    env.set("XRFUSION_HUB_DIR", hub_dir.to_string_lossy());
    if let Some(p) = scenario {
        let p = p.canonicalize().map_err(|e| format!("{}: {e}", p.display()))?;
        env.set("XRFUSION_MOCK_SCENARIO", p.to_string_lossy());
    }
    env.set("XRFUSION_MOCK_SEED", seed.to_string());
    Ok(OpenXrApp { env, probe })
}

impl OpenXrApp {
    /// Where the demo's hub must serve consumers so the layer finds it.
    pub fn hub_dir(&self) -> PathBuf {
        PathBuf::from(&self.env.vars()["XRFUSION_HUB_DIR"])
    }

    /// Starts the app; scenario time 0 is host time `epoch_ns`, and it runs until the
    /// scenario's end.
    pub fn start(mut self, epoch_ns: i64, duration_s: f64) -> Result<AppRun, String> {
        self.env.set("XRFUSION_MOCK_EPOCH_NS", epoch_ns.to_string());
        let lead_s = ((epoch_ns - xrfusion_ipc::host_now_ns()) as f64 / 1e9).max(0.0);
        let out = self.env.dir().join("probe.json");
        let mut cmd = self.env.command(&self.probe);
        cmd.args(["--loader", "static", "--duration", &format!("{:.3}", duration_s + lead_s)])
            .arg("--out")
            .arg(&out);
        let timeout = Duration::from_secs_f64(duration_s + lead_s + 60.0);
        let env = self.env;
        let thread = std::thread::Builder::new()
            .name("openxr-app".into())
            .spawn(move || {
                let out = env.run(cmd, timeout);
                (env, out)
            })
            .map_err(|e| format!("cannot start the app thread: {e}"))?;
        eprintln!("xrfusion demo: OpenXR app started (xrfusion-probe → Khronos loader → xrfusion layer → mock runtime)");
        Ok(AppRun { thread })
    }
}

impl AppRun {
    /// Waits for the app and reads its report.
    pub fn finish(self) -> AppSeen {
        match self.thread.join() {
            Err(_) => AppSeen {
                out: None,
                probe: None,
                error: Some("the app's runner failed".into()),
                _env: None,
            },
            Ok((env, out)) => {
                let path = env.dir().join("probe.json");
                let probe = std::fs::read_to_string(&path)
                    .ok()
                    .and_then(|t| serde_json::from_str::<Value>(&t).ok());
                let error = if out.timed_out {
                    Some("the app did not finish in time".into())
                } else if !out.status.success() {
                    Some(format!("the app exited with {}", out.status))
                } else if probe.is_none() {
                    Some(format!("the app wrote no report ({})", path.display()))
                } else {
                    probe
                        .as_ref()
                        .and_then(|p| p["fatal"].as_str().map(|f| format!("the app failed: {f}")))
                };
                AppSeen { out: Some(out), probe, error, _env: Some(env) }
            }
        }
    }
}

impl AppSeen {
    /// The probe's report, plus how the run went.
    pub fn json(&self) -> Value {
        json!({
            "error": self.error,
            "probe": self.probe,
            "layer_log": self.layer_log(),
        })
    }

    /// The layer's own log lines (`[xrfusion layer] ...`) from the app's stderr.
    fn layer_log(&self) -> Vec<String> {
        self.out
            .iter()
            .flat_map(|o| o.stderr.lines())
            .filter(|l| l.contains("[xrfusion layer]"))
            .map(String::from)
            .collect()
    }

    /// A few lines for a person.
    pub fn text(&self) -> String {
        let mut s = String::from(
            "\nWhat the OpenXR app saw (xrfusion-probe → Khronos loader → xrfusion layer → mock runtime):\n",
        );
        if let Some(e) = &self.error {
            s += &format!("  FAILED: {e}\n");
            let err = self.out.as_ref().map_or("", |o| o.stderr.as_str());
            let lines: Vec<&str> = err.lines().collect();
            for l in &lines[lines.len().saturating_sub(15)..] {
                s += &format!("  | {l}\n");
            }
        }
        for l in self.layer_log() {
            s += &format!("  {l}\n");
        }
        let Some(p) = &self.probe else { return s };
        let offered: Vec<&str> = p["extensions_offered"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
            .filter(|e| e.contains("hand_tracking") || e.contains("body_tracking"))
            .collect();
        s += &format!(
            "  {} frames; hand/body extensions offered: {}\n",
            p["frames"],
            if offered.is_empty() { "none".into() } else { offered.join(", ") }
        );
        let num = |v: &Value, k: &str| v[k].as_f64();
        if let Some(h) = p.get("head") {
            if let Some(m) = num(h, "mean_mm") {
                s += &format!("  head (runtime's own pose): mean {m:.2} mm from the truth\n");
            }
        }
        for name in SETS {
            let v = &p["sets"][name];
            if v.is_null() {
                continue;
            }
            let first = num(v, "first_active_scenario_s")
                .map_or("never active".into(), |t| format!("active from t={t:.1} s"));
            let err = match (num(v, "mean_mm"), num(v, "p95_mm")) {
                (Some(m), Some(p95)) => format!("mean {m:.1} mm, p95 {p95:.1} mm from the truth"),
                _ => "no error measured".into(),
            };
            s += &format!(
                "  {name:<15} {first}, {} of {} frames active; {err}\n",
                v["frames_active"], v["frames_located"]
            );
        }
        s
    }

    /// The demo fails when the app failed.
    pub fn verdict(&self) -> Result<(), String> {
        match &self.error {
            Some(e) => Err(format!("the OpenXR app: {e}")),
            None => Ok(()),
        }
    }
}
