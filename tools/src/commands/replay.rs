//! `xrfusion replay REC.jsonl`: plays a recording (docs/recording.md) as real packets in real
//! time, so any scenario becomes a live device. External systems go out as VMC
//! `/VMC/Ext/Tra/Pos/Local` messages (serial = the stream's name, pose converted to Unity's frame
//! in `xrfusion-protocols`), system N to port `--port + N`; the runtime devices go to a running
//! hub through the IPC, as a layer or driver would push them (`--no-native` to skip).

use std::io::BufRead;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::time::Duration;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde_json::Value;
use xrfusion_ipc::{ConsumerConfig, ConsumerKind, DevicePose, Role};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording (`xrfusion simulate --record`).
    pub file: PathBuf,
    /// Where to send: the first external system goes to HOST:PORT, the next to PORT+1, ...
    #[arg(long, default_value = "127.0.0.1:39539")]
    pub to: SocketAddr,
    /// Playback speed (1 = real time).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Do not push the runtime devices to the hub.
    #[arg(long)]
    pub no_native: bool,
}

pub fn pose_from(v: &Value) -> Option<Isometry3<f64>> {
    let f = |a: &Value, i: usize| a.get(i).and_then(Value::as_f64);
    let num = |a: &Value, n: usize| (0..n).map(|i| f(a, i)).collect::<Option<Vec<f64>>>();
    match v["kind"].as_str()? {
        "pose" => {
            let t = num(&v["pose"]["t"], 3)?;
            let q = num(&v["pose"]["q"], 4)?;
            Some(Isometry3::from_parts(
                Translation3::new(t[0], t[1], t[2]),
                UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
            ))
        }
        "position" => {
            let p = num(&v["p"], 3)?;
            Some(Isometry3::from_parts(
                Translation3::from(Vector3::new(p[0], p[1], p[2])),
                UnitQuaternion::identity(),
            ))
        }
        "orientation" => {
            let q = num(&v["q"], 4)?;
            Some(Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2])),
            ))
        }
        _ => None,
    }
}

pub fn role_from(name: &str) -> Role {
    match name {
        "head" => Role::Head,
        "left_hand" => Role::LeftHand,
        "right_hand" => Role::RightHand,
        _ => Role::Tracker,
    }
}

/// One VMC datagram carrying one device pose (ours → Unity in the protocols crate).
pub fn vmc_device_datagram(serial: &str, pose: &Isometry3<f64>) -> Vec<u8> {
    xrfusion_protocols::osc::encode_bundle(vec![xrfusion_protocols::vmc::encode_pose_message(
        "/VMC/Ext/Tra/Pos/Local",
        serial,
        pose,
    )])
}

pub fn run(args: Args) -> Result<(), String> {
    if !(args.speed > 0.0 && args.speed.is_finite()) {
        return Err(format!("--speed must be > 0 (got {})", args.speed));
    }
    let f = std::fs::File::open(&args.file).map_err(|e| format!("{}: {e}", args.file.display()))?;
    let mut lines = std::io::BufReader::new(f).lines();
    let header: Value = lines
        .next()
        .ok_or_else(|| format!("{}: empty recording", args.file.display()))?
        .map_err(|e| e.to_string())
        .and_then(|l| {
            serde_json::from_str(&l)
                .map_err(|e| format!("{}:1: not JSON: {e}", args.file.display()))
        })?;
    if header["format"] != "xrfusion-recording" {
        return Err(format!("{}:1: not an xrfusion recording", args.file.display()));
    }
    let streams: Vec<(String, Value)> = header["streams"]
        .as_array()
        .ok_or_else(|| format!("{}:1: header without streams", args.file.display()))?
        .iter()
        .map(|s| (s["name"].as_str().unwrap_or("").to_string(), s["origin"].clone()))
        .collect();
    let sock = UdpSocket::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
    let consumer = (!args.no_native).then(|| {
        let mut c = ConsumerConfig::new(ConsumerKind::Tool, "replay", "xrfusion replay");
        c.queue = 4096;
        xrfusion_ipc::Consumer::start(c)
    });
    if let Some(c) = &consumer {
        let t = std::time::Instant::now();
        while !c.is_connected() && t.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(10));
        }
        if !c.is_connected() {
            eprintln!(
                "xrfusion replay: no hub answers on the IPC; sending only the external systems"
            );
        }
    }
    let t0 = xrfusion_ipc::host_now_ns() + 100_000_000;
    let (mut sent, mut pushed, mut bad) = (0u64, 0u64, 0u64);
    for (n, line) in lines.enumerate() {
        let line = line.map_err(|e| e.to_string())?;
        let Ok(v) = serde_json::from_str::<Value>(&line) else {
            bad += 1;
            continue;
        };
        let (Some(stream), Some(arrival)) = (v["stream"].as_u64(), v["arrival_ns"].as_i64()) else {
            bad += 1;
            continue;
        };
        let Some((name, origin)) = streams.get(stream as usize) else {
            bad += 1;
            continue;
        };
        let Some(pose) = pose_from(&v["value"]) else {
            bad += 1;
            continue;
        };
        let due = t0 + (arrival as f64 / args.speed) as i64;
        xrfusion_ipc::sleep_until(due);
        if origin["origin"] == "external" {
            let sys = origin["system"].as_u64().unwrap_or(0) as u16;
            let mut to = args.to;
            to.set_port(args.to.port().wrapping_add(sys));
            if sock.send_to(&vmc_device_datagram(name, &pose), to).is_ok() {
                sent += 1;
            }
        } else if let Some(c) = &consumer {
            let src = v["source_time_ns"].as_i64().unwrap_or(arrival);
            let t = pose.translation.vector;
            let q = pose.rotation.coords;
            if c.push(vec![DevicePose {
                device: name.clone(),
                role: role_from(origin["role"].as_str().unwrap_or("")),
                time_ns: t0 + (src as f64 / args.speed) as i64,
                position: [t.x, t.y, t.z],
                orientation: [q.x, q.y, q.z, q.w],
            }]) {
                pushed += 1;
            }
        }
        if n % 5000 == 0 && n > 0 {
            eprintln!(
                "xrfusion replay: {:.1} s, {sent} packets sent, {pushed} native poses pushed",
                arrival as f64 / 1e9
            );
        }
    }
    eprintln!("xrfusion replay: done: {sent} packets sent, {pushed} native poses pushed, {bad} unreadable lines skipped");
    Ok(())
}
