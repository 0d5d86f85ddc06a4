//! The hub's configuration (`xrfusion serve --config FILE`), TOML. Every key, its default and
//! its meaning are in docs/hub.md. Unknown keys and bad values are errors naming the key and
//! the line: ``hub.toml:7: `sources[1].port`: must be an integer 0..=65535 (got "x")``.

use std::net::IpAddr;
use std::path::{Path, PathBuf};

use toml_edit::{ImDocument, Value};
use xrfusion_protocols::Protocol;

/// What a source's readings measure.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum SourceKind {
    /// VMC bones orientation-only, every device and root a full pose.
    Auto,
    Pose,
    Position,
    Orientation,
}

#[derive(Clone, Debug, PartialEq)]
pub struct SourceConfig {
    /// The external system's name (its identity in the engine, in status and in the store).
    pub name: String,
    pub protocol: Protocol,
    pub bind: IpAddr,
    /// 0 = any free port (tests and the demo; the bound port is in status).
    pub port: u16,
    pub kind: SourceKind,
    /// VMC: accept `/VMC/Ext/Bone/Pos` bones.
    pub bones: bool,
    /// VMC: accept the avatar-scaled device messages (without `/Local`).
    pub scaled_devices: bool,
    pub position_sigma_m: f64,
    pub rotation_sigma_rad: f64,
    /// Streams this source may create; more names are dropped and counted.
    pub max_streams: usize,
    /// The UDP receive buffer asked of the kernel (it caps the answer at `net.core.rmem_max`;
    /// status shows what was granted). Bursts larger than this are dropped by the kernel.
    pub recv_buffer_bytes: usize,
}

impl SourceConfig {
    pub fn new(name: &str, protocol: Protocol) -> Self {
        SourceConfig {
            name: name.to_string(),
            protocol,
            bind: IpAddr::from([127, 0, 0, 1]),
            port: default_port(protocol),
            kind: SourceKind::Auto,
            bones: true,
            scaled_devices: false,
            position_sigma_m: 0.02,
            rotation_sigma_rad: 3f64.to_radians(),
            max_streams: 128,
            recv_buffer_bytes: 4 << 20,
        }
    }
}

/// Our default listening port per protocol. VRChat-OSC is *not* 9000: that is VRChat's own input
/// port, and a VRChat on this machine would hold it.
pub fn default_port(p: Protocol) -> u16 {
    match p {
        Protocol::Vmc => 39539,
        Protocol::VrchatOsc => 39541,
        Protocol::OpenTrack => 4242,
    }
}

/// A stream to register at start, in order, so stream ids are known in advance (the demo uses
/// this to give the hub the simulator's ids). Not a config-file key.
#[derive(Clone, Debug, PartialEq)]
pub enum Prereg {
    /// A stream of source number `source`.
    Source { source: usize, name: String, kind: xrfusion_engine::stream::StreamKind },
    /// A native device stream of a runtime.
    Native { runtime: String, device: String, role: xrfusion_engine::stream::DeviceRole },
}

#[derive(Clone, Debug, PartialEq)]
pub struct HubConfig {
    /// The IPC directory; `None` = `$XDG_RUNTIME_DIR/xrfusion`.
    pub runtime_dir: Option<PathBuf>,
    /// The calibration store directory; `None` = no store.
    pub store: Option<PathBuf>,
    pub store_period_s: f64,
    pub step_hz_max: f64,
    pub idle_step_hz: f64,
    /// Readings buffered between the receivers and the engine.
    pub queue: usize,
    pub max_consumers: usize,
    pub native_position_sigma_m: f64,
    pub native_rotation_sigma_rad: f64,
    pub history_capacity: usize,
    pub sources: Vec<SourceConfig>,
    pub prereg: Vec<Prereg>,
}

/// `$XDG_STATE_HOME/xrfusion/calibrations` (or `~/.local/state/...`).
pub fn default_store() -> Option<PathBuf> {
    let base = std::env::var_os("XDG_STATE_HOME")
        .filter(|s| !s.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state")))?;
    Some(base.join("xrfusion").join("calibrations"))
}

impl Default for HubConfig {
    fn default() -> Self {
        HubConfig {
            runtime_dir: None,
            store: default_store(),
            store_period_s: 2.0,
            step_hz_max: 4000.0,
            idle_step_hz: 30.0,
            queue: 65_536,
            max_consumers: 16,
            native_position_sigma_m: 0.001,
            native_rotation_sigma_rad: 0.2f64.to_radians(),
            history_capacity: 2400,
            sources: vec![
                SourceConfig::new("vmc", Protocol::Vmc),
                SourceConfig::new("vrchat", Protocol::VrchatOsc),
                SourceConfig::new("opentrack", Protocol::OpenTrack),
            ],
            prereg: Vec::new(),
        }
    }
}

/// A mistake in the config file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigError {
    pub path: PathBuf,
    pub line: Option<usize>,
    pub key: Option<String>,
    pub message: String,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
        }
        if let Some(k) = &self.key {
            write!(f, ": `{k}`")?;
        }
        write!(f, ": {}", self.message)
    }
}

struct Cx<'a> {
    path: &'a Path,
    starts: Vec<usize>,
}

impl Cx<'_> {
    fn line_of(&self, span: Option<std::ops::Range<usize>>) -> Option<usize> {
        span.map(|s| self.starts.partition_point(|&st| st <= s.start))
    }
    fn err(&self, line: Option<usize>, key: &str, msg: impl Into<String>) -> ConfigError {
        ConfigError {
            path: self.path.to_path_buf(),
            line,
            key: (!key.is_empty()).then(|| key.to_string()),
            message: msg.into(),
        }
    }
}

fn describe(v: &Value) -> String {
    match v {
        Value::String(s) => format!("{:?}", s.value()),
        Value::Integer(i) => i.value().to_string(),
        Value::Float(f) => f.value().to_string(),
        Value::Boolean(b) => b.value().to_string(),
        Value::Datetime(d) => d.value().to_string(),
        Value::Array(_) => "an array".into(),
        Value::InlineTable(_) => "a table".into(),
    }
}

/// Typed access to one table, remembering its key path.
struct Tab<'a, 'c> {
    cx: &'c Cx<'c>,
    prefix: String,
    table: &'a dyn toml_edit::TableLike,
    line: Option<usize>,
}

impl<'a, 'c> Tab<'a, 'c> {
    fn key(&self, k: &str) -> String {
        if self.prefix.is_empty() {
            k.to_string()
        } else {
            format!("{}.{k}", self.prefix)
        }
    }
    fn allow(&self, keys: &[&str]) -> Result<(), ConfigError> {
        for (k, item) in self.table.iter() {
            if !keys.contains(&k) {
                let line = self
                    .cx
                    .line_of(self.table.key(k).and_then(|x| x.span()).or_else(|| item.span()));
                return Err(self.cx.err(
                    line,
                    &self.key(k),
                    format!("unknown key (known here: {})", keys.join(", ")),
                ));
            }
        }
        Ok(())
    }
    fn value(&self, k: &str) -> Option<(&'a Value, Option<usize>)> {
        let item = self.table.get(k)?;
        let v = item.as_value()?;
        Some((v, self.cx.line_of(v.span()).or(self.line)))
    }
    fn bad(&self, k: &str, line: Option<usize>, what: &str, v: &Value) -> ConfigError {
        self.cx.err(line, &self.key(k), format!("must be {what} (got {})", describe(v)))
    }
    fn not_value(&self, k: &str, what: &str) -> Result<(), ConfigError> {
        match self.table.get(k) {
            Some(item) if item.as_value().is_none() => Err(self.cx.err(
                self.cx.line_of(item.span()).or(self.line),
                &self.key(k),
                format!("must be {what} (got a table)"),
            )),
            _ => Ok(()),
        }
    }
    fn num(&self, k: &str, default: f64, min_exclusive: f64) -> Result<f64, ConfigError> {
        self.not_value(k, "a number")?;
        let Some((v, line)) = self.value(k) else { return Ok(default) };
        let x = match v {
            Value::Float(f) => *f.value(),
            Value::Integer(i) => *i.value() as f64,
            _ => return Err(self.bad(k, line, "a number", v)),
        };
        if !x.is_finite() || x <= min_exclusive {
            return Err(self.bad(k, line, &format!("a finite number > {min_exclusive}"), v));
        }
        Ok(x)
    }
    fn int(&self, k: &str, default: i64, lo: i64, hi: i64) -> Result<i64, ConfigError> {
        self.not_value(k, "an integer")?;
        let Some((v, line)) = self.value(k) else { return Ok(default) };
        match v {
            Value::Integer(i) if (lo..=hi).contains(i.value()) => Ok(*i.value()),
            _ => Err(self.bad(k, line, &format!("an integer {lo}..={hi}"), v)),
        }
    }
    fn boolean(&self, k: &str, default: bool) -> Result<bool, ConfigError> {
        self.not_value(k, "true or false")?;
        let Some((v, line)) = self.value(k) else { return Ok(default) };
        v.as_bool().ok_or_else(|| self.bad(k, line, "true or false", v))
    }
    fn string(&self, k: &str) -> Result<Option<(String, Option<usize>)>, ConfigError> {
        self.not_value(k, "a string")?;
        let Some((v, line)) = self.value(k) else { return Ok(None) };
        match v.as_str() {
            Some(s) => Ok(Some((s.to_string(), line))),
            None => Err(self.bad(k, line, "a string", v)),
        }
    }
}

impl HubConfig {
    /// A hub for a simulated scenario, as `xrfusion demo`, the end-to-end harnesses and the
    /// vrserver stand-in run it: one loopback VMC source per external system on a free port,
    /// bones off, the system's noise as the source's σ; the external streams registered up
    /// front so the engine's ids are the simulator's; with `runtime`, the runtime's device
    /// streams too, under the name that runtime's consumer will report (without it they are
    /// registered as a consumer pushes them). No store.
    pub fn for_simulation(
        sim: &xrfusion_engine::sim::Simulation,
        runtime_dir: PathBuf,
        runtime: Option<&str>,
    ) -> HubConfig {
        use xrfusion_engine::stream::{StreamKind, StreamOrigin};
        let mut cfg =
            HubConfig { runtime_dir: Some(runtime_dir), store: None, ..HubConfig::default() };
        cfg.sources = sim
            .systems
            .iter()
            .map(|s| {
                let mut c = SourceConfig::new(&s.name, Protocol::Vmc);
                c.port = 0;
                c.kind = match s.kind {
                    StreamKind::Pose => SourceKind::Pose,
                    StreamKind::Position => SourceKind::Position,
                    StreamKind::Orientation => SourceKind::Orientation,
                };
                c.bones = false;
                c.position_sigma_m = s.position_noise_m.max(1e-4);
                c.rotation_sigma_rad = s.rotation_noise_rad.max(1e-4);
                c
            })
            .collect();
        cfg.native_position_sigma_m = sim.runtime_position_noise_m.max(1e-5);
        cfg.native_rotation_sigma_rad = sim.runtime_rotation_noise_rad.max(1e-5);
        cfg.prereg = sim
            .streams
            .iter()
            .filter_map(|s| match (&s.origin, runtime) {
                (StreamOrigin::External { system }, _) => Some(Prereg::Source {
                    source: system.0 as usize,
                    name: s.name.clone(),
                    kind: s.kind,
                }),
                (StreamOrigin::Runtime { role }, Some(runtime)) => Some(Prereg::Native {
                    runtime: runtime.into(),
                    device: s.name.clone(),
                    role: *role,
                }),
                (StreamOrigin::Runtime { .. }, None) => None,
            })
            .collect();
        cfg
    }

    pub fn load(path: &Path) -> Result<HubConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            path: path.to_path_buf(),
            line: None,
            key: None,
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<HubConfig, ConfigError> {
        let cx = Cx {
            path,
            starts: std::iter::once(0)
                .chain(text.bytes().enumerate().filter(|&(_, b)| b == b'\n').map(|(i, _)| i + 1))
                .collect(),
        };
        let doc = ImDocument::parse(text).map_err(|e| {
            cx.err(
                cx.line_of(e.span()),
                "",
                format!("not valid TOML: {}", e.message().trim().replace('\n', "; ")),
            )
        })?;
        let root = Tab { cx: &cx, prefix: String::new(), table: doc.as_table(), line: Some(1) };
        root.allow(&["hub", "sources"])?;
        let mut cfg = HubConfig::default();
        if let Some(item) = doc.get("hub") {
            let t = item
                .as_table_like()
                .ok_or_else(|| cx.err(cx.line_of(item.span()), "hub", "must be a table"))?;
            let h = Tab { cx: &cx, prefix: "hub".into(), table: t, line: cx.line_of(item.span()) };
            h.allow(&[
                "runtime_dir",
                "store",
                "store_period_s",
                "step_hz_max",
                "idle_step_hz",
                "queue",
                "max_consumers",
                "native_position_sigma_mm",
                "native_rotation_sigma_deg",
                "history_capacity",
            ])?;
            if let Some((s, line)) = h.string("runtime_dir")? {
                if s.is_empty() {
                    return Err(cx.err(
                        line,
                        "hub.runtime_dir",
                        "must not be empty (leave it out for the default)",
                    ));
                }
                cfg.runtime_dir = Some(PathBuf::from(s));
            }
            if let Some((s, _)) = h.string("store")? {
                cfg.store = if s.is_empty() || s == "none" { None } else { Some(PathBuf::from(s)) };
            }
            cfg.store_period_s = h.num("store_period_s", cfg.store_period_s, 0.0)?;
            cfg.step_hz_max = h.num("step_hz_max", cfg.step_hz_max, 0.0)?;
            cfg.idle_step_hz = h.num("idle_step_hz", cfg.idle_step_hz, 0.0)?;
            cfg.queue = h.int("queue", cfg.queue as i64, 1, 10_000_000)? as usize;
            cfg.max_consumers = h.int("max_consumers", cfg.max_consumers as i64, 1, 1024)? as usize;
            cfg.native_position_sigma_m =
                h.num("native_position_sigma_mm", cfg.native_position_sigma_m * 1e3, 0.0)? / 1e3;
            cfg.native_rotation_sigma_rad = h
                .num("native_rotation_sigma_deg", cfg.native_rotation_sigma_rad.to_degrees(), 0.0)?
                .to_radians();
            cfg.history_capacity =
                h.int("history_capacity", cfg.history_capacity as i64, 16, 1_000_000)? as usize;
        }
        if let Some(item) = doc.get("sources") {
            let Some(arr) = item.as_array_of_tables() else {
                return Err(cx.err(
                    cx.line_of(item.span()),
                    "sources",
                    "must be an array of tables ([[sources]])",
                ));
            };
            cfg.sources.clear();
            for (i, t) in arr.iter().enumerate() {
                let s = Tab {
                    cx: &cx,
                    prefix: format!("sources[{i}]"),
                    table: t,
                    line: cx.line_of(t.span()),
                };
                s.allow(&[
                    "name",
                    "protocol",
                    "bind",
                    "port",
                    "kind",
                    "bones",
                    "scaled_devices",
                    "position_sigma_mm",
                    "rotation_sigma_deg",
                    "max_streams",
                    "recv_buffer_kb",
                ])?;
                let Some((p, line)) = s.string("protocol")? else {
                    return Err(cx.err(
                        s.line,
                        &s.key("protocol"),
                        "missing: one of vmc, vrchat, opentrack",
                    ));
                };
                let protocol = Protocol::from_name(&p).ok_or_else(|| {
                    cx.err(
                        line,
                        &s.key("protocol"),
                        format!("must be one of vmc, vrchat, opentrack (got {p:?})"),
                    )
                })?;
                let mut src = SourceConfig::new(protocol.name(), protocol);
                if let Some((n, line)) = s.string("name")? {
                    if n.is_empty() || n.len() > 31 {
                        return Err(cx.err(line, &s.key("name"), "must be 1 to 31 bytes long"));
                    }
                    src.name = n;
                }
                if let Some((b, line)) = s.string("bind")? {
                    src.bind = b.parse().map_err(|_| {
                        cx.err(
                            line,
                            &s.key("bind"),
                            format!("must be an IP address such as \"127.0.0.1\" (got {b:?})"),
                        )
                    })?;
                }
                src.port = s.int("port", src.port as i64, 0, 65535)? as u16;
                if let Some((k, line)) = s.string("kind")? {
                    src.kind = match k.as_str() {
                        "auto" => SourceKind::Auto,
                        "pose" => SourceKind::Pose,
                        "position" => SourceKind::Position,
                        "orientation" => SourceKind::Orientation,
                        _ => {
                            return Err(cx.err(
                                line,
                                &s.key("kind"),
                                format!(
                                    "must be one of auto, pose, position, orientation (got {k:?})"
                                ),
                            ))
                        }
                    };
                }
                src.bones = s.boolean("bones", src.bones)?;
                src.scaled_devices = s.boolean("scaled_devices", src.scaled_devices)?;
                src.position_sigma_m =
                    s.num("position_sigma_mm", src.position_sigma_m * 1e3, 0.0)? / 1e3;
                src.rotation_sigma_rad = s
                    .num("rotation_sigma_deg", src.rotation_sigma_rad.to_degrees(), 0.0)?
                    .to_radians();
                src.max_streams = s.int("max_streams", src.max_streams as i64, 1, 4096)? as usize;
                src.recv_buffer_bytes =
                    s.int("recv_buffer_kb", (src.recv_buffer_bytes >> 10) as i64, 16, 1 << 20)?
                        as usize
                        * 1024;
                if cfg.sources.iter().any(|o| o.name == src.name) {
                    return Err(cx.err(
                        s.line,
                        &s.key("name"),
                        format!(
                            "a source named {:?} already exists; give each a distinct name",
                            src.name
                        ),
                    ));
                }
                cfg.sources.push(src);
            }
        }
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(t: &str) -> Result<HubConfig, String> {
        HubConfig::parse(t, Path::new("hub.toml")).map_err(|e| e.to_string())
    }

    #[test]
    fn defaults_and_errors() {
        let d = parse("").unwrap();
        assert_eq!(d.sources.len(), 3);
        assert_eq!(d.sources[0].port, 39539);
        let c = parse("[hub]\nstep_hz_max = 500\n\n[[sources]]\nprotocol = \"vmc\"\nport = 0\nname = \"kinect\"\n").unwrap();
        assert_eq!(c.step_hz_max, 500.0);
        assert_eq!(c.sources.len(), 1);
        assert_eq!(c.sources[0].name, "kinect");
        assert_eq!(c.sources[0].recv_buffer_bytes, 4 << 20);
        let c = parse("[[sources]]\nprotocol = \"vmc\"\nrecv_buffer_kb = 256\n").unwrap();
        assert_eq!(c.sources[0].recv_buffer_bytes, 256 * 1024);
        assert!(parse("[[sources]]\nprotocol = \"vmc\"\nrecv_buffer_kb = 1\n")
            .unwrap_err()
            .starts_with("hub.toml:3: `sources[0].recv_buffer_kb`"));
        assert_eq!(
            parse("[hub]\nstepz = 1\n").unwrap_err().split(" (known").next().unwrap(),
            "hub.toml:2: `hub.stepz`: unknown key"
        );
        assert_eq!(
            parse("[[sources]]\nprotocol = \"vmc\"\n\nport = \"x\"\n").unwrap_err(),
            "hub.toml:4: `sources[0].port`: must be an integer 0..=65535 (got \"x\")"
        );
        assert!(parse("[[sources]]\nprotocol = \"osc\"\n")
            .unwrap_err()
            .starts_with("hub.toml:2: `sources[0].protocol`"));
        assert!(parse("[[sources]]\nport = 1\n")
            .unwrap_err()
            .contains("`sources[0].protocol`: missing"));
        assert!(parse("[[sources]]\nprotocol = \"vmc\"\nbind = \"localhost:1\"\n")
            .unwrap_err()
            .starts_with("hub.toml:3: `sources[0].bind`"));
        assert!(parse("[hub]\nqueue = 0\n").unwrap_err().starts_with("hub.toml:2: `hub.queue`"));
        assert!(parse("[hub]\nstep_hz_max = -1\n")
            .unwrap_err()
            .starts_with("hub.toml:2: `hub.step_hz_max`"));
        assert!(parse("x = [\n").unwrap_err().contains("not valid TOML"));
        assert!(parse("[[sources]]\nprotocol = \"vmc\"\n[[sources]]\nprotocol = \"vmc\"\n")
            .unwrap_err()
            .contains("already exists"));
    }
}
