//! The schema walk: from the line-aware TOML tree ([`super::tree`]) to a validated
//! [`Scenario`], one function per table of SCHEMA.md.
//!
//! Each table first rejects unknown keys (so a typo reads "unknown key `rate_hx` (did you mean
//! `rate_hz`?)" rather than "missing `rate_hz`"), then reads its keys in schema order. Checks
//! that need another part of the file (duplicate names, `reattach.sensor`, `at_s` against
//! `duration_s`) are made here too; checks that need the motion clip are the simulator's.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use super::tree::{parse_document, suggest, Cx, Result, Tab, Val};
use super::{
    Attachment, BaseSpec, DeviceRole, DeviceSpec, Dropout, EventSpec, Expect, Located,
    MotionSource, MotionSpec, OffsetSpec, Reattach, RuntimeSpec, Scenario, SensorSpec, SystemKind,
    SystemSpec, Transform, CANONICAL_SEGMENTS,
};

const TOP_KEYS: &[&str] = &["name", "duration_s", "seed", "motion", "runtime", "systems", "expect"];
const MOTION_KEYS: &[&str] =
    &["source", "path", "procedural", "start_s", "loop", "units_to_m", "segments"];
const RUNTIME_KEYS: &[&str] = &["rate_hz", "position_noise_mm", "rotation_noise_deg", "devices"];
const DEVICE_KEYS: &[&str] = &["role", "segment", "offset"];
const SYSTEM_KEYS: &[&str] = &[
    "name",
    "kind",
    "rate_hz",
    "latency_ms",
    "jitter_ms",
    "position_noise_mm",
    "rotation_noise_deg",
    "drift_deg_per_min",
    "dropout",
    "base",
    "sensors",
    "events",
];
const SENSOR_KEYS: &[&str] = &["name", "segment", "offset", "attached", "decoy_offset_s"];
const EVENT_KEYS: &[&str] = &["at_s", "move_base", "reattach", "stop"];
const REATTACH_KEYS: &[&str] = &["sensor", "segment", "offset"];
const DROPOUT_KEYS: &[&str] = &["rate_per_min", "mean_duration_s"];
const OFFSET_KEYS: &[&str] = &["translation", "rotation_deg", "random_mm", "random_deg"];
const BASE_KEYS: &[&str] = &["random", "translation", "rotation_deg"];
const TRANSFORM_KEYS: &[&str] = &["translation", "rotation_deg"];
const EXPECT_KEYS: &[&str] = &[
    "translation_error_mm",
    "rotation_error_deg",
    "converged_s",
    "latency_error_ms",
    "fusion_mean_error_mm",
    "detected_s",
    "recovered_s",
    "max_jump_mm",
];

const OFFSET_FORMS: &str = "a table: { translation = [x, y, z], rotation_deg = [rx, ry, rz] } \
                            or { random_mm = 30.0, random_deg = 20.0 }";
const TRANSFORM_FORM: &str = "a table: { translation = [x, y, z], rotation_deg = [rx, ry, rz] }";

pub(super) fn parse(text: &str, path: &Path) -> Result<Scenario> {
    let cx = Cx::new(path, text);
    let root_node = parse_document(&cx, text)?;
    let root = Tab::root(&cx, &root_node);
    root.allow(TOP_KEYS)?;

    let name = root.req("name", "the scenario's name, shown in reports")?.name()?.to_string();
    let duration_s = root
        .req("duration_s", "the simulated length in seconds, e.g. duration_s = 60.0")?
        .positive()?;
    let seed = root.req("seed", "the default random seed, e.g. seed = 1")?.unsigned()?;

    let base_dir = match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir.to_path_buf(),
        _ => Path::new(".").to_path_buf(),
    };

    let motion = root.get("motion").ok_or_else(|| {
        root.err_key("motion", "missing: add a [motion] table (what the user's body does)")
    })?;
    let motion = motion_spec(&motion.table("a [motion] table")?, &base_dir)?;

    let runtime = root.get("runtime").ok_or_else(|| {
        root.err_key("runtime", "missing: add a [runtime] table (the VR runtime's own devices)")
    })?;
    let runtime = runtime_spec(&runtime.table("a [runtime] table")?)?;

    let systems = systems(&root, duration_s)?;

    let expect = match root.get("expect") {
        Some(v) => expect(&v.table("an [expect] table")?)?,
        None => Expect::default(),
    };

    Ok(Scenario {
        name,
        duration_s,
        seed,
        motion,
        runtime,
        systems,
        expect,
        path: path.to_path_buf(),
        base_dir,
    })
}

/// A string that must be one of `options`, named `noun` in the message.
fn one_of<T: Copy>(v: &Val<'_>, noun: &str, options: &[(&str, T)]) -> Result<T> {
    let s = v.string()?;
    if let Some((_, t)) = options.iter().find(|(n, _)| *n == s) {
        return Ok(*t);
    }
    let names: Vec<&str> = options.iter().map(|(n, _)| *n).collect();
    let hint = suggest(s, &names).map(|n| format!(" (did you mean \"{n}\"?)")).unwrap_or_default();
    let list = names.iter().map(|n| format!("\"{n}\"")).collect::<Vec<_>>().join(", ");
    Err(v.err(format!("unknown {noun} {s:?}{hint}; expected one of {list}")))
}

fn opt_num<'a>(t: &Tab<'a>, key: &str, read: fn(&Val<'a>) -> Result<f64>) -> Result<Option<f64>> {
    t.get(key).map(|v| read(&v)).transpose()
}

fn motion_spec(t: &Tab<'_>, base_dir: &Path) -> Result<MotionSpec> {
    t.allow(MOTION_KEYS)?;
    let source_v = t.req("source", "where the motion comes from: \"bvh\" or \"procedural\"")?;
    let source = match source_v.string()? {
        "bvh" => {
            if let Some(v) = t.get("procedural") {
                return Err(
                    v.err("only with source = \"procedural\"; a BVH clip is named by `path`")
                );
            }
            let p = t.get("path").ok_or_else(|| {
                t.cx.err(
                    Some(source_v.line()),
                    &t.child_key("path"),
                    "missing: source = \"bvh\" needs `path`, the clip's file relative to this \
                     scenario, e.g. path = \"../data/motion/cmu_01_01.bvh\"",
                )
            })?;
            let raw = p.name()?;
            MotionSource::Bvh {
                path: Located { value: base_dir.join(raw), line: p.line(), key: p.key.clone() },
            }
        }
        "procedural" => {
            for key in ["path", "units_to_m"] {
                if let Some(v) = t.get(key) {
                    return Err(v.err(format!(
                        "only with source = \"bvh\"; remove `{key}` or set source = \"bvh\""
                    )));
                }
            }
            let g = t.get("procedural").ok_or_else(|| {
                t.cx.err(
                    Some(source_v.line()),
                    &t.child_key("procedural"),
                    "missing: source = \"procedural\" needs `procedural`, the name of a \
                     built-in generator, e.g. procedural = \"reach\"",
                )
            })?;
            MotionSource::Procedural { generator: g.located_name()? }
        }
        other => {
            let hint = suggest(other, &["bvh", "procedural"])
                .map(|n| format!(" (did you mean \"{n}\"?)"))
                .unwrap_or_default();
            return Err(source_v.err(format!(
                "unknown source {other:?}{hint}; expected \"bvh\" (with `path`) or \
                 \"procedural\" (with `procedural`)"
            )));
        }
    };

    let start_s = opt_num(t, "start_s", Val::non_negative)?.unwrap_or(0.0);
    let looped = t.get("loop").map(|v| v.boolean()).transpose()?.unwrap_or(true);
    let units_to_m = opt_num(t, "units_to_m", Val::positive)?;

    let mut segments = BTreeMap::new();
    if let Some(v) = t.get("segments") {
        let table = v.table(
            "a [motion.segments] table of canonical segment = clip joint, \
             e.g. left_hand = \"LeftWrist\"",
        )?;
        for (segment, joint) in table.iter() {
            if !CANONICAL_SEGMENTS.contains(&segment) {
                let hint = suggest(segment, &CANONICAL_SEGMENTS)
                    .map(|n| format!(" (did you mean `{n}`?)"))
                    .unwrap_or_default();
                return Err(joint.err(format!(
                    "`{segment}` is not a canonical segment{hint}; the keys of \
                     [motion.segments] are canonical segments ({}) and each value is the \
                     clip's own joint name",
                    CANONICAL_SEGMENTS.join(", ")
                )));
            }
            segments.insert(segment.to_string(), joint.located_name()?);
        }
    }

    Ok(MotionSpec { source, start_s, looped, units_to_m, segments })
}

fn runtime_spec(t: &Tab<'_>) -> Result<RuntimeSpec> {
    t.allow(RUNTIME_KEYS)?;
    let rate_hz =
        t.req("rate_hz", "the devices' sample rate in Hz, e.g. rate_hz = 90.0")?.positive()?;
    let position_noise_mm = t
        .req("position_noise_mm", "white noise per axis in mm, e.g. position_noise_mm = 0.5")?
        .non_negative()?;
    let rotation_noise_deg = t
        .req(
            "rotation_noise_deg",
            "white rotation noise in degrees, e.g. rotation_noise_deg = 0.1",
        )?
        .non_negative()?;

    let no_devices = "the runtime has no devices: add at least one [[runtime.devices]] with \
                      `role` and `segment`, e.g. role = \"head\", segment = \"head\"";
    let devices_v = t.get("devices").ok_or_else(|| t.err_key("devices", no_devices))?;
    let tables = devices_v.tables(
        "an array of tables (write each device as [[runtime.devices]], with double brackets)",
    )?;
    if tables.is_empty() {
        return Err(devices_v.err(no_devices));
    }

    let mut devices = Vec::with_capacity(tables.len());
    let mut seen: HashMap<DeviceRole, (String, usize)> = HashMap::new();
    for d in &tables {
        d.allow(DEVICE_KEYS)?;
        let role_v = d.req("role", "\"head\", \"left_hand\", \"right_hand\" or \"tracker\"")?;
        let roles = DeviceRole::ALL.map(|r| (r.as_str(), r));
        let role = one_of(&role_v, "role", &roles)?;
        if !role.may_repeat() {
            if let Some((key, line)) = seen.get(&role) {
                return Err(role_v.err(format!(
                    "a second \"{role}\" device (the first is `{key}` on line {line}); only \
                     \"tracker\" may appear more than once"
                )));
            }
            seen.insert(role, (d.key.clone(), d.line.unwrap_or(role_v.line())));
        }
        let segment = d
            .req("segment", "the body segment the device is fixed to, e.g. segment = \"head\"")?
            .located_name()?;
        let offset = d.get("offset").map(|v| offset(&v)).transpose()?.unwrap_or_default();
        devices.push(DeviceSpec { role, segment, offset });
    }

    Ok(RuntimeSpec { rate_hz, position_noise_mm, rotation_noise_deg, devices })
}

/// `offset`: a fixed `{ translation, rotation_deg }` or a random `{ random_mm, random_deg }`.
fn offset(v: &Val<'_>) -> Result<OffsetSpec> {
    let t = v.table(OFFSET_FORMS)?;
    t.allow(OFFSET_KEYS)?;
    let fixed = t.has("translation") || t.has("rotation_deg");
    let random = t.has("random_mm") || t.has("random_deg");
    if fixed && random {
        return Err(t.err(
            "mixes a fixed offset (translation, rotation_deg) with a random one (random_mm, \
             random_deg); use one form or the other",
        ));
    }
    if random {
        let random_mm = opt_num(&t, "random_mm", Val::non_negative)?.unwrap_or(0.0);
        let random_deg = match t.get("random_deg") {
            Some(v) => {
                let deg = v.non_negative()?;
                if deg > 180.0 {
                    return Err(v.err(format!(
                        "must be at most 180 (got {deg}): the angle about a random axis is \
                         drawn from [0, random_deg], and 180 already covers every rotation"
                    )));
                }
                deg
            }
            None => 0.0,
        };
        Ok(OffsetSpec::Random { random_mm, random_deg })
    } else {
        let (translation, rotation_deg) = translation_rotation(&t)?;
        Ok(OffsetSpec::Fixed { translation, rotation_deg })
    }
}

/// `translation` and `rotation_deg`, each defaulting to zero.
fn translation_rotation(t: &Tab<'_>) -> Result<([f64; 3], [f64; 3])> {
    let translation = t.get("translation").map(|v| v.vec3()).transpose()?.unwrap_or([0.0; 3]);
    let rotation_deg = t.get("rotation_deg").map(|v| v.vec3()).transpose()?.unwrap_or([0.0; 3]);
    Ok((translation, rotation_deg))
}

/// `move_base`: `{ translation, rotation_deg }`, at least one of them.
fn transform(v: &Val<'_>) -> Result<Transform> {
    let t = v.table(TRANSFORM_FORM)?;
    t.allow(TRANSFORM_KEYS)?;
    if t.is_empty() {
        return Err(t.err(format!("empty transform: expected {TRANSFORM_FORM}")));
    }
    let (translation, rotation_deg) = translation_rotation(&t)?;
    Ok(Transform { translation, rotation_deg })
}

fn base(v: &Val<'_>) -> Result<BaseSpec> {
    let t = v.table(
        "a table: { random = true } or { translation = [x, y, z], rotation_deg = [rx, ry, rz] }",
    )?;
    t.allow(BASE_KEYS)?;
    let pose = t.has("translation") || t.has("rotation_deg");
    if let Some(r) = t.get("random") {
        if !r.boolean()? {
            return Err(r.err(
                "`random = false` does not say where the system is: remove it and give the \
                 pose, base = { translation = [x, y, z], rotation_deg = [rx, ry, rz] }, or \
                 write base = { random = true }",
            ));
        }
        if pose {
            return Err(
                t.err("give either `random = true` or a `translation`/`rotation_deg`, not both")
            );
        }
        return Ok(BaseSpec::Random);
    }
    if !pose {
        return Err(t.err(
            "empty base: write base = { random = true } or base = { translation = [x, y, z], \
             rotation_deg = [rx, ry, rz] }",
        ));
    }
    let (translation, rotation_deg) = translation_rotation(&t)?;
    Ok(BaseSpec::Fixed { translation, rotation_deg })
}

fn systems(root: &Tab<'_>, duration_s: f64) -> Result<Vec<SystemSpec>> {
    let none = "no external systems: add at least one [[systems]] with `name`, `kind`, \
                `rate_hz`, `latency_ms`, `base` and its [[systems.sensors]]";
    let v = root.get("systems").ok_or_else(|| root.err_key("systems", none))?;
    let tables =
        v.tables("an array of tables (write each system as [[systems]], with double brackets)")?;
    if tables.is_empty() {
        return Err(v.err(none));
    }
    let mut systems: Vec<SystemSpec> = Vec::with_capacity(tables.len());
    let mut names: HashMap<String, (String, usize)> = HashMap::new();
    for t in &tables {
        let s = system(t, duration_s)?;
        if let Some((key, line)) = names.get(&s.name) {
            let name_v = t.get("name").expect("system() required the name");
            return Err(name_v.err(format!(
                "a second system named {:?} (the first is `{key}` on line {line}); system names \
                 must be unique",
                s.name
            )));
        }
        names.insert(s.name.clone(), (t.key.clone(), s.line));
        systems.push(s);
    }
    Ok(systems)
}

fn system(t: &Tab<'_>, duration_s: f64) -> Result<SystemSpec> {
    t.allow(SYSTEM_KEYS)?;
    let line = t.line.unwrap_or(1);
    let name = t.req("name", "the system's name, e.g. name = \"kinect\"")?.name()?.to_string();
    let kinds = SystemKind::ALL.map(|k| (k.as_str(), k));
    let kind = one_of(
        &t.req("kind", "\"skeleton\", \"trackers\", \"positions\" or \"orientations\"")?,
        "kind",
        &kinds,
    )?;
    let rate_hz = t.req("rate_hz", "the sample rate in Hz, e.g. rate_hz = 30.0")?.positive()?;
    let latency_ms = t
        .req("latency_ms", "the true delay of its samples in ms, e.g. latency_ms = 60.0")?
        .non_negative()?;
    let jitter_ms = opt_num(t, "jitter_ms", Val::non_negative)?.unwrap_or(0.0);
    let position_noise_mm = opt_num(t, "position_noise_mm", Val::non_negative)?.unwrap_or(0.0);
    let rotation_noise_deg = opt_num(t, "rotation_noise_deg", Val::non_negative)?.unwrap_or(0.0);
    let drift_deg_per_min = opt_num(t, "drift_deg_per_min", Val::num)?.unwrap_or(0.0);
    let dropout = t.get("dropout").map(|v| dropout(&v)).transpose()?;
    let base = base(&t.req(
        "base",
        "where the system's space is: base = { random = true } or \
         base = { translation = [x, y, z], rotation_deg = [rx, ry, rz] }",
    )?)?;

    let no_sensors = format!(
        "system {name:?} has no sensors: add at least one [[systems.sensors]] with `name` and \
         `segment`"
    );
    let sensors_v = t.get("sensors").ok_or_else(|| t.err_key("sensors", no_sensors.clone()))?;
    let sensor_tables = sensors_v.tables(
        "an array of tables (write each sensor as [[systems.sensors]], with double brackets)",
    )?;
    if sensor_tables.is_empty() {
        return Err(sensors_v.err(no_sensors));
    }
    let mut sensors: Vec<SensorSpec> = Vec::with_capacity(sensor_tables.len());
    for st in &sensor_tables {
        let s = sensor(st)?;
        if let Some(first) = sensors.iter().find(|f| f.name == s.name) {
            let name_v = st.get("name").expect("sensor() required the name");
            return Err(name_v.err(format!(
                "a second sensor named {:?} in system {name:?} (the first is on line {}); \
                 sensor names must be unique within a system",
                s.name, first.line
            )));
        }
        sensors.push(s);
    }

    let mut events = Vec::new();
    if let Some(v) = t.get("events") {
        for et in v.tables(
            "an array of tables (write each event as [[systems.events]], with double brackets)",
        )? {
            events.push(event(&et, &name, &sensors, duration_s)?);
        }
    }

    Ok(SystemSpec {
        name,
        kind,
        rate_hz,
        latency_ms,
        jitter_ms,
        position_noise_mm,
        rotation_noise_deg,
        drift_deg_per_min,
        dropout,
        base,
        sensors,
        events,
        line,
    })
}

fn dropout(v: &Val<'_>) -> Result<Dropout> {
    let t = v.table("a table: { rate_per_min = 2.0, mean_duration_s = 0.5 }")?;
    t.allow(DROPOUT_KEYS)?;
    let rate_per_min =
        t.req("rate_per_min", "mean gaps per minute, e.g. rate_per_min = 2.0")?.non_negative()?;
    let mean_duration_s = t
        .req("mean_duration_s", "mean gap length in seconds, e.g. mean_duration_s = 0.5")?
        .positive()?;
    Ok(Dropout { rate_per_min, mean_duration_s })
}

fn sensor(t: &Tab<'_>) -> Result<SensorSpec> {
    t.allow(SENSOR_KEYS)?;
    let line = t.line.unwrap_or(1);
    let name = t
        .req("name", "the label the system publishes, e.g. name = \"HandLeft\" or name = \"0\"")?
        .name()?
        .to_string();
    let attached = match t.get("attached") {
        None => Attachment::Segment,
        Some(v) => {
            if v.string()? != "none" {
                return Err(v.err(format!(
                    "the only value is \"none\" (a decoy, fixed to nothing the runtime tracks; \
                     got {:?}); for a sensor on the user's body leave `attached` out and give \
                     `segment`",
                    v.string()?
                )));
            }
            Attachment::None
        }
    };
    let segment = match attached {
        Attachment::Segment => Some(
            t.req(
                "segment",
                "where the sensor is on the body, e.g. segment = \"left_hand\"; or \
                 attached = \"none\" for a decoy",
            )?
            .located_name()?,
        ),
        Attachment::None => t.get("segment").map(|v| v.located_name()).transpose()?,
    };
    let offset = t.get("offset").map(|v| offset(&v)).transpose()?.unwrap_or_default();
    let decoy_offset_s = match t.get("decoy_offset_s") {
        None => None,
        Some(v) if attached == Attachment::None => Some(v.non_negative()?),
        Some(v) => {
            return Err(v.err(
                "only for decoys (attached = \"none\"): it says how far into the clip the \
                 second person is",
            ))
        }
    };
    Ok(SensorSpec { name, segment, offset, attached, decoy_offset_s, line })
}

fn event(t: &Tab<'_>, system: &str, sensors: &[SensorSpec], duration_s: f64) -> Result<EventSpec> {
    t.allow(EVENT_KEYS)?;
    let line = t.line.unwrap_or(1);
    let at_v = t.req("at_s", "when it happens, in seconds from the start, e.g. at_s = 30.0")?;
    let at_s = at_v.num()?;
    if !(0.0..=duration_s).contains(&at_s) {
        return Err(at_v.err(format!(
            "must be within the run, 0 <= at_s <= duration_s = {duration_s} (got {at_s})"
        )));
    }
    let move_base = t.get("move_base").map(|v| transform(&v)).transpose()?;
    let reattach = match t.get("reattach") {
        None => None,
        Some(v) => {
            let r =
                v.table("a table: { sensor = \"...\", segment = \"...\", offset = { ... } }")?;
            r.allow(REATTACH_KEYS)?;
            let sensor_v = r.req("sensor", "the name of the sensor that moves")?;
            let sensor = sensor_v.located_name()?;
            if !sensors.iter().any(|s| s.name == sensor.value) {
                let names = sensors.iter().map(|s| format!("{:?}", s.name)).collect::<Vec<_>>();
                return Err(sensor_v.err(format!(
                    "system {system:?} has no sensor {:?}; its sensors are {}",
                    sensor.value,
                    names.join(", ")
                )));
            }
            let segment = r
                .req("segment", "the sensor's new body segment, e.g. segment = \"right_hand\"")?
                .located_name()?;
            let offset = r.get("offset").map(|v| offset(&v)).transpose()?.unwrap_or_default();
            Some(Reattach { sensor, segment, offset })
        }
    };
    let stop_v = t.get("stop");
    let stop = stop_v.as_ref().map(|v| v.boolean()).transpose()?.unwrap_or(false);
    if move_base.is_none() && reattach.is_none() && !stop {
        let note = if stop_v.is_some() { " (stop = false does nothing)" } else { "" };
        return Err(t.err(format!(
            "the event does nothing{note}: give at least one of move_base = {{ translation = \
             [...], rotation_deg = [...] }}, reattach = {{ sensor = ..., segment = ... }} or \
             stop = true"
        )));
    }
    Ok(EventSpec { at_s, move_base, reattach, stop, line })
}

fn expect(t: &Tab<'_>) -> Result<Expect> {
    t.allow(EXPECT_KEYS)?;
    let get = |key| opt_num(t, key, Val::non_negative);
    Ok(Expect {
        translation_error_mm: get("translation_error_mm")?,
        rotation_error_deg: get("rotation_error_deg")?,
        converged_s: get("converged_s")?,
        latency_error_ms: get("latency_error_ms")?,
        fusion_mean_error_mm: get("fusion_mean_error_mm")?,
        detected_s: get("detected_s")?,
        recovered_s: get("recovered_s")?,
        max_jump_mm: get("max_jump_mm")?,
    })
}
