//! Test harness for end-to-end OpenXR tests: finds (or builds) the mock runtime, writes its
//! manifest, and runs OpenXR apps (Debian's `hello_xr`, our probe) through the real Khronos
//! loader in a hermetic environment.
//!
//! # Hermetic environment ([`XrEnv`])
//! Every run starts from an empty environment (`env_clear`) plus `PATH`, with `HOME`, all
//! `XDG_*` directories and `XDG_RUNTIME_DIR` pointing into a fresh temporary directory, so no
//! user- or system-installed *implicit* API layer under `$XDG_CONFIG_DIRS`, `$XDG_DATA_DIRS` or
//! `$XDG_DATA_HOME` is picked up, and `XR_API_LAYER_PATH` is unset. (The loader's compiled-in
//! `/etc/openxr/1/api_layers/` cannot be redirected; [`XrEnv::new`] fails if it holds implicit
//! layers.) `XR_RUNTIME_JSON` names the mock runtime's manifest, written into the temp dir.
//! Vulkan uses lavapipe only (`VK_ICD_FILENAMES` and `VK_DRIVER_FILES`).
//!
//! Layers: [`XrEnv::add_implicit_layer`] writes an implicit-layer manifest into the temp
//! `$XDG_DATA_HOME/openxr/1/api_layers/implicit.d/`; [`XrEnv::add_explicit_layer`] writes an
//! explicit one into a temp directory listed in `XR_API_LAYER_PATH` and enables it with
//! `XR_ENABLE_API_LAYERS`; [`XrEnv::enable_core_validation`] does that for Debian's core
//! validation layer (its manifest copied from `/usr/share/openxr/1/api_layers/explicit.d/`),
//! writing its findings to a text file ([`XrEnv::validation_errors`]).
//!
//! # Finding the built libraries
//! [`profile_dir`] is `target/<profile>/` of the running test binary (from `current_exe`, or
//! `XRFUSION_TARGET_PROFILE_DIR`); [`mock_runtime_library`] looks there and in `deps/`, and runs
//! `cargo build -p xrfusion-mock-runtime` (with `--release` for the release profile) when the
//! library is missing.
//!
//! stdin: `hello_xr` quits on any key *or EOF* on stdin, so [`XrEnv::run`] gives the child a pipe
//! that stays open and is never written to.
//!
//! # A layer test, in outline
//! (`ignore`: the end-to-end tests rebuild the cdylib crates, whose rlibs carry no hash in
//! their names, while the suite runs, and rustdoc then refuses the newer rlib; the compiled
//! version of this outline is `tests/layer.rs`.)
//! ```ignore
//! use std::time::Duration;
//! use xrfusion_harness::{built_artifact, implicit_layer_manifest, probe_binary, XrEnv};
//!
//! let mut env = XrEnv::new();
//! let lib = built_artifact("xrfusion-layer", "libxrfusion_layer.so");
//! let manifest = implicit_layer_manifest(
//!     "XR_APILAYER_XRFUSION_fusion",
//!     &lib,
//!     "DISABLE_XR_APILAYER_XRFUSION_FUSION",
//!     &[("XR_EXT_hand_tracking", 4), ("XR_FB_body_tracking", 1)],
//! );
//! env.add_implicit_layer("xrfusion_layer.json", &manifest);
//! env.enable_core_validation(); // below the implicit layer
//! env.set("XRFUSION_MOCK_EPOCH_NS", xrfusion_ipc::host_now_ns().to_string());
//! // A hub for the layer: its IPC directory is [`XrEnv::xrfusion_runtime_dir`].
//! let mut cmd = env.command(probe_binary());
//! cmd.args(["--duration", "5", "--out"]).arg(env.dir().join("probe.json"));
//! let out = env.run(cmd, Duration::from_secs(60));
//! assert!(out.status.success(), "{}", out.log());
//! assert!(env.validation_errors().is_empty());
//! ```

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

pub use xrfusion_mock_runtime::report::Report;

/// Debian's lavapipe ICD.
pub const LAVAPIPE_ICD: &str = "/usr/share/vulkan/icd.d/lvp_icd.x86_64.json";
/// Debian's explicit API layer manifests.
pub const DEBIAN_EXPLICIT_LAYERS: &str = "/usr/share/openxr/1/api_layers/explicit.d";
/// The core validation layer's name and manifest.
pub const CORE_VALIDATION: &str = "XR_APILAYER_LUNARG_core_validation";
pub const CORE_VALIDATION_MANIFEST: &str = "XrApiLayer_core_validation.x86_64-linux-gnu.json";
/// Debian's loader, for `Entry::load_from`.
pub const DEBIAN_LOADER: &str = "/usr/lib/x86_64-linux-gnu/libopenxr_loader.so.1";

/// The workspace root (two levels above this crate).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .unwrap_or_else(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").to_path_buf())
}

/// `target/<profile>/` of the running binary.
pub fn profile_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("XRFUSION_TARGET_PROFILE_DIR") {
        return PathBuf::from(d);
    }
    let exe = std::env::current_exe().expect("current_exe");
    let mut dir = exe.parent().expect("exe dir").to_path_buf();
    // Test binaries live in target/<profile>/deps/, binaries in target/<profile>/.
    if dir.file_name().is_some_and(|n| n == "deps" || n == "examples") {
        dir.pop();
    }
    dir
}

fn is_release() -> bool {
    profile_dir().file_name().is_some_and(|n| n == "release")
}

fn newest(paths: &[PathBuf]) -> Option<PathBuf> {
    paths
        .iter()
        .filter_map(|p| Some((std::fs::metadata(p).ok()?.modified().ok()?, p.clone())))
        .max_by_key(|(t, _)| *t)
        .map(|(_, p)| p)
}

static BUILD: Mutex<()> = Mutex::new(());

/// Builds a workspace package with cargo into the same target directory and profile.
pub fn cargo_build(package: &str) -> Result<(), String> {
    let _g = BUILD.lock().unwrap_or_else(|p| p.into_inner());
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let target = profile_dir().parent().map(Path::to_path_buf).unwrap_or_default();
    let mut cmd = Command::new(cargo);
    cmd.current_dir(workspace_root()).args(["build", "-p", package]);
    if is_release() {
        cmd.arg("--release");
    }
    cmd.env("CARGO_TARGET_DIR", target);
    let out = cmd.output().map_err(|e| format!("cargo build -p {package}: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "cargo build -p {package} failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    Ok(())
}

/// A built artifact of a workspace package (`file` in `target/<profile>/` or its `deps/`, the
/// newest of the two), built with [`cargo_build`] if missing. Layer tests use it for
/// `libxrfusion_layer.so`.
pub fn built_artifact(package: &str, file: &str) -> PathBuf {
    let dir = profile_dir();
    let candidates = [dir.join(file), dir.join("deps").join(file)];
    if let Some(p) = newest(&candidates) {
        return p;
    }
    if let Err(e) = cargo_build(package) {
        panic!("{e}");
    }
    newest(&candidates).unwrap_or_else(|| panic!("{file} not found in {}", dir.display()))
}

/// The built `libxrfusion_mock_runtime.so` (built if missing).
pub fn mock_runtime_library() -> PathBuf {
    built_artifact("xrfusion-mock-runtime", xrfusion_mock_runtime::manifest::LIBRARY_FILE)
}

/// The built `xrfusion-probe` binary (built if missing; inside this package's tests
/// `env!("CARGO_BIN_EXE_xrfusion-probe")` is the same file).
pub fn probe_binary() -> PathBuf {
    built_artifact("xrfusion-harness", "xrfusion-probe")
}

/// The result of a run.
#[derive(Debug)]
pub struct RunOutput {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
    pub elapsed: Duration,
    pub timed_out: bool,
}

impl RunOutput {
    /// stdout and stderr, for assertion messages.
    pub fn log(&self) -> String {
        format!(
            "--- stdout\n{}\n--- stderr\n{}",
            tail(&self.stdout, 6000),
            tail(&self.stderr, 6000)
        )
    }
}

fn tail(s: &str, n: usize) -> &str {
    let mut i = s.len().saturating_sub(n);
    while !s.is_char_boundary(i) {
        i += 1;
    }
    &s[i..]
}

/// A hermetic OpenXR environment in a temporary directory (see the crate docs).
#[derive(Debug)]
pub struct XrEnv {
    dir: tempfile::TempDir,
    vars: BTreeMap<String, String>,
    enabled_layers: Vec<String>,
    explicit_dir: Option<PathBuf>,
}

impl XrEnv {
    /// A fresh environment with the mock runtime as the active runtime and a report file.
    pub fn new() -> XrEnv {
        if let Ok(rd) = std::fs::read_dir("/etc/openxr/1/api_layers/implicit.d") {
            let n = rd.count();
            assert_eq!(
                n, 0,
                "/etc/openxr/1/api_layers/implicit.d holds {n} layers the tests cannot hide"
            );
        }
        let dir = tempfile::Builder::new().prefix("xrfusion-harness-").tempdir().expect("tempdir");
        let p = |s: &str| {
            let d = dir.path().join(s);
            std::fs::create_dir_all(&d).expect("mkdir");
            d.to_string_lossy().into_owned()
        };
        let mut vars = BTreeMap::new();
        vars.insert(
            "PATH".into(),
            std::env::var("PATH").unwrap_or_else(|_| "/usr/bin:/bin".into()),
        );
        vars.insert("HOME".into(), p("home"));
        vars.insert("XDG_CONFIG_HOME".into(), p("config"));
        vars.insert("XDG_DATA_HOME".into(), p("data"));
        vars.insert("XDG_CONFIG_DIRS".into(), p("etc-xdg"));
        vars.insert("XDG_DATA_DIRS".into(), p("share"));
        vars.insert("XDG_CACHE_HOME".into(), p("cache"));
        let run = p("run");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let _ = std::fs::set_permissions(&run, std::fs::Permissions::from_mode(0o700));
        }
        vars.insert("XDG_RUNTIME_DIR".into(), run);
        vars.insert("VK_ICD_FILENAMES".into(), LAVAPIPE_ICD.into());
        vars.insert("VK_DRIVER_FILES".into(), LAVAPIPE_ICD.into());
        vars.insert("XR_LOADER_DEBUG".into(), "error".into());
        let manifest = xrfusion_mock_runtime::manifest::write_manifest(
            &dir.path().join("runtime"),
            &mock_runtime_library(),
        )
        .expect("write the runtime manifest");
        vars.insert("XR_RUNTIME_JSON".into(), manifest.to_string_lossy().into_owned());
        vars.insert(
            "XRFUSION_MOCK_REPORT".into(),
            dir.path().join("mock-report.json").to_string_lossy().into_owned(),
        );
        XrEnv { dir, vars, enabled_layers: Vec::new(), explicit_dir: None }
    }

    /// The xrfusion IPC directory the runs see (`$XDG_RUNTIME_DIR/xrfusion`, as
    /// `xrfusion_ipc::transport::runtime_dir` resolves it): start a test hub there so the layer
    /// inside the app finds it, and never a hub of the user's.
    pub fn xrfusion_runtime_dir(&self) -> PathBuf {
        Path::new(&self.vars["XDG_RUNTIME_DIR"]).join("xrfusion")
    }

    /// The temporary directory.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// Sets a variable for the runs.
    pub fn set(&mut self, key: &str, value: impl AsRef<str>) -> &mut Self {
        self.vars.insert(key.into(), value.as_ref().into());
        self
    }

    /// Removes a variable.
    pub fn unset(&mut self, key: &str) -> &mut Self {
        self.vars.remove(key);
        self
    }

    /// The variables the runs get.
    pub fn vars(&self) -> &BTreeMap<String, String> {
        &self.vars
    }

    /// Writes an implicit API layer manifest (`file_name`, JSON text) into
    /// `$XDG_DATA_HOME/openxr/1/api_layers/implicit.d/`.
    pub fn add_implicit_layer(&mut self, file_name: &str, manifest_json: &str) -> PathBuf {
        let d = Path::new(&self.vars["XDG_DATA_HOME"]).join("openxr/1/api_layers/implicit.d");
        std::fs::create_dir_all(&d).expect("mkdir implicit.d");
        let p = d.join(file_name);
        std::fs::write(&p, manifest_json).expect("write layer manifest");
        p
    }

    /// Writes an explicit API layer manifest into the temp `XR_API_LAYER_PATH` directory and
    /// enables `layer_name` (appended to `XR_ENABLE_API_LAYERS`: later = closer to the runtime).
    pub fn add_explicit_layer(
        &mut self,
        layer_name: &str,
        file_name: &str,
        manifest_json: &str,
    ) -> PathBuf {
        let d = self.dir.path().join("explicit.d");
        std::fs::create_dir_all(&d).expect("mkdir explicit.d");
        let p = d.join(file_name);
        std::fs::write(&p, manifest_json).expect("write layer manifest");
        self.explicit_dir = Some(d.clone());
        self.vars.insert("XR_API_LAYER_PATH".into(), d.to_string_lossy().into_owned());
        self.enabled_layers.push(layer_name.into());
        self.vars.insert("XR_ENABLE_API_LAYERS".into(), self.enabled_layers.join(":"));
        p
    }

    /// Enables Debian's core validation layer (below every implicit layer), text output to
    /// [`XrEnv::validation_file`].
    pub fn enable_core_validation(&mut self) -> &mut Self {
        let src = Path::new(DEBIAN_EXPLICIT_LAYERS).join(CORE_VALIDATION_MANIFEST);
        let json = std::fs::read_to_string(&src).unwrap_or_else(|e| {
            panic!("{}: {e} (install openxr-layer-corevalidation)", src.display())
        });
        self.add_explicit_layer(CORE_VALIDATION, CORE_VALIDATION_MANIFEST, &json);
        let f = self.validation_file();
        self.set("XR_CORE_VALIDATION_EXPORT_TYPE", "text");
        self.set("XR_CORE_VALIDATION_FILE_NAME", f.to_string_lossy());
        self
    }

    /// Where the core validation layer writes (created only when it has something to say).
    pub fn validation_file(&self) -> PathBuf {
        self.dir.path().join("core-validation.txt")
    }

    /// The core validation layer's output (empty if it wrote nothing).
    pub fn validation_output(&self) -> String {
        std::fs::read_to_string(self.validation_file()).unwrap_or_default()
    }

    /// Error records in the core validation output: its text format starts each record with
    /// `[VALID_ERROR | VUID-... | xrFunction]: message` (warnings say `VALID_WARNING`).
    pub fn validation_errors(&self) -> Vec<String> {
        self.validation_output()
            .lines()
            .filter(|l| l.trim_start().starts_with("[VALID_ERROR"))
            .map(str::to_string)
            .collect()
    }

    /// The mock runtime's report of the last run.
    pub fn report(&self) -> Result<Report, String> {
        let p = &self.vars["XRFUSION_MOCK_REPORT"];
        let text = std::fs::read_to_string(p).map_err(|e| format!("{p}: {e}"))?;
        serde_json::from_str(&text).map_err(|e| format!("{p}: {e}"))
    }

    /// A command for `program` with exactly this environment.
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new(program);
        c.env_clear().envs(&self.vars).current_dir(self.dir.path());
        c
    }

    /// Runs `cmd` with a stdin pipe that stays open, stdout/stderr to files, killing it after
    /// `timeout`.
    pub fn run(&self, mut cmd: Command, timeout: Duration) -> RunOutput {
        let out_path = self.dir.path().join("stdout.txt");
        let err_path = self.dir.path().join("stderr.txt");
        let out = std::fs::File::create(&out_path).expect("stdout file");
        let err = std::fs::File::create(&err_path).expect("stderr file");
        cmd.stdin(Stdio::piped()).stdout(out).stderr(err);
        let start = Instant::now();
        let mut child = cmd.spawn().unwrap_or_else(|e| panic!("spawn {cmd:?}: {e}"));
        // Held (never written) until the child is gone: EOF would make hello_xr quit.
        let stdin = child.stdin.take();
        let mut timed_out = false;
        let status = loop {
            if let Some(s) = child.try_wait().expect("try_wait") {
                break s;
            }
            if start.elapsed() > timeout {
                timed_out = true;
                let _ = child.kill();
                break child.wait().expect("wait");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        drop(stdin);
        let read = |p: &Path| {
            let mut s = String::new();
            if let Ok(mut f) = std::fs::File::open(p) {
                let mut b = Vec::new();
                let _ = f.read_to_end(&mut b);
                s = String::from_utf8_lossy(&b).into_owned();
            }
            s
        };
        RunOutput {
            status,
            stdout: read(&out_path),
            stderr: read(&err_path),
            elapsed: start.elapsed(),
            timed_out,
        }
    }

    /// Debian's `hello_xr` with `-g <graphics>` (Vulkan or Vulkan2).
    pub fn hello_xr(&self, graphics: &str) -> Command {
        let mut c = self.command("hello_xr");
        c.args(["-g", graphics]);
        c
    }
}

impl Default for XrEnv {
    fn default() -> Self {
        XrEnv::new()
    }
}

/// An implicit API layer manifest (file format 1.0.0) for a layer library.
pub fn implicit_layer_manifest(
    name: &str,
    library: &Path,
    disable_environment: &str,
    extensions: &[(&str, u32)],
) -> String {
    let exts: Vec<serde_json::Value> = extensions
        .iter()
        .map(|(n, v)| serde_json::json!({ "name": n, "extension_version": v.to_string() }))
        .collect();
    serde_json::to_string_pretty(&serde_json::json!({
        "file_format_version": "1.0.0",
        "api_layer": {
            "name": name,
            "library_path": library.to_string_lossy(),
            "api_version": "1.0",
            "implementation_version": "1",
            "description": name,
            "disable_environment": disable_environment,
            "instance_extensions": exts,
        }
    }))
    .unwrap_or_default()
}
